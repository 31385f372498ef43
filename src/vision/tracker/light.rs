//! The light: a window of the disc's shape at another mass is the disc under another light,
//! the redness threshold τ follows a dark scene, and a frame lost in the dark says why.

use image::RgbaImage;

use super::{Blob, FOLLOW_GAIN, MASS_TOLERANCE, Moments, SearchFrame, Status, Track, Tracker};

/// The mass ratios (to the expected mass) within which a window outside the mass gate is
/// still taken for the disc under another light when its shape is the disc's (see
/// [`Tracker::accept_window_pixels`]): a scene at 0.6 of its light leaves the paper's disc
/// about half its mass above τ, at the mass gate's edge; below 0.15 the disc is nearly gone
/// into τ and the noise. Up to 8: the light's return from a third of it (where τ followed the
/// dim scene, [`Tracker::threshold`], or the weight fell to a sixth) multiplies the weight by
/// about 6.
pub const LIGHT_RATIOS: (f64, f64) = (0.15, 8.0);

impl Tracker {
    /// A window of the disc's shape, not cut by the window nor jumped, whose mass is off the
    /// expected one by more than [`MASS_TOLERANCE`] but within [`LIGHT_RATIOS`], inside the mass
    /// gate or not: the light changed (a dimmer or brighter scene scales every redness weight,
    /// not the shape), so it is the disc, and the expected mass follows it (at [`FOLLOW_GAIN`] a
    /// frame) — so that a step of the light costs no frame, and the old mass cannot make a
    /// merge of two dimmed discs look like the disc. With `follow_size` (a lens) only where
    /// the spread per mass says no (a change of size is tried first): the spread is the
    /// disc's image's as it is, at another mass.
    pub(super) fn under_other_light(&mut self, m: &Moments) -> Option<Track> {
        let e = self.expected_mass? as f64;
        let r = m.m00 as f64 / e;
        let same = (r - 1.0).abs() <= MASS_TOLERANCE;
        if same || !(LIGHT_RATIOS.0..=LIGHT_RATIOS.1).contains(&r) || m.border != 0 {
            return None;
        }
        let c = m.centroid()?;
        self.expected_mass = Some((e + FOLLOW_GAIN * (m.m00 as f64 - e)).round() as u64);
        Some(self.found(c, m.m00, Status::Ok))
    }

    /// The redness threshold τ in use: the configured one, or — in a dim frame where nothing
    /// weighs at it — one set from the frame itself ([`dim_threshold`]).
    /// What the GPU path and the sensor's noise must use.
    pub fn threshold(&self) -> u8 {
        self.tau
    }

    /// The frame's blobs at τ. In a frame that is dark ([`is_dark`]) and has no blob the size of
    /// a target (and of its mass, where known) at τ, τ follows the scene: [`dim_threshold`] of the frame's redness (above its
    /// noise, a third of the reddest part's), and the frame is searched again; once a frame is
    /// no longer dark, the configured τ is back. Each change of τ forgets the target's mass (its
    /// weights scale with τ), so the next acquisition takes it as it is. A scene in normal
    /// light never changes τ.
    pub(super) fn blobs_under_this_light(&mut self, frame: &SearchFrame) -> Vec<Blob> {
        // (The frame's grey is looked at only where τ was lowered or nothing target-like weighs:
        // a scene in normal light pays nothing for this.)
        if self.tau != self.cfg.threshold && !frame.is_dark() {
            self.set_tau(self.cfg.threshold);
        }
        let found = frame.blobs(self.tau);
        // A blob the size of a target at τ, and of the target's mass where that is known (in
        // dim light a disc still over τ weighs a fraction of what it did).
        let low = self.cfg.mass_low;
        let target_like = |b: &Blob| {
            b.mass >= self.cfg.min_mass && self.expected_mass.is_none_or(|e| b.mass as f64 >= low * e as f64)
        };
        if found.iter().any(target_like) || !frame.is_dark() {
            return found;
        }
        match dim_threshold_of(frame).filter(|&t| t < self.tau) {
            Some(t) => {
                self.set_tau(t);
                frame.blobs(t)
            }
            None => found,
        }
    }

    fn set_tau(&mut self, tau: u8) {
        self.tau = tau;
        self.expected_mass = None;
    }
}

/// Why a frame is lost when it has no red weight and is dark ([`is_dark`]): the disc's red may
/// be there, below the redness threshold τ.
pub const TOO_DARK: &str = "too dark: no red weight in a dim image (mean grey below 60 of 255; the disc's redness falls under the threshold τ)";

/// The redness threshold for a dim frame: above the frame's redness noise (its 99th percentile
/// plus [`DIM_MARGIN`]) and at least a third of the redness of its reddest part (the
/// [`DIM_CORE_PX`]-th reddest pixel, inside a disc's image); None when that part does not stand
/// out from the noise (nothing red to track, or too little light for any τ).
pub fn dim_threshold(img: &RgbaImage) -> Option<u8> {
    dim_threshold_of(&SearchFrame::whole(img))
}

/// [`dim_threshold`] of a frame for a search.
fn dim_threshold_of(frame: &SearchFrame) -> Option<u8> {
    let hist = frame.redness_histogram();
    let n = frame.size().0 as u64 * frame.size().1 as u64;
    // The redness below which `count` pixels lie, from the top.
    let from_top = |count: u64| {
        let mut seen = 0u64;
        (0..256).rev().find(|&r| {
            seen += hist[r] as u64;
            seen >= count
        })
    };
    let noise = from_top((n / 100).max(1))? as i32;
    let core = from_top(DIM_CORE_PX)? as i32;
    let tau = (noise + DIM_MARGIN).max((core + 2) / 3);
    (core >= tau + DIM_MARGIN).then_some(tau.clamp(1, 255) as u8)
}

/// See [`dim_threshold`], grey levels.
pub const DIM_MARGIN: i32 = 4;
/// See [`dim_threshold`]: pixels (the paper's disc covers about 630).
pub const DIM_CORE_PX: u64 = 300;

/// Whether an image is dim: its mean grey level (R + G + B)/3 below [`DARK_GREY`] (the paper's
/// scene: about 190).
pub fn is_dark(img: &RgbaImage) -> bool {
    mean_grey(img) < DARK_GREY
}

/// An image is dark below this mean grey level, of 255.
pub const DARK_GREY: f64 = 60.0;

/// The mean grey level (R + G + B)/3 of an image.
pub fn mean_grey(img: &RgbaImage) -> f64 {
    SearchFrame::whole(img).mean_grey()
}
