//! Property tests of the two boundaries that take arbitrary input: the scenario loader (TOML
//! trees made by mutating the built-ins, valid and invalid) and the tracker (generated images).
//! Never a panic; an accepted scenario converts into a model and holds no NaN or infinity; a
//! rejected one gives one line naming what is wrong; the tracker gives a finite centroid inside
//! the frame or `lost`.

use image::{Rgba, RgbaImage};
use proptest::prelude::*;
use smc_servo::scenario;
use smc_servo::vision::tracker::{Tracker, TrackerConfig};

/// `cases` cases from a fixed seed, so that CI runs the same cases every time (they passed 25
/// runs from random seeds when written); `PROPTEST_RNG_SEED=N` explores others.
fn config(cases: u32) -> ProptestConfig {
    let default = ProptestConfig::default();
    let rng_seed = match std::env::var_os("PROPTEST_RNG_SEED") {
        Some(_) => default.rng_seed,
        None => proptest::test_runner::RngSeed::Fixed(0x5EED_2026),
    };
    ProptestConfig { cases, rng_seed, ..default }
}

/// Paths to every leaf of a TOML tree (tables and arrays of tables walked into).
fn leaves(v: &toml::Value, at: Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        toml::Value::Table(t) => t.iter().for_each(|(k, v)| {
            let mut p = at.clone();
            p.push(k.clone());
            leaves(v, p, out)
        }),
        toml::Value::Array(a) if a.iter().all(toml::Value::is_table) && !a.is_empty() => {
            a.iter().enumerate().for_each(|(i, v)| {
                let mut p = at.clone();
                p.push(format!("#{i}"));
                leaves(v, p, out)
            })
        }
        _ => out.push(at),
    }
}

fn slot<'a>(v: &'a mut toml::Value, path: &[String]) -> Option<&'a mut toml::Value> {
    let Some((first, rest)) = path.split_first() else { return Some(v) };
    let next = match (first.strip_prefix('#'), v) {
        (Some(i), toml::Value::Array(a)) => a.get_mut(i.parse::<usize>().ok()?)?,
        (None, toml::Value::Table(t)) => t.get_mut(first)?,
        _ => return None,
    };
    slot(next, rest)
}

fn value() -> impl Strategy<Value = toml::Value> {
    let float = prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-1.0),
        Just(1e300),
        Just(1e-300),
        -1e4..1e4f64,
    ];
    prop_oneof![
        (-1_000_000i64..1_000_000).prop_map(toml::Value::Integer),
        any::<i64>().prop_map(toml::Value::Integer),
        float.clone().prop_map(toml::Value::Float),
        "[a-z_-]{0,12}".prop_map(toml::Value::String),
        any::<bool>().prop_map(toml::Value::Boolean),
        proptest::collection::vec(float, 0..5)
            .prop_map(|v| toml::Value::Array(v.into_iter().map(toml::Value::Float).collect())),
    ]
}

/// A fault entry with a random kind and random keys (some of them wrong).
fn fault() -> impl Strategy<Value = toml::Value> {
    let kind = prop_oneof![Just("occlusion"), Just("drop"), Just("distractor"), Just("illumination"), Just("smoke")];
    let key = prop_oneof![
        Just("t0"),
        Just("t1"),
        Just("fraction"),
        Just("rect"),
        Just("probability"),
        Just("image_px"),
        Just("radius"),
        Just("velocity"),
        Just("colour"),
        Just("gain"),
        Just("offset"),
        Just("ramp"),
        Just("bogus")
    ];
    (kind, proptest::collection::vec((key, value()), 0..6)).prop_map(|(k, kv)| {
        let mut t = toml::Table::new();
        t.insert("kind".into(), toml::Value::String(k.into()));
        for (key, v) in kv {
            t.insert(key.into(), v);
        }
        toml::Value::Table(t)
    })
}

fn all_finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(f) => f.is_finite(),
        toml::Value::Array(a) => a.iter().all(all_finite),
        toml::Value::Table(t) => t.values().all(all_finite),
        _ => true,
    }
}

