//! What the integration tests share: the rule for tests that need a GPU adapter.
//!
//! Without an adapter a GPU test skips, and says so where the test summary shows it (written
//! straight to the terminal's stderr, which the test harness does not capture); in CI
//! (`CI=true`) a missing adapter is a failure, so the GPU paths really run there.

#![allow(dead_code)] // each test binary uses part of this

use std::io::Write;
use std::path::{Path, PathBuf};

use smc_servo::gpu::{BackendChoice, Gpu};

/// Whether this is CI, where GPU tests must run.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true" || v == "1")
}

/// Report a skipped GPU test on the real stderr (not the captured one).
pub fn report_skip(test: &str, why: &str) {
    let _ = writeln!(std::io::stderr().lock(), "SKIPPED {test}: {why} (set CI=true to make this a failure)");
}

/// Open the adapter for a test: `None` (reported as skipped) when there is none, except in CI,
/// where a missing adapter is a failure.
pub fn gpu_for(test: &str, choice: BackendChoice) -> Option<Gpu> {
    match Gpu::open(choice) {
        Ok(g) => Some(g),
        Err(e) => {
            assert!(!in_ci(), "CI requires a GPU adapter for {choice:?}: {e}");
            report_skip(test, &format!("no {choice:?} adapter ({e})"));
            None
        }
    }
}

/// An empty folder for one test: `target/tmp/<group>/<name>`.
pub fn fresh_dir(group: &str, name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(group).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A sweep folder's `results.csv` without its wall-time column (the one column allowed to
/// differ between runs of the same plan).
pub fn results_without_wall(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let wall = header.iter().position(|h| *h == "wall_s").unwrap();
    text.lines()
        .map(|l| l.split(',').enumerate().filter(|(i, _)| *i != wall).map(|(_, c)| c).collect::<Vec<_>>().join(","))
        .collect::<Vec<_>>()
        .join("\n")
}

/// A lone rendered run of `sc` with the sensor `cfg`, the look-ahead on or off: its log as CSV
/// text (what `log.csv` holds, without the header), the run's result, and the look-ahead's
/// counts.
pub fn rendered_log(
    gpu: &Gpu,
    sc: &smc_servo::scenario::Scenario,
    cfg: &smc_servo::sensor::RenderedConfig,
    look_ahead: bool,
) -> (String, smc_servo::sim::RunResult, Option<(u64, u64)>) {
    use smc_servo::output::LogRow;
    use smc_servo::sim::FrameRecord;
    let m = sc.model().unwrap();
    let mut c = m.controller;
    let mut sensor =
        smc_servo::sensor::RenderedSensor::new(gpu, cfg.clone()).unwrap().with_look_ahead(look_ahead).unwrap();
    let mut csv = String::new();
    let res = smc_servo::sim::run(
        &m.timing,
        &m.plant,
        &mut c,
        &mut sensor,
        &mut |r: &FrameRecord| {
            LogRow::from_record(r).write_csv(&mut csv);
            csv.push('\n');
            Ok(())
        },
        None,
    )
    .unwrap();
    (csv, res, sensor.look_ahead_counts())
}

/// Centroid of the redness R − max(G, B) over the whole image (pixel centres at i + ½).
pub fn red_centroid(img: &image::RgbaImage) -> (f64, f64, f64) {
    let (mut m00, mut m10, mut m01) = (0.0, 0.0, 0.0);
    for (x, y, p) in img.enumerate_pixels() {
        let w = (p[0] as i32 - p[1].max(p[2]) as i32).max(0) as f64;
        m00 += w;
        m10 += w * (x as f64 + 0.5);
        m01 += w * (y as f64 + 0.5);
    }
    (m10 / m00, m01 / m00, m00)
}
