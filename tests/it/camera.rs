//! The perspective camera (`camera.model = "pinhole"`): the rendered disc's red-weight centroid
//! is the analytic centroid of its projected, distorted image, on every backend, over random
//! tilts, lenses and poses (OpenCV's `projectPoints` is checked against the same truth in
//! `python/tests/test_camera.py`); the paper's closed loop converges through a tilted,
//! distorted lens; and a bad lens is refused at its key.

use crate::common;

use nalgebra::Vector2;
use smc_servo::rng::Rng;
use smc_servo::scenario;
use smc_servo::vision::gpu::BackendChoice;
use smc_servo::vision::render::Renderer;
use smc_servo::vision::scene::FrameSpec;

fn lens(tilt: [f64; 2], k: [f64; 5]) -> scenario::Scenario {
    let o = vec![
        "camera.model=\"pinhole\"".to_string(),
        format!("camera.tilt=[{}, {}]", tilt[0], tilt[1]),
        format!("camera.distortion=[{}, {}, {}, {}, {}]", k[0], k[1], k[2], k[3], k[4]),
    ];
    scenario::load("paper", &o).unwrap()
}

/// A uniform draw in [a, b).
fn u(rng: &mut Rng, a: f64, b: f64) -> f64 {
    a + (b - a) * rng.uniform()
}

/// A random lens: tilt up to 25° about each axis, k1 in [−0.3, 0.2], k2 within ±`k2`, p1 and p2
/// within ±`p`, k3 within ±`k3` (0: none, and no draw).
fn random_lens(rng: &mut Rng, k2: f64, p: f64, k3: f64) -> ([f64; 2], [f64; 5]) {
    let tilt = [u(rng, -0.436, 0.436), u(rng, -0.436, 0.436)];
    let k = [
        u(rng, -0.3, 0.2),
        u(rng, -k2, k2),
        u(rng, -p, p),
        u(rng, -p, p),
        if k3 > 0.0 { u(rng, -k3, k3) } else { 0.0 },
    ];
    (tilt, k)
}

/// Random states with tilt up to 25° and k1 in [−0.3, 0.2] (with small k2, p1, p2), noise 0:
/// the rendered red weight's centroid within 0.05 px of the disc image's area centroid
/// (`FrameSpec::disc_centroid_px`, itself checked against OpenCV in Python), on Vulkan and GL.
#[test]
fn the_rendered_discs_centroid_is_its_projected_images_through_a_lens() {
    let mut rng = Rng::new(25, 0);
    let mut worst: f64 = 0.0;
    for b in [BackendChoice::Vulkan, BackendChoice::Gl] {
        let Some(gpu) = common::gpu_for(common::test_name!(), b) else {
            continue;
        };
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        for _ in 0..12 {
            let (tilt, k) = random_lens(&mut rng, 0.02, 1e-3, 0.0);
            let sc = lens(tilt, k);
            let theta = Vector2::new(u(&mut rng, 0.3, 1.1), u(&mut rng, 1.3, 2.3));
            let psi = u(&mut rng, -3.1, 3.1);
            let spec = FrameSpec::new(&sc.arm(), theta, sc.camera().projection(psi));
            let truth = spec.disc_centroid_px();
            if !(truth[0] > 30.0 && truth[0] < 610.0 && truth[1] > 30.0 && truth[1] < 450.0) {
                continue; // the disc (partly) out of the frame: nothing to compare
            }
            r.render(&gpu, &spec, None).unwrap();
            let (cx, cy, _) = common::red_centroid(&r.read_full(&gpu).unwrap());
            let e = ((cx - truth[0]).powi(2) + (cy - truth[1]).powi(2)).sqrt();
            worst = worst.max(e);
            assert!(e < 0.05, "{b:?} tilt {tilt:?} k {k:?} θ {theta:?} ψ {psi}: {e} px off");
        }
    }
    eprintln!("worst rendered-vs-analytic centroid through a lens: {worst:.4} px");
}

