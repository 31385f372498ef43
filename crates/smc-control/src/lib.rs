#![warn(missing_docs)]
//! # smc-control
//!
//! The pure core of smc-servo: everything of the paper's method that
//! needs no GPU, no image, no file and no terminal. Oliveira, Peixoto, Leite and Hsu, "Sliding
//! Mode Control of Uncertain Multivariable Nonlinear Systems Applied to Uncalibrated Robotics
//! Visual Servoing"; equation numbers (n) in these docs are the paper's.
//!
//! - [`kinematics`]: the planar two-link arm, x = f(θ), J(θ), v = J⁻¹u (19);
//! - [`camera`]: the camera model (21) and the schedule of its angle ψ;
//! - [`control`]: the reference model (4), unit vector control (12), modulation (8)/(10),
//!   pre-compensators, the monitoring function (13)–(15), the norm observer (5) and the
//!   plant's bounds (A2)–(A3), combined in [`control::SmcMonitor`];
//! - [`plant`]: plants in the normal form (1)–(2), and the visual servo (arm + camera) as one;
//! - [`servo`]: the controller stepped by the caller with the lost-target policy around it
//!   ([`servo::Servo`]): what the loop steps, and what a user with their own rig steps;
//! - [`sim`]: the one closed loop (sample → sensor → servo → plant) for every plant;
//! - [`rig`]: the same loop around someone else's camera and arm ([`rig::run_rig`]);
//! - [`integrate`]: the one fixed-step integrator (RK4) that the loop and the reference model use;
//! - [`rng`]: the noise streams, reproducible from a seed on every platform.
//!
//! Cargo keeps this crate free of wgpu, image, clap, plotters, indicatif and ctrlc: a user who
//! wants only the controller depends on `smc-control`.
//!
//! The paper's experiment with ideal measurement:
//!
//! ```
//! use std::f64::consts::{FRAC_PI_2, PI};
//! use smc_control::camera::{Camera, PsiEvent, PsiSchedule};
//! use smc_control::control::*;
//! use smc_control::kinematics::Arm;
//! use smc_control::plant::VisualServo;
//! use smc_control::sim::{self, FrameRecord, IdealSensor, Timing};
//! use nalgebra::{DVector, Vector2};
//!
//! let (arm, theta0) = (Arm::default(), Vector2::new(0.6, 2.2));
//! let mut camera = Camera::default();
//! camera.axis_world = camera.axis_for(PI, arm.forward(theta0), Vector2::new(330.0, 275.0));
//! let psi = PsiSchedule { initial: PI, events: vec![PsiEvent::AfterSwitch { switch: 2, delay: 0.1, to: FRAC_PI_2 }] };
//! let plant = VisualServo { arm, camera, psi, theta0, disc_radius: 20.0, joints: Default::default() };
//! let reference = ReferenceModel::new(
//!     DVector::from_element(2, 1.0),
//!     ReferenceSignal::Circle { radius: 40.0, omega: PI / 5.0, phase: 0.0 },
//! );
//! let mut controller = SmcMonitor::new(
//!     reference,
//!     Modulation::default(),
//!     UnitVectorControl::default(),
//!     PreCompensators::image_plane(),
//!     MonitoringFunction::paper(),
//!     0,
//! );
//! let timing = Timing { fps: 30.0, latency: 0.035, inner_step: 0.001, duration: 40.0, jitter: None, frame_jitter: None, loss: Default::default() };
//! let mut sensor = IdealSensor::new(0.3, 1);
//! let mut check = |r: &FrameRecord| {
//!     assert!(Some(r.control.e_norm) <= r.control.phi_m); // (16)
//!     Ok(())
//! };
//! let res = sim::run(&timing, &plant, &mut controller, &mut sensor, &mut check, None)?;
//! let order: Vec<usize> = res.switches.iter().map(|s| s.to).collect();
//! assert_eq!(order, [1, 2, 3, 0]); // S0 → S1 → S2 → S3 → S0, as in the paper
//! assert!(res.residual().rms < 3.0); // RMS |e| over the last 10 s, px
//! # Ok::<(), smc_control::Error>(())
//! ```

pub mod camera;
pub mod control;
pub mod integrate;
pub mod kinematics;
pub mod plant;
pub mod rig;
pub mod rng;
pub mod servo;
pub mod sim;

/// Errors of the core. `Input` is the caller's to fix (a bad value given to a constructor or a
/// loop); `Runtime` is a failure while running (a sensor that failed, a finite escape). How a
/// front end reports them (words, exit codes) is the front end's business.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Error {
    /// A problem with what the caller gave.
    Input(String),
    /// A failure while running.
    Runtime(String),
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Input(m) | Error::Runtime(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Error {}
