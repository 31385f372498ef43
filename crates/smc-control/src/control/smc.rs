use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use super::{
    ControlStep, Controller, Modulation, MonitoringFunction, NormObserver, PlantBounds, PreCompensators,
    ReferenceModel, Response, Switch, UnitVectorControl,
};

/// [`SwitchOrder::BestAligned`]: how long the S_q in use must have held before a re-alignment, s.
pub const REALIGN_AFTER_S: f64 = 2.0;
/// [`SwitchOrder::BestAligned`]: an S_q whose alignment is below this may be re-aligned
/// (cos 50°/√2: more than 50° off for an isotropic camera).
pub const REALIGN_BELOW: f64 = 0.4545;
/// [`SwitchOrder::BestAligned`]: by how much another S_q's alignment must be larger.
pub const REALIGN_MARGIN: f64 = 0.1;
/// [`SwitchOrder::BestAligned`]: the learned response is asked for a re-alignment at most this
/// often, s (the fit's memory is 1.5 s: asking at every sample adds nothing but its cost).
pub const REALIGN_EVERY_S: f64 = 0.5;

/// Which pre-compensator the monitor moves to when it switches (15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SwitchOrder {
    /// The next one in the set's order, cycling (the paper). It keeps the first S_q under which
    /// |e| stays below φ_m, however far from aligned: with the image-plane set, up to 90° off,
    /// and the unit vector control's chattering grows with the misalignment.
    #[default]
    Cycle,
    /// Beyond the paper: the one not yet tried in this round that the output's learned response
    /// K̂ ([`Response`]) says is best aligned — the largest
    /// [`PreCompensators::alignment`] of K̂ S_q — or, while there is no trusted K̂, the next
    /// untried one in the set's order. A round ends when every S_q has been tried, so every
    /// round still tries each S_q once, as the cycle does; only the order within a round
    /// follows the data.
    ///
    /// And where the monitor kept an S_q before K̂ could be trusted (the first commands often
    /// saturate the arm, and a saturated step teaches nothing): once the S_q in use has held
    /// for [`REALIGN_AFTER_S`], a trusted K̂ that gives it an alignment below
    /// [`REALIGN_BELOW`] while another S_q has at least [`REALIGN_MARGIN`] more moves to that
    /// one, counted as a switch (k advances, the interval restarts at |e|, as at (15)). With
    /// the image-plane set some S_q is within 45° (alignment ≥ cos 45°/√2 = 0.5 for an
    /// isotropic camera), above the threshold, so a run re-aligns at most about once, and the
    /// paper's argument for a finite number of switches still holds: a(k) grows with each.
    BestAligned,
}

/// The paper's controller: unit vector control (12) with modulation (8)/(10), the pre-compensator
/// S_q chosen by the monitoring function (13)–(15) from an ordered set, cycling. For plants with
/// an inverse system and φ₁ ≠ 0, [`SmcMonitor::with_bounds`] adds the norm observer (5) and the
/// bound terms of (8): ρ = c_d (c [α₁(2|η̄|) + φ₁(y, t) + |A_m y + r|]) + δ.
#[derive(Clone)]
pub struct SmcMonitor {
    /// The reference model (4).
    pub reference: ReferenceModel,
    /// The modulation (8)/(10).
    pub modulation: Modulation,
    /// The unit vector control (12).
    pub unit_vector: UnitVectorControl,
    /// The ordered set 𝒬 of pre-compensators.
    pub precompensators: PreCompensators,
    /// The monitoring function (13)–(15).
    pub monitor: MonitoringFunction,
    q: usize,
    /// Whether the monitor may switch S_q (false: `fixed-s`, S_q stays at the first one).
    switching: bool,
    /// (A2)–(A3) knowledge of the plant and the norm observer (5) it drives; None for the visual
    /// servo (no inverse system, φ₁ = 0).
    bounds: Option<(Arc<dyn PlantBounds>, NormObserver)>,
    /// Resume at the next measurement ([`Controller::resume`]).
    resume_pending: bool,
    /// Which S_q a switch moves to.
    order: SwitchOrder,
    /// For [`SwitchOrder::BestAligned`]: the S_q tried in this round (the one in use included).
    tried: Vec<bool>,
    /// For [`SwitchOrder::BestAligned`]: when a re-alignment was last considered.
    realign_checked: f64,
    /// A_m y + r of the modulation, reused each step.
    scratch: DVector<f64>,
}

