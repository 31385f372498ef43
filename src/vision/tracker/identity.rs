//! The target's identity among look-alikes: the confirmation by motion (a first acquisition
//! among candidates alike in mass, a search after a long loss, a doubt or a twin out of a
//! merge — there the probe takes the disc out and back, so that a look-alike moving on its own
//! is not taken for it), the look-alikes remembered where they were seen, and where a
//! re-acquisition after a loss may take a candidate (where the target can be since it was
//! seen, where the dead reckoning expects it).

use super::{Blob, DOUBTED, GATE_FRAMES, HINT_GROWTH_PX, HINT_PX, JUMP_PX, Status, Track, Tracker, dist};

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

    /// A whole frame while candidates are watched ([`Confirm`]): each candidate followed from
    /// where it was; the one that moves (with the loop's probe) while the others stand still is
    /// the disc — after a loss, one that started from rest — or the one that came back toward
    /// where it was (the probe's out and back) while every other went on straight or stood. A
    /// first acquisition takes, after [`CONFIRM_FRAMES`], the one that moved most, if any did,
    /// else the largest; a search after a loss starts again.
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
            let watched = |b: &Blob| cf.candidates.iter().any(|w| dist(w.last.centre(), b.centre()) <= JUMP_PX);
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
        cf.candidates = cf.candidates.iter().filter_map(|w| follow(w.last.centre()).map(|b| w.seen(b))).collect();
        // Watched while coasting: only a motion like the reckoned one counts (a look-alike's
        // centroid also shifts as the occluder slides over it).
        let reckoned = match (cf.hint_start, self.hint) {
            (Some(a), Some(b)) => Some((b.0 - a.0, b.1 - a.1)),
            _ => None,
        };
        // A mover must be whole: a blob that an occluder slides over loses mass as it "moves".
        let whole = |w: &Watched| (w.last.mass as f64 / w.mass.max(1) as f64 - 1.0).abs() <= WATCHED_MASS_TOLERANCE;
        let with_arm = |w: &Watched| match reckoned {
            Some(d) => {
                let (dx, dy) = (w.last.centre().0 - w.start.0, w.last.centre().1 - w.start.1);
                let len = d.0.hypot(d.1);
                len >= RECKONED_MOVE_PX && (dx - d.0).hypot(dy - d.1) <= 0.5 * len + CONFIRM_MOVE_PX
            }
            None => !cf.is_coasting(),
        };
        // Searched by the probe (after a loss, not while coasting), a look-alike moving on its own
        // would be the one mover while the disc has not answered the probe yet: there a mover
        // must have started from rest (still at the first frame of the watch) — or, among
        // candidates that all move, be the one that came back toward where it started while
        // every other went on straight or stood: the probe takes the disc out and back.
        let by_probe = cf.after_loss && !cf.is_coasting();
        let from_rest = |w: &Watched| !by_probe || w.first_step.is_some_and(|d| d < CONFIRM_STILL_PX);
        let movers: Vec<usize> = (0..cf.candidates.len())
            .filter(|&k| {
                let w = &cf.candidates[k];
                w.moved() >= CONFIRM_MOVE_PX && whole(w) && with_arm(w) && from_rest(w)
            })
            .collect();
        let still = |k: usize| (0..cf.candidates.len()).all(|j| j == k || cf.candidates[j].moved() < CONFIRM_STILL_PX);
        let turned: Vec<usize> = match cf.is_coasting() {
            false => (0..cf.candidates.len()).filter(|&k| cf.candidates[k].turned() >= CONFIRM_TURN_PX).collect(),
            true => Vec::new(),
        };
        let straight = |k: usize| {
            let within = CONFIRM_STILL_PX.max(cf.candidates[k].turned() / CONFIRM_TURN_RATIO);
            (0..cf.candidates.len()).all(|j| j == k || cf.candidates[j].turned() < within)
        };
        cf.left = cf.left.saturating_sub(1);
        let pick = match (cf.candidates.len(), movers.as_slice(), turned.as_slice()) {
            (0, ..) => return self.lose(0, "no red blob in the frame"),
            (1, ..) if !cf.after_loss => Some(0),
            (_, [k], _) if still(*k) => Some(*k),
            (_, _, [k]) if straight(*k) => Some(*k),
            _ if cf.left == 0 && cf.after_loss => {
                // Nothing moved with the probe (or, watched while coasting, with the arm): look
                // again at what the next frame holds (the target may have come back since), as
                // long as the run lasts.
                return if cf.is_coasting() { self.lose(0, AWAY_FROM_RECKONING) } else { self.undecided() };
            }
            _ if cf.left == 0 => {
                let most = (0..cf.candidates.len())
                    .max_by(|&a, &b| cf.candidates[a].moved().total_cmp(&cf.candidates[b].moved()));
                match most.filter(|&k| cf.candidates[k].moved() >= CONFIRM_MOVE_PX) {
                    Some(k) => Some(k),
                    None => (0..cf.candidates.len()).max_by_key(|&k| cf.candidates[k].last.mass),
                }
            }
            _ => None,
        };
        let Some(k) = pick else {
            self.confirm = Some(cf);
            return self.undecided();
        };
        let b = cf.candidates[k].last;
        for (j, w) in cf.candidates.iter().enumerate() {
            if j != k {
                self.saw_look_alike(w.last.centre());
            }
        }
        self.expected_mass = Some(b.mass);
        (self.expected_spread, self.expected_elongation) = (Some(b.spread()), None);
        self.seen_spread = Some(b.spread());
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
                l.velocity = Some(((c.0 - l.at.0) / df, (c.1 - l.at.1) / df));
                l.at = c;
                l.frame = frame;
            }
            None => {
                if self.looks.len() == MAX_LOOK_ALIKES {
                    self.looks.remove(0);
                }
                self.looks.push(LookAlike { at: c, frame, velocity: None });
            }
        }
    }

    /// A window in which the disc was found (`t`) shows where look-alikes are: one remembered
    /// inside it — whole, not at the disc (overlapping it, it would have made one blob with it
    /// that is not the disc's) — with no red blob there (`present`: the centres of
    /// the window's other blobs; none where its weight is the disc's alone) is gone from there.
    /// (A look-alike that crossed the disc's path, seen once, would otherwise refuse the disc
    /// where it passes later.)
    pub(super) fn clear_look_alikes_in(
        &mut self,
        t: &Track,
        present: &[(f64, f64)],
        win: &image::RgbaImage,
        origin: (u32, u32),
    ) {
        let (Some(c), Some(s)) = (t.centroid, self.expected_spread) else { return };
        if self.looks.is_empty() {
            return;
        }
        // (A uniform disc's spread is r²/2.)
        let r = (2.0 * s).sqrt();
        let (x0, y0) = (origin.0 as f64 + r, origin.1 as f64 + r);
        let (x1, y1) = ((origin.0 + win.width()) as f64 - r, (origin.1 + win.height()) as f64 - r);
        let frame = self.frame;
        self.looks.retain(|l| {
            let p = l.predicted(frame);
            let inside = (x0..=x1).contains(&p.0) && (y0..=y1).contains(&p.1);
            let df = frame.saturating_sub(l.frame);
            !inside || dist(p, c) <= l.reach(df) || present.iter().any(|q| dist(*q, p) <= JUMP_PX + l.reach(df))
        });
    }

    /// Whether a blob centred at `c` is where a look-alike seen in the last [`GATE_FRAMES`]
    /// frames would be now.
    pub(super) fn is_look_alike(&self, c: (f64, f64)) -> bool {
        self.looks.iter().any(|l| {
            let df = self.frame.saturating_sub(l.frame);
            df <= GATE_FRAMES && dist(l.predicted(self.frame), c) <= l.reach(df)
        })
    }

    /// The target followed stopped answering the commands: every blob of the disc's looks, that
    /// one too, is watched until one moves with the probe ([`Tracker::doubt`]); the look-alike
    /// memory, made while following it, is not used. The frame is ambiguous.
    pub(super) fn search_doubted(&mut self, blobs: &[Blob]) -> Track {
        let all: Vec<Blob> = blobs
            .iter()
            .filter(|b| b.mass >= self.cfg.min_mass && !b.touches_edge && self.is_disc(b))
            .copied()
            .collect();
        if !all.is_empty() {
            self.confirm = Some(Confirm::new(&all, true));
        }
        let mut t = self.lose(0, DOUBTED);
        t.ambiguous = true;
        t
    }
    /// The candidates of an acquisition after a loss, nearest first to where the target would be
    /// (true), or an early verdict: only where the target can be since it was last seen (a
    /// window's side around it, growing with the frames lost as far as it can have coasted), or
    /// where the loop's dead reckoning expects it ([`Tracker::expect`]) — a look-alike elsewhere
    /// while the target is hidden or merged is not taken for it. Without a last sighting the
    /// candidates are returned as they are (false).
    pub(super) fn after_loss<'b>(
        &mut self,
        blobs: &'b [Blob],
        candidates: Vec<&'b Blob>,
        rivals: &[&Blob],
    ) -> Result<(Vec<&'b Blob>, bool), Track> {
        let fixed = self.cfg.camera_fixed;
        let hint = self.hint.take().filter(|_| fixed || self.lost_frames <= GATE_FRAMES);
        let Some((seen, (vx, vy))) = self.last_seen else { return Ok((candidates, false)) };
        let n = self.lost_frames.min(GATE_FRAMES) as f64;
        let gate = self.cfg.window as f64 + n * (1.5 * vx.hypot(vy) + 0.25);
        let mut coasted = (seen.0 + vx * n, seen.1 + vy * n);
        let mut near: Vec<&Blob> = candidates.iter().copied().filter(|b| dist(b.centre(), seen) <= gate).collect();
        let mut at_hint = false;
        if let Some(h) = hint {
            // Where the loop's dead reckoning expects it: a candidate there is the target (the
            // nearest to it); else none that stayed behind where the target was while the target
            // moved on (a look-alike left where it vanished). A target that jumped (the camera
            // turned) is neither, and is taken as without the hint.
            let within = if fixed { HINT_PX + HINT_GROWTH_PX * n } else { JUMP_PX + 0.25 * n };
            let there: Vec<&Blob> = near.iter().copied().filter(|b| dist(b.centre(), h) <= within).collect();
            if !there.is_empty() {
                near = there;
                coasted = h;
                at_hint = true;
            } else if !fixed {
                near.retain(|b| dist(b.centre(), seen) + JUMP_PX >= dist(h, seen));
            } else {
                // None where it expects the target: what is elsewhere within the gate (the disc
                // whose image jumped as the camera turned, or a look-alike that appeared as the
                // disc vanished) is watched while the loop coasts, and taken once it moves —
                // while it can coast: after that the reckoning stands still with the arm, and
                // the candidates are searched by motion with the probe (below).
                let all: Vec<Blob> = near.iter().filter(|b| !b.touches_edge).map(|b| **b).collect();
                if !all.is_empty() && self.lost_frames <= GATE_FRAMES {
                    self.confirm = Some(Confirm::coasting(&all, h));
                    return Err(self.undecided());
                }
                near.clear();
            }
        }
        let reddish = |b: &&Blob| b.mass >= self.cfg.min_mass / 4 && !self.is_look_alike(b.centre());
        // Red weight nearer to where the target would be than any candidate is the target
        // itself, hidden in part or merged: not a reason to take a look-alike instead.
        let nearest =
            |bs: &mut dyn Iterator<Item = &Blob>| bs.map(|b| dist(b.centre(), coasted)).fold(f64::INFINITY, f64::min);
        let red = nearest(&mut blobs.iter().filter(reddish));
        if !near.is_empty() && red + JUMP_PX < nearest(&mut near.iter().copied()) {
            return Err(
                self.lose(0, "the red weight where the target was is not the disc's shape (merged or partly hidden)")
            );
        }
        if !near.is_empty() {
            near.sort_by(|a, b| dist(a.centre(), coasted).total_cmp(&dist(b.centre(), coasted)));
            // Without the dead reckoning's word, the last velocity says little of where the arm
            // took the target over the loss: with a rival nearly as near (a twin that crossed
            // it, out of a merge) — or any rival within reach when a look-alike was seen near
            // there lately, which may have gone anywhere meanwhile — which one is the target is
            // not known. They are watched until one moves with the probe (frames ambiguous).
            let frame = self.frame;
            let twin_seen =
                self.looks.iter().any(|l| frame.saturating_sub(l.frame) <= GATE_FRAMES && dist(l.at, seen) <= gate);
            let d0 = dist(near[0].centre(), coasted);
            let close = |b: &Blob| twin_seen || dist(b.centre(), coasted) <= TWIN_DISTANCE_RATIO * d0 + JUMP_PX;
            let twins: Vec<Blob> =
                rivals.iter().filter(|b| dist(b.centre(), seen) <= gate && close(b)).map(|b| **b).collect();
            if !at_hint && twins.len() > 1 {
                self.confirm = Some(Confirm::new(&twins, true));
                return Err(self.undecided());
            }
            return Ok((near, true));
        }
        if !candidates.is_empty() && self.lost_frames > GATE_FRAMES {
            // A loss longer than coasting can explain (a camera turned, an arm moved by someone
            // else): the target may be anywhere, and these may be look-alikes. It is searched for
            // among them by motion — frames reported ambiguous, so that the loop probes, until
            // one of them moves with the probe while the others stand still; the search never
            // gives up while the run lasts.
            let all: Vec<Blob> = candidates.iter().filter(|b| !b.touches_edge).map(|b| **b).collect();
            if !all.is_empty() {
                self.confirm = Some(Confirm::new(&all, true));
                return Err(self.undecided());
            }
            return Err(self.lose(0, "only look-alikes far from where the target was"));
        }
        if !candidates.is_empty() {
            return Err(self.lose(0, "only look-alikes far from where the target was"));
        }
        Ok((candidates, false))
    }
}

