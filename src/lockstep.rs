//! Rendered runs in lock step: B independent runs (a sweep's) stepped frame by frame together,
//! their tracking windows rendered in one GPU submission and read back with one map
//! ([`WindowBatch`]), the rest of each run — noise, moments, controller, plant — on the CPU
//! threads in parallel. One run cannot batch its own frames (frame n + 1 depends on frame n's
//! command), but a sweep has many runs at the same frame index.
//!
//! Each run goes through the same calls as alone — [`Stepper`] for the loop, [`Tracking`] for
//! the tracker — and gets the same pixels (the atlas's windows are the frame's bytes; whole
//! frames for acquisition come from the batch's frame texture in the same submission, their
//! noise added on the CPU, the GPU pass's very bytes), so a run's results do not depend on the
//! batch, its size, or its place in it. A run that ends (its duration, or an error)
//! leaves the batch; the others go on.

use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::Error;
use crate::control::Controller;
use crate::gpu::Gpu;
use crate::plant::Plant;
use crate::rect::Rect;
use crate::render::{WindowBatch, WindowJob};
use crate::scene::FrameSpec;
use crate::sensor::{FramePlan, Tracking};
use crate::sim::{FrameRecord, Measurement, Observer, RunResult, Sample, Stepper, Timing};

/// One run of a batch: its loop, its tracker, and how it ended.
pub struct Lane<'m, P: Plant + Sync> {
    stepper: Stepper<&'m P, &'m mut (dyn Controller + Send + 'static)>,
    tracking: Tracking,
    observer: Option<Box<dyn Observer + Send + 'm>>,
    error: Option<Error>,
    wall: Option<Duration>,
}

impl<'m, P: Plant + Sync> Lane<'m, P> {
    /// A run of `plant` under `controller` seen through `tracking`'s renders.
    pub fn new(
        timing: &Timing,
        plant: &'m P,
        controller: &'m mut (dyn Controller + Send + 'static),
        tracking: Tracking,
    ) -> Self {
        Lane { stepper: Stepper::new(timing, plant, controller), tracking, observer: None, error: None, wall: None }
    }

    /// Hand every sample's record to `observer` (a log writer), as [`crate::sim::run`] does.
    pub fn observed_by(mut self, observer: Box<dyn Observer + Send + 'm>) -> Self {
        self.observer = Some(observer);
        self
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

/// What a lane does this frame: the sample, what is rendered for it (without noise), and
/// whether that is a whole frame to acquire in (else the tracker's window, which may be as
/// large as a small frame).
pub(crate) struct Work {
    pub(crate) sample: Sample,
    /// None: the frame is dropped (a fault), nothing to render.
    pub(crate) job: Option<WindowJob>,
    whole: bool,
}

impl Work {
    /// The render of `plan`, without its noise (added on the CPU, the GPU pass's very bytes).
    /// Of a window or a whole frame (nobody keeps a lane's frames), only what the disc colours
    /// when nothing else can weigh ([`Tracking::only_the_disc_weighs`]).
    pub(crate) fn new(sample: Sample, slot: usize, plan: &FramePlan, tracking: &Tracking) -> Self {
        let [w, h] = tracking.config().size;
        let only_disc = tracking.only_the_disc_weighs();
        let (spec, rect, whole) = match *plan {
            FramePlan::Window { spec, rect } => (spec, rect, false),
            FramePlan::Full { spec, .. } => (spec, Rect { x: 0, y: 0, w, h }, true),
            FramePlan::Dropped => return Work { sample, job: None, whole: false },
        };
        let spec = spec.clean();
        Work { sample, job: Some(WindowJob { slot, spec, rect, only_disc }), whole }
    }
}

impl Work {
    /// The measurement of the rendered work: its pixels from `atlas` (rendered and waited for),
    /// the noise added on the CPU, tracked by `tracking`.
    pub(crate) fn measure(self, atlas: &WindowBatch, tracking: &mut Tracking) -> (Sample, Result<Measurement, Error>) {
        let Work { sample, job, whole } = self;
        let measured = match job {
            None => Ok(tracking.dropped()),
            Some(job) => atlas.window(&job).and_then(|mut px| {
                let cfg = tracking.config();
                let noisy = FrameSpec { noise_sigma: cfg.noise_sigma, photon: cfg.photon, ..job.spec };
                if whole {
                    tracking.clean_full_for_tracking(&noisy, sample.t, &mut px)
                } else {
                    Ok(tracking.clean_window(&noisy, sample.t, job.rect, &mut px))
                }
            }),
        };
        (sample, measured)
    }
}

/// Half of the lanes of one frame size and their atlas.
struct Group<'a, 'm, P: Plant + Sync> {
    lanes: &'a mut [Lane<'m, P>],
    atlas: &'a mut WindowBatch,
    size: [u32; 2],
    work: Vec<Option<Work>>,
    in_flight: bool,
}

