//! The one integrator of the code base: the classical fourth-order Runge–Kutta method at a
//! fixed step. The closed loop steps every plant through it, and the reference model (4) its
//! y_m. It keeps its stage buffers, so a step allocates nothing.

use nalgebra::DVector;

/// RK4 with reusable stage buffers (sized on first use, resized if the state's length changes).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rk4 {
    k1: DVector<f64>,
    k2: DVector<f64>,
    k3: DVector<f64>,
    k4: DVector<f64>,
    tmp: DVector<f64>,
}

impl Rk4 {
    /// An integrator for states of length n.
    pub fn new(n: usize) -> Self {
        let z = || DVector::zeros(n);
        Rk4 { k1: z(), k2: z(), k3: z(), k4: z(), tmp: z() }
    }

    /// One step of ẋ = f(t, x) from t to t + h, in place. `f(t, x, dx)` writes the derivative
    /// into dx (of x's length).
    ///
    /// x ← x + h/6 (k₁ + 2k₂ + 2k₃ + k₄), component by component in that order, so the result
    /// does not depend on how the state is stored.
    #[inline]
    pub fn step(
        &mut self,
        t: f64,
        h: f64,
        x: &mut DVector<f64>,
        mut f: impl FnMut(f64, &DVector<f64>, &mut DVector<f64>),
    ) {
        let n = x.len();
        if self.k1.len() != n {
            *self = Rk4::new(n);
        }
        let Rk4 { k1, k2, k3, k4, tmp } = self;
        // Slices and zips: no bounds checks in the inner loops (this runs 132 times a frame).
        let stage = |tmp: &mut DVector<f64>, x: &DVector<f64>, k: &DVector<f64>, c: f64| {
            for ((t, x), k) in tmp.as_mut_slice().iter_mut().zip(x.as_slice()).zip(k.as_slice()) {
                *t = x + k * c;
            }
        };
        f(t, x, k1);
        stage(tmp, x, k1, h / 2.0);
        f(t + h / 2.0, tmp, k2);
        stage(tmp, x, k2, h / 2.0);
        f(t + h / 2.0, tmp, k3);
        stage(tmp, x, k3, h);
        f(t + h, tmp, k4);
        let ks = k1.as_slice().iter().zip(k2.as_slice()).zip(k3.as_slice()).zip(k4.as_slice());
        for (x, (((a, b), c), d)) in x.as_mut_slice().iter_mut().zip(ks) {
            *x += (a + b * 2.0 + c * 2.0 + d) * (h / 6.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ẋ = −x, x(0) = 1 at h = 0.1 for 1 s: RK4's global error is O(h⁴) (about 3·10⁻⁷ here).
    #[test]
    fn exponential_decay_to_fourth_order() {
        let mut x = DVector::from_element(1, 1.0);
        let mut rk = Rk4::default();
        for n in 0..10 {
            rk.step(n as f64 * 0.1, 0.1, &mut x, |_, x, dx| dx[0] = -x[0]);
        }
        let err = (x[0] - (-1.0f64).exp()).abs();
        assert!(err < 5e-7 && err > 0.0, "error {err}");
    }

    /// A time-dependent field sees the stage times t, t + h/2, t + h/2, t + h: ẋ = t² is
    /// integrated exactly (Simpson's rule).
    #[test]
    fn stage_times_integrate_polynomials_exactly() {
        let mut x = DVector::from_element(1, 0.0);
        let mut rk = Rk4::new(1);
        rk.step(1.0, 2.0, &mut x, |t, _, dx| dx[0] = t * t);
        assert!((x[0] - (27.0 - 1.0) / 3.0).abs() < 1e-12);
    }
}
