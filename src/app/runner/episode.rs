//! An episode: a run stepped by an external policy, one sample at a time — what a Gymnasium
//! environment drives. The loop, the plant and the sensor are the ones [`super::assemble`]
//! builds for every other run; the controller is the policy's action, so a policy that computes
//! what `smc` computes gets the run `smc` gets, bit for bit.

use std::sync::Arc;

use image::RgbaImage;
use nalgebra::DVector;

use super::{Assembled, MeasurementKind, RunOptions, assemble};
use crate::Error;
use crate::control::{ControlStep, Controller, ReferenceModel, Switch};
use crate::plant::Plant;
use crate::run::lockstep::{Lane, LaneSensor};
use crate::run::sensor::{FrameSlot, WindowSlot};
use crate::scenario::Scenario;
use crate::sim::{Measurement, RunResult, Sample};
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;

/// What a policy gives the loop for one sample: its command, and a switch to record (a policy
/// with a monitoring function reports its switches, which the paper's camera schedule follows).
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// The command u (for the visual servo: mm/s).
    pub u: Vec<f64>,
    /// A switch of the policy's monitoring function at this sample.
    pub switch: Option<Switch>,
}

/// An episode's figures so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeFigures {
    /// RMS of the measured |e| over the last 10 s.
    pub residual_rms: f64,
    /// RMS of the true error |y_true − y_m| over the last 10 s.
    pub true_rms: f64,
    /// The switches recorded.
    pub switches: Vec<Switch>,
    /// Frames without a measurement.
    pub lost_frames: u64,
}

/// The loop's state after a reset or a step: what an agent may observe, and the truth.
#[derive(Debug, Clone, Default)]
pub struct Observation {
    /// Time, s.
    pub t: f64,
    /// Sample index.
    pub frame: u64,
    /// The measurement (None: lost or dropped).
    pub y: Option<Vec<f64>>,
    /// The reference y_m (before the first measurement: 0).
    pub ym: Vec<f64>,
    /// The true output.
    pub true_y: Vec<f64>,
    /// Joint angles θ, rad (0 without a camera).
    pub theta: [f64; 2],
    /// Camera angle ψ, rad (0 without a camera).
    pub psi: f64,
    /// The tracker's status.
    pub status: &'static str,
    /// The camera's whole frame (with [`RunOptions::frames`]).
    pub image: Option<Arc<RgbaImage>>,
    /// The tracking window's pixels and rectangle (with [`RunOptions::windows`]).
    pub window: Option<(Rect, RgbaImage)>,
    /// The episode is over (its duration reached): the observation is the last sample's, with
    /// the episode's final figures.
    pub done: bool,
    /// The figures so far.
    pub so_far: EpisodeFigures,
}

/// The policy as the loop's controller: it returns the action it was last given; its reference
/// model gives y_m and e for the records and the observation's y_m.
pub(crate) struct Agent {
    reference: ReferenceModel,
    /// The policy's action for the sample being completed.
    pub(crate) action: Action,
}

impl Agent {
    /// The agent of `sc`'s loop, commanding 0 until it is given an action.
    pub(crate) fn new(sc: &Scenario) -> Self {
        Agent { reference: sc.reference_model(), action: Action { u: vec![0.0; sc.dim()], switch: None } }
    }
}

impl Agent {
    /// The observation's y_m at a sample of time t measured as `y`: the reference started at
    /// the first measurement, restarted at y where the servo will resume the agent (`resumes`:
    /// a measurement after a long loss) — what [`Agent::command`] then finds already done.
    fn observed_ym(&mut self, t: f64, y: Option<&DVector<f64>>, resumes: bool) -> Vec<f64> {
        if let Some(y) = y {
            if resumes {
                self.reference.resume();
            }
            self.reference.ensure_started(t, y);
        }
        match self.reference.started() {
            true => self.reference.advance_to(t).as_slice().to_vec(),
            false => vec![0.0; self.reference.dim()],
        }
    }

    /// The action's command with y_m and e = y − y_m at t (the reference started at the first y).
    fn command(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        self.reference.ensure_started(t, y);
        let ym = self.reference.advance_to(t).clone();
        let e = y - &ym;
        ControlStep::plain(DVector::from_vec(self.action.u.clone()), ym, e)
    }
}

impl Controller for Agent {
    fn dim(&self) -> usize {
        self.reference.dim()
    }
    fn name(&self) -> &str {
        "agent"
    }
    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
        let switch = self.action.switch;
        let mut s = self.command(t, y);
        s.switch = switch;
        if let Some(sw) = switch {
            (s.q, s.k) = (sw.to, sw.k);
        }
        s
    }
    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
        // A held sample records no switch: the policy judged nothing.
        self.command(t, last_y)
    }
    fn coasts(&self) -> bool {
        // The policy decides what to do while the target is lost.
        false
    }
    fn resume(&mut self) {
        // The records' y_m restarts where a controller's would (the loop's loss policy), so an
        // episode's true error is the run's; what to command is still the policy's.
        self.reference.resume();
    }
}