/// Through a lens, outside `FrameSpec::disc_px_bounds` every pixel of a full render is neutral
/// grey (redness 0), over random tilts up to 25°, lenses (k1 in [−0.3, 0.2], k2, p1, p2, k3),
/// poses and ψ — a window's part is rendered only there — and outside `arm_px_bounds` every
/// pixel is the background's (the arm's lens pass is scissored to it); the disc's box is within
/// 6 px a side of its red pixels' box, so the part is not the loose box it once was.
#[test]
fn through_a_lens_the_disc_and_arm_colour_only_within_their_bounds() {
    use smc_servo::vision::rect::Rect;
    let gpu = common::gpu_or_skip!();
    let mut r = Renderer::new(&gpu, 640, 480).unwrap();
    let mut rng = Rng::new(31, 2);
    let mut checked = 0;
    for case in 0..16 {
        let (tilt, k) = random_lens(&mut rng, 0.03, 2e-3, 0.01);
        let sc = lens(tilt, k);
        let theta = Vector2::new(u(&mut rng, -0.5, 1.5), u(&mut rng, 0.8, 2.6));
        let psi = u(&mut rng, -3.1, 3.1);
        let spec = FrameSpec::new(&sc.arm(), theta, sc.camera().projection(psi));
        r.render(&gpu, &spec, None).unwrap();
        let img = r.read_full(&gpu).unwrap();
        // The same frame without the arm: what every pixel outside the arm's bounds must be.
        let mut bare = spec;
        bare.wrist = Vector2::new(1e5, 1e5);
        bare.elbow = bare.wrist;
        bare.base = bare.wrist;
        r.render(&gpu, &bare, None).unwrap();
        let background = r.read_full(&gpu).unwrap();
        let (disc, arm) = (spec.disc_px_bounds(640, 480), spec.arm_px_bounds(640, 480));
        let inside = |b: Option<Rect>, i: u32, j: u32| b.is_some_and(|b| b.contains(&Rect { x: i, y: j, w: 1, h: 1 }));
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (i, j, p) in img.enumerate_pixels() {
            if p[0] > p[1].max(p[2]) {
                (x0, y0, x1, y1) = (x0.min(i), y0.min(j), x1.max(i + 1), y1.max(j + 1));
            }
            if !inside(disc, i, j) {
                assert!(
                    p[0] == p[1] && p[1] == p[2],
                    "case {case}: pixel ({i}, {j}) {p:?} outside the disc's {disc:?}"
                );
            }
            if !inside(arm, i, j) {
                let q = background.get_pixel(i, j);
                assert_eq!(p, q, "case {case}: pixel ({i}, {j}) outside the arm's {arm:?} is not the background's");
            }
        }
        let t = spec.disc_centroid_px();
        if let Some(d) = disc.filter(|_| (40.0..600.0).contains(&t[0]) && (40.0..440.0).contains(&t[1])) {
            assert!(x1 > x0, "case {case}: no red pixel");
            let slack = [x0 - d.x, y0 - d.y, d.x + d.w - x1, d.y + d.h - y1];
            assert!(slack.iter().all(|&s| s <= 6), "case {case}: {d:?} around red ({x0}, {y0})–({x1}, {y1})");
            checked += 1;
        }
    }
    assert!(checked >= 8, "only {checked} cases had the disc in view");
}

/// The acceptance case: through tilt (0.35, −0.2) rad and k1 = −0.25, rendered, smc and
/// smc-refined converge (true error < 5 px over the last 10 s), K_p varying over the image.
#[test]
fn smc_and_smc_refined_converge_through_a_tilted_distorted_lens() {
    let gpu = common::gpu_or_skip!();
    for (controller, seed) in [("smc", 1), ("smc-refined", 1), ("smc", 4), ("smc-refined", 5)] {
        let mut sc = lens([0.35, -0.2], [-0.25, 0.0, 0.0, 0.0, 0.0]);
        sc = sc.with_overrides(&[format!("controller.kind=\"{controller}\""), format!("seed={seed}")]).unwrap();
        let cfg =
            smc_servo::run::sensor::RenderedConfig::from_scenario(&sc, &gpu, smc_servo::run::sensor::FullFrames::Never);
        let (_, r, _) = common::rendered_log(&gpu, &sc, &cfg, true);
        let rms = r.true_residual().rms;
        assert!(rms < 5.0, "{controller} seed {seed}: true-error RMS {rms} px");
    }
}

#[test]
fn a_lens_that_folds_back_or_a_tilt_too_far_is_refused_at_its_key() {
    let e =
        scenario::load("paper", &["camera.model=\"pinhole\"".into(), "camera.distortion=[-0.9, 0, 0, 0, 0]".into()])
            .unwrap_err();
    assert!(e.to_string().contains("camera.distortion") && e.to_string().contains("folds back"), "{e}");
    let e = scenario::load("paper", &["camera.model=\"pinhole\"".into(), "camera.tilt=[1.2, 0]".into()]).unwrap_err();
    assert!(e.to_string().contains("camera.tilt[0]"), "{e}");
    let e = scenario::load("paper", &["camera.tilt=[0.1, 0]".into()]).unwrap_err();
    assert!(e.to_string().contains("pinhole"), "{e}");
    let e = scenario::load("paper", &["camera.model=\"fisheye\"".into()]).unwrap_err();
    assert!(e.to_string().contains("camera.model"), "{e}");
}

