//! The sensor's noise on the CPU: Gaussian per pixel and channel, keyed by (seed, frame, pixel),
//! byte for byte what the GPU noise pass adds (`fs_noise` in `shaders/scene.wgsl`), with scalar
//! and AVX2 kernels; and the noise for tracking, added only where it can change a redness weight.

use image::RgbaImage;

use crate::vision::rect::Rect;
use crate::vision::scene::FrameSpec;

/// The 4096 quantiles of N(0, 1) at (k + ½)/4096 that the noise pass draws from.
pub fn normal_table() -> &'static [f32; 4096] {
    static TABLE: std::sync::OnceLock<[f32; 4096]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|k| smc_control::rng::normal_quantile((k as f64 + 0.5) / 4096.0) as f32))
}

fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// Add `spec`'s sensor noise to `img`, a noise-free part of the frame whose top-left pixel is
/// `origin`: exactly the bytes the GPU noise pass gives (`fs_noise` in scene.wgsl), so a window
/// can be rendered clean, read back and made noisy on the CPU (cheaper than a GPU pass over a
/// small window on CPU drivers).
pub fn add_noise(img: &mut RgbaImage, origin: (u32, u32), spec: &FrameSpec) {
    add_noise_rows(img, origin, spec, |_, row| Some((0, row.len() / 4)));
}

/// The largest |noise| in grey levels that σ can give a channel: max over the quantile table
/// of |round(z·σ)| (15 at σ = 4). Noise moves R − max(G, B) by at most twice this.
pub fn noise_bound(sigma: f64) -> i32 {
    if sigma <= 0.0 {
        return 0;
    }
    let s = sigma as f32;
    normal_table().iter().map(|z| (((z * s) + MAGIC) - MAGIC).abs() as i32).max().unwrap_or(0)
}

/// [`add_noise`] only where it can matter to a tracker with threshold τ: a pixel whose clean
/// redness R − max(G, B) is at most τ − 2·[`noise_bound`] has weight 0 with any noise (clamping
/// to 0–255 can only shrink differences), so it is left clean. The redness weights — and so the
/// moments — are exactly those of the fully noisy window; the other pixels' bytes are not.
/// Noise is added over each row's span from its first to its last pixel that may count, looked
/// for only inside `only` (frame pixels; None: everywhere) when the caller knows that no pixel
/// outside it may (e.g. only the disc is red: [`FrameSpec::disc_px_bounds`]).
pub fn add_noise_for_tracking(
    img: &mut RgbaImage,
    origin: (u32, u32),
    spec: &FrameSpec,
    tau: u8,
    bound: i32,
    only: Option<Rect>,
) {
    let floor = tau as i32 - 2 * bound;
    let may_count = |p: &[u8]| p[0] as i32 - (p[1].max(p[2]) as i32) > floor;
    // The columns and rows of `img` to look in.
    let (w, h) = img.dimensions();
    let (c0, c1, r0, r1) = match only {
        None => (0, w as usize, 0, h as usize),
        Some(o) => {
            let (x0, y0) = (o.x.saturating_sub(origin.0).min(w), o.y.saturating_sub(origin.1).min(h));
            let (x1, y1) = ((o.x + o.w).saturating_sub(origin.0).min(w), (o.y + o.h).saturating_sub(origin.1).min(h));
            (x0 as usize, x1.max(x0) as usize, y0 as usize, y1.max(y0) as usize)
        }
    };
    add_noise_rows(img, origin, spec, |r, row| {
        if !(r0..r1).contains(&r) {
            return None;
        }
        let cols = row.get(c0 * 4..c1 * 4)?;
        let first = cols.chunks_exact(4).position(may_count)?;
        Some((c0 + first, c0 + cols.chunks_exact(4).rposition(may_count).unwrap_or(first) + 1))
    });
}

