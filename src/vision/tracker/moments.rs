//! Exact integer image moments of the redness weight, in half-pixel units.
//!
//! Pixel (i, j) has centre (i + ½, j + ½); coordinates are doubled so they are the odd integers
//! X = 2i + 1, Y = 2j + 1 and every sum is an exact integer, in full-frame coordinates. Only
//! what the tracker uses is summed: the mass, the first moments (the centroid) and the weight
//! on the window's border (the "cut blob" test).
//!
//! Overflow bound: for an N×N window in a frame of up to 8192 px, w ≤ 255 and X ≤ 16384, so
//! m10 ≤ N²·255·16384 < 2⁶⁴ for every N ≤ 8192. Frames and windows are limited to 8192 px.

use image::RgbaImage;

use crate::vision::rect::Rect;

/// Moments of w = max(0, R − max(G, B) − τ) over a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Moments {
    /// Σ w.
    pub m00: u64,
    /// Σ w X, X = 2i + 1 in full-frame columns.
    pub m10: u64,
    /// Σ w Y, Y = 2j + 1 in full-frame rows.
    pub m01: u64,
    /// Σ w over the window's border pixels (a blob that touches the border is cut).
    pub border: u64,
}

impl Moments {
    /// Centroid in full-frame pixel coordinates, None if there is no weight.
    pub fn centroid(&self) -> Option<(f64, f64)> {
        (self.m00 > 0).then(|| (self.m10 as f64 / (2.0 * self.m00 as f64), self.m01 as f64 / (2.0 * self.m00 as f64)))
    }
}

/// The spread μ20 + μ02 (px²) and the elongation ((μ20 − μ02), 2μ11) / (μ20 + μ02) of a weight's
/// central second moments — the anisotropy that a merge of two blobs stretches (0 for a circle;
/// (1 − q²)/(1 + q²) long for an ellipse of axis ratio q). A window's (`Tracker`) and a blob's
/// alike.
pub(super) fn spread_and_elongation(mxx: f64, myy: f64, mxy: f64) -> (f64, (f64, f64)) {
    let s = (mxx + myy).max(0.0);
    let elongation = if s > 0.0 { ((mxx - myy) / s, 2.0 * mxy / s) } else { (0.0, 0.0) };
    (s, elongation)
}

/// Redness weight of one RGBA pixel.
#[inline(always)]
pub fn weight(p: &[u8], tau: u8) -> u32 {
    (p[0] as i32 - (p[1].max(p[2]) as i32) - tau as i32).max(0) as u32
}

/// Moments over `rect` of a frame of which `img` holds the part starting at `origin` (the whole
/// frame: origin (0, 0); a read-back window: origin (rect.x, rect.y)).
pub fn moments_cpu(img: &RgbaImage, origin: (u32, u32), rect: Rect, tau: u8) -> Moments {
    moments_over(img, origin, rect, rect, tau)
}

/// [`moments_cpu`] of `rect` where only the pixels of `weighs` can have weight (every other
/// pixel of `rect` weighs 0: the rest of a window in which only the disc can weigh, its pixels
/// grey or black): the same integers, summed over `rect ∩ weighs` alone.
pub fn moments_cpu_within(img: &RgbaImage, origin: (u32, u32), rect: Rect, weighs: Rect, tau: u8) -> Moments {
    match rect.intersect(&weighs) {
        Some(part) => moments_over(img, origin, part, rect, tau),
        None => Moments::default(),
    }
}