/// Through a lens a batch reads each pixel's plane point from its slot's layer, computed around
/// the window once per camera and again when the window leaves them (`fs_plane`) — and a window
/// that moves over the frame (small steps inside what the layer holds, steps past it, jumps
/// across the frame), whose camera turns now and then, has the bytes of the whole frame's pass
/// (`Renderer`, each pixel undistorted in place): every pixel of a whole window, the disc's part of one that wants only
/// it; over random tilts up to 25°, lenses and poses, in two slots at once.
#[test]
fn through_a_lens_a_moving_batched_window_has_the_frames_bytes() {
    use smc_servo::vision::rect::Rect;
    use smc_servo::vision::render::{WindowBatch, WindowJob};
    // On GL (no Rg32Float target there) the pass undistorts in place: the same bytes either way.
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut full_r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut batch = WindowBatch::new(&gpu, (640, 480), (100, 100), 2).unwrap();
        let mut rng = Rng::new(41, 2);
        let (mut turns, mut compared) = (0, 0);
        for case in 0..4 {
            let (tilt, k) = random_lens(&mut rng, 0.03, 2e-3, 0.01);
            let sc = lens(tilt, k);
            let mut psi = u(&mut rng, -3.1, 3.1);
            let mut theta = [Vector2::new(0.3, 1.6), Vector2::new(1.0, 1.2)];
            for step in 0..40 {
                if step % 13 == 12 {
                    psi += u(&mut rng, 0.05, 0.5);
                    turns += 1;
                }
                let mut jobs = Vec::new();
                for (slot, th) in theta.iter_mut().enumerate() {
                    // Mostly a few px a frame; now and then a jump across the workspace.
                    let reach = if rng.uniform() < 0.15 { 0.6 } else { 0.02 };
                    *th += Vector2::new(u(&mut rng, -reach, reach), u(&mut rng, -reach, reach));
                    th[0] = th[0].clamp(-0.5, 1.5);
                    th[1] = th[1].clamp(0.8, 2.6);
                    let spec = FrameSpec::new(&sc.arm(), *th, sc.camera().projection(psi));
                    let c = spec.disc_centroid_px();
                    let rect = Rect {
                        x: (c[0] - 50.0).round().clamp(0.0, 540.0) as u32,
                        y: (c[1] - 50.0).round().clamp(0.0, 380.0) as u32,
                        w: 100,
                        h: 100,
                    };
                    jobs.push(WindowJob { slot, spec, rect, only_disc: (step + slot) % 3 != 0 });
                }
                batch.render(&gpu, &jobs).unwrap();
                for job in &jobs {
                    full_r.render(&gpu, &job.spec, None).unwrap();
                    let full = full_r.read_full(&gpu).unwrap();
                    let r = job.rect;
                    let want = image::imageops::crop_imm(&full, r.x, r.y, r.w, r.h).to_image();
                    let got = batch.window(job).unwrap();
                    let part = match job.only_disc {
                        true => job.spec.disc_px_bounds(640, 480).and_then(|d| d.intersect(&r)),
                        false => Some(r),
                    };
                    let Some(part) = part else { continue };
                    let differ = want
                        .enumerate_pixels()
                        .filter(|(i, j, p)| {
                            part.contains(&Rect { x: r.x + i, y: r.y + j, w: 1, h: 1 }) && got.get_pixel(*i, *j) != *p
                        })
                        .count();
                    let slot = job.slot;
                    assert_eq!(
                        differ, 0,
                        "{backend:?} case {case} step {step} slot {slot}: {differ} pixels of {part:?} differ"
                    );
                    compared += 1;
                }
            }
        }
        assert!(turns >= 8 && compared >= 250, "{backend:?}: {turns} turns, {compared} windows compared");
    }
}

/// A rendered sweep through a lens gives the same rows batched (lens windows drawn with
/// `vs_shape` in the atlas) as run one at a time (`Renderer`), wall time aside.
#[test]
fn a_lens_sweep_is_the_same_batched_and_alone() {
    common::gpu_or_skip!();
    let dir = common::fresh_dir("camera", "lens_sweep");
    let plan = dir.join("plan.toml");
    std::fs::write(
        &plan,
        "scenario = \"paper-fixed\"\nmeasurement = \"rendered\"\nduration = 4.0\nseeds = 2\n[set]\n\
         \"camera.model\" = \"pinhole\"\n\"camera.tilt\" = [0.3, -0.15]\n\"camera.distortion\" = [-0.2, 0.01, 0.0, 0.0, 0.0]\n\
         [axes]\n\"camera.psi.initial\" = [-2.0, 0.4, 2.6]\n\"controller.kind\" = [\"smc\", \"kalman\"]\n",
    )
    .unwrap();
    let mut rows = Vec::new();
    for batch in ["8", "1"] {
        let out = dir.join(format!("b{batch}"));
        let o = common::smc_servo()
            .args(["sweep", plan.to_str().unwrap(), "--out", out.to_str().unwrap(), "--batch", batch])
            .env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or("/tmp".into()))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        rows.push(common::results_without_wall(&out));
    }
    assert_eq!(rows[0], rows[1]);
    assert_eq!(rows[0].lines().count(), 13, "{}", rows[0]);
}

