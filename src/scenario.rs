//! Scenarios: everything a run needs (arm, camera and its ψ schedule, reference, controller,
//! monitor, timing, noise, duration, seed, plant) as a TOML document, validated on load, the
//! built-in scenarios, and the one conversion into the core's plain types ([`Scenario::model`]).
//!
//! Every section and key is optional in a file: what is left out takes the value of the `paper`
//! scenario's defaults. Sections with a `kind` (`plant`, `reference`, `controller`) are typed:
//! each kind has exactly its own keys, so a key that kind does not use is an unknown key, and
//! unknown keys are errors. Loading never panics: every failure is an [`Error::Input`] naming
//! the key (or file) and what is wrong.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Vector2};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::camera::{Camera, PsiEvent, PsiSchedule};
use crate::control::{
    Adaptive, Calibrated, Controller, EstimatedJacobian, JacobianEstimator, Modulation, MonitoringFunction,
    PreCompensators, ReferenceModel, ReferenceSignal, Refinement, SmcMonitor, SmcRefined, UnitVectorControl,
};
use crate::faults::Fault;
use crate::kinematics::Arm;
use crate::plant::{Flags, NormalForm, Observation, Plant, VisualServo};
use crate::sim::{FrameJitter, LatencyJitter, Timing};
use crate::tracker::TrackerConfig;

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
    pub timing: TimingSpec,
    /// The arm (visual servo).
    pub arm: ArmSpec,
    /// The camera and its ψ schedule (visual servo).
    pub camera: CameraSpec,
    /// The reference model (4).
    pub reference: ReferenceSpec,
    /// The controller and its constants.
    pub controller: ControllerSpec,
    /// The monitoring function's constants.
    pub monitor: MonitorSpec,
    /// Measurement and image noise.
    pub noise: NoiseSpec,
    /// The window tracker (rendered measurement).
    pub tracker: TrackerSpec,
    /// Which plant the loop drives.
    pub plant: PlantSpec,
    /// Faults in the loop (`[[faults]]`, rendered measurement): see [`crate::faults`].
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<Fault>,
}

/// `[timing]`: when frames are taken and commands act.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingSpec {
    /// Camera frame rate, frames/s (the paper: 30).
    pub fps: f64,
    /// Command latency L, s: the command computed from frame n acts from t_n + L.
    pub latency: f64,
    /// Fixed step of the integration between command changes, s.
    pub inner_step: f64,
}

/// `[arm]`: the planar two-link arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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

/// `[camera]`: the camera of (21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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

/// `[camera.psi]`: ψ(0) and its changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PsiSpec {
    /// ψ(0), rad.
    pub initial: f64,
    /// Changes of ψ, in time order.
    pub events: Vec<PsiEvent>,
}

/// `[reference]`: the reference model (4) and the trajectory it follows; `gamma` (γ of
/// A_m = −diag(γ)) gives the output dimension l.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", try_from = "toml::Table")]
pub enum ReferenceSpec {
    /// The paper's circle (24)–(25), l = 2.
    Circle(CircleRef),
    /// y(0) + A sin(ω t) in every component (any l).
    Sine(SineRef),
    /// y(0): regulation (any l).
    Hold(HoldRef),
}

/// `kind = "circle"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CircleRef {
    /// γ of A_m = −diag(γ) (4).
    pub gamma: [f64; 2],
    /// R, px.
    pub radius: f64,
    /// ω_r, rad/s.
    pub omega: f64,
}

/// `kind = "sine"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SineRef {
    /// γ of A_m = −diag(γ) (4); its length is l.
    pub gamma: Vec<f64>,
    /// A.
    pub amplitude: f64,
    /// ω, rad/s.
    pub omega: f64,
}

/// `kind = "hold"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HoldRef {
    /// γ of A_m = −diag(γ) (4); its length is l.
    pub gamma: Vec<f64>,
}

/// `[controller]`: which controller, with its constants. Every kind sees the same measurement,
/// latency and limits, and none sees the true K_p or ψ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", try_from = "toml::Table")]
pub enum ControllerSpec {
    /// The paper's unit vector control with the monitoring function (`[monitor]`).
    Smc(SmcSpec),
    /// The same unit vector control with S_q fixed at `initial_q`, no monitor (baseline).
    FixedS(SmcSpec),
    /// The paper's scheme with a refined law behind the monitor once K_p is estimated.
    SmcRefined(SmcRefinedSpec),
    /// The paper's calibrated law (23) with the nominal K̂_p (baseline).
    Calibrated(CalibratedSpec),
    /// A gradient adaptive law for K_p⁻¹ from the nominal camera (baseline).
    Adaptive(AdaptiveSpec),
    /// Model-free: Ĵ from probing, Broyden's update, u = Ĵ⁺ [ẏ_m + λ (y_m − y)] (baseline).
    Broyden(BroydenSpec),
    /// Model-free: Ĵ from probing, a Kalman filter on its entries, the same law (baseline).
    Kalman(KalmanSpec),
}

/// `kind = "adaptive"`: u = Θ̂ (ẏ_m − λ e), Θ̂(0) = K̂_p⁻¹, Θ̂̇ = −γ K̂_pᵀ e vᵀ / (1 + |v|²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveSpec {
    /// λ, 1/s.
    pub gain: f64,
    /// γ, the adaptation gain.
    pub gamma: f64,
    /// The nominal camera angle ψ̂, rad (K̂_p as for `calibrated`).
    pub psi_nominal: f64,
    /// An explicit nominal K̂_p (l×l rows); required for the normal-form plants.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kp_nominal: Option<Vec<Vec<f64>>>,
}

impl Default for AdaptiveSpec {
    fn default() -> Self {
        AdaptiveSpec { gain: 3.0, gamma: 2.0, psi_nominal: FRAC_PI_2, kp_nominal: None }
    }
}

/// `kind = "broyden"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BroydenSpec {
    /// λ, 1/s (a public implementation's 0.15 per step at 30 fps).
    pub gain: f64,
    /// α of the rank-one update.
    pub alpha: f64,
    /// Smallest commanded displacement that updates Ĵ, mm.
    pub min_step: f64,
    /// Largest condition number of Ĵ accepted.
    pub cond_cap: f64,
    /// Speed of the probing motions along each axis, mm/s.
    pub probe_speed: f64,
    /// Samples each probing motion lasts.
    pub probe_frames: usize,
}

