//! Runs in lock step: many independent runs (a sweep's, a vector environment's episodes) stepped
//! frame by frame together, their tracking windows rendered in one GPU submission and read back
//! with one map ([`WindowBatch`]), the rest of each run — noise, moments, controller, plant — on
//! the CPU threads in parallel. One run cannot batch its own frames (frame n + 1 depends on frame
//! n's command), but a sweep has many runs at the same frame index.
//!
//! Every lock-step driver steps the one [`Lane`]: a run's [`Stepper`], its sensor half and the
//! sample between its measurement and its completion. A lane goes through the same calls as a
//! run alone — [`Stepper`] for the loop, [`Tracking`] for the tracker — and gets the same pixels
//! (the atlas's windows are the frame's bytes; whole frames for acquisition come from the
//! batch's frame texture in the same submission, their noise added on the CPU, the GPU pass's
//! very bytes), so a run's results do not depend on the batch, its size, or its place in it. A
//! run that ends (its duration, or an error) leaves the batch; the others go on.

use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::Error;
use crate::control::Controller;
use crate::plant::Plant;
use crate::run::sensor::{FramePlan, Pixels, Tracking};
use crate::sim::{FrameRecord, Measurement, Observer, RunResult, Sample, Sensor, Stepper, Timing};
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::render::{WindowBatch, WindowJob};
use crate::vision::scene::FrameSpec;

/// How a lane measures.
pub enum LaneSensor<'o> {
    /// The GPU-free half of the rendered sensor: its renders come from the batch's atlas.
    Batched(Box<Tracking>),
    /// A sensor that measures a sample by itself, at once (the ideal sensor; a whole rendered
    /// sensor with its own renderer, for an episode on its own).
    Own(Box<dyn Sensor + Send + Sync + 'o>),
}

/// A lane that borrows its plant and controller from a model (a sweep's runs).
pub type BorrowingLane<'m, P> = Lane<'m, &'m P, &'m mut (dyn Controller + Send + 'static)>;

impl LaneSensor<'_> {
    /// The tracker's half, for the batch's renders.
    pub fn batched(tracking: Tracking) -> Self {
        LaneSensor::Batched(Box::new(tracking))
    }
}

/// One run stepped in lock step: its loop, its sensor, the sample between its measurement and
/// its completion, and how it ended.
///
/// A frame of a lane is [`Lane::start`] (the next sample: measured at once, or its render
/// planned), [`Lane::read`] (the batch's render turned into the measurement), then
/// [`Lane::complete`] (the servo and the plant; for an episode, after the policy's action).
pub struct Lane<'o, P: Plant, C: Controller> {
    stepper: Stepper<P, C>,
    sensor: LaneSensor<'o>,
    observer: Option<Box<dyn Observer + Send + Sync + 'o>>,
    /// This frame's render, between the submission and the read-back.
    work: Option<LaneRender>,
    /// The sample measured and waiting to be completed.
    pending: Option<(Sample, Measurement)>,
    error: Option<Error>,
    wall: Option<Duration>,
}

impl<'o, P: Plant, C: Controller> Lane<'o, P, C> {
    /// A run of `plant` under `controller`, measured by `sensor`.
    pub fn new(timing: &Timing, plant: P, controller: C, sensor: LaneSensor<'o>) -> Self {
        Lane {
            stepper: Stepper::new(timing, plant, controller),
            sensor,
            observer: None,
            work: None,
            pending: None,
            error: None,
            wall: None,
        }
    }

    /// Hand every sample's record to `observer` (a log writer), as [`crate::sim::run`] does.
    pub fn observed_by(mut self, observer: Box<dyn Observer + Send + Sync + 'o>) -> Self {
        self.observer = Some(observer);
        self
    }

    /// The run's loop.
    pub fn stepper(&self) -> &Stepper<P, C> {
        &self.stepper
    }

    /// The controller, to change what it will do (an external policy's next action).
    pub fn controller_mut(&mut self) -> &mut C {
        self.stepper.controller_mut()
    }

    /// The tracker's half of a batched lane (None: the lane measures by itself).
    pub fn tracking(&self) -> Option<&Tracking> {
        match &self.sensor {
            LaneSensor::Batched(t) => Some(t),
            LaneSensor::Own(_) => None,
        }
    }