impl std::fmt::Debug for SmcMonitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SmcMonitor")
            .field("modulation", &self.modulation)
            .field("unit_vector", &self.unit_vector)
            .field("precompensators", &self.precompensators)
            .field("monitor", &self.monitor)
            .field("q", &self.q)
            .field("order", &self.order)
            .field("eta_bar", &self.bounds.as_ref().map(|b| b.1.eta_bar))
            .finish()
    }
}

impl SmcMonitor {
    /// `initial_q` is the index of the first pre-compensator (the "nominal" guess).
    pub fn new(
        reference: ReferenceModel,
        modulation: Modulation,
        unit_vector: UnitVectorControl,
        precompensators: PreCompensators,
        monitor: MonitoringFunction,
        initial_q: usize,
    ) -> Self {
        let q = initial_q % precompensators.len();
        let mut tried = vec![false; precompensators.len()];
        tried[q] = true;
        SmcMonitor {
            reference,
            modulation,
            unit_vector,
            precompensators,
            monitor,
            q,
            switching: true,
            bounds: None,
            resume_pending: false,
            order: SwitchOrder::Cycle,
            tried,
            realign_checked: f64::NEG_INFINITY,
            scratch: DVector::zeros(0),
        }
    }

    /// Switch in this order (the paper's: [`SwitchOrder::Cycle`]).
    pub fn with_order(mut self, order: SwitchOrder) -> Self {
        self.order = order;
        self
    }

    /// The order its switches follow.
    pub fn order(&self) -> SwitchOrder {
        self.order
    }

    /// The S_q to re-align to at t, if any ([`SwitchOrder::BestAligned`]).
    fn realignment(&mut self, t: f64, response: Response) -> Option<usize> {
        if t - self.monitor.t_k() < REALIGN_AFTER_S || t < self.realign_checked + REALIGN_EVERY_S {
            return None;
        }
        self.realign_checked = t;
        let k = response()?;
        let now = self.precompensators.alignment(&k, self.q);
        let n = self.precompensators.len();
        let others = (1..n).map(|i| (self.q + i) % n);
        let best = best_aligned(&self.precompensators, &k, others)?;
        (now < REALIGN_BELOW && self.precompensators.alignment(&k, best) >= now + REALIGN_MARGIN).then_some(best)
    }

    /// The index a switch from q moves to (see [`SwitchOrder`]).
    fn next_q(&mut self, from: usize, response: Response) -> usize {
        let n = self.precompensators.len();
        if self.order == SwitchOrder::Cycle || n == 1 {
            return self.precompensators.next(from);
        }
        if self.tried.iter().all(|&t| t) {
            // A new round, from the S_q that just failed.
            self.tried.fill(false);
            self.tried[from] = true;
        }
        // The untried ones in the set's order after `from`: the first is the cycle's choice.
        let untried = (1..n).map(|i| (from + i) % n).filter(|&q| !self.tried[q]);
        let to = match response() {
            Some(k) => best_aligned(&self.precompensators, &k, untried),
            None => untried.into_iter().next(),
        }
        .unwrap_or_else(|| self.precompensators.next(from));
        self.tried[to] = true;
        to
    }

    /// The `fixed-s` baseline: the same unit vector control with S_q fixed at the first
    /// pre-compensator and no monitoring function (φ_m is not reported, nothing switches). It
    /// converges exactly when −K_p S_q is Hurwitz; the difference to `smc` is what the monitor
    /// adds.
    pub fn without_switching(mut self) -> Self {
        self.switching = false;
        self
    }

