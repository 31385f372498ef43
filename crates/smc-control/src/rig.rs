//! Someone else's camera and arm in the project's loop: a [`Rig`] (a real robot, another
//! simulator) is measured and actuated sample by sample by [`run_rig`], which keeps the loop's
//! timing (samples at n/fps, the command latency L through a [`CommandQueue`]), steps a
//! [`Servo`] (the controller with the lost-target policy) and records what
//! [`crate::sim::run`] records ([`RunResult::record`], [`FrameRecord`]s for the observers), so a
//! rig gets the same log, summary and figures as a simulated run.
//!
//! The rig's image must follow the paper's convention (21): the world's z axis pointing away
//! from the camera, so that det K_p > 0 (see [`crate::servo`]); a mirrored image is reported by
//! the run's [`RunResult::settled`].

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{DVector, Vector2};

use crate::Error;
use crate::control::Controller;
use crate::plant::{CameraView, Flags, Observation};
use crate::sim::{CommandQueue, FrameRecord, Measurement, Observer, RunResult, Sample, Servo, Timing};

/// What a rig reports at one sample.
#[derive(Debug, Clone, PartialEq)]
pub struct RigSample {
    /// What its camera and tracker measured.
    pub measurement: Measurement,
    /// The true output, when the rig knows it (a simulator does; a real rig does not): the
    /// true error and the tracking error are computed only then.
    pub truth: Option<DVector<f64>>,
    /// The arm's joint angles, rad, when it has two and reports them (for the log).
    pub theta: Option<Vector2<f64>>,
    /// The camera's angle ψ about its optical axis, rad, when the rig knows it (a simulator).
    pub psi: Option<f64>,
}

/// A camera and an arm stepped by [`run_rig`].
pub trait Rig {
    /// What the camera sees at sample `frame`, time `t` (s from the run's start).
    fn observe(&mut self, t: f64, frame: u64) -> Result<RigSample, Error>;
    /// Move the arm with the command `u` (for the visual servo the disc's Cartesian velocity,
    /// mm/s) held from `t0` to `t1`: [`run_rig`] calls this for each piece of a sample period
    /// over which one command acts (the command computed at sample n acts from t_n + L). What
    /// limited the motion (the joint-speed limit, damped least squares) goes into the log.
    fn actuate(&mut self, t0: f64, t1: f64, u: &DVector<f64>) -> Result<Flags, Error>;
    /// The servo found that the measured output stopped answering its commands
    /// ([`crate::servo::ServoStep::unanswered`]): a rig whose tracker follows a target should
    /// doubt it (a look-alike where the target vanished) and search again, taking only a
    /// candidate that moves. Nothing by default; an error ends the run.
    fn unanswered(&mut self) -> Result<(), Error> {
        Ok(())
    }
}

