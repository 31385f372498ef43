"""Your own rig from Python: Servo, Tracker, Arm and ExternalLoop are the loop's own parts (the
same commands and centroids as the command line's run), bad input is a ValueError naming the
argument, and the MuJoCo rig converges like the project's own run."""

import importlib.util
import math
import os
import pathlib
import subprocess
import sys
import warnings

import numpy as np
import pytest

import smc_servo

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def paper_at(psi, duration=40.0):
    return smc_servo.Scenario.builtin("paper").set("camera.psi.events", []).set("camera.psi.initial", psi).set(
        "duration", duration
    )


# ---- Servo ------------------------------------------------------------------------------------


@pytest.mark.parametrize("measurement, scenario", [("ideal", "paper"), ("rendered", "paper"), ("rendered", "faults")])
def test_a_servo_by_hand_is_the_runs_servo(request, measurement, scenario):
    """A Servo stepped by hand on the measurements the environment gives (exact floats) is the
    command line's run: its switches and true and measured residuals bit for bit, each command
    the log's to its 6 decimals — the faults scenario (rendered: occlusions, dropped frames,
    a distractor) through its losses, coasting and resumes."""
    if measurement == "rendered":
        request.getfixturevalue("gpu")
    gymnasium = pytest.importorskip("gymnasium")
    env = gymnasium.make(
        "smc_servo/VisualServo-v0", scenario=scenario, measurement=measurement, psi_range=None, normalize=False
    )
    sc = env.unwrapped.scenario
    servo = smc_servo.Servo(sc)
    obs, info = env.reset(options={"noise_seed": sc.seed})
    us, lost = [], 0
    while True:
        step = servo.step(info["t"], info["y"])
        lost += info["y"] is None
        if step.switch is not None:
            env.unwrapped.record_switch(step.switch)
        us.append(step.u.copy())
        obs, _, terminated, truncated, info = env.step(step.u)
        if terminated or truncated:
            break
    env.close()
    run = smc_servo.run(scenario, measurement=measurement)
    assert [tuple(s.values()) for s in run.switches] == [tuple(s) for s in info["switches"]]
    assert info["true_rms"] == run.true_rms and info["residual_rms"] == run.residual_rms
    logged = np.stack([run.log["u1"], run.log["u2"]], axis=1)
    assert len(us) == len(logged)
    assert np.array_equal(np.round(np.array(us), 6) + 0.0, logged + 0.0)
    if scenario == "faults":
        assert lost > 30 and run.summary["coast_frames"] > 0 and run.summary["resumes"]


def test_servo_steps_say_what_they_did():
    sc = smc_servo.Scenario.builtin("paper")
    s = smc_servo.Servo(sc)
    assert (s.dim, s.name, s.period) == (2, "smc", pytest.approx(1 / 30))
    first = s.step(0.0, None)
    assert first.status == "waiting" and list(first.u) == [0.0, 0.0]
    a = s.step(1 / 30, (330.0, 275.0))
    assert a.status == "tracking" and a.phi_m > a.e_norm and a.q == 0 and a.k == 0 and not a.switched
    assert np.allclose(a.e, np.array([330.0, 275.0]) - a.ym) and a.rho > 0
    assert s.step(2 / 30, None).status == "holding"
    assert s.step(3 / 30, None).status in ("holding", "coasting")
    assert s.step(4 / 30, np.array([330.5, 275.0])).status == "tracking"


@pytest.mark.parametrize(
    "t, y, match",
    [
        (float("nan"), (1.0, 2.0), "t: must be finite"),
        (0.05, (1.0, 2.0), "t: went backwards"),
        (0.2, (1.0,), "y: expected 2"),
        (0.2, (1.0, float("inf")), "y: must be finite"),
        (0.2, np.zeros(3), "y: expected 2"),
        (0.2, "ab", "y: expected 2 numbers"),
        (0.2, (1.0, "x"), "y: expected 2 numbers"),
        ("soon", (1.0, 2.0), "t: expected a number"),
    ],
)
def test_servo_refuses_bad_input_naming_it(t, y, match):
    s = smc_servo.Servo("paper")
    s.step(0.1, (330.0, 275.0))
    with pytest.raises(ValueError, match=match):
        s.step(t, y)
    assert s.step(0.2, (330.0, 275.0)).status == "tracking"  # nothing changed


