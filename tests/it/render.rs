//! Renderer tests on every available backend (Vulkan lavapipe and GL llvmpipe in CI):
//! golden images, the analytic centroid, noise statistics, scissor equality.
//!
//! Re-bless the golden images (after a deliberate change of the scene's look) with
//! `BLESS=1 cargo test --release --test it render::golden`; it writes `testdata/golden/*.png` from
//! the Vulkan backend. Review the new pictures before committing them.

use crate::common;
use crate::common::red_centroid;
use image::RgbaImage;
use nalgebra::Vector2;

use smc_servo::rng::Rng;
use smc_servo::scenario;
use smc_servo::vision::gpu::{BackendChoice, Gpu};
use smc_servo::vision::rect::Rect;
use smc_servo::vision::render::Renderer;
use smc_servo::vision::scene::FrameSpec;

fn spec(theta: [f64; 2], psi: f64) -> FrameSpec {
    let sc = scenario::builtin("paper").unwrap();
    FrameSpec::new(&sc.arm(), Vector2::from(theta), sc.camera().projection(psi))
}

fn render_full(gpu: &Gpu, r: &mut Renderer, s: &FrameSpec) -> RgbaImage {
    r.render(gpu, s, None).unwrap();
    r.read_full(gpu).unwrap()
}

fn golden_cases() -> Vec<(&'static str, [f64; 2], f64)> {
    vec![
        ("psi0", [0.6, 2.2], 0.0),
        ("psi_half_pi", [0.6, 2.2], std::f64::consts::FRAC_PI_2),
        ("psi_pi", [0.6, 2.2], std::f64::consts::PI),
        ("psi_2_3", [0.6, 2.2], 2.3),
        ("edge", [0.0606, 0.827], std::f64::consts::PI), // disc ≈ 14 px from the left border
    ]
}

