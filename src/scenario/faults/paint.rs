//! The faults that paint, drawn on a noise-free frame or window: distractors, occluders,
//! the exposure's blur and the light.

use image::RgbaImage;

use super::{Fault, OCCLUDER_GREY};

/// The disc's image where the faults need it: centre and radius, px, and image velocity, px/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscImage {
    /// Centre, px.
    pub centre: [f64; 2],
    /// Radius, px.
    pub radius: f64,
    /// Image velocity, px/s (from the last frame; 0 at the first).
    pub velocity: [f64; 2],
}

/// Longest blur kernel, samples (a streak of up to 63 px).
pub const MAX_BLUR_SAMPLES: usize = 64;

/// Paint the faults active at `t` on `img`, a noise-free part of the frame whose top-left pixel
/// is `origin` in the frame: distractors, then occluders (in front), then blur, then
/// illumination.
/// Returns whether anything was painted.
pub fn paint(faults: &[Fault], img: &mut RgbaImage, origin: (u32, u32), t: f64, disc: DiscImage) -> bool {
    let mut painted = false;
    let (ox, oy) = (origin.0 as f64, origin.1 as f64);
    let (w, h) = img.dimensions();
    // Pixels whose centre lies in [v0, v1) (frame px) along an axis of n pixels from o.
    let range = |v0: f64, v1: f64, o: f64, n: u32| -> (u32, u32) {
        let a = (v0 - o - 0.5).ceil().clamp(0.0, n as f64) as u32;
        let b = (v1 - o - 0.5).ceil().clamp(0.0, n as f64) as u32;
        (a, b.max(a))
    };
    let cols = |x0, x1| range(x0, x1, ox, w);
    let rows = |y0, y1| range(y0, y1, oy, h);
    for f in faults.iter().filter(|f| f.active(t)) {
        if let Fault::Distractor { t0, image_px, radius, velocity, colour, .. } = *f {
            let c = [image_px[0] + velocity[0] * (t - t0), image_px[1] + velocity[1] * (t - t0)];
            let (x0, x1) = cols(c[0] - radius, c[0] + radius + 1.0);
            let (y0, y1) = rows(c[1] - radius, c[1] + radius + 1.0);
            for y in y0..y1 {
                for x in x0..x1 {
                    let (dx, dy) = (ox + x as f64 + 0.5 - c[0], oy + y as f64 + 0.5 - c[1]);
                    if dx * dx + dy * dy <= radius * radius {
                        img.put_pixel(x, y, image::Rgba([colour[0], colour[1], colour[2], 255]));
                        painted = true;
                    }
                }
            }
        }
    }
    for f in faults.iter().filter(|f| f.active(t)) {
        if let Fault::Occlusion { fraction, rect, .. } = *f {
            let [x0, y0, x1, y1] = match rect {
                Some([x, y, rw, rh]) => [x, y, x + rw, y + rh],
                None if fraction <= 0.0 => continue,
                None => {
                    let r = disc.radius + 2.0;
                    let [cx, cy] = disc.centre;
                    let right = if fraction >= 1.0 { cx + r } else { cx - disc.radius + 2.0 * disc.radius * fraction };
                    [cx - r, cy - r, right, cy + r]
                }
            };
            let (a, b) = cols(x0, x1);
            let (c, d) = rows(y0, y1);
            for y in c..d {
                for x in a..b {
                    img.put_pixel(x, y, image::Rgba([OCCLUDER_GREY, OCCLUDER_GREY, OCCLUDER_GREY, 255]));
                    painted = true;
                }
            }
        }
    }
    for f in faults.iter().filter(|f| f.active(t)) {
        if let Fault::Blur { exposure, .. } = *f {
            painted |= blur(img, disc.velocity, exposure);
        }
    }
    for f in faults.iter().filter(|f| f.active(t)) {
        if let Fault::Illumination { t0, t1, gain, offset, ramp } = *f {
            // 0 → 1 over the ramp after t0, 1 → 0 over the ramp before t1.
            let k = if ramp > 0.0 { ((t - t0) / ramp).min((t1 - t) / ramp).clamp(0.0, 1.0) } else { 1.0 };
            let (g, o) = (1.0 + k * (gain - 1.0), k * offset);
            for p in img.pixels_mut() {
                for v in &mut p.0[..3] {
                    *v = (g * *v as f64 + o).round().clamp(0.0, 255.0) as u8;
                }
            }
            painted = true;
        }
    }
    painted
}

/// How far the exposure's blur ([`paint`]'s, of the faults active at t) moves the disc's
/// centroid: pixel x sees the frame at x + round(v·a·T_e), a over the kernel's samples
/// (`blur_offsets`), so the image stands at the mean of those offsets behind (−v·T_e/2, to
/// rounding), summed over the active blurs as `paint` applies each; None without a blur that
/// moves the image.
pub fn exposure_lag(faults: &[Fault], t: f64, disc: &DiscImage) -> Option<[f64; 2]> {
    let mut lag: Option<[f64; 2]> = None;
    for f in faults.iter().filter(|f| f.active(t)) {
        let Fault::Blur { exposure, .. } = *f else { continue };
        let Some(offsets) = blur_offsets(disc.velocity, exposure) else { continue };
        let n = offsets.len() as f64;
        let l = lag.get_or_insert([0.0; 2]);
        l[0] -= offsets.iter().map(|o| o.0.round()).sum::<f64>() / n;
        l[1] -= offsets.iter().map(|o| o.1.round()).sum::<f64>() / n;
    }
    lag
}

/// The blur kernel of an exposure at image velocity `velocity` (px/s): the offsets v·a·T_e, a
/// from 0 to 1 over up to [`MAX_BLUR_SAMPLES`] samples; None when the streak is under half a
/// pixel (nothing moves).
fn blur_offsets([vx, vy]: [f64; 2], exposure: f64) -> Option<Vec<(f64, f64)>> {
    let len = vx.hypot(vy) * exposure;
    if len < 0.5 {
        return None;
    }
    let k = (len.ceil() as usize + 1).min(MAX_BLUR_SAMPLES);
    let offsets = (0..k).map(|s| {
        let a = s as f64 / (k - 1) as f64;
        (vx * exposure * a, vy * exposure * a)
    });
    Some(offsets.collect())
}

/// The exposure's motion blur on `img` (the scene moving at the disc's image `velocity`, px/s);
/// whether anything moved far enough to blur.
fn blur(img: &mut RgbaImage, velocity: [f64; 2], exposure: f64) -> bool {
    let (w, h) = img.dimensions();
    // The mean of the image over the exposure, as if everything moved with the disc:
    // at a time a·exposure earlier the scene stood v·a·exposure behind, so pixel x
    // sees the frame's x + v·a·exposure (nearest pixel, cut to the image).
    let Some(offsets) = blur_offsets(velocity, exposure) else { return false };
    let k = offsets.len();
    let src = img.clone();
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for &(dx, dy) in &offsets {
                let sx = (x as f64 + dx).round().clamp(0.0, (w - 1) as f64) as u32;
                let sy = (y as f64 + dy).round().clamp(0.0, (h - 1) as f64) as u32;
                let p = src.get_pixel(sx, sy).0;
                for (a, v) in acc.iter_mut().zip(p) {
                    *a += v as u32;
                }
            }
            let p = img.get_pixel_mut(x, y);
            for (v, a) in p.0.iter_mut().zip(acc) {
                *v = ((a + k as u32 / 2) / k as u32) as u8;
            }
        }
    }
    true
}
