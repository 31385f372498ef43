"""The package's API: scenarios, runs, sweeps, frames and the tracker, against the command
line's own results, and bad input raised as Python exceptions."""

import json
import math
import signal
import subprocess
import time

import numpy as np
import pytest

import smc_servo
from smc_servo import Scenario


def cli_summary(cli, tmp_path, *args):
    out = tmp_path / "cli"
    subprocess.run([cli, "run", "--out", str(out), *args], check=True, capture_output=True)
    return json.loads((out / "summary.json").read_text())


def test_paper_ideal_run_is_the_command_lines(cli, tmp_path):
    r = smc_servo.run("paper", measurement="ideal")
    s = cli_summary(cli, tmp_path, "--measurement", "ideal")
    assert r.switch_sequence == [0, 1, 2, 3, 0]
    assert r.switches == s["switches"]
    assert r.residual_rms == s["residual"]["rms_last_10s"]
    assert r.true_rms == s["true_error"]["rms_last_10s"]
    assert len(r.log["t"]) == s["frames"] == 1201


def test_paper_rendered_run_is_the_command_lines(gpu, cli, tmp_path):
    r = smc_servo.run(Scenario.builtin("paper"))
    s = cli_summary(cli, tmp_path)
    assert r.summary["measurement"] == "rendered"
    assert r.switch_sequence == [0, 1, 2, 3, 0]
    assert r.switches == s["switches"]
    assert r.true_rms == s["true_error"]["rms_last_10s"]
    assert r.log["track_status"][0] == "acquired"


def test_run_log_and_folder(tmp_path):
    r = smc_servo.run("paper", measurement="ideal", out=tmp_path / "run")
    assert (tmp_path / "run" / "log.csv").exists() and (tmp_path / "run" / "plots").is_dir()
    for k in ("t", "y1", "y2", "ym1", "e1", "phi_m", "u1", "q"):
        assert isinstance(r.log[k], np.ndarray) and r.log[k].dtype == np.float64, k
    assert np.all(r.log["e_norm"] <= r.log["phi_m"])  # (16)
    df = r.to_pandas()
    assert df.shape[0] == 1201 and "track_status" in df.columns
    with pytest.raises(ValueError, match="not empty|--force|exists"):
        smc_servo.run("paper", measurement="ideal", out=tmp_path / "run")


def test_scenarios_set_validate_and_round_trip(tmp_path):
    sc = Scenario.builtin("paper").set("camera.psi.initial", 0.5).set("controller.kind", "smc-refined")
    assert "initial = 0.5" in sc.to_toml() and 'kind = "smc-refined"' in sc.to_toml()
    again = Scenario.from_toml(sc.to_toml())
    assert again.to_toml() == sc.to_toml()
    f = tmp_path / "s.toml"
    f.write_text(sc.to_toml())
    assert Scenario.from_toml(f).to_toml() == sc.to_toml()
    assert "paper" in Scenario.builtins()
    sc.set("camera.psi.events", [{"kind": "step", "t": 5.0, "to": 1.0}])
    assert 'kind = "step"' in sc.to_toml()


@pytest.mark.parametrize(
    "key, value, named",
    [
        ("controller.c", float("nan"), "controller.c"),
        ("controller.c", math.inf, "controller.c"),
        ("bogus", 1, "bogus"),
        ("timing.fps", -1, "timing.fps"),
        ("controller.kind", "pid", "controller.kind"),
        ("controller.fallback", 2.0, "controller.fallback"),
    ],
)
def test_bad_keys_and_values_raise_value_error_naming_the_key(key, value, named):
    sc = Scenario.builtin("paper")
    before = sc.to_toml()
    with pytest.raises(ValueError, match=named.replace(".", r"\.")):
        if key == "controller.fallback":
            sc.set("controller.kind", "smc-refined")
        sc.set(key, value)
    if key != "controller.fallback":
        assert sc.to_toml() == before, "a refused change leaves the scenario as it was"


