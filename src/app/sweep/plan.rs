//! Plans (`PLAN.toml`): the base scenario, overrides, axes as lists or ranges, seeds, the
//! success threshold; which runs a shard does.

use crate::Error;
use crate::app::runner::{self, MeasurementKind, RunOptions};
use crate::error::{At, Param, PlanKeys};
use crate::scenario::ScenarioTree;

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
    pub(super) fn plottable(&self) -> bool {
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

impl Plan {
    /// Parse a plan; every key is checked, and every run's scenario is validated (so a bad
    /// value is found before any run starts).
    pub fn parse(origin: &str, text: &str) -> Result<Self, Error> {
        let mut t: toml::Table = toml::from_str(text).map_err(|e| {
            let msg = e.message().lines().next().unwrap_or("invalid TOML").trim().to_string();
            bad(origin, msg)
        })?;
        let scenario = match t.remove("scenario") {
            Some(toml::Value::String(s)) => relative_to_plan(origin, s),
            None => "paper".into(),
            Some(v) => {
                return Err(bad(origin, format!("key `scenario`: expected a name or file, got {}", v.type_str())));
            }
        };
        let measurement = match t.remove("measurement") {
            None => Ok(MeasurementKind::Ideal),
            Some(toml::Value::String(s)) => s.parse::<MeasurementKind>().map_err(|_| toml::Value::String(s)),
            Some(v) => Err(v),
        }
        .map_err(|v| bad(origin, format!("key `measurement`: expected \"ideal\" or \"rendered\", got {v}")))?;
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
            Some(toml::Value::Array(a)) if !a.is_empty() => {
                let seeds = a
                    .iter()
                    .map(|v| v.as_integer().filter(|i| *i >= 0).map(|i| i as u64))
                    .collect::<Option<Vec<u64>>>()
                    .ok_or_else(|| bad(origin, "key `seeds`: a list of non-negative integers".into()))?;
                if let Some(k) = (1..seeds.len()).find(|&k| seeds[..k].contains(&seeds[k])) {
                    return Err(bad(origin, format!("key `seeds`: seed {} is listed twice", seeds[k])));
                }
                seeds
            }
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
        for a in &axes {
            if let Some(k) = (1..a.values.len()).find(|&k| a.values[..k].contains(&a.values[k])) {
                return Err(bad(
                    origin,
                    format!("key `axes.\"{}\"`: the value {} is listed twice", a.key, a.values[k]),
                ));
            }
            if set.iter().any(|(k, _)| *k == a.key) {
                return Err(bad(
                    origin,
                    format!("key `set.\"{}\"`: also an axis (`axes.\"{}\"`); give it in one place", a.key, a.key),
                ));
            }
        }
        for key in ["seed", "duration"] {
            if axes.iter().any(|a| a.key == key) || set.iter().any(|(k, _)| k == key) {
                return Err(bad(origin, format!("key `{key}`: set it with the plan's own `{key}s`/`duration`")));
            }
        }
        let plan = Plan { scenario, measurement, duration, seeds, success_px, set, axes };
        let base = ScenarioTree::read(&plan.scenario)?;
        for i in 0..plan.runs() {
            let sc = base.with(&plan.overrides(i)).map_err(|e| plan.blame(origin, i, e))?;
            runner::check(&sc, plan.measurement, &RunOptions::default()).map_err(|e| plan.blame(origin, i, e))?;
        }
        Ok(plan)
    }

    /// The base scenario as TOML (what a sweep folder's `scenario.toml` holds).
    pub fn scenario_toml(&self) -> Result<String, Error> {
        Ok(ScenarioTree::read(&self.scenario)?.with(&[])?.to_toml())
    }

    /// An error of run i's scenario as the plan's: at the axis or `set` entry whose key it
    /// names (`axes."camera.psi.initial"`), at `measurement` when the measurement does not fit.
    pub(super) fn blame(&self, origin: &str, i: u64, e: Error) -> Error {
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
        let what = crate::error::spell(&input.what, &PlanKeys);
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

    pub(super) fn label(&self, i: u64) -> String {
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

/// A scenario given as a relative file path is the plan's: resolved against the plan file's
/// folder (a built-in name, or an absolute path, stays as it is).
fn relative_to_plan(origin: &str, scenario: String) -> String {
    let p = std::path::Path::new(&scenario);
    let is_file = scenario.ends_with(".toml") || scenario.contains('/');
    match std::path::Path::new(origin).parent() {
        Some(dir) if is_file && p.is_relative() && !dir.as_os_str().is_empty() => {
            let joined = dir.join(p);
            std::path::absolute(&joined).unwrap_or(joined).display().to_string()
        }
        _ if is_file && p.is_relative() => std::path::absolute(p).map_or(scenario.clone(), |a| a.display().to_string()),
        _ => scenario,
    }
}
