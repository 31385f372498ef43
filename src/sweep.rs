//! Sweeps: many runs of one base scenario over the cartesian product of axes (any scenario
//! keys) and seeds, in parallel, into one folder: `results.csv` (a row per run, streamed in run
//! order), `summary.csv` (success rate and true-error quantiles per group of categorical axis
//! values), `plan.toml` (the plan as run). `--shard I/N` runs every N-th run from the I-th and
//! writes a partial folder; [`merge`] joins partial folders into the folder the unsharded sweep
//! would have written (wall times aside).
//!
//! A run's result depends only on the plan and its index — never on the number of threads,
//! the order of execution or the shard split: the runs are independent, each deterministic for
//! its seed.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use crate::Error;
use crate::error::{At, Param};
use crate::gpu::{BackendChoice, Gpu};
use crate::lockstep::{Batcher, Lane};
use crate::output;
use crate::runner::{self, Assembled, MeasurementKind, Wants};
use crate::scenario::Model;
use crate::scenario::{Base, Scenario};
use crate::sensor::Tracking;
use crate::sim::{self, FrameRecord};

/// One axis: a scenario key and its values (TOML values, as `--set` takes them).
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The dotted scenario key.
    pub key: String,
    /// Its values, in order.
    pub values: Vec<toml::Value>,
}

impl Axis {
    /// Whether every value is a number (a numeric axis; otherwise the axis groups the summary).
    pub fn numeric(&self) -> bool {
        self.values.iter().all(|v| v.is_float() || v.is_integer())
    }

    /// Whether the axis can be the x axis of a plot: numeric, finite, more than one value.
    fn plottable(&self) -> bool {
        self.numeric() && self.values.len() > 1 && self.values.iter().all(|v| v.as_float().is_none_or(f64::is_finite))
    }
}

/// A sweep plan (`PLAN.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Built-in scenario name or file.
    pub scenario: String,
    /// How y is measured.
    pub measurement: MeasurementKind,
    /// Simulated time of each run, s (default: the scenario's).
    pub duration: Option<f64>,
    /// The seeds each point of the grid runs with.
    pub seeds: Vec<u64>,
    /// A run succeeds when its true-error RMS over the last 10 s is below this, px.
    pub success_px: f64,
    /// Overrides for every run, in the plan's order.
    pub set: Vec<(String, toml::Value)>,
    /// The axes, first the slowest-varying.
    pub axes: Vec<Axis>,
}

fn bad(origin: &str, what: String) -> Error {
    Error::input(format!("{origin}: {what}"))
}

/// A message's parameter names (`⟦measurement=ideal⟧`) as a plan writes them.
fn plan_words(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let (Some(i), Some(j)) = (rest.find('⟦'), rest.find('⟧')) {
        if j < i {
            break;
        }
        out.push_str(&rest[..i]);
        match rest[i + '⟦'.len_utf8()..j].split_once('=') {
            Some((k, v)) => out.push_str(&format!("{k} = \"{v}\"")),
            None => out.push_str(&rest[i + '⟦'.len_utf8()..j]),
        }
        rest = &rest[j + '⟧'.len_utf8()..];
    }
    out.push_str(rest);
    out
}

