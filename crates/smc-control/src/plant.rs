//! Plants in the paper's normal form (1)–(2):
//!
//!   η̇ = φ₀(η, y, t),   ẏ = K_p u + φ₁(η, y, t),
//!
//! with y measured and η not; the controller sees only y (output feedback). [`Plant`] is the
//! closed loop's view of any plant (a state, its derivative under an input, what can be
//! observed of it); [`NormalForm`] builds one from K_p, φ₀ and φ₁, and the built-ins return it
//! with the [`Bounds`] its author gives the controller. The visual servo is a plant too
//! ([`VisualServo`]: state θ, input the Cartesian velocity u, output the disc's image through
//! the camera at ψ(t)).
//!
//! Pure: no GPU, no I/O.

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Vector2};

use crate::camera::{Camera, Projection, PsiSchedule};
use crate::control::Bounds;
use crate::kinematics::Arm;

/// What had to be done to follow the input during one derivative evaluation (the arm's joint
/// limits); logged per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Flags {
    /// The joint-speed limit scaled the joint velocities down.
    pub saturated: bool,
    /// Damped least squares replaced J⁻¹ near a singularity.
    pub damped: bool,
    /// A joint stood at one of its limits with its rate toward it cut ([`Joints::limits`]).
    pub at_limit: bool,
    /// The servo's limit held a joint back: its acceleration limit ([`JointServo::FirstOrder`]) or
    /// torque limit ([`JointServo::Dynamic`]).
    pub accel_limited: bool,
}

impl std::ops::BitOrAssign for Flags {
    fn bitor_assign(&mut self, o: Flags) {
        self.saturated |= o.saturated;
        self.damped |= o.damped;
        self.at_limit |= o.at_limit;
        self.accel_limited |= o.accel_limited;
    }
}

/// The arm's joint velocity servos: how the joint rates follow the rates the arm is asked for,
/// J(θ)⁻¹u after the speed limit (19).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum JointServo {
    /// The paper's kinematic arm: θ̇ is the command, at once (state θ).
    #[default]
    Ideal,
    /// Each joint's rate ω follows its command with time constant `tau`: ω̇ = (ω_cmd − ω)/τ,
    /// cut to ±`accel_limit` rad/s² when one is given (state θ, ω; ω(0) = 0).
    FirstOrder {
        /// Time constant, s.
        tau: f64,
        /// Largest |ω̇|, rad/s² (None: no limit).
        accel_limit: Option<f64>,
    },
    /// The two links as rigid bodies driven by per-joint velocity PI loops with torque limits
    /// ([`RigidArm`]; state θ, ω and the loops' integrals ξ, all 0 at t = 0 but θ).
    Dynamic(RigidArm),
}

/// A two-link arm in its plane as rigid bodies, each joint driven by a velocity PI loop:
/// τ_i = k_p,i (ω_cmd,i − ω_i) + k_i,i ξ_i cut to ±τ_max,i, ξ̇_i = ω_cmd,i − ω_i (held while the
/// torque is cut in its direction: no wind-up), and M(θ) ω̇ + C(θ, ω) ω + B ω + G(θ) = τ with
/// the links' masses at their middles (link lengths from [`Arm`], mm → m):
/// M₁₁ = a₁ + 2a₂ cos θ₂, M₁₂ = a₃ + a₂ cos θ₂, M₂₂ = a₃, a₁ = I₁ + m₁c₁² + I₂ + m₂(l₁² + c₂²),
/// a₂ = m₂l₁c₂, a₃ = I₂ + m₂c₂² (c_i = l_i/2); C ω = a₂ sin θ₂ (−2ω₁ω₂ − ω₂², ω₁²); gravity g
/// along the plane's −y (0 for the paper's horizontal arm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidArm {
    /// Link masses, kg.
    pub masses: [f64; 2],
    /// Link inertias about their centres, kg·m².
    pub inertias: [f64; 2],
    /// Viscous friction at the joints, N·m·s/rad.
    pub friction: [f64; 2],
    /// The velocity loops' proportional gains, N·m·s/rad.
    pub kp: [f64; 2],
    /// The velocity loops' integral gains, N·m/rad.
    pub ki: [f64; 2],
    /// Torque limits, N·m.
    pub torque_limit: [f64; 2],
    /// Gravity along the plane's −y, m/s² (0: a horizontal arm).
    pub gravity: f64,
}

impl RigidArm {
    /// A small arm's plausible parameters for links of `l1`, `l2` mm: uniform rods of 1.5 and
    /// 1.0 kg, friction 0.1 and 0.05 N·m·s/rad, loops of about 25 rad/s bandwidth at the
    /// paper's pose (k_p 3 and 0.6 N·m·s/rad, k_i 30 and 6 N·m/rad), torque limits 10 and 4 N·m,
    /// horizontal.
    pub fn small(l1: f64, l2: f64) -> Self {
        let masses = [1.5, 1.0];
        RigidArm {
            masses,
            inertias: Self::rod_inertias([l1, l2], masses),
            friction: [0.1, 0.05],
            kp: [3.0, 0.6],
            ki: [30.0, 6.0],
            torque_limit: [10.0, 4.0],
            gravity: 0.0,
        }
    }

