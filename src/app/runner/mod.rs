//! Run assembly: the one place that turns a validated scenario, a measurement kind and what the
//! caller wants of the run (whole frames, window pixels, the look-ahead) into the core's model
//! and a sensor. Every cross-check between them is made here once ([`check`]), the GPU is opened
//! here ([`open_gpu`], [`folder_and_gpu`]), and the rendered sensor is built here and nowhere
//! else ([`assemble`], [`lane`] for a lock-step batch). `run`, `sweep`, `bench` and the Python
//! package all go through it; [`episode`] is a run stepped by an external policy (what a
//! Gymnasium environment needs).

pub mod batch;
pub mod episode;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::{Arc, Mutex};

use crate::Error;
use crate::error::Param;
use crate::report::output;
use crate::run::sensor::{FrameSlot, FullFrames, RenderedConfig, RenderedSensor, SensorReport, Tracking, WindowSlot};
use crate::scenario::faults::Fault;
use crate::scenario::{Model, Scenario};
use crate::sim::{IdealSensor, Measurement, Sample, Sensor};
use crate::vision::gpu::{BackendChoice, Gpu};

/// How y is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasurementKind {
    /// Render each frame and track the disc in it (visual servo only).
    Rendered,
    /// The exact output plus Gaussian noise.
    Ideal,
}

impl MeasurementKind {
    /// The scenario's default: rendered for the visual servo, ideal for plants without a camera.
    pub fn default_for(sc: &Scenario) -> Self {
        if sc.has_camera() { MeasurementKind::Rendered } else { MeasurementKind::Ideal }
    }

    /// As written in `summary.json` and plans.
    pub fn as_str(&self) -> &'static str {
        match self {
            MeasurementKind::Rendered => "rendered",
            MeasurementKind::Ideal => "ideal",
        }
    }
}

impl FromStr for MeasurementKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "rendered" => Ok(MeasurementKind::Rendered),
            "ideal" => Ok(MeasurementKind::Ideal),
            _ => Err(Error::param(Param::Measurement, Some(s.into()), "expected rendered or ideal")),
        }
    }
}

/// What a caller wants of a run besides its records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOptions {
    /// Whole frames rendered and left in the frame slot (dumps, animation, image observations).
    pub frames: FullFrames,
    /// The parameter that asked for whole frames (named when they cannot be had).
    pub frames_by: Param,
    /// The tracking window's pixels left in the window slot each frame.
    pub windows: bool,
    /// Render the next frame while this one is tracked, where the latency allows (the same
    /// results either way).
    pub look_ahead: bool,
}

impl Default for RunOptions {
    /// The records alone: no frames, no windows, no look-ahead.
    fn default() -> Self {
        RunOptions { frames: FullFrames::Never, frames_by: Param::Frames, windows: false, look_ahead: false }
    }
}

/// Every cross-check between the scenario, the measurement and what is wanted, before any GPU
/// or file is touched.
pub fn check(sc: &Scenario, kind: MeasurementKind, options: &RunOptions) -> Result<(), Error> {
    match kind {
        MeasurementKind::Rendered if !sc.has_camera() => Err(Error::param(
            Param::Measurement,
            Some("rendered".into()),
            format!("the {} plant has no camera; use ⟦measurement=ideal⟧", sc.plant.kind()),
        )),
        MeasurementKind::Rendered => {
            if options.windows && sc.tracker.path == crate::scenario::TrackerPathChoice::Gpu {
                return Err(Error::param(
                    Param::Windows,
                    None,
                    "the tracking window's pixels need tracker.path = \"cpu\" (the GPU path reads none back)",
                ));
            }
            Ok(())
        }
        MeasurementKind::Ideal => {
            if options.frames != FullFrames::Never {
                return Err(Error::param(
                    options.frames_by,
                    None,
                    "needs ⟦measurement=rendered⟧ (ideal measurement has no images)",
                ));
            }
            if options.windows {
                return Err(Error::param(
                    Param::Windows,
                    None,
                    "needs ⟦measurement=rendered⟧ (ideal measurement has no images)",
                ));
            }
            if sc.faults.iter().any(Fault::needs_frames) {
                return Err(Error::param(
                    Param::Measurement,
                    Some("ideal".into()),
                    "the scenario's faults act on the camera's frames: they need ⟦measurement=rendered⟧",
                ));
            }
            Ok(())
        }
    }
}

/// The GPU that `kind` needs: the process's device for `backend` for rendered measurement
/// ([`process_gpu`]), none for ideal.
pub fn open_gpu(kind: MeasurementKind, backend: BackendChoice) -> Result<Option<Arc<Gpu>>, Error> {
    match kind {
        MeasurementKind::Rendered => process_gpu(backend).map(Some),
        MeasurementKind::Ideal => Ok(None),
    }
}