impl Plan {
    /// Parse a plan; every key is checked, and every run's scenario is validated (so a bad
    /// value is found before any run starts).
    pub fn parse(origin: &str, text: &str) -> Result<Self, Error> {
        let mut t: toml::Table = toml::from_str(text).map_err(|e| {
            let msg = e.message().lines().next().unwrap_or("invalid TOML").trim().to_string();
            bad(origin, msg)
        })?;
        let scenario = match t.remove("scenario") {
            Some(toml::Value::String(s)) => s,
            None => "paper".into(),
            Some(v) => {
                return Err(bad(origin, format!("key `scenario`: expected a name or file, got {}", v.type_str())));
            }
        };
        let measurement = match t.remove("measurement") {
            Some(toml::Value::String(s)) if s == "ideal" => MeasurementKind::Ideal,
            Some(toml::Value::String(s)) if s == "rendered" => MeasurementKind::Rendered,
            None => MeasurementKind::Ideal,
            Some(v) => {
                return Err(bad(origin, format!("key `measurement`: expected \"ideal\" or \"rendered\", got {v}")));
            }
        };
        let number = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
        let duration = match t.remove("duration") {
            None => None,
            Some(v) => match number(&v) {
                Some(d) if d.is_finite() && d > 0.0 => Some(d),
                _ => {
                    return Err(bad(origin, format!("key `duration`: must be a positive number of seconds (got {v})")));
                }
            },
        };
        let seeds = match t.remove("seeds") {
            None => vec![1],
            Some(toml::Value::Integer(n)) if n >= 1 => (1..=n as u64).collect(),
            Some(toml::Value::Array(a)) if !a.is_empty() => a
                .iter()
                .map(|v| v.as_integer().filter(|i| *i >= 0).map(|i| i as u64))
                .collect::<Option<Vec<u64>>>()
                .ok_or_else(|| bad(origin, "key `seeds`: a list of non-negative integers".into()))?,
            Some(v) => return Err(bad(origin, format!("key `seeds`: a count ≥ 1 or a non-empty list (got {v})"))),
        };
        let success_px = match t.remove("success_px") {
            None => 5.0,
            Some(v) => match number(&v) {
                Some(s) if s.is_finite() && s > 0.0 => s,
                _ => return Err(bad(origin, format!("key `success_px`: must be > 0 (got {v})"))),
            },
        };
        let set = match t.remove("set") {
            None => Vec::new(),
            Some(toml::Value::Table(s)) => s.into_iter().collect(),
            Some(_) => return Err(bad(origin, "key `set`: must be a table of scenario keys".into())),
        };
        let axes = match t.remove("axes") {
            None => Vec::new(),
            Some(toml::Value::Table(a)) => {
                a.into_iter().map(|(key, v)| axis(origin, key, v)).collect::<Result<Vec<Axis>, Error>>()?
            }
            Some(_) => return Err(bad(origin, "key `axes`: must be a table of scenario keys".into())),
        };
        if let Some(k) = t.keys().next() {
            return Err(bad(
                origin,
                format!("unknown key `{k}` (scenario, measurement, duration, seeds, success_px, set, axes)"),
            ));
        }
        for key in ["seed", "duration"] {
            if axes.iter().any(|a| a.key == key) || set.iter().any(|(k, _)| k == key) {
                return Err(bad(origin, format!("key `{key}`: set it with the plan's own `{key}s`/`duration`")));
            }
        }
        let plan = Plan { scenario, measurement, duration, seeds, success_px, set, axes };
        let base = Base::read(&plan.scenario)?;
        for i in 0..plan.runs() {
            let sc = base.with(&plan.overrides(i)).map_err(|e| plan.blame(origin, i, e))?;
            runner::check(&sc, plan.measurement, &Wants::default()).map_err(|e| plan.blame(origin, i, e))?;
        }
        Ok(plan)
    }

