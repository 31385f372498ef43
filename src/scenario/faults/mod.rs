//! Faults in the loop: what a real camera does to the tracker, put into a scenario as a
//! `[[faults]]` list (`kind` and its keys, times in s, image positions in px of the full
//! frame) and measured per run.
//!
//! - `occlusion {t0, t1, fraction = 1 | rect = [x, y, w, h]}`: a neutral grey occluder in front
//!   of everything. With `fraction` it covers that part of the disc's image diameter from the
//!   disc's left edge (in image x; 1 = the whole disc, with 2 px to spare for its soft edge),
//!   following the disc; with `rect` it stands still in the image.
//! - `drop {t0 = 0, t1 = end, probability = 1}`: frames that never arrive — no image, no
//!   measurement (logged `dropped`, not `lost`; the tracker keeps its window). Each frame in
//!   [t0, t1) is dropped with the probability, drawn from (seed, frame), so a run drops the same
//!   frames however it is driven.
//! - `distractor {t0, t1, image_px, radius = 10, velocity = [0, 0], colour = [220, 30, 30]}`: a
//!   second red disc (hard-edged) at `image_px + velocity (t − t0)`, drawn behind occluders.
//! - `blur {t0 = 0, t1 = end, exposure}`: motion blur — each pixel the mean of the image along
//!   the disc's image velocity (from the last frame) over `exposure` s, as if the whole image
//!   moved with the disc; samples beyond a window's edge repeat its edge pixels.
//! - `latency-jitter {t0 = 0, t1 = end, sigma}`: each command computed in [t0, t1) acts |δ| s
//!   later than the latency L, δ Gaussian of σ, drawn from (seed, sample); never before the
//!   command computed before it. Works with either measurement.
//! - `frame-jitter {t0 = 0, t1 = end, sigma}`: frame n, nominally at n/fps, is taken at
//!   n/fps + δ, δ Gaussian of σ cut to ±0.45 of a period (frames keep their order), drawn from
//!   (seed, n); the controller is told the true time. Works with either measurement.
//! - `illumination {t0, t1, gain = 1, offset = 0, ramp = 0}`: every channel becomes
//!   round(gain·v + offset), clamped to 0..=255, reached over `ramp` s from t0 and left over
//!   `ramp` s before t1 (0: steps). The tracker's threshold τ is absolute; its expected mass
//!   follows a disc-shaped window under another light (`tracker::LIGHT_RATIOS`), and a frame
//!   too dark for that loses the target until the light returns (the lost-target policy).
//!
//! Pixel faults are painted on the noise-free frame (or window) before the sensor noise is
//! added, so the noise is a camera's, on top of what it sees. A fault is active at the samples
//! t with t0 ≤ t < t1.

use serde::{Deserialize, Serialize};

mod paint;
mod stats;

pub use paint::{DiscImage, MAX_BLUR_SAMPLES, exposure_lag, paint};
pub use stats::{AFTER_S, FaultReport, FaultStats, PEAK_WINDOW_S, fault_switches};

