//! The vector environment's native half: N episodes in lock step (`VecLoop`).

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use smc_servo::app::runner::MeasurementKind;
use smc_servo::app::runner::batch::EpisodeBatch;
use smc_servo::app::runner::episode::Action;
use smc_servo::scenario::Scenario;
use smc_servo::vision::gpu::Gpu;

use smc_servo::servo::TrackStatus;

use crate::{PyScenario, backend, py_err};

/// A track status's code in the vector loop's arrays: its index in `TrackStatus::ALL`, whose
/// names are `_native.STATUS_NAMES` (one spelling, the library's).
fn status_code(s: &str) -> u8 {
    s.parse::<TrackStatus>().map_or(255, |t| t.code())
}

/// Every lane's state in arrays made once, with the environment, and filled in place: `reset`,
/// `step` and `observe` return the same dict, its arrays overwritten (the Python side copies
/// what it keeps).
struct StateArrays {
    dict: Py<PyDict>,
    y: Py<PyArray2<f64>>,
    ym: Py<PyArray2<f64>>,
    true_y: Py<PyArray2<f64>>,
    t: Py<PyArray1<f64>>,
    frame: Py<PyArray1<u64>>,
    status: Py<PyArray1<u8>>,
    done: Py<PyArray1<bool>>,
    psi: Py<PyArray1<f64>>,
    true_rms: Py<PyArray1<f64>>,
    residual_rms: Py<PyArray1<f64>>,
    lost_frames: Py<PyArray1<u64>>,
    switches: Py<PyArray1<u64>>,
}

/// A writable view of one of the state's arrays (contiguous: made so by [`StateArrays::new`]).
fn slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &'a mut numpy::PyReadwriteArray<'_, T, D>,
) -> PyResult<&'a mut [T]> {
    a.as_slice_mut().map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

impl StateArrays {
    fn new(py: Python<'_>, n: usize) -> PyResult<Self> {
        let pair = || PyArray2::<f64>::zeros(py, [n, 2], false).unbind();
        let one = || PyArray1::<f64>::zeros(py, n, false).unbind();
        let count = || PyArray1::<u64>::zeros(py, n, false).unbind();
        let s = StateArrays {
            dict: PyDict::new(py).unbind(),
            y: pair(),
            ym: pair(),
            true_y: pair(),
            t: one(),
            frame: count(),
            status: PyArray1::<u8>::zeros(py, n, false).unbind(),
            done: PyArray1::<bool>::zeros(py, n, false).unbind(),
            psi: one(),
            true_rms: one(),
            residual_rms: one(),
            lost_frames: count(),
            switches: count(),
        };
        let d = s.dict.bind(py);
        d.set_item("y", &s.y)?;
        d.set_item("ym", &s.ym)?;
        d.set_item("true_y", &s.true_y)?;
        d.set_item("t", &s.t)?;
        d.set_item("frame", &s.frame)?;
        d.set_item("status", &s.status)?;
        d.set_item("done", &s.done)?;
        d.set_item("psi", &s.psi)?;
        d.set_item("true_rms", &s.true_rms)?;
        d.set_item("residual_rms", &s.residual_rms)?;
        d.set_item("lost_frames", &s.lost_frames)?;
        d.set_item("switches", &s.switches)?;
        Ok(s)
    }