/// Through a lens, a window's arm pass draws only the shapes that can reach its pixels
/// (`FrameSpec::lens_reach`; two or fewer: a pipeline of two) — and its bytes are still those
/// of the whole frame's pass of all five: windows alone (the whole window, or only the disc's
/// part) and batched (only the disc's part), around the disc and anywhere else, over random
/// tilts up to 25°, lenses, poses and ψ. Both pass sizes are met.
#[test]
fn through_a_lens_a_window_that_skips_the_shapes_out_of_its_reach_has_the_frames_bytes() {
    use smc_servo::vision::rect::Rect;
    use smc_servo::vision::render::{WindowBatch, WindowJob};
    let gpu = common::gpu_or_skip!();
    let mut full_r = Renderer::new(&gpu, 640, 480).unwrap();
    let mut alone = Renderer::new(&gpu, 640, 480).unwrap();
    let mut batch = WindowBatch::new(&gpu, (640, 480), (100, 100), 4).unwrap();
    let mut rng = Rng::new(36, 1);
    let (mut few, mut many) = (0, 0);
    for case in 0..24 {
        let (tilt, k) = random_lens(&mut rng, 0.03, 2e-3, 0.01);
        let sc = lens(tilt, k);
        let theta = Vector2::new(u(&mut rng, -0.5, 1.5), u(&mut rng, 0.8, 2.6));
        let spec = FrameSpec::new(&sc.arm(), theta, sc.camera().projection(u(&mut rng, -3.1, 3.1)));
        full_r.render(&gpu, &spec, None).unwrap();
        let full = full_r.read_full(&gpu).unwrap();
        let c = spec.disc_centroid_px();
        let (w, h) = (u(&mut rng, 20.0, 140.0) as u32, u(&mut rng, 20.0, 140.0) as u32);
        let at = |x: f64, y: f64, w: u32, h: u32| Rect {
            x: (x - w as f64 / 2.0).clamp(0.0, (640 - w) as f64) as u32,
            y: (y - h as f64 / 2.0).clamp(0.0, (480 - h) as f64) as u32,
            w,
            h,
        };
        let windows = [
            at(c[0], c[1], 100, 100),
            at(u(&mut rng, 0.0, 640.0), u(&mut rng, 0.0, 480.0), w, h),
            at(c[0] + u(&mut rng, -60.0, 60.0), c[1] + u(&mut rng, -60.0, 60.0), w, h),
        ];
        for (n, rect) in windows.into_iter().enumerate() {
            let reaching = spec.lens_reach(rect).iter().filter(|r| **r).count();
            (few, many) = if reaching <= 2 { (few + 1, many) } else { (few, many + 1) };
            let want = image::imageops::crop_imm(&full, rect.x, rect.y, rect.w, rect.h).to_image();
            let whole = alone.render_read_part(&gpu, &spec, rect, None).unwrap();
            assert!(whole == want, "case {case} window {n} {rect:?} ({reaching} shapes reach it): not the frame's");
            // Only the disc's part drawn: those pixels the frame's, the rest the background's.
            let Some(part) = spec.disc_px_bounds(640, 480).and_then(|d| d.intersect(&rect)) else { continue };
            let got = alone.render_read_part(&gpu, &spec, rect, Some(part)).unwrap();
            let job = WindowJob { slot: n, spec, rect, only_disc: true };
            batch.render(&gpu, &[job]).unwrap();
            let batched = batch.window(&job).unwrap();
            for (i, j, p) in want.enumerate_pixels() {
                let inside = part.contains(&Rect { x: rect.x + i, y: rect.y + j, w: 1, h: 1 });
                if inside {
                    assert_eq!(got.get_pixel(i, j), p, "case {case} window {n}: alone, part {part:?} at ({i}, {j})");
                    assert_eq!(
                        batched.get_pixel(i, j),
                        p,
                        "case {case} window {n}: batched, part {part:?} at ({i}, {j})"
                    );
                }
            }
        }
    }
    assert!(few >= 10 && many >= 5, "the two pass sizes met {few} and {many} times");
}
