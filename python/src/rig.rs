//! Your own rig from Python: the caller-stepped controller (`Servo`), the stateful tracker
//! (`Tracker`), the arm's Cartesian → joint map (`Arm`) and the loop around someone else's
//! camera and arm (`ExternalLoop`). Each wraps the library's own type: `servo::Servo`,
//! `tracker::Tracker`, `kinematics::Arm`, `commands::run_rig`.

use std::path::PathBuf;
use std::sync::Mutex;

use nalgebra::{DVector, Vector2};
use numpy::ndarray::{ArrayViewD, Ix3, s};
use numpy::{PyArray1, PyArray2, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use smc_servo::Error;
use smc_servo::app::commands::{self, RigRequest};
use smc_servo::control::{ControlStep, Controller};
use smc_servo::kinematics;
use smc_servo::plant::Flags;
use smc_servo::rig::{Rig, RigSample};
use smc_servo::servo::{Measurement, ServoStatus, TrackStatus};
use smc_servo::vision::rect::Rect;
use smc_servo::vision::tracker::{Track, Tracker, TrackerConfig};

use crate::{PyScenario, SwitchTuple, csv_columns, out_dir, py_err, switch_tuple};

/// A ValueError naming `arg`.
fn bad(arg: &str, what: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{arg}: {what}"))
}

fn finite(arg: &str, v: f64) -> PyResult<f64> {
    if v.is_finite() { Ok(v) } else { Err(bad(arg, format!("must be finite (got {v})"))) }
}

fn pair(arg: &str, v: Vec<f64>) -> PyResult<Vector2<f64>> {
    match v.as_slice() {
        [a, b] if a.is_finite() && b.is_finite() => Ok(Vector2::new(*a, *b)),
        _ => Err(bad(arg, format!("expected two finite values, got {v:?}"))),
    }
}

// ---- Servo ----------------------------------------------------------------------------------

/// A scenario's controller with the lost-target policy, stepped by the caller.
#[pyclass(name = "Servo", module = "smc_servo._native")]
pub struct PyServo {
    inner: Mutex<smc_servo::servo::Servo<Box<dyn Controller + Send>>>,
    name: String,
}

/// One step of a `Servo`.
#[pyclass(name = "ServoStep", module = "smc_servo._native", frozen)]
pub struct PyServoStep {
    control: ControlStep,
    status: ServoStatus,
    resumed: bool,
    unsettled_cycles: u32,
    unanswered: bool,
    predicted: Option<[f64; 2]>,
}

#[pymethods]
impl PyServo {
    #[new]
    fn new(scenario: &PyScenario) -> PyResult<Self> {
        let model = scenario.inner.model().map_err(py_err)?;
        let name = model.controller.name().to_string();
        let inner = smc_servo::servo::Servo::new(model.controller, model.timing.loss, model.timing.period())
            .with_latency(model.timing.latency);
        Ok(PyServo { inner: Mutex::new(inner), name })
    }

    #[pyo3(signature = (t, y=None, ambiguous=false))]
    fn step(&self, t: f64, y: Option<Vec<f64>>, ambiguous: bool) -> PyResult<PyServoStep> {
        let mut servo = self.servo()?;
        let s = servo.step_with(t, y.as_deref(), ambiguous).map_err(|e| py_err(e.into()))?;
        Ok(PyServoStep {
            control: s.control.clone(),
            status: s.status,
            resumed: s.resumed,
            unsettled_cycles: s.unsettled_cycles,
            unanswered: s.unanswered,
            predicted: s.predicted,
        })
    }

    #[getter]
    fn dim(&self) -> PyResult<usize> {
        Ok(self.servo()?.dim())
    }

    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    #[getter]
    fn period(&self) -> PyResult<f64> {
        Ok(self.servo()?.period())
    }

    #[getter]
    fn cycle_length(&self) -> PyResult<Option<usize>> {
        Ok(self.servo()?.cycle_length())
    }
}

impl PyServo {
    fn servo(&self) -> PyResult<std::sync::MutexGuard<'_, smc_servo::servo::Servo<Box<dyn Controller + Send>>>> {
        self.inner.lock().map_err(|_| PyRuntimeError::new_err("the servo is poisoned (a step panicked)"))
    }
}

