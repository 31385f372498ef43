//! The `smc-servo` command line: the edge where flags, files and terminals live.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use smc_servo::Error;
use smc_servo::output::{self, CsvLog, Summary};
use smc_servo::scenario::{self, Scenario};
use smc_servo::sim::{self, FrameRecord, IdealSensor, LoopConfig, Observer};

#[derive(Parser)]
#[command(
    name = "smc-servo",
    version,
    about = "Uncalibrated visual servoing with sliding mode control and a monitoring function"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario's closed loop; write log.csv, summary.json and plots/ into the output folder.
    Run(RunArgs),
    /// List the built-in scenarios.
    Scenarios,
    /// Render one frame of a scenario's scene to a PNG, with a JSON sidecar of its ground truth.
    Render(RenderArgs),
    /// Track the red disc through a sequence of image files (CPU path); CSV on stdout.
    Track(TrackArgs),
    /// Measure the pipeline's speed on this machine (medians, same run, so ratios compare).
    Bench {
        /// Print one JSON object on stdout instead of a table.
        #[arg(long)]
        json: bool,
        /// Fewer repetitions (for a quick look).
        #[arg(long)]
        quick: bool,
        /// GPU backend: vulkan, gl or auto.
        #[arg(long)]
        backend: Option<String>,
    },
    /// Redraw the plots of a run folder from its log.csv.
    Plot {
        /// The run folder (holding log.csv).
        dir: PathBuf,
    },
    /// Scenario utilities.
    Scenario {
        #[command(subcommand)]
        action: ScenarioAction,
    },
}

