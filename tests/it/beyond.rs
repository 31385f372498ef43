//! Beyond the paper's assumptions: a mirrored camera (det K_p < 0) and the pre-compensator set
//! with reflections, a long loss through a perspective camera, and every ruined run saying so
//! (`health`, `run --strict`, a sweep's success). The rendered tests need a GPU adapter
//! (lavapipe in CI); elsewhere, without one, they say they skipped.

use crate::common;

use std::process::Command;

use smc_servo::app::runner::{self, Assembled, MeasurementKind, RunOptions};
use smc_servo::scenario::{self, Scenario};
use smc_servo::sim::{self, FrameRecord, HealthStatus, RunResult};

fn paper_at(psi: f64, sets: &[String]) -> Scenario {
    let mut all = vec!["camera.psi.events=[]".to_string(), format!("camera.psi.initial={psi}")];
    all.extend_from_slice(sets);
    scenario::builtin("paper-fixed").unwrap().with_overrides(&all).unwrap()
}

fn run(sc: &Scenario, kind: MeasurementKind, gpu: Option<&smc_servo::vision::gpu::Gpu>) -> RunResult {
    let Assembled { model, mut sensor, .. } = runner::assemble(sc, kind, gpu, RunOptions::default()).unwrap();
    let mut c = model.controller;
    sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), None).unwrap()
}

/// A mirrored camera at 12 ψ: with the paper's 𝒬 the monitor never settles (health failed);
/// with the set with reflections every run settles on a reflection, costs 4 more switches
/// than the unmirrored camera, smc-refined converges (< 0.5 px), and smc's residual is the
/// unmirrored camera's with the paper's 𝒬 at the same ψ (the reflected S_q is exactly as far
/// from aligned), within 0.5 px.
#[test]
fn a_mirrored_camera_is_handled_by_the_set_with_reflections() {
    let q8 = "controller.precompensators=\"image-plane-with-reflections\"".to_string();
    for k in 0..12 {
        let psi = -std::f64::consts::PI + k as f64 * std::f64::consts::PI / 6.0 + 0.05;
        let mirrored = |extra: &[String]| {
            let mut sets = vec!["camera.mirror=true".to_string()];
            sets.extend_from_slice(extra);
            paper_at(psi, &sets)
        };
        let plain = run(&mirrored(&[]), MeasurementKind::Ideal, None);
        assert!(!plain.settled(), "ψ = {psi:.2}: the paper's 𝒬 settled on a mirrored image");
        assert_eq!(plain.health().status, HealthStatus::Failed);
        let with = run(&mirrored(std::slice::from_ref(&q8)), MeasurementKind::Ideal, None);
        let unmirrored = run(&paper_at(psi, &[]), MeasurementKind::Ideal, None);
        assert!(with.settled() && with.final_q >= 4, "ψ = {psi:.2}: final q {}", with.final_q);
        assert_eq!(with.switches.len(), unmirrored.switches.len() + 4, "ψ = {psi:.2}");
        let (a, b) = (with.true_residual().rms, unmirrored.true_residual().rms);
        assert!((a - b).abs() < 0.5, "ψ = {psi:.2}: mirrored {a} vs unmirrored {b}");
        let refined =
            run(&mirrored(&["controller.kind=\"smc-refined\"".into(), q8.clone()]), MeasurementKind::Ideal, None);
        // (Ideal measurement with the scenario's 0.3 px of noise: measured 0.14–0.15 px.)
        assert!(refined.true_residual().rms < 0.5, "ψ = {psi:.2}: smc-refined {:?}", refined.true_residual());
        // An unmirrored camera with the set with reflections is the paper's run.
        let un8 = run(&paper_at(psi, std::slice::from_ref(&q8)), MeasurementKind::Ideal, None);
        assert_eq!(un8.switches, unmirrored.switches, "ψ = {psi:.2}");
    }
}

