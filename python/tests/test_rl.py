"""What standard RL tooling needs of the environment: an action unit of the task's size, a Markov
state observation, a bounded leave penalty, the finished episode's figures and ``is_success``
(single env, vector env, SB3 adapter), Gymnasium's ``max_episode_steps`` and next-step
autoreset (its vector wrappers), SB3's ``make_vec_env`` with ideal measurement."""

import math
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import smc_servo
from smc_servo import Scenario
from smc_servo._spec import STATE_NAMES

ENV = "smc_servo/VisualServo-v0"


def test_the_action_unit_is_the_tasks_size():
    env = gymnasium.make(ENV, measurement="ideal", psi_range=None)
    assert env.unwrapped._cfg.action_scale == 100.0
    _, info = env.reset(seed=1)
    theta0 = np.array(info["theta"])
    env.step(np.array([1.0, 0.0], np.float32))
    env.step(np.array([0.0, 0.0], np.float32))
    _, _, _, _, info = env.step(np.array([0.0, 0.0], np.float32))
    # One unit for one period (acting 35 ms late, until the next command acts): 100 mm/s × T.
    arm = env.unwrapped.scenario.arm
    moved = np.linalg.norm(arm.forward(info["theta"]) - arm.forward(theta0))
    assert moved == pytest.approx(100.0 / 30.0, rel=0.05), moved
    env.close()
    for bad in (0.0, -5.0, float("nan"), "fast", True):
        with pytest.raises(ValueError, match="action_scale"):
            gymnasium.make(ENV, measurement="ideal", action_scale=bad)
    top = gymnasium.make(ENV, measurement="ideal", action_scale="max")
    assert top.unwrapped._cfg.action_scale == pytest.approx(1100.0)
    top.close()


def test_the_state_observation_says_what_it_is():
    """e = y − y_m in 10 px, ẏ_m and ẏ in 30 px/s, the last two actions, the lost flag."""
    env = gymnasium.make(ENV, measurement="ideal", obs="state", psi_range=None)
    assert env.observation_space.shape == (len(STATE_NAMES),) == (11,)
    o, info = env.reset(seed=2, options={"noise_seed": 1})
    assert np.allclose(o[2:10], 0.0) and o[10] == 0.0
    a1, a2 = np.array([0.3, -0.2], np.float32), np.array([-0.1, 0.4], np.float32)
    o1, _, _, _, i1 = env.step(a1)
    o2, _, _, _, i2 = env.step(a2)
    assert np.allclose(o2[6:8], a2) and np.allclose(o2[8:10], a1)
    y1, y2 = np.array(i1["y"]), np.array(i2["y"])
    assert np.allclose(o2[4:6], (y2 - y1) * 30.0 / 30.0, atol=1e-4)
    ym = y2 - 10.0 * o2[0:2].astype(np.float64)
    assert np.all(np.abs(ym - np.array([330.0, 275.0])) < 5.0)  # the reference near y(0)
    env.close()


def test_leaving_costs_a_bounded_penalty():
    env = gymnasium.make(ENV, measurement="ideal", psi_range=None, action_scale="max")
    for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        env.reset(seed=1)
        for _ in range(300):
            _, r, te, tr, info = env.step(np.array(d, np.float32))
            if te or tr:
                break
        if te:
            break
    assert te and info["is_success"] is False
    assert -101.5 < r <= -100.0, r  # 100 × the largest step cost (1), plus that step's
    env.close()


def test_the_finished_episodes_figures_and_success():
    sc = Scenario.builtin("paper").set("duration", 2.0)
    env = gymnasium.make(ENV, scenario=sc, measurement="ideal", psi_range=None)
    env.reset(seed=1)
    while True:
        _, _, te, tr, info = env.step(np.zeros(2, np.float32))
        if te or tr:
            break
    assert tr and "is_success" in info and math.isfinite(info["true_rms"])
    env.close()
    # The vector env's final_info, and the SB3 adapter's info at the episode's end.
    venv = gymnasium.make_vec(ENV, num_envs=3, vectorization_mode="vector_entry_point", scenario=sc, measurement="ideal")
    venv.reset(seed=4)
    for _ in range(80):
        _, _, te, tr, info = venv.step(np.zeros((3, 2), np.float32))
        if tr.any():
            break
    assert tr.all() and info["_final_info"].all()
    fi = info["final_info"]
    assert np.all(np.isfinite(fi["true_rms"])) and fi["is_success"].dtype == bool
    assert np.all(fi["t"] > 1.9) and np.all(info["t"] == 0.0)  # the finished episodes', not the next
    venv.close()


