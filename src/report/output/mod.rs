//! Files at the edge: the run folder, `log.csv` ([`log`]), `summary.json` written atomically,
//! frame dumps and the animation ([`media`]). Nothing here knows how frames are produced.

pub mod log;
pub mod media;

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::Error;
use crate::control::Switch;
use crate::run::sensor::SensorReport;
use crate::sim::Residual;

pub use log::{LOG_HEADER, LogKind, LogRow, LogWriter};
pub use media::{Animation, FrameDumper, write_png_fast};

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
                .ok_or_else(|| Error::input("runs/: no free run folder name left"))?
        }
    };
    let show = dir.display();
    if dir.exists() {
        if !dir.is_dir() {
            return Err(Error::input(format!("output {show}: exists and is not a folder")));
        }
        let non_empty = fs::read_dir(&dir)
            .map_err(|e| Error::input(format!("output {show}: {}", crate::io_reason(&e))))?
            .next()
            .is_some();
        if non_empty && !force {
            return Err(Error::file(format!("output {show}"), "folder is not empty (use ⟦force⟧ to overwrite)"));
        }
    }
    fs::create_dir_all(&dir).map_err(|e| Error::input(format!("output {show}: {}", crate::io_reason(&e))))?;
    // Probe writability now, so a read-only folder is an input error and not a half-run.
    probe_writable(&dir).map_err(|why| Error::input(format!("output {show}: not writable: {why}")))?;
    Ok(dir)
}

/// Whether a file can be created in `dir` (creates one and removes it); the reason if not.
pub fn probe_writable(dir: &Path) -> Result<(), String> {
    let probe = dir.join(format!(".smc-servo-probe-{}", std::process::id()));
    File::create(&probe).map_err(|e| crate::io_reason(&e))?;
    let _ = fs::remove_file(&probe);
    Ok(())
}

/// The tracker's error against the true centroid over the measured frames, px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingError {
    /// RMS of |y − y_true|.
    pub rms: f64,
    /// Largest |y − y_true|.
    pub max: f64,
}

/// How often the look-ahead render was used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LookAheadCounts {
    /// Frames measured from a render started while the one before was tracked.
    pub frames: u64,
    /// Frames rendered anew (the look-ahead missed them).
    pub missed: u64,
}

