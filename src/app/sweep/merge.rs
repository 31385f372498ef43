//! Joining the partial folders of a sharded sweep.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::plan::Plan;
use super::report::figures_and_report;
use super::results::{Groups, ResultsHeader};
use crate::Error;
use crate::report::output;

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
    let missing: Vec<u64> = (0..plan.runs()).filter(|i| !rows.contains_key(i)).collect();
    if !missing.is_empty() {
        // Which shards they belong to, when the folders are shards of one split.
        let counts: Vec<u64> = dirs
            .iter()
            .filter_map(|d| std::fs::read_to_string(d.join("shard")).ok())
            .filter_map(|s| s.trim().split('/').nth(1).and_then(|n| n.parse().ok()))
            .collect();
        let shards = match counts.first() {
            Some(&n) if counts.iter().all(|&c| c == n) => {
                let mut s: Vec<u64> = missing.iter().map(|i| i % n + 1).collect();
                s.dedup();
                s.sort_unstable();
                s.dedup();
                let list: Vec<String> = s.iter().map(|i| format!("{i}/{n}")).collect();
                format!(
                    "; they are shard{} {} (re-run with --shard, or --resume an interrupted one)",
                    if s.len() > 1 { "s" } else { "" },
                    list.join(", ")
                )
            }
            _ => String::new(),
        };
        return Err(Error::input(format!(
            "merge: {} of {} runs are in none of the folders (runs {}){shards}",
            missing.len(),
            plan.runs(),
            ranges(&missing)
        )));
    }
    let dir = output::prepare_dir(Some(out), "sweep", force)?;
    let mut groups = Groups::new(&plan);
    let columns = ResultsHeader::read(&plan, &header)?;
    let mut text = header.clone();
    text.push('\n');
    for (i, l) in &rows {
        text.push_str(l);
        text.push('\n');
        groups.add(&columns.row(*i, l)?, plan.success_px);
    }
    output::write_atomic(&dir.join("plan.toml"), plan_text.as_bytes())?;
    output::write_atomic(&dir.join("results.csv"), text.as_bytes())?;
    output::write_atomic(&dir.join("summary.csv"), groups.csv().as_bytes())?;
    figures_and_report(&dir, &plan, &format!("{} runs merged from {} folders", rows.len(), dirs.len()))?;
    Ok(rows.len() as u64)
}

/// Run indices as compact ranges: `3, 7–9, 12` (at most 8 ranges, then `…`).
fn ranges(runs: &[u64]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut k = 0;
    while k < runs.len() && out.len() < 8 {
        let start = runs[k];
        while k + 1 < runs.len() && runs[k + 1] == runs[k] + 1 {
            k += 1;
        }
        out.push(if runs[k] == start { start.to_string() } else { format!("{start}–{}", runs[k]) });
        k += 1;
    }
    if k < runs.len() {
        out.push("…".into());
    }
    out.join(", ")
}