    /// An error of run i's scenario as the plan's: at the axis or `set` entry whose key it
    /// names (`axes."camera.psi.initial"`), at `measurement` when the measurement does not fit.
    fn blame(&self, origin: &str, i: u64, e: Error) -> Error {
        let context = format!("run {i} ({})", self.label(i));
        let Some(input) = e.as_input() else { return bad(origin, format!("{context}: {e}")) };
        // Scenario paths write list entries as `faults[0]`, overrides as `faults.0`.
        let dotted = |k: &str| k.replace('[', ".").replace(']', "");
        let named = match &input.at {
            Some(At::Key { key, .. }) => Some(dotted(key)),
            Some(At::Override(o)) => Some(o.split('=').next().unwrap_or(o).trim().to_string()),
            _ => None,
        };
        let plan_key = named.and_then(|k| {
            let hit = |p: &str| k == p || k.starts_with(&format!("{p}."));
            let axis = self.axes.iter().find(|a| hit(&a.key)).map(|a| format!("axes.\"{}\"", a.key));
            axis.or_else(|| self.set.iter().find(|(p, _)| hit(p)).map(|(p, _)| format!("set.\"{p}\"")))
        });
        let what = plan_words(&input.what);
        match (&input.at, plan_key) {
            (Some(At::Key { key, .. }), Some(pk)) => {
                Error::at(At::PlanKey { origin: origin.into(), key: pk }, format!("{context}: key `{key}`: {what}"))
            }
            (_, Some(pk)) => Error::at(At::PlanKey { origin: origin.into(), key: pk }, format!("{context}: {what}")),
            (Some(At::Param { param: Param::Measurement, .. }), None) => Error::at(
                At::PlanKey { origin: origin.into(), key: "measurement".into() },
                format!("{context}: {what}"),
            ),
            _ => bad(origin, format!("{context}: {e}")),
        }
    }

    /// Number of runs: the product of the axes' lengths times the seeds.
    pub fn runs(&self) -> u64 {
        self.axes.iter().map(|a| a.values.len() as u64).product::<u64>() * self.seeds.len() as u64
    }

    /// Run i's index into each axis and its seed (the last axis varies fastest, seeds fastest
    /// of all).
    pub fn point(&self, mut i: u64) -> (Vec<usize>, u64) {
        let seed = self.seeds[(i % self.seeds.len() as u64) as usize];
        i /= self.seeds.len() as u64;
        let mut idx = vec![0; self.axes.len()];
        for (k, a) in self.axes.iter().enumerate().rev() {
            idx[k] = (i % a.values.len() as u64) as usize;
            i /= a.values.len() as u64;
        }
        (idx, seed)
    }

    /// The `KEY=VALUE` overrides of run i: the plan's `set`, its axis values, duration and seed.
    /// `kind` keys go first, since setting a section's kind starts that section afresh.
    pub fn overrides(&self, i: u64) -> Vec<String> {
        let (idx, seed) = self.point(i);
        let pairs = self
            .set
            .iter()
            .map(|(k, v)| (k, v))
            .chain(self.axes.iter().zip(&idx).map(|(a, &j)| (&a.key, &a.values[j])));
        let (kinds, rest): (Vec<_>, Vec<_>) = pairs.partition(|(k, _)| k.ends_with(".kind"));
        let mut o: Vec<String> = kinds.into_iter().chain(rest).map(|(k, v)| format!("{k}={v}")).collect();
        o.extend(self.duration.map(|d| format!("duration={d:?}")));
        o.push(format!("seed={seed}"));
        o
    }

    fn label(&self, i: u64) -> String {
        let (idx, seed) = self.point(i);
        let mut s: Vec<String> =
            self.axes.iter().zip(&idx).map(|(a, &j)| format!("{} = {}", a.key, a.values[j])).collect();
        s.push(format!("seed = {seed}"));
        s.join(", ")
    }

    /// The plan as TOML (what `plan.toml` holds; parsing it gives this plan back).
    pub fn to_toml(&self) -> String {
        let mut t = toml::Table::new();
        t.insert("scenario".into(), self.scenario.clone().into());
        t.insert("measurement".into(), self.measurement.as_str().into());
        if let Some(d) = self.duration {
            t.insert("duration".into(), d.into());
        }
        t.insert("seeds".into(), toml::Value::Array(self.seeds.iter().map(|s| (*s as i64).into()).collect()));
        t.insert("success_px".into(), self.success_px.into());
        t.insert("set".into(), toml::Value::Table(self.set.iter().cloned().collect()));
        let axes: toml::Table =
            self.axes.iter().map(|a| (a.key.clone(), toml::Value::Array(a.values.clone()))).collect();
        t.insert("axes".into(), toml::Value::Table(axes));
        toml::to_string_pretty(&t).unwrap_or_default()
    }
}

