//! The window tracker: the red disc's centroid from image moments in an N×N window (default
//! 100, the paper's), after a first estimate over the whole frame.
//!
//! - Weight of a pixel: w = max(0, R − max(G, B) − τ); τ = 40 grey levels by default, about 5σ
//!   of the redness of a neutral pixel under σ = 8 image noise, so noise alone almost never
//!   weighs. A grey (R = G = B) pixel weighs nothing, whatever its brightness.
//! - Moments ([`Moments`]): exact integers, pixel centres at (i + ½, j + ½) in full-frame
//!   coordinates. Two paths give identical integers: [`moments_cpu`] over any in-memory image
//!   (a window read back from the GPU, or a frame from disk), and [`GpuMoments`], a compute
//!   shader over the rendered texture that reads back only per-tile sums.
//! - Window: centred on the prediction (constant velocity from the last two centroids),
//!   clamped to the frame.
//! - Acquisition (first frame, and the frame after a loss): over the whole frame, the connected
//!   red blobs (8-connectivity); the one whose mass is closest to the expected mass, else the
//!   largest, so a smaller red distractor elsewhere is not taken.
//! - Lost: no weight in the window, mass outside [0.5, 2]× the expected mass (a larger red
//!   object entering the window, or the disc leaving it) — unless, on the CPU path, the
//!   window's weight has the disc's shape: then the light changed and the expected mass
//!   follows it ([`LIGHT_RATIOS`]) — or more than 0.5 % of the mass on the
//!   window's border (the blob is cut, so its centroid would be biased), or (CPU path, where
//!   the window's pixels are at hand) a spread of the weight unlike the disc's, unless the
//!   window's blobs hold one like the disc, whole (then that blob's own centroid is taken):
//!   something red beside the disc, or the disc partly hidden, would pull the centroid (the GPU
//!   path sees only sums); at acquisition, a
//!   chosen blob that touches the frame's edge. A lost frame gives no centroid; the next frame
//!   re-acquires over the whole frame.
//! - Size (`TrackerConfig::follow_size`, a lens): the disc's mass and spread are followed as
//!   its image grows and shrinks, and its shape is the spread per mass — but its size changes
//!   slowly ([`SIZE_CHANGE_PER_FRAME`]): a look-alike of another size over the disc, or after
//!   a short loss with the camera fixed, is not taken for it.

mod blobs;
mod gpu;
mod identity;
mod light;
mod moments;
mod scan;
mod sequence;
mod shape;

pub use blobs::{Blob, blobs};
pub use gpu::GpuMoments;
pub use identity::{
    AWAY_FROM_RECKONING, CONFIRM_FRAMES, CONFIRM_MOVE_PX, CONFIRM_STILL_PX, CONFIRM_TURN_PX, CONFIRM_TURN_RATIO,
    RECKONED_MOVE_PX,
};
use identity::{Confirm, LookAlike};
pub use light::{DARK_GREY, DIM_CORE_PX, DIM_MARGIN, LIGHT_RATIOS, TOO_DARK, dim_threshold, is_dark, mean_grey};
pub use moments::{Moments, moments_cpu, moments_cpu_within, weight};
pub use scan::SearchFrame;
pub use sequence::{SequenceTracker, Tracked};

use image::RgbaImage;

use crate::Error;
use crate::vision::rect::Rect;

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Window side N, px (the paper: 100).
    pub window: u32,
    /// Redness threshold τ, grey levels.
    pub threshold: u8,
    /// The window is lost when m00 leaves [low, high] × the expected mass.
    pub mass_low: f64,
    /// Upper bound of the mass ratio.
    pub mass_high: f64,
    /// Smallest blob mass (Σ w) taken for a target.
    pub min_mass: u64,
    /// Follow the disc's mass and spread as it is tracked (a perspective camera's image of the
    /// disc grows and shrinks over the frame); off, they are the ones first seen (the affine
    /// camera's disc has one size everywhere).
    pub follow_size: bool,
    /// The camera stays where it is, so the disc's image cannot jump: after a loss, where the
    /// loop's dead reckoning expects the target ([`Tracker::expect`]), a candidate is taken only
    /// within [`HINT_PX`] (+ [`HINT_GROWTH_PX`] a lost frame) of it, and a disc-like blob
    /// elsewhere is watched while the loop coasts and taken only once it moves with the arm —
    /// a look-alike that appeared as the disc vanished is never taken. Off (the default, and
    /// for a camera that may turn): a candidate that did not stay behind is taken at once, so
    /// that the disc whose image jumped as the camera turned is found at the next frame.
    pub camera_fixed: bool,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            window: 100,
            threshold: 40,
            mass_low: 0.5,
            mass_high: 2.0,
            min_mass: 2000,
            follow_size: false,
            camera_fixed: false,
        }
    }
}

/// How much of a tracked frame's mass and spread goes into the expected ones per frame, with
/// `TrackerConfig::follow_size`: slow against noise, fast against the ~0.1 %/frame a disc's
/// image changes by under the perspective cameras swept here.
const FOLLOW_GAIN: f64 = 0.2;

