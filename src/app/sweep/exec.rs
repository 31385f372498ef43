//! Running a plan (or one shard of it): runs in parallel on the pool, rendered runs in
//! lock-step batches, `results.csv` streamed in run order.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::info::{SweepInfo, plan_hash};
use super::plan::{Plan, Shard};
use super::report::figures_and_report;
use super::results::{Groups, ResultsHeader, RunFigures, RunRow, results_header, show};
use crate::Error;
use crate::app::runner::{self, Assembled, RunOptions};
use crate::report::output;
use crate::run::lockstep::{Batcher, BorrowingLane, Lane, LaneSensor};
use crate::run::sensor::Tracking;
use crate::scenario::{Model, Scenario, ScenarioTree};
use crate::sim::{self, FrameRecord};
use crate::vision::gpu::{BackendChoice, Gpu};

fn figures(sc: &Scenario, res: &sim::RunResult) -> RunFigures {
    let (r, t, chatter) = (res.residual(), res.true_residual(), res.chatter());
    RunFigures {
        switches: res.switches.len(),
        final_q: res.final_q,
        residual: (r.rms, r.max),
        true_error: (t.rms, t.max),
        lost_frames: res.lost_frames,
        last_switch_s: res.switches.last().map(|s| s.t),
        max_e_over_phi: res.max_e_over_phi,
        misalignment_deg: misalignment_deg(sc, res),
        fault_switches: crate::scenario::faults::fault_switches(&sc.faults, res.switches.iter().map(|s| s.t)),
        identity_errors: res.identity_errors,
        estimator_resets: res.estimator_resets.len() as u64,
        resumes: res.resumes.len() as u64,
        chatter_u_rms: Some(chatter.u_rms),
        chatter_accel_rms: chatter.joint_accel_rms,
        health: res.health().status,
    }
}

/// [`RunFigures::misalignment_deg`]: K_p at the run's final ψ against the final S_q.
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

fn row(plan: &Plan, i: u64, result: Result<RunFigures, Error>, wall_s: f64) -> RunRow {
    let (idx, seed) = plan.point(i);
    let values = plan.axes.iter().zip(&idx).map(|(a, &j)| show(&a.values[j])).collect();
    match result {
        Ok(o) => RunRow { index: i, seed, values, outcome: Some(o), wall_s, error: None },
        Err(e) => RunRow { index: i, seed, values, outcome: None, wall_s, error: Some(e.to_string()) },
    }
}

/// Run plan run `i` on its own; None when `stop` cut it short (only whole runs are rows).
fn run_one(plan: &Plan, base: &ScenarioTree, gpu: Option<&Gpu>, i: u64, stop: Option<&AtomicBool>) -> Option<RunRow> {
    let started = Instant::now();
    let result = (|| -> Result<Option<RunFigures>, Error> {
        let sc: Scenario = base.with(&plan.overrides(i))?;
        let Assembled { model, mut sensor, .. } = runner::assemble(&sc, plan.measurement, gpu, RunOptions::default())?;
        let mut c = model.controller;
        let res = sim::run(&model.timing, &model.plant, &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), stop)?;
        Ok((!res.interrupted).then(|| figures(&sc, &res)))
    })();
    let wall = started.elapsed().as_secs_f64();
    // A run the stop cut short is not a row: only whole runs are written.
    result.transpose().map(|r| row(plan, i, r, wall))
}

/// Run plan runs `batch` (rendered; at most the batcher's slots) in lock step, their windows in one GPU submission a frame
/// ([`crate::run::lockstep`]); the rows are the ones a run on its own gives, but for the wall time (the
/// run's share of the batch's: the time from the batch's start to the run's end over the runs in
/// the batch).
pub fn run_batched(
    plan: &Plan,
    base: &ScenarioTree,
    batcher: &mut Batcher<'_>,
    pool: &rayon::ThreadPool,
    batch: &[u64],
    stop: Option<&AtomicBool>,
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
    let mut lanes: Vec<BorrowingLane<'_, _>> = prepared
        .iter_mut()
        .filter_map(|p| p.as_mut().ok())
        .map(|(m, tracking, _)| {
            Lane::new(&m.timing, &m.plant, m.controller.as_mut(), LaneSensor::batched(tracking.clone()))
        })
        .collect();
    let gpu_error = batcher.run_until(&mut lanes, pool, stop).err().map(|e| e.to_string());
    // A lane's wall time is its share of the batch's: the batch's time to the run's end,
    // divided by the runs that shared it.
    let share = lanes.len().max(1) as f64;
    // The lanes' ends, in the order of the runs that became lanes.
    let mut ended = lanes.into_iter().map(Lane::finish).collect::<Vec<_>>().into_iter();
    batch
        .iter()
        .zip(prepared)
        .filter_map(|(&i, p)| {
            let (res, wall) = match p.map(|(_, _, sc)| (ended.next(), sc)) {
                Err(e) => (Err(e), Default::default()),
                Ok((None, _)) => (Err(Error::Runtime("batch: run missing".into())), Default::default()),
                Ok((Some((r, wall)), sc)) => match &gpu_error {
                    Some(e) => (Err(Error::Runtime(e.clone())), wall),
                    None => (r.map(|r| (!r.interrupted).then(|| figures(&sc, &r))), wall),
                },
            };
            // A run the stop cut short is not a row: only whole runs are written.
            res.transpose().map(|r| row(plan, i, r, wall.as_secs_f64() / share))
        })
        .collect()
}

