//! The tracker's view of the disc's looks: a scene under other light (a dim frame's threshold,
//! a change of light that costs no frame), and its shape — a merge that the spread per mass
//! takes for the disc under a lens, a lone disc's own shape, a disc taken back when what was
//! learned of its shape no longer fits. The synthetic frames are `tracker`'s.

use image::RgbaImage;

use smc_servo::rng::Rng;
use smc_servo::vision::tracker::{Tracker, TrackerConfig};

use crate::tracker::{hide_left, paint_ellipse, synthetic};

/// A frame at `gain` of its light (every channel scaled, as the `illumination` fault does).
pub(crate) fn dimmed(mut img: RgbaImage, gain: f64) -> RgbaImage {
    for p in img.pixels_mut() {
        for c in 0..3 {
            p[c] = (p[c] as f64 * gain).round().clamp(0.0, 255.0) as u8;
        }
    }
    img
}

/// A dim frame's threshold (`dim_threshold`) lies above its noise and below the disc's red,
/// whatever the light and the noise: the tracker that found nothing at τ = 40 finds the disc
/// at it, within 0.75 px; a frame in normal light keeps τ = 40; a frame with no red has none.
#[test]
fn a_dim_frame_gets_a_threshold_between_its_noise_and_the_disc() {
    use smc_servo::vision::tracker::{blobs, dim_threshold};
    let mut rng = Rng::new(17, 3);
    let noisy = |img: &RgbaImage, sigma: f64, rng: &mut Rng| {
        let mut img = img.clone();
        for p in img.pixels_mut() {
            for ch in 0..3 {
                p[ch] = (p[ch] as f64 + sigma * rng.gaussian()).round().clamp(0.0, 255.0) as u8;
            }
        }
        img
    };
    for trial in 0..24 {
        // The disc's red 190·gain: 21–38 grey levels, under τ = 40.
        let gain = 0.11 + 0.09 * rng.uniform();
        let sigma = 1.0 + 3.0 * rng.uniform();
        let c = (120.0 + 400.0 * rng.uniform(), 100.0 + 280.0 * rng.uniform());
        let img = noisy(&dimmed(synthetic(&[(c, 14.0)]), gain), sigma, &mut rng);
        let what = format!("trial {trial}: gain {gain:.2}, σ {sigma:.1}");
        let tau = dim_threshold(&img).unwrap_or_else(|| panic!("{what}: no threshold"));
        assert!(tau < (190.0 * gain) as u8, "{what}: τ = {tau} not under the disc's red");
        // The same noise without the disc weighs nothing like a target at that τ.
        let empty = noisy(&dimmed(synthetic(&[]), gain), sigma, &mut rng);
        assert!(blobs(&empty, tau).iter().all(|b| b.mass < 200), "{what}: the noise weighs at τ = {tau}");
        let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
        let got = t.update(&img).unwrap().centroid.unwrap_or_else(|| panic!("{what}: not found"));
        assert_eq!(t.threshold(), tau, "{what}");
        // (A dim disc's weights are as noisy as they are small: up to 0.39 px seen at gain 0.11.)
        assert!((got.0 - c.0).hypot(got.1 - c.1) < 0.75, "{what}: {got:?} vs {c:?}");
    }
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    assert!(t.update(&synthetic(&[((300.0, 200.0), 14.0)])).unwrap().centroid.is_some());
    assert_eq!(t.threshold(), 40, "normal light keeps τ");
    assert_eq!(dim_threshold(&dimmed(synthetic(&[]), 0.2)), None, "nothing red, no threshold");
}

