//! Tracker tests: GPU and CPU moments bit for bit on both drivers, accuracy against the
//! analytic truth, window clamping, lost targets, distractors, look-alikes and the loop's
//! expectation (the disc's looks — light and shape — are `tracker_looks`').

use crate::common;
use image::{Rgba, RgbaImage};
use nalgebra::Vector2;

use smc_servo::rng::Rng;
use smc_servo::scenario;
use smc_servo::vision::gpu::Gpu;
use smc_servo::vision::rect::Rect;
use smc_servo::vision::render::Renderer;
use smc_servo::vision::scene::FrameSpec;
use smc_servo::vision::tracker::{GpuMoments, Status, Tracker, TrackerConfig, moments_cpu};

/// A random state whose disc lies well inside the frame.
fn random_spec(rng: &mut Rng) -> FrameSpec {
    let sc = scenario::builtin("paper").unwrap();
    loop {
        let pi = std::f64::consts::PI;
        let theta = Vector2::new((rng.uniform() * 2.0 - 1.0) * pi, 0.4 + rng.uniform() * 2.4);
        let psi = (rng.uniform() * 2.0 - 1.0) * pi;
        let s = FrameSpec::new(&sc.arm(), theta, sc.camera().projection(psi));
        let t = s.disc_px();
        if t[0] > 60.0 && t[0] < 580.0 && t[1] > 60.0 && t[1] < 420.0 {
            return s;
        }
    }
}

#[test]
fn gpu_and_cpu_moments_are_bit_identical() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let mut r = Renderer::new(&gpu, 640, 480).unwrap();
        let mut g = GpuMoments::new(&gpu, r.texture()).unwrap();
        let mut rng = Rng::new(3, 3);
        for n in 0..24 {
            let mut s = random_spec(&mut rng);
            s.noise_sigma = 8.0;
            s.seed = 11;
            s.frame = n;
            r.render(&gpu, &s, None).unwrap();
            let full = r.read_full(&gpu).unwrap();
            let t = s.disc_px();
            let tracker = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
            let mut rects = vec![
                tracker.window_at(t[0], t[1]),
                tracker.window_at(t[0] + 30.0, t[1] - 20.0),
                tracker.window_at(-10.0, -10.0),
                tracker.window_at(700.0, 500.0),
                Rect { x: 17, y: 33, w: 37, h: 91 },
            ];
            rects.push(Rect { x: 0, y: 0, w: 640, h: 256 });
            for rect in rects {
                let tau = 40;
                let cpu = moments_cpu(&full, (0, 0), rect, tau);
                let gpu_m = g.moments(&gpu, rect, tau).unwrap();
                assert_eq!(cpu, gpu_m, "{backend:?} frame {n} window {rect:?}");
                // The CPU path on a window read back alone gives the same integers too.
                if rect.w <= 256 && rect.h <= 256 {
                    let win = r.read_rect(&gpu, rect).unwrap();
                    assert_eq!(moments_cpu(&win, (rect.x, rect.y), rect, tau), cpu);
                }
            }
        }
    }
}

fn accuracy(gpu: &Gpu, sigma: f64, n: usize) -> (f64, f64) {
    let mut r = Renderer::new(gpu, 640, 480).unwrap();
    let mut rng = Rng::new(8, 1);
    let (mut se, mut max) = (0.0, 0.0f64);
    for k in 0..n {
        let mut s = random_spec(&mut rng);
        s.noise_sigma = sigma;
        s.seed = 2;
        s.frame = k as u64;
        r.render(gpu, &s, None).unwrap();
        let frame = r.read_full(gpu).unwrap();
        let t = s.disc_px();
        // Window path: a window placed from a prediction a few px off.
        let mut tr = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        tr.start_at(t[0] + rng.uniform() * 10.0 - 5.0, t[1] + rng.uniform() * 10.0 - 5.0);
        let track = tr.update(&frame).unwrap();
        assert_eq!(track.status, Status::Ok, "{:?}", track.reason);
        // Acquisition path.
        let mut acq = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        let a = acq.update(&frame).unwrap();
        assert_eq!(a.status, Status::Acquired, "{:?}", a.reason);
        for c in [track.centroid.unwrap(), a.centroid.unwrap()] {
            let e = ((c.0 - t[0]).powi(2) + (c.1 - t[1]).powi(2)).sqrt();
            se += e * e;
            max = max.max(e);
        }
    }
    ((se / (2 * n) as f64).sqrt(), max)
}

