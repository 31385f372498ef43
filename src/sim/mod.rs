//! The closed loop, one iteration per camera frame: scene state → measurement → controller →
//! arm. Frames are at t_n = n/fps; the command computed from frame n acts from t_n + L until the
//! next command acts; between command changes the arm is integrated with a fixed inner step.
//!
//! The measurement is a [`Sensor`]: [`IdealSensor`] is the exact projection (21) plus optional
//! Gaussian noise; the rendered sensor (render + track) plugs in the same way. The loop is
//! deterministic for a seed.

mod rendered;

pub use rendered::{FullFrames, RenderedSensor, TrackerPath};

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use image::RgbaImage;

use nalgebra::{DVector, Vector2};

use crate::Error;
use crate::camera::{Camera, Projection, PsiSchedule};
use crate::control::{ControlStep, Controller, Switch};
use crate::kinematics::Arm;
use crate::rng::Rng;

/// Everything about the world at one frame that a sensor may look at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneState {
    /// Time, s.
    pub t: f64,
    /// Frame index.
    pub frame: u64,
    /// Joint angles θ, rad.
    pub theta: Vector2<f64>,
    /// Camera angle ψ, rad.
    pub psi: f64,
    /// The camera map at ψ.
    pub projection: Projection,
    /// Disc centre (wrist) in world mm.
    pub disc_world: Vector2<f64>,
    /// Analytic image of the disc centre, K_p x + y₀ (the ground truth), px.
    pub disc_px: Vector2<f64>,
}

/// How a measurement was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Exact projection (+ noise), no image.
    Ideal,
    /// Found by a search over the whole frame.
    Acquired,
    /// Found in the tracking window.
    Ok,
    /// No trustworthy centroid this frame.
    Lost,
}

impl TrackStatus {
    /// As written in `log.csv`.
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackStatus::Ideal => "ideal",
            TrackStatus::Acquired => "acquired",
            TrackStatus::Ok => "ok",
            TrackStatus::Lost => "lost",
        }
    }
}

/// A sensor's output for one frame: the centroid (None when lost), its status, and the whole
/// camera image when the sensor rendered one (for frame dumps and animations).
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The measured output (None when lost).
    pub y: Option<Vector2<f64>>,
    /// How it was measured.
    pub status: TrackStatus,
    /// The whole camera image, when one was rendered and asked for.
    pub frame: Option<Arc<RgbaImage>>,
}

/// Produces the measured output y from the scene.
pub trait Sensor {
    /// "ideal", "rendered", … (goes into the summary).
    fn name(&self) -> &str;
    /// Measure y in this scene.
    fn measure(&mut self, scene: &SceneState) -> Result<Measurement, Error>;
    /// Facts for the summary (adapter, tracker path, …).
    fn report(&self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }
}

/// y = K_p x + y₀ plus independent Gaussian noise of σ px per coordinate.
#[derive(Debug, Clone)]
pub struct IdealSensor {
    sigma: f64,
    rng: Rng,
}

impl IdealSensor {
    /// Noise of σ px from the stream of `seed`.
    pub fn new(sigma: f64, seed: u64) -> Self {
        IdealSensor { sigma, rng: Rng::new(seed, 1) }
    }
}

impl Sensor for IdealSensor {
    fn name(&self) -> &str {
        "ideal"
    }
    fn measure(&mut self, scene: &SceneState) -> Result<Measurement, Error> {
        let mut y = scene.disc_px;
        if self.sigma > 0.0 {
            y += Vector2::new(self.rng.gaussian(), self.rng.gaussian()) * self.sigma;
        }
        Ok(Measurement { y: Some(y), status: TrackStatus::Ideal, frame: None })
    }
}

/// One logged frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// The world at this frame.
    pub scene: SceneState,
    /// What the sensor reported (y is None when the target was lost).
    pub measurement: Measurement,
    /// What the controller computed.
    pub control: ControlStep,
    /// The joint-speed limit was hit during this frame's integration.
    pub saturated: bool,
    /// Damped least squares was used during this frame's integration.
    pub damped: bool,
}