/// How a frame was tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Found by the whole-frame search.
    Acquired,
    /// Found in the window.
    Ok,
    /// No trustworthy centroid this frame.
    Lost,
}

impl Status {
    /// As written in logs and CSV.
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Acquired => "acquired",
            Status::Ok => "ok",
            Status::Lost => "lost",
        }
    }
}

/// The result for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Centroid in full-frame px; None when lost.
    pub centroid: Option<(f64, f64)>,
    /// How the frame was tracked.
    pub status: Status,
    /// Mass Σ w of what was measured (window, or chosen blob).
    pub m00: u64,
    /// Why it was lost.
    pub reason: Option<&'static str>,
    /// Lost because several candidates look like the target and none has moved yet (the first
    /// acquisition is being confirmed).
    pub ambiguous: bool,
    /// Where the tracker wants to measure the next frame ([`Tracker::next_window`]); None: it
    /// must see the whole next frame (acquisition).
    pub next_window: Option<Rect>,
}

/// Whether an N×N window is allowed (8..=8192 px) and fits the frame (when its size is known);
/// the reason if not. The one check of the window size, for scenarios, flags and the tracker.
pub fn check_window(n: u32, frame: Option<(u32, u32)>) -> Result<(), String> {
    match frame {
        _ if !(8..=8192).contains(&n) => Err(format!("must be in 8..=8192 px (got {n})")),
        Some((w, h)) if n > w.min(h) => {
            Err(format!("{n} px does not fit the {w}×{h} frame (at most its smaller side, {} px)", w.min(h)))
        }
        _ => Ok(()),
    }
}

/// The tracking state machine, one frame at a time: [`Tracker::update`] with a whole frame,
/// [`Tracker::update_window`] with the pixels of the window it asked for
/// ([`Tracker::next_window`], also in each [`Track`]), or [`Tracker::accept_window`] with the
/// moments measured there (the GPU path). It owns no frames. The loop's rendered sensor steps
/// this very tracker, so a caller who steps it over a run's frames gets the run's centroids.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    /// The redness threshold in use: the configured τ, or lower in a dim scene
    /// ([`Tracker::threshold`]).
    tau: u8,
    width: u32,
    height: u32,
    /// The last (at most two) centroids, oldest first.
    history: Vec<(f64, f64)>,
    /// The target's mass as first acquired (or first seen in a window after `start_at`).
    expected_mass: Option<u64>,
    /// The target's spread Σ w r² / Σ w as first seen in a window (CPU path), px².
    expected_spread: Option<f64>,
    /// The target's elongation ([`spread`]) where a window's was last measured (CPU path).
    expected_elongation: Option<(f64, f64)>,
    /// With `follow_size`: the spread of the last frame taken for the target, as measured (the
    /// expected spread follows it slowly; a window taken on its mass alone, without its spread
    /// measured, gives the expected one), for [`Tracker::size_plausible`].
    seen_spread: Option<f64>,
    /// The mean square of its deviation from that while the window was the disc's alone.
    elongation_noise: f64,
    /// Where the target was last measured, and its image velocity then, px/frame.
    last_seen: Option<((f64, f64), (f64, f64))>,
    /// Frames lost since it was last measured.
    lost_frames: u64,
    /// Frames judged so far.
    frame: u64,
    /// Look-alikes seen beside the target.
    looks: Vec<LookAlike>,
    /// The first acquisition, while it is confirmed.
    confirm: Option<Confirm>,
    /// The target followed was doubted ([`Tracker::doubt`]): the next whole frame is searched
    /// by motion.
    doubted: bool,
    /// Where the loop expects the target at the next frame while it is lost (the servo's dead
    /// reckoning, [`Tracker::expect`]), for the next acquisition only.
    hint: Option<(f64, f64)>,
    /// The frame at which the disc was last taken on its own shape after a loss longer than
    /// coasting (what is learned of its size and stretch then may be a look-alike's that covered
    /// it): for [`GATE_FRAMES`] after it, a blob that fails only those is still a rival.
    relearned_at: Option<u64>,
}

/// How far (px) a window's centroid may be from the prediction (plus the target's speed in
/// px/frame) before it is taken for something else: the prediction (constant velocity)
/// misses the disc by at most about 7 px in the paper's runs, right after a switch; a
/// look-alike entering or leaving the window moves the centroid by tens of px.
pub const JUMP_PX: f64 = 15.0;

/// Where the loop's dead reckoning expects a lost target ([`Tracker::expect`]), a candidate is
/// taken within this many px of it, plus [`HINT_GROWTH_PX`] a lost frame (up to
/// [`GATE_FRAMES`]): measured over 72 rendered losses of 1–4 s (affine and tilted, distorted
/// lenses), the reckoning is off by a median 0.1–2.4 px and a 90th percentile of at most
/// 3.9 px, so 16.5 px after 3 s leaves room, and a look-alike farther from it is not taken.
pub const HINT_PX: f64 = 7.5;
/// See [`HINT_PX`], px a lost frame.
pub const HINT_GROWTH_PX: f64 = 0.1;

