//! Measurements behind `smc-servo bench` (and `cargo bench`): each figure is the median of
//! repeated timings taken in the same process, so ratios between them are meaningful.

use std::time::Instant;

use serde_json::{Map, Value, json};

use crate::Error;
use crate::scenario::Scenario;
use crate::vision::gpu::Gpu;
use crate::vision::render::Renderer;
use crate::vision::scene::FrameSpec;
use crate::vision::tracker::{GpuMoments, Tracker, TrackerConfig, moments_cpu};

/// The median of `v` (the upper one of an even count), for the figures' repetitions.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median wall time of `f` in µs over `iters` runs, after `iters / 10 + 1` warm-up runs.
pub fn median_us(iters: usize, mut f: impl FnMut() -> Result<(), Error>) -> Result<f64, Error> {
    for _ in 0..iters / 10 + 1 {
        f()?;
    }
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e6);
    }
    Ok(median(t))
}

/// Medians of `a` and `b` timed in alternating blocks of `block` calls (the first of each block
/// not counted: it may pay for the other's leftovers), `rounds` rounds, so that the machine's
/// drift — other load, clocks — falls on both alike: for a ratio of the two.
pub fn paired_medians_us(
    rounds: usize,
    block: usize,
    mut a: impl FnMut() -> Result<(), Error>,
    mut b: impl FnMut() -> Result<(), Error>,
) -> Result<(f64, f64), Error> {
    let (mut ta, mut tb) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        for (f, t) in [(&mut a as &mut dyn FnMut() -> Result<(), Error>, &mut ta), (&mut b, &mut tb)] {
            f()?;
            for _ in 1..block.max(2) {
                let s = Instant::now();
                f()?;
                t.push(s.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    Ok((median(ta), median(tb)))
}

/// The renderer's figures: `render_frame_us` (scene render, waited for), `render_readback_us`
/// (render + full read-back), both noise-free with the background cached as in a run at
/// constant ψ; `render_frame_cold_us` (the background re-rendered, as when ψ changes); `render_noisy_readback_us` (the same with the
/// scenario's image noise); `bare_roundtrip_us` (clear + full read-back, the yardstick).
pub fn render_figures(gpu: &Gpu, sc: &Scenario, iters: usize) -> Result<Map<String, Value>, Error> {
    let cam = sc.camera();
    let mut r = Renderer::new(gpu, cam.size[0], cam.size[1])?;
    let mut spec = FrameSpec::new(&sc.arm(), sc.theta0(), cam.projection(sc.camera.psi.initial));
    let mut frame = 0u64;
    let render_frame = median_us(iters, || {
        frame += 1;
        spec.frame = frame;
        r.render(gpu, &spec, None)?;
        gpu.wait()
    })?;
    // Render and read back in one submission, as the loop and the dumps do; against the bare
    // round trip in alternating blocks (their ratio is a target). The renderer is shared, so a
    // block's calls share one cell.
    let full = r.full_rect();
    let cell = std::cell::RefCell::new(&mut r);
    let (render_readback, bare) = paired_medians_us(
        10,
        iters / 10 + 2,
        || {
            frame += 1;
            spec.frame = frame;
            cell.borrow_mut().render_read(gpu, &spec, full).map(|_| ())
        },
        || cell.borrow_mut().bare_roundtrip(gpu).map(|_| ()),
    )?;
    let render_cold = median_us(iters, || {
        frame += 1;
        spec.frame = frame;
        r.invalidate_background();
        r.render(gpu, &spec, None)?;
        gpu.wait()
    })?;
    spec.noise_sigma = sc.noise.image_sigma.max(1.0);
    let noisy_readback = median_us(iters, || {
        frame += 1;
        spec.frame = frame;
        r.render(gpu, &spec, None)?;
        r.read_full(gpu).map(|_| ())
    })?;
    let mut m = Map::new();
    m.insert("adapter".into(), json!(gpu.report));
    m.insert("render_frame_us".into(), json!(render_frame));
    m.insert("render_readback_us".into(), json!(render_readback));
    m.insert("render_frame_cold_us".into(), json!(render_cold));
    m.insert("render_noisy_readback_us".into(), json!(noisy_readback));
    m.insert("bare_roundtrip_us".into(), json!(bare));
    m.insert("render_readback_over_bare".into(), json!(render_readback / bare));
    Ok(m)
}

/// The tracker's figures on a rendered noisy frame of the scenario: `tracker_cpu_window_us` (CPU
/// moments over a 100×100 RGBA window already in memory, weight included),
/// `tracker_gpu_window_us` (compute dispatch + read-back of the moments),
/// `tracker_cpu_readback_us` (window copy from the GPU + CPU moments), `acquire_full_frame_us`
/// (whole-frame blob search on a frame in memory), `acquire_empty_frame_us` (the same search
/// finding nothing in a black frame: a lost sub-env's), `cpu_noise_window_us` (the sensor noise added
/// on the CPU to a 100×100 window, copy included), `cpu_noise_tracking_us` (the same window's
/// noise as the loop adds it when only the disc can weigh: only where a weight can change).
pub fn tracker_figures(gpu: &Gpu, sc: &Scenario, iters: usize) -> Result<Map<String, Value>, Error> {
    let cam = sc.camera();
    let mut r = Renderer::new(gpu, cam.size[0], cam.size[1])?;
    let mut spec = FrameSpec::new(&sc.arm(), sc.theta0(), cam.projection(sc.camera.psi.initial));
    spec.noise_sigma = 8.0;
    r.render(gpu, &spec, None)?;
    let frame = r.read_full(gpu)?;
    let cfg = TrackerConfig::default();
    let tracker = Tracker::new(cfg, cam.size[0], cam.size[1])?;
    let t = spec.disc_px();
    let rect = tracker.window_at(t[0], t[1]);
    let window = r.read_rect(gpu, rect)?;
    let tau = cfg.threshold;
    // The CPU kernel is a few µs: time batches of 100 so the clock's resolution does not matter.
    let cpu_window = median_us(iters, || {
        for _ in 0..100 {
            std::hint::black_box(moments_cpu(std::hint::black_box(&window), (rect.x, rect.y), rect, tau));
        }
        Ok(())
    })? / 100.0;
    let mut g = GpuMoments::new(gpu, r.texture())?;
    let gpu_window = median_us(iters, || g.moments(gpu, rect, tau).map(|_| ()))?;
    let cpu_readback = median_us(iters, || {
        let w = r.read_rect(gpu, rect)?;
        std::hint::black_box(moments_cpu(&w, (rect.x, rect.y), rect, tau));
        Ok(())
    })?;
    // The CPU copy of the sensor noise on the window (what the window-only CPU path adds to the
    // clean window it reads back), batches of 10.
    let win0 = r.read_rect(gpu, rect)?;
    let noisy_spec = FrameSpec { noise_sigma: sc.noise.image_sigma.max(1.0), ..spec };
    let noise_window = median_us(iters, || {
        for _ in 0..10 {
            let mut w = win0.clone();
            crate::vision::scene::noise::add_noise(&mut w, (rect.x, rect.y), &noisy_spec);
            std::hint::black_box(w);
        }
        Ok(())
    })? / 10.0;
    // What the loop's CPU path adds when only the disc can weigh: the noise only where it can
    // change a redness weight, looked for only where the disc can be (batches of 10, copy
    // included).
    let bound = crate::vision::scene::noise::noise_bound(noisy_spec.noise_sigma);
    let only = spec.disc_px_bounds(cam.size[0], cam.size[1]);
    let noise_tracking = median_us(iters, || {
        for _ in 0..10 {
            let mut w = win0.clone();
            crate::vision::scene::noise::add_noise_for_tracking(
                &mut w,
                (rect.x, rect.y),
                &noisy_spec,
                tau,
                bound,
                only,
            );
            std::hint::black_box(w);
        }
        Ok(())
    })? / 10.0;
    // The state machine's whole step on a window in memory (moments, gates, verdict): what a
    // rig's `Tracker::update_window` costs, batches of 100.
    let mut stateful = Tracker::new(cfg, cam.size[0], cam.size[1])?;
    stateful.start_at(t[0], t[1]);
    let update_window = median_us(iters, || {
        for _ in 0..100 {
            // (The disc stands still, so the window it asks for is this one each time.)
            std::hint::black_box(stateful.update_window(std::hint::black_box(&window), (rect.x, rect.y))?);
        }
        Ok(())
    })? / 100.0;
    let acquire = median_us(iters.min(100), || {
        let mut t = Tracker::new(cfg, cam.size[0], cam.size[1])?;
        std::hint::black_box(t.acquire(&frame));
        Ok(())
    })?;
    // A search that finds nothing: the frame a batch's sub-env searches while the disc is out of
    // view (nothing of it drawn, black: dark, so its redness is looked at too).
    let empty = image::RgbaImage::new(cam.size[0], cam.size[1]);
    let acquire_empty = median_us(iters.min(100), || {
        let mut t = Tracker::new(cfg, cam.size[0], cam.size[1])?;
        std::hint::black_box(t.acquire(std::hint::black_box(&empty)));
        Ok(())
    })?;
    let mut m = Map::new();
    m.insert("acquire_empty_frame_us".into(), json!(acquire_empty));
    m.insert("tracker_cpu_window_us".into(), json!(cpu_window));
    m.insert("tracker_gpu_window_us".into(), json!(gpu_window));
    m.insert("tracker_cpu_readback_us".into(), json!(cpu_readback));
    m.insert("acquire_full_frame_us".into(), json!(acquire));
    m.insert("cpu_noise_window_us".into(), json!(noise_window));
    m.insert("cpu_noise_tracking_us".into(), json!(noise_tracking));
    m.insert("tracker_update_window_us".into(), json!(update_window));
    Ok(m)
}

/// `servo_step_us`: one [`crate::servo::Servo::step`] of the scenario's controller (the paper's
/// `smc`) with its lost-target policy, over the measurements of the scenario's ideal run (every
/// step of a 40 s run, replayed; per step, the median of `iters / 10 + 1` replays).
pub fn servo_figures(sc: &Scenario, iters: usize) -> Result<Map<String, Value>, Error> {
    use crate::sim::{self, FrameRecord, IdealSensor};
    let model = sc.model()?;
    let mut ys: Vec<(f64, Option<Vec<f64>>)> = Vec::new();
    let mut keep = |r: &FrameRecord| {
        ys.push((r.sample.t, r.measurement.y.as_ref().map(|y| y.as_slice().to_vec())));
        Ok(())
    };
    let mut c = model.controller;
    let mut sensor = IdealSensor::new(model.measurement_sigma, model.seed);
    sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut keep, None)?;
    let n = ys.len().max(1) as f64;
    let replay = median_us(iters / 10 + 1, || {
        let mut servo = crate::servo::Servo::new(sc.model()?.controller, model.timing.loss, model.timing.period());
        for (t, y) in &ys {
            std::hint::black_box(servo.step(*t, y.as_deref())?);
        }
        Ok(())
    })?;
    let mut m = Map::new();
    m.insert("servo_step_us".into(), json!(replay / n));
    Ok(m)
}

/// How a loop figure's run is made ([`loop_fps`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LoopMode {
    /// Ideal measurement.
    Ideal,
    /// Window-only render + track + control, one frame at a time.
    Rendered,
    /// Whole frames rendered, read back and written as PNG (10 s of the scenario).
    Dump,
    /// As `Rendered`, the next frame rendered while this one is tracked: what `run` does.
    Pipelined,
}

/// Frames per wall-clock second of one run of `sc` made as `mode` says (set-up excluded; a
/// dump writes under `tmp`).
fn loop_fps(gpu: &Gpu, sc: &Scenario, mode: LoopMode, tmp: &std::path::Path) -> Result<f64, Error> {
    use crate::app::runner::{self, Assembled, MeasurementKind, RunOptions};
    use crate::run::sensor::FullFrames;
    use crate::sim::{self, FrameRecord};
    let mut sc = sc.clone();
    // (A dump of 10 s already takes seconds.)
    if mode == LoopMode::Dump {
        sc.duration = 10.0;
    }
    let timing = sc.timing();
    let frames = timing.frames() as f64;
    let kind = if mode == LoopMode::Ideal { MeasurementKind::Ideal } else { MeasurementKind::Rendered };
    let options = RunOptions {
        frames: if mode == LoopMode::Dump { FullFrames::Every(1) } else { FullFrames::Never },
        look_ahead: mode == LoopMode::Pipelined,
        ..RunOptions::default()
    };
    let Assembled { model, mut sensor, frames: slot, .. } = runner::assemble(&sc, kind, Some(gpu), options)?;
    let mut c = model.controller;
    let dumper = if mode == LoopMode::Dump { Some(crate::report::output::FrameDumper::new(tmp)?) } else { None };
    let start = Instant::now();
    let mut obs = |_: &FrameRecord| -> Result<(), smc_control::Error> {
        let frame = slot.lock().map_err(|_| Error::Runtime("frame slot poisoned".into()))?.take();
        match (&dumper, frame) {
            (Some(d), Some(f)) => Ok(d.push(f)?),
            _ => Ok(()),
        }
    };
    sim::run(&timing, model.plant.as_plant(), &mut c, &mut sensor, &mut obs, None)?;
    if let Some(d) = dumper {
        d.finish()?;
    }
    Ok(frames / start.elapsed().as_secs_f64())
}

/// A scratch folder for the dump figure.
fn bench_tmp() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("smc-servo-bench-{}", std::process::id()))
}