/// Why a frame is lost while candidates away from the dead reckoning's prediction are watched
/// (with [`TrackerConfig::camera_fixed`](super::TrackerConfig::camera_fixed)).
pub const AWAY_FROM_RECKONING: &str =
    "a disc-like blob away from where the dead reckoning expects the target: watched until it moves with the arm";

/// After a loss, without a candidate where the dead reckoning expects the target, the nearest
/// candidate to where the last velocity would have carried it is taken only if every other
/// rival is farther than this many times its distance, plus [`JUMP_PX`] (and no look-alike was
/// seen near where the target was in the last [`GATE_FRAMES`]); else the rivals are searched
/// by the probe.
pub const TWIN_DISTANCE_RATIO: f64 = 2.0;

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
/// Searched by the probe, a candidate that came back this far (px) toward where it was — the
/// probe's way back, 5 px at 1 px a frame — while every other came back less than a
/// [`CONFIRM_TURN_RATIO`]th of that, is the disc. Farther than a look-alike's centroid jumps
/// back when the disc turns under an exposure's blur (the whole image smeared along the disc's
/// motion: v·T_e, 1.5 px at 1 px a frame and 50 ms).
pub const CONFIRM_TURN_PX: f64 = 2.5;
/// See [`CONFIRM_TURN_PX`].
pub const CONFIRM_TURN_RATIO: f64 = 2.5;
/// Look-alikes remembered at most.
pub(super) const MAX_LOOK_ALIKES: usize = 8;