#[test]
fn centroid_accuracy_against_the_analytic_truth() {
    for (backend, gpu) in common::backends(common::test_name!()) {
        let (rms0, max0) = accuracy(&gpu, 0.0, 50);
        let (rms8, max8) = accuracy(&gpu, 8.0, 50);
        eprintln!("{backend:?}: noise-free rms {rms0:.4} max {max0:.4} px; σ = 8: rms {rms8:.4} max {max8:.4} px");
        // Measured on both drivers: noise-free max 0.0216 px; σ = 8: rms 0.0376, max 0.0773 px.
        assert!(max0 <= 0.03, "{backend:?}: noise-free max error {max0}");
        assert!(rms8 <= 0.06 && max8 <= 0.12, "{backend:?}: σ = 8 rms {rms8} max {max8}");
    }
}

/// The servo's short probe (`smc_control::servo`), as image motion: `speed` px a frame along
/// x for 5 frames, back for 5, then along y; at the k-th probed frame, the offset from where the probe began.
pub(crate) fn probed(k: u64, speed: f64) -> (f64, f64) {
    let cycle = k % 20;
    let along = |j: u64| if j <= 5 { j as f64 } else { (10 - j.min(10)) as f64 };
    if cycle < 10 { (speed * along(cycle), 0.0) } else { (0.0, speed * along(cycle - 10)) }
}

/// A synthetic frame: grey, with red discs (centre, radius) painted with exact coverage by 4×4
/// supersampling.
pub(crate) fn synthetic(discs: &[((f64, f64), f64)]) -> RgbaImage {
    let mut img = RgbaImage::from_pixel(640, 480, Rgba([180, 180, 180, 255]));
    for &(c, r) in discs {
        paint_ellipse(&mut img, c, r, 1.0, 0.0);
    }
    img
}

/// Paint a red ellipse on `img` as [`synthetic`] paints a disc: centre c, major semi-axis a,
/// axis ratio q (≤ 1), the major axis at `angle` rad from x (q = 1 and angle 0: the disc of
/// radius a).
pub(crate) fn paint_ellipse(img: &mut RgbaImage, (cx, cy): (f64, f64), a: f64, q: f64, angle: f64) {
    let (b, (c, s)) = (a * q, (angle.cos(), angle.sin()));
    let round = q == 1.0 && angle == 0.0;
    let (x0, x1) = ((cx - a - 1.0).max(0.0) as u32, ((cx + a + 2.0) as u32).min(img.width()));
    let (y0, y1) = ((cy - a - 1.0).max(0.0) as u32, ((cy + a + 2.0) as u32).min(img.height()));
    for y in y0..y1 {
        for x in x0..x1 {
            let mut cov = 0.0;
            for sy in 0..4 {
                for sx in 0..4 {
                    let (dx, dy) = (x as f64 + (sx as f64 + 0.5) / 4.0 - cx, y as f64 + (sy as f64 + 0.5) / 4.0 - cy);
                    let inside = match round {
                        true => dx.powi(2) + dy.powi(2) <= a * a,
                        false => {
                            let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
                            (u / a).powi(2) + (v / b).powi(2) <= 1.0
                        }
                    };
                    cov += inside as u8 as f64 / 16.0;
                }
            }
            let p = img.get_pixel_mut(x, y);
            let mix = |v: u8, to: f64| (v as f64 * (1.0 - cov) + to * cov).round() as u8;
            *p = Rgba([mix(p[0], 220.0), mix(p[1], 30.0), mix(p[2], 30.0), 255]);
        }
    }
}

