#![warn(missing_docs)]
//! # smc-servo
//!
//! Uncalibrated visual servoing with the unit vector sliding mode controller and monitoring
//! function of Oliveira, Peixoto, Leite and Hsu, "Sliding Mode Control of Uncertain
//! Multivariable Nonlinear Systems Applied to Uncalibrated Robotics Visual Servoing".
//! Equation numbers (n) in these docs are the paper's.
//!
//! The pure core — [`kinematics`], [`camera`], [`control`], [`plant`], the caller-stepped
//! controller [`servo`], the closed loop [`sim`] (and [`rig`], the same loop around someone
//! else's camera and arm), its integrator [`integrate`] and the noise streams [`rng`] — is the crate
//! `smc-control`, re-exported here. This crate adds the edges, in five layers, each a folder
//! that imports only those before it: [`vision`] (the GPU stages: [`vision::gpu`] opens the
//! device, [`vision::render`] draws the camera's frames, [`vision::tracker`] finds the disc in
//! them, [`vision::scene`] what is drawn, [`vision::rect`] the pixel rectangle they share),
//! [`scenario`] (TOML scenarios, their faults — [`scenario::faults`]: occlusion, dropped
//! frames, distractors, light — and their one conversion into the core's types), [`run`] (the
//! rendered measurement [`run::sensor`] and the lock-step lanes [`run::lockstep`]), [`report`]
//! (log, summary, frames: [`report::output`]; the paper's figures: [`report::plot`]) and
//! [`app`] (run assembly [`app::runner`], sweeps, benchmarks and what the command line does,
//! as functions).
//!
//! The paper's experiment with ideal measurement (no GPU), from the built-in scenario:
//!
//! ```
//! use smc_servo::scenario;
//! use smc_servo::sim::{self, FrameRecord, IdealSensor};
//!
//! let sc = scenario::builtin("paper")?;
//! let model = sc.model()?;
//! let mut controller = model.controller;
//! let mut sensor = IdealSensor::new(model.measurement_sigma, model.seed);
//! let mut check = |r: &FrameRecord| {
//!     assert!(Some(r.control.e_norm) <= r.control.phi_m); // (16)
//!     Ok(())
//! };
//! let res = sim::run(&model.timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut check, None)?;
//! let order: Vec<usize> = res.switches.iter().map(|s| s.to).collect();
//! assert_eq!(order, [1, 2, 3, 0]); // S0 → S1 → S2 → S3 → S0, as in the paper
//! assert!(res.residual().rms < 3.0); // RMS |e| over the last 10 s, px
//! # Ok::<(), smc_servo::Error>(())
//! ```
//!
//! A plant of your own goes through [`plant::NormalForm`] (or any [`plant::Plant`]),
//! [`control::Bounds`] for what (A2)–(A3) let the controller know,
//! [`control::SmcMonitor::with_bounds`] and [`sim::run`]; see `examples/custom_plant.rs`.

pub use error::Error;
pub use smc_control::{camera, control, integrate, kinematics, plant, rig, rng, servo, sim};

pub mod app;
pub mod error;
pub mod report;
pub mod run;
pub mod scenario;
pub mod vision;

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
