use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

use super::{ControlStep, Controller, EstimatorLimits, Response, SmcMonitor, is_hurwitz};

/// The constants of [`SmcRefined`] (`controller.kind = "smc-refined"`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refinement {
    /// Seconds of data since the last switch (or fallback) before the estimate may be used.
    pub settle: f64,
    /// Time constant of the estimator's exponential forgetting, s (∞: every sample since the
    /// last reset weighs the same).
    pub memory: f64,
    /// λ of the refined law (R2), 1/s.
    pub gain: f64,
    /// κ ∈ (0, 1): the refined law acts only while |e| < κ φ_m; at κ φ_m the unit vector
    /// control (12) takes over again.
    pub fallback: f64,
    /// Largest condition number of the regressor's Gram matrix for a usable estimate.
    pub max_cond: f64,
    /// Smallest variance of the commanded displacement X in its least spread direction, mm²:
    /// below it the data cannot tell K_p's columns apart.
    pub min_excitation: f64,
    /// Fit a drift d of the image (ẏ = K_p u + d) beside K_p, and feed it forward.
    pub drift: bool,
}

impl Default for Refinement {
    fn default() -> Self {
        Refinement {
            settle: 2.0,
            memory: 1.0,
            gain: 3.0,
            fallback: 0.5,
            max_cond: 100.0,
            min_excitation: 1.0,
            drift: true,
        }
    }
}

/// Least squares for K_p from y(t_n) ≈ K_p X(t_n) + d (t_n − t₀) + b over the samples since the
/// last reset at t₀ (R1), X(t) = ∫_{t₀}^{t} u the commanded displacement, with optional
/// exponential forgetting. The drift d (the image moving without the arm, e.g. a turning
/// camera) is fitted only when asked. Kept as weighted sums of z = [X; t − t₀] and y, centred
/// when solved: [K̂ d̂] = Cov(y, z) Cov(z)⁻¹.
#[derive(Debug, Clone)]
struct KpLeastSquares {
    /// Whether z carries the time (the drift is fitted).
    drift: bool,
    /// X(t) at the last sample, mm.
    x: DVector<f64>,
    /// Σ w, Σ w z, Σ w y, Σ w z zᵀ, Σ w y zᵀ.
    w: f64,
    sz: DVector<f64>,
    sy: DVector<f64>,
    szz: DMatrix<f64>,
    syz: DMatrix<f64>,
    /// Time of the first sample since the reset.
    since: Option<f64>,
}

/// What the fit gives: K̂_p and the drift d̂ (px/s; zero when not fitted).
type Fit = (DMatrix<f64>, DVector<f64>);

impl KpLeastSquares {
    fn new(l: usize, drift: bool) -> Self {
        let m = l + drift as usize;
        KpLeastSquares {
            drift,
            x: DVector::zeros(l),
            w: 0.0,
            sz: DVector::zeros(m),
            sy: DVector::zeros(l),
            szz: DMatrix::zeros(m, m),
            syz: DMatrix::zeros(l, m),
            since: None,
        }
    }

    fn reset(&mut self) {
        *self = KpLeastSquares::new(self.x.len(), self.drift);
    }

    /// A sample y at t, the plant having moved by `dx` since the one before.
    fn add(&mut self, t: f64, y: &DVector<f64>, dx: &DVector<f64>, forget: f64) {
        let t0 = *self.since.get_or_insert(t);
        if t > t0 {
            self.x += dx;
        }
        let l = self.x.len();
        let z = DVector::from_fn(self.sz.len(), |i, _| if i < l { self.x[i] } else { t - t0 });
        self.w = self.w * forget + 1.0;
        self.sz = &self.sz * forget + &z;
        self.sy = &self.sy * forget + y;
        self.szz = &self.szz * forget + &z * z.transpose();
        self.syz = &self.syz * forget + y * z.transpose();
    }

    /// The fit, when the data since the reset is long enough and spreads X in every direction
    /// (also apart from the time, when the drift is fitted).
    fn estimate(&self, t: f64, r: &Refinement) -> Option<Fit> {
        if t - self.since? < r.settle || self.w < 3.0 {
            return None;
        }
        let l = self.x.len();
        let (zm, ym) = (&self.sz / self.w, &self.sy / self.w);
        let czz = &self.szz / self.w - &zm * zm.transpose();
        let cyz = &self.syz / self.w - &ym * zm.transpose();
        // How X spreads once the time's share is taken out (the Schur complement).
        let cxx = czz.view((0, 0), (l, l)).into_owned();
        let spread = if self.drift {
            let ctt = czz[(l, l)];
            if ctt <= 0.0 {
                return None;
            }
            let cxt = czz.view((0, l), (l, 1)).into_owned();
            cxx - &cxt * cxt.transpose() / ctt
        } else {
            cxx
        };
        let ev = spread.symmetric_eigenvalues();
        let (lo, hi) = (ev.min(), ev.max());
        if lo <= 0.0 || hi / lo > r.max_cond || lo < r.min_excitation {
            return None;
        }
        let theta = cyz * czz.try_inverse()?;
        if !theta.iter().all(|v| v.is_finite()) {
            return None;
        }
        let k = theta.columns(0, l).into_owned();
        let d = if self.drift { theta.column(l).into_owned() } else { DVector::zeros(l) };
        Some((k, d))
    }
}