fn vector<'py>(py: Python<'py>, v: &DVector<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

#[pymethods]
impl PyServoStep {
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.control.u)
    }
    #[getter]
    fn ym<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.control.ym)
    }
    #[getter]
    fn e<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.control.e)
    }
    #[getter]
    fn e_norm(&self) -> f64 {
        self.control.e_norm
    }
    #[getter]
    fn phi_m(&self) -> Option<f64> {
        self.control.phi_m
    }
    #[getter]
    fn q(&self) -> usize {
        self.control.q
    }
    #[getter]
    fn k(&self) -> usize {
        self.control.k
    }
    #[getter]
    fn rho(&self) -> f64 {
        self.control.rho
    }
    #[getter]
    fn eta_bar(&self) -> f64 {
        self.control.eta_bar
    }
    #[getter]
    fn switched(&self) -> bool {
        self.control.switch.is_some()
    }
    #[getter]
    fn switch(&self) -> Option<SwitchTuple> {
        self.control.switch.as_ref().map(switch_tuple)
    }
    #[getter]
    fn reset(&self) -> Option<&'static str> {
        self.control.reset
    }
    #[getter]
    fn status(&self) -> &'static str {
        self.status.as_str()
    }
    #[getter]
    fn resumed(&self) -> bool {
        self.resumed
    }
    #[getter]
    fn unsettled_cycles(&self) -> u32 {
        self.unsettled_cycles
    }
    #[getter]
    fn unanswered(&self) -> bool {
        self.unanswered
    }
    #[getter]
    fn predicted(&self) -> Option<(f64, f64)> {
        self.predicted.map(|p| (p[0], p[1]))
    }

    fn __repr__(&self) -> String {
        let c = &self.control;
        let phi = c.phi_m.map_or("None".to_string(), |p| format!("{p:.3}"));
        format!(
            "ServoStep({}, u={:?}, e_norm={:.3}, phi_m={phi}, q={}, k={}{})",
            self.status.as_str(),
            c.u.as_slice(),
            c.e_norm,
            c.q,
            c.k,
            if c.switch.is_some() { ", switched" } else { "" }
        )
    }
}

// ---- Tracker --------------------------------------------------------------------------------

/// The window tracker's state machine, one frame at a time.
#[pyclass(name = "Tracker", module = "smc_servo._native")]
pub struct PyTracker {
    inner: Tracker,
}

/// One frame's verdict.
#[pyclass(name = "Track", module = "smc_servo._native", frozen)]
pub struct PyTrack {
    track: Track,
}

/// The pixels of `view` (H, W, 3 or 4; its shape checked) over `rect` as an RGBA image: only
/// that part is read, a row at a time where the array's rows are contiguous.
fn rgba_part(view: &ArrayViewD<'_, u8>, rect: Rect) -> PyResult<image::RgbaImage> {
    let v = view.view().into_dimensionality::<Ix3>().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let c = v.shape()[2];
    let (x0, y0, w) = (rect.x as usize, rect.y as usize, rect.w as usize);
    let mut buf = vec![0u8; w * rect.h as usize * 4];
    for (j, out) in buf.chunks_exact_mut(w * 4).enumerate() {
        let row = v.slice(s![y0 + j, x0..x0 + w, ..]);
        match (row.as_slice(), c) {
            (Some(src), 4) => out.copy_from_slice(src),
            (Some(src), _) => {
                for (d, p) in out.chunks_exact_mut(4).zip(src.chunks_exact(3)) {
                    d[..3].copy_from_slice(p);
                    d[3] = 255;
                }
            }
            (None, _) => {
                for (i, d) in out.chunks_exact_mut(4).enumerate() {
                    for k in 0..3 {
                        d[k] = row[[i, k]];
                    }
                    d[3] = if c == 4 { row[[i, 3]] } else { 255 };
                }
            }
        }
    }
    image::RgbaImage::from_raw(rect.w, rect.h, buf).ok_or_else(|| PyRuntimeError::new_err("window buffer size"))
}