/// A re-acquisition after a loss looks for the target within N + n (1.5 |v| + 0.25) px of
/// where it was last seen (n frames lost, at most this many counted; v its image velocity
/// then, px/frame): as far as it can have coasted ([`crate::sim::LossPolicy`]: 3 s, 90 frames
/// at 30 fps), not farther.
pub const GATE_FRAMES: u64 = 90;

/// Distance between two image points, px.
fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// How far (relative) a window's spread may be from the disc's before it is lost: a disc
/// with 10 % of it hidden or a red blob a tenth its size merged with it changes the spread by
/// about 10–40 %; noise by well under 1 %.
pub const SPREAD_TOLERANCE: f64 = 0.08;

/// With `TrackerConfig::follow_size`: a frame's spread must be within [`SPREAD_TOLERANCE`] of
/// the spread of the last frame taken for the disc, plus this (relative) for each frame lost
/// between them (up to [`GATE_FRAMES`]) — about 5 times the ~0.1 %/frame by which the disc's
/// image changes size under the perspective cameras swept here.
pub const SIZE_CHANGE_PER_FRAME: f64 = 0.005;

/// A window whose mass is within this (relative) of the disc's is taken without the spread
/// check (see [`Tracker::accept_window_pixels`]).
pub const MASS_TOLERANCE: f64 = 0.01;

/// The weight's spread s = Σ w r² / Σ w about the moments' centroid over `win` (the frame from
/// `origin`), px², and its elongation ([`moments::spread_and_elongation`]). Sums of w X², w Y² and w X Y in the moments' doubled coordinates X = 2x + 1, exact in u64.
fn spread(win: &RgbaImage, origin: (u32, u32), m: &Moments, tau: u8) -> (f64, (f64, f64)) {
    let Some((cx, cy)) = m.centroid() else { return (0.0, (0.0, 0.0)) };
    let w = win.width() as usize;
    let (mut sw, mut sxx, mut syy, mut sxy) = (0u64, 0u64, 0u64, 0u64);
    for (j, row) in win.as_raw().chunks_exact(w * 4).enumerate() {
        let big_y = 2 * (origin.1 as u64 + j as u64) + 1;
        let (mut row_w, mut row_x) = (0u64, 0u64);
        for (i, p) in row.chunks_exact(4).enumerate() {
            let wt = weight(p, tau) as u64;
            if wt > 0 {
                let big_x = 2 * (origin.0 as u64 + i as u64) + 1;
                row_w += wt;
                row_x += wt * big_x;
                sxx += wt * big_x * big_x;
            }
        }
        sw += row_w;
        syy += row_w * big_y * big_y;
        sxy += row_x * big_y;
    }
    if sw == 0 {
        return (0.0, (0.0, 0.0));
    }
    let n = sw as f64;
    moments::spread_and_elongation(
        sxx as f64 / n / 4.0 - cx * cx,
        syy as f64 / n / 4.0 - cy * cy,
        sxy as f64 / n / 4.0 - cx * cy,
    )
}

/// How far a window's elongation may be from the disc's last measured one before its weight
/// is not taken as the disc's: a red blob merged at the disc's own spread — which the spread
/// per mass takes for the disc grown under a lens — stretches it by about f/(1 + f) for a
/// share f of the weight; the disc itself changes it slowly as it moves and blurs. The least
/// tolerance: in a noisy window, [`ELONGATION_SIGMAS`] of the disc's own scatter.
pub const ELONGATION_TOLERANCE: f64 = 0.08;

/// The tolerance in root-mean-square deviations of the disc's elongation from its expected one.
pub const ELONGATION_SIGMAS: f64 = 4.0;

/// The largest tolerance, however noisy the window (a merge of a fifth of the weight).
pub const ELONGATION_MAX: f64 = 0.16;

/// How much of a frame's squared deviation goes into that mean square per frame.
const NOISE_GAIN: f64 = 0.05;

impl Tracker {
    /// A tracker for `width`×`height` frames; the window must fit.
    pub fn new(cfg: TrackerConfig, width: u32, height: u32) -> Result<Self, Error> {
        check_window(cfg.window, Some((width, height))).map_err(|m| Error::input(format!("window: {m}")))?;
        Ok(Tracker {
            cfg,
            width,
            height,
            history: Vec::new(),
            expected_mass: None,
            expected_spread: None,
            seen_spread: None,
            expected_elongation: None,
            elongation_noise: 0.0,
            last_seen: None,
            lost_frames: 0,
            frame: 0,
            looks: Vec::new(),
            confirm: None,
            tau: cfg.threshold,
            doubted: false,
            hint: None,
            relearned_at: None,
        })
    }

    /// Its settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The frame size it was made for.
    pub fn frame_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Start in a window centred at (x, y) instead of with a whole-frame acquisition.
    pub fn start_at(&mut self, x: f64, y: f64) {
        self.history = vec![(x, y)];
        self.expected_mass = None;
        self.expected_spread = None;
        self.seen_spread = None;
        self.expected_elongation = None;
        self.last_seen = None;
        self.lost_frames = 0;
        self.looks.clear();
        self.confirm = None;
        self.doubted = false;
        self.relearned_at = None;
    }

