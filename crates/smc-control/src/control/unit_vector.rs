use nalgebra::{DMatrix, DVector};

/// Unit vector control (12): u = −S_q ρ e/|e|, or with a boundary layer ε > 0
/// u = −S_q ρ e/(|e| + ε) (smooth near e = 0; trades exact sliding for less chattering).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UnitVectorControl {
    /// Boundary layer ε ≥ 0 (0: the pure unit vector).
    pub epsilon: f64,
}

impl UnitVectorControl {
    /// u for pre-compensator `s`, modulation `rho` and error `e`. At e = 0 exactly (ε = 0),
    /// u = 0 (the Filippov value of the unit vector at the origin is taken as 0).
    pub fn apply(&self, s: &DMatrix<f64>, rho: f64, e: &DVector<f64>) -> DVector<f64> {
        let den = e.norm() + self.epsilon;
        if den <= 0.0 {
            return DVector::zeros(e.len());
        }
        -(s * e) * (rho / den)
    }

    /// [`UnitVectorControl::apply`] into `out` (of e's length), the same values bit for bit.
    pub fn apply_into(&self, s: &DMatrix<f64>, rho: f64, e: &DVector<f64>, out: &mut DVector<f64>) {
        let den = e.norm() + self.epsilon;
        if den <= 0.0 {
            out.fill(0.0);
            return;
        }
        // (`s * e` is this very product: nalgebra's operator calls the same kernel.)
        s.mul_to(e, out);
        out.neg_mut();
        *out *= rho / den;
    }
}
