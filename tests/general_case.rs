//! The paper's general case: nonlinear MIMO plants with an unmeasured inverse system, and the
//! SISO unknown-sign case, through the library API.

use std::sync::Arc;

use nalgebra::DMatrix;
use smc_servo::control::is_hurwitz;
use smc_servo::plant::Plant;
use smc_servo::scenario::{self, Scenario};
use smc_servo::sim::{self, PlantRecord, RunResult};

struct Outcome {
    res: RunResult,
    max_abs: f64,
    max_eta: f64,
    /// Largest ρ over the last 10 s.
    rho_tail: f64,
}

fn run(sc: &Scenario) -> Outcome {
    let (plant, bounds) = sc.normal_form_plant().expect("a normal-form plant");
    let mut c = sc.controller().with_bounds(Arc::new(bounds));
    let (mut bad, mut max_abs, mut max_eta, mut rho_tail) = (Vec::new(), 0.0f64, 0.0f64, 0.0f64);
    let tail_from = sc.duration - 10.0;
    let mut obs = |r: &PlantRecord| {
        if r.control.e_norm > r.control.phi_m {
            bad.push(r.t);
        }
        let finite = r.y.iter().chain(r.control.u.iter()).all(|v| v.is_finite()) && r.control.phi_m.is_finite();
        assert!(finite, "{}: non-finite signal at t = {}", sc.name, r.t);
        max_abs = max_abs.max(r.y_true.amax()).max(r.control.u.amax());
        max_eta = max_eta.max(r.eta_norm);
        if r.t >= tail_from {
            rho_tail = rho_tail.max(r.control.rho);
        }
        Ok(())
    };
    let res = sim::run_plant(&sc.plant_loop(), &plant, &mut c, &mut obs, None).expect("no finite escape");
    assert!(bad.is_empty(), "{}: (16) violated at {:?}", sc.name, &bad[..bad.len().min(5)]);
    let _ = plant.dim();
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
    let (mut aligned, mut poor) = (0, Vec::<String>::new());
    for scale in [[1.0, 0.5], [0.6, 1.4]] {
        for i in 0..12 {
            let rot = -std::f64::consts::PI + i as f64 * std::f64::consts::PI / 6.0 + 0.1;
            for (label, eta0, y0) in inits {
                let mut sc = base.clone();
                sc.plant.kp_rotation = rot;
                sc.plant.kp_scale = scale;
                sc.plant.eta0 = eta0.to_vec();
                sc.plant.y0 = y0.to_vec();
                let what = format!("rot {rot:.2}, scale {scale:?}, {label}");
                let o = run(&sc);
                let n = o.res.switches.len();
                most_switches = most_switches.max(n);
                assert!(n <= 12, "{what}: {n} switches");
                assert!(
                    o.res.switches.iter().all(|s| s.t < sc.duration - 10.0),
                    "{what}: switching did not stop ({:?})",
                    o.res.switches.last()
                );
                let kp = smc_servo::plant::rotated_gain(rot, scale);
                let s = sc.precompensators().unwrap().get(o.res.final_q).clone();
                assert!(is_hurwitz(&(-(&kp * s))), "{what}: final S{} not stabilising", o.res.final_q);
                assert!(o.max_abs < 1e3 && o.max_eta < 1e3, "{what}: signals up to {} / η {}", o.max_abs, o.max_eta);
                let (rms, _) = o.res.residual(10.0);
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
        "nonlinear-mimo grid: {aligned} runs ended within 45° (worst RMS / band {:.3}: {}); {} ended poorly aligned:\n  {}\nat most {most_switches} switches",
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
        sc.plant.kp = kp;
        sc.controller.c = 1.0 / 0.7_f64.min(kp.abs());
        let o = run(&sc);
        let s = sc.precompensators().unwrap().get(o.res.final_q)[(0, 0)];
        assert!(is_hurwitz(&DMatrix::from_element(1, 1, -kp * s)), "k_p = {kp}: final S = {s}");
        let (rms, _) = o.res.residual(10.0);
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
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_smc-servo"))
            .args(["run", "--scenario", name, "--out", d.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["switches"].as_array().unwrap().len(), switches, "{name}");
        assert!(s["residual"]["rms_last_10s"].as_f64().unwrap() < 0.05, "{name}: {}", s["residual"]);
        for plot in ["fig3_monitor.png", "fig4_error_control.png"] {
            let img = image::open(d.join("plots").join(plot)).unwrap();
            assert_eq!(img.width(), 1000, "{name} {plot}");
        }
        let header = std::fs::read_to_string(d.join("log.csv")).unwrap();
        assert!(header.starts_with("t,frame,y1,"), "{name}");
    }
}

/// The visual servo is one implementation of the plant interface: the generic plant loop on the
/// arm + camera gives the run of the visual-servo loop (ideal measurement, no noise, no
/// latency, fixed ψ).
#[test]
fn the_visual_servo_through_the_plant_interface() {
    use smc_servo::plant::ArmCameraPlant;
    use smc_servo::sim::{FrameRecord, IdealSensor, LoopConfig, PlantLoop};
    let sc = scenario::load(
        "paper-fixed",
        &["timing.latency=0.0".into(), "noise.measurement_px=0.0".into(), "duration=20.0".into()],
    )
    .unwrap();
    let cfg = LoopConfig::from_scenario(&sc);
    let mut c1 = sc.controller();
    let mut sensor = IdealSensor::new(0.0, sc.seed);
    let a = sim::run(&cfg, &mut c1, &mut sensor, &mut |_: &FrameRecord| Ok(()), None).unwrap();
    let plant = ArmCameraPlant {
        arm: sc.arm(),
        theta0: sc.theta0(),
        projection: sc.camera().projection(sc.camera.psi.initial),
    };
    let pl = PlantLoop {
        period: 1.0 / cfg.fps,
        latency: 0.0,
        inner_step: cfg.inner_step,
        duration: cfg.duration,
        noise_sigma: 0.0,
        seed: 1,
    };
    let mut c2 = sc.controller();
    let b = sim::run_plant(&pl, &plant, &mut c2, &mut |_: &PlantRecord| Ok(()), None).unwrap();
    let seq = |r: &RunResult| r.switches.iter().map(|s| s.to).collect::<Vec<_>>();
    assert_eq!(seq(&a), seq(&b));
    assert_eq!(a.frames, b.frames);
    let worst = a.error_norms.iter().zip(&b.error_norms).map(|(x, y)| (x.1 - y.1).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "|e| differs by up to {worst} px");
}
