#![warn(missing_docs)]
//! # smc-servo
//!
//! Uncalibrated visual servoing with the unit vector sliding mode controller and monitoring
//! function of Oliveira, Peixoto, Leite and Hsu, "Sliding Mode Control of Uncertain
//! Multivariable Nonlinear Systems Applied to Uncalibrated Robotics Visual Servoing".
//! Equation numbers (n) in these docs are the paper's.
//!
//! The pipeline, one module per stage: [`kinematics`] (the arm), [`camera`] (the camera model
//! (21) and its angle schedule), [`control`] (reference model, unit vector control, modulation,
//! pre-compensators, monitoring function), [`sim`] (the closed loop), [`scenario`] (TOML
//! scenarios) and [`output`] (log and summary files); [`render`] and [`tracker`] make and read
//! the camera images (wgpu; [`gpu`] opens the device), [`plant`] is the general normal form
//! (1)–(2) for plants of your own, and [`plot`] draws the paper's figures.
//!
//! A complete closed loop — the paper's experiment with ideal measurement (no GPU):
//!
//! ```
//! use smc_servo::scenario;
//! use smc_servo::sim::{self, FrameRecord, IdealSensor, LoopConfig};
//!
//! let sc = scenario::builtin("paper")?;
//! let cfg = LoopConfig::from_scenario(&sc);
//! let mut controller = sc.controller();
//! let mut sensor = IdealSensor::new(sc.noise.measurement_px, sc.seed);
//! let mut check = |r: &FrameRecord| {
//!     assert!(r.control.e_norm <= r.control.phi_m); // (16)
//!     Ok(())
//! };
//! let res = sim::run(&cfg, &mut controller, &mut sensor, &mut check, None)?;
//! let order: Vec<usize> = res.switches.iter().map(|s| s.to).collect();
//! assert_eq!(order, [1, 2, 3, 0]); // S0 → S1 → S2 → S3 → S0, as in the paper
//! assert!(res.residual(10.0).0 < 3.0); // RMS |e| over the last 10 s, px
//! # Ok::<(), smc_servo::Error>(())
//! ```
//!
//! A plant of your own goes through [`plant::NormalForm`] (or any [`plant::Plant`]),
//! [`plant::Bounds`] for what (A2)–(A3) let the controller know, [`control::SmcMonitor::with_bounds`]
//! and [`sim::run_plant`]; see `examples/custom_plant.rs`.

pub mod bench;
pub mod camera;
pub mod control;
pub mod gpu;
pub mod kinematics;
pub mod output;
pub mod plant;
pub mod plot;
pub mod render;
pub mod rng;
pub mod scenario;
pub mod sim;
pub mod tracker;

/// Errors. `Input` is the user's to fix (exit code 2); `Runtime` is a failure while running
/// (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}")]
    /// A problem with what the user gave (scenario, flag, file): exit code 2.
    Input(String),
    #[error("{0}")]
    /// A failure while running (no GPU adapter, a write that failed): exit code 1.
    Runtime(String),
}

impl Error {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) => 2,
            Error::Runtime(_) => 1,
        }
    }
}

/// A short reason for an I/O error, without the "(os error N)" noise.
pub fn io_reason(e: &std::io::Error) -> String {
    use std::io::ErrorKind::*;
    match e.kind() {
        NotFound => "not found".into(),
        PermissionDenied => "permission denied".into(),
        AlreadyExists => "already exists".into(),
        IsADirectory => "is a folder".into(),
        NotADirectory => "a parent is not a folder".into(),
        ReadOnlyFilesystem => "read-only file system".into(),
        InvalidData => "not valid UTF-8 text".into(),
        _ => {
            let s = e.to_string();
            s.split(" (os error").next().unwrap_or(&s).to_string()
        }
    }
}