    /// The inertias about their centres of uniform rods of lengths `l` mm and `masses` kg:
    /// m l² / 12, kg·m².
    pub fn rod_inertias(l: [f64; 2], masses: [f64; 2]) -> [f64; 2] {
        let (l1, l2) = (l[0] / 1000.0, l[1] / 1000.0);
        [masses[0] * l1 * l1 / 12.0, masses[1] * l2 * l2 / 12.0]
    }

    /// M(θ), kg·m², for links of `l` mm.
    pub fn mass_matrix(&self, l: [f64; 2], theta2: f64) -> nalgebra::Matrix2<f64> {
        Self::mass_matrix_of(self.constants(l), theta2)
    }

    fn mass_matrix_of((a1, a2, a3): (f64, f64, f64), theta2: f64) -> nalgebra::Matrix2<f64> {
        let c = theta2.cos();
        nalgebra::Matrix2::new(a1 + 2.0 * a2 * c, a3 + a2 * c, a3 + a2 * c, a3)
    }

    fn constants(&self, l: [f64; 2]) -> (f64, f64, f64) {
        let (l1, l2) = (l[0] / 1000.0, l[1] / 1000.0);
        let ([m1, m2], [i1, i2]) = (self.masses, self.inertias);
        let (c1, c2) = (l1 / 2.0, l2 / 2.0);
        (i1 + m1 * c1 * c1 + i2 + m2 * (l1 * l1 + c2 * c2), m2 * l1 * c2, i2 + m2 * c2 * c2)
    }

    /// (ω̇, ξ̇) at θ, ω, ξ under the commanded rates `cmd`, and whether a torque was cut.
    pub fn derivative(
        &self,
        l: [f64; 2],
        theta: Vector2<f64>,
        omega: Vector2<f64>,
        xi: Vector2<f64>,
        cmd: Vector2<f64>,
    ) -> (Vector2<f64>, Vector2<f64>, bool) {
        let (mut torque, mut xi_dot, mut cut) = (Vector2::zeros(), cmd - omega, false);
        for i in 0..2 {
            let want = self.kp[i] * (cmd[i] - omega[i]) + self.ki[i] * xi[i];
            let lim = self.torque_limit[i];
            torque[i] = want.clamp(-lim, lim);
            if torque[i] != want {
                cut = true;
                // Conditional integration: no wind-up while the torque is cut that way.
                if xi_dot[i] * want > 0.0 {
                    xi_dot[i] = 0.0;
                }
            }
        }
        let consts = self.constants(l);
        let h = consts.1 * theta[1].sin();
        let coriolis = Vector2::new(-h * (2.0 * omega[0] * omega[1] + omega[1] * omega[1]), h * omega[0] * omega[0]);
        let friction = Vector2::new(self.friction[0] * omega[0], self.friction[1] * omega[1]);
        let (l1, l2) = (l[0] / 1000.0, l[1] / 1000.0);
        let ([m1, m2], g) = (self.masses, self.gravity);
        let g12 = m2 * l2 / 2.0 * g * (theta[0] + theta[1]).cos();
        let gravity = Vector2::new((m1 * l1 / 2.0 + m2 * l1) * g * theta[0].cos() + g12, g12);
        let m = Self::mass_matrix_of(consts, theta[1]);
        // M is symmetric positive definite for positive masses and inertias.
        let acc = m.try_inverse().map_or(Vector2::zeros(), |inv| inv * (torque - coriolis - friction - gravity));
        (acc, xi_dot, cut)
    }
}

/// The arm's joints: their servos and their limits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joints {
    /// The velocity servos.
    pub servo: JointServo,
    /// [lo, hi] per joint, rad (None: none): the arm stops at a limit (its rate toward it is cut)
    /// and never passes it.
    pub limits: Option<[[f64; 2]; 2]>,
}

impl Joints {
    /// The kinematic arm with no limits: the state is θ alone, as in the paper.
    pub fn is_ideal(&self) -> bool {
        self.servo == JointServo::Ideal && self.limits.is_none()
    }
}

/// The joint rates of one sample, for the log: what the arm is asked for and what it does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRates {
    /// J(θ)⁻¹u after the speed limit, rad/s (u: the command computed at this sample).
    pub cmd: [f64; 2],
    /// The joints' rates, rad/s.
    pub actual: [f64; 2],
    /// A joint is at one of its limits.
    pub at_limit: bool,
}

