//! What the command line does, as library functions that tests and other front ends (sweeps,
//! bindings) call in-process: run a scenario into a folder ([`run`]), track image files
//! ([`track_files`]), render one frame with its ground-truth sidecar ([`render_frame`]), redraw
//! a run's plots ([`plot_dir`]). Each checks everything the user gave before it touches the GPU
//! or writes a file, so a bad input is one [`Error::Input`] and nothing half-written. The
//! terminal (progress bar, Ctrl-C, printing) stays in `main.rs`: these report progress through
//! a callback and stop when a flag is set.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::Error;
use crate::app::runner::{self, Assembled, MeasurementKind, Wants};
use crate::error::Param;
use crate::report::output::{
    self, Animation, FrameDumper, LogWriter, LookAheadCounts, RunLabel, Summary, TrackingError,
};
use crate::run::sensor::{FrameSlot, FullFrames};
use crate::scenario::Scenario;
use crate::scenario::faults::FaultStats;
use crate::sim::{self, FrameRecord, Observer, Sensor};
use crate::vision::gpu::BackendChoice;
use crate::vision::tracker::{SequenceTracker, Tracked, TrackerConfig};

mod render;

pub use render::{RenderRequest, Rendered, SceneFrame, render_frame};

/// One run: what to run and where its files go.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// The validated scenario.
    pub scenario: Scenario,
    /// How y is measured.
    pub measurement: MeasurementKind,
    /// Output folder (default: a new folder under `runs/`).
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    pub force: bool,
    /// GPU backend (rendered measurement).
    pub backend: BackendChoice,
    /// Write every frame to `frames/NNNNNN.png`.
    pub dump_frames: bool,
    /// Write `animation.gif`.
    pub animation: bool,
    /// Render the next frame while this one is tracked, where the latency allows
    /// ([`crate::run::sensor::RenderedSensor::with_look_ahead`]; the same results either way).
    pub look_ahead: bool,
}

impl RunRequest {
    /// The scenario with its default measurement, into a new folder under `runs/`.
    pub fn new(scenario: Scenario) -> Result<Self, Error> {
        let measurement = MeasurementKind::default_for(&scenario);
        Ok(RunRequest {
            scenario,
            measurement,
            out: None,
            force: false,
            backend: BackendChoice::Auto,
            dump_frames: false,
            animation: false,
            look_ahead: true,
        })
    }
}

/// Where a run stands, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Frames done.
    pub done: u64,
    /// Frames in the run.
    pub frames: u64,
    /// Frames per wall-clock second so far.
    pub fps: f64,
    /// Switches so far.
    pub switches: usize,
}

/// A finished (or interrupted) run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// What `summary.json` says.
    pub summary: Summary,
    /// The run folder.
    pub dir: PathBuf,
}

