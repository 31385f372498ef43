//! `smc_servo._native`: the Rust side of the Python package. Thin: every call goes to the
//! `smc-servo` library's own functions (the same validation, messages and results as the
//! command line); this file only converts values and errors and releases the GIL.
//!
//! Errors: `Error::Input` (a bad scenario, key, value, shape) is `ValueError`, in Python's words
//! (`backend='metal'`, not `--backend`); everything else `RuntimeError`; nothing a caller passes
//! can panic the interpreter.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use nalgebra::Vector2;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray1, PyArray3, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use smc_servo::Error;
use smc_servo::app::commands::{self, RunRequest, SceneFrame};
use smc_servo::app::runner::episode::{self, Action, Observation};
use smc_servo::app::runner::{MeasurementKind, RunOptions};
use smc_servo::app::sweep as sweeps;
use smc_servo::control::Switch;
use smc_servo::error::{Keywords, Param};
use smc_servo::run::sensor::FullFrames;
use smc_servo::scenario::{self, Scenario};
use smc_servo::servo::TrackStatus;
use smc_servo::vision::gpu::{BackendChoice, Gpu};
use smc_servo::vision::render::Renderer as FrameRenderer;
use smc_servo::vision::tracker::{SequenceTracker, TrackerConfig};

mod rig;
mod vector;

/// A switch as Python sees it: (t, k, from, to).
type SwitchTuple = (f64, usize, usize, usize);
/// What `track` returns: cx, cy, m00 and status per image.
type TrackedColumns = (Vec<f64>, Vec<f64>, Vec<u64>, Vec<String>);

/// An error as Python's exception, its message in Python's words.
fn py_err(e: Error) -> PyErr {
    match e.is_input() {
        true => PyValueError::new_err(e.render(&Keywords)),
        false => PyRuntimeError::new_err(e.render(&Keywords)),
    }
}

fn backend(name: &str) -> PyResult<BackendChoice> {
    name.parse().map_err(py_err)
}

/// The measurement named (None: the scenario's default).
fn measurement(name: Option<&str>, sc: &Scenario) -> PyResult<MeasurementKind> {
    match name {
        Some(n) => n.parse().map_err(py_err),
        None => Ok(MeasurementKind::default_for(sc)),
    }
}

fn switch_tuple(s: &Switch) -> SwitchTuple {
    (s.t, s.k, s.from, s.to)
}

// ---- scenarios ----------------------------------------------------------------------------

/// A validated scenario (the TOML format of the command line).
#[pyclass(name = "Scenario", module = "smc_servo._native", frozen)]
#[derive(Clone)]
struct PyScenario {
    inner: Scenario,
}

#[pymethods]
impl PyScenario {
    /// The built-in scenario `name` ("paper", "aligned", "faults", ...).
    #[staticmethod]
    fn builtin(name: &str) -> PyResult<Self> {
        Ok(PyScenario { inner: scenario::builtin(name).map_err(py_err)? })
    }

    /// Names and descriptions of the built-in scenarios.
    #[staticmethod]
    fn builtins() -> Vec<(String, String)> {
        scenario::builtins()
    }

