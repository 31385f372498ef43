//! The target's identity among look-alikes: the confirmation by motion (a first acquisition
//! among candidates alike in mass, a search after a long loss or a doubt) and the look-alikes
//! remembered where they were seen.

use super::{Blob, GATE_FRAMES, JUMP_PX, Status, Track, Tracker, dist};

impl Tracker {
    /// A lost frame while the first acquisition is undecided.
    pub(super) fn undecided(&mut self) -> Track {
        if self.confirm.as_ref().is_some_and(Confirm::is_coasting) {
            // The loop coasts on its dead reckoning meanwhile: that moves the arm, and the
            // disc with it, as a probe would.
            return self.lose(0, AWAY_FROM_RECKONING);
        }
        let mut t = self.lose(0, "several look-alike candidates, none has moved yet");
        t.ambiguous = true;
        t
    }

    /// A whole frame while the first acquisition is confirmed ([`Confirm`]): each candidate
    /// followed from where it was; the one that moves (with the loop's probe) while the others
    /// stand still is the disc. After [`CONFIRM_FRAMES`] the one that moved most, if any did,
    /// else the largest.
    pub(super) fn confirming(&mut self, blobs: &[Blob]) -> Track {
        let Some(mut cf) = self.confirm.take() else { return self.lose(0, "no red blob in the frame") };
        let follow = |from: (f64, f64)| {
            blobs
                .iter()
                .filter(|b| b.mass >= self.cfg.min_mass && !b.touches_edge)
                .min_by(|a, b| dist(a.centre(), from).total_cmp(&dist(b.centre(), from)))
                .filter(|b| dist(b.centre(), from) <= JUMP_PX)
                .copied()
        };
        // After a long loss the target may come back while others are watched: a new blob of
        // the disc's mass and shape starts the search again with it (next frame, whole).
        if cf.after_loss {
            let watched = |b: &Blob| cf.candidates.iter().any(|(_, o, _)| dist(o.centre(), b.centre()) <= JUMP_PX);
            let in_mass = |b: &Blob| {
                self.expected_mass.is_none_or(|e| {
                    let r = b.mass as f64 / e as f64;
                    r >= self.cfg.mass_low && r <= self.cfg.mass_high
                })
            };
            let fresh = blobs.iter().any(|b| {
                b.mass >= self.cfg.min_mass
                    && !b.touches_edge
                    && in_mass(b)
                    && self.shape_ok(b.spread(), b.mass)
                    && !self.is_look_alike(b.centre())
                    && !watched(b)
            });
            if fresh {
                // (Watched while coasting: the loop goes on coasting meanwhile.)
                return if cf.is_coasting() { self.lose(0, AWAY_FROM_RECKONING) } else { self.undecided() };
            }
        }
        // Candidates that left the search are dropped.
        cf.candidates = cf
            .candidates
            .iter()
            .filter_map(|(start, last, m0)| follow(last.centre()).map(|b| (*start, b, *m0)))
            .collect();
        let moved = |(start, b, _): &((f64, f64), Blob, u64)| dist(b.centre(), *start);
        // Watched while coasting: only a motion like the reckoned one counts (a look-alike's
        // centroid also shifts as the occluder slides over it).
        let reckoned = match (cf.hint_start, self.hint) {
            (Some(a), Some(b)) => Some((b.0 - a.0, b.1 - a.1)),
            _ => None,
        };
        let with_arm = |(start, b, m0): &((f64, f64), Blob, u64)| match reckoned {
            Some(d) => {
                let (dx, dy) = (b.centre().0 - start.0, b.centre().1 - start.1);
                let len = d.0.hypot(d.1);
                // ... and whole: a blob that an occluder slides over loses mass as it "moves".
                let whole = (b.mass as f64 / (*m0).max(1) as f64 - 1.0).abs() <= WATCHED_MASS_TOLERANCE;
                whole && len >= RECKONED_MOVE_PX && (dx - d.0).hypot(dy - d.1) <= 0.5 * len + CONFIRM_MOVE_PX
            }
            None => !cf.is_coasting(),
        };
        let movers: Vec<usize> = (0..cf.candidates.len())
            .filter(|&k| moved(&cf.candidates[k]) >= CONFIRM_MOVE_PX && with_arm(&cf.candidates[k]))
            .collect();
        let still = |k: usize| (0..cf.candidates.len()).all(|j| j == k || moved(&cf.candidates[j]) < CONFIRM_STILL_PX);
        cf.left = cf.left.saturating_sub(1);
        let pick = match (cf.candidates.len(), movers.as_slice()) {
            (0, _) => return self.lose(0, "no red blob in the frame"),
            (1, _) if !cf.after_loss => Some(0),
            (_, [k]) if still(*k) => Some(*k),
            _ if cf.left == 0 && cf.after_loss => {
                // Nothing moved with the probe: look again at what the next frame holds (the
                // target may have come back since), as long as the run lasts.
                return self.undecided();
            }
            _ if cf.left == 0 => {
                let most = (0..cf.candidates.len())
                    .max_by(|&a, &b| moved(&cf.candidates[a]).total_cmp(&moved(&cf.candidates[b])));
                match most.filter(|&k| moved(&cf.candidates[k]) >= CONFIRM_MOVE_PX) {
                    Some(k) => Some(k),
                    None => (0..cf.candidates.len()).max_by_key(|&k| cf.candidates[k].1.mass),
                }
            }
            _ => None,
        };
        let Some(k) = pick else {
            self.confirm = Some(cf);
            return self.undecided();
        };
        let b = cf.candidates[k].1;
        for (j, (_, o, _)) in cf.candidates.iter().enumerate() {
            if j != k {
                self.saw_look_alike(o.centre());
            }
        }
        self.expected_mass = Some(b.mass);
        (self.expected_spread, self.expected_elongation) = (Some(b.spread()), None);
        self.history.clear();
        self.doubted = false;
        self.found(b.centre(), b.mass, Status::Acquired)
    }

