//! Your own rig: the public stateful API (`servo::Servo`, `tracker::Tracker`,
//! `kinematics::Arm`) stepped by hand gives what the project's loop gives, bit for bit, and the
//! loop around someone else's camera and arm (`commands::run_rig`) writes a run's folder. The
//! rendered tests need a GPU adapter (lavapipe in CI); elsewhere, without one, they say they
//! skipped.

use crate::common;

use nalgebra::{DVector, Vector2};
use smc_servo::app::commands::{self, RigRequest};

use smc_servo::app::runner::{self, Assembled, MeasurementKind, RunOptions};
use smc_servo::plant::{Flags, Plant};
use smc_servo::rig::{Rig, RigSample};
use smc_servo::run::sensor::FullFrames;
use smc_servo::scenario::{self, Scenario};
use smc_servo::servo::{Measurement, Servo, TrackStatus};
use smc_servo::sim::{self, FrameRecord};
use smc_servo::vision::tracker::Tracker;

/// (t, measurement, u) of every sample of a run of `sc` measured as `kind`.
fn recorded(
    sc: &Scenario,
    kind: MeasurementKind,
    gpu: Option<&smc_servo::vision::gpu::Gpu>,
) -> Vec<(f64, Measurement, DVector<f64>)> {
    let Assembled { model, mut sensor, .. } = runner::assemble(sc, kind, gpu, RunOptions::default()).unwrap();
    let mut out = Vec::new();
    let mut keep = |r: &FrameRecord| {
        out.push((r.sample.t, r.measurement.clone(), r.control.u.clone()));
        Ok(())
    };
    let mut c = model.controller;
    sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut keep, None).unwrap();
    out
}

/// A fresh `Servo` of `sc` stepped by hand over a run's measurements gives the run's commands.
fn replay(sc: &Scenario, run: &[(f64, Measurement, DVector<f64>)], what: &str) {
    let m = sc.model().unwrap();
    let mut servo = Servo::new(m.controller, m.timing.loss, m.timing.period());
    for (n, (t, meas, u)) in run.iter().enumerate() {
        let y = meas.y.as_ref().map(|y| y.as_slice().to_vec());
        let step = match meas.ambiguous {
            true => servo.step_measurement(*t, meas).unwrap(),
            false => servo.step(*t, y.as_deref()).unwrap(),
        };
        assert_eq!(&step.control.u, u, "{what}: sample {n} (t = {t}) differs");
    }
}

/// `Servo::step` by hand over the measurements of `sim::run` (ideal measurement) gives its `u`
/// sequence bit for bit, for every controller and across losses (the lost-target grid's
/// scenario drops and hides frames only when rendered, so the losses here come from a sensor
/// that never measures some stretches — see the rendered test for the real ones).
#[test]
fn servo_by_hand_is_the_loops_servo_ideal() {
    for (name, sets) in [
        ("paper", vec![]),
        ("paper-fixed", vec![]),
        ("aligned", vec![]),
        ("nonlinear-mimo", vec![]),
        ("siso-unknown-sign", vec![]),
        ("paper", vec!["controller.kind=\"smc-refined\""]),
        ("paper", vec!["controller.kind=\"kalman\""]),
        ("paper", vec!["controller.kind=\"broyden\""]),
        ("paper", vec!["controller.kind=\"calibrated\""]),
        ("paper", vec!["controller.kind=\"adaptive\"", "camera.psi.initial=2.5"]),
        ("paper", vec!["controller.kind=\"fixed-s\"", "camera.psi.initial=-2.0"]),
        ("paper", vec!["seed=9", "noise.measurement_px=0.8", "timing.latency=0.07"]),
    ] {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let sc = scenario::builtin(name).unwrap().with_overrides(&sets).unwrap();
        let run = recorded(&sc, MeasurementKind::Ideal, None);
        replay(&sc, &run, &format!("{name} {sets:?}"));
    }
}