    /// Doubt the target being followed: the loop found that it stopped answering the commands
    /// ([`smc_control::servo::ServoStep::unanswered`]), as a look-alike standing where the
    /// target vanished does. The frame is searched whole, and, as after a long loss, a
    /// candidate — the one followed until now among them — is taken only once it moves with
    /// the loop's probe while the others stand still; the frames until then are lost and
    /// ambiguous. Nothing happens unless a target is being followed.
    pub fn doubt(&mut self) {
        let Some(&c) = self.history.last() else { return };
        if self.confirm.is_some() {
            return;
        }
        self.last_seen = Some((c, self.velocity()));
        self.history.clear();
        self.lost_frames = 0;
        self.looks.clear();
        self.doubted = true;
    }

    /// Where the loop expects the target in the next frame while it is lost (the servo's dead
    /// reckoning, `Sample::predicted`; None: no expectation). A re-acquisition within
    /// [`GATE_FRAMES`] then takes a candidate within [`JUMP_PX`] + 0.25 px a lost frame of it
    /// first, and never one that stayed behind where the target was seen while the reckoning
    /// moved on by more than [`JUMP_PX`] — a look-alike left where the target vanished; it
    /// holds for the next frame only.
    pub fn expect(&mut self, at: Option<(f64, f64)>) {
        self.hint = at.filter(|p| p.0.is_finite() && p.1.is_finite());
    }

    /// The predicted centroid: constant velocity from the last two, else the last one.
    pub fn prediction(&self) -> Option<(f64, f64)> {
        match self.history.as_slice() {
            [] => None,
            [p] => Some(*p),
            [.., a, b] => Some((2.0 * b.0 - a.0, 2.0 * b.1 - a.1)),
        }
    }

    /// The window for this frame, centred on the prediction and clamped to the frame; None when
    /// the frame must be searched whole ([`Tracker::acquire`]).
    pub fn next_window(&self) -> Option<Rect> {
        if self.confirm.is_some() || self.doubted {
            return None;
        }
        let (px, py) = self.prediction()?;
        Some(self.window_at(px, py))
    }

    /// The N×N window centred (as nearly as whole pixels allow) at (x, y), clamped to the frame.
    pub fn window_at(&self, x: f64, y: f64) -> Rect {
        let n = self.cfg.window;
        let clamp = |c: f64, size: u32| -> u32 {
            let o = (c - n as f64 / 2.0).round();
            if o.is_nan() { 0 } else { o.clamp(0.0, (size - n) as f64) as u32 }
        };
        Rect { x: clamp(x, self.width), y: clamp(y, self.height), w: n, h: n }
    }

    fn lose(&mut self, m00: u64, reason: &'static str) -> Track {
        if let Some(&c) = self.history.last() {
            self.last_seen = Some((c, self.velocity()));
            self.lost_frames = 0;
        }
        self.lost_frames += self.last_seen.is_some() as u64;
        self.history.clear();
        self.frame += 1;
        let next_window = self.next_window();
        Track { centroid: None, status: Status::Lost, m00, reason: Some(reason), ambiguous: false, next_window }
    }

    fn found(&mut self, c: (f64, f64), m00: u64, status: Status) -> Track {
        if let (true, Some((p, _))) = (self.history.is_empty(), self.last_seen) {
            // The velocity over the gap, until two measurements in a row give it again.
            let n = (self.lost_frames + 1) as f64;
            self.last_seen = Some((c, ((c.0 - p.0) / n, (c.1 - p.1) / n)));
        }
        self.history.push(c);
        if self.history.len() > 2 {
            self.history.remove(0);
        }
        self.lost_frames = 0;
        self.frame += 1;
        let next_window = self.next_window();
        Track { centroid: Some(c), status, m00, reason: None, ambiguous: false, next_window }
    }

    /// The target's image velocity from the last two measurements (else as last known), px/frame.
    fn velocity(&self) -> (f64, f64) {
        match self.history.as_slice() {
            [.., a, b] => (b.0 - a.0, b.1 - a.1),
            _ => self.last_seen.map_or((0.0, 0.0), |(_, v)| v),
        }
    }

    /// Whether a centroid at `c` is too far from the prediction to be the target ([`JUMP_PX`]);
    /// never before two measurements in a row give a velocity.
    fn jumped(&self, c: (f64, f64)) -> bool {
        match (self.history.len() >= 2, self.prediction()) {
            (true, Some(p)) => {
                let (vx, vy) = self.velocity();
                dist(c, p) > JUMP_PX + vx.hypot(vy)
            }
            _ => false,
        }
    }

