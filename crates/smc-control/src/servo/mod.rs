//! The controller as an object the caller steps, one measurement at a time: [`Servo`] is a
//! [`Controller`] (for the paper's `smc`: the reference model (4), the unit vector control (12)
//! with its modulation (8)/(10), the pre-compensators and the monitoring function (13)–(15))
//! together with the lost-target policy ([`LossPolicy`]: hold, coast, probe, resume) and what
//! that policy keeps between samples. The closed loop ([`crate::sim`]) steps one `Servo` per
//! run; a user with their own camera and arm steps one by hand:
//!
//! ```
//! use smc_control::control::{Modulation, MonitoringFunction, PreCompensators, ReferenceModel,
//!     ReferenceSignal, SmcMonitor, UnitVectorControl};
//! use smc_control::servo::{LossPolicy, Servo, ServoStatus};
//! use nalgebra::DVector;
//!
//! let reference = ReferenceModel::new(DVector::from_element(2, 1.0),
//!     ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 });
//! let smc = SmcMonitor::new(reference, Modulation::default(), UnitVectorControl::default(),
//!     PreCompensators::image_plane(), MonitoringFunction::paper(), 0);
//! let mut servo = Servo::new(smc, LossPolicy::default(), 1.0 / 30.0);
//! let step = servo.step(0.0, Some(&[330.0, 275.0]))?;   // the tracker's centroid, px
//! assert_eq!(step.status, ServoStatus::Tracking);
//! let u = step.control.u.clone();                        // Cartesian velocity, mm/s
//! let step = servo.step(1.0 / 30.0, None)?;              // the target lost this frame
//! assert_eq!(step.status, ServoStatus::Holding);         // its first lost frame: u = 0
//! # let _ = u;
//! # Ok::<(), smc_control::Error>(())
//! ```
//!
//! The image convention is the paper's (21): y = K_p x + y₀ with the world's z axis pointing
//! away from the camera, so that K_p = f₀/(f₀+z₀) diag(α) R(ψ) has det K_p > 0. An image that
//! is mirrored (a camera above a z-up world, a mirror, a sensor read out flipped: det K_p < 0)
//! has no S_q in the paper's set that makes −K_p S_q Hurwitz; [`Servo`] then says so
//! ([`ServoStep::unsettled_cycles`]) rather than cycling in silence.

use std::collections::VecDeque;

use nalgebra::DVector;

pub mod reckon;
pub mod response;

pub use reckon::Reckoner;
pub use response::ResponseCheck;

use crate::Error;
use crate::control::{ControlStep, Controller};

/// How a measurement was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Exact output (+ noise), no image.
    Ideal,
    /// Found by a search over the whole frame.
    Acquired,
    /// Found in the tracking window.
    Ok,
    /// No trustworthy measurement this frame.
    Lost,
    /// The frame never arrived (a fault): no image, no measurement.
    Dropped,
}

impl TrackStatus {
    /// Every status, in the order of their codes ([`TrackStatus::code`]: the vector
    /// environment's `info["status"]` indexes these names).
    pub const ALL: [TrackStatus; 5] =
        [TrackStatus::Acquired, TrackStatus::Ok, TrackStatus::Lost, TrackStatus::Dropped, TrackStatus::Ideal];

    /// As written in `log.csv`.
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackStatus::Ideal => "ideal",
            TrackStatus::Acquired => "acquired",
            TrackStatus::Ok => "ok",
            TrackStatus::Lost => "lost",
            TrackStatus::Dropped => "dropped",
        }
    }

    /// Its index in [`TrackStatus::ALL`].
    pub fn code(&self) -> u8 {
        TrackStatus::ALL.iter().position(|s| s == self).unwrap_or(0) as u8
    }
}

impl std::str::FromStr for TrackStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        TrackStatus::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| format!("unknown track status '{s}'"))
    }
}

/// A sensor's output for one sample: the measured y (None when lost) and how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The measured output (None when lost).
    pub y: Option<DVector<f64>>,
    /// How it was measured.
    pub status: TrackStatus,
    /// No measurement because the sensor cannot yet tell the target from look-alikes (before
    /// the first acquisition): the servo probes ([`LossPolicy::probe_speed`]) so that the
    /// target shows itself by moving.
    pub ambiguous: bool,
    /// Why there is no measurement, when the sensor says (a tracker's reason for a lost frame).
    pub reason: Option<&'static str>,
    /// Where the truth of what the sensor saw stands from the sample's true output, when the
    /// two differ by design (l = 2: a motion-blurred disc's centroid is the mean of its image
    /// over the exposure, behind the disc at the sample time): what the identity check
    /// ([`crate::sim::RunResult::identity_errors`]) judges the measurement against.
    pub truth_lag: Option<[f64; 2]>,
}

