//! Exact integer image moments of the redness weight, in half-pixel units.
//!
//! Pixel (i, j) has centre (i + ½, j + ½); coordinates are doubled so they are the odd integers
//! X = 2i + 1, Y = 2j + 1 and every sum is an exact integer. First moments use full-frame
//! coordinates; second moments use coordinates local to the window's top-left corner (what
//! the shape checks need, and it keeps the sums small).
//!
//! Overflow bound: for an N×N window, w ≤ 255 and local X ≤ 2N, so the largest sum
//! m20 ≤ N²·255·(2N)² = 1020 N⁴, which fits in u64 for N ≤ 11 500; first moments with frames up
//! to 8192 px are ≤ N²·255·16384. Frames and windows are limited to 8192 px.

use image::RgbaImage;

use crate::render::Rect;

/// Moments of w = max(0, R − max(G, B) − τ) over a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Moments {
    /// Σ w.
    pub m00: u64,
    /// Σ w X, X = 2i + 1 in full-frame columns.
    pub m10: u64,
    /// Σ w Y, Y = 2j + 1 in full-frame rows.
    pub m01: u64,
    /// Σ w x², x = 2(i − window x) + 1.
    pub m20: u64,
    /// Σ w x y (window-local, doubled).
    pub m11: u64,
    /// Σ w y² (window-local, doubled).
    pub m02: u64,
    /// Σ w over the window's border pixels (a blob that touches the border is cut).
    pub border: u64,
}

impl Moments {
    /// Centroid in full-frame pixel coordinates, None if there is no weight.
    pub fn centroid(&self) -> Option<(f64, f64)> {
        (self.m00 > 0).then(|| (self.m10 as f64 / (2.0 * self.m00 as f64), self.m01 as f64 / (2.0 * self.m00 as f64)))
    }

    /// Central second moments (μ20, μ11, μ02) in px², from the window-local sums.
    pub fn central(&self, window: Rect) -> Option<(f64, f64, f64)> {
        let n = self.m00 as f64;
        if n == 0.0 {
            return None;
        }
        let (cx, cy) = self.centroid()?;
        // Local doubled coordinates of the centroid.
        let (lx, ly) = (2.0 * (cx - window.x as f64), 2.0 * (cy - window.y as f64));
        let mu20 = self.m20 as f64 / n - lx * lx;
        let mu02 = self.m02 as f64 / n - ly * ly;
        let mu11 = self.m11 as f64 / n - lx * ly;
        Some((mu20 / 4.0, mu11 / 4.0, mu02 / 4.0))
    }
}

/// Redness weight of one RGBA pixel.
#[inline(always)]
pub fn weight(p: &[u8], tau: u8) -> u32 {
    (p[0] as i32 - (p[1].max(p[2]) as i32) - tau as i32).max(0) as u32
}

/// Moments over `rect` of a frame of which `img` holds the part starting at `origin` (the whole
/// frame: origin (0, 0); a read-back window: origin (rect.x, rect.y)).
pub fn moments_cpu(img: &RgbaImage, origin: (u32, u32), rect: Rect, tau: u8) -> Moments {
    assert!(
        rect.x >= origin.0
            && rect.y >= origin.1
            && rect.x + rect.w <= origin.0 + img.width()
            && rect.y + rect.h <= origin.1 + img.height(),
        "window {rect:?} is not inside the image"
    );
    let stride = img.width() as usize * 4;
    let raw = img.as_raw();
    let (ox, oy) = ((rect.x - origin.0) as usize, (rect.y - origin.1) as usize);
    let w = rect.w as usize;
    let mut m = Moments::default();
    // Per-row sums in local coordinates; rows of at most 8192 px keep Σ w x² < 2⁶⁴.
    let (mut s0, mut s1, mut s2, mut s1y, mut sy, mut sy2) = (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
    let mut border = 0u64;
    for r in 0..rect.h as usize {
        let start = (oy + r) * stride + ox * 4;
        let row = &raw[start..start + w * 4];
        let (mut a0, mut a1, mut a2) = (0u64, 0u64, 0u64);
        for (i, p) in row.chunks_exact(4).enumerate() {
            let wt = weight(p, tau) as u64;
            let x = 2 * i as u64 + 1;
            a0 += wt;
            a1 += wt * x;
            a2 += wt * x * x;
        }
        let y = 2 * r as u64 + 1;
        s0 += a0;
        s1 += a1;
        s2 += a2;
        sy += a0 * y;
        sy2 += a0 * y * y;
        s1y += a1 * y;
        if r == 0 || r + 1 == rect.h as usize {
            border += a0;
        } else if w > 0 {
            border += weight(&row[..4], tau) as u64;
            if w > 1 {
                border += weight(&row[(w - 1) * 4..], tau) as u64;
            }
        }
    }
    m.m00 = s0;
    // Local → full frame: X = x + 2·rect.x.
    m.m10 = s1 + 2 * rect.x as u64 * s0;
    m.m01 = sy + 2 * rect.y as u64 * s0;
    m.m20 = s2;
    m.m11 = s1y;
    m.m02 = sy2;
    m.border = border;
    m
}