#[test]
fn golden_images() {
    let golden_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/golden");
    let fail_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/golden-failures");
    let bless = std::env::var_os("BLESS").is_some();
    let mut failures = Vec::new();
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        for (name, theta, psi) in golden_cases() {
            let img = render_full(&gpu, &mut r, &spec(theta, psi));
            let path = golden_dir.join(format!("{name}.png"));
            if bless && backend == BackendChoice::Vulkan {
                img.save(&path).unwrap();
                eprintln!("blessed {}", path.display());
                continue;
            }
            let want = image::open(&path)
                .unwrap_or_else(|e| panic!("{}: {e} (bless with BLESS=1)", path.display()))
                .to_rgba8();
            let (mut sum, mut off) = (0u64, 0u64);
            let mut diff = RgbaImage::new(640, 480);
            for ((a, b), d) in img.pixels().zip(want.pixels()).zip(diff.pixels_mut()) {
                let mut m = 0u8;
                for c in 0..3 {
                    let e = a[c].abs_diff(b[c]);
                    sum += e as u64;
                    m = m.max(e);
                }
                off += (m > 8) as u64;
                *d = image::Rgba([m.saturating_mul(16), m.saturating_mul(16), m.saturating_mul(16), 255]);
            }
            let n = 640 * 480;
            let mad = sum as f64 / (3 * n) as f64;
            let frac = off as f64 / n as f64;
            if mad > 1.0 || frac > 0.005 {
                std::fs::create_dir_all(&fail_dir).unwrap();
                let a = fail_dir.join(format!("{backend:?}-{name}-actual.png"));
                let d = fail_dir.join(format!("{backend:?}-{name}-diff.png"));
                img.save(&a).unwrap();
                diff.save(&d).unwrap();
                failures.push(format!(
                    "{backend:?} {name}: mean abs diff {mad:.3}, {:.3}% pixels off by > 8; see {} and {}",
                    frac * 100.0,
                    a.display(),
                    d.display()
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn disc_centroid_is_the_analytic_projection() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut rng = Rng::new(42, 7);
        let mut n = 0;
        let mut worst = 0.0f64;
        while n < 40 {
            let theta = [(rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI, 0.4 + rng.uniform() * 2.4];
            let psi = (rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI;
            let s = spec(theta, psi);
            let t = s.disc_px();
            // Disc (≤ 15 px radius in the image) well inside the frame.
            if t[0] < 20.0 || t[0] > 620.0 || t[1] < 20.0 || t[1] > 460.0 {
                continue;
            }
            let (cx, cy, _) = red_centroid(&render_full(&gpu, &mut r, &s));
            let err = ((cx - t[0]).powi(2) + (cy - t[1]).powi(2)).sqrt();
            assert!(
                err <= 0.05,
                "{backend:?} θ {theta:?} ψ {psi}: centroid ({cx:.4}, {cy:.4}) vs ({:.4}, {:.4})",
                t[0],
                t[1]
            );
            worst = worst.max(err);
            n += 1;
        }
        eprintln!("{backend:?}: worst centroid error over {n} frames {worst:.4} px");
    }
}

#[test]
fn noise_statistics_and_reproducibility() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut s = spec([0.6, 2.2], std::f64::consts::PI);
        s.look.grid_spacing = 1e5; // no grid line in view: a flat plate
        let clean = render_full(&gpu, &mut r, &s);
        s.noise_sigma = 8.0;
        s.seed = 5;
        s.frame = 3;
        let noisy = render_full(&gpu, &mut r, &s);
        // Top-left corner of the picture is plate, far from the arm at ψ = π.
        let region = (20..180u32).flat_map(|y| (20..220u32).map(move |x| (x, y)));
        for c in 0..3 {
            let base = clean.get_pixel(100, 100)[c] as f64;
            let vals: Vec<f64> = region.clone().map(|(x, y)| noisy.get_pixel(x, y)[c] as f64).collect();
            assert!(region.clone().all(|(x, y)| clean.get_pixel(x, y)[c] as f64 == base), "region not flat");
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
            eprintln!("{backend:?} channel {c}: mean {:+.3}, σ {sd:.3}", mean - base);
            // 32 000 pixels: the standard errors of the mean and σ are 0.045 and 0.03 grey
            // levels; measured |mean − base| ≤ 0.067, |σ − 8| ≤ 0.044.
            assert!((mean - base).abs() <= 0.2, "{backend:?} channel {c}: mean {mean:.3} vs {base}");
            assert!((sd - 8.0).abs() <= 0.2, "{backend:?} channel {c}: σ {sd:.3}");
        }
        assert_eq!(render_full(&gpu, &mut r, &s), noisy, "same seed and frame must give the same image");
        s.frame = 4;
        assert_ne!(render_full(&gpu, &mut r, &s), noisy, "another frame must give other noise");
        s.frame = 3;
        s.seed = 6;
        assert_ne!(render_full(&gpu, &mut r, &s), noisy, "another seed must give other noise");
    }
}

#[test]
fn scissor_window_equals_full_render() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut s = spec([0.6, 2.2], 2.3);
        s.noise_sigma = 6.0;
        s.seed = 9;
        let full = render_full(&gpu, &mut r, &s);
        for rect in [
            Rect { x: 307, y: 207, w: 100, h: 100 },
            Rect { x: 0, y: 0, w: 100, h: 100 },
            Rect { x: 540, y: 380, w: 100, h: 100 },
            Rect { x: 13, y: 250, w: 37, h: 5 },
        ] {
            // Spoil the texture first, so a window that was not drawn would show.
            let mut other = s;
            other.wrist += Vector2::new(100.0, 0.0);
            other.seed = 1;
            r.render(&gpu, &other, None).unwrap();
            r.render(&gpu, &s, Some(rect)).unwrap();
            let win = r.read_rect(&gpu, rect).unwrap();
            let want = image::imageops::crop_imm(&full, rect.x, rect.y, rect.w, rect.h).to_image();
            assert!(win == want, "{backend:?}: window {rect:?} differs from the full render");
        }
    }
}

#[test]
fn plate_edges_and_outside_are_drawn_where_in_view() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut s = spec([0.6, 2.2], 2.3);
        let inside = s.wrist;
        // A plate of ±150 mm around the disc: the rest of the view is the dark background.
        s.look.plate = [inside[0] - 150.0, inside[1] - 150.0, inside[0] + 150.0, inside[1] + 150.0];
        let img = render_full(&gpu, &mut r, &s);
        let corner = img.get_pixel(2, 2);
        assert_eq!(corner[0], corner[1]);
        assert!(corner[0] < 40, "{backend:?}: outside the plate should be dark, got {corner:?}");
        let p = s.projection.project(inside + Vector2::new(60.0, 60.0));
        let plate = img.get_pixel(p[0] as u32, p[1] as u32);
        assert!(plate[0] > 150, "{backend:?}: inside the plate should be light, got {plate:?}");
        // Changing only the plate must not reuse the cached background.
        s.look.plate = smc_servo::vision::scene::SceneLook::default().plate;
        let img2 = render_full(&gpu, &mut r, &s);
        assert!(img2.get_pixel(2, 2)[0] > 150, "{backend:?}: stale background");
    }
}