/// What the world looks like at one sample, from outside the plant.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The true output y (for the visual servo: the analytic disc centroid K_p x + y₀, px).
    pub y: DVector<f64>,
    /// |η| of the unmeasured inverse system (0 when there is none), for logs.
    pub eta_norm: f64,
    /// The camera's view, for plants seen by a camera (the rendered sensor draws it).
    pub camera: Option<CameraView>,
}

/// The visual servo's scene at one sample: what a renderer needs to draw the frame. For an
/// external rig ([`crate::rig`]) it is what the rig reports: NaN where it does not know (ψ, θ,
/// the disc's world position) and no camera map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    /// Joint angles θ, rad.
    pub theta: Vector2<f64>,
    /// Camera angle ψ, rad.
    pub psi: f64,
    /// The camera map at ψ (None: a rig's camera, whose model is not known).
    pub projection: Option<Projection>,
    /// Disc centre (wrist) in world mm.
    pub disc_world: Vector2<f64>,
}

/// A plant the closed loop can integrate: ẋ = f(t, x, u), and what is seen of it at time t.
pub trait Plant: Send + Sync {
    /// Output (and input) dimension l.
    fn dim(&self) -> usize;
    /// The state at t = 0.
    fn initial_state(&self) -> DVector<f64>;
    /// Write ẋ = f(t, x, u) into `dx` (of x's length); report what limited the input.
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags;
    /// The true output and the rest of what can be observed at time t. `switch_times` are the
    /// times of the controller's switches so far: an experiment may tie its schedule to them
    /// (the paper's camera turns a delay after the second switch).
    fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Observation;
    /// Bring the state back within its constraints after an integration step (a joint past
    /// its limit is put on it, its rate toward it zeroed); whether anything was. Default: none.
    fn constrain(&self, _x: &mut DVector<f64>) -> bool {
        false
    }
    /// The arm, when the plant is the paper's kinematic arm alone: state θ, ẋ = θ̇ =
    /// [`kinematic_rates`] of it, nothing to constrain. The loop then integrates θ as an array
    /// (the same bits as through [`Plant::derivative`]). Default: None.
    fn kinematic_arm(&self) -> Option<&Arm> {
        None
    }
    /// The joint rates at state x under command u, when the plant is an arm whose servo or
    /// limits make them worth logging (None for the rest, the paper's kinematic arm included).
    fn joint_rates(&self, _x: &DVector<f64>, _u: &DVector<f64>) -> Option<JointRates> {
        None
    }
}

/// A borrowed plant is a plant (so a loop may own its plant or borrow it).
impl<P: Plant + ?Sized> Plant for &P {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn initial_state(&self) -> DVector<f64> {
        (**self).initial_state()
    }
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        (**self).derivative(t, x, u, dx)
    }
    fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Observation {
        (**self).observe(t, x, switch_times)
    }
    fn constrain(&self, x: &mut DVector<f64>) -> bool {
        (**self).constrain(x)
    }
    fn kinematic_arm(&self) -> Option<&Arm> {
        (**self).kinematic_arm()
    }
    fn joint_rates(&self, x: &DVector<f64>, u: &DVector<f64>) -> Option<JointRates> {
        (**self).joint_rates(x, u)
    }
}

type Field = dyn Fn(&DVector<f64>, &DVector<f64>, f64) -> DVector<f64> + Send + Sync;

/// A plant in the normal form (1)–(2). State x = [η; y].
#[derive(Clone)]
pub struct NormalForm {
    /// The high-frequency gain K_p (l×l), unknown to the controller.
    pub kp: DMatrix<f64>,
    /// η(0).
    pub eta0: DVector<f64>,
    /// y(0).
    pub y0: DVector<f64>,
    /// φ₀(η, y, t).
    pub phi0: Arc<Field>,
    /// φ₁(η, y, t).
    pub phi1: Arc<Field>,
}

impl NormalForm {
    fn split<'a>(&self, x: &'a DVector<f64>) -> (nalgebra::DVectorView<'a, f64>, nalgebra::DVectorView<'a, f64>) {
        let n = self.eta0.len();
        (x.rows(0, n), x.rows(n, self.y0.len()))
    }
}

impl Plant for NormalForm {
    fn dim(&self) -> usize {
        self.y0.len()
    }
    fn initial_state(&self) -> DVector<f64> {
        let mut x = DVector::zeros(self.eta0.len() + self.y0.len());
        x.rows_mut(0, self.eta0.len()).copy_from(&self.eta0);
        x.rows_mut(self.eta0.len(), self.y0.len()).copy_from(&self.y0);
        x
    }
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        let (eta, y) = self.split(x);
        let (eta, y) = (eta.into_owned(), y.into_owned());
        let deta = (self.phi0)(&eta, &y, t);
        let dy = &self.kp * u + (self.phi1)(&eta, &y, t);
        dx.rows_mut(0, eta.len()).copy_from(&deta);
        dx.rows_mut(eta.len(), y.len()).copy_from(&dy);
        Flags::default()
    }
    fn observe(&self, _t: f64, x: &DVector<f64>, _switch_times: &[f64]) -> Observation {
        let (eta, y) = self.split(x);
        Observation { y: y.into_owned(), eta_norm: eta.norm(), camera: None }
    }
}