    /// Judge the moments measured in `rect` (the window returned by `next_window`).
    pub fn accept_window(&mut self, m: &Moments) -> Track {
        if m.m00 == 0 {
            return self.lose(0, "no red weight in the window");
        }
        if m.border * 200 > m.m00 {
            return self.lose(m.m00, "the blob touches the window border");
        }
        match self.expected_mass {
            Some(e) if (m.m00 as f64) < self.cfg.mass_low * e as f64 => {
                return self.lose(m.m00, "too little red weight in the window");
            }
            Some(e) if (m.m00 as f64) > self.cfg.mass_high * e as f64 => {
                return self.lose(m.m00, "too much red weight in the window (another red object?)");
            }
            None if m.m00 < self.cfg.min_mass => return self.lose(m.m00, "too little red weight in the window"),
            None => self.expected_mass = Some(m.m00),
            _ => {}
        }
        // m00 > 0 here, so the centroid exists.
        let c = m.centroid().unwrap_or_default();
        if self.jumped(c) {
            return self.lose(m.m00, "the centroid jumped away from the prediction (a look-alike?)");
        }
        self.found(c, m.m00, Status::Ok)
    }

    /// [`Tracker::accept_window`] with the window's pixels at hand (the CPU path; `win` holds
    /// the frame from `origin`). A window whose mass is within `MASS_TOLERANCE` (1 %) of the
    /// disc's, with no weight on its border, is taken as [`Tracker::accept_window`] would: nothing else in it can hold more
    /// than about 1 % of the weight, so it moves the centroid by < 1 % of its distance. Else
    /// the weight's spread about its centroid is checked,
    /// s = Σ w r² / Σ w, against the disc's (as first seen). Anything red beside the disc in
    /// the window raises it: a share f of the weight at a distance d adds about f d², so
    /// within `SPREAD_TOLERANCE` (8 %) of the disc's s₀ it pulls the centroid by f d ≤ 0.08 s₀/d
    /// (s₀ ≈ 98 px² for the paper's disc: ≤ 0.5 px for a separate blob, d ≥ 15 px). When the
    /// spread is off, the window's blobs are separated: the one blob with the disc's mass and
    /// spread, not cut by the window, is the disc (its own centroid, exact); if there is none
    /// (the disc merged with something red, or partly hidden) the frame is lost.
    pub fn accept_window_pixels(&mut self, m: &Moments, win: &RgbaImage, origin: (u32, u32)) -> Track {
        if m.m00 == 0 {
            if is_dark(win) {
                return self.lose(0, TOO_DARK);
            }
            return self.accept_window(m);
        }
        if self.is_plainly_the_disc(m) {
            let before = self.expected_mass;
            let t = self.accept_window(m);
            self.clear_look_alikes_in(&t, &[], win, origin);
            if self.cfg.follow_size && t.centroid.is_some() {
                // The disc's image grows or shrinks: its spread with its area (∝ mass).
                self.follow_mass(m.m00);
                if let (Some(b), Some(a), Some(s)) = (before, self.expected_mass, self.expected_spread) {
                    self.expected_spread = Some(s * a as f64 / b.max(1) as f64);
                    self.seen_spread = self.expected_spread;
                }
            }
            return t;
        }
        let (spread, elongation) = spread(win, origin, m, self.tau);
        let Some(e) = self.expected_spread else {
            let t = self.accept_window(m);
            if t.centroid.is_some() {
                (self.expected_spread, self.expected_elongation) = (Some(spread), Some(elongation));
            }
            return t;
        };
        let jumped = m.centroid().is_some_and(|c| self.jumped(c));
        // (Its elongation where the weight is no longer the disc's alone tells nothing of the disc's.)
        let off = self.expected_elongation.map(|x| dist(x, elongation));
        let tolerance = self.elongation_tolerance();
        // (As `Tracker::stretched`, with the distance at hand.)
        let stretched = self.cfg.follow_size && off.is_some_and(|d| d > tolerance);
        if self.cfg.follow_size && !stretched && m.border == 0 {
            // Slowly, as the spread: a merge that grows over frames does not drag it along.
            self.follow_elongation(elongation);
            // (From deviations well inside it: a merge's growth must not widen it.)
            if let Some(d) = off.filter(|d| *d <= tolerance / 2.0) {
                self.elongation_noise += NOISE_GAIN * (d * d - self.elongation_noise);
            }
        }
        // (A look-alike of another size over the disc passes the spread per mass: the disc's
        // own image cannot change size at once.)
        let resized = !self.size_plausible(spread, 0);
        if self.shape_ok(spread, m.m00) && !jumped && !stretched && !resized {
            if !self.cfg.follow_size
                && let Some(t) = self.under_other_light(m)
            {
                return t;
            }
            let t = self.accept_window(m);
            self.clear_look_alikes_in(&t, &[], win, origin);
            if self.cfg.follow_size && t.centroid.is_some() {
                self.follow_spread(spread);
                self.follow_mass(m.m00);
            }
            return t;
        }
        // Under a lens a change of mass at the spread of the disc's image as it is (not grown
        // with the mass) is the light's, not the size's.
        if self.cfg.follow_size
            && !jumped
            && !stretched
            && (spread / e - 1.0).abs() <= SPREAD_TOLERANCE
            && let Some(t) = self.under_other_light(m)
        {
            self.seen_spread = Some(spread);
            return t;
        }
        // The window's blobs: of those with the disc's mass and shape, not cut by the window and
        // where the prediction allows, the nearest to it is the disc (its own centroid, exact).
        let found = blobs(win, self.tau);
        let at = |b: &Blob| {
            (
                origin.0 as f64 + b.m10 as f64 / (2.0 * b.mass as f64),
                origin.1 as f64 + b.m01 as f64 / (2.0 * b.mass as f64),
            )
        };
        let target = self.prediction().unwrap_or_default();
        let disc = found
            .iter()
            .filter(|b| {
                !b.touches_edge
                    && self.is_disc(b)
                    && self.size_plausible(b.spread(), 0)
                    && !self.jumped(at(b))
                    && !self.is_look_alike(at(b))
            })
            .min_by(|a, b| dist(at(a), target).total_cmp(&dist(at(b), target)));
        match disc {
            Some(b) if found.len() > 1 || jumped => {
                // The other blobs of the disc's looks are look-alikes, remembered where they are.
                let others: Vec<(f64, f64)> = found
                    .iter()
                    .filter(|o| !std::ptr::eq(*o, b) && !o.touches_edge && self.is_disc(o))
                    .map(at)
                    .collect();
                others.into_iter().for_each(|c| self.saw_look_alike(c));
                if self.cfg.follow_size {
                    // (The disc's own blob: its size and elongation are followed as in a window
                    // of it alone — a reference first taken from a window that held more than
                    // the disc comes back to the disc's own.)
                    self.follow_spread(b.spread());
                    self.follow_mass(b.mass);
                    self.follow_elongation(b.elongation());
                }
                let t = self.found(at(b), b.mass, Status::Ok);
                let present: Vec<(f64, f64)> = found.iter().filter(|o| !std::ptr::eq(*o, b)).map(at).collect();
                self.clear_look_alikes_in(&t, &present, win, origin);
                t
            }
            _ if jumped => self.lose(m.m00, "the centroid jumped away from the prediction (a look-alike?)"),
            _ => self.lose(m.m00, "the red weight in the window is not the disc's shape (merged or partly hidden)"),
        }
    }

