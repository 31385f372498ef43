//! The loop closed image by image (render → track → control → arm). Needs a GPU adapter
//! (lavapipe in CI); elsewhere, without one, each test says it skipped.

use std::path::PathBuf;
use std::process::{Command, Output};

use crate::common;

use smc_servo::run::sensor::{FullFrames, RenderedConfig, RenderedSensor, TrackerPath};
use smc_servo::scenario;
use smc_servo::sim::{self, FrameRecord, IdealSensor, TrackStatus};
use smc_servo::vision::gpu::BackendChoice;

fn tmp(name: &str) -> PathBuf {
    common::fresh_dir("loop", name)
}

fn run(args: &[&str]) -> Output {
    common::smc_servo().args(args).output().expect("spawn")
}

/// The paper's experiment, rendered: S0→S1→S2→S3→S0, (16) at every frame, residual within
/// 1 px of the ideal-measurement run, tracking error RMS ≤ 0.3 px; on both tracker paths.
#[test]
fn paper_rendered_matches_the_ideal_run() {
    let gpu = common::gpu_or_skip!();
    let sc = scenario::builtin("paper").unwrap();
    let ideal = {
        let m = sc.model().unwrap();
        let mut c = m.controller;
        let mut s = IdealSensor::new(m.measurement_sigma, m.seed);
        sim::run(&m.timing, m.plant.as_plant(), &mut c, &mut s, &mut |_: &FrameRecord| Ok(()), None).unwrap()
    };
    for path in [TrackerPath::Cpu, TrackerPath::Gpu] {
        let m = sc.model().unwrap();
        let mut c = m.controller;
        let cfg = RenderedConfig { path, ..RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never) };
        let mut s = RenderedSensor::new(&gpu, cfg).unwrap();
        let (mut sq, mut n, mut bad) = (0.0, 0usize, Vec::new());
        let mut obs = |r: &FrameRecord| {
            if Some(r.control.e_norm) > r.control.phi_m {
                bad.push(r.sample.t);
            }
            if let Some(y) = &r.measurement.y {
                sq += (y - &r.sample.truth.y).norm_squared();
                n += 1;
            }
            assert!(r.measurement.y.is_some() || r.measurement.status == TrackStatus::Lost);
            Ok(())
        };
        let res = sim::run(&m.timing, m.plant.as_plant(), &mut c, &mut s, &mut obs, None).unwrap();
        assert!(bad.is_empty(), "{path:?}: (16) violated at {bad:?}");
        let seq: Vec<usize> = std::iter::once(res.switches.first().map_or(0, |s| s.from))
            .chain(res.switches.iter().map(|s| s.to))
            .collect();
        assert_eq!(seq, vec![0, 1, 2, 3, 0], "{path:?}");
        let track_rms = (sq / n as f64).sqrt();
        let rms = res.residual().rms;
        let ideal_rms = ideal.residual().rms;
        eprintln!(
            "{path:?}: residual {rms:.3} px (ideal {ideal_rms:.3}), tracking rms {track_rms:.4} px, {} lost",
            res.lost_frames
        );
        // Measured: residual 1.541 px against 1.784 ideal, tracking error rms 0.0217 px.
        assert!((rms - ideal_rms).abs() <= 0.5, "{path:?}: residual {rms} vs ideal {ideal_rms}");
        assert!(track_rms <= 0.04, "{path:?}: tracking error rms {track_rms}");
    }
}

