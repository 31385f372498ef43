//! The vector environment's native half: N episodes in lock step (`VecLoop`).

use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use smc_servo::gpu::Gpu;
use smc_servo::runner::MeasurementKind;
use smc_servo::runner::batch::EpisodeBatch;
use smc_servo::runner::episode::Action;
use smc_servo::scenario::Scenario;

use smc_servo::servo::TrackStatus;

use crate::{PyScenario, backend, py_err};

/// A track status's code in the vector loop's arrays: its index in `TrackStatus::ALL`, whose
/// names are `_native.STATUS_NAMES` (one spelling, the library's).
fn status_code(s: &str) -> u8 {
    s.parse::<TrackStatus>().map_or(255, |t| t.code())
}

/// N episodes in lock step ([`EpisodeBatch`]): one render for all per step, the GIL released.
#[pyclass(name = "VecLoop", module = "smc_servo._native")]
pub struct PyVecLoop {
    batch: Option<EpisodeBatch>,
}

impl PyVecLoop {
    fn batch(&mut self) -> PyResult<&mut EpisodeBatch> {
        self.batch.as_mut().ok_or_else(|| PyRuntimeError::new_err("the environment is closed"))
    }

    /// Every lane's state as arrays (lanes never reset: zeros, NaN y, done).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = self.batch.as_ref().ok_or_else(|| PyRuntimeError::new_err("the environment is closed"))?;
        let n = b.len();
        let (mut y, mut ym, mut ty) = (vec![f64::NAN; 2 * n], vec![0.0; 2 * n], vec![0.0; 2 * n]);
        let (mut t, mut frame, mut status) = (vec![0.0; n], vec![0u64; n], vec![255u8; n]);
        let (mut done, mut true_rms, mut res_rms) = (vec![true; n], vec![0.0; n], vec![0.0; n]);
        let (mut lost, mut switches, mut psi) = (vec![0u64; n], vec![0u64; n], vec![0.0; n]);
        for k in 0..n {
            let Some(o) = b.observation(k) else { continue };
            if let Some(v) = &o.y {
                y[2 * k..2 * k + 2].copy_from_slice(&v[..2]);
            }
            if o.ym.len() >= 2 {
                ym[2 * k..2 * k + 2].copy_from_slice(&o.ym[..2]);
            }
            if o.true_y.len() >= 2 {
                ty[2 * k..2 * k + 2].copy_from_slice(&o.true_y[..2]);
            }
            (t[k], frame[k], status[k], done[k], psi[k]) = (o.t, o.frame, status_code(o.status), o.done, o.psi);
            (true_rms[k], res_rms[k]) = (o.so_far.true_rms, o.so_far.residual_rms);
            (lost[k], switches[k]) = (o.so_far.lost_frames, o.so_far.switches.len() as u64);
        }
        let d = PyDict::new(py);
        let pair = |v: Vec<f64>| -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
            Ok(numpy::ndarray::Array2::from_shape_vec((n, 2), v)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?
                .into_pyarray(py))
        };
        d.set_item("y", pair(y)?)?;
        d.set_item("ym", pair(ym)?)?;
        d.set_item("true_y", pair(ty)?)?;
        d.set_item("t", PyArray1::from_vec(py, t))?;
        d.set_item("frame", PyArray1::from_vec(py, frame))?;
        d.set_item("status", PyArray1::from_vec(py, status))?;
        d.set_item("done", PyArray1::from_vec(py, done))?;
        d.set_item("psi", PyArray1::from_vec(py, psi))?;
        d.set_item("true_rms", PyArray1::from_vec(py, true_rms))?;
        d.set_item("residual_rms", PyArray1::from_vec(py, res_rms))?;
        d.set_item("lost_frames", PyArray1::from_vec(py, lost))?;
        d.set_item("switches", PyArray1::from_vec(py, switches))?;
        Ok(d)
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
        Ok(PyVecLoop { batch: Some(EpisodeBatch::new(n, kind, gpu).map_err(py_err)?) })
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