/// The misalignment of S_q against the camera's K_p (the angle of K_p S_q's eigenvalues,
/// degrees): 0 for an aligned one, ≥ 90 for one under which −K_p S_q is not Hurwitz.
fn misalignment_deg(sc: &Scenario, psi: f64, q: usize) -> f64 {
    let kp = sc.camera().projection(psi).kp;
    let kp = nalgebra::DMatrix::from_iterator(2, 2, kp.iter().copied());
    let m = kp * sc.precompensators().unwrap().get(q);
    let z = m.complex_eigenvalues()[0];
    z.im.atan2(z.re).abs().to_degrees()
}

/// `monitor.next = "best-aligned"` on a grid of 24 ψ between the 12-ψ test's, both
/// handedness, with the set with reflections (and the paper's set unmirrored): plain smc
/// settles within 50° of aligned and its last-10-s true RMS stays under 5 px everywhere
/// (measured 1.76–3.85 px over 36 ψ), smc-refined under 0.5 px, the monitor settled — where the
/// paper's cycle keeps an S_q up to 90° off and exceeds 5 px at some of the same ψ (asserted,
/// so the grid is one that tells the two apart).
#[test]
fn the_best_aligned_order_brings_plain_smc_under_5_px_at_every_angle() {
    let q8 = "controller.precompensators=\"image-plane-with-reflections\"".to_string();
    let best = "monitor.next=\"best-aligned\"".to_string();
    let (mut cycle_worst, mut worst, mut worst_off) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..24 {
        let psi = -std::f64::consts::PI + (k as f64 + 0.37) * std::f64::consts::PI / 12.0;
        for (mirror, set) in [(true, Some(&q8)), (false, Some(&q8)), (false, None)] {
            let mut sets = vec![format!("camera.mirror={mirror}")];
            sets.extend(set.cloned());
            let cycle = run(&paper_at(psi, &sets), MeasurementKind::Ideal, None);
            cycle_worst = cycle_worst.max(cycle.true_residual().rms);
            sets.push(best.clone());
            let sc = paper_at(psi, &sets);
            let r = run(&sc, MeasurementKind::Ideal, None);
            let (rms, off) = (r.true_residual().rms, misalignment_deg(&sc, psi, r.final_q));
            let what = format!("ψ = {psi:.2}, mirror {mirror}, set {set:?}");
            assert!(r.settled() && r.health().status == HealthStatus::Ok, "{what}: {:?}", r.health());
            assert!(off < 50.0, "{what}: kept S_{} {off:.0}° off", r.final_q);
            assert!(rms < 5.0, "{what}: smc {rms:.2} px");
            (worst, worst_off) = (worst.max(rms), worst_off.max(off));
            if k % 4 == 0 {
                let mut refined = vec!["controller.kind=\"smc-refined\"".to_string()];
                refined.extend(sets.iter().cloned());
                let rr = run(&paper_at(psi, &refined), MeasurementKind::Ideal, None);
                assert!(rr.true_residual().rms < 0.5, "{what}: smc-refined {:?}", rr.true_residual());
            }
        }
    }
    eprintln!("best-aligned: smc ≤ {worst:.2} px, ≤ {worst_off:.0}° off; the cycle ≤ {cycle_worst:.2} px");
    assert!(cycle_worst > 5.0, "the cycle stayed under 5 px on this grid ({cycle_worst:.2})");
}