    /// Take the next sample: measured at once by a sensor of its own, or its render planned
    /// for the batch's submission at `slot` ([`Lane::job`]). False: the run is over.
    pub fn start(&mut self, slot: usize) -> Result<bool, Error> {
        self.work = None;
        let Some(sample) = self.stepper.sample() else { return Ok(false) };
        match &mut self.sensor {
            LaneSensor::Own(s) => {
                let m = s.measure(&sample)?;
                self.pending = Some((sample, m));
            }
            LaneSensor::Batched(t) => {
                let plan = t.plan(&sample)?;
                self.work = Some(LaneRender::new(sample, slot, &plan, t));
            }
        }
        Ok(true)
    }

    /// What this frame asks the batch to render (None: nothing, measured or dropped).
    pub fn job(&self) -> Option<WindowJob> {
        self.work.as_ref().and_then(|w| w.job)
    }

    /// The started sample's measurement from the batch's render in `atlas` (waited for); a
    /// lane with nothing to render needs none.
    pub fn read(&mut self, atlas: Option<&WindowBatch>) -> Result<(), Error> {
        let (Some(work), LaneSensor::Batched(t)) = (self.work.take(), &mut self.sensor) else { return Ok(()) };
        let (sample, m) = match (&work.job, atlas) {
            (Some(_), None) => return Err(Error::runtime("batch: a render without an atlas")),
            (_, Some(a)) => work.measure(a, t),
            (None, None) => (work.sample, t.measure(Pixels::Dropped)),
        };
        self.pending = Some((sample, m?));
        Ok(())
    }

    /// The sample measured and waiting for [`Lane::complete`].
    pub fn pending(&self) -> Option<&(Sample, Measurement)> {
        self.pending.as_ref()
    }

    /// `f` of the pending sample and the controller (None: nothing pending).
    pub fn with_pending<R>(&mut self, f: impl FnOnce(&(Sample, Measurement), &mut C) -> R) -> Option<R> {
        let Lane { pending, stepper, .. } = self;
        pending.as_ref().map(|p| f(p, stepper.controller_mut()))
    }

    /// The servo's step on the pending sample and the plant advanced to the next one, the
    /// record handed to the observer (nothing pending: nothing done).
    pub fn complete(&mut self) -> Result<(), Error> {
        let Some((sample, m)) = self.pending.take() else { return Ok(()) };
        Ok(match self.observer.as_mut() {
            Some(o) => self.stepper.complete(sample, m, o.as_mut()),
            None => self.stepper.complete(sample, m, &mut |_: &FrameRecord| Ok(())),
        }?)
    }

    /// What the run produced, or why it failed; and the wall time from the batch's start to the
    /// run's end (the runs of a batch share the machine, so this is not the run's own cost).
    pub fn finish(self) -> (Result<RunResult, Error>, Duration) {
        let wall = self.wall.unwrap_or_default();
        match self.error {
            Some(e) => (Err(e), wall),
            None => (Ok(self.stepper.finish()), wall),
        }
    }

    fn end(&mut self, started: Instant, error: Option<Error>) {
        if self.wall.is_none() {
            self.wall = Some(started.elapsed());
            self.error = error;
        }
    }

    fn running(&self) -> bool {
        self.wall.is_none()
    }
}

/// The GPU side of lock-step runs: two atlases (windows and, for acquisition, whole frames),
/// each for half of the runs, so that one half renders while the other's CPU work runs.
pub struct Batcher<'g> {
    gpu: &'g Gpu,
    atlases: Option<((u32, u32), u32, [WindowBatch; 2])>,
    slots: usize,
}

/// What a lane renders this frame: the sample, what is rendered for it (without noise), and
/// whether that is a whole frame to acquire in (else the tracker's window, which may be as
/// large as a small frame).
struct LaneRender {
    sample: Sample,
    /// None: the frame is dropped (a fault), nothing to render.
    job: Option<WindowJob>,
    whole: bool,
}