    /// A scenario from TOML text, or from a file when `text` is a path to one.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        let inner = if is_path(text) {
            scenario::load(text, &[]).map_err(py_err)?
        } else {
            scenario::from_toml("scenario text", text).map_err(py_err)?
        };
        Ok(PyScenario { inner })
    }

    /// A copy with `KEY=VALUE` overrides applied (TOML values), validated.
    fn with_overrides(&self, overrides: Vec<String>) -> PyResult<Self> {
        Ok(PyScenario { inner: self.inner.with_overrides(&overrides).map_err(py_err)? })
    }

    /// A copy with one episode's settings (`scenario::EpisodeSettings`: typed, validated once;
    /// None keeps the scenario's value): the noise seed, the duration, a fixed ψ (the ψ events
    /// dropped), the reference circle's radius and phase, θ(0), the tracker's path.
    #[pyo3(signature = (*, seed=None, duration=None, psi=None, radius=None, phase=None, theta0=None, tracker=None))]
    #[allow(clippy::too_many_arguments)]
    fn with_episode(
        &self,
        seed: Option<u64>,
        duration: Option<f64>,
        psi: Option<f64>,
        radius: Option<f64>,
        phase: Option<f64>,
        theta0: Option<[f64; 2]>,
        tracker: Option<&str>,
    ) -> PyResult<Self> {
        let tracker = tracker
            .map(|t| t.parse::<scenario::TrackerPathChoice>())
            .transpose()
            .map_err(|e| PyValueError::new_err(format!("tracker: {e}")))?;
        let run = scenario::RunSettings { seed, duration, tracker };
        let settings = scenario::EpisodeSettings { run, psi, radius, phase, theta0 };
        Ok(PyScenario { inner: self.inner.with_episode(&settings).map_err(py_err)? })
    }

    /// The complete TOML of the scenario.
    fn to_toml(&self) -> String {
        self.inner.to_toml()
    }

    /// The scenario's name.
    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }

    /// Simulated duration, s.
    #[getter]
    fn duration(&self) -> f64 {
        self.inner.duration
    }

    /// The noise seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed
    }

    /// Frames per second.
    #[getter]
    fn fps(&self) -> f64 {
        self.inner.timing.fps
    }

    /// The plant's kind ("visual-servo", ...).
    #[getter]
    fn plant(&self) -> &'static str {
        self.inner.plant.kind()
    }

    /// The camera frame's (width, height), px.
    #[getter]
    fn frame_size(&self) -> (u32, u32) {
        (self.inner.camera.width, self.inner.camera.height)
    }

    /// The tracker's window side N, px.
    #[getter]
    fn window(&self) -> u32 {
        self.inner.tracker.window
    }

    /// Samples per episode (t = 0, T, … ≤ duration).
    #[getter]
    fn frames(&self) -> PyResult<u64> {
        Ok(self.inner.model().map_err(py_err)?.timing.frames())
    }

    /// Pickling: a scenario is its complete TOML (validated again when unpickled).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let from_toml = slf.get_type().getattr("from_toml")?;
        Ok((from_toml, (slf.get().inner.to_toml(),)))
    }

    /// The largest Cartesian speed the arm can reach, mm/s: the joint-speed limit times the
    /// arm's reach (what bounds an action).
    #[getter]
    fn max_speed(&self) -> f64 {
        let a = &self.inner.arm;
        a.max_joint_speed * (a.l1 + a.l2)
    }

    /// The command latency L, s.
    #[getter]
    fn latency(&self) -> f64 {
        self.inner.timing.latency
    }

    /// The output dimension l.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// θ(0), rad.
    #[getter]
    fn theta0(&self) -> (f64, f64) {
        (self.inner.arm.theta0[0], self.inner.arm.theta0[1])
    }

    /// The disc's radius, mm.
    #[getter]
    fn disc_radius(&self) -> f64 {
        self.inner.arm.disc_radius
    }

    /// The camera's intrinsics and placement (the keys of `smc_servo.CameraInfo`).
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (spec, cam) = (&self.inner.camera, self.inner.camera());
        let d = PyDict::new(py);
        d.set_item("model", if cam.lens.is_some() { "pinhole" } else { "affine" })?;
        d.set_item("mirror", cam.mirror)?;
        d.set_item("width", spec.width)?;
        d.set_item("height", spec.height)?;
        d.set_item("f0", cam.f0)?;
        d.set_item("z0", cam.z0)?;
        d.set_item("alpha", (cam.alpha[0], cam.alpha[1]))?;
        d.set_item("focal_px", (cam.f0 * cam.alpha[0], cam.f0 * cam.alpha[1]))?;
        d.set_item("centre", (cam.centre[0], cam.centre[1]))?;
        d.set_item("distance_mm", cam.f0 + cam.z0)?;
        d.set_item("axis_world", (cam.axis_world[0], cam.axis_world[1]))?;
        d.set_item("psi0", spec.psi.initial)?;
        d.set_item("tilt", (spec.tilt[0], spec.tilt[1]))?;
        let k = spec.distortion;
        d.set_item("distortion", (k[0], k[1], k[2], k[3], k[4]))?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!("Scenario({:?}, duration={}, seed={})", self.inner.name, self.inner.duration, self.inner.seed)
    }
}