/// The best-aligned order through perspective cameras, mirrored, rendered: K_p is only the
/// local Jacobian there, and the learned response still picks an S_q under which plain smc
/// stays under 5 px (measured 1.5–3.4 px over 24 runs).
#[test]
fn the_best_aligned_order_holds_through_a_lens() {
    let gpu = common::gpu_or_skip!();
    let lenses = [("[0.35, -0.2]", "[-0.25, 0, 0, 0, 0]"), ("[-0.5, 0.1]", "[0.2, 0.05, 0.001, -0.002, 0]")];
    for (i, (tilt, dist)) in lenses.iter().enumerate() {
        for k in 0..4 {
            let psi = -std::f64::consts::PI + (k as f64 + 0.2 + 0.4 * i as f64) * std::f64::consts::FRAC_PI_2;
            let sets = [
                "camera.mirror=true".to_string(),
                "controller.precompensators=\"image-plane-with-reflections\"".into(),
                "monitor.next=\"best-aligned\"".into(),
                "camera.model=\"pinhole\"".into(),
                format!("camera.tilt={tilt}"),
                format!("camera.distortion={dist}"),
            ];
            let r = run(&paper_at(psi, &sets), MeasurementKind::Rendered, Some(&gpu));
            let rms = r.true_residual().rms;
            assert!(r.settled() && rms < 5.0, "tilt {tilt}, ψ = {psi:.2}: {rms:.2} px, {:?}", r.health());
        }
    }
}

/// The mirrored camera is drawn mirrored: its rendered disc's centroid is the analytic one
/// (K_p x + y₀ with det K_p < 0; through a lens the disc image's area centroid), for the affine
/// camera and perspective ones, as for the unmirrored camera.
#[test]
fn a_mirrored_camera_renders_its_mirrored_image() {
    let gpu = common::gpu_or_skip!();
    let mut worst = 0.0f64;
    for (lens, tilt, k1) in
        [(false, "[0, 0]", 0.0), (true, "[0, 0]", -0.2), (true, "[0.25, -0.15]", -0.2), (true, "[-0.4, 0.2]", 0.15)]
    {
        let mut sets = vec!["camera.mirror=true".to_string()];
        if lens {
            sets.extend([
                "camera.model=\"pinhole\"".into(),
                format!("camera.tilt={tilt}"),
                format!("camera.distortion=[{k1}, 0, 0, 0, 0]"),
            ]);
        }
        let sc = paper_at(0.7, &sets);
        let kp = sc.camera().projection(0.7).kp;
        assert!(kp.determinant() < 0.0, "lens {lens}: det K_p = {}", kp.determinant());
        let mut r = smc_servo::vision::render::Renderer::new(&gpu, sc.camera.width, sc.camera.height).unwrap();
        for (i, theta) in [(0.6, 2.2), (0.2, 1.5), (1.1, 1.9), (-0.3, 2.4)].into_iter().enumerate() {
            let th = Some(nalgebra::Vector2::new(theta.0, theta.1));
            let frame = smc_servo::app::commands::SceneFrame::new(&sc, th, None, Some(0.0), None, i as u64).unwrap();
            let full = r.full_rect();
            let img = r.render_read(&gpu, &frame.spec, full).unwrap();
            let mut t =
                smc_servo::vision::tracker::Tracker::new(sc.tracker_config(), sc.camera.width, sc.camera.height)
                    .unwrap();
            let c = t.update(&img).unwrap().centroid.unwrap();
            let want = frame.spec.disc_centroid_px();
            let off = (c.0 - want[0]).hypot(c.1 - want[1]);
            assert!(off < 0.05, "lens {lens} {tilt} {k1}, θ = {theta:?}: centroid {c:?} vs {want:?}");
            worst = worst.max(off);
        }
    }
    eprintln!("mirrored: rendered centroid within {worst:.4} px of the analytic");
}