/// The same on rendered runs, where the tracker loses, drops and re-acquires frames (the
/// `faults` scenario: occlusions, dropped frames, a distractor, dim light — coasting and
/// resumes), through the lens camera, and under the paper's schedule.
#[test]
fn servo_by_hand_is_the_loops_servo_rendered() {
    let gpu = common::gpu_or_skip!();
    for (name, sets) in [
        ("paper", vec![]),
        ("faults", vec![]),
        ("faults", vec!["controller.kind=\"smc-refined\"", "seed=4"]),
        ("paper", vec!["camera.model=\"pinhole\"", "camera.tilt=[0.3, -0.1]", "camera.distortion=[-0.2, 0, 0, 0, 0]"]),
    ] {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let sc = scenario::builtin(name).unwrap().with_overrides(&sets).unwrap();
        let run = recorded(&sc, MeasurementKind::Rendered, Some(&gpu));
        let lost = run.iter().filter(|r| r.1.y.is_none()).count();
        if name == "faults" {
            assert!(lost > 30, "{name}: only {lost} lost frames — the test would not cover the loss policy");
        }
        replay(&sc, &run, &format!("{name} {sets:?}"));
    }
}

/// A `Tracker` stepped by hand over a rendered run's frames (the camera's frames, noise and
/// faults included) gives the loop's centroids and statuses bit for bit — by `update` on the
/// whole frame and by `update_window` on the window it asked for, cut out of the frame.
#[test]
fn tracker_by_hand_is_the_loops_tracker() {
    let gpu = common::gpu_or_skip!();
    for (name, sets, duration) in [
        ("paper", vec![], 20.0),
        ("faults", vec![], 40.0),
        ("paper", vec!["noise.image_sigma=8", "camera.psi.initial=-2.0"], 10.0),
    ] {
        let mut sc = scenario::builtin(name)
            .unwrap()
            .with_overrides(&sets.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .unwrap();
        sc.duration = duration;
        let options = RunOptions { frames: FullFrames::Every(1), ..RunOptions::default() };
        let Assembled { model, mut sensor, frames: slot, .. } =
            runner::assemble(&sc, MeasurementKind::Rendered, Some(&gpu), options).unwrap();
        let (w, h) = (sc.camera.width, sc.camera.height);
        let mut whole = Tracker::new(sc.tracker_config(), w, h).unwrap();
        let mut windowed = Tracker::new(sc.tracker_config(), w, h).unwrap();
        let (mut compared, mut lost, mut by_window) = (0, 0, 0);
        let mut check = |r: &FrameRecord| {
            let Some(frame) = slot.lock().unwrap().take() else {
                // A dropped frame never came: nobody tracks it.
                assert_eq!(r.measurement.status, TrackStatus::Dropped, "{name}: frame {} missing", r.sample.frame);
                return Ok(());
            };
            let img = frame.noisy();
            let a = whole.update(&img).unwrap();
            let b = match windowed.next_window() {
                Some(rect) => {
                    by_window += 1;
                    let win = image::imageops::crop_imm(&*img, rect.x, rect.y, rect.w, rect.h).to_image();
                    windowed.update_window(&win, (rect.x, rect.y)).unwrap()
                }
                None => windowed.update(&img).unwrap(),
            };
            let y = r.measurement.y.as_ref().map(|y| (y[0], y[1]));
            let f = r.sample.frame;
            assert_eq!(a.centroid, y, "{name}: frame {f}: update {a:?} vs the loop's {:?}", r.measurement);
            assert_eq!(b.centroid, y, "{name}: frame {f}: update_window {b:?}");
            assert_eq!(a.status.as_str(), r.measurement.status.as_str(), "{name}: frame {f}");
            assert_eq!((a.ambiguous, b.ambiguous), (r.measurement.ambiguous, r.measurement.ambiguous));
            assert_eq!(a.next_window, b.next_window, "{name}: frame {f}");
            compared += 1;
            lost += y.is_none() as usize;
            Ok(())
        };
        let mut c = model.controller;
        sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut check, None).unwrap();
        eprintln!("{name}: {compared} frames compared, {lost} lost, {by_window} by window");
        assert!(compared as u64 + 1 >= sc.timing().frames() / 2, "{name}: only {compared} frames compared");
        assert!(by_window > compared / 2, "{name}: only {by_window} of {compared} by window");
        if name == "faults" {
            assert!(lost > 20, "{name}: only {lost} lost frames compared");
        }
    }
}