// ---- runs and sweeps ----------------------------------------------------------------------

/// A CSV file as columns: numbers as float64 arrays (empty cells NaN), others as lists of str.
fn csv_columns<'py>(py: Python<'py>, path: &Path) -> PyResult<Bound<'py, PyDict>> {
    let mut rd =
        csv::Reader::from_path(path).map_err(|e| PyRuntimeError::new_err(format!("{}: {e}", path.display())))?;
    let head: Vec<String> =
        rd.headers().map_err(|e| PyRuntimeError::new_err(e.to_string()))?.iter().map(String::from).collect();
    let mut cols: Vec<Vec<String>> = vec![Vec::new(); head.len()];
    for rec in rd.records() {
        let rec = rec.map_err(|e| PyRuntimeError::new_err(format!("{}: {e}", path.display())))?;
        for (k, c) in cols.iter_mut().enumerate() {
            c.push(rec.get(k).unwrap_or("").to_string());
        }
    }
    let out = PyDict::new(py);
    for (name, col) in head.iter().zip(cols) {
        let numbers: Option<Vec<f64>> =
            col.iter().map(|v| if v.is_empty() { Some(f64::NAN) } else { v.parse::<f64>().ok() }).collect();
        match numbers {
            Some(v) if col.iter().any(|s| !s.is_empty()) || col.is_empty() => {
                out.set_item(name, PyArray1::from_vec(py, v))?
            }
            _ => out.set_item(name, PyList::new(py, col)?)?,
        }
    }
    Ok(out)
}

/// The folder a run or sweep writes: `out`, or without it one in a temporary folder that is
/// removed when the returned guard drops.
fn out_dir(out: Option<&Path>, name: &str) -> PyResult<(PathBuf, Option<tempfile::TempDir>)> {
    match out {
        Some(d) => Ok((d.to_path_buf(), None)),
        None => {
            let t = tempfile::tempdir().map_err(|e| PyRuntimeError::new_err(format!("temporary folder: {e}")))?;
            Ok((t.path().join(name), Some(t)))
        }
    }
}

/// Whether a string argument names a file rather than holding TOML text.
fn is_path(text: &str) -> bool {
    !text.contains('\n') && (text.ends_with(".toml") || Path::new(text).is_file())
}

/// Run `f` on another thread with the GIL released, checking for Ctrl-C every 20 ms: a
/// KeyboardInterrupt sets `stop` (the run ends cleanly, its files whole) and is raised once
/// the run has returned.
fn interruptible<T: Send>(py: Python<'_>, f: impl FnOnce(&AtomicBool) -> T + Send) -> PyResult<T> {
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let h = s.spawn(|| f(&stop));
        let mut interrupt = None;
        while !h.is_finished() {
            py.detach(|| std::thread::sleep(std::time::Duration::from_millis(20)));
            if let Err(e) = py.check_signals() {
                stop.store(true, Ordering::SeqCst);
                interrupt = Some(e);
            }
        }
        let out = py.detach(|| h.join()).map_err(|_| PyRuntimeError::new_err("the run panicked"))?;
        match interrupt {
            Some(e) => Err(e),
            None => Ok(out),
        }
    })
}