/// The fit the refined law uses.
#[derive(Debug, Clone)]
struct Estimate {
    kp: DMatrix<f64>,
    inv: DMatrix<f64>,
    drift: DVector<f64>,
}

/// What the refined controller is doing at a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefinedMode {
    /// The paper's unit vector control with the monitor's S_q (collecting data).
    UnitVector,
    /// The refined law (R2) with the estimate K̂_p.
    Refined,
}

/// `smc-refined`: the paper's [`SmcMonitor`] — the same reference model, modulation, unit
/// vector control and monitoring function, deciding every switch — with a refined law that
/// takes over once the data since the last switch pins K_p down, and hands back to the unit
/// vector control as soon as |e| nears φ_m.
///
/// (R1) Between samples t' < t the plant moves Δy = y(t) − y(t') ≈ K_p Δx with
/// Δx = ∫_{t'}^{t} u(s) ds, the integral over the commands as they act, each L after it was
/// issued (the controller knows its own latency, as the paper's loop does). K̂_p is the least
/// squares fit over the samples since the last switch (or fallback). With L ≥ T the command in
/// Δx was issued before either sample, so the measurement noise in Δy is independent of Δx
/// and the fit is unbiased.
///
/// (R2) Once K̂_p is trustworthy (≥ `settle` s of data, the Gram matrix well conditioned, and
/// −K̂_p S_q Hurwitz — the estimate confirms the monitor's choice), the command issued at t,
/// which acts over [t + L, t + L + T), is
///   ŷ(t + L) = y(t) + K̂_p ∫_t^{t+L} u (the commands already on their way),
///   u = K̂_p⁻¹ [(y_m(t + L + T) − y_m(t + L)) / T − λ (ŷ(t + L) − y_m(t + L))],
/// clipped to |u| ≤ ρ (8)/(10): feedforward of the reference model's motion over the interval
/// the command acts in, and a proportional correction of the predicted error. With K̂_p = K_p
/// the sampled error obeys ε_{k+1} = (1 − λT) ε_k + noise: no chattering, no latency lag, and
/// the noise σ enters the true error as σ √(λT/(2 − λT)).
///
/// The guarantee: the monitor sees every sample's |e| exactly as in `smc` and alone decides
/// the switches, so |e| < φ_m at every sample (16) as for smc. The refined law acts only while
/// |e| < κ φ_m; at κ φ_m the paper's unit vector control acts with the monitor's S_q (and the
/// estimate starts afresh), so the error's growth toward φ_m is met by the paper's law, which
/// either brings it back or lets the monitor switch. Switches stop as in `smc`: a switch needs
/// |e| to reach φ_m, and each of the finitely many switches the paper's argument allows resets
/// the estimate. Beyond the paper it assumes ẏ ≈ K_p u over a sample (true for the visual
/// servo; for (1)–(2) with large φ₁ the fit is biased, and the fallback takes over).
#[derive(Debug, Clone)]
pub struct SmcRefined {
    /// The paper's controller, whose unit vector control is the fallback.
    pub smc: SmcMonitor,
    /// The refinement's constants.
    pub refinement: Refinement,
    period: f64,
    latency: f64,
    ls: KpLeastSquares,
    /// The commands issued, (time, u), oldest first: enough to integrate u back to `last`.
    commands: VecDeque<(f64, DVector<f64>)>,
    /// The last measurement (time, y).
    last: Option<(f64, DVector<f64>)>,
    /// The estimate in use: K̂_p, its inverse, and the drift d̂.
    kp_hat: Option<Estimate>,
    mode: RefinedMode,
    refined_samples: u64,
    /// What the estimate and the refined command must be ([`EstimatorLimits`]).
    pub limits: EstimatorLimits,
}