/// K_p = diag(s₁, s₂) R(θ): a rotation and unequal scaling.
pub fn rotated_gain(theta: f64, scale: [f64; 2]) -> DMatrix<f64> {
    let (s, c) = theta.sin_cos();
    DMatrix::from_row_slice(2, 2, &[scale[0] * c, -scale[0] * s, scale[1] * s, scale[1] * c])
}

/// The built-in `nonlinear-mimo` plant (l = 2, η ∈ ℝ²):
///
/// - η̇ = (−λ₀ I + ω J) η + g(y), J = [0 −1; 1 0], g(y) = 0.2 (y₁², y₁ y₂): the skew part does
///   not change |η|, so d|η|/dt ≤ −λ₀ |η| + |g(y)| with |g(y)| ≤ 0.2 |y|²: the inverse system
///   is ISS with respect to y and η̄̇ = −λ₀ η̄ + 0.2 |y|² is a norm observer (5) with
///   |η(t)| ≤ η̄(t) + |η(0)| e^{−λ₀ t} (so (6) holds with k̄_o = 1): (A2).
/// - φ₁(η, y, t) = (0.3 η₁² − 0.1 y₁ y₂ + 0.2 sin t,  0.2 η₁ η₂ + 0.1 y₁²): polynomial (strong)
///   and unmatched. |(0.3 η₁², 0.2 η₁ η₂)| ≤ 0.3 |η|² and |(−0.1 y₁ y₂, 0.1 y₁²)| ≤ 0.1 |y|², so
///   α₁(s) = 0.3 s² (class 𝒦∞, locally Lipschitz) and φ₁(y, t) = 0.1 |y|² + 0.2: (A3).
/// - K_p = diag(s₁, s₂) R(θ), unknown to the controller; with the image-plane set
///   S_q = R(θ_q), −K_p S_q is Hurwitz exactly when cos(θ + θ_q) > 0, so some S_q works for
///   every θ; |K_p⁻¹| = 1 / min(s₁, s₂) ≤ c: (A1).
pub fn nonlinear_mimo(theta: f64, scale: [f64; 2], eta0: [f64; 2], y0: [f64; 2]) -> (NormalForm, Bounds) {
    const LAMBDA0: f64 = 1.0;
    const OMEGA: f64 = 2.0;
    let plant = NormalForm {
        kp: rotated_gain(theta, scale),
        eta0: DVector::from_row_slice(&eta0),
        y0: DVector::from_row_slice(&y0),
        phi0: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, _t| {
            DVector::from_row_slice(&[
                -LAMBDA0 * eta[0] - OMEGA * eta[1] + 0.2 * y[0] * y[0],
                OMEGA * eta[0] - LAMBDA0 * eta[1] + 0.2 * y[0] * y[1],
            ])
        }),
        phi1: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, t: f64| {
            DVector::from_row_slice(&[
                0.3 * eta[0] * eta[0] - 0.1 * y[0] * y[1] + 0.2 * t.sin(),
                0.2 * eta[0] * eta[1] + 0.1 * y[0] * y[0],
            ])
        }),
    };
    let bounds = Bounds {
        lambda_o: LAMBDA0,
        phi_o: Box::new(|y, _t| 0.2 * y.norm_squared()),
        alpha1: Box::new(|s| 0.3 * s * s),
        phi1_bound: Box::new(|y, _t| 0.1 * y.norm_squared() + 0.2),
    };
    (plant, bounds)
}

/// The built-in `siso-unknown-sign` plant: the relative-degree-one linear plant
/// k_p (s + 2) / ((s + 1)(s − 0.5)) in normal form, ẏ = k_p u + 0.5 y + η, η̇ = −2 η + y
/// (minimum phase: its zero is at −2; open-loop unstable), with the sign of k_p unknown.
/// Bounds: |φ₁| = |0.5 y + η| ≤ |η| + 0.5 |y| (α₁(s) = s, φ₁(y) = 0.5 |y|), norm observer
/// η̄̇ = −2 η̄ + |y|.
pub fn siso(kp: f64, eta0: f64, y0: f64) -> (NormalForm, Bounds) {
    let plant = NormalForm {
        kp: DMatrix::from_element(1, 1, kp),
        eta0: DVector::from_element(1, eta0),
        y0: DVector::from_element(1, y0),
        phi0: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, _t| DVector::from_element(1, -2.0 * eta[0] + y[0])),
        phi1: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, _t| DVector::from_element(1, 0.5 * y[0] + eta[0])),
    };
    let bounds = Bounds {
        lambda_o: 2.0,
        phi_o: Box::new(|y, _t| y[0].abs()),
        alpha1: Box::new(|s| s),
        phi1_bound: Box::new(|y, _t| 0.5 * y[0].abs()),
    };
    (plant, bounds)
}