/// What a sweep writes in its folder (and `--force` removes first).
const OWNED: [&str; 8] =
    ["plan.toml", "scenario.toml", "sweep.json", "shard", "results.csv", "summary.csv", "report.html", "plots"];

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
    /// Continue the sweep in `out` (the same plan and shard), running only the runs it lacks.
    pub resume: bool,
}

impl SweepRequest {
    /// The whole plan into a new folder, with the defaults.
    pub fn new(plan: Plan) -> Self {
        SweepRequest {
            plan,
            out: None,
            force: false,
            jobs: None,
            shard: None,
            backend: BackendChoice::Auto,
            batch: None,
            resume: false,
        }
    }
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
pub struct FinishedSweep {
    /// Runs done.
    pub done: u64,
    /// Runs that succeeded.
    pub succeeded: u64,
    /// Runs that failed (error).
    pub failed: u64,
    /// Stopped early.
    pub interrupted: bool,
    /// Runs of the plan (or shard), done or not.
    pub planned: u64,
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
) -> Result<FinishedSweep, Error> {
    let plan = &req.plan;
    let base = ScenarioTree::read(&plan.scenario)?;
    let indices = shard_indices(req)?;
    let (dir, gpu, previous) = match req.resume {
        true => resume_folder(req)?,
        false => new_folder(req)?,
    };
    output::write_atomic(&dir.join("scenario.toml"), plan.scenario_toml()?.as_bytes())?;
    let jobs = req.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::Runtime(format!("thread pool: {e}")))?;
    output::write_atomic(&dir.join("plan.toml"), plan.to_toml().as_bytes())?;
    if let Some(s) = req.shard {
        output::write_atomic(&dir.join("shard"), format!("{}/{}\n", s.index, s.count).as_bytes())?;
    }
    let planned = indices.len() as u64;
    let mut info = SweepInfo::start(plan, req.shard, planned, previous.len() as u64);
    info.write(&dir)?;
    // The runs already done (a resume) are kept as written, in run order, before the new ones.
    let header = results_header(plan);
    let results_path = dir.join("results.csv");
    write_results(&results_path, &header, previous.values())?;
    let mut results = output::LineFile::append(&results_path)?;
    let todo: Vec<u64> = indices.iter().copied().filter(|i| !previous.contains_key(i)).collect();
    let started = Instant::now();
    let mut tally = Tally { done: 0, succeeded: 0, failed: 0, groups: Groups::new(plan) };
    let reader = ResultsHeader::read(plan, &header)?;
    for (&i, line) in &previous {
        tally.add(&reader.row(i, line)?, plan.success_px);
    }
    let mut new_rows: Vec<(u64, String)> = Vec::new();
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
    let stopped = || stop.is_some_and(|s| s.load(Ordering::Relaxed));
    for batch in todo.chunks(chunk) {
        if stopped() {
            break;
        }
        let rows: Vec<RunRow> = match batcher.as_mut() {
            Some(b) => run_batched(plan, &base, b, &pool, batch, stop),
            None => pool
                .install(|| batch.par_iter().filter_map(|&i| run_one(plan, &base, gpu.as_deref(), i, stop)).collect()),
        };
        for row in rows {
            let line = row.csv_line(plan.success_px);
            results.line(&line)?;
            new_rows.push((row.index, line));
            tally.add(&row, plan.success_px);
        }
        progress(&SweepProgress { done: tally.done, runs: planned, failed: tally.failed });
    }
    drop(results);
    let Tally { done, succeeded, failed, mut groups } = tally;
    let interrupted = done < planned;
    // Whole: results.csv in run order, as an uninterrupted sweep writes it (a resume appended
    // its runs after the earlier ones).
    if !previous.is_empty() && !interrupted {
        let mut all: BTreeMap<u64, String> = previous;
        all.extend(new_rows);
        write_results(&results_path, &header, all.values())?;
    }
    let mut summary = groups.csv();
    if interrupted {
        summary.insert_str(
            0,
            &format!("# interrupted: {done} of {planned} runs (smc-servo sweep --resume completes it)\n"),
        );
    }
    output::write_atomic(&dir.join("summary.csv"), summary.as_bytes())?;
    info.finish(done, interrupted);
    info.write(&dir)?;
    let wall_s = started.elapsed().as_secs_f64();
    let outcome = FinishedSweep { done, succeeded, failed, interrupted, planned, wall_s, dir };
    let machine = machine(gpu.as_deref(), jobs, lanes);
    let shard = req.shard.map(|s| format!(", shard {}/{}", s.index, s.count)).unwrap_or_default();
    let mut facts =
        format!("{done} runs{shard} in {wall_s:.2} s ({:.0} runs/s) on {machine}", done as f64 / wall_s.max(1e-9));
    if interrupted {
        facts = format!("INTERRUPTED: {done} of {planned} runs done (smc-servo sweep --resume completes it). {facts}");
    }
    figures_and_report(&outcome.dir, plan, &facts)?;
    Ok(outcome)
}

