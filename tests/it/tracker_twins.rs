//! The disc among twins: a look-alike of its size that crossed it and moves on, out of the
//! merge, with nothing but the disc's last velocity to say which is which; a disc that came
//! back away from where the loop's dead reckoning expects it, once the loop no longer coasts.
//! The synthetic frames are `tracker`'s; the loop's probe is played by moving the disc out
//! and back whenever the tracker reports an ambiguous frame, as the servo does.

use smc_servo::rng::Rng;
use smc_servo::vision::tracker::{GATE_FRAMES, Status, Track, Tracker, TrackerConfig};

use crate::tracker::{probed, synthetic};

/// Every centroid the tracker reports is the disc's (within 1 px).
fn assert_on_disc(tr: &Track, disc: (f64, f64), what: &str) {
    if let Some(got) = tr.centroid {
        let off = (got.0 - disc.0).hypot(got.1 - disc.1);
        assert!(off < 1.0, "{what}: measured {off:.1} px off the disc ({:?})", tr.status);
    }
}

/// A twin (the disc's size within 5 %) crosses the disc at 1.5–3 px a frame; while they are
/// merged the disc moves otherwise than its last velocity says (the loop coasts on other
/// commands), and the twin goes on or takes the way the disc was going — so that out of the
/// merge either may be nearer to where that velocity would have carried the disc, and the twin
/// is not where its own motion said. Neither is taken on that: no frame is measured off the disc, and once
/// they are apart the disc — which moves out and back with the probe while the twin goes on —
/// is tracked again within 40 frames. In full and dimmed light; the disc's size followed (a
/// lens, the camera fixed) or not (the camera fixed or not).
#[test]
fn a_twin_that_crossed_the_disc_is_not_taken_for_it_when_they_part() {
    let mut rng = Rng::new(47, 2);
    for trial in 0..32 {
        let r = 11.0 + 4.0 * rng.uniform();
        let k = 0.95 + 0.1 * rng.uniform();
        let (a, speed) = (std::f64::consts::TAU * rng.uniform(), 0.8 + 0.7 * rng.uniform());
        let v = (speed * a.cos(), speed * a.sin());
        // Over the merge: another direction and speed.
        let (b, slow) = (a + 2.5 * (rng.uniform() - 0.5), 0.2 + 0.8 * rng.uniform());
        let coast = (slow * speed * b.cos(), slow * speed * b.sin());
        // The twin crosses the disc's path at frame 45, at 1.5–3 px a frame and at 60° or more
        // to the disc's motion (so that it comes in from well away: 44 px or more).
        let wa = a + std::f64::consts::FRAC_PI_3 * (1.0 + 4.0 * rng.uniform());
        let ws = 1.5 + 1.5 * rng.uniform();
        let w = (ws * wa.cos(), ws * wa.sin());
        let start = (320.0 - 30.0 * v.0, 240.0 - 30.0 * v.1);
        let cross = (start.0 + 45.0 * v.0, start.1 + 45.0 * v.1);
        // Once the merge is lost the twin goes on as it came, or (every other trial) takes the
        // way the disc was going, within 20° and 20 % — where the disc's last velocity points.
        let veer = trial % 2 == 0;
        let (va, vs) = (a + 0.35 * (rng.uniform() - 0.5) * 2.0, speed * (0.8 + 0.4 * rng.uniform()));
        let w2 = if veer { (vs * va.cos(), vs * va.sin()) } else { w };
        let mut tw = (cross.0 - 45.0 * w.0, cross.1 - 45.0 * w.1);
        // (A lens with the camera fixed; the affine camera either way.)
        let lens = trial % 2 == 1;
        let cfg = TrackerConfig { follow_size: lens, camera_fixed: lens || trial % 4 == 2, ..TrackerConfig::default() };
        let what = format!("trial {trial}: r {r:.1}, twin ×{k:.2}, veers {veer}, {cfg:?}");
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        let (mut disc, mut lost, mut probe) = (start, false, None::<((f64, f64), u64)>);
        let mut apart_since = None;
        let mut tracked_again = false;
        for f in 0..160u64 {
            // (The twin comes in after the disc is acquired.)
            let frame = synthetic(&if f >= 8 { vec![(disc, r), (tw, r * k)] } else { vec![(disc, r)] });
            let frame = if trial % 3 == 0 { crate::tracker_looks::dimmed(frame, 0.55) } else { frame };
            let tr = t.update(&frame).unwrap();
            assert_on_disc(&tr, disc, &format!("{what}, frame {f}"));
            let apart = f < 8 || (disc.0 - tw.0).hypot(disc.1 - tw.1) > r * (1.0 + k) + 3.0;
            if f > 45 && apart {
                let since = *apart_since.get_or_insert(f);
                if tr.centroid.is_some() {
                    tracked_again = true;
                    break;
                }
                assert!(
                    f <= since + 40,
                    "{what}: apart since frame {since}, not tracked by frame {f} ({:?})",
                    tr.reason
                );
            }
            lost |= tr.status == Status::Lost;
            let d = if lost { w2 } else { w };
            tw = (tw.0 + d.0, tw.1 + d.1);
            // The next frame's disc: its own motion until lost, then the loop's coasting — or
            // the probe, out and back from where it began, while the frames are ambiguous.
            disc = match (tr.ambiguous, probe) {
                (true, Some((from, n))) => {
                    probe = Some((from, n + 1));
                    let o = probed(n + 1, 1.0);
                    (from.0 + o.0, from.1 + o.1)
                }
                (true, None) => {
                    probe = Some((disc, 0));
                    disc
                }
                (false, _) => {
                    probe = None;
                    let d = if lost { coast } else { v };
                    (disc.0 + d.0, disc.1 + d.1)
                }
            };
        }
        assert!(lost, "{what}: the merge was never lost");
        assert!(tracked_again, "{what}: never apart, or never tracked again");
    }
}

