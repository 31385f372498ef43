//! The long-loss study of `docs/guide/faults.md`: rendered `paper-fixed` runs (40 s, the camera
//! fixed at ψ) through a pinhole camera, the disc wholly hidden once, each beside its
//! fault-free twin.
//!
//! 8 ψ (one drawn in each eighth of the circle) × 3 draws × smc, smc-refined and kalman = 72
//! runs. Each draw: a lens (tilts to ±0.52 rad, 30°, about each axis; k₁ in [−0.3, 0.2]), a seed,
//! the occlusion's start in 9–20 s and its length — a third each in 1–3 s (coasting carries the
//! loop), 3–6.5 s (a loss past coasting) and 6.5–10 s.
//!
//! A run fails if the disc is not measured again within 1 s of its return, or its last-10-s
//! true RMS is more than 1.25× the twin's and 1 px or more; each failure is printed with its
//! settings (to rerun it: `smc-servo run --scenario paper-fixed --set ...` with each of them),
//! then the count and the latest re-acquisition.
//!
//! `cargo run --release --example occlusion_study [-- --draws N]` (`--draws` another set of
//! draws). About 2–4 minutes on two cores with lavapipe.

use smc_servo::app::runner::{self, Assembled, MeasurementKind, RunOptions};
use smc_servo::scenario::Scenario;
use smc_servo::sim::{self, FrameRecord, RunResult};
use smc_servo::vision::gpu::{BackendChoice, Gpu};

#[path = "study/mod.rs"]
mod study;
use study::{Draws, scenario_at};

/// A run's result and the first time at or after `back` with a measurement.
fn run(sc: &Scenario, gpu: &Gpu, back: f64) -> Result<(RunResult, Option<f64>), smc_servo::Error> {
    let Assembled { model, mut sensor, .. } =
        runner::assemble(sc, MeasurementKind::Rendered, Some(gpu), RunOptions::default())?;
    let mut seen: Option<f64> = None;
    let mut observe = |r: &FrameRecord| {
        if seen.is_none() && r.sample.t >= back - 1e-9 && r.measurement.y.is_some() {
            seen = Some(r.sample.t);
        }
        Ok(())
    };
    let mut controller = model.controller;
    let result = sim::run(&model.timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut observe, None)?;
    Ok((result, seen))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let draws: u64 = match args.as_slice() {
        [] => 0,
        [flag, v] if flag == "--draws" => v.parse().map_err(|_| "--draws: not a whole number")?,
        _ => return Err("usage: occlusion_study [--draws N]".into()),
    };
    let gpu = Gpu::open(BackendChoice::Auto)?;
    let mut rng = Draws(draws * 1000 + 44);
    let (mut n, mut failed, mut latest) = (0, 0, 0.0f64);
    for k in 0..8 {
        for j in 0..3 {
            let psi = -std::f64::consts::PI + (k as f64 + rng.between(0.1, 0.9)) * std::f64::consts::PI / 4.0;
            let lens = vec![
                format!("seed={}", 100 + 3 * k + j),
                "camera.model=\"pinhole\"".to_string(),
                format!("camera.tilt=[{:.3}, {:.3}]", rng.between(-0.52, 0.52), rng.between(-0.52, 0.52)),
                format!("camera.distortion=[{:.3}, 0, 0, 0, 0]", rng.between(-0.3, 0.2)),
            ];
            let t0 = rng.between(9.0, 20.0);
            let length = match (k + j) % 3 {
                0 => rng.between(1.0, 3.0),
                1 => rng.between(3.0, 6.5),
                _ => rng.between(6.5, 10.0),
            };
            let occlusion = format!("faults=[{{kind=\"occlusion\",t0={t0:.3},t1={:.3}}}]", t0 + length);
            let back = (t0 * 1000.0).round() / 1000.0 + (length * 1000.0).round() / 1000.0;
            for kind in ["smc", "smc-refined", "kalman"] {
                let mut base = lens.clone();
                base.push(format!("controller.kind=\"{kind}\""));
                let (twin, _) = run(&scenario_at(psi, &base)?, &gpu, f64::INFINITY)?;
                let mut sets = base;
                sets.push(occlusion.clone());
                let (o, seen) = run(&scenario_at(psi, &sets)?, &gpu, back)?;
                let after = seen.map_or(f64::INFINITY, |t| t - back);
                let (a, b) = (o.true_residual().rms, twin.true_residual().rms);
                let ok = after <= 1.0 && (a <= 1.25 * b || a < 1.0);
                n += 1;
                failed += !ok as u32;
                latest = latest.max(after);
                if !ok {
                    println!(
                        "ψ={psi:.2} {kind}, {length:.2} s: re-acquired {after:.3} s after the return, true RMS {a:.2} (twin {b:.2}), {} lost, health {:?} | camera.psi.events=[] camera.psi.initial={psi} {}",
                        o.lost_frames,
                        o.health().status,
                        sets.join(" ")
                    );
                }
            }
        }
    }
    println!("occlusion: {n} runs; failed: {failed}; latest re-acquisition {latest:.3} s after the disc's return");
    Ok(())
}