/// Dumping frames renders whole frames instead of windows: the results must not change.
#[test]
fn dump_frames_does_not_change_the_run_and_outputs_decode() {
    let d = tmp("dump");
    let (a, b) = (d.join("plain"), d.join("dumped"));
    let o = run(&["run", "--duration", "4", "--out", a.to_str().unwrap()]);
    if common::binary_lacked_gpu(common::test_name!(), &o) {
        return;
    }
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&["run", "--duration", "4", "--dump-frames", "--animation", "--out", b.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let la = std::fs::read_to_string(a.join("log.csv")).unwrap();
    let lb = std::fs::read_to_string(b.join("log.csv")).unwrap();
    assert!(la == lb, "log.csv differs with --dump-frames");
    let frames = la.lines().count() - 1;
    let pngs: Vec<_> = std::fs::read_dir(b.join("frames")).unwrap().collect();
    assert_eq!(pngs.len(), frames);
    let f0 = image::open(b.join("frames/000000.png")).unwrap();
    assert_eq!((f0.width(), f0.height()), (640, 480));
    let last = image::open(b.join(format!("frames/{:06}.png", frames - 1))).unwrap();
    assert_eq!(last.width(), 640);
    // Dumped frames carry the camera's noise (added by the encoder threads): each channel its
    // own, so most grey pixels have R ≠ G (a clean frame: only the disc's edge and inside).
    let rgb = last.to_rgb8();
    let coloured = rgb.pixels().filter(|p| p[0] != p[1]).count() as f64 / rgb.pixels().len() as f64;
    assert!(coloured > 0.7, "dumped frame looks noise-free: {coloured:.3} of pixels with R ≠ G");
    // Animation: a GIF with about 10 frames per simulated second, downscaled to 480 px wide.
    let gif = std::fs::File::open(b.join("animation.gif")).unwrap();
    let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(gif)).unwrap();
    use image::AnimationDecoder;
    let anim: Vec<_> = dec.into_frames().collect::<Result<_, _>>().unwrap();
    assert!(anim.len() >= 40 && anim.len() <= 42, "{} animation frames", anim.len());
    assert_eq!(anim[0].buffer().dimensions(), (480, 360));
    // Noise-free frames, each only where it changed: the paper run's 401 frames stay near 1.7 MB.
    let gif_bytes = std::fs::metadata(b.join("animation.gif")).unwrap().len();
    assert!(gif_bytes < 500_000, "animation.gif is {gif_bytes} bytes for {} frames", anim.len());
    for (name, size) in [
        ("fig3_monitor.png", (1000, 700)),
        ("fig4_error_control.png", (1000, 700)),
        ("fig5_trajectory.png", (960, 760)),
        ("psi.png", (1000, 700)),
    ] {
        let img = image::open(b.join("plots").join(name)).unwrap();
        assert_eq!((img.width(), img.height()), size, "{name}");
    }
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(b.join("summary.json")).unwrap()).unwrap();
    for key in ["adapter", "tracker_path", "tracking_error_px", "fps", "lost_frames"] {
        assert!(!s[key].is_null(), "summary lacks {key}");
    }
    assert_eq!(s["frames_dumped"].as_u64().unwrap() as usize, frames);
}

