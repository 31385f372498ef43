//! The examples build with `cargo test` and the quick ones run here.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

fn example(name: &str) -> PathBuf {
    // target/<profile>/deps/examples-… → target/<profile>/examples/<name>
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(|d| d.parent()).unwrap().join("examples");
    dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX))
}

fn run(name: &str) -> String {
    let path = example(name);
    assert!(path.is_file(), "{} was not built", path.display());
    let o = Command::new(&path).output().unwrap();
    assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn paper_ideal_runs_the_paper_switch_sequence() {
    let out = run("paper_ideal");
    assert!(out.contains("S3 → S0") && out.contains("final S0"), "{out}");
}

#[test]
fn custom_plant_finds_its_pre_compensator() {
    let out = run("custom_plant");
    assert!(out.contains("final S1"), "{out}");
}

#[test]
fn render_track_runs() {
    let out = run("render_track");
    // Without an adapter it says so on stderr and prints nothing.
    if !out.is_empty() {
        assert!(out.contains("acquired") && out.contains("ok"), "{out}");
    } else {
        assert!(!common::in_ci(), "CI requires a GPU adapter");
        common::report_skip(common::test_name!(), "no GPU adapter");
    }
}