/// An axis from its TOML: a list of values, or `{ from, to, steps, endpoint }`.
fn axis(origin: &str, key: String, v: toml::Value) -> Result<Axis, Error> {
    let values = match v {
        toml::Value::Array(a) if !a.is_empty() => a,
        toml::Value::Array(_) => return Err(bad(origin, format!("axis `{key}`: empty"))),
        toml::Value::Table(r) => {
            let num = |k: &str| r.get(k).and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
            let (Some(from), Some(to)) = (num("from"), num("to")) else {
                return Err(bad(origin, format!("axis `{key}`: a range needs numbers `from` and `to`")));
            };
            let steps = r.get("steps").and_then(|s| s.as_integer()).filter(|s| *s >= 1);
            let Some(steps) = steps else {
                return Err(bad(origin, format!("axis `{key}`: a range needs an integer `steps` ≥ 1")));
            };
            let endpoint = r.get("endpoint").and_then(|e| e.as_bool()).unwrap_or(true);
            if let Some(k) = r.keys().find(|k| !["from", "to", "steps", "endpoint"].contains(&k.as_str())) {
                return Err(bad(origin, format!("axis `{key}`: unknown key `{k}` (from, to, steps, endpoint)")));
            }
            if !from.is_finite() || !to.is_finite() {
                return Err(bad(origin, format!("axis `{key}`: `from` and `to` must be finite")));
            }
            let n = steps as usize;
            let div = if endpoint { (n.max(2) - 1) as f64 } else { n as f64 };
            (0..n)
                .map(|k| toml::Value::Float(if n == 1 { from } else { from + (to - from) * k as f64 / div }))
                .collect()
        }
        other => return Err(bad(origin, format!("axis `{key}`: a list or a range table, got {}", other.type_str()))),
    };
    Ok(Axis { key, values })
}

/// What one run gave (a failed run is a row too, with its error).
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    /// Run index in the plan.
    pub index: u64,
    /// The seed.
    pub seed: u64,
    /// The axis values (as in `plan.toml`).
    pub values: Vec<String>,
    /// Switches, final q, measured-|e| RMS and max, true-error RMS and max, lost frames.
    pub outcome: Option<Outcome>,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run failed.
    pub error: Option<String>,
}

/// The figures of a run that finished.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Switches of the pre-compensator.
    pub switches: usize,
    /// Index of the pre-compensator at the end.
    pub final_q: usize,
    /// RMS / max of the measured |e| over the last 10 s.
    pub residual: (f64, f64),
    /// RMS / max of the true error |y_true − y_m| over the last 10 s.
    pub true_error: (f64, f64),
    /// Frames without a measurement.
    pub lost_frames: u64,
    /// Time of the last switch, s (None: no switch).
    pub last_switch_s: Option<f64>,
    /// The largest |e| / φ_m over the run's measured samples (None without a monitoring
    /// function).
    pub max_e_over_phi: Option<f64>,
    /// How far the final S_q is from K_p⁻¹'s direction: the largest |arg λ| over the
    /// eigenvalues λ of K_p S_q at the end, degrees (0: aligned; −K_p S_q is Hurwitz below
    /// 90°). Only for the visual servo with a pre-compensator set.
    pub misalignment_deg: Option<f64>,
}

impl RunRow {
    /// Whether the run ended normally with a true-error RMS below `success_px`.
    pub fn success(&self, success_px: f64) -> bool {
        self.error.is_none() && self.outcome.is_some_and(|o| o.true_error.0 < success_px)
    }