# ---- Tracker ----------------------------------------------------------------------------------


def _read_png(path):
    cv2 = pytest.importorskip("cv2")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    code = cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(img, code)


@pytest.mark.parametrize("scenario", ["paper", "faults"])
def test_the_tracker_by_hand_gives_the_runs_centroids(gpu, cli, tmp_path, scenario):
    """A Tracker stepped over a run's dumped frames gives the log's centroids (to the log's 4
    decimals) and statuses, by update on the frame and by update_window on the window cut out
    with numpy; a dropped frame is not tracked (it never came)."""
    duration = 12 if scenario == "paper" else 40
    out = tmp_path / "run"
    subprocess.run(
        [cli, "run", "--scenario", scenario, "--dump-frames", "--out", str(out), "--set", f"duration={duration}"],
        check=True,
        capture_output=True,
    )
    import csv

    rows = list(csv.DictReader(open(out / "log.csv")))
    sc = smc_servo.Scenario.builtin(scenario)
    whole, windowed = smc_servo.Tracker.for_scenario(sc), smc_servo.Tracker.for_scenario(sc)
    lost = 0
    for row in rows:
        if row["track_status"] == "dropped":
            continue
        frame = _read_png(out / "frames" / f"{int(row['frame']):06d}.png")
        a = whole.update(frame)
        w = windowed.next_window
        if w is None:
            b = windowed.update(frame)
        else:
            x, y, ww, hh = w
            b = windowed.update_window(frame[y : y + hh, x : x + ww], (x, y))
        assert a.status == row["track_status"] == b.status, row
        want = None if row["y1"] == "" else (row["y1"], row["y2"])
        got = None if a.centroid is None else tuple(f"{v:.4f}" for v in a.centroid)
        assert got == want and a.centroid == b.centroid and a.next_window == b.next_window, (row, a.centroid)
        lost += a.centroid is None
        if a.centroid is None:
            assert a.reason
    if scenario == "faults":
        assert lost > 10


def test_the_tracker_reads_only_the_window_and_is_fast_enough_to_follow(gpu):
    """update on a whole frame while tracking reads only its window: the same Track as
    update_window on that window cut out of it, 3- and 4-channel frames alike."""
    with smc_servo.Renderer("paper") as r:
        rgba = r.render(noise=4.0, frame=3)
    rgb = np.ascontiguousarray(rgba[..., :3])
    for frame in (rgba, rgb, np.asfortranarray(rgb)):
        t1, t2 = smc_servo.Tracker(), smc_servo.Tracker()
        first = t1.update(frame)
        assert first.status == "acquired" and first.next_window is not None
        t2.update(frame)
        x, y, w, h = t1.next_window
        a, b = t1.update(frame), t2.update_window(frame[y : y + h, x : x + w], (x, y))
        assert a.centroid == b.centroid and a.status == b.status == "ok" and a.m00 == b.m00


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda t: t.update(np.zeros((480, 640, 3), np.float32)), "frame: expected uint8"),
        (lambda t: t.update(np.zeros((480, 640), np.uint8)), "frame: expected a \\(height, width"),
        (lambda t: t.update(np.zeros((480, 640, 2), np.uint8)), "frame: expected a \\(height, width"),
        (lambda t: t.update(np.zeros((400, 640, 3), np.uint8)), "frame: is 640×400, the tracker expects 640×480"),
        (lambda t: t.update_window(np.zeros((100, 100, 3), np.uint8), (600, 10)), "origin: a 100×100 window"),
        (lambda t: t.update_window(np.zeros((100, 100, 3), np.uint8), (-1, 10)), "origin"),
        (lambda t: t.update_window(np.zeros((100, 100, 3), np.int16), (0, 0)), "pixels: expected uint8"),
        (lambda t: t.update_window(np.zeros((100, 100, 3), np.uint8), (0, 0)), "window: the tracker must search"),
        (lambda t: t.start_at(float("nan"), 3.0), "x: must be finite"),
    ],
)
def test_the_tracker_refuses_bad_input_naming_it(call, match):
    with pytest.raises(ValueError, match=match):
        call(smc_servo.Tracker())