impl Default for BroydenSpec {
    fn default() -> Self {
        BroydenSpec { gain: 4.5, alpha: 0.2, min_step: 1.0, cond_cap: 5e4, probe_speed: 100.0, probe_frames: 4 }
    }
}

/// `kind = "kalman"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KalmanSpec {
    /// λ, 1/s.
    pub gain: f64,
    /// Process noise of Ĵ's entries per sample, (px/mm)².
    pub q: f64,
    /// Measurement noise of Δy, px².
    pub r: f64,
    /// Initial covariance of the entries after probing, (px/mm)².
    pub p0: f64,
    /// Speed of the probing motions along each axis, mm/s.
    pub probe_speed: f64,
    /// Samples each probing motion lasts.
    pub probe_frames: usize,
}

impl Default for KalmanSpec {
    fn default() -> Self {
        KalmanSpec { gain: 4.5, q: 1e-4, r: 2.0, p0: 0.1, probe_speed: 100.0, probe_frames: 4 }
    }
}

/// `kind = "calibrated"`: u = K̂_p⁻¹ [ẏ_m + k (y_m − y)] (23).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibratedSpec {
    /// k of K = k I, 1/s.
    pub gain: f64,
    /// The nominal camera angle ψ̂, rad: K̂_p is the camera model (21) with the scenario's
    /// intrinsics at ψ̂ (visual servo).
    pub psi_nominal: f64,
    /// An explicit nominal K̂_p (l×l rows); required for the normal-form plants, which have no
    /// camera model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kp_nominal: Option<Vec<Vec<f64>>>,
}

impl Default for CalibratedSpec {
    /// k = 3/s; ψ̂ = π/2, the paper's nominal orientation (for which S₀ is right).
    fn default() -> Self {
        CalibratedSpec { gain: 3.0, psi_nominal: FRAC_PI_2, kp_nominal: None }
    }
}

/// `kind = "smc"`: the unit vector control (12) and its modulation (8)/(10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmcSpec {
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
    /// `"image-plane"`, `"sign"`, or an explicit list of l×l matrices (rows).
    pub precompensators: PreCompSpec,
}

/// `kind = "smc-refined"`: `smc`'s keys (the same unit vector control, modulation and
/// pre-compensators, with `[monitor]`), and the refinement's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmcRefinedSpec {
    /// c ≥ |K_p⁻¹| of (A1), mm/px.
    pub c: f64,
    /// c_d of (10).
    pub c_d: f64,
    /// δ of (10), mm/s.
    pub delta: f64,
    /// Boundary layer ε of the unit vector control, px.
    pub epsilon: f64,
    /// Index of the first pre-compensator.
    pub initial_q: usize,
    /// The pre-compensator set, as for `smc`.
    pub precompensators: PreCompSpec,
    /// Seconds of data since the last switch or fallback before K̂_p is used.
    pub settle: f64,
    /// Time constant of the estimator's forgetting, s (`inf`: none).
    pub memory: f64,
    /// λ of the refined law, 1/s.
    pub gain: f64,
    /// κ: the refined law acts while |e| < κ φ_m.
    pub fallback: f64,
    /// Largest condition number of the regressor's Gram matrix.
    pub max_cond: f64,
    /// Smallest variance of the commanded displacement in its least spread direction, mm².
    pub min_excitation: f64,
    /// Fit and feed forward a drift of the image beside K_p.
    pub drift: bool,
}

impl Default for SmcRefinedSpec {
    fn default() -> Self {
        let s = SmcSpec::default();
        let r = Refinement::default();
        SmcRefinedSpec {
            c: s.c,
            c_d: s.c_d,
            delta: s.delta,
            epsilon: s.epsilon,
            initial_q: s.initial_q,
            precompensators: s.precompensators,
            settle: r.settle,
            memory: r.memory,
            gain: r.gain,
            fallback: r.fallback,
            max_cond: r.max_cond,
            min_excitation: r.min_excitation,
            drift: r.drift,
        }
    }
}

impl SmcRefinedSpec {
    /// The unit vector control's part, as `smc` takes it.
    pub fn smc(&self) -> SmcSpec {
        SmcSpec {
            c: self.c,
            c_d: self.c_d,
            delta: self.delta,
            epsilon: self.epsilon,
            initial_q: self.initial_q,
            precompensators: self.precompensators.clone(),
        }
    }

    /// The refinement's part.
    pub fn refinement(&self) -> Refinement {
        Refinement {
            settle: self.settle,
            memory: self.memory,
            gain: self.gain,
            fallback: self.fallback,
            max_cond: self.max_cond,
            min_excitation: self.min_excitation,
            drift: self.drift,
        }
    }
}

/// The pre-compensator set: a named one or explicit matrices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, try_from = "toml::Value")]
pub enum PreCompSpec {
    /// A named set.
    Named(PreCompSet),
    /// A list of l×l matrices, each a list of rows.
    Explicit(Vec<Vec<Vec<f64>>>),
}

/// The named pre-compensator sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PreCompSet {
    /// S_q = R(θ_q), θ_q = −π/2, 0, π/2, π (the paper's, l = 2).
    ImagePlane,
    /// S = −1, +1 (l = 1).
    Sign,
}

/// `[monitor]`: the monitoring function (13)–(15).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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

/// `[noise]`: measurement and image noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    /// σ of Gaussian noise added to the ideal measurement, px per coordinate.
    pub measurement_px: f64,
    /// σ of per-pixel image noise for rendered measurement, grey levels.
    pub image_sigma: f64,
}

/// `[tracker]`: the window tracker (rendered measurement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerSpec {
    /// Window side N, px (the paper: 100).
    pub window: u32,
    /// Redness threshold τ, grey levels.
    pub threshold: u8,
    /// Where the window's moments are computed.
    pub path: TrackerPathChoice,
}

