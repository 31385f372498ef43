//! Plants in the paper's normal form (1)–(2):
//!
//!   η̇ = φ₀(η, y, t),   ẏ = K_p u + φ₁(η, y, t),
//!
//! with y measured and η not; the controller sees only y (output feedback). [`Plant`] is the
//! simulation's view of any plant (a state, its derivative under an input, its output);
//! [`NormalForm`] builds one from K_p, φ₀ and φ₁; [`PlantBounds`] is what the plant's author
//! tells the controller: the norm observer (5) (λ_o, φ_o) of (A2) and the bounds α₁, φ₁ of
//! (A3). The visual servo is a plant too ([`ArmCameraPlant`]: state θ, input the Cartesian
//! velocity u, output the disc's image).
//!
//! Pure: no GPU, no I/O.

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Vector2};

use crate::kinematics::Arm;

/// A plant the loop can integrate: ẋ = f(t, x, u), y = h(t, x).
pub trait Plant: Send + Sync {
    /// Output (and input) dimension l.
    fn dim(&self) -> usize;
    /// The state at t = 0.
    fn initial_state(&self) -> DVector<f64>;
    /// ẋ = f(t, x, u).
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64>;
    /// The measured output y = h(t, x).
    fn output(&self, t: f64, x: &DVector<f64>) -> DVector<f64>;
    /// |η| of the unmeasured inverse system, for logs (0 when there is none).
    fn eta_norm(&self, _x: &DVector<f64>) -> f64 {
        0.0
    }
}

/// What the controller knows about a plant, per (A2)–(A3): a norm observer
/// η̄̇ = −λ_o η̄ + φ_o(y, t) for the inverse system (5), and |φ₁(η, y, t)| ≤ α₁(|η|) + φ₁(y, t).
pub trait PlantBounds: Send + Sync {
    /// λ_o > 0 of (5).
    fn lambda_o(&self) -> f64;
    /// φ_o(y, t) ≥ 0 of (5).
    fn phi_o(&self, y: &DVector<f64>, t: f64) -> f64;
    /// α₁ of (A3), class 𝒦∞.
    fn alpha1(&self, s: f64) -> f64;
    /// The known bound φ₁(y, t) ≥ 0 of (A3) (not the plant's φ₁ itself).
    fn phi1_bound(&self, y: &DVector<f64>, t: f64) -> f64;
}

/// A known function of (y, t), as (A2)–(A3) ask of φ_o and φ₁.
pub type OutputFn = Box<dyn Fn(&DVector<f64>, f64) -> f64 + Send + Sync>;

/// [`PlantBounds`] from closures.
pub struct Bounds {
    /// λ_o of (5).
    pub lambda_o: f64,
    /// φ_o(y, t) of (5).
    pub phi_o: OutputFn,
    /// α₁ of (A3).
    pub alpha1: Box<dyn Fn(f64) -> f64 + Send + Sync>,
    /// φ₁(y, t) of (A3).
    pub phi1_bound: OutputFn,
}

impl PlantBounds for Bounds {
    fn lambda_o(&self) -> f64 {
        self.lambda_o
    }
    fn phi_o(&self, y: &DVector<f64>, t: f64) -> f64 {
        (self.phi_o)(y, t)
    }
    fn alpha1(&self, s: f64) -> f64 {
        (self.alpha1)(s)
    }
    fn phi1_bound(&self, y: &DVector<f64>, t: f64) -> f64 {
        (self.phi1_bound)(y, t)
    }
}

/// The norm observer (5): η̄̇ = −λ_o η̄ + φ_o(y, t), η̄(0) = 0. Between samples φ_o is held, and
/// the linear equation is solved exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormObserver {
    /// η̄, the observer's output.
    pub eta_bar: f64,
    t: Option<f64>,
}

impl Default for NormObserver {
    fn default() -> Self {
        NormObserver { eta_bar: 0.0, t: None }
    }
}

impl NormObserver {
    /// Advance to time t with input φ_o held since the last update; returns η̄(t).
    pub fn advance(&mut self, t: f64, lambda_o: f64, phi_o: f64) -> f64 {
        if let Some(t0) = self.t {
            let h = (t - t0).max(0.0);
            let a = (-lambda_o * h).exp();
            self.eta_bar = a * self.eta_bar + (1.0 - a) / lambda_o * phi_o.max(0.0);
        }
        self.t = Some(t);
        self.eta_bar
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
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let (eta, y) = self.split(x);
        let (eta, y) = (eta.into_owned(), y.into_owned());
        let deta = (self.phi0)(&eta, &y, t);
        let dy = &self.kp * u + (self.phi1)(&eta, &y, t);
        let mut dx = DVector::zeros(x.len());
        dx.rows_mut(0, eta.len()).copy_from(&deta);
        dx.rows_mut(eta.len(), y.len()).copy_from(&dy);
        dx
    }
    fn output(&self, _t: f64, x: &DVector<f64>) -> DVector<f64> {
        self.split(x).1.into_owned()
    }
    fn eta_norm(&self, x: &DVector<f64>) -> f64 {
        self.split(x).0.norm()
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

/// The visual servo as a plant (at a fixed camera angle): state θ, input the Cartesian velocity
/// u, θ̇ = J(θ)⁻¹u (19) with the joint-speed limit, output y = K_p f(θ) + y₀ (21). Here
/// ẏ = K_p u (22): the normal form with no inverse system and φ₁ = 0, as the paper notes.
pub struct ArmCameraPlant {
    /// The arm.
    pub arm: Arm,
    /// θ(0), rad.
    pub theta0: Vector2<f64>,
    /// The camera map.
    pub projection: crate::camera::Projection,
}

impl Plant for ArmCameraPlant {
    fn dim(&self) -> usize {
        2
    }
    fn initial_state(&self) -> DVector<f64> {
        DVector::from_row_slice(self.theta0.as_slice())
    }
    fn derivative(&self, _t: f64, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let v = self.arm.cartesian_to_joint(Vector2::new(x[0], x[1]), Vector2::new(u[0], u[1])).v;
        DVector::from_row_slice(v.as_slice())
    }
    fn output(&self, _t: f64, x: &DVector<f64>) -> DVector<f64> {
        let y = self.projection.project(self.arm.forward(Vector2::new(x[0], x[1])));
        DVector::from_row_slice(y.as_slice())
    }
}

/// θ_q of the image-plane set, for tests and reports: S_q = R(θ_q).
pub const IMAGE_PLANE_ANGLES: [f64; 4] = [-PI / 2.0, 0.0, PI / 2.0, PI];

#[cfg(test)]
mod tests {
    use super::*;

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