/// The light changes (a step down to 0.45–0.8 of it, or up to 1.3, as the disc moves), for the
/// affine camera and a lens's tracker (`follow_size`): the disc alone in its window keeps its
/// shape, so it is still tracked on every frame, exactly, and the expected mass follows it;
/// under the dim light a half-hidden disc or one merged with a look-alike (another shape) is
/// still lost, and the light's return costs no frame either.
#[test]
fn a_change_of_light_costs_no_frame_but_a_merge_is_still_lost() {
    for (gain, follow_size) in [0.45, 0.6, 0.8, 1.3].into_iter().flat_map(|g| [(g, false), (g, true)]) {
        let cfg = TrackerConfig { follow_size, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        let at = |k: usize| (250.0 + 1.3 * k as f64, 240.0 + 0.4 * k as f64);
        for k in 0..50 {
            let g = if (10..40).contains(&k) { gain } else { 1.0 };
            let tr = t.update(&dimmed(synthetic(&[(at(k), 14.0)]), g)).unwrap();
            let c =
                tr.centroid.unwrap_or_else(|| panic!("gain {gain} ({follow_size}), frame {k}: lost ({:?})", tr.reason));
            let off = (c.0 - at(k).0).hypot(c.1 - at(k).1);
            assert!(off < 0.3, "gain {gain}, frame {k}: {off:.3} px off");
            if gain < 1.0 && k == 39 {
                // Under the dim light: merged with a look-alike beside it, or half hidden.
                let p = at(k + 1);
                let mut merged = t.clone();
                let m = merged.update(&dimmed(synthetic(&[(p, 14.0), ((p.0 + 20.0, p.1), 14.0)]), g)).unwrap();
                assert!(
                    m.centroid.is_none(),
                    "gain {gain}: a merge taken for the disc at {:?} ({:?}, m00 {})",
                    m.centroid,
                    m.status,
                    m.m00
                );
                let mut hidden = t.clone();
                let h = hidden.update(&dimmed(hide_left(synthetic(&[(p, 14.0)]), p, 14.0, p.0), g)).unwrap();
                assert!(h.centroid.is_none(), "gain {gain}: a half-hidden disc taken at {:?}", h.centroid);
            }
        }
    }
}

/// Under a lens (`follow_size`) a look-alike merged with the disc where the merge's spread per
/// mass is the disc's — what the disc's image grown by the perspective would show, so the
/// spread alone takes it for the disc — is not taken for the disc: its weight is stretched
/// along the line between them (the elongation of its second moments). In full light and
/// dimmed, at many sizes, distances and directions; the disc alone, moving and growing, is
/// tracked on every frame.
#[test]
fn under_a_lens_a_merge_at_the_discs_own_spread_per_mass_is_not_taken_for_it() {
    use smc_servo::vision::tracker::blobs;
    let mut rng = Rng::new(23, 5);
    let mut cases = 0;
    for trial in 0..400 {
        let gain = if trial % 2 == 0 { 1.0 } else { 0.5 + 0.4 * rng.uniform() };
        let (r, r2) = (12.0 + 3.0 * rng.uniform(), 5.0 + 9.0 * rng.uniform());
        // (At the spread per mass of the disc alone when its centre is about on the disc's rim.)
        let (d, a) = (r * (0.7 + 0.6 * rng.uniform()), std::f64::consts::TAU * rng.uniform());
        let c = (250.0 + 60.0 * rng.uniform(), 200.0 + 60.0 * rng.uniform());
        let other = (c.0 + d * a.cos(), c.1 + d * a.sin());
        let alone = |k: usize| dimmed(synthetic(&[((c.0 - 10.0 + k as f64, c.1), r * (0.9 + 0.01 * k as f64))]), gain);
        let merged = dimmed(synthetic(&[(c, r), (other, r2)]), gain);
        // Only the merges whose spread per mass is within 5 % of the lone disc's (and that are
        // one blob of more than 1 % more mass): the ones the spread cannot tell.
        let (lone, both) = (blobs(&alone(10), 40), blobs(&merged, 40));
        if lone.len() != 1 || both.len() != 1 || (both[0].mass as f64) < 1.05 * lone[0].mass as f64 {
            continue;
        }
        let per_mass = |b: &smc_servo::vision::tracker::Blob| b.spread() / b.mass as f64;
        if (per_mass(&both[0]) / per_mass(&lone[0]) - 1.0).abs() > 0.05 {
            continue;
        }
        cases += 1;
        let cfg = TrackerConfig { follow_size: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        for k in 0..=10 {
            let tr = t.update(&alone(k)).unwrap();
            assert!(tr.centroid.is_some(), "trial {trial}, frame {k}: the lone disc lost ({:?})", tr.reason);
        }
        let m = t.update(&merged).unwrap();
        let what = format!("trial {trial}: r {r:.1}, look-alike {r2:.1} at {d:.1} px, light {gain:.2}");
        if let Some(got) = m.centroid {
            let off = (got.0 - c.0).hypot(got.1 - c.1);
            assert!(off < 0.5, "{what}: the merge taken for the disc, {off:.2} px off");
        }
    }
    assert!(cases >= 20, "{cases} merges at the disc's spread per mass");
}

/// A disc's image alone has a disc's own shape (`Blob::disc_like`: round, the spread per pixel
/// of a filled disc) at any size, light and noise; a disc merged with a look-alike of a fifth of
/// its weight or more beside it has not.
#[test]
fn a_lone_disc_is_disc_like_and_a_merge_is_not() {
    use smc_servo::vision::tracker::blobs;
    let mut rng = Rng::new(29, 4);
    let (mut lone, mut merges) = (0, 0);
    for trial in 0..300 {
        let (r, gain, sigma) = (8.0 + 12.0 * rng.uniform(), 0.6 + 0.7 * rng.uniform(), 3.0 * rng.uniform());
        let c = (200.0 + 200.0 * rng.uniform(), 150.0 + 150.0 * rng.uniform());
        let noisy = |img: RgbaImage, rng: &mut Rng| {
            let mut img = dimmed(img, gain);
            for p in img.pixels_mut() {
                for ch in 0..3 {
                    p[ch] = (p[ch] as f64 + sigma * rng.gaussian()).round().clamp(0.0, 255.0) as u8;
                }
            }
            img
        };
        let what = format!("trial {trial}: r {r:.1}, light {gain:.2}, σ {sigma:.1}");
        let alone = blobs(&noisy(synthetic(&[(c, r)]), &mut rng), 40);
        let big: Vec<_> = alone.iter().filter(|b| b.mass > 500).collect();
        assert_eq!(big.len(), 1, "{what}");
        assert!(big[0].disc_like(), "{what}: the lone disc not disc-like ({:?})", big[0].elongation());
        let disc_mass = big[0].mass as f64;
        lone += 1;
        let r2 = r * (0.45 + 0.55 * rng.uniform());
        let (d, a) = ((r + r2) * (0.5 + 0.45 * rng.uniform()), std::f64::consts::TAU * rng.uniform());
        let both = blobs(&noisy(synthetic(&[(c, r), ((c.0 + d * a.cos(), c.1 + d * a.sin()), r2)]), &mut rng), 40);
        let big: Vec<_> = both.iter().filter(|b| b.mass > 500).collect();
        // (One blob whose look-alike adds a fifth of the disc's weight or more.)
        if big.len() == 1 && big[0].mass as f64 >= 1.2 * disc_mass {
            merges += 1;
            assert!(!big[0].disc_like(), "{what}: a merge with {r2:.1} at {d:.1} px taken as disc-like");
        }
    }
    assert!(lone == 300 && merges > 200, "{lone} lone, {merges} merges");
}

/// A tracker whose learned shape no longer fits the disc (here: the disc's image grew by a
/// third while the affine camera's tracker expected its old spread) refuses it while coasting
/// can carry the loop, and takes it back — its shape learned anew — once the loss is longer
/// than that and the disc moves: the run does not stay lost.
#[test]
fn a_lone_disc_that_no_longer_fits_its_learned_shape_is_taken_back_after_a_long_loss() {
    let mut t = Tracker::new(TrackerConfig::default(), 640, 480).unwrap();
    let at = |k: usize| (260.0 + 0.8 * k as f64, 230.0 + 0.5 * k as f64);
    for k in 0..5 {
        assert!(t.update(&synthetic(&[(at(k), 13.0)])).unwrap().centroid.is_some(), "frame {k}");
    }
    let mut back = None;
    for k in 5..400 {
        let tr = t.update(&synthetic(&[(at(k), 17.5)])).unwrap();
        match tr.centroid {
            Some(c) => {
                back.get_or_insert(k);
                let off = (c.0 - at(k).0).hypot(c.1 - at(k).1);
                assert!(off < 0.3, "frame {k}: {off:.2} px off");
            }
            None => assert!(back.is_none(), "frame {k}: lost again after it was taken back ({:?})", tr.reason),
        }
    }
    let back = back.expect("the disc never taken back");
    assert!((5 + 90..5 + 120).contains(&back), "taken back at frame {back}");
}

/// Under a lens (`follow_size`, the spread per mass: any disc looks like the disc at another
/// size) with the camera fixed, a look-alike of another size (0.55–0.85 or 1.2–1.8 times the
/// disc's radius, at any light) is never taken for the disc: one that passes over the disc and
/// covers it, then moves off, or one that stands where the disc vanished for a short loss
/// (5–40 frames) and moves off once it is back. Every centroid reported is the disc's, within
/// 1 px, while the disc itself moves and grows by 0.2 % of its radius a frame; once clear of
/// the look-alike it is tracked again within 3 frames, and from then on in every frame.
#[test]
fn under_a_lens_a_look_alike_of_another_size_is_not_taken_for_the_disc() {
    let mut rng = Rng::new(31, 6);
    for trial in 0..40 {
        let (r, gain) = (9.0 + 6.0 * rng.uniform(), if trial % 3 == 0 { 1.0 } else { 0.6 + 0.35 * rng.uniform() });
        let k = if trial % 2 == 0 { 1.2 + 0.6 * rng.uniform() } else { 0.55 + 0.3 * rng.uniform() };
        let (a, speed, near) = (std::f64::consts::TAU * rng.uniform(), 1.0 + 2.0 * rng.uniform(), 4.0 * rng.uniform());
        let hidden = 5 + (35.0 * rng.uniform()) as usize;
        let disc = |f: usize| ((250.0 + 0.4 * f as f64, 240.0 - 0.3 * f as f64), r * (1.0 + 0.002 * f as f64));
        let over = trial % 4 < 2;
        let what = format!("trial {trial}: r {r:.1}, look-alike ×{k:.2}, light {gain:.2}, over {over}");
        let cfg = TrackerConfig { follow_size: true, camera_fixed: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        let mut clear_from = None;
        for f in 0..150 {
            let (c, rd) = disc(f);
            // Over: drawn over the disc from frame 10, leaving at `speed` px a frame. Else: the
            // disc hidden for `hidden` frames from frame 10, the look-alike where it vanished
            // (within 4 px) from then, leaving once the disc is back.
            let (from, start, gone) =
                if over { (10, c, false) } else { (10 + hidden, disc(10).0, (10..10 + hidden).contains(&f)) };
            let s = if over { 0.0 } else { near } + speed * f.saturating_sub(from) as f64;
            let other = ((start.0 + s * a.cos(), start.1 + s * a.sin()), r * k);
            let mut scene = if gone { vec![] } else { vec![(c, rd)] };
            if f >= 10 {
                scene.push(other);
            }
            let apart = (c.0 - other.0.0).hypot(c.1 - other.0.1) > rd + r * k + 3.0;
            let clear = f < 10 || (!gone && f >= from && apart);
            let tr = t.update(&dimmed(synthetic(&scene), gain)).unwrap();
            if let Some(got) = tr.centroid {
                let off = (got.0 - c.0).hypot(got.1 - c.1);
                assert!(off < 1.0, "{what}, frame {f}: {off:.1} px off the disc ({:?})", tr.status);
            }
            if f >= 10 && clear {
                let since = *clear_from.get_or_insert(f);
                assert!(
                    tr.centroid.is_some() || f <= since + 3,
                    "{what}, frame {f}: lost, clear of the look-alike since frame {since} ({:?})",
                    tr.reason
                );
            }
        }
        assert!(clear_from.is_some(), "{what}: never clear of the look-alike");
    }
}

/// A synthetic frame as [`synthetic`]'s, its red blobs ellipses (centre, semi-major axis, axis
/// ratio, the major axis's angle): a disc's image stretched by a lens.
fn ellipses(shapes: &[((f64, f64), f64, f64, f64)]) -> RgbaImage {
    let mut img = synthetic(&[]);
    for &(c, a, q, angle) in shapes {
        paint_ellipse(&mut img, c, a, q, angle);
    }
    img
}

/// With the camera fixed, the disc, hidden while the loop coasts and then holds, comes back
/// after a loss longer than coasting merged with a look-alike that then moves off at 0.5–1.5 px
/// a frame. Past coasting the disc's learned size and stretch no longer bar a blob (a merge may
/// have taught them) — but a merge is never taken for the disc: under a lens (the disc an
/// ellipse of axis ratio 0.8–1, the look-alike 0.8–1.3 times its size, their centres 35–75 % of
/// their radii apart) a blob both grown and stretched beyond the disc last seen, even where its
/// spread per mass is the disc's; with the affine camera (a look-alike 1.15–1.4 times the disc's
/// size lying over most of it: a round blob) a disc-like blob spread beyond the disc's. Every
/// centroid reported is the disc's within 1 px; once apart, the disc, which moves out and back
/// with the loop's probe while the look-alike goes on, is tracked within 40 frames. In full and
/// dimmed light.
#[test]
fn a_merge_met_after_a_long_loss_is_not_taken_for_the_disc() {
    use smc_servo::vision::tracker::GATE_FRAMES;
    let mut rng = Rng::new(59, 3);
    for trial in 0..40 {
        let lens = trial < 24;
        let gain = if trial % 2 == 0 { 1.0 } else { 0.55 + 0.35 * rng.uniform() };
        let (r, q, tilt) =
            (10.0 + 4.0 * rng.uniform(), 0.8 + 0.2 * rng.uniform(), std::f64::consts::PI * rng.uniform());
        let q = if lens { q } else { 1.0 };
        let r2 = if lens { r * (0.8 + 0.5 * rng.uniform()) } else { r * (1.15 + 0.25 * rng.uniform()) };
        let (a, speed) = (std::f64::consts::TAU * rng.uniform(), 0.5 + rng.uniform());
        let d0 = if lens { (r + r2) * (0.35 + 0.4 * rng.uniform()) } else { (r2 - r) * (0.2 + 0.8 * rng.uniform()) };
        let hidden = GATE_FRAMES + 1 + (40.0 * rng.uniform()) as u64;
        let what = format!(
            "trial {trial}: r {r:.1} ×{q:.2}, look-alike {r2:.1} from {d0:.1} px, light {gain:.2}, lens {lens}"
        );
        let cfg = TrackerConfig { follow_size: lens, camera_fixed: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        let c0 = (250.0 + 140.0 * rng.uniform(), 180.0 + 120.0 * rng.uniform());
        let frame = |disc: Option<(f64, f64)>, other: Option<(f64, f64)>| {
            let mut shapes: Vec<_> = disc.map(|c| (c, r, q, tilt)).into_iter().collect();
            shapes.extend(other.map(|c| (c, r2, 1.0, 0.0)));
            dimmed(ellipses(&shapes), gain)
        };
        let mut disc = c0;
        for k in 0..10 {
            disc = (c0.0 + 0.3 * k as f64, c0.1);
            let tr = t.update(&frame(Some(disc), None)).unwrap();
            assert!(tr.centroid.is_some(), "{what}, frame {k}: the lone disc lost ({:?})", tr.reason);
        }
        // Hidden while the loop coasts on (the disc with it), then holds still.
        for n in 0..hidden {
            assert!(t.update(&frame(None, None)).unwrap().centroid.is_none(), "{what}, hidden frame {n}");
            disc = (c0.0 + 0.3 * (10 + n.min(GATE_FRAMES)) as f64, c0.1);
        }
        let back = disc;
        let (mut probe, mut apart_since, mut tracked) = (None::<u64>, None, false);
        for f in 0..160u64 {
            let s = d0 + speed * f as f64;
            let other = (back.0 + s * a.cos(), back.1 + s * a.sin());
            let tr = t.update(&frame(Some(disc), Some(other))).unwrap();
            if let Some(got) = tr.centroid {
                let off = (got.0 - disc.0).hypot(got.1 - disc.1);
                assert!(off < 1.0, "{what}, frame {f} back: {off:.1} px off the disc ({:?})", tr.status);
            }
            let apart = (disc.0 - other.0).hypot(disc.1 - other.1) > r + r2 + 3.0;
            if apart {
                let since = *apart_since.get_or_insert(f);
                if tr.centroid.is_some() {
                    tracked = true;
                    break;
                }
                assert!(f <= since + 40, "{what}: apart since frame {since}, not tracked by {f} ({:?})", tr.reason);
            }
            // The loop's probe while the frames are ambiguous; else the loop holds still.
            if tr.ambiguous {
                let k = *probe.get_or_insert(0) + 1;
                probe = Some(k);
                let o = crate::tracker::probed(k, 1.0);
                disc = (back.0 + o.0, back.1 + o.1);
            }
        }
        assert!(tracked, "{what}: never apart, or never tracked again");
    }
}

/// Under a lens with the camera fixed, a tracker that learned the disc's shape from a merge
/// (its first acquisition: the disc, an ellipse of axis ratio 0.72–0.85, with a look-alike
/// over its rim where the merge's spread per mass is the lone disc's) takes the disc back once
/// the look-alike is gone and the loss is longer than coasting: smaller than the merge, it is
/// not a merge for being stretched beyond round — the lone disc is not locked out for the rest
/// of the run. Every centroid after the look-alike left is the disc's within 1 px.
#[test]
fn under_a_lens_a_lone_stretched_disc_is_taken_back_after_a_merge_was_learned() {
    use smc_servo::vision::tracker::{GATE_FRAMES, blobs};
    let mut rng = Rng::new(61, 2);
    let mut cases = 0;
    for trial in 0..300 {
        let gain = if trial % 2 == 0 { 1.0 } else { 0.6 + 0.3 * rng.uniform() };
        let (r, q, tilt) =
            (11.0 + 4.0 * rng.uniform(), 0.72 + 0.13 * rng.uniform(), std::f64::consts::PI * rng.uniform());
        let (r2, d, a) =
            (4.0 + 6.0 * rng.uniform(), r * (0.7 + 0.6 * rng.uniform()), std::f64::consts::TAU * rng.uniform());
        let c0 = (250.0 + 100.0 * rng.uniform(), 200.0 + 60.0 * rng.uniform());
        let at = |k: u64| (c0.0 + 0.2 * k as f64, c0.1 - 0.1 * k as f64);
        let merged = |k: u64| {
            let c = at(k);
            dimmed(ellipses(&[(c, r, q, tilt), ((c.0 + d * a.cos(), c.1 + d * a.sin()), r2, 1.0, 0.0)]), gain)
        };
        let alone = |k: u64| dimmed(ellipses(&[(at(k), r, q, tilt)]), gain);
        // Only the merges one blob of 10 % more weight at the lone disc's spread per mass
        // (within 5 %), the disc alone stretched past round: what the spread cannot tell apart.
        let (lone, both) = (blobs(&alone(0), 40), blobs(&merged(0), 40));
        if lone.len() != 1
            || both.len() != 1
            || (both[0].mass as f64) < 1.1 * lone[0].mass as f64
            || lone[0].disc_like()
        {
            continue;
        }
        let per_mass = |b: &smc_servo::vision::tracker::Blob| b.spread() / b.mass as f64;
        if (per_mass(&both[0]) / per_mass(&lone[0]) - 1.0).abs() > 0.05 {
            continue;
        }
        cases += 1;
        let what = format!("trial {trial}: r {r:.1} ×{q:.2}, look-alike {r2:.1} at {d:.1} px, light {gain:.2}");
        let cfg = TrackerConfig { follow_size: true, camera_fixed: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        for k in 0..10 {
            assert!(t.update(&merged(k)).unwrap().centroid.is_some(), "{what}, frame {k}: the merge lost");
        }
        let mut back = None;
        for k in 10..10 + GATE_FRAMES + 60 {
            let tr = t.update(&alone(k)).unwrap();
            match tr.centroid {
                Some(got) => {
                    back.get_or_insert(k);
                    let off = (got.0 - at(k).0).hypot(got.1 - at(k).1);
                    assert!(off < 1.0, "{what}, frame {k}: {off:.2} px off the disc");
                }
                None => {
                    assert!(back.is_none(), "{what}, frame {k}: lost again after it was taken back ({:?})", tr.reason)
                }
            }
        }
        let back = back.unwrap_or_else(|| panic!("{what}: the lone disc never taken back"));
        assert!(back <= 10 + GATE_FRAMES + 30, "{what}: taken back at frame {back}");
    }
    assert!(cases >= 10, "{cases} merges at the lone disc's spread per mass");
}
