//! Whole-frame passes of a search, a vector of pixels at a time: where a frame's red weight lies
//! (the rows that hold any, and their first and last weighted column), the frame's grey sum
//! and its histogram of redness (a dim frame's threshold).
//! A 640×480 frame is 307 200 pixels, which a pixel-at-a-time pass takes ~1 ns each over; a
//! search that finds nothing passes over it four times (the blobs' box, whether it is dark,
//! twice, and a dark frame's redness).
//! Each pass gives exactly what its one-pixel reference does (the tests below).

use image::RgbaImage;

use super::{Blob, DARK_GREY, Moments, moments_cpu_within, weight};
use crate::vision::rect::Rect;

/// A whole frame for a search: `pixels`, its part from `origin`, in a frame of `size` that is
/// black — every byte 0 — elsewhere (what a batch renders for a whole-frame search when only the
/// disc can weigh: the disc's part). Each pass over it gives what the same pass over the whole
/// frame gives, without the frame. A frame in memory is its own part ([`SearchFrame::whole`]).
#[derive(Debug, Clone, Copy)]
pub struct SearchFrame<'a> {
    pixels: &'a RgbaImage,
    origin: (u32, u32),
    size: (u32, u32),
}

impl<'a> SearchFrame<'a> {
    /// The whole frame in memory.
    pub fn whole(frame: &'a RgbaImage) -> Self {
        SearchFrame { pixels: frame, origin: (0, 0), size: frame.dimensions() }
    }

    /// The frame of `size` that is `pixels` from `origin` and black elsewhere; None when the
    /// part does not lie inside the frame.
    pub fn black_outside(pixels: &'a RgbaImage, origin: (u32, u32), size: (u32, u32)) -> Option<Self> {
        let inside = |o: u32, w: u32, s: u32| o.checked_add(w).is_some_and(|e| e <= s);
        (inside(origin.0, pixels.width(), size.0) && inside(origin.1, pixels.height(), size.1)).then_some(SearchFrame {
            pixels,
            origin,
            size,
        })
    }

    /// The frame's size.
    pub fn size(&self) -> (u32, u32) {
        self.size
    }

    /// Where its part lies in the frame.
    fn part(&self) -> Rect {
        Rect { x: self.origin.0, y: self.origin.1, w: self.pixels.width(), h: self.pixels.height() }
    }

    /// The moments over `rect`, a rectangle inside the frame ([`super::moments_cpu`] of the
    /// frame; black weighs nothing, so only the part's pixels are summed).
    pub fn moments(&self, rect: Rect, tau: u8) -> Moments {
        moments_cpu_within(self.pixels, self.origin, rect, self.part(), tau)
    }

    /// Its pixels, w × h.
    fn area(&self) -> u64 {
        self.size.0 as u64 * self.size.1 as u64
    }

    /// The 8-connected blobs of positive weight ([`super::blobs`]).
    pub fn blobs(&self, tau: u8) -> Vec<Blob> {
        super::blobs::blobs_in(self.pixels, self.origin, self.size, tau)
    }

    /// The mean grey level (R + G + B)/3 ([`super::mean_grey`]).
    pub fn mean_grey(&self) -> f64 {
        grey_sum(self.pixels) as f64 / (3 * self.area().max(1)) as f64
    }

    /// Whether the frame is dim ([`super::is_dark`]).
    pub fn is_dark(&self) -> bool {
        self.mean_grey() < DARK_GREY
    }

    /// The histogram of redness R − max(G, B), 256 bins: the part's, and the black pixels'
    /// redness 0.
    pub fn redness_histogram(&self) -> [u32; 256] {
        let mut hist = redness_histogram(self.pixels);
        let part = self.pixels.width() as u64 * self.pixels.height() as u64;
        hist[0] += (self.area() - part) as u32;
        hist
    }