impl Measurement {
    /// A measurement (`ambiguous` false, no reason).
    pub fn new(y: Option<DVector<f64>>, status: TrackStatus) -> Self {
        Measurement { y, status, ambiguous: false, reason: None, truth_lag: None }
    }

    /// How far y is from `truth`, the sample's true output, moved by [`Measurement::truth_lag`]:
    /// the identity check's distance (None when nothing was measured).
    pub fn distance_to_truth(&self, truth: &DVector<f64>) -> Option<f64> {
        let y = self.y.as_ref()?;
        let lag = |j: usize| self.truth_lag.and_then(|l| l.get(j).copied()).unwrap_or(0.0);
        let squares = y.iter().zip(truth.iter()).enumerate().map(|(j, (a, b))| (a - b - lag(j)).powi(2));
        Some(squares.sum::<f64>().sqrt())
    }
}

/// What the servo does while the target is lost (after it was first seen), so that a loss costs
/// frames, not the run:
///
/// - The first lost sample holds u = 0 (most single losses are one-offs: a camera jump, a
///   dropped frame). From the second on, the servo **coasts**, for at most `coast` s of the
///   loss; then u = 0. Where the run has taught the output's motion per command (`reckon`,
///   [`Reckoner`]: ẏ ≈ K̂ u fitted over the last measured samples, l = 2), by dead reckoning:
///   the predicted output is made to follow the reference model. Otherwise it repeats the mean
///   of the commands of the last whole `coast_window` s of measured samples (after a
///   re-acquisition too brief to fill one, the motion that carried the target out of the loss
///   before goes on) — for the paper's controller the mean of the unit vector control over its
///   chattering, i.e. about its equivalent control. The reference model runs on, and the
///   controller makes no switching decision ([`Controller::hold`]). Coasting carries the
///   target through what hides it or merges with it (a red look-alike on its path) instead of
///   freezing it there; its speed is bounded (1.5 × the reference's or the recent commands').
/// - When the sensor sees several candidates it cannot tell apart ([`Measurement::ambiguous`]:
///   before the first measurement, or after a long loss), the servo probes: `probe_speed` along
///   each input axis in turn, back and forth, until one candidate moves with it — after
///   [`PROBE_SHORT`] samples, farther and both ways (a target at rest in a merge with a
///   look-alike is moved out of it).
/// - After a loss of at least `resume_after` s (losses of two samples or more with only brief
///   re-acquisitions between them, shorter than `coast_window`, add up; single lost samples
///   are one-offs and do not count) the controller resumes at the first measurement
///   ([`Controller::resume`]): its reference model starts again there (y_m = y, as at t = 0)
///   and the monitoring function is re-armed ([`crate::control::MonitoringFunction::rearm`]),
///   so the error that grew while nothing was measured does not count against S_q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossPolicy {
    /// Longest coasting per loss, s (0: never coast, u = 0 while lost).
    pub coast: f64,
    /// The commands averaged for coasting: those of the last this many s before the loss.
    pub coast_window: f64,
    /// Shortest loss after which the controller resumes ([`Controller::resume`]), s.
    pub resume_after: f64,
    /// Speed of the probe while the sensor cannot tell the target from look-alikes at the
    /// start (the plant's input unit: mm/s for the visual servo).
    pub probe_speed: f64,
    /// Coast by dead reckoning where the run has taught the output's motion per command
    /// ([`Reckoner`]: the predicted output follows the reference model); otherwise, or when
    /// false, coasting repeats the mean of the recent commands.
    pub reckon: bool,
}

impl Default for LossPolicy {
    /// Coast for up to 3 s, by dead reckoning (else on the last 0.3 s of commands); re-arm
    /// after 0.2 s; probe at 60.
    fn default() -> Self {
        LossPolicy { coast: 3.0, coast_window: 0.3, resume_after: 0.2, probe_speed: 60.0, reckon: true }
    }
}

/// What the servo did at a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoStatus {
    /// A measurement: the controller's command ([`Controller::step`]).
    Tracking,
    /// No measurement: u = 0 and no switching decision ([`Controller::hold`]) — the first lost
    /// sample of a loss, a loss past `coast`, or a controller that does not coast.
    Holding,
    /// No measurement: the mean of the recent commands ([`LossPolicy`]).
    Coasting,
    /// Before the first measurement: u = 0, the reference model not started.
    Waiting,
    /// Among look-alikes the sensor cannot tell apart (before the first measurement, or after
    /// a long loss): the probe ([`LossPolicy::probe_speed`]), no switching decision.
    Probing,
}

impl ServoStatus {
    /// As written for users ("tracking", "holding", "coasting", "waiting", "probing").
    pub fn as_str(&self) -> &'static str {
        match self {
            ServoStatus::Tracking => "tracking",
            ServoStatus::Holding => "holding",
            ServoStatus::Coasting => "coasting",
            ServoStatus::Waiting => "waiting",
            ServoStatus::Probing => "probing",
        }
    }
}

