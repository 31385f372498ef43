//! The closed loop, one iteration per sample (camera frame): the plant is observed → the
//! [`Sensor`] measures → the [`Controller`] computes u → the plant is integrated to the next
//! sample. Samples are at t_n = n/fps; the command computed from sample n acts from t_n + L
//! until the next command acts; between command changes the plant is integrated with the
//! fixed-step [`Rk4`] at the inner step. One loop for every plant: the visual servo is the
//! [`VisualServo`](crate::plant::VisualServo) plant with a sensor (ideal here, rendered in
//! smc-servo), the normal-form plants the same with the ideal sensor. Deterministic for a seed.
//!
//! Memory does not grow with the duration: the loop keeps the pending commands (at most
//! L·fps + 1), the switches, and the last 10 s of |e| for the residual ([`TailWindow`]).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::DVector;

use crate::Error;
use crate::control::{ControlStep, Controller, Switch};
use crate::integrate::Rk4;
use crate::plant::{Flags, JointRates, Observation, Plant};
use crate::rng::Rng;
pub use crate::servo::{LossPolicy, Measurement, Servo, ServoStatus, ServoStep, TrackStatus};

/// When samples are taken and commands act.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Sample (frame) rate, 1/s.
    pub fps: f64,
    /// Command latency L, s: the command computed from sample n acts from t_n + L.
    pub latency: f64,
    /// Fixed integration step between command changes, s (at most 1/fps).
    pub inner_step: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// Commands acting late by a random amount (None: always exactly L).
    pub jitter: Option<LatencyJitter>,
    /// Frames taken at uneven times (None: exactly n/fps).
    pub frame_jitter: Option<FrameJitter>,
    /// What the loop does while the target is lost.
    pub loss: LossPolicy,
}

/// Frame-time jitter: sample n, nominally at nT in [t0, t1), is taken at nT + δ, δ Gaussian of
/// σ cut to ±0.45 T (so samples keep their order), drawn from (seed, n).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameJitter {
    /// σ of δ, s.
    pub sigma: f64,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl FrameJitter {
    /// The time of sample `n` at period `period`, s.
    pub fn time(&self, n: u64, period: f64) -> f64 {
        let t = n as f64 * period;
        if t < self.t0 || t >= self.t1 || self.sigma <= 0.0 || n == 0 {
            return t;
        }
        let d = Rng::new(self.seed ^ crate::rng::mix(n), 0xf7a3).gaussian() * self.sigma;
        t + d.clamp(-0.45 * period, 0.45 * period)
    }
}

/// Extra command latency: a command computed at a sample t in [t0, t1) acts |δ| later, δ
/// Gaussian of σ, drawn from (seed, sample) so any driver draws the same. A command never acts
/// before the one computed before it (commands keep their order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyJitter {
    /// σ of δ, s.
    pub sigma: f64,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl LatencyJitter {
    /// The extra delay of the command computed at sample `n` (time t), s.
    pub fn delay(&self, n: u64, t: f64) -> f64 {
        if t < self.t0 || t >= self.t1 || self.sigma <= 0.0 {
            return 0.0;
        }
        (Rng::new(self.seed ^ crate::rng::mix(n), 0x1a7e).gaussian() * self.sigma).abs()
    }
}

impl Timing {
    /// The sample period T = 1/fps, s.
    pub fn period(&self) -> f64 {
        1.0 / self.fps
    }

    /// Samples at t = 0, T, … ≤ duration.
    pub fn frames(&self) -> u64 {
        (self.duration * self.fps + 1e-9).floor() as u64 + 1
    }

    /// When sample `n` is taken: n T, or with frame jitter its jittered time.
    pub fn sample_time(&self, n: u64) -> f64 {
        match self.frame_jitter {
            Some(j) => j.time(n, self.period()),
            None => n as f64 * self.period(),
        }
    }

    /// Where the period from sample `n` at `t` (its [`Timing::sample_time`]) ends: t + T
    /// exactly without frame jitter, else the next sample's jittered time.
    pub fn period_end(&self, n: u64, t: f64) -> f64 {
        match self.frame_jitter {
            Some(_) => self.sample_time(n + 1),
            None => t + self.period(),
        }
    }
}

/// The commands on their way to the plant: each acts from its activation time (the sample's
/// time + the latency L, + a jitter's delay, never before the one queued before it) until the
/// next one does. The latency's bookkeeping of [`ClosedLoop`] and of [`crate::rig::run_rig`]:
/// the same pieces of constant command for a plant integrated here and for a rig's own.
#[derive(Debug, Clone)]
pub struct CommandQueue {
    pending: VecDeque<(f64, DVector<f64>)>,
    u_now: DVector<f64>,
}

impl CommandQueue {
    /// No command yet: u = 0 (of dimension l) until the first acts.
    pub fn new(l: usize) -> Self {
        CommandQueue { pending: VecDeque::new(), u_now: DVector::zeros(l) }
    }

    /// Queue `u`, computed at sample `n` (time `t0`), to act after `timing`'s latency.
    pub fn push(&mut self, timing: &Timing, n: u64, t0: f64, u: DVector<f64>) {
        let jitter = timing.jitter.map_or(0.0, |j| j.delay(n, t0));
        // (Never before the command queued before it.)
        let ta =
            self.pending.back().map_or(t0 + timing.latency + jitter, |(tb, _)| tb.max(t0 + timing.latency + jitter));
        self.pending.push_back((ta, u));
    }

    /// The command acting now.
    pub fn acting(&self) -> &DVector<f64> {
        &self.u_now
    }

    /// Hand each piece of [t0, t1) over which one command acts to `f(start, end, u)`, in order,
    /// taking in the commands that activate on the way.
    pub fn pieces<E>(
        &mut self,
        t0: f64,
        t1: f64,
        mut f: impl FnMut(f64, f64, &DVector<f64>) -> Result<(), E>,
    ) -> Result<(), E> {
        const EPS: f64 = 1e-12;
        let mut t = t0;
        while t < t1 - EPS {
            while self.pending.front().is_some_and(|(ta, _)| *ta <= t + EPS) {
                if let Some((_, u)) = self.pending.pop_front() {
                    self.u_now = u;
                }
            }
            let seg_end = self.pending.front().map_or(t1, |(ta, _)| ta.min(t1));
            f(t, seg_end, &self.u_now)?;
            t = seg_end;
        }
        Ok(())
    }
}

/// The world at one sample, as the sensor may look at it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// Sample (frame) index.
    pub frame: u64,
    /// The plant's state (for the visual servo: θ).
    pub state: DVector<f64>,
    /// The true output and what else the plant shows (the camera's view).
    pub truth: Observation,
}