/// `tracker.path` (and `--tracker`): where the window's moments are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrackerPathChoice {
    /// Read the window back and sum on the CPU.
    Cpu,
    /// Compute shader on the frame texture.
    Gpu,
    /// The faster for the adapter (the CPU path on software adapters).
    Auto,
}

impl std::str::FromStr for TrackerPathChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(TrackerPathChoice::Cpu),
            "gpu" => Ok(TrackerPathChoice::Gpu),
            "auto" => Ok(TrackerPathChoice::Auto),
            _ => Err(format!("unknown '{s}' (cpu, gpu, auto)")),
        }
    }
}

/// `[plant]`: which plant the loop drives. `visual-servo` (the arm seen by the camera) uses the
/// `arm`, `camera` and `tracker` sections; the normal-form plants (see [`crate::plant`]) have
/// their keys here, and the loop samples y at `timing.fps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", try_from = "toml::Table")]
pub enum PlantSpec {
    /// The arm seen by the camera (no keys here).
    VisualServo(VisualServoSpec),
    /// [`crate::plant::nonlinear_mimo`].
    NonlinearMimo(NonlinearMimoSpec),
    /// [`crate::plant::siso`].
    SisoUnknownSign(SisoSpec),
}

/// `kind = "visual-servo"`: no keys of its own.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct VisualServoSpec {}

/// `kind = "nonlinear-mimo"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NonlinearMimoSpec {
    /// K_p = diag(kp_scale) R(kp_rotation): the rotation, rad.
    pub kp_rotation: f64,
    /// The scaling (s₁, s₂) of K_p.
    pub kp_scale: [f64; 2],
    /// η(0).
    pub eta0: [f64; 2],
    /// y(0).
    pub y0: [f64; 2],
}

/// `kind = "siso-unknown-sign"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SisoSpec {
    /// The high-frequency gain k_p (its sign is unknown to the controller).
    pub kp: f64,
    /// η(0).
    pub eta0: [f64; 1],
    /// y(0).
    pub y0: [f64; 1],
}

impl Default for TimingSpec {
    fn default() -> Self {
        TimingSpec { fps: 30.0, latency: 0.035, inner_step: 0.001 }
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
        ReferenceSpec::Circle(CircleRef::default())
    }
}

impl Default for CircleRef {
    fn default() -> Self {
        CircleRef { gamma: [1.0, 1.0], radius: 40.0, omega: PI / 5.0 }
    }
}

impl Default for SineRef {
    fn default() -> Self {
        SineRef { gamma: vec![1.0, 1.0], amplitude: 1.0, omega: 1.0 }
    }
}

impl Default for HoldRef {
    fn default() -> Self {
        HoldRef { gamma: vec![1.0, 1.0] }
    }
}

impl Default for ControllerSpec {
    fn default() -> Self {
        ControllerSpec::Smc(SmcSpec::default())
    }
}

impl Default for SmcSpec {
    fn default() -> Self {
        let m = Modulation::default();
        SmcSpec {
            c: m.c,
            c_d: m.c_d,
            delta: m.delta,
            epsilon: 0.0,
            initial_q: 0,
            precompensators: PreCompSpec::Named(PreCompSet::ImagePlane),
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

impl Default for TrackerSpec {
    fn default() -> Self {
        let t = TrackerConfig::default();
        TrackerSpec { window: t.window, threshold: t.threshold, path: TrackerPathChoice::Auto }
    }
}

impl Default for PlantSpec {
    fn default() -> Self {
        PlantSpec::VisualServo(VisualServoSpec {})
    }
}

/// The built-in `nonlinear-mimo` plant's values.
impl Default for NonlinearMimoSpec {
    fn default() -> Self {
        NonlinearMimoSpec { kp_rotation: -2.2, kp_scale: [1.0, 0.5], eta0: [2.0, -1.0], y0: [0.5, -0.3] }
    }
}

/// The built-in `siso-unknown-sign` plant's values.
impl Default for SisoSpec {
    fn default() -> Self {
        SisoSpec { kp: 2.0, eta0: [0.5], y0: [0.2] }
    }
}

impl Default for Scenario {
    fn default() -> Self {
        paper()
    }
}

// ---- kinded sections: `kind` picks the variant, the other keys are that variant's ----------

/// Deserialize one section's table (without its `kind`) into `T`. The message of an error
/// starts with the key inside the section in backticks, which [`from_table`] joins to the
/// section's path.
fn section<T: DeserializeOwned>(t: toml::Table) -> Result<T, String> {
    serde_path_to_error::deserialize(toml::Value::Table(t)).map_err(|e| {
        let path = e.path().to_string();
        let inner = first_line(&e.into_inner().to_string());
        if path == "." || path.is_empty() { inner } else { format!("`{path}`: {inner}") }
    })
}

/// Remove and return `kind` (None when absent); an error unless it is one of `kinds`.
fn take_kind(t: &mut toml::Table, kinds: &[&str]) -> Result<Option<String>, String> {
    match t.remove("kind") {
        None => Ok(None),
        Some(toml::Value::String(k)) if kinds.contains(&k.as_str()) => Ok(Some(k)),
        Some(toml::Value::String(k)) => Err(format!("`kind`: unknown '{k}' ({})", kinds.join(", "))),
        Some(v) => Err(format!("`kind`: expected a string, got {}", v.type_str())),
    }
}

impl TryFrom<toml::Table> for PlantSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind = take_kind(&mut t, &["visual-servo", "nonlinear-mimo", "siso-unknown-sign"])?;
        Ok(match kind.as_deref().unwrap_or("visual-servo") {
            "nonlinear-mimo" => PlantSpec::NonlinearMimo(section(t)?),
            "siso-unknown-sign" => PlantSpec::SisoUnknownSign(section(t)?),
            _ => PlantSpec::VisualServo(section(t)?),
        })
    }
}

impl TryFrom<toml::Table> for ReferenceSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind = take_kind(&mut t, &["circle", "sine", "hold"])?;
        Ok(match kind.as_deref().unwrap_or("circle") {
            "sine" => ReferenceSpec::Sine(section(t)?),
            "hold" => ReferenceSpec::Hold(section(t)?),
            _ => ReferenceSpec::Circle(section(t)?),
        })
    }
}