/// One step of a [`Servo`].
#[derive(Debug, Clone, PartialEq)]
pub struct ServoStep {
    /// What the controller computed (u, y_m, e, |e|, φ_m, q, k, ρ, η̄, the switch), with u
    /// replaced by the policy's command while the target is lost (coasting, probing).
    pub control: ControlStep,
    /// What the servo did.
    pub status: ServoStatus,
    /// The controller resumed at this sample after a long loss ([`LossPolicy::resume_after`]).
    pub resumed: bool,
    /// The reference model has started (the target was measured at or before this sample):
    /// only then is there a y_m to be off from.
    pub started: bool,
    /// Whole cycles the monitor has made through its set of pre-compensators without settling
    /// on one ([`Servo::cycle_length`] switches in a row, none of them followed by
    /// [`SETTLED_AFTER_S`] without a switch). A working run makes at most one (the paper's:
    /// 0→1→2→3→0, its camera turned mid-cycle); two or more mean that no S_q works — for the
    /// paper's 𝒬 (four rotations) in practice a mirrored image (det K_p < 0, see the module
    /// docs) or a plant whose high-frequency gain is outside what 𝒬 covers.
    pub unsettled_cycles: u32,
    /// The measured output has stopped answering the commands ([`ResponseCheck`]): it stands
    /// still where the commands should have moved it — a look-alike where the target vanished,
    /// most likely. The servo's command is unchanged; a tracking sensor should doubt its target
    /// and search again, taking only a candidate that moves
    /// ([`crate::sim::Sample::unanswered`]). True at one sample per doubt.
    pub unanswered: bool,
    /// While the target is lost and the servo reckons ([`LossPolicy::reckon`], a trusted
    /// [`Reckoner`]; the image plane, l = 2), where the output will be at the next sample:
    /// for a sensor to look for the target there.
    pub predicted: Option<[f64; 2]>,
}

/// The commands at the last measured samples, in a ring whose vectors are reused (no
/// allocation once it has grown to the window's size).
#[derive(Debug, Clone)]
struct RecentCommands {
    ring: VecDeque<(f64, DVector<f64>)>,
    spare: Vec<DVector<f64>>,
}

impl RecentCommands {
    /// Room for `n` commands (a window's at the sample rate) before anything grows.
    fn with_room(n: usize) -> Self {
        RecentCommands { ring: VecDeque::with_capacity(n), spare: Vec::with_capacity(n) }
    }

    /// Add the command at t, dropping those older than `window` s before it.
    fn push(&mut self, t: f64, u: &DVector<f64>, window: f64) {
        while self.ring.front().is_some_and(|(tr, _)| *tr < t - window) {
            if let Some((_, v)) = self.ring.pop_front() {
                self.spare.push(v);
            }
        }
        let mut v = self.spare.pop().unwrap_or_else(|| DVector::zeros(u.len()));
        if v.len() != u.len() {
            v = DVector::zeros(u.len());
        }
        v.copy_from(u);
        self.ring.push_back((t, v));
    }

    /// Their mean into `out` (false when there are none).
    fn mean_into(&self, out: &mut DVector<f64>) -> bool {
        let Some((_, first)) = self.ring.front() else { return false };
        if out.len() != first.len() {
            *out = DVector::zeros(first.len());
        }
        out.fill(0.0);
        for (_, u) in &self.ring {
            *out += u;
        }
        *out /= self.ring.len() as f64;
        true
    }
}

/// A controller stepped by the caller with the lost-target policy around it: see the module
/// docs. `step` takes the measurement at t (None: the target lost) and returns what to
/// command; it allocates nothing per step once warmed up for a controller whose own step does
/// not (the paper's [`crate::control::SmcMonitor`]).
///
/// - **Hold** (a lost sample): no switching decision, the reference model runs on, u = 0 — or
///   the coasting command from the second lost sample on ([`LossPolicy`]).
/// - **Resume** (the first measurement after a loss of at least `resume_after`): the reference
///   model starts again at y and the monitoring function is re-armed; q, k and any estimate are
///   kept ([`Controller::resume`]).
/// - **Latency**: the command computed from the sample at t acts on the plant from t + L. The
///   servo does not delay it: the caller's actuator does (a real rig's latency is physical;
///   [`crate::sim::CommandQueue`] delays it for a simulated one). A controller that integrates
///   its own commands (`smc-refined`) is told L when it is built (a scenario's `timing.latency`).
#[derive(Debug, Clone)]
pub struct Servo<C: Controller> {
    controller: C,
    policy: LossPolicy,
    /// The sample period T, s: a loss of n samples counts n T toward `resume_after`.
    period: f64,
    /// The last measurement (its buffer reused).
    last_y: Option<DVector<f64>>,
    recent: RecentCommands,
    /// The mean of the last whole window of commands: what coasting repeats (`has_steady`).
    steady: DVector<f64>,
    has_steady: bool,
    /// Measured samples in a row.
    measured_run: usize,
    /// Time lost in losses of two samples or more since the target was last measured for a
    /// whole coasting window (or since the last resume), s.
    lost_time: f64,
    /// The current loss: its first sample's time and its samples so far.
    loss: Option<(f64, u64)>,
    /// Samples probed in the current stretch of probed samples (0: the last sample was not
    /// probed).
    probing: u64,
    /// The time of the last step.
    last_t: Option<f64>,
    /// Switches in a row, none of them followed by a settled interval (see `unsettled_cycles`).
    streak: usize,
    /// The time of the last switch.
    last_switch: Option<f64>,
    response: ResponseCheck,
    reckoner: Reckoner,
    out: ServoStep,
}