/// The disc hidden for 1–10 s through perspective cameras (tilts to 30°, k1 from −0.3 to 0.2)
/// at 8 ψ: re-acquired within 1 s of its return, the residual within 1.25× the fault-free
/// twin's (or under 1 px), and the run's health says the loss was longer than coasting.
#[test]
fn a_long_loss_through_a_lens_is_recovered() {
    let gpu = common::gpu_or_skip!();
    let lenses = [([0.35, -0.2], -0.25), ([0.5, 0.1], 0.2), ([-0.2, 0.45], -0.3), ([0.0, -0.52], 0.1)];
    let (mut worst_reacq, mut n) = (0.0f64, 0);
    let mut twins: std::collections::HashMap<(usize, usize), f64> = std::collections::HashMap::new();
    for (k, (tilt, k1)) in lenses.iter().enumerate() {
        for (j, len) in [1.0, 2.0, 3.0, 5.0, 10.0].iter().enumerate() {
            // Two of the 8 angles per lens and length (all 8 over the grid).
            for psi_k in [(k + j) % 8, (k + j + 4) % 8] {
                let psi = -std::f64::consts::PI + psi_k as f64 * std::f64::consts::PI / 4.0 + 0.1;
                let lens = vec![
                    "camera.model=\"pinhole\"".to_string(),
                    format!("camera.tilt=[{}, {}]", tilt[0], tilt[1]),
                    format!("camera.distortion=[{k1}, 0, 0, 0, 0]"),
                ];
                let t0 = 14.0;
                let mut faulted = lens.clone();
                faulted.push(format!("faults=[{{kind=\"occlusion\",t0={t0},t1={}}}]", t0 + len));
                let twin = *twins.entry((k, psi_k)).or_insert_with(|| {
                    run(&paper_at(psi, &lens), MeasurementKind::Rendered, Some(&gpu)).true_residual().rms
                });
                let sc = paper_at(psi, &faulted);
                let Assembled { model, mut sensor, .. } =
                    runner::assemble(&sc, MeasurementKind::Rendered, Some(&gpu), RunOptions::default()).unwrap();
                let mut back: Option<f64> = None;
                let mut watch = |r: &FrameRecord| {
                    if r.sample.t >= t0 + len && back.is_none() && r.measurement.y.is_some() {
                        back = Some(r.sample.t - (t0 + len));
                    }
                    Ok(())
                };
                let mut c = model.controller;
                let res =
                    sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut watch, None).unwrap();
                let back = back.unwrap_or(f64::INFINITY);
                let (a, b) = (res.true_residual().rms, twin);
                let what = format!("tilt {tilt:?}, k1 {k1}, ψ = {psi:.2}, {len} s: re-acquired after {back:.3} s");
                assert!(back <= 1.0, "{what}");
                assert!(a <= 1.25 * b || a < 1.0, "{what}: residual {a:.3} vs the twin's {b:.3}");
                if *len > 3.0 {
                    assert_eq!(res.health().status, HealthStatus::Degraded, "{what}: {:?}", res.health());
                }
                worst_reacq = worst_reacq.max(back);
                n += 1;
            }
        }
    }
    eprintln!("{n} runs: re-acquired at most {worst_reacq:.3} s after the disc's return");
}

/// A ruined run says so: `run` prints the health warning, `--strict` exits 3 (0 for a healthy
/// run), and a sweep does not count a failed run a success.
#[test]
fn a_ruined_run_says_so_and_strict_exits_nonzero() {
    let dir = common::fresh_dir("beyond", "strict");
    let exe = env!("CARGO_BIN_EXE_smc-servo");
    let go = |extra: &[&str], name: &str| {
        let mut args = vec!["run", "--measurement", "ideal", "--strict", "--force", "--out"];
        let out = dir.join(name);
        let out_s = out.to_string_lossy().to_string();
        args.push(&out_s);
        args.extend_from_slice(extra);
        Command::new(exe).args(&args).output().unwrap()
    };
    let ok = go(&[], "paper");
    assert_eq!(ok.status.code(), Some(0), "{}", String::from_utf8_lossy(&ok.stderr));
    let bad = go(&["--set", "camera.mirror=true"], "mirrored");
    let text = String::from_utf8_lossy(&bad.stdout);
    assert_eq!(bad.status.code(), Some(3), "{text}");
    assert!(text.contains("warning: health failed") && text.contains("never settled"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("mirrored/summary.json")).unwrap()).unwrap();
    assert_eq!(json["health"]["status"], "failed");
    assert_eq!(json["monitor"]["settled"], false);
    // A sweep: the mirrored runs fail, whatever their error.
    let plan = dir.join("plan.toml");
    std::fs::write(
        &plan,
        "scenario = \"paper\"\nmeasurement = \"ideal\"\nduration = 40.0\nsuccess_px = 1000.0\n[axes]\n\"camera.mirror\" = [false, true]\n",
    )
    .unwrap();
    let s = Command::new(exe)
        .args(["sweep", &plan.to_string_lossy(), "--out", &dir.join("sweep").to_string_lossy(), "--force"])
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let results = std::fs::read_to_string(dir.join("sweep/results.csv")).unwrap();
    let mut rows = csv::Reader::from_reader(results.as_bytes());
    let head = rows.headers().unwrap().clone();
    let col = |n: &str| head.iter().position(|h| h == n).unwrap();
    let rows: Vec<csv::StringRecord> = rows.records().map(Result::unwrap).collect();
    assert_eq!((&rows[0][col("health")], &rows[0][col("success")]), ("ok", "1"));
    assert_eq!((&rows[1][col("health")], &rows[1][col("success")]), ("failed", "0"));
}

