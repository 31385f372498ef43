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
use std::sync::{Arc, Mutex};
use std::time::Instant;

use nalgebra::Vector2;
use serde_json::json;

use crate::Error;
use crate::faults::{Fault, FaultStats};
use crate::gpu::{BackendChoice, Gpu};
use crate::output::{self, Animation, FrameDumper, LogWriter, RunLabel, Summary};
use crate::render::{FrameSpec, Renderer};
use crate::scenario::{PlantModel, Scenario};
use crate::sensor::{FrameSlot, FullFrames, RenderedConfig, RenderedSensor};
use crate::sim::{self, FrameRecord, IdealSensor, Observer, Sensor};
use crate::tracker::{Tracker, TrackerConfig};

/// How y is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasurementKind {
    /// Render each frame and track the disc in it (visual servo only).
    Rendered,
    /// The exact output plus Gaussian noise.
    Ideal,
}

impl MeasurementKind {
    /// The `--measurement` flag for this scenario: `rendered` by default for the visual servo,
    /// `ideal` for other plants (which have no camera).
    pub fn resolve(flag: Option<&str>, sc: &Scenario) -> Result<Self, Error> {
        let camera = sc.plant.kind() == "visual-servo";
        match flag {
            None if camera => Ok(MeasurementKind::Rendered),
            None | Some("ideal") => Ok(MeasurementKind::Ideal),
            Some("rendered") if camera => Ok(MeasurementKind::Rendered),
            Some("rendered") => Err(Error::Input(format!(
                "--measurement rendered: the {} plant has no camera; use --measurement ideal",
                sc.plant.kind()
            ))),
            Some(m) => Err(Error::Input(format!("--measurement {m}: expected rendered or ideal"))),
        }
    }

    /// As written in `summary.json`.
    pub fn as_str(&self) -> &'static str {
        match self {
            MeasurementKind::Rendered => "rendered",
            MeasurementKind::Ideal => "ideal",
        }
    }
}

/// The scenario overrides that `run`'s own flags stand for (`--seed`, `--duration`,
/// `--tracker`), after the user's `--set`s, checked.
pub fn run_overrides(
    set: &[String],
    seed: Option<u64>,
    duration: Option<f64>,
    tracker: Option<&str>,
) -> Result<Vec<String>, Error> {
    let mut overrides = set.to_vec();
    overrides.extend(seed.map(|s| format!("seed={s}")));
    if let Some(d) = duration {
        if !d.is_finite() || d <= 0.0 {
            return Err(Error::Input(format!("--duration: must be a positive number of seconds (got {d})")));
        }
        overrides.push(format!("duration={d:?}"));
    }
    if let Some(t) = tracker {
        t.parse::<crate::scenario::TrackerPathChoice>().map_err(|m| Error::Input(format!("--tracker {t}: {m}")))?;
        overrides.push(format!("tracker.path=\"{t}\""));
    }
    Ok(overrides)
}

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
    /// ([`RenderedSensor::with_look_ahead`]; the same results either way).
    pub look_ahead: bool,
}