/// Receives every frame as the loop runs (log writer, progress bar, …).
pub trait Observer {
    /// Called once per frame, in order.
    fn frame(&mut self, rec: &FrameRecord) -> Result<(), Error>;
}

impl<F: FnMut(&FrameRecord) -> Result<(), Error>> Observer for F {
    fn frame(&mut self, rec: &FrameRecord) -> Result<(), Error> {
        self(rec)
    }
}

/// The loop's fixed parameters.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// The arm.
    pub arm: Arm,
    /// The camera.
    pub camera: Camera,
    /// The ψ schedule.
    pub psi: PsiSchedule,
    /// θ(0), rad.
    pub theta0: Vector2<f64>,
    /// Frame rate, frames/s.
    pub fps: f64,
    /// Command latency L, s.
    pub latency: f64,
    /// Integration step, s.
    pub inner_step: f64,
    /// Simulated time, s.
    pub duration: f64,
}

impl LoopConfig {
    /// From a validated scenario.
    pub fn from_scenario(sc: &crate::scenario::Scenario) -> Self {
        LoopConfig {
            arm: sc.arm(),
            camera: sc.camera(),
            psi: sc.psi_schedule(),
            theta0: sc.theta0(),
            fps: sc.timing.fps,
            latency: sc.timing.latency,
            inner_step: sc.timing.inner_step,
            duration: sc.duration,
        }
    }

    /// Frames at t = 0, 1/fps, … ≤ duration.
    pub fn frames(&self) -> u64 {
        (self.duration * self.fps + 1e-9).floor() as u64 + 1
    }
}

/// What a run produced, beyond the per-frame records.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// Frames run.
    pub frames: u64,
    /// Every switch of the pre-compensator.
    pub switches: Vec<Switch>,
    /// Index of the pre-compensator at the end.
    pub final_q: usize,
    /// Stopped by the stop flag before the end.
    pub interrupted: bool,
    /// Frames in which the joint-speed limit was hit.
    pub saturated_frames: u64,
    /// Frames in which damped least squares was used.
    pub damped_frames: u64,
    /// Frames without a centroid.
    pub lost_frames: u64,
    /// (t, |e|) of every frame, for the residual figures.
    pub error_norms: Vec<(f64, f64)>,
}

impl RunResult {
    /// Nothing run yet, room for `frames` frames.
    fn empty(frames: u64) -> Self {
        RunResult {
            frames: 0,
            switches: Vec::new(),
            final_q: 0,
            interrupted: false,
            saturated_frames: 0,
            damped_frames: 0,
            lost_frames: 0,
            error_norms: Vec::with_capacity(frames as usize),
        }
    }

