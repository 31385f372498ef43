//! Issue 22's acceptance grid at a size CI affords (the full grid is
//! `plans/lost-target-grid.toml`): a lost or look-alike target costs frames, never the run.
//! Angles and seeds here are other than the plan's, so the behaviour, not a tuned case, is
//! tested.

use crate::common;

use std::collections::HashMap;

use smc_servo::app::sweep::{self, Plan, SweepRequest};

const PLAN: &str = r#"
scenario = "paper-fixed"
measurement = "rendered"
duration = 40.0
seeds = [3, 4]
success_px = 5.0
[set]
"camera.psi.events" = []
[axes]
"faults" = [
  [],
  [{ kind = "occlusion", t0 = 15.0, t1 = 15.3 }],
  [{ kind = "occlusion", t0 = 15.0, t1 = 17.0 }],
  [{ kind = "drop", t0 = 15.0, t1 = 16.0 }],
  [{ kind = "distractor", t0 = 15.0, t1 = 18.0, image_px = [401.4, 262.4], radius = 10.0 }],
  [{ kind = "distractor", t0 = 15.0, t1 = 18.0, image_px = [343.8, 272.6], radius = 13.0, velocity = [60.0, 0.0] }],
  [{ kind = "occlusion", t0 = 15.0, t1 = 16.0, fraction = 0.5 },
   { kind = "distractor", t0 = 15.0, t1 = 17.0, image_px = [250.0, 300.0], radius = 13.0 }],
  [{ kind = "distractor", t0 = 0.0, t1 = 40.0, image_px = [420.0, 160.0], radius = 13.0 }],
]
"camera.psi.initial" = { from = -2.945243112740431, to = 2.945243112740431, steps = 6 }
"controller.kind" = ["smc", "smc-refined", "kalman", "broyden"]
"#;

/// Every faulted run against the fault-free run of the same angle, seed and controller: no
/// extra switch (the same count and the same final S_q: the sequence is cyclic), the
/// last-10-s true-error RMS within 1.25× (or under 1 px), at most 2 tracked frames more than
/// 1 px off the disc, no failed run.
#[test]
fn a_lost_or_look_alike_target_costs_frames_never_the_run() {
    common::gpu_or_skip!();
    let dir = common::fresh_dir("lost_target", "grid");
    let plan = Plan::parse("lost-target.toml", PLAN).unwrap();
    let req = SweepRequest { out: Some(dir.clone()), force: true, ..SweepRequest::new(plan) };
    let out = sweep::run(&req, None, &mut |_| {}).unwrap();
    assert_eq!(out.failed, 0);
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let head = reader.headers().unwrap().clone();
    let col = |k: &str| head.iter().position(|h| h == k).unwrap();
    let rows: Vec<csv::StringRecord> = reader.records().map(|r| r.unwrap()).collect();
    let key = |r: &csv::StringRecord| {
        (r[col("camera.psi.initial")].to_string(), r[col("seed")].to_string(), r[col("controller.kind")].to_string())
    };
    let base: HashMap<_, _> = rows.iter().filter(|r| &r[col("faults")] == "[]").map(|r| (key(r), r)).collect();
    let num = |r: &csv::StringRecord, k: &str| r[col(k)].parse::<f64>().unwrap();
    let mut failures = Vec::new();
    let mut faulted = 0;
    for r in rows.iter().filter(|r| &r[col("faults")] != "[]") {
        faulted += 1;
        let b = base[&key(r)];
        let (rms, rms0) = (num(r, "true_rms"), num(b, "true_rms"));
        let why = [
            (num(r, "switches") > num(b, "switches") || r[col("final_q")] != b[col("final_q")])
                .then_some("extra switch"),
            (rms > 1.25 * rms0 && rms >= 1.0).then_some("true-error RMS"),
            (num(r, "identity_errors") > 2.0).then_some("identity errors"),
            (!r[col("error")].is_empty()).then_some("error"),
        ];
        for w in why.into_iter().flatten() {
            failures.push(format!("{:?} {}: {w} (rms {rms:.3} vs {rms0:.3})", key(r), &r[col("faults")]));
        }
    }
    assert_eq!(faulted, 6 * 2 * 4 * 7);
    assert!(failures.is_empty(), "{} of {faulted} runs:\n{}", failures.len(), failures.join("\n"));
}

/// A target hidden for the whole run is never measured: the run has no true error (NaN in
/// `results.csv`, null in `summary.json`, a warning on the terminal), and a sweep counts it a
/// failure — never a perfect 0 px success — while its neighbours' quantiles stay finite. The
/// same for every controller (their reference never starts).
#[test]
fn a_target_never_seen_is_a_failure_not_a_perfect_run() {
    common::gpu_or_skip!();
    let dir = common::fresh_dir("lost_target", "never_seen");
    let plan = Plan::parse(
        "never-seen.toml",
        r#"
scenario = "paper-fixed"
measurement = "rendered"
duration = 12.0
seeds = 1
success_px = 5.0
[set]
"camera.psi.events" = []
[axes]
"faults" = [[], [{ kind = "occlusion", t0 = 0.0, t1 = 100.0 }]]
"controller.kind" = ["smc-refined", "kalman"]
"#,
    )
    .unwrap();
    let req = SweepRequest { out: Some(dir.clone()), force: true, ..SweepRequest::new(plan) };
    let out = sweep::run(&req, None, &mut |_| {}).unwrap();
    assert_eq!((out.succeeded, out.failed), (2, 0), "{out:?}");
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let head = reader.headers().unwrap().clone();
    let col = |k: &str| head.iter().position(|h| h == k).unwrap();
    for r in reader.records().map(|r| r.unwrap()) {
        let hidden = &r[col("faults")] != "[]";
        let rms: f64 = r[col("true_rms")].parse().unwrap();
        assert_eq!(rms.is_nan(), hidden, "{r:?}");
        assert_eq!(&r[col("success")], if hidden { "0" } else { "1" }, "{r:?}");
    }
    let summary = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
    assert!(!summary.to_lowercase().contains("nan"), "{summary}");

    // `run` says so, and writes null rather than 0.
    let run_dir = common::fresh_dir("lost_target", "never_seen_run");
    let o = common::smc_servo()
        .args(["run", "--scenario", "paper-fixed", "--force", "--out", run_dir.to_str().unwrap()])
        .args(["--set", "duration=6.0", "--set", "faults=[{ kind = \"occlusion\", t0 = 0.0, t1 = 100.0 }]"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("the target was never measured"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    assert!(s["true_error"]["rms_last_10s"].is_null(), "{}", s["true_error"]);
}