/// An interval this long without a switch counts the monitor settled, s: the paper's switches
/// come within about 0.2–0.5 s of each other while an S_q fails, and a working S_q holds for
/// the rest of the run.
pub const SETTLED_AFTER_S: f64 = 5.0;

impl<C: Controller> Servo<C> {
    /// A servo around `controller`, with `policy` for lost samples, for samples every
    /// `period` s (1/fps; used to count a loss's duration).
    pub fn new(controller: C, policy: LossPolicy, period: f64) -> Self {
        let l = controller.dim();
        let zeros = DVector::zeros(l);
        Servo {
            controller,
            policy,
            period,
            last_y: None,
            recent: RecentCommands::with_room(((policy.coast_window / period).ceil().max(0.0) as usize).min(4096) + 2),
            steady: zeros.clone(),
            has_steady: false,
            measured_run: 0,
            lost_time: 0.0,
            loss: None,
            probing: 0,
            last_t: None,
            streak: 0,
            last_switch: None,
            response: ResponseCheck::new(l, period, period),
            reckoner: Reckoner::new(l, period, period),
            out: ServoStep {
                control: ControlStep { phi_m: Some(0.0), ..ControlStep::plain(zeros.clone(), zeros.clone(), zeros) },
                status: ServoStatus::Waiting,
                resumed: false,
                started: false,
                unsettled_cycles: 0,
                unanswered: false,
                predicted: None,
            },
        }
    }

    /// The servo for commands that act `latency` s after their sample (the default: one
    /// period): what [`ResponseCheck`] compares the output's motion with.
    pub fn with_latency(mut self, latency: f64) -> Self {
        self.response = ResponseCheck::new(self.dim(), self.period, latency);
        self.reckoner = Reckoner::new(self.dim(), self.period, latency);
        self
    }

    /// The plant limited the last step's command (a joint-speed limit, damping near a
    /// singularity, a joint at its limit): the output's motion is not held against it.
    pub fn limited(&mut self) {
        self.response.limited();
        self.reckoner.limited();
    }

    /// The dead reckoning through losses ([`LossPolicy::reckon`]).
    pub fn reckoner(&self) -> &Reckoner {
        &self.reckoner
    }

    /// The check of whether the output answers the commands.
    pub fn response(&self) -> &ResponseCheck {
        &self.response
    }

    /// The output (and input) dimension l.
    pub fn dim(&self) -> usize {
        self.controller.dim()
    }

    /// The controller.
    pub fn controller(&self) -> &C {
        &self.controller
    }

    /// The controller, to change what it will do (an external policy's next action).
    pub fn controller_mut(&mut self) -> &mut C {
        &mut self.controller
    }

    /// The policy for lost samples.
    pub fn policy(&self) -> &LossPolicy {
        &self.policy
    }

    /// The sample period it was made for, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The last step (before the first: a waiting step at u = 0).
    pub fn last(&self) -> &ServoStep {
        &self.out
    }

    /// The last measurement.
    pub fn last_y(&self) -> Option<&DVector<f64>> {
        self.last_y.as_ref()
    }

    /// Switches per cycle through the pre-compensators ([`ServoStep::unsettled_cycles`]): the
    /// controller's number of pre-compensators, 4 for the paper's 𝒬 (None for a controller
    /// without a monitoring function).
    pub fn cycle_length(&self) -> Option<usize> {
        self.controller.candidates()
    }

    /// Step at time `t` (non-decreasing; s) with the measured output `y` (None: the target was
    /// lost or the frame never came). Errors: a non-finite or decreasing t, a y of the wrong
    /// length or not finite (nothing changes then); a non-finite command from the controller
    /// (the servo's state is then that step's).
    pub fn step(&mut self, t: f64, y: Option<&[f64]>) -> Result<&ServoStep, Error> {
        self.step_with(t, y, false)
    }

    /// [`Servo::step`] with a sensor's [`Measurement`] (its `ambiguous` flag asks for the probe
    /// before the first measurement).
    pub fn step_measurement(&mut self, t: f64, m: &Measurement) -> Result<&ServoStep, Error> {
        self.step_with(t, m.y.as_ref().map(|y| y.as_slice()), m.ambiguous)
    }

