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
    /// does not depend on how the state is stored ([`Rk4::step_array`] gives the same bits).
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
        f(t, x, k1);
        stage(tmp.as_mut_slice(), x.as_slice(), k1.as_slice(), h / 2.0);
        f(t + h / 2.0, tmp, k2);
        stage(tmp.as_mut_slice(), x.as_slice(), k2.as_slice(), h / 2.0);
        f(t + h / 2.0, tmp, k3);
        stage(tmp.as_mut_slice(), x.as_slice(), k3.as_slice(), h);
        f(t + h, tmp, k4);
        combine(x.as_mut_slice(), [k1.as_slice(), k2.as_slice(), k3.as_slice(), k4.as_slice()], h);
    }

    /// [`Rk4::step`] for a state of a fixed length held in an array (no buffers, nothing on the
    /// heap): the same stages and sums, so the same bits.
    #[inline]
    pub fn step_array<const N: usize>(
        t: f64,
        h: f64,
        x: &mut [f64; N],
        mut f: impl FnMut(f64, &[f64; N], &mut [f64; N]),
    ) {
        let ([mut k1, mut k2, mut k3, mut k4], mut tmp) = ([[0.0; N]; 4], [0.0; N]);
        f(t, x, &mut k1);
        stage(&mut tmp, x, &k1, h / 2.0);
        f(t + h / 2.0, &tmp, &mut k2);
        stage(&mut tmp, x, &k2, h / 2.0);
        f(t + h / 2.0, &tmp, &mut k3);
        stage(&mut tmp, x, &k3, h);
        f(t + h, &tmp, &mut k4);
        combine(x, [&k1, &k2, &k3, &k4], h);
    }
}

/// A stage's state x + c k (slices and zips: no bounds checks; this runs 132 times a frame).
#[inline(always)]
fn stage(tmp: &mut [f64], x: &[f64], k: &[f64], c: f64) {
    for ((t, x), k) in tmp.iter_mut().zip(x).zip(k) {
        *t = x + k * c;
    }
}

/// x ← x + h/6 (k₁ + 2k₂ + 2k₃ + k₄), component by component.
#[inline(always)]
fn combine(x: &mut [f64], [k1, k2, k3, k4]: [&[f64]; 4], h: f64) {
    let ks = k1.iter().zip(k2).zip(k3).zip(k4);
    for (x, (((a, b), c), d)) in x.iter_mut().zip(ks) {
        *x += (a + b * 2.0 + c * 2.0 + d) * (h / 6.0);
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

    /// The array step is the vector step, bit for bit (states of 2 and 3, fields of t and x).
    #[test]
    fn the_array_step_is_the_vector_step() {
        let mut rng = crate::rng::Rng::new(3, 9);
        let mut rk = Rk4::default();
        let f = |t: f64, x: &[f64], d: &mut [f64]| {
            for i in 0..x.len() {
                d[i] = (x[(i + 1) % x.len()] * 1.7 + t).sin() - 0.3 * x[i];
            }
        };
        for k in 0..2000 {
            let (t, h) = (rng.uniform() * 10.0, 1e-3 + rng.uniform() * 0.05);
            let a = [rng.uniform() - 0.5, rng.uniform() * 4.0, rng.uniform() * 1e3];
            let (mut x2, mut x3) = ([a[0], a[1]], a);
            let (mut v2, mut v3) = (DVector::from_row_slice(&x2), DVector::from_row_slice(&x3));
            rk.step(t, h, &mut v2, |t, x, d| f(t, x.as_slice(), d.as_mut_slice()));
            Rk4::step_array(t, h, &mut x2, |t, x, d| f(t, x, d));
            rk.step(t, h, &mut v3, |t, x, d| f(t, x.as_slice(), d.as_mut_slice()));
            Rk4::step_array(t, h, &mut x3, |t, x, d| f(t, x, d));
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(v2.as_slice()), bits(&x2), "step {k}");
            assert_eq!(bits(v3.as_slice()), bits(&x3), "step {k}");
        }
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
