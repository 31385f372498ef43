//! `smc-servo sweep`: results that do not depend on the thread count or on the shard split,
//! merge, and bad plans refused before any run starts.

use crate::common;

use std::path::PathBuf;
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    common::fresh_dir("sweep", name)
}

fn run(args: &[&str]) -> Output {
    common::smc_servo().args(args).output().expect("spawn")
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

const PLAN: &str = r#"
scenario = "paper"
measurement = "ideal"
duration = 12.0
seeds = [1, 7]
success_px = 5.0
[set]
"camera.psi.events" = []
[axes]
"camera.psi.initial" = { from = -3.141592653589793, to = 3.141592653589793, steps = 8, endpoint = false }
"controller.kind" = ["smc", "calibrated", "fixed-s"]
"#;

#[test]
fn results_do_not_depend_on_jobs_or_shards() {
    let d = tmp("same");
    let plan = d.join("plan.toml");
    std::fs::write(&plan, PLAN).unwrap();
    let p = plan.to_str().unwrap();
    let out = |n: &str| d.join(n).to_str().unwrap().to_string();
    ok(&run(&["sweep", p, "--out", &out("j1"), "--jobs", "1"]));
    ok(&run(&["sweep", p, "--out", &out("j2"), "--jobs", "2"]));
    let one = common::results_without_wall(&d.join("j1"));
    assert_eq!(one.lines().count(), 1 + 8 * 3 * 2);
    assert_eq!(one, common::results_without_wall(&d.join("j2")), "--jobs 1 and --jobs 2 differ");
    for i in 1..=3 {
        ok(&run(&["sweep", p, "--out", &out(&format!("s{i}")), "--shard", &format!("{i}/3")]));
    }
    // A shard holds every third run from its own.
    let s2 = common::results_without_wall(&d.join("s2"));
    assert!(s2.lines().skip(1).all(|l| l.split(',').next().unwrap().parse::<u64>().unwrap() % 3 == 1), "{s2}");
    ok(&run(&["sweep", "merge", &out("s3"), &out("s1"), &out("s2"), "--out", &out("merged")]));
    assert_eq!(one, common::results_without_wall(&d.join("merged")), "merged shards differ from the unsharded sweep");
    let summary = std::fs::read_to_string(d.join("j1/summary.csv")).unwrap();
    assert_eq!(summary, std::fs::read_to_string(d.join("merged/summary.csv")).unwrap());
    // One group per controller; the monitor's success is the highest.
    let rate = |kind: &str| -> f64 {
        let line = summary.lines().find(|l| l.starts_with(&format!("{kind},"))).unwrap();
        line.split(',').nth(3).unwrap().parse().unwrap()
    };
    assert!(rate("smc") > rate("calibrated") && rate("smc") > rate("fixed-s"), "{summary}");
    assert_eq!(
        std::fs::read_to_string(d.join("j1/plan.toml")).unwrap(),
        std::fs::read_to_string(d.join("merged/plan.toml")).unwrap()
    );
    // The figures and the self-contained report, for the sweep and for the merge.
    for dir in ["j1", "merged"] {
        for png in ["true_rms.png", "success_by_value.png", "success.png", "true_rms_vs_misalignment.png"] {
            let img = image::open(d.join(dir).join("plots").join(png)).unwrap();
            assert_eq!(img.width(), 1000, "{dir} {png}");
        }
        let html = std::fs::read_to_string(d.join(dir).join("report.html")).unwrap();
        // The misalignment plot too: smc and fixed-s have pre-compensators.
        assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 4, "{dir}: four inline plots");
        assert!(html.contains("Success by camera.psi.initial and group"), "{dir}: the success table");
        assert!(d.join(dir).join("results.parquet").is_file(), "{dir}: results.parquet");
        assert!(html.contains("<table>") && html.contains("<td>smc</td>") && html.contains("camera.psi.initial"));
        assert!(!html.contains("src=\"http") && !html.contains("href=\"http"), "{dir}: nothing external");
    }
}