/// The noise of `spec` on each row's pixel span `span(row)` (start, end; None: none), AVX2
/// where the CPU has it, the scalar kernel for the rest.
fn add_noise_rows(
    img: &mut RgbaImage,
    origin: (u32, u32),
    spec: &FrameSpec,
    span: impl Fn(usize, &[u8]) -> Option<(usize, usize)>,
) {
    if !spec.noisy() || img.width() == 0 || img.height() == 0 {
        return;
    }
    let table = normal_table();
    let key = spec.noise_key();
    if let Some(photon) = &spec.photon {
        // Poisson–Gaussian: the level and σ per clean grey level, the same hash and table
        // (scalar only).
        let (sigmas, levels) = (photon.sigma_table(), photon.level_table());
        let w = img.width() as usize;
        for (r, row) in img.chunks_exact_mut(w * 4).enumerate() {
            let Some((first, end)) = span(r, row) else { continue };
            let (x0, y) = (origin.0 + first as u32, origin.1 + r as u32);
            let (level, sigma) = (|c: u8| levels[c as usize], |c: u8| sigmas[c as usize]);
            noise_row(&mut row[first * 4..end * 4], x0, y, key, table, level, sigma);
        }
        return;
    }
    let sigma = spec.noise_sigma as f32;
    let w = img.width() as usize;
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    for (r, row) in img.chunks_exact_mut(w * 4).enumerate() {
        let Some((first, end)) = span(r, row) else { continue };
        let part = &mut row[first * 4..end * 4];
        let (x0, y) = (origin.0 + first as u32, origin.1 + r as u32);
        #[allow(unused_mut)]
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: AVX2 was detected.
            done = unsafe { noise_row_avx2(part, x0, y, key, sigma, table) };
        }
        noise_row_scalar(&mut part[done * 4..], x0 + done as u32, y, key, sigma, table);
    }
}

/// Round half to even in f32, like WGSL's round(): adding and subtracting 1.5·2²³ leaves the
/// nearest integer (ties to even) for |v| < 2²² (here |v| ≤ 3.5·σ); exact IEEE arithmetic,
/// and much faster than `round_ties_even` without SSE4.1.
const MAGIC: f32 = 12_582_912.0;

/// The noise of one row of pixels starting at column `x0` (the reference the AVX2 kernel is
/// tested against).
fn noise_row_scalar(row: &mut [u8], x0: u32, y: u32, key: u32, sigma: f32, table: &[f32; 4096]) {
    noise_row(row, x0, y, key, table, |c| c, |_| sigma);
}

/// The scalar kernel with the mean level and σ functions of each channel's clean grey level
/// (the level itself and a constant for the Gaussian sensor; [`crate::vision::scene::Photon`]'s tables
/// for the Poisson–Gaussian one).
#[inline(always)]
fn noise_row(
    row: &mut [u8],
    x0: u32,
    y: u32,
    key: u32,
    table: &[f32; 4096],
    level: impl Fn(u8) -> u8,
    sigma: impl Fn(u8) -> f32,
) {
    let round = |v: f32| ((v + MAGIC) - MAGIC) as i32;
    for (i, p) in row.chunks_exact_mut(4).enumerate() {
        let x = x0 + i as u32;
        let h1 = pcg(key ^ pcg(x ^ (y << 16)));
        let h2 = pcg(h1 ^ 0x9e37_79b9);
        let z = [table[(h1 & 4095) as usize], table[((h1 >> 12) & 4095) as usize], table[(h2 & 4095) as usize]];
        for c in 0..3 {
            p[c] = (level(p[c]) as i32 + round(z[c] * sigma(p[c]))).clamp(0, 255) as u8;
        }
    }
}

