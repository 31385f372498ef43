//! The binary end to end: every bad-input class gives exit code 2 and one line on stderr, the
//! `scenario show` TOML reproduces the built-in run, outputs are complete.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    common::fresh_dir("cli", name)
}

fn run(args: &[&str]) -> Output {
    common::smc_servo().args(args).output().expect("spawn smc-servo")
}

/// stderr lines that are ours (Mesa's loader may add its own warnings on some machines).
fn our_lines(o: &Output) -> Vec<String> {
    String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| !l.contains("XDG_RUNTIME_DIR") && !l.trim().is_empty())
        .map(String::from)
        .collect()
}

fn assert_input_error(o: &Output, want: &str, what: &str) {
    let lines = our_lines(o);
    assert_eq!(o.status.code(), Some(2), "{what}: exit code {:?}, stderr {lines:?}", o.status.code());
    assert_eq!(lines.len(), 1, "{what}: expected one line, got {lines:?}");
    assert!(lines[0].contains(want), "{what}: {:?} does not mention {want:?}", lines[0]);
    assert!(!lines[0].contains("panicked"), "{what}: panic");
}

#[test]
fn scenario_show_round_trips_through_a_file() {
    let d = tmp("roundtrip");
    for name in ["paper", "paper-fixed", "aligned", "nonlinear-mimo", "siso-unknown-sign"] {
        let show = run(&["scenario", "show", name]);
        assert!(show.status.success());
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, &show.stdout).unwrap();
        let (a, b) = (d.join(format!("{name}-builtin")), d.join(format!("{name}-file")));
        let ra = run(&[
            "run",
            "--measurement",
            "ideal",
            "--scenario",
            name,
            "--duration",
            "12",
            "--out",
            a.to_str().unwrap(),
        ]);
        let rb = run(&[
            "run",
            "--measurement",
            "ideal",
            "--scenario",
            file.to_str().unwrap(),
            "--duration",
            "12",
            "--out",
            b.to_str().unwrap(),
        ]);
        assert!(ra.status.success() && rb.status.success(), "{name}: {:?}", our_lines(&rb));
        let la = std::fs::read(a.join("log.csv")).unwrap();
        let lb = std::fs::read(b.join("log.csv")).unwrap();
        assert!(la == lb, "{name}: the file run differs from the built-in run");
    }
}