/// The device runs and sweeps render on: opened at the first call for `backend` and kept for
/// the life of the process, so that a library's caller making run after run (Python) opens it
/// once — opening one (an instance, its adapters, a device) costs tens of ms, and a CPU
/// driver compiles each pipeline's shaders at its first draws on a device ([`Gpu::shared`]),
/// more than a short run's whole loop. A failed open is not kept.
pub fn process_gpu(backend: BackendChoice) -> Result<Arc<Gpu>, Error> {
    static OPEN: Mutex<Vec<(BackendChoice, Arc<Gpu>)>> = Mutex::new(Vec::new());
    // (Opened under the lock: two threads asking at once open one device.)
    let mut open = OPEN.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((_, g)) = open.iter().find(|(b, _)| *b == backend) {
        return Ok(g.clone());
    }
    let g = Arc::new(Gpu::open(backend)?);
    open.push((backend, g.clone()));
    Ok(g)
}

/// The output folder of a run or sweep ([`output::prepare_dir`]: `out`, else a new one under
/// `runs/` named after `name`) and the GPU that `kind` needs. Without an adapter a folder made
/// here is removed again (it is still empty), so a failed start leaves nothing behind.
pub fn folder_and_gpu(
    out: Option<&Path>,
    name: &str,
    force: bool,
    kind: MeasurementKind,
    backend: BackendChoice,
) -> Result<(PathBuf, Option<Arc<Gpu>>), Error> {
    let existed = out.is_some_and(Path::exists);
    let dir = output::prepare_dir(out, name, force)?;
    let gpu = open_gpu(kind, backend).inspect_err(|_| {
        if !existed {
            let _ = std::fs::remove_dir(&dir);
        }
    })?;
    Ok((dir, gpu))
}

/// The sensor of an assembled run.
pub enum AnySensor<'g> {
    /// Render + track.
    Rendered(Box<RenderedSensor<'g>>),
    /// The exact output plus noise.
    Ideal(IdealSensor),
}

impl AnySensor<'_> {
    fn inner(&mut self) -> &mut dyn Sensor {
        match self {
            AnySensor::Rendered(s) => s.as_mut(),
            AnySensor::Ideal(s) => s,
        }
    }

    /// The rendered sensor, if this is one.
    pub fn rendered(&self) -> Option<&RenderedSensor<'_>> {
        match self {
            AnySensor::Rendered(s) => Some(s),
            AnySensor::Ideal(_) => None,
        }
    }
}

impl Sensor for AnySensor<'_> {
    fn name(&self) -> &str {
        match self {
            AnySensor::Rendered(s) => s.name(),
            AnySensor::Ideal(s) => s.name(),
        }
    }
    fn measure(&mut self, sample: &Sample) -> Result<Measurement, smc_control::Error> {
        self.inner().measure(sample)
    }
    fn looks_ahead(&self) -> bool {
        match self {
            AnySensor::Rendered(s) => s.looks_ahead(),
            AnySensor::Ideal(s) => s.looks_ahead(),
        }
    }
    fn measure_ahead(&mut self, sample: &Sample, next: Option<&Sample>) -> Result<Measurement, smc_control::Error> {
        self.inner().measure_ahead(sample, next)
    }
}

/// A run assembled: the core's model, its sensor, and the slots where the sensor leaves what
/// was wanted of it.
pub struct Assembled<'g> {
    /// Timing, plant, controller, noise and seed.
    pub model: Model,
    /// How y is measured.
    pub sensor: AnySensor<'g>,
    /// Whole frames, when [`RunOptions::frames`] asks for them.
    pub frames: FrameSlot,
    /// The tracking window's pixels, when [`RunOptions::windows`] asks for them.
    pub windows: WindowSlot,
    /// What the summary says of the rendered sensor (None for ideal measurement).
    pub report: Option<SensorReport>,
}

/// Assemble a run of `sc` measured as `kind` (`gpu` is needed for rendered measurement: see
/// [`open_gpu`]).
pub fn assemble<'g>(
    sc: &Scenario,
    kind: MeasurementKind,
    gpu: Option<&'g Gpu>,
    options: RunOptions,
) -> Result<Assembled<'g>, Error> {
    check(sc, kind, &options)?;
    let model = sc.model()?;
    let frames: FrameSlot = Arc::new(Mutex::new(None));
    let windows: WindowSlot = Arc::new(Mutex::new(None));
    let (sensor, report) = match kind {
        MeasurementKind::Ideal => (AnySensor::Ideal(IdealSensor::new(model.measurement_sigma, model.seed)), None),
        MeasurementKind::Rendered => {
            let gpu = gpu.ok_or_else(|| Error::runtime("rendered measurement needs a GPU adapter"))?;
            let mut s = RenderedSensor::new(gpu, RenderedConfig::from_scenario(sc, gpu, options.frames))?
                .with_frame_slot(frames.clone())
                .with_look_ahead(options.look_ahead)?;
            if options.windows {
                s = s.with_window_slot(windows.clone())?;
            }
            let report = s.report();
            (AnySensor::Rendered(Box::new(s)), Some(report))
        }
    };
    Ok(Assembled { model, sensor, frames, windows, report })
}

/// The parts of a rendered run that a lock-step batch steps ([`crate::run::lockstep::Lane`]): the
/// model and the GPU-free half of the sensor.
pub fn lane(sc: &Scenario, gpu: &Gpu) -> Result<(Model, Tracking), Error> {
    check(sc, MeasurementKind::Rendered, &RunOptions::default())?;
    let tracking = Tracking::new(RenderedConfig::from_scenario(sc, gpu, FullFrames::Never))?;
    Ok((sc.model()?, tracking))
}