/// The scalar kernel's steps on 8 pixels at a time (u32 lanes: the same wrapping multiplies
/// and per-lane shifts of the hash, gathers from the table, the same f32 rounding), so the
/// bytes are the same; returns how many pixels it did (a multiple of 8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn noise_row_avx2(row: &mut [u8], x0: u32, y: u32, key: u32, sigma: f32, table: &[f32; 4096]) -> usize {
    use std::arch::x86_64::*;
    let n = row.len() / 4 / 8 * 8;
    let pcg8 = |v: __m256i| {
        let state = _mm256_add_epi32(
            _mm256_mullo_epi32(v, _mm256_set1_epi32(747796405)),
            _mm256_set1_epi32(2891336453u32 as i32),
        );
        let shift = _mm256_add_epi32(_mm256_srli_epi32(state, 28), _mm256_set1_epi32(4));
        let word =
            _mm256_mullo_epi32(_mm256_xor_si256(_mm256_srlv_epi32(state, shift), state), _mm256_set1_epi32(277803737));
        _mm256_xor_si256(_mm256_srli_epi32(word, 22), word)
    };
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let (keyv, golden, mask) =
        (_mm256_set1_epi32(key as i32), _mm256_set1_epi32(0x9e37_79b9u32 as i32), _mm256_set1_epi32(4095));
    let (sig, magic) = (_mm256_set1_ps(sigma), _mm256_set1_ps(MAGIC));
    let (zero, max, byte) = (_mm256_setzero_si256(), _mm256_set1_epi32(255), _mm256_set1_epi32(0xFF));
    let yv = _mm256_set1_epi32((y << 16) as i32);
    let tp = table.as_ptr();
    for b in (0..n).step_by(8) {
        let xs = _mm256_add_epi32(_mm256_set1_epi32((x0 + b as u32) as i32), lanes);
        let h1 = pcg8(_mm256_xor_si256(keyv, pcg8(_mm256_xor_si256(xs, yv))));
        let h2 = pcg8(_mm256_xor_si256(h1, golden));
        let idx =
            [_mm256_and_si256(h1, mask), _mm256_and_si256(_mm256_srli_epi32(h1, 12), mask), _mm256_and_si256(h2, mask)];
        // SAFETY: b·4 + 32 ≤ n·4 ≤ row.len(); the indices are < 4096, the table's length.
        let ptr = unsafe { row.as_mut_ptr().add(b * 4) } as *mut __m256i;
        let px = unsafe { _mm256_loadu_si256(ptr) };
        let mut out = _mm256_andnot_si256(_mm256_set1_epi32(0x00FF_FFFF), px);
        for (c, ix) in idx.into_iter().enumerate() {
            let z = unsafe { _mm256_i32gather_ps::<4>(tp, ix) };
            let v = _mm256_sub_ps(_mm256_add_ps(_mm256_mul_ps(z, sig), magic), magic);
            let ch = _mm256_and_si256(_mm256_srlv_epi32(px, _mm256_set1_epi32(8 * c as i32)), byte);
            let sum = _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(ch, _mm256_cvttps_epi32(v)), zero), max);
            out = _mm256_or_si256(out, _mm256_sllv_epi32(sum, _mm256_set1_epi32(8 * c as i32)));
        }
        unsafe { _mm256_storeu_si256(ptr, out) };
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use smc_control::rng::Rng;

    /// The Poisson–Gaussian sensor: on flat frames of grey level c (per channel), the noisy
    /// pixels' mean is c and their variance that of c/g + (σ_r/g)² rounded to integer grey
    /// levels (σ² + 1/12 within 2 % once σ² ≥ 1), each within 3 standard errors (σ/√N and
    /// σ²√(2/N)), over levels, full wells and read noises — the formula `Photon` states.
    #[test]
    fn poisson_gaussian_noise_has_the_stated_mean_and_variance() {
        use crate::vision::scene::Photon;
        let arm = smc_control::kinematics::Arm::default();
        let cam = smc_control::camera::Camera::default();
        for (full_well, read_noise, scale) in [
            (10_000.0, 10.0, 1.0),
            (2_000.0, 3.0, 1.0),
            (40_000.0, 25.0, 1.0),
            (10_000.0, 10.0, 0.4),
            (5_000.0, 5.0, 1.7),
        ] {
            let photon = Photon { full_well, read_noise, scale };
            for clean in [12u8, 60, 128, 200] {
                // The level it reads: k c, the well full at 255.
                let level = photon.level(clean);
                assert_eq!(level as f64, (clean as f64 * scale).round().min(255.0));
                let mut spec = FrameSpec::new(&arm, nalgebra::Vector2::new(0.5, 1.5), cam.projection(0.3));
                spec.photon = Some(photon);
                spec.seed = clean as u64 + full_well as u64;
                let mut img = RgbaImage::from_pixel(640, 480, image::Rgba([clean, clean, clean, 255]));
                add_noise(&mut img, (0, 0), &spec);
                let v: Vec<f64> = img.pixels().flat_map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
                let n = v.len() as f64;
                let mean = v.iter().sum::<f64>() / n;
                let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
                let g = full_well / 255.0;
                let model = level as f64 / g + (read_noise / g).powi(2);
                // Quantised to integer grey levels: the variance of round(z σ) over the
                // deviates the noise draws from (Sheppard's σ² + 1/12 once σ ≳ 1 grey level).
                let sigma = photon.sigma_at(clean);
                let round = |v: f32| ((v + MAGIC) - MAGIC) as f64;
                // (Saturated levels are clipped at 255: the variance of the clipped deviates.)
                let clip = |z: &f32| (level as f64 + round(z * sigma)).clamp(0.0, 255.0) - level as f64;
                let want = normal_table().iter().map(|z| clip(z).powi(2)).sum::<f64>() / 4096.0;
                let bias = normal_table().iter().map(clip).sum::<f64>() / 4096.0;
                let want = want - bias * bias;
                if model >= 1.0 && level < 240 {
                    assert!((want - model - 1.0 / 12.0).abs() < 0.02 * model, "{want} vs {model} + 1/12");
                }
                let (se_mean, se_var) = ((want / n).sqrt(), want * (2.0 / n).sqrt());
                assert!(
                    (mean - level as f64 - bias).abs() < 3.0 * se_mean,
                    "fw {full_well} σr {read_noise} k {scale} c {clean}: mean {mean} (se {se_mean})"
                );
                assert!(
                    (var - want).abs() < 3.0 * se_var,
                    "fw {full_well} σr {read_noise} k {scale} c {clean}: variance {var}, formula {want} (se {se_var})"
                );
            }
        }
    }

    /// The AVX2 noise kernel gives the scalar kernel's bytes: random rows (saturated channels
    /// included, so the clamp is exercised), widths, origins, keys and σ up to the 128 allowed.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_noise_equals_scalar_noise() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let table = normal_table();
        let mut rng = Rng::new(5, 5);
        for case in 0..400 {
            let n = 1 + (rng.next_u64() % 140) as usize;
            let row: Vec<u8> = (0..n * 4)
                .map(|_| match rng.next_u64() % 8 {
                    0 => 0,
                    1 => 255,
                    _ => (rng.next_u64() & 0xff) as u8,
                })
                .collect();
            let (x0, y) = ((rng.next_u64() % 8000) as u32, (rng.next_u64() % 8000) as u32);
            let key = rng.next_u64() as u32;
            let sigma = [0.5f32, 4.0, 8.0, 30.0, 128.0][case % 5];
            let mut a = row.clone();
            noise_row_scalar(&mut a, x0, y, key, sigma, table);
            let mut b = row.clone();
            // SAFETY: AVX2 was detected.
            let done = unsafe { noise_row_avx2(&mut b, x0, y, key, sigma, table) };
            noise_row_scalar(&mut b[done * 4..], x0 + done as u32, y, key, sigma, table);
            assert_eq!(a, b, "case {case}: n = {n}, x0 = {x0}, y = {y}, σ = {sigma}");
        }
    }

    /// Noise added only where it can count gives every pixel the redness weight the fully noisy
    /// image gives it (so the moments are the same): random windows whose pixels are grey, red,
    /// saturated or near the threshold, random σ, τ, origins and frames.
    #[test]
    fn noise_for_tracking_keeps_every_weight() {
        use crate::camera::Camera;
        let mut rng = Rng::new(9, 1);
        let arm = crate::kinematics::Arm { l1: 600.0, l2: 500.0, max_joint_speed: 1.0, singular_threshold: 0.05 };
        let cam = Camera::default();
        for case in 0..300 {
            let (w, h) = (1 + (rng.next_u64() % 120) as u32, 1 + (rng.next_u64() % 60) as u32);
            let tau = [0u8, 10, 28, 40, 60, 90][case % 6];
            let mut spec = FrameSpec::new(&arm, nalgebra::Vector2::new(0.5, 1.5), cam.projection(0.3));
            spec.noise_sigma = [0.5, 2.0, 4.0, 8.0, 30.0][case % 5];
            spec.seed = rng.next_u64();
            spec.frame = rng.next_u64() % 5000;
            let img = RgbaImage::from_fn(w, h, |_, _| {
                let g = (rng.next_u64() % 256) as u8;
                let red = (rng.next_u64() % 120) as u8;
                match rng.next_u64() % 4 {
                    0 => image::Rgba([g, g, g, 255]),
                    1 => image::Rgba([g.saturating_add(red), g, g.saturating_sub(3), 255]),
                    2 => image::Rgba([255, 255 - red, 0, 255]),
                    _ => image::Rgba([g, g.saturating_add(red), g, 255]),
                }
            });
            let origin = ((rng.next_u64() % 500) as u32, (rng.next_u64() % 400) as u32);
            let (mut full, mut part) = (img.clone(), img);
            add_noise(&mut full, origin, &spec);
            add_noise_for_tracking(&mut part, origin, &spec, tau, noise_bound(spec.noise_sigma), None);
            for (i, (a, b)) in full.pixels().zip(part.pixels()).enumerate() {
                // The tracker's weight (tracker::weight; render does not import the tracker).
                let weight = |p: &[u8; 4]| (p[0] as i32 - p[1].max(p[2]) as i32 - tau as i32).max(0);
                let (wa, wb) = (weight(&a.0), weight(&b.0));
                assert_eq!(wa, wb, "case {case}: pixel {i}, σ = {}, τ = {tau}", spec.noise_sigma);
            }
        }
        assert_eq!(noise_bound(4.0), 15); // round(3.67·4): the table reaches 3.67σ
        assert_eq!(noise_bound(0.0), 0);
    }

    /// Told where the only pixels that may count are (red only inside a rectangle), it gives the
    /// very bytes of looking everywhere; a rectangle cut by the window or outside it too.
    #[test]
    fn noise_looked_for_only_where_pixels_may_count_is_the_same() {
        let (arm, cam) = (crate::kinematics::Arm::default(), crate::camera::Camera::default());
        let mut rng = crate::rng::Rng::new(5, 2);
        for case in 0..60 {
            let (w, h) = (100, 100);
            let mut spec = FrameSpec::new(&arm, nalgebra::Vector2::new(0.5, 1.5), cam.projection(0.3));
            spec.noise_sigma = 4.0;
            spec.seed = rng.next_u64();
            let origin = (200 + (rng.next_u64() % 50) as u32, 150 + (rng.next_u64() % 50) as u32);
            let red = Rect {
                x: origin.0 + (rng.next_u64() % 120) as u32 - 10,
                y: origin.1 + (rng.next_u64() % 120) as u32 - 10,
                w: 1 + (rng.next_u64() % 40) as u32,
                h: 1 + (rng.next_u64() % 40) as u32,
            };
            let img = RgbaImage::from_fn(w, h, |i, j| {
                let g = (rng.next_u64() % 256) as u8;
                let at = Rect { x: origin.0 + i, y: origin.1 + j, w: 1, h: 1 };
                match red.contains(&at) {
                    true => image::Rgba([g.saturating_add((rng.next_u64() % 200) as u8), g, g, 255]),
                    false => image::Rgba([g, g, g, 255]),
                }
            });
            let (mut all, mut only) = (img.clone(), img);
            let b = noise_bound(spec.noise_sigma);
            add_noise_for_tracking(&mut all, origin, &spec, 40, b, None);
            add_noise_for_tracking(&mut only, origin, &spec, 40, b, Some(red));
            assert!(all == only, "case {case}: {red:?} from {origin:?}");
        }
    }
}
