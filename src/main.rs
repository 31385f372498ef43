//! The `smc-servo` command line: flags, the terminal and exit codes. What each command does is
//! a library function in `smc_servo::app::commands`.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

mod cli;
use cli::{Cli, Command, RunArgs, ScenarioAction, SweepAction, SweepArgs};

use smc_servo::app::commands::{self, RenderRequest, RunRequest, TrackRequest};
use smc_servo::app::runner::MeasurementKind;
use smc_servo::error::Flags;
use smc_servo::scenario::RunSettings;
use smc_servo::vision::gpu::{BackendChoice, Gpu};
use smc_servo::vision::tracker::TrackerConfig;
use smc_servo::{Error, scenario};

fn main() -> ExitCode {
    // A file-size limit (`ulimit -f`) would kill the process with SIGXFSZ mid-write; ignored,
    // the write fails with EFBIG instead and the error names the file, like a full disk.
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to SIG_IGN before any other thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind::*;
            if matches!(e.kind(), DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand) {
                let _ = e.print();
                return ExitCode::from(if e.kind() == DisplayHelpOnMissingArgumentOrSubcommand { 2 } else { 0 });
            }
            eprintln!("{}", cli::one_line(&e.render().to_string()));
            return ExitCode::from(2);
        }
    };
    match dispatch(cli) {
        Ok(()) if SIGNAL.load(Ordering::SeqCst) != 0 => interrupted_code(),
        // `run --strict` of a run whose health is not ok.
        Ok(()) if UNHEALTHY.load(Ordering::SeqCst) => ExitCode::from(3),
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.render(&Flags));
            // The user's to fix: 2; a failure while running: 1.
            ExitCode::from(if e.is_input() { 2 } else { 1 })
        }
    }
}

/// The backend flag, else `$SMC_SERVO_BACKEND`, else auto.
fn backend(flag: Option<cli::Backend>) -> Result<BackendChoice, Error> {
    BackendChoice::resolve(flag.map(BackendChoice::from))
}

/// Set by SIGINT or SIGTERM: long commands stop at the next whole step.
static STOP: AtomicBool = AtomicBool::new(false);
/// The signal that set [`STOP`] (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);

/// SIGINT / SIGTERM: ask the command to stop; a second signal exits at once (the files written
/// so far stay valid: they are written a whole line at a time, or atomically).
#[cfg(unix)]
extern "C" fn on_signal(sig: libc::c_int) {
    if SIGNAL.swap(sig, Ordering::SeqCst) != 0 {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(128 + sig) };
    }
    STOP.store(true, Ordering::SeqCst);
}

/// The exit code of a command stopped by a signal: 128 + the signal (130 for Ctrl-C, 143 for
/// SIGTERM), as a shell reports it.
fn interrupted_code() -> ExitCode {
    ExitCode::from((128 + SIGNAL.load(Ordering::SeqCst).clamp(1, 127)) as u8)
}

/// What a long command needs of the terminal: Mesa's thread pool set while this is the only
/// thread, the SIGINT/SIGTERM handlers that set the stop flag, and a progress bar (hidden
/// when stderr is not a terminal).
fn terminal(window_only: bool, len: u64, template: &str) -> (&'static AtomicBool, ProgressBar) {
    if let Some(v) = smc_servo::vision::gpu::llvmpipe_threads(window_only) {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("LP_NUM_THREADS", v) };
    }
    #[cfg(unix)]
    // SAFETY: the handler only touches atomics and calls _exit.
    unsafe {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    let bar = ProgressBar::new(len);
    bar.set_style(ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()));
    (&STOP, bar)
}