impl RunRequest {
    /// The scenario with its default measurement, into a new folder under `runs/`.
    pub fn new(scenario: Scenario) -> Result<Self, Error> {
        let measurement = MeasurementKind::resolve(None, &scenario)?;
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
    let model = sc.model()?;
    let rendered = req.measurement == MeasurementKind::Rendered;
    if rendered && !matches!(model.plant, PlantModel::VisualServo(_)) {
        return Err(Error::Input(format!("--measurement rendered: the {} plant has no camera", sc.plant.kind())));
    }
    if !rendered && (req.dump_frames || req.animation) {
        return Err(Error::Input(
            "--dump-frames and --animation need --measurement rendered (ideal has no images)".into(),
        ));
    }
    if !rendered && sc.faults.iter().any(Fault::needs_frames) {
        return Err(Error::Input("faults act on the camera's frames: they need --measurement rendered".into()));
    }
    let existed = req.out.as_ref().is_some_and(|d| d.exists());
    let dir = output::prepare_dir(req.out.as_deref(), &sc.name, req.force)?;
    let gpu = match rendered.then(|| Gpu::open(req.backend)).transpose() {
        Ok(g) => g,
        Err(e) => {
            // No adapter: leave nothing behind (the folder is still empty).
            if !existed {
                let _ = std::fs::remove_dir(&dir);
            }
            return Err(e);
        }
    };
    let timing = model.timing;
    // The animation shows about 10 frames per simulated second.
    let anim_every = ((timing.fps / 10.0).round() as u64).max(1);
    let slot: FrameSlot = Arc::new(Mutex::new(None));
    let mut extra = serde_json::Map::new();
    let (mut rendered, mut ideal) = match &gpu {
        Some(gpu) => {
            let full = match (req.dump_frames, req.animation) {
                (true, _) => FullFrames::Every(1),
                (false, true) => FullFrames::Every(anim_every),
                (false, false) => FullFrames::Never,
            };
            let s = RenderedSensor::new(gpu, RenderedConfig::from_scenario(sc, gpu, full))?;
            extra.extend(s.report());
            (Some(s.with_frame_slot(slot.clone()).with_look_ahead(req.look_ahead)?), None)
        }
        None => (None, Some(IdealSensor::new(model.measurement_sigma, model.seed))),
    };
    let sensor: &mut dyn Sensor = match (&mut rendered, &mut ideal) {
        (Some(r), _) => r,
        (None, Some(i)) => i,
        (None, None) => return Err(Error::Runtime("no sensor".into())),
    };
    let size = [sc.camera.width, sc.camera.height];
    let mut obs = RunObserver {
        log: LogWriter::create(&dir.join("log.csv"))?,
        progress,
        frames: timing.frames(),
        switches: 0,
        started: Instant::now(),
        tracking: (0.0, 0.0, 0),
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
    };
    let mut controller = model.controller;
    let started = Instant::now();
    let sensor_name = sensor.name().to_string();
    let result = sim::run(&timing, model.plant.as_plant(), &mut controller, sensor, &mut obs, stop);
    // Finish the writers whatever happened, so files are whole.
    let dumped = obs.dumper.take().map(|d| d.finish()).transpose();
    let anim_frames = obs.animation.take().map(|(a, _)| a.finish()).transpose();
    let res = result?;
    let wall = started.elapsed().as_secs_f64();
    match &model.plant {
        PlantModel::VisualServo(_) => {
            let (sq, max, n) = obs.tracking;
            let rms = (sq / n.max(1) as f64).sqrt();
            extra.insert("tracking_error_px".into(), json!({ "rms": rms, "max": max }));
            extra.insert("frame_size".into(), json!(size));
        }
        PlantModel::NormalForm(_) => {
            extra.insert("plant".into(), json!(sc.plant.kind()));
        }
    }
    if let Some((hits, misses)) = rendered.as_ref().and_then(|r| r.look_ahead_counts()) {
        // Frames whose render was started while the one before was tracked, and the others.
        extra.insert("look_ahead".into(), json!({ "frames": hits, "missed": misses }));
    }
    if let Some(f) = &obs.faults {
        extra.insert("faults".into(), f.report());
    }
    if let Some(d) = dumped? {
        extra.insert("frames_dumped".into(), json!(d));
    }
    if let Some(a) = anim_frames? {
        extra.insert("animation_frames".into(), json!(a));
    }
    let label = RunLabel {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: sensor_name,
        controller: controller.name().into(),
    };
    let summary = Summary::from_run(label, &res, timing.period(), wall, extra);
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    // A run stopped before its first frame has nothing to plot.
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

impl Observer for RunObserver<'_> {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), Error> {
        self.log.frame(r)?;
        self.switches += r.control.switch.is_some() as usize;
        if let Some(f) = &mut self.faults {
            f.frame(r);
        }
        let y = r.measurement.y.as_ref();
        if let Some(y) = y.filter(|_| r.sample.truth.camera.is_some()) {
            let err = (y - &r.sample.truth.y).norm();
            self.tracking.0 += err * err;
            self.tracking.1 = self.tracking.1.max(err);
            self.tracking.2 += 1;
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
        return Err(Error::Input(format!("{}: no log.csv in this folder", dir.display())));
    }
    let log = crate::plot::read_log(&log_path)?;
    if log.series.t.is_empty() {
        return Err(Error::Input(format!("{}: no complete row to plot", log_path.display())));
    }
    let size = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| Some((v["frame_size"][0].as_u64()? as u32, v["frame_size"][1].as_u64()? as u32)))
        .unwrap_or((640, 480));
    let files = crate::plot::draw_all(&log.series, &dir.join("plots"), size)?;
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
    match (first.ends_with(':'), lines.next()) {
        (true, Some(next)) => format!("{first} {next}"),
        _ => first.to_string(),
    }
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
    let unit = if s.extra.contains_key("plant") { "" } else { " px" };
    let _ = writeln!(
        out,
        "residual |e| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit}{}",
        s.residual.rms_last_10s,
        s.residual.max_last_10s,
        if s.interrupted { "  (interrupted)" } else { "" }
    );
    let _ = writeln!(
        out,
        "true error |y_true − y_m| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit} ({} controller)",
        s.true_error.rms_last_10s, s.true_error.max_last_10s, s.controller
    );
    if let (Some(a), Some(p)) = (s.extra.get("adapter"), s.extra.get("tracker_path")) {
        let t = &s.extra["tracking_error_px"];
        let _ = writeln!(
            out,
            "rendered on {} ({}), tracker {}: tracking error rms {:.3} px, max {:.3} px, {} lost frames, {:.0} fps",
            a["name"].as_str().unwrap_or("?"),
            a["backend"].as_str().unwrap_or("?"),
            p.as_str().unwrap_or("?"),
            t["rms"].as_f64().unwrap_or(0.0),
            t["max"].as_f64().unwrap_or(0.0),
            s.lost_frames,
            s.fps
        );
    }
    let _ = writeln!(out, "wrote {}", dir.display());
    out
}

