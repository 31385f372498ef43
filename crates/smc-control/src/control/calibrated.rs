use nalgebra::{DMatrix, DVector};

use super::{ControlStep, Controller, ReferenceModel, hold_reference};

/// The paper's calibrated law (23), the baseline the monitoring function is measured against:
/// u = K̂_p⁻¹ [ẏ_m + K (y_m − y)], K = k I, with K̂_p the *nominal* high-frequency gain (for the
/// visual servo: the camera model (21) at the nominal angle ψ̂, not the true ψ).
///
/// With the true K_p = λ D R(ψ) and K̂_p = λ D R(ψ̂), K_p K̂_p⁻¹ = λ D R(ψ − ψ̂) (λ D)⁻¹ is similar to
/// R(ψ − ψ̂), so the error dynamics ė = −K_p K̂_p⁻¹ K e + (I − K_p K̂_p⁻¹) ẏ_m are stable exactly
/// when cos(ψ − ψ̂) > 0; inside that half the feedforward mismatch (I − R(ψ − ψ̂)) ẏ_m leaves a
/// tracking bias that grows as |ψ − ψ̂| → π/2. The paper: "the camera orientation error ψ must
/// be restricted to (−π/2, π/2)".
#[derive(Debug, Clone)]
pub struct Calibrated {
    /// The reference model (4), for y_m and ẏ_m = A_m y_m + r.
    pub reference: ReferenceModel,
    /// k of K = k I, 1/s.
    pub gain: f64,
    kp_inv: DMatrix<f64>,
}

impl Calibrated {
    /// The law with the nominal gain `kp_nominal` (l×l); None if it is singular.
    pub fn new(reference: ReferenceModel, gain: f64, kp_nominal: &DMatrix<f64>) -> Option<Self> {
        let kp_inv = kp_nominal.clone().try_inverse()?;
        (kp_inv.nrows() == reference.dim()).then_some(Calibrated { reference, gain, kp_inv })
    }
}

impl Controller for Calibrated {
    fn dim(&self) -> usize {
        self.reference.dim()
    }

    fn name(&self) -> &str {
        "calibrated"
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.reference.ensure_started(t, y);
        let ym = self.reference.advance_to(t).clone();
        let ym_dot = self.reference.am_y_plus_r(&ym, t);
        let e = y - &ym;
        let u = &self.kp_inv * (ym_dot - &e * self.gain);
        ControlStep::plain(u, ym, e)
    }

    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        hold_reference(&mut self.reference, t, last_y)
    }

    fn resume(&mut self) {
        self.reference.resume();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ReferenceSignal;

    /// ẏ = K_p u with K_p = R(Δ) K̂_p: e → 0 exactly when K̂_p is right (Δ = 0), converges with a
    /// bias for |Δ| < π/2, and diverges for |Δ| > π/2.
    #[test]
    fn stable_exactly_where_the_nominal_gain_is_within_ninety_degrees() {
        let kp_hat = DMatrix::from_row_slice(2, 2, &[0.7, 0.0, 0.0, 0.6]);
        let tail_error = |delta: f64| {
            let (s, c) = delta.sin_cos();
            let kp = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]) * &kp_hat;
            let reference = ReferenceModel::new(
                DVector::from_element(2, 1.0),
                ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
            );
            let mut ctl = Calibrated::new(reference, 3.0, &kp_hat).unwrap();
            let mut y = DVector::from_row_slice(&[330.0, 275.0]);
            let dt = 0.001;
            let mut worst: f64 = 0.0;
            for n in 0..20_000 {
                let step = ctl.step(n as f64 * dt, &y);
                y += &kp * &step.u * dt;
                if n >= 15_000 {
                    worst = worst.max(step.e_norm);
                }
                if !y.iter().all(|v| v.abs() < 1e6) {
                    return f64::INFINITY;
                }
            }
            worst
        };
        // The right gain: only the sampling lag of the 1 ms Euler loop (measured 0.0022).
        assert!(tail_error(0.0) < 0.005, "right gain: {}", tail_error(0.0));
        let (small, edge) = (tail_error(0.3), tail_error(1.3));
        eprintln!("calibrated: tail |e| {small:.3} at Δ = 0.3 rad, {edge:.3} at 1.3 rad");
        // Measured 2.21 and 10.7: the bias grows toward the edge of the stable half.
        assert!(small < 3.0 && edge > 3.0 * small, "bias {small} at 0.3 rad, {edge} at 1.3 rad");
        for delta in [1.7, 2.5, -2.0, std::f64::consts::PI] {
            assert!(tail_error(delta) > 1e3, "Δ = {delta}: should diverge, tail |e| {}", tail_error(delta));
        }
    }
}
