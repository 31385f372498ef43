//! `plot`: a run folder's figures drawn again from its log.

use std::path::{Path, PathBuf};

use crate::Error;

/// What [`plot_dir`] drew.
#[derive(Debug, Clone, PartialEq)]
pub struct Plotted {
    /// The figures written.
    pub files: Vec<PathBuf>,
    /// A note for the user when the log ended in a partial or malformed row.
    pub note: Option<String>,
}

/// Draw a run folder's plots from its `log.csv` (frame size from `summary.json`, else
/// 640×480).
pub fn plot_dir(dir: &Path) -> Result<Plotted, Error> {
    let log_path = dir.join("log.csv");
    if !log_path.is_file() {
        return Err(Error::input(format!("{}: no log.csv in this folder", dir.display())));
    }
    let log = crate::report::plot::read_log(&log_path)?;
    if log.series.t.is_empty() {
        return Err(Error::input(format!("{}: no complete row to plot", log_path.display())));
    }
    let size = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| Some((v["frame_size"][0].as_u64()? as u32, v["frame_size"][1].as_u64()? as u32)))
        .unwrap_or((640, 480));
    let files = crate::report::plot::draw_all(&log.series, &dir.join("plots"), size)?;
    let note = log.truncated_at.map(|line| {
        format!(
            "note: {}: ends in a partial or malformed row at line {line}: plotted the {} rows before it",
            log_path.display(),
            log.rows
        )
    });
    Ok(Plotted { files, note })
}
