//! The `smc-servo` command line: flags, the terminal and exit codes. What each command does is
//! a library function in `smc_servo::commands`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use smc_servo::commands::{self, MeasurementKind, RenderRequest, RunRequest, TrackRequest, number, pair};
use smc_servo::gpu::{BackendChoice, Gpu};
use smc_servo::{Error, scenario, tracker::TrackerConfig};

#[derive(Parser)]
#[command(version, about)]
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
    /// How y is measured: rendered (the visual servo's default) or ideal (exact output + noise).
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
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true, value_parser = pair)]
    init: Option<(f64, f64)>,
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
    #[arg(long, value_name = "A,B", allow_hyphen_values = true, value_parser = pair)]
    theta: Option<(f64, f64)>,
    /// Camera angle ψ in rad (default: the scenario's ψ(0)).
    #[arg(long, allow_hyphen_values = true, value_parser = number)]
    psi: Option<f64>,
    /// Image noise σ in grey levels (default: the scenario's noise.image_sigma).
    #[arg(long, allow_hyphen_values = true, value_parser = number)]
    noise: Option<f64>,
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
            eprintln!("{}", commands::one_line(&e.render().to_string()));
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
            let req = RenderRequest {
                scenario: scenario::load(&a.scenario, &[])?,
                theta: a.theta.map(|(x, y)| nalgebra::Vector2::new(x, y)),
                psi: a.psi,
                noise: a.noise,
                seed: a.seed,
                frame: a.frame,
                backend: BackendChoice::resolve(a.backend.as_deref())?,
                out: a.out,
            };
            println!("{}", commands::render_frame(&req)?);
            Ok(())
        }
        Command::Track(a) => {
            let init = a.init;
            let tracker = TrackerConfig { window: a.window, threshold: a.threshold, ..TrackerConfig::default() };
            let req = TrackRequest { files: a.files, init, tracker };
            commands::track_files(&req, &mut std::io::stdout().lock(), &mut |line| eprintln!("{line}"))
        }
        Command::Plot { dir } => {
            let plotted = commands::plot_dir(&dir)?;
            plotted.note.iter().for_each(|n| eprintln!("{n}"));
            plotted.files.iter().for_each(|f| println!("wrote {}", f.display()));
            Ok(())
        }
        Command::Bench { json, quick, backend } => {
            let gpu = Gpu::open(BackendChoice::resolve(backend.as_deref())?)?;
            let m = smc_servo::bench::all_figures(&gpu, quick)?;
            match json {
                true => println!("{}", serde_json::Value::Object(m)),
                false => print!("{}", smc_servo::bench::table(&m)),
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
    let overrides = commands::run_overrides(&a.set, a.seed, a.duration, a.tracker.as_deref())?;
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
    // Without a handler (one already set) Ctrl-C kills the process; the log stays valid.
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
