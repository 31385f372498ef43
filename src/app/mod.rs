//! What a user runs: run assembly ([`runner`]: every run, sweep, benchmark and Python episode
//! is built there), the commands of the command line as functions ([`commands`]), sweeps
//! ([`sweep`]) and the benchmarks ([`bench`](mod@bench)).

pub mod bench;
pub mod commands;
pub mod runner;
pub mod sweep;