/// The paper's arm and camera as someone else's rig: the project's plant integrated by the rig
/// itself (RK4 at 1 ms over each piece the loop hands it), measured by the ideal sensor.
struct SimRig {
    plant: smc_servo::plant::VisualServo,
    x: DVector<f64>,
    sensor: sim::IdealSensor,
    /// Report the truth (a simulator) or not (a real rig).
    truthful: bool,
    /// Mirror the image: y₂ → H − y₂ (a camera above a z-up world).
    mirror: Option<f64>,
}

impl SimRig {
    fn new(sc: &Scenario, truthful: bool, mirror: bool) -> Self {
        let plant = sc.visual_servo();
        let x = plant.initial_state();
        let m = sc.model().unwrap();
        SimRig {
            plant,
            x,
            sensor: sim::IdealSensor::new(m.measurement_sigma, m.seed),
            truthful,
            mirror: mirror.then_some(sc.camera.height as f64),
        }
    }
}

impl Rig for SimRig {
    fn observe(&mut self, t: f64, frame: u64) -> Result<RigSample, smc_control::Error> {
        let mut truth = self.plant.observe(t, &self.x, &[]);
        if let Some(h) = self.mirror {
            truth.y[1] = h - truth.y[1];
        }
        let view = truth.camera.unwrap();
        let sample = sim::Sample { t, frame, state: self.x.clone(), truth, unanswered: false, predicted: None };
        use smc_servo::sim::Sensor;
        let measurement = self.sensor.measure(&sample)?;
        Ok(RigSample {
            measurement,
            truth: self.truthful.then(|| sample.truth.y.clone()),
            theta: Some(view.theta),
            psi: self.truthful.then_some(view.psi),
        })
    }
    fn actuate(&mut self, t0: f64, t1: f64, u: &DVector<f64>) -> Result<Flags, smc_control::Error> {
        let steps = ((t1 - t0) / 0.001 - 1e-12).ceil().max(1.0) as usize;
        let h = (t1 - t0) / steps as f64;
        let mut flags = Flags::default();
        let mut rk4 = smc_servo::integrate::Rk4::new(self.x.len());
        for i in 0..steps {
            let plant = &self.plant;
            rk4.step(t0 + i as f64 * h, h, &mut self.x, |ts, xs, d| flags |= plant.derivative(ts, xs, u, d));
        }
        Ok(flags)
    }
}