/// Run `rig` for `timing`'s duration under `servo` (a fresh one: its controller's reference
/// model starts at the first measurement), handing each sample's record to `observer`. `stop`,
/// when set, ends the run after the current sample (`interrupted`). A rig's error, or a
/// malformed sample (a truth or θ of the wrong size, anything not finite), ends the run with
/// an error that says what and when.
pub fn run_rig<C: Controller>(
    timing: &Timing,
    servo: &mut Servo<C>,
    rig: &mut dyn Rig,
    observer: &mut dyn Observer,
    stop: Option<&AtomicBool>,
) -> Result<RunResult, Error> {
    let l = servo.dim();
    let mut res = RunResult::empty(timing);
    let mut queue = CommandQueue::new(l);
    for n in 0..timing.frames() {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            res.interrupted = true;
            break;
        }
        let t = timing.sample_time(n);
        let rs = rig.observe(t, n)?;
        check(&rs, l).map_err(|m| Error::Input(format!("{m} (sample {n}, t = {t:.4} s)")))?;
        let step = servo.step_measurement(t, &rs.measurement)?;
        queue.push(timing, n, t, step.control.u.clone());
        let mut flags = Flags::default();
        queue.pieces(t, timing.period_end(n, t), |a, b, u| {
            flags |= rig.actuate(a, b, u)?;
            Ok::<(), Error>(())
        })?;
        res.record(t, rs.truth.as_ref(), &rs.measurement, step, flags, None);
        let nan = f64::NAN;
        let theta = rs.theta.unwrap_or(Vector2::new(nan, nan));
        // A visual servo's view as far as the rig knows it (the log's θ, ψ and true centroid
        // are empty where it does not): no camera model — that is what the method does without.
        let camera = (l == 2).then(|| CameraView {
            theta,
            psi: rs.psi.unwrap_or(nan),
            projection: None,
            disc_world: Vector2::new(nan, nan),
        });
        let truth =
            Observation { y: rs.truth.clone().unwrap_or_else(|| DVector::from_element(l, nan)), eta_norm: 0.0, camera };
        let state = match rs.theta {
            Some(th) => DVector::from_row_slice(th.as_slice()),
            None => DVector::zeros(0),
        };
        let sample = Sample { t, frame: n, state, truth, unanswered: false, predicted: None };
        let (control, unanswered) = (step.control.clone(), step.unanswered);
        if flags.saturated || flags.damped || flags.at_limit || flags.accel_limited {
            servo.limited();
        }
        if unanswered {
            rig.unanswered()?;
        }
        observer.frame(&FrameRecord { sample, measurement: rs.measurement, control, flags, joints: None })?;
    }
    Ok(res)
}