impl TryFrom<toml::Table> for ControllerSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind =
            take_kind(&mut t, &["smc", "fixed-s", "smc-refined", "calibrated", "adaptive", "broyden", "kalman"])?;
        Ok(match kind.as_deref().unwrap_or("smc") {
            "fixed-s" => ControllerSpec::FixedS(section(t)?),
            "smc-refined" => ControllerSpec::SmcRefined(section(t)?),
            "calibrated" => ControllerSpec::Calibrated(section(t)?),
            "adaptive" => ControllerSpec::Adaptive(section(t)?),
            "broyden" => ControllerSpec::Broyden(section(t)?),
            "kalman" => ControllerSpec::Kalman(section(t)?),
            _ => ControllerSpec::Smc(section(t)?),
        })
    }
}

impl TryFrom<toml::Value> for PreCompSpec {
    type Error = String;
    fn try_from(v: toml::Value) -> Result<Self, String> {
        match v {
            toml::Value::String(s) => match s.as_str() {
                "image-plane" => Ok(PreCompSpec::Named(PreCompSet::ImagePlane)),
                "sign" => Ok(PreCompSpec::Named(PreCompSet::Sign)),
                _ => Err(format!("unknown set '{s}' (image-plane, sign, or a list of matrices)")),
            },
            toml::Value::Array(_) => v
                .try_into::<Vec<Vec<Vec<f64>>>>()
                .map(PreCompSpec::Explicit)
                .map_err(|e| format!("a list of matrices (lists of rows of numbers): {}", first_line(&e.to_string()))),
            other => Err(format!("expected a set name or a list of matrices, got {}", other.type_str())),
        }
    }
}

impl ReferenceSpec {
    /// γ of A_m = −diag(γ); its length is the output dimension l.
    pub fn gamma(&self) -> &[f64] {
        match self {
            ReferenceSpec::Circle(c) => &c.gamma,
            ReferenceSpec::Sine(s) => &s.gamma,
            ReferenceSpec::Hold(h) => &h.gamma,
        }
    }
}

impl PlantSpec {
    /// The kind, as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            PlantSpec::VisualServo(_) => "visual-servo",
            PlantSpec::NonlinearMimo(_) => "nonlinear-mimo",
            PlantSpec::SisoUnknownSign(_) => "siso-unknown-sign",
        }
    }

    /// The plant's output dimension l.
    pub fn dim(&self) -> usize {
        match self {
            PlantSpec::VisualServo(_) | PlantSpec::NonlinearMimo(_) => 2,
            PlantSpec::SisoUnknownSign(_) => 1,
        }
    }
}

// ---- built-ins ----------------------------------------------------------------------------

/// The built-in `paper` scenario: DESIGN.md, "The paper's experiment".
fn paper() -> Scenario {
    Scenario {
        name: "paper".into(),
        description: "The paper's experiment: ψ = π against a nominal π/2, ψ steps to π/2 after the 2nd switch; expect S0→S1→S2→S3→S0".into(),
        duration: 40.0,
        seed: 1,
        timing: TimingSpec::default(),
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
        faults: Vec::new(),
    }
}

/// The built-in `faults` scenario: the paper's experiment with a mix of faults after the
/// monitor has settled (the last switch is at about 3.9 s): a full occlusion for 0.5 s, a
/// half occlusion for 1 s, 20 % of the frames dropped for 4 s, a red distractor crossing
/// below the disc through the tracking window, and the light dimmed to 60 % for 2 s.
fn faults() -> Scenario {
    Scenario {
        name: "faults".into(),
        description: "The paper's run with faults: occlusions, dropped frames, a red distractor, dim light".into(),
        faults: vec![
            Fault::Occlusion { t0: 12.0, t1: 12.5, fraction: 1.0, rect: None },
            Fault::Occlusion { t0: 16.0, t1: 17.0, fraction: 0.5, rect: None },
            Fault::Drop { t0: 20.0, t1: Some(24.0), probability: 0.2 },
            Fault::Distractor {
                t0: 26.0,
                t1: 30.0,
                image_px: [250.0, 300.0],
                radius: 10.0,
                velocity: [60.0, 0.0],
                colour: [220, 30, 30],
            },
            Fault::Illumination { t0: 33.0, t1: 35.0, gain: 0.6, offset: 0.0, ramp: 0.5 },
        ],
        ..paper()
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
        timing: TimingSpec { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec::Circle(CircleRef { gamma: [1.0, 1.0], radius: 1.0, omega: 1.0 }),
        controller: ControllerSpec::Smc(SmcSpec { c: 3.0, c_d: 4.0, delta: 0.5, ..SmcSpec::default() }),
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.15, a0: 1.0, a1: 1.0 },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0 },
        plant: PlantSpec::NonlinearMimo(NonlinearMimoSpec::default()),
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
        timing: TimingSpec { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec::Sine(SineRef { gamma: vec![1.0], amplitude: 1.0, omega: 1.0 }),
        controller: ControllerSpec::Smc(SmcSpec {
            c: 1.0,
            c_d: 1.5,
            delta: 0.5,
            precompensators: PreCompSpec::Named(PreCompSet::Sign),
            ..SmcSpec::default()
        }),
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.05, a0: 1.0, a1: 1.0 },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0 },
        plant: PlantSpec::SisoUnknownSign(SisoSpec::default()),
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
    ("faults", faults),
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

// ---- loading ------------------------------------------------------------------------------

/// Load a scenario by built-in name or file path (a path is anything with a `/` or a `.toml`
/// suffix, or an existing file), apply `KEY=VALUE` overrides, and validate.
pub fn load(spec: &str, overrides: &[String]) -> Result<Scenario, Error> {
    let base = Base::read(spec)?;
    base.with(overrides)
}

/// A scenario's TOML tree before overrides: read once, then [`Base::with`] each set of
/// overrides (what a sweep does for each of its runs).
#[derive(Debug, Clone, PartialEq)]
pub struct Base {
    origin: String,
    table: toml::Table,
}