    /// (RMS, max) of |e| over the last `window` seconds of the run.
    pub fn residual(&self, window: f64) -> (f64, f64) {
        let Some(&(t_end, _)) = self.error_norms.last() else { return (0.0, 0.0) };
        let tail: Vec<f64> = self.error_norms.iter().filter(|(t, _)| *t >= t_end - window).map(|p| p.1).collect();
        let n = tail.len().max(1) as f64;
        let rms = (tail.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        (rms, tail.iter().cloned().fold(0.0, f64::max))
    }
}

/// Run the closed loop. `stop`, when set, ends the run cleanly after the current frame.
pub fn run(
    cfg: &LoopConfig,
    controller: &mut dyn Controller,
    sensor: &mut dyn Sensor,
    observer: &mut dyn Observer,
    stop: Option<&AtomicBool>,
) -> Result<RunResult, Error> {
    let period = 1.0 / cfg.fps;
    let frames = cfg.frames();
    let mut theta = cfg.theta0;
    let mut pending: VecDeque<(f64, Vector2<f64>)> = VecDeque::new();
    let mut u_now = Vector2::zeros();
    let mut switch_times: Vec<f64> = Vec::new();
    let mut res = RunResult::empty(frames);
    let mut last_y: Option<Vector2<f64>> = None;
    for n in 0..frames {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            res.interrupted = true;
            break;
        }
        let t = n as f64 * period;
        let psi = cfg.psi.at(t, &switch_times);
        let projection = cfg.camera.projection(psi);
        let disc_world = cfg.arm.forward(theta);
        let scene =
            SceneState { t, frame: n, theta, psi, projection, disc_world, disc_px: projection.project(disc_world) };
        let measurement = sensor.measure(&scene)?;
        let control = match (measurement.y, last_y) {
            (Some(y), _) => controller.step(t, &dvec(y)),
            (None, Some(prev)) => controller.hold(t, &dvec(prev)),
            // Lost before the first good measurement: nothing to hold on to; the loop waits with
            // u = 0 and the reference model not started (it starts at the first good y).
            (None, None) => blind_step(controller.dim()),
        };
        match measurement.y {
            Some(y) => last_y = Some(y),
            None => res.lost_frames += 1,
        }
        if let Some(sw) = control.switch {
            switch_times.push(sw.t);
            res.switches.push(sw);
        }
        let u = Vector2::new(control.u[0], control.u[1]);
        pending.push_back((t + cfg.latency, u));
        let (saturated, damped) = integrate(cfg, &mut theta, t, t + period, &mut pending, &mut u_now);
        res.saturated_frames += saturated as u64;
        res.damped_frames += damped as u64;
        res.final_q = control.q;
        res.error_norms.push((t, control.e_norm));
        res.frames += 1;
        observer.frame(&FrameRecord { scene, measurement, control, saturated, damped })?;
    }
    Ok(res)
}

fn dvec(v: Vector2<f64>) -> DVector<f64> {
    DVector::from_column_slice(v.as_slice())
}

fn blind_step(l: usize) -> ControlStep {
    ControlStep {
        u: DVector::zeros(l),
        ym: DVector::zeros(l),
        e: DVector::zeros(l),
        e_norm: 0.0,
        phi_m: 0.0,
        q: 0,
        k: 0,
        rho: 0.0,
        eta_bar: 0.0,
        switch: None,
    }
}

/// Advance from t0 to t1 in steps of at most `inner_step`, holding the command: each pending
/// command (activation time, value) takes over at its time. `step(t, h, u)` advances the state
/// by h under u. Shared by the visual-servo loop and the plant loop.
fn advance_held<U: Clone>(
    t0: f64,
    t1: f64,
    inner_step: f64,
    pending: &mut VecDeque<(f64, U)>,
    u_now: &mut U,
    mut step: impl FnMut(f64, f64, &U),
) {
    const EPS: f64 = 1e-12;
    let mut t = t0;
    while t < t1 - EPS {
        while pending.front().is_some_and(|(ta, _)| *ta <= t + EPS) {
            if let Some((_, u)) = pending.pop_front() {
                *u_now = u;
            }
        }
        let seg_end = pending.front().map_or(t1, |(ta, _)| ta.min(t1));
        let steps = ((seg_end - t) / inner_step - EPS).ceil().max(1.0) as usize;
        let h = (seg_end - t) / steps as f64;
        for i in 0..steps {
            step(t + i as f64 * h, h, u_now);
        }
        t = seg_end;
    }
}

/// Integrate θ̇ = sat(J(θ)⁻¹ u) (19) from t0 to t1 with RK4 at the fixed inner step, switching u
/// to each pending command at its activation time. Returns (saturated, damped) flags.
fn integrate(
    cfg: &LoopConfig,
    theta: &mut Vector2<f64>,
    t0: f64,
    t1: f64,
    pending: &mut VecDeque<(f64, Vector2<f64>)>,
    u_now: &mut Vector2<f64>,
) -> (bool, bool) {
    let (mut sat, mut damp) = (false, false);
    advance_held(t0, t1, cfg.inner_step, pending, u_now, |_, h, u| {
        if *u == Vector2::zeros() {
            return;
        }
        let mut f = |th: Vector2<f64>| {
            let c = cfg.arm.cartesian_to_joint(th, *u);
            sat |= c.saturated;
            damp |= c.damped;
            c.v
        };
        let k1 = f(*theta);
        let k2 = f(*theta + k1 * (h / 2.0));
        let k3 = f(*theta + k2 * (h / 2.0));
        let k4 = f(*theta + k3 * h);
        *theta += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    });
    (sat, damp)
}