/// Run a scenario as `smc-servo run` does: returns (summary JSON, log columns, run folder or
/// None). With `out` None the folder is temporary and removed.
#[pyfunction]
#[pyo3(signature = (scenario, measurement=None, out=None, backend="auto", force=false))]
fn run<'py>(
    py: Python<'py>,
    scenario: &PyScenario,
    measurement: Option<&str>,
    out: Option<PathBuf>,
    backend: &str,
    force: bool,
) -> PyResult<(String, Bound<'py, PyDict>, Option<PathBuf>)> {
    let sc = scenario.inner.clone();
    let kind = self::measurement(measurement, &sc)?;
    let choice = self::backend(backend)?;
    let (dir, _tmp) = out_dir(out.as_deref(), "run")?;
    let mut req = RunRequest::new(sc).map_err(py_err)?;
    req.measurement = kind;
    req.out = Some(dir);
    req.force = force;
    req.backend = choice;
    let outcome = interruptible(py, |stop| commands::run(&req, Some(stop), &mut |_| {}))?.map_err(py_err)?;
    let summary = serde_json::to_string(&outcome.summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let log = csv_columns(py, &outcome.dir.join("log.csv"))?;
    Ok((summary, log, out.map(|_| outcome.dir)))
}

/// Run a sweep plan (TOML text or a file) as `smc-servo sweep` does: returns (results columns,
/// summary columns, folder or None).
#[pyfunction]
#[pyo3(signature = (plan, out=None, jobs=None, batch=None, backend="auto", force=false))]
fn sweep<'py>(
    py: Python<'py>,
    plan: &str,
    out: Option<PathBuf>,
    jobs: Option<usize>,
    batch: Option<usize>,
    backend: &str,
    force: bool,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>, Option<PathBuf>)> {
    let (origin, text) = if is_path(plan) {
        let text = std::fs::read_to_string(plan)
            .map_err(|e| PyValueError::new_err(format!("{plan}: {}", smc_servo::io_reason(&e))))?;
        (plan.to_string(), text)
    } else {
        ("plan".to_string(), plan.to_string())
    };
    let plan = sweeps::Plan::parse(&origin, &text).map_err(py_err)?;
    if batch == Some(0) || jobs == Some(0) {
        return Err(PyValueError::new_err("batch and jobs must be ≥ 1"));
    }
    let (dir, _tmp) = out_dir(out.as_deref(), "sweep")?;
    let req = sweeps::SweepRequest {
        out: Some(dir),
        force,
        jobs,
        backend: self::backend(backend)?,
        batch,
        ..sweeps::SweepRequest::new(plan)
    };
    let outcome = interruptible(py, |stop| sweeps::run(&req, Some(stop), &mut |_| {}))?.map_err(py_err)?;
    let results = csv_columns(py, &outcome.dir.join("results.csv"))?;
    let summary = csv_columns(py, &outcome.dir.join("summary.csv"))?;
    Ok((results, summary, out.map(|_| outcome.dir)))
}

// ---- frames -------------------------------------------------------------------------------

/// The GPU and a frame renderer for one scenario's scene.
#[pyclass(name = "Renderer", module = "smc_servo._native", unsendable)]
struct PyRenderer {
    scenario: Scenario,
    gpu: Option<(Gpu, FrameRenderer)>,
}

impl PyRenderer {
    fn frame(
        &self,
        theta: Option<(f64, f64)>,
        psi: Option<f64>,
        noise: Option<f64>,
        seed: Option<u64>,
        frame: u64,
    ) -> PyResult<SceneFrame> {
        let theta = theta.map(|(a, b)| Vector2::new(a, b));
        SceneFrame::new(&self.scenario, theta, psi, noise, seed, frame).map_err(py_err)
    }
}

#[pymethods]
impl PyRenderer {
    /// Open the GPU (`backend` "auto", "vulkan" or "gl") for `scenario`'s scene.
    #[new]
    #[pyo3(signature = (scenario, backend="auto"))]
    fn new(scenario: &PyScenario, backend: &str) -> PyResult<Self> {
        let sc = scenario.inner.clone();
        if !sc.has_camera() {
            return Err(PyValueError::new_err(format!("the {} plant has no camera", sc.plant.kind())));
        }
        let choice = self::backend(backend)?;
        let gpu = Gpu::open(choice).map_err(py_err)?;
        let r = FrameRenderer::new(&gpu, sc.camera.width, sc.camera.height).map_err(py_err)?;
        Ok(PyRenderer { scenario: sc, gpu: Some((gpu, r)) })
    }