    fn csv_line(&self, success_px: f64) -> String {
        let mut l = format!("{}", self.index);
        for v in &self.values {
            let _ = write!(l, ",{}", csv_field(v));
        }
        let _ = write!(l, ",{}", self.seed);
        match &self.outcome {
            Some(o) => {
                let opt = |v: Option<f64>, digits: usize| v.map(|v| format!("{v:.digits$}")).unwrap_or_default();
                let _ = write!(
                    l,
                    ",{},{},{:.6},{:.6},{:.6},{:.6},{},{},{},{}",
                    o.switches,
                    o.final_q,
                    o.residual.0,
                    o.residual.1,
                    o.true_error.0,
                    o.true_error.1,
                    o.lost_frames,
                    opt(o.last_switch_s, 4),
                    opt(o.max_e_over_phi, 6),
                    opt(o.misalignment_deg, 3),
                );
            }
            None => l.push_str(",,,,,,,,,,"),
        }
        let _ = write!(
            l,
            ",{},{:.4},{}",
            self.success(success_px) as u8,
            self.wall_s,
            csv_field(self.error.as_deref().unwrap_or(""))
        );
        l
    }
}

/// An axis value as written in `results.csv`: strings bare, other values as TOML writes them.
fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// The header of `results.csv` for a plan.
pub fn results_header(plan: &Plan) -> String {
    let mut cols = vec!["run".to_string()];
    cols.extend(plan.axes.iter().map(|a| a.key.clone()));
    cols.extend(
        [
            "seed",
            "switches",
            "final_q",
            "residual_rms",
            "residual_max",
            "true_rms",
            "true_max",
            "lost_frames",
            "last_switch_s",
            "max_e_over_phi",
            "misalignment_deg",
            "success",
            "wall_s",
            "error",
        ]
        .map(String::from),
    );
    cols.iter().map(|c| csv_field(c)).collect::<Vec<_>>().join(",")
}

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
    }
}

/// [`Outcome::misalignment_deg`]: K_p at the run's final ψ against the final S_q.
fn misalignment_deg(sc: &Scenario, res: &sim::RunResult) -> Option<f64> {
    if !matches!(sc.plant, crate::scenario::PlantSpec::VisualServo(_)) {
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

/// Which runs a shard does: I of N (I counts from 1), every N-th run from the I-th.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// I, 1..=N.
    pub index: u64,
    /// N.
    pub count: u64,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or("expected I/N, e.g. 2/8")?;
        let (i, n): (u64, u64) =
            (i.trim().parse().map_err(|_| "I is not a number")?, n.trim().parse().map_err(|_| "N is not a number")?);
        if n == 0 || i == 0 || i > n {
            return Err(format!("{i}/{n}: need 1 ≤ I ≤ N"));
        }
        Ok(Shard { index: i, count: n })
    }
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
    /// [`default_batch`] for the adapter; 1: each run on its own, on its own thread).
    pub batch: Option<usize>,
}

/// Most runs in one batch: the atlas keeps a background layer of a whole frame per run
/// (1.2 MB at 640×480), and adapters allow 256 array layers at least.
pub const MAX_BATCH: usize = 256;

/// Runs per batch when the user does not say (see [`default_batch`]).
pub const DEFAULT_BATCH: usize = 64;

/// Runs per batch when the user does not say: [`DEFAULT_BATCH`] on every adapter (measured on
/// lavapipe, 2 cores: see the README's table; a hardware adapter renders the atlas for less).
pub fn default_batch(_gpu: &Gpu) -> usize {
    DEFAULT_BATCH
}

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
    let existed = req.out.as_ref().is_some_and(|d| d.exists());
    let dir = output::prepare_dir(req.out.as_deref(), "sweep", req.force)?;
    let gpu = runner::open_gpu_for_folder(plan.measurement, req.backend, &dir, !existed)?;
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
        (Some(g), None) => default_batch(g),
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