    /// Whether a window's moments alone say it holds the disc and nothing else that counts:
    /// within 1 % of the disc's mass nothing else can weigh more than 1 % of the window, which
    /// would pull the centroid by < 1 % of its distance (< 1 px); no pass over the pixels is
    /// needed. (Not when the border has weight: that may be something else cut by the window,
    /// which the blobs can set apart from the disc instead of losing the frame.)
    fn is_plainly_the_disc(&self, m: &Moments) -> bool {
        matches!((self.expected_mass, self.expected_spread), (Some(e), Some(_))
            if m.m00 > 0 && (m.m00 as f64 / e as f64 - 1.0).abs() <= MASS_TOLERANCE && m.border == 0)
            && m.centroid().is_some_and(|c| !self.jumped(c))
    }

    /// One frame of tracking on a whole frame in memory: the moments of the next window
    /// ([`Tracker::next_window`]) and their verdict, or a whole-frame acquisition when there is
    /// no window. The frame must have the size the tracker was made for.
    pub fn update(&mut self, frame: &RgbaImage) -> Result<Track, Error> {
        self.update_search_frame(&SearchFrame::whole(frame))
    }

    /// [`Tracker::update`] on a frame that is `frame`'s part and black elsewhere
    /// ([`SearchFrame::black_outside`]), without the frame: a batch's whole-frame search when only
    /// the disc can weigh (only the disc's part is rendered).
    pub fn update_search_frame(&mut self, frame: &SearchFrame) -> Result<Track, Error> {
        let (w, h) = frame.size();
        if (w, h) != (self.width, self.height) {
            return Err(Error::input(format!("frame: is {w}×{h}, the tracker expects {}×{}", self.width, self.height)));
        }
        Ok(match self.next_window() {
            // The window's moments, and its pixels only when they are needed.
            Some(rect) => {
                let m = frame.moments(rect, self.tau);
                match self.is_plainly_the_disc(&m) {
                    true => self.accept_window(&m),
                    false => self.accept_window_pixels(&m, &frame.crop(rect), (rect.x, rect.y)),
                }
            }
            None => self.acquire_in(frame),
        })
    }

    /// One frame of tracking on the pixels of a window only: `pixels` hold the frame from
    /// `origin` (normally the rectangle of [`Tracker::next_window`], cut out of the camera's
    /// frame; another rectangle inside the frame is measured as given). The same verdict as
    /// [`Tracker::update`] on the whole frame when the window is `next_window`'s. When the
    /// tracker has no window (it must acquire), only the whole frame will do: a window that is
    /// not the whole frame is then an input error.
    pub fn update_window(&mut self, pixels: &RgbaImage, origin: (u32, u32)) -> Result<Track, Error> {
        let (w, h) = pixels.dimensions();
        let fits = w > 0
            && h > 0
            && origin.0.checked_add(w).is_some_and(|x| x <= self.width)
            && origin.1.checked_add(h).is_some_and(|y| y <= self.height);
        if !fits {
            return Err(Error::input(format!(
                "window: {w}×{h} px at ({}, {}) is not inside the {}×{} frame",
                origin.0, origin.1, self.width, self.height
            )));
        }
        if self.next_window().is_none() {
            if (w, h) == (self.width, self.height) {
                return Ok(self.acquire(pixels));
            }
            return Err(Error::input(
                "window: the tracker must search the whole frame now (acquisition: next_window is None); give it the frame",
            ));
        }
        Ok(self.window_track(pixels, origin))
    }

