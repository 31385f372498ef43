//! The `smc-servo` command line: flags, the terminal and exit codes. What each command does is
//! a library function in `smc_servo::commands`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use smc_servo::commands::{self, MeasurementKind, RenderRequest, RunRequest, TrackRequest};
use smc_servo::gpu::{BackendChoice, Gpu};
use smc_servo::scenario::{self, TrackerPathChoice};
use smc_servo::{Error, tracker::TrackerConfig};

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
    /// Run a scenario's closed loop; write log.csv, summary.json and plots/ (Figs. 3–5, ψ) into the output folder.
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
            // One line: clap's first line names the problem; when it ends in ':' the flag is on the next.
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
        Command::Render(a) => {
            let theta = a.theta.as_deref().map(|t| pair("--theta", "two angles A,B in rad", t)).transpose()?;
            let req = RenderRequest {
                scenario: scenario::load(&a.scenario, &[])?,
                theta: theta.map(|(x, y)| nalgebra::Vector2::new(x, y)),
                psi: a.psi.as_deref().map(|p| number("--psi", p)).transpose()?,
                noise: a.noise.as_deref().map(|n| number("--noise", n)).transpose()?,
                seed: a.seed,
                frame: a.frame,
                backend: BackendChoice::resolve(a.backend.as_deref())?,
                out: a.out,
            };
            let r = commands::render_frame(&req)?;
            let (p, d) = (r.png.display(), r.disc_px);
            let (w, h) = (r.size[0], r.size[1]);
            println!(
                "wrote {p} ({w}×{h}, ψ = {:.4}, disc at ({:.3}, {:.3}) px) and {} on {}",
                r.psi,
                d[0],
                d[1],
                r.sidecar.display(),
                r.adapter
            );
            Ok(())
        }
        Command::Track(a) => {
            let init = a.init.as_deref().map(|t| pair("--init", "X,Y in px", t)).transpose()?;
            let tracker = TrackerConfig { window: a.window, threshold: a.threshold, ..TrackerConfig::default() };
            let req = TrackRequest { files: a.files, init, tracker };
            commands::track_files(&req, &mut std::io::stdout().lock(), &mut |line| eprintln!("{line}"))
        }
        Command::Plot { dir } => {
            let (files, truncated) = commands::plot_dir(&dir)?;
            if let Some(line) = truncated {
                eprintln!(
                    "note: {}: ends in a partial or malformed row at line {line}: plotted the rows before it",
                    dir.join("log.csv").display()
                );
            }
            files.iter().for_each(|f| println!("wrote {}", f.display()));
            Ok(())
        }
        Command::Bench { json, quick, backend } => {
            let gpu = Gpu::open(BackendChoice::resolve(backend.as_deref())?)?;
            let m = smc_servo::bench::all_figures(&gpu, quick)?;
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
        Command::Scenarios => {
            scenario::builtins().iter().for_each(|(name, desc)| println!("{name:<18} {desc}"));
            Ok(())
        }
        Command::Scenario { action: ScenarioAction::Show { name, set } } => {
            print!("{}", scenario::load(&name, &set)?.to_toml());
            Ok(())
        }
    }
}

fn cmd_run(a: RunArgs) -> Result<(), Error> {
    let mut overrides = a.set.clone();
    overrides.extend(a.seed.map(|s| format!("seed={s}")));
    if let Some(d) = a.duration {
        if !d.is_finite() || d <= 0.0 {
            return Err(Error::Input(format!("--duration: must be a positive number of seconds (got {d})")));
        }
        overrides.push(format!("duration={d:?}"));
    }
    if let Some(t) = &a.tracker {
        t.parse::<TrackerPathChoice>().map_err(|m| Error::Input(format!("--tracker {t}: {m}")))?;
        overrides.push(format!("tracker.path=\"{t}\""));
    }
    let sc = scenario::load(&a.scenario, &overrides)?;
    let req = RunRequest {
        measurement: MeasurementKind::resolve(a.measurement.as_deref(), &sc)?,
        scenario: sc,
        out: a.out,
        force: a.force,
        backend: BackendChoice::resolve(a.backend.as_deref())?,
        dump_frames: a.dump_frames,
        animation: a.animation,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // If a handler cannot be installed (already set), Ctrl-C simply kills the process; the log
    // is still valid up to the last row.
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let bar = ProgressBar::new(req.scenario.timing().frames());
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let out = commands::run(&req, Some(&stop), &mut |p| {
        bar.set_position(p.done);
        bar.set_message(format!("{:.0} fps, {} switches", p.fps, p.switches));
    });
    bar.finish_and_clear();
    let out = out?;
    print!("{}", commands::summary_text(&out.summary, &out.dir));
    Ok(())
}

/// A finite number from a flag's text.
fn number(flag: &str, text: &str) -> Result<f64, Error> {
    let v: f64 = text.trim().parse().map_err(|_| Error::Input(format!("{flag}: '{text}' is not a number")))?;
    if !v.is_finite() {
        return Err(Error::Input(format!("{flag}: must be finite (got {text})")));
    }
    Ok(v)
}

/// Two finite numbers `A,B` from a flag's text.
fn pair(flag: &str, what: &str, text: &str) -> Result<(f64, f64), Error> {
    match text.split(',').collect::<Vec<_>>()[..] {
        [a, b] => Ok((number(flag, a)?, number(flag, b)?)),
        _ => Err(Error::Input(format!("{flag}: expected {what} (got '{text}')"))),
    }
}
