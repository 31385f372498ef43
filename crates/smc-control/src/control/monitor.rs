/// The monitoring function (13)–(15). On [t_k, t_{k+1}):
/// φ_k(t) = |e(t_k)| e^{−λ_m (t − t_k)} + a(k) e^{−λ_c t} + offset, a(k) = a₀ + a₁ k.
/// At the first sample t > t_k where |e(t)| ≥ φ_k(t), the pre-compensator index advances,
/// k ← k + 1 and t_{k+1} ← t (15), so |e| ≤ φ_m holds at every sample (16).
///
/// The paper uses a(k) = k + 1, λ_m = λ_c = 0.9 and adds a constant 15 px against noise.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitoringFunction {
    /// λ_m of (13).
    pub lambda_m: f64,
    /// λ_c of (13).
    pub lambda_c: f64,
    /// Constant added to φ_m against measurement noise.
    pub offset: f64,
    /// a(k) = a0 + a1·k: a0.
    pub a0: f64,
    /// a(k) = a0 + a1·k: a1 (> 0, so a(k) grows without bound).
    pub a1: f64,
    k: usize,
    t_k: f64,
    e_tk: f64,
}

/// The monitor's verdict at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorStep {
    /// φ_m(t), after a switch at this sample if there was one.
    pub phi: f64,
    /// Whether |e(t)| reached φ_k(t), so the index must advance now.
    pub switched: bool,
}

impl MonitoringFunction {
    /// A monitor with λ_m, λ_c, the offset and a(k) = a0 + a1·k.
    pub fn new(lambda_m: f64, lambda_c: f64, offset: f64, a0: f64, a1: f64) -> Self {
        MonitoringFunction { lambda_m, lambda_c, offset, a0, a1, k: 0, t_k: 0.0, e_tk: 0.0 }
    }

    /// The paper's constants: λ_m = λ_c = 0.9, a(k) = k + 1, offset 15 px.
    pub fn paper() -> Self {
        Self::new(0.9, 0.9, 15.0, 1.0, 1.0)
    }

    /// Start the first interval at t₀ with |e(t₀)|.
    pub fn start(&mut self, t0: f64, e_norm: f64) {
        self.k = 0;
        self.t_k = t0;
        self.e_tk = e_norm;
    }

    /// a(k).
    pub fn a(&self, k: usize) -> f64 {
        self.a0 + self.a1 * k as f64
    }

    /// Number of switches so far.
    pub fn k(&self) -> usize {
        self.k
    }

    /// φ_k(t) for the current interval (13)–(14).
    pub fn phi(&self, t: f64) -> f64 {
        self.e_tk * (-self.lambda_m * (t - self.t_k)).exp() + self.a(self.k) * (-self.lambda_c * t).exp() + self.offset
    }

    /// Re-arm at a measurement that follows a loss of the target (see [`crate::sim::LossPolicy`]):
    /// the interval restarts at t as at a switch (15), without advancing the index or k —
    /// e(t_k) ← max(|e(t)|, the decayed |e(t_k)|), t_k ← t — so φ_k(t) ≥ |e(t)| + offset and
    /// never below the bound before. An error that grew while nothing was measured (u = 0, the
    /// reference moving on) is not counted against the pre-compensator; from t on the monitor
    /// judges the controller as after a switch, so (16) holds at every sample it judges, and
    /// a wrong S_q is still caught by the growth of |e| on the measured samples that follow.
    pub fn rearm(&mut self, t: f64, e_norm: f64) {
        let decayed = self.e_tk * (-self.lambda_m * (t - self.t_k)).exp();
        self.e_tk = e_norm.max(decayed);
        self.t_k = t;
    }

    /// A switch that (15) did not force (a re-alignment, [`crate::control::SwitchOrder`]): the
    /// index advances and the interval restarts at t with |e(t)|, as at a switch.
    pub fn switch_now(&mut self, t: f64, e_norm: f64) {
        self.k += 1;
        self.t_k = t;
        self.e_tk = e_norm;
    }

    /// The start of the current interval, t_k (the last switch, start or re-arm).
    pub fn t_k(&self) -> f64 {
        self.t_k
    }

    /// Evaluate at a sample: switch if |e(t)| ≥ φ_k(t) and t > t_k (15).
    pub fn update(&mut self, t: f64, e_norm: f64) -> MonitorStep {
        let switched = t > self.t_k && e_norm >= self.phi(t);
        if switched {
            self.k += 1;
            self.t_k = t;
            self.e_tk = e_norm;
        }
        MonitorStep { phi: self.phi(t), switched }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switches_when_error_reaches_phi_and_stays_below_after() {
        let mut m = MonitoringFunction::paper();
        m.start(0.0, 0.0);
        assert!(!m.update(0.0, 100.0).switched, "no switch at t_k itself");
        let s = m.update(0.1, 3.0);
        assert!(!s.switched && (s.phi - (15.0 + (-0.09f64).exp())).abs() < 1e-12);
        let s = m.update(0.2, 40.0);
        assert!(s.switched && s.phi > 40.0 && m.k() == 1);
        // a(1) = 2: the bound at the new interval includes 2 e^{−λ_c t}.
        assert!((s.phi - (40.0 + 2.0 * (-0.18f64).exp() + 15.0)).abs() < 1e-12);
    }

    /// A re-arm restarts the interval at the error it is given, never lowers the bound, and
    /// keeps k; a later growth still switches.
    #[test]
    fn rearm_restarts_the_interval_without_a_switch() {
        for (e_before, e_at) in [(3.0, 80.0), (50.0, 2.0), (0.0, 0.0)] {
            let mut m = MonitoringFunction::paper();
            m.start(0.0, e_before);
            let before = m.phi(5.0);
            m.rearm(5.0, e_at);
            assert_eq!(m.k(), 0);
            assert!(m.phi(5.0) >= before && m.phi(5.0) >= e_at + 15.0);
            assert!(!m.update(5.0, e_at).switched, "no switch at the re-arm");
            // Decaying slower than λ_m from there is caught.
            assert!(m.update(8.0, e_at.max(1.0) + 16.0).switched);
        }
    }
}