impl SmcRefined {
    /// The paper's `smc` with the refinement, sampling every `period` s with command latency
    /// `latency` s.
    pub fn new(smc: SmcMonitor, refinement: Refinement, period: f64, latency: f64) -> Self {
        let l = smc.reference.dim();
        SmcRefined {
            smc,
            refinement,
            period,
            latency,
            ls: KpLeastSquares::new(l, refinement.drift),
            commands: VecDeque::new(),
            last: None,
            kp_hat: None,
            mode: RefinedMode::UnitVector,
            refined_samples: 0,
            limits: EstimatorLimits::default(),
        }
    }

    /// With these limits on the estimate and the refined command.
    pub fn with_limits(mut self, limits: EstimatorLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The mode of the last sample.
    pub fn mode(&self) -> RefinedMode {
        self.mode
    }

    /// The estimate K̂_p in use (None while the unit vector control acts).
    pub fn kp_hat(&self) -> Option<&DMatrix<f64>> {
        self.kp_hat.as_ref().map(|e| &e.kp)
    }

    /// Samples at which the refined law acted.
    pub fn refined_samples(&self) -> u64 {
        self.refined_samples
    }

    /// ∫_a^b u(s) ds over the issued commands, each acting from its issue time + L until the
    /// next one's.
    fn displacement(&self, a: f64, b: f64) -> DVector<f64> {
        let mut dx = DVector::zeros(self.smc.reference.dim());
        for (i, (t, u)) in self.commands.iter().enumerate() {
            let start = t + self.latency;
            let end = self.commands.get(i + 1).map_or(f64::INFINITY, |(tn, _)| tn + self.latency);
            let span = end.min(b) - start.max(a);
            if span > 0.0 {
                dx.axpy(span, u, 1.0);
            }
        }
        dx
    }

    fn restart(&mut self) {
        self.ls.reset();
        self.kp_hat = None;
    }

    /// (R1): the sample (t, y), with the displacement since the last one.
    fn learn(&mut self, t: f64, y: &DVector<f64>) {
        let dx = match &self.last {
            Some((t0, _)) if t > *t0 => self.displacement(*t0, t),
            Some(_) => return,
            None => DVector::zeros(y.len()),
        };
        let forget = match (&self.last, self.refinement.memory.is_finite()) {
            (Some((t0, _)), true) => (-(t - t0) / self.refinement.memory).exp(),
            _ => 1.0,
        };
        self.ls.add(t, y, &dx, forget);
    }

    /// (R2).
    fn refined_command(&self, t: f64, y: &DVector<f64>, est: &Estimate) -> DVector<f64> {
        let (l, tt) = (self.latency, self.period);
        let y_hat = y + &est.kp * self.displacement(t, t + l) + &est.drift * l;
        let mut reference = self.smc.reference.clone();
        let ym_a = reference.advance_to(t + l).clone();
        let ym_b = reference.advance_to(t + l + tt).clone();
        &est.inv * ((ym_b - &ym_a) / tt - &est.drift - (y_hat - ym_a) * self.refinement.gain)
    }

    fn remember(&mut self, t: f64, y: Option<&DVector<f64>>, u: &DVector<f64>) {
        self.commands.push_back((t, u.clone()));
        if let Some(y) = y {
            self.last = Some((t, y.clone()));
        }
        // Keep the commands that still act after the older of the last measurement and now.
        let keep_from = self.last.as_ref().map_or(t, |(t0, _)| t0.min(t));
        while self.commands.len() > 1 && self.commands[1].0 + self.latency <= keep_from {
            self.commands.pop_front();
        }
    }
}

impl SmcRefined {
    /// A step: the paper's controller, then the refined law where it may act.
    fn step_responding(&mut self, t: f64, y: &DVector<f64>, response: Response) -> ControlStep {
        self.learn(t, y);
        // The paper's controller, unchanged: e, the monitor's verdict, the switch, ρ, and the
        // unit vector control with the (possibly new) S_q.
        let mut step = ControlStep::plain(DVector::zeros(0), DVector::zeros(0), DVector::zeros(0));
        self.smc.step_into_with_response(t, y, &mut step, response);
        let phi = step.phi_m.unwrap_or(f64::INFINITY);
        let near_phi = step.e_norm >= self.refinement.fallback * phi;
        if step.switch.is_some() || (near_phi && self.mode == RefinedMode::Refined) {
            self.restart();
        }
        if !near_phi {
            // The estimate is refreshed every sample; the refined law starts only on one that
            // confirms the monitor's S_q, and keeps a good estimate through poorly exciting
            // stretches.
            let s = self.smc.precompensators.get(step.q);
            let fresh = self
                .ls
                .estimate(t, &self.refinement)
                .filter(|(k, _)| self.kp_hat.is_some() || is_hurwitz(&-(k * s)))
                .and_then(|(kp, drift)| kp.clone().try_inverse().map(|inv| Estimate { kp, inv, drift }));
            if fresh.is_some() {
                self.kp_hat = fresh;
            }
        }
        // A non-finite or ill-conditioned estimate, or a non-finite refined command, is
        // dropped with the data behind it: the unit vector control acts, counted as a reset.
        let refined = match (&self.kp_hat, near_phi) {
            (Some(est), false) => Some(self.refined_command(t, y, est)).filter(|u| {
                step.reset = self
                    .limits
                    .check_gain(&est.kp)
                    .or_else(|| u.iter().any(|v| !v.is_finite()).then_some("non-finite command"));
                step.reset.is_none()
            }),
            _ => None,
        };
        if step.reset.is_some() {
            self.restart();
        }
        self.mode = match refined {
            Some(u) => {
                let n = u.norm();
                step.u = if n > step.rho && n > 0.0 { u * (step.rho / n) } else { u };
                self.refined_samples += 1;
                RefinedMode::Refined
            }
            _ => RefinedMode::UnitVector,
        };
        self.remember(t, Some(y), &step.u);
        step
    }
}

impl Controller for SmcRefined {
    fn dim(&self) -> usize {
        self.smc.dim()
    }