/// Run a scenario into its folder: `log.csv`, `summary.json`, `plots/`, and frames or the
/// animation when asked. `stop`, when set, ends the run cleanly (whole log, `interrupted`).
/// `progress` is called every 64 frames.
pub fn run(
    req: &RunRequest,
    stop: Option<&AtomicBool>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<RunOutcome, Error> {
    let sc = &req.scenario;
    let timing = sc.timing();
    // The animation shows about 10 frames per simulated second.
    let anim_every = ((timing.fps / 10.0).round() as u64).max(1);
    let wants = Wants {
        frames: match (req.dump_frames, req.animation) {
            (true, _) => FullFrames::Every(1),
            (false, true) => FullFrames::Every(anim_every),
            (false, false) => FullFrames::Never,
        },
        frames_by: if req.dump_frames { Param::DumpFrames } else { Param::Animation },
        windows: false,
        look_ahead: req.look_ahead,
    };
    runner::check(sc, req.measurement, &wants)?;
    let (dir, gpu) = runner::folder_and_gpu(req.out.as_deref(), &sc.name, req.force, req.measurement, req.backend)?;
    let Assembled { model, mut sensor, frames: slot, report, .. } =
        runner::assemble(sc, req.measurement, gpu.as_ref(), wants)?;
    let size = [sc.camera.width, sc.camera.height];
    let mut obs = RunObserver {
        slot,
        faults: (!sc.faults.is_empty()).then(|| FaultStats::new(&sc.faults)),
        dumper: if req.dump_frames { Some(FrameDumper::new(&dir)?) } else { None },
        animation: match req.animation {
            true => {
                let delay = (1000.0 * anim_every as f64 / timing.fps).round() as u32;
                Some((Animation::new(&dir.join("animation.gif"), delay, size[0], 480)?, anim_every))
            }
            false => None,
        },
        ..RunObserver::new(&dir, progress, timing.frames())?
    };
    let mut controller = model.controller;
    let started = Instant::now();
    let result = sim::run(&timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut obs, stop);
    // Finish the writers whatever happened, so files are whole.
    let dumped = obs.dumper.take().map(|d| d.finish()).transpose();
    let anim_frames = obs.animation.take().map(|(a, _)| a.finish()).transpose();
    let res = result?;
    let wall = started.elapsed().as_secs_f64();
    let label = RunLabel {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: sensor.name().to_string(),
        controller: controller.name().into(),
    };
    let mut summary = Summary::from_run(label, &res, timing.period(), wall);
    summary.rendered = report;
    if sc.has_camera() {
        let (sq, max, n) = obs.tracking;
        summary.tracking_error_px = Some(TrackingError { rms: (sq / n.max(1) as f64).sqrt(), max });
        summary.frame_size = Some(size);
    } else {
        summary.plant = Some(sc.plant.kind().to_string());
    }
    // Frames whose render was started while the one before was tracked, and the others.
    summary.look_ahead = sensor
        .rendered()
        .and_then(|r| r.look_ahead_counts())
        .map(|(frames, missed)| LookAheadCounts { frames, missed });
    summary.faults = obs.faults.as_ref().map(FaultStats::report);
    summary.frames_dumped = dumped?;
    summary.animation_frames = anim_frames?;
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    // A run stopped before its first frame has nothing to plot.
    if res.frames > 0 {
        plot_dir(&dir)?;
    }
    Ok(RunOutcome { summary, dir })
}

/// A run of someone else's camera and arm ([`crate::rig::Rig`]) under a scenario's controller,
/// timing and lost-target policy: what [`run_rig`] runs.
#[derive(Debug, Clone)]
pub struct RigRequest {
    /// The validated scenario: its `[controller]`, `[monitor]`, `[reference]`, `[timing]`
    /// (fps, latency, duration) and `[loss]`; the camera size for Fig. 5. Its arm, camera and
    /// noise are the rig's own business.
    pub scenario: Scenario,
    /// Output folder (default: a new folder under `runs/`).
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    pub force: bool,
}

/// Run `rig` as [`run`] runs a scenario ([`crate::rig::run_rig`]: the same timing, latency,
/// servo and records) into its folder: `log.csv` (θ, ψ and the true centroid empty where the rig
/// does not report them), `summary.json` (`measurement = "rig"`; the true and tracking errors
/// only where the rig reports the truth) and `plots/`. `stop` and `progress` as for [`run`].
pub fn run_rig(
    req: &RigRequest,
    rig: &mut dyn crate::rig::Rig,
    stop: Option<&AtomicBool>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<RunOutcome, Error> {
    let sc = &req.scenario;
    let model = sc.model()?;
    let timing = model.timing;
    let dir = output::prepare_dir(req.out.as_deref(), &sc.name, req.force)?;
    let mut obs = RunObserver::new(&dir, progress, timing.frames())?;
    let mut servo =
        crate::servo::Servo::new(model.controller, timing.loss, timing.period()).with_latency(timing.latency);
    let started = Instant::now();
    let res = crate::rig::run_rig(&timing, &mut servo, rig, &mut obs, stop)?;
    let wall = started.elapsed().as_secs_f64();
    let label = RunLabel {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: "rig".into(),
        controller: servo.controller().name().into(),
    };
    let mut summary = Summary::from_run(label, &res, timing.period(), wall);
    if sc.dim() == 2 {
        summary.frame_size = Some([sc.camera.width, sc.camera.height]);
    }
    let (sq, max, n) = obs.tracking;
    summary.tracking_error_px = (n > 0).then(|| TrackingError { rms: (sq / n as f64).sqrt(), max });
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    if res.frames > 0 {
        plot_dir(&dir)?;
    }
    Ok(RunOutcome { summary, dir })
}

/// The run's observer: the log, progress, the tracking error against the true centroid, and
/// the whole frames (dumps, animation) that the rendered sensor left in the slot.
struct RunObserver<'a> {
    log: LogWriter,
    progress: &'a mut dyn FnMut(&Progress),
    frames: u64,
    switches: usize,
    started: Instant,
    /// (Σ err², max err, n) of |y − K_p x − y₀|, px.
    tracking: (f64, f64, u64),
    slot: FrameSlot,
    faults: Option<FaultStats>,
    dumper: Option<FrameDumper>,
    animation: Option<(Animation, u64)>,
}

impl<'a> RunObserver<'a> {
    /// An observer that writes `dir/log.csv` and reports progress over `frames` frames: no
    /// frames kept, no fault statistics, dumps or animation.
    fn new(dir: &std::path::Path, progress: &'a mut dyn FnMut(&Progress), frames: u64) -> Result<Self, Error> {
        Ok(RunObserver {
            log: LogWriter::create(&dir.join("log.csv"))?,
            progress,
            frames,
            switches: 0,
            started: Instant::now(),
            tracking: (0.0, 0.0, 0),
            slot: FrameSlot::default(),
            faults: None,
            dumper: None,
            animation: None,
        })
    }
}

impl Observer for RunObserver<'_> {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), smc_control::Error> {
        self.log.frame(r)?;
        self.switches += r.control.switch.is_some() as usize;
        if let Some(f) = &mut self.faults {
            f.frame(r);
        }
        let y = r.measurement.y.as_ref();
        if let Some(y) = y.filter(|_| r.sample.truth.camera.is_some()) {
            let err = (y - &r.sample.truth.y).norm();
            // (NaN where a rig does not know the truth.)
            if err.is_finite() {
                self.tracking.0 += err * err;
                self.tracking.1 = self.tracking.1.max(err);
                self.tracking.2 += 1;
            }
        }
        let frame = self.slot.lock().map_err(|_| Error::Runtime("frame slot poisoned".into()))?.take();
        if let (Some(f), Some(d)) = (&frame, &self.dumper) {
            d.push(f.clone())?;
        }
        if let Some((anim, every)) = &mut self.animation {
            anim.track((r.control.ym[0], r.control.ym[1]), y.map(|y| (y[0], y[1])));
            // The animation shows the scene without the sensor noise (where the frame came
            // clean): what a person watching wants to see, and 4× smaller as a GIF.
            if let Some(f) = frame.filter(|f| f.index.is_multiple_of(*every)) {
                anim.push(f.image)?;
            }
        }
        let n = r.sample.frame;
        if n.is_multiple_of(64) || n + 1 == self.frames {
            let fps = (n + 1) as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
            (self.progress)(&Progress { done: n + 1, frames: self.frames, fps, switches: self.switches });
        }
        Ok(())
    }
}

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