    /// Whether a measurement at the next step would resume the controller (the loss so far is
    /// long enough, [`LossPolicy::resume_after`]): for an observer that keeps its own copy of the
    /// reference model, or reads the controller's before the step (an environment's
    /// observation), and must restart it where the controller's restarts.
    pub fn resumes_if_measured(&self) -> bool {
        let Some((_, n)) = self.loss else { return false };
        // (The sum the step makes.)
        let lost = if n >= 2 { self.lost_time + n as f64 * self.period } else { self.lost_time };
        lost >= self.policy.resume_after - 1e-9
    }

    /// Measured samples in a whole coasting window.
    fn full_window(&self) -> usize {
        ((self.policy.coast_window / self.period).round() as usize).max(1)
    }

    fn check(&self, t: f64, y: Option<&[f64]>) -> Result<(), Error> {
        if !t.is_finite() {
            return Err(Error::Input(format!("t: must be finite (got {t})")));
        }
        if let Some(t0) = self.last_t.filter(|t0| t < *t0) {
            return Err(Error::Input(format!("t: went backwards ({t} s after a step at {t0} s)")));
        }
        let l = self.dim();
        match y {
            Some(y) if y.len() != l => {
                Err(Error::Input(format!("y: expected {l} values (the output's dimension), got {}", y.len())))
            }
            Some(y) if y.iter().any(|v| !v.is_finite()) => Err(Error::Input(format!("y: must be finite (got {y:?})"))),
            _ => Ok(()),
        }
    }

    /// The step: `ambiguous` asks for the probe while nothing was measured yet.
    pub fn step_with(&mut self, t: f64, y: Option<&[f64]>, ambiguous: bool) -> Result<&ServoStep, Error> {
        self.check(t, y)?;
        self.last_t = Some(t);
        // A probe's or an ambiguous sample's output is not the tracked target's.
        self.reckoner.observe(if ambiguous { None } else { y });
        let policy = self.policy;
        let full_window = self.full_window();
        // (A sample that is not probed ends the stretch.)
        let probed = std::mem::take(&mut self.probing);
        let Servo { controller, out, last_y, recent, reckoner, .. } = self;
        out.resumed = false;
        out.started = y.is_some() || last_y.is_some();
        match (y, last_y.is_some()) {
            (Some(y), _) => {
                // A loss, or losses with only brief re-acquisitions between them, that lasted
                // long enough: the controller resumes here.
                if let Some((_, n)) = self.loss.take() {
                    // Single lost samples are one-offs; longer losses add up.
                    if n >= 2 {
                        self.lost_time += n as f64 * self.period;
                    }
                    if self.lost_time >= policy.resume_after - 1e-9 {
                        self.lost_time = 0.0;
                        controller.resume();
                        out.resumed = true;
                    }
                }
                let y = match last_y {
                    Some(v) if v.len() == y.len() => {
                        v.as_mut_slice().copy_from_slice(y);
                        v
                    }
                    _ => last_y.insert(DVector::from_row_slice(y)),
                };
                let rk: &Reckoner = reckoner;
                let response = || rk.model().map(|k| nalgebra::DMatrix::from_iterator(2, 2, k.iter().copied()));
                controller.step_into_with_response(t, y, &mut out.control, &response);
                out.status = ServoStatus::Tracking;
                recent.push(t, &out.control.u, policy.coast_window);
                self.measured_run += 1;
                if self.measured_run >= full_window {
                    self.lost_time = 0.0;
                }
            }
            (None, true) => {
                // Coasting repeats a whole window of steady commands, not the catch-up of a
                // brief re-acquisition: after one, the motion that carried the target out of
                // the last loss goes on. (Averaged once, when a loss starts.)
                if self.loss.is_none() && self.measured_run >= full_window {
                    self.has_steady = recent.mean_into(&mut self.steady);
                }
                self.measured_run = 0;
                let (t0, n) = self.loss.get_or_insert((t, 0));
                *n += 1;
                let coast = *n >= 2 && t - *t0 < policy.coast && controller.coasts();
                if let Some(prev) = last_y.as_ref() {
                    controller.hold_into(t, prev, &mut out.control);
                }
                out.status = ServoStatus::Holding;
                if ambiguous && controller.coasts() {
                    // After a long loss, among candidates the sensor cannot tell apart: the
                    // probe, so that the target shows itself by moving.
                    probe(&mut out.control.u, probed, policy.probe_speed);
                    self.probing = probed + 1;
                    out.status = ServoStatus::Probing;
                } else if coast && self.has_steady {
                    // By dead reckoning where the run taught the output's motion, else on the
                    // recent commands.
                    let reckoned = policy.reckon && reckoner.command(&out.control.ym, &self.steady, &mut out.control.u);
                    if !reckoned {
                        out.control.u.copy_from(&self.steady);
                    }
                    controller.coasting(t, &out.control.u);
                    out.status = ServoStatus::Coasting;
                }
            }
            (None, false) => {
                blind_step(&mut out.control, controller.dim());
                out.status = ServoStatus::Waiting;
                if ambiguous && controller.coasts() {
                    probe(&mut out.control.u, probed, policy.probe_speed);
                    self.probing = probed + 1;
                    out.status = ServoStatus::Probing;
                }
            }
        }
        if out.control.u.iter().any(|v| !v.is_finite()) {
            // Never turned into a silent 0: a non-finite command ends the run with its name.
            return Err(Error::Runtime(format!("{} gave a non-finite command at t = {t:.4} s", controller.name())));
        }
        self.count_unsettled(t);
        // A probe's or an ambiguous sample's output is not the tracked target's.
        let trusted = if ambiguous { None } else { y };
        self.out.unanswered = self.response.step(trusted, &self.out.control.u);
        self.reckoner.push(&self.out.control.u, &self.out.control.ym);
        self.out.predicted = if policy.reckon { self.reckoner.predicted_next() } else { None };
        Ok(&self.out)
    }