/// The visual servo as a plant: state θ, input the Cartesian velocity u, θ̇ = J(θ)⁻¹u (19)
/// with the joint-speed limit, output y = K_p(ψ(t)) f(θ) + y₀(ψ(t)) (21) through the camera at
/// its scheduled angle. Here ẏ = K_p u (22): the normal form with no inverse system and φ₁ = 0,
/// as the paper notes. With ideal measurement the sensor reads y; the rendered sensor draws the
/// [`CameraView`] and tracks the disc in the image.
#[derive(Debug, Clone, PartialEq)]
pub struct VisualServo {
    /// The arm.
    pub arm: Arm,
    /// The camera (its angle comes from `psi`).
    pub camera: Camera,
    /// The schedule of the camera angle ψ.
    pub psi: PsiSchedule,
    /// θ(0), rad.
    pub theta0: Vector2<f64>,
    /// Radius of the tracked disc, mm: under a perspective camera its image's centroid is not
    /// its centre's image ([`crate::camera::Projection::disc_centroid`]).
    pub disc_radius: f64,
    /// The joints' servos and limits (default: the paper's kinematic arm, no limits).
    pub joints: Joints,
}

impl VisualServo {
    /// The camera's view at time t with the arm at θ.
    pub fn view(&self, t: f64, theta: Vector2<f64>, switch_times: &[f64]) -> CameraView {
        let psi = self.psi.at(t, switch_times);
        CameraView { theta, psi, projection: Some(self.camera.projection(psi)), disc_world: self.arm.forward(theta) }
    }
}

impl VisualServo {
    /// The joint rates θ̇ asked for at θ under u (J⁻¹u after the speed limit, (19)), with the
    /// rate toward a limit the joint stands at cut.
    fn commanded(&self, theta: Vector2<f64>, u: Vector2<f64>) -> (Vector2<f64>, Flags) {
        let c = self.arm.cartesian_to_joint(theta, u);
        let mut flags = Flags { saturated: c.saturated, damped: c.damped, ..Flags::default() };
        let v = self.cut_at_limits(theta, c.v, &mut flags);
        (v, flags)
    }

    /// `rates` with each joint's rate toward a limit it stands at cut to 0 (and `at_limit` set).
    fn cut_at_limits(&self, theta: Vector2<f64>, mut rates: Vector2<f64>, flags: &mut Flags) -> Vector2<f64> {
        if let Some(lim) = &self.joints.limits {
            for i in 0..2 {
                if (theta[i] <= lim[i][0] && rates[i] < 0.0) || (theta[i] >= lim[i][1] && rates[i] > 0.0) {
                    rates[i] = 0.0;
                    flags.at_limit = true;
                }
            }
        }
        rates
    }

    /// Whether θ stands at a limit.
    fn at_limit(&self, theta: Vector2<f64>) -> bool {
        self.joints.limits.is_some_and(|lim| (0..2).any(|i| theta[i] <= lim[i][0] || theta[i] >= lim[i][1]))
    }
}

/// The paper's kinematic arm: θ̇ = J(θ)⁻¹u (19) with the joint-speed limit, and what limited it.
#[inline]
pub fn kinematic_rates(arm: &Arm, theta: [f64; 2], u: [f64; 2]) -> ([f64; 2], Flags) {
    if u == [0.0, 0.0] {
        // No command, no motion: nothing was limited (and nothing to compute).
        return ([0.0, 0.0], Flags::default());
    }
    let c = arm.cartesian_to_joint(Vector2::from(theta), Vector2::from(u));
    ([c.v[0], c.v[1]], Flags { saturated: c.saturated, damped: c.damped, ..Flags::default() })
}