impl LaneRender {
    /// The render of `plan`, without its noise (added on the CPU, the GPU pass's very bytes).
    /// Of a window or a whole frame (nobody keeps a lane's frames), only what the disc colours
    /// when nothing else can weigh ([`Tracking::only_the_disc_weighs`]).
    fn new(sample: Sample, slot: usize, plan: &FramePlan, tracking: &Tracking) -> Self {
        let [w, h] = tracking.config().size;
        let only_disc = tracking.only_the_disc_weighs();
        let (spec, rect, whole) = match *plan {
            FramePlan::Window { spec, rect } => (spec, rect, false),
            FramePlan::Full { spec, .. } => (spec, Rect { x: 0, y: 0, w, h }, true),
            FramePlan::Dropped => return LaneRender { sample, job: None, whole: false },
        };
        let spec = spec.clean();
        LaneRender { sample, job: Some(WindowJob { slot, spec, rect, only_disc }), whole }
    }

    /// The measurement of the rendered work: its pixels from `atlas` (rendered and waited for),
    /// the noise added on the CPU, tracked by `tracking`.
    fn measure(self, atlas: &WindowBatch, tracking: &mut Tracking) -> (Sample, Result<Measurement, Error>) {
        let LaneRender { sample, job, whole } = self;
        let Some(job) = job else { return (sample, tracking.measure(Pixels::Dropped)) };
        // The frame with the sensor's noise (rendered clean).
        let cfg = tracking.config();
        let spec = &FrameSpec { noise_sigma: cfg.noise_sigma, photon: cfg.photon, ..job.spec };
        let measured = match whole && job.only_disc {
            // A whole frame of which only the disc's part was drawn: that part, the frame black
            // elsewhere (no 640×480 copy of it is made).
            true => atlas
                .part(&job)
                .and_then(|(mut px, origin)| tracking.measure(Pixels::FramePart { spec, px: &mut px, origin })),
            false => atlas.window(&job).and_then(|mut px| {
                let (t, px) = (sample.t, &mut px);
                tracking.measure(match whole {
                    true => Pixels::Frame { spec, t, px, window: None, kept: false },
                    false => Pixels::Window { spec, t, rect: job.rect, px },
                })
            }),
        };
        (sample, measured)
    }
}

/// Half of the lanes of one frame size and their atlas.
struct Group<'a, 'o, P: Plant, C: Controller> {
    lanes: &'a mut [Lane<'o, P, C>],
    atlas: &'a mut WindowBatch,
    size: [u32; 2],
    in_flight: bool,
}

impl<P: Plant + Send, C: Controller + Send> Group<'_, '_, P, C> {
    /// Take each running lane's sample and plan its render; submit them all. False when no
    /// lane is left running.
    fn submit(&mut self, gpu: &Gpu, started: Instant) -> Result<bool, Error> {
        let (mut jobs, mut any) = (Vec::new(), false);
        for (slot, lane) in self.lanes.iter_mut().enumerate() {
            lane.work = None;
            if !lane.running() || lane.tracking().map(|t| t.config().size) != Some(self.size) {
                continue;
            }
            match lane.start(slot) {
                Ok(true) => {
                    jobs.extend(lane.job());
                    any = true;
                }
                Ok(false) => lane.end(started, None),
                Err(e) => lane.end(started, Some(e)),
            }
        }
        if !any {
            return Ok(false);
        }
        // (Every lane's frame may be dropped: then nothing is rendered, but they all step.)
        self.atlas.submit(gpu, &jobs)?;
        self.in_flight = true;
        Ok(true)
    }

    /// Wait for the group's render; then each lane's noise, moments, controller and plant, in
    /// parallel on `pool`.
    fn complete(&mut self, gpu: &Gpu, started: Instant, pool: &rayon::ThreadPool) -> Result<(), Error> {
        if !std::mem::take(&mut self.in_flight) {
            return Ok(());
        }
        self.atlas.wait(gpu)?;
        let atlas = &*self.atlas;
        pool.install(|| {
            self.lanes.par_iter_mut().for_each(|lane| {
                if lane.work.is_none() {
                    return;
                }
                if let Err(e) = lane.read(Some(atlas)).and_then(|()| lane.complete()) {
                    lane.end(started, Some(e));
                }
            });
        });
        Ok(())
    }

    fn fail(&mut self, started: Instant, e: &Error) {
        for lane in self.lanes.iter_mut() {
            lane.end(started, Some(Error::Runtime(e.to_string())));
        }
    }
}

impl<'g> Batcher<'g> {
    /// Up to `slots` runs at a time on `gpu`.
    pub fn new(gpu: &'g Gpu, slots: usize) -> Result<Self, Error> {
        if slots == 0 {
            return Err(Error::input("batch: at least 1 run at a time"));
        }
        Ok(Batcher { gpu, atlases: None, slots })
    }

