use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

use super::{ControlStep, Controller, EstimatorLimits, ReferenceModel, hold_reference};

/// How the image Jacobian Ĵ (Δy ≈ Ĵ Δx, Δx = u T the commanded displacement) is estimated on
/// line.
#[derive(Debug, Clone, PartialEq)]
pub enum JacobianEstimator {
    /// Broyden's rank-one update (Jägersand; Piepmeier et al.'s uncalibrated visual servoing):
    /// Ĵ ← Ĵ + α (Δy − Ĵ Δx) Δxᵀ / (Δxᵀ Δx), only when |Δx| ≥ `min_step` and while the
    /// condition number of the result stays below `cond_cap`.
    Broyden {
        /// α, the update's weight.
        alpha: f64,
        /// Smallest |Δx| that updates, mm.
        min_step: f64,
        /// Largest condition number of Ĵ accepted.
        cond_cap: f64,
    },
    /// A Kalman filter on the entries of Ĵ (Qian and Su's on-line estimation): state vec(Ĵ),
    /// random-walk model with covariance `q` I per sample, measurement Δy = (Δxᵀ ⊗ I) vec(Ĵ)
    /// with noise covariance `r` I.
    Kalman {
        /// Process noise per sample, (px/mm)².
        q: f64,
        /// Measurement noise of Δy, px².
        r: f64,
        /// Initial covariance of the entries after probing, (px/mm)².
        p0: f64,
    },
}

/// Model-free uncalibrated visual servoing: Ĵ from small probing motions at the start, then
/// refined on line by a [`JacobianEstimator`], and u = Ĵ⁺ [ẏ_m + λ (y_m − y)] — the law (23)
/// with the estimate in place of K_p. It knows its own command latency (`delay_frames` whole
/// frames), to pair each Δy with the command that produced it, and nothing of K_p or ψ.
#[derive(Debug, Clone)]
pub struct EstimatedJacobian {
    /// The reference model (4).
    pub reference: ReferenceModel,
    /// λ, 1/s.
    pub gain: f64,
    /// The estimator.
    pub estimator: JacobianEstimator,
    /// The current estimate Ĵ (l×l), once probing is done.
    pub jacobian: Option<DMatrix<f64>>,
    probe_speed: f64,
    probe_frames: usize,
    period: f64,
    /// A command issued at sample m moves y over the interval that ends at sample m + offset.
    offset: usize,
    cov: DMatrix<f64>,
    /// The last samples' y and the commands issued at them, newest last.
    history: VecDeque<(DVector<f64>, DVector<f64>)>,
    /// Samples since the start (probing counts them).
    n: usize,
    /// y at each sample of the probing phase.
    probe_y: Vec<DVector<f64>>,
    /// What Ĵ and u must be; beyond them Ĵ is dropped and probed again.
    pub limits: EstimatorLimits,
}

impl EstimatedJacobian {
    /// `probe_speed` (mm/s) along each axis for `probe_frames` samples; samples every `period`
    /// s; `delay_frames` whole frames of command latency.
    pub fn new(
        reference: ReferenceModel,
        gain: f64,
        estimator: JacobianEstimator,
        probe_speed: f64,
        probe_frames: usize,
        period: f64,
        delay_frames: usize,
    ) -> Self {
        let l = reference.dim();
        EstimatedJacobian {
            reference,
            gain,
            estimator,
            jacobian: None,
            probe_speed,
            probe_frames: probe_frames.max(1),
            period,
            offset: 1 + delay_frames,
            cov: DMatrix::zeros(l * l, l * l),
            history: VecDeque::new(),
            n: 0,
            probe_y: Vec::new(),
            limits: EstimatorLimits::default(),
        }
    }

    /// With these limits on Ĵ and u ([`EstimatorLimits`]).
    pub fn with_limits(mut self, limits: EstimatorLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Forget Ĵ and everything measured for it: the next sample starts probing again.
    fn reset(&mut self) {
        let l = self.dim();
        self.jacobian = None;
        self.cov = DMatrix::zeros(l * l, l * l);
        self.history.clear();
        self.probe_y.clear();
        self.n = 0;
    }

    /// The probing phase's command at this sample (y measured), or None once it is over (Ĵ
    /// is then set from the probes).
    fn probing(&mut self, y: &DVector<f64>) -> Option<DVector<f64>> {
        let l = self.dim();
        let n = self.n;
        self.n += 1;
        if self.jacobian.is_some() {
            return None;
        }
        // Each axis in turn, then wait until the last probe's motion is seen.
        self.probe_y.push(y.clone());
        let done_at = l * self.probe_frames - 1 + self.offset;
        if n >= done_at {
            let j = self.probed_jacobian();
            if let JacobianEstimator::Kalman { p0, .. } = self.estimator {
                self.cov = DMatrix::identity(l * l, l * l) * p0;
            }
            self.jacobian = Some(j);
            self.probe_y.clear();
            None
        } else {
            Some(self.probe(n).unwrap_or_else(|| DVector::zeros(l)))
        }
    }

    /// The probing command at sample n (None once the probes are over).
    fn probe(&self, n: usize) -> Option<DVector<f64>> {
        let l = self.reference.dim();
        let k = n / self.probe_frames;
        (k < l).then(|| {
            let mut u = DVector::zeros(l);
            u[k] = self.probe_speed;
            u
        })
    }

    /// Ĵ's columns from the probing phase: column k is the motion while probe k acted.
    fn probed_jacobian(&self) -> DMatrix<f64> {
        let (l, p, o) = (self.reference.dim(), self.probe_frames, self.offset);
        let step = self.probe_speed * p as f64 * self.period;
        DMatrix::from_fn(l, l, |r, k| (self.probe_y[(k + 1) * p - 1 + o][r] - self.probe_y[k * p - 1 + o][r]) / step)
    }

    /// One estimator update with the displacement Δx that produced Δy.
    fn update(&mut self, dy: &DVector<f64>, dx: &DVector<f64>) {
        let Some(j) = self.jacobian.as_mut() else { return };
        let l = dy.len();
        match self.estimator {
            JacobianEstimator::Broyden { alpha, min_step, cond_cap } => {
                let n2 = dx.norm_squared();
                if n2.sqrt() < min_step {
                    return;
                }
                let next = &*j + (dy - &*j * dx) * dx.transpose() * (alpha / n2);
                let sv = next.clone().singular_values();
                let (hi, lo) = (sv.max(), sv.min());
                if lo > 0.0 && hi / lo < cond_cap {
                    *j = next;
                }
            }
            JacobianEstimator::Kalman { q, r, .. } => {
                // x = vec(Ĵ) (column-major); Δy = H x with H = Δxᵀ ⊗ I.
                let h = DMatrix::from_fn(l, l * l, |row, c| if c % l == row { dx[c / l] } else { 0.0 });
                let p = &self.cov + DMatrix::identity(l * l, l * l) * q;
                let s = &h * &p * h.transpose() + DMatrix::identity(l, l) * r;
                let Some(s_inv) = s.try_inverse() else { return };
                let k = &p * h.transpose() * s_inv;
                let x = DVector::from_column_slice(j.as_slice());
                let x = &x + &k * (dy - &h * &x);
                self.cov = (DMatrix::identity(l * l, l * l) - &k * &h) * p;
                *j = DMatrix::from_column_slice(l, l, x.as_slice());
            }
        }
    }
}

impl Controller for EstimatedJacobian {
    fn dim(&self) -> usize {
        self.reference.dim()
    }