/// The whole loop's figures on the `paper` scenario (its 40 s, 1 201 frames — 10 s for the
/// dump —, median of `runs`): `loop_rendered_fps` (render window + track + control, no dump), `loop_dump_fps`
/// (whole frames rendered, read back and written as PNG by the encoder threads),
/// `loop_pipelined_fps` (as `loop_rendered_fps`, the next frame rendered while this one is
/// tracked and controlled: what `run` does),
/// `loop_ideal_fps` (ideal measurement). Frames per wall-clock second.
pub fn loop_figures(gpu: &Gpu, sc: &Scenario, runs: usize) -> Result<Map<String, Value>, Error> {
    let tmp = bench_tmp();
    let of = |mode: LoopMode| -> Result<f64, Error> {
        Ok(median((0..runs.max(1)).map(|_| loop_fps(gpu, sc, mode, &tmp)).collect::<Result<Vec<_>, _>>()?))
    };
    let ideal = of(LoopMode::Ideal)?;
    let rendered = of(LoopMode::Rendered)?;
    let pipelined = of(LoopMode::Pipelined)?;
    let dump = of(LoopMode::Dump);
    let _ = std::fs::remove_dir_all(&tmp);
    let mut m = Map::new();
    m.insert("loop_ideal_fps".into(), json!(ideal));
    m.insert("loop_rendered_fps".into(), json!(rendered));
    m.insert("loop_pipelined_fps".into(), json!(pipelined));
    m.insert("loop_dump_fps".into(), json!(dump?));
    Ok(m)
}