/// One fault of a scenario's `[[faults]]` list (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Fault {
    /// A grey occluder over the disc (or a fixed image rectangle).
    Occlusion {
        /// Start, s.
        t0: f64,
        /// End, s.
        t1: f64,
        /// Part of the disc's diameter covered, from its left edge, 0..=1.
        #[serde(default = "whole")]
        fraction: f64,
        /// A fixed rectangle [x, y, w, h] in image px instead.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rect: Option<[f64; 4]>,
    },
    /// Frames that never arrive.
    Drop {
        /// Start, s.
        #[serde(default)]
        t0: f64,
        /// End, s (default: the end of the run).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t1: Option<f64>,
        /// Chance that a frame in [t0, t1) is dropped.
        #[serde(default = "every_frame")]
        probability: f64,
    },
    /// A second red disc in the image.
    Distractor {
        /// Start, s.
        t0: f64,
        /// End, s.
        t1: f64,
        /// Its centre at t0, image px.
        image_px: [f64; 2],
        /// Radius, px.
        #[serde(default = "distractor_radius")]
        radius: f64,
        /// Image velocity, px/s.
        #[serde(default)]
        velocity: [f64; 2],
        /// RGB.
        #[serde(default = "distractor_red")]
        colour: [u8; 3],
    },
    /// Motion blur along the disc's image velocity.
    Blur {
        /// Start, s.
        #[serde(default)]
        t0: f64,
        /// End, s (default: the end of the run).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t1: Option<f64>,
        /// Exposure time, s.
        exposure: f64,
    },
    /// Commands that act late by a random amount (see [`crate::sim::LatencyJitter`]).
    LatencyJitter {
        /// Start, s.
        #[serde(default)]
        t0: f64,
        /// End, s (default: the end of the run).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t1: Option<f64>,
        /// σ of the extra delay, s.
        sigma: f64,
    },
    /// Frames taken at uneven times (see [`crate::sim::FrameJitter`]).
    FrameJitter {
        /// Start, s.
        #[serde(default)]
        t0: f64,
        /// End, s (default: the end of the run).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t1: Option<f64>,
        /// σ of a frame's time offset, s.
        sigma: f64,
    },
    /// The image's gain and offset.
    Illumination {
        /// Start, s.
        t0: f64,
        /// End, s.
        t1: f64,
        /// Gain on every channel.
        #[serde(default = "unit_gain")]
        gain: f64,
        /// Offset, grey levels.
        #[serde(default)]
        offset: f64,
        /// Time to reach the gain and offset, and to leave them, s.
        #[serde(default)]
        ramp: f64,
    },
}

// The keys' defaults: the whole disc hidden, every frame of the span dropped, a distractor
// of 10 px, red, the light unchanged.
fn whole() -> f64 {
    1.0
}
fn every_frame() -> f64 {
    1.0
}
fn distractor_radius() -> f64 {
    10.0
}
fn distractor_red() -> [u8; 3] {
    [220, 30, 30]
}
fn unit_gain() -> f64 {
    1.0
}

/// The occluder's grey (R = G = B: it weighs nothing for the tracker).
pub const OCCLUDER_GREY: u8 = 128;