    /// Remember a look-alike seen at `c` this frame (its velocity from the last sighting).
    pub(super) fn saw_look_alike(&mut self, c: (f64, f64)) {
        let frame = self.frame;
        match self.looks.iter_mut().find(|l| dist(l.predicted(frame), c) <= JUMP_PX) {
            Some(l) => {
                let df = frame.saturating_sub(l.frame).max(1) as f64;
                l.velocity = ((c.0 - l.at.0) / df, (c.1 - l.at.1) / df);
                l.at = c;
                l.frame = frame;
            }
            None => {
                if self.looks.len() == MAX_LOOK_ALIKES {
                    self.looks.remove(0);
                }
                self.looks.push(LookAlike { at: c, frame, velocity: (0.0, 0.0) });
            }
        }
    }

    /// Whether a blob centred at `c` is where a look-alike seen in the last [`GATE_FRAMES`]
    /// frames would be now.
    pub(super) fn is_look_alike(&self, c: (f64, f64)) -> bool {
        self.looks.iter().any(|l| {
            let df = self.frame.saturating_sub(l.frame);
            df <= GATE_FRAMES && dist(l.predicted(self.frame), c) <= 4.0 + 0.2 * df as f64
        })
    }
}

/// Why a frame is lost while candidates away from the dead reckoning's prediction are watched
/// (with [`TrackerConfig::camera_fixed`](super::TrackerConfig::camera_fixed)).
pub const AWAY_FROM_RECKONING: &str =
    "a disc-like blob away from where the dead reckoning expects the target: watched until it moves with the arm";

/// A watched candidate's mass may change by this share of its first and still count as moving.
pub const WATCHED_MASS_TOLERANCE: f64 = 0.03;
/// A watched candidate is judged once the dead reckoning moved by this much, px.
pub const RECKONED_MOVE_PX: f64 = 2.0;

/// Frames a first acquisition among look-alikes is confirmed for, at most (1 s at 30 fps).
pub const CONFIRM_FRAMES: u32 = 30;
/// A candidate that moved this far (px) since the first search behaves like the disc.
pub const CONFIRM_MOVE_PX: f64 = 1.0;
/// ... while every other candidate moved less than this (px): a still blob's centroid moves
/// by about 0.02 px with the image noise.
pub const CONFIRM_STILL_PX: f64 = 0.3;
/// Look-alikes remembered at most.
pub(super) const MAX_LOOK_ALIKES: usize = 8;

/// The first acquisition being confirmed: frames left, and each candidate's first position
/// and last blob.
#[derive(Debug, Clone)]
pub(super) struct Confirm {
    left: u32,
    candidates: Vec<((f64, f64), Blob, u64)>,
    /// After a long loss (the target was seen before): a candidate is taken only once it moves
    /// (one alone too: it may be a look-alike while the target is still hidden), and the search
    /// starts again rather than falling back to the largest.
    after_loss: bool,
    /// Where the dead reckoning expected the target when the watch began, for a watch while
    /// the loop coasts on it ([`Confirm::coasting`]: candidates away from where it expects the
    /// target; the frames are lost, not ambiguous, so the loop goes on coasting rather than
    /// probing). None for every other confirmation.
    hint_start: Option<(f64, f64)>,
}

impl Confirm {
    /// A confirmation among `candidates` from where they are now, for [`CONFIRM_FRAMES`].
    pub(super) fn new(candidates: &[Blob], after_loss: bool) -> Self {
        let candidates = candidates.iter().map(|o| (o.centre(), *o, o.mass)).collect();
        Confirm { left: CONFIRM_FRAMES, candidates, after_loss, hint_start: None }
    }

    /// A confirmation after a loss among candidates away from where the loop's dead reckoning
    /// expects the target: the disc after a camera turn (its image jumped) moves with the
    /// coasting arm, a look-alike that appeared as the disc vanished stands still.
    /// A candidate is taken once it moved like the reckoned target since `hint` (within half
    /// that motion, plus [`CONFIRM_MOVE_PX`]), after the reckoning moved by at least
    /// [`RECKONED_MOVE_PX`].
    pub(super) fn coasting(candidates: &[Blob], hint: (f64, f64)) -> Self {
        Confirm { hint_start: Some(hint), ..Confirm::new(candidates, true) }
    }

    /// Whether it is a watch while the loop coasts ([`Confirm::coasting`]).
    fn is_coasting(&self) -> bool {
        self.hint_start.is_some()
    }
}

/// A disc-like blob seen while the target was tracked elsewhere: where, at which frame, and
/// its image velocity, px/frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct LookAlike {
    at: (f64, f64),
    frame: u64,
    velocity: (f64, f64),
}

impl LookAlike {
    /// Where it would be at `frame`.
    fn predicted(&self, frame: u64) -> (f64, f64) {
        let df = frame.saturating_sub(self.frame) as f64;
        (self.at.0 + self.velocity.0 * df, self.at.1 + self.velocity.1 * df)
    }
}
