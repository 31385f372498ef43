//! The sensor's exposure (`noise.exposure`): the image is its mean over the shutter time, so
//! the tracked centroid trails the disc by half the streak, −v·T_e/2 along the image velocity v
//! (the `blur` fault's model, over the whole run); without it there is no such lag.

use crate::common;

use smc_servo::report::output::LOG_HEADER;
use smc_servo::scenario;

/// The mean tracking error along the disc's image velocity, px, and the lag −|v|·T_e/2 the
/// exposure predicts, over the frames that move faster than 20 px/s (after the first 2 s).
fn lag_along_motion(log: &str, exposure: f64) -> (f64, f64) {
    let col = |n: &str| LOG_HEADER.iter().position(|h| *h == n).unwrap();
    let (t, y1, y2, c1, c2) = (col("t"), col("y1"), col("y2"), col("cx_true"), col("cy_true"));
    let rows: Vec<Vec<&str>> = log.lines().map(|l| l.split(',').collect()).collect();
    let f = |r: &Vec<&str>, i: usize| r[i].parse::<f64>().ok();
    let (mut along, mut want, mut n) = (0.0, 0.0, 0);
    for w in rows.windows(3) {
        let (Some(ta), Some(tb)) = (f(&w[0], t), f(&w[2], t)) else { continue };
        let (Some(y), Some(yb)) = (f(&w[1], y1).zip(f(&w[1], y2)), f(&w[1], c1).zip(f(&w[1], c2))) else { continue };
        let v = [
            (f(&w[2], c1).unwrap() - f(&w[0], c1).unwrap()) / (tb - ta),
            (f(&w[2], c2).unwrap() - f(&w[0], c2).unwrap()) / (tb - ta),
        ];
        let speed = v[0].hypot(v[1]);
        if f(&w[1], t).unwrap() < 2.0 || speed < 20.0 {
            continue;
        }
        along += ((y.0 - yb.0) * v[0] + (y.1 - yb.1) * v[1]) / speed;
        want += -speed * exposure / 2.0;
        n += 1;
    }
    assert!(n > 100, "{n} moving frames");
    (along / n as f64, want / n as f64)
}

#[test]
fn the_exposure_trails_the_centroid_by_half_the_streak() {
    let gpu = common::gpu_or_skip!();
    for (exposure, seed) in [(0.0, 1), (0.05, 1), (0.1, 2), (0.05, 3)] {
        let mut sets = vec!["controller.kind=\"smc-refined\"".to_string(), format!("seed={seed}")];
        if exposure > 0.0 {
            sets.push(format!("noise.exposure={exposure}"));
        }
        let sc = scenario::load("paper-fixed", &sets).unwrap();
        let cfg =
            smc_servo::run::sensor::RenderedConfig::from_scenario(&sc, &gpu, smc_servo::run::sensor::FullFrames::Never);
        let (log, _, _) = common::rendered_log(&gpu, &sc, &cfg, true);
        let (lag, want) = lag_along_motion(&log, exposure);
        if exposure == 0.0 {
            assert!(lag.abs() < 0.02, "no exposure: {lag} px along the motion");
        } else {
            assert!((lag / want - 1.0).abs() < 0.2, "exposure {exposure} s: lag {lag} px, predicted {want} px");
        }
    }
}

#[test]
fn exposure_settings_are_refused_at_their_key() {
    let err = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        scenario::load("paper", &sets).unwrap_err().to_string()
    };
    assert!(err(&["noise.exposure=0"]).contains("noise.exposure"));
    assert!(err(&["noise.exposure=2.0"]).contains("noise.exposure"));
    assert!(err(&["noise.exposure_ref=0.01"]).contains("noise.exposure_ref"));
    assert!(err(&["noise.model=\"poisson-gaussian\"", "noise.exposure_ref=0.01"]).contains("noise.exposure_ref"));
    assert!(err(&["noise.exposure=0.01", "faults=[{ kind = \"blur\", exposure = 0.02 }]"]).contains("noise.exposure"));
}