def test_tracker_settings_are_checked():
    with pytest.raises(ValueError, match="window"):
        smc_servo.Tracker(window=1000)
    with pytest.raises(ValueError, match="threshold"):
        smc_servo.Tracker(threshold=300)
    with pytest.raises(ValueError, match="frame_size"):
        smc_servo.Tracker(frame_size=(0, 480))


def _discs(discs, gain=1.0):
    """A 640×480 grey frame with red discs ((cx, cy), r), anti-aliased, at `gain` of the light."""
    h, w = 480, 640
    ys, xs = np.mgrid[0:h, 0:w]
    img = np.full((h, w, 3), 180.0)
    for (cx, cy), r in discs:
        cov = np.zeros((h, w))
        for sy in range(4):
            for sx in range(4):
                px, py = xs + (sx + 0.5) / 4, ys + (sy + 0.5) / 4
                cov += ((px - cx) ** 2 + (py - cy) ** 2 <= r * r) / 16.0
        for ch, v in enumerate((220.0, 30.0, 30.0)):
            img[..., ch] = img[..., ch] * (1 - cov) + v * cov
    return np.clip(np.round(img * gain), 0, 255).astype(np.uint8)


def test_a_fixed_cameras_tracker_refuses_a_look_alike_away_from_the_expectation():
    """With ``camera_fixed`` and the servo's prediction (``expect``), a look-alike that appears
    30 px from where the disc vanished is never taken, and the disc is taken back where the
    prediction says; without ``camera_fixed`` the same look-alike is taken at once."""
    for fixed, want_taken in ((True, False), (False, True)):
        t = smc_servo.Tracker(camera_fixed=fixed)
        c = [300.0, 240.0]
        for _ in range(4):
            assert t.update(_discs([(c, 14.0)])).centroid is not None
            c[0] += 0.8
        alike = (c[0] - 10.0, c[1] + 28.0)
        taken = False
        for k in range(40):
            c[0] += 0.8  # the reckoned disc moves on, hidden
            t.expect((c[0], c[1]))
            tr = t.update(_discs([(alike, 14.0)]))
            if tr.centroid is not None:
                taken = True
                assert math.dist(tr.centroid, alike) < 0.1
                break
        assert taken == want_taken, f"camera_fixed={fixed}: taken {taken}"
        if fixed:
            # The disc shows again where expected: taken at once, or at the next frame (the
            # first ends the watch of the look-alike); never ambiguous (the loop coasts).
            for k in range(2):
                c[0] += 0.8
                t.expect((c[0], c[1]))
                back = t.update(_discs([(alike, 14.0), ((c[0], c[1]), 14.0)]))
                assert not back.ambiguous
                if back.centroid is not None:
                    break
            assert back.centroid is not None and math.dist(back.centroid, (c[0], c[1])) < 0.1


def test_the_tracker_follows_a_dim_scene_with_its_threshold():
    """At a fifth of the light the disc's red is under τ = 40; the tracker sets its threshold
    from the frame and finds it, and goes back to 40 in normal light."""
    t = smc_servo.Tracker()
    tr = t.update(_discs([((320.0, 200.0), 14.0)], gain=0.18))
    assert tr.centroid is not None and math.dist(tr.centroid, (320.0, 200.0)) < 0.2
    assert 0 < t.threshold < 40
    t2 = smc_servo.Tracker()
    assert t2.update(_discs([((320.0, 200.0), 14.0)])).centroid is not None and t2.threshold == 40


def test_a_servo_step_says_where_the_lost_output_is_predicted():
    s = smc_servo.Servo(paper_at(1.0))
    y = [330.0, 275.0]
    for n in range(60):
        # A fixed image gain and turn: y follows the commands as the camera would make it.
        step = s.step(n / 30.0, y)
        assert step.predicted is None
        y = [y[0] + 0.5 * step.u[0] / 30.0, y[1] + 0.5 * step.u[1] / 30.0]
    lost = [s.step((60 + k) / 30.0, None) for k in range(5)]
    assert all(st.predicted is not None for st in lost[1:]), [st.predicted for st in lost]


# ---- Arm and the scenario's accessors ---------------------------------------------------------


