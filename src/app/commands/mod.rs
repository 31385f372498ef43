//! What the command line does, as library functions that tests and other front ends (sweeps,
//! bindings) call in-process: run a scenario into a folder ([`run`]), track image files
//! ([`track_files`]), render one frame with its ground-truth sidecar ([`render_frame`]), redraw
//! a run's plots ([`plot_dir`]). Each checks everything the user gave before it touches the GPU
//! or writes a file, so a bad input is one [`Error::Input`] and nothing half-written. The
//! terminal (progress bar, Ctrl-C, printing) stays in `main.rs`: these report progress through
//! a callback and stop when a flag is set.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::Error;
use crate::app::runner::{self, Assembled, MeasurementKind, RunOptions};
use crate::error::Param;
use crate::report::output::{
    self, Animation, FrameDumper, LogWriter, LookAheadCounts, RunLabel, Summary, TrackingError,
};
use crate::run::sensor::{FrameSlot, FullFrames};
use crate::scenario::Scenario;
use crate::scenario::faults::FaultStats;
use crate::sim::{self, FrameRecord, Observer, Sensor};
use crate::vision::gpu::BackendChoice;

mod render;
mod replot;
mod rig;
mod text;
mod track;

pub use render::{RenderRequest, Rendered, SceneFrame, render_frame};
pub use replot::{Plotted, plot_dir};
pub use rig::{RigRequest, run_rig};
pub use text::{summary_text, unsettled_warning};
pub use track::{TrackRequest, check_sequence, track_files};

/// One run: what to run and where its files go.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// The validated scenario.
    pub scenario: Scenario,
    /// How y is measured.
    pub measurement: MeasurementKind,
    /// Output folder (default: a new folder under `runs/`).
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    pub force: bool,
    /// GPU backend (rendered measurement).
    pub backend: BackendChoice,
    /// Write every frame to `frames/NNNNNN.png`.
    pub dump_frames: bool,
    /// Write `animation.gif`.
    pub animation: bool,
    /// Render the next frame while this one is tracked, where the latency allows
    /// ([`crate::run::sensor::RenderedSensor::with_look_ahead`]; the same results either way).
    pub look_ahead: bool,
}

impl RunRequest {
    /// The scenario with its default measurement, into a new folder under `runs/`.
    pub fn new(scenario: Scenario) -> Result<Self, Error> {
        let measurement = MeasurementKind::default_for(&scenario);
        Ok(RunRequest {
            scenario,
            measurement,
            out: None,
            force: false,
            backend: BackendChoice::Auto,
            dump_frames: false,
            animation: false,
            look_ahead: true,
        })
    }
}

/// Where a run stands, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Frames done.
    pub done: u64,
    /// Frames in the run.
    pub frames: u64,
    /// Frames per wall-clock second so far.
    pub fps: f64,
    /// Switches so far.
    pub switches: usize,
}

/// A finished (or interrupted) run.
#[derive(Debug, Clone)]
pub struct FinishedRun {
    /// What `summary.json` says.
    pub summary: Summary,
    /// The run folder.
    pub dir: PathBuf,
}

