//! Tracking a sequence of images (recorded frames, files) with a [`Tracker`].

use image::RgbaImage;

use super::{Track, Tracker, TrackerConfig};
use crate::Error;

/// A tracker through a sequence of images (recorded frames, files): a new [`Tracker`] whenever
/// the frame size changes (searching that frame whole), started at `init` on the first frame.
/// What `smc-servo track` and Python's `track` share.
pub struct SequenceTracker {
    cfg: TrackerConfig,
    init: Option<(f64, f64)>,
    tracker: Option<Tracker>,
}

/// What [`SequenceTracker::track`] found in one image.
pub struct Tracked {
    /// The track.
    pub track: Track,
    /// The image's size differs from the previous one's (it was searched whole).
    pub resized: bool,
    /// The image's (width, height), px.
    pub size: (u32, u32),
}

impl SequenceTracker {
    /// A sequence tracker with `cfg`, its window centred at `init` on the first frame (None:
    /// search the first frame).
    pub fn new(cfg: TrackerConfig, init: Option<(f64, f64)>) -> Self {
        SequenceTracker { cfg, init, tracker: None }
    }

    /// Track the disc in the next image. An image the window does not fit is an input error
    /// (the next image of another size starts afresh).
    pub fn track(&mut self, img: &RgbaImage) -> Result<Tracked, Error> {
        let (w, h) = img.dimensions();
        let mut resized = false;
        if self.tracker.as_ref().is_none_or(|t| t.frame_size() != (w, h)) {
            // After an image that failed, the next starts as the first did.
            let first = self.tracker.take().is_none();
            resized = !first;
            let mut t = Tracker::new(self.cfg, w, h)?;
            if let (Some((x, y)), true) = (self.init, first) {
                t.start_at(x, y);
            }
            self.tracker = Some(t);
        }
        let t = self.tracker.as_mut().ok_or_else(|| Error::runtime("no tracker"))?;
        Ok(Tracked { track: t.update(img)?, resized, size: (w, h) })
    }
}