    /// Switches in a row without a settled interval between them, as whole cycles through the
    /// controller's pre-compensators (`ServoStep::unsettled_cycles`).
    fn count_unsettled(&mut self, t: f64) {
        if self.out.control.switch.is_some() {
            let settled = self.last_switch.is_some_and(|ts| t - ts >= SETTLED_AFTER_S);
            self.streak = if settled { 1 } else { self.streak + 1 };
            self.last_switch = Some(t);
        } else if self.last_switch.is_some_and(|ts| t - ts >= SETTLED_AFTER_S) {
            self.streak = 0;
        }
        self.out.unsettled_cycles = match self.controller.candidates() {
            Some(n) if n > 0 => (self.streak / n) as u32,
            _ => 0,
        };
    }

    /// The controller, the servo done with.
    pub fn into_controller(self) -> C {
        self.controller
    }
}

/// Probed samples of a stretch before the probe reaches farther (see [`LossPolicy::probe_speed`]).
pub const PROBE_SHORT: u64 = 40;
/// The first far excursion, samples out (and as many back); each whole cycle through the axes
/// adds as much again, up to three times it.
pub const PROBE_FAR: u64 = 15;

/// The probe at the k-th sample of a stretch of probed samples into `u`: `speed` along each
/// axis in turn for 5 samples, then back, so that the arm returns to where the stretch began
/// after every 10 samples (a candidate that moves with it shows itself within a few samples).
/// From the [`PROBE_SHORT`]-th on, farther: [`PROBE_FAR`] samples out and back along each
/// axis, both ways, then twice and three times as far — a target at rest in a merge with a
/// look-alike, which the sensor cannot see alone, is moved out of it in some direction.
fn probe(u: &mut DVector<f64>, k: u64, speed: f64) {
    u.fill(0.0);
    let l = u.len() as u64;
    if l == 0 {
        return;
    }
    let Some(mut j) = k.checked_sub(PROBE_SHORT) else {
        u[((k / 10) % l) as usize] = if k % 10 < 5 { speed } else { -speed };
        return;
    };
    let mut reach = PROBE_FAR;
    // Excursions of a cycle: both ways along each axis.
    while j >= 4 * l * reach && reach < 3 * PROBE_FAR {
        j -= 4 * l * reach;
        reach += PROBE_FAR;
    }
    let j = j % (4 * l * reach);
    let (excursion, within) = (j / (2 * reach), j % (2 * reach));
    let way = if excursion % 2 == 0 { speed } else { -speed };
    u[((excursion / 2) % l) as usize] = if within < reach { way } else { -way };
}

