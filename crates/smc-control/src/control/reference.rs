use nalgebra::DVector;

use crate::integrate::Rk4;

/// The trajectory w(t) the reference model (4) follows, anchored at y(0). The model's input is
/// r = Γ w with Γ = diag(γ), so ẏ_m = Γ (w − y_m): y_m is w through a first-order filter of unit
/// gain in each component, whatever γ. For the paper's γ = 1, r = w is exactly (24)–(25).
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceSignal {
    /// The paper's circle (24)–(25): w₁ = y₁(0) + R(1 − cos ω t), w₂ = y₂(0) + R sin ω t —
    /// turned about y(0) by `phase` (0 in the paper: the circle starts along +y₂). Only for
    /// l = 2.
    Circle {
        /// R, px.
        radius: f64,
        /// ω_r, rad/s.
        omega: f64,
        /// The circle turned about y(0) by this angle, rad (0: the paper's).
        phase: f64,
    },
    /// w_i = y_i(0) + A sin(ω t) in every component (any l).
    Sine {
        /// A.
        amplitude: f64,
        /// ω, rad/s.
        omega: f64,
    },
    /// w = y(0): y_m stays at y(0) (regulation).
    Hold,
}

/// Reference model (4): ẏ_m = A_m y_m + r, A_m = −diag(γ₁, …, γ_l), r = Γ w(t),
/// y_m(0) = y(0).
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceModel {
    gamma: DVector<f64>,
    signal: ReferenceSignal,
    y_init: DVector<f64>,
    ym: DVector<f64>,
    t: f64,
    started: bool,
    /// Set y_m = y at the next [`ensure_started`](Self::ensure_started) ([`Self::resume`]).
    resume: bool,
    rk4: Rk4,
}

/// Largest integration step for y_m, s. RK4 at this step is far below the measurement noise.
const MAX_STEP: f64 = 0.005;

