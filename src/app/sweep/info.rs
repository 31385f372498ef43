//! `sweep.json`: what produced a sweep folder and how far it got — the tool's version and
//! commit, the command line, start and end times, the machine, the plan's hash, the shard, runs
//! planned and done, and whether it was interrupted. Written atomically at the start and at the
//! end; `--resume` reads it to check that the folder belongs to the plan.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::plan::{Plan, Shard};
use crate::Error;
use crate::report::output;

/// The contents of `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepInfo {
    /// The crate's version.
    pub version: String,
    /// The git commit it was built from (None outside a checkout).
    pub commit: Option<String>,
    /// The command line, one argument per entry.
    pub command: Vec<String>,
    /// When the sweep (or its last resume) started, UTC, RFC 3339.
    pub started: String,
    /// When it ended, UTC (None while running, or after a kill).
    pub ended: Option<String>,
    /// The host name and the number of cores.
    pub machine: String,
    /// FNV-1a 64 of the plan as `plan.toml` holds it, hex.
    pub plan_hash: String,
    /// The shard, `I/N` (None: the whole plan).
    pub shard: Option<String>,
    /// Runs of the plan (or shard).
    pub runs_planned: u64,
    /// Whole runs in `results.csv`.
    pub runs_done: u64,
    /// Stopped before every planned run was done (Ctrl-C, SIGTERM).
    pub interrupted: bool,
}

/// The hash that ties a folder to its plan: FNV-1a 64 of [`Plan::to_toml`].
pub fn plan_hash(plan: &Plan) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in plan.to_toml().bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl SweepInfo {
    /// The facts of a sweep of `plan` starting now.
    pub fn start(plan: &Plan, shard: Option<Shard>, runs_planned: u64, runs_done: u64) -> Self {
        SweepInfo {
            version: env!("CARGO_PKG_VERSION").to_string(),
            commit: option_env!("SMC_SERVO_COMMIT").filter(|c| !c.is_empty()).map(String::from),
            command: std::env::args().collect(),
            started: utc_now(),
            ended: None,
            machine: machine(),
            plan_hash: plan_hash(plan),
            shard: shard.map(|s| format!("{}/{}", s.index, s.count)),
            runs_planned,
            runs_done,
            interrupted: false,
        }
    }

    /// Write it to `dir/sweep.json`, atomically.
    pub fn write(&self, dir: &Path) -> Result<(), Error> {
        output::write_json_atomic(&dir.join("sweep.json"), self)
    }

    /// Read `dir/sweep.json`.
    pub fn read(dir: &Path) -> Result<Self, Error> {
        let path = dir.join("sweep.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(format!("{}: {} (not a sweep folder?)", path.display(), crate::io_reason(&e))))?;
        serde_json::from_str(&text).map_err(|e| Error::input(format!("{}: {e}", path.display())))
    }

    /// Mark the end: runs done, interrupted or not, the time.
    pub fn finish(&mut self, runs_done: u64, interrupted: bool) {
        self.runs_done = runs_done;
        self.interrupted = interrupted;
        self.ended = Some(utc_now());
    }
}

/// The host name and core count.
fn machine() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown host".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{host}, {cores} cores")
}

/// Now, UTC, as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    utc(secs)
}

/// Seconds since the epoch as `YYYY-MM-DDTHH:MM:SSZ` (civil-from-days, proleptic Gregorian).
pub fn utc(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem / 60 % 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_are_civil() {
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc(1_797_379_200 + 3_661), "2026-12-16T01:01:01Z");
    }
}
