//! The `smc-servo` command line: the edge where flags, files and terminals live.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use smc_servo::Error;
use smc_servo::output::{self, CsvLog, Residual, Summary};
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
    /// Run a scenario's closed loop and write log.csv, summary.json into the output folder.
    Run(RunArgs),
    /// List the built-in scenarios.
    Scenarios,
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
    /// How y is measured: `ideal` (exact projection + noise).
    #[arg(long, default_value = "ideal")]
    measurement: String,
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

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind::*;
            if matches!(e.kind(), DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand) {
                let _ = e.print();
                return ExitCode::from(if e.kind() == DisplayHelpOnMissingArgumentOrSubcommand { 2 } else { 0 });
            }
            // One line: clap's first line names the flag and the problem.
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: bad command line"));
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
        Command::Scenarios => {
            for (name, desc) in scenario::builtins() {
                println!("{name:<14} {desc}");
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
    let sc = scenario::load(&a.scenario, &overrides)?;
    if a.measurement != "ideal" {
        return Err(Error::Input(format!(
            "--measurement {}: only `ideal` is available in this build (rendered measurement is not implemented yet)",
            a.measurement
        )));
    }
    let dir = output::prepare_dir(a.out.as_deref(), &sc.name, a.force)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // If a handler cannot be installed (already set), Ctrl-C simply kills the process; the
        // log is still valid up to the last row.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    }
    let summary = run_to_dir(&sc, &dir, &stop)?;
    print_summary(&summary, &dir);
    Ok(())
}

/// Progress bar on stderr (hidden when stderr is not a terminal) plus the CSV log.
struct RunObserver {
    log: CsvLog,
    bar: ProgressBar,
    switches: usize,
    started: Instant,
}

impl Observer for RunObserver {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), Error> {
        self.log.frame(r)?;
        self.switches += r.control.switch.is_some() as usize;
        if r.scene.frame.is_multiple_of(64) {
            let fps = (r.scene.frame + 1) as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
            self.bar.set_position(r.scene.frame + 1);
            self.bar.set_message(format!("{fps:.0} fps, {} switches", self.switches));
        }
        Ok(())
    }
}

fn run_to_dir(sc: &Scenario, dir: &std::path::Path, stop: &AtomicBool) -> Result<Summary, Error> {
    let cfg = LoopConfig::from_scenario(sc);
    let mut controller = sc.controller();
    let mut sensor = IdealSensor::new(sc.noise.measurement_px, sc.seed);
    let bar = ProgressBar::new(cfg.frames());
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut obs = RunObserver { log: CsvLog::create(&dir.join("log.csv"))?, bar, switches: 0, started: Instant::now() };
    let started = Instant::now();
    let res = sim::run(&cfg, &mut controller, &mut sensor, &mut obs, Some(stop))?;
    let wall = started.elapsed().as_secs_f64();
    obs.bar.finish_and_clear();
    let (rms, max) = res.residual(10.0);
    let summary = Summary {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: "ideal".into(),
        controller: "smc".into(),
        frames: res.frames,
        duration_s: res.frames.saturating_sub(1) as f64 / cfg.fps,
        wall_s: wall,
        fps: res.frames as f64 / wall.max(1e-9),
        switches: res.switches.clone(),
        final_q: res.final_q,
        residual: Residual { rms_last_10s: rms, max_last_10s: max },
        interrupted: res.interrupted,
        saturated_frames: res.saturated_frames,
        damped_frames: res.damped_frames,
        lost_frames: res.lost_frames,
        extra: Default::default(),
    };
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    Ok(summary)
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
    println!(
        "residual |e| over the last 10 s: rms {:.3} px, max {:.3} px{}",
        s.residual.rms_last_10s,
        s.residual.max_last_10s,
        if s.interrupted { "  (interrupted)" } else { "" }
    );
    println!("wrote {}", dir.display());
}