    /// Use the plant's bounds (A2)–(A3) in the modulation (8), with the norm observer (5).
    pub fn with_bounds(mut self, bounds: Arc<dyn PlantBounds>) -> Self {
        self.bounds = Some((bounds, NormObserver::default()));
        self
    }

    /// α₁(2|η̄|) + φ₁(y, t) of (8) at time t (advancing the norm observer), and η̄.
    fn bound_terms(&mut self, t: f64, y: &DVector<f64>) -> (f64, f64) {
        match &mut self.bounds {
            Some((b, obs)) => {
                let eta_bar = obs.advance(t, b.lambda_o(), b.phi_o(y, t));
                ((b.alpha1(2.0 * eta_bar) + b.phi1_bound(y, t)).max(0.0), eta_bar)
            }
            None => (0.0, 0.0),
        }
    }

    /// Current pre-compensator index.
    pub fn q(&self) -> usize {
        self.q
    }

    fn init(&mut self, t: f64, y: &DVector<f64>) {
        if !self.reference.started() {
            self.reference.start(t, y);
            self.monitor.start(t, 0.0);
        }
    }
}

/// The candidate with the largest alignment of K̂ S_q (the first of equals, in the order given).
fn best_aligned(set: &PreCompensators, k: &DMatrix<f64>, candidates: impl Iterator<Item = usize>) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for q in candidates {
        let a = set.alignment(k, q);
        if best.is_none_or(|(_, b)| a > b) {
            best = Some((q, a));
        }
    }
    best.map(|(q, _)| q)
}

/// `v`, at length `l` (reallocated only when its length differs).
fn resize(v: &mut DVector<f64>, l: usize) -> &mut DVector<f64> {
    if v.len() != l {
        *v = DVector::zeros(l);
    }
    v
}

impl Controller for SmcMonitor {
    fn dim(&self) -> usize {
        self.reference.dim()
    }

    fn name(&self) -> &str {
        if self.switching { "smc" } else { "fixed-s" }
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        let mut out = ControlStep::plain(DVector::zeros(0), DVector::zeros(0), DVector::zeros(0));
        self.step_into(t, y, &mut out);
        out
    }

    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        let mut out = ControlStep::plain(DVector::zeros(0), DVector::zeros(0), DVector::zeros(0));
        self.hold_into(t, last_y, &mut out);
        out
    }

    /// Without allocating once `out` and the scratch vector have the output's size.
    fn step_into(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep) {
        self.step_into_with_response(t, y, out, &|| None)
    }

    /// The response is asked for only at a switch under [`SwitchOrder::BestAligned`].
    fn step_into_with_response(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep, response: Response) {
        if std::mem::take(&mut self.resume_pending) {
            // The error the loss left (y against the running y_m) re-arms the monitor, and y_m
            // goes on from y: the catch-up toward w(t) is bounded by the re-armed φ_m, as the
            // transient after a switch is; q and k are kept.
            let d = resize(&mut self.scratch, y.len());
            d.copy_from(y);
            *d -= self.reference.advance_to(t);
            let left = d.norm();
            self.reference.ensure_started(t, y);
            self.monitor.rearm(t, left);
        }
        self.init(t, y);
        let l = y.len();
        resize(&mut out.ym, l).copy_from(self.reference.advance_to(t));
        let e = resize(&mut out.e, l);
        e.copy_from(y);
        *e -= &out.ym;
        let e_norm = out.e.norm();
        let mon = match self.switching {
            true => Some(self.monitor.update(t, e_norm)),
            false => None,
        };
        let mut switch = mon.filter(|m| m.switched).map(|_| {
            let from = self.q;
            self.q = self.next_q(from, response);
            Switch { t, k: self.monitor.k(), from, to: self.q }
        });
        let mut mon_phi = mon.map(|m| m.phi);
        let may_realign = switch.is_none() && self.switching && self.order == SwitchOrder::BestAligned;
        if let Some(to) = may_realign.then(|| self.realignment(t, response)).flatten() {
            let from = self.q;
            self.monitor.switch_now(t, e_norm);
            self.q = to;
            self.tried.fill(false);
            self.tried[to] = true;
            switch = Some(Switch { t, k: self.monitor.k(), from, to });
            mon_phi = Some(self.monitor.phi(t));
        }
        let (bound, eta_bar) = self.bound_terms(t, y);
        self.reference.am_y_plus_r_into(y, t, resize(&mut self.scratch, l));
        let rho = self.modulation.rho(self.scratch.norm(), bound);
        self.unit_vector.apply_into(self.precompensators.get(self.q), rho, &out.e, resize(&mut out.u, l));
        out.e_norm = e_norm;
        out.phi_m = mon_phi;
        out.q = self.q;
        out.k = self.monitor.k();
        out.rho = rho;
        out.eta_bar = eta_bar;
        out.switch = switch;
        out.reset = None;
    }

    fn hold_into(&mut self, t: f64, last_y: &DVector<f64>, out: &mut ControlStep) {
        self.init(t, last_y);
        let l = last_y.len();
        resize(&mut out.ym, l).copy_from(self.reference.advance_to(t));
        let e = resize(&mut out.e, l);
        e.copy_from(last_y);
        *e -= &out.ym;
        let (_, eta_bar) = self.bound_terms(t, last_y);
        resize(&mut out.u, l).fill(0.0);
        out.eta_bar = eta_bar;
        out.e_norm = out.e.norm();
        out.phi_m = self.switching.then(|| self.monitor.phi(t));
        out.q = self.q;
        out.k = self.monitor.k();
        out.rho = 0.0;
        out.switch = None;
        out.reset = None;
    }

    fn candidates(&self) -> Option<usize> {
        self.switching.then(|| self.precompensators.len())
    }

    fn resume(&mut self) {
        self.reference.resume();
        self.resume_pending = self.reference.started();
    }
}