/// A rendered sweep's results.csv is the same (wall times aside) run by run (`--batch 1`), in
/// lock step in batches of 64 (the default) and of 7 (runs at other places), on both drivers;
/// the plan has runs that lose the target (fixed-s at bad angles).
#[test]
fn batched_rendered_sweep_equals_the_unbatched_one() {
    let d = tmp("batched");
    let plan = d.join("plan.toml");
    std::fs::write(
        &plan,
        r#"
scenario = "paper"
measurement = "rendered"
duration = 8.0
seeds = 1
[set]
"camera.psi.events" = []
[axes]
"camera.psi.initial" = { from = -3.141592653589793, to = 3.141592653589793, steps = 6, endpoint = false }
"controller.kind" = ["smc", "fixed-s"]
# σ = 4: a batch renders only where the disc can weigh; σ = 12: noise can lift grey over τ,
# so the whole window.
"noise.image_sigma" = [4.0, 12.0]
"#,
    )
    .unwrap();
    let p = plan.to_str().unwrap();
    for backend in ["vulkan", "gl"] {
        if smc_servo::vision::gpu::Gpu::open(backend.parse::<smc_servo::vision::gpu::BackendChoice>().unwrap()).is_err()
        {
            assert!(!common::in_ci(), "CI requires the {backend} adapter");
            common::report_skip(common::test_name!(), &format!("no {backend} adapter"));
            continue;
        }
        let out = |n: &str| d.join(format!("{backend}-{n}")).to_str().unwrap().to_string();
        ok(&run(&["sweep", p, "--out", &out("b1"), "--batch", "1", "--backend", backend]));
        ok(&run(&["sweep", p, "--out", &out("b64"), "--backend", backend]));
        ok(&run(&["sweep", p, "--out", &out("b7"), "--batch", "7", "--backend", backend]));
        let one = common::results_without_wall(&d.join(format!("{backend}-b1")));
        assert_eq!(one.lines().count(), 1 + 6 * 2 * 2);
        let col = one.lines().next().unwrap().split(',').position(|c| c == "lost_frames").unwrap();
        let lost: u64 = one.lines().skip(1).map(|l| l.split(',').nth(col).unwrap().parse::<u64>().unwrap()).sum();
        assert!(lost > 50, "some runs should lose the target ({lost} lost frames)\n{one}");
        for b in ["b64", "b7"] {
            let other = common::results_without_wall(&d.join(format!("{backend}-{b}")));
            assert_eq!(one, other, "{backend}: --batch 1 and {b} differ");
        }
    }
    // Out of range: clap's one line, exit 2, no folder.
    let o = run(&["sweep", p, "--out", d.join("bad").to_str().unwrap(), "--batch", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!d.join("bad").exists());
}

/// A plan, a shard or a merge that cannot be right: one line naming it, exit 2, no folder.
#[test]
fn bad_plans_are_refused_before_any_run() {
    let d = tmp("bad");
    let cases = [
        ("unknown.toml", "scenario = \"paper\"\nbogus = 1\n", "bogus"),
        ("empty.toml", "[axes]\n\"camera.psi.initial\" = []\n", "empty"),
        ("refused.toml", "[axes]\n\"controller.c\" = [1.0, -1.0]\n", "axes.\"controller.c\""),
        ("key.toml", "[axes]\n\"controller.nokey\" = [1.0]\n", "axes.\"controller.nokey\""),
        ("path.toml", "[axes]\n\"controller..c\" = [1.0]\n", "axes.\"controller..c\""),
        ("set.toml", "[set]\n\"monitor.offset\" = -1.0\n", "set.\"monitor.offset\""),
        ("frames.toml", "scenario = \"faults\"\nmeasurement = \"ideal\"\n", "measurement"),
        (
            "entry.toml",
            "scenario = \"faults\"\nmeasurement = \"rendered\"\n[axes]\n\"faults.0.t1\" = [13.0, 11.0]\n",
            "axes.\"faults.0.t1\"",
        ),
        (
            "camera.toml",
            "measurement = \"rendered\"\n[set]\n\"plant.kind\" = \"siso-unknown-sign\"\n\"reference.kind\" = \"sine\"\n\"reference.gamma\" = [1.0]\n\"controller.precompensators\" = \"sign\"\n",
            "measurement = \"ideal\"",
        ),
        ("range.toml", "[axes]\n\"controller.c\" = { from = 1.0, to = 2.0 }\n", "steps"),
        ("seeds.toml", "seeds = 0\n", "seeds"),
        ("measure.toml", "measurement = \"telepathy\"\n", "measurement"),
        ("rendered.toml", "measurement = \"rendered\"\nscenario = \"siso-unknown-sign\"\n", "rendered"),
    ];
    for (name, text, want) in cases {
        let plan = d.join(name);
        std::fs::write(&plan, text).unwrap();
        let out = d.join("never");
        let o = run(&["sweep", plan.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| !l.contains("XDG_RUNTIME_DIR")).collect();
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert_eq!(lines.len(), 1, "{name}: {lines:?}");
        assert!(lines[0].contains(want), "{name}: {:?} does not name {want}", lines[0]);
        assert!(!lines[0].contains("--set"), "{name}: {:?} names a flag, not the plan's key", lines[0]);
        assert!(!out.exists(), "{name}: wrote a folder");
    }
    let plan = d.join("plan.toml");
    std::fs::write(&plan, "duration = 2.0\n[axes]\n\"controller.c\" = [2.0, 3.0]\n").unwrap();
    let p = plan.to_str().unwrap();
    for shard in ["0/3", "4/3", "1/0", "x"] {
        let o = run(&["sweep", p, "--shard", shard, "--out", d.join("never").to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "--shard {shard}");
    }
    // Merging shards of different plans, or an incomplete set, is refused.
    let other = d.join("other.toml");
    std::fs::write(&other, "duration = 2.0\n[axes]\n\"controller.c\" = [2.0, 4.0]\n").unwrap();
    let a = d.join("a");
    let b = d.join("b");
    ok(&run(&["sweep", p, "--shard", "1/2", "--out", a.to_str().unwrap()]));
    ok(&run(&["sweep", other.to_str().unwrap(), "--shard", "2/2", "--out", b.to_str().unwrap()]));
    let m = d.join("m");
    let o = run(&["sweep", "merge", a.to_str().unwrap(), b.to_str().unwrap(), "--out", m.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("different plan"));
    let o = run(&["sweep", "merge", a.to_str().unwrap(), "--out", m.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    // It says which runs are missing, and which shard holds them.
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("1 of 2 runs are in none of the folders (runs 1); they are shard 2/2"), "{err}");
    assert!(!m.exists());
}

/// Ctrl-C (SIGINT) and SIGTERM midway through a sweep, ideal and rendered: the sweep stops
/// within 2 s with exit 130 / 143, keeps only whole runs, and says so — `sweep.json`
/// (`interrupted`, runs done < planned), `summary.csv`'s first line, the report; `--resume`
/// then runs only the missing runs and the folder's `results.csv` equals the uninterrupted
/// sweep's (wall times aside). Resuming with another plan is refused with one line, exit 2.
#[test]
fn interrupted_sweeps_say_so_and_resume_to_the_uninterrupted_result() {
    let d = tmp("interrupt");
    for (measurement, signal, code, seeds, rows_before) in [
        ("ideal", "-INT", 130, 80, 8),
        ("ideal", "-TERM", 143, 80, 8),
        ("rendered", "-TERM", 143, 150, 60),
        ("rendered", "-INT", 130, 150, 60),
    ] {
        if measurement == "rendered"
            && common::gpu_for(common::test_name!(), smc_servo::vision::gpu::BackendChoice::Auto).is_none()
        {
            continue;
        }
        let name = format!("{measurement}{signal}");
        let plan = d.join(format!("{name}.toml"));
        std::fs::write(
            &plan,
            format!("measurement = \"{measurement}\"\nduration = 12.0\nseeds = {seeds}\n[set]\n\"camera.psi.events\" = []\n[axes]\n\"controller.kind\" = [\"smc\", \"kalman\"]\n"),
        )
        .unwrap();
        let (p, full, part) = (plan.to_str().unwrap(), d.join(format!("{name}-full")), d.join(format!("{name}-part")));
        ok(&run(&["sweep", p, "--out", full.to_str().unwrap(), "--jobs", "1"]));
        let mut child = common::smc_servo()
            .args(["sweep", p, "--out", part.to_str().unwrap(), "--jobs", "1"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let results = part.join("results.csv");
        for _ in 0..400 {
            if std::fs::read_to_string(&results).map(|t| t.lines().count() > rows_before).unwrap_or(false) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        let sent = std::time::Instant::now();
        assert!(Command::new("kill").args([signal, &child.id().to_string()]).status().unwrap().success());
        let status = child.wait().unwrap();
        let took = sent.elapsed().as_secs_f64();
        assert_eq!(status.code(), Some(code), "{name}: {status:?}");
        assert!(took < 2.0, "{name}: took {took:.2} s to stop");
        let info: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(part.join("sweep.json")).unwrap()).unwrap();
        let (done, planned) = (info["runs_done"].as_u64().unwrap(), info["runs_planned"].as_u64().unwrap());
        assert_eq!(info["interrupted"], serde_json::json!(true), "{name}: {info}");
        assert!(done > 0 && done < planned && planned == 2 * seeds, "{name}: {done} of {planned}");
        let text = std::fs::read_to_string(&results).unwrap();
        assert!(text.ends_with('\n'));
        assert_eq!(text.lines().count() as u64 - 1, done, "{name}: only whole runs are rows");
        let summary = std::fs::read_to_string(part.join("summary.csv")).unwrap();
        assert!(summary.starts_with(&format!("# interrupted: {done} of {planned} runs")), "{summary}");
        assert!(std::fs::read_to_string(part.join("report.html")).unwrap().contains("INTERRUPTED"));
        // Resume: only the missing runs, and the uninterrupted sweep's results.
        let o = run(&["sweep", p, "--out", part.to_str().unwrap(), "--resume", "--jobs", "1"]);
        ok(&o);
        assert_eq!(
            common::results_without_wall(&part),
            common::results_without_wall(&full),
            "{name}: resumed results differ from the uninterrupted sweep's"
        );
        let info: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(part.join("sweep.json")).unwrap()).unwrap();
        assert_eq!((info["interrupted"].as_bool(), info["runs_done"].as_u64()), (Some(false), Some(planned)));
        assert_eq!(
            std::fs::read_to_string(part.join("summary.csv")).unwrap(),
            std::fs::read_to_string(full.join("summary.csv")).unwrap()
        );
    }
    // Another plan into the same folder, or --resume without a sweep there: one line, exit 2.
    let other = d.join("other.toml");
    std::fs::write(&other, "measurement = \"ideal\"\nduration = 3.0\nseeds = 2\n").unwrap();
    for (args, says) in [
        (
            vec!["sweep", other.to_str().unwrap(), "--out", d.join("ideal-INT-part").to_str().unwrap(), "--resume"],
            "another plan",
        ),
        (
            vec!["sweep", other.to_str().unwrap(), "--out", d.join("nothing-here").to_str().unwrap(), "--resume"],
            "sweep.json",
        ),
        (vec!["sweep", other.to_str().unwrap(), "--resume"], "--out"),
        (vec!["sweep", other.to_str().unwrap(), "--jobs", "0"], "--jobs"),
    ] {
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        let line: Vec<&str> = err.lines().filter(|l| !l.contains("XDG_RUNTIME_DIR")).collect();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(line.len() == 1 && line[0].contains(says), "{args:?}: {err}");
    }
}

/// A numeric axis with an infinite value (`memory = inf` is a valid constant) is swept, and is
/// not taken as the plot's x axis (an infinite range hung the plot once). The sweep runs in a
/// child that is killed if it has not finished in a minute (it takes well under a second).
/// The misalignment columns and plot come with `smc`-like controllers.
#[test]
fn an_infinite_axis_value_is_swept_and_not_plotted_against() {
    let d = tmp("inf-axis");
    let plan = d.join("plan.toml");
    std::fs::write(
        &plan,
        "scenario = \"paper\"\nmeasurement = \"ideal\"\nduration = 4.0\n[axes]\n\"controller.kind\" = [\"smc-refined\"]\n\"controller.memory\" = [1.0, inf]\n",
    )
    .unwrap();
    let out = d.join("out");
    let mut child = common::smc_servo()
        .args(["sweep", plan.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed().as_secs() > 60 {
            child.kill().unwrap();
            panic!("the sweep did not finish in 60 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(status.success());
    let text = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |k: &str| head.iter().position(|h| *h == k).unwrap();
    let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2);
    for r in &rows {
        let ratio: f64 = r[col("max_e_over_phi")].parse().unwrap();
        let mis: f64 = r[col("misalignment_deg")].parse().unwrap();
        assert!(ratio > 0.0 && ratio < 1.0 && (0.0..=180.0).contains(&mis), "{r:?}");
    }
    assert!(out.join("plots/true_rms_vs_misalignment.png").exists());
    assert!(!out.join("plots/true_rms.png").exists(), "no numeric x axis to plot against");
}

/// A plan whose runs would not be what it says is refused with one line, exit 2, nothing
/// written: a seed or an axis value listed twice, a key both set and swept, a shard with no
/// run. A scenario file named relative to the plan is the plan folder's (whatever the current
/// folder), and is copied into the sweep folder; `--force` removes what an earlier sweep left
/// (its shard marker, its plots) and nothing else.
#[test]
fn plans_that_say_one_thing_and_run_another_are_refused() {
    let d = tmp("plan-checks");
    let w = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    for (text, shard, says) in [
        ("duration = 2.0\nseeds = [3, 4, 3]\n", None, "seed 3 is listed twice"),
        ("duration = 2.0\n[axes]\n\"controller.c\" = [1.0, 2.0, 1.0]\n", None, "listed twice"),
        ("[set]\n\"controller.c\" = 1.0\n[axes]\n\"controller.c\" = [1.0, 2.0]\n", None, "also an axis"),
        ("duration = 2.0\nseeds = 4\n", Some("5/5"), "holds no run"),
        ("duration = 2.0\nseeds = 4\n", Some("7/5"), "--shard"),
    ] {
        let p = w("bad.toml", text);
        let out = d.join("never");
        let mut args = vec!["sweep", p.as_str(), "--out", out.to_str().unwrap()];
        if let Some(s) = shard {
            args.extend(["--shard", s]);
        }
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| !l.contains("XDG_RUNTIME_DIR")).collect();
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(lines.len() == 1 && lines[0].contains(says), "{text}: {err}");
        assert!(!out.exists(), "{text}: wrote a folder");
    }
    std::fs::create_dir_all(d.join("plans")).unwrap();
    std::fs::write(d.join("plans/mine.toml"), "name = \"mine\"\nduration = 2.0\n[camera.psi]\ninitial = 1.0\n")
        .unwrap();
    let p = w("plans/p.toml", "scenario = \"mine.toml\"\nseeds = 2\n");
    let out = d.join("out");
    std::fs::create_dir_all(out.join("plots")).unwrap();
    for f in ["shard", "plots/old.png", "notes.txt"] {
        std::fs::write(out.join(f), "x").unwrap();
    }
    let o = common::smc_servo()
        .args(["sweep", &p, "--out", out.to_str().unwrap(), "--force"])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    ok(&o);
    let copied = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
    assert!(copied.contains("name = \"mine\""), "{copied}");
    assert!(!out.join("shard").exists() && !out.join("plots/old.png").exists());
    assert!(out.join("notes.txt").exists(), "a file the sweep does not own stays");
}