/// Produces the measured output y at a sample.
pub trait Sensor {
    /// "ideal", "rendered", … (goes into the summary).
    fn name(&self) -> &str;
    /// Measure y at this sample.
    fn measure(&mut self, sample: &Sample) -> Result<Measurement, Error>;
    /// Whether the sensor can use a look-ahead: the next sample before this one is measured
    /// ([`Sensor::measure_ahead`]). The loop computes it only for sensors that say so.
    fn looks_ahead(&self) -> bool {
        false
    }
    /// Measure y at `sample`, told what the next sample will probably be (`next`, from
    /// [`Stepper::peek_next`]) so that work on it may start now. The measurement must be the
    /// one [`Sensor::measure`] gives: `next` is a hint, to be checked against the real sample.
    fn measure_ahead(&mut self, sample: &Sample, next: Option<&Sample>) -> Result<Measurement, Error> {
        let _ = next;
        self.measure(sample)
    }
}

/// The true output plus independent Gaussian noise of σ per component (px for the visual
/// servo), from the seed's stream 1.
#[derive(Debug, Clone)]
pub struct IdealSensor {
    sigma: f64,
    rng: Rng,
}

impl IdealSensor {
    /// Noise of σ from the stream of `seed`.
    pub fn new(sigma: f64, seed: u64) -> Self {
        IdealSensor { sigma, rng: Rng::new(seed, 1) }
    }
}

impl Sensor for IdealSensor {
    fn name(&self) -> &str {
        "ideal"
    }
    fn measure(&mut self, sample: &Sample) -> Result<Measurement, Error> {
        let mut y = sample.truth.y.clone();
        if self.sigma > 0.0 {
            y.iter_mut().for_each(|v| *v += self.rng.gaussian() * self.sigma);
        }
        Ok(Measurement::new(Some(y), TrackStatus::Ideal))
    }
}

/// One sample of the loop, as observers see it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// The world at this sample.
    pub sample: Sample,
    /// What the sensor reported (y is None when the target was lost).
    pub measurement: Measurement,
    /// What the controller computed.
    pub control: ControlStep,
    /// What limited the input during the integration that followed this sample.
    pub flags: Flags,
    /// An arm with a servo or joint limits: the joint rates asked for (under this sample's
    /// command) and those the joints have (None: the paper's kinematic arm, or no arm).
    pub joints: Option<JointRates>,
}

/// Receives every sample as the loop runs (log writer, progress, checks).
pub trait Observer {
    /// Called once per sample, in order.
    fn frame(&mut self, rec: &FrameRecord) -> Result<(), Error>;
}

impl<F: FnMut(&FrameRecord) -> Result<(), Error>> Observer for F {
    fn frame(&mut self, rec: &FrameRecord) -> Result<(), Error> {
        self(rec)
    }
}

/// Length of the window of the residual figures, s.
pub const RESIDUAL_WINDOW_S: f64 = 10.0;

/// RMS and largest |e| over the last [`RESIDUAL_WINDOW_S`] of a run: the one residual type of
/// every report (summaries write it as `rms_last_10s`, `max_last_10s`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Residual {
    /// RMS of |e|.
    #[serde(rename = "rms_last_10s")]
    pub rms: f64,
    /// Largest |e|.
    #[serde(rename = "max_last_10s")]
    pub max: f64,
}

/// The last `window` seconds of (t, value), in a ring whose size is fixed by the sample rate,
/// not by the duration.
#[derive(Debug, Clone, PartialEq)]
pub struct TailWindow {
    window: f64,
    ring: VecDeque<(f64, f64)>,
    cap: usize,
}

impl TailWindow {
    /// Room for every sample of `window` seconds at `fps` (and no more than `frames`).
    pub fn new(window: f64, fps: f64, frames: u64) -> Self {
        let cap = ((window * fps).ceil() as u64 + 2).min(frames.max(1)) as usize;
        TailWindow { window, ring: VecDeque::with_capacity(cap), cap }
    }

    /// Add the value at time t (t non-decreasing).
    pub fn push(&mut self, t: f64, v: f64) {
        if self.ring.len() == self.cap {
            self.ring.pop_front();
        }
        self.ring.push_back((t, v));
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    /// RMS and max of the values with t ≥ t_last − window (zeros when empty).
    pub fn residual(&self) -> Residual {
        let Some(&(t_end, _)) = self.ring.back() else { return Residual::default() };
        let (mut sq, mut n, mut max) = (0.0, 0usize, 0.0f64);
        for &(_, v) in self.ring.iter().filter(|(t, _)| *t >= t_end - self.window) {
            sq += v * v;
            n += 1;
            max = max.max(v);
        }
        Residual { rms: (sq / n.max(1) as f64).sqrt(), max }
    }
}

/// What a run produced, beyond the per-sample records.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// Samples run.
    pub frames: u64,
    /// Every switch of the pre-compensator.
    pub switches: Vec<Switch>,
    /// Index of the pre-compensator at the end.
    pub final_q: usize,
    /// Stopped by the stop flag before the end.
    pub interrupted: bool,
    /// Samples in which the joint-speed limit was hit.
    pub saturated_frames: u64,
    /// Samples in which damped least squares was used.
    pub damped_frames: u64,
    /// Samples whose frame came but gave no measurement (the target lost).
    pub lost_frames: u64,
    /// Samples whose frame never came (a dropped frame).
    pub dropped_frames: u64,
    /// |e| over the last 10 s.
    pub tail: TailWindow,
    /// The true error |y_true − y_m| (no sensor noise, no tracker) over the last 10 s.
    pub true_tail: TailWindow,
    /// The largest |e| / φ_m over the samples with a measurement (None for a controller without
    /// a monitoring function): below 1 wherever (16) holds.
    pub max_e_over_phi: Option<f64>,
    /// Lost samples at which the loop coasted ([`LossPolicy`]).
    pub coast_frames: u64,
    /// When the controller resumed after a loss ([`Controller::resume`]), s.
    pub resumes: Vec<f64>,
    /// Every reset of the controller's estimate: (time, why).
    pub estimator_resets: Vec<(f64, &'static str)>,
    /// Samples before the first acquisition at which the loop probed to tell the target from
    /// look-alikes ([`Measurement::ambiguous`]).
    pub probe_frames: u64,
    /// Tracked samples (not ideal ones) whose measurement is more than [`IDENTITY_PX`] off the
    /// true output: the tracker measured something else (a look-alike, a merge).
    pub identity_errors: u64,
    /// An arm with a servo or joint limits ([`crate::plant::Joints`]): its counts (None: the
    /// paper's kinematic arm, or no arm).
    pub joints: Option<JointCounts>,
    /// What [`RunResult::chatter`] is computed from.
    pub chatter_track: ChatterTrack,
    /// The most whole cycles the monitor made through its pre-compensators without settling
    /// ([`ServoStep::unsettled_cycles`]): 2 or more, no S_q worked ([`RunResult::settled`]).
    pub unsettled_cycles: u32,
    /// Lost samples by the sensor's reason ([`Measurement::reason`]; "unknown" without one), in
    /// the order first met.
    pub lost_reasons: Vec<(&'static str, u64)>,
    /// The longest run of samples without a measurement (lost or dropped) after the first
    /// measurement, s (its samples × T).
    pub longest_loss_s: f64,
    /// The samples without a measurement at the end of the run, in a row (0: the last one was
    /// measured).
    pub lost_at_end: u64,
    /// The sample period T, s.
    pub period: f64,
    /// The loss policy's longest coasting, s.
    pub coast: f64,
}

/// The chattering's windows: of u, per sample `|u[k] − 2u[k−1] + u[k−2]| / √6` (the second
/// difference, blind to a smooth u, σ for white noise of σ), and of the joints' acceleration,
/// `|ω[k] − ω[k−1]| / T` rad/s² (only where the joint rates are known: an arm with a servo or
/// limits), over the last 10 s.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatterTrack {
    u: TailWindow,
    accel: TailWindow,
    /// The last two commands (reused, not reallocated each sample) and how many were seen,
    /// and the last joint rates and their time.
    last_u: [DVector<f64>; 2],
    seen_u: usize,
    last_qdot: Option<(f64, [f64; 2])>,
}

/// How much a run chattered over its last 10 s ([`RunResult::chatter`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Chatter {
    /// RMS of u's high-frequency part (its second difference / √6), u's units (mm/s).
    pub u_rms: f64,
    /// RMS of the joints' acceleration, rad/s² (None: the joint rates are not known).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_accel_rms: Option<f64>,
}

