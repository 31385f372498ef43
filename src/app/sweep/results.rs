//! The tables of a sweep: `results.csv` (a row per run) and `summary.csv` (groups of
//! categorical axis values).

use std::collections::BTreeMap;

use super::plan::Plan;
use crate::Error;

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
    pub outcome: Option<RunFigures>,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run failed.
    pub error: Option<String>,
}

/// The figures of a run that finished.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunFigures {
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
    /// Switches during a fault or within 2 s after it, summed over the faults.
    pub fault_switches: u64,
    /// Tracked frames measured more than 1 px off the disc.
    pub identity_errors: u64,
    /// Resets of the controller's estimate.
    pub estimator_resets: u64,
    /// Re-arms of the monitor after a loss.
    pub resumes: u64,
    /// The chattering over the last 10 s ([`crate::sim::Chatter`]): of u, mm/s, and of the
    /// joints' acceleration, rad/s² (None: the joint rates are not known, the paper's arm).
    pub chatter_u_rms: Option<f64>,
    /// See `chatter_u_rms`.
    pub chatter_accel_rms: Option<f64>,
    /// The run's health ([`crate::sim::RunResult::health`]): a failed run is never a success.
    pub health: crate::sim::HealthStatus,
}

impl RunFigures {
    /// The true-error RMS, if the run has one (None: it never measured the target, NaN in
    /// `results.csv` — a failure, left out of quantiles and plots).
    pub fn true_rms(&self) -> Option<f64> {
        Some(self.true_error.0).filter(|v| v.is_finite())
    }
}

impl RunRow {
    /// Whether the run ended normally with a true-error RMS below `success_px` and a health
    /// that is not failed (a monitor that never settled, the target lost at the end, …).
    pub fn success(&self, success_px: f64) -> bool {
        self.error.is_none()
            && self.outcome.is_some_and(|o| o.health != crate::sim::HealthStatus::Failed)
            && self.outcome.and_then(|o| o.true_rms()).is_some_and(|t| t < success_px)
    }

    /// The run's true-error RMS, if it ran and has one ([`RunFigures::true_rms`]).
    pub fn true_rms(&self) -> Option<f64> {
        self.outcome.and_then(|o| o.true_rms())
    }

    /// The row's fields in [`COLUMNS`]' order, the axis values after `run`.
    pub(super) fn record(&self, success_px: f64) -> Vec<String> {
        let mut r = vec![self.index.to_string()];
        r.extend(self.values.iter().cloned());
        for c in COLUMNS {
            r.push(match (c, &self.outcome) {
                (Column::Seed, _) => self.seed.to_string(),
                (Column::Success, _) => (self.success(success_px) as u8).to_string(),
                (Column::WallS, _) => format!("{:.4}", self.wall_s),
                (Column::Error, _) => self.error.clone().unwrap_or_default(),
                (_, None) => String::new(),
                (c, Some(o)) => c.outcome_field(o),
            });
        }
        r
    }

    /// The row as one `results.csv` line (no newline).
    pub(super) fn csv_line(&self, success_px: f64) -> String {
        csv_line(&self.record(success_px))
    }
}

/// The columns of `results.csv` after `run` and the axes: the one table that its header, its
/// writer ([`RunRow::record`]) and its reader ([`ResultsHeader::row`]) share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Column {
    Seed,
    Switches,
    FinalQ,
    ResidualRms,
    ResidualMax,
    TrueRms,
    TrueMax,
    LostFrames,
    LastSwitchS,
    MaxEOverPhi,
    MisalignmentDeg,
    FaultSwitches,
    IdentityErrors,
    EstimatorResets,
    Resumes,
    ChatterU,
    ChatterAccel,
    Health,
    Success,
    WallS,
    Error,
}

/// [`Column`]s in file order.
pub(super) const COLUMNS: [Column; 21] = [
    Column::Seed,
    Column::Switches,
    Column::FinalQ,
    Column::ResidualRms,
    Column::ResidualMax,
    Column::TrueRms,
    Column::TrueMax,
    Column::LostFrames,
    Column::LastSwitchS,
    Column::MaxEOverPhi,
    Column::MisalignmentDeg,
    Column::FaultSwitches,
    Column::IdentityErrors,
    Column::EstimatorResets,
    Column::Resumes,
    Column::ChatterU,
    Column::ChatterAccel,
    Column::Health,
    Column::Success,
    Column::WallS,
    Column::Error,
];