/// The light dims to 0.15–0.4 of itself for 3 s and comes back, at two angles: the tracker's
/// threshold follows the dim scene ([`Tracker::threshold`]: at a fixed τ = 40 the disc's red
/// falls under it below a third of the light, 45–90 frames lost before) and the light's return
/// is taken as such (0.35–0.4 lost 106 frames before): at most 3 frames lost, none measured off
/// the disc, the residual within 1.25× the fault-free twin's. Darker (0.05, 0.1) no τ can
/// separate the disc's red from the noise: the frames are lost, and say why (too dark), and the
/// light's return gives the target back.
///
/// [`Tracker::threshold`]: smc_servo::vision::tracker::Tracker::threshold
#[test]
fn a_dim_scene_is_tracked_and_a_dark_one_says_it_is_too_dark() {
    let gpu = common::gpu_or_skip!();
    for psi in [1.0, -2.0] {
        let twin = run(&paper_at(psi, &["duration=20".into()]), MeasurementKind::Rendered, Some(&gpu));
        for gain in [0.05, 0.1, 0.15, 0.2, 0.3, 0.4] {
            let sets =
                vec![format!("faults=[{{kind=\"illumination\",t0=10.0,t1=13.0,gain={gain}}}]"), "duration=20".into()];
            let res = run(&paper_at(psi, &sets), MeasurementKind::Rendered, Some(&gpu));
            let what = format!("ψ = {psi}, gain {gain}");
            let dark =
                res.lost_reasons.iter().find(|(r, _)| *r == smc_servo::vision::tracker::TOO_DARK).map_or(0, |r| r.1);
            assert_eq!(res.identity_errors, 0, "{what}");
            assert_eq!(res.lost_at_end, 0, "{what}");
            if gain <= 0.1 {
                assert!(
                    dark >= 85 && res.lost_frames <= 92,
                    "{what}: {} lost, {:?}",
                    res.lost_frames,
                    res.lost_reasons
                );
            } else {
                assert!(res.lost_frames <= 3, "{what}: {} lost, {:?}", res.lost_frames, res.lost_reasons);
                let (a, b) = (res.true_residual().rms, twin.true_residual().rms);
                assert!(a <= 1.25 * b || a < 1.0, "{what}: residual {a:.3} vs the twin's {b:.3}");
            }
        }
    }
}

/// The fault-free twin of a rendered run, and where its disc truly is at a time (the first
/// sample at or after it): to place a look-alike on the disc's path.
fn twin_and_its_path(
    sc: &Scenario,
    gpu: &smc_servo::vision::gpu::Gpu,
) -> (RunResult, impl Fn(f64) -> [f64; 2] + use<>) {
    let Assembled { model, mut sensor, .. } =
        runner::assemble(sc, MeasurementKind::Rendered, Some(gpu), RunOptions::default()).unwrap();
    let mut truth: Vec<(f64, [f64; 2])> = Vec::new();
    let mut keep = |r: &FrameRecord| {
        truth.push((r.sample.t, [r.sample.truth.y[0], r.sample.truth.y[1]]));
        Ok(())
    };
    let mut c = model.controller;
    let twin = sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut keep, None).unwrap();
    (twin, move |t0: f64| truth.iter().find(|(t, _)| *t >= t0).unwrap().1)
}