    /// The verdict on a window's pixels (`win` holds the frame from `origin`, inside it): its
    /// moments, then [`Tracker::accept_window_pixels`]. What the loop's CPU path does with the
    /// window it read back.
    pub fn window_track(&mut self, win: &RgbaImage, origin: (u32, u32)) -> Track {
        self.window_track_within(win, origin, None)
    }

    /// [`Tracker::window_track`] of a window in which only the frame pixels of `weighs` (when
    /// given) can weigh at τ — a rendered window where only the disc can ([`moments_cpu_within`]):
    /// its moments summed there alone, the same integers and so the same verdict.
    pub fn window_track_within(&mut self, win: &RgbaImage, origin: (u32, u32), weighs: Option<Rect>) -> Track {
        let rect = Rect { x: origin.0, y: origin.1, w: win.width(), h: win.height() };
        let m = match weighs {
            Some(part) => moments_cpu_within(win, origin, rect, part, self.tau),
            None => moments_cpu(win, origin, rect, self.tau),
        };
        self.accept_window_pixels(&m, win, origin)
    }

    /// Search the whole frame for the target blob (see the module docs) and start tracking it.
    pub fn acquire(&mut self, frame: &RgbaImage) -> Track {
        self.acquire_in(&SearchFrame::whole(frame))
    }

