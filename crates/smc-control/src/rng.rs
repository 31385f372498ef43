//! Small deterministic random streams (SplitMix64 + Box–Muller), so a run is reproducible from
//! its seed on every platform without a dependency whose stream could change between versions.

/// A SplitMix64 generator.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    /// A stream for `seed`, separated from other streams of the same seed by `stream`.
    pub fn new(seed: u64, stream: u64) -> Self {
        Rng { state: mix(seed ^ mix(stream.wrapping_add(0x9E37_79B9_7F4A_7C15))), spare: None }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.state)
    }

    /// Uniform in (0, 1): never 0, so ln() is finite.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// The SplitMix64 finaliser.
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The standard normal quantile Φ⁻¹(p), p ∈ (0, 1) (P. J. Acklam's rational approximation,
/// relative error below 1.2e-9).
#[allow(clippy::excessive_precision)] // Acklam's published coefficients, kept as printed.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383577518672690e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    if p < 0.02425 {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - 0.02425 {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_quantiles() {
        assert!(normal_quantile(0.5).abs() < 1e-9);
        assert!((normal_quantile(0.975) - 1.959963984540054).abs() < 1e-6);
        assert!((normal_quantile(0.001) + 3.090232306167813).abs() < 1e-6);
        // The shader's table: mean 0, variance close to 1.
        let t: Vec<f64> = (0..4096).map(|k| normal_quantile((k as f64 + 0.5) / 4096.0)).collect();
        let var = t.iter().map(|z| z * z).sum::<f64>() / 4096.0;
        assert!(t.iter().sum::<f64>().abs() < 1e-9 && (var - 1.0).abs() < 0.002, "var {var}");
    }

    /// The streams every run's noise comes from, pinned: a change here changes every noisy run
    /// (and the logs users compare), so it must be deliberate.
    #[test]
    fn known_values_of_the_streams() {
        assert_eq!(mix(0), 0);
        assert_eq!(mix(1), 6238072747940578789);
        let mut r = Rng::new(1, 1); // the ideal sensor's stream for seed 1
        assert_eq!(
            [r.next_u64(), r.next_u64(), r.next_u64()],
            [2424468580836592839, 16258676421218764626, 11529677723654165192]
        );
        // Box–Muller goes through ln, sqrt and sin_cos, whose last bit may differ between
        // platforms' maths libraries: compared to 1e-12.
        let mut g = Rng::new(1, 1);
        let want = [1.4805109248489758, -1.366249775256194, 0.967719240837766];
        for w in want {
            let v = g.gaussian();
            assert!((v - w).abs() < 1e-12, "gaussian {v} ≠ {w}");
        }
        assert_eq!(Rng::new(42, 2).uniform(), 0.7555890625544395);
        assert_eq!(Rng::new(0, 0).next_u64(), 6235967106033911276);
    }

    #[test]
    fn gaussian_moments() {
        let mut r = Rng::new(7, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.gaussian()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.01, "mean {mean} var {var}");
        assert_ne!(Rng::new(7, 0).next_u64(), Rng::new(7, 1).next_u64());
    }
}
