//! `cargo bench`: speed of the pipeline stages. Speed goals live here and in
//! `smc-servo bench`, never in timed tests.

use criterion::{Criterion, criterion_group, criterion_main};
use smc_servo::scenario;
use smc_servo::sim::{self, FrameRecord, IdealSensor, LoopConfig};

/// The ideal-measurement loop of the `paper` scenario (60 s simulated, 1801 frames).
fn ideal_loop(c: &mut Criterion) {
    let mut sc = scenario::builtin("paper").expect("paper");
    sc.duration = 60.0;
    let cfg = LoopConfig::from_scenario(&sc);
    let frames = cfg.frames();
    let mut g = c.benchmark_group("ideal_loop");
    g.throughput(criterion::Throughput::Elements(frames));
    g.bench_function("paper_60s", |b| {
        b.iter(|| {
            let mut ctl = sc.controller();
            let mut sensor = IdealSensor::new(sc.noise.measurement_px, sc.seed);
            let mut sink = |_: &FrameRecord| Ok(());
            sim::run(&cfg, &mut ctl, &mut sensor, &mut sink, None).expect("run")
        })
    });
    g.finish();
}

criterion_group!(benches, ideal_loop);
criterion_main!(benches);