/// The CPU's copy of the noise gives exactly the GPU's noisy bytes.
#[test]
fn cpu_noise_equals_gpu_noise_byte_for_byte() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        for (sigma, frame) in [(8.0, 3u64), (4.0, 17), (30.0, 1)] {
            let mut s = spec([0.6, 2.2], 2.3);
            let mut clean = render_full(&gpu, &mut r, &s);
            s.noise_sigma = sigma;
            s.seed = 12;
            s.frame = frame;
            let noisy = render_full(&gpu, &mut r, &s);
            smc_servo::vision::scene::noise::add_noise(&mut clean, (0, 0), &s);
            let diff = clean.pixels().zip(noisy.pixels()).filter(|(a, b)| a != b).count();
            assert_eq!(diff, 0, "{backend:?} σ = {sigma}: {diff} pixels differ");
            // A window made noisy on its own equals the same window of the noisy frame.
            let rect = Rect { x: 300, y: 200, w: 100, h: 100 };
            let mut win = r.render_read(&gpu, &FrameSpec { noise_sigma: 0.0, ..s }, rect).unwrap();
            smc_servo::vision::scene::noise::add_noise(&mut win, (rect.x, rect.y), &s);
            assert!(win == image::imageops::crop_imm(&noisy, 300, 200, 100, 100).to_image(), "{backend:?}");
        }
    }
}

/// Whether the disc's image centre is outside `r`.
fn s_outside(s: &FrameSpec, r: Rect) -> bool {
    let c = s.disc_px();
    c[0] < r.x as f64 || c[1] < r.y as f64 || c[0] > (r.x + r.w) as f64 || c[1] > (r.y + r.h) as f64
}

/// The pixels of a batch's window `got` that are not the full render's `want` (window `r` of
/// its frame): every pixel; or, when the batch rendered only the disc's `part` (frame
/// pixels), every pixel of the part, and outside it a grey pixel may come back any grey.
fn window_diff(got: &RgbaImage, want: &RgbaImage, r: Rect, part: Option<Rect>) -> usize {
    let grey = |p: &image::Rgba<u8>| p[0] == p[1] && p[1] == p[2];
    let inside = |x: u32, y: u32| part.is_some_and(|p| p.contains(&Rect { x: r.x + x, y: r.y + y, w: 1, h: 1 }));
    got.enumerate_pixels()
        .zip(want.pixels())
        .filter(|((x, y, a), b)| match part.is_some() && !inside(*x, *y) && grey(b) {
            true => !grey(a),
            false => a != b,
        })
        .count()
}

/// The 100×100 window about the disc's image `c`, inside the 640×480 frame.
fn window_about(c: Vector2<f64>) -> Rect {
    Rect {
        x: (c[0] - 50.0).round().clamp(0.0, 540.0) as u32,
        y: (c[1] - 50.0).round().clamp(0.0, 380.0) as u32,
        w: 100,
        h: 100,
    }
}

