//! A batch of episodes stepped in lock step by a policy: what a vector environment drives. N
//! episodes, each the loop [`super::episode`] steps alone (the same plant, agent, tracker and
//! noise), their tracking windows rendered in one GPU submission per step and read back with
//! one map ([`WindowBatch`], as a batched sweep does), the CPU half of each — noise, moments,
//! the loop — on the CPU threads in parallel. An episode's observations do not depend on the
//! batch it is in, its size or its place (the sweep's guarantee: the same pixels, the same
//! calls), so lane k of a batch equals an episode of the same scenario alone.
//!
//! Lanes reset on their own (a vector environment's autoreset): the others keep their state.

use rayon::prelude::*;

use super::episode::{Action, Agent, Observation, describe, finished};
use super::{MeasurementKind, Wants, check};
use crate::Error;
use crate::control::ReferenceModel;
use crate::gpu::Gpu;
use crate::lockstep::Work;
use crate::render::WindowBatch;
use crate::scenario::{PlantModel, Scenario};
use crate::sensor::{FullFrames, RenderedConfig, Tracking};
use crate::sim::{FrameRecord, IdealSensor, Measurement, Sample, Sensor, Stepper};

/// How a lane measures.
enum LaneSensor {
    /// Its renders come from the batch's atlas; this is the tracker's half.
    Rendered(Box<Tracking>),
    /// The exact output plus noise.
    Ideal(IdealSensor),
}

/// One episode of the batch.
struct Lane {
    stepper: Stepper<PlantModel, Agent>,
    sensor: LaneSensor,
    /// The observation's y_m (the agent's model, started at the same sample).
    ref_obs: ReferenceModel,
    /// The sample measured and waiting for the policy's action.
    pending: Option<(Sample, Measurement)>,
    /// This step's render, between the submission and the read-back.
    work: Option<Work>,
    obs: Observation,
    dim: usize,
}

impl Lane {
    fn new(sc: &Scenario, kind: MeasurementKind, gpu: Option<&Gpu>) -> Result<Self, Error> {
        check(sc, kind, &Wants::default())?;
        if !sc.has_camera() {
            return Err(Error::input("an episode needs the visual servo plant (plant.kind = \"visual-servo\")"));
        }
        let model = sc.model()?;
        let sensor = match (kind, gpu) {
            (MeasurementKind::Ideal, _) => LaneSensor::Ideal(IdealSensor::new(model.measurement_sigma, model.seed)),
            (MeasurementKind::Rendered, Some(gpu)) => LaneSensor::Rendered(Box::new(Tracking::new(
                RenderedConfig::from_scenario(sc, gpu, FullFrames::Never),
            )?)),
            (MeasurementKind::Rendered, None) => {
                return Err(Error::runtime("rendered measurement needs a GPU adapter"));
            }
        };
        Ok(Lane {
            stepper: Stepper::new(&model.timing, model.plant, Agent::new(sc)),
            sensor,
            ref_obs: sc.reference_model(),
            pending: None,
            work: None,
            obs: Observation::default(),
            dim: sc.dim(),
        })
    }

    /// The next sample, measured at once (ideal) or planned for the batch's render (rendered).
    fn start_measure(&mut self, slot: usize) -> Result<(), Error> {
        self.work = None;
        let Some(sample) = self.stepper.sample() else {
            self.obs = finished(self.stepper.result(), self.dim);
            return Ok(());
        };
        match &mut self.sensor {
            LaneSensor::Ideal(s) => {
                let m = s.measure(&sample)?;
                self.measured(sample, m);
            }
            LaneSensor::Rendered(t) => {
                let plan = t.plan(&sample)?;
                self.work = Some(Work::new(sample, slot, &plan, t));
            }
        }
        Ok(())
    }