/// A rendered sweep's figure: `sweep_rendered_fps`, frames per wall-clock second summed over
/// `runs` runs of `paper` (10 s simulated each, ψ spread over the circle, no ψ step), run as
/// `sweep` runs them — in lock step, batches of `batch` ([`crate::run::lockstep`]), scenario set-up
/// included — on `jobs` CPU threads (no files written).
pub fn sweep_figures(gpu: &Gpu, runs: usize, batch: usize, jobs: usize) -> Result<Map<String, Value>, Error> {
    use crate::app::sweep::{Plan, run_batched};
    let plan = Plan::parse(
        "bench",
        &format!(
            "scenario = \"paper\"\nmeasurement = \"rendered\"\nduration = 10.0\nseeds = 1\n[set]\n\
             \"camera.psi.events\" = []\n[axes]\n\"camera.psi.initial\" = {{ from = {pi:?}, to = {tau:?}, \
             steps = {runs}, endpoint = false }}\n",
            pi = -std::f64::consts::PI,
            tau = std::f64::consts::PI,
        ),
    )?;
    let base = crate::scenario::ScenarioTree::read(&plan.scenario)?;
    let frames_per_run = base.with(&plan.overrides(0))?.timing().frames();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .map_err(|e| Error::Runtime(format!("thread pool: {e}")))?;
    let mut batcher = crate::run::lockstep::Batcher::new(gpu, batch)?;
    let indices: Vec<u64> = (0..plan.runs()).collect();
    let start = Instant::now();
    let mut frames = 0u64;
    for chunk in indices.chunks(batch) {
        for row in run_batched(&plan, &base, &mut batcher, &pool, chunk, None) {
            if let Some(e) = row.error {
                return Err(Error::Runtime(format!("bench sweep, run {}: {e}", row.index)));
            }
            frames += frames_per_run;
        }
    }
    let mut m = Map::new();
    m.insert("sweep_rendered_fps".into(), json!(frames as f64 / start.elapsed().as_secs_f64()));
    m.insert("sweep_rendered_runs".into(), json!(runs));
    m.insert("sweep_rendered_batch".into(), json!(batch));
    Ok(m)
}