impl Fault {
    /// The scenario's name for the kind.
    pub fn kind(&self) -> &'static str {
        match self {
            Fault::Occlusion { .. } => "occlusion",
            Fault::Drop { .. } => "drop",
            Fault::Distractor { .. } => "distractor",
            Fault::Illumination { .. } => "illumination",
            Fault::LatencyJitter { .. } => "latency-jitter",
            Fault::Blur { .. } => "blur",
            Fault::FrameJitter { .. } => "frame-jitter",
        }
    }

    /// [t0, t1) (t1 = ∞ for a drop to the end of the run).
    pub fn span(&self) -> (f64, f64) {
        match *self {
            Fault::Occlusion { t0, t1, .. } | Fault::Distractor { t0, t1, .. } | Fault::Illumination { t0, t1, .. } => {
                (t0, t1)
            }
            Fault::Drop { t0, t1, .. }
            | Fault::LatencyJitter { t0, t1, .. }
            | Fault::FrameJitter { t0, t1, .. }
            | Fault::Blur { t0, t1, .. } => (t0, t1.unwrap_or(f64::INFINITY)),
        }
    }

    /// Whether it is active at the sample t.
    pub fn active(&self, t: f64) -> bool {
        let (t0, t1) = self.span();
        t >= t0 && t < t1
    }

    /// Whether it changes pixels (and so needs the rendered measurement's CPU path).
    pub fn paints(&self) -> bool {
        !matches!(self, Fault::Drop { .. } | Fault::LatencyJitter { .. } | Fault::FrameJitter { .. })
    }

    /// Whether it acts on camera frames (and so needs the rendered measurement).
    pub fn needs_frames(&self) -> bool {
        !matches!(self, Fault::LatencyJitter { .. } | Fault::FrameJitter { .. })
    }

    /// Check the keys; `key` is the entry's name (`faults[2]`).
    pub fn validate(&self, key: &str) -> Result<(), String> {
        let finite = |k: &str, v: f64| {
            if v.is_finite() { Ok(()) } else { Err(format!("key `{key}.{k}`: must be a finite number (got {v})")) }
        };
        let span = |t0: f64, t1: f64| -> Result<(), String> {
            finite("t0", t0)?;
            finite("t1", t1)?;
            if t0 < 0.0 {
                return Err(format!("key `{key}.t0`: must be ≥ 0 (got {t0})"));
            }
            if t1 <= t0 {
                return Err(format!("key `{key}.t1`: must be > t0 ({t1} ≤ {t0})"));
            }
            Ok(())
        };
        match *self {
            Fault::Occlusion { t0, t1, fraction, rect } => {
                span(t0, t1)?;
                finite("fraction", fraction)?;
                if !(0.0..=1.0).contains(&fraction) {
                    return Err(format!("key `{key}.fraction`: must be in 0..=1 (got {fraction})"));
                }
                if let Some(r) = rect {
                    r.iter().try_for_each(|v| finite("rect", *v))?;
                    if r[2] <= 0.0 || r[3] <= 0.0 {
                        return Err(format!("key `{key}.rect`: width and height must be > 0"));
                    }
                }
            }
            Fault::Drop { t0, t1, probability } => {
                span(t0, t1.unwrap_or(t0 + 1.0))?;
                finite("probability", probability)?;
                if !(0.0..=1.0).contains(&probability) {
                    return Err(format!("key `{key}.probability`: must be in 0..=1 (got {probability})"));
                }
            }
            Fault::Distractor { t0, t1, image_px, radius, velocity, .. } => {
                span(t0, t1)?;
                image_px.iter().try_for_each(|v| finite("image_px", *v))?;
                velocity.iter().try_for_each(|v| finite("velocity", *v))?;
                finite("radius", radius)?;
                if !(radius > 0.0 && radius <= 1000.0) {
                    return Err(format!("key `{key}.radius`: must be in (0, 1000] px (got {radius})"));
                }
            }
            Fault::Blur { t0, t1, exposure } => {
                span(t0, t1.unwrap_or(t0 + 1.0))?;
                finite("exposure", exposure)?;
                if !(0.0..=1.0).contains(&exposure) {
                    return Err(format!("key `{key}.exposure`: must be in 0..=1 s (got {exposure})"));
                }
            }
            Fault::LatencyJitter { t0, t1, sigma } | Fault::FrameJitter { t0, t1, sigma } => {
                span(t0, t1.unwrap_or(t0 + 1.0))?;
                finite("sigma", sigma)?;
                if !(0.0..=1.0).contains(&sigma) {
                    return Err(format!("key `{key}.sigma`: must be in 0..=1 s (got {sigma})"));
                }
            }
            Fault::Illumination { t0, t1, gain, offset, ramp } => {
                span(t0, t1)?;
                finite("gain", gain)?;
                finite("offset", offset)?;
                finite("ramp", ramp)?;
                if !(0.0..=100.0).contains(&gain) {
                    return Err(format!("key `{key}.gain`: must be in 0..=100 (got {gain})"));
                }
                if ramp < 0.0 || 2.0 * ramp > t1 - t0 {
                    return Err(format!("key `{key}.ramp`: must be in 0..=(t1 − t0)/2 (got {ramp})"));
                }
            }
        }
        Ok(())
    }
}

/// Whether the frame at sample `frame` (time t) never arrives.
pub fn dropped(faults: &[Fault], seed: u64, frame: u64, t: f64) -> bool {
    faults.iter().enumerate().any(|(i, f)| match *f {
        Fault::Drop { probability, .. } if f.active(t) => {
            probability >= 1.0 || unit(seed, frame, i as u64) < probability
        }
        _ => false,
    })
}