/// The first acquisition being confirmed: frames left, and each candidate's first position
/// and last blob.
#[derive(Debug, Clone)]
pub(super) struct Confirm {
    left: u32,
    candidates: Vec<Watched>,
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
        let candidates = candidates.iter().map(Watched::new).collect();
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
    pub(super) fn is_coasting(&self) -> bool {
        self.hint_start.is_some()
    }
}

/// A candidate watched by a [`Confirm`]: where it was first, its blob in the last frame, its
/// first mass; for the probe's out and back, the farthest it has been from where it was while
/// whole — its mass steady from frame to frame (a blob coming out of a merge, or going into
/// one, has its centroid shifted as its weight changes).
#[derive(Debug, Clone, Copy)]
struct Watched {
    start: (f64, f64),
    last: Blob,
    mass: u64,
    /// Where it was when its mass last changed by more than [`WATCHED_MASS_TOLERANCE`] from a
    /// frame to the next (first: `start`), and the farthest it has been from there since, px.
    steady_from: (f64, f64),
    farthest: f64,
    /// How far it went from the first frame to the next (None until then), px.
    first_step: Option<f64>,
}

impl Watched {
    /// A candidate first seen as `b`.
    fn new(b: &Blob) -> Self {
        let c = b.centre();
        Watched { start: c, last: *b, mass: b.mass, steady_from: c, farthest: 0.0, first_step: None }
    }