    /// The rendered work's measurement (the atlas has been waited for).
    fn finish_measure(&mut self, atlas: Option<&WindowBatch>) -> Result<(), Error> {
        let (Some(work), LaneSensor::Rendered(t)) = (self.work.take(), &mut self.sensor) else { return Ok(()) };
        let (sample, m) = match (&work.job, atlas) {
            (Some(_), None) => return Err(Error::runtime("batch: a render without an atlas")),
            (_, Some(a)) => work.measure(a, t),
            (None, None) => (work.sample, Ok(t.dropped())),
        };
        self.measured(sample, m?);
        Ok(())
    }

    fn measured(&mut self, sample: Sample, m: Measurement) {
        let resumes = self.stepper.servo().resumes_if_measured();
        self.obs = describe(self.stepper.result(), &sample, &m, &mut self.ref_obs, resumes);
        self.pending = Some((sample, m));
    }

    /// Complete the pending sample with `action` (checked by [`EpisodeBatch::step`]; a lane
    /// whose episode is over ignores it).
    fn act(&mut self, action: Action) -> Result<(), Error> {
        let Some((sample, m)) = self.pending.take() else { return Ok(()) };
        self.stepper.controller_mut().action = action;
        Ok(self.stepper.complete(sample, m, &mut |_: &FrameRecord| Ok(()))?)
    }
}

/// N episodes in lock step (see the module's documentation).
pub struct EpisodeBatch {
    gpu: Option<Gpu>,
    kind: MeasurementKind,
    lanes: Vec<Option<Lane>>,
    /// The atlas, for one frame and window size.
    atlas: Option<((u32, u32), u32, WindowBatch)>,
}

impl EpisodeBatch {
    /// `n` lanes measured as `kind` (`gpu`: needed for rendered measurement). No lane has an
    /// episode until it is reset.
    pub fn new(n: usize, kind: MeasurementKind, gpu: Option<Gpu>) -> Result<Self, Error> {
        if n == 0 {
            return Err(Error::input("num_envs: at least 1"));
        }
        if kind == MeasurementKind::Rendered && gpu.is_none() {
            return Err(Error::runtime("rendered measurement needs a GPU adapter"));
        }
        Ok(EpisodeBatch { gpu, kind, lanes: (0..n).map(|_| None).collect(), atlas: None })
    }

    /// The number of lanes.
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Whether the batch has no lanes (never: [`EpisodeBatch::new`] refuses 0).
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// The adapter, when rendered.
    pub fn gpu(&self) -> Option<&Gpu> {
        self.gpu.as_ref()
    }

    /// Start new episodes in the lanes named, each of its scenario, and observe their first
    /// samples (one render for all); the other lanes are untouched. All rendered lanes must
    /// share one frame and window size.
    pub fn reset(&mut self, episodes: Vec<(usize, Scenario)>) -> Result<(), Error> {
        let n = self.lanes.len();
        let mut which = Vec::with_capacity(episodes.len());
        for (k, sc) in &episodes {
            if *k >= n {
                return Err(Error::input(format!("env {k}: the batch has {n} envs")));
            }
            let lane = Lane::new(sc, self.kind, self.gpu.as_ref()).map_err(|e| e.context(format!("env {k}")))?;
            self.lanes[*k] = Some(lane);
            which.push(*k);
        }
        self.measure(&which)
    }

    /// One step of every lane with an episode: `actions[k]` completes lane k's pending sample,
    /// then every lane's next sample is rendered (one submission) and measured. A lane whose
    /// episode is over ignores its action (reset it). An error names the lane; a malformed
    /// action changes nothing in any lane.
    pub fn step(&mut self, actions: Vec<Action>) -> Result<(), Error> {
        let n = self.lanes.len();
        self.step_holding(actions, &vec![false; n])
    }