/// A look-alike that appears exactly where the disc vanishes (the disc hidden for 2 s) at
/// several times, angles and controllers: the image alone cannot tell it from the disc (same
/// place, no jump). The servo's dead reckoning says the disc moved on, so the tracker does not
/// take what stayed behind (`Tracker::expect`): no frame is measured on the look-alike. Without
/// reckoning (`loss.reckon = false`) it is taken, but it stands still while the commands
/// should move it, so the servo doubts it (`ServoStep::unanswered`) and the tracker takes back
/// only a candidate that moves: at most a few frames on it. Either way no switch is added to
/// the fault-free twin's and the residual stays within 1.25× the twin's (or under 1 px).
#[test]
fn a_look_alike_where_the_disc_vanished_is_doubted_and_dropped() {
    let gpu = common::gpu_or_skip!();
    let mut doubted = 0;
    for (i, psi) in [-2.36, -0.6, 0.9, 2.6].into_iter().enumerate() {
        for kind in ["smc", "smc-refined"] {
            let ctrl = format!("controller.kind=\"{kind}\"");
            let (twin, at_time) = twin_and_its_path(&paper_at(psi, std::slice::from_ref(&ctrl)), &gpu);
            for t0 in [12.0 + i as f64, 15.0, 21.5] {
                let at = at_time(t0);
                let faults = format!(
                    "faults=[{{kind=\"occlusion\",t0={t0},t1={t1}}}, {{kind=\"distractor\",t0={t0},t1={t1},image_px=[{x},{y}],radius=13.0}}]",
                    t1 = t0 + 2.0,
                    x = at[0],
                    y = at[1]
                );
                for reckon in [true, false] {
                    if !reckon && i % 2 == 1 {
                        continue;
                    }
                    let sets = [ctrl.clone(), faults.clone(), format!("loss.reckon={reckon}")];
                    let res = run(&paper_at(psi, &sets), MeasurementKind::Rendered, Some(&gpu));
                    let what = format!("ψ = {psi}, {kind}, vanished at {t0} s, reckon {reckon}");
                    assert_eq!(res.switches.len(), twin.switches.len(), "{what}: {:?}", res.switches);
                    let most = if reckon { 0 } else { 15 };
                    assert!(res.identity_errors <= most, "{what}: {} frames on the look-alike", res.identity_errors);
                    let (a, b) = (res.true_residual().rms, twin.true_residual().rms);
                    assert!(a <= 1.25 * b || a < 1.0, "{what}: residual {a:.3} vs the twin's {b:.3}");
                    if !reckon {
                        doubted += !res.doubts.is_empty() as u32;
                    }
                }
            }
        }
    }
    // Without reckoning the look-alike is taken for the disc (and then doubted) in some of these
    // runs, not all.
    assert!(doubted > 0, "never doubted: the test no longer exercises the check");
    eprintln!("{doubted} of 12 runs without reckoning doubted the look-alike");
}