#[test]
fn window_is_clamped_at_every_border_and_corner() {
    let t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    for (x, y, want) in [
        (320.0, 240.0, (270, 190)),
        (10.0, 240.0, (0, 190)),
        (635.0, 240.0, (540, 190)),
        (320.0, 3.0, (270, 0)),
        (320.0, 479.0, (270, 380)),
        (-500.0, -500.0, (0, 0)),
        (1e9, -3.0, (540, 0)),
        (-1.0, 1e9, (0, 380)),
        (900.0, 900.0, (540, 380)),
        (f64::NAN, f64::INFINITY, (0, 380)),
    ] {
        let r = t.window_at(x, y);
        assert_eq!((r.x, r.y, r.w, r.h), (want.0, want.1, 100, 100), "at ({x}, {y})");
    }
}

#[test]
fn disc_partly_outside_the_frame_is_lost_not_biased() {
    for (cx, cy) in [(3.0, 240.0), (320.0, 478.0), (639.0, 0.5)] {
        let img = synthetic(&[((cx, cy), 14.0)]);
        // Acquisition refuses a blob cut by the frame's edge.
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        let a = t.update(&img).unwrap();
        assert_eq!(a.status, Status::Lost, "acquire at ({cx}, {cy})");
        assert!(a.centroid.is_none());
        // A window clamped at the edge sees the blob on its border.
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        t.start_at(cx, cy);
        let w = t.update(&img).unwrap();
        assert_eq!(w.status, Status::Lost, "window at ({cx}, {cy}): {:?}", w.reason);
    }
    // Entirely inside but touching the window's own border (window placed off-centre).
    let img = synthetic(&[((300.0, 240.0), 14.0)]);
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    t.start_at(300.0 + 45.0, 240.0);
    assert_eq!(t.update(&img).unwrap().status, Status::Lost);
}

#[test]
fn distractors_are_handled_as_documented() {
    let disc = ((300.0, 240.0), 14.0);
    // A smaller red blob elsewhere is not taken at acquisition.
    let img = synthetic(&[disc, ((500.0, 100.0), 9.0)]);
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    let a = t.update(&img).unwrap();
    let c = a.centroid.unwrap();
    assert_eq!(a.status, Status::Acquired);
    assert!((c.0 - 300.0).abs() < 0.05 && (c.1 - 240.0).abs() < 0.05, "{c:?}");
    // … nor in the window (it is outside it).
    let w = t.update(&img).unwrap();
    assert_eq!(w.status, Status::Ok);
    assert!((w.centroid.unwrap().0 - 300.0).abs() < 0.05);
    // A larger red blob entering the window (CPU path: the window's pixels are at hand): the
    // disc's own blob is taken, its centroid exact — never a blended one.
    let img2b = synthetic(&[disc, ((340.0, 280.0), 22.0)]);
    let l = t.update(&img2b).unwrap();
    assert_eq!(l.status, Status::Ok, "{:?}", l.reason);
    let c = l.centroid.unwrap();
    assert!((c.0 - 300.0).abs() < 0.05 && (c.1 - 240.0).abs() < 0.05, "{c:?}");
    // Merged with the disc: lost; the next frame re-acquires the blob whose mass and shape
    // match the disc's.
    let merged = synthetic(&[disc, ((318.0, 240.0), 9.0)]);
    let l = t.update(&merged).unwrap();
    assert_eq!(l.status, Status::Lost, "{:?}", l.centroid);
    assert!(l.centroid.is_none());
    let img2 = synthetic(&[disc, ((330.0, 250.0), 9.0), ((500.0, 300.0), 25.0)]);
    let again = t.update(&img2).unwrap();
    assert_eq!(again.status, Status::Acquired);
    let c = again.centroid.unwrap();
    assert!((c.0 - 300.0).abs() < 0.05 && (c.1 - 240.0).abs() < 0.05, "re-acquired {c:?}");
}

#[test]
fn empty_frame_is_lost_without_nan() {
    let img = synthetic(&[]);
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    let a = t.update(&img).unwrap();
    assert_eq!(a.status, Status::Lost);
    assert!(a.centroid.is_none());
    t.start_at(320.0, 240.0);
    let w = t.update(&img).unwrap();
    assert_eq!((w.status, w.m00), (Status::Lost, 0));
    let m = moments_cpu(&img, (0, 0), Rect { x: 0, y: 0, w: 100, h: 100 }, 40);
    assert!(m.centroid().is_none());
}