/// The moments of `part` (inside `rect`), with the weight on `rect`'s border: `rect`'s
/// moments when nothing outside `part` weighs.
fn moments_over(img: &RgbaImage, origin: (u32, u32), part: Rect, rect: Rect, tau: u8) -> Moments {
    assert!(
        part.x >= origin.0
            && part.y >= origin.1
            && part.x + part.w <= origin.0 + img.width()
            && part.y + part.h <= origin.1 + img.height(),
        "window {part:?} is not inside the image"
    );
    let stride = img.width() as usize * 4;
    let raw = img.as_raw();
    let (ox, oy) = ((part.x - origin.0) as usize, (part.y - origin.1) as usize);
    let w = part.w as usize;
    let (mut s0, mut s1, mut sy) = (0u64, 0u64, 0u64);
    let mut border = 0u64;
    // Which of `rect`'s border lines `part` holds: its first and last rows, and of every other
    // row its first and last pixels (one pixel where `rect` is one wide).
    let (top, end) = (rect.y as usize, (rect.y + rect.h) as usize);
    let left = part.x == rect.x;
    let right = rect.w > 1 && part.x + part.w == rect.x + rect.w;
    let kernel = RowKernel::new(w);
    for r in 0..part.h as usize {
        let start = (oy + r) * stride + ox * 4;
        let row = &raw[start..start + w * 4];
        let (a0, a1) = kernel.sums(row, tau);
        s0 += a0;
        s1 += a1;
        sy += a0 * (2 * r as u64 + 1);
        let y = part.y as usize + r;
        if y == top || y + 1 == end {
            border += a0;
        } else if w > 0 {
            if left {
                border += weight(&row[..4], tau) as u64;
            }
            if right {
                border += weight(&row[(w - 1) * 4..], tau) as u64;
            }
        }
    }
    // Local → full frame: X = x + 2·part.x.
    Moments { m00: s0, m10: s1 + 2 * part.x as u64 * s0, m01: sy + 2 * part.y as u64 * s0, border }
}

/// (Σ w, Σ w x) over one row of RGBA pixels, x = 2i + 1 (row-local, doubled).
#[cfg(test)]
fn row_sums(row: &[u8], tau: u8) -> (u64, u64) {
    RowKernel::new(row.len() / 4).sums(row, tau)
}

/// Row sums for rows of one width, with the SIMD coordinate vectors computed once per window.
pub struct RowKernel {
    n: usize,
    #[cfg(target_arch = "x86_64")]
    coords: Vec<std::arch::x86_64::__m128i>,
    /// AVX2 coordinates per block of 16, in the lane order of `_mm256_packs_epi32`; empty when
    /// the processor has no AVX2 (detected at run time).
    #[cfg(target_arch = "x86_64")]
    coords256: Vec<std::arch::x86_64::__m256i>,
}

impl RowKernel {
    /// The kernel for rows of n pixels.
    pub fn new(n: usize) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::*;
            let mut coords = Vec::new();
            if n <= SIMD_MAX_WIDTH {
                // x' = 2i + 1 − n for each block of 8 (and a last block of 4) pixels.
                for b in 0..n.div_ceil(8) {
                    let x: [i16; 8] = std::array::from_fn(|k| (2 * (b * 8 + k) as i64 + 1 - n as i64) as i16);
                    // SAFETY: SSE2 is part of the x86_64 baseline; the array is 16 bytes.
                    coords.push(unsafe { _mm_loadu_si128(x.as_ptr() as *const __m128i) });
                }
            }
            let mut coords256 = Vec::new();
            if n <= SIMD_MAX_WIDTH && std::arch::is_x86_feature_detected!("avx2") {
                // packs_epi32 works per 128-bit lane: the 16 weights of pixels p..p+16 come out
                // as p+[0..4, 8..12, 4..8, 12..16].
                const ORDER: [usize; 16] = [0, 1, 2, 3, 8, 9, 10, 11, 4, 5, 6, 7, 12, 13, 14, 15];
                for b in 0..n / 16 {
                    let x: [i16; 16] = std::array::from_fn(|k| (2 * (b * 16 + ORDER[k]) as i64 + 1 - n as i64) as i16);
                    // SAFETY: AVX2 was detected; the array is 32 bytes.
                    coords256.push(unsafe { _mm256_loadu_si256(x.as_ptr() as *const __m256i) });
                }
            }
            RowKernel { n, coords, coords256 }
        }
        #[cfg(not(target_arch = "x86_64"))]
        RowKernel { n }
    }

    /// (Σ w, Σ w x) over `row` (exactly `n` RGBA pixels).
    #[inline]
    pub fn sums(&self, row: &[u8], tau: u8) -> (u64, u64) {
        debug_assert_eq!(row.len(), self.n * 4);
        #[cfg(target_arch = "x86_64")]
        {
            if self.n <= SIMD_MAX_WIDTH && row.len() == self.n * 4 {
                if !self.coords256.is_empty() || (self.n < 16 && std::arch::is_x86_feature_detected!("avx2")) {
                    // SAFETY: AVX2 was detected when the kernel was built; `coords256` covers
                    // the 16-pixel blocks of the row.
                    return unsafe { row_sums_avx2(row, tau, &self.coords256, &self.coords) };
                }
                // SAFETY: SSE2 is part of the x86_64 baseline; `coords` covers the row.
                return unsafe { row_sums_sse2(row, tau, &self.coords) };
            }
        }
        row_sums_scalar(row, tau)
    }
}