def test_the_arm_is_the_loops_map():
    sc = smc_servo.Scenario.builtin("paper").set("arm.l1", 320.0)
    arm = sc.arm
    assert (arm.l1, arm.l2, arm.max_joint_speed) == (320.0, 250.0, 2.0)
    th = np.array(sc.theta0)
    x = arm.forward(th)
    assert np.allclose(x, [320 * math.cos(th[0]) + 250 * math.cos(th.sum()), 320 * math.sin(th[0]) + 250 * math.sin(th.sum())])
    j = arm.jacobian(th)
    u = np.array([20.0, -15.0])
    c = arm.cartesian_to_joint(th, u)
    assert not c.saturated and not c.damped and np.allclose(j @ c.v, u)
    fast = arm.cartesian_to_joint(th, 1e5 * u)
    assert fast.saturated and abs(fast.v).max() == pytest.approx(2.0)
    near = arm.cartesian_to_joint([0.3, 1e-3], u)
    assert near.damped and np.all(np.isfinite(near.v))
    for bad in (dict(l1=-1.0), dict(max_joint_speed=float("nan")), dict(singular_threshold=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            smc_servo.Arm(**bad)
    with pytest.raises(ValueError, match="theta"):
        arm.forward([1.0])
    with pytest.raises(ValueError, match="u"):
        arm.cartesian_to_joint(th, [1.0, float("nan")])


def test_the_scenario_says_what_a_rig_needs():
    sc = smc_servo.Scenario.builtin("paper")
    cam = sc.camera
    assert (cam.model, cam.width, cam.height, cam.f0, cam.z0, cam.alpha) == ("affine", 640, 480, 6.0, 1000.0, (119.0, 102.0))
    assert cam.focal_px == (714.0, 612.0) and cam.distance_mm == 1006.0 and cam.centre == (320.0, 240.0)
    assert cam.psi0 == pytest.approx(math.pi)
    # x_c puts the disc at (330, 275) px at t = 0: y = K_p (x − x_c) + c.
    x = sc.arm.forward(sc.theta0)
    s = cam.f0 / (cam.f0 + cam.z0)
    c, si = math.cos(cam.psi0), math.sin(cam.psi0)
    d = np.array(x) - np.array(cam.axis_world)
    y = np.array([cam.alpha[0] * s * (c * d[0] - si * d[1]), cam.alpha[1] * s * (si * d[0] + c * d[1])]) + cam.centre
    assert np.allclose(y, [330.0, 275.0])
    assert sc.disc_radius == 20.0 and sc.latency == 0.035 and sc.dim == 2
    assert sc.copy().set("arm.disc_radius", 12.5).disc_radius == 12.5
    with pytest.raises(ValueError, match="arm.disc_radius"):
        sc.copy().set("arm.disc_radius", -2)


# ---- ExternalLoop -----------------------------------------------------------------------------


class LineRig:
    """ẏ = K_p u exactly (the paper's K_p at ψ, optionally mirrored), integrated piece by piece."""

    def __init__(self, psi, mirror=False, y0=(330.0, 275.0)):
        c, s, k = math.cos(psi), math.sin(psi), 6.0 / 1006.0
        self.kp = np.array([[119 * k * c, -119 * k * s], [102 * k * s, 102 * k * c]])
        if mirror:
            self.kp[1] *= -1
        self.y = np.array(y0)

    def measure(self, t, frame):
        return smc_servo.Reading(y=tuple(self.y), true_y=tuple(self.y), psi=0.0)

    def actuate(self, t0, t1, u):
        self.y = self.y + self.kp @ u * (t1 - t0)


@pytest.mark.parametrize("psi", [0.0, 2.5, -2.0])
def test_an_external_loop_writes_a_runs_folder(tmp_path, cli, psi):
    rig = LineRig(psi)
    run = smc_servo.ExternalLoop(paper_at(psi), rig.measure, rig.actuate, out=tmp_path / "rig").run()
    assert run.summary["measurement"] == "rig" and run.summary["monitor"]["settled"]
    # The same loop as the project's own run of the scenario (its ideal measurement has 0.3 px
    # of noise, this rig none): the same switches, the true error within a fraction of a px.
    own = smc_servo.run(paper_at(psi), measurement="ideal")
    assert run.switch_sequence == own.switch_sequence and len(run.log["t"]) == 1201
    assert abs(run.true_rms - own.true_rms) < 0.5, (run.true_rms, own.true_rms)
    assert pathlib.Path(run.dir, "plots", "fig3_monitor.png").is_file()
    # The command line redraws its figures.
    subprocess.run([cli, "plot", run.dir], check=True, capture_output=True)


def test_a_mirrored_rig_warns_that_the_monitor_never_settled(tmp_path):
    rig = LineRig(1.0, mirror=True)
    with pytest.warns(RuntimeWarning, match="mirrored"):
        run = smc_servo.ExternalLoop(paper_at(1.0), rig.measure, rig.actuate).run()
    assert not run.summary["monitor"]["settled"] and run.summary["monitor"]["unsettled_cycles"] >= 2
    # The same steps by hand warn too, once.
    servo, rig = smc_servo.Servo(paper_at(1.0)), LineRig(1.0, mirror=True)
    with pytest.warns(RuntimeWarning, match="mirrored") as got:
        pending = np.zeros(2)
        for n in range(1201):
            u = servo.step(n / 30, tuple(rig.y)).u
            rig.actuate(0, 1 / 30, pending)
            pending = u
    assert len([w for w in got if issubclass(w.category, RuntimeWarning)]) == 1


def test_external_loop_refuses_bad_callbacks_and_passes_their_errors_on():
    rig = LineRig(0.0)
    with pytest.raises(ValueError, match="measure: expected a callable"):
        smc_servo.ExternalLoop("paper", 3, rig.actuate)
    with pytest.raises(ValueError, match="measure: y: expected 2 numbers"):
        smc_servo.ExternalLoop("paper", lambda t, n: (1.0, 2.0, 3.0), rig.actuate).run()
    with pytest.raises(ValueError, match="measure: status"):
        smc_servo.ExternalLoop("paper", lambda t, n: smc_servo.Reading((1.0, 2.0), status="fine"), rig.actuate).run()
    with pytest.raises(ValueError, match="y: must be finite"):
        smc_servo.ExternalLoop("paper", lambda t, n: (float("nan"), 2.0), rig.actuate).run()
    with pytest.raises(ValueError, match="truth: expected 2 finite"):
        bad = smc_servo.Reading((1.0, 2.0), true_y=(float("inf"), 0.0))
        smc_servo.ExternalLoop("paper", lambda t, n: bad, rig.actuate).run()
    with pytest.raises(ValueError, match="actuate: expected None"):
        smc_servo.ExternalLoop("paper", rig.measure, lambda t0, t1, u: "yes").run()

    class Broken(Exception):
        pass

    def boom(t, n):
        if n == 5:
            raise Broken("the camera fell off")
        return rig.measure(t, n)

    with pytest.raises(Broken, match="fell off"):
        smc_servo.ExternalLoop("paper", boom, rig.actuate).run()


def test_a_lost_reading_holds_then_coasts():
    rig = LineRig(math.pi / 2)

    def measure(t, n):
        return None if 300 <= n < 330 else rig.measure(t, n)

    run = smc_servo.ExternalLoop(paper_at(math.pi / 2), measure, rig.actuate).run()
    assert run.summary["lost_frames"] == 30 and run.summary["coast_frames"] > 20 and run.summary["resumes"]
    assert not run.switches  # S0 is right at ψ = π/2, and the loss costs no switch


@pytest.mark.parametrize("psi, freeze", [(0.3, 300), (-2.0, 450), (2.8, 620)])
def test_an_output_that_stops_answering_is_doubted(psi, freeze):
    """From sample ``freeze`` the rig's measurement stands still (a look-alike where the target
    vanished) while the arm goes on moving: the loop calls ``doubt`` within half a second, says
    when in the summary, and a step by hand says ``unanswered``; an answering rig never is."""
    rig, calls = LineRig(psi), []
    frozen = {}

    def measure(t, n):
        r = rig.measure(t, n)
        if n >= freeze:
            frozen.setdefault("y", r.y)
            return smc_servo.Reading(y=frozen["y"], psi=0.0)
        return r

    with pytest.warns(RuntimeWarning, match="cannot follow"):  # a frozen output never settles either
        run = smc_servo.ExternalLoop(paper_at(psi), measure, rig.actuate, doubt=lambda: calls.append(1)).run()
    first = run.summary["doubted_at_s"][0]
    assert calls and freeze / 30 < first <= freeze / 30 + 0.5, (first, len(calls))
    assert run.summary["health"]["status"] != "ok"
    plain = LineRig(psi)
    answering = smc_servo.ExternalLoop(paper_at(psi), plain.measure, plain.actuate).run()
    assert "doubted_at_s" not in answering.summary
    servo, rig2 = smc_servo.Servo(paper_at(psi)), LineRig(psi)
    pending, said = np.zeros(2), []
    for n in range(freeze + 30):
        y = tuple(rig2.y) if n < freeze else frozen["y"]
        s = servo.step(n / 30, y)
        said += [n] if s.unanswered else []
        rig2.actuate(0, 1 / 30, pending)
        pending = s.u
    assert said and freeze < said[0] <= freeze + 15, said


def test_a_doubt_callbacks_error_is_passed_on():
    rig = LineRig(0.3)

    class Broken(Exception):
        pass

    def doubt():
        raise Broken("no tracker here")

    def measure(t, n):
        return rig.measure(t, n) if n < 300 else smc_servo.Reading(y=(300.0, 200.0))

    with pytest.raises(Broken, match="no tracker"):
        smc_servo.ExternalLoop(paper_at(0.3), measure, rig.actuate, doubt=doubt).run()
    with pytest.raises(ValueError, match="doubt: expected a callable"):
        smc_servo.ExternalLoop("paper", rig.measure, rig.actuate, doubt=3)


# ---- the MuJoCo rig ---------------------------------------------------------------------------


def _settled_true_rms(run, after):
    """RMS of the true error |y_true − y_m| over the samples at t ≥ ``after`` s, from the log."""
    log = run.log
    t = np.asarray(log["t"])
    d = np.hypot(np.asarray(log["cx_true"]) - log["ym1"], np.asarray(log["cy_true"]) - log["ym2"])[t >= after]
    return float(np.sqrt(np.mean(d * d)))


@pytest.mark.parametrize("psi", [0.0, math.pi / 2, math.pi, -2.0, 2.5])
def test_the_mujoco_rig_converges_like_the_projects_run(gpu, psi):
    """The example's MuJoCo rig (MuJoCo's frames, its arm integrated by the example), closed
    through the public API only: the project's switch sequence, and once the switching is over
    (t ≥ 4 s of 10 s simulated) a true-error RMS within 0.5 px of the project's rendered run of
    the same scenario. (The two runs' image noise differs, so their chattering differs sample
    by sample, as two seeds of the project's own run do: the comparison is statistical.)"""
    if importlib.util.find_spec("mujoco") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI installs mujoco")
        pytest.skip("SKIPPED: mujoco is not installed (pip install mujoco)")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import mujoco_rig
    finally:
        sys.path.remove(str(EXAMPLES))
    source = (EXAMPLES / "mujoco_rig.py").read_text()
    assert "_native" not in source and "_inner" not in source
    mj = mujoco_rig.run_rig(psi, 10.0)
    own = smc_servo.run(mujoco_rig.scenario(psi, 10.0), measurement="rendered")
    assert mj.switch_sequence == own.switch_sequence, (mj.switches, own.switches)
    a, b = _settled_true_rms(mj, 4.0), _settled_true_rms(own, 4.0)
    assert abs(a - b) <= 0.5, (a, b)
    assert mj.summary["tracking_error_px"]["rms"] < 0.2 and mj.summary["lost_frames"] <= 2


@pytest.mark.parametrize("psi", [0.9, -2.0])
def test_the_mujoco_window_peer_tracks_what_the_project_tracks(gpu, psi):
    """The speed benchmark's peer (``bench_mujoco_peer.py``: MuJoCo rendering only the 100×100
    window, OpenCV's moments) measures the disc where MuJoCo projects it — within 0.3 px, with
    its noise, the window following the disc for 3 s — so the benchmark compares like with like."""
    if importlib.util.find_spec("mujoco") is None or importlib.util.find_spec("cv2") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI installs mujoco and opencv-python-headless")
        pytest.skip("SKIPPED: mujoco or cv2 is not installed")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import bench_mujoco_peer
    finally:
        sys.path.remove(str(EXAMPLES))
    sc = paper_at(psi, duration=3.0)
    peer = bench_mujoco_peer.Peer(sc, psi)
    try:
        _, worst, phases = peer.run(91)
    finally:
        peer.close()
    assert worst < 0.3, worst
    assert set(phases) == {"render", "noise", "moments", "control + kinematics"}