/// The disc hidden for 20–60 frames with the camera fixed; the loop's dead reckoning
/// (`Tracker::expect`) moves on while it coasts, then stands where it ended (the loop holds
/// still once coasting is over). The disc comes back 18–30 px from that expectation — farther
/// than it allows — and stands there. While the loop coasts it is watched for a motion like
/// the reckoned one; once the loss is longer than coasting (`GATE_FRAMES`) the frames are
/// ambiguous, so that the loop probes, and the disc that moves with the probe is taken within
/// 40 frames. Never a frame measured off the disc; a look-alike standing still far off is not
/// taken.
#[test]
fn a_disc_back_away_from_the_reckoning_is_probed_for_once_coasting_is_over() {
    let mut rng = Rng::new(53, 4);
    for trial in 0..16 {
        let r = 11.0 + 4.0 * rng.uniform();
        let c0 = (200.0 + 240.0 * rng.uniform(), 150.0 + 180.0 * rng.uniform());
        let hidden = 20 + (40.0 * rng.uniform()) as u64;
        let (a, off) = (std::f64::consts::TAU * rng.uniform(), 18.0 + 12.0 * rng.uniform());
        let alike = (c0.0 + 150.0 * a.sin(), c0.1 - 120.0 * a.cos().abs() + 20.0);
        let what = format!("trial {trial}: r {r:.1}, hidden {hidden}, {off:.1} px from the reckoning");
        let cfg = TrackerConfig { camera_fixed: true, ..TrackerConfig::default() };
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        for k in 0..4 {
            let c = (c0.0 + 0.5 * k as f64, c0.1);
            assert!(t.update(&synthetic(&[(c, r)])).unwrap().centroid.is_some(), "{what}");
        }
        let seen = (c0.0 + 1.5, c0.1);
        // The reckoning: on along x for 30 frames of coasting, then at rest.
        let reckoned = |n: u64| (seen.0 + 0.5 * n.min(30) as f64, seen.1);
        let rest = reckoned(30);
        let back = (rest.0 + off * a.cos(), rest.1 + off * a.sin());
        let (mut disc, mut probe, mut first_ambiguous, mut taken) = (back, None::<u64>, None, None);
        for n in 1..GATE_FRAMES + 100 {
            t.expect(Some(reckoned(n)));
            let scene = if n <= hidden { vec![(alike, r)] } else { vec![(disc, r), (alike, r)] };
            let tr = t.update(&synthetic(&scene)).unwrap();
            assert_on_disc(&tr, disc, &format!("{what}, lost frame {n}"));
            if tr.centroid.is_some() {
                assert!(n > hidden, "{what}: a centroid while the disc is hidden");
                taken = Some(n);
                break;
            }
            if tr.ambiguous {
                assert!(n > GATE_FRAMES, "{what}: ambiguous at lost frame {n}, while the loop coasts");
                let k = *probe.get_or_insert(0) + 1;
                probe = Some(k);
                first_ambiguous.get_or_insert(n);
                let o = probed(k, 1.0);
                disc = (back.0 + o.0, back.1 + o.1);
            }
        }
        let from = first_ambiguous.unwrap_or_else(|| panic!("{what}: never ambiguous"));
        let n = taken.unwrap_or_else(|| panic!("{what}: the disc never taken back (ambiguous from lost frame {from})"));
        assert!(n <= from + 40, "{what}: taken back at lost frame {n}, ambiguous from {from}");
        assert!(from <= GATE_FRAMES + 3, "{what}: ambiguous only from lost frame {from}");
    }
}