/// `plots/true_rms.png` (true-error RMS against the first numeric axis, a line per group of
/// categorical values), `plots/success.png` (success rate per group) and `report.html` (one
/// self-contained page: the plots embedded, the summary table, the plan, the facts of the run),
/// all from `results.csv`.
pub fn figures_and_report(dir: &Path, plan: &Plan, facts: &str) -> Result<(), Error> {
    let text = std::fs::read_to_string(dir.join("results.csv"))
        .map_err(|e| Error::Runtime(format!("{}: {}", dir.join("results.csv").display(), crate::io_reason(&e))))?;
    let x_axis = plan.axes.iter().position(Axis::plottable);
    let cats: Vec<usize> = (0..plan.axes.len()).filter(|&k| !plan.axes[k].numeric()).collect();
    let mut groups = Groups::new(plan);
    // (series, x) → true-error RMS values.
    let mut points: BTreeMap<(String, u64), (f64, Vec<f64>)> = BTreeMap::new();
    // group → (misalignment, true-error RMS) of every run that has one.
    let mut misaligned: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let index: u64 = line.split(',').next().and_then(|v| v.parse().ok()).unwrap_or(0);
        let row = parse_row(plan, index, line)?;
        groups.add(&row, plan.success_px);
        let name = if cats.is_empty() {
            "all".to_string()
        } else {
            cats.iter().map(|&k| row.values[k].clone()).collect::<Vec<_>>().join(" · ")
        };
        if let Some(o) = row.outcome
            && let Some(m) = o.misalignment_deg
        {
            misaligned.entry(name.clone()).or_default().push((m, o.true_error.0));
        }
        let (Some(ax), Some(o)) = (x_axis, row.outcome) else { continue };
        let (idx, _) = plan.point(index);
        let x = plan.axes[ax].values[idx[ax]]
            .as_float()
            .or_else(|| plan.axes[ax].values[idx[ax]].as_integer().map(|i| i as f64))
            .unwrap_or(0.0);
        points.entry((name, idx[ax] as u64)).or_insert((x, Vec::new())).1.push(o.true_error.0);
    }
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)
        .map_err(|e| Error::Runtime(format!("{}: {}", plots.display(), crate::io_reason(&e))))?;
    let mut images = Vec::new();
    if let Some(ax) = x_axis {
        let key = &plan.axes[ax].key;
        let degrees = key.contains("psi");
        let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for ((name, _), (x, mut v)) in points {
            v.sort_by(f64::total_cmp);
            let x = if degrees { x.to_degrees() } else { x };
            series.entry(name).or_default().push((x, v[v.len() / 2]));
        }
        let series: Vec<(String, Vec<(f64, f64)>)> = series.into_iter().collect();
        let label = if degrees { format!("{key} [°]") } else { key.clone() };
        let path = plots.join("true_rms.png");
        crate::plot::sweep_lines(&series, &label, plan.success_px, &path)?;
        images.push(("True-error RMS against ".to_string() + key, path));
    }
    if !misaligned.is_empty() {
        let series: Vec<(String, Vec<(f64, f64)>)> = misaligned.into_iter().collect();
        let path = plots.join("true_rms_vs_misalignment.png");
        crate::plot::sweep_scatter(&series, plan.success_px, &path)?;
        images.push(("True-error RMS against the final S_q's misalignment".to_string(), path));
    }
    let rates: Vec<(String, f64)> = groups
        .groups
        .iter()
        .map(|(k, (n, ok, _))| {
            (if k.is_empty() { "all".to_string() } else { k.join(" · ") }, *ok as f64 / (*n).max(1) as f64)
        })
        .collect();
    let path = plots.join("success.png");
    crate::plot::sweep_bars(&rates, &path)?;
    images.push(("Success rate".to_string(), path));
    let summary = groups.csv();
    output::write_atomic(&dir.join("report.html"), report_html(plan, facts, &summary, &images)?.as_bytes())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The report page: nothing external (the PNGs inline as data URLs).