/// A batch's window of `job` against the same window of its full render: how many pixels
/// differ ([`window_diff`]: only the disc's part counts when the batch rendered only that, as it
/// does when the part fits a slot), whether it rendered only that, and the full render's window.
fn batch_diff(
    gpu: &Gpu,
    single: &mut Renderer,
    batch: &smc_servo::vision::render::WindowBatch,
    job: &smc_servo::vision::render::WindowJob,
) -> (usize, bool, RgbaImage) {
    let full = render_full(gpu, single, &job.spec);
    let r = job.rect;
    let want = image::imageops::crop_imm(&full, r.x, r.y, r.w, r.h).to_image();
    let got = batch.window(job).unwrap();
    assert_eq!(got.dimensions(), (r.w, r.h));
    let part = job.spec.disc_px_bounds(640, 480).and_then(|d| d.intersect(&r));
    let only_disc = job.only_disc && part.is_none_or(|p| p.w <= 100 && p.h <= 100);
    let only = only_disc.then(|| part.unwrap_or(Rect { x: 0, y: 0, w: 0, h: 0 }));
    (window_diff(&got, &want, r, only), only_disc, want)
}

/// Only the disc is coloured: outside `FrameSpec::disc_px_bounds` every pixel is neutral grey
/// (R = G = B, redness 0), whatever the pose, ψ, or a skewed, anisotropic K_p; inside, some
/// pixel is red. (A batch renders a tracking window only there: `Tracking::weighing_part`.)
#[test]
fn colour_only_within_the_disc_reach() {
    use nalgebra::Matrix2;
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut rng = Rng::new(9, 4);
        for case in 0..24 {
            let theta = [(rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI, 0.4 + rng.uniform() * 2.4];
            let mut s = spec(theta, (rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI);
            if case % 3 == 1 {
                // Skewed and stretched: the bound must hold beyond a rotation and a scale.
                let m =
                    Matrix2::new(1.0 + rng.uniform(), rng.uniform() - 0.5, 0.3 * rng.uniform(), 0.5 + rng.uniform());
                s.projection.kp *= m;
            }
            let img = render_full(&gpu, &mut r, &s);
            let bounds = s.disc_px_bounds(640, 480);
            let mut red = 0;
            for (i, j, p) in img.enumerate_pixels() {
                let inside = bounds.is_some_and(|b| b.contains(&Rect { x: i, y: j, w: 1, h: 1 }));
                if !inside {
                    assert!(
                        p[0] == p[1] && p[1] == p[2],
                        "{backend:?} case {case}: pixel ({i}, {j}) {p:?} outside {bounds:?}"
                    );
                } else if p[0] > p[1].max(p[2]) {
                    red += 1;
                }
            }
            let t = s.disc_px();
            if (30.0..610.0).contains(&t[0]) && (30.0..450.0).contains(&t[1]) {
                assert!(red > 0, "{backend:?} case {case}: no red inside {bounds:?}");
            }
        }
    }
}

/// A window rendered in a batch (any slot, any neighbours, cameras at different ψ, windows cut
/// by the frame's border, whole frames and windows larger than a slot, a camera changing between
/// batches) has the bytes of the same window of a full render of its frame; one that wants only
/// what the disc colours (a window or a whole frame), those bytes, the rest grey.
#[test]
fn batched_windows_equal_full_renders() {
    use smc_servo::vision::render::{WindowBatch, WindowJob};
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut single = Renderer::new(&gpu, 640, 480).unwrap();
        let slots = 13; // not a multiple of the atlas's columns
        let mut batch = WindowBatch::new(&gpu, (640, 480), (100, 100), slots).unwrap();
        let mut rng = Rng::new(77, 3);
        let psis: Vec<f64> = (0..slots).map(|_| (rng.uniform() - 0.5) * std::f64::consts::TAU).collect();
        for round in 0..4 {
            let mut jobs = Vec::new();
            for (slot, &psi0) in psis.iter().enumerate() {
                // Some slots sit a round out; slot 2's camera turns every round.
                if (slot + round) % 5 == 4 {
                    continue;
                }
                let psi = if slot == 2 { psi0 + 0.3 * round as f64 } else { psi0 };
                let s = spec([rng.uniform() * 1.2, 1.2 + rng.uniform() * 1.2], psi);
                let rect = window_about(s.disc_px());
                // A window cut by the border, a whole frame (acquisition), one larger than a slot.
                let rect = match slot {
                    5 => Rect { x: 600, y: 0, w: 40, h: 71 },
                    7 => Rect { x: 0, y: 0, w: 640, h: 480 },
                    9 => Rect { x: 200, y: 150, w: 150, h: 120 },
                    _ => rect,
                };
                // Some windows want only what the disc colours (a tracker's, when nothing else
                // is red).
                let only_disc = (slot + round) % 3 == 1;
                jobs.push(WindowJob { slot, spec: s, rect, only_disc });
            }
            batch.render(&gpu, &jobs).unwrap();
            for job in &jobs {
                let (diff, only_disc, want) = batch_diff(&gpu, &mut single, &batch, job);
                let grey = |p: &image::Rgba<u8>| p[0] == p[1] && p[1] == p[2];
                assert_eq!(diff, 0, "{backend:?} round {round} slot {}: {diff} pixels differ", job.slot);
                if only_disc {
                    let coloured = want.pixels().filter(|p| !grey(p)).count();
                    assert!(coloured > 0 || s_outside(&job.spec, job.rect), "{backend:?} slot {}: no disc", job.slot);
                }
            }
        }
        // Bad jobs are errors, not panics.
        let s = spec([0.6, 2.2], 0.0);
        assert!(batch.render(&gpu, &[WindowJob::whole(slots, s, Rect { x: 0, y: 0, w: 10, h: 10 })]).is_err());
        assert!(batch.render(&gpu, &[WindowJob::whole(0, s, Rect { x: 600, y: 0, w: 100, h: 10 })]).is_err());
    }
}

