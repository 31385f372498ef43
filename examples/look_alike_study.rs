//! The look-alike study of `docs/guide/faults.md`: rendered `paper-fixed` runs (40 s, the
//! camera fixed at ψ) against a red look-alike of the disc, each beside its fault-free twin.
//!
//! Per family, 8 ψ (one drawn in each eighth of the circle) × 3 seeds × smc, smc-refined and
//! kalman = 72 runs; half of the (ψ, seed) draws through a pinhole camera with tilts to
//! ±0.45 rad and k₁ in [−0.3, 0.2]. The families:
//! - `vanish`: the disc hidden for 1–4 s from 9–24 s, a look-alike (radius 11–15 px) appearing
//!   0–60 px from where it vanished, for as long;
//! - `stays`: a look-alike 0–10 px off the disc's path (where the twin is 3 s after it
//!   appears) from 9–24 s, for good;
//! - `dim`: the scene at 0.4–0.7 of its light with a 20–50 ms exposure throughout (the twin
//!   too), a look-alike crossing the disc's path at 20–60 px/s for 6 s.
//!
//! Each run that has frames measured more than 5 px off the disc, more switches than its twin,
//! or is ruined (last-10-s true RMS > 5 px and > 1.25× the twin's) is printed with its
//! settings, ψ in full (to rerun it: `smc-servo run --scenario paper-fixed --set ...` with
//! each of them); then the
//! family's counts, and how many runs had a true RMS > 5 px with health ok (a ruined run that
//! says nothing).
//!
//! `cargo run --release --example look_alike_study -- FAMILY [--draws N] [--radius LO,HI]`
//! (`--draws` another set of draws, `--radius` the look-alikes' radius range in px; the
//! guide's held-out figures are `--draws 0`, and `--radius 9,11` for look-alikes of the
//! disc's own size). About 2–4 minutes a family on two cores with lavapipe.

use smc_servo::app::runner::{self, Assembled, MeasurementKind, RunOptions};
use smc_servo::scenario::Scenario;
use smc_servo::sim::{self, FrameRecord, HealthStatus};
use smc_servo::vision::gpu::{BackendChoice, Gpu};

#[path = "study/mod.rs"]
mod study;
use study::{Draws, scenario_at};

/// A run's result, its frames measured more than 5 px off the disc, the worst, and the true
/// centroid at each frame.
struct Outcome {
    result: sim::RunResult,
    off: u64,
    worst: f64,
    path: Vec<(f64, [f64; 2])>,
}

fn run(sc: &Scenario, gpu: &Gpu) -> Result<Outcome, smc_servo::Error> {
    let Assembled { model, mut sensor, .. } =
        runner::assemble(sc, MeasurementKind::Rendered, Some(gpu), RunOptions::default())?;
    let (mut off, mut worst, mut path) = (0u64, 0.0f64, Vec::new());
    let mut observe = |r: &FrameRecord| {
        let t = &r.sample.truth.y;
        path.push((r.sample.t, [t[0], t[1]]));
        if let Some(d) = r.measurement.distance_to_truth(t) {
            off += (d > 5.0) as u64;
            worst = worst.max(d);
        }
        Ok(())
    };
    let mut controller = model.controller;
    let result = sim::run(&model.timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut observe, None)?;
    Ok(Outcome { result, off, worst, path })
}

/// The family's fault list for one draw, placed on the twin's path.
fn faults(family: &str, twin: &Outcome, d: &Draw) -> String {
    // The twin's true centroid at time t (its last, past the end).
    let at = |t: f64| twin.path.iter().find(|(s, _)| *s >= t).or(twin.path.last()).map_or([320.0, 240.0], |p| p.1);
    let (c, s) = (d.angle.cos(), d.angle.sin());
    match family {
        "vanish" => {
            let p = at(d.t0);
            format!(
                "faults=[{{kind=\"occlusion\",t0={:.3},t1={:.3}}}, {{kind=\"distractor\",t0={:.3},t1={:.3},image_px=[{:.2},{:.2}],radius={:.2}}}]",
                d.t0,
                d.t0 + d.length,
                d.t0,
                d.t0 + d.length,
                p[0] + d.offset * c,
                p[1] + d.offset * s,
                d.radius
            )
        }
        "stays" => {
            let p = at(d.t0 + 3.0);
            format!(
                "faults=[{{kind=\"distractor\",t0={:.3},t1=1000.0,image_px=[{:.2},{:.2}],radius={:.2}}}]",
                d.t0,
                p[0] + d.offset / 6.0 * c,
                p[1] + d.offset / 6.0 * s,
                d.radius
            )
        }
        _ => {
            let p = at(d.t0 + 3.0);
            format!(
                "faults=[{}, {{kind=\"distractor\",t0={:.3},t1={:.3},image_px=[{:.2},{:.2}],radius={:.2},velocity=[{:.2},{:.2}]}}]",
                dim_light(d),
                d.t0,
                d.t0 + 6.0,
                p[0] - 3.0 * d.speed * c,
                p[1] - 3.0 * d.speed * s,
                d.radius,
                d.speed * c,
                d.speed * s
            )
        }
    }
}