/// What an arm's joints did over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct JointCounts {
    /// Samples at which a joint stood at a limit, or after which one was stopped there.
    pub at_limit_frames: u64,
    /// Samples after which the servo's limit held a joint back (its acceleration limit, or a
    /// dynamic servo's torque limit).
    pub accel_limited_frames: u64,
    /// The time of the last sample at a limit, s (None: never).
    pub last_at_limit_s: Option<f64>,
}

/// How far (px) a tracked measurement may be from the true centroid before it counts as an
/// identity error: the tracker's own error is about 0.02 px RMS.
pub const IDENTITY_PX: f64 = 1.0;

/// A run whose error over the last 10 s is above this is degraded, px (the paper's run: 1.5).
pub const HEALTH_PX: f64 = 5.0;

/// ... and above this failed: the error never came back, px.
pub const HEALTH_FAILED_PX: f64 = 20.0;

/// How a run went ([`RunResult::health`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum HealthStatus {
    /// Nothing to report.
    Ok,
    /// It tracked, with a caveat: an error above [`HEALTH_PX`], a loss longer than coasting, a
    /// look-alike measured, a reset estimate, a blocked joint.
    Degraded,
    /// It did not do its job: never measured the target, an error above
    /// [`HEALTH_FAILED_PX`], a monitor that never settled, the target lost at the end.
    Failed,
}

impl HealthStatus {
    /// "ok", "degraded", "failed".
    pub fn as_str(&self) -> &'static str {
        match self {
            HealthStatus::Ok => "ok",
            HealthStatus::Degraded => "degraded",
            HealthStatus::Failed => "failed",
        }
    }
}

/// A run's health: its status and why (the failures' reasons first).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Health {
    /// ok, degraded or failed.
    pub status: HealthStatus,
    /// What made it so, one sentence each.
    pub reasons: Vec<String>,
}

impl RunResult {
    /// A run of `timing` before its first sample.
    pub fn empty(timing: &Timing) -> Self {
        let frames = timing.frames();
        RunResult {
            frames: 0,
            switches: Vec::new(),
            final_q: 0,
            interrupted: false,
            saturated_frames: 0,
            damped_frames: 0,
            lost_frames: 0,
            dropped_frames: 0,
            tail: TailWindow::new(RESIDUAL_WINDOW_S, timing.fps, frames),
            true_tail: TailWindow::new(RESIDUAL_WINDOW_S, timing.fps, frames),
            max_e_over_phi: None,
            coast_frames: 0,
            resumes: Vec::new(),
            estimator_resets: Vec::new(),
            identity_errors: 0,
            probe_frames: 0,
            joints: None,
            chatter_track: ChatterTrack {
                u: TailWindow::new(RESIDUAL_WINDOW_S, timing.fps, frames),
                accel: TailWindow::new(RESIDUAL_WINDOW_S, timing.fps, frames),
                last_u: [DVector::zeros(0), DVector::zeros(0)],
                seen_u: 0,
                last_qdot: None,
            },
            unsettled_cycles: 0,
            lost_reasons: Vec::new(),
            longest_loss_s: 0.0,
            lost_at_end: 0,
            period: timing.period(),
            coast: timing.loss.coast,
        }
    }

    /// Take in one sample: its time, the true output when it is known (None: a rig that
    /// cannot know it; then no true error or identity check), what was measured, what the
    /// servo did, what limited the input after it and the joints' rates. The one bookkeeping of
    /// every loop ([`Stepper`], [`crate::rig::run_rig`]).
    pub fn record(
        &mut self,
        t: f64,
        truth: Option<&DVector<f64>>,
        measurement: &Measurement,
        step: &ServoStep,
        flags: Flags,
        joints: Option<&JointRates>,
    ) {
        let control = &step.control;
        if step.resumed {
            self.resumes.push(t);
        }
        match step.status {
            ServoStatus::Coasting => self.coast_frames += 1,
            ServoStatus::Probing => self.probe_frames += 1,
            _ => {}
        }
        if let Some(why) = control.reset {
            self.estimator_resets.push((t, why));
        }
        match &measurement.y {
            Some(y) => {
                if let Some(truth) = truth {
                    let tracked = matches!(measurement.status, TrackStatus::Acquired | TrackStatus::Ok);
                    let off = y.iter().zip(truth.iter()).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                    self.identity_errors += (tracked && off > IDENTITY_PX) as u64;
                }
            }
            None if measurement.status == TrackStatus::Dropped => self.dropped_frames += 1,
            None => {
                self.lost_frames += 1;
                let why = measurement.reason.unwrap_or("unknown");
                match self.lost_reasons.iter_mut().find(|(r, _)| *r == why) {
                    Some((_, n)) => *n += 1,
                    None => self.lost_reasons.push((why, 1)),
                }
            }
        }
        match (&measurement.y, step.started) {
            (Some(_), _) => self.lost_at_end = 0,
            (None, true) => {
                self.lost_at_end += 1;
                self.longest_loss_s = self.longest_loss_s.max(self.lost_at_end as f64 * self.period);
            }
            (None, false) => {}
        }
        if let Some(sw) = control.switch {
            self.switches.push(sw);
        }
        self.saturated_frames += flags.saturated as u64;
        self.damped_frames += flags.damped as u64;
        self.final_q = control.q;
        self.tail.push(t, control.e_norm);
        if let Some(j) = joints {
            let c = self.joints.get_or_insert_with(JointCounts::default);
            if j.at_limit || flags.at_limit {
                c.at_limit_frames += 1;
                c.last_at_limit_s = Some(t);
            }
            c.accel_limited_frames += flags.accel_limited as u64;
        }
        self.chatter_track.sample(t, &control.u, joints);
        // (16) is the monitor's at the samples it judges: those with a measurement (while the
        // target is lost |e| is the last y's against a moving y_m, and nothing is decided).
        if let Some(phi) = control.phi_m.filter(|p| *p > 0.0 && measurement.y.is_some()) {
            let r = control.e_norm / phi;
            self.max_e_over_phi = Some(self.max_e_over_phi.map_or(r, |m| m.max(r)));
        }
        // Before the reference model has started there is no y_m to be off from: those samples
        // are left out of the true error's window rather than counted as 0 (a run that never
        // measured the target has no true error at all, not a perfect one).
        if let (true, Some(truth)) = (step.started, truth) {
            self.true_tail.push(t, (truth - &control.ym).norm());
        }
        self.unsettled_cycles = self.unsettled_cycles.max(step.unsettled_cycles);
        self.frames += 1;
    }

