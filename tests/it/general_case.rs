//! The paper's general case: nonlinear MIMO plants with an unmeasured inverse system, and the
//! SISO unknown-sign case, through the library API.

use crate::common;

use nalgebra::DMatrix;
use smc_servo::control::is_hurwitz;
use smc_servo::scenario::{self, PlantSpec, Scenario};
use smc_servo::sim::{self, FrameRecord, IdealSensor, RunResult};

struct Outcome {
    res: RunResult,
    max_abs: f64,
    max_eta: f64,
    /// Largest ρ over the last 10 s.
    rho_tail: f64,
}

fn run(sc: &Scenario) -> Outcome {
    let model = sc.model().expect("model");
    let mut c = model.controller;
    let mut sensor = IdealSensor::new(model.measurement_sigma, model.seed);
    let (mut bad, mut max_abs, mut max_eta, mut rho_tail) = (Vec::new(), 0.0f64, 0.0f64, 0.0f64);
    let tail_from = sc.duration - 10.0;
    let mut obs = |r: &FrameRecord| {
        let t = r.sample.t;
        let phi = r.control.phi_m.expect("smc has a monitoring function");
        if r.control.e_norm > phi {
            bad.push(t);
        }
        let y = r.measurement.y.as_ref().expect("the ideal sensor always measures");
        let finite = y.iter().chain(r.control.u.iter()).all(|v| v.is_finite()) && phi.is_finite();
        assert!(finite, "{}: non-finite signal at t = {t}", sc.name);
        max_abs = max_abs.max(r.sample.truth.y.amax()).max(r.control.u.amax());
        max_eta = max_eta.max(r.sample.truth.eta_norm);
        if t >= tail_from {
            rho_tail = rho_tail.max(r.control.rho);
        }
        Ok(())
    };
    let res =
        sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut obs, None).expect("no finite escape");
    assert!(bad.is_empty(), "{}: (16) violated at {:?}", sc.name, &bad[..bad.len().min(5)]);
    Outcome { res, max_abs, max_eta, rho_tail }
}

/// K_p over 12 rotations × 2 scalings and 3 initial conditions (one with a large η(0)): the
/// switching stops, the final S_q makes −K_p S_q Hurwitz, (16) holds throughout, e → 0 and
/// every signal stays bounded.
///
/// The bound on the residual, in two parts.
/// - Always: once switching has stopped, (16) gives |e| ≤ φ_m, and φ_m decays to the monitor's
///   offset; so the RMS of |e| over the last 10 s must be below the offset. This is all the
///   method promises when the S_q it settled on is Hurwitz but poorly aligned (70°–90° off): with
///   a finite c_d, (10) then does not dominate u* and a residual below the offset remains.
/// - When the final S_q is within 45° of alignment (K_p S_q = D R(φ), |φ| < π/4), (10) holds
///   and e slides: sampled at period T each command moves y by up to |K_p| ρ T, so the RMS must
///   be below |K_p| ρ_max T, ρ_max the largest ρ over those 10 s.
#[test]
fn nonlinear_mimo_converges_over_a_grid_of_unknown_gains() {
    let base = scenario::builtin("nonlinear-mimo").unwrap();
    let inits: [(&str, [f64; 2], [f64; 2]); 3] = [
        ("nominal", [2.0, -1.0], [0.5, -0.3]),
        ("large η(0)", [8.0, 6.0], [0.5, -0.3]),
        ("far y(0)", [0.0, 0.0], [-2.0, 1.5]),
    ];
    let mut worst = (0.0f64, String::new());
    let mut most_switches = 0;
    let (mut most_abs, mut most_eta) = (0.0f64, 0.0f64);
    let (mut aligned, mut poor) = (0, Vec::<String>::new());
    for scale in [[1.0, 0.5], [0.6, 1.4]] {
        for i in 0..12 {
            let rot = -std::f64::consts::PI + i as f64 * std::f64::consts::PI / 6.0 + 0.1;
            for (label, eta0, y0) in inits {
                let mut sc = base.clone();
                let PlantSpec::NonlinearMimo(p) = &mut sc.plant else { panic!("nonlinear-mimo") };
                (p.kp_rotation, p.kp_scale, p.eta0, p.y0) = (rot, scale, eta0, y0);
                let what = format!("rot {rot:.2}, scale {scale:?}, {label}");
                let o = run(&sc);
                let n = o.res.switches.len();
                most_switches = most_switches.max(n);
                // Measured at most 3 (|𝒬| − 1); one more allowed.
                assert!(n <= 4, "{what}: {n} switches");
                assert!(
                    o.res.switches.iter().all(|s| s.t < sc.duration - 10.0),
                    "{what}: switching did not stop ({:?})",
                    o.res.switches.last()
                );
                let kp = smc_servo::plant::rotated_gain(rot, scale);
                let s = sc.precompensators().unwrap().get(o.res.final_q).clone();
                assert!(is_hurwitz(&(-(&kp * s))), "{what}: final S{} not stabilising", o.res.final_q);
                (most_abs, most_eta) = (most_abs.max(o.max_abs), most_eta.max(o.max_eta));
                // Measured |y|, |u| ≤ 113.6 and |η| ≤ 10.0 = the largest |η(0)|.
                assert!(o.max_abs < 150.0 && o.max_eta < 10.5, "{what}: signals up to {} / η {}", o.max_abs, o.max_eta);
                let rms = o.res.residual().rms;
                assert!(rms < sc.monitor.offset, "{what}: RMS |e| over the last 10 s = {rms} > offset");
                let phi = rot + smc_servo::plant::IMAGE_PLANE_ANGLES[o.res.final_q];
                let misalign = phi.sin().atan2(phi.cos()).abs();
                if misalign < std::f64::consts::FRAC_PI_4 {
                    let band = kp.norm() * o.rho_tail / sc.timing.fps;
                    assert!(rms < band, "{what}: RMS |e| over the last 10 s = {rms} > |K_p| ρ T = {band}");
                    aligned += 1;
                    if rms / band > worst.0 {
                        worst = (rms / band, what);
                    }
                } else {
                    poor.push(format!("{what}: S{} {:.0}° off, RMS {rms:.4}", o.res.final_q, misalign.to_degrees()));
                }
            }
        }
    }
    eprintln!(
        "nonlinear-mimo grid: {aligned} runs ended within 45° (worst RMS / band {:.3}: {}); {} ended poorly aligned:\n  {}\nat most {most_switches} switches, |y|, |u| ≤ {most_abs:.1}, |η| ≤ {most_eta:.2}",
        worst.0,
        worst.1,
        poor.len(),
        poor.join("\n  ")
    );
}