/// The `dim` family's light and exposure (its twin's too).
fn dim_light(d: &Draw) -> String {
    format!(
        "{{kind=\"illumination\",t0=0.0,t1=1000.0,gain={:.3}}}, {{kind=\"blur\",t0=0.0,exposure={:.3}}}",
        d.gain, d.exposure
    )
}

/// One (ψ, seed) draw, shared by the three controllers.
struct Draw {
    t0: f64,
    length: f64,
    offset: f64,
    angle: f64,
    radius: f64,
    gain: f64,
    exposure: f64,
    speed: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let family = args.first().cloned().unwrap_or_default();
    if !["vanish", "stays", "dim"].contains(&family.as_str()) {
        return Err("usage: look_alike_study vanish|stays|dim [--draws N] [--radius LO,HI]".into());
    }
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1));
    let draws: u64 = value("--draws").map_or(Ok(0), |v| v.parse()).map_err(|_| "--draws: not a whole number")?;
    let radius: Option<(f64, f64)> = match value("--radius") {
        None => None,
        Some(v) => {
            let bad = || format!("--radius: {v:?} is not LO,HI in px (0 < LO <= HI)");
            let (lo, hi) = v.split_once(',').ok_or_else(bad)?;
            let (lo, hi): (f64, f64) = (lo.trim().parse().map_err(|_| bad())?, hi.trim().parse().map_err(|_| bad())?);
            if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
                return Err(bad().into());
            }
            Some((lo, hi))
        }
    };
    let gpu = Gpu::open(BackendChoice::Auto)?;
    let stream = match family.as_str() {
        "vanish" => 11,
        "stays" => 22,
        _ => 33,
    };
    let mut rng = Draws(draws * 1000 + stream);
    let (mut n, mut with_off, mut with_switches, mut ruined, mut silent) = (0, 0, 0, 0, 0);
    for k in 0..8 {
        for seed in 0..3 {
            let psi = -std::f64::consts::PI + (k as f64 + rng.between(0.1, 0.9)) * std::f64::consts::PI / 4.0;
            let mut camera = vec![format!("seed={}", 100 + seed)];
            if rng.uniform() < 0.5 {
                camera.push("camera.model=\"pinhole\"".into());
                camera.push(format!("camera.tilt=[{:.3}, {:.3}]", rng.between(-0.45, 0.45), rng.between(-0.45, 0.45)));
                camera.push(format!("camera.distortion=[{:.3}, 0, 0, 0, 0]", rng.between(-0.3, 0.2)));
            }
            // (6.283, not τ: the draws of the guide's figures.)
            #[allow(clippy::approx_constant)]
            let (t0, length, offset, angle, r) = (
                rng.between(9.0, 24.0),
                rng.between(1.0, 4.0),
                rng.between(0.0, 60.0),
                rng.between(0.0, 6.283),
                rng.between(11.0, 15.0),
            );
            // (Mapped onto the range asked for, so that the other draws stay as they are.)
            let radius = radius.map_or(r, |(lo, hi)| lo + (hi - lo) * (r - 11.0) / 4.0);
            let (gain, exposure, speed) = (rng.between(0.4, 0.7), rng.between(0.02, 0.05), rng.between(20.0, 60.0));
            let d = Draw { t0, length, offset, angle, radius, gain, exposure, speed };
            for kind in ["smc", "smc-refined", "kalman"] {
                let mut base = camera.clone();
                base.push(format!("controller.kind=\"{kind}\""));
                let mut twin_sets = base.clone();
                if family == "dim" {
                    twin_sets.push(format!("faults=[{}]", dim_light(&d)));
                }
                let twin = run(&scenario_at(psi, &twin_sets)?, &gpu)?;
                let mut sets = base;
                sets.push(faults(&family, &twin, &d));
                let o = run(&scenario_at(psi, &sets)?, &gpu)?;
                let (a, b) = (o.result.true_residual().rms, twin.result.true_residual().rms);
                let extra = o.result.switches.len() as i64 - twin.result.switches.len() as i64;
                let health = o.result.health();
                let is_ruined = a > 5.0 && a > 1.25 * b;
                n += 1;
                with_off += (o.off > 0) as u32;
                with_switches += (extra > 0) as u32;
                ruined += is_ruined as u32;
                silent += (a > 5.0 && health.status == HealthStatus::Ok) as u32;
                if o.off > 0 || extra > 0 || is_ruined {
                    println!(
                        "{family} ψ={psi:.2} seed {seed} {kind}: {} frames > 5 px off (worst {:.1}), {extra} extra switches, true RMS {a:.2} (twin {b:.2}), {} lost, health {:?} | camera.psi.events=[] camera.psi.initial={psi} {}",
                        o.off,
                        o.worst,
                        o.result.lost_frames,
                        health.status,
                        sets.join(" ")
                    );
                }
            }
        }
    }
    println!(
        "{family}: {n} runs; with frames > 5 px off: {with_off}; with extra switches: {with_switches}; ruined: {ruined}; > 5 px with health ok: {silent}"
    );
    Ok(())
}
