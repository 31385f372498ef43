//! What the integration tests share: the rule for tests that need a GPU adapter (`gpu_or_skip!`,
//! `gpu_for`, `backends`), the program's binary, test folders and a few readings of outputs.
//!
//! Without an adapter a GPU test skips, and says so where the test summary shows it (written
//! straight to the terminal's stderr, which the test harness does not capture); in CI
//! (`CI=true`) a missing adapter is a failure, so the GPU paths really run there.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use smc_servo::vision::gpu::{BackendChoice, Gpu};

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

/// The path of the test calling it (`it::render::golden_images`), for skip reports.
macro_rules! test_name {
    () => {{
        fn here() {}
        let name = std::any::type_name_of_val(&here);
        name.strip_suffix("::here").unwrap_or(name)
    }};
}
pub(crate) use test_name;

/// The test's GPU (the `Auto` backend, or the one given), or a return from the test when there
/// is no adapter: reported as skipped, and a failure in CI (see [`gpu_for`]).
macro_rules! gpu_or_skip {
    () => {
        $crate::common::gpu_or_skip!(smc_servo::vision::gpu::BackendChoice::Auto)
    };
    ($choice:expr) => {
        match $crate::common::gpu_for($crate::common::test_name!(), $choice) {
            Some(gpu) => gpu,
            None => return,
        }
    };
}
pub(crate) use gpu_or_skip;

/// The adapters of both drivers (Vulkan lavapipe and GL llvmpipe in CI); each one missing is
/// reported as a skip of `test`.
pub fn backends(test: &str) -> Vec<(BackendChoice, Gpu)> {
    [BackendChoice::Vulkan, BackendChoice::Gl].iter().filter_map(|&b| gpu_for(test, b).map(|g| (b, g))).collect()
}

/// Whether the binary's run `o` failed for want of a GPU adapter (exit code 1, the adapter named):
/// then reported as a skip of `test`, and a failure in CI.
pub fn binary_lacked_gpu(test: &str, o: &Output) -> bool {
    if o.status.code() == Some(1) && String::from_utf8_lossy(&o.stderr).contains("adapter") {
        assert!(!in_ci(), "CI requires a GPU adapter: {}", String::from_utf8_lossy(&o.stderr).trim());
        report_skip(test, "no GPU adapter");
        return true;
    }
    false
}

/// The `smc-servo` binary, with a runtime folder for Mesa's loader and without the caller's
/// `RUST_BACKTRACE` (errors must stay one line).
pub fn smc_servo() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_smc-servo"));
    c.env_remove("RUST_BACKTRACE");
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    c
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

/// A log's rows as `log.csv` holds them, without the header.
pub fn log_csv(rows: &[smc_servo::report::output::LogRow]) -> String {
    let mut s = String::new();
    for r in rows {
        r.write_csv(&mut s);
        s.push('\n');
    }
    s
}

/// A lone rendered run of `sc` with the sensor `cfg`, the look-ahead on or off, each record
/// shown to `each`: its log as CSV text (what `log.csv` holds, without the header), the run's
/// result, and the look-ahead's counts.
pub fn rendered_run(
    gpu: &Gpu,
    sc: &smc_servo::scenario::Scenario,
    cfg: &smc_servo::run::sensor::RenderedConfig,
    look_ahead: bool,
    each: &mut dyn FnMut(&smc_servo::sim::FrameRecord),
) -> (String, smc_servo::sim::RunResult, Option<(u64, u64)>) {
    use smc_servo::report::output::LogRow;
    use smc_servo::sim::FrameRecord;
    let m = sc.model().unwrap();
    let mut c = m.controller;
    let mut sensor =
        smc_servo::run::sensor::RenderedSensor::new(gpu, cfg.clone()).unwrap().with_look_ahead(look_ahead).unwrap();
    let mut csv = String::new();
    let res = smc_servo::sim::run(
        &m.timing,
        &m.plant,
        &mut c,
        &mut sensor,
        &mut |r: &FrameRecord| {
            LogRow::from_record(r).write_csv(&mut csv);
            csv.push('\n');
            each(r);
            Ok(())
        },
        None,
    )
    .unwrap();
    (csv, res, sensor.look_ahead_counts())
}

/// A lane of a batch for `m` seen through `tracking`, logging its rows: the lane and its log.
pub fn logged_lane(
    m: &mut smc_servo::scenario::Model,
    tracking: smc_servo::run::sensor::Tracking,
) -> (
    smc_servo::run::lockstep::BorrowingLane<'_, smc_servo::scenario::PlantModel>,
    std::sync::Arc<std::sync::Mutex<Vec<smc_servo::report::output::LogRow>>>,
) {
    let log: std::sync::Arc<std::sync::Mutex<Vec<smc_servo::report::output::LogRow>>> = Default::default();
    let kept = log.clone();
    let sensor = smc_servo::run::lockstep::LaneSensor::batched(tracking);
    let lane = smc_servo::run::lockstep::Lane::new(&m.timing, &m.plant, m.controller.as_mut(), sensor).observed_by(
        Box::new(move |r: &smc_servo::sim::FrameRecord| {
            kept.lock().unwrap().push(smc_servo::report::output::LogRow::from_record(r));
            Ok(())
        }),
    );
    (lane, log)
}

/// [`rendered_run`] without a look at the records.
pub fn rendered_log(
    gpu: &Gpu,
    sc: &smc_servo::scenario::Scenario,
    cfg: &smc_servo::run::sensor::RenderedConfig,
    look_ahead: bool,
) -> (String, smc_servo::sim::RunResult, Option<(u64, u64)>) {
    rendered_run(gpu, sc, cfg, look_ahead, &mut |_| {})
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