/// A uniform number in [0, 1) from (seed, frame, fault): splitmix64 of the three.
fn unit(seed: u64, frame: u64, fault: u64) -> f64 {
    let mut z = seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ fault.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::RgbaImage;

    fn grey(w: u32, h: u32) -> RgbaImage {
        RgbaImage::from_pixel(w, h, image::Rgba([100, 100, 100, 255]))
    }

    /// A red disc of radius r centred at c (frame px) painted on `img`.
    fn red_disc(img: &mut RgbaImage, c: [f64; 2], r: f64) {
        let (w, h) = img.dimensions();
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 + 0.5 - c[0], y as f64 + 0.5 - c[1]);
                if dx * dx + dy * dy <= r * r {
                    img.put_pixel(x, y, image::Rgba([230, 20, 20, 255]));
                }
            }
        }
    }

    /// The redness-weighted centroid of `img` and its mass.
    fn red_centroid(img: &RgbaImage) -> (f64, f64, f64) {
        let (mut m, mut mx, mut my) = (0.0, 0.0, 0.0);
        for (x, y, p) in img.enumerate_pixels() {
            let w = (p.0[0] as f64 - p.0[1].max(p.0[2]) as f64).max(0.0);
            (m, mx, my) = (m + w, mx + w * (x as f64 + 0.5), my + w * (y as f64 + 0.5));
        }
        (m, mx / m, my / m)
    }

    #[test]
    fn a_full_occlusion_covers_the_disc_and_a_half_one_its_left_half() {
        let disc = DiscImage { centre: [50.0, 40.0], radius: 10.0, velocity: [0.0; 2] };
        let occ = |fraction| vec![Fault::Occlusion { t0: 1.0, t1: 2.0, fraction, rect: None }];
        let mut img = grey(100, 80);
        assert!(!paint(&occ(1.0), &mut img, (0, 0), 0.5, disc), "inactive before t0");
        assert!(paint(&occ(1.0), &mut img, (0, 0), 1.0, disc));
        for (x, y) in [(40, 30), (59, 49), (50, 40), (38, 28), (61, 51)] {
            assert_eq!(img.get_pixel(x, y).0[0], OCCLUDER_GREY, "({x}, {y})");
        }
        assert_eq!(img.get_pixel(62, 40).0[0], 100);
        // Half: pixel centres left of x = 50 only; the same in a window at an offset.
        let mut win = grey(30, 30);
        paint(&occ(0.5), &mut win, (35, 25), 1.5, disc);
        assert_eq!(win.get_pixel(49 - 35, 40 - 25).0[0], OCCLUDER_GREY);
        assert_eq!(win.get_pixel(50 - 35, 40 - 25).0[0], 100);
    }

    #[test]
    fn distractor_moves_and_illumination_ramps() {
        let d = vec![Fault::Distractor {
            t0: 0.0,
            t1: 10.0,
            image_px: [20.0, 20.0],
            radius: 3.0,
            velocity: [10.0, 0.0],
            colour: [200, 0, 0],
        }];
        let disc = DiscImage { centre: [0.0, 0.0], radius: 1.0, velocity: [0.0; 2] };
        let mut img = grey(60, 40);
        paint(&d, &mut img, (0, 0), 2.0, disc);
        assert_eq!(img.get_pixel(40, 20).0, [200, 0, 0, 255]);
        assert_eq!(img.get_pixel(20, 20).0[0], 100);
        let l = vec![Fault::Illumination { t0: 0.0, t1: 4.0, gain: 0.5, offset: 10.0, ramp: 1.0 }];
        let mut img = grey(2, 2);
        paint(&l, &mut img, (0, 0), 0.5, disc); // halfway up the ramp: 0.75·100 + 5
        assert_eq!(img.get_pixel(0, 0).0, [80, 80, 80, 255]);
        let mut img = grey(2, 2);
        paint(&l, &mut img, (0, 0), 2.0, disc);
        assert_eq!(img.get_pixel(1, 1).0, [60, 60, 60, 255]);
    }

    /// A streak over the exposure: the blurred disc's weighted centroid is the disc's position
    /// at mid-exposure (v·exposure/2 behind), its mass kept.
    #[test]
    fn blur_centres_the_disc_at_mid_exposure() {
        let mut img = grey(120, 60);
        red_disc(&mut img, [70.0, 30.0], 10.0);
        let centroid = red_centroid;
        let (m0, x0, y0) = centroid(&img);
        let f = vec![Fault::Blur { t0: 0.0, t1: None, exposure: 0.1 }];
        let disc = DiscImage { centre: [70.0, 30.0], radius: 10.0, velocity: [120.0, 0.0] };
        assert!(paint(&f, &mut img, (0, 0), 1.0, disc));
        let (m1, x1, y1) = centroid(&img);
        assert!((x1 - (x0 - 6.0)).abs() < 0.2 && (y1 - y0).abs() < 0.05, "({x0}, {y0}) → ({x1}, {y1})");
        assert!((m1 / m0 - 1.0).abs() < 0.01, "mass {m0} → {m1}");
    }

    /// `exposure_lag` is where the blur moves the disc's centroid: painted at random
    /// velocities and exposures (streaks of 0.5 to 40 px, any direction), the blurred centroid
    /// is the unblurred one plus the lag within 0.1 px; no lag without a blur that moves.
    #[test]
    fn the_exposure_lag_is_where_the_blur_moves_the_centroid() {
        let mut rng = smc_control::rng::Rng::new(11, 0);
        for _ in 0..40 {
            let mut img = grey(160, 120);
            let c = [80.0 + 10.0 * rng.gaussian(), 60.0 + 10.0 * rng.gaussian()];
            red_disc(&mut img, c, 8.0);
            let weight = |img: &RgbaImage| {
                let (_, x, y) = red_centroid(img);
                [x, y]
            };
            let before = weight(&img);
            let exposure = 0.01 + 0.09 * rng.uniform();
            let (speed, angle) = (5.0 + 395.0 * rng.uniform(), std::f64::consts::TAU * rng.uniform());
            let disc = DiscImage { centre: c, radius: 8.0, velocity: [speed * angle.cos(), speed * angle.sin()] };
            let f = vec![Fault::Blur { t0: 0.0, t1: None, exposure }];
            let lag = exposure_lag(&f, 1.0, &disc);
            let painted = paint(&f, &mut img, (0, 0), 1.0, disc);
            let after = weight(&img);
            match lag {
                Some([lx, ly]) => {
                    assert!(painted);
                    let off = ((after[0] - before[0] - lx).powi(2) + (after[1] - before[1] - ly).powi(2)).sqrt();
                    assert!(
                        off < 0.1,
                        "v {:?}, T_e {exposure}: lag {lag:?}, moved {:?}",
                        disc.velocity,
                        [after[0] - before[0], after[1] - before[1]]
                    );
                }
                None => assert!(speed * exposure < 0.5 && !painted),
            }
        }
        // Not while the blur is inactive, nor with another fault.
        let still = DiscImage { centre: [80.0, 60.0], radius: 8.0, velocity: [300.0, 0.0] };
        assert_eq!(exposure_lag(&[Fault::Blur { t0: 2.0, t1: None, exposure: 0.05 }], 1.0, &still), None);
        assert_eq!(exposure_lag(&[], 1.0, &still), None);
    }

    #[test]
    fn drops_follow_the_probability_and_the_seed() {
        let f = vec![Fault::Drop { t0: 0.0, t1: None, probability: 0.25 }];
        let n = (0..20_000).filter(|&k| dropped(&f, 7, k, k as f64)).count();
        assert!((4_600..5_400).contains(&n), "{n} of 20 000 dropped at p = 0.25");
        let a: Vec<bool> = (0..100).map(|k| dropped(&f, 7, k, 0.0)).collect();
        let b: Vec<bool> = (0..100).map(|k| dropped(&f, 8, k, 0.0)).collect();
        assert_ne!(a, b, "another seed drops other frames");
        assert!(!dropped(&[Fault::Drop { t0: 1.0, t1: Some(2.0), probability: 1.0 }], 7, 0, 2.0));
    }

    #[test]
    fn validation_names_the_key() {
        let bad = [
            (Fault::Occlusion { t0: 2.0, t1: 1.0, fraction: 1.0, rect: None }, "faults[0].t1"),
            (Fault::Occlusion { t0: 0.0, t1: 1.0, fraction: 1.5, rect: None }, "faults[0].fraction"),
            (Fault::Drop { t0: 0.0, t1: None, probability: f64::NAN }, "faults[0].probability"),
            (
                Fault::Distractor {
                    t0: 0.0,
                    t1: 1.0,
                    image_px: [f64::INFINITY, 0.0],
                    radius: 5.0,
                    velocity: [0.0; 2],
                    colour: [0; 3],
                },
                "faults[0].image_px",
            ),
            (Fault::Illumination { t0: 0.0, t1: 1.0, gain: 0.5, offset: 0.0, ramp: 0.6 }, "faults[0].ramp"),
        ];
        for (f, key) in bad {
            let e = f.validate("faults[0]").unwrap_err();
            assert!(e.contains(key), "{e}");
        }
    }
}