/// A finite number from a flag's text (a clap value parser).
pub fn number(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err("must be finite".into()),
        Err(_) => Err("not a number".into()),
    }
}

/// Two finite numbers `A,B` from a flag's text (a clap value parser).
pub fn pair(text: &str) -> Result<(f64, f64), String> {
    match text.split(',').collect::<Vec<_>>()[..] {
        [a, b] => Ok((number(a)?, number(b)?)),
        _ => Err("expected two numbers A,B".into()),
    }
}

/// A multi-line error message (clap's) as one line: its first line, joined with the next when
/// the first ends in ':' (the flag is named there).
pub fn one_line(text: &str) -> String {
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines.next().unwrap_or("error: bad command line");
    let rest: Vec<&str> = lines.collect();
    let mut line = match (first.ends_with(':'), rest.first()) {
        (true, Some(next)) => format!("{first} {next}"),
        _ => first.to_string(),
    };
    // A value enum's choices: `[possible values: auto, vulkan, gl]`.
    if let Some(values) = rest.iter().find_map(|l| l.strip_prefix("[possible values: ")) {
        line.push_str(&format!(": expected one of {}", values.trim_end_matches(']')));
    }
    line
}

/// What `run` prints: the switch sequence and times, the residual, the rendering facts.
pub fn summary_text(s: &Summary, dir: &Path) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let mut seq = vec![s.switches.first().map_or(s.final_q, |w| w.from).to_string()];
    seq.extend(s.switches.iter().map(|w| w.to.to_string()));
    let _ = writeln!(
        out,
        "scenario {} ({} measurement, seed {}): {} frames, {:.1} s simulated in {:.3} s",
        s.scenario, s.measurement, s.seed, s.frames, s.duration_s, s.wall_s
    );
    let _ = writeln!(out, "switch sequence: {}", seq.join("→"));
    for w in &s.switches {
        let _ = writeln!(out, "  t = {:7.3} s  switch {}: S{} → S{}", w.t, w.k, w.from, w.to);
    }
    if let Some(r) = s.max_e_over_phi {
        let holds = if r < 1.0 { "|e| < φ_m at every measured sample" } else { "|e| reached φ_m" };
        let _ = writeln!(out, "monitor: {holds} (largest |e|/φ_m {r:.4})");
    }
    if let Some(m) = s.monitor.filter(|m| !m.settled) {
        let _ = writeln!(out, "warning: {}", unsettled_warning(m.unsettled_cycles));
    }
    let unit = s.unit();
    let _ = writeln!(
        out,
        "residual |e| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit}{}",
        s.residual.rms,
        s.residual.max,
        if s.interrupted { "  (interrupted)" } else { "" }
    );
    if s.true_error.rms.is_finite() {
        let _ = writeln!(
            out,
            "true error |y_true − y_m| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit} ({} controller)",
            s.true_error.rms, s.true_error.max, s.controller
        );
    } else {
        let _ = writeln!(
            out,
            "warning: the target was never measured: no reference started and no true error (null in summary.json; a sweep counts this run a failure)"
        );
    }
    if let (Some(r), Some(t)) = (&s.rendered, &s.tracking_error_px) {
        let _ = writeln!(
            out,
            "rendered on {} ({}), tracker {}: tracking error rms {:.3} px, max {:.3} px, {} lost frames, {:.0} fps",
            r.adapter.name,
            r.adapter.backend,
            r.tracker_path.as_str(),
            t.rms,
            t.max,
            s.lost_frames,
            s.fps
        );
    }
    if s.lost_frames + s.dropped_frames > 0 {
        let _ = writeln!(
            out,
            "target lost {} frames ({} dropped): coasted {}, monitor re-armed {} times, {} frames measured > 1 px off the disc",
            s.lost_frames + s.dropped_frames,
            s.dropped_frames,
            s.coast_frames,
            s.resumes.len(),
            s.identity_errors
        );
    }
    if let Some(j) = &s.joints {
        let _ = writeln!(
            out,
            "joints: {} frames at a joint limit, {} held back by the servo's acceleration or torque limit, {} saturated",
            j.at_limit_frames, j.accel_limited_frames, s.saturated_frames
        );
        if j.blocked {
            let _ = writeln!(
                out,
                "warning: a joint stood at its limit in the last 10 s: the reference asks for motion the joint limits block"
            );
        }
    }
    if let (Some(last), Some(ok)) = (s.estimator_resets.last(), s.estimator_recovered) {
        let verdict = match ok {
            true => "recovered (no reset in the last 10 s)",
            false => "did NOT recover: a reset in the last 10 s, the residual figures are not a tracking controller's",
        };
        let _ = writeln!(
            out,
            "warning: {}'s estimate was reset {} times (last at {:.2} s: {}); {verdict}",
            s.controller,
            s.estimator_resets.len(),
            last.t,
            last.reason
        );
    }
    if s.health.status != crate::sim::HealthStatus::Ok {
        let _ = writeln!(out, "warning: health {}: {}", s.health.status.as_str(), s.health.reasons.join("; "));
    }
    let _ = writeln!(out, "wrote {}", dir.display());
    out
}