impl ReferenceModel {
    /// A reference model with A_m = −diag(γ) driven by `signal`.
    pub fn new(gamma: DVector<f64>, signal: ReferenceSignal) -> Self {
        let l = gamma.len();
        ReferenceModel {
            gamma,
            signal,
            y_init: DVector::zeros(l),
            ym: DVector::zeros(l),
            t: 0.0,
            started: false,
            resume: false,
            rk4: Rk4::new(l),
        }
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

    /// At the next [`ensure_started`](Self::ensure_started), y_m = y there (a controller
    /// resuming after a loss, [`super::Controller::resume`]): the model goes on from where the
    /// target is, toward the same trajectory w(t) (its anchor y(0) and its clock are kept).
    pub fn resume(&mut self) {
        self.resume = self.started;
    }

    /// [`start`](Self::start) at the first measurement, nothing after (what every controller
    /// does with each y) but a [`resume`](Self::resume).
    pub fn ensure_started(&mut self, t0: f64, y0: &DVector<f64>) {
        if !self.started {
            self.start(t0, y0);
        } else if std::mem::take(&mut self.resume) {
            self.advance_to(t0);
            self.ym.copy_from(y0);
        }
    }

    /// Set t₀ and y_m(t₀) = y(t₀) (the circle is anchored at y(0), (24)–(25)).
    pub fn start(&mut self, t0: f64, y0: &DVector<f64>) {
        self.y_init = y0.clone();
        self.ym = y0.clone();
        self.t = t0;
        self.started = true;
    }

    /// The trajectory w(t) that y_m follows (time measured from the start).
    pub fn w(&self, t: f64) -> DVector<f64> {
        trajectory(&self.signal, &self.y_init, t)
    }

    /// The model's input r(t) = Γ w(t) (time measured from the start).
    pub fn r(&self, t: f64) -> DVector<f64> {
        self.w(t).component_mul(&self.gamma)
    }

    /// A_m y + r(t), the signal whose norm enters the modulation (8).
    pub fn am_y_plus_r(&self, y: &DVector<f64>, t: f64) -> DVector<f64> {
        self.r(t) - y.component_mul(&self.gamma)
    }

    /// [`ReferenceModel::am_y_plus_r`] into `out` (of y's length), the same values bit for bit.
    pub fn am_y_plus_r_into(&self, y: &DVector<f64>, t: f64, out: &mut DVector<f64>) {
        let off = offsets(&self.signal, t);
        for (i, o) in out.iter_mut().enumerate() {
            // r_i = w_i γ_i with w_i = y_i(0) + offset_i, minus y_i γ_i: as `am_y_plus_r`.
            *o = (self.y_init[i] + off(i)) * self.gamma[i] - y[i] * self.gamma[i];
        }
    }

    /// Integrate y_m to time t (RK4, steps ≤ 5 ms) and return it.
    pub fn advance_to(&mut self, t: f64) -> &DVector<f64> {
        let span = t - self.t;
        if span > 0.0 {
            let n = (span / MAX_STEP).ceil().max(1.0) as usize;
            let h = span / n as f64;
            let ReferenceModel { gamma, signal, y_init, ym, t: t_start, rk4, .. } = self;
            let (gamma, y_init) = (gamma.as_slice(), y_init.as_slice());
            for i in 0..n {
                let t0 = *t_start + i as f64 * h;
                // ẏ_m = Γ w − Γ y_m, component by component (no allocation: this runs 28 times
                // a frame at 30 fps).
                rk4.step(t0, h, ym, |tt, y, dy| {
                    let off = offsets(signal, tt);
                    for (j, (d, y)) in dy.as_mut_slice().iter_mut().zip(y.as_slice()).enumerate() {
                        *d = (y_init[j] + off(j)) * gamma[j] - y * gamma[j];
                    }
                });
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

/// w(t) of `signal` anchored at y(0) = `y0`.
fn trajectory(signal: &ReferenceSignal, y0: &DVector<f64>, t: f64) -> DVector<f64> {
    let off = offsets(signal, t);
    DVector::from_iterator(y0.len(), y0.iter().enumerate().map(|(i, y)| y + off(i)))
}

/// w(t) − y(0) of `signal`, component by component (its sines computed once).
fn offsets(signal: &ReferenceSignal, t: f64) -> impl Fn(usize) -> f64 {
    let (first, second, rest) = match *signal {
        ReferenceSignal::Circle { radius, omega, phase } => {
            let (a, b) = (radius * (1.0 - (omega * t).cos()), radius * (omega * t).sin());
            if phase == 0.0 {
                (a, b, 0.0)
            } else {
                let (s, c) = phase.sin_cos();
                (c * a - s * b, s * a + c * b, 0.0)
            }
        }
        ReferenceSignal::Sine { amplitude, omega } => {
            let s = amplitude * (omega * t).sin();
            (s, s, s)
        }
        ReferenceSignal::Hold => (0.0, 0.0, 0.0),
    };
    move |i| match i {
        0 => first,
        1 => second,
        _ => rest,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A phase turns the circle about y(0): w(t; φ) − y(0) = R(φ) (w(t; 0) − y(0)), at every t
    /// and φ; φ = 0 is the paper's circle bit for bit.
    #[test]
    fn a_phase_turns_the_circle_about_its_start() {
        let y0 = DVector::from_vec(vec![330.0, 275.0]);
        let circle = |phase| ReferenceSignal::Circle { radius: 40.0, omega: 0.6, phase };
        for phase in [-2.5, -0.3, 0.0, 1.1, 3.0] {
            let (s, c) = f64::sin_cos(phase);
            for k in 0..50 {
                let t = k as f64 * 0.37;
                let (a, b) = (trajectory(&circle(0.0), &y0, t) - &y0, trajectory(&circle(phase), &y0, t) - &y0);
                assert!((b[0] - (c * a[0] - s * a[1])).abs() < 1e-9 && (b[1] - (s * a[0] + c * a[1])).abs() < 1e-9);
                if phase == 0.0 {
                    assert_eq!(a, b);
                }
            }
        }
    }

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
        let mut m =
            ReferenceModel::new(DVector::from_element(2, 1.0), ReferenceSignal::Circle { radius, omega, phase: 0.0 });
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

    /// y_m of (4) against its closed form, with γ ≠ 1 (where a reference input r = w instead of
    /// r = Γ w would leave y_m off the circle by the factor 1/γ). With z = y_m − y(0),
    /// ż = γ (s − z), z(0) = 0, for s = R (1 − cos ω t), s = R sin ω t and s = A sin ω t:
    ///
    ///   z = R (1 − e^{−γt}) − R γ/(γ² + ω²) (γ cos ωt + ω sin ωt − γ e^{−γt}),
    ///   z = R γ/(γ² + ω²) (γ sin ωt − ω cos ωt + ω e^{−γt}).
    #[test]
    fn reference_model_matches_the_closed_form_for_any_gamma() {
        let y0 = DVector::from_vec(vec![330.0, 275.0]);
        let gamma = DVector::from_vec(vec![2.5, 0.4]);
        let (radius, omega) = (40.0, std::f64::consts::PI / 5.0);
        let step = |g: f64, t: f64| {
            radius * (1.0 - (-g * t).exp())
                - radius * g / (g * g + omega * omega)
                    * (g * (omega * t).cos() + omega * (omega * t).sin() - g * (-g * t).exp())
        };
        let sine = |g: f64, amp: f64, t: f64| {
            amp * g / (g * g + omega * omega)
                * (g * (omega * t).sin() - omega * (omega * t).cos() + omega * (-g * t).exp())
        };
        let mut circle = ReferenceModel::new(gamma.clone(), ReferenceSignal::Circle { radius, omega, phase: 0.0 });
        let mut sin = ReferenceModel::new(gamma.clone(), ReferenceSignal::Sine { amplitude: 7.0, omega });
        let mut hold = ReferenceModel::new(gamma.clone(), ReferenceSignal::Hold);
        for m in [&mut circle, &mut sin, &mut hold] {
            m.start(0.0, &y0);
        }
        let mut worst = 0.0f64;
        for k in 1..=400 {
            // Uneven sample times, as the loop's frames with latency give.
            let t = k as f64 * 0.0333 + if k % 3 == 0 { 0.004 } else { 0.0 };
            let c = circle.advance_to(t).clone();
            let want = [y0[0] + step(gamma[0], t), y0[1] + sine(gamma[1], radius, t)];
            worst = worst.max((c[0] - want[0]).abs()).max((c[1] - want[1]).abs());
            let s = sin.advance_to(t).clone();
            for i in 0..2 {
                worst = worst.max((s[i] - y0[i] - sine(gamma[i], 7.0, t)).abs());
            }
            worst = worst.max((hold.advance_to(t) - &y0).amax());
        }
        // RK4 at ≤ 5 ms steps: measured 5e-10 px (margin 20×); a 1/γ slip would be tens of px.
        assert!(worst < 1e-8, "largest deviation from the closed form: {worst} px");
    }
}
