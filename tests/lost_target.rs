//! Issue 22's acceptance grid at a size CI affords (the full grid is
//! `plans/lost-target-grid.toml`): a lost or look-alike target costs frames, never the run.
//! Angles and seeds here are other than the plan's, so the behaviour, not a tuned case, is
//! tested.

mod common;

use std::collections::HashMap;

use smc_servo::gpu::BackendChoice;
use smc_servo::sweep::{self, Plan, SweepRequest};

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
    if common::gpu_for("a_lost_or_look_alike_target_costs_frames_never_the_run", BackendChoice::Auto).is_none() {
        return;
    }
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