/// `arr`'s shape as an image's (H, W, 3 or 4), or a ValueError naming `arg`.
fn image_shape(arg: &str, arr: &PyReadonlyArrayDyn<'_, u8>) -> PyResult<(u32, u32)> {
    let shape = arr.shape();
    if shape.len() != 3 || !(shape[2] == 3 || shape[2] == 4) || shape[0] == 0 || shape[1] == 0 {
        return Err(bad(arg, format!("expected a (height, width, 3 or 4) uint8 array, got shape {shape:?}")));
    }
    if shape[0] > 65_535 || shape[1] > 65_535 {
        return Err(bad(arg, format!("at most 65535 px a side (got shape {shape:?})")));
    }
    Ok((shape[1] as u32, shape[0] as u32))
}

#[pymethods]
impl PyTracker {
    #[new]
    #[pyo3(signature = (width, height, window=100, threshold=40, follow_size=false, min_mass=2000, camera_fixed=false))]
    fn new(
        width: u32,
        height: u32,
        window: u32,
        threshold: u8,
        follow_size: bool,
        min_mass: u64,
        camera_fixed: bool,
    ) -> PyResult<Self> {
        let cfg = TrackerConfig { window, threshold, follow_size, min_mass, camera_fixed, ..TrackerConfig::default() };
        if width == 0 || height == 0 {
            return Err(bad("frame_size", format!("must be positive (got {width}×{height})")));
        }
        Ok(PyTracker { inner: Tracker::new(cfg, width, height).map_err(py_err)? })
    }

    #[staticmethod]
    fn for_scenario(scenario: &PyScenario) -> PyResult<Self> {
        let sc = &scenario.inner;
        let tracker = Tracker::new(sc.tracker_config(), sc.camera.width, sc.camera.height).map_err(py_err)?;
        Ok(PyTracker { inner: tracker })
    }

    fn update(&mut self, py: Python<'_>, frame: PyReadonlyArrayDyn<'_, u8>) -> PyResult<PyTrack> {
        let size = image_shape("frame", &frame)?;
        if size != self.inner.frame_size() {
            let (w, h) = self.inner.frame_size();
            return Err(bad("frame", format!("is {}×{}, the tracker expects {w}×{h}", size.0, size.1)));
        }
        let view = frame.as_array();
        let track = match self.inner.next_window() {
            // Only the window is read out of the frame.
            Some(rect) => {
                let win = rgba_part(&view, rect)?;
                self.inner.window_track(&win, (rect.x, rect.y))
            }
            None => {
                let img = rgba_part(&view, Rect { x: 0, y: 0, w: size.0, h: size.1 })?;
                py.detach(|| self.inner.update(&img)).map_err(py_err)?
            }
        };
        Ok(PyTrack { track })
    }

    fn update_window(&mut self, pixels: PyReadonlyArrayDyn<'_, u8>, origin: (i64, i64)) -> PyResult<PyTrack> {
        let (w, h) = image_shape("pixels", &pixels)?;
        let (x, y) = origin;
        let (fw, fh) = self.inner.frame_size();
        if x < 0 || y < 0 || x + w as i64 > fw as i64 || y + h as i64 > fh as i64 {
            return Err(bad("origin", format!("a {w}×{h} window at ({x}, {y}) is not inside the {fw}×{fh} frame")));
        }
        let img = rgba_part(&pixels.as_array(), Rect { x: 0, y: 0, w, h })?;
        let track = self.inner.update_window(&img, (x as u32, y as u32)).map_err(py_err)?;
        Ok(PyTrack { track })
    }

    fn start_at(&mut self, x: f64, y: f64) -> PyResult<()> {
        self.inner.start_at(finite("x", x)?, finite("y", y)?);
        Ok(())
    }

    fn doubt(&mut self) {
        self.inner.doubt();
    }

    #[pyo3(signature = (at=None))]
    fn expect(&mut self, at: Option<(f64, f64)>) -> PyResult<()> {
        let at = match at {
            Some((x, y)) => Some((finite("at", x)?, finite("at", y)?)),
            None => None,
        };
        self.inner.expect(at);
        Ok(())
    }

    #[getter]
    fn next_window(&self) -> Option<(u32, u32, u32, u32)> {
        self.inner.next_window().map(|r| (r.x, r.y, r.w, r.h))
    }

    #[getter]
    fn prediction(&self) -> Option<(f64, f64)> {
        self.inner.prediction()
    }

    #[getter]
    fn frame_size(&self) -> (u32, u32) {
        self.inner.frame_size()
    }