    /// The frame's pixels in `rect` (cut to the frame), black outside the part.
    pub fn crop(&self, rect: Rect) -> RgbaImage {
        let (x, y) = (rect.x.min(self.size.0), rect.y.min(self.size.1));
        let (w, h) = (rect.w.min(self.size.0 - x), rect.h.min(self.size.1 - y));
        let mut out = RgbaImage::new(w, h);
        let part = self.part();
        if let Some(both) = part.intersect(&Rect { x, y, w, h }) {
            let row = both.w as usize * 4;
            for r in 0..both.h as usize {
                let from = ((both.y - part.y) as usize + r) * part.w as usize * 4 + (both.x - part.x) as usize * 4;
                let to = ((both.y - y) as usize + r) * w as usize * 4 + (both.x - x) as usize * 4;
                out.as_mut()[to..to + row].copy_from_slice(&self.pixels.as_raw()[from..from + row]);
            }
        }
        out
    }
}

/// The box (x0, y0, x1, y1), inclusive, of the pixels of positive weight at τ; None if none has.
pub fn weighted_box(frame: &RgbaImage, tau: u8) -> Option<(u32, u32, u32, u32)> {
    let w = frame.width() as usize;
    let mut found: Option<(u32, u32, u32, u32)> = None;
    for (y, row) in pixels(frame).chunks_exact(4 * w.max(1)).enumerate() {
        if !row_has_weight(row, tau) {
            continue;
        }
        // (Only rows that hold weight are walked pixel by pixel: the disc's ~30 of 480.)
        let first = row.chunks_exact(4).position(|p| weight(p, tau) > 0);
        let last = row.chunks_exact(4).rposition(|p| weight(p, tau) > 0);
        if let (Some(a), Some(b)) = (first, last) {
            let (a, b, y) = (a as u32, b as u32, y as u32);
            found = Some(match found {
                None => (a, y, b, y),
                Some((x0, y0, x1, _)) => (x0.min(a), y0, x1.max(b), y),
            });
        }
    }
    found
}

/// The image's own bytes (its buffer may be longer).
fn pixels(frame: &RgbaImage) -> &[u8] {
    let raw = frame.as_raw();
    &raw[..(4 * frame.width() as usize * frame.height() as usize).min(raw.len())]
}

/// Whether any pixel of `row` (RGBA) has positive weight at τ.
fn row_has_weight(row: &[u8], tau: u8) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE2 is part of the x86_64 baseline.
        unsafe { row_has_weight_sse2(row, tau) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    row.chunks_exact(4).any(|p| weight(p, tau) > 0)
}

/// [`row_has_weight`] 4 pixels a step, the weight on bytes as the moments' kernels compute it
/// (max(0, max(0, R − max(G, B)) − τ) with saturating byte subtractions), the rest scalar.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
unsafe fn row_has_weight_sse2(row: &[u8], tau: u8) -> bool {
    use std::arch::x86_64::*;
    let tauv = _mm_set1_epi8(tau as i8);
    let low = _mm_set1_epi32(0xFF);
    let mut any = _mm_setzero_si128();
    let blocks = row.chunks_exact(16);
    let rest = blocks.remainder();
    for b in blocks {
        // SAFETY: b is 16 bytes.
        let v = unsafe { _mm_loadu_si128(b.as_ptr() as *const __m128i) };
        let mx = _mm_max_epu8(_mm_srli_epi32(v, 8), _mm_srli_epi32(v, 16));
        any = _mm_or_si128(any, _mm_and_si128(_mm_subs_epu8(_mm_subs_epu8(v, mx), tauv), low));
    }
    _mm_movemask_epi8(_mm_cmpeq_epi8(any, _mm_setzero_si128())) != 0xFFFF
        || rest.chunks_exact(4).any(|p| weight(p, tau) > 0)
}

