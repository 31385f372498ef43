//! The integration tests: one binary (one link step), a module per topic. `common` holds what
//! they share: the GPU rule (`gpu_or_skip!`: skipped and said so without an adapter, a failure
//! in CI), the program's binary, test folders.
//!
//! Run one topic with `cargo test --release --test it render::` (a module path filter).

mod common;

mod architecture;
mod assembly;
mod beyond;
mod camera;
mod cli;
mod closed_loop;
mod examples;
mod exposure;
mod faults;
mod general_case;
mod hardening;
mod lost_target;
mod properties;
mod render;
mod rendered_loop;
mod rig;
mod servo;
mod slurm;
mod sweep;
mod tracker;
mod tracker_looks;
mod tracker_twins;