/// What a run whose monitor never settled says (the terminal's and Python's warning).
pub fn unsettled_warning(cycles: u32) -> String {
    format!(
        "the monitor went through all its pre-compensators {cycles} times without one that holds: \
         either no S_q makes −K_p S_q Hurwitz — is the image mirrored (det K_p < 0: a camera above \
         a z-up world, a mirror, a sensor read out flipped)? The paper's convention is y = K_p x + \
         y₀ with the world's z axis pointing away from the camera — or the arm cannot follow its \
         commands (blocked at a joint limit, held back by its servo)"
    )
}

/// Check that `path` can be written (its folder exists and accepts a file) without leaving
/// anything behind.
fn check_writable(param: Param, path: &Path) -> Result<(), Error> {
    let at = |what: String| Error::param(param, Some(path.display().to_string()), what);
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if path.is_dir() {
        return Err(at("is a folder".into()));
    }
    if !parent.is_dir() {
        return Err(at(format!("folder {} does not exist", parent.display())));
    }
    output::probe_writable(&parent).map_err(|why| at(format!("cannot write there ({why})")))
}

/// Check a sequence tracker's settings (the window's side, a finite start).
pub fn check_sequence(cfg: &TrackerConfig, init: Option<(f64, f64)>) -> Result<(), Error> {
    crate::vision::tracker::check_window(cfg.window, None)
        .map_err(|m| Error::param(Param::Window, Some(cfg.window.to_string()), m))?;
    if let Some((x, y)) = init.filter(|(x, y)| !x.is_finite() || !y.is_finite()) {
        return Err(Error::param(Param::Init, None, format!("must be finite (got {x}, {y})")));
    }
    Ok(())
}