impl<P: Plant + Sync> Group<'_, '_, P> {
    /// Take each running lane's sample and plan its render; submit them all. False when no
    /// lane is left running.
    fn submit(&mut self, gpu: &Gpu, started: Instant) -> Result<bool, Error> {
        let (mut jobs, mut any) = (Vec::new(), false);
        for (slot, (lane, w)) in self.lanes.iter_mut().zip(self.work.iter_mut()).enumerate() {
            *w = None;
            if !lane.running() || lane.tracking.config().size != self.size {
                continue;
            }
            let Some(sample) = lane.stepper.sample() else {
                lane.end(started, None);
                continue;
            };
            match lane.tracking.plan(&sample) {
                Ok(plan) => {
                    let work = Work::new(sample, slot, &plan, &lane.tracking);
                    jobs.extend(work.job);
                    *w = Some(work);
                    any = true;
                }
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
            self.lanes.par_iter_mut().zip(self.work.par_iter_mut()).for_each(|(lane, w)| {
                let Some(work) = w.take() else { return };
                let (sample, measured) = work.measure(atlas, &mut lane.tracking);
                let done = measured.and_then(|m| {
                    Ok(match lane.observer.as_mut() {
                        Some(o) => lane.stepper.complete(sample, m, o.as_mut()),
                        None => lane.stepper.complete(sample, m, &mut |_: &FrameRecord| Ok(())),
                    }?)
                });
                if let Err(e) = done {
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
    pub fn run<P: Plant + Sync>(&mut self, lanes: &mut [Lane<'_, P>], pool: &rayon::ThreadPool) -> Result<(), Error> {
        self.run_until(lanes, pool, None)
    }

    /// [`Batcher::run`], stopped between two frames once `stop` is set: the lanes not done
    /// then end `interrupted` (their results are partial).
    pub fn run_until<P: Plant + Sync>(
        &mut self,
        lanes: &mut [Lane<'_, P>],
        pool: &rayon::ThreadPool,
        stop: Option<&std::sync::atomic::AtomicBool>,
    ) -> Result<(), Error> {
        let stopped = || stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed));
        if lanes.len() > self.slots {
            return Err(Error::Runtime(format!("batch: {} runs for {} slots", lanes.len(), self.slots)));
        }
        let started = Instant::now();
        // Lanes of one frame size at a time (a background layer is a whole frame).
        let mut sizes: Vec<[u32; 2]> = lanes.iter().map(|l| l.tracking.config().size).collect();
        sizes.sort_unstable();
        sizes.dedup();
        for size in sizes {
            let window = lanes
                .iter()
                .filter(|l| l.tracking.config().size == size)
                .map(|l| l.tracking.config().tracker.window)
                .max()
                .unwrap_or(1);
            let gpu = self.gpu;
            let [a0, a1] = self.atlases((size[0], size[1]), window)?;
            let (l0, l1) = lanes.split_at_mut(lanes.len().div_ceil(2));
            let (n0, n1) = (l0.len(), l1.len());
            let mut g = [
                Group { lanes: l0, atlas: a0, size, work: (0..n0).map(|_| None).collect(), in_flight: false },
                Group { lanes: l1, atlas: a1, size, work: (0..n1).map(|_| None).collect(), in_flight: false },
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