/// Where a lane-frame of a batch goes: `lanes` runs of `paper` (ψ spread over the circle, no ψ
/// step) stepped in lock step through one atlas on one thread, each phase timed over the batch
/// and divided by the lanes — `batch_lane_plan_us` (each lane's sample and window planned),
/// `batch_lane_submit_us` (the atlas's draws encoded and submitted), `batch_lane_wait_us` (the
/// GPU's render and the map of the read-back), `batch_lane_read_us` (the window out of the
/// atlas, its noise, moments and the tracker), `batch_lane_complete_us` (servo, plant, record),
/// `batch_lane_frame_us` their sum — medians over the frames after the first second (the
/// acquisitions' whole frames left out).
pub fn batch_phase_figures(gpu: &Gpu, lanes: usize, frames: usize) -> Result<Map<String, Value>, Error> {
    use crate::run::lockstep::{Lane, LaneSensor};
    use crate::vision::render::WindowBatch;
    let base = crate::scenario::builtin("paper")?;
    let mut models = Vec::with_capacity(lanes);
    for k in 0..lanes {
        let psi = -std::f64::consts::PI + std::f64::consts::TAU * k as f64 / lanes as f64;
        let sc = base.with_overrides(&[
            "camera.psi.events=[]".into(),
            format!("camera.psi.initial={psi:?}"),
            format!("duration={:?}", (frames as f64 + 1.0) / base.timing().fps),
        ])?;
        models.push(crate::app::runner::lane(&sc, gpu)?);
    }
    let [w, h] = models[0].1.config().size;
    let win = models[0].1.config().tracker.window;
    let mut atlas = WindowBatch::new(gpu, (w, h), (win, win), lanes)?;
    let mut lanes_: Vec<_> = models
        .iter_mut()
        .map(|(m, t)| Lane::new(&m.timing, &m.plant, m.controller.as_mut(), LaneSensor::batched(t.clone())))
        .collect();
    let skip = base.timing().fps.round() as usize;
    let mut phases: [Vec<f64>; 5] = Default::default();
    for frame in 0..frames {
        let mut t = [0.0f64; 5];
        let clock = Instant::now();
        let mut jobs = Vec::with_capacity(lanes);
        for (slot, lane) in lanes_.iter_mut().enumerate() {
            if lane.start(slot)? {
                jobs.extend(lane.job());
            }
        }
        t[0] = clock.elapsed().as_secs_f64();
        atlas.submit(gpu, &jobs)?;
        t[1] = clock.elapsed().as_secs_f64();
        atlas.wait(gpu)?;
        t[2] = clock.elapsed().as_secs_f64();
        for lane in lanes_.iter_mut() {
            lane.read(Some(&atlas))?;
        }
        t[3] = clock.elapsed().as_secs_f64();
        for lane in lanes_.iter_mut() {
            lane.complete()?;
        }
        t[4] = clock.elapsed().as_secs_f64();
        if frame >= skip {
            for (k, v) in phases.iter_mut().enumerate() {
                let start = if k == 0 { 0.0 } else { t[k - 1] };
                v.push((t[k] - start) * 1e6 / lanes as f64);
            }
        }
    }
    let mut m = Map::new();
    let names = ["plan", "submit", "wait", "read", "complete"];
    let mut sum = 0.0;
    for (name, v) in names.iter().zip(phases) {
        let us = median(v);
        sum += us;
        m.insert(format!("batch_lane_{name}_us"), json!(us));
    }
    m.insert("batch_lane_frame_us".into(), json!(sum));
    m.insert("batch_lanes".into(), json!(lanes));
    Ok(m)
}