impl Column {
    /// The header's name of the column.
    pub(super) fn name(self) -> &'static str {
        match self {
            Column::Seed => "seed",
            Column::Switches => "switches",
            Column::FinalQ => "final_q",
            Column::ResidualRms => "residual_rms",
            Column::ResidualMax => "residual_max",
            Column::TrueRms => "true_rms",
            Column::TrueMax => "true_max",
            Column::LostFrames => "lost_frames",
            Column::LastSwitchS => "last_switch_s",
            Column::MaxEOverPhi => "max_e_over_phi",
            Column::MisalignmentDeg => "misalignment_deg",
            Column::FaultSwitches => "fault_switches",
            Column::IdentityErrors => "identity_errors",
            Column::EstimatorResets => "estimator_resets",
            Column::Resumes => "resumes",
            Column::ChatterU => "chatter_u_rms",
            Column::ChatterAccel => "chatter_accel_rms",
            Column::Health => "health",
            Column::Success => "success",
            Column::WallS => "wall_s",
            Column::Error => "error",
        }
    }

    /// An outcome's field in this column, as written.
    fn outcome_field(self, o: &RunFigures) -> String {
        let opt = |v: Option<f64>, digits: usize| v.map(|v| format!("{v:.digits$}")).unwrap_or_default();
        match self {
            Column::Switches => o.switches.to_string(),
            Column::FinalQ => o.final_q.to_string(),
            Column::ResidualRms => format!("{:.6}", o.residual.0),
            Column::ResidualMax => format!("{:.6}", o.residual.1),
            Column::TrueRms => format!("{:.6}", o.true_error.0),
            Column::TrueMax => format!("{:.6}", o.true_error.1),
            Column::LostFrames => o.lost_frames.to_string(),
            Column::LastSwitchS => opt(o.last_switch_s, 4),
            Column::MaxEOverPhi => opt(o.max_e_over_phi, 6),
            Column::MisalignmentDeg => opt(o.misalignment_deg, 3),
            Column::FaultSwitches => o.fault_switches.to_string(),
            Column::IdentityErrors => o.identity_errors.to_string(),
            Column::EstimatorResets => o.estimator_resets.to_string(),
            Column::Resumes => o.resumes.to_string(),
            Column::ChatterU => opt(o.chatter_u_rms, 6),
            Column::ChatterAccel => opt(o.chatter_accel_rms, 6),
            Column::Health => o.health.as_str().to_string(),
            Column::Seed | Column::Success | Column::WallS | Column::Error => String::new(),
        }
    }
}

/// An axis value as written in `results.csv`: strings bare, other values as TOML writes them.
pub(super) fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Fields as one CSV line (no newline), quoted where CSV needs it.
pub(super) fn csv_line<S: AsRef<[u8]>>(fields: &[S]) -> String {
    let mut w = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(Vec::new());
    // Writing to memory does not fail; an empty line is the fallback.
    let _ = w.write_record(fields);
    let bytes = w.into_inner().unwrap_or_default();
    String::from_utf8_lossy(&bytes).trim_end_matches('\n').to_string()
}

/// The header of `results.csv` for a plan.
pub fn results_header(plan: &Plan) -> String {
    let mut cols = vec!["run".to_string()];
    cols.extend(plan.axes.iter().map(|a| a.key.clone()));
    cols.extend(COLUMNS.iter().map(|c| c.name().to_string()));
    csv_line(&cols)
}

/// Where each column of a `results.csv` is, from its header: rows are read by name.
pub(super) struct ResultsHeader {
    axes: Vec<usize>,
    at: BTreeMap<&'static str, usize>,
}

impl ResultsHeader {
    /// The header line of a `results.csv` written for `plan`.
    pub(super) fn read(plan: &Plan, line: &str) -> Result<Self, Error> {
        let names = fields(line).ok_or_else(|| Error::input("results.csv: the header is not a CSV row"))?;
        let find = |n: &str| names.iter().position(|h| h == n);
        let axes = plan
            .axes
            .iter()
            .map(|a| find(&a.key).ok_or_else(|| Error::input(format!("results.csv: no column for axis `{}`", a.key))))
            .collect::<Result<Vec<_>, _>>()?;
        let mut at = BTreeMap::new();
        for c in COLUMNS {
            match find(c.name()) {
                Some(k) => {
                    at.insert(c.name(), k);
                }
                // (A results.csv from before the chattering or health columns reads without them.)
                None if matches!(c, Column::ChatterU | Column::ChatterAccel | Column::Health) => {}
                None => return Err(Error::input(format!("results.csv: no column `{}`", c.name()))),
            }
        }
        Ok(ResultsHeader { axes, at })
    }