/// A batch draws each arm shape only where it can show (a link under the disc is left out
/// where the disc covers it fully), and its windows are still their frames' bytes: random
/// poses, cameras (0.2–2.5 px/mm, rotated, sheared, mirrored), looks (discs of 4–40 mm, second
/// links of 2–40 mm half-width, wider than the disc too) and windows (whole, only the disc's
/// part, cut by the frame's border), on every backend.
#[test]
fn batched_windows_of_any_look_and_camera_equal_full_renders() {
    use nalgebra::Matrix2;
    use smc_servo::camera::Projection;
    use smc_servo::vision::render::{WindowBatch, WindowJob};
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut single = Renderer::new(&gpu, 640, 480).unwrap();
        let slots = 24;
        let mut batch = WindowBatch::new(&gpu, (640, 480), (100, 100), slots).unwrap();
        let mut rng = Rng::new(41, 2);
        let (mut whole, mut parts) = (0, 0);
        for round in 0..5 {
            let mut jobs = Vec::new();
            for slot in 0..slots {
                let mut s = spec([rng.uniform() * 6.3, 0.3 + rng.uniform() * 2.6], rng.uniform() * 6.3);
                let (sx, sy) = (0.2 + rng.uniform() * 2.3, 0.2 + rng.uniform() * 2.3);
                let (c, sn) = ((rng.uniform() * 6.3).cos(), (rng.uniform() * 6.3).sin());
                let mirror = if (slot + round) % 5 == 2 { -1.0 } else { 1.0 };
                let kp =
                    Matrix2::new(sx, (rng.uniform() - 0.5) * 0.6 * sx, 0.0, sy * mirror) * Matrix2::new(c, -sn, sn, c);
                // The disc anywhere in the frame, a few near or past its border.
                let at = Vector2::new(rng.uniform() * 700.0 - 30.0, rng.uniform() * 540.0 - 30.0);
                s.projection = Projection::affine(kp, at - kp * s.wrist);
                s.look.disc_radius = 4.0 + rng.uniform() * 36.0;
                s.look.link2_half_width = 2.0 + rng.uniform() * 38.0;
                let rect = window_about(s.disc_px());
                jobs.push(WindowJob { slot, spec: s, rect, only_disc: rng.uniform() < 0.5 });
            }
            batch.render(&gpu, &jobs).unwrap();
            for job in &jobs {
                let (diff, only_disc, _) = batch_diff(&gpu, &mut single, &batch, job);
                assert_eq!(
                    diff, 0,
                    "{backend:?} round {round} slot {} ({:?}): {diff} pixels differ",
                    job.slot, job.spec
                );
                match only_disc {
                    true => parts += 1,
                    false => whole += 1,
                }
            }
        }
        assert!(whole > 30 && parts > 30, "{whole} whole windows, {parts} parts");
    }
}