/// The reference implementation (any width up to 8192 px).
pub fn row_sums_scalar(row: &[u8], tau: u8) -> (u64, u64) {
    let (mut a0, mut a1) = (0u64, 0u64);
    for (i, p) in row.chunks_exact(4).enumerate() {
        let wt = weight(p, tau) as u64;
        a0 += wt;
        a1 += wt * (2 * i as u64 + 1);
    }
    (a0, a1)
}

/// Widest row for the SIMD kernels (the bound of the second moments they once summed, kept:
/// the window is 100 px; wider rows take the scalar kernel).
#[cfg(target_arch = "x86_64")]
const SIMD_MAX_WIDTH: usize = 181;

/// SSE2 kernel, 8 pixels a step. The weight is computed on bytes (max, saturating subtract:
/// max(0, max(0, R − max(G, B)) − τ) = max(0, R − max(G, B) − τ)); sums use pmaddwd on i16 with
/// row-centred coordinates x' = x − n ∈ [−(n − 1), n − 1], then shift back exactly.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
unsafe fn row_sums_sse2(row: &[u8], tau: u8, coords: &[std::arch::x86_64::__m128i]) -> (u64, u64) {
    use std::arch::x86_64::*;
    let n = row.len() / 4;
    let blocks = n / 8;
    let tauv = _mm_set1_epi8(tau as i8);
    let low = _mm_set1_epi32(0xFF);
    let ones = _mm_set1_epi16(1);
    let (mut v0, mut v1) = (_mm_setzero_si128(), _mm_setzero_si128());
    let ptr = row.as_ptr();
    for (b, &xv) in coords.iter().enumerate().take(blocks) {
        let weights = |off: usize| {
            // SAFETY: b·32 + off + 16 ≤ blocks·32 ≤ row.len().
            let v = unsafe { _mm_loadu_si128(ptr.add(b * 32 + off) as *const __m128i) };
            let mx = _mm_max_epu8(_mm_srli_epi32(v, 8), _mm_srli_epi32(v, 16));
            _mm_and_si128(_mm_subs_epu8(_mm_subs_epu8(v, mx), tauv), low)
        };
        let w16 = _mm_packs_epi32(weights(0), weights(16));
        v0 = _mm_add_epi32(v0, _mm_madd_epi16(w16, ones));
        v1 = _mm_add_epi32(v1, _mm_madd_epi16(w16, xv));
    }
    // A last block of 4 pixels, if there is one, through the same kernel (the upper half zero).
    let mut done = blocks * 8;
    if n - done >= 4 {
        // SAFETY: done·4 + 16 ≤ row.len().
        let v = unsafe { _mm_loadu_si128(ptr.add(done * 4) as *const __m128i) };
        let mx = _mm_max_epu8(_mm_srli_epi32(v, 8), _mm_srli_epi32(v, 16));
        let w4 = _mm_and_si128(_mm_subs_epu8(_mm_subs_epu8(v, mx), tauv), low);
        let w16 = _mm_packs_epi32(w4, _mm_setzero_si128());
        let xv = coords[blocks];
        v0 = _mm_add_epi32(v0, _mm_madd_epi16(w16, ones));
        v1 = _mm_add_epi32(v1, _mm_madd_epi16(w16, xv));
        done += 4;
    }
    // Horizontal sums; a row's sums fit i32 (≤ 181·255·181).
    let hsum = |v: __m128i| -> i64 {
        let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b01_00_11_10));
        let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b10_11_00_01));
        _mm_cvtsi128_si32(v) as i64
    };
    finish_centred(row, tau, done, (hsum(v0), hsum(v1)))
}

