//! Bring your own plant: a plant in the paper's normal form (1)–(2) written here, the bounds
//! (A2)–(A3) its author knows, and the paper's controller closing the loop on y alone.
//!
//! The plant: l = 2, η ∈ ℝ (a stable scalar filter of |y|²), K_p a reflection-and-scale the
//! controller does not know:
//!   η̇ = −3 η + |y|²,   ẏ = K_p u + (0.5 η, 0.2 y₁ y₂),   K_p = [0 1.5; 2 0].
//! Bounds: |η(t)| ≤ η̄(t) + |η(0)| e^{−3t} with η̄̇ = −3 η̄ + |y|² (A2); |φ₁| ≤ 0.5 |η| + 0.2 |y|²
//! (A3); |K_p⁻¹| = 1/1.5 ≤ c = 1 (A1). The set below has the four signed permutations; the
//! controller does not know that S₁ = [0 1; 1 0] is the one (K_p S₁ = diag(1.5, 2), so −K_p S₁
//! is Hurwitz) and has to find it.
//!
//! `cargo run --release --example custom_plant`

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use smc_servo::control::{
    Bounds, Modulation, MonitoringFunction, PreCompensators, ReferenceModel, ReferenceSignal, SmcMonitor,
    UnitVectorControl,
};
use smc_servo::plant::NormalForm;
use smc_servo::sim::{self, FrameRecord, IdealSensor, Timing};

fn main() -> Result<(), smc_servo::Error> {
    let plant = NormalForm {
        kp: DMatrix::from_row_slice(2, 2, &[0.0, 1.5, 2.0, 0.0]),
        eta0: DVector::from_element(1, 1.0),
        y0: DVector::from_row_slice(&[0.3, -0.2]),
        phi0: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, _t| {
            DVector::from_element(1, -3.0 * eta[0] + y.norm_squared())
        }),
        phi1: Arc::new(|eta: &DVector<f64>, y: &DVector<f64>, _t| {
            DVector::from_row_slice(&[0.5 * eta[0], 0.2 * y[0] * y[1]])
        }),
    };
    let bounds = Bounds {
        lambda_o: 3.0,
        phi_o: Box::new(|y, _t| y.norm_squared()),
        alpha1: Box::new(|s| 0.5 * s),
        phi1_bound: Box::new(|y, _t| 0.2 * y.norm_squared()),
    };
    let m = |a: f64, b: f64, c: f64, d: f64| DMatrix::from_row_slice(2, 2, &[a, b, c, d]);
    let set = PreCompensators::new(vec![
        m(1.0, 0.0, 0.0, 1.0),
        m(0.0, 1.0, 1.0, 0.0),
        m(-1.0, 0.0, 0.0, -1.0),
        m(0.0, -1.0, -1.0, 0.0),
    ])
    .map_err(smc_servo::Error::input)?;
    let reference =
        ReferenceModel::new(DVector::from_element(2, 1.0), ReferenceSignal::Sine { amplitude: 0.5, omega: 0.8 });
    let mut controller = SmcMonitor::new(
        reference,
        Modulation { c: 1.0, c_d: 3.0, delta: 0.2 },
        UnitVectorControl { epsilon: 0.0 },
        set,
        MonitoringFunction::new(0.5, 0.4, 0.1, 1.0, 1.0),
        0,
    )
    .with_bounds(Arc::new(bounds));
    let timing = Timing {
        fps: 1000.0,
        latency: 0.0,
        inner_step: 0.0005,
        duration: 20.0,
        jitter: None,
        frame_jitter: None,
        loss: Default::default(),
    };
    let mut sensor = IdealSensor::new(0.0, 1); // y exactly, no noise
    let mut last = None;
    let mut keep = |r: &FrameRecord| {
        last = Some((r.sample.t, r.sample.truth.eta_norm, r.control.eta_bar));
        Ok(())
    };
    let res = sim::run(&timing, &plant, &mut controller, &mut sensor, &mut keep, None)?;
    for s in &res.switches {
        println!("t = {:6.3} s: S{} → S{}", s.t, s.from, s.to);
    }
    let rms = res.residual().rms;
    if let Some((t, eta, bar)) = last {
        println!("t = {t:.1} s: |η| = {eta:.4}, norm observer η̄ = {bar:.4}");
    }
    println!("final S{}, RMS |e| over the last 10 s: {rms:.4}", res.final_q);
    Ok(())
}