    #[getter]
    fn window(&self) -> u32 {
        self.inner.config().window
    }

    #[getter]
    fn threshold(&self) -> u8 {
        self.inner.threshold()
    }
}

#[pymethods]
impl PyTrack {
    #[getter]
    fn centroid(&self) -> Option<(f64, f64)> {
        self.track.centroid
    }
    #[getter]
    fn status(&self) -> &'static str {
        self.track.status.as_str()
    }
    #[getter]
    fn m00(&self) -> u64 {
        self.track.m00
    }
    #[getter]
    fn reason(&self) -> Option<&'static str> {
        self.track.reason
    }
    #[getter]
    fn ambiguous(&self) -> bool {
        self.track.ambiguous
    }
    #[getter]
    fn next_window(&self) -> Option<(u32, u32, u32, u32)> {
        self.track.next_window.map(|r| (r.x, r.y, r.w, r.h))
    }

    fn __repr__(&self) -> String {
        let t = &self.track;
        match (t.centroid, t.reason) {
            (Some((x, y)), _) => format!("Track({}, centroid=({x:.3}, {y:.3}), m00={})", t.status.as_str(), t.m00),
            (None, r) => format!("Track(lost, reason={:?}, m00={})", r.unwrap_or(""), t.m00),
        }
    }
}

// ---- Arm ------------------------------------------------------------------------------------

/// The planar two-link arm's maps.
#[pyclass(name = "Arm", module = "smc_servo._native", frozen)]
pub struct PyArm {
    inner: kinematics::Arm,
}

#[pymethods]
impl PyArm {
    #[new]
    #[pyo3(signature = (l1=300.0, l2=250.0, max_joint_speed=2.0, singular_threshold=0.05))]
    fn new(l1: f64, l2: f64, max_joint_speed: f64, singular_threshold: f64) -> PyResult<Self> {
        for (arg, v) in [("l1", l1), ("l2", l2), ("max_joint_speed", max_joint_speed)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(arg, format!("must be finite and > 0 (got {v})")));
            }
        }
        if !(singular_threshold.is_finite() && singular_threshold > 0.0 && singular_threshold < 1.0) {
            return Err(bad("singular_threshold", format!("must be in (0, 1) (got {singular_threshold})")));
        }
        Ok(PyArm { inner: kinematics::Arm { l1, l2, max_joint_speed, singular_threshold } })
    }

    #[staticmethod]
    fn for_scenario(scenario: &PyScenario) -> Self {
        PyArm { inner: scenario.inner.arm() }
    }

    fn forward<'py>(&self, py: Python<'py>, theta: Vec<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = self.inner.forward(pair("theta", theta)?);
        Ok(PyArray1::from_slice(py, x.as_slice()))
    }

    fn elbow<'py>(&self, py: Python<'py>, theta: Vec<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = self.inner.elbow(pair("theta", theta)?);
        Ok(PyArray1::from_slice(py, x.as_slice()))
    }

    fn jacobian<'py>(&self, py: Python<'py>, theta: Vec<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let j = self.inner.jacobian(pair("theta", theta)?);
        let rows = vec![vec![j[(0, 0)], j[(0, 1)]], vec![j[(1, 0)], j[(1, 1)]]];
        PyArray2::from_vec2(py, &rows).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    fn cartesian_to_joint<'py>(
        &self,
        py: Python<'py>,
        theta: Vec<f64>,
        u: Vec<f64>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, bool, bool)> {
        let c = self.inner.cartesian_to_joint(pair("theta", theta)?, pair("u", u)?);
        Ok((PyArray1::from_slice(py, c.v.as_slice()), c.saturated, c.damped))
    }

    fn manipulability(&self, theta: Vec<f64>) -> PyResult<f64> {
        Ok(self.inner.manipulability(pair("theta", theta)?))
    }

    #[getter]
    fn l1(&self) -> f64 {
        self.inner.l1
    }
    #[getter]
    fn l2(&self) -> f64 {
        self.inner.l2
    }
    #[getter]
    fn max_joint_speed(&self) -> f64 {
        self.inner.max_joint_speed
    }
    #[getter]
    fn singular_threshold(&self) -> f64 {
        self.inner.singular_threshold
    }
}

// ---- the external-plant loop ----------------------------------------------------------------

