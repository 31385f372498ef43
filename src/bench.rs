//! Measurements behind `smc-servo bench` (and `cargo bench`): each figure is the median of
//! repeated timings taken in the same process, so ratios between them are meaningful.

use std::time::Instant;

use serde_json::{Map, Value, json};

use crate::Error;
use crate::gpu::Gpu;
use crate::render::{FrameSpec, Renderer};
use crate::scenario::Scenario;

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
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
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
    let render_readback = median_us(iters, || {
        frame += 1;
        spec.frame = frame;
        r.render(gpu, &spec, None)?;
        r.read_full(gpu).map(|_| ())
    })?;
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
    let bare = median_us(iters, || r.bare_roundtrip(gpu).map(|_| ()))?;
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
