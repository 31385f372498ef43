//! The arm's joint servos and limits (`[arm.servo]`, `arm.joint_limits`), read back from what
//! `smc-servo run` writes: the first-order lag's time constant fitted from `log.csv`, the
//! acceleration limit, joints that stop at their limits (and a run that says it was blocked),
//! and the paper's controllers through a lag, rendered.

use crate::common;

use std::path::Path;

use smc_servo::scenario;

/// `smc-servo run` with `sets`, ideal measurement, into a fresh directory; its log's rows as
/// (column → value) maps and its summary.
fn run(name: &str, sets: &[&str]) -> (Vec<std::collections::HashMap<String, String>>, serde_json::Value) {
    let dir = common::fresh_dir("servo", name);
    let mut c = common::smc_servo();
    c.args(["run", "--measurement", "ideal", "--out", dir.to_str().unwrap()]);
    for s in sets {
        c.args(["--set", s]);
    }
    let o = c.output().expect("spawn smc-servo");
    assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
    (
        rows(&dir.join("log.csv")),
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap(),
    )
}

fn rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    let h = r.headers().unwrap().clone();
    r.records().map(|rec| h.iter().map(String::from).zip(rec.unwrap().iter().map(String::from)).collect()).collect()
}

fn num(row: &std::collections::HashMap<String, String>, k: &str) -> f64 {
    let v: f64 = row[k].parse().unwrap_or_else(|_| panic!("column {k}: {:?}", row[k]));
    assert!(v.is_finite(), "column {k}: {v}");
    v
}

/// The sample period, s (over the whole log: a row's t has 6 decimals).
fn period(rows: &[std::collections::HashMap<String, String>]) -> f64 {
    (num(&rows[rows.len() - 1], "t") - num(&rows[0], "t")) / (rows.len() - 1) as f64
}

/// The discrete pole of ω[k+1] − c[k] = a (ω[k] − c[k]) (the command held over a period, its
/// latency 0) by least squares over both joints, and the τ it means: −T / ln a.
fn fitted_tau(rows: &[std::collections::HashMap<String, String>]) -> f64 {
    let period = period(rows);
    let (mut n, mut d) = (0.0, 0.0);
    for (a, b) in rows.iter().zip(&rows[1..]) {
        for j in ["1", "2"] {
            let c = num(a, &format!("qdot_cmd{j}"));
            let (w0, w1) = (num(a, &format!("qdot{j}")), num(b, &format!("qdot{j}")));
            n += (w1 - c) * (w0 - c);
            d += (w0 - c) * (w0 - c);
        }
    }
    -period / (n / d).ln()
}

#[test]
fn the_first_order_lag_is_read_back_from_the_log() {
    for (tau, fps) in [(0.08, 30.0), (0.03, 30.0), (0.15, 30.0), (0.08, 60.0)] {
        let (rows, summary) = run(
            &format!("tau{tau}-{fps}"),
            &[
                "arm.servo.kind=\"first-order\"",
                &format!("arm.servo.tau={tau}"),
                "timing.latency=0.0",
                &format!("timing.fps={fps}"),
            ],
        );
        assert!(rows[0].contains_key("qdot1") && rows[0].contains_key("qdot_cmd2"));
        let fit = fitted_tau(&rows);
        assert!((fit - tau).abs() < 0.05 * tau, "τ {tau} s at {fps} fps: fitted {fit} s");
        assert_eq!(summary["joints"]["at_limit_frames"], 0);
    }
}

#[test]
fn the_acceleration_limit_is_never_exceeded_in_the_log() {
    for limit in [1.0, 4.0] {
        let (rows, summary) = run(
            &format!("accel{limit}"),
            &["arm.servo.kind=\"first-order\"", "arm.servo.tau=0.02", &format!("arm.servo.accel_limit={limit}")],
        );
        let period = period(&rows);
        let mut worst: f64 = 0.0;
        for (a, b) in rows.iter().zip(&rows[1..]) {
            for j in ["qdot1", "qdot2"] {
                worst = worst.max((num(b, j) - num(a, j)).abs() / period);
            }
        }
        // (The log's 6 decimals: ±0.5e-6 rad/s a value.)
        assert!(worst <= limit + 1.01e-6 / period, "limit {limit} rad/s²: logged {worst}");
        // Not a vacuous bound: the limit did hold the joints back.
        let held = summary["joints"]["accel_limited_frames"].as_u64().unwrap();
        assert!(held > 0 && worst > 0.5 * limit, "limit {limit}: held {held} frames, worst {worst}");
    }
}

#[test]
fn joints_stop_at_their_limits_and_a_blocked_run_says_so() {
    // Limits the paper's circle needs to pass (blocked), with both servos; then limits it never
    // reaches (not blocked).
    for (lim, servo, blocked) in [
        ("[[0.45, 0.7], [2.0, 2.3]]", "ideal", true),
        ("[[0.5, 0.65], [1.9, 2.25]]", "first-order", true),
        ("[[-1.0, 2.0], [0.5, 3.0]]", "ideal", false),
    ] {
        let mut sets = vec![format!("arm.joint_limits={lim}"), format!("arm.servo.kind=\"{servo}\"")];
        if servo == "first-order" {
            sets.push("arm.servo.tau=0.05".into());
        }
        let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
        let (rows, summary) = run(&format!("limits-{servo}-{blocked}"), &sets);
        let limits: [[f64; 2]; 2] = serde_json::from_str(lim).unwrap();
        for r in &rows {
            for (i, k) in ["theta1", "theta2"].iter().enumerate() {
                let th = num(r, k);
                assert!(th >= limits[i][0] - 1e-9 && th <= limits[i][1] + 1e-9, "{k} = {th} outside {:?}", limits[i]);
            }
            for k in ["y1", "y2", "u1", "u2", "qdot1", "qdot2"] {
                num(r, k);
            }
        }
        let j = &summary["joints"];
        assert_eq!(j["blocked"], blocked, "{lim} {servo}: {j}");
        assert_eq!(j["at_limit_frames"].as_u64().unwrap() > 0, blocked, "{lim} {servo}: {j}");
    }
}