    /// The GPU.
    pub fn gpu(&self) -> &'g Gpu {
        self.gpu
    }

    /// Runs at a time.
    pub fn slots(&self) -> usize {
        self.slots
    }

    /// The two atlases for this frame and window size (kept while they do not change).
    fn atlases(&mut self, frame: (u32, u32), window: u32) -> Result<&mut [WindowBatch; 2], Error> {
        let fits = matches!(&self.atlases, Some((f, w, _)) if *f == frame && *w == window);
        if !fits {
            self.atlases = None; // free the old ones first
            let half = self.slots.div_ceil(2);
            let make = || WindowBatch::new(self.gpu, frame, (window, window), half);
            self.atlases = Some((frame, window, [make()?, make()?]));
        }
        // A slot's cached background is keyed by everything it depends on, so a new run in
        // the slot re-renders it only if its camera differs.
        match &mut self.atlases {
            Some((_, _, a)) => Ok(a),
            None => Err(Error::Runtime("batch: no atlas".into())),
        }
    }

    /// Step `lanes` (at most [`Batcher::slots`]) to their ends, in lock step, the CPU work on
    /// `pool`. A lane's failure ends that lane only; a failure of the GPU ends them all.
    ///
    /// The lanes are two halves, each with its atlas, offset by half a step: while one half's
    /// windows render (on these drivers, Mesa's threads), the other half's CPU work runs.
    pub fn run<P: Plant + Send, C: Controller + Send>(
        &mut self,
        lanes: &mut [Lane<'_, P, C>],
        pool: &rayon::ThreadPool,
    ) -> Result<(), Error> {
        self.run_until(lanes, pool, None)
    }

    /// [`Batcher::run`], stopped between two frames once `stop` is set: the lanes not done
    /// then end `interrupted` (their results are partial).
    pub fn run_until<P: Plant + Send, C: Controller + Send>(
        &mut self,
        lanes: &mut [Lane<'_, P, C>],
        pool: &rayon::ThreadPool,
        stop: Option<&std::sync::atomic::AtomicBool>,
    ) -> Result<(), Error> {
        let stopped = || stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed));
        if lanes.len() > self.slots {
            return Err(Error::Runtime(format!("batch: {} runs for {} slots", lanes.len(), self.slots)));
        }
        let sized = lanes.iter().map(|l| l.tracking().map(|t| (t.config().size, t.config().tracker.window)));
        let Some(sized) = sized.collect::<Option<Vec<_>>>() else {
            return Err(Error::runtime("batch: a lane that measures by itself (batched lanes are rendered)"));
        };
        let started = Instant::now();
        // Lanes of one frame size at a time (a background layer is a whole frame).
        let mut sizes: Vec<[u32; 2]> = sized.iter().map(|s| s.0).collect();
        sizes.sort_unstable();
        sizes.dedup();
        for size in sizes {
            let window = sized.iter().filter(|s| s.0 == size).map(|s| s.1).max().unwrap_or(1);
            let gpu = self.gpu;
            let [a0, a1] = self.atlases((size[0], size[1]), window)?;
            let (l0, l1) = lanes.split_at_mut(lanes.len().div_ceil(2));
            let mut g = [
                Group { lanes: l0, atlas: a0, size, in_flight: false },
                Group { lanes: l1, atlas: a1, size, in_flight: false },
            ];
            let r = (|| -> Result<(), Error> {
                let mut live = [g[0].submit(gpu, started)?, false];
                live[1] = g[1].submit(gpu, started)?;
                while live[0] || live[1] {
                    for k in 0..2 {
                        // Group k's render is done (or nothing was asked); the other one's
                        // is in flight while k's CPU work runs, then k asks for its next.
                        g[k].complete(gpu, started, pool)?;
                        live[k] = live[k] && !stopped() && g[k].submit(gpu, started)?;
                    }
                }
                if stopped() {
                    for lane in g.iter_mut().flat_map(|g| g.lanes.iter_mut()) {
                        if !lane.stepper.done() {
                            lane.stepper.interrupt();
                            lane.end(started, None);
                        }
                    }
                }
                Ok(())
            })();
            if let Err(e) = r {
                g.iter_mut().for_each(|g| g.fail(started, &e));
                return Err(e);
            }
        }
        Ok(())
    }
}