    /// Fill every array from the batch's lanes (a lane never reset: zeros, NaN y, done) and
    /// return the dict.
    fn fill<'py>(&self, py: Python<'py>, b: &EpisodeBatch) -> PyResult<Bound<'py, PyDict>> {
        let (mut y, mut ym, mut ty) =
            (self.y.bind(py).readwrite(), self.ym.bind(py).readwrite(), self.true_y.bind(py).readwrite());
        let (mut t, mut frame, mut status) =
            (self.t.bind(py).readwrite(), self.frame.bind(py).readwrite(), self.status.bind(py).readwrite());
        let (mut done, mut psi) = (self.done.bind(py).readwrite(), self.psi.bind(py).readwrite());
        let (mut true_rms, mut res_rms) = (self.true_rms.bind(py).readwrite(), self.residual_rms.bind(py).readwrite());
        let (mut lost, mut switches) = (self.lost_frames.bind(py).readwrite(), self.switches.bind(py).readwrite());
        let (y, ym, ty) = (slice(&mut y)?, slice(&mut ym)?, slice(&mut ty)?);
        let (t, frame, status, done, psi) =
            (slice(&mut t)?, slice(&mut frame)?, slice(&mut status)?, slice(&mut done)?, slice(&mut psi)?);
        let (true_rms, res_rms) = (slice(&mut true_rms)?, slice(&mut res_rms)?);
        let (lost, switches) = (slice(&mut lost)?, slice(&mut switches)?);
        for k in 0..b.len() {
            let pair = |v: &[f64]| if v.len() >= 2 { [v[0], v[1]] } else { [0.0; 2] };
            let Some(o) = b.observation(k) else {
                y[2 * k..2 * k + 2].fill(f64::NAN);
                ym[2 * k..2 * k + 2].fill(0.0);
                ty[2 * k..2 * k + 2].fill(0.0);
                (t[k], frame[k], status[k], done[k], psi[k]) = (0.0, 0, 255, true, 0.0);
                (true_rms[k], res_rms[k], lost[k], switches[k]) = (0.0, 0.0, 0, 0);
                continue;
            };
            let yk = o.y.as_deref().map_or([f64::NAN; 2], pair);
            y[2 * k..2 * k + 2].copy_from_slice(&yk);
            ym[2 * k..2 * k + 2].copy_from_slice(&pair(&o.ym));
            ty[2 * k..2 * k + 2].copy_from_slice(&pair(&o.true_y));
            (t[k], frame[k], status[k], done[k], psi[k]) = (o.t, o.frame, status_code(o.status), o.done, o.psi);
            (true_rms[k], res_rms[k]) = (o.so_far.true_rms, o.so_far.residual_rms);
            (lost[k], switches[k]) = (o.so_far.lost_frames, o.so_far.switches.len() as u64);
        }
        Ok(self.dict.bind(py).clone())
    }
}

/// N episodes in lock step ([`EpisodeBatch`]): one render for all per step, the GIL released.
#[pyclass(name = "VecLoop", module = "smc_servo._native")]
pub struct PyVecLoop {
    batch: Option<EpisodeBatch>,
    out: StateArrays,
}

impl PyVecLoop {
    fn batch(&mut self) -> PyResult<&mut EpisodeBatch> {
        self.batch.as_mut().ok_or_else(|| PyRuntimeError::new_err("the environment is closed"))
    }

    /// Every lane's state, in the arrays made once.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = self.batch.as_ref().ok_or_else(|| PyRuntimeError::new_err("the environment is closed"))?;
        self.out.fill(py, b)
    }
}

#[pymethods]
impl PyVecLoop {
    /// `n` lanes, rendered (the GPU opened now) or ideal.
    #[new]
    #[pyo3(signature = (n, rendered, backend="auto"))]
    fn new(py: Python<'_>, n: usize, rendered: bool, backend: &str) -> PyResult<Self> {
        let choice = self::backend(backend)?;
        let kind = if rendered { MeasurementKind::Rendered } else { MeasurementKind::Ideal };
        if n == 0 {
            return Err(PyValueError::new_err("num_envs: at least 1 (got 0)"));
        }
        let gpu = match rendered {
            true => Some(py.detach(|| Gpu::open(choice)).map_err(py_err)?),
            false => None,
        };
        Ok(PyVecLoop { batch: Some(EpisodeBatch::new(n, kind, gpu).map_err(py_err)?), out: StateArrays::new(py, n)? })
    }

    /// New episodes in lanes `which[i]` of `scenarios[i]`; returns every lane's state.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        which: Vec<usize>,
        scenarios: Vec<PyRef<'py, PyScenario>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if which.len() != scenarios.len() {
            return Err(PyValueError::new_err("reset: one scenario per env"));
        }
        let items: Vec<(usize, Scenario)> = which.into_iter().zip(scenarios.iter().map(|s| s.inner.clone())).collect();
        let b = self.batch()?;
        py.detach(|| b.reset(items)).map_err(py_err)?;
        self.state(py)
    }

    /// One step of every lane: `u` is an (n, 2) float64 array of commands, mm/s; the lanes
    /// where `hold` is true (a list of n bools) are left as they are.
    #[pyo3(signature = (u, hold=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        u: numpy::PyReadonlyArray2<'py, f64>,
        hold: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let a = u.as_array();
        let actions: Vec<Action> =
            a.outer_iter().map(|r| Action { u: r.iter().copied().collect(), switch: None }).collect();
        let b = self.batch()?;
        let hold = hold.unwrap_or_else(|| vec![false; b.len()]);
        py.detach(|| b.step_holding(actions, &hold)).map_err(py_err)?;
        self.state(py)
    }

    /// Every lane's state now.
    fn observe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.state(py)
    }

    /// The adapter in words (None when ideal).
    #[getter]
    fn adapter(&self) -> Option<String> {
        self.batch.as_ref().and_then(|b| b.gpu()).map(|g| g.report.to_string())
    }

    /// Release the episodes and the GPU.
    fn close(&mut self) {
        self.batch = None;
    }
}
