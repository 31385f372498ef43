//! Sweeps: many runs of one base scenario over the cartesian product of axes (any scenario
//! keys) and seeds, in parallel, into one folder: `results.csv` (a row per run, streamed in run
//! order), `summary.csv` (success rate and true-error quantiles per group of categorical axis
//! values), `plan.toml` (the plan as run). `--shard I/N` runs every N-th run from the I-th and
//! writes a partial folder; [`merge`] joins partial folders into the folder the unsharded sweep
//! would have written (wall times aside).
//!
//! A run's result depends only on the plan and its index — never on the number of threads,
//! the order of execution or the shard split: the runs are independent, each deterministic for
//! its seed.

mod exec;
mod info;
mod merge;
#[cfg(feature = "parquet")]
mod parquet;
mod plan;
mod report;
mod results;

pub use exec::{DEFAULT_BATCH, FinishedSweep, SweepProgress, SweepRequest, run, run_batched};
pub use info::{SweepInfo, plan_hash};
pub use merge::merge;
pub use plan::{Axis, Plan, Shard};
pub use report::figures_and_report;
pub use results::{RunFigures, RunRow, results_header};