#[cfg(test)]
mod tests {
    use super::super::ReferenceSignal;
    use super::*;

    /// The scalar plant ẏ = k_p u with unknown sign of k_p (the paper's SISO remark):
    /// with Q = {−1, +1} the loop converges for both signs, switching at most once.
    #[test]
    fn siso_unknown_sign_converges_for_both_signs() {
        for &kp in &[2.0f64, -2.0, 0.5, -0.5] {
            let reference = ReferenceModel::new(
                DVector::from_element(1, 1.0),
                ReferenceSignal::Sine { amplitude: 10.0, omega: 1.0 },
            );
            let mut c = SmcMonitor::new(
                reference,
                Modulation { c: 1.0 / kp.abs().min(0.5), c_d: 1.5, delta: 1.0 },
                UnitVectorControl { epsilon: 0.0 },
                PreCompensators::sign(),
                MonitoringFunction::new(0.9, 0.9, 1.0, 1.0, 1.0),
                0,
            );
            let dt = 0.001;
            let mut y = DVector::from_element(1, 3.0);
            let mut tail = Vec::new();
            let mut last = None;
            for n in 0..30_000 {
                let t = n as f64 * dt;
                let s = c.step(t, &y);
                assert!(Some(s.e_norm) <= s.phi_m, "(16) violated at t = {t}");
                y += &s.u * (kp * dt);
                if t > 20.0 {
                    tail.push(s.e_norm);
                }
                last = Some(s);
            }
            let last = last.unwrap();
            let max_tail = tail.iter().cloned().fold(0.0, f64::max);
            // Discrete-time sliding: the error chatters in a band of about |k_p| ρ dt.
            eprintln!("k_p = {kp}: tail max |e| = {max_tail:.4}, {} switches", last.k);
            // Measured 0.051 (|k_p| = 2) and 0.018 (|k_p| = 0.5).
            assert!(max_tail < 0.08, "k_p = {kp}: tail max |e| = {max_tail}");
            assert!(last.k <= 1, "k_p = {kp}: {} switches", last.k);
            let s = c.precompensators.get(last.q)[(0, 0)];
            assert!(kp * s > 0.0, "final S_q must make −k_p S_q < 0");
        }
    }