/// Lost before the first good measurement: nothing to hold on to (u, y_m, e zero; φ_m 0).
fn blind_step(c: &mut ControlStep, l: usize) {
    for v in [&mut c.u, &mut c.ym, &mut c.e] {
        if v.len() != l {
            *v = DVector::zeros(l);
        }
        v.fill(0.0);
    }
    c.e_norm = 0.0;
    c.phi_m = Some(0.0);
    c.q = 0;
    c.k = 0;
    c.rho = 0.0;
    c.eta_bar = 0.0;
    c.switch = None;
    c.reset = None;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn smc() -> crate::control::SmcMonitor {
        crate::control::paper_smc()
    }

    /// Bad input changes nothing and names the argument; a good step after it is the step a
    /// servo without the bad calls takes.
    #[test]
    fn bad_input_is_refused_and_changes_nothing() {
        let mut a = Servo::new(smc(), LossPolicy::default(), 1.0 / 30.0);
        let mut b = Servo::new(smc(), LossPolicy::default(), 1.0 / 30.0);
        a.step(0.1, Some(&[330.0, 275.0])).unwrap();
        b.step(0.1, Some(&[330.0, 275.0])).unwrap();
        for (t, y, what) in [
            (f64::NAN, Some(&[1.0, 2.0][..]), "t: must be finite"),
            (0.05, Some(&[1.0, 2.0][..]), "t: went backwards"),
            (0.2, Some(&[1.0][..]), "y: expected 2 values"),
            (0.2, Some(&[1.0, f64::INFINITY][..]), "y: must be finite"),
        ] {
            let e = a.step(t, y).unwrap_err();
            assert!(matches!(e, Error::Input(_)) && e.to_string().starts_with(what), "{e}");
        }
        let (sa, sb) =
            (a.step(0.2, Some(&[331.0, 276.0])).unwrap().clone(), b.step(0.2, Some(&[331.0, 276.0])).unwrap());
        assert_eq!(&sa, sb);
    }

    /// The statuses of a loss: hold at its first sample, coast from the second for `coast` s
    /// on the mean of the last window's commands, hold after; resume at the re-acquisition
    /// after a loss longer than `resume_after`, not after a one-sample loss.
    #[test]
    fn a_loss_holds_coasts_holds_then_resumes() {
        let period = 1.0 / 30.0;
        let policy = LossPolicy { coast: 0.51, ..LossPolicy::default() };
        let mut s = Servo::new(smc(), policy, period);
        let y = |n: u64| [330.0 + n as f64 * 0.1, 275.0];
        let mut window = Vec::new();
        for n in 0..60 {
            let st = s.step(n as f64 * period, Some(&y(n))).unwrap();
            assert_eq!(st.status, ServoStatus::Tracking);
            window.push((n as f64 * period, st.control.u.clone()));
        }
        // The mean of the commands within coast_window of the last measured sample.
        let last = 59.0 * period;
        let inside: Vec<&DVector<f64>> = window.iter().filter(|(t, _)| *t >= last - 0.3).map(|(_, u)| u).collect();
        let mean = inside.iter().fold(DVector::zeros(2), |a, u| a + *u) / inside.len() as f64;
        let mut statuses = Vec::new();
        for n in 60..90 {
            let st = s.step(n as f64 * period, None).unwrap();
            if st.status == ServoStatus::Coasting {
                assert_eq!(st.control.u, mean);
            } else {
                assert_eq!(st.control.u, DVector::zeros(2));
            }
            assert!(st.control.switch.is_none());
            statuses.push(st.status);
        }
        assert_eq!(statuses[0], ServoStatus::Holding);
        let coasting = statuses.iter().filter(|s| **s == ServoStatus::Coasting).count();
        // From the second lost sample while t − t_loss < coast: t − t_loss = T … 15 T = 0.5 s.
        assert_eq!(coasting, 15, "{statuses:?}");
        assert_eq!(*statuses.last().unwrap(), ServoStatus::Holding);
        let st = s.step(90.0 * period, Some(&y(90))).unwrap();
        assert!(st.resumed && st.status == ServoStatus::Tracking);
        // A single lost sample is a one-off: no resume after it.
        s.step(91.0 * period, None).unwrap();
        assert!(!s.step(92.0 * period, Some(&y(92))).unwrap().resumed);
    }

    /// `resumes_if_measured` says before each step whether a measurement there resumes: over
    /// losses of every length from 1 to 20 samples, with brief re-acquisitions between some.
    #[test]
    fn resumes_if_measured_predicts_the_resume() {
        let period = 1.0 / 30.0;
        let mut s = Servo::new(smc(), LossPolicy::default(), period);
        let mut rng = crate::rng::Rng::new(5, 0);
        let (mut n, mut resumes) = (0u64, 0);
        for _ in 0..60 {
            let (lost, seen) = ((rng.uniform() * 20.0) as u64 + 1, (rng.uniform() * 12.0) as u64 + 1);
            for k in 0..lost + seen {
                let predicted = s.resumes_if_measured();
                let measured = k >= lost;
                let y = [330.0 + n as f64 * 0.01, 275.0];
                let st = s.step(n as f64 * period, measured.then_some(&y[..])).unwrap();
                if measured {
                    assert_eq!(st.resumed, predicted, "sample {n}");
                    resumes += st.resumed as u32;
                }
                n += 1;
            }
        }
        assert!(resumes > 10, "only {resumes} resumes");
    }

    /// Before the first measurement: waiting (u = 0, nothing started), probing among
    /// look-alikes (back and forth along each axis in turn).
    #[test]
    fn before_the_first_measurement_it_waits_or_probes() {
        let mut s = Servo::new(smc(), LossPolicy::default(), 1.0 / 30.0);
        let st = s.step(0.0, None).unwrap();
        assert_eq!((st.status, st.started), (ServoStatus::Waiting, false));
        assert_eq!(st.control.u, DVector::zeros(2));
        let m = Measurement { ambiguous: true, ..Measurement::new(None, TrackStatus::Lost) };
        let us: Vec<DVector<f64>> =
            (1..=20).map(|n| s.step_measurement(n as f64 / 30.0, &m).unwrap().control.u.clone()).collect();
        assert_eq!(us[0], DVector::from_row_slice(&[60.0, 0.0]));
        assert_eq!(us[5], DVector::from_row_slice(&[-60.0, 0.0]));
        assert_eq!(us[10], DVector::from_row_slice(&[0.0, 60.0]));
        assert_eq!(us.iter().fold(DVector::zeros(2), |a, u| a + u), DVector::zeros(2));
    }

    /// A long stretch of probing (a target at rest in a merge) reaches farther, both ways along
    /// each axis, up to three times `PROBE_FAR` samples out, and always comes back: wherever the
    /// stretch starts in the run and whatever came before it, the arm's displacement (the sum of
    /// the commands) is never beyond that reach, is back at zero after each excursion, and has
    /// been as far as that reach in each of the four directions. A stretch that ends and starts
    /// again probes near first.
    #[test]
    fn a_long_probe_reaches_out_both_ways_and_comes_back() {
        let m = Measurement { ambiguous: true, ..Measurement::new(None, TrackStatus::Lost) };
        let period = 1.0 / 30.0;
        for before in [0usize, 3, 17, 26] {
            let mut s = Servo::new(smc(), LossPolicy::default(), period);
            let mut t = 0.0;
            // Some probed samples, then a measured one: the stretch that follows starts anew.
            for _ in 0..before {
                t += period;
                s.step_measurement(t, &m).unwrap();
            }
            t += period;
            s.step(t, Some(&[330.0, 275.0])).unwrap();
            let (mut at, mut lo, mut hi) = ([0.0f64; 2], [0.0f64; 2], [0.0f64; 2]);
            let (mut first_far, mut home) = (None, 0u64);
            for k in 0..1200u64 {
                t += period;
                let u = s.step_measurement(t, &m).unwrap().control.u.clone();
                assert_eq!(u.iter().filter(|v| **v != 0.0).count(), 1, "before {before}, sample {k}: {u}");
                for a in 0..2 {
                    at[a] += u[a] / 60.0;
                    lo[a] = lo[a].min(at[a]);
                    hi[a] = hi[a].max(at[a]);
                    assert!(at[a].abs() <= (3 * PROBE_FAR) as f64 + 1e-9, "before {before}, sample {k}: {at:?}");
                }
                if at == [0.0, 0.0] {
                    home = k;
                }
                assert!(k - home <= 2 * 3 * PROBE_FAR, "before {before}, sample {k}: away since sample {home}");
                if k < PROBE_SHORT {
                    assert!(at.iter().all(|v| (0.0..=5.0).contains(v)), "before {before}, sample {k}: near, {at:?}");
                } else if at.iter().any(|v| v.abs() > 5.0) {
                    first_far.get_or_insert(k);
                }
            }
            let first_far = first_far.expect("never reached farther");
            assert_eq!(first_far, PROBE_SHORT + 5, "before {before}: farther from sample {first_far}");
            let reach = (3 * PROBE_FAR) as f64;
            assert_eq!((lo, hi), ([-reach, -reach], [reach, reach]), "before {before}");
        }
    }

    /// ẏ = K_p u with K_p the paper's image Jacobian mirrored (det < 0): no S_q of the paper's
    /// four works, the monitor never settles, and the servo counts its cycles; at the same
    /// angle unmirrored it settles within one.
    #[test]
    fn a_mirrored_plant_is_reported_unsettled() {
        for deg in [-150.0f64, -60.0, 0.0, 45.0, 90.0, 170.0] {
            for mirrored in [false, true] {
                let (s, c) = deg.to_radians().sin_cos();
                let mut kp = nalgebra::Matrix2::new(0.71 * c, -0.71 * s, 0.61 * s, 0.61 * c);
                if mirrored {
                    kp.set_row(1, &(-kp.row(1)));
                }
                let period = 1.0 / 30.0;
                let mut servo = Servo::new(smc(), LossPolicy::default(), period);
                let (mut y, mut pending) = (nalgebra::Vector2::new(330.0, 275.0), nalgebra::Vector2::zeros());
                let mut worst = 0;
                for n in 0..1200 {
                    let st = servo.step(n as f64 * period, Some(y.as_slice())).unwrap();
                    worst = worst.max(st.unsettled_cycles);
                    // One sample of latency, then ẏ = K_p u over the period.
                    let u = nalgebra::Vector2::new(st.control.u[0], st.control.u[1]);
                    y += kp * pending * period;
                    pending = u;
                }
                match mirrored {
                    false => assert!(worst <= 1, "{deg}°: {worst} unsettled cycles without a mirror"),
                    true => assert!(worst >= 2, "{deg}° mirrored: only {worst} unsettled cycles"),
                }
            }
        }
    }
}