    /// The run's health ([`Health`]): what went wrong, if anything, judged from this result
    /// alone — the true error where the truth is known (else the measured one), the monitor,
    /// the losses (beyond the loss policy's coasting a loss holds still), the tracker's
    /// identity, the estimate, the joints.
    pub fn health(&self) -> Health {
        let end = self.frames.saturating_sub(1) as f64 * self.period;
        let coast = self.coast;
        let (mut failed, mut degraded) = (Vec::new(), Vec::new());
        // (A rig that does not know the truth is judged on the error it measured.)
        let (rms, what) = match self.true_tail.is_empty() {
            false => (self.true_residual().rms, "true"),
            true => (self.residual().rms, "measured"),
        };
        if self.frames <= self.lost_frames + self.dropped_frames {
            failed.push("the target was never measured".to_string());
        } else if rms > HEALTH_FAILED_PX {
            failed.push(format!(
                "the {what} error over the last 10 s is {rms:.1} px (> {HEALTH_FAILED_PX} px: it never came back)"
            ));
        } else if rms > HEALTH_PX {
            degraded.push(format!("the {what} error over the last 10 s is {rms:.2} px (> {HEALTH_PX} px)"));
        }
        if !self.settled() {
            failed.push(format!(
                "the monitor never settled ({} whole cycles through its pre-compensators)",
                self.unsettled_cycles
            ));
        }
        let lost_end = self.lost_at_end as f64 * self.period;
        if lost_end >= RESIDUAL_WINDOW_S / 2.0 {
            failed.push(format!("the target was lost for the last {lost_end:.1} s"));
        } else if self.longest_loss_s > coast + 1e-9 {
            degraded.push(format!(
                "the target was lost for {:.1} s at a stretch (longer than the {coast} s of coasting)",
                self.longest_loss_s
            ));
        }
        if self.identity_errors > 0 {
            degraded.push(format!(
                "{} frames measured more than {IDENTITY_PX} px off the target (a look-alike or a merge taken for it)",
                self.identity_errors
            ));
        }
        if self.recovered(end) == Some(false) {
            degraded.push("the controller's estimate was reset in the last 10 s".to_string());
        }
        if let Some(t) = self.joints.and_then(|j| j.last_at_limit_s).filter(|t| end - t < RESIDUAL_WINDOW_S) {
            degraded.push(format!("a joint stood at its limit at {t:.1} s, in the last 10 s"));
        }
        let status = match (failed.is_empty(), degraded.is_empty()) {
            (false, _) => HealthStatus::Failed,
            (true, false) => HealthStatus::Degraded,
            (true, true) => HealthStatus::Ok,
        };
        Health { status, reasons: failed.into_iter().chain(degraded).collect() }
    }

    /// Whether the monitor settled: it never went through its pre-compensators twice in a row
    /// without a working one (false: no S_q worked — a mirrored image, det K_p < 0, for the
    /// paper's 𝒬; see [`crate::servo`]).
    pub fn settled(&self) -> bool {
        self.unsettled_cycles < 2
    }

    /// Whether every reset of the estimate was followed by a whole residual window
    /// ([`RESIDUAL_WINDOW_S`]) without another, so that the residual figures are the recovered
    /// controller's (None: no reset). `end` is the run's last sample time.
    pub fn recovered(&self, end: f64) -> Option<bool> {
        let (t, _) = self.estimator_resets.last()?;
        Some(end - t >= RESIDUAL_WINDOW_S)
    }
}

impl RunResult {
    /// RMS and largest |e| (the measured error the controller saw) over the last 10 s.
    pub fn residual(&self) -> Residual {
        self.tail.residual()
    }

    /// RMS and largest true error |y_true − y_m| over the last 10 s: for the visual servo the
    /// analytic centroid K_p x + y₀ against the reference, what a run is judged by — over the
    /// samples since the target was first measured (the reference starts there). NaN, both,
    /// when it never was: no reference, nothing to judge (a sweep counts the run a failure,
    /// `summary.json` writes null).
    pub fn true_residual(&self) -> Residual {
        match self.true_tail.is_empty() {
            true => Residual { rms: f64::NAN, max: f64::NAN },
            false => self.true_tail.residual(),
        }
    }

    /// The chattering over the last 10 s: of u, and of the joints where their rates are known.
    pub fn chatter(&self) -> Chatter {
        let c = &self.chatter_track;
        Chatter { u_rms: c.u.residual().rms, joint_accel_rms: c.last_qdot.map(|_| c.accel.residual().rms) }
    }
}

impl ChatterTrack {
    /// Take in a sample's command and joint rates (for [`RunResult::chatter`]).
    fn sample(&mut self, t: f64, u: &DVector<f64>, joints: Option<&JointRates>) {
        let [u1, u2] = &mut self.last_u;
        if u1.len() != u.len() {
            // (The first sample, or a command of another size: start again.)
            (*u1, *u2, self.seen_u) = (DVector::zeros(u.len()), DVector::zeros(u.len()), 0);
        }
        if self.seen_u >= 2 {
            let d2 = (0..u.len()).map(|i| (u[i] - 2.0 * u1[i] + u2[i]).powi(2)).sum::<f64>().sqrt();
            self.u.push(t, d2 / 6f64.sqrt());
        }
        std::mem::swap(u1, u2);
        u1.copy_from(u);
        self.seen_u += 1;
        if let Some(j) = joints {
            if let Some((t0, w0)) = self.last_qdot
                && t > t0
            {
                let a = (j.actual[0] - w0[0]).hypot(j.actual[1] - w0[1]) / (t - t0);
                self.accel.push(t, a);
            }
            self.last_qdot = Some((t, j.actual));
        }
    }
}

/// The loop's state between samples: the plant's state, the pending commands and the switch
/// times. [`run`] drives it; it is public so that callers who step runs themselves (in lock
/// step, or from an agent's actions) use the same timing and integration.
#[derive(Debug, Clone)]
pub struct ClosedLoop<P: Plant> {
    plant: P,
    timing: Timing,
    x: DVector<f64>,
    commands: CommandQueue,
    n: u64,
    switch_times: Vec<f64>,
    rk4: Rk4,
    /// The last [`ClosedLoop::peek_next`] and the switches it saw: the next [`ClosedLoop::sample`]
    /// is that very sample when it is at the same frame and state with no switch since (what
    /// the plant shows is a function of t, x and the switch times), so a camera's truth —
    /// through a lens a polygon of projections — is not computed twice a frame.
    peeked: Option<(Sample, usize)>,
}

