//! A batch of episodes stepped in lock step by a policy: what a vector environment drives. N
//! episodes, each the loop [`super::episode`] steps alone (the same plant, agent, tracker and
//! noise), their tracking windows rendered in one GPU submission per step and read back with
//! one map ([`WindowBatch`], as a batched sweep does; more lanes than one atlas holds take
//! several, submitted together), the CPU half of each — noise, moments, the loop — on the CPU
//! threads in parallel. An episode's observations do not depend on the
//! batch it is in, its size or its place (the sweep's guarantee: the same pixels, the same
//! calls), so lane k of a batch equals an episode of the same scenario alone.
//!
//! Lanes reset on their own (a vector environment's autoreset): the others keep their state.

use rayon::prelude::*;

use super::episode::{Action, Agent, Observation, act, check_action, observe};
use super::{MeasurementKind, RunOptions, check};
use crate::Error;
use crate::run::lockstep::{Lane, LaneSensor};
use crate::run::sensor::{FullFrames, RenderedConfig, Tracking};
use crate::scenario::{PlantModel, Scenario};
use crate::sim::IdealSensor;
use crate::vision::gpu::Gpu;
use crate::vision::render::WindowBatch;

/// One episode of the batch: its lane and its latest observation.
struct Slot {
    lane: Lane<'static, PlantModel, Agent>,
    obs: Observation,
}

impl Slot {
    fn new(sc: &Scenario, kind: MeasurementKind, gpu: Option<&Gpu>) -> Result<Self, Error> {
        check(sc, kind, &RunOptions::default())?;
        if !sc.has_camera() {
            return Err(Error::input("an episode needs the visual servo plant (plant.kind = \"visual-servo\")"));
        }
        let model = sc.model()?;
        let sensor = match (kind, gpu) {
            (MeasurementKind::Ideal, _) => {
                LaneSensor::Own(Box::new(IdealSensor::new(model.measurement_sigma, model.seed)))
            }
            (MeasurementKind::Rendered, Some(gpu)) => {
                LaneSensor::batched(Tracking::new(RenderedConfig::from_scenario(sc, gpu, FullFrames::Never))?)
            }
            (MeasurementKind::Rendered, None) => {
                return Err(Error::runtime("rendered measurement needs a GPU adapter"));
            }
        };
        let lane = Lane::new(&model.timing, model.plant, Agent::new(sc), sensor);
        Ok(Slot { lane, obs: Observation::default() })
    }
}

/// The lanes of one atlas, at most (and at most the adapter's texture layers, a background
/// layer each): a batch of more has several, all submitted before the first is read, so that
/// one atlas's windows are read while the next is drawn. (Smaller atlases for the overlap do
/// not pay: 64 lanes in atlases of 16 or 32 ran at 0.82–0.89× one atlas's rate, in turn in
/// one process.)
const GROUP: usize = 256;

/// N episodes in lock step (see the module's documentation).
pub struct EpisodeBatch {
    gpu: Option<Gpu>,
    kind: MeasurementKind,
    lanes: Vec<Option<Slot>>,
    /// The atlases, for one frame and window size: lane k draws into atlas k / group, at slot
    /// k % group.
    atlases: Option<((u32, u32), u32, Vec<WindowBatch>)>,
    /// Lanes per atlas.
    group: usize,
}

impl EpisodeBatch {
    /// `n` lanes measured as `kind` (`gpu`: needed for rendered measurement). No lane has an
    /// episode until it is reset.
    pub fn new(n: usize, kind: MeasurementKind, gpu: Option<Gpu>) -> Result<Self, Error> {
        Self::with_lanes_per_atlas(n, kind, gpu, GROUP)
    }

