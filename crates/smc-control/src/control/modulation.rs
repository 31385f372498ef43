/// Modulation function of (8)/(10): ρ = c_d · c · (b + |A_m y + r|) + δ, where c ≥ |K_p⁻¹|
/// (A1)(ii), c_d ≥ 1 absorbs the rest of (10), δ > 0 makes the sliding mode reached in finite
/// time, and b = α₁(2|η̄|) + φ₁(y, t) is the plant's bound term (zero for the visual servo,
/// where φ₁ = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Modulation {
    /// c ≥ |K_p⁻¹| of (A1)(ii).
    pub c: f64,
    /// c_d of (10).
    pub c_d: f64,
    /// δ of (10) (> 0: sliding reached in finite time).
    pub delta: f64,
}

impl Default for Modulation {
    /// The documented defaults (README, "Scenario format"): c = 2 mm/px (≥ |K_p⁻¹| = 1.644), c_d = 1.5, δ = 5 mm/s.
    fn default() -> Self {
        Modulation { c: 2.0, c_d: 1.5, delta: 5.0 }
    }
}

impl Modulation {
    /// ρ for |A_m y + r| = `am_y_r_norm` and plant bound term `bound` (≥ 0).
    pub fn rho(&self, am_y_r_norm: f64, bound: f64) -> f64 {
        self.c_d * self.c * (bound + am_y_r_norm) + self.delta
    }
}
