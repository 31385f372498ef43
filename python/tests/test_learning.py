"""What a learner relies on: the vector environment equals the single environments seeded alike,
Gymnasium's seeding convention, a reward that never pays for leaving the view, normalised spaces,
pickling for subprocess vector environments, argument errors as ValueError, and — when torch is
installed — SB3 and triton in the same process as the renderer."""

import importlib.util
import math
import os
import pickle
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import smc_servo
from smc_servo import Scenario
from smc_servo.policies import SmcMonitor, SmcMonitorVector

ENV = "smc_servo/VisualServo-v0"


def p_law(obs):
    """A proportional law in the image: right for small ψ, wrong past ±π/2 (those episodes
    leave the view), so episodes end both ways. For ``obs="state"`` (11 entries, e first) the
    same law on the error."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1] == 11:
        return np.clip(-4.0 * o[..., 0:2], -1, 1).astype(np.float32)
    return np.clip(4.0 * (o[..., 2:4] - o[..., 0:2]), -1, 1).astype(np.float32)


def vector_equals_singles(measurement, n, steps, seed, obs="centroid"):
    # 3 s episodes: several truncations and terminations within `steps` (at the arm's top speed
    # per action unit, so that the wrong-way episodes leave the view soon).
    sc = Scenario.builtin("paper").set("duration", 3.0)
    kw = dict(scenario=sc, measurement=measurement, psi_range=(-math.pi, math.pi), obs=obs, action_scale="max")
    venv = gymnasium.make_vec(ENV, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert type(venv.unwrapped).__name__ == "VisualServoVectorEnv"
    assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    obs, info = venv.reset(seed=seed)
    O, R, TE, TR, F = [obs], [], [], [], []
    for _ in range(steps):
        obs, r, te, tr, info = venv.step(p_law(obs))
        O.append(obs)
        R.append(r)
        TE.append(te)
        TR.append(tr)
        F.append(info.get("final_obs"))
    venv.close()
    O, R, TE, TR = map(np.array, (O, R, TE, TR))
    assert TE.sum() > 0 and TR.sum() > 0, "the test wants both ends"
    for i in range(n):
        env = gymnasium.make(ENV, **kw)
        o, _ = env.reset(seed=seed + i)
        assert np.array_equal(o, O[0, i]), i
        for t in range(steps):
            o, r, te, tr, _ = env.step(p_law(o))
            assert (r, te, tr) == (R[t, i], TE[t, i], TR[t, i]), (i, t)
            if te or tr:
                assert np.array_equal(o, F[t][i]), (i, t)  # the final observation
                o, _ = env.reset()  # unseeded: the generator goes on, as the vector env's autoreset
            assert np.array_equal(o, O[t + 1, i]), (i, t)
        env.close()
    return TE.sum(), TR.sum()


def test_the_vector_env_is_64_single_envs_rendered(gpu):
    vector_equals_singles("rendered", 64, 120, seed=100)


def test_the_vector_env_is_the_single_envs_ideal():
    vector_equals_singles("ideal", 16, 200, seed=7)


def test_the_vector_env_is_the_single_envs_with_the_state_observation(gpu):
    vector_equals_singles("ideal", 16, 200, seed=11, obs="state")
    vector_equals_singles("rendered", 16, 120, seed=3, obs="state")


@pytest.mark.parametrize("users", [None, "3"])
def test_the_vector_env_opens_its_gpu_with_mesas_thread_pool(monkeypatch, users):
    # What Mesa reads as the vector env's GPU is opened: its own pool (LP_NUM_THREADS unset)
    # where the import set 0; the user's own value, untouched, where they set one. After it,
    # the process's value is what it was.
    seen = []

    class Loop:
        def __init__(self, *args):
            seen.append(os.environ.get("LP_NUM_THREADS"))

        def close(self):
            pass

    monkeypatch.setattr(smc_servo._native, "VecLoop", Loop)
    monkeypatch.setattr(smc_servo, "_LP_OURS", users is None)
    monkeypatch.setenv("LP_NUM_THREADS", users or "0")
    env = gymnasium.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point")
    assert seen == [users]
    assert os.environ["LP_NUM_THREADS"] == (users or "0")
    env.close()


@pytest.mark.parametrize("mode", ["SAME_STEP", "NEXT_STEP"])
def test_the_vector_envs_state_arrays_are_made_once(mode):
    """The native state's arrays and the environment's own are made at the first reset and
    filled in place afterwards: through steps, autoresets (both modes) and a full reset, the
    same arrays at the same addresses."""
    sc = Scenario.builtin("paper").set("duration", 0.5)
    venv = smc_servo.vector.VisualServoVectorEnv(
        num_envs=5, scenario=sc, measurement="ideal", action_scale="max", autoreset_mode=mode
    )
    obs, _ = venv.reset(seed=3)

    def addresses():
        native = venv.unwrapped._loop.observe()
        own = venv.unwrapped._state
        return (id(native), {k: v.ctypes.data for k, v in native.items()}, {k: v.ctypes.data for k, v in own.items()})

    first = addresses()
    ends = 0
    for t in range(40):
        obs, _, te, tr, _ = venv.step(p_law(obs))
        ends += int(te.sum() + tr.sum())
        if t == 25:
            obs, _ = venv.reset(seed=4)
        assert addresses() == first, t
    assert ends >= 5, "the test wants autoresets"
    # What the environment keeps is its own: the native arrays are overwritten at each call.
    own = venv.unwrapped._state
    native = venv.unwrapped._loop.observe()
    assert all(own[k] is not native[k] for k in own)
    venv.close()


def test_an_episodes_settings_are_the_keys_set_one_by_one():
    """``Scenario.with_episode`` (typed, one validation) gives the scenario that chained
    ``set`` calls of the same keys give; bad values are ValueErrors naming the setting."""
    base = Scenario.builtin("paper")
    rng = np.random.default_rng(5)
    for _ in range(5):
        seed, psi, radius, phase = int(rng.integers(0, 2**31)), float(rng.uniform(-3, 3)), float(rng.uniform(20, 90)), float(rng.uniform(-3, 3))
        theta0 = (float(rng.uniform(0.2, 1.2)), float(rng.uniform(0.3, 1.5)))
        typed = base.with_episode(seed=seed, psi=psi, radius=radius, phase=phase, theta0=theta0, duration=4.0, tracker="cpu")
        chained = (
            base.copy()
            .set("seed", seed)
            .set("camera.psi.initial", psi)
            .set("camera.psi.events", [])
            .set("reference.radius", radius)
            .set("reference.phase", phase)
            .set("arm.theta0", list(theta0))
            .set("duration", 4.0)
            .set("tracker.path", "cpu")
        )
        assert typed.to_toml() == chained.to_toml()
    assert base.with_episode().to_toml() == base.to_toml()
    for kw, key in [
        (dict(psi=float("nan")), "psi"),
        (dict(radius=-2.0), "radius"),
        (dict(duration=0.0), "duration"),
        (dict(tracker="fpga"), "tracker"),
    ]:
        with pytest.raises(ValueError, match=key):
            base.with_episode(**kw)


def test_the_vector_env_runs_the_papers_controller():
    # (At the arm's top speed per action unit, so that no command of the paper's controller is
    # clipped: its transients reach 190 mm/s, beyond the default 100 mm/s a unit.)
    venv = gymnasium.make_vec(
        ENV, num_envs=8, vectorization_mode="vector_entry_point", measurement="ideal", action_scale="max"
    )
    policy = SmcMonitorVector(venv)
    obs, info = venv.reset(seed=3)
    psi, seeds = info["psi"].copy(), info["seed"].copy()
    for _ in range(1200):
        obs, r, te, tr, info = venv.step(policy(obs, info))
        assert not te.any(), "the paper's controller keeps the disc in view at every ψ"
    # Each loop is the command line's run of its ψ and noise seed (to float32 actions).
    for i in range(8):
        sc = Scenario.builtin("paper").set("seed", int(seeds[i])).set("camera.psi.initial", float(psi[i]))
        run = smc_servo.run(sc.set("camera.psi.events", []), measurement="ideal")
        assert info["true_rms"][i] == pytest.approx(run.true_rms, rel=0.02, abs=0.05), (i, psi[i])
    venv.close()


def test_unseeded_resets_draw_fresh_noise_and_angle():
    env = gymnasium.make(ENV, measurement="ideal")
    _, a = env.reset(seed=5)
    _, b = env.reset()
    _, c = env.reset()
    assert len({a["seed"], b["seed"], c["seed"]}) == 3 and len({a["psi"], b["psi"], c["psi"]}) == 3
    # Gymnasium's convention: the sequence after a seeded reset is the same every time.
    _, a2 = env.reset(seed=5)
    _, b2 = env.reset()
    assert (a2["seed"], b2["seed"], b2["psi"]) == (a["seed"], b["seed"], b["psi"])
    # Without any seed, two environments differ.
    e1, e2 = gymnasium.make(ENV, measurement="ideal"), gymnasium.make(ENV, measurement="ideal")
    assert e1.reset()[1]["seed"] != e2.reset()[1]["seed"]
    # A different noise seed is different noise: the measured y differs from the truth differently.
    env.reset(seed=1, options={"psi": 0.3, "noise_seed": 11})
    o1, *_ = env.step(np.zeros(2))
    env.reset(seed=1, options={"psi": 0.3, "noise_seed": 12})
    o2, *_ = env.step(np.zeros(2))
    assert not np.array_equal(o1[:2], o2[:2])
    for e in (env, e1, e2):
        e.close()


def episode_return(env, policy, seed):
    obs, info = env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        obs, r, te, tr, info = env.step(policy(obs))
        total += r
        steps += 1
        if te or tr:
            return total, te, steps


def leaving(env, seed):
    """The return of a constant full-speed command that takes the disc out of view soonest
    (which direction does depends on ψ and the arm), and its length."""
    v = env.action_space.high[0]
    best = None
    for d in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)):
        a = np.array(d, dtype=env.action_space.dtype) * v
        ret, te, steps = episode_return(env, lambda o: a, seed)
        if te and (best is None or steps < best[2]):
            best = (ret, te, steps)
    assert best is not None, "some direction leaves the view"
    return best


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("reward", ["error", "true"])
def test_leaving_the_view_at_once_scores_below_standing_still(normalize, reward):
    env = gymnasium.make(ENV, measurement="ideal", normalize=normalize, reward=reward)
    for seed in range(4):
        leave = leaving(env, seed)
        still = episode_return(env, lambda o: np.zeros(2, dtype=env.action_space.dtype), seed)
        assert not still[1] and leave[2] < 120, (seed, leave)
        assert leave[0] < still[0], (seed, leave, still)
    env.close()
    # The former reward, with no penalty, paid for leaving: it is still there, by name.
    env = gymnasium.make(ENV, measurement="ideal", normalize=normalize, reward=reward, leave_penalty=0.0)
    leave = leaving(env, 0)
    still = episode_return(env, lambda o: np.zeros(2, dtype=env.action_space.dtype), 0)
    assert leave[0] > still[0]
    env.close()


def test_normalised_spaces_and_clipped_actions():
    env = gymnasium.make(ENV, measurement="ideal")
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    assert env.observation_space.dtype == np.float32
    o, _ = env.reset(seed=2, options={"psi": 0.1})
    assert o.dtype == np.float32 and np.all(np.abs(o) <= 4)
    # An action outside the box is the box's edge.
    a, *_ = env.step(np.array([5.0, -3.0]))
    env.reset(seed=2, options={"psi": 0.1})
    b, *_ = env.step(np.array([1.0, -1.0]))
    assert np.array_equal(a, b)
    env.close()
    raw = gymnasium.make(ENV, measurement="ideal", normalize=False)
    assert raw.action_space.high[0] == pytest.approx(1100.0) and raw.observation_space.dtype == np.float64
    raw.close()


def test_steps_after_the_end_say_why():
    sc = Scenario.builtin("paper").set("duration", 0.2)
    env = gymnasium.make(ENV, scenario=sc, measurement="ideal")
    env.reset(seed=1)
    while not env.step(np.zeros(2))[3]:
        pass
    with pytest.raises(RuntimeError, match="truncated"):
        env.step(np.zeros(2))
    env.close()
    env = gymnasium.make(ENV, measurement="ideal")
    for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        if episode_return(env, lambda o: np.array(d, dtype=np.float32), 1)[1]:
            break
    else:
        pytest.fail("no direction leaves the view")
    with pytest.raises(RuntimeError, match="terminated"):
        env.step(np.zeros(2))
    env.close()


def test_scenarios_pickle_and_subprocess_vector_envs_take_them():
    sc = Scenario.builtin("paper").set("camera.psi.initial", 0.7).set("controller.kind", "smc-refined")
    back = pickle.loads(pickle.dumps(sc))
    assert back.to_toml() == sc.to_toml()
    a, b = smc_servo.run(sc, measurement="ideal"), smc_servo.run(back, measurement="ideal")
    assert a.summary["switches"] == b.summary["switches"] and a.true_rms == b.true_rms
    for name in smc_servo.Scenario.builtins():
        s = Scenario.builtin(name)
        assert pickle.loads(pickle.dumps(s)).to_toml() == s.to_toml(), name
    short = Scenario.builtin("paper").set("duration", 1.0)
    venv = gymnasium.make_vec(
        ENV, num_envs=2, vectorization_mode="async", vector_kwargs={"context": "spawn"}, scenario=short, measurement="ideal"
    )
    obs, _ = venv.reset(seed=1)
    for _ in range(5):
        obs, *_ = venv.step(np.zeros((2, 2), dtype=np.float32))
    venv.close()
    single = gymnasium.make(ENV, scenario=short, measurement="ideal")
    o, _ = single.reset(seed=2)
    for _ in range(5):
        o, *_ = single.step(np.zeros(2, dtype=np.float32))
    assert np.array_equal(o, obs[1])
    single.close()


def test_bad_arguments_are_value_errors_naming_them(gpu):
    img = np.zeros((20, 20, 3), np.uint8)
    cases = [
        (lambda: smc_servo.track([img], window=-5), "window"),
        (lambda: smc_servo.track([img], window=1.5), "window"),
        (lambda: smc_servo.track([img], threshold=300), "threshold"),
        (lambda: smc_servo.track([img], threshold=-1), "threshold"),
        (lambda: smc_servo.sweep("x.toml", jobs=-2), "jobs"),
        (lambda: gymnasium.make(ENV, measurement="ideal", leave_penalty=-1), "leave_penalty"),
        (lambda: gymnasium.make(ENV, measurement="ideal", normalize="yes"), "normalize"),
        (lambda: gymnasium.make_vec(ENV, num_envs=0, vectorization_mode="vector_entry_point"), "num_envs"),
        (lambda: gymnasium.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", obs="image"), "obs"),
    ]
    with smc_servo.Renderer("paper") as r:
        cases += [(lambda: r.render(seed=-1), "seed"), (lambda: r.truth(frame=-1), "frame"), (lambda: r.render(seed=2**64), "seed")]
        for f, name in cases:
            with pytest.raises(ValueError, match=name):
                f()
    venv = gymnasium.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", measurement="ideal")
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2)))
    venv.reset(seed=1)
    for bad in (np.zeros(2), np.zeros((2, 3)), np.full((2, 2), np.nan), "x"):
        with pytest.raises(ValueError, match="action"):
            venv.step(bad)
    for bad, name in (([1], "seed"), (-3, "seed"), ({"x": 1}, "options")):
        with pytest.raises(ValueError, match=name):
            venv.reset(**{name: bad})
    venv.close()


def test_sb3_check_env_and_the_vec_env_adapter_without_torch_rendering(gpu):
    pytest.importorskip("stable_baselines3", reason="SKIPPED: stable-baselines3 is not installed")
    from stable_baselines3.common.env_checker import check_env

    from smc_servo.sb3 import make_vec_env

    env = gymnasium.make(ENV)
    check_env(env.unwrapped)
    env.close()
    venv = make_vec_env(4, scenario=Scenario.builtin("paper").set("duration", 1.0))
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (4, 4)
    ends = 0
    for _ in range(40):
        obs, r, done, infos = venv.step(np.ones((4, 2), dtype=np.float32))
        for i in np.flatnonzero(done):
            assert infos[i]["terminal_observation"].shape == (4,)
            ends += 1
    assert ends >= 4
    venv.close()


TRITON_AFTER_RENDERING = r"""
import sys, smc_servo
with smc_servo.Renderer("paper", backend=sys.argv[1]) as r:  # Mesa's LLVM is in the process now
    r.render()
