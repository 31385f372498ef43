//! `cargo bench`: speed of the pipeline stages. Speed goals live here and in
//! `smc-servo bench`, never in timed tests.

use criterion::{Criterion, criterion_group, criterion_main};
use smc_servo::scenario;
use smc_servo::sim::{self, FrameRecord, IdealSensor};

/// The ideal-measurement loop of the `paper` scenario (60 s simulated, 1801 frames).
fn ideal_loop(c: &mut Criterion) {
    let mut sc = scenario::builtin("paper").expect("paper");
    sc.duration = 60.0;
    let frames = sc.timing().frames();
    let mut g = c.benchmark_group("ideal_loop");
    g.throughput(criterion::Throughput::Elements(frames));
    g.bench_function("paper_60s", |b| {
        b.iter(|| {
            let model = sc.model().expect("model");
            let mut ctl = model.controller;
            let mut sensor = IdealSensor::new(model.measurement_sigma, model.seed);
            let mut sink = |_: &FrameRecord| Ok(());
            sim::run(&model.timing, model.plant.as_plant(), &mut ctl, &mut sensor, &mut sink, None).expect("run")
        })
    });
    g.finish();
}

/// Renderer figures (skipped with a line on stderr when there is no GPU adapter).
fn render(c: &mut Criterion) {
    use smc_servo::vision::gpu::{BackendChoice, Gpu};
    use smc_servo::vision::render::Renderer;
    use smc_servo::vision::scene::FrameSpec;
    let Ok(gpu) = Gpu::open(BackendChoice::resolve(None).unwrap_or(BackendChoice::Auto)) else {
        eprintln!("render benchmarks skipped: no GPU adapter");
        return;
    };
    let sc = scenario::builtin("paper").expect("paper");
    let cam = sc.camera();
    let mut r = Renderer::new(&gpu, cam.size[0], cam.size[1]).expect("renderer");
    let mut spec = FrameSpec::new(&sc.arm(), sc.theta0(), cam.projection(sc.camera.psi.initial));
    let mut g = c.benchmark_group(format!("render/{}", gpu.report.backend));
    g.bench_function("render_frame", |b| {
        b.iter(|| {
            spec.frame += 1;
            r.render(&gpu, &spec, None).unwrap();
            gpu.wait().unwrap()
        })
    });
    g.bench_function("render_readback", |b| {
        b.iter(|| {
            spec.frame += 1;
            r.render(&gpu, &spec, None).unwrap();
            r.read_full(&gpu).unwrap()
        })
    });
    g.bench_function("bare_roundtrip", |b| b.iter(|| r.bare_roundtrip(&gpu).unwrap()));
    g.finish();

    // Tracker: a noisy frame, the window on the disc.
    use smc_servo::vision::tracker::{GpuMoments, Tracker, TrackerConfig, moments_cpu};
    spec.noise_sigma = 8.0;
    r.render(&gpu, &spec, None).unwrap();
    let frame = r.read_full(&gpu).unwrap();
    let cfg = TrackerConfig::default();
    let t = spec.disc_px();
    let rect = Tracker::new(cfg, cam.size[0], cam.size[1]).unwrap().window_at(t[0], t[1]);
    let window = r.read_rect(&gpu, rect).unwrap();
    let mut gm = GpuMoments::new(&gpu, r.texture()).unwrap();
    let mut g = c.benchmark_group(format!("tracker/{}", gpu.report.backend));
    g.bench_function("cpu_window", |b| b.iter(|| moments_cpu(&window, (rect.x, rect.y), rect, cfg.threshold)));
    g.bench_function("gpu_window", |b| b.iter(|| gm.moments(&gpu, rect, cfg.threshold).unwrap()));
    g.bench_function("cpu_readback", |b| {
        b.iter(|| {
            let w = r.read_rect(&gpu, rect).unwrap();
            moments_cpu(&w, (rect.x, rect.y), rect, cfg.threshold)
        })
    });
    g.bench_function("acquire_full_frame", |b| {
        b.iter(|| Tracker::new(cfg, cam.size[0], cam.size[1]).unwrap().acquire(&frame))
    });
    // A rig's tracker step on a window in memory (the disc stands still: the same window).
    let mut stateful = Tracker::new(cfg, cam.size[0], cam.size[1]).unwrap();
    stateful.start_at(t[0], t[1]);
    g.bench_function("update_window", |b| b.iter(|| stateful.update_window(&window, (rect.x, rect.y)).unwrap()));
    g.finish();
}

/// A rig's `Servo::step` (the paper's smc with its lost-target policy) over the measurements of
/// the paper's ideal run, replayed (one iteration = the 1 201 steps of the 40 s run).
fn servo(c: &mut Criterion) {
    let sc = scenario::builtin("paper").expect("paper");
    let model = sc.model().expect("model");
    let mut ys: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut keep = |r: &FrameRecord| {
        ys.push((r.sample.t, r.measurement.y.as_ref().map_or(vec![], |y| y.as_slice().to_vec())));
        Ok(())
    };
    let (mut ctl, mut sensor) = (model.controller, IdealSensor::new(model.measurement_sigma, model.seed));
    sim::run(&model.timing, model.plant.as_plant(), &mut ctl, &mut sensor, &mut keep, None).expect("run");
    let mut g = c.benchmark_group("servo");
    g.throughput(criterion::Throughput::Elements(ys.len() as u64));
    g.bench_function("step_paper_40s", |b| {
        b.iter(|| {
            let m = sc.model().expect("model");
            let mut servo = smc_servo::servo::Servo::new(m.controller, m.timing.loss, m.timing.period());
            for (t, y) in &ys {
                std::hint::black_box(servo.step(*t, Some(y)).expect("step"));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, ideal_loop, servo, render);
criterion_main!(benches);
