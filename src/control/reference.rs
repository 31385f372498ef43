use nalgebra::DVector;

/// The reference input r(t) driving the reference model (4). Offsets are taken from y(0).
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceSignal {
    /// The paper's circle (24)–(25): r₁ = y₁(0) + R(1 − cos ω t), r₂ = y₂(0) + R sin ω t.
    /// Only for l = 2.
    Circle {
        /// R, px.
        radius: f64,
        /// ω_r, rad/s.
        omega: f64,
    },
    /// r_i = y_i(0) + A sin(ω t) in every component (any l).
    Sine {
        /// A.
        amplitude: f64,
        /// ω, rad/s.
        omega: f64,
    },
    /// r = γ ∘ y(0): y_m stays at y(0) (regulation).
    Hold,
}

/// Reference model (4): ẏ_m = A_m y_m + r, A_m = −diag(γ₁, …, γ_l), y_m(0) = y(0).
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceModel {
    gamma: DVector<f64>,
    signal: ReferenceSignal,
    y_init: DVector<f64>,
    ym: DVector<f64>,
    t: f64,
    started: bool,
}

/// Largest integration step for y_m, s. RK4 at this step is far below the measurement noise.
const MAX_STEP: f64 = 0.005;

impl ReferenceModel {
    /// A reference model with A_m = −diag(γ) driven by `signal`.
    pub fn new(gamma: DVector<f64>, signal: ReferenceSignal) -> Self {
        let l = gamma.len();
        ReferenceModel { gamma, signal, y_init: DVector::zeros(l), ym: DVector::zeros(l), t: 0.0, started: false }
    }

    /// Output dimension l.
    pub fn dim(&self) -> usize {
        self.gamma.len()
    }

    /// γ of A_m = −diag(γ).
    pub fn gamma(&self) -> &DVector<f64> {
        &self.gamma
    }

    /// Whether [`start`](Self::start) has been called.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Set t₀ and y_m(t₀) = y(t₀) (the circle is anchored at y(0), (24)–(25)).
    pub fn start(&mut self, t0: f64, y0: &DVector<f64>) {
        self.y_init = y0.clone();
        self.ym = y0.clone();
        self.t = t0;
        self.started = true;
    }

    /// r(t) (time measured from the start).
    pub fn r(&self, t: f64) -> DVector<f64> {
        let y0 = &self.y_init;
        match self.signal {
            ReferenceSignal::Circle { radius, omega } => {
                let mut r = y0.clone();
                r[0] += radius * (1.0 - (omega * t).cos());
                r[1] += radius * (omega * t).sin();
                r
            }
            ReferenceSignal::Sine { amplitude, omega } => y0.add_scalar(amplitude * (omega * t).sin()),
            ReferenceSignal::Hold => y0.component_mul(&self.gamma),
        }
    }

    /// A_m y + r(t), the signal whose norm enters the modulation (8).
    pub fn am_y_plus_r(&self, y: &DVector<f64>, t: f64) -> DVector<f64> {
        self.r(t) - y.component_mul(&self.gamma)
    }

    fn deriv(&self, t: f64, ym: &DVector<f64>) -> DVector<f64> {
        self.am_y_plus_r(ym, t)
    }

    /// Integrate y_m to time t (RK4, steps ≤ 5 ms) and return it.
    pub fn advance_to(&mut self, t: f64) -> &DVector<f64> {
        let span = t - self.t;
        if span > 0.0 {
            let n = (span / MAX_STEP).ceil().max(1.0) as usize;
            let h = span / n as f64;
            for i in 0..n {
                let t0 = self.t + i as f64 * h;
                let y = &self.ym;
                let k1 = self.deriv(t0, y);
                let k2 = self.deriv(t0 + h / 2.0, &(y + &k1 * (h / 2.0)));
                let k3 = self.deriv(t0 + h / 2.0, &(y + &k2 * (h / 2.0)));
                let k4 = self.deriv(t0 + h, &(y + &k3 * h));
                self.ym = y + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            self.t = t;
        }
        &self.ym
    }

    /// y_m at the time reached so far.
    pub fn ym(&self) -> &DVector<f64> {
        &self.ym
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_stays_put_and_circle_matches_closed_form() {
        let y0 = DVector::from_vec(vec![330.0, 275.0]);
        let mut hold = ReferenceModel::new(DVector::from_element(2, 1.0), ReferenceSignal::Hold);
        hold.start(0.0, &y0);
        assert!((hold.advance_to(7.3) - &y0).norm() < 1e-9);

        // With γ = 1 the circle's y_m has the closed form
        // y_m1 = y1(0) + R(1 − (cos ωt + ω sin ωt − e^{−t})/(1+ω²)) … check it numerically
        // against a fine Euler integration instead of trusting algebra.
        let (radius, omega) = (40.0, std::f64::consts::PI / 5.0);
        let mut m = ReferenceModel::new(DVector::from_element(2, 1.0), ReferenceSignal::Circle { radius, omega });
        m.start(0.0, &y0);
        let mut fine = y0.clone();
        let h = 1e-5;
        let mut t = 0.0;
        while t < 10.0 - h / 2.0 {
            fine += (m.r(t) - &fine) * h;
            t += h;
        }
        assert!((m.advance_to(10.0) - fine).norm() < 1e-2);
    }
}