/// `plot DIR` on a log cut in the middle of a row draws what is there and says so.
#[test]
fn plot_redraws_from_a_truncated_log() {
    let d = tmp("plot");
    let run_dir = d.join("run");
    let o = run(&["run", "--measurement", "ideal", "--duration", "6", "--out", run_dir.to_str().unwrap()]);
    assert!(o.status.success());
    let log = std::fs::read_to_string(run_dir.join("log.csv")).unwrap();
    let cut = &log[..log.len() * 2 / 3];
    let cut_dir = d.join("cut");
    std::fs::create_dir_all(&cut_dir).unwrap();
    std::fs::write(cut_dir.join("log.csv"), cut).unwrap();
    let o = run(&["plot", cut_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("partial or malformed row"), "{err}");
    for name in ["fig3_monitor.png", "fig4_error_control.png", "fig5_trajectory.png", "psi.png"] {
        image::open(cut_dir.join("plots").join(name)).unwrap();
    }
    let o = run(&["plot", d.join("nothing-here").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
}

/// Ctrl-C stops cleanly: the log is whole, the summary says interrupted.
#[test]
fn interrupt_leaves_valid_files() {
    let d = tmp("interrupt").join("out");
    let mut child = common::smc_servo()
        .args(["run", "--measurement", "ideal", "--duration", "200000", "--out", d.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the run has started writing, then interrupt it.
    let log = d.join("log.csv");
    for _ in 0..100 {
        if std::fs::metadata(&log).map(|m| m.len() > 10_000).unwrap_or(false) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let ok = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(ok.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "Ctrl-C's exit code: {status:?}");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["interrupted"], serde_json::json!(true));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.ends_with('\n'));
    let rows = text.lines().count() - 1;
    assert_eq!(rows as u64, s["frames"].as_u64().unwrap());
    assert!(rows < 6_000_001);
}

/// A run of any valid duration keeps a flat resident set: the 10⁶ s run at 10 kHz (10¹⁰ frames,
/// which once asked for a 160 GB buffer up front and aborted) runs, stays small, and stops on
/// Ctrl-C with a whole log and `"interrupted": true`. Measured: 7.4 MB resident after 20 s.
#[cfg(target_os = "linux")]
#[test]
fn memory_does_not_grow_with_the_duration() {
    let d = tmp("long").join("out");
    let mut child = common::smc_servo()
        .args(["run", "--measurement", "ideal", "--duration", "1e6", "--out", d.to_str().unwrap()])
        .args(["--set", "timing.fps=10000", "--set", "timing.inner_step=0.0001"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let status = format!("/proc/{}/status", child.id());
    let rss_kb = |key: &str| -> u64 {
        let text = std::fs::read_to_string(&status).unwrap_or_default();
        let line = text.lines().find(|l| l.starts_with(key)).unwrap_or("");
        line.split_whitespace().nth(1).and_then(|v| v.parse().ok()).unwrap_or(0)
    };
    let log = d.join("log.csv");
    let log_mb = || std::fs::metadata(&log).map_or(0.0, |m| m.len() as f64 / 1e6);
    // The loop's only state that grows is its 10-s rings (residuals, chattering), sized by the
    // frame rate: full after 10 s simulated, 100 000 rows here (about 15 MB of log). So the
    // resident set is sampled against the rows written, not the clock: from 30 MB of log (the
    // rings long full) to 60 MB (190 000 rows more), however slow a loaded machine runs it;
    // a leak of 8 bytes a row would add 1.5 MB over that stretch.
    let started = std::time::Instant::now();
    let mut samples: Vec<(f64, u64)> = Vec::new();
    while log_mb() < 60.0 && started.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        samples.push((log_mb(), rss_kb("VmRSS:")));
    }
    let peak = rss_kb("VmHWM:");
    let ok = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(ok.success());
    let exit = child.wait().unwrap();
    assert_eq!(exit.code(), Some(130), "Ctrl-C's exit code: {exit:?}");
    let median = |v: &[(f64, u64)]| -> u64 {
        let mut r: Vec<u64> = v.iter().map(|s| s.1).collect();
        r.sort_unstable();
        r[r.len() / 2]
    };
    let warm: Vec<(f64, u64)> = samples.iter().copied().filter(|(mb, _)| *mb >= 30.0).collect();
    assert!(warm.len() >= 10 && warm.last().unwrap().0 >= 59.0, "the run wrote too little to judge: {samples:?}");
    let k = (warm.len() / 4).max(3);
    let (early, late) = (median(&warm[..k]), median(&warm[warm.len() - k..]));
    assert!(
        late < early + 1_500,
        "resident set grew from {early} kB to {late} kB between 30 and 60 MB of log (a leak per row?)"
    );
    assert!(peak < 100_000, "peak resident set {peak} kB");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["interrupted"], serde_json::json!(true));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.ends_with('\n'));
    assert_eq!((text.lines().count() - 1) as u64, s["frames"].as_u64().unwrap());
}

/// A run's log is the same bytes whether it runs alone or in lock step with others (a batch of 1
/// or of 64, at the first, the last and both middle places, next to runs that lose the target
/// and re-acquire it every frame, end early, or fail), on both drivers.
#[test]
fn batched_runs_log_the_bytes_of_lone_runs() {
    use smc_servo::run::lockstep::Batcher;
    use smc_servo::run::sensor::Tracking;
    let base = scenario::ScenarioTree::read("paper").unwrap();
    let paper = ["duration=8".to_string()];
    let neighbour = |k: usize| -> Vec<String> {
        let psi = -3.0 + 0.1 * k as f64;
        let mut o = vec![format!("camera.psi.initial={psi}"), "camera.psi.events=[]".into(), "duration=8".into()];
        match k % 4 {
            0 => o.push("controller.kind=\"fixed-s\"".into()), // diverges where S₀ is not stabilising
            1 => o[2] = "duration=3".into(),                   // ends early
            _ => {}
        }
        o
    };
    for backend in [BackendChoice::Vulkan, BackendChoice::Gl] {
        let Some(gpu) = common::gpu_for(common::test_name!(), backend) else { continue };
        // Alone.
        let sc = base.with(&paper).unwrap();
        let (want, alone, _) =
            common::rendered_log(&gpu, &sc, &RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never), false);
        assert!(
            want.lines().count() == 241 && alone.lost_frames >= 1,
            "the lone run re-acquires at least once ({} lines, {} lost)",
            want.lines().count(),
            alone.lost_frames
        );
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        for (size, at) in [(1usize, vec![0usize]), (64, vec![0, 31, 32, 63])] {
            let mut models: Vec<_> = (0..size)
                .map(|k| {
                    let sc = base.with(&if at.contains(&k) { paper.to_vec() } else { neighbour(k) }).unwrap();
                    (
                        sc.model().unwrap(),
                        Tracking::new(RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never)).unwrap(),
                    )
                })
                .collect();
            let (mut lanes, logs): (Vec<_>, Vec<_>) =
                models.iter_mut().map(|(m, t)| common::logged_lane(m, t.clone())).unzip();
            let mut batcher = Batcher::new(&gpu, size).unwrap();
            batcher.run(&mut lanes, &pool).unwrap();
            let results: Vec<_> = lanes.into_iter().map(|l| l.finish().0).collect();
            for &k in &at {
                let got = common::log_csv(&logs[k].lock().unwrap());
                assert!(got == want, "{backend:?}: batch of {size}, place {k}: the log differs from the lone run's");
                let r = results[k].as_ref().unwrap();
                assert_eq!((r.switches.len(), r.lost_frames), (alone.switches.len(), alone.lost_frames));
            }
            if size == 64 {
                let lost: u64 = results.iter().filter_map(|r| r.as_ref().ok()).map(|r| r.lost_frames).sum();
                assert!(lost > 100, "{backend:?}: the neighbours should lose the target often (lost {lost})");
                assert_eq!(logs[1].lock().unwrap().len(), 91, "a 3 s neighbour ends early");
            }
        }
    }
}

/// The tracker's window may be as large as the frame (a square frame, window = its side): the
/// batched run's log is still the lone run's.
#[test]
fn batched_window_as_large_as_the_frame() {
    use smc_servo::run::lockstep::Batcher;
    use smc_servo::run::sensor::Tracking;
    let gpu = common::gpu_or_skip!();
    let o: Vec<String> =
        ["duration=3", "camera.width=480", "camera.height=480", "tracker.window=480"].map(String::from).to_vec();
    let sc = scenario::ScenarioTree::read("paper").unwrap().with(&o).unwrap();
    let cfg = RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never);
    let mut statuses = Vec::new();
    let (want, _, _) = common::rendered_run(&gpu, &sc, &cfg, false, &mut |r| statuses.push(r.measurement.status));
    // In its window, but for the camera's turn after the second switch: the disc's image jumps
    // by about 84 px, which the tracker does not take for the disc in the window (it might be a
    // look-alike) but re-acquires at the next frame.
    let not_ok: Vec<TrackStatus> = statuses.iter().skip(1).copied().filter(|s| *s != TrackStatus::Ok).collect();
    assert_eq!(not_ok, [TrackStatus::Lost, TrackStatus::Acquired], "the lone run tracks in its window: {statuses:?}");
    let mut m = sc.model().unwrap();
    let (lane, log) = common::logged_lane(&mut m, Tracking::new(cfg).unwrap());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    Batcher::new(&gpu, 2).unwrap().run(&mut [lane], &pool).unwrap();
    assert!(common::log_csv(&log.lock().unwrap()) == want, "the batched log differs from the lone run's");
}

