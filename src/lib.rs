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
//! scenarios) and [`output`] (log and summary files).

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
    Input(String),
    #[error("{0}")]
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
pub(crate) fn io_reason(e: &std::io::Error) -> String {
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
