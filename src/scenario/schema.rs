//! The scenario's TOML schema: every section and key, with the `paper` values as defaults.

use super::*;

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
    /// What the loop does while the target is lost.
    pub loss: LossSpec,
    /// Which plant the loop drives.
    pub plant: PlantSpec,
    /// Faults in the loop (`[[faults]]`, rendered measurement): see [`crate::scenario::faults`].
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

/// `[loss]`: what the loop does while the target is lost (see [`crate::sim::LossPolicy`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossSpec {
    /// Longest coasting per loss, s (0: u = 0 while lost).
    pub coast: f64,
    /// Coasting repeats the mean command of this many s before the loss.
    pub coast_window: f64,
    /// A loss at least this long re-arms the monitor at the next measurement, s.
    pub resume_after: f64,
    /// Speed of the probe while look-alikes at the start are told apart, mm/s.
    pub probe_speed: f64,
    /// Coast by dead reckoning (the output's motion per command learned from the run) where
    /// the run has taught it; false: repeat the mean of the recent commands.
    pub reckon: bool,
}

impl Default for LossSpec {
    fn default() -> Self {
        let p = crate::sim::LossPolicy::default();
        LossSpec {
            coast: p.coast,
            coast_window: p.coast_window,
            resume_after: p.resume_after,
            probe_speed: p.probe_speed,
            reckon: p.reckon,
        }
    }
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
    /// Radius of the red disc on the wrist, mm: what the camera sees and the tracker follows
    /// (a perspective camera's image of it has its area centroid off its centre's image).
    pub disc_radius: f64,
    /// `[arm.servo]`: the joints' velocity servos (default: the paper's kinematic arm).
    #[serde(skip_serializing_if = "ServoSpec::is_ideal")]
    pub servo: ServoSpec,
    /// `[[lo₁, hi₁], [lo₂, hi₂]]`, rad: the arm stops at a limit and never passes it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_limits: Option<[[f64; 2]; 2]>,
}

/// A first-order servo's time constant when `arm.servo.tau` is not given, s.
pub const DEFAULT_SERVO_TAU: f64 = 0.05;

/// `[arm.servo]`: how each joint's rate follows the rate it is asked for.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoSpec {
    /// `"ideal"` (θ̇ is the command, at once) or `"first-order"`.
    pub kind: ServoKind,
    /// First order: the time constant, s (default [`DEFAULT_SERVO_TAU`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// First order: the largest joint acceleration, rad/s² (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_limit: Option<f64>,
    /// Dynamic: link masses, kg (default [1.5, 1.0]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub masses: Option<[f64; 2]>,
    /// Dynamic: link inertias about their centres, kg·m² (default: uniform rods, m l²/12).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inertias: Option<[f64; 2]>,
    /// Dynamic: viscous joint friction, N·m·s/rad (default [0.1, 0.05]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction: Option<[f64; 2]>,
    /// Dynamic: the velocity loops' proportional gains, N·m·s/rad (default [3.0, 0.6]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kp: Option<[f64; 2]>,
    /// Dynamic: the velocity loops' integral gains, N·m/rad (default [30.0, 6.0]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ki: Option<[f64; 2]>,
    /// Dynamic: torque limits, N·m (default [10.0, 4.0]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torque_limit: Option<[f64; 2]>,
    /// Dynamic: gravity along the plane's −y, m/s² (default 0: the paper's horizontal arm;
    /// 9.81 for a vertical one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gravity: Option<f64>,
}

impl ServoSpec {
    /// The dynamic servo's keys that are set.
    pub(crate) fn dynamic_keys_set(&self) -> bool {
        self.masses.is_some()
            || self.inertias.is_some()
            || self.friction.is_some()
            || self.kp.is_some()
            || self.ki.is_some()
            || self.torque_limit.is_some()
            || self.gravity.is_some()
    }

    fn is_ideal(&self) -> bool {
        *self == ServoSpec::default()
    }
}

/// `arm.servo.kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ServoKind {
    /// The paper's kinematic arm.
    #[default]
    Ideal,
    /// ω̇ = (ω_cmd − ω)/τ, cut to the acceleration limit ([`smc_control::plant::JointServo`]).
    FirstOrder,
    /// Rigid links driven by velocity PI loops with torque limits
    /// ([`smc_control::plant::RigidArm`]).
    Dynamic,
}

/// `camera.model`: the paper's affine camera (21) or a perspective one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraModel {
    /// y = K_p x + y₀ (21): the optical axis normal to the workspace, no perspective, no lens.
    #[default]
    Affine,
    /// A perspective camera at height f₀ + z₀, tilted by `tilt`, its lens distorting by
    /// `distortion` (Brown–Conrady, OpenCV's convention): [`crate::camera::Lens`].
    Pinhole,
}

fn is_affine(m: &CameraModel) -> bool {
    *m == CameraModel::Affine
}

fn is_zero<const N: usize>(v: &[f64; N]) -> bool {
    v.iter().all(|x| *x == 0.0)
}

