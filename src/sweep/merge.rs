//! Joining the partial folders of a sharded sweep.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::plan::Plan;
use super::report::figures_and_report;
use super::results::{Groups, ResultsHeader};
use crate::Error;
use crate::output;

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