def test_max_episode_steps_is_registered_and_the_vector_env_takes_it():
    assert gymnasium.spec(ENV).max_episode_steps == 1201
    venv = gymnasium.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", measurement="ideal", max_episode_steps=100)
    venv.reset(seed=1)
    ends = []
    for k in range(250):
        _, _, te, tr, _ = venv.step(np.zeros((2, 2), np.float32))
        if tr.any():
            ends.append(k + 1)
    assert ends[:2] == [100, 200], ends
    venv.close()


def test_next_step_autoreset_works_with_gymnasiums_vector_wrappers():
    from gymnasium.vector import AutoresetMode
    from gymnasium.wrappers.vector import NormalizeObservation

    sc = Scenario.builtin("paper").set("duration", 1.0)
    kw = dict(scenario=sc, measurement="ideal", psi_range=None, obs="state")
    venv = gymnasium.make_vec(
        ENV, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode=AutoresetMode.NEXT_STEP, **kw
    )
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env = gymnasium.make(ENV, **kw)
    obs, _ = venv.reset(seed=9)
    o, _ = env.reset(seed=9)
    assert np.array_equal(o, obs[0])
    ended = False
    for k in range(70):
        a = np.full((2, 2), 0.1, np.float32)
        obs, r, te, tr, info = venv.step(a)
        if ended:
            # The step after an end: the new episode's first observation, reward 0, its action ignored.
            o, _ = env.reset()
            assert np.array_equal(o, obs[0]) and r[0] == 0.0 and not (te[0] or tr[0]), k
            ended = False
            continue
        o, rr, tte, ttr, ii = env.step(a[0])
        assert np.array_equal(o, obs[0]) and rr == r[0] and (tte, ttr) == (te[0], tr[0]), k
        if tte or ttr:
            assert info["_is_success"][0] and info["is_success"][0] == ii["is_success"]
            ended = True
    env.close()
    normed = NormalizeObservation(venv)
    normed.reset(seed=1)
    for _ in range(40):
        normed.step(np.zeros((2, 2), np.float32))
    normed.close()


def test_smc_servo_sb3_is_an_attribute():
    pytest.importorskip("stable_baselines3", reason="SKIPPED: stable-baselines3 is not installed")
    import importlib

    import smc_servo as s

    importlib.reload(s)
    assert callable(s.sb3.make_vec_env)


def test_sb3_conventions_ideal_and_success():
    pytest.importorskip("stable_baselines3", reason="SKIPPED: stable-baselines3 is not installed")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    # SB3 asks for render_mode='rgb_array' and retries without it on a TypeError.
    venv = make_vec_env(ENV, n_envs=2, env_kwargs={"measurement": "ideal", "psi_range": None})
    venv.reset()
    venv.close()
    with pytest.raises(TypeError, match="render_mode"):
        gymnasium.make(ENV, measurement="ideal", render_mode="rgb_array")
    # Monitor reports success from the episode's last info.
    sc = Scenario.builtin("paper").set("duration", 1.0)
    env = Monitor(gymnasium.make(ENV, scenario=sc, measurement="ideal", psi_range=None), info_keywords=("is_success",))
    env.reset(seed=1)
    while True:
        _, _, te, tr, info = env.step(np.zeros(2, np.float32))
        if te or tr:
            break
    assert "episode" in info and "is_success" in info["episode"]
    env.close()
    # The SB3 adapter: the finished episode's own info at its end.
    ad = smc_servo.sb3.make_vec_env(2, scenario=sc, measurement="ideal", psi_range=None)
    ad.reset()
    for _ in range(40):
        _, _, dones, infos = ad.step(np.zeros((2, 2), np.float32))
        if dones.any():
            break
    assert dones.all()
    for i in infos:
        assert "is_success" in i and i["t"] > 0.9 and "terminal_observation" in i
    ad.close()