/// A look-alike of the disc's own size that appears 15–60 px from where the disc vanishes,
/// in any direction, while the disc is hidden for 1.5–3.5 s, at the camera angles, lenses and
/// controllers below: with the camera fixed (the default without ψ events) it is never
/// measured — a candidate away from where the dead reckoning expects the target is watched
/// while the loop coasts and taken only once it moves with the arm, whole — so no frame is
/// more than 5 px off, no switch is added to the fault-free twin's, and the disc is back
/// within 1 s of its return. With `tracker.camera_fixed = false` (a camera that may turn, whose
/// jumped disc is taken at once) some of these runs take the look-alike: asserted, so the
/// cases are ones that tell the two apart. (A held-out study of 72 runs, radii 11–15 px,
/// offsets 0–60 px, losses 1–4 s, half through lenses: 48 with frames > 5 px off and 26 with
/// extra switches before, 0 and 0 after.)
#[test]
fn a_look_alike_beside_where_the_disc_vanished_is_not_taken_with_the_camera_fixed() {
    let gpu = common::gpu_or_skip!();
    let cases = [
        (-2.6, "smc", None, 20.0, 0.4, 1.5),
        (-1.3, "smc-refined", Some(("[0.3, -0.15]", -0.2)), 35.0, 2.1, 2.5),
        (0.2, "kalman", None, 50.0, 4.0, 3.5),
        (1.4, "smc", Some(("[-0.35, 0.25]", 0.15)), 60.0, 5.5, 2.0),
        (2.7, "smc-refined", None, 15.0, 3.0, 3.0),
    ];
    let mut taken_when_turning = 0;
    for (psi, kind, lens, off, dir, len) in cases {
        let mut base = vec![format!("controller.kind=\"{kind}\"")];
        if let Some((tilt, k1)) = lens {
            base.extend([
                "camera.model=\"pinhole\"".to_string(),
                format!("camera.tilt={tilt}"),
                format!("camera.distortion=[{k1}, 0, 0, 0, 0]"),
            ]);
        }
        let (twin, at_time) = twin_and_its_path(&paper_at(psi, &base), &gpu);
        let t0 = 13.0 + psi.abs();
        let p = at_time(t0);
        let faults = format!(
            "faults=[{{kind=\"occlusion\",t0={t0},t1={t1}}}, {{kind=\"distractor\",t0={t0},t1={t1},image_px=[{x},{y}],radius=14.2}}]",
            t1 = t0 + len,
            x = p[0] + off * f64::cos(dir),
            y = p[1] + off * f64::sin(dir)
        );
        let what = format!("ψ = {psi}, {kind}, lens {lens:?}, {off} px away, {len} s");
        for fixed in [true, false] {
            let mut sets = base.clone();
            sets.extend([faults.clone(), format!("tracker.camera_fixed={fixed}")]);
            let sc = paper_at(psi, &sets);
            let Assembled { model, mut sensor, .. } =
                runner::assemble(&sc, MeasurementKind::Rendered, Some(&gpu), RunOptions::default()).unwrap();
            let (mut off5, mut back) = (0u64, None::<f64>);
            let mut watch = |r: &FrameRecord| {
                if r.measurement.distance_to_truth(&r.sample.truth.y).is_some_and(|d| d > 5.0) {
                    off5 += 1;
                }
                if r.sample.t >= t0 + len && back.is_none() && r.measurement.y.is_some() {
                    back = Some(r.sample.t - (t0 + len));
                }
                Ok(())
            };
            let mut c = model.controller;
            let res = sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut watch, None).unwrap();
            if !fixed {
                taken_when_turning += (off5 > 0) as u32;
                continue;
            }
            assert_eq!(off5, 0, "{what}: {off5} frames more than 5 px off");
            assert_eq!(res.switches.len(), twin.switches.len(), "{what}: {:?}", res.switches);
            assert!(back.is_some_and(|b| b <= 1.0), "{what}: back after {back:?} s");
            let (a, b) = (res.true_residual().rms, twin.true_residual().rms);
            assert!(a <= 1.25 * b || a < 1.0, "{what}: residual {a:.3} vs the twin's {b:.3}");
        }
    }
    assert!(taken_when_turning > 0, "with a camera that may turn no look-alike was taken: the cases prove nothing");
}

