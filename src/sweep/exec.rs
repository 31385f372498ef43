//! Running a plan (or one shard of it): runs in parallel on the pool, rendered runs in
//! lock-step batches, `results.csv` streamed in run order.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::plan::{Plan, Shard};
use super::report::figures_and_report;
use super::results::{Groups, Outcome, RunRow, results_header, show};
use crate::Error;
use crate::gpu::{BackendChoice, Gpu};
use crate::lockstep::{Batcher, Lane};
use crate::output;
use crate::runner::{self, Assembled, Wants};
use crate::scenario::{Base, Model, Scenario};
use crate::sensor::Tracking;
use crate::sim::{self, FrameRecord};

fn outcome(sc: &Scenario, res: &sim::RunResult) -> Outcome {
    let (r, t) = (res.residual(), res.true_residual());
    Outcome {
        switches: res.switches.len(),
        final_q: res.final_q,
        residual: (r.rms, r.max),
        true_error: (t.rms, t.max),
        lost_frames: res.lost_frames,
        last_switch_s: res.switches.last().map(|s| s.t),
        max_e_over_phi: res.max_e_over_phi,
        misalignment_deg: misalignment_deg(sc, res),
        fault_switches: crate::faults::fault_switches(&sc.faults, res.switches.iter().map(|s| s.t)),
        identity_errors: res.identity_errors,
        estimator_resets: res.estimator_resets.len() as u64,
        resumes: res.resumes.len() as u64,
    }
}

/// [`Outcome::misalignment_deg`]: K_p at the run's final ψ against the final S_q.
fn misalignment_deg(sc: &Scenario, res: &sim::RunResult) -> Option<f64> {
    if !sc.has_camera() {
        return None;
    }
    let set = sc.precompensators().ok()?;
    let vs = sc.visual_servo();
    let t_end = res.frames.saturating_sub(1) as f64 / sc.timing.fps;
    let times: Vec<f64> = res.switches.iter().map(|s| s.t).collect();
    let kp = vs.camera.kp(vs.psi.at(t_end, &times));
    let kp = nalgebra::DMatrix::from_iterator(2, 2, kp.iter().copied());
    let m = kp * set.get(res.final_q);
    m.complex_eigenvalues().iter().map(|z| z.im.abs().atan2(z.re).to_degrees()).reduce(f64::max)
}

fn row(plan: &Plan, i: u64, result: Result<Outcome, Error>, wall_s: f64) -> RunRow {
    let (idx, seed) = plan.point(i);
    let values = plan.axes.iter().zip(&idx).map(|(a, &j)| show(&a.values[j])).collect();
    match result {
        Ok(o) => RunRow { index: i, seed, values, outcome: Some(o), wall_s, error: None },
        Err(e) => RunRow { index: i, seed, values, outcome: None, wall_s, error: Some(e.to_string()) },
    }
}

/// Run plan run `i` on its own.
fn run_one(plan: &Plan, base: &Base, gpu: Option<&Gpu>, i: u64) -> RunRow {
    let started = Instant::now();
    let result = (|| -> Result<Outcome, Error> {
        let sc: Scenario = base.with(&plan.overrides(i))?;
        let Assembled { model, mut sensor, .. } = runner::assemble(&sc, plan.measurement, gpu, Wants::default())?;
        let mut c = model.controller;
        let res = sim::run(&model.timing, &model.plant, &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), None)?;
        Ok(outcome(&sc, &res))
    })();
    row(plan, i, result, started.elapsed().as_secs_f64())
}

/// Run plan runs `batch` (rendered; at most the batcher's slots) in lock step, their windows in one GPU submission a frame
/// ([`crate::lockstep`]); the rows are the ones a run on its own gives, but for the wall time (the
/// time from the batch's start to the run's end).
pub fn run_batched(
    plan: &Plan,
    base: &Base,
    batcher: &mut Batcher<'_>,
    pool: &rayon::ThreadPool,
    batch: &[u64],
) -> Vec<RunRow> {
    let gpu = batcher.gpu();
    let mut prepared: Vec<Result<(Model, Tracking, Scenario), Error>> = batch
        .iter()
        .map(|&i| {
            let sc: Scenario = base.with(&plan.overrides(i))?;
            let (model, tracking) = runner::lane(&sc, gpu)?;
            Ok((model, tracking, sc))
        })
        .collect();
    let mut lanes: Vec<Lane<'_, _>> = prepared
        .iter_mut()
        .filter_map(|p| p.as_mut().ok())
        .map(|(m, tracking, _)| Lane::new(&m.timing, &m.plant, m.controller.as_mut(), tracking.clone()))
        .collect();
    let gpu_error = batcher.run(&mut lanes, pool).err().map(|e| e.to_string());
    // The lanes' ends, in the order of the runs that became lanes.
    let mut ended = lanes.into_iter().map(Lane::finish).collect::<Vec<_>>().into_iter();
    batch
        .iter()
        .zip(prepared)
        .map(|(&i, p)| {
            let (res, wall) = match p.map(|(_, _, sc)| (ended.next(), sc)) {
                Err(e) => (Err(e), Default::default()),
                Ok((None, _)) => (Err(Error::Runtime("batch: run missing".into())), Default::default()),
                Ok((Some((r, wall)), sc)) => match &gpu_error {
                    Some(e) => (Err(Error::Runtime(e.clone())), wall),
                    None => (r.map(|r| outcome(&sc, &r)), wall),
                },
            };
            row(plan, i, res, wall.as_secs_f64())
        })
        .collect()
}

