//! Scenarios: everything a run needs (arm, camera and its ψ schedule, reference, controller,
//! monitor, timing, noise, duration, seed) as a TOML document, validated on load, plus the
//! built-in scenarios.
//!
//! Every section and key is optional in a file: what is left out takes the value of the `paper`
//! scenario's defaults. Unknown keys are errors. Loading never panics: every failure is an
//! [`Error::Input`] naming the key (or file) and what is wrong.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;

use nalgebra::{DMatrix, DVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::camera::{Camera, PsiEvent, PsiSchedule};
use crate::control::{
    Modulation, MonitoringFunction, PreCompensators, ReferenceModel, ReferenceSignal, SmcMonitor, UnitVectorControl,
};
use crate::kinematics::Arm;

/// A complete scenario. `Scenario::default()` is the `paper` scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Name, used for the default run folder.
    pub name: String,
    /// One line for `smc-servo scenarios`.
    pub description: String,
    /// Simulated time, s.
    pub duration: f64,
    /// Seed of every random stream (measurement and image noise).
    pub seed: u64,
    /// Frame rate, latency, integration step.
    pub timing: Timing,
    /// The arm (visual servo).
    pub arm: ArmSpec,
    /// The camera and its ψ schedule (visual servo).
    pub camera: CameraSpec,
    /// The reference model (4).
    pub reference: ReferenceSpec,
    /// The controller's constants.
    pub controller: ControllerSpec,
    /// The monitoring function's constants.
    pub monitor: MonitorSpec,
    /// Measurement and image noise.
    pub noise: NoiseSpec,
    /// The window tracker (rendered measurement).
    pub tracker: TrackerSpec,
    /// Which plant the loop drives.
    pub plant: PlantSpec,
}

/// Which plant the loop drives. `visual-servo` (the arm seen by the camera) uses the `arm`,
/// `camera` and `tracker` sections; the normal-form plants (see [`crate::plant`]) use the keys
/// here, and the loop samples y at `timing.fps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSpec {
    /// "visual-servo", "nonlinear-mimo" or "siso-unknown-sign".
    pub kind: String,
    /// nonlinear-mimo: K_p = diag(kp_scale) R(kp_rotation).
    pub kp_rotation: f64,
    /// nonlinear-mimo: the scaling (s₁, s₂) of K_p.
    pub kp_scale: [f64; 2],
    /// siso-unknown-sign: the high-frequency gain k_p (its sign is unknown to the controller).
    pub kp: f64,
    /// Initial unmeasured state η(0) (length 2 for nonlinear-mimo, 1 for siso).
    pub eta0: Vec<f64>,
    /// Initial output y(0) (length l).
    pub y0: Vec<f64>,
}

impl Default for PlantSpec {
    fn default() -> Self {
        PlantSpec {
            kind: "visual-servo".into(),
            kp_rotation: 0.0,
            kp_scale: [1.0, 0.5],
            kp: 2.0,
            eta0: Vec::new(),
            y0: Vec::new(),
        }
    }
}

/// The window tracker (rendered measurement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerSpec {
    /// Window side N, px (the paper: 100).
    pub window: u32,
    /// Redness threshold τ, grey levels.
    pub threshold: u8,
    /// "cpu", "gpu" or "auto" (CPU on software adapters).
    pub path: String,
}