/// A run stepped by a policy (see [`with_episode`]): a lane ([`Lane`]) that measures by
/// itself, with the assembled run's frame and window slots.
pub struct Episode<'a, 'g> {
    lane: Lane<'g, &'a (dyn Plant + 'a), Agent>,
    frames: FrameSlot,
    windows: WindowSlot,
    obs: Observation,
}

/// Assemble an episode of `sc` (as [`assemble`] does for every run) and hand it to `f`, with
/// its first observation taken; or the error that stopped it.
pub fn with_episode<R>(
    sc: &Scenario,
    kind: MeasurementKind,
    gpu: Option<&Gpu>,
    options: RunOptions,
    f: impl FnOnce(Result<&mut Episode<'_, '_>, Error>) -> R,
) -> R {
    if !sc.has_camera() {
        return f(Err(Error::input("an episode needs the visual servo plant (plant.kind = \"visual-servo\")")));
    }
    let Assembled { model, sensor, frames, windows, .. } = match assemble(sc, kind, gpu, options) {
        Ok(a) => a,
        Err(e) => return f(Err(e)),
    };
    let lane = Lane::new(&model.timing, model.plant.as_plant(), Agent::new(sc), LaneSensor::Own(Box::new(sensor)));
    let mut ep = Episode { lane, frames, windows, obs: Observation::default() };
    match ep.observe() {
        Ok(()) => f(Ok(&mut ep)),
        Err(e) => f(Err(e)),
    }
}

impl Episode<'_, '_> {
    /// The latest observation.
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// The latest observation, its frame and window pixels moved out (without a copy); the
    /// rest stays, for the final observation to keep.
    pub fn take_observation(&mut self) -> Observation {
        let (image, window) = (self.obs.image.take(), self.obs.window.take());
        Observation { image, window, ..self.obs.clone() }
    }

    /// The output dimension l (the length of an action).
    pub fn dim(&self) -> usize {
        self.lane.stepper().controller().dim()
    }

    /// Apply `action` for one period and observe the next sample. A malformed action is an
    /// input error and changes nothing (the same sample waits for a good one).
    pub fn step(&mut self, action: Action) -> Result<&Observation, Error> {
        if self.lane.pending().is_none() {
            return Err(Error::input("the episode is over: reset first"));
        }
        act(&mut self.lane, action, "action")?;
        self.observe()?;
        Ok(&self.obs)
    }

    /// Measure the next sample (leaving it pending) and describe it; at the end, say done.
    fn observe(&mut self) -> Result<(), Error> {
        self.lane.start(0)?;
        observe(&mut self.lane, &mut self.obs);
        if self.lane.pending().is_some() {
            self.obs.image = self.frames.lock().ok().and_then(|mut s| s.take()).map(|f| f.noisy());
            self.obs.window = self.windows.lock().ok().and_then(|mut s| s.take());
        }
        Ok(())
    }
}

/// Complete the lane's pending sample with `action` (`name`: what the error calls it), checked
/// first: a malformed action is an input error and changes nothing. Nothing pending (the
/// episode is over): nothing done.
pub(crate) fn act<P: Plant>(lane: &mut Lane<'_, P, Agent>, action: Action, name: &str) -> Result<(), Error> {
    check_action(lane, &action, name)?;
    if lane.pending().is_some() {
        lane.controller_mut().action = action;
        lane.complete()?;
    }
    Ok(())
}

/// Whether `action` fits the lane: l finite values.
pub(crate) fn check_action<P: Plant>(lane: &Lane<'_, P, Agent>, action: &Action, name: &str) -> Result<(), Error> {
    let dim = lane.stepper().controller().dim();
    if action.u.len() != dim || action.u.iter().any(|v| !v.is_finite()) {
        return Err(Error::input(format!("{name}: expected {dim} finite values, got {:?}", action.u)));
    }
    Ok(())
}

/// `obs` ← what the agent observes of the lane's pending sample (no pixels), or, once the
/// episode is over, the last observation marked done with the final figures.
pub(crate) fn observe<P: Plant>(lane: &mut Lane<'_, P, Agent>, obs: &mut Observation) {
    let res = lane.stepper().result();
    let Some((sample, m)) = lane.pending() else {
        let last = std::mem::take(obs);
        *obs = Observation { done: true, so_far: so_far(res), image: None, window: None, ..last };
        return;
    };
    let resumes = lane.stepper().servo().resumes_if_measured();
    let mut next = describe(res, sample, m);
    next.ym = lane.with_pending(|(s, m), agent| agent.observed_ym(s.t, m.y.as_ref(), resumes)).unwrap_or_default();
    *obs = next;
}

/// The figures of a run so far.
fn so_far(res: &RunResult) -> EpisodeFigures {
    EpisodeFigures {
        residual_rms: res.residual().rms,
        true_rms: res.true_residual().rms,
        switches: res.switches.clone(),
        lost_frames: res.lost_frames,
    }
}

/// What an agent observes of `sample` measured as `m` but y_m (no pixels), the run so far
/// being `res`.
fn describe(res: &RunResult, sample: &Sample, m: &Measurement) -> Observation {
    let (theta, psi) = match &sample.truth.camera {
        Some(c) => ([c.theta[0], c.theta[1]], c.psi),
        None => ([0.0, 0.0], 0.0),
    };
    Observation {
        t: sample.t,
        frame: sample.frame,
        y: m.y.as_ref().map(|y| y.as_slice().to_vec()),
        ym: Vec::new(),
        true_y: sample.truth.y.as_slice().to_vec(),
        theta,
        psi,
        status: m.status.as_str(),
        image: None,
        window: None,
        done: false,
        so_far: so_far(res),
    }
}