fn report_html(plan: &Plan, facts: &str, summary_csv: &str, images: &[(String, PathBuf)]) -> Result<String, Error> {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>smc-servo sweep</title>\n<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}th{background:#eee}td:first-child,th:first-child{text-align:left}pre{background:#f6f6f6;padding:1em;overflow-x:auto}img{max-width:100%}</style></head><body>\n",
    );
    let _ = writeln!(h, "<h1>smc-servo sweep</h1>\n<p>{}</p>", escape(facts));
    let _ = writeln!(
        h,
        "<p>Success: the run ended normally and its true-error RMS over the last 10 s is below {} px.</p>",
        plan.success_px
    );
    h.push_str("<h2>Summary</h2>\n<table>\n");
    for (i, line) in summary_csv.lines().enumerate() {
        let cells: Vec<String> = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(line.as_bytes())
            .records()
            .next()
            .and_then(|r| r.ok())
            .map(|r| r.iter().map(escape).collect())
            .unwrap_or_default();
        let tag = if i == 0 { "th" } else { "td" };
        let _ = writeln!(h, "<tr>{}</tr>", cells.iter().map(|c| format!("<{tag}>{c}</{tag}>")).collect::<String>());
    }
    h.push_str("</table>\n");
    for (title, path) in images {
        let bytes =
            std::fs::read(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
        let _ = writeln!(
            h,
            "<h2>{}</h2>\n<img alt=\"{0}\" src=\"data:image/png;base64,{}\">",
            escape(title),
            base64(&bytes)
        );
    }
    let _ = writeln!(
        h,
        "<h2>Plan</h2>\n<pre>{}</pre>\n<p>Rows of every run: <code>results.csv</code>; groups: <code>summary.csv</code>.</p>\n</body></html>",
        escape(&plan.to_toml())
    );
    Ok(h)
}

/// Standard base64 (RFC 4648), for the report's inline images.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// Success rates and true-error quantiles grouped by the categorical axes' values.
struct Groups {
    keys: Vec<usize>,
    names: Vec<String>,
    groups: BTreeMap<Vec<String>, (u64, u64, Vec<f64>)>,
}

impl Groups {
    fn new(plan: &Plan) -> Self {
        let keys: Vec<usize> = (0..plan.axes.len()).filter(|&k| !plan.axes[k].numeric()).collect();
        let names = keys.iter().map(|&k| plan.axes[k].key.clone()).collect();
        Groups { keys, names, groups: BTreeMap::new() }
    }

    fn add(&mut self, row: &RunRow, success_px: f64) {
        let key: Vec<String> = self.keys.iter().map(|&k| row.values[k].clone()).collect();
        let g = self.groups.entry(key).or_default();
        g.0 += 1;
        g.1 += row.success(success_px) as u64;
        if let Some(o) = row.outcome {
            g.2.push(o.true_error.0);
        }
    }

    fn csv(&mut self) -> String {
        let mut s = self.names.iter().map(|n| csv_field(n)).collect::<Vec<_>>().join(",");
        if !s.is_empty() {
            s.push(',');
        }
        s.push_str("runs,succeeded,success_rate,true_rms_p50,true_rms_p90,true_rms_max\n");
        for (key, (n, ok, v)) in &mut self.groups {
            v.sort_by(f64::total_cmp);
            let q = |p: f64| {
                if v.is_empty() {
                    String::new()
                } else {
                    format!("{:.6}", v[((v.len() - 1) as f64 * p).round() as usize])
                }
            };
            for k in key.iter() {
                let _ = write!(s, "{},", csv_field(k));
            }
            let _ = writeln!(s, "{n},{ok},{:.4},{},{},{}", *ok as f64 / (*n).max(1) as f64, q(0.5), q(0.9), q(1.0));
        }
        s
    }
}