impl Default for TrackerSpec {
    fn default() -> Self {
        let t = crate::tracker::TrackerConfig::default();
        TrackerSpec { window: t.window, threshold: t.threshold, path: "auto".into() }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[timing]`: when frames are taken and commands act.
pub struct Timing {
    /// Camera frame rate, frames/s (the paper: 30).
    pub fps: f64,
    /// Command latency L, s: the command computed from frame n acts from t_n + L.
    pub latency: f64,
    /// Fixed step of the arm's integration between command changes, s.
    pub inner_step: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[arm]`: the planar two-link arm.
pub struct ArmSpec {
    /// Link 1 length, mm.
    pub l1: f64,
    /// Link 2 length, mm.
    pub l2: f64,
    /// Initial joint angles θ(0), rad.
    pub theta0: [f64; 2],
    /// Joint-speed limit, rad/s.
    pub max_joint_speed: f64,
    /// Manipulability |sin θ₂| below which damped least squares replaces J⁻¹.
    pub singular_threshold: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[camera]`: the camera of (21).
pub struct CameraSpec {
    /// Focal length f₀, mm.
    pub f0: f64,
    /// Depth z₀, mm.
    pub z0: f64,
    /// Scaling factors (α₁, α₂), px/mm.
    pub alpha: [f64; 2],
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Principal point c, px (default: image centre).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre: Option<[f64; 2]>,
    /// World point x_c on the optical axis, mm. Give this or `initial_image`, not both.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub axis_world: Option<[f64; 2]>,
    /// Where the disc appears at t = 0 (at ψ(0)), px; x_c is derived from it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_image: Option<[f64; 2]>,
    /// `[camera.psi]`: the schedule of ψ.
    pub psi: PsiSpec,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[camera.psi]`: ψ(0) and its changes.
pub struct PsiSpec {
    /// ψ(0), rad.
    pub initial: f64,
    /// Changes of ψ, in time order.
    pub events: Vec<PsiEvent>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[reference]`: the reference model (4) and its input.
pub struct ReferenceSpec {
    /// "circle" (24)–(25), "sine" or "hold".
    pub kind: String,
    /// γ_i of A_m = −diag(γ) (4); its length is the output dimension l.
    pub gamma: Vec<f64>,
    /// Circle radius R, px.
    pub radius: f64,
    /// ω_r, rad/s (circle and sine).
    pub omega: f64,
    /// Sine amplitude, px.
    pub amplitude: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[controller]`: the unit vector control and its modulation.
pub struct ControllerSpec {
    /// "smc": unit vector control with monitoring function (the paper's).
    pub kind: String,
    /// c ≥ |K_p⁻¹| of (A1), mm/px.
    pub c: f64,
    /// c_d of (10).
    pub c_d: f64,
    /// δ of (10), mm/s.
    pub delta: f64,
    /// Boundary layer ε of u = −S_q ρ e/(|e| + ε), px (0: pure unit vector).
    pub epsilon: f64,
    /// Index of the first pre-compensator.
    pub initial_q: usize,
    /// "image-plane", "sign", or an explicit list of l×l matrices (rows).
    pub precompensators: PreCompSpec,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
/// The pre-compensator set: a named one or explicit matrices.
pub enum PreCompSpec {
    /// `"image-plane"` or `"sign"`.
    Named(String),
    /// A list of l×l matrices, each a list of rows.
    Explicit(Vec<Vec<Vec<f64>>>),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[monitor]`: the monitoring function (13)–(15).
pub struct MonitorSpec {
    /// λ_m of (13).
    pub lambda_m: f64,
    /// λ_c of (13).
    pub lambda_c: f64,
    /// Constant added to φ_m against noise, px (the paper: 15).
    pub offset: f64,
    /// a(k) = a0 + a1·k (the paper: k + 1).
    pub a0: f64,
    /// a(k) = a0 + a1·k: a1.
    pub a1: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// `[noise]`: measurement and image noise.
pub struct NoiseSpec {
    /// σ of Gaussian noise added to the ideal measurement, px per coordinate.
    pub measurement_px: f64,
    /// σ of per-pixel image noise for rendered measurement, grey levels.
    pub image_sigma: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing { fps: 30.0, latency: 0.035, inner_step: 0.001 }
    }
}

impl Default for ArmSpec {
    fn default() -> Self {
        let a = Arm::default();
        ArmSpec {
            l1: a.l1,
            l2: a.l2,
            theta0: [0.6, 2.2],
            max_joint_speed: a.max_joint_speed,
            singular_threshold: a.singular_threshold,
        }
    }
}

impl Default for CameraSpec {
    fn default() -> Self {
        let c = Camera::default();
        CameraSpec {
            f0: c.f0,
            z0: c.z0,
            alpha: c.alpha,
            width: c.size[0],
            height: c.size[1],
            centre: None,
            axis_world: None,
            initial_image: Some([330.0, 275.0]),
            psi: PsiSpec::default(),
        }
    }
}

impl Default for PsiSpec {
    fn default() -> Self {
        PsiSpec { initial: PI, events: Vec::new() }
    }
}

impl Default for ReferenceSpec {
    fn default() -> Self {
        ReferenceSpec { kind: "circle".into(), gamma: vec![1.0, 1.0], radius: 40.0, omega: PI / 5.0, amplitude: 0.0 }
    }
}

impl Default for ControllerSpec {
    fn default() -> Self {
        let m = Modulation::default();
        ControllerSpec {
            kind: "smc".into(),
            c: m.c,
            c_d: m.c_d,
            delta: m.delta,
            epsilon: 0.0,
            initial_q: 0,
            precompensators: PreCompSpec::Named("image-plane".into()),
        }
    }
}

impl Default for MonitorSpec {
    fn default() -> Self {
        MonitorSpec { lambda_m: 0.9, lambda_c: 0.9, offset: 15.0, a0: 1.0, a1: 1.0 }
    }
}

impl Default for NoiseSpec {
    fn default() -> Self {
        NoiseSpec { measurement_px: 0.3, image_sigma: 4.0 }
    }
}

impl Default for Scenario {
    fn default() -> Self {
        paper()
    }
}

/// The built-in `paper` scenario: DESIGN.md, "The paper's experiment".
fn paper() -> Scenario {
    Scenario {
        name: "paper".into(),
        description: "The paper's experiment: ψ = π against a nominal π/2, ψ steps to π/2 after the 2nd switch; expect S0→S1→S2→S3→S0".into(),
        duration: 40.0,
        seed: 1,
        timing: Timing::default(),
        arm: ArmSpec::default(),
        camera: CameraSpec {
            psi: PsiSpec { initial: PI, events: vec![PsiEvent::AfterSwitch { switch: 2, delay: 0.1, to: FRAC_PI_2 }] },
            ..CameraSpec::default()
        },
        reference: ReferenceSpec::default(),
        controller: ControllerSpec::default(),
        monitor: MonitorSpec::default(),
        noise: NoiseSpec::default(),
        tracker: TrackerSpec::default(),
        plant: PlantSpec::default(),
    }
}

/// The built-in `nonlinear-mimo` scenario: the plant of [`crate::plant::nonlinear_mimo`],
/// K_p rotated by −2.2 rad, so S₀ and S₁ are wrong and S₂ (36° off) is right; sampled at 1 kHz.
/// c_d = 4: (10) asks c_d to cover the Hurwitz margin of the S_q in use, and with K_p's 2:1
/// scaling and S_q up to 45°–70° off, 1.5 lets a poorly aligned S_q hold a residual that the
/// monitor catches only late (tried on the grid test: switches up to 27 s into a 30 s run).
/// offset 0.15: above the discrete-time chattering band |K_p| ρ T (≈ 0.02–0.09 here), as the
/// paper's 15 px sits above its image noise; with 0.05 the monitor switched on chattering.
fn nonlinear_mimo() -> Scenario {
    Scenario {
        name: "nonlinear-mimo".into(),
        description: "The paper's general case: l = 2, unmeasured ISS η-subsystem, polynomial φ₁, unknown rotated K_p"
            .into(),
        duration: 30.0,
        seed: 1,
        timing: Timing { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec {
            kind: "circle".into(),
            gamma: vec![1.0, 1.0],
            radius: 1.0,
            omega: 1.0,
            amplitude: 0.0,
        },
        controller: ControllerSpec { c: 3.0, c_d: 4.0, delta: 0.5, ..ControllerSpec::default() },
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.15, a0: 1.0, a1: 1.0 },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0 },
        plant: PlantSpec {
            kind: "nonlinear-mimo".into(),
            kp_rotation: -2.2,
            kp_scale: [1.0, 0.5],
            kp: 0.0,
            eta0: vec![2.0, -1.0],
            y0: vec![0.5, -0.3],
        },
        ..paper()
    }
}

/// The built-in `siso-unknown-sign` scenario: [`crate::plant::siso`] with k_p = +2 against a
/// first guess S₀ = −1 (one switch expected).
fn siso_unknown_sign() -> Scenario {
    Scenario {
        name: "siso-unknown-sign".into(),
        description: "The paper's SISO remark: l = 1, relative degree one, sign of k_p unknown, Q = {S = −1, S = +1}"
            .into(),
        duration: 20.0,
        seed: 1,
        timing: Timing { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec { kind: "sine".into(), gamma: vec![1.0], radius: 0.0, omega: 1.0, amplitude: 1.0 },
        controller: ControllerSpec {
            c: 1.0,
            c_d: 1.5,
            delta: 0.5,
            precompensators: PreCompSpec::Named("sign".into()),
            ..ControllerSpec::default()
        },
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.05, a0: 1.0, a1: 1.0 },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0 },
        plant: PlantSpec {
            kind: "siso-unknown-sign".into(),
            kp: 2.0,
            eta0: vec![0.5],
            y0: vec![0.2],
            ..PlantSpec::default()
        },
        ..paper()
    }
}

/// A built-in scenario: its name and constructor (the description is in the scenario itself).
type Builtin = (&'static str, fn() -> Scenario);

const BUILTINS: &[Builtin] = &[
    ("paper", paper),
    ("paper-fixed", || Scenario {
        name: "paper-fixed".into(),
        description: "The paper's setup with ψ = π throughout; expect S0→S1→S2→S3, then tracking".into(),
        camera: CameraSpec { psi: PsiSpec { initial: PI, events: vec![] }, ..CameraSpec::default() },
        ..paper()
    }),
    ("aligned", || Scenario {
        name: "aligned".into(),
        description: "Nominal camera ψ = π/2, so S0 is right from the start: expect no switch".into(),
        camera: CameraSpec { psi: PsiSpec { initial: FRAC_PI_2, events: vec![] }, ..CameraSpec::default() },
        ..paper()
    }),
    ("nonlinear-mimo", nonlinear_mimo),
    ("siso-unknown-sign", siso_unknown_sign),
];

/// Names and one-line descriptions of the built-in scenarios.
pub fn builtins() -> Vec<(String, String)> {
    BUILTINS.iter().map(|(n, f)| (n.to_string(), f().description)).collect()
}

/// The built-in scenario `name`.
pub fn builtin(name: &str) -> Result<Scenario, Error> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, f)| f()).ok_or_else(|| {
        let names: Vec<&str> = BUILTINS.iter().map(|(n, _)| *n).collect();
        Error::Input(format!("unknown scenario '{name}' (built-ins: {})", names.join(", ")))
    })
}

/// Load a scenario by built-in name or file path (a path is anything with a `/` or a `.toml`
/// suffix, or an existing file), apply `KEY=VALUE` overrides, and validate.
pub fn load(spec: &str, overrides: &[String]) -> Result<Scenario, Error> {
    let (origin, table) = if spec.ends_with(".toml") || spec.contains('/') || Path::new(spec).is_file() {
        let text = std::fs::read_to_string(spec)
            .map_err(|e| Error::Input(format!("scenario file {spec}: {}", crate::io_reason(&e))))?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| toml_error(spec, &text, &e))?;
        (spec.to_string(), table)
    } else {
        let sc = builtin(spec)?;
        let table = toml::Table::try_from(&sc).map_err(|e| Error::Input(format!("scenario {spec}: {e}")))?;
        (format!("scenario {spec}"), table)
    };
    from_table(&origin, table, overrides)
}

/// Parse TOML text as a scenario (for tests and library users).
pub fn from_toml(origin: &str, text: &str) -> Result<Scenario, Error> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, &e))?;
    from_table(origin, table, &[])
}

fn toml_error(origin: &str, text: &str, e: &toml::de::Error) -> Error {
    let line = e.span().map(|s| text[..s.start.min(text.len())].lines().count().max(1));
    let msg = e.message().lines().next().unwrap_or("invalid TOML").trim();
    match line {
        Some(l) => Error::Input(format!("{origin}: line {l}: {msg}")),
        None => Error::Input(format!("{origin}: {msg}")),
    }
}

fn from_table(origin: &str, mut table: toml::Table, overrides: &[String]) -> Result<Scenario, Error> {
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    let sc: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let inner = inner.lines().next().unwrap_or("").trim().to_string();
        if path == "." || path.is_empty() {
            Error::Input(format!("{origin}: {inner}"))
        } else {
            Error::Input(format!("{origin}: key `{path}`: {inner}"))
        }
    })?;
    sc.validate().map_err(|m| Error::Input(format!("{origin}: {m}")))?;
    Ok(sc)
}

/// `a.b.c=VALUE`: VALUE is read as a TOML value (number, bool, array, …), else as a string.
fn apply_override(table: &mut toml::Table, o: &str) -> Result<(), Error> {
    let (key, raw) = o.split_once('=').ok_or_else(|| Error::Input(format!("--set {o}: expected KEY=VALUE")))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(Error::Input(format!("--set {o}: bad key '{key}'")));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut cur = table;
    for p in &parts[..parts.len() - 1] {
        let entry = cur.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry.as_table_mut().ok_or_else(|| Error::Input(format!("--set {o}: `{p}` is not a table")))?;
    }
    cur.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// Validation helpers: each returns "key: what is wrong (got X)".
fn finite(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() { Ok(()) } else { Err(format!("key `{key}`: must be a finite number (got {v})")) }
}
fn positive(key: &str, v: f64) -> Result<(), String> {
    finite(key, v)?;
    if v > 0.0 { Ok(()) } else { Err(format!("key `{key}`: must be > 0 (got {v})")) }
}
fn non_negative(key: &str, v: f64) -> Result<(), String> {
    finite(key, v)?;
    if v >= 0.0 { Ok(()) } else { Err(format!("key `{key}`: must be ≥ 0 (got {v})")) }
}

impl Scenario {
    /// Check every value; the message names the key and what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("key `name`: must not be empty".into());
        }
        positive("duration", self.duration)?;
        if self.duration > 1e6 {
            return Err(format!("key `duration`: at most 1e6 s (got {})", self.duration));
        }
        let t = &self.timing;
        positive("timing.fps", t.fps)?;
        if t.fps > 10_000.0 {
            return Err(format!("key `timing.fps`: at most 10000 (got {})", t.fps));
        }
        non_negative("timing.latency", t.latency)?;
        positive("timing.inner_step", t.inner_step)?;
        if t.inner_step > 1.0 / t.fps {
            return Err(format!("key `timing.inner_step`: must not exceed the frame period 1/fps = {} s", 1.0 / t.fps));
        }
        let a = &self.arm;
        positive("arm.l1", a.l1)?;
        positive("arm.l2", a.l2)?;
        finite("arm.theta0[0]", a.theta0[0])?;
        finite("arm.theta0[1]", a.theta0[1])?;
        positive("arm.max_joint_speed", a.max_joint_speed)?;
        positive("arm.singular_threshold", a.singular_threshold)?;
        if a.singular_threshold >= 1.0 {
            return Err("key `arm.singular_threshold`: must be < 1 (it is a bound on |sin θ₂|)".into());
        }
        let c = &self.camera;
        positive("camera.f0", c.f0)?;
        positive("camera.z0", c.z0)?;
        positive("camera.alpha[0]", c.alpha[0])?;
        positive("camera.alpha[1]", c.alpha[1])?;
        for (k, v) in [("camera.width", c.width), ("camera.height", c.height)] {
            if !(16..=8192).contains(&v) {
                return Err(format!("key `{k}`: must be in 16..=8192 px (got {v})"));
            }
        }
        for (k, p) in [
            ("camera.centre", c.centre),
            ("camera.axis_world", c.axis_world),
            ("camera.initial_image", c.initial_image),
        ] {
            if let Some(p) = p {
                finite(&format!("{k}[0]"), p[0])?;
                finite(&format!("{k}[1]"), p[1])?;
            }
        }
        if c.axis_world.is_some() && c.initial_image.is_some() {
            return Err("camera: give `axis_world` or `initial_image`, not both".into());
        }
        finite("camera.psi.initial", c.psi.initial)?;
        let mut last_t = 0.0f64;
        let mut last_switch = 0usize;
        for (i, ev) in c.psi.events.iter().enumerate() {
            let key = format!("camera.psi.events[{i}]");
            match *ev {
                PsiEvent::Step { t, to } => {
                    non_negative(&format!("{key}.t"), t)?;
                    finite(&format!("{key}.to"), to)?;
                    if t < last_t {
                        return Err(format!("key `{key}.t`: events out of order ({t} < {last_t})"));
                    }
                    last_t = t;
                }
                PsiEvent::Ramp { t0, t1, to } => {
                    non_negative(&format!("{key}.t0"), t0)?;
                    finite(&format!("{key}.t1"), t1)?;
                    finite(&format!("{key}.to"), to)?;
                    if t1 <= t0 {
                        return Err(format!("key `{key}.t1`: must be > t0 ({t1} ≤ {t0})"));
                    }
                    if t0 < last_t {
                        return Err(format!("key `{key}.t0`: events out of order ({t0} < {last_t})"));
                    }
                    last_t = t1;
                }
                PsiEvent::AfterSwitch { switch, delay, to } => {
                    non_negative(&format!("{key}.delay"), delay)?;
                    finite(&format!("{key}.to"), to)?;
                    if switch == 0 {
                        return Err(format!("key `{key}.switch`: switches count from 1"));
                    }
                    if switch < last_switch {
                        return Err(format!("key `{key}.switch`: events out of order ({switch} < {last_switch})"));
                    }
                    last_switch = switch;
                }
            }
        }
        let r = &self.reference;
        if r.gamma.is_empty() {
            return Err("key `reference.gamma`: must not be empty (its length is the output dimension)".into());
        }
        for (i, g) in r.gamma.iter().enumerate() {
            positive(&format!("reference.gamma[{i}]"), *g)?;
        }
        non_negative("reference.radius", r.radius)?;
        finite("reference.omega", r.omega)?;
        finite("reference.amplitude", r.amplitude)?;
        match r.kind.as_str() {
            "circle" if r.gamma.len() != 2 => {
                return Err(format!("key `reference.gamma`: a circle needs l = 2 (got {} values)", r.gamma.len()));
            }
            "circle" | "sine" | "hold" => {}
            k => return Err(format!("key `reference.kind`: unknown '{k}' (circle, sine, hold)")),
        }
        let k = &self.controller;
        if k.kind != "smc" {
            return Err(format!("key `controller.kind`: unknown '{}' (smc)", k.kind));
        }
        positive("controller.c", k.c)?;
        positive("controller.c_d", k.c_d)?;
        non_negative("controller.delta", k.delta)?;
        non_negative("controller.epsilon", k.epsilon)?;
        let set = self.precompensators()?;
        if set.dim() != self.dim() {
            return Err(format!(
                "key `controller.precompensators`: matrices are {0}×{0} but the output dimension (length of reference.gamma) is {1}",
                set.dim(),
                self.dim()
            ));
        }
        if k.initial_q >= set.len() {
            return Err(format!("key `controller.initial_q`: {} but the set has {} matrices", k.initial_q, set.len()));
        }
        let m = &self.monitor;
        positive("monitor.lambda_m", m.lambda_m)?;
        positive("monitor.lambda_c", m.lambda_c)?;
        non_negative("monitor.offset", m.offset)?;
        positive("monitor.a0", m.a0)?;
        positive("monitor.a1", m.a1)?;
        non_negative("noise.measurement_px", self.noise.measurement_px)?;
        non_negative("noise.image_sigma", self.noise.image_sigma)?;
        if self.noise.image_sigma > 128.0 {
            return Err(format!("key `noise.image_sigma`: at most 128 grey levels (got {})", self.noise.image_sigma));
        }
        let tr = &self.tracker;
        if tr.window < 8 || tr.window > c.width.min(c.height) {
            return Err(format!(
                "key `tracker.window`: must be in 8..={} px, the frame's smaller side (got {})",
                c.width.min(c.height),
                tr.window
            ));
        }
        if !["cpu", "gpu", "auto"].contains(&tr.path.as_str()) {
            return Err(format!("key `tracker.path`: unknown '{}' (cpu, gpu, auto)", tr.path));
        }
        let p = &self.plant;
        let want_dim = match p.kind.as_str() {
            "visual-servo" => 2,
            "nonlinear-mimo" => {
                finite("plant.kp_rotation", p.kp_rotation)?;
                positive("plant.kp_scale[0]", p.kp_scale[0])?;
                positive("plant.kp_scale[1]", p.kp_scale[1])?;
                if p.eta0.len() != 2 {
                    return Err(format!("key `plant.eta0`: nonlinear-mimo has η ∈ ℝ² (got {} values)", p.eta0.len()));
                }
                2
            }
            "siso-unknown-sign" => {
                finite("plant.kp", p.kp)?;
                if p.kp == 0.0 {
                    return Err("key `plant.kp`: must not be 0 (det K_p ≠ 0, (A1))".into());
                }
                if p.eta0.len() != 1 {
                    return Err(format!("key `plant.eta0`: siso-unknown-sign has η ∈ ℝ (got {} values)", p.eta0.len()));
                }
                1
            }
            k => {
                return Err(format!(
                    "key `plant.kind`: unknown '{k}' (visual-servo, nonlinear-mimo, siso-unknown-sign)"
                ));
            }
        };
        if p.kind != "visual-servo" && p.y0.len() != want_dim {
            return Err(format!("key `plant.y0`: expected {want_dim} values (got {})", p.y0.len()));
        }
        for (i, v) in p.eta0.iter().chain(&p.y0).enumerate() {
            finite(&format!("plant initial state [{i}]"), *v)?;
        }
        if self.dim() != want_dim {
            return Err(format!(
                "key `reference.gamma`: the {} plant has l = {want_dim} outputs (got {} values)",
                p.kind,
                self.dim()
            ));
        }
        Ok(())
    }

    /// Output dimension l (length of `reference.gamma`).
    pub fn dim(&self) -> usize {
        self.reference.gamma.len()
    }

    /// The pre-compensator set, checked.
    pub fn precompensators(&self) -> Result<PreCompensators, String> {
        let key = "key `controller.precompensators`";
        match &self.controller.precompensators {
            PreCompSpec::Named(n) if n == "image-plane" => Ok(PreCompensators::image_plane()),
            PreCompSpec::Named(n) if n == "sign" => Ok(PreCompensators::sign()),
            PreCompSpec::Named(n) => {
                Err(format!("{key}: unknown set '{n}' (image-plane, sign, or a list of matrices)"))
            }
            PreCompSpec::Explicit(list) => {
                let mut mats = Vec::new();
                for (i, rows) in list.iter().enumerate() {
                    let n = rows.len();
                    if n == 0 || rows.iter().any(|r| r.len() != n) {
                        return Err(format!("{key}: S_{i} is not a square matrix"));
                    }
                    mats.push(DMatrix::from_fn(n, n, |r, c| rows[r][c]));
                }
                PreCompensators::new(mats).map_err(|m| format!("{key}: {m}"))
            }
        }
    }

    /// The arm.
    pub fn arm(&self) -> Arm {
        let a = &self.arm;
        Arm { l1: a.l1, l2: a.l2, max_joint_speed: a.max_joint_speed, singular_threshold: a.singular_threshold }
    }

    /// θ(0), rad.
    pub fn theta0(&self) -> Vector2<f64> {
        Vector2::from(self.arm.theta0)
    }

    /// The camera, with x_c derived from `initial_image` when that is given.
    pub fn camera(&self) -> Camera {
        let c = &self.camera;
        let mut cam = Camera {
            f0: c.f0,
            z0: c.z0,
            alpha: c.alpha,
            size: [c.width, c.height],
            centre: c.centre.map(Vector2::from).unwrap_or(Vector2::new(c.width as f64 / 2.0, c.height as f64 / 2.0)),
            axis_world: Vector2::zeros(),
        };
        let disc0 = self.arm().forward(self.theta0());
        cam.axis_world = match (c.axis_world, c.initial_image) {
            (Some(a), _) => Vector2::from(a),
            (None, Some(y)) => cam.axis_for(c.psi.initial, disc0, Vector2::from(y)),
            (None, None) => disc0,
        };
        cam
    }

    /// The ψ schedule.
    pub fn psi_schedule(&self) -> PsiSchedule {
        PsiSchedule { initial: self.camera.psi.initial, events: self.camera.psi.events.clone() }
    }

    /// The reference model (4) with its input.
    pub fn reference_model(&self) -> ReferenceModel {
        let r = &self.reference;
        let signal = match r.kind.as_str() {
            "circle" => ReferenceSignal::Circle { radius: r.radius, omega: r.omega },
            "sine" => ReferenceSignal::Sine { amplitude: r.amplitude, omega: r.omega },
            _ => ReferenceSignal::Hold,
        };
        ReferenceModel::new(DVector::from_vec(r.gamma.clone()), signal)
    }

    /// The paper's controller as configured (the scenario must have been validated).
    pub fn controller(&self) -> SmcMonitor {
        let k = &self.controller;
        let m = &self.monitor;
        SmcMonitor::new(
            self.reference_model(),
            Modulation { c: k.c, c_d: k.c_d, delta: k.delta },
            UnitVectorControl { epsilon: k.epsilon },
            self.precompensators().unwrap_or_else(|_| PreCompensators::image_plane()),
            MonitoringFunction::new(m.lambda_m, m.lambda_c, m.offset, m.a0, m.a1),
            k.initial_q,
        )
    }

    /// The visual servo (arm + camera), or one of the normal-form plants.
    pub fn is_visual_servo(&self) -> bool {
        self.plant.kind == "visual-servo"
    }

    /// A normal-form plant and the bounds its author gives the controller (None for the visual
    /// servo).
    pub fn normal_form_plant(&self) -> Option<(crate::plant::NormalForm, crate::plant::Bounds)> {
        let p = &self.plant;
        let two = |v: &[f64]| [v.first().copied().unwrap_or(0.0), v.get(1).copied().unwrap_or(0.0)];
        match p.kind.as_str() {
            "nonlinear-mimo" => Some(crate::plant::nonlinear_mimo(p.kp_rotation, p.kp_scale, two(&p.eta0), two(&p.y0))),
            "siso-unknown-sign" => Some(crate::plant::siso(
                p.kp,
                p.eta0.first().copied().unwrap_or(0.0),
                p.y0.first().copied().unwrap_or(0.0),
            )),
            _ => None,
        }
    }

    /// The plant loop's timing (normal-form plants).
    pub fn plant_loop(&self) -> crate::sim::PlantLoop {
        crate::sim::PlantLoop {
            period: 1.0 / self.timing.fps,
            latency: self.timing.latency,
            inner_step: self.timing.inner_step,
            duration: self.duration,
            noise_sigma: self.noise.measurement_px,
            seed: self.seed,
        }
    }

    /// The tracker's settings.
    pub fn tracker_config(&self) -> crate::tracker::TrackerConfig {
        crate::tracker::TrackerConfig {
            window: self.tracker.window,
            threshold: self.tracker.threshold,
            ..Default::default()
        }
    }

    /// The complete TOML of this scenario (what `scenario show` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_validate_and_round_trip_through_toml() {
        for (name, _) in builtins() {
            let sc = builtin(&name).unwrap();
            sc.validate().unwrap();
            let back = from_toml("x", &sc.to_toml()).unwrap();
            assert_eq!(back, sc, "{name}");
        }
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            ("duration = -1", "duration"),
            ("[timing]\nfps = 0", "timing.fps"),
            ("[controller]\nc = nan", "controller.c"),
            ("[monitor]\nlambda_m = inf", "monitor.lambda_m"),
            ("[arm]\nl1 = \"long\"", "arm.l1"),
            ("[arm]\nbogus = 1", "bogus"),
            ("[controller]\nprecompensators = []", "precompensators"),
            ("[controller]\nprecompensators = [[[1.0, 0.0]]]", "precompensators"),
            (
                "[[camera.psi.events]]\nkind = \"step\"\nt = 5\nto = 1\n[[camera.psi.events]]\nkind = \"step\"\nt = 2\nto = 0",
                "events[1]",
            ),
            ("[reference]\ngamma = [1.0, 0.0]", "reference.gamma[1]"),
            ("duration = = 3", "line 1"),
        ];
        for (text, want) in cases {
            let e = from_toml("f.toml", text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?} → {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }

    #[test]
    fn overrides_apply_and_are_validated() {
        let sc = load("paper", &["controller.c=3".into(), "camera.psi.initial=0.5".into()]).unwrap();
        assert_eq!(sc.controller.c, 3.0);
        assert_eq!(sc.camera.psi.initial, 0.5);
        assert!(load("paper", &["controller.c=-3".into()]).is_err());
        assert!(load("paper", &["nokey".into()]).is_err());
        assert!(load("nope", &[]).is_err());
    }
}