    /// [`Tracker::acquire`] in a frame for a search ([`SearchFrame`]: a part of it, black
    /// elsewhere): the same verdict as on the whole frame.
    fn acquire_in(&mut self, frame: &SearchFrame) -> Track {
        let blobs = self.blobs_under_this_light(frame);
        // A watch while the loop coasts ends with coasting (the reckoning then stands with the
        // arm): the candidates are searched by the probe instead.
        if self.confirm.as_ref().is_some_and(|c| c.is_coasting()) && self.lost_frames > GATE_FRAMES {
            self.confirm = None;
        }
        if self.confirm.is_some() {
            return self.confirming(&blobs);
        }
        // Once the disc's spread is known, a blob of another shape (the disc merged with a red
        // object, or partly hidden) is not taken for it; nor is a blob where a look-alike was
        // seen beside the target.
        // After a loss longer than coasting, a blob with a disc's own shape is a candidate even
        // where what was learned of the disc's shape says no: a merge taken in before may have
        // taught it, and the lone disc must not stay refused for the rest of the run.
        let relearn = self.lost_frames > GATE_FRAMES;
        // Nor, while the camera stays and the loss is short, one of a size the disc's image
        // cannot have grown or shrunk to since, or (under a lens) stretched as a merge at the
        // disc's spread per mass is: a camera that turns moves the disc across the lens, where
        // its image has another size and elongation.
        let (near_as_seen, lost) = (self.cfg.camera_fixed && !relearn, self.lost_frames);
        // Past coasting, the camera fixed, a blob both grown and stretched well beyond what was
        // last seen is the disc merged with a look-alike, for another GATE_FRAMES (then any
        // blob of the disc's shape is a candidate again): a lone disc is not both, even where
        // what was last seen was itself a merge (then the disc alone is smaller). With the
        // affine camera, so is a disc-like blob spread beyond the disc's.
        let merge_watch = self.cfg.camera_fixed && relearn && lost <= 2 * GATE_FRAMES;
        let as_seen = |t: &Tracker, b: &Blob| {
            if merge_watch {
                return !t.looks_merged(b, lost);
            }
            !near_as_seen || (t.size_plausible(b.spread(), lost) && !t.stretched(b.elongation()))
        };
        let shaped = |t: &Tracker, b: &Blob| {
            (t.shape_ok(b.spread(), b.mass) && as_seen(t, b))
                || (relearn && b.disc_like() && !(merge_watch && t.looks_merged(b, lost)))
        };
        let candidates: Vec<&Blob> = blobs
            .iter()
            .filter(|b| b.mass >= self.cfg.min_mass)
            .filter(|b| shaped(self, b))
            .filter(|b| !self.is_look_alike(b.centre()))
            .collect();
        if self.doubted {
            return self.search_doubted(&blobs);
        }
        // Rivals, which make a choice among them ambiguous: the candidates not cut by the edge —
        // and, shortly after the disc was taken on its own shape after a long loss, those of the
        // disc's shape whatever its size and stretch as last seen, or of a disc's own shape
        // (`Blob::disc_like`) whatever its spread: what was learned may have been a look-alike's
        // that lay over the disc.
        let doubtful = self.relearned_at.is_some_and(|f| self.frame.saturating_sub(f) <= GATE_FRAMES);
        let rivals: Vec<&Blob> = blobs
            .iter()
            .filter(|b| b.mass >= self.cfg.min_mass && !b.touches_edge && !self.is_look_alike(b.centre()))
            .filter(|b| shaped(self, b) || (doubtful && (self.shape_ok(b.spread(), b.mass) || b.disc_like())))
            .collect();
        // After a loss: only where the target can be since it was last seen.
        let (candidates, nearest_first) = match self.after_loss(&blobs, candidates, &rivals) {
            Ok(c) => c,
            Err(t) => return t,
        };
        let in_mass = |b: &Blob, e: u64| {
            let r = b.mass as f64 / e as f64;
            r >= self.cfg.mass_low && r <= self.cfg.mass_high
        };
        let chosen = match self.expected_mass {
            Some(e) if nearest_first => candidates.iter().find(|b| in_mass(b, e)).or(candidates.first()).copied(),
            Some(e) => {
                let ok: Vec<&&Blob> = candidates.iter().filter(|b| in_mass(b, e)).collect();
                let closest = ok.into_iter().min_by(|a, b| {
                    let da = (a.mass as f64 / e as f64).ln().abs();
                    let db = (b.mass as f64 / e as f64).ln().abs();
                    da.total_cmp(&db)
                });
                closest.copied().or_else(|| candidates.iter().max_by_key(|b| b.mass).copied())
            }
            None => candidates.iter().max_by_key(|b| b.mass).copied(),
        };
        let Some(b) = chosen else {
            // Why, as nearly as the blobs say: none big enough, none of the disc's shape, or
            // only where look-alikes were seen.
            let big: Vec<&Blob> = blobs.iter().filter(|b| b.mass >= self.cfg.min_mass).collect();
            let why = if big.is_empty() {
                if frame.is_dark() { TOO_DARK } else { "no red blob in the frame" }
            } else if big.iter().all(|b| {
                !self.shape_ok(b.spread(), b.mass)
                    || (near_as_seen && self.stretched(b.elongation()))
                    || (merge_watch && self.looks_merged(b, lost))
            }) {
                MERGED
            } else if big.iter().all(|b| !shaped(self, b)) {
                RESIZED
            } else {
                "only red blobs where look-alikes were seen"
            };
            let mut t = self.lose(0, why);
            // Merged for longer than coasting can carry the loop (the arm came to rest on a
            // look-alike): ambiguous, so that the loop probes and the disc moves out of it.
            t.ambiguous = why == MERGED && self.lost_frames > GATE_FRAMES;
            return t;
        };
        if b.touches_edge {
            return self.lose(b.mass, "the blob is cut by the frame's edge");
        }
        if !self.shape_ok(b.spread(), b.mass) {
            // (Taken for its own shape: its mass and spread are learned anew from it.)
            (self.expected_mass, self.expected_spread) = (None, None);
        }
        let c = b.centre();
        // The first acquisition among blobs alike in mass cannot tell the disc by its looks:
        // the next frames are searched whole (and reported ambiguous, so the loop probes) until
        // one of them moves — the disc moves with the arm, a look-alike does not.
        let first = self.expected_mass.is_none() && self.last_seen.is_none() && self.history.is_empty();
        if first {
            let alike = |o: &&&Blob| {
                let r = o.mass as f64 / b.mass as f64;
                !o.touches_edge && r >= self.cfg.mass_low && r <= self.cfg.mass_high
            };
            let all: Vec<Blob> = candidates.iter().filter(alike).map(|o| **o).collect();
            if all.len() > 1 {
                self.confirm = Some(Confirm::new(&all, false));
                return self.undecided();
            }
        } else {
            let others: Vec<(f64, f64)> =
                candidates.iter().filter(|o| !std::ptr::eq(**o, b) && self.is_disc(o)).map(|o| o.centre()).collect();
            others.into_iter().for_each(|c| self.saw_look_alike(c));
        }
        // The target's mass is the one first acquired: a re-acquisition (maybe of a partly
        // occluded disc) does not replace it, or a later search would prefer a smaller blob —
        // unless the disc's size follows the camera (`follow_size`): then the blob passed the
        // shape gate at its own size, and that is the disc's size where it is now.
        if self.cfg.follow_size {
            (self.expected_mass, self.expected_spread, self.seen_spread) =
                (Some(b.mass), Some(b.spread()), Some(b.spread()));
        }
        self.expected_mass.get_or_insert(b.mass);
        self.expected_spread.get_or_insert(b.spread());
        // (Measured again in the next window.)
        self.expected_elongation = None;
        if relearn {
            self.relearned_at = Some(self.frame);
        }
        self.history.clear();
        self.found(c, b.mass, Status::Acquired)
    }
}

/// Why a whole-frame search is lost when the only red blobs big enough are not of the disc's
/// shape.
pub const MERGED: &str =
    "a red blob, but not of the disc's shape (the disc merged with something red, or partly hidden)";

/// Why a whole-frame search is lost when the only red blobs of the disc's shape have a size the
/// disc's image cannot have taken since it was seen ([`SIZE_CHANGE_PER_FRAME`]).
pub const RESIZED: &str = "a red blob of the disc's shape but not of its size (a look-alike, or the disc under it)";

/// Why a frame is lost while the target it followed is doubted ([`Tracker::doubt`]).
pub const DOUBTED: &str = "the blob followed stopped answering the commands (a look-alike?): searching by motion";
