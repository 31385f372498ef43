//! The command line's flags (clap), for `main.rs`.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use smc_servo::app::runner::MeasurementKind;
use smc_servo::scenario::TrackerPathChoice;
use smc_servo::vision::gpu::BackendChoice;

use smc_servo::app::sweep::Shard;

#[derive(Parser)]
#[command(version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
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
        /// GPU backend (default: $SMC_SERVO_BACKEND, else auto).
        #[arg(long, value_enum)]
        backend: Option<Backend>,
        /// A saved `bench --json` output: print each figure beside it, with their ratio.
        #[arg(long, value_name = "OLD.json")]
        compare: Option<PathBuf>,
    },
    /// Redraw the plots of a run folder from its log.csv.
    Plot {
        /// The run folder (holding log.csv).
        dir: PathBuf,
    },
    /// Run a sweep plan: many runs over the product of axes, in parallel, into one folder
    /// (`sweep merge DIR... --out DIR` joins the folders of a sharded sweep).
    Sweep(SweepArgs),
    /// Scenario utilities.
    Scenario {
        #[command(subcommand)]
        action: ScenarioAction,
    },
}

#[derive(Subcommand)]
pub enum ScenarioAction {
    /// Print the complete TOML of a scenario (built-in name or file).
    Show {
        name: String,
        /// Override a key, e.g. --set camera.psi.initial=0.5 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// Built-in scenario name or a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Output folder (default: a new folder under runs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    #[arg(long)]
    pub force: bool,
    /// How y is measured: rendered (the visual servo's default) or ideal (exact output + noise).
    #[arg(long, value_enum)]
    pub measurement: Option<Measurement>,
    /// GPU backend for rendered measurement (default: $SMC_SERVO_BACKEND, else auto).
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Tracker path (default: the scenario's tracker.path).
    #[arg(long, value_enum)]
    pub tracker: Option<TrackerPath>,
    /// Write every camera frame to frames/NNNNNN.png (rendered measurement).
    #[arg(long)]
    pub dump_frames: bool,
    /// Write animation.gif: the run at about 10 frames/s with the trajectories drawn over it.
    #[arg(long)]
    pub animation: bool,
    /// Render each frame only after the one before is tracked (by default the next frame's
    /// render starts first when the latency is at least one frame; the results are the same).
    #[arg(long)]
    pub no_look_ahead: bool,
    /// Exit with code 3 when the run's health is not ok (degraded or failed: summary.json's
    /// `health` says why) — for scripts that must not take a ruined run for a result.
    #[arg(long)]
    pub strict: bool,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the scenario's duration, s.
    #[arg(long, allow_hyphen_values = true, value_parser = number)]
    pub duration: Option<f64>,
    /// Override a scenario key, e.g. --set controller.c=3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(clap::Args)]
pub struct TrackArgs {
    /// Image files (PNG or JPEG), tracked in the order given.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Start with the window centred at X,Y px instead of searching the first frame.
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true, value_parser = pair)]
    pub init: Option<(f64, f64)>,
    /// Window side, px.
    #[arg(long, default_value_t = 100)]
    pub window: u32,
    /// Redness threshold τ, grey levels (w = max(0, R − max(G, B) − τ)).
    #[arg(long, default_value_t = 40)]
    pub threshold: u8,
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Built-in scenario name or a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Joint angles θ₁,θ₂ in rad (default: the scenario's θ(0)).
    #[arg(long, value_name = "A,B", allow_hyphen_values = true, value_parser = pair)]
    pub theta: Option<(f64, f64)>,
    /// Camera angle ψ in rad (default: the scenario's ψ(0)).
    #[arg(long, allow_hyphen_values = true, value_parser = number)]
    pub psi: Option<f64>,
    /// Image noise σ in grey levels (default: the scenario's noise.image_sigma).
    #[arg(long, allow_hyphen_values = true, value_parser = number)]
    pub noise: Option<f64>,
    /// Noise seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Frame index (selects the noise pattern).
    #[arg(long, default_value_t = 0)]
    pub frame: u64,
    /// GPU backend (default: $SMC_SERVO_BACKEND, else auto).
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Output PNG; the sidecar goes beside it with the extension .json.
    #[arg(long)]
    pub out: PathBuf,
    /// Override a scenario key, e.g. --set camera.model='"pinhole"' (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub action: Option<SweepAction>,
    /// The plan (TOML): scenario, measurement, duration, seeds, success_px, [set], [axes].
    #[arg(required = true)]
    pub plan: Option<PathBuf>,
    /// Output folder (default: a new folder under runs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    #[arg(long)]
    pub force: bool,
    /// Worker threads (1 to 4096; default: all cores).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub jobs: Option<u32>,
    /// Continue the interrupted sweep in --out (the same plan and shard): only the runs it lacks
    /// are run, and the folder ends as an uninterrupted sweep's.
    #[arg(long)]
    pub resume: bool,
    /// Run only shard I of N (every N-th run from the I-th) into a partial folder.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// GPU backend for rendered sweeps (default: $SMC_SERVO_BACKEND, else auto).
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Rendered sweeps: runs stepped in lock step, their tracking windows rendered in one GPU
    /// submission a frame (1 to 256; default 64; 1: each run on its own). Results do not depend on it.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=256))]
    pub batch: Option<u16>,
}

#[derive(Subcommand)]
pub enum SweepAction {
    /// Join the partial folders of a sharded sweep into one.
    Merge {
        /// The partial folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite a non-empty output folder.
        #[arg(long)]
        force: bool,
    },
}

/// `--backend`.
#[derive(Clone, Copy, ValueEnum)]
pub enum Backend {
    /// The best Vulkan adapter (hardware before software); GL only when Vulkan has none.
    Auto,
    /// Vulkan only (lavapipe on CPU-only machines).
    #[value(alias = "vk")]
    Vulkan,
    /// OpenGL through EGL only (llvmpipe on CPU-only machines).
    #[value(alias = "gles", alias = "opengl")]
    Gl,
}

impl From<Backend> for BackendChoice {
    fn from(b: Backend) -> Self {
        match b {
            Backend::Auto => BackendChoice::Auto,
            Backend::Vulkan => BackendChoice::Vulkan,
            Backend::Gl => BackendChoice::Gl,
        }
    }
}

/// `--measurement`.
#[derive(Clone, Copy, ValueEnum)]
pub enum Measurement {
    /// Render each frame and track the disc in it (visual servo only).
    Rendered,
    /// The exact output plus Gaussian noise.
    Ideal,
}

impl From<Measurement> for MeasurementKind {
    fn from(m: Measurement) -> Self {
        match m {
            Measurement::Rendered => MeasurementKind::Rendered,
            Measurement::Ideal => MeasurementKind::Ideal,
        }
    }
}

/// `--tracker`.
#[derive(Clone, Copy, ValueEnum)]
pub enum TrackerPath {
    /// Read the window back and sum on the CPU.
    Cpu,
    /// Compute shader on the frame texture.
    Gpu,
    /// The faster for the adapter (the CPU path on software adapters).
    Auto,
}

impl From<TrackerPath> for TrackerPathChoice {
    fn from(t: TrackerPath) -> Self {
        match t {
            TrackerPath::Cpu => TrackerPathChoice::Cpu,
            TrackerPath::Gpu => TrackerPathChoice::Gpu,
            TrackerPath::Auto => TrackerPathChoice::Auto,
        }
    }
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