/// The frame's histogram of redness R − max(G, B) (0 where negative), 256 bins.
pub fn redness_histogram(frame: &RgbaImage) -> [u32; 256] {
    let mut hist = [0u32; 256];
    let raw = pixels(frame);
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE2 is part of the x86_64 baseline.
        unsafe { redness_histogram_sse2(raw, &mut hist) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    redness_histogram_scalar(raw, &mut hist);
    hist
}

/// The reference: one pixel at a time.
fn redness_histogram_scalar(raw: &[u8], hist: &mut [u32; 256]) {
    for p in raw.chunks_exact(4) {
        hist[(p[0] as i32 - p[1].max(p[2]) as i32).max(0) as usize] += 1;
    }
}

/// [`redness_histogram`] with the pixels of no redness (nearly all of a frame: grey plate and
/// arm) counted 4 at a time; only a block of 4 holding redness is binned pixel by pixel.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
unsafe fn redness_histogram_sse2(raw: &[u8], hist: &mut [u32; 256]) {
    use std::arch::x86_64::*;
    let low = _mm_set1_epi32(0xFF);
    let mut grey = 0u32;
    let blocks = raw.chunks_exact(16);
    let rest = blocks.remainder();
    for b in blocks {
        // SAFETY: b is 16 bytes.
        let v = unsafe { _mm_loadu_si128(b.as_ptr() as *const __m128i) };
        let mx = _mm_max_epu8(_mm_srli_epi32(v, 8), _mm_srli_epi32(v, 16));
        let red = _mm_and_si128(_mm_subs_epu8(v, mx), low);
        if _mm_movemask_epi8(_mm_cmpeq_epi8(red, _mm_setzero_si128())) == 0xFFFF {
            grey += 4;
        } else {
            redness_histogram_scalar(b, hist);
        }
    }
    hist[0] += grey;
    redness_histogram_scalar(rest, hist);
}

/// Σ (R + G + B) over the frame's pixels.
pub fn grey_sum(frame: &RgbaImage) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE2 is part of the x86_64 baseline.
        unsafe { grey_sum_sse2(pixels(frame)) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    grey_sum_scalar(pixels(frame))
}

/// The reference: one pixel at a time.
fn grey_sum_scalar(raw: &[u8]) -> u64 {
    raw.chunks_exact(4).map(|p| p[0] as u64 + p[1] as u64 + p[2] as u64).sum()
}

/// [`grey_sum`] 4 pixels a step: alpha masked off, `psadbw` against zero sums each 8 bytes into
/// a 64-bit lane (exact: integers throughout).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
unsafe fn grey_sum_sse2(raw: &[u8]) -> u64 {
    use std::arch::x86_64::*;
    let rgb = _mm_set1_epi32(0x00FF_FFFF);
    let mut acc = _mm_setzero_si128();
    let blocks = raw.chunks_exact(16);
    let rest = blocks.remainder();
    for b in blocks {
        // SAFETY: b is 16 bytes.
        let v = unsafe { _mm_loadu_si128(b.as_ptr() as *const __m128i) };
        acc = _mm_add_epi64(acc, _mm_sad_epu8(_mm_and_si128(v, rgb), _mm_setzero_si128()));
    }
    let mut lanes = [0u64; 2];
    // SAFETY: lanes is 16 bytes.
    unsafe { _mm_storeu_si128(lanes.as_mut_ptr() as *mut __m128i, acc) };
    lanes[0] + lanes[1] + grey_sum_scalar(rest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use smc_control::rng::Rng;

    /// The box of weighted pixels by looking at each one.
    fn box_by_pixel(frame: &RgbaImage, tau: u8) -> Option<(u32, u32, u32, u32)> {
        let mut b: Option<(u32, u32, u32, u32)> = None;
        for (x, y, p) in frame.enumerate_pixels() {
            if weight(&p.0, tau) > 0 {
                b = Some(b.map_or((x, y, x, y), |(x0, y0, x1, y1)| (x0.min(x), y0.min(y), x1.max(x), y1.max(y))));
            }
        }
        b
    }

    /// A grey frame with `spots` red pixels of redness about τ (±2) at random places, of a width
    /// that is not always a multiple of 4 pixels (the scalar tail) — grey noise everywhere.
    fn frame(rng: &mut Rng, w: u32, h: u32, tau: u8, spots: usize) -> RgbaImage {
        let mut img = RgbaImage::from_fn(w, h, |_, _| {
            let g = (rng.uniform() * 255.0) as u8;
            let d = |rng: &mut Rng| (rng.uniform() * 6.0) as u8;
            image::Rgba([g.saturating_add(d(rng)), g.saturating_add(d(rng)), g.saturating_add(d(rng)), 255])
        });
        for _ in 0..spots {
            let (x, y) = ((rng.uniform() * w as f64) as u32 % w, (rng.uniform() * h as f64) as u32 % h);
            let g = (rng.uniform() * 100.0) as u8;
            let r = (g as i32 + tau as i32 + (rng.uniform() * 5.0) as i32 - 2).clamp(0, 255) as u8;
            img.put_pixel(x, y, image::Rgba([r, g, g.saturating_sub(1), (rng.uniform() * 255.0) as u8]));
        }
        img
    }

    /// The vector passes give exactly what one pixel at a time gives: at the threshold's edge
    /// (redness τ − 2 … τ + 2), over grey noise, alpha of any value, widths with a tail, none,
    /// one and many weighted pixels, τ = 0 and 255.
    #[test]
    fn the_vector_passes_are_the_pixel_passes() {
        let mut rng = Rng::new(41, 3);
        let mut boxes = 0;
        for k in 0..300 {
            let (w, h) = (1 + (rng.uniform() * 70.0) as u32, 1 + (rng.uniform() * 40.0) as u32);
            let tau = [0u8, 1, 40, 60, 254, 255][k % 6];
            let img = frame(&mut rng, w, h, tau, k % 4);
            assert_eq!(weighted_box(&img, tau), box_by_pixel(&img, tau), "{w}×{h}, τ = {tau}");
            boxes += weighted_box(&img, tau).is_some() as u32;
            assert_eq!(grey_sum(&img), grey_sum_scalar(img.as_raw()), "{w}×{h}");
            let mut hist = [0u32; 256];
            redness_histogram_scalar(img.as_raw(), &mut hist);
            assert_eq!(redness_histogram(&img), hist, "{w}×{h}");
        }
        // Both outcomes were seen (a test of `None` alone would pass an always-None pass).
        assert!((100..300).contains(&boxes), "{boxes}");
        let white = RgbaImage::from_pixel(640, 480, image::Rgba([255, 255, 255, 255]));
        assert_eq!(grey_sum(&white), 640 * 480 * 765);
        // A flat frame with a few red pixels (the blocks of no redness counted 4 at a time).
        let mut flat = RgbaImage::new(641, 3);
        for (k, x) in [0u32, 5, 320, 640].into_iter().enumerate() {
            flat.put_pixel(x, k as u32 % 3, image::Rgba([200, 10 * k as u8, 0, 255]));
        }
        let hist = redness_histogram(&flat);
        assert_eq!((hist[0], hist[200], hist[190], hist[180], hist[170]), (641 * 3 - 4, 1, 1, 1, 1));
        assert_eq!(weighted_box(&flat, 40), Some((0, 0, 640, 2)));
        // A buffer longer than its image: the rows past the image's are not the image's.
        let mut raw = vec![128u8; 4 * 8 * 3];
        raw.extend((0..8).flat_map(|_| [255, 0, 0, 255]));
        let long = RgbaImage::from_raw(8, 3, raw).expect("large enough");
        assert_eq!(weighted_box(&long, 40), None);
        assert_eq!((grey_sum(&long), redness_histogram(&long)[0]), (24 * 384, 24));
    }
}
