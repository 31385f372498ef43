//! Files at the edge: the run folder, the streamed `log.csv`, the atomically written
//! `summary.json`. Nothing here knows how frames are produced.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::Error;
use crate::control::Switch;
use crate::sim::{FrameRecord, Observer};

/// The fixed leading columns of `log.csv`; later columns may be added after these.
pub const LOG_HEADER: &[&str] = &[
    "t",
    "frame",
    "y1",
    "y2",
    "ym1",
    "ym2",
    "e1",
    "e2",
    "e_norm",
    "phi_m",
    "q",
    "k",
    "u1",
    "u2",
    "theta1",
    "theta2",
    "psi",
    "track_status",
    "cx_true",
    "cy_true",
    "rho",
    "saturated",
    "damped",
];

/// Prepare the output folder: `dir` if given (refusing a non-empty one without `force`), else a
/// new `runs/<scenario>-NNNN`. Fails before anything is written if the folder is unusable.
pub fn prepare_dir(dir: Option<&Path>, scenario: &str, force: bool) -> Result<PathBuf, Error> {
    let dir = match dir {
        Some(d) => d.to_path_buf(),
        None => {
            let base = Path::new("runs");
            let safe: String = scenario
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
                .collect();
            (1..10_000)
                .map(|i| base.join(format!("{safe}-{i:04}")))
                .find(|p| !p.exists())
                .ok_or_else(|| Error::Input("runs/: no free run folder name left".into()))?
        }
    };
    let show = dir.display();
    if dir.exists() {
        if !dir.is_dir() {
            return Err(Error::Input(format!("output {show}: exists and is not a folder")));
        }
        let non_empty = fs::read_dir(&dir)
            .map_err(|e| Error::Input(format!("output {show}: {}", crate::io_reason(&e))))?
            .next()
            .is_some();
        if non_empty && !force {
            return Err(Error::Input(format!("output {show}: folder is not empty (use --force to overwrite)")));
        }
    }
    fs::create_dir_all(&dir).map_err(|e| Error::Input(format!("output {show}: {}", crate::io_reason(&e))))?;
    // Probe writability now, so a read-only folder is an input error and not a half-run.
    let probe = dir.join(".smc-servo-write-test");
    File::create(&probe).map_err(|e| Error::Input(format!("output {show}: not writable: {}", crate::io_reason(&e))))?;
    let _ = fs::remove_file(&probe);
    Ok(dir)
}

/// Streams one CSV row per frame, flushed per row so the file is valid up to the last frame
/// even if the process dies.
pub struct CsvLog {
    out: BufWriter<File>,
    path: PathBuf,
    line: String,
}

impl CsvLog {
    pub fn create(path: &Path) -> Result<Self, Error> {
        let f =
            File::create(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
        let mut log = CsvLog { out: BufWriter::new(f), path: path.to_path_buf(), line: String::new() };
        log.line = LOG_HEADER.join(",");
        log.flush_line()?;
        Ok(log)
    }

    fn flush_line(&mut self) -> Result<(), Error> {
        self.line.push('\n');
        let r = self.out.write_all(self.line.as_bytes()).and_then(|_| self.out.flush());
        self.line.clear();
        r.map_err(|e| Error::Runtime(format!("{}: {}", self.path.display(), crate::io_reason(&e))))
    }
}

impl Observer for CsvLog {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), Error> {
        use std::fmt::Write as _;
        let c = &r.control;
        let s = &r.scene;
        let l = &mut self.line;
        let _ = write!(l, "{:.6},{}", s.t, s.frame);
        match r.measurement.y {
            Some(y) => {
                let _ = write!(l, ",{:.4},{:.4}", y[0], y[1]);
            }
            None => l.push_str(",,"),
        }
        for v in [c.ym[0], c.ym[1], c.e[0], c.e[1], c.e_norm, c.phi_m] {
            let _ = write!(l, ",{v:.4}");
        }
        let _ = write!(l, ",{},{}", c.q, c.k);
        for v in [c.u[0], c.u[1], s.theta[0], s.theta[1], s.psi] {
            let _ = write!(l, ",{v:.6}");
        }
        let _ = write!(
            l,
            ",{},{:.4},{:.4},{:.4},{},{}",
            r.measurement.status.as_str(),
            s.disc_px[0],
            s.disc_px[1],
            c.rho,
            r.saturated as u8,
            r.damped as u8
        );
        self.flush_line()
    }
}

/// Residual figures of |e| over the last 10 s, px.
#[derive(Debug, Clone, Serialize)]
pub struct Residual {
    pub rms_last_10s: f64,
    pub max_last_10s: f64,
}

/// Contents of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub seed: u64,
    pub measurement: String,
    pub controller: String,
    pub frames: u64,
    pub duration_s: f64,
    pub wall_s: f64,
    pub fps: f64,
    pub switches: Vec<Switch>,
    pub final_q: usize,
    pub residual: Residual,
    pub interrupted: bool,
    pub saturated_frames: u64,
    pub damped_frames: u64,
    pub lost_frames: u64,
    /// Extra keys from later stages (adapter, tracker, …).
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Write `value` as pretty JSON to `path` atomically (temp file + rename).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let tmp = path.with_extension("json.tmp");
    let err = |e: std::io::Error| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e)));
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    text.push('\n');
    fs::write(&tmp, text).map_err(err)?;
    fs::rename(&tmp, path).map_err(err)
}