/// A rig whose camera and arm are Python callables (made canonical by `smc_servo.rig`):
/// `measure(t, frame)` → (y or None, status, ambiguous, truth or None, theta or None, psi or
/// None); `actuate(t0, t1, u)` → (saturated, damped). A Python exception stops the run and is
/// raised again once the run has returned.
struct PyRig<'py> {
    py: Python<'py>,
    measure: Bound<'py, PyAny>,
    actuate: Bound<'py, PyAny>,
    doubt: Option<Bound<'py, PyAny>>,
    raised: Option<PyErr>,
}

/// What `measure` returns, canonical.
type Reading = (Option<Vec<f64>>, String, bool, Option<Vec<f64>>, Option<Vec<f64>>, Option<f64>);

impl PyRig<'_> {
    fn fail(&mut self, e: PyErr) -> Error {
        self.raised = Some(e);
        Error::Runtime("the rig's callback raised".into())
    }
}

impl Rig for PyRig<'_> {
    fn observe(&mut self, t: f64, frame: u64) -> Result<RigSample, smc_control::Error> {
        if let Err(e) = self.py.check_signals() {
            return Err(self.fail(e).into());
        }
        let got = self.measure.call1((t, frame)).and_then(|r| r.extract::<Reading>());
        let (y, status, ambiguous, truth, theta, psi) = match got {
            Ok(r) => r,
            Err(e) => return Err(self.fail(e).into()),
        };
        let status: TrackStatus = status.parse().map_err(|m| Error::input(format!("measure: status: {m}")))?;
        let theta = match theta {
            Some(th) if th.len() == 2 => Some(Vector2::new(th[0], th[1])),
            Some(th) => {
                return Err(Error::input(format!("measure: theta: expected two joint angles, got {th:?}")).into());
            }
            None => None,
        };
        let measurement = Measurement { ambiguous, ..Measurement::new(y.map(DVector::from_vec), status) };
        Ok(RigSample { measurement, truth: truth.map(DVector::from_vec), theta, psi })
    }

    fn actuate(&mut self, t0: f64, t1: f64, u: &DVector<f64>) -> Result<Flags, smc_control::Error> {
        let got = self
            .actuate
            .call1((t0, t1, PyArray1::from_slice(self.py, u.as_slice())))
            .and_then(|r| r.extract::<(bool, bool)>());
        match got {
            Ok((saturated, damped)) => Ok(Flags { saturated, damped, ..Flags::default() }),
            Err(e) => Err(self.fail(e).into()),
        }
    }

    fn unanswered(&mut self) -> Result<(), smc_control::Error> {
        match self.doubt.as_ref().map(|d| d.call0()) {
            Some(Err(e)) => Err(self.fail(e).into()),
            _ => Ok(()),
        }
    }
}

/// Run a rig through the project's loop: returns (summary JSON, log columns, run folder or
/// None).
#[pyfunction]
#[pyo3(signature = (scenario, measure, actuate, out=None, force=false, doubt=None))]
pub fn run_rig<'py>(
    py: Python<'py>,
    scenario: &PyScenario,
    measure: Bound<'py, PyAny>,
    actuate: Bound<'py, PyAny>,
    out: Option<PathBuf>,
    force: bool,
    doubt: Option<Bound<'py, PyAny>>,
) -> PyResult<(String, Bound<'py, PyDict>, Option<PathBuf>)> {
    let (dir, _tmp) = out_dir(out.as_deref(), "rig")?;
    let req = RigRequest { scenario: scenario.inner.clone(), out: Some(dir), force };
    let mut rig = PyRig { py, measure, actuate, doubt, raised: None };
    let outcome = commands::run_rig(&req, &mut rig, None, &mut |_| {});
    if let Some(e) = rig.raised.take() {
        return Err(e);
    }
    let outcome = outcome.map_err(py_err)?;
    let summary = serde_json::to_string(&outcome.summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let log = csv_columns(py, &outcome.dir.join("log.csv"))?;
    Ok((summary, log, out.map(|_| outcome.dir)))
}

/// `smc-servo`'s words for a run whose monitor never settled.
#[pyfunction]
pub fn unsettled_warning(cycles: u32) -> String {
    commands::unsettled_warning(cycles)
}