    /// [`EpisodeBatch::new`] with at most `per_atlas` lanes drawn into one atlas (256 by
    /// default, and never more than the adapter's texture layers): what the tests use to step
    /// a few lanes through several atlases.
    pub fn with_lanes_per_atlas(
        n: usize,
        kind: MeasurementKind,
        gpu: Option<Gpu>,
        per_atlas: usize,
    ) -> Result<Self, Error> {
        if n == 0 {
            return Err(Error::input("num_envs: at least 1"));
        }
        if kind == MeasurementKind::Rendered && gpu.is_none() {
            return Err(Error::runtime("rendered measurement needs a GPU adapter"));
        }
        let group = gpu.as_ref().map_or(per_atlas, WindowBatch::max_slots).min(per_atlas).max(1);
        Ok(EpisodeBatch { gpu, kind, lanes: (0..n).map(|_| None).collect(), atlases: None, group })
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
            let lane = Slot::new(sc, self.kind, self.gpu.as_ref()).map_err(|e| e.context(format!("env {k}")))?;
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
            if let Some(s) = &self.lanes[k] {
                check_action(&s.lane, a, &format!("actions[{k}]"))?;
            }
        }
        let results: Vec<Result<(), Error>> = self
            .lanes
            .par_iter_mut()
            .zip(actions.into_par_iter())
            .zip(hold.par_iter())
            .enumerate()
            .map(|(k, ((s, a), h))| match (s.as_mut(), h) {
                (Some(s), false) => act(&mut s.lane, a, &format!("actions[{k}]")),
                _ => Ok(()),
            })
            .collect();
        first_error(results)?;
        let all: Vec<usize> = (0..n).filter(|k| self.lanes[*k].is_some() && !hold[*k]).collect();
        self.measure(&all)
    }

    /// The latest observation of lane `k` (None: never reset).
    pub fn observation(&self, k: usize) -> Option<&Observation> {
        self.lanes.get(k).and_then(|l| l.as_ref()).map(|s| &s.obs)
    }

    /// Measure the current samples of lanes `which`: each lane started (a lane that measures by
    /// itself measures now), every atlas's windows submitted, then, atlas by atlas, each lane's
    /// tracking and observation in parallel (while the next atlas is drawn).
    fn measure(&mut self, which: &[usize]) -> Result<(), Error> {
        let (n, group) = (self.lanes.len(), self.group);
        let mut wanted = vec![false; n];
        which.iter().filter(|&&k| k < n).for_each(|&k| wanted[k] = true);
        let mut chosen: Vec<(usize, &mut Slot)> = self
            .lanes
            .iter_mut()
            .enumerate()
            .filter(|(k, _)| wanted[*k])
            .filter_map(|(k, l)| l.as_mut().map(|l| (k, l)))
            .collect();
        let planned: Vec<Result<bool, Error>> = chosen
            .par_iter_mut()
            .map(|(k, s)| s.lane.start(*k % group).map_err(|e| e.context(format!("env {k}"))))
            .collect();
        planned.into_iter().collect::<Result<Vec<bool>, Error>>()?;
        let mut sizes =
            chosen.iter().filter_map(|(_, s)| s.lane.tracking()).map(|t| (t.config().size, t.config().tracker.window));
        let mut atlases = match (sizes.next(), &self.gpu) {
            (Some(([w, h], win)), Some(gpu)) => {
                if sizes.any(|s| s != ([w, h], win)) {
                    return Err(Error::input("the batch's episodes must share one frame size and tracker window"));
                }
                let fits = matches!(&self.atlases, Some((f, wn, _)) if *f == (w, h) && *wn == win);
                if !fits {
                    self.atlases = None;
                    let each = |g: usize| WindowBatch::new(gpu, (w, h), (win, win), group.min(n - g * group));
                    let all = (0..n.div_ceil(group)).map(each).collect::<Result<Vec<_>, Error>>()?;
                    self.atlases = Some(((w, h), win, all));
                }
                let Some((_, _, atlases)) = self.atlases.as_mut() else {
                    return Err(Error::runtime("batch: no atlas"));
                };
                for (g, atlas) in atlases.iter_mut().enumerate() {
                    let jobs: Vec<_> =
                        chosen.iter().filter(|(k, _)| k / group == g).filter_map(|(_, s)| s.lane.job()).collect();
                    atlas.submit(gpu, &jobs)?;
                }
                Some(atlases)
            }
            _ => None,
        };
        // Atlas by atlas (`chosen` is in lane order), each waited for just before its lanes read it.
        for lanes in chosen.chunk_by_mut(|(a, _), (b, _)| a / group == b / group) {
            let atlas = match (atlases.as_deref_mut(), &self.gpu) {
                (Some(all), Some(gpu)) => {
                    let a = &mut all[lanes[0].0 / group];
                    a.wait(gpu)?;
                    Some(&*a)
                }
                _ => None,
            };
            let done: Vec<Result<(), Error>> = lanes
                .par_iter_mut()
                .map(|(k, s)| {
                    s.lane.read(atlas).map_err(|e| e.context(format!("env {k}")))?;
                    observe(&mut s.lane, &mut s.obs);
                    Ok(())
                })
                .collect();
            first_error(done)?;
        }
        Ok(())
    }
}

fn first_error(results: Vec<Result<(), Error>>) -> Result<(), Error> {
    results.into_iter().collect()
}
