//! Faults in the loop: the scenario's `[[faults]]`, what the tracker and the controller do
//! under them, and that a run's results do not depend on how it is driven.

use crate::common;

use smc_servo::app::commands::{self, RunRequest};
use smc_servo::run::sensor::{FullFrames, RenderedConfig, Tracking};
use smc_servo::scenario;
use smc_servo::vision::gpu::BackendChoice;

#[test]
fn faults_parse_and_bad_keys_are_named() {
    let sc = scenario::from_toml(
        "t.toml",
        "name = \"t\"\n[[faults]]\nkind = \"occlusion\"\nt0 = 1.0\nt1 = 2.0\nfraction = 0.5\n\
         [[faults]]\nkind = \"drop\"\nprobability = 0.1\n",
    )
    .unwrap();
    assert_eq!(sc.faults.len(), 2);
    for (text, key) in [
        ("[[faults]]\nkind = \"occlusion\"\nt0 = 2.0\nt1 = 1.0\n", "faults[0].t1"),
        ("[[faults]]\nkind = \"drop\"\nprobability = 1.5\n", "faults[0].probability"),
        ("[[faults]]\nkind = \"distractor\"\nt0 = 0.0\nt1 = 1.0\nimage_px = [1.0, 2.0]\nradus = 3.0\n", "radus"),
        ("[[faults]]\nkind = \"smoke\"\nt0 = 0.0\n", "smoke"),
        ("[[faults]]\nkind = \"illumination\"\nt0 = 0.0\nt1 = 1.0\ngain = nan\n", "faults[0].gain"),
    ] {
        let e = scenario::from_toml("t.toml", &format!("name = \"t\"\n{text}")).unwrap_err().to_string();
        assert!(e.contains(key) && !e.contains('\n'), "{key}: {e}");
    }
    let e = scenario::load("siso-unknown-sign", &["faults=[{kind=\"drop\"}]".into()]).unwrap_err().to_string();
    assert!(e.contains("faults"), "{e}");
}

#[test]
fn faults_with_the_ideal_measurement_are_refused() {
    let mut req = RunRequest::new(scenario::builtin("faults").unwrap()).unwrap();
    req.measurement = smc_servo::app::runner::MeasurementKind::Ideal;
    let dir = common::fresh_dir("faults", "ideal");
    req.out = Some(dir.clone());
    let e = commands::run(&req, None, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("faults") && e.contains("rendered"), "{e}");
    assert!(!dir.join("log.csv").exists(), "nothing written");
}

