//! The summary's per-fault figures, gathered from the frame records.

use super::Fault;
use crate::sim::{FrameRecord, TrackStatus};

/// Per-fault figures of a run, gathered frame by frame: for each fault, the frames in its span,
/// the lost and dropped ones, the switches in it, `recovery_frames` (from the first frame at or
/// after t1 to the first frame with a measurement; 0 when that first frame has one) and the
/// true error's peak over the 5 s after t1, or until the next fault starts
/// (`peak_true_error_after_px`).
#[derive(Debug, Clone)]
pub struct FaultStats {
    faults: Vec<Fault>,
    per: Vec<PerFault>,
}

#[derive(Debug, Clone, Default)]
struct PerFault {
    frames: u64,
    lost: u64,
    dropped: u64,
    switches: u64,
    extra_switches: u64,
    identity_errors: u64,
    /// Frames at or after t1 so far without a measurement, until one comes.
    waiting: Option<u64>,
    recovery: Option<u64>,
    peak_after: f64,
    /// The peak is taken for t1 ≤ t < this.
    peak_until: f64,
}

/// Seconds after a fault's end over which its true-error peak is taken.
pub const PEAK_WINDOW_S: f64 = 5.0;

/// Seconds after a fault's end over which switches and identity errors are still its own.
pub const AFTER_S: f64 = 2.0;

/// Whether t is in a fault's span or within [`AFTER_S`] after it.
fn in_or_after(f: &Fault, t: f64) -> bool {
    let (t0, t1) = f.span();
    t >= t0 && t < t1 + AFTER_S
}

/// Switches during a fault or within [`AFTER_S`] after it, summed over the faults (a
/// `results.csv` column; each fault's own is `extra_switches` in the summary).
pub fn fault_switches(faults: &[Fault], switch_times: impl Iterator<Item = f64> + Clone) -> u64 {
    faults.iter().map(|f| switch_times.clone().filter(|&t| in_or_after(f, t)).count() as u64).sum()
}

impl FaultStats {
    /// Figures for `faults`, none seen yet.
    pub fn new(faults: &[Fault]) -> Self {
        let per = faults
            .iter()
            .map(|f| {
                let t1 = f.span().1;
                let next = faults.iter().map(|g| g.span().0).filter(|&t0| t0 >= t1).fold(f64::INFINITY, f64::min);
                PerFault { peak_until: (t1 + PEAK_WINDOW_S).min(next), ..PerFault::default() }
            })
            .collect();
        FaultStats { faults: faults.to_vec(), per }
    }

    /// Take one frame's record into account.
    pub fn frame(&mut self, r: &FrameRecord) {
        let t = r.sample.t;
        let measured = r.measurement.y.is_some();
        let true_error = (&r.sample.truth.y - &r.control.ym).norm();
        let tracked = matches!(r.measurement.status, TrackStatus::Acquired | TrackStatus::Ok);
        let off = r.measurement.distance_to_truth(&r.sample.truth.y).is_some_and(|d| d > crate::sim::IDENTITY_PX);
        for (f, p) in self.faults.iter().zip(&mut self.per) {
            if in_or_after(f, t) {
                p.extra_switches += r.control.switch.is_some() as u64;
                p.identity_errors += (tracked && off) as u64;
            }
            let (_, t1) = f.span();
            if f.active(t) {
                p.frames += 1;
                match r.measurement.status {
                    TrackStatus::Lost => p.lost += 1,
                    TrackStatus::Dropped => p.dropped += 1,
                    _ => {}
                }
                p.switches += r.control.switch.is_some() as u64;
            } else if t >= t1 {
                if p.recovery.is_none() {
                    let n = p.waiting.get_or_insert(0);
                    if measured {
                        p.recovery = Some(*n);
                    } else {
                        *n += 1;
                    }
                }
                if t < p.peak_until && true_error.is_finite() {
                    p.peak_after = p.peak_after.max(true_error);
                }
            }
        }
    }

    /// The `faults` section of the summary: one entry per fault, in the scenario's order.
    pub fn report(&self) -> Vec<FaultReport> {
        self.faults
            .iter()
            .zip(&self.per)
            .map(|(f, p)| {
                let (t0, t1) = f.span();
                FaultReport {
                    kind: f.kind(),
                    t0,
                    t1: t1.is_finite().then_some(t1),
                    frames: p.frames,
                    lost_frames: p.lost,
                    dropped_frames: p.dropped,
                    switches: p.switches,
                    extra_switches: p.extra_switches,
                    identity_errors: p.identity_errors,
                    recovery_frames: p.recovery,
                    peak_true_error_after_px: p.waiting.map(|_| p.peak_after),
                }
            })
            .collect()
    }
}

/// One fault's figures in the summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FaultReport {
    /// The fault's kind.
    pub kind: &'static str,
    /// When it starts, s.
    pub t0: f64,
    /// When it ends, s (None: never).
    pub t1: Option<f64>,
    /// Frames while it was active.
    pub frames: u64,
    /// Of those, frames without a measurement.
    pub lost_frames: u64,
    /// Of those, frames that never came.
    pub dropped_frames: u64,
    /// Switches while it was active.
    pub switches: u64,
    /// Switches while it was active or within [`AFTER_S`] after it (a fault-free run of the
    /// same scenario makes none there once the monitor has settled).
    pub extra_switches: u64,
    /// Tracked frames while it was active or within [`AFTER_S`] after it measured more than
    /// 1 px off the disc ([`crate::sim::IDENTITY_PX`]).
    pub identity_errors: u64,
    /// Frames from its end to the next measurement.
    pub recovery_frames: Option<u64>,
    /// The largest true error in the seconds after it, px.
    pub peak_true_error_after_px: Option<f64>,
}