/// A batch whose parts fill more than one shelf of the atlas (more windows than fit across it,
/// whole windows and only the disc's parts of several heights, in any order) gives each window
/// the bytes of its frame's.
#[test]
fn a_batch_of_more_windows_than_the_atlas_is_wide_gives_each_its_frames_bytes() {
    use smc_servo::vision::render::{WindowBatch, WindowJob};
    let gpu = common::gpu_or_skip!();
    let across = (gpu.device.limits().max_texture_dimension_2d / 100) as usize;
    let slots = (across * 3 / 2).min(WindowBatch::max_slots(&gpu));
    let mut single = Renderer::new(&gpu, 640, 480).unwrap();
    let mut batch = WindowBatch::new(&gpu, (640, 480), (100, 100), slots).unwrap();
    let mut rng = Rng::new(5, 8);
    // A few frames, each with its full render, shared by many slots.
    let specs: Vec<FrameSpec> =
        (0..5).map(|_| spec([rng.uniform() * 1.2, 1.2 + rng.uniform() * 1.2], (rng.uniform() - 0.5) * 6.0)).collect();
    let fulls: Vec<RgbaImage> = specs.iter().map(|s| render_full(&gpu, &mut single, s)).collect();
    let mut jobs = Vec::new();
    for slot in 0..slots {
        let k = (rng.uniform() * specs.len() as f64) as usize % specs.len();
        let c = specs[k].disc_px();
        let (w, h) = (100, 40 + (rng.uniform() * 61.0) as u32);
        let rect = Rect {
            x: (c[0] - w as f64 / 2.0 + (rng.uniform() - 0.5) * 30.0).round().clamp(0.0, (640 - w) as f64) as u32,
            y: (c[1] - h as f64 / 2.0 + (rng.uniform() - 0.5) * 30.0).round().clamp(0.0, (480 - h) as f64) as u32,
            w,
            h,
        };
        jobs.push((k, WindowJob { slot, spec: specs[k], rect, only_disc: rng.uniform() < 0.3 }));
    }
    // The parts' widths (the disc's part of a window that wants only it) overflow one shelf.
    let width: u32 = jobs
        .iter()
        .map(|(_, j)| match j.only_disc {
            true => j.spec.disc_px_bounds(640, 480).and_then(|d| d.intersect(&j.rect)).map_or(0, |p| p.w),
            false => j.rect.w,
        })
        .sum();
    assert!(width as usize > across * 100, "{slots} parts of {width} px fit one shelf");
    for round in 0..2 {
        // The second round in another order: other parts share the shelves.
        if round == 1 {
            jobs.reverse();
        }
        let batch_jobs: Vec<WindowJob> = jobs.iter().map(|(_, j)| *j).collect();
        batch.render(&gpu, &batch_jobs).unwrap();
        for (k, job) in &jobs {
            let r = job.rect;
            let want = image::imageops::crop_imm(&fulls[*k], r.x, r.y, r.w, r.h).to_image();
            let got = batch.window(job).unwrap();
            let part = job.spec.disc_px_bounds(640, 480).and_then(|d| d.intersect(&r));
            let only = job.only_disc.then(|| part.unwrap_or(Rect { x: 0, y: 0, w: 0, h: 0 }));
            let diff = window_diff(&got, &want, r, only);
            assert_eq!(
                diff, 0,
                "round {round} slot {} ({r:?}, only the disc: {}): {diff} pixels differ",
                job.slot, job.only_disc
            );
        }
    }
}