    /// A row back (for the summary of a merge and the report).
    pub(super) fn row(&self, index: u64, line: &str) -> Result<RunRow, Error> {
        let rec = fields(line).ok_or_else(|| Error::input(format!("results.csv: run {index}: not a CSV row")))?;
        let get = |c: Column| self.at.get(c.name()).and_then(|&k| rec.get(k)).map_or("", String::as_str);
        let f = |c: Column| get(c).parse::<f64>().ok();
        let outcome = f(Column::TrueRms).map(|true_rms| RunFigures {
            switches: get(Column::Switches).parse().unwrap_or(0),
            final_q: get(Column::FinalQ).parse().unwrap_or(0),
            residual: (f(Column::ResidualRms).unwrap_or(0.0), f(Column::ResidualMax).unwrap_or(0.0)),
            true_error: (true_rms, f(Column::TrueMax).unwrap_or(0.0)),
            lost_frames: get(Column::LostFrames).parse().unwrap_or(0),
            last_switch_s: f(Column::LastSwitchS),
            max_e_over_phi: f(Column::MaxEOverPhi),
            misalignment_deg: f(Column::MisalignmentDeg),
            fault_switches: get(Column::FaultSwitches).parse().unwrap_or(0),
            identity_errors: get(Column::IdentityErrors).parse().unwrap_or(0),
            estimator_resets: get(Column::EstimatorResets).parse().unwrap_or(0),
            resumes: get(Column::Resumes).parse().unwrap_or(0),
            chatter_u_rms: f(Column::ChatterU),
            chatter_accel_rms: f(Column::ChatterAccel),
            health: match get(Column::Health) {
                "failed" => crate::sim::HealthStatus::Failed,
                "degraded" => crate::sim::HealthStatus::Degraded,
                _ => crate::sim::HealthStatus::Ok,
            },
        });
        Ok(RunRow {
            index,
            seed: get(Column::Seed).parse().unwrap_or(0),
            values: self.axes.iter().map(|&k| rec.get(k).cloned().unwrap_or_default()).collect(),
            outcome,
            wall_s: f(Column::WallS).unwrap_or(0.0),
            error: Some(get(Column::Error).to_string()).filter(|e| !e.is_empty()),
        })
    }
}

/// One CSV line's fields.
fn fields(line: &str) -> Option<Vec<String>> {
    let rec = csv::ReaderBuilder::new().has_headers(false).from_reader(line.as_bytes()).records().next()?.ok()?;
    Some(rec.iter().map(String::from).collect())
}

/// The columns of `summary.csv` after the group's axes.
const SUMMARY_COLUMNS: [&str; 6] =
    ["runs", "succeeded", "success_rate", "true_rms_p50", "true_rms_p90", "true_rms_max"];

/// Success rates and true-error quantiles grouped by the categorical axes' values.
pub(super) struct Groups {
    keys: Vec<usize>,
    names: Vec<String>,
    pub(super) groups: BTreeMap<Vec<String>, (u64, u64, Vec<f64>)>,
}

impl Groups {
    pub(super) fn new(plan: &Plan) -> Self {
        let keys: Vec<usize> = (0..plan.axes.len()).filter(|&k| !plan.axes[k].numeric()).collect();
        let names = keys.iter().map(|&k| plan.axes[k].key.clone()).collect();
        Groups { keys, names, groups: BTreeMap::new() }
    }

    pub(super) fn add(&mut self, row: &RunRow, success_px: f64) {
        let key: Vec<String> = self.keys.iter().map(|&k| row.values[k].clone()).collect();
        let g = self.groups.entry(key).or_default();
        g.0 += 1;
        g.1 += row.success(success_px) as u64;
        // (A run that never measured the target has no true error: a failure, not a quantile.)
        g.2.extend(row.true_rms());
    }

    /// `summary.csv`: a row per group, its header's columns in [`SUMMARY_COLUMNS`] after the
    /// group's axes.
    pub(super) fn csv(&mut self) -> String {
        let mut head = self.names.clone();
        head.extend(SUMMARY_COLUMNS.iter().map(|c| c.to_string()));
        let mut s = csv_line(&head) + "\n";
        for (key, (n, ok, v)) in &mut self.groups {
            v.sort_by(f64::total_cmp);
            let q = |p: f64| {
                if v.is_empty() {
                    String::new()
                } else {
                    format!("{:.6}", v[((v.len() - 1) as f64 * p).round() as usize])
                }
            };
            let mut r = key.clone();
            r.extend([n.to_string(), ok.to_string(), format!("{:.4}", *ok as f64 / (*n).max(1) as f64)]);
            r.extend([q(0.5), q(0.9), q(1.0)]);
            s.push_str(&csv_line(&r));
            s.push('\n');
        }
        s
    }
}