/// Every figure of `smc-servo bench` on the `paper` scenario, measured in this process: the
/// renderer's, the tracker's and the loop's, and their ratios measured in the same run:
/// `loop_frame_over_bare` (a rendered loop frame against the naive full-frame round trip),
/// `loop_over_bare_rate` (pipelined loop frames per bare round trip), `pipelined_over_loop`,
/// the batched rendered sweep against the single run unpipelined and pipelined
/// (`sweep_rendered_over_loop`, `sweep_rendered_over_pipelined`), and the affine loop against
/// the same loop through a lens (`affine_over_pinhole_loop`, from runs taken in turn:
/// `loop_affine_in_turn_fps`, `loop_pinhole_in_turn_fps`). `quick`: fewer repetitions.
pub fn all_figures(gpu: &Gpu, quick: bool) -> Result<Map<String, Value>, Error> {
    let sc = crate::scenario::builtin("paper")?;
    let iters = if quick { 30 } else { 300 };
    let mut m = render_figures(gpu, &sc, iters)?;
    m.extend(tracker_figures(gpu, &sc, iters)?);
    m.extend(servo_figures(&sc, iters)?);
    m.extend(loop_figures(gpu, &sc, if quick { 1 } else { 3 })?);
    // The same loop through a perspective camera (tilt (0.35, −0.2) rad, k1 = −0.25).
    let lens = sc.with_overrides(&[
        "camera.model=\"pinhole\"".into(),
        "camera.tilt=[0.35, -0.2]".into(),
        "camera.distortion=[-0.25, 0.0, 0.0, 0.0, 0.0]".into(),
    ])?;
    let pin = loop_figures(gpu, &lens, if quick { 1 } else { 3 })?;
    for k in ["loop_rendered_fps", "loop_pipelined_fps", "loop_dump_fps"] {
        if let Some(v) = pin.get(k) {
            m.insert(k.replace("loop_", "loop_pinhole_"), v.clone());
        }
    }
    // The renderer through the lens, so that a cost of either camera's path on the other's
    // shows: the whole frame, cached and cold.
    let pin_render = render_figures(gpu, &lens, iters)?;
    for k in ["render_frame_us", "render_frame_cold_us", "render_readback_us"] {
        if let Some(v) = pin_render.get(k) {
            m.insert(k.replace("render_", "render_pinhole_"), v.clone());
        }
    }
    // Their ratio from runs taken in turn (affine, pinhole, affine, …; the median of each), so
    // that a machine whose speed drifts over the bench (a shared VM's does, by ±25 %) slows
    // both alike — as `paired_medians_us` does for the µs figures.
    let (mut a, mut p) = (Vec::new(), Vec::new());
    let tmp = bench_tmp();
    for _ in 0..if quick { 3 } else { 5 } {
        a.push(loop_fps(gpu, &sc, LoopMode::Pipelined, &tmp)?);
        p.push(loop_fps(gpu, &lens, LoopMode::Pipelined, &tmp)?);
    }
    m.insert("loop_affine_in_turn_fps".into(), json!(median(a)));
    m.insert("loop_pinhole_in_turn_fps".into(), json!(median(p)));
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    m.extend(sweep_figures(gpu, if quick { 64 } else { 128 }, crate::app::sweep::DEFAULT_BATCH, jobs)?);
    m.extend(batch_phase_figures(gpu, crate::app::sweep::DEFAULT_BATCH, if quick { 90 } else { 300 })?);
    let fig = |k: &str| m.get(k).and_then(Value::as_f64);
    let mut ratios = Map::new();
    if let (Some(fps), Some(piped), Some(bare)) =
        (fig("loop_rendered_fps"), fig("loop_pipelined_fps"), fig("bare_roundtrip_us"))
    {
        ratios.insert("loop_frame_over_bare".into(), json!(1e6 / fps / bare));
        // The frames the single run (as `run` makes it: pipelined) renders, tracks and
        // controls per bare round trip's time (target ≥ 2).
        ratios.insert("loop_over_bare_rate".into(), json!(piped * bare / 1e6));
        ratios.insert("pipelined_over_loop".into(), json!(piped / fps));
    }
    if let (Some(sweep), Some(fps), Some(piped)) =
        (fig("sweep_rendered_fps"), fig("loop_rendered_fps"), fig("loop_pipelined_fps"))
    {
        ratios.insert("sweep_rendered_over_loop".into(), json!(sweep / fps));
        ratios.insert("sweep_rendered_over_pipelined".into(), json!(sweep / piped));
    }
    if let (Some(a), Some(p)) = (fig("loop_affine_in_turn_fps"), fig("loop_pinhole_in_turn_fps")) {
        // The perspective camera's cost, as `run` runs it (target ≤ 1.5), from runs in turn.
        ratios.insert("affine_over_pinhole_loop".into(), json!(a / p));
    }
    m.extend(ratios);
    Ok(m)
}