/// Rendering the next frame while this one is tracked (the look-ahead, latency ≥ one period)
/// changes no byte of the log, on both drivers: in the paper run (a loss and re-acquisition),
/// with a ψ step at the very time of a switch (so the look-ahead, made before the switch, drew
/// the old camera), in a fast circle whose disc outruns the look-ahead's margin, and at L < T
/// (no look-ahead at all).
#[test]
fn look_ahead_logs_the_bytes_of_a_plain_run() {
    let base = scenario::ScenarioTree::read("paper").unwrap();
    let cases: [(&str, &[&str]); 4] = [
        ("paper", &["duration=8"]),
        (
            "step at a switch",
            &["duration=6", "camera.psi.events=[{kind=\"after-switch\", switch=1, delay=0.0, to=1.2}]"],
        ),
        ("fast", &["duration=4", "reference.radius=110", "reference.omega=9", "camera.psi.events=[]"]),
        ("short latency", &["duration=3", "timing.latency=0.02"]),
    ];
    for backend in [BackendChoice::Vulkan, BackendChoice::Gl] {
        let Some(gpu) = common::gpu_for(common::test_name!(), backend) else { continue };
        for (name, o) in cases {
            let sc = base.with(&o.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
            let cfg = RenderedConfig::from_scenario(&sc, &gpu, FullFrames::Never);
            let cfg = RenderedConfig { path: TrackerPath::Cpu, ..cfg };
            let log = |ahead: bool| {
                let (csv, res, counts) = common::rendered_log(&gpu, &sc, &cfg, ahead);
                (csv, res.lost_frames, counts)
            };
            let (plain, lost, none) = log(false);
            let (ahead, _, counts) = log(true);
            assert_eq!(none, None);
            assert!(ahead == plain, "{backend:?}, {name}: the look-ahead changed the log");
            let (hits, misses) = counts.unwrap();
            let frames = plain.lines().count() as u64;
            assert_eq!(hits + misses, frames);
            match name {
                // Frame 0 and the re-acquisition have no look-ahead.
                "paper" | "step at a switch" => assert!(
                    lost >= 1 && misses >= 2 && hits > frames * 9 / 10,
                    "{backend:?}: {name}: {hits} hits, {misses} misses, {lost} lost"
                ),
                "fast" => assert!(misses >= 10 && hits >= 10, "{backend:?}: fast: {hits} hits, {misses} misses"),
                _ => assert_eq!(hits, 0, "{backend:?}: L < T must not look ahead"),
            }
        }
    }
}

/// The batch's per-lane phase figures of `smc-servo bench`: every phase timed (positive,
/// finite), the lane-frame their sum.
#[test]
fn a_batchs_phases_are_each_timed() {
    let gpu = common::gpu_or_skip!();
    let m = smc_servo::app::bench::batch_phase_figures(&gpu, 4, 40).unwrap();
    let f = |k: &str| m.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
    let phases = ["plan", "submit", "wait", "read", "complete"].map(|p| f(&format!("batch_lane_{p}_us")));
    assert!(phases.iter().all(|v| v.is_finite() && *v > 0.0), "{m:?}");
    assert!((phases.iter().sum::<f64>() - f("batch_lane_frame_us")).abs() < 1e-9, "{m:?}");
    assert_eq!(f("batch_lanes"), 4.0);
}

/// Runs in one process render on its one device (`runner::process_gpu`: opened once, so that a
/// library's caller does not pay a device and the driver's first draws per run), and a run on
/// that device — its pipelines warm from other runs, affine and through a lens — logs the bytes
/// of the binary's run in a process of its own.
#[test]
fn runs_in_one_process_share_its_device_and_log_a_lone_processs_bytes() {
    use smc_servo::app::commands::{self, RunRequest};
    use smc_servo::app::runner;
    let gpu = match runner::process_gpu(BackendChoice::Auto) {
        Ok(g) => g,
        Err(e) => {
            assert!(!common::in_ci(), "CI requires a GPU adapter: {e}");
            return common::report_skip(common::test_name!(), "no GPU adapter");
        }
    };
    let again = runner::process_gpu(BackendChoice::Auto).unwrap();
    assert!(std::sync::Arc::ptr_eq(&gpu, &again));
    let lens = ["camera.model=\"pinhole\"", "camera.tilt=[-0.3, 0.2]", "camera.distortion=[0.15, 0.0, 0.0, 0.0, 0.0]"];
    for (k, extra) in [&[][..], &lens[..]].into_iter().enumerate() {
        let mut sets: Vec<String> = vec!["duration=3.0".into()];
        sets.extend(extra.iter().map(|s| s.to_string()));
        let sc = scenario::builtin("faults").unwrap().with_overrides(&sets).unwrap();
        let mut logs = Vec::new();
        for i in 0..2 {
            let dir = tmp(&format!("process-device-{k}-{i}"));
            let mut req = RunRequest::new(sc.clone()).unwrap();
            req.out = Some(dir.clone());
            req.force = true;
            commands::run(&req, None, &mut |_| {}).unwrap();
            logs.push(std::fs::read_to_string(dir.join("log.csv")).unwrap());
        }
        let dir = tmp(&format!("process-device-{k}-binary"));
        let mut args = vec!["run", "--scenario", "faults", "--force", "--out", dir.to_str().unwrap()];
        for s in &sets {
            args.extend(["--set", s.as_str()]);
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let lone = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        assert!(logs[0] == lone && logs[1] == lone, "camera {k}: a run on the process's device logged other bytes");
    }
}