/// Why a rig's sample is malformed (the measurement's y is the servo's to check).
fn check(rs: &RigSample, l: usize) -> Result<(), String> {
    if let Some(y) = &rs.truth
        && (y.len() != l || y.iter().any(|v| !v.is_finite()))
    {
        return Err(format!("truth: expected {l} finite values, got {:?}", y.as_slice()));
    }
    if let Some(th) = rs.theta.filter(|th| th.iter().any(|v| !v.is_finite())) {
        return Err(format!("theta: must be finite (got [{}, {}])", th[0], th[1]));
    }
    match rs.psi {
        Some(p) if !p.is_finite() => Err(format!("psi: must be finite (got {p})")),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, PsiEvent, PsiSchedule};
    use crate::kinematics::Arm;
    use crate::plant::{Plant, VisualServo};
    use crate::sim::{IdealSensor, LossPolicy, Sensor};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn smc() -> crate::control::SmcMonitor {
        crate::control::paper_smc()
    }

    /// The paper's visual servo as a rig: its own plant integrated piece by piece with RK4 at
    /// the inner step, observed through the ideal sensor — what [`crate::sim::run`] does inside.
    struct SimRig<'a> {
        plant: &'a VisualServo,
        timing: Timing,
        x: DVector<f64>,
        sensor: IdealSensor,
        switches: Vec<f64>,
        rk4: crate::integrate::Rk4,
    }

    impl Rig for SimRig<'_> {
        fn observe(&mut self, t: f64, frame: u64) -> Result<RigSample, Error> {
            let truth = self.plant.observe(t, &self.x, &self.switches);
            let sample = Sample { t, frame, state: self.x.clone(), truth, unanswered: false, predicted: None };
            let measurement = self.sensor.measure(&sample)?;
            let view = sample.truth.camera.unwrap();
            Ok(RigSample { measurement, truth: Some(sample.truth.y), theta: Some(view.theta), psi: Some(view.psi) })
        }
        fn actuate(&mut self, t0: f64, t1: f64, u: &DVector<f64>) -> Result<Flags, Error> {
            const EPS: f64 = 1e-12;
            let steps = ((t1 - t0) / self.timing.inner_step - EPS).ceil().max(1.0) as usize;
            let h = (t1 - t0) / steps as f64;
            let mut flags = Flags::default();
            for i in 0..steps {
                let (plant, x) = (self.plant, &mut self.x);
                self.rk4.step(t0 + i as f64 * h, h, x, |ts, xs, d| flags |= plant.derivative(ts, xs, u, d));
            }
            Ok(flags)
        }
    }

    /// The project's own plant stepped as a rig gives the very run `sim::run` gives (its
    /// commands, bit for bit, and its switches): one loop logic. The paper's schedule (the
    /// camera turns after the second switch) is the rig's own business here, so it is left
    /// constant at ψ for this check, at several ψ.
    #[test]
    fn the_project_plant_as_a_rig_is_sim_run() {
        for psi in [PI, FRAC_PI_2, -2.0, 0.4] {
            let arm = Arm::default();
            let theta0 = Vector2::new(0.6, 2.2);
            let mut camera = Camera::default();
            camera.axis_world = camera.axis_for(psi, arm.forward(theta0), Vector2::new(330.0, 275.0));
            let plant = VisualServo {
                arm,
                camera,
                psi: PsiSchedule { initial: psi, events: Vec::<PsiEvent>::new() },
                theta0,
                disc_radius: 20.0,
                joints: Default::default(),
            };
            let timing = Timing {
                fps: 30.0,
                latency: 0.035,
                inner_step: 0.001,
                duration: 12.0,
                jitter: None,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            let mut us = Vec::new();
            let mut keep = |r: &FrameRecord| {
                us.push(r.control.u.clone());
                Ok(())
            };
            let mut c = smc();
            let want =
                crate::sim::run(&timing, &plant, &mut c, &mut IdealSensor::new(0.3, 7), &mut keep, None).unwrap();
            let mut got_u = Vec::new();
            let mut keep2 = |r: &FrameRecord| {
                got_u.push(r.control.u.clone());
                Ok(())
            };
            let mut rig = SimRig {
                plant: &plant,
                timing,
                x: plant.initial_state(),
                sensor: IdealSensor::new(0.3, 7),
                switches: Vec::new(),
                rk4: crate::integrate::Rk4::new(2),
            };
            let mut servo = Servo::new(smc(), timing.loss, timing.period()).with_latency(timing.latency);
            let got = run_rig(&timing, &mut servo, &mut rig, &mut keep2, None).unwrap();
            assert_eq!(got.switches, want.switches, "ψ = {psi}");
            assert_eq!(got_u, us, "ψ = {psi}: the commands differ");
            assert_eq!(got.true_residual(), want.true_residual());
        }
    }

    /// A rig's malformed sample ends the run with an error naming the field and the sample.
    #[test]
    fn a_malformed_rig_sample_is_an_input_error() {
        struct Bad(u8);
        impl Rig for Bad {
            fn observe(&mut self, _: f64, frame: u64) -> Result<RigSample, Error> {
                let ok = Measurement::new(Some(DVector::from_row_slice(&[300.0, 200.0])), crate::sim::TrackStatus::Ok);
                let mut s = RigSample { measurement: ok, truth: None, theta: None, psi: None };
                if frame == 3 {
                    match self.0 {
                        0 => s.truth = Some(DVector::from_row_slice(&[1.0])),
                        1 => s.theta = Some(Vector2::new(f64::NAN, 0.0)),
                        2 => s.psi = Some(f64::INFINITY),
                        _ => s.measurement.y = Some(DVector::from_row_slice(&[f64::NAN, 1.0])),
                    }
                }
                Ok(s)
            }
            fn actuate(&mut self, _: f64, _: f64, _: &DVector<f64>) -> Result<Flags, Error> {
                Ok(Flags::default())
            }
        }
        let timing = Timing {
            fps: 30.0,
            latency: 0.0,
            inner_step: 0.01,
            duration: 1.0,
            jitter: None,
            frame_jitter: None,
            loss: LossPolicy::default(),
        };
        for (k, what) in [(0, "truth:"), (1, "theta:"), (2, "psi:"), (3, "y:")] {
            let mut servo = Servo::new(smc(), timing.loss, timing.period()).with_latency(timing.latency);
            let e = run_rig(&timing, &mut servo, &mut Bad(k), &mut |_: &FrameRecord| Ok(()), None).unwrap_err();
            assert!(matches!(e, Error::Input(_)) && e.to_string().starts_with(what), "{e}");
        }
    }
}