/// The built-in `faults` run (rendered, the default GPU): no switch during an occlusion and
/// u = 0 on every frame without a measurement; a measurement again within 2 frames of each
/// occlusion's end; the distractor never moves a centroid off the disc by more than 1 px (nor
/// does anything else: every measured frame is within 0.2 px of the truth); |e| < φ_m at every
/// measured sample; the dropped frames
/// are logged as such; and the run ends with the residual of the run without faults, within
/// 20 %.
#[test]
fn the_paper_controller_survives_the_faults_scenario() {
    common::gpu_or_skip!();
    let run = |name: &str| {
        let mut req = RunRequest::new(scenario::builtin(name).unwrap()).unwrap();
        let dir = common::fresh_dir("faults", name);
        req.out = Some(dir.clone());
        req.force = true;
        let out = commands::run(&req, None, &mut |_| {}).unwrap();
        let log = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        (serde_json::to_value(&out.summary).unwrap(), log)
    };
    let (clean, _) = run("paper");
    let (s, log) = run("faults");
    // (16) at every measured sample, through losses and drops (measured: 0.988).
    let ratio = s["max_e_over_phi"].as_f64().unwrap();
    assert!(ratio < 1.0, "|e|/φ_m reached {ratio}");
    let mut lines = log.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |k: &str| head.iter().position(|h| *h == k).unwrap();
    let (t, y1, y2, u1, u2, st, cx, cy) =
        (col("t"), col("y1"), col("y2"), col("u1"), col("u2"), col("track_status"), col("cx_true"), col("cy_true"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let f = |r: &Vec<&str>, i: usize| r[i].parse::<f64>().unwrap();
    let (mut unmeasured, mut dropped, mut distractor_frames, mut coasting) = (0, 0, 0, 0);
    let mut prev: Option<&Vec<&str>> = None;
    for r in &rows {
        if r[y1].is_empty() {
            unmeasured += 1;
            dropped += (r[st] == "dropped") as u32;
            // The loss policy: u = 0 at a loss's first sample, then a coasting command or 0.
            // Dead reckoning turns it with the reference (1 rad/s: 2° a frame) and a pull, so
            // it changes smoothly from frame to frame (measured: ≤ 1.2° and 3 %).
            let u = (f(r, u1), f(r, u2));
            match prev.filter(|p| p[y1].is_empty()) {
                None => assert!(u == (0.0, 0.0), "u ≠ 0 at the first lost sample, t = {}", r[t]),
                Some(p) => {
                    let before = (f(p, u1), f(p, u2));
                    if u != (0.0, 0.0) && before != (0.0, 0.0) {
                        let turn = (u.1.atan2(u.0) - before.1.atan2(before.0) + std::f64::consts::PI)
                            .rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        let (n, nb) = (u.0.hypot(u.1), before.0.hypot(before.1));
                        assert!(
                            turn.abs() <= 3f64.to_radians() && (n / nb - 1.0).abs() <= 0.05,
                            "coasting jumped at t = {}: {before:?} → {u:?}",
                            r[t]
                        );
                    }
                    coasting += (u != (0.0, 0.0)) as u32;
                }
            }
        } else {
            let e = (f(r, y1) - f(r, cx)).hypot(f(r, y2) - f(r, cy));
            if (26.0..30.0).contains(&f(r, t)) {
                distractor_frames += 1;
                assert!(e <= 1.0, "the distractor pulled the centroid {e:.2} px off the disc at t = {}", r[t]);
            }
            assert!(e <= 0.2, "a centroid {e:.2} px off the disc at t = {} ({})", r[t], r[st]);
        }
        prev = Some(r);
    }
    assert!(coasting > 10 && s["coast_frames"].as_u64().unwrap() == coasting as u64, "{coasting} coasting frames");
    assert!(unmeasured > 30 && dropped > 10 && distractor_frames > 60, "{unmeasured} {dropped} {distractor_frames}");
    assert_eq!(s["dropped_frames"].as_u64().unwrap(), dropped as u64);
    let faults = s["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 5);
    for fault in faults {
        assert_eq!((&fault["extra_switches"], &fault["identity_errors"]), (&0.into(), &0.into()), "{fault}");
        if fault["kind"] == "occlusion" {
            assert_eq!(fault["switches"], 0, "{fault}");
            assert!(fault["recovery_frames"].as_u64().unwrap() <= 2, "{fault}");
        }
    }
    assert!(faults[0]["lost_frames"].as_u64().unwrap() >= 14, "a full occlusion hides the disc: {}", faults[0]);
    let rms = |s: &serde_json::Value| s["true_error"]["rms_last_10s"].as_f64().unwrap();
    assert!(rms(&s) <= 1.2 * rms(&clean), "residual {:.3} px against {:.3} px without faults", rms(&s), rms(&clean));
    // The losses cost no switch: the controller resumes after each (before the loss policy,
    // the half occlusion's second cost a whole cycle of 4 switches).
    let (n, n0) = (s["switches"].as_array().unwrap().len(), clean["switches"].as_array().unwrap().len());
    assert_eq!(n, n0, "{n} switches against {n0} without faults");
    assert!(s["resumes"].as_array().unwrap().len() >= 2, "{}", s["resumes"]);
}

/// With faults (drawn, blurred, dropped, commands late by a random amount), a run's log is the same
/// bytes alone, with and without the look-ahead, and in lock step in a batch; on both drivers.
#[test]
fn faulty_runs_log_the_same_bytes_however_driven() {
    use smc_servo::run::lockstep::Batcher;
    let sc = scenario::from_toml(
        "t.toml",
        "name = \"t\"\nduration = 5.0\n[camera.psi]\nevents = []\n\
         [[faults]]\nkind = \"occlusion\"\nt0 = 2.0\nt1 = 2.4\n\
         [[faults]]\nkind = \"drop\"\nt0 = 2.5\nt1 = 3.5\nprobability = 0.3\n\
         [[faults]]\nkind = \"distractor\"\nt0 = 3.0\nt1 = 4.0\nimage_px = [300.0, 250.0]\nvelocity = [40.0, 10.0]\n\
         [[faults]]\nkind = \"illumination\"\nt0 = 4.0\nt1 = 5.0\ngain = 0.5\noffset = 20.0\nramp = 0.2\n\
         [[faults]]\nkind = \"latency-jitter\"\nt0 = 1.0\nsigma = 0.02\n\
         [[faults]]\nkind = \"blur\"\nt0 = 1.0\nt1 = 2.0\nexposure = 0.1\n\
         [[faults]]\nkind = \"frame-jitter\"\nt0 = 0.5\nsigma = 0.008\n",
    )
    .unwrap();
    for backend in [BackendChoice::Vulkan, BackendChoice::Gl] {
        let Some(gpu) = common::gpu_for(common::test_name!(), backend) else { continue };
        let cfg = RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never);
        let alone = |ahead: bool| common::rendered_log(&gpu, &sc, &cfg, ahead).0;
        let want = alone(false);
        assert!(want.contains(",dropped,") && want.contains(",lost,"), "{backend:?}: the faults should show");
        assert!(alone(true) == want, "{backend:?}: the look-ahead changed a faulty run's log");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let mut models: Vec<_> = (0..3).map(|_| (sc.model().unwrap(), Tracking::new(cfg.clone()).unwrap())).collect();
        let (mut lanes, logs): (Vec<_>, Vec<_>) =
            models.iter_mut().map(|(m, t)| common::logged_lane(m, t.clone())).unzip();
        Batcher::new(&gpu, 3).unwrap().run(&mut lanes, &pool).unwrap();
        for (k, log) in logs.iter().enumerate() {
            assert!(
                common::log_csv(&log.lock().unwrap()) == want,
                "{backend:?}: place {k} of a batch logs other bytes"
            );
        }
    }
}

/// The CPU tracker with a second red thing in its window: a separate blob leaves the disc's
/// own centroid, exactly; a blob merged with the disc, or the disc half hidden, is lost.
#[test]
fn the_window_tracker_takes_the_disc_and_not_what_touches_it() {
    use image::{Rgba, RgbaImage};
    use smc_servo::vision::tracker::{Tracker, TrackerConfig};
    let paint = |img: &mut RgbaImage, cx: f64, cy: f64, r: f64| {
        for y in 0..img.height() {
            for x in 0..img.width() {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    img.put_pixel(x, y, Rgba([220, 30, 30, 255]));
                }
            }
        }
    };
    let frame = |extra: &[(f64, f64, f64)], hide_left_of: Option<f64>| {
        let mut img = RgbaImage::from_pixel(320, 240, Rgba([90, 90, 90, 255]));
        paint(&mut img, 160.0, 120.0, 14.0);
        for &(x, y, r) in extra {
            paint(&mut img, x, y, r);
        }
        if let Some(x0) = hide_left_of {
            for y in 0..240 {
                for x in 0..(x0 as u32) {
                    img.put_pixel(x, y, Rgba([128, 128, 128, 255]));
                }
            }
        }
        img
    };
    let mut t = Tracker::new(TrackerConfig { min_mass: 100, ..TrackerConfig::default() }, 320, 240).unwrap();
    let first = t.update(&frame(&[], None)).unwrap();
    assert_eq!(first.centroid, Some((160.0, 120.0)));
    assert!(t.update(&frame(&[], None)).unwrap().centroid.is_some());
    // Separate, inside the window: the disc's centroid, exactly.
    let two = t.update(&frame(&[(190.0, 140.0, 6.0)], None)).unwrap();
    assert_eq!(two.centroid, Some((160.0, 120.0)), "{:?}", two.reason);
    // Merged with the disc: lost (the mass bounds alone would take it, 4 px off).
    let merged = t.update(&frame(&[(172.0, 120.0, 8.0)], None)).unwrap();
    assert!(merged.centroid.is_none(), "a merged blob was taken: {:?}", merged.centroid);
    // Half hidden: lost; whole again (the tracker re-acquires): found.
    let mut t2 = Tracker::new(TrackerConfig { min_mass: 100, ..TrackerConfig::default() }, 320, 240).unwrap();
    t2.update(&frame(&[], None)).unwrap();
    t2.update(&frame(&[], None)).unwrap();
    assert!(t2.update(&frame(&[], Some(160.0))).unwrap().centroid.is_none());
    assert_eq!(t2.update(&frame(&[], None)).unwrap().centroid, Some((160.0, 120.0)));
}

/// The target leaving the view (a reference far outside the image), the arm started at its
/// singularity (θ₂ ≈ 0, stretched) and a tight joint-speed limit: the runs end normally, lose
/// the target or saturate as they must, and no NaN or infinity reaches the log or the summary.
#[test]
fn leaving_the_view_and_the_singularity_are_survived() {
    common::gpu_or_skip!();
    let cases: [(&str, &[&str]); 3] = [
        ("leaves the view", &["reference.radius=600", "duration=20"]),
        ("singular start", &["arm.theta0=[0.3, 0.0]", "duration=10"]),
        ("joint-speed limit", &["arm.max_joint_speed=0.05", "duration=10"]),
    ];
    for (name, o) in cases {
        let sc = scenario::load("aligned", &o.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
        let mut req = RunRequest::new(sc).unwrap();
        let dir = common::fresh_dir("faults", &name.replace(' ', "-"));
        req.out = Some(dir.clone());
        req.force = true;
        let out = commands::run(&req, None, &mut |_| {}).unwrap();
        let s = serde_json::to_value(&out.summary).unwrap();
        let log = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        let text = format!("{log}{s}").to_lowercase();
        assert!(!text.contains("nan") && !text.contains("inf"), "{name}: a NaN or infinity in the outputs");
        assert_eq!(log.lines().count() as u64 - 1, s["frames"].as_u64().unwrap());
        let (lost, damped, saturated) = (
            s["lost_frames"].as_u64().unwrap(),
            s["damped_frames"].as_u64().unwrap(),
            s["saturated_frames"].as_u64().unwrap(),
        );
        match name {
            "leaves the view" => {
                assert!(lost > 100, "{name}: the disc left the frame but only {lost} frames were lost")
            }
            "singular start" => assert!(damped > 0, "{name}: damped least squares never used"),
            _ => assert!(saturated > 100, "{name}: only {saturated} saturated frames"),
        }
    }
}

/// Latency jitter (ideal measurement): the run differs from the plain one, is the same bytes
/// when repeated, and with σ = 0 is the plain run; the paper's controller still settles.
#[test]
fn latency_jitter_delays_commands_reproducibly() {
    let run = |o: &[&str]| {
        let sc = scenario::load("paper-fixed", &o.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
        let mut req = RunRequest::new(sc).unwrap();
        req.measurement = smc_servo::app::runner::MeasurementKind::Ideal;
        let dir = common::fresh_dir("faults", &format!("jitter-{}", o.len()));
        req.out = Some(dir.clone());
        req.force = true;
        let out = commands::run(&req, None, &mut |_| {}).unwrap();
        (std::fs::read_to_string(dir.join("log.csv")).unwrap(), serde_json::to_value(&out.summary).unwrap())
    };
    let (plain, _) = run(&[]);
    let j = ["faults=[{kind=\"latency-jitter\", sigma=0.03}]"];
    let (a, s) = run(&j);
    let (b, _) = run(&j);
    assert!(a == b, "the same jitter twice gave two logs");
    assert!(a != plain, "a jitter of 30 ms changed nothing");
    let (zero, _) = run(&["faults=[{kind=\"latency-jitter\", sigma=0.0}]", "seed=1"]);
    assert!(zero == plain, "σ = 0 must be the plain run");
    let rms = s["true_error"]["rms_last_10s"].as_f64().unwrap();
    assert!(rms < 5.0, "with 30 ms of jitter the residual is {rms} px");
}