/// After a loss longer than coasting the disc comes back at rest, and a look-alike of its size
/// moving on its own (0.4–1.5 px a frame) is in view 40–90 px away; the frames are ambiguous and
/// the loop probes. An exposure's blur (the `blur` fault's: the whole image smeared along the
/// disc's motion) shifts every blob's centroid back along the disc's last motion by half its
/// streak, 30–55 ms of it — so when the probe turns the disc, the look-alike's centroid jumps
/// back by up to a streak too (1.5 px at 1 px a frame and 50 ms) before the disc itself has
/// turned. The look-alike is never taken for the disc; the disc, which goes out and back with
/// the probe, is taken within 40 frames. With the camera fixed or not.
#[test]
fn a_look_alike_that_the_blur_moves_back_as_the_disc_turns_is_not_taken_for_it() {
    let mut rng = Rng::new(67, 2);
    for trial in 0..24 {
        let r = 11.0 + 4.0 * rng.uniform();
        let exposure_frames = 0.9 + 0.75 * rng.uniform();
        let c0 = (250.0 + 140.0 * rng.uniform(), 180.0 + 120.0 * rng.uniform());
        let (a, d) = (std::f64::consts::TAU * rng.uniform(), 40.0 + 50.0 * rng.uniform());
        let (b, speed) = (std::f64::consts::TAU * rng.uniform(), 0.4 + 1.1 * rng.uniform());
        let cfg = TrackerConfig { camera_fixed: trial % 2 == 0, ..TrackerConfig::default() };
        let what =
            format!("trial {trial}: r {r:.1}, blur {exposure_frames:.2} frames, look-alike at {speed:.2} px a frame");
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        for k in 0..5 {
            let c = (c0.0 + 0.3 * k as f64, c0.1);
            assert!(t.update(&synthetic(&[(c, r)])).unwrap().centroid.is_some(), "{what}");
        }
        for _ in 0..GATE_FRAMES + 5 {
            assert!(t.update(&synthetic(&[])).unwrap().centroid.is_none(), "{what}");
        }
        let back = (c0.0 + 1.2, c0.1);
        let mut other = (back.0 + d * a.cos(), back.1 + d * a.sin());
        let (mut disc, mut last, mut probe, mut taken) = (back, back, None::<u64>, None);
        for f in 0..120u64 {
            // The blur: every centroid half a streak behind along the disc's last motion.
            let lag = (-0.5 * exposure_frames * (disc.0 - last.0), -0.5 * exposure_frames * (disc.1 - last.1));
            let shifted = |p: (f64, f64)| (p.0 + lag.0, p.1 + lag.1);
            let tr = t.update(&synthetic(&[(shifted(disc), r), (shifted(other), r)])).unwrap();
            if let Some(got) = tr.centroid {
                let off = (got.0 - shifted(disc).0).hypot(got.1 - shifted(disc).1);
                assert!(off < 1.0, "{what}, frame {f}: {off:.1} px off the disc ({:?})", tr.status);
                taken = Some(f);
                break;
            }
            last = disc;
            if tr.ambiguous {
                let k = *probe.get_or_insert(0) + 1;
                probe = Some(k);
                let o = probed(k, 1.0);
                disc = (back.0 + o.0, back.1 + o.1);
            }
            other = (other.0 + speed * b.cos(), other.1 + speed * b.sin());
        }
        let f = taken.unwrap_or_else(|| panic!("{what}: the disc never taken"));
        assert!(f <= 40, "{what}: taken at frame {f}");
    }
}

