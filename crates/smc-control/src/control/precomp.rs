use nalgebra::DMatrix;

/// The ordered finite set 𝒬 of static pre-compensators S_q of (A1)(iii), cycled through by the
/// monitoring function: after S_{N−1} comes S₀ again.
#[derive(Debug, Clone, PartialEq)]
pub struct PreCompensators {
    set: Vec<DMatrix<f64>>,
}

impl PreCompensators {
    /// The paper's set for the image plane (Sec. VII-B): S₀ = [0 1; −1 0], S₁ = I,
    /// S₂ = [0 −1; 1 0], S₃ = −I, i.e. S_q = R(θ_q) with θ_q = −π/2, 0, π/2, π. With
    /// K_p = λ D R(ψ), −K_p S_q is Hurwitz exactly when cos(ψ + θ_q) > 0.
    pub fn image_plane() -> Self {
        let m = |a: f64, b: f64, c: f64, d: f64| DMatrix::from_row_slice(2, 2, &[a, b, c, d]);
        PreCompensators {
            set: vec![m(0.0, 1.0, -1.0, 0.0), m(1.0, 0.0, 0.0, 1.0), m(0.0, -1.0, 1.0, 0.0), m(-1.0, 0.0, 0.0, -1.0)],
        }
    }

    /// For an image of unknown handedness (beyond the paper): the paper's four rotations, then
    /// each composed with the reflection M = diag(1, −1), S₄₊q = S_q M. A rotation has det 1, so
    /// with det K_p < 0 (a mirrored image) det(K_p S_q) < 0 and −K_p S_q has an eigenvalue of
    /// each sign — never Hurwitz; det(S_q M) = −1 gives det(K_p S_q M) > 0, and for
    /// K_p = λ M D R(ψ), K_p S_q M = λ D R(−(ψ + θ_q)) (M R(a) M = R(−a)): Hurwitz exactly when
    /// cos(ψ + θ_q) > 0, as S_q for the unmirrored camera. An unmirrored camera is handled by
    /// the first four as in the paper (the same switches while one of them works); a mirrored
    /// one costs the four failing rotations first (at least four more switches).
    pub fn with_reflections() -> Self {
        let rotations = Self::image_plane().set;
        let m = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let reflected: Vec<DMatrix<f64>> = rotations.iter().map(|s| s * &m).collect();
        PreCompensators { set: rotations.into_iter().chain(reflected).collect() }
    }

    /// The SISO set of the paper's remark on (A1): S₀ = −1, S₁ = +1.
    pub fn sign() -> Self {
        PreCompensators { set: vec![DMatrix::from_element(1, 1, -1.0), DMatrix::from_element(1, 1, 1.0)] }
    }

    /// A user-given set: non-empty, every matrix l×l, entries finite, each invertible (a
    /// singular S_q could never make −K_p S_q Hurwitz).
    pub fn new(set: Vec<DMatrix<f64>>) -> Result<Self, String> {
        let l = set.first().ok_or("the pre-compensator set is empty")?.nrows();
        for (i, s) in set.iter().enumerate() {
            if s.nrows() != l || s.ncols() != l || l == 0 {
                return Err(format!("S_{i} is {}×{}, expected {l}×{l}", s.nrows(), s.ncols()));
            }
            if s.iter().any(|x| !x.is_finite()) {
                return Err(format!("S_{i} has a non-finite entry"));
            }
            if s.determinant().abs() < 1e-12 {
                return Err(format!("S_{i} is singular"));
            }
        }
        Ok(PreCompensators { set })
    }

    /// How well S_q suits a plant whose output responds as ẏ = K u: the smallest eigenvalue of
    /// the symmetric part of K S_q over its Frobenius norm (scale-free; −∞ for a K of another
    /// size or non-finite). Under the unit vector control u = −S_q ρ e/|e|, d|e|/dt =
    /// −ρ eᵀ K S_q e / |e|², so a positive alignment means |e| falls along every direction of e,
    /// the faster the larger; for K S_q = λ R(φ) it is cos φ / √2 (the image plane, an isotropic
    /// camera: φ the misalignment).
    pub fn alignment(&self, k: &DMatrix<f64>, q: usize) -> f64 {
        let s = self.get(q);
        if k.nrows() != s.nrows() || k.ncols() != s.nrows() || k.iter().any(|v| !v.is_finite()) {
            return f64::NEG_INFINITY;
        }
        let m = k * s;
        let norm = m.norm();
        if norm.is_nan() || norm <= 0.0 {
            return f64::NEG_INFINITY;
        }
        let sym = (&m + m.transpose()) * 0.5;
        sym.symmetric_eigenvalues().min() / norm
    }