/// Run a scenario into its folder: `log.csv`, `summary.json`, `plots/`, and frames or the
/// animation when asked. `stop`, when set, ends the run cleanly (whole log, `interrupted`).
/// `progress` is called every 64 frames.
pub fn run(
    req: &RunRequest,
    stop: Option<&AtomicBool>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<FinishedRun, Error> {
    let sc = &req.scenario;
    let timing = sc.timing();
    // The animation shows about 10 frames per simulated second.
    let anim_every = ((timing.fps / 10.0).round() as u64).max(1);
    let options = RunOptions {
        frames: match (req.dump_frames, req.animation) {
            (true, _) => FullFrames::Every(1),
            (false, true) => FullFrames::Every(anim_every),
            (false, false) => FullFrames::Never,
        },
        frames_by: if req.dump_frames { Param::DumpFrames } else { Param::Animation },
        windows: false,
        look_ahead: req.look_ahead,
    };
    runner::check(sc, req.measurement, &options)?;
    let (dir, gpu) = runner::folder_and_gpu(req.out.as_deref(), &sc.name, req.force, req.measurement, req.backend)?;
    let Assembled { model, mut sensor, frames: slot, report, .. } =
        runner::assemble(sc, req.measurement, gpu.as_deref(), options)?;
    let size = [sc.camera.width, sc.camera.height];
    let mut obs = RunObserver {
        slot,
        faults: (!sc.faults.is_empty()).then(|| FaultStats::new(&sc.faults)),
        dumper: if req.dump_frames { Some(FrameDumper::new(&dir)?) } else { None },
        animation: match req.animation {
            true => {
                let delay = (1000.0 * anim_every as f64 / timing.fps).round() as u32;
                Some((Animation::new(&dir.join("animation.gif"), delay, size[0], 480)?, anim_every))
            }
            false => None,
        },
        ..RunObserver::new(&dir, progress, timing.frames())?
    };
    let mut controller = model.controller;
    let started = Instant::now();
    let result = sim::run(&timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut obs, stop);
    // Finish the writers whatever happened, so files are whole.
    let dumped = obs.dumper.take().map(|d| d.finish()).transpose();
    let anim_frames = obs.animation.take().map(|(a, _)| a.finish()).transpose();
    let res = result?;
    let wall = started.elapsed().as_secs_f64();
    let label = RunLabel {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: sensor.name().to_string(),
        controller: controller.name().into(),
    };
    let mut summary = Summary::from_run(label, &res, timing.period(), wall);
    summary.rendered = report;
    if sc.has_camera() {
        let (sq, max, n) = obs.tracking;
        summary.tracking_error_px = Some(TrackingError { rms: (sq / n.max(1) as f64).sqrt(), max });
        summary.frame_size = Some(size);
    } else {
        summary.plant = Some(sc.plant.kind().to_string());
    }
    // Frames whose render was started while the one before was tracked, and the others.
    summary.look_ahead = sensor
        .rendered()
        .and_then(|r| r.look_ahead_counts())
        .map(|(frames, missed)| LookAheadCounts { frames, missed });
    summary.faults = obs.faults.as_ref().map(FaultStats::report);
    summary.frames_dumped = dumped?;
    summary.animation_frames = anim_frames?;
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    // A run stopped before its first frame has nothing to plot.
    if res.frames > 0 {
        plot_dir(&dir)?;
    }
    Ok(FinishedRun { summary, dir })
}

/// The run's observer: the log, progress, the tracking error against the true centroid, and
/// the whole frames (dumps, animation) that the rendered sensor left in the slot.
struct RunObserver<'a> {
    log: LogWriter,
    progress: &'a mut dyn FnMut(&Progress),
    frames: u64,
    switches: usize,
    started: Instant,
    /// (Σ err², max err, n) of |y − K_p x − y₀|, px.
    tracking: (f64, f64, u64),
    slot: FrameSlot,
    faults: Option<FaultStats>,
    dumper: Option<FrameDumper>,
    animation: Option<(Animation, u64)>,
}

impl<'a> RunObserver<'a> {
    /// An observer that writes `dir/log.csv` and reports progress over `frames` frames: no
    /// frames kept, no fault statistics, dumps or animation.
    fn new(dir: &std::path::Path, progress: &'a mut dyn FnMut(&Progress), frames: u64) -> Result<Self, Error> {
        Ok(RunObserver {
            log: LogWriter::create(&dir.join("log.csv"))?,
            progress,
            frames,
            switches: 0,
            started: Instant::now(),
            tracking: (0.0, 0.0, 0),
            slot: FrameSlot::default(),
            faults: None,
            dumper: None,
            animation: None,
        })
    }
}

impl Observer for RunObserver<'_> {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), smc_control::Error> {
        self.log.frame(r)?;
        self.switches += r.control.switch.is_some() as usize;
        if let Some(f) = &mut self.faults {
            f.frame(r);
        }
        let y = r.measurement.y.as_ref();
        if let Some(y) = y.filter(|_| r.sample.truth.camera.is_some()) {
            let err = (y - &r.sample.truth.y).norm();
            // (NaN where a rig does not know the truth.)
            if err.is_finite() {
                self.tracking.0 += err * err;
                self.tracking.1 = self.tracking.1.max(err);
                self.tracking.2 += 1;
            }
        }
        let frame = self.slot.lock().map_err(|_| Error::Runtime("frame slot poisoned".into()))?.take();
        if let (Some(f), Some(d)) = (&frame, &self.dumper) {
            d.push(f.clone())?;
        }
        if let Some((anim, every)) = &mut self.animation {
            anim.track((r.control.ym[0], r.control.ym[1]), y.map(|y| (y[0], y[1])));
            // The animation shows the scene without the sensor noise (where the frame came
            // clean): what a person watching wants to see, and 4× smaller as a GIF.
            if let Some(f) = frame.filter(|f| f.index.is_multiple_of(*every)) {
                anim.push(f.image)?;
            }
        }
        let n = r.sample.frame;
        if n.is_multiple_of(64) || n + 1 == self.frames {
            let fps = (n + 1) as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
            (self.progress)(&Progress { done: n + 1, frames: self.frames, fps, switches: self.switches });
        }
        Ok(())
    }
}

/// Check that `path` can be written (its folder exists and accepts a file) without leaving
/// anything behind.
fn check_writable(param: Param, path: &Path) -> Result<(), Error> {
    let at = |what: String| Error::param(param, Some(path.display().to_string()), what);
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if path.is_dir() {
        return Err(at("is a folder".into()));
    }
    if !parent.is_dir() {
        return Err(at(format!("folder {} does not exist", parent.display())));
    }
    output::probe_writable(&parent).map_err(|why| at(format!("cannot write there ({why})")))
}