#[test]
fn bad_windows_are_errors() {
    assert!(Tracker::new(TrackerConfig { window: 500, ..Default::default() }, 640, 480).is_err());
    assert!(Tracker::new(TrackerConfig { window: 0, ..Default::default() }, 640, 480).is_err());
}

/// `synthetic`, with the left part of the disc at `centre` (radius `r`) up to x = `upto` hidden
/// by neutral grey.
pub(crate) fn hide_left(mut img: RgbaImage, centre: (f64, f64), r: f64, upto: f64) -> RgbaImage {
    let (x0, x1) = ((centre.0 - r - 3.0) as u32, upto as u32);
    for y in (centre.1 - r - 3.0) as u32..(centre.1 + r + 3.0) as u32 {
        for x in x0..x1 {
            img.put_pixel(x, y, Rgba([128, 128, 128, 255]));
        }
    }
    img
}

/// After a loss the target is looked for where it can be: a look-alike far from where the disc
/// was is refused for as long as the disc is hidden, wholly or in part (its red weight where the
/// disc was is not the disc's shape), and the disc is taken again where it comes back. A lone
/// disc that jumped less than a window's side after a one-frame loss (the camera turned, as in
/// the paper's run) is taken.
#[test]
fn a_look_alike_far_from_the_lost_target_is_refused() {
    for (disc, alike) in
        [((300.0, 240.0), (450.0, 300.0)), ((200.0, 200.0), (200.0, 360.0)), ((420.0, 260.0), (300.0, 100.0))]
    {
        for half in [false, true] {
            let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
            for k in 0..4 {
                let c = (disc.0 + 0.7 * k as f64, disc.1);
                assert!(t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some());
            }
            let last = (disc.0 + 2.1, disc.1);
            for k in 0..40 {
                let img = match half {
                    true => hide_left(synthetic(&[(last, 14.0), (alike, 14.0)]), last, 14.0, last.0),
                    false => synthetic(&[(alike, 14.0)]),
                };
                let tr = t.update(&img).unwrap();
                assert_eq!(tr.status, Status::Lost, "{disc:?} half {half}, frame {k}: took {:?}", tr.centroid);
            }
            let back = t.update(&synthetic(&[(last, 14.0), (alike, 14.0)])).unwrap();
            let c = back.centroid.unwrap();
            assert!((c.0 - last.0).abs() < 0.05 && (c.1 - last.1).abs() < 0.05, "{disc:?}: back at {c:?}");
        }
    }
    // The camera jumps: one frame without the disc, then the disc alone 84 px away.
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    for k in 0..3 {
        t.update(&synthetic(&[((300.0 - 2.0 * k as f64, 290.0), 14.0)])).unwrap();
    }
    assert_eq!(t.update(&synthetic(&[])).unwrap().status, Status::Lost);
    let j = t.update(&synthetic(&[((374.0, 255.6), 14.0)])).unwrap();
    assert_eq!(j.status, Status::Acquired, "{:?}", j.reason);
}

/// Among blobs alike at the start the tracker does not guess: it reports the frames ambiguous
/// (the loop then probes) until one moves while the others stand still, and takes that one;
/// the others are remembered as look-alikes. If none moves within the confirmation, the
/// largest is taken.
#[test]
fn among_look_alikes_at_the_start_the_one_that_moves_is_the_disc() {
    for (a, b, a_moves) in [((300.0, 240.0), (450.0, 300.0), true), ((200.0, 350.0), (500.0, 120.0), false)] {
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        for _ in 0..3 {
            let tr = t.update(&synthetic(&[(a, 14.0), (b, 14.2)])).unwrap();
            assert!(tr.status == Status::Lost && tr.ambiguous, "{:?}", tr.reason);
        }
        let (a2, b2) = if a_moves { ((a.0 + 1.5, a.1), b) } else { (a, (b.0, b.1 - 1.5)) };
        let tr = t.update(&synthetic(&[(a2, 14.0), (b2, 14.2)])).unwrap();
        let want = if a_moves { a2 } else { b2 };
        let c = tr.centroid.unwrap();
        assert_eq!(tr.status, Status::Acquired);
        assert!((c.0 - want.0).abs() < 0.05 && (c.1 - want.1).abs() < 0.05, "took {c:?}, the mover is at {want:?}");
    }
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    let mut taken = None;
    for _ in 0..=smc_servo::vision::tracker::CONFIRM_FRAMES {
        taken = t.update(&synthetic(&[((300.0, 240.0), 14.0), ((450.0, 300.0), 14.5)])).unwrap().centroid;
    }
    let c = taken.expect("the largest is taken after the confirmation");
    assert!((c.0 - 450.0).abs() < 0.05, "{c:?}");
}