    /// Number of matrices in the set.
    pub fn len(&self) -> usize {
        self.set.len()
    }

    /// Whether the set is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.set.is_empty()
    }

    /// Dimension l of the matrices.
    pub fn dim(&self) -> usize {
        self.set[0].nrows()
    }

    /// S_q (indices wrap around).
    pub fn get(&self, q: usize) -> &DMatrix<f64> {
        &self.set[q % self.set.len()]
    }

    /// The index that follows q in the cycle.
    pub fn next(&self, q: usize) -> usize {
        (q + 1) % self.set.len()
    }

    /// The matrices, in cycling order.
    pub fn matrices(&self) -> &[DMatrix<f64>] {
        &self.set
    }
}

/// Whether every eigenvalue of `m` has a strictly negative real part.
pub fn is_hurwitz(m: &DMatrix<f64>) -> bool {
    m.is_square() && m.clone().complex_eigenvalues().iter().all(|z| z.re < 0.0)
}

#[cfg(test)]
mod tests {
    /// Every K_p = λ diag(α) R(ψ), mirrored or not (det of either sign), has a Hurwitz
    /// −K_p S in the set with reflections, at every ψ; the paper's rotations have one exactly
    /// when det K_p > 0; an unmirrored K_p is first served by a rotation.
    #[test]
    fn the_set_with_reflections_covers_either_handedness() {
        use super::*;
        let (q4, q8) = (PreCompensators::image_plane(), PreCompensators::with_reflections());
        assert_eq!(q8.len(), 8);
        assert_eq!(&q8.matrices()[..4], q4.matrices());
        for k in 0..72 {
            let psi = -std::f64::consts::PI + k as f64 * 5f64.to_radians() + 0.013;
            let (s, c) = psi.sin_cos();
            for mirror in [1.0, -1.0] {
                let kp = DMatrix::from_row_slice(2, 2, &[0.71 * c, -0.71 * s, mirror * 0.61 * s, mirror * 0.61 * c]);
                let works = |set: &PreCompensators| -> Vec<usize> {
                    (0..set.len()).filter(|&q| is_hurwitz(&(-(&kp * set.get(q))))).collect()
                };
                let (w4, w8) = (works(&q4), works(&q8));
                assert_eq!(w4.is_empty(), mirror < 0.0, "ψ = {psi}, mirror {mirror}: {w4:?}");
                assert!(!w8.is_empty(), "ψ = {psi}, mirror {mirror}: none of the 8");
                assert_eq!(w8[0] < 4, mirror > 0.0, "ψ = {psi}, mirror {mirror}: {w8:?}");
            }
        }
    }

    use super::*;
    use crate::camera::Camera;

    /// The Hurwitz table (K_p S_q = λ D R(ψ + θ_q)): for ψ on a 1° grid, −K_p S_q is Hurwitz exactly when
    /// cos(ψ + θ_q) > 0. Angles where cos is within 1e-9 of 0 are marginal and skipped.
    #[test]
    fn hurwitz_table_on_one_degree_grid() {
        let cam = Camera::default();
        let set = PreCompensators::image_plane();
        let theta_q = [-std::f64::consts::FRAC_PI_2, 0.0, std::f64::consts::FRAC_PI_2, std::f64::consts::PI];
        let mut checked = 0;
        for deg in -180..180 {
            let psi = (deg as f64).to_radians();
            let kp = DMatrix::from_iterator(2, 2, cam.kp(psi).iter().copied());
            let mut stable = 0;
            for (q, &tq) in theta_q.iter().enumerate() {
                let c = (psi + tq).cos();
                if c.abs() < 1e-9 {
                    continue;
                }
                let h = is_hurwitz(&(-(&kp * set.get(q))));
                assert_eq!(h, c > 0.0, "ψ = {deg}°, q = {q}");
                stable += h as usize;
                checked += 1;
            }
            assert!(stable >= 1, "ψ = {deg}°: no stabilising S_q");
        }
        assert!(checked > 1400);
    }

    #[test]
    fn rejects_bad_sets() {
        assert!(PreCompensators::new(vec![]).is_err());
        let a = DMatrix::identity(2, 2);
        let b = DMatrix::identity(3, 3);
        assert!(PreCompensators::new(vec![a.clone(), b]).is_err());
        assert!(PreCompensators::new(vec![DMatrix::zeros(2, 2)]).is_err());
        assert!(PreCompensators::new(vec![a]).is_ok());
    }
}