#[derive(Subcommand)]
enum ScenarioAction {
    /// Print the complete TOML of a scenario (built-in name or file).
    Show {
        name: String,
        /// Override a key, e.g. --set camera.psi.initial=0.5 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Built-in scenario name or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Output folder (default: a new folder under runs/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    #[arg(long)]
    force: bool,
    /// How y is measured: `rendered` (render + track each frame; the default for the visual
    /// servo) or `ideal` (exact output plus Gaussian noise; the only one for other plants).
    #[arg(long)]
    measurement: Option<String>,
    /// GPU backend for rendered measurement: vulkan, gl or auto (default: $SMC_SERVO_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// Tracker path: cpu, gpu or auto (default: the scenario's tracker.path).
    #[arg(long)]
    tracker: Option<String>,
    /// Write every camera frame to frames/NNNNNN.png (rendered measurement).
    #[arg(long)]
    dump_frames: bool,
    /// Write animation.gif: the run at about 10 frames/s with the trajectories drawn over it.
    #[arg(long)]
    animation: bool,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scenario's duration, s.
    #[arg(long)]
    duration: Option<f64>,
    /// Override a scenario key, e.g. --set controller.c=3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(clap::Args)]
struct TrackArgs {
    /// Image files (PNG or JPEG), tracked in the order given.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Start with the window centred at X,Y px instead of searching the first frame.
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    init: Option<String>,
    /// Window side, px.
    #[arg(long, default_value_t = 100)]
    window: u32,
    /// Redness threshold τ, grey levels (w = max(0, R − max(G, B) − τ)).
    #[arg(long, default_value_t = 40)]
    threshold: u8,
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Built-in scenario name or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Joint angles θ₁,θ₂ in rad (default: the scenario's θ(0)).
    #[arg(long, value_name = "A,B", allow_hyphen_values = true)]
    theta: Option<String>,
    /// Camera angle ψ in rad (default: the scenario's ψ(0)).
    #[arg(long, allow_hyphen_values = true)]
    psi: Option<String>,
    /// Image noise σ in grey levels (default: the scenario's noise.image_sigma).
    #[arg(long, allow_hyphen_values = true)]
    noise: Option<String>,
    /// Noise seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Frame index (selects the noise pattern).
    #[arg(long, default_value_t = 0)]
    frame: u64,
    /// GPU backend: vulkan, gl or auto (default: $SMC_SERVO_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// Output PNG; the sidecar goes beside it with the extension .json.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind::*;
            if matches!(e.kind(), DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand) {
                let _ = e.print();
                return ExitCode::from(if e.kind() == DisplayHelpOnMissingArgumentOrSubcommand { 2 } else { 0 });
            }
            // One line: clap's first line names the problem; when it ends in ':' the flag is on
            // the next line.
            let text = e.render().to_string();
            let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
            let first = lines.next().unwrap_or("error: bad command line");
            match (first.ends_with(':'), lines.next()) {
                (true, Some(next)) => eprintln!("{first} {next}"),
                _ => eprintln!("{first}"),
            }
            return ExitCode::from(2);
        }
    };
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

fn dispatch(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Run(a) => cmd_run(a),
        Command::Render(a) => cmd_render(a),
        Command::Track(a) => cmd_track(a),
        Command::Plot { dir } => cmd_plot(&dir),
        Command::Bench { json, quick, backend } => cmd_bench(json, quick, backend.as_deref()),
        Command::Scenarios => {
            for (name, desc) in scenario::builtins() {
                println!("{name:<18} {desc}");
            }
            Ok(())
        }
        Command::Scenario { action: ScenarioAction::Show { name, set } } => {
            let sc = scenario::load(&name, &set)?;
            print!("{}", sc.to_toml());
            Ok(())
        }
    }
}

fn cmd_run(a: RunArgs) -> Result<(), Error> {
    use smc_servo::gpu::{BackendChoice, Gpu};
    let mut overrides = a.set.clone();
    if let Some(seed) = a.seed {
        overrides.push(format!("seed={seed}"));
    }
    if let Some(d) = a.duration {
        if !d.is_finite() || d <= 0.0 {
            return Err(Error::Input(format!("--duration: must be a positive number of seconds (got {d})")));
        }
        overrides.push(format!("duration={d:?}"));
    }
    if let Some(t) = &a.tracker {
        if !["cpu", "gpu", "auto"].contains(&t.as_str()) {
            return Err(Error::Input(format!("--tracker {t}: expected cpu, gpu or auto")));
        }
        overrides.push(format!("tracker.path=\"{t}\""));
    }
    let sc = scenario::load(&a.scenario, &overrides)?;
    let rendered = match a.measurement.as_deref() {
        None => sc.is_visual_servo(),
        Some("rendered") if !sc.is_visual_servo() => {
            return Err(Error::Input(format!(
                "--measurement rendered: the {} plant has no camera; use --measurement ideal",
                sc.plant.kind
            )));
        }
        Some("rendered") => true,
        Some("ideal") => false,
        Some(m) => return Err(Error::Input(format!("--measurement {m}: expected rendered or ideal"))),
    };
    if !rendered && (a.dump_frames || a.animation) {
        return Err(Error::Input(
            "--dump-frames and --animation need --measurement rendered (ideal has no images)".into(),
        ));
    }
    let backend = BackendChoice::resolve(a.backend.as_deref())?;
    let existed = a.out.as_ref().is_some_and(|d| d.exists());
    let dir = output::prepare_dir(a.out.as_deref(), &sc.name, a.force)?;
    let gpu = match rendered.then(|| Gpu::open(backend)).transpose() {
        Ok(g) => g,
        Err(e) => {
            // No adapter: leave nothing behind (the folder is still empty).
            if !existed {
                let _ = std::fs::remove_dir(&dir);
            }
            return Err(e);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // If a handler cannot be installed (already set), Ctrl-C simply kills the process; the
        // log is still valid up to the last row.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    }
    let opts = RunOptions { dump_frames: a.dump_frames, animation: a.animation };
    let summary = if sc.is_visual_servo() {
        run_to_dir(&sc, gpu.as_ref(), &dir, &stop, opts)?
    } else {
        run_plant_to_dir(&sc, &dir, &stop)?
    };
    print_summary(&summary, &dir);
    Ok(())
}

#[derive(Clone, Copy)]
struct RunOptions {
    dump_frames: bool,
    animation: bool,
}

/// Progress bar on stderr (hidden when stderr is not a terminal), the CSV log, tracking-error
/// figures, frame dumps and the animation.
struct RunObserver {
    log: CsvLog,
    bar: ProgressBar,
    switches: usize,
    started: Instant,
    track_sq: f64,
    track_max: f64,
    track_n: u64,
    dumper: Option<output::FrameDumper>,
    animation: Option<(output::Animation, u64)>,
}

impl Observer for RunObserver {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), Error> {
        self.log.frame(r)?;
        self.switches += r.control.switch.is_some() as usize;
        let y = r.measurement.y;
        if let Some(y) = y {
            let err = (y - r.scene.disc_px).norm();
            self.track_sq += err * err;
            self.track_max = self.track_max.max(err);
            self.track_n += 1;
        }
        if let (Some(img), Some(d)) = (&r.measurement.frame, &self.dumper) {
            d.push(r.scene.frame, img.clone())?;
        }
        if let Some((anim, every)) = &mut self.animation {
            anim.track((r.control.ym[0], r.control.ym[1]), y.map(|y| (y[0], y[1])));
            if let Some(img) = r.measurement.frame.as_ref().filter(|_| r.scene.frame.is_multiple_of(*every)) {
                anim.push(img.clone())?;
            }
        }
        if r.scene.frame.is_multiple_of(64) {
            let fps = (r.scene.frame + 1) as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
            self.bar.set_position(r.scene.frame + 1);
            self.bar.set_message(format!("{fps:.0} fps, {} switches", self.switches));
        }
        Ok(())
    }
}

fn run_to_dir(
    sc: &Scenario,
    gpu: Option<&smc_servo::gpu::Gpu>,
    dir: &std::path::Path,
    stop: &AtomicBool,
    opts: RunOptions,
) -> Result<Summary, Error> {
    use smc_servo::sim::{FullFrames, RenderedSensor, Sensor, TrackerPath};
    let cfg = LoopConfig::from_scenario(sc);
    let mut controller = sc.controller();
    // The animation shows about 10 frames per simulated second.
    let anim_every = ((cfg.fps / 10.0).round() as u64).max(1);
    let mut sensor: Box<dyn Sensor + '_> = match gpu {
        Some(gpu) => {
            let full = if opts.dump_frames {
                FullFrames::Every(1)
            } else if opts.animation {
                FullFrames::Every(anim_every)
            } else {
                FullFrames::Never
            };
            let path = TrackerPath::parse(&sc.tracker.path, gpu)?;
            let cam = sc.camera();
            Box::new(RenderedSensor::new(
                gpu,
                cam.size,
                sc.arm(),
                sc.noise.image_sigma,
                sc.seed,
                sc.tracker_config(),
                path,
                full,
            )?)
        }
        None => Box::new(IdealSensor::new(sc.noise.measurement_px, sc.seed)),
    };
    let bar = ProgressBar::new(cfg.frames());
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let animation = if opts.animation {
        let delay = (1000.0 * anim_every as f64 / cfg.fps).round() as u32;
        Some((output::Animation::new(&dir.join("animation.gif"), delay, cfg.camera.size[0], 480)?, anim_every))
    } else {
        None
    };
    let mut obs = RunObserver {
        log: CsvLog::create(&dir.join("log.csv"))?,
        bar,
        switches: 0,
        started: Instant::now(),
        track_sq: 0.0,
        track_max: 0.0,
        track_n: 0,
        dumper: if opts.dump_frames { Some(output::FrameDumper::new(dir)?) } else { None },
        animation,
    };
    let started = Instant::now();
    let result = sim::run(&cfg, &mut controller, sensor.as_mut(), &mut obs, Some(stop));
    // Finish the writers whatever happened, so files are whole.
    let dumped = obs.dumper.take().map(|d| d.finish()).transpose();
    let anim_frames = obs.animation.take().map(|(a, _)| a.finish()).transpose();
    let res = result?;
    let wall = started.elapsed().as_secs_f64();
    obs.bar.finish_and_clear();
    let mut extra = sensor.report();
    let n = obs.track_n.max(1) as f64;
    extra.insert(
        "tracking_error_px".into(),
        serde_json::json!({ "rms": (obs.track_sq / n).sqrt(), "max": obs.track_max }),
    );
    extra.insert("frame_size".into(), serde_json::json!(cfg.camera.size));
    if let Some(d) = dumped? {
        extra.insert("frames_dumped".into(), serde_json::json!(d));
    }
    if let Some(a) = anim_frames? {
        extra.insert("animation_frames".into(), serde_json::json!(a));
    }
    let summary = Summary::from_run(sc, sensor.name(), &res, 1.0 / cfg.fps, wall, extra);
    finish_run(dir, &summary, (cfg.camera.size[0], cfg.camera.size[1]))?;
    Ok(summary)
}

/// A normal-form plant (see `smc_servo::plant`): the output-feedback loop, log, summary, plots.
fn run_plant_to_dir(sc: &Scenario, dir: &std::path::Path, stop: &AtomicBool) -> Result<Summary, Error> {
    let Some((plant, bounds)) = sc.normal_form_plant() else {
        return Err(Error::Input(format!("plant `{}` is not a normal-form plant", sc.plant.kind)));
    };
    let cfg = sc.plant_loop();
    let mut controller = sc.controller().with_bounds(Arc::new(bounds));
    let mut log = output::PlantLog::create(&dir.join("log.csv"), smc_servo::plant::Plant::dim(&plant))?;
    let bar = ProgressBar::new(cfg.frames());
    let mut obs = |r: &smc_servo::sim::PlantRecord| {
        if r.frame.is_multiple_of(256) {
            bar.set_position(r.frame + 1);
        }
        log.row(r)
    };
    let started = Instant::now();
    let res = sim::run_plant(&cfg, &plant, &mut controller, &mut obs, Some(stop))?;
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut extra = serde_json::Map::new();
    extra.insert("plant".into(), serde_json::json!(sc.plant.kind));
    let summary = Summary::from_run(sc, "ideal", &res, cfg.period, wall, extra);
    finish_run(dir, &summary, (640, 480))?;
    Ok(summary)
}

/// Write the summary (atomically), then the plots from the log just written.
fn finish_run(dir: &std::path::Path, summary: &Summary, frame: (u32, u32)) -> Result<(), Error> {
    output::write_json_atomic(&dir.join("summary.json"), summary)?;
    let log = smc_servo::plot::read_log(&dir.join("log.csv"))?;
    smc_servo::plot::draw_all(&log.series, &dir.join("plots"), frame)?;
    Ok(())
}

fn cmd_plot(dir: &std::path::Path) -> Result<(), Error> {
    let log_path = dir.join("log.csv");
    if !log_path.is_file() {
        return Err(Error::Input(format!("{}: no log.csv in this folder", dir.display())));
    }
    let log = smc_servo::plot::read_log(&log_path)?;
    if log.series.t.is_empty() {
        return Err(Error::Input(format!("{}: no complete row to plot", log_path.display())));
    }
    let size = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| Some((v["frame_size"][0].as_u64()? as u32, v["frame_size"][1].as_u64()? as u32)))
        .unwrap_or((640, 480));
    let files = smc_servo::plot::draw_all(&log.series, &dir.join("plots"), size)?;
    if let Some(line) = log.truncated_at {
        eprintln!(
            "note: {} ends in a partial or malformed row at line {line}: plotted the {} rows before it",
            log_path.display(),
            log.series.t.len()
        );
    }
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn print_summary(s: &Summary, dir: &std::path::Path) {
    let mut seq = vec![s.switches.first().map_or(s.final_q, |w| w.from).to_string()];
    seq.extend(s.switches.iter().map(|w| w.to.to_string()));
    println!(
        "scenario {} ({} measurement, seed {}): {} frames, {:.1} s simulated in {:.3} s",
        s.scenario, s.measurement, s.seed, s.frames, s.duration_s, s.wall_s
    );
    println!("switch sequence: {}", seq.join("→"));
    for w in &s.switches {
        println!("  t = {:7.3} s  switch {}: S{} → S{}", w.t, w.k, w.from, w.to);
    }
    let unit = if s.extra.contains_key("plant") { "" } else { " px" };
    println!(
        "residual |e| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit}{}",
        s.residual.rms_last_10s,
        s.residual.max_last_10s,
        if s.interrupted { "  (interrupted)" } else { "" }
    );
    if let (Some(a), Some(p)) = (s.extra.get("adapter"), s.extra.get("tracker_path")) {
        let t = &s.extra["tracking_error_px"];
        println!(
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
    println!("wrote {}", dir.display());
}

/// A finite number from a flag's text.
fn parse_finite(flag: &str, text: &str) -> Result<f64, Error> {
    let v: f64 = text.trim().parse().map_err(|_| Error::Input(format!("{flag}: '{text}' is not a number")))?;
    if !v.is_finite() {
        return Err(Error::Input(format!("{flag}: must be finite (got {text})")));
    }
    Ok(v)
}

/// Check that `path` can be written (its folder exists and accepts a file) without leaving
/// anything behind.
fn check_writable(flag: &str, path: &std::path::Path) -> Result<(), Error> {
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

fn cmd_render(a: RenderArgs) -> Result<(), Error> {
    use nalgebra::Vector2;
    use smc_servo::gpu::{BackendChoice, Gpu};
    use smc_servo::render::{FrameSpec, Renderer};

    // Everything the user gave is checked before the GPU is touched.
    let sc = scenario::load(&a.scenario, &[])?;
    let theta = match &a.theta {
        Some(t) => {
            let parts: Vec<&str> = t.split(',').collect();
            if parts.len() != 2 {
                return Err(Error::Input(format!("--theta: expected two angles A,B in rad (got '{t}')")));
            }
            Vector2::new(parse_finite("--theta", parts[0])?, parse_finite("--theta", parts[1])?)
        }
        None => sc.theta0(),
    };
    let psi = match &a.psi {
        Some(p) => parse_finite("--psi", p)?,
        None => sc.camera.psi.initial,
    };
    let sigma = match &a.noise {
        Some(n) => parse_finite("--noise", n)?,
        None => sc.noise.image_sigma,
    };
    if sigma < 0.0 {
        return Err(Error::Input(format!("--noise: σ must be ≥ 0 grey levels (got {sigma})")));
    }
    if a.out.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) != Some("png".into()) {
        return Err(Error::Input(format!("--out {}: must end in .png", a.out.display())));
    }
    check_writable("--out", &a.out)?;
    let backend = BackendChoice::resolve(a.backend.as_deref())?;

    let cam = sc.camera();
    let arm = sc.arm();
    let projection = cam.projection(psi);
    let mut spec = FrameSpec::new(&arm, theta, projection);
    spec.noise_sigma = sigma;
    spec.seed = a.seed.unwrap_or(sc.seed);
    spec.frame = a.frame;

    let gpu = Gpu::open(backend)?;
    let mut renderer = Renderer::new(&gpu, cam.size[0], cam.size[1])?;
    renderer.render(&gpu, &spec, None)?;
    let img = renderer.read_full(&gpu)?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Runtime(format!("PNG encoding: {e}")))?;
    let kp = projection.kp;
    let truth = spec.disc_px();
    let sidecar = serde_json::json!({
        "kp": [[kp[(0, 0)], kp[(0, 1)]], [kp[(1, 0)], kp[(1, 1)]]],
        "y0": [projection.y0[0], projection.y0[1]],
        "disc_world_mm": [spec.wrist[0], spec.wrist[1]],
        "disc_px_true": [truth[0], truth[1]],
        "disc_radius_mm": spec.look.disc_radius,
        "psi": psi,
        "theta": [theta[0], theta[1]],
        "noise_sigma": sigma,
        "seed": spec.seed,
        "frame": spec.frame,
        "width": cam.size[0],
        "height": cam.size[1],
        "scenario": sc.name,
        "adapter": gpu.report,
    });
    let json_path = a.out.with_extension("json");
    let mut text = serde_json::to_string_pretty(&sidecar).map_err(|e| Error::Runtime(e.to_string()))?;
    text.push('\n');
    output::write_atomic(&a.out, &png)?;
    output::write_atomic(&json_path, text.as_bytes())?;
    println!(
        "wrote {} ({}×{}, ψ = {psi:.4}, disc at ({:.3}, {:.3}) px) and {} on {}",
        a.out.display(),
        cam.size[0],
        cam.size[1],
        truth[0],
        truth[1],
        json_path.display(),
        gpu.report
    );
    Ok(())
}

fn cmd_bench(json: bool, quick: bool, backend: Option<&str>) -> Result<(), Error> {
    use smc_servo::gpu::{BackendChoice, Gpu};
    let backend = BackendChoice::resolve(backend)?;
    let sc = scenario::builtin("paper")?;
    let iters = if quick { 30 } else { 300 };
    let gpu = Gpu::open(backend)?;
    let mut m = smc_servo::bench::render_figures(&gpu, &sc, iters)?;
    m.extend(smc_servo::bench::tracker_figures(&gpu, &sc, iters)?);
    m.extend(smc_servo::bench::loop_figures(&gpu, &sc, if quick { 1 } else { 3 })?);
    // The window-only loop against the naive full-frame round trip (target ≤ 0.5).
    if let (Some(fps), Some(bare)) = (m["loop_rendered_fps"].as_f64(), m["bare_roundtrip_us"].as_f64()) {
        m.insert("loop_frame_over_bare".into(), serde_json::json!(1e6 / fps / bare));
    }
    if json {
        println!("{}", serde_json::Value::Object(m));
    } else {
        for (k, v) in &m {
            match v.as_f64() {
                Some(x) => println!("{k:<28} {x:>12.2}"),
                None => println!("{k:<28} {v}"),
            }
        }
    }
    Ok(())
}

fn cmd_track(a: TrackArgs) -> Result<(), Error> {
    use smc_servo::tracker::{Tracker, TrackerConfig};
    let init = match &a.init {
        Some(t) => {
            let parts: Vec<&str> = t.split(',').collect();
            if parts.len() != 2 {
                return Err(Error::Input(format!("--init: expected X,Y in px (got '{t}')")));
            }
            Some((parse_finite("--init", parts[0])?, parse_finite("--init", parts[1])?))
        }
        None => None,
    };
    if !(8..=8192).contains(&a.window) {
        return Err(Error::Input(format!("--window: must be in 8..=8192 px (got {})", a.window)));
    }
    let cfg = TrackerConfig { window: a.window, threshold: a.threshold, ..TrackerConfig::default() };
    let stdout = std::io::stdout();
    let mut out = csv::Writer::from_writer(stdout.lock());
    let csv_err = |e: csv::Error| Error::Runtime(format!("stdout: {e}"));
    out.write_record(["file", "cx", "cy", "m00", "status"]).map_err(csv_err)?;
    let mut tracker: Option<Tracker> = None;
    let mut failed = 0usize;
    for file in &a.files {
        let name = file.display().to_string();
        let decoded = image::ImageReader::open(file)
            .map_err(|e| smc_servo::io_reason(&e))
            .and_then(|r| r.with_guessed_format().map_err(|e| smc_servo::io_reason(&e)))
            .and_then(|r| r.decode().map_err(|e| e.to_string()));
        let img = match decoded {
            Ok(img) => img.to_rgba8(),
            Err(why) => {
                eprintln!("error: {name}: {why}");
                out.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
                failed += 1;
                continue;
            }
        };
        let (w, h) = img.dimensions();
        if tracker.as_ref().is_none_or(|t| t.frame_size() != (w, h)) {
            if tracker.is_some() {
                eprintln!("note: {name}: {w}×{h} differs from the previous frame's size; searching it whole");
            }
            match Tracker::new(cfg, w, h) {
                Ok(mut t) => {
                    if let (Some((x, y)), None) = (init, &tracker) {
                        t.start_at(x, y);
                    }
                    tracker = Some(t);
                }
                Err(e) => {
                    eprintln!("error: {name}: {e}");
                    out.write_record([name.as_str(), "", "", "", "error"]).map_err(csv_err)?;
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
        out.write_record([name.as_str(), &cx, &cy, &track.m00.to_string(), track.status.as_str()]).map_err(csv_err)?;
        out.flush().map_err(|e| Error::Runtime(format!("stdout: {e}")))?;
    }
    out.flush().map_err(|e| Error::Runtime(format!("stdout: {e}")))?;
    if failed > 0 {
        return Err(Error::Input(format!("{failed} of {} files could not be read", a.files.len())));
    }
    Ok(())
}