/// Join the partial folders of a sharded sweep (the same plan, every run exactly once) into
/// `out`: `results.csv` in run order (as the unsharded sweep writes it), `summary.csv`,
/// `plan.toml`.
pub fn merge(dirs: &[PathBuf], out: &Path, force: bool) -> Result<u64, Error> {
    let mut plan_text: Option<(String, &Path)> = None;
    let mut rows: BTreeMap<u64, String> = BTreeMap::new();
    let mut header = String::new();
    for d in dirs {
        let read = |name: &str| {
            std::fs::read_to_string(d.join(name))
                .map_err(|e| Error::input(format!("{}: {}", d.join(name).display(), crate::io_reason(&e))))
        };
        let p = read("plan.toml")?;
        match &plan_text {
            Some((first, from)) if *first != p => {
                return Err(Error::input(format!(
                    "{}: a different plan from {} (merge only shards of one sweep)",
                    d.display(),
                    from.display()
                )));
            }
            Some(_) => {}
            None => plan_text = Some((p, d)),
        }
        let text = read("results.csv")?;
        let mut lines = text.lines();
        header = lines.next().unwrap_or("").to_string();
        for l in lines {
            let i: u64 = l.split(',').next().and_then(|v| v.parse().ok()).ok_or_else(|| {
                Error::input(format!("{}: a row without a run index", d.join("results.csv").display()))
            })?;
            if rows.insert(i, l.to_string()).is_some() {
                return Err(Error::input(format!("{}: run {i} is in more than one folder", d.display())));
            }
        }
    }
    let Some((plan_text, _)) = plan_text else { return Err(Error::input("merge: no folders given")) };
    let plan = Plan::parse("plan.toml", &plan_text)?;
    if let Some(missing) = (0..plan.runs()).find(|i| !rows.contains_key(i)) {
        return Err(Error::input(format!("merge: run {missing} of {} is in none of the folders", plan.runs())));
    }
    let dir = output::prepare_dir(Some(out), "sweep", force)?;
    let mut groups = Groups::new(&plan);
    let mut text = header.clone();
    text.push('\n');
    for (i, l) in &rows {
        text.push_str(l);
        text.push('\n');
        groups.add(&parse_row(&plan, *i, l)?, plan.success_px);
    }
    output::write_atomic(&dir.join("plan.toml"), plan_text.as_bytes())?;
    output::write_atomic(&dir.join("results.csv"), text.as_bytes())?;
    output::write_atomic(&dir.join("summary.csv"), groups.csv().as_bytes())?;
    figures_and_report(&dir, &plan, &format!("{} runs merged from {} folders", rows.len(), dirs.len()))?;
    Ok(rows.len() as u64)
}

/// A `results.csv` row back (for the summary of a merge).
fn parse_row(plan: &Plan, index: u64, line: &str) -> Result<RunRow, Error> {
    let rec = csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes())
        .records()
        .next()
        .and_then(|r| r.ok())
        .ok_or_else(|| Error::input(format!("results.csv: run {index}: not a CSV row")))?;
    let a = plan.axes.len();
    let get = |k: usize| rec.get(k).unwrap_or("");
    let f = |k: usize| get(k).parse::<f64>().ok();
    let values = (1..=a).map(|k| get(k).to_string()).collect();
    let outcome = f(a + 6).map(|true_rms| Outcome {
        switches: get(a + 2).parse().unwrap_or(0),
        final_q: get(a + 3).parse().unwrap_or(0),
        residual: (f(a + 4).unwrap_or(0.0), f(a + 5).unwrap_or(0.0)),
        true_error: (true_rms, f(a + 7).unwrap_or(0.0)),
        lost_frames: get(a + 8).parse().unwrap_or(0),
        last_switch_s: f(a + 9),
        max_e_over_phi: f(a + 10),
        misalignment_deg: f(a + 11),
    });
    let error = Some(get(a + 14).to_string()).filter(|e| !e.is_empty());
    Ok(RunRow {
        index,
        seed: get(a + 1).parse().unwrap_or(0),
        values,
        outcome,
        wall_s: f(a + 13).unwrap_or(0.0),
        error,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_of_the_rfc_examples() {
        for (raw, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(super::base64(raw.as_bytes()), enc);
        }
    }
}