/// A renderer that has drawn other frames (other poses, windows, noise on and off, the camera
/// turned) gives the bytes of a fresh one: it restores the background only where an arm was,
/// and that must be everywhere an arm was.
#[test]
fn a_used_renderer_renders_like_a_fresh_one() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut used = Renderer::new(&gpu, 640, 480).unwrap();
        let mut rng = Rng::new(31, 2);
        for step in 0..40 {
            let psi = if step % 13 == 12 { 1.0 + rng.uniform() } else { 0.4 };
            let mut s = spec([rng.uniform() * 1.5, 0.6 + rng.uniform() * 2.0], psi);
            if rng.uniform() < 0.5 {
                s.noise_sigma = 4.0;
                s.seed = 2;
                s.frame = step;
            }
            let c = s.disc_px();
            let rect = match step % 3 {
                0 => used.full_rect(),
                _ => Rect {
                    x: (c[0] - 50.0).round().clamp(0.0, 540.0) as u32,
                    y: (c[1] - 50.0).round().clamp(0.0, 380.0) as u32,
                    w: 100,
                    h: 100,
                },
            };
            used.render(&gpu, &s, Some(rect)).unwrap();
            let got = used.read_rect(&gpu, rect).unwrap();
            let mut fresh = Renderer::new(&gpu, 640, 480).unwrap();
            let full = render_full(&gpu, &mut fresh, &s);
            let want = image::imageops::crop_imm(&full, rect.x, rect.y, rect.w, rect.h).to_image();
            let diff = got.pixels().zip(want.pixels()).filter(|(a, b)| a != b).count();
            assert_eq!(diff, 0, "{backend:?} step {step}: {diff} pixels differ");
        }
    }
}

/// Renderers and batches on one device draw with its one set of pipelines (`Gpu::shared`: a CPU
/// driver compiles a pipeline's shaders at its first draws), and a renderer made on a device
/// whose pipelines have drawn many frames — affine and through a lens, whole and windows —
/// gives the bytes of one on a device opened anew.
#[test]
fn renderers_on_one_device_share_its_pipelines_and_render_a_new_devices_bytes() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let lens = scenario::builtin("paper")
        .unwrap()
        .with_overrides(&[
            "camera.model=\"pinhole\"".into(),
            "camera.tilt=[0.3, -0.25]".into(),
            "camera.distortion=[-0.2, 0.03, 0.001, -0.001, 0.0]".into(),
        ])
        .unwrap();
    for (backend, gpu) in common::backends(common::test_name!()) {
        // One object per type and device, made once.
        let made = AtomicUsize::new(0);
        let a = gpu.shared(|| 7u32 + made.fetch_add(1, Ordering::Relaxed) as u32);
        let b = gpu.shared(|| 70u32 + made.fetch_add(1, Ordering::Relaxed) as u32);
        let c = gpu.shared(|| 9u64 + made.fetch_add(1, Ordering::Relaxed) as u64);
        assert!(std::sync::Arc::ptr_eq(&a, &b) && *b == 7 && *c == 10, "{backend:?}: {a} {b} {c}");
        assert_eq!(made.load(Ordering::Relaxed), 2);
        let mut rng = Rng::new(5, 1);
        let mut used = Renderer::new(&gpu, 640, 480).unwrap();
        let mut specs = Vec::new();
        for step in 0..24 {
            let theta = Vector2::new(rng.uniform() * 1.5, 0.6 + rng.uniform() * 2.0);
            let psi = 0.3 + rng.uniform();
            let mut s = match step % 2 {
                0 => spec([theta[0], theta[1]], psi),
                _ => FrameSpec::new(&lens.arm(), theta, lens.camera().projection(psi)),
            };
            s.noise_sigma = 4.0;
            s.seed = 3;
            s.frame = step;
            let c = s.disc_px();
            let window = Rect {
                x: (c[0] - 50.0).round().clamp(0.0, 540.0) as u32,
                y: (c[1] - 50.0).round().clamp(0.0, 380.0) as u32,
                w: 100,
                h: 100,
            };
            used.render(&gpu, &s, Some(window)).unwrap();
            used.read_rect(&gpu, window).unwrap();
            render_full(&gpu, &mut used, &s);
            specs.push(s);
        }
        let other = Gpu::open(backend).unwrap();
        let (mut second, mut fresh) =
            (Renderer::new(&gpu, 640, 480).unwrap(), Renderer::new(&other, 640, 480).unwrap());
        for (k, s) in specs.iter().enumerate() {
            let (got, want) = (render_full(&gpu, &mut second, s), render_full(&other, &mut fresh, s));
            let diff = got.pixels().zip(want.pixels()).filter(|(a, b)| a != b).count();
            assert_eq!(diff, 0, "{backend:?} frame {k}: {diff} pixels differ");
        }
    }
}
