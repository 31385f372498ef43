//! `track`: the disc tracked through image files.

use std::io::Write;
use std::path::PathBuf;

use crate::Error;
use crate::error::Param;
use crate::vision::tracker::{SequenceTracker, Tracked, TrackerConfig};

/// Check a sequence tracker's settings (the window's side, a finite start).
pub fn check_sequence(cfg: &TrackerConfig, init: Option<(f64, f64)>) -> Result<(), Error> {
    crate::vision::tracker::check_window(cfg.window, None)
        .map_err(|m| Error::param(Param::Window, Some(cfg.window.to_string()), m))?;
    if let Some((x, y)) = init.filter(|(x, y)| !x.is_finite() || !y.is_finite()) {
        return Err(Error::param(Param::Init, None, format!("must be finite (got {x}, {y})")));
    }
    Ok(())
}

/// Image files to track, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackRequest {
    /// PNG or JPEG files.
    pub files: Vec<PathBuf>,
    /// Start with the window centred here instead of searching the first frame, px.
    pub init: Option<(f64, f64)>,
    /// The tracker's settings.
    pub tracker: TrackerConfig,
}

/// Track the disc through image files (CPU path), writing `file,cx,cy,m00,status` CSV to
/// `out`. A file that cannot be read gets an `error` row and a line through `warn`, and the
/// others are still tracked; the result is then an input error naming how many failed.
pub fn track_files(req: &TrackRequest, out: &mut dyn Write, warn: &mut dyn FnMut(&str)) -> Result<(), Error> {
    check_sequence(&req.tracker, req.init)?;
    let mut csv = csv::Writer::from_writer(out);
    let csv_err = |e: csv::Error| Error::Runtime(format!("output: {e}"));
    csv.write_record(["file", "cx", "cy", "m00", "status"]).map_err(csv_err)?;
    let mut tracker = SequenceTracker::new(req.tracker, req.init);
    let mut failed = 0usize;
    for file in &req.files {
        let name = file.display().to_string();
        let decoded = image::ImageReader::open(file)
            .map_err(|e| crate::io_reason(&e))
            .and_then(|r| r.with_guessed_format().map_err(|e| crate::io_reason(&e)))
            .and_then(|r| r.decode().map_err(|e| e.to_string()));
        let tracked = match decoded {
            Ok(img) => tracker.track(&img.to_rgba8()).map_err(|e| e.to_string()),
            Err(why) => Err(why),
        };
        let Tracked { track, resized, size: (w, h) } = match tracked {
            Ok(t) => t,
            Err(why) => {
                warn(&format!("error: {name}: {why}"));
                csv.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
                failed += 1;
                continue;
            }
        };
        if resized {
            warn(&format!("note: {name}: {w}×{h} differs from the previous frame's size; searching it whole"));
        }
        let (cx, cy) = match track.centroid {
            Some((x, y)) => (format!("{x:.4}"), format!("{y:.4}")),
            None => (String::new(), String::new()),
        };
        csv.write_record([name.as_str(), &cx, &cy, &track.m00.to_string(), track.status.as_str()]).map_err(csv_err)?;
        csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    }
    csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    if failed > 0 {
        return Err(Error::input(format!("{failed} of {} files could not be read", req.files.len())));
    }
    Ok(())
}