impl Plant for VisualServo {
    fn dim(&self) -> usize {
        2
    }
    fn initial_state(&self) -> DVector<f64> {
        match self.joints.servo {
            JointServo::Ideal => DVector::from_row_slice(self.theta0.as_slice()),
            JointServo::FirstOrder { .. } => DVector::from_row_slice(&[self.theta0[0], self.theta0[1], 0.0, 0.0]),
            JointServo::Dynamic(_) => DVector::from_row_slice(&[self.theta0[0], self.theta0[1], 0.0, 0.0, 0.0, 0.0]),
        }
    }
    #[inline]
    fn derivative(&self, _t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        if !self.joints.is_ideal() {
            return self.servo_derivative(x, u, dx);
        }
        let (x, u, dx) = (x.as_slice(), u.as_slice(), dx.as_mut_slice());
        let ([x0, x1, ..], [u0, u1, ..], [d0, d1, ..]) = (x, u, dx) else { return Flags::default() };
        let (d, flags) = kinematic_rates(&self.arm, [*x0, *x1], [*u0, *u1]);
        (*d0, *d1) = (d[0], d[1]);
        flags
    }
    fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Observation {
        let theta = Vector2::new(x[0], x[1]);
        let psi = self.psi.at(t, switch_times);
        let projection = self.camera.projection(psi);
        let disc_world = self.arm.forward(theta);
        let view = CameraView { theta, psi, projection: Some(projection), disc_world };
        // The disc image's centroid: what a perfect moment tracker measures (affine: K_p x + y₀).
        let y = projection.disc_centroid(disc_world, self.disc_radius);
        Observation { y: DVector::from_row_slice(y.as_slice()), eta_norm: 0.0, camera: Some(view) }
    }
    fn kinematic_arm(&self) -> Option<&Arm> {
        self.joints.is_ideal().then_some(&self.arm)
    }
    fn constrain(&self, x: &mut DVector<f64>) -> bool {
        let Some(lim) = &self.joints.limits else { return false };
        let mut hit = false;
        for i in 0..2 {
            let c = x[i].clamp(lim[i][0], lim[i][1]);
            if c != x[i] {
                x[i] = c;
                hit = true;
                // A hard stop: the joint's rate is zero there (and its loop's integral, that
                // would wind up against the stop).
                if x.len() >= 4 {
                    x[2 + i] = 0.0;
                }
                if x.len() == 6 {
                    x[4 + i] = 0.0;
                }
            }
        }
        hit
    }
    fn joint_rates(&self, x: &DVector<f64>, u: &DVector<f64>) -> Option<JointRates> {
        if self.joints.is_ideal() || x.len() < 2 || u.len() < 2 {
            return None;
        }
        let theta = Vector2::new(x[0], x[1]);
        let (cmd, _) = self.commanded(theta, Vector2::new(u[0], u[1]));
        let actual = match x.len() {
            4 | 6 => [x[2], x[3]],
            _ => [cmd[0], cmd[1]],
        };
        // (+ 0.0: a −0 rate logs as 0.)
        Some(JointRates {
            cmd: [cmd[0] + 0.0, cmd[1] + 0.0],
            actual: [actual[0] + 0.0, actual[1] + 0.0],
            at_limit: self.at_limit(theta),
        })
    }
}

impl VisualServo {
    /// ẋ with a servo or joint limits: θ̇ = ω_cmd (ideal) or ω, ω̇ = (ω_cmd − ω)/τ cut to the
    /// acceleration limit (first order); at a limit the rate toward it is cut (the servo's
    /// velocity state, when it points outward there, is driven to zero by the same cut command
    /// and [`Plant::constrain`] zeroes it on contact).
    fn servo_derivative(&self, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        if x.len() < 2 || u.len() < 2 || dx.len() != x.len() {
            return Flags::default();
        }
        let theta = Vector2::new(x[0], x[1]);
        let (cmd, mut flags) = self.commanded(theta, Vector2::new(u[0], u[1]));
        match self.joints.servo {
            JointServo::Ideal => {
                dx[0] = cmd[0];
                dx[1] = cmd[1];
            }
            JointServo::FirstOrder { tau, accel_limit } => {
                // Against a limit the joint cannot move outward.
                let w = self.cut_at_limits(theta, Vector2::new(x[2], x[3]), &mut flags);
                for i in 0..2 {
                    let mut a = (cmd[i] - x[2 + i]) / tau;
                    if let Some(m) = accel_limit
                        && a.abs() > m
                    {
                        a = a.signum() * m;
                        flags.accel_limited = true;
                    }
                    dx[i] = w[i];
                    dx[2 + i] = a;
                }
            }
            JointServo::Dynamic(rigid) => {
                let (omega, xi) = (Vector2::new(x[2], x[3]), Vector2::new(x[4], x[5]));
                let l = [self.arm.l1, self.arm.l2];
                let (acc, xi_dot, cut) = rigid.derivative(l, theta, omega, xi, cmd);
                flags.accel_limited = cut;
                let w = self.cut_at_limits(theta, omega, &mut flags);
                for i in 0..2 {
                    dx[i] = w[i];
                    dx[2 + i] = acc[i];
                    dx[4 + i] = xi_dot[i];
                }
            }
        }
        flags
    }
}