/// The runs of a sweep so far: how many, how they ended, and the summary's groups.
struct Tally {
    done: u64,
    succeeded: u64,
    failed: u64,
    groups: Groups,
}

impl Tally {
    fn add(&mut self, row: &RunRow, success_px: f64) {
        self.done += 1;
        self.failed += row.error.is_some() as u64;
        self.succeeded += row.success(success_px) as u64;
        self.groups.add(row, success_px);
    }
}

/// The runs of the plan this request runs (its shard's, or all).
fn shard_indices(req: &SweepRequest) -> Result<Vec<u64>, Error> {
    let runs = req.plan.runs();
    let indices: Vec<u64> = match req.shard {
        Some(s) => (s.index - 1..runs).step_by(s.count as usize).collect(),
        None => (0..runs).collect(),
    };
    if indices.is_empty() {
        let s = req.shard.map(|s| format!("{}/{}", s.index, s.count)).unwrap_or_default();
        let why = format!("holds no run (the plan has {runs} runs)");
        return Err(Error::param(crate::error::Param::Shard, Some(s), why));
    }
    Ok(indices)
}

/// The folder of a new sweep (with `--force`, nothing of an earlier sweep left in it to be
/// taken for this one's) and the GPU.
#[allow(clippy::type_complexity)]
fn new_folder(req: &SweepRequest) -> Result<(PathBuf, Option<std::sync::Arc<Gpu>>, BTreeMap<u64, String>), Error> {
    let (dir, gpu) = runner::folder_and_gpu(req.out.as_deref(), "sweep", req.force, req.plan.measurement, req.backend)?;
    for owned in OWNED {
        let p = dir.join(owned);
        let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
    }
    Ok((dir, gpu, BTreeMap::new()))
}

/// `results.csv` at `path`: the header, then `lines` in the order given.
fn write_results<'a>(
    path: &std::path::Path,
    header: &str,
    lines: impl Iterator<Item = &'a String>,
) -> Result<(), Error> {
    let mut text = header.to_string() + "\n";
    lines.for_each(|l| {
        text.push_str(l);
        text.push('\n');
    });
    output::write_atomic(path, text.as_bytes())
}

/// What ran the sweep, for its report.
fn machine(gpu: Option<&Gpu>, jobs: usize, lanes: usize) -> String {
    match gpu {
        Some(g) if lanes > 1 => format!("{jobs} threads, batches of {lanes} runs, adapter {}", g.report),
        Some(g) => format!("{jobs} threads, adapter {}", g.report),
        None => format!("{jobs} threads, ideal measurement (no GPU)"),
    }
}

/// The folder of a sweep to resume: its `sweep.json` must be this plan's and shard's; the runs
/// already in its `results.csv` (whole lines, by run index), and the GPU.
#[allow(clippy::type_complexity)]
fn resume_folder(req: &SweepRequest) -> Result<(PathBuf, Option<std::sync::Arc<Gpu>>, BTreeMap<u64, String>), Error> {
    use crate::error::Param;
    let Some(dir) = req.out.clone() else {
        return Err(Error::param(Param::Resume, None, "needs ⟦out⟧: the folder of the sweep to continue"));
    };
    if req.force {
        return Err(Error::param(
            Param::Resume,
            None,
            "and ⟦force⟧ contradict each other (one continues, one starts over)",
        ));
    }
    let info = SweepInfo::read(&dir)?;
    let hash = plan_hash(&req.plan);
    if info.plan_hash != hash {
        return Err(Error::input(format!(
            "{}: written by another plan (hash {}, this plan {hash}); resume with that plan, or use another folder",
            dir.display(),
            info.plan_hash
        )));
    }
    let shard = req.shard.map(|s| format!("{}/{}", s.index, s.count));
    if info.shard != shard {
        return Err(Error::input(format!(
            "{}: holds shard {}, not {}",
            dir.display(),
            info.shard.as_deref().unwrap_or("(whole plan)"),
            shard.as_deref().unwrap_or("(whole plan)")
        )));
    }
    let path = dir.join("results.csv");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| Error::input(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
    let mut lines = text.lines();
    let header = results_header(&req.plan);
    if lines.next() != Some(header.as_str()) {
        return Err(Error::input(format!("{}: its header is not this plan's", path.display())));
    }
    let mut rows = BTreeMap::new();
    // Only whole lines count (a killed sweep may leave a partial last one without its newline).
    let whole = if text.ends_with('\n') { text.lines().count() } else { text.lines().count() - 1 };
    for line in text.lines().take(whole).skip(1) {
        let index = line.split(',').next().and_then(|v| v.parse::<u64>().ok());
        match index {
            Some(i) if i < req.plan.runs() => {
                rows.insert(i, line.to_string());
            }
            _ => return Err(Error::input(format!("{}: a row that is not this plan's run: {line}", path.display()))),
        }
    }
    let gpu = runner::open_gpu(req.plan.measurement, req.backend)?;
    Ok((dir, gpu, rows))
}