#[test]
fn run_writes_log_and_summary_and_prints_switches() {
    let d = tmp("paper").join("out");
    let o = run(&["run", "--scenario", "paper", "--measurement", "ideal", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{:?}", our_lines(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("switch sequence: 0→1→2→3→0"), "{stdout}");
    let log = std::fs::read_to_string(d.join("log.csv")).unwrap();
    let mut lines = log.lines();
    assert!(lines.next().unwrap().starts_with("t,frame,y1,y2,ym1,ym2,e1,e2,e_norm,phi_m,q,k,u1,u2,theta1,theta2,psi"));
    let rows: Vec<&str> = lines.collect();
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["frames"].as_u64().unwrap() as usize, rows.len());
    assert!(!log.contains("NaN") && !log.contains("inf"));
    for key in ["scenario", "seed", "measurement", "frames", "duration_s", "wall_s", "switches", "final_q", "residual"]
    {
        assert!(!s[key].is_null(), "summary.json lacks {key}");
    }
    assert_eq!(s["switches"].as_array().unwrap().len(), 4);
    // Measured 1.784 px (ideal measurement, seed 1); margin 18 %.
    assert!(s["residual"]["rms_last_10s"].as_f64().unwrap() < 2.1);

    // A non-empty folder is not overwritten without --force, and is with it.
    let again = run(&["run", "--measurement", "ideal", "--duration", "1", "--out", d.to_str().unwrap()]);
    assert_input_error(&again, "--force", "non-empty output");
    let forced = run(&["run", "--measurement", "ideal", "--duration", "1", "--force", "--out", d.to_str().unwrap()]);
    assert!(forced.status.success());
}

#[test]
fn scenarios_lists_builtins() {
    let o = run(&["scenarios"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for n in ["paper", "paper-fixed", "aligned", "nonlinear-mimo", "siso-unknown-sign"] {
        assert!(s.lines().any(|l| l.starts_with(n)), "{s}");
    }
}

#[test]
fn bad_input_gives_exit_2_and_one_line() {
    let d = tmp("bad");
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let cases: Vec<(String, &str)> = vec![
        (write("syntax.toml", "duration = = 3\n"), "line 1"),
        (write("unknown.toml", "[arm]\nlength = 3\n"), "length"),
        (write("type.toml", "[timing]\nfps = \"fast\"\n"), "timing.fps"),
        (write("nan.toml", "[controller]\nc = nan\n"), "controller.c"),
        (write("inf.toml", "duration = inf\n"), "duration"),
        (write("fps.toml", "[timing]\nfps = 0\n"), "timing.fps"),
        (write("duration.toml", "duration = -5\n"), "duration"),
        (write("gamma.toml", "[reference]\ngamma = [1.0, -1.0]\n"), "reference.gamma[1]"),
        (write("lm.toml", "[monitor]\nlambda_m = 0\n"), "monitor.lambda_m"),
        (write("lc.toml", "[monitor]\nlambda_c = -0.9\n"), "monitor.lambda_c"),
        (write("c.toml", "[controller]\nc = 0\n"), "controller.c"),
        (write("l1.toml", "[arm]\nl1 = -300\n"), "arm.l1"),
        (write("empty-set.toml", "[controller]\nprecompensators = []\n"), "precompensators"),
        (write("shape-set.toml", "[controller]\nprecompensators = [[[1.0, 0.0], [0.0]]]\n"), "precompensators"),
        (write("dim-set.toml", "[controller]\nprecompensators = [[[1.0]]]\n"), "precompensators"),
        (
            write(
                "order.toml",
                "[[camera.psi.events]]\nkind = \"step\"\nt = 5.0\nto = 1.0\n[[camera.psi.events]]\nkind = \"step\"\nt = 1.0\nto = 0.0\n",
            ),
            "out of order",
        ),
        (d.join("missing.toml").to_str().unwrap().to_string(), "not found"),
    ];
    for (file, want) in &cases {
        let out = d.join("never");
        let o = run(&["run", "--scenario", file, "--out", out.to_str().unwrap()]);
        assert_input_error(&o, want, file);
        assert!(!out.exists(), "{file}: output folder created despite the error");
    }
    let out = d.join("never").to_str().unwrap().to_string();
    let flag_cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["run", "--scenario", "nonesuch"], "nonesuch"),
        (vec!["run", "--bogus"], "--bogus"),
        (vec!["run", "--seed", "minus-one"], "--seed"),
        (vec!["run", "--duration", "NaN"], "--duration"),
        (vec!["run", "--measurement", "telepathy"], "--measurement"),
        (vec!["run", "--measurement", "ideal", "--dump-frames"], "--dump-frames"),
        (vec!["run", "--tracker", "abacus"], "--tracker"),
        (vec!["run", "--backend", "metal"], "--backend"),
        (vec!["run", "--set", "tracker.window=1000"], "tracker.window"),
        (vec!["run", "--set", "tracker.threshold=300"], "tracker.threshold"),
        (vec!["run", "--set", "plant.kind=\"teapot\""], "plant.kind"),
        (vec!["run", "--scenario", "siso-unknown-sign", "--set", "plant.kp=0"], "plant.kp"),
        (vec!["run", "--scenario", "siso-unknown-sign", "--measurement", "rendered"], "--measurement"),
        (vec!["run", "--scenario", "nonlinear-mimo", "--set", "plant.eta0=[1.0]"], "plant.eta0"),
        (vec!["run", "--set", "controller.c"], "KEY=VALUE"),
        (vec!["run", "--set", "controller.c=-1"], "controller.c"),
        (vec!["run", "--set", "controller.nokey=1"], "nokey"),
        (vec!["run", "--out", "/proc/smc-servo-cannot-write"], "/proc/smc-servo-cannot-write"),
        (vec!["frobnicate"], "frobnicate"),
        (vec!["scenario", "show", "nonesuch"], "nonesuch"),
    ];
    for (args, want) in flag_cases {
        let mut a = args.clone();
        if args[0] == "run" && !args.contains(&"--out") {
            a.extend(["--out", out.as_str()]);
        }
        let o = run(&a);
        assert_input_error(&o, want, &format!("{args:?}"));
    }
    assert!(!Path::new(&out).exists());
}

#[test]
fn render_bad_input_gives_exit_2_before_the_gpu() {
    let d = tmp("render-bad");
    let png = d.join("f.png");
    let png = png.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--theta", "abc,1", "--out", png], "--theta"),
        (vec!["--theta", "1", "--out", png], "--theta"),
        (vec!["--theta", "1,nan", "--out", png], "--theta"),
        (vec!["--psi", "north", "--out", png], "--psi"),
        (vec!["--psi", "inf", "--out", png], "--psi"),
        (vec!["--noise", "-1", "--out", png], "--noise"),
        (vec!["--out", "/nonexistent-folder/f.png"], "/nonexistent-folder"),
        (vec!["--out", "/proc/f.png"], "/proc/f.png"),
        (vec!["--out", d.to_str().unwrap()], "--out"),
        (vec!["--out", "f.bmp"], ".png"),
        (vec!["--backend", "metal", "--out", png], "--backend"),
        (vec!["--scenario", "nonesuch", "--out", png], "nonesuch"),
        (vec!["--psi", "1.0"], "--out"),
    ];
    for (args, want) in cases {
        let mut a = vec!["render"];
        a.extend(args.iter());
        let o = run(&a);
        assert_input_error(&o, want, &format!("{args:?}"));
        assert!(!Path::new(png).exists(), "{args:?}: wrote a file");
    }
}

