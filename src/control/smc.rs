use nalgebra::DVector;

use super::{
    ControlStep, Controller, Modulation, MonitoringFunction, PreCompensators, ReferenceModel, Switch, UnitVectorControl,
};

/// The paper's controller: unit vector control (12) with modulation (8)/(10), the pre-compensator
/// S_q chosen by the monitoring function (13)–(15) from an ordered set, cycling.
#[derive(Debug, Clone)]
pub struct SmcMonitor {
    pub reference: ReferenceModel,
    pub modulation: Modulation,
    pub uvc: UnitVectorControl,
    pub precompensators: PreCompensators,
    pub monitor: MonitoringFunction,
    q: usize,
    /// Plant bound term b(t) = α₁(2|η̄|) + φ₁(y, t) of (8), supplied by the loop for plants that
    /// have one (0 for the visual servo).
    bound: f64,
}

impl SmcMonitor {
    /// `initial_q` is the index of the first pre-compensator (the "nominal" guess).
    pub fn new(
        reference: ReferenceModel,
        modulation: Modulation,
        uvc: UnitVectorControl,
        precompensators: PreCompensators,
        monitor: MonitoringFunction,
        initial_q: usize,
    ) -> Self {
        let q = initial_q % precompensators.len();
        SmcMonitor { reference, modulation, uvc, precompensators, monitor, q, bound: 0.0 }
    }

    /// Current pre-compensator index.
    pub fn q(&self) -> usize {
        self.q
    }

    /// Set the plant bound term α₁(2|η̄|) + φ₁(y, t) used by the next [`Controller::step`].
    pub fn set_bound(&mut self, bound: f64) {
        self.bound = bound.max(0.0);
    }

    fn init(&mut self, t: f64, y: &DVector<f64>) {
        if !self.reference.started() {
            self.reference.start(t, y);
            self.monitor.start(t, 0.0);
        }
    }
}

impl Controller for SmcMonitor {
    fn dim(&self) -> usize {
        self.reference.dim()
    }

    fn name(&self) -> &str {
        "smc"
    }

    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.init(t, y);
        let ym = self.reference.advance_to(t).clone();
        let e = y - &ym;
        let e_norm = e.norm();
        let mon = self.monitor.update(t, e_norm);
        let switch = mon.switched.then(|| {
            let from = self.q;
            self.q = self.precompensators.next(from);
            Switch { t, k: self.monitor.k(), from, to: self.q }
        });
        let rho = self.modulation.rho(self.reference.am_y_plus_r(y, t).norm(), self.bound);
        let u = self.uvc.apply(self.precompensators.get(self.q), rho, &e);
        ControlStep { u, ym, e, e_norm, phi_m: mon.phi, q: self.q, k: self.monitor.k(), rho, switch }
    }

    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        self.init(t, last_y);
        let ym = self.reference.advance_to(t).clone();
        let e = last_y - &ym;
        ControlStep {
            u: DVector::zeros(self.dim()),
            e_norm: e.norm(),
            ym,
            e,
            phi_m: self.monitor.phi(t),
            q: self.q,
            k: self.monitor.k(),
            rho: 0.0,
            switch: None,
        }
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
                assert!(s.e_norm <= s.phi_m, "(16) violated at t = {t}");
                y += &s.u * (kp * dt);
                if t > 20.0 {
                    tail.push(s.e_norm);
                }
                last = Some(s);
            }
            let last = last.unwrap();
            let max_tail = tail.iter().cloned().fold(0.0, f64::max);
            // Discrete-time sliding: the error chatters in a band of about |k_p| ρ dt.
            assert!(max_tail < 0.2, "k_p = {kp}: tail max |e| = {max_tail}");
            assert!(last.k <= 1, "k_p = {kp}: {} switches", last.k);
            let s = c.precompensators.get(last.q)[(0, 0)];
            assert!(kp * s > 0.0, "final S_q must make −k_p S_q < 0");
        }
    }
}
