use nalgebra::{DMatrix, DVector};

use super::{ControlStep, Controller, EstimatorLimits, ReferenceModel, hold_reference};

/// A gradient adaptive law for the inverse image Jacobian, of the kind the paper cites as
/// limited to |ψ − ψ̂| < π/2 (MIMO model-reference adaptive control with a sign condition, e.g.
/// Hsu and Aquino's adaptive visual tracking): u = Θ̂ v, v = ẏ_m − λ e, with Θ̂(0) = K̂_p⁻¹ (the
/// nominal camera) and Θ̂̇ = −γ K̂_pᵀ e vᵀ / (1 + |v|²).
///
/// With Θ̃ = Θ̂ − K_p⁻¹ the error obeys ė = −λ e + K_p Θ̃ v, and V = |e|²/2 + tr(Θ̃ᵀ Θ̃)/(2γ)
/// decreases when the nominal K̂_pᵀ stands in for K_pᵀ well enough — K_p K̂_pᵀ with a positive
/// definite symmetric part, i.e. cos(ψ − ψ̂) > 0 for the rotated camera. The normalisation
/// bounds the adaptation speed for large v.
#[derive(Debug, Clone)]
pub struct Adaptive {
    /// The reference model (4).
    pub reference: ReferenceModel,
    /// λ, 1/s.
    pub gain: f64,
    /// γ, the adaptation gain.
    pub gamma: f64,
    /// The current Θ̂ ≈ K_p⁻¹.
    pub theta: DMatrix<f64>,
    kp_nominal_t: DMatrix<f64>,
    last_t: Option<f64>,
    /// Θ̂(0), where a reset starts again.
    theta0: DMatrix<f64>,
    /// What Θ̂ and u must be; beyond them Θ̂ starts again from Θ̂(0).
    pub limits: EstimatorLimits,
}

impl Adaptive {
    /// The law with the nominal gain `kp_nominal` (l×l); None if it is singular or of the
    /// wrong size.
    pub fn new(reference: ReferenceModel, gain: f64, gamma: f64, kp_nominal: &DMatrix<f64>) -> Option<Self> {
        let theta = kp_nominal.clone().try_inverse()?;
        (theta.nrows() == reference.dim()).then(|| Adaptive {
            reference,
            gain,
            gamma,
            theta0: theta.clone(),
            theta,
            kp_nominal_t: kp_nominal.transpose(),
            last_t: None,
            limits: EstimatorLimits::default(),
        })
    }

    /// With these limits on Θ̂ and u ([`EstimatorLimits`]).
    pub fn with_limits(mut self, limits: EstimatorLimits) -> Self {
        self.limits = limits;
        self
    }
}

impl Controller for Adaptive {
    fn dim(&self) -> usize {
        self.reference.dim()
    }

    fn name(&self) -> &str {
        "adaptive"
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.reference.ensure_started(t, y);
        let ym = self.reference.advance_to(t).clone();
        let e = y - &ym;
        let v = self.reference.am_y_plus_r(&ym, t) - &e * self.gain;
        // The adaptation over the time since the last sample (Euler: the law is slow next to
        // the sample rate).
        if let Some(t0) = self.last_t {
            let dt = (t - t0).max(0.0);
            let step = &self.kp_nominal_t * &e * v.transpose() * (self.gamma * dt / (1.0 + v.norm_squared()));
            self.theta -= step;
        }
        self.last_t = Some(t);
        let mut u = &self.theta * &v;
        // A collapsed Θ̂ is never used: it starts again from the nominal Θ̂(0), counted.
        let reset = self.limits.check_gain(&self.theta).or_else(|| self.limits.check_command(&u));
        if reset.is_some() {
            self.theta = self.theta0.clone();
            u = &self.theta * v;
        }
        ControlStep { reset, ..ControlStep::plain(u, ym, e) }
    }

    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        // No measurement: no command and no adaptation (the next sample adapts from here).
        self.last_t = Some(t);
        hold_reference(&mut self.reference, t, last_y)
    }

    fn resume(&mut self) {
        self.reference.resume();
    }
}