    /// A controller over the image-plane set with reflections in the given order.
    fn eight(order: SwitchOrder) -> SmcMonitor {
        let mut c = crate::control::paper_smc().with_order(order);
        c.precompensators = PreCompensators::with_reflections();
        c.tried = vec![false; 8];
        c.tried[0] = true;
        c
    }

    /// Without a trusted response the best-aligned order is the cycle; with one, each switch
    /// goes to the best-aligned untried S_q, and every round tries each S_q exactly once
    /// before any is tried again (whatever the response says), so a working one is reached
    /// within every round, as in the paper's cycle.
    #[test]
    fn best_aligned_switches_try_every_candidate_once_a_round() {
        let (mut cycle, mut blind) = (eight(SwitchOrder::Cycle), eight(SwitchOrder::BestAligned));
        for _ in 0..20 {
            let (a, b) = (cycle.q, blind.q);
            cycle.q = cycle.next_q(a, &|| None);
            blind.q = blind.next_q(b, &|| None);
            assert_eq!(cycle.q, blind.q);
        }
        let mut rng = crate::rng::Rng::new(7, 0);
        for trial in 0..200 {
            let mut c = eight(SwitchOrder::BestAligned);
            let mut chosen = Vec::new();
            for n in 0..60 {
                // A response that changes at every switch (a plant the fit keeps misjudging).
                let psi = (rng.uniform() - 0.5) * 6.4;
                let mirror = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
                let (sn, cs) = psi.sin_cos();
                let k = DMatrix::from_row_slice(2, 2, &[cs, -sn, mirror * sn, mirror * cs]);
                let from = c.q;
                c.q = c.next_q(from, &|| Some(k.clone()));
                assert_ne!(c.q, from, "trial {trial}: a switch stayed at {from}");
                if n == 0 {
                    let best = (1..8).map(|q| c.precompensators.alignment(&k, q)).fold(f64::MIN, f64::max);
                    assert_eq!(c.precompensators.alignment(&k, c.q), best, "trial {trial}: not the best aligned");
                }
                chosen.push(c.q);
            }
            // A round is the n − 1 = 7 S_q other than the one it starts from: any 14 switches in
            // a row reach every S_q.
            for w in chosen.windows(14) {
                let mut hit = [false; 8];
                w.iter().for_each(|&q| hit[q] = true);
                assert!(hit.iter().all(|&h| h), "trial {trial}: {w:?} misses an S_q");
            }
        }
    }

    /// The alignment of a rotation R(φ) against a rotation set is cos(φ + θ_q)/√2; scale-free;
    /// −∞ for a response of another size or a non-finite one.
    #[test]
    fn the_alignment_of_a_rotation_is_its_cosine() {
        let set = PreCompensators::image_plane();
        let theta = [-std::f64::consts::FRAC_PI_2, 0.0, std::f64::consts::FRAC_PI_2, std::f64::consts::PI];
        for deg in (-180..180).step_by(7) {
            let phi = (deg as f64).to_radians();
            let (s, c) = phi.sin_cos();
            for gain in [0.3, 1.0, 40.0] {
                let k = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]) * gain;
                for (q, tq) in theta.iter().enumerate() {
                    let want = (phi + tq).cos() / 2f64.sqrt();
                    assert!((set.alignment(&k, q) - want).abs() < 1e-12, "φ = {deg}°, q = {q}");
                }
            }
        }
        assert_eq!(set.alignment(&DMatrix::identity(3, 3), 0), f64::NEG_INFINITY);
        assert_eq!(set.alignment(&DMatrix::from_element(2, 2, f64::NAN), 0), f64::NEG_INFINITY);
        assert_eq!(set.alignment(&DMatrix::zeros(2, 2), 0), f64::NEG_INFINITY);
    }
}