impl std::fmt::Debug for dyn Plant + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Plant(l = {})", self.dim())
    }
}

impl<P: Plant> ClosedLoop<P> {
    /// The plant at its initial state, at sample 0. (`P` is a plant or a reference to one.)
    pub fn new(plant: P, timing: Timing) -> Self {
        let x = plant.initial_state();
        let n = x.len();
        let commands = CommandQueue::new(plant.dim());
        ClosedLoop { plant, timing, x, commands, n: 0, switch_times: Vec::new(), rk4: Rk4::new(n), peeked: None }
    }

    /// Index of the current sample.
    pub fn frame(&self) -> u64 {
        self.n
    }

    /// Time of the current sample, s.
    pub fn t(&self) -> f64 {
        self.timing.sample_time(self.n)
    }

    /// Whether every sample of the duration has been taken.
    pub fn done(&self) -> bool {
        self.n >= self.timing.frames()
    }

    /// The world at the current sample.
    pub fn sample(&self) -> Sample {
        if let Some((s, switches)) = &self.peeked
            && s.frame == self.n
            && *switches == self.switch_times.len()
            && s.state == self.x
        {
            return s.clone();
        }
        let t = self.t();
        Sample { t, frame: self.n, state: self.x.clone(), truth: self.plant.observe(t, &self.x, &self.switch_times) }
    }

    /// Record a switch of the controller (the plant's schedule may follow it).
    pub fn switched(&mut self, t: f64) {
        self.switch_times.push(t);
    }

    /// Queue the command u computed at the current sample (it acts from t + L) and integrate
    /// the plant to the next sample, holding each command from its activation time. Fails if
    /// the state leaves the finite numbers (a finite escape), so no NaN reaches the outputs.
    pub fn advance(&mut self, u: DVector<f64>) -> Result<Flags, Error> {
        let t0 = self.t();
        let t1 = self.timing.period_end(self.n, t0);
        self.commands.push(&self.timing, self.n, t0, u);
        let ClosedLoop { plant, timing, x, commands, rk4, .. } = self;
        let flags = integrate(&*plant, timing, x, commands, rk4, t0, t1);
        self.n += 1;
        if self.x.iter().any(|v| !v.is_finite()) {
            return Err(Error::Runtime(format!(
                "the plant's state left the finite numbers at t = {t1:.4} s (finite escape)"
            )));
        }
        Ok(flags)
    }

    /// The next sample as it will be whatever command the current sample produces — when that
    /// command cannot act before the next sample (latency L ≥ period T), so that a renderer
    /// may start on the next frame while this one is tracked. The integration is the one
    /// [`ClosedLoop::advance`] will make (a command activated at or after t₁ never enters
    /// it), but what the plant *shows* may still follow a switch made at this sample, so a
    /// user of the look-ahead compares it with the real next sample before trusting it.
    /// None when L < T, at the last sample, or when the state would not be finite.
    pub fn peek_next(&mut self) -> Option<Sample> {
        if self.timing.latency < self.timing.period() || self.n + 1 >= self.timing.frames() {
            return None;
        }
        let t0 = self.t();
        let t1 = self.timing.period_end(self.n, t0);
        let (mut x, mut commands, mut rk4) = (self.x.clone(), self.commands.clone(), self.rk4.clone());
        integrate(&self.plant, &self.timing, &mut x, &mut commands, &mut rk4, t0, t1);
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let t = self.timing.sample_time(self.n + 1);
        let truth = self.plant.observe(t, &x, &self.switch_times);
        let next = Sample { t, frame: self.n + 1, state: x, truth };
        self.peeked = Some((next.clone(), self.switch_times.len()));
        Some(next)
    }
}

/// The plant from t0 to t1 under the queued commands, each from its activation time (the step
/// size is chosen per piece between activations).
fn integrate<P: Plant + ?Sized>(
    plant: &P,
    timing: &Timing,
    x: &mut DVector<f64>,
    commands: &mut CommandQueue,
    rk4: &mut Rk4,
    t0: f64,
    t1: f64,
) -> Flags {
    const EPS: f64 = 1e-12;
    let mut flags = Flags::default();
    let _ = commands.pieces(t0, t1, |t, seg_end, u_now| {
        let steps = ((seg_end - t) / timing.inner_step - EPS).ceil().max(1.0) as usize;
        let h = (seg_end - t) / steps as f64;
        for i in 0..steps {
            rk4.step(t + i as f64 * h, h, x, |ts, xs, d| flags |= plant.derivative(ts, xs, u_now, d));
            flags.at_limit |= plant.constrain(x);
        }
        Ok::<(), ()>(())
    });
    flags
}

/// One run of the closed loop, taken a sample at a time: [`Stepper::sample`] gives the world at
/// the current sample, the caller measures it however it likes, and [`Stepper::complete`] turns
/// the measurement into a command (through the run's [`Servo`]: the controller and the
/// lost-target policy) and advances the plant. [`run`] is this with one sensor; a batched sweep
/// drives many steppers in lock step (their renders in one GPU submission), and since every run
/// goes through the same two calls, a run's results do not depend on how it was driven.
pub struct Stepper<P: Plant, C: Controller> {
    lp: ClosedLoop<P>,
    servo: Servo<C>,
    res: RunResult,
    failed: bool,
}

impl<P: Plant, C: Controller> Stepper<P, C> {
    /// A run of `plant` under `controller` at sample 0. Either may be owned or borrowed
    /// (`&PlantModel`, `&mut (dyn Controller + Send)` for steppers spread over threads, an
    /// owned pair for a stepper that outlives its caller's frame).
    pub fn new(timing: &Timing, plant: P, controller: C) -> Self {
        Stepper {
            lp: ClosedLoop::new(plant, *timing),
            servo: Servo::new(controller, timing.loss, timing.period()),
            res: RunResult::empty(timing),
            failed: false,
        }
    }

    /// Whether the run is over: every sample taken, or a step failed.
    pub fn done(&self) -> bool {
        self.failed || self.lp.done()
    }

    /// The world at the current sample, to be measured (None when the run is over).
    pub fn sample(&self) -> Option<Sample> {
        (!self.done()).then(|| self.lp.sample())
    }

    /// The servo's step on `measurement` of `sample` (the one [`Stepper::sample`] gave), the
    /// plant integrated to the next sample, and the record handed to `observer`. An error (a
    /// finite escape, the observer's) ends the run.
    pub fn complete(
        &mut self,
        sample: Sample,
        measurement: Measurement,
        observer: &mut dyn Observer,
    ) -> Result<(), Error> {
        let r = self.step(sample, measurement, observer);
        self.failed |= r.is_err();
        r
    }