    /// [`EpisodeBatch::step`] with the lanes where `hold[k]` left as they are (their pending
    /// sample waits, their action ignored): what a vector environment's next-step autoreset
    /// needs for the lanes it resets instead.
    pub fn step_holding(&mut self, actions: Vec<Action>, hold: &[bool]) -> Result<(), Error> {
        let n = self.lanes.len();
        if actions.len() != n {
            return Err(Error::input(format!("actions: expected {n}, got {}", actions.len())));
        }
        if hold.len() != n {
            return Err(Error::input(format!("hold: expected {n} flags, got {}", hold.len())));
        }
        for (k, a) in actions.iter().enumerate() {
            if let Some(l) = &self.lanes[k]
                && (a.u.len() != l.dim || a.u.iter().any(|v| !v.is_finite()))
            {
                return Err(Error::input(format!("actions[{k}]: expected {} finite values, got {:?}", l.dim, a.u)));
            }
        }
        let results: Vec<Result<(), Error>> = self
            .lanes
            .par_iter_mut()
            .zip(actions.into_par_iter())
            .zip(hold.par_iter())
            .map(|((l, a), h)| match (l.as_mut(), h) {
                (Some(l), false) => l.act(a),
                _ => Ok(()),
            })
            .collect();
        first_error(results)?;
        let all: Vec<usize> = (0..n).filter(|k| self.lanes[*k].is_some() && !hold[*k]).collect();
        self.measure(&all)
    }

    /// The latest observation of lane `k` (None: never reset).
    pub fn observation(&self, k: usize) -> Option<&Observation> {
        self.lanes.get(k).and_then(|l| l.as_ref()).map(|l| &l.obs)
    }

    /// Measure the current samples of lanes `which`: plan (ideal lanes measure at once), one
    /// render for all, then each lane's tracking in parallel.
    fn measure(&mut self, which: &[usize]) -> Result<(), Error> {
        let n = self.lanes.len();
        let mut wanted = vec![false; n];
        which.iter().filter(|&&k| k < n).for_each(|&k| wanted[k] = true);
        let mut chosen: Vec<(usize, &mut Lane)> = self
            .lanes
            .iter_mut()
            .enumerate()
            .filter(|(k, _)| wanted[*k])
            .filter_map(|(k, l)| l.as_mut().map(|l| (k, l)))
            .collect();
        let planned: Vec<Result<(), Error>> = chosen
            .par_iter_mut()
            .map(|(k, l)| l.start_measure(*k).map_err(|e| e.context(format!("env {k}"))))
            .collect();
        first_error(planned)?;
        let jobs: Vec<_> = chosen.iter().filter_map(|(_, l)| l.work.as_ref().and_then(|w| w.job)).collect();
        let mut sizes = chosen.iter().filter_map(|(_, l)| match &l.sensor {
            LaneSensor::Rendered(t) => Some((t.config().size, t.config().tracker.window)),
            LaneSensor::Ideal(_) => None,
        });
        let atlas = match (sizes.next(), &self.gpu) {
            (Some(([w, h], win)), Some(gpu)) => {
                if sizes.any(|s| s != ([w, h], win)) {
                    return Err(Error::input("the batch's episodes must share one frame size and tracker window"));
                }
                let fits = matches!(&self.atlas, Some((f, wn, _)) if *f == (w, h) && *wn == win);
                if !fits {
                    self.atlas = None;
                    self.atlas = Some(((w, h), win, WindowBatch::new(gpu, (w, h), (win, win), n)?));
                }
                let Some((_, _, atlas)) = self.atlas.as_mut() else {
                    return Err(Error::runtime("batch: no atlas"));
                };
                atlas.submit(gpu, &jobs)?;
                atlas.wait(gpu)?;
                Some(&*atlas)
            }
            _ => None,
        };
        let done: Vec<Result<(), Error>> = chosen
            .par_iter_mut()
            .map(|(k, l)| l.finish_measure(atlas).map_err(|e| e.context(format!("env {k}"))))
            .collect();
        first_error(done)
    }
}

fn first_error(results: Vec<Result<(), Error>>) -> Result<(), Error> {
    results.into_iter().collect()
}