impl Base {
    /// A built-in name or a file (see [`load`]).
    pub fn read(spec: &str) -> Result<Self, Error> {
        if spec.ends_with(".toml") || spec.contains('/') || Path::new(spec).is_file() {
            let text = std::fs::read_to_string(spec)
                .map_err(|e| Error::Input(format!("scenario file {spec}: {}", crate::io_reason(&e))))?;
            let table: toml::Table = toml::from_str(&text).map_err(|e| toml_error(spec, &text, &e))?;
            Ok(Base { origin: spec.to_string(), table })
        } else {
            let sc = builtin(spec)?;
            let table = toml::Table::try_from(&sc).map_err(|e| Error::Input(format!("scenario {spec}: {e}")))?;
            Ok(Base { origin: format!("scenario {spec}"), table })
        }
    }

    /// The scenario with `KEY=VALUE` overrides applied, validated.
    pub fn with(&self, overrides: &[String]) -> Result<Scenario, Error> {
        from_table(&self.origin, self.table.clone(), overrides)
    }
}

/// Parse TOML text as a scenario (for tests and library users).
pub fn from_toml(origin: &str, text: &str) -> Result<Scenario, Error> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, &e))?;
    from_table(origin, table, &[])
}

fn first_line(s: &str) -> String {
    s.lines().next().unwrap_or("").trim().to_string()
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
        let inner = first_line(&e.into_inner().to_string());
        // A kinded section's message starts with the key inside the section: join the paths.
        let (path, inner) = match inner.strip_prefix('`').and_then(|r| r.split_once("`: ")) {
            Some((key, rest)) if path != "." && !path.is_empty() => (format!("{path}.{key}"), rest.to_string()),
            _ => (path, inner),
        };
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
/// A list is indexed by a number: `faults.0.t1=2.5`, `faults.0.image_px.1=237` (the entry must
/// exist).
/// Setting a section's `kind` to another kind starts that section afresh (the old kind's keys
/// would not belong to the new one); later `--set`s fill it in.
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
    // Walk to the parent of the last part: table keys, and after a list of tables an index
    // into it (`faults.1.t1`).
    let mut cur = table;
    let mut i = 0;
    while i + 1 < parts.len() {
        let p = parts[i];
        let entry = cur.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Array(a) => {
                let n = a.len();
                if i + 2 >= parts.len() {
                    // The last part indexes a list of values: `faults.0.image_px.1=237`.
                    let at = parts[i + 1].parse::<usize>().ok().filter(|&k| k < n).ok_or_else(|| {
                        Error::Input(format!("--set {o}: `{p}` has {n} entries: give an index below {n}"))
                    })?;
                    if a[at].is_table() {
                        return Err(Error::Input(format!("--set {o}: `{p}.{at}` is a table: set one of its keys")));
                    }
                    a[at] = value;
                    return Ok(());
                }
                let at = parts[i + 1].parse::<usize>().map_err(|_| {
                    Error::Input(format!("--set {o}: `{p}` is a list: give an index below {n} after it"))
                })?;
                i += 1;
                let t = a
                    .get_mut(at)
                    .ok_or_else(|| Error::Input(format!("--set {o}: `{p}` has {n} entries, there is no entry {at}")))?;
                t.as_table_mut().ok_or_else(|| Error::Input(format!("--set {o}: `{p}.{at}` is not a table")))?
            }
            v => v.as_table_mut().ok_or_else(|| Error::Input(format!("--set {o}: `{p}` is not a table")))?,
        };
        i += 1;
    }
    let last = parts[parts.len() - 1];
    if last == "kind" && parts.len() > 1 && cur.get("kind") != Some(&value) {
        cur.clear();
    }
    cur.insert(last.to_string(), value);
    Ok(())
}

// ---- validation ---------------------------------------------------------------------------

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
fn probing(speed: f64, frames: usize) -> Result<(), String> {
    positive("controller.probe_speed", speed)?;
    if frames == 0 {
        return Err("key `controller.probe_frames`: must be ≥ 1".into());
    }
    Ok(())
}
fn all_finite(key: &str, vs: &[f64]) -> Result<(), String> {
    vs.iter().enumerate().try_for_each(|(i, v)| finite(&format!("{key}[{i}]"), *v))
}

