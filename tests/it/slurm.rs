//! A sweep through a real one-node Slurm cluster (`scripts/slurm/cluster.sh`): the job array
//! of `scripts/slurm/submit.sh` (one shard a task, one of them made to fail) and its merge,
//! which reports the missing shard instead of hanging; the failed task re-run alone, and the
//! merge then gives the local sweep's `results.csv` and `summary.csv`. Needs Debian's slurmctld, slurmd, slurm-client and
//! munge and root (what `.ci/run` installs); elsewhere, without them, it says it skipped.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Stops the cluster however the test ends.
struct Cluster(PathBuf);

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(repo().join("scripts/slurm/cluster.sh")).arg("stop").arg(&self.0).status();
    }
}

#[test]
fn sweep_through_a_slurm_job_array_equals_the_local_sweep() {
    let have = |cmd: &str| {
        Command::new("sh").args(["-c", &format!("command -v {cmd}")]).output().is_ok_and(|o| o.status.success())
    };
    let root = Command::new("id").arg("-u").output().is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    if !(root && ["sbatch", "slurmctld", "slurmd", "munged"].iter().all(|c| have(c))) {
        assert!(!common::in_ci(), "CI needs Slurm (slurmctld, slurmd, slurm-client, munge) and root");
        common::report_skip("sweep_through_a_slurm_job_array_equals_the_local_sweep", "no Slurm or not root");
        return;
    }
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("slurm");
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let cluster = Cluster(d.join("cluster"));
    let started = Command::new(repo().join("scripts/slurm/cluster.sh")).arg("start").arg(&cluster.0).output().unwrap();
    assert!(started.status.success(), "cluster: {}", String::from_utf8_lossy(&started.stderr));
    let plan = d.join("plan.toml");
    std::fs::write(
        &plan,
        r#"
scenario = "paper"
measurement = "ideal"
duration = 12.0
seeds = 2
[set]
"camera.psi.events" = []
[axes]
"camera.psi.initial" = { from = -3.141592653589793, to = 3.141592653589793, steps = 6, endpoint = false }
"controller.kind" = ["smc", "calibrated"]
"#,
    )
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_smc-servo");
    let local = d.join("local");
    let o = Command::new(bin).arg("sweep").arg(&plan).arg("--out").arg(&local).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Relative PLAN and OUT (submit.sh makes them absolute), task 3 made to fail: its output
    // folder's place is taken by a file.
    let out = d.join("slurm-out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("shard-3"), "in the way").unwrap();
    let submit = |args: &[&str]| {
        Command::new("timeout")
            .arg("180")
            .arg(repo().join("scripts/slurm/submit.sh"))
            .args(args)
            .current_dir(&d)
            .env("SLURM_CONF", cluster.0.join("slurm.conf"))
            .env_remove("SMC_SERVO")
            .output()
            .unwrap()
    };
    let o = submit(&["--bin", bin, "--wait", "plan.toml", "slurm-out", "4"]);
    let said = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    // The merge ran (afterany) and failed, naming the missing shard; nothing hung.
    assert_ne!(o.status.code(), Some(124), "submit --wait hung: {said}");
    assert!(!o.status.success(), "a merge with a failed task succeeded: {said}");
    let logs: String = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .filter_map(|e| std::fs::read_to_string(e.unwrap().path()).ok())
        .collect();
    assert!(logs.contains("they are shard 3/4"), "the merge does not name the missing shard: {logs}");
    for i in [1, 2, 4] {
        assert!(out.join(format!("shard-{i}/results.csv")).is_file(), "shard {i} missing");
    }
    // Re-run task 3 alone (N fixed by the argument, not the array's size), then the merge.
    std::fs::remove_file(out.join("shard-3")).unwrap();
    let sbatch = |args: &[&str]| {
        let o = Command::new("timeout")
            .arg("180")
            .arg("sbatch")
            .args(args)
            .env("SLURM_CONF", cluster.0.join("slurm.conf"))
            .env("SMC_SERVO", bin)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "sbatch {args:?}: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let (sweep, merge) = (repo().join("scripts/slurm/sweep.sbatch"), repo().join("scripts/slurm/merge.sbatch"));
    let (plan_s, out_s) = (plan.to_str().unwrap(), out.to_str().unwrap());
    let log = format!("--output={out_s}/logs/rerun-%A_%a.out");
    sbatch(&["--wait", "--array=3", &format!("--chdir={out_s}"), &log, sweep.to_str().unwrap(), plan_s, out_s, "4"]);
    sbatch(&[
        "--wait",
        &format!("--chdir={out_s}"),
        &format!("--output={out_s}/logs/merge-again-%j.out"),
        merge.to_str().unwrap(),
        out_s,
    ]);
    let merged = out.join("merged");
    assert_eq!(common::results_without_wall(&local), common::results_without_wall(&merged));
    assert_eq!(
        std::fs::read_to_string(local.join("summary.csv")).unwrap(),
        std::fs::read_to_string(merged.join("summary.csv")).unwrap()
    );
    // A missing binary is refused before anything is submitted.
    let o = submit(&["--bin", "/nonexistent/smc-servo", "plan.toml", "x", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an executable"));
}