/// `[camera]`: the camera of (21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// `"affine"` (the paper's, the default) or `"pinhole"`.
    #[serde(skip_serializing_if = "is_affine")]
    pub model: CameraModel,
    /// Pinhole: tilt [a, b] of the optical axis from the workspace normal, rad (about the
    /// camera's x axis, then its y axis; ψ then turns it about its own axis).
    #[serde(skip_serializing_if = "is_zero")]
    pub tilt: [f64; 2],
    /// Pinhole: lens distortion [k1, k2, p1, p2, k3] on normalised coordinates (OpenCV's).
    #[serde(skip_serializing_if = "is_zero")]
    pub distortion: [f64; 5],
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
    /// The image is mirrored about the principal point's row (det K_p < 0): a camera whose
    /// world's z axis points toward it, a mirror, a flipped sensor.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub mirror: bool,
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
    /// The circle turned about y(0) by this angle, rad (0: the paper's (24)–(25), starting
    /// along +y₂).
    pub phase: f64,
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
    /// The four rotations, then each composed with the reflection diag(1, −1) (l = 2): for an
    /// image of unknown handedness (`camera.mirror`, det K_p < 0).
    ImagePlaneWithReflections,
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
    /// Which pre-compensator a switch moves to: `"cycle"` (the next in the set's order, the
    /// paper's; the default) or `"best-aligned"` (beyond the paper: the untried one of this
    /// round that the image's learned response says is best aligned;
    /// [`crate::control::SwitchOrder`]).
    #[serde(skip_serializing_if = "is_cycle")]
    pub next: MonitorNext,
}

/// `monitor.next`: see [`crate::control::SwitchOrder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MonitorNext {
    /// The next S_q in the set's order, cycling (the paper).
    #[default]
    Cycle,
    /// The untried S_q of this round best aligned by the learned response.
    BestAligned,
}

fn is_cycle(n: &MonitorNext) -> bool {
    *n == MonitorNext::Cycle
}

/// `[noise]`: measurement and image noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    /// σ of Gaussian noise added to the ideal measurement, px per coordinate.
    pub measurement_px: f64,
    /// σ of per-pixel image noise for rendered measurement, grey levels (the Gaussian model).
    pub image_sigma: f64,
    /// The image sensor: `"gaussian"` (σ = `image_sigma`, the default) or
    /// `"poisson-gaussian"` (shot noise and read noise: [`crate::vision::scene::Photon`]).
    #[serde(skip_serializing_if = "is_gaussian")]
    pub model: NoiseModel,
    /// Poisson–Gaussian: full-well capacity, e⁻ (at grey level 255; default 10 000).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub full_well: Option<f64>,
    /// Poisson–Gaussian: read noise, e⁻ rms (default 10).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub read_noise: Option<f64>,
    /// The shutter time, s (default: none, an instantaneous image): each rendered frame is the
    /// mean over the exposure before its time, the disc moving at its image velocity (the
    /// `blur` fault's model, over the whole run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exposure: Option<f64>,
    /// Poisson–Gaussian: the exposure at which the sensor collects the scene's grey levels as
    /// rendered, s (default: `exposure`); the light collected scales by exposure / exposure_ref.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exposure_ref: Option<f64>,
}

/// `noise.model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseModel {
    /// Per-pixel Gaussian noise of σ = `image_sigma` grey levels.
    #[default]
    Gaussian,
    /// Photon shot noise and read noise ([`crate::vision::scene::Photon`]).
    PoissonGaussian,
}

fn is_gaussian(m: &NoiseModel) -> bool {
    *m == NoiseModel::Gaussian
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
    /// Whether the camera stays where it is during the run (default: unless `camera.psi.events`
    /// turn it). Then the disc cannot jump: after a loss a disc-like blob away from where the
    /// loop's dead reckoning expects the target is a look-alike until it moves with the arm
    /// ([`crate::vision::tracker::TrackerConfig::camera_fixed`]); a camera that may turn has its
    /// jumped disc taken at once.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_fixed: Option<bool>,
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
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "cpu" => Ok(TrackerPathChoice::Cpu),
            "gpu" => Ok(TrackerPathChoice::Gpu),
            "auto" => Ok(TrackerPathChoice::Auto),
            _ => Err(Error::param(crate::error::Param::Tracker, Some(s.into()), "expected cpu, gpu or auto")),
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
            disc_radius: crate::vision::scene::SceneLook::default().disc_radius,
            servo: ServoSpec::default(),
            joint_limits: None,
        }
    }
}

impl Default for CameraSpec {
    fn default() -> Self {
        let c = Camera::default();
        CameraSpec {
            model: CameraModel::Affine,
            tilt: [0.0; 2],
            distortion: [0.0; 5],
            f0: c.f0,
            z0: c.z0,
            alpha: c.alpha,
            width: c.size[0],
            height: c.size[1],
            mirror: false,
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
        CircleRef { gamma: [1.0, 1.0], radius: 40.0, omega: PI / 5.0, phase: 0.0 }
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
        MonitorSpec { lambda_m: 0.9, lambda_c: 0.9, offset: 15.0, a0: 1.0, a1: 1.0, next: MonitorNext::Cycle }
    }
}

impl Default for NoiseSpec {
    fn default() -> Self {
        NoiseSpec {
            measurement_px: 0.3,
            image_sigma: 4.0,
            model: NoiseModel::Gaussian,
            full_well: None,
            read_noise: None,
            exposure: None,
            exposure_ref: None,
        }
    }
}

impl Default for TrackerSpec {
    fn default() -> Self {
        let t = TrackerConfig::default();
        TrackerSpec { window: t.window, threshold: t.threshold, path: TrackerPathChoice::Auto, camera_fixed: None }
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