    /// The camera frame at joint angles θ and camera angle ψ as a (height, width, 4) uint8 RGBA
    /// array (the pixels move into numpy, no copy).
    #[pyo3(signature = (theta=None, psi=None, noise=None, seed=None, frame=0))]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        theta: Option<(f64, f64)>,
        psi: Option<f64>,
        noise: Option<f64>,
        seed: Option<u64>,
        frame: u64,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let f = self.frame(theta, psi, noise, seed, frame)?;
        let (gpu, r) = self.gpu.as_mut().ok_or_else(|| PyRuntimeError::new_err("the renderer is closed"))?;
        r.render(gpu, &f.spec, None).map_err(py_err)?;
        let img = r.read_full(gpu).map_err(py_err)?;
        let (w, h) = img.dimensions();
        let arr = Array3::from_shape_vec((h as usize, w as usize, 4), img.into_raw())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// The ground truth of the frame `render` gives for the same arguments, as JSON: K_p, y₀, the
    /// disc's analytic centroid, the pose, the noise.
    #[pyo3(signature = (theta=None, psi=None, noise=None, seed=None, frame=0))]
    fn truth(
        &self,
        theta: Option<(f64, f64)>,
        psi: Option<f64>,
        noise: Option<f64>,
        seed: Option<u64>,
        frame: u64,
    ) -> PyResult<String> {
        Ok(self.frame(theta, psi, noise, seed, frame)?.truth(&self.scenario).to_string())
    }

    /// The adapter, in words.
    #[getter]
    fn adapter(&self) -> PyResult<String> {
        let (gpu, _) = self.gpu.as_ref().ok_or_else(|| PyRuntimeError::new_err("the renderer is closed"))?;
        Ok(gpu.report.to_string())
    }

    /// Release the GPU; later calls raise RuntimeError.
    fn close(&mut self) {
        self.gpu = None;
    }

    /// Whether `close` was called.
    #[getter]
    fn closed(&self) -> bool {
        self.gpu.is_none()
    }
}

/// An image array as an RGBA image: (h, w, 4) or (h, w, 3) uint8, C-contiguous or not.
fn rgba(arr: &PyReadonlyArrayDyn<'_, u8>, which: usize) -> PyResult<image::RgbaImage> {
    let shape = arr.shape();
    if shape.len() != 3 || !(shape[2] == 3 || shape[2] == 4) || shape[0] == 0 || shape[1] == 0 {
        return Err(PyValueError::new_err(format!(
            "images[{which}]: expected a (height, width, 3 or 4) uint8 array, got shape {shape:?}"
        )));
    }
    let (h, w, c) = (shape[0], shape[1], shape[2]);
    let view = arr.as_array();
    let mut img = image::RgbaImage::new(w as u32, h as u32);
    for (y, row) in img.rows_mut().enumerate() {
        for (x, px) in row.enumerate() {
            let a = if c == 4 { view[[y, x, 3]] } else { 255 };
            *px = image::Rgba([view[[y, x, 0]], view[[y, x, 1]], view[[y, x, 2]], a]);
        }
    }
    Ok(img)
}

/// Track the red disc through images in order (the CPU path of `smc-servo track`): returns
/// (cx, cy, m00, status) lists; a lost frame has NaN centroids.
#[pyfunction]
#[pyo3(signature = (images, init=None, window=100, threshold=None))]
fn track(
    py: Python<'_>,
    images: Vec<PyReadonlyArrayDyn<'_, u8>>,
    init: Option<(f64, f64)>,
    window: u32,
    threshold: Option<u8>,
) -> PyResult<TrackedColumns> {
    let mut cfg = TrackerConfig { window, ..Default::default() };
    if let Some(t) = threshold {
        cfg.threshold = t;
    }
    commands::check_sequence(&cfg, init).map_err(py_err)?;
    let frames: Vec<image::RgbaImage> = images.iter().enumerate().map(|(i, a)| rgba(a, i)).collect::<PyResult<_>>()?;
    py.detach(|| {
        let mut tracker = SequenceTracker::new(cfg, init);
        let mut out = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (i, img) in frames.iter().enumerate() {
            let tr = tracker.track(img).map_err(|e| py_err(e.context(format!("images[{i}]"))))?.track;
            let (cx, cy) = tr.centroid.unwrap_or((f64::NAN, f64::NAN));
            out.0.push(cx);
            out.1.push(cy);
            out.2.push(tr.m00);
            out.3.push(tr.status.as_str().to_string());
        }
        Ok(out)
    })
}