    fn name(&self) -> &str {
        "smc-refined"
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.step_responding(t, y, &|| None)
    }

    /// The monitor's [`SwitchOrder::BestAligned`](super::SwitchOrder) asks the response.
    fn step_into_with_response(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep, response: Response) {
        *out = self.step_responding(t, y, response);
    }
    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        let step = self.smc.hold(t, last_y);
        self.remember(t, None, &step.u);
        step
    }

    fn resume(&mut self) {
        self.smc.resume();
    }

    fn coasting(&mut self, t: f64, u: &DVector<f64>) {
        // The displacement (R1) integrates what acted.
        if let Some(last) = self.commands.back_mut().filter(|(tc, _)| *tc == t) {
            last.1 = u.clone();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{
        Modulation, MonitoringFunction, PreCompensators, ReferenceModel, ReferenceSignal, UnitVectorControl,
    };
    use super::*;

    fn controller(period: f64, latency: f64) -> SmcRefined {
        let reference = ReferenceModel::new(
            DVector::from_element(2, 1.0),
            ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
        );
        let smc = SmcMonitor::new(
            reference,
            Modulation::default(),
            UnitVectorControl::default(),
            PreCompensators::image_plane(),
            MonitoringFunction::paper(),
            0,
        );
        SmcRefined::new(smc, Refinement::default(), period, latency)
    }

    /// ẏ = K_p u sampled at 30 fps with the paper's 35 ms latency, no noise: for every rotation
    /// the refined law takes over, its K̂_p is K_p, and the tail error is far below the unit
    /// vector control's chattering (about 1 px).
    #[test]
    fn refined_law_takes_over_and_estimates_kp_for_any_rotation() {
        let (period, latency, sub) = (1.0 / 30.0, 0.035, 200);
        for deg in (-180..180).step_by(30) {
            let (s, c) = (deg as f64).to_radians().sin_cos();
            let kp = DMatrix::from_row_slice(2, 2, &[0.62 * c, -0.62 * s, 0.6 * s, 0.6 * c]);
            let mut ctl = controller(period, latency);
            let mut y = DVector::from_row_slice(&[330.0, 275.0]);
            // (act time, u) queue: each command acts from its issue time + L.
            let mut queue: VecDeque<(f64, DVector<f64>)> = VecDeque::new();
            let mut u_now = DVector::zeros(2);
            let mut worst: f64 = 0.0;
            for n in 0..1200 {
                let t = n as f64 * period;
                let st = ctl.step(t, &y);
                assert!(st.e_norm < st.phi_m.unwrap(), "{deg}°: (16) at t = {t}");
                queue.push_back((t + latency, st.u.clone()));
                let h = period / sub as f64;
                for i in 0..sub {
                    let tau = t + i as f64 * h;
                    while queue.front().is_some_and(|(ta, _)| *ta <= tau + 1e-12) {
                        u_now = queue.pop_front().unwrap().1;
                    }
                    y += &kp * &u_now * h;
                }
                if n >= 900 {
                    worst = worst.max(st.e_norm);
                }
            }
            assert_eq!(ctl.mode(), RefinedMode::Refined, "{deg}°");
            let k = ctl.kp_hat().unwrap();
            assert!((k - &kp).norm() < 0.02 * kp.norm(), "{deg}°: K̂ = {k} vs K_p = {kp}");
            assert!(worst < 0.1, "{deg}°: tail max |e| {worst}");
        }
    }
}