/// A look-alike of the disc's size crossing it, at several speeds and offsets: no frame is
/// measured more than 1 px off the disc (frames are lost while they merge), and the disc is
/// tracked again once they part.
#[test]
fn a_look_alike_crossing_the_disc_never_takes_its_place() {
    let disc = (320.0, 240.0);
    for (speed, dy, r) in [(2.0, 0.0, 14.0), (3.5, 6.0, 14.0), (1.0, -10.0, 10.0), (5.0, 3.0, 16.0)] {
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        t.update(&synthetic(&[(disc, 14.0)])).unwrap();
        let (mut lost, mut measured) = (0, 0);
        let mut x = disc.0 - 90.0;
        while x < disc.0 + 90.0 {
            let tr = t.update(&synthetic(&[(disc, 14.0), ((x, disc.1 + dy), r)])).unwrap();
            match tr.centroid {
                Some(c) => {
                    measured += 1;
                    let off = (c.0 - disc.0).hypot(c.1 - disc.1);
                    assert!(
                        off < 1.0,
                        "speed {speed}, dy {dy}, r {r}: measured {off:.2} px off with the look-alike at {x}"
                    );
                }
                None => lost += 1,
            }
            x += speed;
        }
        let end = t.update(&synthetic(&[(disc, 14.0), ((disc.0 + 95.0, disc.1 + dy), r)])).unwrap();
        assert!(end.centroid.is_some(), "speed {speed}: not tracked again ({:?})", end.reason);
        assert!(lost > 0 && measured > lost, "speed {speed}, dy {dy}: {lost} lost, {measured} measured");
    }
}