// ---- the environment's loop ---------------------------------------------------------------

enum Request {
    Reset { scenario: Box<Scenario>, rendered: bool, frames: bool, windows: bool },
    Step(Action),
    Close,
}

type Reply = Result<Observation, Error>;

/// The loop of one environment on its own thread: the GPU and the library's episode
/// ([`episode::with_episode`]) live there, an episode at a time; `reset` and `step` are
/// requests and replies over channels.
#[pyclass(name = "Loop", module = "smc_servo._native")]
struct PyLoop {
    tx: Option<mpsc::Sender<Request>>,
    rx: Mutex<mpsc::Receiver<Reply>>,
    worker: Option<std::thread::JoinHandle<()>>,
    backend: BackendChoice,
}

fn worker(backend: BackendChoice, rx: mpsc::Receiver<Request>, tx: mpsc::Sender<Reply>) {
    let mut gpu: Option<Gpu> = None;
    let mut next = rx.recv().ok();
    while let Some(req) = next.take() {
        match req {
            Request::Close => return,
            Request::Step(_) => {
                let _ = tx.send(Err(Error::input("step before reset")));
                next = rx.recv().ok();
            }
            Request::Reset { scenario, rendered, frames, windows } => {
                if rendered && gpu.is_none() {
                    match Gpu::open(backend) {
                        Ok(g) => gpu = Some(g),
                        Err(e) => {
                            let _ = tx.send(Err(e));
                            next = rx.recv().ok();
                            continue;
                        }
                    }
                }
                let kind = if rendered { MeasurementKind::Rendered } else { MeasurementKind::Ideal };
                let frames = if frames { FullFrames::Every(1) } else { FullFrames::Never };
                let options = RunOptions { frames, frames_by: Param::Frames, windows, look_ahead: false };
                // Reply to the reset, then to each step, until the next reset or close.
                next = episode::with_episode(&scenario, kind, gpu.as_ref(), options, |ep| {
                    let mut ep = match ep {
                        Ok(ep) => {
                            let _ = tx.send(Ok(ep.take_observation()));
                            Some(ep)
                        }
                        Err(e) => {
                            let _ = tx.send(Err(e));
                            None
                        }
                    };
                    loop {
                        let req = rx.recv().ok()?;
                        let Request::Step(action) = req else { return Some(req) };
                        let reply = match ep.as_mut() {
                            Some(ep) => match ep.step(action) {
                                Ok(_) => Ok(ep.take_observation()),
                                Err(e) => Err(e),
                            },
                            None => Err(Error::input("the episode is over: reset first")),
                        };
                        let _ = tx.send(reply);
                    }
                });
            }
        }
    }
}

impl PyLoop {
    fn ask<'py>(&self, py: Python<'py>, req: Request) -> PyResult<Bound<'py, PyDict>> {
        let tx = self.tx.as_ref().ok_or_else(|| PyRuntimeError::new_err("the environment is closed"))?;
        tx.send(req).map_err(|_| PyRuntimeError::new_err("the environment's loop has stopped"))?;
        let stopped = || PyRuntimeError::new_err("the environment's loop has stopped");
        let reply = py.detach(|| self.rx.lock().ok().and_then(|rx| rx.recv().ok())).ok_or_else(stopped)?;
        let o = reply.map_err(py_err)?;
        let d = PyDict::new(py);
        d.set_item("t", o.t)?;
        d.set_item("frame", o.frame)?;
        d.set_item("y", o.y)?;
        d.set_item("ym", o.ym)?;
        d.set_item("true_y", o.true_y)?;
        d.set_item("theta", o.theta.to_vec())?;
        d.set_item("psi", o.psi)?;
        d.set_item("status", o.status)?;
        d.set_item("done", o.done)?;
        d.set_item("residual_rms", o.so_far.residual_rms)?;
        d.set_item("true_rms", o.so_far.true_rms)?;
        d.set_item("switches", o.so_far.switches.iter().map(switch_tuple).collect::<Vec<_>>())?;
        d.set_item("lost_frames", o.so_far.lost_frames)?;
        if let Some((r, img)) = o.window {
            let (w, h) = img.dimensions();
            let arr = Array3::from_shape_vec((h as usize, w as usize, 4), img.into_raw())
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            d.set_item("window", arr.into_pyarray(py))?;
            d.set_item("window_origin", (r.x, r.y))?;
        }
        if let Some(img) = o.image {
            let (w, h) = img.dimensions();
            let raw = Arc::try_unwrap(img).map(|i| i.into_raw()).unwrap_or_else(|a| a.as_raw().clone());
            let arr = Array3::from_shape_vec((h as usize, w as usize, 4), raw)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            d.set_item("image", arr.into_pyarray(py))?;
        }
        Ok(d)
    }
}

