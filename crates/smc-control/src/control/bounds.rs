//! What the controller may know about a plant beyond its output, per (A2)–(A3): the norm
//! observer (5) of the unmeasured inverse system and the bounds α₁, φ₁ of (A3), which enter the
//! modulation (8). The plant's author gives them ([`Bounds`]); the controller never sees the
//! plant itself.

use nalgebra::DVector;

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