#[test]
fn the_dynamic_servo_runs_the_loop_and_its_torque_limit_holds_it_back() {
    for (limit, held) in [("[10.0, 4.0]", false), ("[0.05, 0.02]", true)] {
        let (rows, summary) = run(
            &format!("dynamic-{held}"),
            &[
                "arm.servo.kind=\"dynamic\"",
                &format!("arm.servo.torque_limit={limit}"),
                "controller.kind=\"smc-refined\"",
            ],
        );
        for r in &rows {
            for k in ["theta1", "theta2", "qdot1", "qdot2", "qdot_cmd1", "qdot_cmd2"] {
                num(r, k);
            }
        }
        let n = summary["joints"]["accel_limited_frames"].as_u64().unwrap();
        assert_eq!(n > 0, held, "torque limit {limit}: {n} frames held back");
        let rms = summary["true_error"]["rms_last_10s"].as_f64().unwrap();
        if !held {
            assert!(rms < 1.0, "a strong arm: true-error RMS {rms} px");
        }
    }
}

#[test]
fn the_paper_arm_has_no_joint_columns() {
    let (rows, summary) = run("ideal", &[]);
    assert!(!rows[0].contains_key("qdot1"), "the kinematic arm's log has no joint columns");
    assert!(summary.get("joints").is_none());
}

#[test]
fn bad_servo_settings_are_refused_at_their_key() {
    let err = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        scenario::load("paper", &sets).unwrap_err().to_string()
    };
    // (τ defaults to 0.05 s, so `kind` alone is a valid first step.)
    let sc = scenario::load("paper", &["arm.servo.kind=\"first-order\"".to_string()]).unwrap();
    assert_eq!(sc.joints().servo, smc_servo::plant::JointServo::FirstOrder { tau: 0.05, accel_limit: None });
    assert!(err(&["arm.servo.kind=\"first-order\"", "arm.servo.tau=-0.1"]).contains("arm.servo.tau"));
    assert!(err(&["arm.servo.tau=0.1"]).contains("arm.servo.kind"));
    assert!(
        err(&["arm.servo.kind=\"first-order\"", "arm.servo.tau=0.1", "arm.servo.accel_limit=0"])
            .contains("accel_limit")
    );
    assert!(err(&["arm.servo.kind=\"second-order\""]).contains("arm.servo.kind"));
    assert!(
        err(&["arm.servo.kind=\"first-order\"", "arm.servo.tau=0.1", "arm.servo.kp=[1.0, 1.0]"]).contains("dynamic")
    );
    assert!(err(&["arm.servo.kind=\"dynamic\"", "arm.servo.tau=0.1"]).contains("first-order"));
    assert!(
        err(&["arm.servo.kind=\"dynamic\"", "arm.servo.torque_limit=[1.0, 0.0]"]).contains("arm.servo.torque_limit[1]")
    );
    assert!(err(&["arm.servo.kind=\"dynamic\"", "arm.servo.masses=[1.0, -2.0]"]).contains("arm.servo.masses[1]"));
    assert!(err(&["arm.servo.kind=\"dynamic\"", "arm.servo.friction=[inf, 0.0]"]).contains("arm.servo.friction[0]"));
    assert!(err(&["arm.joint_limits=[[1.0, 0.5], [0.0, 3.0]]"]).contains("arm.joint_limits[0]"));
    assert!(err(&["arm.joint_limits=[[0.0, 1.0], [0.0, 2.0]]"]).contains("arm.theta0[1]"));
    assert!(err(&["arm.joint_limits=[[0.0, nan], [0.0, 3.0]]"]).contains("arm.joint_limits[0]"));
}

/// The acceptance case: smc and smc-refined converge through a 60 ms first-order lag, rendered
/// (true error < 5 px over the last 10 s), on more than one seed.
#[test]
fn smc_and_smc_refined_converge_through_a_60_ms_lag_rendered() {
    let gpu = common::gpu_or_skip!();
    for (controller, seed) in [("smc", 1), ("smc-refined", 1), ("smc", 3), ("smc-refined", 4)] {
        let sc = scenario::load(
            "paper",
            &[
                format!("controller.kind=\"{controller}\""),
                format!("seed={seed}"),
                "arm.servo.kind=\"first-order\"".into(),
                "arm.servo.tau=0.06".into(),
            ],
        )
        .unwrap();
        let cfg =
            smc_servo::run::sensor::RenderedConfig::from_scenario(&sc, &gpu, smc_servo::run::sensor::FullFrames::Never);
        let (log, r, _) = common::rendered_log(&gpu, &sc, &cfg, true);
        assert!(log.lines().next().is_some_and(|l| l.split(',').count() == 28), "the joint columns are logged");
        let rms = r.true_residual().rms;
        assert!(rms < 5.0, "{controller} seed {seed}: true-error RMS {rms} px through a 60 ms lag");
    }
}