/// Check that `path` can be written (its folder exists and accepts a file) without leaving
/// anything behind.
fn check_writable(flag: &str, path: &Path) -> Result<(), Error> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if path.is_dir() {
        return Err(Error::Input(format!("{flag} {}: is a folder", path.display())));
    }
    if !parent.is_dir() {
        return Err(Error::Input(format!("{flag} {}: folder {} does not exist", path.display(), parent.display())));
    }
    output::probe_writable(&parent)
        .map_err(|why| Error::Input(format!("{flag} {}: cannot write there ({why})", path.display())))
}

/// One frame of a scenario's scene to render.
#[derive(Debug, Clone)]
pub struct RenderRequest {
    /// The scenario (arm, camera, noise, seed).
    pub scenario: Scenario,
    /// Joint angles (default: θ(0)).
    pub theta: Option<Vector2<f64>>,
    /// Camera angle (default: ψ(0)).
    pub psi: Option<f64>,
    /// Image noise σ (default: the scenario's).
    pub noise: Option<f64>,
    /// Noise seed (default: the scenario's).
    pub seed: Option<u64>,
    /// Frame index (selects the noise pattern).
    pub frame: u64,
    /// GPU backend.
    pub backend: BackendChoice,
    /// The PNG; the sidecar goes beside it with the extension `.json`.
    pub out: PathBuf,
}

/// What [`render_frame`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// The PNG.
    pub png: PathBuf,
    /// The JSON sidecar of its ground truth.
    pub sidecar: PathBuf,
    /// The analytic disc centroid, px.
    pub disc_px: Vector2<f64>,
    /// ψ, rad.
    pub psi: f64,
    /// (width, height), px.
    pub size: [u32; 2],
    /// The adapter, in words.
    pub adapter: String,
}

impl std::fmt::Display for Rendered {
    /// What `render` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ([w, h], d) = (self.size, self.disc_px);
        write!(
            f,
            "wrote {} ({w}×{h}, ψ = {:.4}, disc at ({:.3}, {:.3}) px) and {} on {}",
            self.png.display(),
            self.psi,
            d[0],
            d[1],
            self.sidecar.display(),
            self.adapter
        )
    }
}

/// One frame of a scenario's scene, validated: what to render and its ground truth.
#[derive(Debug, Clone)]
pub struct SceneFrame {
    /// The frame as the renderer takes it (pose, camera map, noise, seed, index).
    pub spec: FrameSpec,
    /// Joint angles, rad.
    pub theta: Vector2<f64>,
    /// Camera angle, rad.
    pub psi: f64,
}

impl SceneFrame {
    /// The frame at θ and ψ (defaults: θ(0), ψ(0)) with noise σ (default: the scenario's) for
    /// `seed` (default: the scenario's) and `frame`. `flag` names an argument in messages
    /// (`--theta` on the command line, `theta` in Python).
    pub fn new(
        sc: &Scenario,
        theta: Option<Vector2<f64>>,
        psi: Option<f64>,
        noise: Option<f64>,
        seed: Option<u64>,
        frame: u64,
        flag: fn(&str) -> String,
    ) -> Result<Self, Error> {
        let theta = theta.unwrap_or(sc.theta0());
        let psi = psi.unwrap_or(sc.camera.psi.initial);
        let sigma = noise.unwrap_or(sc.noise.image_sigma);
        for (name, v) in [("theta", theta[0]), ("theta", theta[1]), ("psi", psi), ("noise", sigma)] {
            if !v.is_finite() {
                return Err(Error::Input(format!("{}: must be finite (got {v})", flag(name))));
            }
        }
        if sigma < 0.0 {
            return Err(Error::Input(format!("{}: σ must be ≥ 0 grey levels (got {sigma})", flag("noise"))));
        }
        let vs = sc.visual_servo();
        let mut spec = FrameSpec::new(&vs.arm, theta, vs.camera.projection(psi));
        spec.noise_sigma = sigma;
        spec.seed = seed.unwrap_or(sc.seed);
        spec.frame = frame;
        Ok(SceneFrame { spec, theta, psi })
    }

