//! `run` for someone else's camera and arm.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use super::{FinishedRun, Progress, RunObserver, plot_dir};
use crate::Error;
use crate::report::output::{self, RunLabel, Summary, TrackingError};
use crate::scenario::Scenario;

/// A run of someone else's camera and arm ([`crate::rig::Rig`]) under a scenario's controller,
/// timing and lost-target policy: what [`run_rig`] runs.
#[derive(Debug, Clone)]
pub struct RigRequest {
    /// The validated scenario: its `[controller]`, `[monitor]`, `[reference]`, `[timing]`
    /// (fps, latency, duration) and `[loss]`; the camera size for Fig. 5. Its arm, camera and
    /// noise are the rig's own business.
    pub scenario: Scenario,
    /// Output folder (default: a new folder under `runs/`).
    pub out: Option<PathBuf>,
    /// Overwrite a non-empty output folder.
    pub force: bool,
}

/// Run `rig` as [`run`](super::run) runs a scenario ([`crate::rig::run_rig`]: the same timing, latency,
/// servo and records) into its folder: `log.csv` (θ, ψ and the true centroid empty where the rig
/// does not report them), `summary.json` (`measurement = "rig"`; the true and tracking errors
/// only where the rig reports the truth) and `plots/`. `stop` and `progress` as for [`run`](super::run).
pub fn run_rig(
    req: &RigRequest,
    rig: &mut dyn crate::rig::Rig,
    stop: Option<&AtomicBool>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<FinishedRun, Error> {
    let sc = &req.scenario;
    let model = sc.model()?;
    let timing = model.timing;
    let dir = output::prepare_dir(req.out.as_deref(), &sc.name, req.force)?;
    let mut obs = RunObserver::new(&dir, progress, timing.frames())?;
    let mut servo =
        crate::servo::Servo::new(model.controller, timing.loss, timing.period()).with_latency(timing.latency);
    let started = Instant::now();
    let res = crate::rig::run_rig(&timing, &mut servo, rig, &mut obs, stop)?;
    let wall = started.elapsed().as_secs_f64();
    let label = RunLabel {
        scenario: sc.name.clone(),
        seed: sc.seed,
        measurement: "rig".into(),
        controller: servo.controller().name().into(),
    };
    let mut summary = Summary::from_run(label, &res, timing.period(), wall);
    if sc.dim() == 2 {
        summary.frame_size = Some([sc.camera.width, sc.camera.height]);
    }
    let (sq, max, n) = obs.tracking;
    summary.tracking_error_px = (n > 0).then(|| TrackingError { rms: (sq / n as f64).sqrt(), max });
    output::write_json_atomic(&dir.join("summary.json"), &summary)?;
    if res.frames > 0 {
        plot_dir(&dir)?;
    }
    Ok(FinishedRun { summary, dir })
}