/// The SIMD kernels' last pixels (from `done`) in scalar code, then the exact shift from the
/// centred coordinates x' = x − n back to x: Σ w x = Σ w x' + n Σ w.
#[cfg(target_arch = "x86_64")]
fn finish_centred(row: &[u8], tau: u8, done: usize, (mut c0, mut c1): (i64, i64)) -> (u64, u64) {
    let n = row.len() / 4;
    for i in done..n {
        let wt = weight(&row[i * 4..i * 4 + 4], tau) as i64;
        c0 += wt;
        c1 += wt * (2 * i as i64 + 1 - n as i64);
    }
    (c0 as u64, (c1 + n as i64 * c0) as u64)
}

/// AVX2 kernel: the SSE2 kernel's steps on 16 pixels at a time, then blocks of 8 and 4 with
/// 128-bit steps (`coords128`, the SSE2 table), the last < 4 pixels scalar.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_sums_avx2(
    row: &[u8],
    tau: u8,
    coords: &[std::arch::x86_64::__m256i],
    coords128: &[std::arch::x86_64::__m128i],
) -> (u64, u64) {
    use std::arch::x86_64::*;
    let n = row.len() / 4;
    let blocks = coords.len().min(n / 16);
    let tauv = _mm256_set1_epi8(tau as i8);
    let low = _mm256_set1_epi32(0xFF);
    let ones = _mm256_set1_epi16(1);
    let (mut v0, mut v1) = (_mm256_setzero_si256(), _mm256_setzero_si256());
    let ptr = row.as_ptr();
    for (b, &xv) in coords.iter().enumerate().take(blocks) {
        let weights = |off: usize| {
            // SAFETY: b·64 + off + 32 ≤ blocks·64 ≤ row.len().
            let v = unsafe { _mm256_loadu_si256(ptr.add(b * 64 + off) as *const __m256i) };
            let mx = _mm256_max_epu8(_mm256_srli_epi32(v, 8), _mm256_srli_epi32(v, 16));
            _mm256_and_si256(_mm256_subs_epu8(_mm256_subs_epu8(v, mx), tauv), low)
        };
        let w16 = _mm256_packs_epi32(weights(0), weights(32));
        v0 = _mm256_add_epi32(v0, _mm256_madd_epi16(w16, ones));
        v1 = _mm256_add_epi32(v1, _mm256_madd_epi16(w16, xv));
    }
    let hsum = |v: __m256i| -> i64 {
        let v = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
        let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b01_00_11_10));
        let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b10_11_00_01));
        _mm_cvtsi128_si32(v) as i64
    };
    let (mut c0, mut c1) = (hsum(v0), hsum(v1));
    let mut done = blocks * 16;
    // 128-bit steps for a remaining block of 8 and one of 4 pixels.
    let t128 = _mm_set1_epi8(tau as i8);
    let low128 = _mm_set1_epi32(0xFF);
    let w4 = |off: usize| {
        // SAFETY: callers keep off + 16 ≤ row.len().
        let v = unsafe { _mm_loadu_si128(ptr.add(off) as *const __m128i) };
        let mx = _mm_max_epu8(_mm_srli_epi32(v, 8), _mm_srli_epi32(v, 16));
        _mm_and_si128(_mm_subs_epu8(_mm_subs_epu8(v, mx), t128), low128)
    };
    let mut tail = |w16: __m128i, b: usize| {
        let xv = coords128[b];
        let o = _mm_set1_epi16(1);
        let s = |v: __m128i| {
            let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b01_00_11_10));
            let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b10_11_00_01));
            _mm_cvtsi128_si32(v) as i64
        };
        c0 += s(_mm_madd_epi16(w16, o));
        c1 += s(_mm_madd_epi16(w16, xv));
    };
    if n - done >= 8 {
        tail(_mm_packs_epi32(w4(done * 4), w4(done * 4 + 16)), done / 8);
        done += 8;
    }
    if n - done >= 4 {
        tail(_mm_packs_epi32(w4(done * 4), _mm_setzero_si128()), done / 8);
        done += 4;
    }
    finish_centred(row, tau, done, (c0, c1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use smc_control::rng::Rng;

    proptest::proptest! {
        /// Any row, any τ: the SIMD kernels give the scalar kernel's integers.
        #[test]
        fn simd_equals_scalar_on_random_rows(row in proptest::collection::vec(proptest::num::u8::ANY, 0..800), tau: u8) {
            let row = &row[..row.len() / 4 * 4];
            proptest::prop_assert_eq!(row_sums(row, tau), row_sums_scalar(row, tau));
        }
    }

    /// The moments of a whole window (`img` from `origin`) a pixel at a time, from their
    /// definition.
    fn pixel_by_pixel(img: &RgbaImage, origin: (u32, u32), tau: u8) -> Moments {
        let (w, h) = img.dimensions();
        let mut m = Moments::default();
        for (x, y, p) in img.enumerate_pixels() {
            let v = weight(&p.0, tau) as u64;
            m.m00 += v;
            m.m10 += v * (2 * (origin.0 + x) as u64 + 1);
            m.m01 += v * (2 * (origin.1 + y) as u64 + 1);
            if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                m.border += v;
            }
        }
        m
    }

    /// A window in which only `weighs` can weigh (grey elsewhere, red and noise inside, the part
    /// often cut by the window's sides or one pixel wide): its moments summed there alone are
    /// the whole window's, its border weight included.
    #[test]
    fn moments_within_the_part_that_weighs_are_the_windows() {
        let mut rng = Rng::new(7, 3);
        let mut pick = |n: u32| (rng.next_u64() % n as u64) as u32;
        let (mut cut, mut n) = (0, 0);
        for _ in 0..3000 {
            let (w, h) = (1 + pick(40), 1 + pick(40));
            let origin = (pick(30), pick(30));
            let rect = Rect { x: origin.0, y: origin.1, w, h };
            // The part: anywhere around the window, often over its edges.
            let (px, py) = ((origin.0 + pick(w + 10)).saturating_sub(5), (origin.1 + pick(h + 10)).saturating_sub(5));
            let weighs = Rect { x: px, y: py, w: pick(w + 6), h: pick(h + 6) };
            let tau = [0u8, 40, 120][pick(3) as usize];
            let mut img = RgbaImage::new(w, h);
            for (x, y, p) in img.enumerate_pixels_mut() {
                let inside = weighs.intersect(&Rect { x: origin.0 + x, y: origin.1 + y, w: 1, h: 1 }).is_some();
                let g = (pick(256)) as u8;
                *p = match inside {
                    true => image::Rgba([pick(256) as u8, pick(256) as u8, pick(256) as u8, 255]),
                    false => image::Rgba([g, g, g, 255]),
                };
            }
            let want = pixel_by_pixel(&img, origin, tau);
            assert_eq!(moments_cpu(&img, origin, rect, tau), want, "{rect:?}, τ = {tau}");
            assert_eq!(
                moments_cpu_within(&img, origin, rect, weighs, tau),
                want,
                "{rect:?}, part {weighs:?}, τ = {tau}"
            );
            n += 1;
            cut += (want.border > 0 && rect.intersect(&weighs) != Some(rect)) as u32;
        }
        // (Parts that hold border weight without being the whole window: the border's cases.)
        assert!(cut > 300, "{cut} of {n} windows had border weight in a part");
    }

    #[test]
    fn simd_rows_equal_scalar_rows() {
        let mut rng = Rng::new(1, 2);
        for n in [1usize, 7, 8, 9, 16, 37, 100, 181, 182, 640] {
            for tau in [0u8, 40, 200] {
                let row: Vec<u8> = (0..n * 4)
                    .map(|i| {
                        let v = (rng.next_u64() & 0xff) as u8;
                        // Many red pixels, some saturated, to exercise the bounds.
                        if i % 4 == 0 && v > 100 { 255 } else { v }
                    })
                    .collect();
                assert_eq!(row_sums(&row, tau), row_sums_scalar(&row, tau), "n = {n}, τ = {tau}");
                #[cfg(target_arch = "x86_64")]
                if n <= SIMD_MAX_WIDTH {
                    // The SSE2 kernel too, even where AVX2 is used.
                    let k = RowKernel::new(n);
                    // SAFETY: SSE2 is baseline on x86_64.
                    assert_eq!(
                        unsafe { row_sums_sse2(&row, tau, &k.coords) },
                        row_sums_scalar(&row, tau),
                        "sse2 n = {n}"
                    );
                }
            }
        }
        // The worst case for the bounds: every pixel pure red.
        let row: Vec<u8> = (0..181).flat_map(|_| [255u8, 0, 0, 255]).collect();
        assert_eq!(row_sums(&row, 0), row_sums_scalar(&row, 0));
    }
}