/// Contents of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the noise streams.
    pub seed: u64,
    /// `rendered` or `ideal`.
    pub measurement: String,
    /// The controller's name.
    pub controller: String,
    /// Frames (samples) run.
    pub frames: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Wall-clock time of the loop, s.
    pub wall_s: f64,
    /// Frames per wall-clock second.
    pub fps: f64,
    /// Every switch of the pre-compensator.
    pub switches: Vec<Switch>,
    /// Index of the pre-compensator at the end.
    pub final_q: usize,
    /// Residual |e| over the last 10 s (the measured error the controller saw).
    pub residual: Residual,
    /// The true error |y_true − y_m| over the last 10 s (for the visual servo: the analytic
    /// centroid against the reference, free of sensor noise and tracker error).
    pub true_error: Residual,
    /// Stopped early (Ctrl-C).
    pub interrupted: bool,
    /// Frames in which the joint-speed limit was hit.
    pub saturated_frames: u64,
    /// Frames in which damped least squares replaced J⁻¹.
    pub damped_frames: u64,
    /// Frames that came without a centroid (the target lost).
    pub lost_frames: u64,
    /// Frames that never came (a `drop` fault).
    pub dropped_frames: u64,
    /// Why frames were lost: the tracker's reasons with their frame counts.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lost_reasons: Vec<LostReason>,
    /// The longest stretch without a measurement after the first one, s.
    pub longest_loss_s: f64,
    /// When the measured target stopped answering the commands (a look-alike taken for it;
    /// the tracker searched again), s.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub doubted_at_s: Vec<f64>,
    /// The largest |e| / φ_m over the run's measured samples (< 1 where (16) holds; absent for
    /// a controller without a monitoring function).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_e_over_phi: Option<f64>,
    /// How the run went: ok, degraded or failed, and why ([`crate::sim::RunResult::health`]).
    pub health: crate::sim::Health,
    /// Whether the monitoring function settled on a pre-compensator (absent for a controller
    /// without one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub monitor: Option<MonitorReport>,
    /// The rendered sensor: adapter, tracker path and settings, image noise.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub rendered: Option<SensorReport>,
    /// The visual servo's camera frame (width, height), px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_size: Option<[u32; 2]>,
    /// The visual servo's tracking error against the true centroid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking_error_px: Option<TrackingError>,
    /// A plant without a camera: its kind (its outputs have no unit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant: Option<String>,
    /// The look-ahead's use, when it was on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub look_ahead: Option<LookAheadCounts>,
    /// Lost samples at which the loop coasted on its recent commands ([`crate::sim::LossPolicy`]).
    pub coast_frames: u64,
    /// When the monitor was re-armed after a loss, s.
    pub resumes: Vec<f64>,
    /// Tracked frames measured more than 1 px off the true centroid (a look-alike or a merge
    /// taken for the disc).
    pub identity_errors: u64,
    /// An arm with a servo or joint limits (`[arm.servo]`, `arm.joint_limits`): what its joints
    /// did; absent for the paper's kinematic arm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joints: Option<JointsReport>,
    /// The chattering over the last 10 s: of u and, where the joint rates are known, of the
    /// joints' acceleration ([`crate::sim::Chatter`]).
    pub chatter: crate::sim::Chatter,
    /// Every reset of the controller's estimate (non-finite or absurd), in order.
    pub estimator_resets: Vec<EstimatorReset>,
    /// After resets: whether the last one left a whole 10-s residual window (the figures are
    /// the recovered controller's); absent without resets.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator_recovered: Option<bool>,
    /// Each fault's figures ([`crate::scenario::faults::FaultStats::report`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub faults: Option<Vec<crate::scenario::faults::FaultReport>>,
    /// Frames written to `frames/`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_dumped: Option<u64>,
    /// Frames in `animation.gif`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub animation_frames: Option<u64>,
}

/// Frames lost for one reason (the summary's `lost_reasons`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LostReason {
    /// The tracker's words.
    pub reason: &'static str,
    /// Frames lost for it.
    pub frames: u64,
}

/// Whether the monitoring function found a pre-compensator that works (the summary's
/// `monitor`; [`crate::servo::ServoStep::unsettled_cycles`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct MonitorReport {
    /// It never went through the whole set twice in a row without one that held.
    pub settled: bool,
    /// The most whole cycles through the set without settling (a working run: at most 1).
    pub unsettled_cycles: u32,
}

/// What an arm's joints did over a run (the summary's `joints`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointsReport {
    /// Frames at which a joint stood at a limit (or was stopped there after the frame).
    pub at_limit_frames: u64,
    /// Frames after which the servo's acceleration limit held a joint back.
    pub accel_limited_frames: u64,
    /// A joint stood at a limit within the last 10 s: the reference asks for motion the limits
    /// block, and the residual figures are those of a blocked arm.
    pub blocked: bool,
}

impl JointsReport {
    /// From a run's counts; `end` is its last sample's time.
    pub fn new(j: &smc_control::sim::JointCounts, end: f64) -> Self {
        JointsReport {
            at_limit_frames: j.at_limit_frames,
            accel_limited_frames: j.accel_limited_frames,
            blocked: j.last_at_limit_s.is_some_and(|t| end - t < smc_control::sim::RESIDUAL_WINDOW_S),
        }
    }
}

/// One reset of a controller's estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimatorReset {
    /// When, s.
    pub t: f64,
    /// Why.
    pub reason: &'static str,
}

impl Summary {
    /// The unit of the error figures: px for the visual servo, none for a normal-form plant.
    pub fn unit(&self) -> &'static str {
        if self.frame_size.is_some() { " px" } else { "" }
    }
}

/// A text file written one whole line at a time, flushed per line, so it is valid up to its
/// last line even if the process dies (`log.csv`, a sweep's `results.csv`).
pub struct LineFile {
    out: std::io::BufWriter<File>,
    path: PathBuf,
    buf: String,
}