@pytest.mark.parametrize("phase", [0.0, math.pi / 2, -2.4])
def test_task_options_change_the_episode_as_documented(phase):
    """``phase`` turns the reference circle about where the disc starts (the paper's starts
    along +y₂), ``theta0`` is the arm's first pose, ``radius`` the circle's size, ``duration``
    the episode's length; bad values are a ValueError naming the option."""
    env = gymnasium.make(ENV, measurement="ideal", obs="centroid", normalize=False, psi_range=None)
    opts = {"phase": phase, "theta0": (0.7, 2.0), "radius": 25.0, "duration": 2.0}
    o, info = env.reset(seed=3, options=opts)
    assert np.allclose(info["theta"], (0.7, 2.0))
    y0, steps, truncated = o[2:4].copy(), 0, False
    while not truncated:
        o, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert not terminated
        steps += 1
        if steps == 15:  # 0.5 s: y_m has started along the circle's first direction
            d = o[2:4] - y0
            want = np.array([-math.sin(phase), math.cos(phase)])
            assert np.dot(d, want) > 0.9 * np.linalg.norm(d) > 0, (d, want)
    assert steps in (60, 61) and info["t"] == pytest.approx(2.0, abs=0.04)  # 2 s at 30 fps
    # The circle of radius 25: y_m stays within its diameter of where it started.
    assert np.linalg.norm(o[2:4] - y0) < 50.0
    for bad in ({"phase": float("nan")}, {"theta0": (1.0,)}, {"theta0": "up"}, {"radius": -1}):
        with pytest.raises(ValueError, match=f"options\\['{next(iter(bad))}'\\]"):
            env.reset(options=bad)
    env.close()


def test_psi_range_is_a_curriculum_knob():
    """``psi_range`` set between episodes (single env, vector env, SB3's ``set_attr``) is where
    the next episodes draw ψ; a malformed range is refused and changes nothing."""
    env = gymnasium.make(ENV, measurement="ideal")
    env.unwrapped.psi_range = (1.0, 1.0)
    assert env.reset(seed=0)[1]["psi"] == 1.0
    with pytest.raises(ValueError, match="psi_range"):
        env.unwrapped.psi_range = (2.0, 1.0)
    assert env.unwrapped.psi_range == (1.0, 1.0)
    env.close()
    from smc_servo.vector import VisualServoVectorEnv

    venv = VisualServoVectorEnv(num_envs=4, measurement="ideal")
    venv.psi_range = (-0.5, -0.5)
    _, info = venv.reset(seed=0)
    assert np.allclose(info["psi"], -0.5)
    venv.close()
    pytest.importorskip("stable_baselines3")
    ad = smc_servo.sb3.make_vec_env(2, measurement="ideal")
    ad.set_attr("psi_range", (0.25, 0.25))
    ad.reset()
    assert ad.get_attr("psi_range") == [(0.25, 0.25)] * 2
    ad.close()


EVAL_CALLBACK = r"""
import sys, smc_servo
from smc_servo import Scenario
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env

ENV = "smc_servo/VisualServo-v0"
kw = {"scenario": Scenario.builtin("paper").set("duration", 1.0), "measurement": "ideal", "obs": "state"}
makers = {"sb3": lambda: make_vec_env(ENV, n_envs=1, env_kwargs=kw), "adapter": lambda: smc_servo.sb3.make_vec_env(1, **kw)}
for name, make in makers.items():
    # (It keeps the flags only with a log_path, in evaluations.npz too.)
    cb = EvalCallback(make(), n_eval_episodes=3, eval_freq=32, log_path=sys.argv[1], verbose=0)
    PPO("MlpPolicy", make(), n_steps=32, batch_size=32, seed=0, device="cpu").learn(64, callback=cb)
    assert cb.evaluations_successes and all(len(s) == 3 for s in cb.evaluations_successes), cb.evaluations_successes
    print(name, [list(s) for s in cb.evaluations_successes])
"""


def test_eval_callback_reports_success(tmp_path):
    """SB3's EvalCallback reads ``is_success`` from the finished episodes' infos: one success
    flag per evaluation episode, for both SB3's own vector env and the package's adapter. (In a
    process of its own: torch loads triton, whose LLVM must not meet a renderer's Mesa in this
    test process — see test_learning.py.)"""
    pytest.importorskip("stable_baselines3", reason="SKIPPED: stable-baselines3 is not installed")
    script = tmp_path / "eval_callback.py"
    script.write_text(EVAL_CALLBACK)
    p = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "sb3 [[" in p.stdout and "adapter [[" in p.stdout, p.stdout