/// Needs a GPU adapter (lavapipe in CI); elsewhere, without one, says so and skips.
#[test]
fn render_writes_png_and_sidecar_whose_truth_matches_the_picture() {
    let d = tmp("render-ok");
    let png = d.join("f.png");
    let o = run(&["render", "--scenario", "paper", "--psi", "2.3", "--noise", "0", "--out", png.to_str().unwrap()]);
    if common::binary_lacked_gpu(common::test_name!(), &o) {
        return;
    }
    assert!(o.status.success(), "{:?}", our_lines(&o));
    let img = image::open(&png).unwrap().to_rgba8();
    assert_eq!(img.dimensions(), (640, 480));
    let side: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("f.json")).unwrap()).unwrap();
    for key in ["kp", "y0", "disc_world_mm", "disc_px_true", "psi", "theta", "noise_sigma", "seed", "frame", "adapter"]
    {
        assert!(!side[key].is_null(), "sidecar lacks {key}");
    }
    assert_eq!(side["kp"].as_array().unwrap().len(), 2);
    let (mut m00, mut m10, mut m01) = (0.0, 0.0, 0.0);
    for (x, y, p) in img.enumerate_pixels() {
        let w = (p[0] as f64 - p[1].max(p[2]) as f64).max(0.0);
        m00 += w;
        m10 += w * (x as f64 + 0.5);
        m01 += w * (y as f64 + 0.5);
    }
    let t = &side["disc_px_true"];
    let (tx, ty) = (t[0].as_f64().unwrap(), t[1].as_f64().unwrap());
    let err = ((m10 / m00 - tx).powi(2) + (m01 / m00 - ty).powi(2)).sqrt();
    eprintln!("render: centroid off by {err:.4} px");
    // Measured 0.005 px (noise-free, the sidecar's ground truth).
    assert!(err < 0.02, "centroid off by {err} px");
}

/// The binary found no adapter: a failure in CI, a reported skip elsewhere.
/// `render` writes a path of states, `track` follows them; a corrupt file in the middle gives
/// one `error` row and exit code 2, and the others are still right.
#[test]
fn track_follows_a_rendered_sequence_and_survives_a_corrupt_file() {
    let d = tmp("track");
    let mut files = Vec::new();
    let mut truth = Vec::new();
    for k in 0..8 {
        let theta = format!("{},{}", 0.6 + 0.02 * k as f64, 2.2 - 0.015 * k as f64);
        let f = d.join(format!("f{k}.png"));
        let o = run(&[
            "render",
            "--theta",
            &theta,
            "--noise",
            "8",
            "--frame",
            &k.to_string(),
            "--out",
            f.to_str().unwrap(),
        ]);
        if common::binary_lacked_gpu(common::test_name!(), &o) {
            return;
        }
        assert!(o.status.success(), "{:?}", our_lines(&o));
        let side: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(f.with_extension("json")).unwrap()).unwrap();
        truth.push((side["disc_px_true"][0].as_f64().unwrap(), side["disc_px_true"][1].as_f64().unwrap()));
        files.push(f.to_str().unwrap().to_string());
    }
    std::fs::write(&files[4], b"not a png").unwrap();
    let mut args = vec!["track"];
    args.extend(files.iter().map(String::as_str));
    let o = run(&args);
    assert_eq!(o.status.code(), Some(2));
    let err = our_lines(&o);
    assert!(err.iter().any(|l| l.contains("f4.png")), "{err:?}");
    let text = String::from_utf8_lossy(&o.stdout);
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("file,cx,cy,m00,status"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 8);
    for (k, row) in rows.iter().enumerate() {
        if k == 4 {
            assert_eq!(row[4], "error");
            continue;
        }
        assert_eq!(row[4], if k == 0 { "acquired" } else { "ok" }, "row {k}: {row:?}");
        let (cx, cy): (f64, f64) = (row[1].parse().unwrap(), row[2].parse().unwrap());
        let e = ((cx - truth[k].0).powi(2) + (cy - truth[k].1).powi(2)).sqrt();
        eprintln!("track row {k}: error {e:.4} px");
        // Measured ≤ 0.038 px (σ = 8 grey levels).
        assert!(e < 0.08, "row {k}: error {e} px");
    }
    // --init skips the search; a bad --init or --window is an input error.
    let o = run(&["track", "--init", &format!("{},{}", truth[0].0 + 3.0, truth[0].1 - 3.0), &files[0]]);
    assert!(String::from_utf8_lossy(&o.stdout).contains(",ok"), "{:?}", String::from_utf8_lossy(&o.stdout));
    assert_input_error(&run(&["track", "--init", "a,b", &files[0]]), "--init", "bad init");
    assert_input_error(&run(&["track", "--window", "4", &files[0]]), "--window", "bad window");
    assert_input_error(&run(&["track", "--threshold", "300", &files[0]]), "--threshold", "bad threshold");
    assert_input_error(&run(&["track"]), "FILES", "no files");
}

/// No adapter at all: exit 1, one line naming the Debian package, nothing left behind.
#[test]
fn no_adapter_is_one_line_and_exit_1() {
    let d = tmp("no-adapter").join("out");
    let o = common::smc_servo()
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .args(["run", "--backend", "vulkan", "--out", d.to_str().unwrap()])
        .output()
        .unwrap();
    let lines = our_lines(&o);
    assert_eq!(o.status.code(), Some(1), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].contains("mesa-vulkan-drivers"), "{lines:?}");
    assert!(!d.exists());
}
