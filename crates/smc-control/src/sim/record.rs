//! What each sample of the loop leaves: the [`FrameRecord`] observers get, and the run's
//! [`RunResult`] — switches, counters, the last 10 s of the errors ([`TailWindow`]), the
//! chattering, the joints, the loss reasons and the run's [`Health`].

use std::collections::VecDeque;

use nalgebra::DVector;

use crate::Error;
use crate::control::{ControlStep, Switch};
use crate::plant::{Flags, JointRates};
use crate::servo::{Measurement, ServoStatus, ServoStep, TrackStatus};

use super::{Sample, Timing};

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
    /// Lost samples at which the loop coasted ([`crate::servo::LossPolicy`]).
    pub coast_frames: u64,
    /// When the controller resumed after a loss ([`crate::control::Controller::resume`]), s.
    pub resumes: Vec<f64>,
    /// Every reset of the controller's estimate: (time, why).
    pub estimator_resets: Vec<(f64, &'static str)>,
    /// Samples before the first acquisition at which the loop probed to tell the target from
    /// look-alikes ([`Measurement::ambiguous`]).
    pub probe_frames: u64,
    /// Tracked samples (not ideal ones) whose measurement is more than [`IDENTITY_PX`] off the
    /// true output (of what the sensor saw: moved by [`crate::servo::Measurement::truth_lag`]):
    /// the tracker measured something else (a look-alike, a merge).
    pub identity_errors: u64,
    /// When the measured output stopped answering the commands ([`ServoStep::unanswered`]: a
    /// look-alike taken for the target, most likely; the sensor searched again), s.
    pub doubts: Vec<f64>,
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
            doubts: Vec::new(),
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
    /// every loop ([`super::Stepper`], [`crate::rig::run_rig`]).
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
        if step.unanswered {
            self.doubts.push(t);
        }
        match &measurement.y {
            Some(_) => {
                if let Some(truth) = truth {
                    let tracked = matches!(measurement.status, TrackStatus::Acquired | TrackStatus::Ok);
                    let off = measurement.distance_to_truth(truth).unwrap_or(0.0);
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
        if let Some(t) = self.doubts.first() {
            degraded.push(format!(
                "the measured target stopped answering the commands {} times, first at {t:.1} s (a look-alike taken for it: searched again)",
                self.doubts.len()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::LossPolicy;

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
}
