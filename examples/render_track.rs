//! Render one camera frame on the GPU (or Mesa's CPU drivers) and track the disc in it: the
//! centroid from the image against the analytic truth K_p x + y₀.
//!
//! `cargo run --release --example render_track` (needs an adapter: on Debian,
//! `apt-get install mesa-vulkan-drivers`)

use smc_servo::scenario;
use smc_servo::vision::gpu::{BackendChoice, Gpu};
use smc_servo::vision::render::Renderer;
use smc_servo::vision::scene::FrameSpec;
use smc_servo::vision::tracker::{Tracker, TrackerConfig};

fn main() -> Result<(), smc_servo::Error> {
    let sc = scenario::builtin("paper")?;
    let cam = sc.camera();
    let gpu = match Gpu::open(BackendChoice::resolve(None)?) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("no GPU adapter, nothing to render: {e}");
            return Ok(());
        }
    };
    let mut renderer = Renderer::new(&gpu, cam.size[0], cam.size[1])?;
    let mut spec = FrameSpec::new(&sc.arm(), sc.theta0(), cam.projection(2.3));
    spec.noise_sigma = 8.0;
    renderer.render(&gpu, &spec, None)?;
    let frame = renderer.read_full(&gpu)?;
    let mut tracker = Tracker::new(TrackerConfig::default(), cam.size[0], cam.size[1])?;
    let first = tracker.update(&frame)?; // whole-frame acquisition
    let second = tracker.update(&frame)?; // the 100×100 window
    let truth = spec.disc_px();
    for t in [first, second] {
        let (x, y) = t.centroid.unwrap_or((f64::NAN, f64::NAN));
        println!(
            "{:>8}: ({x:.3}, {y:.3}) px, truth ({:.3}, {:.3}), error {:.4} px, m00 = {}",
            t.status.as_str(),
            truth[0],
            truth[1],
            ((x - truth[0]).powi(2) + (y - truth[1]).powi(2)).sqrt(),
            t.m00
        );
    }
    println!("on {}", gpu.report);
    Ok(())
}
