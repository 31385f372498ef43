//! The connected red blobs of a frame (a whole-frame search and a window's separation): each
//! blob's mass, first moments, spread and whether it touches the frame's edge.

use image::RgbaImage;
use imageproc::region_labelling::{Connectivity, connected_components};

use super::weight;

/// A connected red blob of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Σ w over the blob.
    pub mass: u64,
    /// Σ w X, Σ w Y (full-frame doubled coordinates, as in [`Moments`](super::Moments)).
    pub m10: u64,
    /// Σ w Y (full-frame doubled coordinates).
    pub m01: u64,
    /// Some pixel of the blob lies on the frame's outermost rows or columns.
    pub touches_edge: bool,
    /// Σ w |p|² over the pixel centres p, px² (for the spread).
    pub m2: f64,
    /// Σ w x² and Σ w x y over the pixel centres (with `m2`, for the elongation), px².
    pub mxx: f64,
    /// Σ w x y, px².
    pub mxy: f64,
    /// Its pixels of positive weight.
    pub pixels: u64,
}

/// How elongated a blob may be and still be a disc's image on its own — an ellipse of axis
/// ratio 0.82 or rounder (measured 0.17 for a disc through a lens tilted 0.28 rad, dimmed and
/// blurred), where a disc merged with a look-alike of a fifth its weight on its rim has, by
/// its second moments, about 0.27.
pub const DISC_ELONGATION: f64 = 0.2;

/// The spread per pixel of a disc's image, px² a pixel: 1/(2π) for a uniform disc (measured
/// 0.95–0.99 of it for a dimmed, blurred disc through a lens; its anti-aliased rim lowers it,
/// an ellipse's shape raises it).
const DISC_SPREAD_PER_PIXEL: (f64, f64) = (0.8 / std::f64::consts::TAU, 1.1 / std::f64::consts::TAU);

impl Blob {
    /// The blob's centroid in the frame's px.
    pub fn centre(&self) -> (f64, f64) {
        (self.m10 as f64 / (2.0 * self.mass as f64), self.m01 as f64 / (2.0 * self.mass as f64))
    }

    /// Σ w r² / Σ w about the blob's centroid, px² (see [`super::Tracker::accept_window_pixels`]).
    pub fn spread(&self) -> f64 {
        if self.mass == 0 {
            return 0.0;
        }
        let (cx, cy) = (self.m10 as f64 / (2.0 * self.mass as f64), self.m01 as f64 / (2.0 * self.mass as f64));
        (self.m2 / self.mass as f64 - cx * cx - cy * cy).max(0.0)
    }

    /// The anisotropy of the blob's second moments about its centroid, as a window's
    /// (`moments::spread_and_elongation`; 0 for a circle).
    pub fn elongation(&self) -> (f64, f64) {
        if self.mass == 0 {
            return (0.0, 0.0);
        }
        let (n, (cx, cy)) = (self.mass as f64, self.centre());
        let (mxx, myy) = (self.mxx / n - cx * cx, (self.m2 - self.mxx) / n - cy * cy);
        super::moments::spread_and_elongation(mxx, myy, self.mxy / n - cx * cy).1
    }

    /// Whether the blob alone has a disc's shape, whatever disc was expected: as round as
    /// `DISC_ELONGATION` (0.2) says, with the spread per pixel of a filled disc (a ring, a bar or
    /// two discs side by side have more) — for taking a lone disc back when what the tracker
    /// had learned of its shape no longer fits it.
    pub fn disc_like(&self) -> bool {
        let (ex, ey) = self.elongation();
        let per_pixel = self.spread() / self.pixels.max(1) as f64;
        ex.hypot(ey) <= DISC_ELONGATION && (DISC_SPREAD_PER_PIXEL.0..=DISC_SPREAD_PER_PIXEL.1).contains(&per_pixel)
    }
}

/// The 8-connected blobs of positive weight in `frame`.
pub fn blobs(frame: &RgbaImage, tau: u8) -> Vec<Blob> {
    blobs_in(frame, (0, 0), frame.dimensions(), tau)
}

/// [`blobs`] of a frame of size (w, h) that is `frame` from `origin` and weighs nothing
/// elsewhere ([`super::SearchFrame`]): in frame coordinates, cut by the frame's edge.
pub(super) fn blobs_in(frame: &RgbaImage, origin: (u32, u32), (w, h): (u32, u32), tau: u8) -> Vec<Blob> {
    // Bounding box of weighted pixels first: labelling runs only there.
    let Some((x0, y0, x1, y1)) = super::scan::weighted_box(frame, tau) else {
        return Vec::new();
    };
    // One pixel of background around the box: imageproc 0.27's labelling panics on a 1×1
    // mask (its label 1 overruns a forest of one), i.e. on a frame with one weighted pixel.
    let (cw, ch) = (x1 - x0 + 3, y1 - y0 + 3);
    let mask = image::GrayImage::from_fn(cw, ch, |x, y| {
        let inside = x >= 1 && y >= 1 && x < cw - 1 && y < ch - 1;
        let on = inside && weight(&frame.get_pixel(x0 + x - 1, y0 + y - 1).0, tau) > 0;
        image::Luma([if on { 255 } else { 0 }])
    });
    let labels = connected_components(&mask, Connectivity::Eight, image::Luma([0u8]));
    let mut out: Vec<Blob> = Vec::new();
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l[0] as usize;
        if l == 0 {
            continue;
        }
        if out.len() < l {
            out.resize(
                l,
                Blob { mass: 0, m10: 0, m01: 0, touches_edge: false, m2: 0.0, mxx: 0.0, mxy: 0.0, pixels: 0 },
            );
        }
        let (px, py) = (x0 + x - 1, y0 + y - 1);
        let wt = weight(&frame.get_pixel(px, py).0, tau) as u64;
        let (fx, fy) = (origin.0 + px, origin.1 + py);
        let b = &mut out[l - 1];
        b.mass += wt;
        b.m10 += wt * (2 * fx as u64 + 1);
        b.m01 += wt * (2 * fy as u64 + 1);
        b.touches_edge |= fx == 0 || fy == 0 || fx + 1 == w || fy + 1 == h;
        let (cx, cy) = (fx as f64 + 0.5, fy as f64 + 0.5);
        b.m2 += wt as f64 * (cx * cx + cy * cy);
        b.mxx += wt as f64 * cx * cx;
        b.mxy += wt as f64 * cx * cy;
        b.pixels += 1;
    }
    out
}