/// A rig's run writes the folder a run writes: the log's columns (θ, ψ and the true centroid
/// empty where the rig does not know them), `summary.json` (`measurement = "rig"`, no true
/// error without the truth) and the figures; `smc-servo plot` redraws them.
#[test]
fn a_rigs_run_writes_a_runs_folder() {
    let sc = scenario::builtin("paper").unwrap().with_overrides(&["camera.psi.events=[]".into()]).unwrap();
    for truthful in [true, false] {
        let dir = common::fresh_dir("rig", if truthful { "truthful" } else { "blind" });
        let req = RigRequest { scenario: sc.clone(), out: Some(dir.clone()), force: true };
        let out = commands::run_rig(&req, &mut SimRig::new(&sc, truthful, false), None, &mut |_| {}).unwrap();
        let s = &out.summary;
        assert_eq!((s.measurement.as_str(), s.frames), ("rig", 1201));
        let seq: Vec<usize> = s.switches.iter().map(|w| w.to).collect();
        assert_eq!(seq, [1, 2, 3], "paper-fixed's sequence at ψ = π");
        assert_eq!(s.monitor.map(|m| m.settled), Some(true));
        let log = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let row: Vec<&str> = log.lines().nth(100).unwrap().split(',').collect();
        assert!(row[col("theta1")].parse::<f64>().is_ok(), "θ is always logged: {row:?}");
        assert_eq!(row[col("psi")].is_empty(), !truthful, "{row:?}");
        assert_eq!(row[col("cx_true")].is_empty(), !truthful, "{row:?}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
        match truthful {
            true => {
                let rms = json["true_error"]["rms_last_10s"].as_f64().unwrap();
                assert!(rms < 3.0, "true RMS {rms}");
            }
            false => assert!(json["true_error"]["rms_last_10s"].is_null()),
        }
        assert!(!log.contains("NaN") && !log.contains("inf"));
        let plotted = commands::plot_dir(&dir).unwrap();
        let names: Vec<String> =
            plotted.files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert!(names.contains(&"fig5_trajectory.png".to_string()), "{names:?}");
        assert_eq!(names.contains(&"psi.png".to_string()), truthful, "{names:?}");
    }
}

/// A mirrored image (det K_p < 0) is not a silent failure: no S_q of the paper's four works,
/// the monitor never settles, and the summary and the terminal say so — at every angle tried;
/// the same rig unmirrored settles.
#[test]
fn a_mirrored_rig_says_the_monitor_never_settled() {
    for psi in [-2.5, -1.0, 0.0, std::f64::consts::FRAC_PI_2, 2.0, std::f64::consts::PI] {
        let sets = vec!["camera.psi.events=[]".to_string(), format!("camera.psi.initial={psi}")];
        let sc = scenario::builtin("paper").unwrap().with_overrides(&sets).unwrap();
        for mirror in [false, true] {
            let dir = common::fresh_dir("rig", &format!("mirror-{mirror}-{psi}"));
            let req = RigRequest { scenario: sc.clone(), out: Some(dir.clone()), force: true };
            let out = commands::run_rig(&req, &mut SimRig::new(&sc, true, mirror), None, &mut |_| {}).unwrap();
            let m = out.summary.monitor.unwrap();
            let text = commands::summary_text(&out.summary, &dir);
            assert_eq!(
                m.settled,
                !mirror,
                "ψ = {psi}, mirrored {mirror}: {m:?}, {} switches",
                out.summary.switches.len()
            );
            assert_eq!(text.contains("is the image mirrored"), mirror, "{text}");
        }
    }
}

/// `arm.disc_radius` sets the disc the camera sees: its rendered centroid is the analytic one
/// and its mass grows with its area; bad values are refused at the key.
#[test]
fn the_disc_radius_is_a_scenario_key() {
    for (v, why) in [("0", "must be > 0"), ("-3", "must be > 0"), ("nan", "finite"), ("400", "at most 150 mm")] {
        let e = scenario::builtin("paper").unwrap().with_overrides(&[format!("arm.disc_radius={v}")]).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("arm.disc_radius") && msg.contains(why), "{v}: {msg}");
    }
    let gpu = common::gpu_or_skip!();
    let mut masses = Vec::new();
    for r in [8.0, 20.0, 35.0] {
        let sc = scenario::builtin("paper").unwrap().with_overrides(&[format!("arm.disc_radius={r}")]).unwrap();
        let frame =
            commands::SceneFrame::new(&sc, Some(Vector2::new(0.4, 1.9)), Some(0.7), Some(0.0), None, 0).unwrap();
        let mut renderer = smc_servo::vision::render::Renderer::new(&gpu, sc.camera.width, sc.camera.height).unwrap();
        let full = renderer.full_rect();
        let img = renderer.render_read(&gpu, &frame.spec, full).unwrap();
        let mut t = Tracker::new(sc.tracker_config(), sc.camera.width, sc.camera.height).unwrap();
        let track = t.update(&img).unwrap();
        let (cx, cy) = track.centroid.unwrap();
        let truth = frame.spec.disc_px();
        let off = (cx - truth[0]).hypot(cy - truth[1]);
        assert!(off < 0.05, "r = {r} mm: centroid {:?} vs {truth:?} ({off} px)", track.centroid);
        assert_eq!(frame.truth(&sc)["disc_radius_mm"].as_f64(), Some(r));
        masses.push(track.m00 as f64);
    }
    let (a, b) = (masses[1] / masses[0], masses[2] / masses[1]);
    assert!((a / (20.0f64 / 8.0).powi(2) - 1.0).abs() < 0.1, "mass ratio {a}");
    assert!((b / (35.0f64 / 20.0).powi(2) - 1.0).abs() < 0.1, "mass ratio {b}");
}