/// A look-alike of the disc's size sitting on its path for good (from 10 s, placed where the
/// fault-free twin's disc is at 13 s, so it is met on every lap): the disc is lost while they
/// merge, and the servo coasts through by dead reckoning (`loss.reckon`), so the disc comes
/// out on the reference. No extra switch, no frame on the look-alike, the residual within
/// 1.25× the twin's (or under 1 px) — where coasting on the mean of the recent commands
/// (`loss.reckon = false`) leaves each pass's error in the last 10 s.
#[test]
fn a_look_alike_on_the_path_for_good_is_coasted_through() {
    let gpu = common::gpu_or_skip!();
    let mut worst_off: f64 = 0.0;
    for (i, psi) in [-2.9, -1.1, 0.4, 2.2].into_iter().enumerate() {
        let kind = ["smc", "smc-refined", "kalman"][i % 3];
        let ctrl = format!("controller.kind=\"{kind}\"");
        let (twin, at_time) = twin_and_its_path(&paper_at(psi, std::slice::from_ref(&ctrl)), &gpu);
        let at = at_time(13.0);
        let faults = format!(
            "faults=[{{kind=\"distractor\",t0=10.0,t1=1000.0,image_px=[{x},{y}],radius=13.0}}]",
            x = at[0],
            y = at[1]
        );
        for reckon in [true, false] {
            if !reckon && i > 0 {
                continue;
            }
            let sets = [ctrl.clone(), faults.clone(), format!("loss.reckon={reckon}")];
            let res = run(&paper_at(psi, &sets), MeasurementKind::Rendered, Some(&gpu));
            let what = format!("ψ = {psi}, {kind}, reckon {reckon}");
            let (a, b) = (res.true_residual().rms, twin.true_residual().rms);
            assert!(
                res.lost_frames >= 60,
                "{what}: {} lost frames: the disc should merge on every lap",
                res.lost_frames
            );
            if reckon {
                assert_eq!(res.switches.len(), twin.switches.len(), "{what}: {:?}", res.switches);
                assert!(res.identity_errors <= 2, "{what}: {} frames on the look-alike", res.identity_errors);
                assert!(a <= 1.25 * b || a < 1.0, "{what}: residual {a:.3} vs the twin's {b:.3}");
            } else {
                worst_off = worst_off.max(a / b.max(0.01));
            }
        }
    }
    // The case the reckoning is for: without it the pass through the look-alike shows.
    assert!(worst_off > 1.25, "without dead reckoning the residual stayed within {worst_off:.2}× the twin's");
}

/// A blurred exposure moves the disc's image behind the disc (about −v·T_e/2): that is the
/// truth of what the camera saw, so a run that tracks the disc through 20–60 ms of blur, at
/// any ψ and with the camera turning, has no identity errors and its health does not say a
/// look-alike was taken (judged against the sample-time centre, 30 ms gave 159 such frames
/// and 50 ms 1 103 in a 40 s run).
#[test]
fn a_blurred_disc_is_not_taken_for_a_look_alike() {
    let gpu = common::gpu_or_skip!();
    for (psi, exposure) in [(-2.0, 0.02), (0.4, 0.05), (2.5, 0.06)] {
        let sets = [format!("faults=[{{kind=\"blur\",t0=0.0,exposure={exposure}}}]"), "duration=15.0".into()];
        let res = run(&paper_at(psi, &sets), MeasurementKind::Rendered, Some(&gpu));
        let what = format!("ψ = {psi}, exposure {exposure} s");
        assert_eq!(res.identity_errors, 0, "{what}");
        assert!(res.lost_frames <= 2, "{what}: {} lost", res.lost_frames);
        assert!(!res.health().reasons.iter().any(|r| r.contains("look-alike")), "{what}: {:?}", res.health());
    }
    // With the paper's ψ step after the second switch too.
    let sc = scenario::builtin("paper")
        .unwrap()
        .with_overrides(&["faults=[{kind=\"blur\",t0=0.0,exposure=0.05}]".into(), "duration=25.0".into()])
        .unwrap();
    let res = run(&sc, MeasurementKind::Rendered, Some(&gpu));
    assert_eq!(res.identity_errors, 0, "paper with 50 ms blur");
}