    fn step(&mut self, sample: Sample, measurement: Measurement, observer: &mut dyn Observer) -> Result<(), Error> {
        let step = self.servo.step_measurement(sample.t, &measurement)?;
        if let Some(sw) = step.control.switch {
            self.lp.switched(sw.t);
        }
        let advanced = self.lp.advance(step.control.u.clone());
        let flags = advanced.as_ref().copied().unwrap_or_default();
        let joints = self.lp.plant.joint_rates(&sample.state, &step.control.u);
        self.res.record(sample.t, Some(&sample.truth.y), &measurement, step, flags, joints.as_ref());
        let control = step.control.clone();
        observer.frame(&FrameRecord { sample, measurement, control, flags, joints })?;
        advanced.map(|_| ())
    }

    /// The next sample, if it cannot depend on the command the current one will produce
    /// ([`ClosedLoop::peek_next`]).
    pub fn peek_next(&mut self) -> Option<Sample> {
        if self.done() { None } else { self.lp.peek_next() }
    }

    /// Mark the run as stopped early (the result says `interrupted`).
    pub fn interrupt(&mut self) {
        self.res.interrupted = true;
    }

    /// The servo: the controller and the lost-target policy.
    pub fn servo(&self) -> &Servo<C> {
        &self.servo
    }

    /// The controller.
    pub fn controller(&self) -> &C {
        self.servo.controller()
    }

    /// The controller, to change what it will do (an external policy's next action).
    pub fn controller_mut(&mut self) -> &mut C {
        self.servo.controller_mut()
    }

    /// What the run produced so far.
    pub fn result(&self) -> &RunResult {
        &self.res
    }

    /// What the run produced.
    pub fn finish(self) -> RunResult {
        self.res
    }
}