fn dispatch(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Run(a) => cmd_run(a),
        Command::Render(a) => {
            let req = RenderRequest {
                scenario: scenario::load(&a.scenario, &a.set)?,
                theta: a.theta.map(|(x, y)| nalgebra::Vector2::new(x, y)),
                psi: a.psi,
                noise: a.noise,
                seed: a.seed,
                frame: a.frame,
                backend: backend(a.backend)?,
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
        Command::Bench { json, quick, backend, compare } => {
            // (The saved run is read first: a bad file is one line, before minutes of timing.)
            let then = compare.as_deref().map(smc_servo::app::bench::read_saved).transpose()?;
            let gpu = Gpu::open(self::backend(backend)?)?;
            let m = smc_servo::app::bench::all_figures(&gpu, quick)?;
            match (json, then) {
                (true, _) => println!("{}", serde_json::Value::Object(m)),
                (false, Some(then)) => print!("{}", smc_servo::app::bench::compare_table(&m, &then)),
                (false, None) => print!("{}", smc_servo::app::bench::table(&m)),
            }
            Ok(())
        }
        Command::Sweep(a) => cmd_sweep(a),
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
    let settings = RunSettings { seed: a.seed, duration: a.duration, tracker: a.tracker.map(Into::into) };
    let sc = scenario::load(&a.scenario, &a.set)?.with_run_settings(&settings)?;
    let req = RunRequest {
        measurement: a.measurement.map_or_else(|| MeasurementKind::default_for(&sc), Into::into),
        scenario: sc,
        out: a.out,
        force: a.force,
        backend: backend(a.backend)?,
        dump_frames: a.dump_frames,
        animation: a.animation,
        look_ahead: !a.no_look_ahead,
    };
    let window_only = req.measurement == MeasurementKind::Rendered && !req.dump_frames && !req.animation;
    let (stop, bar) = terminal(window_only, req.scenario.timing().frames(), "{bar:40} {pos}/{len} frames  {msg}");
    let out = commands::run(&req, Some(stop), &mut |p| {
        bar.set_position(p.done);
        bar.set_message(format!("{:.0} fps, {} switches", p.fps, p.switches));
    });
    bar.finish_and_clear();
    let out = out?;
    print!("{}", commands::summary_text(&out.summary, &out.dir));
    if a.strict && out.summary.health.status != smc_servo::sim::HealthStatus::Ok {
        UNHEALTHY.store(true, Ordering::SeqCst);
    }
    Ok(())
}

/// Set by `run --strict` when the run's health is not ok: the exit code is then 3.
static UNHEALTHY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn cmd_sweep(a: SweepArgs) -> Result<(), Error> {
    if let Some(SweepAction::Merge { dirs, out, force }) = a.action {
        let n = smc_servo::app::sweep::merge(&dirs, &out, force)?;
        println!("merged {n} runs from {} folders into {}", dirs.len(), out.display());
        return Ok(());
    }
    let path = a.plan.unwrap_or_default();
    let origin = path.display().to_string();
    let text =
        std::fs::read_to_string(&path).map_err(|e| Error::input(format!("{origin}: {}", smc_servo::io_reason(&e))))?;
    let plan = smc_servo::app::sweep::Plan::parse(&origin, &text)?;
    let req = smc_servo::app::sweep::SweepRequest {
        out: a.out,
        force: a.force,
        jobs: a.jobs.map(|j| j as usize),
        shard: a.shard,
        backend: backend(a.backend)?,
        batch: a.batch.map(usize::from),
        resume: a.resume,
        ..smc_servo::app::sweep::SweepRequest::new(plan)
    };
    let rendered = req.plan.measurement == MeasurementKind::Rendered;
    let (stop, bar) = terminal(rendered, req.plan.runs(), "{bar:40} {pos}/{len} runs  {msg}  ETA {eta}");
    let o = smc_servo::app::sweep::run(&req, Some(stop), &mut |p| {
        bar.set_length(p.runs);
        bar.set_position(p.done);
        bar.set_message(format!("{} failed", p.failed));
    });
    bar.finish_and_clear();
    let o = o?;
    let rate = o.done as f64 / o.wall_s.max(1e-9);
    println!(
        "{} runs in {:.2} s ({rate:.0} runs/s): {} succeeded, {} failed{}; wrote {}",
        o.done,
        o.wall_s,
        o.succeeded,
        o.failed,
        if o.interrupted {
            format!(" — interrupted: {} of {} runs (--resume completes it)", o.done, o.planned)
        } else {
            String::new()
        },
        o.dir.display()
    );
    Ok(())
}