/// A sweep to run.
#[derive(Debug, Clone)]
pub struct SweepRequest {
    /// The plan.
    pub plan: Plan,
    /// The output folder (default: a new `runs/sweep-NNNN`).
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    pub force: bool,
    /// Worker threads (default: all cores).
    pub jobs: Option<usize>,
    /// Only this shard's runs.
    pub shard: Option<Shard>,
    /// GPU backend (rendered sweeps).
    pub backend: BackendChoice,
    /// Rendered runs stepped in lock step, their windows in one GPU submission (default:
    /// [`DEFAULT_BATCH`]; 1: each run on its own, on its own thread).
    pub batch: Option<usize>,
}

/// Runs per batch when the user does not say, on every adapter (measured on lavapipe, 2 cores:
/// see the README's table; a hardware adapter renders the atlas for less).
pub const DEFAULT_BATCH: usize = 64;

/// Where a sweep stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepProgress {
    /// Runs done.
    pub done: u64,
    /// Runs in this sweep (or shard).
    pub runs: u64,
    /// Runs that failed so far.
    pub failed: u64,
}

/// What a sweep wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOutcome {
    /// Runs done.
    pub done: u64,
    /// Runs that succeeded.
    pub succeeded: u64,
    /// Runs that failed (error).
    pub failed: u64,
    /// Stopped early.
    pub interrupted: bool,
    /// Wall time, s.
    pub wall_s: f64,
    /// The folder written.
    pub dir: PathBuf,
}

/// Run a sweep (or one shard of it) into its folder. Results are written in run order as
/// batches finish, so memory stays bounded by the batch, not the sweep.
pub fn run(
    req: &SweepRequest,
    stop: Option<&AtomicBool>,
    progress: &mut dyn FnMut(&SweepProgress),
) -> Result<SweepOutcome, Error> {
    let plan = &req.plan;
    let base = Base::read(&plan.scenario)?;
    let (dir, gpu) = runner::folder_and_gpu(req.out.as_deref(), "sweep", req.force, plan.measurement, req.backend)?;
    let indices: Vec<u64> = match req.shard {
        Some(s) => (s.index - 1..plan.runs()).step_by(s.count as usize).collect(),
        None => (0..plan.runs()).collect(),
    };
    let jobs = req.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::Runtime(format!("thread pool: {e}")))?;
    output::write_atomic(&dir.join("plan.toml"), plan.to_toml().as_bytes())?;
    if let Some(s) = req.shard {
        output::write_atomic(&dir.join("shard"), format!("{}/{}\n", s.index, s.count).as_bytes())?;
    }
    let mut results = output::LineFile::with_header(&dir.join("results.csv"), &results_header(plan))?;
    let started = Instant::now();
    let (mut done, mut succeeded, mut failed, mut interrupted) = (0u64, 0u64, 0u64, false);
    let mut groups = Groups::new(plan);
    let lanes = match (&gpu, req.batch) {
        (None, _) => 1,
        (Some(_), Some(b)) => b,
        (Some(_), None) => DEFAULT_BATCH,
    };
    let mut batcher = match &gpu {
        Some(g) if lanes > 1 => Some(Batcher::new(g, lanes)?),
        _ => None,
    };
    let chunk = if batcher.is_some() { lanes } else { jobs * 4 };
    for batch in indices.chunks(chunk) {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            interrupted = true;
            break;
        }
        let rows: Vec<RunRow> = match batcher.as_mut() {
            Some(b) => run_batched(plan, &base, b, &pool, batch),
            None => pool.install(|| batch.par_iter().map(|&i| run_one(plan, &base, gpu.as_ref(), i)).collect()),
        };
        for row in rows {
            results.line(&row.csv_line(plan.success_px))?;
            done += 1;
            failed += row.error.is_some() as u64;
            succeeded += row.success(plan.success_px) as u64;
            groups.add(&row, plan.success_px);
        }
        progress(&SweepProgress { done, runs: indices.len() as u64, failed });
    }
    output::write_atomic(&dir.join("summary.csv"), groups.csv().as_bytes())?;
    let wall_s = started.elapsed().as_secs_f64();
    let outcome = SweepOutcome { done, succeeded, failed, interrupted, wall_s, dir };
    let machine = match &gpu {
        Some(g) if lanes > 1 => format!("{jobs} threads, batches of {lanes} runs, adapter {}", g.report),
        Some(g) => format!("{} threads, adapter {}", jobs, g.report),
        None => format!("{jobs} threads, ideal measurement (no GPU)"),
    };
    let shard = req.shard.map(|s| format!(", shard {}/{}", s.index, s.count)).unwrap_or_default();
    let facts =
        format!("{done} runs{shard} in {wall_s:.2} s ({:.0} runs/s) on {machine}", done as f64 / wall_s.max(1e-9));
    figures_and_report(&outcome.dir, plan, &facts)?;
    Ok(outcome)
}