#[pymethods]
impl PyLoop {
    /// A loop on its own thread (the GPU is opened at the first rendered reset).
    #[new]
    #[pyo3(signature = (backend="auto"))]
    fn new(backend: &str) -> PyResult<Self> {
        let backend = self::backend(backend)?;
        let (tx, wrx) = mpsc::channel();
        let (wtx, rx) = mpsc::channel();
        let worker = std::thread::Builder::new()
            .name("smc-servo-env".into())
            .spawn(move || worker(backend, wrx, wtx))
            .map_err(|e| PyRuntimeError::new_err(format!("cannot start the loop's thread: {e}")))?;
        Ok(PyLoop { tx: Some(tx), rx: Mutex::new(rx), worker: Some(worker), backend })
    }

    /// Start an episode of `scenario` (rendered or ideal measurement; `frames`: the camera's
    /// whole frame with each observation; `windows`: the tracking window's pixels, which needs
    /// `tracker.path = "cpu"`). Returns the first observation.
    #[pyo3(signature = (scenario, rendered, frames=false, windows=false))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        scenario: &PyScenario,
        rendered: bool,
        frames: bool,
        windows: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let sc = scenario.inner.clone();
        self.ask(py, Request::Reset { scenario: Box::new(sc), rendered, frames, windows })
    }

    /// Apply the command u (mm/s) for one period; `switch` = (t, k, from, to) records a switch
    /// of the agent's monitoring function. Returns the next observation.
    #[pyo3(signature = (u, switch=None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        u: Vec<f64>,
        switch: Option<(f64, usize, usize, usize)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let switch = switch.map(|(t, k, from, to)| Switch { t, k, from, to });
        self.ask(py, Request::Step(Action { u, switch }))
    }

    /// Stop the loop's thread and release the GPU.
    fn close(&mut self, py: Python<'_>) {
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Request::Close);
        }
        if let Some(w) = self.worker.take() {
            let _ = py.detach(|| w.join());
        }
    }

    /// The backend asked for.
    #[getter]
    fn backend(&self) -> String {
        format!("{:?}", self.backend).to_lowercase()
    }
}

impl Drop for PyLoop {
    fn drop(&mut self) {
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Request::Close);
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

// ---- the vector environment's loop ----------------------------------------------------------

/// The native part of `smc_servo`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyScenario>()?;
    m.add_class::<PyRenderer>()?;
    m.add_class::<rig::PyServo>()?;
    m.add_class::<rig::PyServoStep>()?;
    m.add_class::<rig::PyTracker>()?;
    m.add_class::<rig::PyTrack>()?;
    m.add_class::<rig::PyArm>()?;
    m.add_function(wrap_pyfunction!(rig::run_rig, m)?)?;
    m.add_function(wrap_pyfunction!(rig::unsettled_warning, m)?)?;
    m.add_class::<PyLoop>()?;
    m.add_class::<vector::PyVecLoop>()?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(track, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("STATUS_NAMES", TrackStatus::ALL.map(|s| s.as_str()).to_vec())?;
    Ok(())
}