/// Run the closed loop for the timing's duration. `plant` may be a concrete plant (its
/// derivative then inlines into the integrator) or a `&dyn Plant`. `stop`, when set, ends the run cleanly after
/// the current sample (the result says `interrupted`). The lost-target policy is [`Servo`]'s.
pub fn run<P: Plant + ?Sized>(
    timing: &Timing,
    plant: &P,
    controller: &mut dyn Controller,
    sensor: &mut dyn Sensor,
    observer: &mut dyn Observer,
    stop: Option<&AtomicBool>,
) -> Result<RunResult, Error> {
    let mut st = Stepper::new(timing, plant, controller);
    while let Some(sample) = st.sample() {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            st.interrupt();
            break;
        }
        let next = if sensor.looks_ahead() { st.peek_next() } else { None };
        let measurement = sensor.measure_ahead(&sample, next.as_ref())?;
        st.complete(sample, measurement, observer)?;
    }
    Ok(st.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chattering figure is blind to a command that changes smoothly (a ramp: 0, a slow
    /// sine: ≈ 0), reads σ for white noise of σ per axis (√2 σ for the 2-vector's norm), and the
    /// joints' figure is |Δω| / T.
    #[test]
    fn chatter_sees_switching_not_smooth_motion() {
        let timing = Timing {
            fps: 100.0,
            latency: 0.0,
            inner_step: 0.01,
            duration: 20.0,
            jitter: None,
            frame_jitter: None,
            loss: LossPolicy::default(),
        };
        let track = |u: &dyn Fn(usize) -> [f64; 2]| {
            let mut r = RunResult::empty(&timing);
            for k in 0..2000 {
                let t = k as f64 / 100.0;
                let rates = JointRates { cmd: [0.0; 2], actual: [0.5 * t, 0.0], at_limit: false };
                r.chatter_track.sample(t, &DVector::from_row_slice(&u(k)), Some(&rates));
            }
            r.chatter()
        };
        let ramp = track(&|k| [3.0 * k as f64, -(k as f64)]);
        assert!(ramp.u_rms < 1e-9, "{ramp:?}");
        assert!((ramp.joint_accel_rms.unwrap() - 0.5).abs() < 1e-9, "{ramp:?}");
        let slow = track(&|k| [10.0 * (k as f64 / 100.0).sin(), 0.0]);
        assert!(slow.u_rms < 1e-3, "{slow:?}");
        let mut rng = crate::rng::Rng::new(3, 0);
        let noise: Vec<[f64; 2]> = (0..2000).map(|_| [2.0 * rng.gaussian(), 2.0 * rng.gaussian()]).collect();
        let white = track(&|k| noise[k]);
        assert!((white.u_rms - 2.0 * 2f64.sqrt()).abs() < 0.15, "{white:?}");
    }
    use crate::plant::NormalForm;
    use std::sync::Arc;

    /// ẏ = u (l = 1, no η).
    fn integrator() -> NormalForm {
        NormalForm {
            kp: nalgebra::DMatrix::identity(1, 1),
            eta0: DVector::zeros(0),
            y0: DVector::zeros(1),
            phi0: Arc::new(|_, _, _| DVector::zeros(0)),
            phi1: Arc::new(|_, _, _| DVector::zeros(1)),
        }
    }

    /// ẏ = u with u = 1 held from t = L: y(t) = max(0, t − L) exactly (the pending commands
    /// take over at their activation times, in the middle of a sample period).
    #[test]
    fn commands_act_after_the_latency() {
        let plant = integrator();
        let timing = Timing {
            fps: 10.0,
            latency: 0.035,
            inner_step: 0.01,
            duration: 1.0,
            jitter: None,
            frame_jitter: None,
            loss: LossPolicy::default(),
        };
        let mut lp = ClosedLoop::new(&plant, timing);
        while !lp.done() {
            let s = lp.sample();
            let want = (s.t - 0.035).max(0.0);
            assert!((s.truth.y[0] - want).abs() < 1e-12, "t = {}: y = {}", s.t, s.truth.y[0]);
            lp.advance(DVector::from_element(1, 1.0)).unwrap();
        }
        assert_eq!(lp.frame(), 11);
    }

    /// With L ≥ T the look-ahead is the next sample bit for bit, whatever command follows; with
    /// L < T there is none.
    #[test]
    fn peek_next_is_the_next_sample_when_the_latency_covers_a_period() {
        let plant = NormalForm {
            kp: nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 0.3, -0.2, 0.8]),
            eta0: DVector::from_element(1, 0.5),
            y0: DVector::from_row_slice(&[1.0, -2.0]),
            phi0: Arc::new(|eta, y, _| DVector::from_element(1, -eta[0] + 0.1 * y[0])),
            phi1: Arc::new(|eta, y, t: f64| DVector::from_row_slice(&[eta[0].sin(), (t * 3.0).cos() * y[1] * 0.1])),
        };
        for (latency, peeks) in [(0.035, true), (1.0 / 30.0, true), (0.1, true), (0.02, false)] {
            let timing = Timing {
                fps: 30.0,
                latency,
                inner_step: 0.004,
                duration: 2.0,
                jitter: None,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            let mut lp = ClosedLoop::new(&plant, timing);
            let mut k = 0.0;
            while !lp.done() {
                let peek = lp.peek_next();
                k += 1.0;
                lp.advance(DVector::from_row_slice(&[(k * 0.7_f64).sin() * 5.0, k.cos()])).unwrap();
                match (peek, lp.done()) {
                    (Some(p), false) => {
                        assert!(peeks, "L = {latency}: a look-ahead although the command acts before the next sample");
                        assert_eq!(p, lp.sample(), "L = {latency}, frame {}", lp.frame());
                    }
                    (None, false) => assert!(!peeks, "L = {latency}: no look-ahead at frame {}", lp.frame()),
                    (p, true) => assert!(p.is_none(), "a look-ahead past the last sample"),
                }
            }
        }
    }

    /// Jittered commands act later than L: with ẏ = u and u = 1 from the start, y(t) stays at
    /// or below the plain loop's max(0, t − L), and σ = 0 is the plain loop.
    #[test]
    fn latency_jitter_only_delays() {
        let plant = integrator();
        let jitter = |sigma| Some(LatencyJitter { sigma, t0: 0.0, t1: f64::INFINITY, seed: 3 });
        let run = |j: Option<LatencyJitter>| {
            let timing = Timing {
                fps: 10.0,
                latency: 0.035,
                inner_step: 0.01,
                duration: 3.0,
                jitter: j,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            let mut lp = ClosedLoop::new(&plant, timing);
            let mut ys = Vec::new();
            while !lp.done() {
                ys.push((lp.sample().t, lp.sample().truth.y[0]));
                lp.advance(DVector::from_element(1, 1.0)).unwrap();
            }
            ys
        };
        assert_eq!(run(None), run(jitter(0.0)));
        let (plain, late) = (run(None), run(jitter(0.05)));
        assert_ne!(plain, late);
        for ((t, y0), (_, y1)) in plain.iter().zip(&late) {
            assert!(*y1 <= y0 + 1e-12, "t = {t}: jittered {y1} ahead of plain {y0}");
        }
    }

    /// Jittered frame times keep their order and stay within ±0.45 T of n T; σ = 0 is n T.
    #[test]
    fn frame_jitter_keeps_frames_in_order() {
        let j = FrameJitter { sigma: 0.02, t0: 0.0, t1: f64::INFINITY, seed: 5 };
        let period = 1.0 / 30.0;
        let mut last = -1.0;
        let mut moved = 0;
        for n in 0..3000u64 {
            let t = j.time(n, period);
            assert!(t > last && (t - n as f64 * period).abs() <= 0.45 * period + 1e-15, "n = {n}: {t}");
            moved += (t != n as f64 * period) as u32;
            last = t;
        }
        assert!(moved > 2900);
        assert_eq!(FrameJitter { sigma: 0.0, ..j }.time(7, period), 7.0 * period);
    }

    #[test]
    fn tail_window_keeps_the_last_seconds_only() {
        let mut w = TailWindow::new(1.0, 10.0, 1_000_000);
        for n in 0..1000 {
            w.push(n as f64 / 10.0, if n >= 990 { 2.0 } else { 100.0 });
        }
        // t ≥ 99.9 − 1 = 98.9: samples 989..=999, one of them 100.
        let r = w.residual();
        assert_eq!(r.max, 100.0);
        assert!((r.rms - ((10.0 * 4.0 + 1e4) / 11.0f64).sqrt()).abs() < 1e-12);
        assert!(w.ring.len() <= 12);
    }

    /// ẏ = K u with K the paper's image Jacobian turned by `deg`; the target lost over `lost`.
    struct Blinking {
        lost: (f64, f64),
        status: TrackStatus,
    }

    impl Sensor for Blinking {
        fn name(&self) -> &str {
            "blinking"
        }
        fn measure(&mut self, s: &Sample) -> Result<Measurement, Error> {
            Ok(match s.t >= self.lost.0 && s.t < self.lost.1 {
                true => Measurement::new(None, self.status),
                false => Measurement::new(Some(s.truth.y.clone()), TrackStatus::Ok),
            })
        }
    }

    fn rotated(deg: f64) -> NormalForm {
        let (s, c) = deg.to_radians().sin_cos();
        NormalForm {
            kp: nalgebra::DMatrix::from_row_slice(2, 2, &[0.62 * c, -0.62 * s, 0.6 * s, 0.6 * c]),
            eta0: DVector::zeros(0),
            y0: DVector::from_row_slice(&[330.0, 275.0]),
            phi0: Arc::new(|_, _, _| DVector::zeros(0)),
            phi1: Arc::new(|_, _, _| DVector::zeros(2)),
        }
    }

    fn paper_smc() -> crate::control::SmcMonitor {
        use crate::control::*;
        let reference = ReferenceModel::new(
            DVector::from_element(2, 1.0),
            ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0 },
        );
        SmcMonitor::new(
            reference,
            Modulation::default(),
            UnitVectorControl::default(),
            PreCompensators::image_plane(),
            MonitoringFunction::paper(),
            0,
        )
    }

    fn run_plain(plant: &NormalForm, c: &mut dyn Controller, sensor: &mut dyn Sensor) -> RunResult {
        let mut nothing = |_: &FrameRecord| Ok(());
        run(&timing(LossPolicy::default()), plant, c, sensor, &mut nothing, None).unwrap()
    }

    fn timing(loss: LossPolicy) -> Timing {
        Timing { fps: 30.0, latency: 0.035, inner_step: 0.002, duration: 30.0, jitter: None, frame_jitter: None, loss }
    }

    /// A run's true error is judged from the first measurement on: a run that never measures the
    /// target has none (NaN, not a perfect 0), and one first measured late has the RMS of its
    /// samples since then within the last 10 s, not that RMS diluted by zeros for the samples
    /// before (for every first-measured time, at several angles).
    #[test]
    fn the_true_error_starts_with_the_first_measurement() {
        for deg in [-135.0, 0.0, 60.0] {
            let plant = rotated(deg);
            let mut c = paper_smc();
            let never =
                run_plain(&plant, &mut c, &mut Blinking { lost: (0.0, f64::INFINITY), status: TrackStatus::Lost });
            let t = never.true_residual();
            assert!(t.rms.is_nan() && t.max.is_nan(), "{deg}°: never measured, true error {t:?}");
            for first in [5.0, 22.0, 26.5, 29.5] {
                let mut c = paper_smc();
                let mut sensor = Blinking { lost: (0.0, first), status: TrackStatus::Lost };
                let mut errs = Vec::new();
                let mut keep = |r: &FrameRecord| {
                    if r.sample.t >= first - 1e-9 {
                        errs.push((r.sample.t, (&r.sample.truth.y - &r.control.ym).norm()));
                    }
                    Ok(())
                };
                let res = run(&timing(LossPolicy::default()), &plant, &mut c, &mut sensor, &mut keep, None).unwrap();
                let end = errs.last().unwrap().0;
                let tail: Vec<f64> = errs.iter().filter(|(t, _)| *t >= end - RESIDUAL_WINDOW_S).map(|e| e.1).collect();
                let want = (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt();
                let got = res.true_residual();
                assert!(
                    (got.rms - want).abs() <= 1e-12 * want.max(1.0),
                    "{deg}°, first at {first} s: {got:?}, want {want}"
                );
                assert!(got.rms.is_finite() && got.max >= got.rms, "{deg}°, first at {first} s: {got:?}");
            }
        }
    }

    /// A loss of 0.6–2 s once the monitor has settled costs no switch, at any angle and for a lost
    /// or a dropped target: the controller resumes at the re-acquisition (its reference goes on
    /// from y, the monitor re-armed), and (16) holds at every measured sample. Without the loss
    /// policy (u = 0 throughout, no resume) the same losses do cost switches.
    #[test]
    fn a_long_loss_costs_no_switch() {
        let old = LossPolicy { coast: 0.0, resume_after: f64::INFINITY, ..LossPolicy::default() };
        let mut switched_without = 0;
        for deg in (-180..180).step_by(45) {
            for (len, status) in [(0.6, TrackStatus::Lost), (1.0, TrackStatus::Dropped), (2.0, TrackStatus::Lost)] {
                let plant = rotated(deg as f64);
                let run = |policy: LossPolicy| {
                    let mut c = paper_smc();
                    let mut sensor = Blinking { lost: (15.0, 15.0 + len), status };
                    let mut worst: f64 = 0.0;
                    let mut check = |r: &FrameRecord| {
                        if r.measurement.y.is_some() {
                            worst = worst.max(r.control.e_norm / r.control.phi_m.unwrap());
                        }
                        Ok(())
                    };
                    let res = run(&timing(policy), &plant, &mut c, &mut sensor, &mut check, None).unwrap();
                    (res, worst)
                };
                let (res, worst) = run(LossPolicy::default());
                let late: Vec<&Switch> = res.switches.iter().filter(|s| s.t >= 15.0).collect();
                assert!(late.is_empty(), "{deg}°, {len} s {status:?}: switches {late:?}");
                assert!(worst < 1.0, "{deg}°, {len} s: |e|/φ_m reached {worst}");
                assert_eq!(res.resumes.len(), 1, "{deg}°, {len} s: resumes {:?}", res.resumes);
                // The tail is the run's without the loss (the loss ends ≥ 13 s before the end).
                let mut c = paper_smc();
                let mut ideal = IdealSensor::new(0.0, 1);
                let clean = run_plain(&plant, &mut c, &mut ideal);
                let (rms, rms0) = (res.true_residual().rms, clean.true_residual().rms);
                assert!(res.coast_frames > 0 && rms <= 1.25 * rms0.max(0.8), "{deg}°, {len} s: rms {rms} vs {rms0}");
                let (before, _) = run(old);
                switched_without += before.switches.iter().any(|s| s.t >= 15.0) as u32;
            }
        }
        assert!(switched_without >= 12, "only {switched_without} of 24 runs switched without the loss policy");
    }

    /// A controller whose estimate is forced non-finite, or absurd, mid-run: the estimate is
    /// reset (counted, with its reason), probed again, and the run recovers; with a reset in the
    /// last 10 s the result says it did not.
    #[test]
    fn a_collapsed_estimate_is_reset_and_the_run_recovers() {
        use crate::control::*;
        struct Corrupt {
            inner: EstimatedJacobian,
            at: f64,
            with: nalgebra::DMatrix<f64>,
        }
        impl Controller for Corrupt {
            fn dim(&self) -> usize {
                2
            }
            fn name(&self) -> &str {
                self.inner.name()
            }
            fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                if (t - self.at).abs() < 1e-9 {
                    self.inner.jacobian = Some(self.with.clone());
                }
                self.inner.step(t, y)
            }
            fn hold(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                self.inner.hold(t, y)
            }
        }
        let nan = nalgebra::DMatrix::from_element(2, 2, f64::NAN);
        let tiny = nalgebra::DMatrix::identity(2, 2) * 1e-6;
        let singular = nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        // (A tiny Ĵ asks for huge commands, or is made ill-conditioned by the update first.)
        let absurd = ["command beyond the arm's reach rate", "ill-conditioned estimate"];
        for (deg, with, why) in [
            (30.0, nan.clone(), &["non-finite estimate"][..]),
            (-120.0, tiny, &absurd[..]),
            (75.0, singular, &["ill-conditioned estimate"][..]),
        ] {
            for (at, recovers) in [(10.0, true), (25.0, false)] {
                let plant = rotated(deg);
                let reference = ReferenceModel::new(
                    DVector::from_element(2, 1.0),
                    ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0 },
                );
                let kalman = EstimatedJacobian::new(
                    reference,
                    4.5,
                    JacobianEstimator::Kalman { q: 1e-4, r: 2.0, p0: 0.1 },
                    100.0,
                    4,
                    1.0 / 30.0,
                    1,
                )
                .with_limits(EstimatorLimits { u_max: 2000.0, cond_max: 1e3 });
                let mut c = Corrupt { inner: kalman, at, with: with.clone() };
                let mut sensor = IdealSensor::new(0.0, 1);
                let mut nothing = |_: &FrameRecord| Ok(());
                let res = run(&timing(LossPolicy::default()), &plant, &mut c, &mut sensor, &mut nothing, None).unwrap();
                let resets: Vec<(f64, &str)> = res.estimator_resets.clone();
                assert_eq!(resets.len(), 1, "{deg}° at {at}: {resets:?}");
                assert!(why.contains(&resets[0].1), "{deg}° at {at}: {resets:?}");
                assert!((resets[0].0 - at).abs() < 0.04, "{deg}°: reset at {} for a collapse at {at}", resets[0].0);
                assert_eq!(res.recovered(30.0), Some(recovers), "{deg}° at {at}");
                if recovers {
                    assert!(res.true_residual().rms < 1.0, "{deg}°: tail {:?}", res.true_residual());
                }
            }
        }
    }

    /// A non-finite command is never turned into a silent 0: the run ends with an error that
    /// names the controller and the time.
    #[test]
    fn a_non_finite_command_ends_the_run_with_its_name() {
        struct Broken;
        impl Controller for Broken {
            fn dim(&self) -> usize {
                2
            }
            fn name(&self) -> &str {
                "broken"
            }
            fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                let u = DVector::from_element(2, if t > 1.0 { f64::NAN } else { 1.0 });
                ControlStep::plain(u, y.clone(), DVector::zeros(2))
            }
            fn hold(&mut self, _: f64, y: &DVector<f64>) -> ControlStep {
                ControlStep::plain(DVector::zeros(2), y.clone(), DVector::zeros(2))
            }
        }
        let plant = rotated(0.0);
        let mut sensor = IdealSensor::new(0.0, 1);
        let mut nothing = |_: &FrameRecord| Ok(());
        let e = run(&timing(LossPolicy::default()), &plant, &mut Broken, &mut sensor, &mut nothing, None).unwrap_err();
        assert!(e.to_string().contains("broken") && e.to_string().contains("non-finite"), "{e}");
    }
}