env = smc_servo.run("paper", backend=sys.argv[1])
import triton  # its LLVM: before the fix, bound to Mesa's and crashed here (rc 139)
print("triton", triton.__version__)
"""


def run_script(tmp_path, text, *args):
    script = tmp_path / "script.py"
    script.write_text(text)
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, env=env, timeout=600)


@pytest.mark.parametrize("backend", ["auto", "vulkan", "gl"])
def test_triton_loads_in_the_process_that_rendered(gpu, tmp_path, backend):
    if importlib.util.find_spec("triton") is None:
        pytest.skip("SKIPPED: triton is not installed (pip install triton, or torch, which brings it)")
    p = run_script(tmp_path, TRITON_AFTER_RENDERING, backend)
    assert p.returncode == 0, f"{backend}: rc {p.returncode}: {p.stderr[-2000:]}"
    assert "triton" in p.stdout


LEARN_AFTER_RENDERING = r"""
import sys, numpy as np, gymnasium, smc_servo
backend = sys.argv[1]
with smc_servo.Renderer("paper", backend=backend) as r:   # Mesa's LLVM is in the process now
    r.render()
env = gymnasium.make("smc_servo/VisualServo-v0", backend=backend)
from stable_baselines3.common.env_checker import check_env
check_env(env.unwrapped)
import torch                                             # torch.optim imports triton
from stable_baselines3 import PPO
from smc_servo.sb3 import make_vec_env
model = PPO("MlpPolicy", make_vec_env(8, backend=backend), n_steps=64, batch_size=128, n_epochs=1, device="cpu")
model.learn(1024)
print("learned", model.num_timesteps)
"""


@pytest.mark.parametrize("backend", ["auto", "gl"])
def test_torch_and_sb3_learn_in_the_process_that_renders(gpu, tmp_path, backend):
    for mod in ("torch", "triton", "stable_baselines3"):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f"SKIPPED: {mod} is not installed (pip install stable-baselines3 brings torch and triton)")
    p = run_script(tmp_path, LEARN_AFTER_RENDERING, backend)
    assert p.returncode == 0, f"{backend}: rc {p.returncode}: {p.stderr[-2000:]}"
    assert "learned 1024" in p.stdout