/// The figures beside a saved run's (`smc-servo bench --json` output): per key both values and
/// their ratio now / then, for the keys both have (a ratio above 1 is larger now: slower for
/// `_us` keys, faster for `_fps` ones).
pub fn compare_table(now: &Map<String, Value>, then: &Map<String, Value>) -> String {
    let mut out = format!("{:<32} {:>12} {:>12} {:>9}\n", "key", "now", "then", "now/then");
    for (k, v) in now {
        if let (Some(a), Some(b)) = (v.as_f64(), then.get(k).and_then(Value::as_f64)) {
            let r = if b != 0.0 { format!("{:>9.3}", a / b) } else { format!("{:>9}", "—") };
            out.push_str(&format!("{k:<32} {a:>12.2} {b:>12.2} {r}\n"));
        }
    }
    out
}

/// A saved `smc-servo bench --json` run, to compare with.
pub fn read_saved(path: &std::path::Path) -> Result<Map<String, Value>, Error> {
    let at = |what: String| Error::input(format!("{}: {what}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| at(crate::io_reason(&e)))?;
    match serde_json::from_str::<Value>(&text) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(_) => Err(at("not a JSON object (expected the output of `smc-servo bench --json`)".into())),
        Err(e) => Err(at(format!("not JSON: {e}"))),
    }
}

/// The figures as a table, one per line (what `smc-servo bench` prints without `--json`).
pub fn table(m: &Map<String, Value>) -> String {
    m.iter()
        .map(|(k, v)| match v.as_f64() {
            Some(x) => format!("{k:<28} {x:>12.2}\n"),
            None => format!("{k:<28} {v}\n"),
        })
        .collect()
}