/// SISO: both signs of k_p converge; with the right first guess there is no switch.
#[test]
fn siso_unknown_sign_both_signs() {
    let base = scenario::builtin("siso-unknown-sign").unwrap();
    for kp in [2.0, -2.0, 0.7, -0.7] {
        let mut sc = base.clone();
        let PlantSpec::SisoUnknownSign(p) = &mut sc.plant else { panic!("siso") };
        p.kp = kp;
        let scenario::ControllerSpec::Smc(k) = &mut sc.controller else { panic!("smc") };
        k.c = 1.0 / 0.7_f64.min(kp.abs());
        let o = run(&sc);
        let s = sc.precompensators().unwrap().get(o.res.final_q)[(0, 0)];
        assert!(is_hurwitz(&DMatrix::from_element(1, 1, -kp * s)), "k_p = {kp}: final S = {s}");
        let rms = o.res.residual().rms;
        let band = kp.abs() * o.rho_tail / sc.timing.fps;
        assert!(rms < band, "k_p = {kp}: RMS {rms} > |k_p| ρ T = {band}");
        // S₀ = −1 is right exactly when k_p < 0.
        if kp < 0.0 {
            assert!(o.res.switches.is_empty(), "k_p = {kp}: {:?}", o.res.switches);
        } else {
            assert!(!o.res.switches.is_empty());
        }
        eprintln!("siso k_p = {kp}: {} switches, RMS {rms:.5}", o.res.switches.len());
    }
}

/// `smc-servo run --scenario nonlinear-mimo|siso-unknown-sign` runs, converges and plots.
#[test]
fn general_scenarios_run_from_the_command_line() {
    for (name, switches) in [("nonlinear-mimo", 2usize), ("siso-unknown-sign", 1)] {
        let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("general").join(name);
        let _ = std::fs::remove_dir_all(&d);
        let o = common::smc_servo().args(["run", "--scenario", name, "--out", d.to_str().unwrap()]).output().unwrap();
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["switches"].as_array().unwrap().len(), switches, "{name}");
        // Measured 0.0111 (nonlinear-mimo) and 0.0026 (siso-unknown-sign).
        assert!(s["residual"]["rms_last_10s"].as_f64().unwrap() < 0.015, "{name}: {}", s["residual"]);
        for plot in ["fig3_monitor.png", "fig4_error_control.png"] {
            let img = image::open(d.join("plots").join(plot)).unwrap();
            assert_eq!(img.width(), 1000, "{name} {plot}");
        }
        let header = std::fs::read_to_string(d.join("log.csv")).unwrap();
        assert!(header.starts_with("t,frame,y1,"), "{name}");
    }
}

/// The visual servo is one plant of the loop: with the arm away from its singularities and
/// joint-speed limit, its output obeys ẏ = K_p u (22), so a command held over one period moves
/// the disc's image by K_p u T, as the normal form (1)–(2) with φ₁ = 0 says. Checked at every
/// frame of the paper's run at a fixed ψ (no latency, no noise), against the loop's own samples.
#[test]
fn the_visual_servo_is_a_plant_in_normal_form() {
    let sc = scenario::load(
        "paper-fixed",
        &["timing.latency=0.0".into(), "noise.measurement_px=0.0".into(), "duration=20.0".into()],
    )
    .unwrap();
    let model = sc.model().unwrap();
    let kp = sc.camera().kp(sc.camera.psi.initial);
    let period = model.timing.period();
    let mut c = model.controller;
    let mut sensor = IdealSensor::new(0.0, sc.seed);
    let mut prev: Option<(nalgebra::DVector<f64>, nalgebra::DVector<f64>, bool)> = None;
    let (mut worst, mut checked) = (0.0f64, 0);
    let mut obs = |r: &FrameRecord| {
        if let Some((y, u, _)) = prev.take().filter(|(_, _, limited)| !limited) {
            let moved = &r.sample.truth.y - &y;
            let want = kp * nalgebra::Vector2::new(u[0], u[1]) * period;
            worst = worst.max((moved[0] - want[0]).hypot(moved[1] - want[1]));
            checked += 1;
        }
        prev = Some((r.sample.truth.y.clone(), r.control.u.clone(), r.flags.saturated || r.flags.damped));
        Ok(())
    };
    let res = sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut obs, None).unwrap();
    let seq: Vec<usize> = res.switches.iter().map(|s| s.to).collect();
    assert_eq!(seq, [1, 2, 3]);
    assert!(checked >= 590, "{checked} frames checked");
    // RK4 at 1 ms on the arm: measured 3.7e-13 px per frame.
    eprintln!("visual servo as a plant: {checked} frames, y off K_p u T by at most {worst:.2e} px");
    assert!(worst < 1e-9, "y moved off K_p u T by up to {worst} px");
}
