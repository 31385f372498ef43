//! The paper's experiment through the library API, with ideal measurement (no GPU needed):
//! build the scenario, the controller and the loop, run it, read the switches and residual.
//!
//! `cargo run --release --example paper_ideal`

use smc_servo::scenario;
use smc_servo::sim::{self, FrameRecord, IdealSensor};

fn main() -> Result<(), smc_servo::Error> {
    let sc = scenario::builtin("paper")?;
    let model = sc.model()?; // the scenario as the core's plain types
    let mut controller = model.controller;
    let mut sensor = IdealSensor::new(model.measurement_sigma, model.seed);
    // Watch every frame: (16) says |e| never exceeds the monitoring function.
    let mut worst_margin = f64::INFINITY;
    let mut watch = |r: &FrameRecord| {
        worst_margin = worst_margin.min(r.control.phi_m.unwrap_or(f64::INFINITY) - r.control.e_norm);
        Ok(())
    };
    let res = sim::run(&model.timing, model.plant.as_plant(), &mut controller, &mut sensor, &mut watch, None)?;
    for s in &res.switches {
        println!("t = {:6.3} s: S{} → S{}", s.t, s.from, s.to);
    }
    let r = res.residual();
    println!(
        "{} frames, final S{}, residual rms {:.3} px (max {:.3}), min(φ_m − |e|) = {worst_margin:.3} px",
        res.frames, res.final_q, r.rms, r.max
    );
    Ok(())
}