impl Scenario {
    /// Check every value; the message names the key and what is wrong. A scenario that passes
    /// converts into the core's types ([`Scenario::model`]) without error.
    pub fn validate(&self) -> Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("key `name`: must not be empty".into());
        }
        positive("duration", self.duration)?;
        if self.duration > 1e6 {
            return Err(format!("key `duration`: at most 1e6 s (got {})", self.duration));
        }
        self.validate_timing()?;
        self.validate_arm_and_camera()?;
        for (i, f) in self.faults.iter().enumerate() {
            f.validate(&format!("faults[{i}]"))?;
        }
        for kind in ["latency-jitter", "frame-jitter"] {
            if self.faults.iter().filter(|f| f.kind() == kind).count() > 1 {
                return Err(format!("key `faults`: at most one `{kind}`"));
            }
        }
        if !self.faults.is_empty() && !matches!(self.plant, PlantSpec::VisualServo(_)) {
            return Err("key `faults`: faults act on the camera's images (plant.kind = \"visual-servo\")".into());
        }
        self.validate_reference()?;
        self.validate_controller()?;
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
        crate::tracker::check_window(self.tracker.window, Some((self.camera.width, self.camera.height)))
            .map_err(|m| format!("key `tracker.window`: {m}"))?;
        self.validate_plant()
    }

    fn validate_timing(&self) -> Result<(), String> {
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
        Ok(())
    }

    fn validate_arm_and_camera(&self) -> Result<(), String> {
        let a = &self.arm;
        positive("arm.l1", a.l1)?;
        positive("arm.l2", a.l2)?;
        all_finite("arm.theta0", &a.theta0)?;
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
                all_finite(k, &p)?;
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
        Ok(())
    }

    fn validate_reference(&self) -> Result<(), String> {
        let gamma = self.reference.gamma();
        if gamma.is_empty() {
            return Err("key `reference.gamma`: must not be empty (its length is the output dimension)".into());
        }
        for (i, g) in gamma.iter().enumerate() {
            positive(&format!("reference.gamma[{i}]"), *g)?;
        }
        match &self.reference {
            ReferenceSpec::Circle(c) => {
                non_negative("reference.radius", c.radius)?;
                finite("reference.omega", c.omega)
            }
            ReferenceSpec::Sine(s) => {
                finite("reference.amplitude", s.amplitude)?;
                finite("reference.omega", s.omega)
            }
            ReferenceSpec::Hold(_) => Ok(()),
        }
    }

    fn validate_controller(&self) -> Result<(), String> {
        let k = match &self.controller {
            ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => k.clone(),
            ControllerSpec::SmcRefined(r) => {
                positive("controller.settle", r.settle)?;
                if r.memory.is_nan() || r.memory <= 0.0 {
                    return Err(format!("key `controller.memory`: must be > 0 s or inf (got {})", r.memory));
                }
                positive("controller.gain", r.gain)?;
                if !(r.fallback > 0.0 && r.fallback < 1.0) {
                    return Err(format!("key `controller.fallback`: must be in (0, 1) (got {})", r.fallback));
                }
                if !(r.max_cond.is_finite() && r.max_cond >= 1.0) {
                    return Err(format!("key `controller.max_cond`: must be ≥ 1 (got {})", r.max_cond));
                }
                non_negative("controller.min_excitation", r.min_excitation)?;
                r.smc()
            }
            ControllerSpec::Calibrated(c) => {
                positive("controller.gain", c.gain)?;
                finite("controller.psi_nominal", c.psi_nominal)?;
                return self.kp_nominal().map(|_| ());
            }
            ControllerSpec::Adaptive(a) => {
                positive("controller.gain", a.gain)?;
                positive("controller.gamma", a.gamma)?;
                finite("controller.psi_nominal", a.psi_nominal)?;
                return self.kp_nominal().map(|_| ());
            }
            ControllerSpec::Broyden(b) => {
                positive("controller.gain", b.gain)?;
                positive("controller.alpha", b.alpha)?;
                non_negative("controller.min_step", b.min_step)?;
                positive("controller.cond_cap", b.cond_cap)?;
                return probing(b.probe_speed, b.probe_frames);
            }
            ControllerSpec::Kalman(k) => {
                positive("controller.gain", k.gain)?;
                non_negative("controller.q", k.q)?;
                positive("controller.r", k.r)?;
                positive("controller.p0", k.p0)?;
                return probing(k.probe_speed, k.probe_frames);
            }
        };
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
        Ok(())
    }

    fn validate_plant(&self) -> Result<(), String> {
        match &self.plant {
            PlantSpec::VisualServo(_) => {}
            PlantSpec::NonlinearMimo(p) => {
                finite("plant.kp_rotation", p.kp_rotation)?;
                positive("plant.kp_scale[0]", p.kp_scale[0])?;
                positive("plant.kp_scale[1]", p.kp_scale[1])?;
                all_finite("plant.eta0", &p.eta0)?;
                all_finite("plant.y0", &p.y0)?;
            }
            PlantSpec::SisoUnknownSign(p) => {
                finite("plant.kp", p.kp)?;
                if p.kp == 0.0 {
                    return Err("key `plant.kp`: must not be 0 (det K_p ≠ 0, (A1))".into());
                }
                all_finite("plant.eta0", &p.eta0)?;
                all_finite("plant.y0", &p.y0)?;
            }
        }
        let want = self.plant.dim();
        if self.dim() != want {
            return Err(format!(
                "key `reference.gamma`: the {} plant has l = {want} outputs (got {} values)",
                self.plant.kind(),
                self.dim()
            ));
        }
        Ok(())
    }

    /// Output dimension l (length of `reference.gamma`).
    pub fn dim(&self) -> usize {
        self.reference.gamma().len()
    }

    /// Whole frames of command latency, floor(L · fps): what a model-free estimator assumes to
    /// pair each Δy with the command that moved it (the controller knows its own delay).
    pub fn delay_frames(&self) -> usize {
        (self.timing.latency * self.timing.fps + 1e-9).floor() as usize
    }

    /// The nominal K̂_p of the `calibrated` controller, checked.
    pub fn kp_nominal(&self) -> Result<DMatrix<f64>, String> {
        let key = "key `controller.kp_nominal`";
        let (kp_nominal, psi_nominal) = match &self.controller {
            ControllerSpec::Calibrated(c) => (&c.kp_nominal, c.psi_nominal),
            ControllerSpec::Adaptive(a) => (&a.kp_nominal, a.psi_nominal),
            _ => return Err("key `controller.kind`: only `calibrated` and `adaptive` have a nominal K̂_p".into()),
        };
        let m = match (kp_nominal, &self.plant) {
            (Some(rows), _) => {
                let n = rows.len();
                if n == 0 || rows.iter().any(|r| r.len() != n) {
                    return Err(format!("{key}: not a square matrix"));
                }
                DMatrix::from_fn(n, n, |r, k| rows[r][k])
            }
            (None, PlantSpec::VisualServo(_)) => {
                let kp = self.camera().kp(psi_nominal);
                DMatrix::from_iterator(2, 2, kp.iter().copied())
            }
            (None, p) => return Err(format!("{key}: the {} plant has no camera model: give K̂_p", p.kind())),
        };
        if m.iter().any(|v| !v.is_finite()) {
            return Err(format!("{key}: must be finite"));
        }
        if m.nrows() != self.dim() {
            return Err(format!("{key}: {0}×{0} but the output dimension is {1}", m.nrows(), self.dim()));
        }
        if m.determinant().abs() < 1e-12 {
            return Err(format!("{key}: singular"));
        }
        Ok(m)
    }

    /// The pre-compensator set, checked.
    pub fn precompensators(&self) -> Result<PreCompensators, String> {
        let key = "key `controller.precompensators`";
        let spec = match &self.controller {
            ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => &k.precompensators,
            ControllerSpec::SmcRefined(r) => &r.precompensators,
            _ => {
                return Err(
                    "key `controller.kind`: only `smc`, `fixed-s` and `smc-refined` have pre-compensators".into()
                );
            }
        };
        match spec {
            PreCompSpec::Named(PreCompSet::ImagePlane) => Ok(PreCompensators::image_plane()),
            PreCompSpec::Named(PreCompSet::Sign) => Ok(PreCompensators::sign()),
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

    // ---- the one conversion into the core's types ---------------------------------------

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
            // Neither given: the optical axis passes through the disc at t = 0.
            (None, None) => disc0,
        };
        cam
    }

    /// The visual servo: arm, camera and ψ schedule (whatever `plant.kind` says; the rendered
    /// sensor and `render` use it to draw the scene).
    pub fn visual_servo(&self) -> VisualServo {
        VisualServo {
            arm: self.arm(),
            camera: self.camera(),
            psi: PsiSchedule { initial: self.camera.psi.initial, events: self.camera.psi.events.clone() },
            theta0: self.theta0(),
        }
    }

    /// The loop's timing.
    pub fn timing(&self) -> Timing {
        Timing {
            fps: self.timing.fps,
            latency: self.timing.latency,
            inner_step: self.timing.inner_step,
            duration: self.duration,
            jitter: self.faults.iter().find_map(|f| match *f {
                Fault::LatencyJitter { t0, t1, sigma } => {
                    Some(LatencyJitter { sigma, t0, t1: t1.unwrap_or(f64::INFINITY), seed: self.seed })
                }
                _ => None,
            }),
            frame_jitter: self.faults.iter().find_map(|f| match *f {
                Fault::FrameJitter { t0, t1, sigma } => {
                    Some(FrameJitter { sigma, t0, t1: t1.unwrap_or(f64::INFINITY), seed: self.seed })
                }
                _ => None,
            }),
        }
    }

    /// The tracker's settings.
    pub fn tracker_config(&self) -> TrackerConfig {
        TrackerConfig { window: self.tracker.window, threshold: self.tracker.threshold, ..Default::default() }
    }

    /// The reference model (4) of `[reference]`, not started (what every controller, and an
    /// agent's observation of y_m, begins from).
    pub fn reference_model(&self) -> ReferenceModel {
        let r = &self.reference;
        let signal = match r {
            ReferenceSpec::Circle(c) => ReferenceSignal::Circle { radius: c.radius, omega: c.omega },
            ReferenceSpec::Sine(s) => ReferenceSignal::Sine { amplitude: s.amplitude, omega: s.omega },
            ReferenceSpec::Hold(_) => ReferenceSignal::Hold,
        };
        ReferenceModel::new(DVector::from_row_slice(r.gamma()), signal)
    }

    /// Everything a run needs, as the core's plain types. The one conversion from a scenario:
    /// it validates first, so nothing is defaulted silently.
    pub fn model(&self) -> Result<Model, Error> {
        self.validate().map_err(|m| Error::Input(format!("scenario {}: {m}", self.name)))?;
        let reference = self.reference_model();
        let (plant, bounds) = match &self.plant {
            PlantSpec::VisualServo(_) => (PlantModel::VisualServo(self.visual_servo()), None),
            PlantSpec::NonlinearMimo(p) => {
                let (plant, bounds) = crate::plant::nonlinear_mimo(p.kp_rotation, p.kp_scale, p.eta0, p.y0);
                (PlantModel::NormalForm(plant), Some(bounds))
            }
            PlantSpec::SisoUnknownSign(p) => {
                let (plant, bounds) = crate::plant::siso(p.kp, p.eta0[0], p.y0[0]);
                (PlantModel::NormalForm(plant), Some(bounds))
            }
        };
        let controller: Box<dyn Controller + Send> =
            match &self.controller {
                ControllerSpec::SmcRefined(r) => {
                    let smc = self.smc_monitor(&r.smc(), reference, bounds)?;
                    let t = &self.timing;
                    Box::new(SmcRefined::new(smc, r.refinement(), 1.0 / t.fps, t.latency))
                }
                ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => {
                    let c = self.smc_monitor(k, reference, bounds)?;
                    match self.controller {
                        ControllerSpec::FixedS(_) => Box::new(c.without_switching()),
                        _ => Box::new(c),
                    }
                }
                ControllerSpec::Adaptive(a) => {
                    let kp = self.kp_nominal().map_err(Error::Input)?;
                    Box::new(Adaptive::new(reference, a.gain, a.gamma, &kp).ok_or_else(|| {
                        Error::Input("key `controller.kp_nominal`: singular or of the wrong size".into())
                    })?)
                }
                ControllerSpec::Broyden(b) => Box::new(EstimatedJacobian::new(
                    reference,
                    b.gain,
                    JacobianEstimator::Broyden { alpha: b.alpha, min_step: b.min_step, cond_cap: b.cond_cap },
                    b.probe_speed,
                    b.probe_frames,
                    1.0 / self.timing.fps,
                    self.delay_frames(),
                )),
                ControllerSpec::Kalman(k) => Box::new(EstimatedJacobian::new(
                    reference,
                    k.gain,
                    JacobianEstimator::Kalman { q: k.q, r: k.r, p0: k.p0 },
                    k.probe_speed,
                    k.probe_frames,
                    1.0 / self.timing.fps,
                    self.delay_frames(),
                )),
                ControllerSpec::Calibrated(k) => {
                    let kp = self.kp_nominal().map_err(Error::Input)?;
                    Box::new(Calibrated::new(reference, k.gain, &kp).ok_or_else(|| {
                        Error::Input("key `controller.kp_nominal`: singular or of the wrong size".into())
                    })?)
                }
            };
        Ok(Model {
            timing: self.timing(),
            plant,
            controller,
            measurement_sigma: self.noise.measurement_px,
            seed: self.seed,
        })
    }

    /// The paper's controller from `smc`'s keys and `[monitor]`.
    fn smc_monitor(
        &self,
        k: &SmcSpec,
        reference: ReferenceModel,
        bounds: Option<crate::control::Bounds>,
    ) -> Result<SmcMonitor, Error> {
        let m = &self.monitor;
        let mut c = SmcMonitor::new(
            reference,
            Modulation { c: k.c, c_d: k.c_d, delta: k.delta },
            UnitVectorControl { epsilon: k.epsilon },
            self.precompensators().map_err(Error::Input)?,
            MonitoringFunction::new(m.lambda_m, m.lambda_c, m.offset, m.a0, m.a1),
            k.initial_q,
        );
        if let Some(b) = bounds {
            c = c.with_bounds(Arc::new(b));
        }
        Ok(c)
    }

    /// This scenario with `KEY=VALUE` overrides applied (TOML values, as `--set` takes them),
    /// validated: what the command line's `--set` does, for library users.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Scenario, Error> {
        let table = toml::Table::try_from(self).map_err(|e| Error::Input(format!("scenario {}: {e}", self.name)))?;
        from_table(&format!("scenario {}", self.name), table, overrides)
    }

    /// The complete TOML of this scenario (what `scenario show` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// The plant of a run.