/// After a loss longer than coasting can explain, the target is searched for in the whole
/// frame and never given up: a single look-alike standing still is never taken (the frames are
/// ambiguous, so the loop probes, for as long as it stands still); when the disc comes back far
/// away beside it, the one that moves (with the probe) is taken — wherever it is, for losses of
/// several lengths.
/// The disc merged with a look-alike (the arm came to rest on it once coasting ended): lost
/// with the merge's reason, and once the loss is longer than coasting can carry the loop
/// ([`GATE_FRAMES`]) ambiguous, so that the loop probes and the disc moves out of the merge —
/// never before, and the disc is taken back once it has.
#[test]
fn a_disc_left_merged_with_a_look_alike_asks_for_the_probe() {
    use smc_servo::vision::tracker::{GATE_FRAMES, MERGED};
    for (disc, gap) in [((300.0, 240.0), 18.0), ((420.0, 200.0), 24.0), ((150.0, 330.0), 10.0)] {
        let cfg = TrackerConfig { camera_fixed: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        for k in 0..4 {
            let c = (disc.0 + 0.7 * k as f64, disc.1);
            assert!(t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some());
        }
        let at = (disc.0 + 2.1, disc.1);
        let alike = (at.0 + gap, at.1 + 3.0);
        for k in 0..GATE_FRAMES + 20 {
            // The loop's dead reckoning: the arm at rest where the disc is.
            t.expect(Some((at.0 + 0.8, at.1 - 0.5)));
            let tr = t.update(&synthetic(&[(at, 14.0), (alike, 14.0)])).unwrap();
            assert_eq!(tr.status, Status::Lost, "{disc:?}: frame {k}");
            if k > 1 {
                assert_eq!(tr.reason, Some(MERGED), "{disc:?}: frame {k}");
            }
            // (The first lost frame is the window's; the loss counts from it.)
            assert_eq!(tr.ambiguous, k >= GATE_FRAMES, "{disc:?}: frame {k}: ambiguous {}", tr.ambiguous);
        }
        // The probe moves the disc out of the merge.
        let mut taken = None;
        for k in 0..40 {
            let c = (at.0 - 1.5 * k as f64, at.1 - 0.5 * k as f64);
            t.expect(Some((c.0 + 1.0, c.1 + 0.7)));
            if let Some(got) = t.update(&synthetic(&[(c, 14.0), (alike, 14.0)])).unwrap().centroid {
                assert!((got.0 - c.0).hypot(got.1 - c.1) < 0.05, "{disc:?}: took {got:?}, the disc at {c:?}");
                taken = Some(k);
                break;
            }
        }
        assert!(taken.is_some(), "{disc:?}: the disc never taken back");
    }
}

#[test]
fn after_a_long_loss_only_a_candidate_that_moves_is_taken() {
    for (disc, alike, back, lost) in [
        ((300.0, 240.0), (560.0, 400.0), (120.0, 90.0), 120),
        ((420.0, 260.0), (80.0, 60.0), (500.0, 420.0), 200),
        ((200.0, 300.0), (330.0, 120.0), (600.0, 80.0), 95),
    ] {
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        for k in 0..4 {
            let c = (disc.0 + 0.7 * k as f64, disc.1);
            assert!(t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some());
        }
        // Hidden, a look-alike far away standing still: never taken, ambiguous once the loss is long.
        let mut ambiguous = 0;
        for k in 0..lost + 60 {
            let tr = t.update(&synthetic(&[(alike, 14.0)])).unwrap();
            assert_eq!(tr.status, Status::Lost, "{disc:?}: frame {k} took {:?}", tr.centroid);
            ambiguous += tr.ambiguous as u32;
        }
        assert!(ambiguous >= 50, "{disc:?}: only {ambiguous} ambiguous frames");
        // The disc comes back far from where it was lost, and moves out and back with the probe;
        // the look-alike stands.
        let mut taken = None;
        for k in 0..40 {
            let o = probed(k, 1.0);
            let c = (back.0 + o.0, back.1 + o.1);
            let tr = t.update(&synthetic(&[(alike, 14.0), (c, 14.0)])).unwrap();
            if let Some(got) = tr.centroid {
                assert!(
                    (got.0 - c.0).abs() < 0.05 && (got.1 - c.1).abs() < 0.05,
                    "{disc:?}: took {got:?}, the disc at {c:?}"
                );
                taken = Some(k);
                break;
            }
        }
        assert!(taken.is_some_and(|k| k <= 31), "{disc:?}: the disc never taken ({taken:?})");
    }
}

/// A look-alike standing exactly where the disc vanished is followed without a jump (the image
/// alone cannot tell); once the loop doubts it ([`Tracker::doubt`]: it stopped answering the
/// commands) it is never taken again while it stands still, and the disc is taken back once it
/// moves — wherever it comes back. A doubted disc that moves again (a blocked arm, then the
/// probe) is taken back too.
#[test]
fn a_doubted_target_is_taken_back_only_once_it_moves() {
    for (disc, back, wait) in [((300.0, 240.0), (340.0, 200.0), 20), ((420.0, 260.0), (150.0, 380.0), 70)] {
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        let mut c = disc;
        for _ in 0..6 {
            c.0 += 0.8;
            assert!(t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some());
        }
        // The disc hidden, a look-alike where it was: followed, as the image allows.
        let twin = c;
        for _ in 0..5 {
            assert!(t.update(&synthetic(&[(twin, 14.0)])).unwrap().centroid.is_some());
        }
        t.doubt();
        for k in 0..wait {
            let tr = t.update(&synthetic(&[(twin, 14.0)])).unwrap();
            assert_eq!(tr.status, Status::Lost, "{disc:?}: frame {k} took {:?}", tr.centroid);
            assert!(tr.ambiguous && tr.reason.is_some(), "{disc:?}: frame {k} not ambiguous");
        }
        let mut taken = None;
        for k in 0..40 {
            let o = probed(k, 1.0);
            let c = (back.0 + o.0, back.1 - o.1);
            let tr = t.update(&synthetic(&[(twin, 14.0), (c, 14.0)])).unwrap();
            if let Some(got) = tr.centroid {
                assert!((got.0 - c.0).abs() < 0.05 && (got.1 - c.1).abs() < 0.05, "{disc:?}: took {got:?}, not {c:?}");
                taken = Some(k);
                break;
            }
        }
        assert!(taken.is_some_and(|k| k <= 31), "{disc:?}: the disc never taken back ({taken:?})");
    }
    // The disc itself doubted (its arm was blocked): taken back as soon as it moves.
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    let mut c = (250.0, 250.0);
    for _ in 0..6 {
        c.1 += 0.5;
        assert!(t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some());
    }
    t.doubt();
    for _ in 0..3 {
        assert_eq!(t.update(&synthetic(&[(c, 14.0)])).unwrap().status, Status::Lost);
    }
    let mut back = None;
    for k in 0..10 {
        c.0 += 1.2;
        if t.update(&synthetic(&[(c, 14.0)])).unwrap().centroid.is_some() {
            back = Some(k);
            break;
        }
    }
    assert!(back.is_some_and(|k| k <= 2), "the moving disc not taken back ({back:?})");
}

/// While the disc is hidden and a look-alike stands where it vanished, the loop's expectation
/// (`Tracker::expect`: the servo's dead reckoning) keeps the tracker off the look-alike, and
/// the disc is taken back on the first frame it shows where expected; without the expectation
/// the look-alike is taken. A lone disc that jumped far (the camera turned) is still taken
/// after a one-frame loss with the expectation beside where it was.
#[test]
fn the_loops_expectation_keeps_the_tracker_off_what_stayed_behind() {
    for (vx, vy, hidden) in [(1.2, 0.3, 45usize), (-0.8, 1.0, 60), (0.5, -1.4, 40)] {
        for expect in [true, false] {
            let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
            let at = |k: usize| (300.0 + vx * k as f64, 240.0 + vy * k as f64);
            for k in 0..10 {
                assert!(t.update(&synthetic(&[(at(k), 14.0)])).unwrap().centroid.is_some());
            }
            let vanished = at(9);
            let mut on_twin = 0;
            for k in 10..10 + hidden {
                t.expect(expect.then(|| at(k)));
                // The disc hidden; the look-alike where it vanished, once the disc has moved 30 px
                // on from it (an occluder that follows the disc uncovers it then).
                let d = (at(k).0 - vanished.0).hypot(at(k).1 - vanished.1);
                let frame = if d > 30.0 { synthetic(&[(vanished, 14.0)]) } else { synthetic(&[]) };
                if let Some(c) = t.update(&frame).unwrap().centroid {
                    on_twin += 1;
                    assert!(!expect, "taken at {c:?} although the loop expects the disc at {:?}", at(k));
                }
            }
            let k = 10 + hidden;
            t.expect(expect.then(|| at(k)));
            let back = t.update(&synthetic(&[(vanished, 14.0), (at(k), 14.0)])).unwrap();
            if expect {
                let c = back.centroid.unwrap_or_else(|| panic!("not taken back ({:?})", back.reason));
                assert!((c.0 - at(k).0).hypot(c.1 - at(k).1) < 0.3, "taken back at {c:?}, not {:?}", at(k));
            } else {
                assert!(on_twin > 0, "v ({vx}, {vy}): without the expectation the look-alike should be taken");
            }
        }
    }
    // The camera turned: one frame lost, then the lone disc 84 px away, the expectation beside
    // where it was (the servo does not know the camera turned).
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    for k in 0..10 {
        t.update(&synthetic(&[((300.0 + k as f64, 240.0), 14.0)])).unwrap();
    }
    t.update(&synthetic(&[])).unwrap();
    t.expect(Some((311.0, 240.0)));
    let c = t.update(&synthetic(&[((380.0, 280.0), 14.0)])).unwrap().centroid;
    assert!(c.is_some_and(|c| (c.0 - 380.0).hypot(c.1 - 280.0) < 0.3), "the jumped disc: {c:?}");
}

/// A frame's part, black elsewhere ([`SearchFrame`], what a batch's sub-env searches when only
/// the disc was drawn), gets the tracker's verdict on that whole frame: over runs of frames in
/// which a disc moves, jumps, leaves the frame and comes back, dims (τ follows a dark scene)
/// is cut by the frame's edge and is joined by a look-alike, the same tracks, next windows and thresholds frame by frame.
#[test]
fn a_frames_part_is_tracked_as_the_whole_black_frame() {
    use smc_servo::vision::tracker::SearchFrame;
    let mut rng = Rng::new(77, 5);
    let (mut searched, mut windows, mut dim) = (0, 0, 0);
    for run in 0..12 {
        let cfg = TrackerConfig::default();
        let (mut whole, mut part) = (Tracker::new(cfg, 640, 480).unwrap(), Tracker::new(cfg, 640, 480).unwrap());
        let mut c = (100.0 + 440.0 * rng.uniform(), 80.0 + 320.0 * rng.uniform());
        for k in 0..120 {
            c = match k % 40 {
                // (A jump, then off the frame for a while: whole-frame searches.)
                10 => (40.0 + 560.0 * rng.uniform(), 40.0 + 400.0 * rng.uniform()),
                20..=24 => (c.0 + 150.0, c.1),
                25 => (640.0 - 6.0 * rng.uniform(), c.1),
                _ => (c.0 + 4.0 * (rng.uniform() - 0.5), c.1 + 4.0 * (rng.uniform() - 0.5)),
            };
            c = (c.0.clamp(-200.0, 900.0), c.1.clamp(-50.0, 530.0));
            c = match k % 40 {
                26..=30 => (100.0 + 440.0 * rng.uniform(), 80.0 + 320.0 * rng.uniform()),
                // (Cut by the frame's right and bottom edges, most of it inside.)
                31..=34 => (633.0 + 3.0 * rng.uniform(), 100.0 + 280.0 * rng.uniform()),
                35..=37 => (100.0 + 440.0 * rng.uniform(), 473.0 + 3.0 * rng.uniform()),
                _ => c,
            };
            let mut frame = RgbaImage::new(640, 480);
            paint_ellipse(&mut frame, c, 13.0, 1.0, 0.0);
            if run % 3 == 1 && (50..70).contains(&k) {
                paint_ellipse(&mut frame, (c.0 + 40.0, c.1 + 5.0), 12.0, 1.0, 0.0);
            }
            // A dim scene in some runs (its redness a fifth: below τ but for the disc's core).
            let light = if run % 4 == 2 && (60..90).contains(&k) { 0.2 } else { 1.0 };
            frame.pixels_mut().for_each(|p| p.0[..3].iter_mut().for_each(|v| *v = (*v as f64 * light) as u8));
            // The part: the box of every pixel that is not black (a corner pixel when none is).
            let lit: Vec<(u32, u32)> =
                frame.enumerate_pixels().filter(|(_, _, p)| p.0 != [0; 4]).map(|(x, y, _)| (x, y)).collect();
            let b = lit.iter().fold(None, |b: Option<Rect>, &(x, y)| {
                let one = Rect { x, y, w: 1, h: 1 };
                Some(b.map_or(one, |b| b.union(&one)))
            });
            let b = b.unwrap_or(Rect { x: 639, y: 479, w: 0, h: 0 });
            let px = b.crop(&frame);
            let sf = SearchFrame::black_outside(&px, (b.x, b.y), (640, 480)).unwrap();
            let searching = whole.next_window().is_none();
            let (t0, t1) = (whole.update(&frame).unwrap(), part.update_search_frame(&sf).unwrap());
            assert_eq!(t0, t1, "run {run}, frame {k}: disc at {c:?}");
            assert_eq!(whole.threshold(), part.threshold(), "run {run}, frame {k}");
            searched += searching as u32;
            windows += !searching as u32;
            dim += (whole.threshold() != cfg.threshold) as u32;
        }
    }
    // Both kinds of frame, and the threshold lowered for a dark scene, were seen.
    assert!(searched > 100 && windows > 200 && dim > 0, "{searched} searches, {windows} windows, {dim} dim");
}