    /// The ground truth (the sidecar's keys but the adapter): K_p, y₀, the disc's world position
    /// and analytic centroid, its radius, the pose, noise, seed, frame and size.
    pub fn truth(&self, sc: &Scenario) -> serde_json::Value {
        let (spec, theta) = (&self.spec, self.theta);
        let (kp, y0, d) = (spec.projection.kp, spec.projection.y0, spec.disc_px());
        json!({
            "kp": [[kp[(0, 0)], kp[(0, 1)]], [kp[(1, 0)], kp[(1, 1)]]],
            "y0": [y0[0], y0[1]],
            "disc_world_mm": [spec.wrist[0], spec.wrist[1]],
            "disc_px_true": [d[0], d[1]],
            "disc_radius_mm": spec.look.disc_radius,
            "psi": self.psi,
            "theta": [theta[0], theta[1]],
            "noise_sigma": spec.noise_sigma,
            "seed": spec.seed,
            "frame": spec.frame,
            "width": sc.camera.width,
            "height": sc.camera.height,
            "scenario": sc.name,
        })
    }
}

/// Render one frame to a PNG with a JSON sidecar of its ground truth (K_p, y₀, the disc's
/// analytic centroid, the pose, noise and adapter).
pub fn render_frame(req: &RenderRequest) -> Result<Rendered, Error> {
    let sc = &req.scenario;
    let f = SceneFrame::new(sc, req.theta, req.psi, req.noise, req.seed, req.frame, |n| format!("--{n}"))?;
    let out = &req.out;
    if out.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) != Some("png".into()) {
        return Err(Error::Input(format!("--out {}: must end in .png", out.display())));
    }
    check_writable("--out", out)?;
    let cam = sc.camera();
    let gpu = Gpu::open(req.backend)?;
    let mut renderer = Renderer::new(&gpu, cam.size[0], cam.size[1])?;
    renderer.render(&gpu, &f.spec, None)?;
    let img = renderer.read_full(&gpu)?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Runtime(format!("PNG encoding: {e}")))?;
    let mut sidecar = f.truth(sc);
    sidecar["adapter"] = json!(gpu.report);
    let json_path = out.with_extension("json");
    output::write_atomic(out, &png)?;
    output::write_json_atomic(&json_path, &sidecar)?;
    Ok(Rendered {
        png: out.clone(),
        sidecar: json_path,
        disc_px: f.spec.disc_px(),
        psi: f.psi,
        size: cam.size,
        adapter: gpu.report.to_string(),
    })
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
    crate::tracker::check_window(req.tracker.window, None).map_err(|m| Error::Input(format!("--window: {m}")))?;
    if let Some((x, y)) = req.init.filter(|(x, y)| !x.is_finite() || !y.is_finite()) {
        return Err(Error::Input(format!("--init: must be finite (got {x},{y})")));
    }
    let mut csv = csv::Writer::from_writer(out);
    let csv_err = |e: csv::Error| Error::Runtime(format!("output: {e}"));
    csv.write_record(["file", "cx", "cy", "m00", "status"]).map_err(csv_err)?;
    let mut tracker: Option<Tracker> = None;
    let mut failed = 0usize;
    for file in &req.files {
        let name = file.display().to_string();
        let decoded = image::ImageReader::open(file)
            .map_err(|e| crate::io_reason(&e))
            .and_then(|r| r.with_guessed_format().map_err(|e| crate::io_reason(&e)))
            .and_then(|r| r.decode().map_err(|e| e.to_string()));
        let img = match decoded {
            Ok(img) => img.to_rgba8(),
            Err(why) => {
                warn(&format!("error: {name}: {why}"));
                csv.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
                failed += 1;
                continue;
            }
        };
        let (w, h) = img.dimensions();
        if tracker.as_ref().is_none_or(|t| t.frame_size() != (w, h)) {
            if tracker.is_some() {
                warn(&format!("note: {name}: {w}×{h} differs from the previous frame's size; searching it whole"));
            }
            match Tracker::new(req.tracker, w, h) {
                Ok(mut t) => {
                    if let (Some((x, y)), None) = (req.init, &tracker) {
                        t.start_at(x, y);
                    }
                    tracker = Some(t);
                }
                Err(e) => {
                    warn(&format!("error: {name}: {e}"));
                    csv.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
                    failed += 1;
                    tracker = None;
                    continue;
                }
            }
        }
        let Some(t) = tracker.as_mut() else { continue };
        let track = t.track_cpu(&img)?;
        let (cx, cy) = match track.centroid {
            Some((x, y)) => (format!("{x:.4}"), format!("{y:.4}")),
            None => (String::new(), String::new()),
        };
        csv.write_record([name.as_str(), &cx, &cy, &track.m00.to_string(), track.status.as_str()]).map_err(csv_err)?;
        csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    }
    csv.flush().map_err(|e| Error::Runtime(format!("output: {e}")))?;
    if failed > 0 {
        return Err(Error::Input(format!("{failed} of {} files could not be read", req.files.len())));
    }
    Ok(())
}