/// θ_q of the image-plane set, for tests and reports: S_q = R(θ_q).
pub const IMAGE_PLANE_ANGLES: [f64; 4] = [-PI / 2.0, 0.0, PI / 2.0, PI];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{NormObserver, PlantBounds};
    use crate::integrate::Rk4;

    /// Rise time (10 → 90 % of the final value) and overshoot (fraction of it) of a sampled
    /// step response.
    fn rise_and_overshoot(t: &[f64], y: &[f64], fin: f64) -> (f64, f64) {
        let at = |f: f64| t[y.iter().position(|v| v / fin >= f).unwrap_or(y.len() - 1)];
        let peak = y.iter().map(|v| v / fin).fold(f64::MIN, f64::max);
        (at(0.9) - at(0.1), (peak - 1.0).max(0.0))
    }

    /// The dynamic servo tracks a step of commanded rate as its linearised loop predicts: at a
    /// fixed pose, for small rates (C(θ, ω) ∝ ω² negligible), ż = A z + b with z = (ω, ξ),
    /// A = [[−M⁻¹(B + K_p), M⁻¹K_i], [−I, 0]], b = (M⁻¹K_p c, c): z(t) = (e^{At} − I) A⁻¹ b in
    /// closed form. Each joint's step, and a larger one whose torque is cut (slower, no
    /// overshoot from wind-up beyond the unsaturated one's).
    #[test]
    fn the_dynamic_servo_follows_its_linearised_loop() {
        use nalgebra::{Matrix2, Matrix4, Vector4};
        let l = [300.0, 250.0];
        for (rigid, theta) in [
            (RigidArm::small(l[0], l[1]), Vector2::new(0.6, 2.2)),
            (RigidArm { kp: [1.5, 0.3], ki: [40.0, 8.0], ..RigidArm::small(l[0], l[1]) }, Vector2::new(0.2, 1.2)),
        ] {
            let m_inv = rigid.mass_matrix(l, theta[1]).try_inverse().unwrap();
            let kp = Matrix2::from_diagonal(&Vector2::from(rigid.kp));
            let ki = Matrix2::from_diagonal(&Vector2::from(rigid.ki));
            let b = Matrix2::from_diagonal(&Vector2::from(rigid.friction));
            let mut a = Matrix4::zeros();
            a.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-m_inv * (b + kp)));
            a.fixed_view_mut::<2, 2>(0, 2).copy_from(&(m_inv * ki));
            a.fixed_view_mut::<2, 2>(2, 0).copy_from(&(-Matrix2::identity()));
            for joint in 0..2 {
                let mut c = Vector2::zeros();
                c[joint] = 0.02; // rad/s: small, so the loop stays linear
                let mk = m_inv * kp * c;
                let bv = Vector4::new(mk[0], mk[1], c[0], c[1]);
                let a_inv_b = a.try_inverse().unwrap() * bv;
                let (h, n) = (1e-4, 6000);
                let mut x = DVector::from_row_slice(&[theta[0], theta[1], 0.0, 0.0, 0.0, 0.0]);
                let mut rk4 = Rk4::new(6);
                let (mut ts, mut sim, mut lin, mut worst) = (vec![], vec![], vec![], 0.0f64);
                for k in 0..=n {
                    let t = k as f64 * h;
                    let z = ((a * t).exp() - Matrix4::identity()) * a_inv_b;
                    ts.push(t);
                    sim.push(x[2 + joint]);
                    lin.push(z[joint]);
                    worst = worst.max((x[2 + joint] - z[joint]).abs());
                    rk4.step(t, h, &mut x, |_, xs, d| {
                        let th = Vector2::new(xs[0], xs[1]);
                        let (acc, xid, _) =
                            rigid.derivative(l, th, Vector2::new(xs[2], xs[3]), Vector2::new(xs[4], xs[5]), c);
                        (d[0], d[1], d[2], d[3], d[4], d[5]) = (xs[2], xs[3], acc[0], acc[1], xid[0], xid[1]);
                    });
                }
                let (rs, os) = rise_and_overshoot(&ts, &sim, c[joint]);
                let (rl, ol) = rise_and_overshoot(&ts, &lin, c[joint]);
                eprintln!(
                    "joint {joint}: rise {rs:.4} s (linear {rl:.4}), overshoot {os:.4} ({ol:.4}), worst {worst:.2e}"
                );
                assert!((rs - rl).abs() < 0.03 * rl, "joint {joint}: rise {rs} s, linear loop {rl} s");
                assert!((os - ol).abs() < 0.01, "joint {joint}: overshoot {os}, linear loop {ol}");
                assert!(worst < 0.01 * c[joint], "joint {joint}: {worst} rad/s off the closed form");
                // It settles on the command (the integral removes the friction's offset).
                assert!((sim[n] - c[joint]).abs() < 0.01 * c[joint], "joint {joint}: ends at {}", sim[n]);
            }
        }
        // A step the torque limit cuts: it rises more slowly than the unsaturated loop, and
        // the integrator does not wind up (the overshoot stays below 20 %).
        let rigid = RigidArm { torque_limit: [0.5, 0.2], ..RigidArm::small(l[0], l[1]) };
        let c = Vector2::new(2.0, 0.0);
        let mut x = DVector::from_row_slice(&[0.6, 2.2, 0.0, 0.0, 0.0, 0.0]);
        let mut rk4 = Rk4::new(6);
        let (mut ts, mut w, mut cut_seen) = (vec![], vec![], false);
        for k in 0..=20_000 {
            let t = k as f64 * 1e-4;
            ts.push(t);
            w.push(x[2]);
            rk4.step(t, 1e-4, &mut x, |_, xs, d| {
                let (acc, xid, cut) = rigid.derivative(
                    l,
                    Vector2::new(xs[0], xs[1]),
                    Vector2::new(xs[2], xs[3]),
                    Vector2::new(xs[4], xs[5]),
                    c,
                );
                cut_seen |= cut;
                (d[0], d[1], d[2], d[3], d[4], d[5]) = (xs[2], xs[3], acc[0], acc[1], xid[0], xid[1]);
            });
        }
        let (rise, over) = rise_and_overshoot(&ts, &w, c[0]);
        eprintln!("torque-limited: rise {rise:.4} s, overshoot {over:.4}");
        assert!(cut_seen && rise > 0.1, "cut {cut_seen}, rise {rise} s");
        assert!(over < 0.2, "overshoot {over} after the torque limit");
        assert!(w.iter().all(|v| v.is_finite()));
    }

    /// A vertical arm (gravity on): told to hold still, the velocity loops' integrals come to
    /// carry the links' weight, k_i ξ = G(θ), and the joints stop, having sagged by G(θ)/k_i;
    /// at two poses.
    #[test]
    fn the_dynamic_servo_holds_a_vertical_arm_against_gravity() {
        let l = [300.0, 250.0];
        let rigid = RigidArm { gravity: 9.81, ..RigidArm::small(l[0], l[1]) };
        for theta0 in [Vector2::new(0.6, 2.2), Vector2::new(-0.3, 1.0)] {
            let mut x = DVector::from_row_slice(&[theta0[0], theta0[1], 0.0, 0.0, 0.0, 0.0]);
            let mut rk4 = Rk4::new(6);
            for k in 0..30_000 {
                rk4.step(k as f64 * 1e-4, 1e-4, &mut x, |_, xs, d| {
                    let (acc, xid, _) = rigid.derivative(
                        l,
                        Vector2::new(xs[0], xs[1]),
                        Vector2::new(xs[2], xs[3]),
                        Vector2::new(xs[4], xs[5]),
                        Vector2::zeros(),
                    );
                    (d[0], d[1], d[2], d[3], d[4], d[5]) = (xs[2], xs[3], acc[0], acc[1], xid[0], xid[1]);
                });
            }
            let th = Vector2::new(x[0], x[1]);
            // G(θ) at the end: the torque the static arm needs.
            let (l1, l2) = (l[0] / 1000.0, l[1] / 1000.0);
            let [m1, m2] = rigid.masses;
            let g12 = m2 * l2 / 2.0 * 9.81 * (th[0] + th[1]).cos();
            let g = [(m1 * l1 / 2.0 + m2 * l1) * 9.81 * th[0].cos() + g12, g12];
            for i in 0..2 {
                assert!(x[2 + i].abs() < 1e-4, "θ(0) {theta0:?}: joint {i} still moves at {} rad/s", x[2 + i]);
                let held = rigid.ki[i] * x[4 + i] - rigid.kp[i] * x[2 + i];
                assert!((held - g[i]).abs() < 1e-3 * g[i].abs().max(0.1), "joint {i}: torque {held}, gravity {}", g[i]);
                // ξ = −(θ − θ(0)) (ξ̇ = 0 − ω): a velocity PI loop is a position loop of gain
                // k_i, so the arm sags by G/k_i.
                let sag = th[i] - theta0[i];
                assert!(
                    (sag + g[i] / rigid.ki[i]).abs() < 1e-4,
                    "joint {i} sagged {sag} rad, G/k_i {}",
                    g[i] / rigid.ki[i]
                );
            }
        }
    }

    #[test]
    fn norm_observer_bounds_eta_for_the_nonlinear_plant() {
        // Integrate the η-subsystem with an arbitrary bounded y(t) and check (6) with k̄_o = 1.
        let (p, b) = nonlinear_mimo(0.3, [1.0, 0.5], [3.0, -2.0], [0.0, 0.0]);
        let mut eta = p.eta0.clone();
        let mut obs = NormObserver::default();
        let h = 1e-4;
        let eta0 = eta.norm();
        for n in 0..100_000 {
            let t = n as f64 * h;
            let y = DVector::from_row_slice(&[2.0 * (0.7 * t).sin(), 1.5 * (1.3 * t).cos()]);
            let bar = obs.advance(t, b.lambda_o(), b.phi_o(&y, t));
            assert!(eta.norm() <= bar + eta0 * (-b.lambda_o() * t).exp() + 1e-3, "t = {t}");
            let d = (p.phi0)(&eta, &y, t);
            eta += d * h;
            // (A3) at this state.
            let f1 = (p.phi1)(&eta, &y, t).norm();
            assert!(f1 <= b.alpha1(eta.norm()) + b.phi1_bound(&y, t) + 1e-12);
        }
    }
}