    /// Seen again as `b`.
    fn seen(&self, b: Blob) -> Self {
        let first_step = self.first_step.or(Some(dist(b.centre(), self.last.centre())));
        let steady = (b.mass as f64 / self.last.mass.max(1) as f64 - 1.0).abs() <= WATCHED_MASS_TOLERANCE;
        let (steady_from, farthest) = match steady {
            true => (self.steady_from, self.farthest.max(dist(b.centre(), self.steady_from))),
            false => (b.centre(), 0.0),
        };
        Watched { last: b, steady_from, farthest, first_step, ..*self }
    }

    /// How far it is from where it was first, px.
    fn moved(&self) -> f64 {
        dist(self.last.centre(), self.start)
    }

    /// How far it has come back, while whole, toward where it was from the farthest it went, px.
    fn turned(&self) -> f64 {
        self.farthest - dist(self.last.centre(), self.steady_from)
    }
}

/// A disc-like blob seen while the target was tracked elsewhere: where, at which frame, and
/// its image velocity, px/frame (None while seen once).
#[derive(Debug, Clone, Copy)]
pub(super) struct LookAlike {
    at: (f64, f64),
    frame: u64,
    velocity: Option<(f64, f64)>,
}

impl LookAlike {
    /// Where it would be at `frame` (where it was, while its velocity is unknown).
    fn predicted(&self, frame: u64) -> (f64, f64) {
        let df = frame.saturating_sub(self.frame) as f64;
        let v = self.velocity.unwrap_or((0.0, 0.0));
        (self.at.0 + v.0 * df, self.at.1 + v.1 * df)
    }

    /// How near its prediction a blob must be to be it, `df` frames after it was seen, px: 4,
    /// and 0.2 a frame more for an error in its measured velocity. Seen once, it is where it
    /// was, within 4 px: a look-alike that stood still is refused there as long as it is
    /// remembered, and one that moves on does not spread its refusal around where it was (a
    /// disc passing there 26 frames after a moving look-alike was seen once was refused at
    /// 4.8 px).
    fn reach(&self, df: u64) -> f64 {
        4.0 + if self.velocity.is_some() { 0.2 * df as f64 } else { 0.0 }
    }
}