proptest! {
    #![proptest_config(config(2000))]

    /// 2 000 trees: a built-in with 1–4 leaves scaled (half the cases) or replaced by anything,
    /// maybe a key removed, an unknown key or section added, faults appended.
    #[test]
    fn the_loader_never_panics_and_accepts_only_what_converts(
        which in 0usize..6,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), value(), 0.25..4.0f64), 1..5),
        plausible in any::<bool>(),
        remove in proptest::option::of(any::<prop::sample::Index>()),
        extra in proptest::option::of(("[a-z]{1,8}", value())),
        faults in proptest::collection::vec(fault(), 0..3),
    ) {
        let names = scenario::builtins();
        let base = scenario::builtin(&names[which % names.len()].0).unwrap();
        let mut tree = toml::Value::Table(toml::from_str(&base.to_toml()).unwrap());
        let mut paths = Vec::new();
        leaves(&tree, Vec::new(), &mut paths);
        for (i, v, k) in edits {
            let p = i.get(&paths).clone();
            if let Some(s) = slot(&mut tree, &p) {
                // Plausible edits scale a number (most such trees are valid); the others put
                // anything anywhere (most such trees are not).
                *s = match (plausible, &*s) {
                    (true, toml::Value::Float(f)) => toml::Value::Float(f * k),
                    (true, toml::Value::Integer(n)) => toml::Value::Integer(n + (k * 2.0) as i64 - 2),
                    (true, other) => other.clone(),
                    (false, _) => v,
                };
            }
        }
        if let Some(i) = remove {
            let p = i.get(&paths).clone();
            if let Some((last, parent)) = p.split_last()
                && let Some(toml::Value::Table(t)) = slot(&mut tree, parent)
            {
                t.remove(last);
            }
        }
        // (Unknown keys and random faults are refused: only for the anything-anywhere half.)
        if let (Some((k, v)), toml::Value::Table(t), false) = (extra, &mut tree, plausible) {
            t.insert(k, v);
        }
        if let (false, false, toml::Value::Table(t)) = (faults.is_empty(), plausible, &mut tree) {
            t.insert("faults".into(), toml::Value::Array(faults));
        }
        let text = toml::to_string(&tree).unwrap();
        match scenario::from_toml("gen.toml", &text) {
            Ok(sc) => {
                prop_assert!(sc.validate().is_ok());
                prop_assert!(sc.model().is_ok(), "accepted but does not convert:\n{text}");
                let back: toml::Value = toml::from_str(&sc.to_toml()).unwrap();
                prop_assert!(all_finite(&back), "a NaN or infinity got through:\n{text}");
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(!m.is_empty() && !m.contains('\n'), "not one line: {m}");
            }
        }
    }
}

/// A generated frame: a background, red and other discs, noise.
fn frame(w: u32, h: u32, fill: [u8; 3], discs: &[(f64, f64, f64, [u8; 3])], noise: u8, seed: u64) -> RgbaImage {
    let mut img = RgbaImage::from_pixel(w, h, Rgba([fill[0], fill[1], fill[2], 255]));
    for &(fx, fy, r, c) in discs {
        let (cx, cy) = (fx * w as f64, fy * h as f64);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    img.put_pixel(x, y, Rgba([c[0], c[1], c[2], 255]));
                }
            }
        }
    }
    let mut s = seed | 1;
    for p in img.pixels_mut() {
        for v in &mut p.0[..3] {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let n = (s % (2 * noise as u64 + 1)) as i32 - noise as i32;
            *v = (*v as i32 + n).clamp(0, 255) as u8;
        }
    }
    img
}

proptest! {
    #![proptest_config(config(400))]

    /// 400 image sequences: frames from the window's size up, any background (all red, all
    /// black, anything), 0–4 discs of any colour and size, noise up to ±60; three frames each,
    /// the discs moving. Never a panic; a centroid is finite and inside the frame, or `lost`.
    #[test]
    fn the_tracker_gives_a_finite_centroid_or_lost(
        window in 8u32..=100,
        extra_w in 0u32..60,
        extra_h in 0u32..40,
        fill in prop_oneof![Just([255u8, 0, 0]), Just([0u8, 0, 0]), Just([255u8, 255, 255]), any::<[u8; 3]>()],
        discs in proptest::collection::vec((-0.2..1.2f64, -0.2..1.2f64, 0.5..60.0f64, any::<[u8; 3]>()), 0..5),
        step in (-0.05..0.05f64, -0.05..0.05f64),
        noise in 0u8..60,
        threshold in any::<u8>(),
        seed in any::<u64>(),
    ) {
        let (w, h) = (window + extra_w, window + extra_h);
        let cfg = TrackerConfig { window, threshold, ..TrackerConfig::default() };
        let mut tracker = Tracker::new(cfg, w, h).unwrap();
        for k in 0..3 {
            let moved: Vec<_> = discs
                .iter()
                .map(|&(x, y, r, c)| (x + step.0 * k as f64, y + step.1 * k as f64, r, c))
                .collect();
            let img = frame(w, h, fill, &moved, noise, seed.wrapping_add(k));
            let t = tracker.update(&img).unwrap();
            if let Some((x, y)) = t.centroid {
                prop_assert!(x.is_finite() && y.is_finite());
                prop_assert!((0.0..=w as f64).contains(&x) && (0.0..=h as f64).contains(&y), "({x}, {y}) outside {w}×{h}");
            }
        }
    }
}

/// Found by the property above: a frame whose only weighted pixel is one pixel (imageproc's
/// labelling panicked on the 1×1 mask) gives that pixel as a blob, and no panic.
#[test]
fn a_single_red_pixel_is_a_blob() {
    let mut img = RgbaImage::from_pixel(40, 30, Rgba([0, 0, 0, 255]));
    img.put_pixel(7, 9, Rgba([250, 0, 0, 255]));
    let b = smc_servo::vision::tracker::blobs(&img, 40);
    assert_eq!(b.len(), 1);
    assert_eq!((b[0].mass, b[0].m10, b[0].m01), (210, 210 * 15, 210 * 19));
    let cfg = TrackerConfig { window: 20, min_mass: 1, ..TrackerConfig::default() };
    let t = Tracker::new(cfg, 40, 30).unwrap().update(&img).unwrap();
    assert_eq!(t.centroid, Some((7.5, 9.5)));
}