#[derive(Clone)]
pub enum PlantModel {
    /// The arm seen by the camera.
    VisualServo(VisualServo),
    /// A plant in the normal form (1)–(2).
    NormalForm(NormalForm),
}

impl PlantModel {
    /// As a trait object.
    pub fn as_plant(&self) -> &dyn Plant {
        match self {
            PlantModel::VisualServo(p) => p,
            PlantModel::NormalForm(p) => p,
        }
    }
}

/// The loop takes the model's plant directly: a `match` per call instead of a virtual one, so
/// the arm's kinematics inline into the integrator.
impl Plant for PlantModel {
    fn dim(&self) -> usize {
        self.as_plant().dim()
    }
    fn initial_state(&self) -> DVector<f64> {
        self.as_plant().initial_state()
    }
    #[inline]
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        match self {
            PlantModel::VisualServo(p) => p.derivative(t, x, u, dx),
            PlantModel::NormalForm(p) => p.derivative(t, x, u, dx),
        }
    }
    fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Observation {
        self.as_plant().observe(t, x, switch_times)
    }
}

/// One run's configuration as the core's plain types, from [`Scenario::model`]. Holds the
/// controller's state: build a new one for each run.
pub struct Model {
    /// Samples, latency, integration step, duration.
    pub timing: Timing,
    /// The plant.
    pub plant: PlantModel,
    /// The controller (`smc` and `fixed-s` with the plant author's bounds for normal-form
    /// plants).
    pub controller: Box<dyn Controller + Send>,
    /// σ of the ideal sensor's noise.
    pub measurement_sigma: f64,
    /// Seed of every noise stream.
    pub seed: u64,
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
            ("[controller]\nprecompensators = \"diagonal\"", "controller.precompensators"),
            ("[controller]\nkind = \"pid\"", "controller.kind"),
            ("[controller]\nkind = \"calibrated\"\nc = 2", "controller.c"),
            ("[controller]\nkind = \"calibrated\"\ngain = -1", "controller.gain"),
            ("[controller]\nkind = \"calibrated\"\nkp_nominal = [[1.0, 2.0], [2.0, 4.0]]", "controller.kp_nominal"),
            (
                "[plant]\nkind = \"siso-unknown-sign\"\n[reference]\nkind = \"hold\"\ngamma = [1.0]\n[controller]\nkind = \"calibrated\"",
                "controller.kp_nominal",
            ),
            ("[controller]\nc = \"x\"", "controller.c"),
            (
                "[[camera.psi.events]]\nkind = \"step\"\nt = 5\nto = 1\n[[camera.psi.events]]\nkind = \"step\"\nt = 2\nto = 0",
                "events[1]",
            ),
            ("[reference]\ngamma = [1.0, 0.0]", "reference.gamma[1]"),
            ("[reference]\nkind = \"sine\"\nradius = 3", "reference.radius"),
            ("[reference]\nkind = \"spiral\"", "reference.kind"),
            ("[plant]\nkp = nan", "plant.kp"),
            ("[plant]\nkind = \"nonlinear-mimo\"\neta0 = [1.0]", "plant.eta0"),
            ("[plant]\nkind = \"nonlinear-mimo\"\nkp_rotation = nan", "plant.kp_rotation"),
            ("duration = = 3", "line 1"),
            ("[controller]\nkind = \"smc-refined\"\nfallback = 1.0", "controller.fallback"),
            ("[controller]\nkind = \"smc-refined\"\nmemory = -1", "controller.memory"),
            ("[controller]\nkind = \"smc-refined\"\nmemory = nan", "controller.memory"),
            ("[controller]\nkind = \"smc-refined\"\ngain = inf", "controller.gain"),
            ("[controller]\nkind = \"smc-refined\"\nmax_cond = 0.5", "controller.max_cond"),
            ("[controller]\nkind = \"smc-refined\"\nsettle = 0", "controller.settle"),
            ("[controller]\nkind = \"smc-refined\"\nprobe_speed = 1", "probe_speed"),
            ("[controller]\nkind = \"smc-refined\"\ninitial_q = 9", "controller.initial_q"),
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
        let ControllerSpec::Smc(k) = &sc.controller else { panic!("smc") };
        assert_eq!(k.c, 3.0);
        assert_eq!(sc.camera.psi.initial, 0.5);
        assert!(load("paper", &["controller.c=-3".into()]).is_err());
        assert!(load("paper", &["nokey".into()]).is_err());
        assert!(load("nope", &[]).is_err());
        // A new kind starts its section afresh, with that kind's defaults.
        let sc = load("paper", &["reference.kind=\"hold\"".into()]).unwrap();
        assert_eq!(sc.reference, ReferenceSpec::Hold(HoldRef::default()));
        let e = load("paper", &["plant.kp=nan".into()]).unwrap_err().to_string();
        assert!(e.contains("plant.kp") && e.contains("unknown field"), "{e}");
    }

    #[test]
    fn the_model_is_the_scenario() {
        let sc = builtin("nonlinear-mimo").unwrap();
        let m = sc.model().unwrap();
        assert_eq!(m.plant.as_plant().dim(), 2);
        assert_eq!(m.plant.as_plant().initial_state().as_slice(), &[2.0, -1.0, 0.5, -0.3]);
        assert_eq!(m.timing.frames(), 30_001);
        let sc = builtin("paper").unwrap();
        let PlantModel::VisualServo(vs) = sc.model().unwrap().plant else { panic!("visual servo") };
        let y = vs.camera.projection(sc.camera.psi.initial).project(vs.arm.forward(vs.theta0));
        assert!((y - Vector2::new(330.0, 275.0)).norm() < 1e-9);
    }
}
