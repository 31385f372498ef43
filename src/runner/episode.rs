//! An episode: a run stepped by an external policy, one sample at a time — what a Gymnasium
//! environment drives. The loop, the plant and the sensor are the ones [`super::assemble`]
//! builds for every other run; the controller is the policy's action, so a policy that computes
//! what `smc` computes gets the run `smc` gets, bit for bit.

use std::sync::Arc;

use image::RgbaImage;
use nalgebra::DVector;

use super::{Assembled, MeasurementKind, Wants, assemble};
use crate::Error;
use crate::control::{ControlStep, Controller, ReferenceModel, Switch};
use crate::gpu::Gpu;
use crate::plant::Plant;
use crate::rect::Rect;
use crate::scenario::Scenario;
use crate::sim::{FrameRecord, Measurement, RunResult, Sample, Sensor, Stepper};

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
pub struct SoFar {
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
    /// The reference y_m (before the first measurement: 0; once the episode is done: 0).
    pub ym: Vec<f64>,
    /// The true output.
    pub true_y: Vec<f64>,
    /// Joint angles θ, rad (0 without a camera).
    pub theta: [f64; 2],
    /// Camera angle ψ, rad (0 without a camera).
    pub psi: f64,
    /// The tracker's status.
    pub status: &'static str,
    /// The camera's whole frame (with [`Wants::frames`]).
    pub image: Option<Arc<RgbaImage>>,
    /// The tracking window's pixels and rectangle (with [`Wants::windows`]).
    pub window: Option<(Rect, RgbaImage)>,
    /// The episode is over (its duration reached).
    pub done: bool,
    /// The figures so far.
    pub so_far: SoFar,
}

/// The policy as the loop's controller: it returns the action it was last given; its reference
/// model gives y_m and e for the records.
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

/// A run stepped by a policy (see [`with_episode`]).
pub struct Episode<'a, 'g> {
    stepper: Stepper<&'a (dyn Plant + 'a), &'a mut Agent>,
    sensor: &'a mut super::AnySensor<'g>,
    frames: crate::sensor::FrameSlot,
    windows: crate::sensor::WindowSlot,
    /// The observation's y_m: the same model as the agent's, started at the same sample.
    ref_obs: ReferenceModel,
    /// The sample measured and waiting for the policy's action.
    pending: Option<(Sample, Measurement)>,
    obs: Observation,
    dim: usize,
}

/// Assemble an episode of `sc` (as [`assemble`] does for every run) and hand it to `f`, with
/// its first observation taken; or the error that stopped it.
pub fn with_episode<R>(
    sc: &Scenario,
    kind: MeasurementKind,
    gpu: Option<&Gpu>,
    wants: Wants,
    f: impl FnOnce(Result<&mut Episode<'_, '_>, Error>) -> R,
) -> R {
    if !sc.has_camera() {
        return f(Err(Error::input("an episode needs the visual servo plant (plant.kind = \"visual-servo\")")));
    }
    let Assembled { model, mut sensor, frames, windows, .. } = match assemble(sc, kind, gpu, wants) {
        Ok(a) => a,
        Err(e) => return f(Err(e)),
    };
    let dim = sc.dim();
    let mut agent = Agent::new(sc);
    let stepper = Stepper::new(&model.timing, model.plant.as_plant(), &mut agent);
    let mut ep = Episode {
        stepper,
        sensor: &mut sensor,
        frames,
        windows,
        ref_obs: sc.reference_model(),
        pending: None,
        obs: Observation::default(),
        dim,
    };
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

    /// The latest observation, moved out (its frame and window pixels without a copy); what
    /// is left is its default until the next step.
    pub fn take_observation(&mut self) -> Observation {
        std::mem::take(&mut self.obs)
    }

    /// The output dimension l (the length of an action).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Apply `action` for one period and observe the next sample. A malformed action is an
    /// input error and changes nothing (the same sample waits for a good one).
    pub fn step(&mut self, action: Action) -> Result<&Observation, Error> {
        let Some((sample, m)) = self.pending.take() else {
            return Err(Error::input("the episode is over: reset first"));
        };
        if action.u.len() != self.dim || action.u.iter().any(|v| !v.is_finite()) {
            let e = Error::input(format!("action: expected {} finite values, got {:?}", self.dim, action.u));
            self.pending = Some((sample, m));
            return Err(e);
        }
        self.stepper.controller_mut().action = action;
        self.stepper.complete(sample, m, &mut |_: &FrameRecord| Ok(()))?;
        self.observe()?;
        Ok(&self.obs)
    }

    /// Measure the next sample (leaving it pending) and describe it; at the end, say done.
    fn observe(&mut self) -> Result<(), Error> {
        let Some(sample) = self.stepper.sample() else {
            self.obs = finished(self.stepper.result(), self.dim);
            return Ok(());
        };
        let m = self.sensor.measure(&sample)?;
        let resumes = self.stepper.servo().resumes_if_measured();
        let mut obs = describe(self.stepper.result(), &sample, &m, &mut self.ref_obs, resumes);
        obs.image = self.frames.lock().ok().and_then(|mut s| s.take()).map(|f| f.noisy());
        obs.window = self.windows.lock().ok().and_then(|mut s| s.take());
        self.obs = obs;
        self.pending = Some((sample, m));
        Ok(())
    }
}

/// The figures of a run so far.
fn so_far(res: &RunResult) -> SoFar {
    SoFar {
        residual_rms: res.residual().rms,
        true_rms: res.true_residual().rms,
        switches: res.switches.clone(),
        lost_frames: res.lost_frames,
    }
}

/// The observation once the episode is over (its duration reached).
pub(crate) fn finished(res: &RunResult, dim: usize) -> Observation {
    let zeros = vec![0.0; dim];
    Observation { ym: zeros.clone(), true_y: zeros, done: true, so_far: so_far(res), ..Default::default() }
}

/// What an agent observes of `sample` measured as `m` (no pixels), the run so far being `res`;
/// `ref_obs` (the agent's reference model, started at the first measurement) gives y_m; it
/// restarts at y where the loop's servo will resume the agent (`resumes`: a measurement after a
/// long loss), as the agent's own reference does.
pub(crate) fn describe(
    res: &RunResult,
    sample: &Sample,
    m: &Measurement,
    ref_obs: &mut ReferenceModel,
    resumes: bool,
) -> Observation {
    let dim = ref_obs.dim();
    if let Some(y) = &m.y {
        if resumes {
            ref_obs.resume();
        }
        ref_obs.ensure_started(sample.t, y);
    }
    let ym = if ref_obs.started() { ref_obs.advance_to(sample.t).as_slice().to_vec() } else { vec![0.0; dim] };
    let (theta, psi) = match &sample.truth.camera {
        Some(c) => ([c.theta[0], c.theta[1]], c.psi),
        None => ([0.0, 0.0], 0.0),
    };
    Observation {
        t: sample.t,
        frame: sample.frame,
        y: m.y.as_ref().map(|y| y.as_slice().to_vec()),
        ym,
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
