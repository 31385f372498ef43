//! The program under hostile conditions: killed mid-run, a full disk.

use crate::common;

use std::process::{Command, Stdio};

/// A run killed with SIGKILL (no handler, no clean-up) leaves `log.csv` valid up to its last
/// whole row: `plot DIR` draws it, and a re-run into the folder without `--force` is refused.
#[cfg(unix)]
#[test]
fn a_killed_run_leaves_a_log_that_plots() {
    let d = common::fresh_dir("hardening", "sigkill").join("out");
    let mut child = common::smc_servo()
        .args(["run", "--measurement", "ideal", "--duration", "200000", "--out", d.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let log = d.join("log.csv");
    for _ in 0..200 {
        if std::fs::metadata(&log).map(|m| m.len() > 200_000).unwrap_or(false) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run was killed: {status:?}");
    let text = std::fs::read_to_string(&log).unwrap();
    let mut lines = text.split_inclusive('\n');
    let head = lines.next().unwrap();
    let cols = head.trim_end().split(',').count();
    let whole: Vec<&str> = lines.filter(|l| l.ends_with('\n')).collect();
    assert!(whole.len() > 1000, "only {} rows before the kill", whole.len());
    for l in &whole {
        let fields: Vec<&str> = l.trim_end().split(',').collect();
        assert_eq!(fields.len(), cols, "a whole row with the wrong number of fields: {l}");
        assert!(fields[0].parse::<f64>().is_ok_and(f64::is_finite), "{l}");
    }
    assert!(!d.join("summary.json").exists(), "no summary from a killed run");
    let o = common::smc_servo().args(["plot", d.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "plot: {}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("plots").join("fig3_monitor.png").exists());
    let o = common::smc_servo()
        .args(["run", "--measurement", "ideal", "--duration", "1", "--out", d.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "a re-run without --force is refused");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--force") && err.trim().lines().count() == 1, "{err}");
}

/// A file-size limit hit mid-run (as a full disk would be): one line naming the file, a
/// non-zero exit, and the log valid up to its last whole row.
#[cfg(target_os = "linux")]
#[test]
fn a_full_disk_is_one_line_naming_the_file() {
    let d = common::fresh_dir("hardening", "ulimit").join("out");
    // 200 blocks of 512 bytes: the paper run's log (about 200 KB for 40 s) does not fit.
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -f 200 && exec '{}' run --measurement ideal --out '{}'",
            env!("CARGO_BIN_EXE_smc-servo"),
            d.display()
        ))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && o.status.code().is_some(), "exit: {:?}, stderr: {err}", o.status);
    let line = err.trim();
    assert!(line.lines().count() == 1 && line.contains("log.csv"), "{err}");
    let text = std::fs::read_to_string(d.join("log.csv")).unwrap();
    let whole = text.split_inclusive('\n').filter(|l| l.ends_with('\n')).count();
    assert!(whole > 100, "{whole} whole rows");
    let o = common::smc_servo().args(["plot", d.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "plot: {}", String::from_utf8_lossy(&o.stderr));
}

/// A long rendered run with the faults scenario (1 200 s, 36 001 frames; the note has the
/// 1-hour figures): resident memory flat between a quarter and nine tenths of the run, every
/// row whole.
#[cfg(target_os = "linux")]
#[test]
fn a_long_faulty_rendered_run_keeps_its_memory_flat() {
    common::gpu_or_skip!();
    let d = common::fresh_dir("hardening", "soak").join("out");
    let mut child = common::smc_servo()
        .args(["run", "--scenario", "faults", "--duration", "1200", "--out", d.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let rss = |pid: u32| -> Option<u64> {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
    };
    let log = d.join("log.csv");
    let rows = |bytes: u64| bytes / 170; // about 168 bytes a row
    let (mut early, mut late) = (None, None);
    while child.try_wait().unwrap().is_none() {
        let n = std::fs::metadata(&log).map(|m| rows(m.len())).unwrap_or(0);
        if early.is_none() && n > 9_000 {
            early = rss(child.id());
        }
        if late.is_none() && n > 30_000 {
            late = rss(child.id());
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(child.wait().unwrap().success());
    let (early, late) = (early.expect("sampled at a quarter"), late.expect("sampled at nine tenths"));
    assert!(late <= early + 8_192, "resident memory grew from {early} kB to {late} kB");
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(text.lines().count(), 36_002);
    assert!(text.ends_with('\n'));
}
