//! What the tracker learned of the disc's looks and how a blob or a window is held to it: the
//! spread, mass and elongation followed as the disc's image changes, and the tests a weight
//! must pass to be the disc — its shape (spread per mass), a size the disc's image can have
//! grown to, an elongation within the disc's, and what a merge shows that the disc alone does
//! not.

use super::blobs::DISC_ELONGATION;
use super::{
    Blob, ELONGATION_MAX, ELONGATION_SIGMAS, ELONGATION_TOLERANCE, FOLLOW_GAIN, GATE_FRAMES, SIZE_CHANGE_PER_FRAME,
    SPREAD_TOLERANCE, Tracker, dist,
};

impl Tracker {
    /// With `follow_size`, the expected spread moves toward this tracked frame's, which is the
    /// last seen.
    pub(super) fn follow_spread(&mut self, spread: f64) {
        if let Some(e) = self.expected_spread {
            self.expected_spread = Some(e + FOLLOW_GAIN * (spread - e));
        }
        self.seen_spread = Some(spread);
    }

    /// The expected elongation moves toward this frame's (its first value where none is known).
    pub(super) fn follow_elongation(&mut self, elongation: (f64, f64)) {
        let x = self.expected_elongation.unwrap_or(elongation);
        self.expected_elongation =
            Some((x.0 + FOLLOW_GAIN * (elongation.0 - x.0), x.1 + FOLLOW_GAIN * (elongation.1 - x.1)));
    }

    /// With `follow_size`, the expected mass moves toward this tracked frame's.
    pub(super) fn follow_mass(&mut self, m00: u64) {
        if let Some(e) = self.expected_mass {
            self.expected_mass = Some((e as f64 + FOLLOW_GAIN * (m00 as f64 - e as f64)).round() as u64);
        }
    }

    /// Whether a spread can be the disc's image's `frames` frames after the last frame taken
    /// for it, with `follow_size`: within [`SPREAD_TOLERANCE`] plus [`SIZE_CHANGE_PER_FRAME`]
    /// a frame (up to [`GATE_FRAMES`]) of that frame's, as a ratio either way. The spread per mass
    /// ([`Tracker::shape_ok`]) takes any disc for the disc at another size; this keeps a
    /// look-alike of another size, seen over the disc or after a short loss, from being taken
    /// for it. True without `follow_size` (the spread itself is checked) or while unknown.
    pub(super) fn size_plausible(&self, spread: f64, frames: u64) -> bool {
        let seen = self.seen_spread.or(self.expected_spread);
        let Some(e) = seen.filter(|e| self.cfg.follow_size && *e > 0.0) else { return true };
        let budget = SPREAD_TOLERANCE + SIZE_CHANGE_PER_FRAME * frames.min(GATE_FRAMES) as f64;
        (spread / e).ln().abs() <= budget.ln_1p()
    }

    /// How far an elongation may be from the disc's expected one: beyond the noise the disc's
    /// own elongation shows (dim light, few pixels over τ: measured up to 0.10 at a 0.45 light
    /// with a 50 ms blur, 0.03 in full light).
    pub(super) fn elongation_tolerance(&self) -> f64 {
        (ELONGATION_SIGMAS * self.elongation_noise.sqrt()).clamp(ELONGATION_TOLERANCE, ELONGATION_MAX)
    }

    /// Whether weight of this elongation is stretched beyond the disc's expected one, with
    /// `follow_size` (under a lens, where a merge can pass the spread per mass as the disc
    /// grown; the affine camera's disc keeps its spread, which a merge changes).
    pub(super) fn stretched(&self, elongation: (f64, f64)) -> bool {
        self.cfg.follow_size
            && self.expected_elongation.is_some_and(|x| dist(x, elongation) > self.elongation_tolerance())
    }

    /// Whether a blob, with `follow_size`, shows what a merge shows and the disc alone does not,
    /// `frames` after the disc was last seen: not round ([`Blob::disc_like`]), and either
    /// grown more than the disc's image can have grown since ([`Tracker::size_plausible`]) — a
    /// look-alike over most of the disc — or grown at all (beyond [`SPREAD_TOLERANCE`]: a merge
    /// adds weight) with its weight stretched twice as far from the disc's elongation as a
    /// frame may show ([`Tracker::elongation_tolerance`]; where the disc's elongation was not
    /// measured — a window that is plainly the disc is not looked into — beyond any lone disc's
    /// under a lens, [`DISC_ELONGATION`] plus [`ELONGATION_TOLERANCE`]). A lens stretches the
    /// disc's image smoothly as it moves; a merge stretches it along the line between the two.
    /// With the affine camera, whose disc keeps its image's size: a spread more than
    /// [`SPREAD_TOLERANCE`] beyond the disc's (a look-alike lying over most of the disc makes a
    /// round blob, disc-like).
    pub(super) fn looks_merged(&self, b: &Blob, frames: u64) -> bool {
        if !self.cfg.follow_size {
            return self.expected_spread.is_some_and(|e| b.spread() > e * (1.0 + SPREAD_TOLERANCE));
        }
        let seen = self.seen_spread.or(self.expected_spread);
        if b.disc_like() || seen.is_none_or(|e| b.spread() <= e * (1.0 + SPREAD_TOLERANCE)) {
            return false;
        }
        let el = b.elongation();
        let stretched = match self.expected_elongation {
            Some(x) => dist(x, el) > 2.0 * self.elongation_tolerance(),
            None => dist(el, (0.0, 0.0)) > DISC_ELONGATION + ELONGATION_TOLERANCE,
        };
        stretched || !self.size_plausible(b.spread(), frames)
    }

    /// Whether a blob has the disc's mass and spread (as first seen); true while unknown.
    pub(super) fn is_disc(&self, b: &Blob) -> bool {
        let mass_ok = self.expected_mass.is_none_or(|e| {
            let r = b.mass as f64 / e as f64;
            r >= self.cfg.mass_low && r <= self.cfg.mass_high
        });
        mass_ok && self.shape_ok(b.spread(), b.mass)
    }

    /// Whether a weight of spread `spread` and mass `m00` has the disc's shape (true while the
    /// disc's is unknown): its spread within [`SPREAD_TOLERANCE`] of the disc's — with
    /// `follow_size`, of the disc's at this mass (a disc's spread and mass both grow with its
    /// image's area, so their ratio is the same at any size: under perspective, the disc found
    /// elsewhere after a loss has another size but the same shape).
    pub(super) fn shape_ok(&self, spread: f64, m00: u64) -> bool {
        let Some(e) = self.expected_spread else { return true };
        let expected = match (self.cfg.follow_size, self.expected_mass) {
            (true, Some(em)) if em > 0 => e * m00 as f64 / em as f64,
            _ => e,
        };
        (spread / expected - 1.0).abs() <= SPREAD_TOLERANCE
    }
}