    fn name(&self) -> &str {
        match self.estimator {
            JacobianEstimator::Broyden { .. } => "broyden",
            JacobianEstimator::Kalman { .. } => "kalman",
        }
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.reference.ensure_started(t, y);
        let ym = self.reference.advance_to(t).clone();
        let e = y - &ym;
        let mut reset = None;
        let u = match self.probing(y) {
            Some(u) => u,
            None => {
                // Δy over the last interval, produced by the command issued `offset` samples ago.
                if self.history.len() >= self.offset {
                    let (y_prev, _) = &self.history[self.history.len() - 1];
                    let (_, u_then) = &self.history[self.history.len() - self.offset];
                    let (dy, dx) = (y - y_prev, u_then * self.period);
                    self.update(&dy, &dx);
                }
                let ym_dot = self.reference.am_y_plus_r(&ym, t);
                let j = self.jacobian.clone().unwrap_or_else(|| DMatrix::zeros(0, 0));
                // A collapsed Ĵ (non-finite, near singular, or asking for more than the arm
                // can do) is never used: it is dropped and probed again, and the reset counted.
                let u = match self
                    .limits
                    .check_gain(&j)
                    .map(Err)
                    .unwrap_or_else(|| j.pseudo_inverse(1e-9).map_err(|_| "no pseudo-inverse of the estimate"))
                {
                    Ok(j_pinv) => j_pinv * (ym_dot - &e * self.gain),
                    Err(why) => {
                        reset = Some(why);
                        DVector::zeros(e.len())
                    }
                };
                reset = reset.or_else(|| self.limits.check_command(&u));
                match reset {
                    None => u,
                    Some(_) => {
                        self.reset();
                        self.probing(y).unwrap_or_else(|| DVector::zeros(e.len()))
                    }
                }
            }
        };
        self.history.push_back((y.clone(), u.clone()));
        while self.history.len() > self.offset + 1 {
            self.history.pop_front();
        }
        ControlStep { reset, ..ControlStep::plain(u, ym, e) }
    }

    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        // No measurement: no command, and no Δy to pair with the commands before it.
        self.history.clear();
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

    /// ẏ = K_p u with any rotation in K_p, sampled with one frame of latency: the probes find
    /// K_p and both estimators keep the loop tracking, for every rotation.
    #[test]
    fn model_free_control_tracks_for_any_rotation() {
        let period = 1.0 / 30.0;
        for est in [
            JacobianEstimator::Broyden { alpha: 0.2, min_step: 1.0, cond_cap: 5e4 },
            JacobianEstimator::Kalman { q: 1e-4, r: 2.0, p0: 0.1 },
        ] {
            for deg in (0..360).step_by(45) {
                let (s, c) = (deg as f64).to_radians().sin_cos();
                let kp = DMatrix::from_row_slice(2, 2, &[0.7 * c, -0.7 * s, 0.6 * s, 0.6 * c]);
                let reference = ReferenceModel::new(
                    DVector::from_element(2, 1.0),
                    ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
                );
                let mut ctl = EstimatedJacobian::new(reference, 4.5, est.clone(), 100.0, 4, period, 1);
                let mut y = DVector::from_row_slice(&[330.0, 275.0]);
                let mut acting = DVector::zeros(2);
                let mut worst: f64 = 0.0;
                for n in 0..900 {
                    let st = ctl.step(n as f64 * period, &y);
                    // One frame of latency: this period moves under the previous command.
                    y += &kp * &acting * period;
                    acting = st.u;
                    if n >= 600 {
                        worst = worst.max(st.e_norm);
                    }
                }
                let j = ctl.jacobian.clone().unwrap();
                assert!((&j - &kp).norm() < 0.05 * kp.norm(), "{est:?} {deg}°: Ĵ = {j} vs K_p = {kp}");
                assert!(worst < 2.0, "{est:?} {deg}°: tail |e| {worst}");
            }
        }
    }
}
