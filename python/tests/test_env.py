"""The Gymnasium environment: Gymnasium's own checker for each observation mode, the paper's
controller as a policy reproducing the command line's run, determinism for a seed, the window
observation being the camera's pixels, and bad actions raised."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import smc_servo
from smc_servo.policies import SmcMonitor


def episode(env, policy, **reset):
    obs, info = env.reset(**reset)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        steps += 1
        if terminated or truncated:
            return steps, info, terminated


def test_check_env_centroid_ideal():
    # The whole check, render included: ideal measurement declares no render mode. Normalised
    # spaces (the default) draw no warning from the checker.
    env = gymnasium.make("smc_servo/VisualServo-v0", measurement="ideal")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()
    env = gymnasium.make("smc_servo/VisualServo-v0", measurement="ideal", normalize=False)
    check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("obs", ["centroid", "window", "image"])
def test_check_env_rendered(gpu, obs):
    env = gymnasium.make("smc_servo/VisualServo-v0", obs=obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)  # the render check too: rgb_array frames are RGB
    assert env.observation_space.shape == {"centroid": (4,), "window": (100, 100, 4), "image": (480, 640, 4)}[obs]
    env.close()


@pytest.mark.parametrize("measurement", ["ideal", "rendered"])
def test_the_smc_policy_reproduces_the_command_lines_run(request, measurement):
    if measurement == "rendered":
        request.getfixturevalue("gpu")
    env = gymnasium.make(
        "smc_servo/VisualServo-v0", scenario="paper", measurement=measurement, psi_range=None, normalize=False
    )
    # The scenario's own noise seed: the command line's run of it.
    steps, info, terminated = episode(env, SmcMonitor(env), options={"noise_seed": 1})
    run = smc_servo.run("paper", measurement=measurement)
    assert not terminated and steps == 1201  # a command at every sample, the last one's too
    assert [tuple(s.values()) for s in run.switches] == [tuple(s) for s in info["switches"]]
    assert info["true_rms"] == run.true_rms and info["residual_rms"] == run.residual_rms
    env.close()


def test_episodes_are_deterministic_for_a_seed():
    env = gymnasium.make("smc_servo/VisualServo-v0", measurement="ideal")
    policy = SmcMonitor(env)
    a = episode(env, policy, seed=7)[1]
    b = episode(env, policy, seed=7)[1]
    c = episode(env, policy, seed=8)[1]
    assert a == b
    assert a["psi"] != c["psi"]
    env.close()


def test_a_turning_away_policy_terminates_when_the_disc_leaves_the_view():
    env = gymnasium.make("smc_servo/VisualServo-v0", measurement="ideal", psi_range=None, normalize=False)
    obs, info = env.reset(seed=1)
    for n in range(1200):
        obs, reward, terminated, truncated, info = env.step(np.array([300.0, 0.0]))
        assert reward <= 0.0
        if terminated:
            break
    assert terminated and n < 1200
    w, h = 640, 480
    assert not (0 <= info["true_y"][0] < w and 0 <= info["true_y"][1] < h)
    env.close()


def test_the_window_observation_is_the_cameras_pixels(gpu):
    env = gymnasium.make("smc_servo/VisualServo-v0", obs="window")
    policy = SmcMonitor(env)
    obs, info = env.reset(seed=2)
    for _ in range(5):
        obs, _, _, _, info = env.step(policy(obs, info))
    sc = env.unwrapped.scenario
    with smc_servo.Renderer(sc) as r:
        frame = r.render(theta=info["theta"], psi=info["psi"], seed=info["seed"], frame=info["frame"])
    x, y = info["window_origin"]
    assert np.array_equal(obs, frame[y : y + 100, x : x + 100])
    env.close()


def test_bad_actions_and_options_raise():
    env = gymnasium.make("smc_servo/VisualServo-v0", measurement="ideal")
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(2))
    env.reset(seed=1)
    for bad in (np.array([np.nan, 0.0]), np.zeros(3), np.zeros((2, 1)), np.zeros((1, 2)), 0.5, ["a", "b"]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    env.step(np.zeros(2))  # the episode goes on after a refused action
    for bad, name in (("x", "options"), ({"angle": 1.0}, "options"), ({"psi": float("nan")}, "psi")):
        with pytest.raises(ValueError, match=name):
            env.reset(options=bad)
    for bad in (-1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)
    env.close()
    with pytest.raises(ValueError, match="obs"):
        gymnasium.make("smc_servo/VisualServo-v0", obs="pixels")
    with pytest.raises(ValueError, match="ideal"):
        gymnasium.make("smc_servo/VisualServo-v0", obs="image", measurement="ideal")
    with pytest.raises(ValueError, match="psi_range"):
        gymnasium.make("smc_servo/VisualServo-v0", psi_range=(1.0, float("nan")))
    with pytest.raises(ValueError, match="unknown scenario"):
        gymnasium.make("smc_servo/VisualServo-v0", scenario="nope")