impl LineFile {
    /// Create the file (empty).
    pub fn create(path: &Path) -> Result<Self, Error> {
        let f = File::create(path).map_err(|e| io_err(path, &e))?;
        Ok(LineFile { out: std::io::BufWriter::new(f), path: path.to_path_buf(), buf: String::new() })
    }

    /// Open the file to append lines to it (it must exist).
    pub fn append(path: &Path) -> Result<Self, Error> {
        let f = std::fs::OpenOptions::new().append(true).open(path).map_err(|e| io_err(path, &e))?;
        Ok(LineFile { out: std::io::BufWriter::new(f), path: path.to_path_buf(), buf: String::new() })
    }

    /// Create the file with its first line.
    pub fn with_header(path: &Path, header: &str) -> Result<Self, Error> {
        let mut f = LineFile::create(path)?;
        f.line(header)?;
        Ok(f)
    }

    /// Append one line (without its newline) and flush.
    pub fn line(&mut self, text: &str) -> Result<(), Error> {
        self.buf.clear();
        self.buf.push_str(text);
        self.buf.push('\n');
        self.out.write_all(self.buf.as_bytes()).and_then(|_| self.out.flush()).map_err(|e| io_err(&self.path, &e))
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

fn io_err(path: &Path, e: &std::io::Error) -> Error {
    Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(e)))
}

/// Who ran what, for the summary's first keys.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLabel {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the noise streams.
    pub seed: u64,
    /// `rendered` or `ideal`.
    pub measurement: String,
    /// The controller's name.
    pub controller: String,
}

impl Summary {
    /// The summary of a finished (or interrupted) run: `period` is the frame period, `wall_s`
    /// the loop's wall time; the stage-specific figures are `None` until set.
    pub fn from_run(label: RunLabel, res: &crate::sim::RunResult, period: f64, wall_s: f64) -> Self {
        Summary {
            scenario: label.scenario,
            seed: label.seed,
            measurement: label.measurement,
            controller: label.controller,
            frames: res.frames,
            duration_s: res.frames.saturating_sub(1) as f64 * period,
            wall_s,
            fps: res.frames as f64 / wall_s.max(1e-9),
            switches: res.switches.clone(),
            final_q: res.final_q,
            residual: res.residual(),
            true_error: res.true_residual(),
            interrupted: res.interrupted,
            saturated_frames: res.saturated_frames,
            damped_frames: res.damped_frames,
            lost_frames: res.lost_frames,
            dropped_frames: res.dropped_frames,
            lost_reasons: res.lost_reasons.iter().map(|&(reason, frames)| LostReason { reason, frames }).collect(),
            longest_loss_s: res.longest_loss_s,
            doubted_at_s: res.doubts.clone(),
            max_e_over_phi: res.max_e_over_phi,
            health: res.health(),
            // φ_m is reported exactly by the controllers with a monitoring function.
            monitor: res
                .max_e_over_phi
                .map(|_| MonitorReport { settled: res.settled(), unsettled_cycles: res.unsettled_cycles }),
            coast_frames: res.coast_frames,
            resumes: res.resumes.clone(),
            identity_errors: res.identity_errors,
            chatter: res.chatter(),
            joints: res.joints.map(|j| JointsReport::new(&j, res.frames.saturating_sub(1) as f64 * period)),
            estimator_resets: res.estimator_resets.iter().map(|&(t, reason)| EstimatorReset { t, reason }).collect(),
            estimator_recovered: res.recovered(res.frames.saturating_sub(1) as f64 * period),
            rendered: None,
            frame_size: None,
            tracking_error_px: None,
            plant: None,
            look_ahead: None,
            faults: None,
            frames_dumped: None,
            animation_frames: None,
        }
    }
}

/// Write `value` as pretty JSON to `path` atomically.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Write bytes so that a reader never sees half a file, nor an empty one after a crash: a
/// uniquely named temporary file in the same folder, synced to disk, then renamed over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    let fail = |e: std::io::Error| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e)));
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(".smc-servo-").suffix(".tmp");
    // Like a file made by `fs::write` (0666 less the umask), not tempfile's private 0600.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder.tempfile_in(dir).map_err(fail)?;
    tmp.write_all(bytes).and_then(|_| tmp.as_file().sync_all()).map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}