/// A look-alike seen once beside the disc — among the candidates when the disc was
/// re-acquired — moves on sideways, and the disc, tracked, passes later where it
/// was and is hidden there for 1–3 frames. Its windows showed no look-alike there (a window
/// whose weight is the disc's alone holds nothing else red): the disc is taken back on the first
/// frame it is in view again, not refused as the look-alike remembered at that place.
#[test]
fn where_a_window_showed_no_look_alike_none_is_remembered() {
    let mut rng = Rng::new(71, 3);
    for trial in 0..24 {
        let r = 10.0 + 4.0 * rng.uniform();
        let (a, speed) = (std::f64::consts::TAU * rng.uniform(), 0.8 + 0.7 * rng.uniform());
        let v = (speed * a.cos(), speed * a.sin());
        let start = (320.0 - 30.0 * v.0, 240.0 - 30.0 * v.1);
        // Where the look-alike stands when the disc is re-acquired: 30–45 frames ahead on the
        // disc's path; then it goes off sideways.
        let ahead = 30.0 + 15.0 * rng.uniform();
        let seen_at = (start.0 + (5.0 + ahead) * v.0, start.1 + (5.0 + ahead) * v.1);
        let side = a + std::f64::consts::FRAC_PI_2 * if rng.uniform() < 0.5 { 1.0 } else { -1.0 };
        // (Far enough by then not to merge with the disc: 2.5 radii and more.)
        let ls = (2.5 * r + 5.0) / ahead * (1.0 + 0.5 * rng.uniform());
        let hidden = 1 + (3.0 * rng.uniform()) as u64;
        let cfg = TrackerConfig { camera_fixed: trial % 2 == 0, ..TrackerConfig::default() };
        let what = format!("trial {trial}: r {r:.1}, look-alike {ahead:.0} frames ahead, hidden {hidden}");
        let mut t = Tracker::new(cfg, 640, 480).unwrap();
        let at = |f: u64| (start.0 + f as f64 * v.0, start.1 + f as f64 * v.1);
        for f in 0..3 {
            assert!(t.update(&synthetic(&[(at(f), r)])).unwrap().centroid.is_some(), "{what}, frame {f}");
        }
        // Lost for a frame, then re-acquired with the look-alike in view (it is remembered).
        assert!(t.update(&synthetic(&[])).unwrap().centroid.is_none(), "{what}");
        let tr = t.update(&synthetic(&[(at(4), r), (seen_at, r)])).unwrap();
        assert!(tr.centroid.is_some_and(|c| (c.0 - at(4).0).hypot(c.1 - at(4).1) < 1.0), "{what}: {tr:?}");
        let pass = (5.0 + ahead).round() as u64;
        for f in 5..pass + 20 {
            let n = (f - 4) as f64;
            let other = (seen_at.0 + n * ls * side.cos(), seen_at.1 + n * ls * side.sin());
            let gone = (pass..pass + hidden).contains(&f);
            let scene = if gone { vec![(other, r)] } else { vec![(at(f), r), (other, r)] };
            let tr = t.update(&synthetic(&scene)).unwrap();
            if let Some(c) = tr.centroid {
                let off = (c.0 - at(f).0).hypot(c.1 - at(f).1);
                assert!(off < 1.0, "{what}, frame {f}: {off:.1} px off the disc");
            }
            if !gone && f >= pass {
                assert!(
                    tr.centroid.is_some(),
                    "{what}, frame {f}: not taken back where the look-alike was ({:?})",
                    tr.reason
                );
            }
        }
    }
}