/// Timing of the plant loop: y sampled every `period`, the command acting from t_n + `latency`,
/// the plant integrated with RK4 at `inner_step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantLoop {
    /// Sample period T, s.
    pub period: f64,
    /// Command latency L, s.
    pub latency: f64,
    /// Integration step, s.
    pub inner_step: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// σ of Gaussian noise on each output component.
    pub noise_sigma: f64,
    /// Seed of the noise stream.
    pub seed: u64,
}

impl PlantLoop {
    /// Samples at t = 0, T, … ≤ duration.
    pub fn frames(&self) -> u64 {
        (self.duration / self.period + 1e-9).floor() as u64 + 1
    }
}

/// One sample of the plant loop.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantRecord {
    /// Time, s.
    pub t: f64,
    /// Frame index.
    pub frame: u64,
    /// The plant's true output and the measured one.
    pub y_true: DVector<f64>,
    /// The measured output (None when lost).
    pub y: DVector<f64>,
    /// What the controller computed.
    pub control: ControlStep,
    /// |η| of the unmeasured state.
    pub eta_norm: f64,
}

/// The output-feedback loop around any [`Plant`](crate::plant::Plant): the controller sees only
/// the (noisy) output y. Stops with an error if the state leaves the finite numbers (a finite
/// escape), so no NaN reaches the outputs.
pub fn run_plant(
    cfg: &PlantLoop,
    plant: &dyn crate::plant::Plant,
    controller: &mut dyn Controller,
    observer: &mut dyn FnMut(&PlantRecord) -> Result<(), Error>,
    stop: Option<&AtomicBool>,
) -> Result<RunResult, Error> {
    let l = plant.dim();
    let mut x = plant.initial_state();
    let mut rng = Rng::new(cfg.seed, 2);
    let mut pending: VecDeque<(f64, DVector<f64>)> = VecDeque::new();
    let mut u_now = DVector::zeros(l);
    let frames = cfg.frames();
    let mut res = RunResult::empty(frames);
    for n in 0..frames {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            res.interrupted = true;
            break;
        }
        let t = n as f64 * cfg.period;
        let y_true = plant.output(t, &x);
        let mut y = y_true.clone();
        if cfg.noise_sigma > 0.0 {
            y.iter_mut().for_each(|v| *v += cfg.noise_sigma * rng.gaussian());
        }
        let control = controller.step(t, &y);
        if let Some(sw) = control.switch {
            res.switches.push(sw);
        }
        pending.push_back((t + cfg.latency, control.u.clone()));
        res.final_q = control.q;
        res.error_norms.push((t, control.e_norm));
        res.frames += 1;
        observer(&PlantRecord { t, frame: n, y_true, y, eta_norm: plant.eta_norm(&x), control })?;
        advance_held(t, t + cfg.period, cfg.inner_step, &mut pending, &mut u_now, |ts, h, u| {
            let f = |tt: f64, xx: &DVector<f64>| plant.derivative(tt, xx, u);
            let k1 = f(ts, &x);
            let k2 = f(ts + h / 2.0, &(&x + &k1 * (h / 2.0)));
            let k3 = f(ts + h / 2.0, &(&x + &k2 * (h / 2.0)));
            let k4 = f(ts + h, &(&x + &k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        });
        if x.iter().any(|v| !v.is_finite()) {
            return Err(Error::Runtime(format!(
                "the plant's state left the finite numbers at t = {:.4} s (finite escape)",
                t + cfg.period
            )));
        }
    }
    Ok(res)
}
