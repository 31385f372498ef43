use std::sync::Arc;

use nalgebra::DVector;

use super::{
    ControlStep, Controller, Modulation, MonitoringFunction, NormObserver, PlantBounds, PreCompensators,
    ReferenceModel, Switch, UnitVectorControl,
};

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
            scratch: DVector::zeros(0),
        }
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
        let switch = mon.filter(|m| m.switched).map(|_| {
            let from = self.q;
            self.q = self.precompensators.next(from);
            Switch { t, k: self.monitor.k(), from, to: self.q }
        });
        let (bound, eta_bar) = self.bound_terms(t, y);
        self.reference.am_y_plus_r_into(y, t, resize(&mut self.scratch, l));
        let rho = self.modulation.rho(self.scratch.norm(), bound);
        self.unit_vector.apply_into(self.precompensators.get(self.q), rho, &out.e, resize(&mut out.u, l));
        out.e_norm = e_norm;
        out.phi_m = mon.map(|m| m.phi);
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
}