def test_bad_inputs_raise_not_crash(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        Scenario.builtin("nope")
    with pytest.raises(ValueError, match="line 1"):
        Scenario.from_toml("duration = = 3\n")
    with pytest.raises(ValueError, match="measurement") as e:
        smc_servo.run("paper", measurement="telepathy")
    assert "measurement=" in str(e.value) and "--" not in str(e.value), e.value
    with pytest.raises(ValueError, match="backend") as e:
        smc_servo.run("paper", measurement="ideal", backend="metal")
    assert "backend=" in str(e.value) and "--" not in str(e.value), e.value
    with pytest.raises(ValueError, match="measurement") as e:
        smc_servo.run("siso-unknown-sign", measurement="rendered")
    assert "--" not in str(e.value), e.value
    with pytest.raises(ValueError):
        smc_servo.track([np.zeros((10, 10), dtype=np.uint8)])
    with pytest.raises(ValueError, match="uint8"):
        smc_servo.track([np.zeros((10, 10, 4), dtype=np.float32)])
    with pytest.raises(ValueError, match="window"):
        smc_servo.track([np.zeros((200, 200, 4), dtype=np.uint8)], window=3)
    with pytest.raises(TypeError):
        Scenario.builtin("paper").set("duration", object())


def test_sweep_returns_the_results_table(tmp_path):
    plan = """
scenario = "paper"
measurement = "ideal"
duration = 12.0
seeds = 2
[set]
"camera.psi.events" = []
[axes]
"camera.psi.initial" = [0.0, 1.5707963267948966]
"controller.kind" = ["smc", "smc-refined"]
"""
    s = smc_servo.sweep(plan, out=tmp_path / "sw")
    assert len(s) == 8 and (tmp_path / "sw" / "results.csv").exists()
    # The axes vary in the order written, the last fastest, then the seeds.
    assert list(s.results["controller.kind"][:4]) == ["smc", "smc", "smc-refined", "smc-refined"]
    assert np.all(s.results["max_e_over_phi"] < 1.0)
    assert s.to_pandas().shape[0] == 8
    assert set(s.summary["controller.kind"]) == {"smc", "smc-refined"}


def test_frames_have_their_truth_and_the_tracker_finds_it(gpu):
    with smc_servo.Renderer("paper") as r:
        img = r.render(theta=(0.3, 1.2), psi=0.7, noise=4.0, seed=3, frame=5)
        assert img.shape == (480, 640, 4) and img.dtype == np.uint8
        truth = r.truth(theta=(0.3, 1.2), psi=0.7, noise=4.0, seed=3, frame=5)
        again = r.render(theta=(0.3, 1.2), psi=0.7, noise=4.0, seed=3, frame=5)
        assert np.array_equal(img, again), "the same frame for the same arguments"
        assert not np.array_equal(img, r.render(theta=(0.3, 1.2), psi=0.7, noise=4.0, seed=3, frame=6))
        tr = smc_servo.track([img, img[:, :, :3]])
        assert tr["status"] == ["acquired", "ok"]
        cx, cy = truth["disc_px_true"]
        assert abs(tr["cx"][0] - cx) < 0.05 and abs(tr["cy"][0] - cy) < 0.05
        with pytest.raises(ValueError, match="theta"):
            r.render(theta=(math.nan, 0.0))
        with pytest.raises(ValueError, match="noise"):
            r.render(noise=-1.0)
    assert r.closed
    with pytest.raises(RuntimeError, match="closed"):
        r.render()


def test_ctrl_c_stops_a_run_cleanly(tmp_path):
    # (Long enough that the interrupt 0.3 s in lands mid-run on any machine.)
    sc = Scenario.builtin("paper").set("duration", 30000.0)
    # Ctrl-C as Python's own handler takes it, whatever this process inherited: a shell's
    # background job starts with SIGINT ignored, and Python then keeps it ignored.
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old = signal.signal(signal.SIGALRM, lambda *_: signal.raise_signal(signal.SIGINT))
    signal.setitimer(signal.ITIMER_REAL, 0.3)
    started = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            smc_servo.run(sc, measurement="ideal", out=tmp_path / "long")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        signal.signal(signal.SIGINT, old_int)
    assert time.monotonic() - started < 10.0
    summary = json.loads((tmp_path / "long" / "summary.json").read_text())
    assert summary["interrupted"] is True and 0 < summary["frames"] < 900_001


def test_a_target_never_seen_has_no_true_error(gpu):
    # The disc hidden for the whole run: no measurement, no reference, so no true error — NaN
    # (null in summary.json), never a perfect 0 — and nothing crashes on it: the repr, a
    # Gymnasium episode's info.
    import gymnasium

    sc = Scenario.builtin("paper-fixed").set("duration", 4.0)
    sc.set("faults", [{"kind": "occlusion", "t0": 0.0, "t1": 100.0}])
    r = smc_servo.run(sc)
    assert r.summary["true_error"]["rms_last_10s"] is None
    assert math.isnan(r.true_rms) and "nan" in repr(r)
    env = gymnasium.make("smc_servo/VisualServo-v0", scenario=sc, psi_range=None)
    env.reset(seed=1)
    for _ in range(5):
        _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert math.isfinite(reward) and math.isnan(info["true_rms"])