/// Image files to track, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackRequest {
    /// PNG or JPEG files.
    pub files: Vec<PathBuf>,
    /// Start with the window centred here instead of searching the first frame, px.
    pub init: Option<(f64, f64)>,
    /// The tracker's settings.
    pub tracker: TrackerConfig,
}

/// Track the disc through image files (CPU path), writing `file,cx,cy,m00,status` CSV to
/// `out`. A file that cannot be read gets an `error` row and a line through `warn`, and the
/// others are still tracked; the result is then an input error naming how many failed.
pub fn track_files(req: &TrackRequest, out: &mut dyn Write, warn: &mut dyn FnMut(&str)) -> Result<(), Error> {
    check_sequence(&req.tracker, req.init)?;
    let mut csv = csv::Writer::from_writer(out);
    let csv_err = |e: csv::Error| Error::Runtime(format!("output: {e}"));
    csv.write_record(["file", "cx", "cy", "m00", "status"]).map_err(csv_err)?;
    let mut tracker = SequenceTracker::new(req.tracker, req.init);
    let mut failed = 0usize;
    for file in &req.files {
        let name = file.display().to_string();
        let decoded = image::ImageReader::open(file)
            .map_err(|e| crate::io_reason(&e))
            .and_then(|r| r.with_guessed_format().map_err(|e| crate::io_reason(&e)))
            .and_then(|r| r.decode().map_err(|e| e.to_string()));
        let tracked = match decoded {
            Ok(img) => tracker.track(&img.to_rgba8()).map_err(|e| e.to_string()),
            Err(why) => Err(why),
        };
        let Tracked { track, resized, size: (w, h) } = match tracked {
            Ok(t) => t,
            Err(why) => {
                warn(&format!("error: {name}: {why}"));
                csv.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
                failed += 1;
                continue;
            }
        };
        if resized {
            warn(&format!("note: {name}: {w}×{h} differs from the previous frame's size; searching it whole"));
        }
        let (cx, cy) = match track.centroid {
            Some((x, y)) => (format!("{x:.4}"), format!("{y:.4}")),
            None => (String::new(), String::new()),
        };
        csv.write_record([name.as_str(), &cx, &cy, &track.m00.to_string(), track.status.as_str()]).map_err(csv_err)?;
        csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    }
    csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    if failed > 0 {
        return Err(Error::input(format!("{failed} of {} files could not be read", req.files.len())));
    }
    Ok(())
}
