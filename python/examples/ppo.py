"""PPO (Stable-Baselines3, its defaults but for the number of environments, n_steps and
batch_size) on the package's vector environment with its defaults — ``obs="state"`` (a Markov
observation: the error, the reference's and the disc's velocities, the last two actions), an
action unit of 100 mm/s, the bounded leave penalty — with a learning curve: every
``--every`` steps the policy is evaluated on the same episodes as the paper's SMC policy and
standing still (success: the true-error RMS over the last 10 s below 5 px, the disc never out
of view: ``info["is_success"]``).

    pip install stable-baselines3 sb3-contrib     # brings torch
    python python/examples/ppo.py 500000 --psi 0               # a fixed camera angle, ideal
    python python/examples/ppo.py 500000 --psi 0 --measurement rendered
    python python/examples/ppo.py 2000000 --stack 8            # ψ uniform in (−π, π)
    python python/examples/ppo.py 2000000 --recurrent          # ψ uniform, RecurrentPPO (LSTM)

Over ψ uniform a memoryless policy cannot know ψ from one sample: the last few (``--stack``,
the observations and so the actions and the motion they caused) or an LSTM (``--recurrent``)
show how the disc answers the commands. The tables it prints are the README's.
"""

import argparse
import math
import time

import numpy as np

import smc_servo
from smc_servo.policies import SmcMonitorVector
from smc_servo.vector import VisualServoVectorEnv


def evaluate(policy_for, k, seed, env_kw):
    """One episode in each of k sub-envs seeded seed + i (the same ψ and noise for every policy);
    returns (success, true RMS) per episode. ``policy_for(venv)`` gives ``act(obs, info)``."""
    venv = VisualServoVectorEnv(num_envs=k, **env_kw)
    act = policy_for(venv)
    obs, info = venv.reset(seed=seed)
    ended = np.zeros(k, dtype=bool)
    success = np.zeros(k, dtype=bool)
    rms = np.full(k, np.nan)
    while not ended.all():
        obs, _, te, tr, info = venv.step(act(obs, info))
        new = (te | tr) & ~ended
        if new.any():
            success[new] = info["final_info"]["is_success"][new]
            rms[new] = np.where(te[new], np.nan, info["final_info"]["true_rms"][new])
            ended |= new
    venv.close()
    return success, rms


def row(name, steps, success, rms):
    kept = rms[np.isfinite(rms)]
    med = f"{np.median(kept):.2f}" if kept.size else "—"
    return f"| {name} | {steps} | {success.sum()}/{success.size} | {med} |"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("timesteps", nargs="?", type=int, default=500_000)
    ap.add_argument("--psi", type=float, default=None, help="a fixed camera angle, rad (default: uniform in (−π, π))")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--n-steps", type=int, default=128)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--eval", type=int, default=16, help="evaluation episodes (seeds 10000 + i)")
    ap.add_argument("--every", type=int, default=100_000, help="evaluate every this many steps")
    ap.add_argument("--measurement", default="ideal", choices=["rendered", "ideal"])
    ap.add_argument("--stack", type=int, default=1, help="observations stacked (VecFrameStack)")
    ap.add_argument("--recurrent", action="store_true", help="sb3-contrib's RecurrentPPO (MlpLstmPolicy)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", default=None)
    a = ap.parse_args()

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor

    psi_range = (-math.pi, math.pi) if a.psi is None else (a.psi, a.psi)
    env_kw = dict(measurement=a.measurement, obs="state", psi_range=psi_range)
    venv = VecMonitor(smc_servo.sb3.make_vec_env(a.envs, **env_kw), info_keywords=("is_success",))
    if a.stack > 1:
        venv = VecFrameStack(venv, a.stack)
    venv.seed(a.seed)
    if a.recurrent:
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO("MlpLstmPolicy", venv, n_steps=a.n_steps, batch_size=a.batch_size, seed=a.seed, device="cpu")
    else:
        model = PPO("MlpPolicy", venv, n_steps=a.n_steps, batch_size=a.batch_size, seed=a.seed, device="cpu")

    def learned(v):
        n = v.num_envs
        width = v.single_observation_space.shape[0]
        hist = np.zeros((n, width * a.stack), dtype=np.float32)
        state, starts = None, np.ones(n, dtype=bool)

        def act(obs, info):
            nonlocal state, starts
            start = info["frame"] == 0
            if a.recurrent:
                starts = start | starts
                action, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
                starts = np.zeros(n, dtype=bool)
                return action
            hist[start] = 0.0
            hist[:, :-width] = hist[:, width:]
            hist[:, -width:] = obs
            return model.predict(hist, deterministic=True)[0]

        return act

    eval_seed = 10_000
    name = "RecurrentPPO" if a.recurrent else (f"PPO, {a.stack} stacked" if a.stack > 1 else "PPO")
    where = f"ψ = {a.psi}" if a.psi is not None else "ψ uniform in (−π, π)"
    print(f"{name} on {a.envs} {a.measurement} envs, obs='state', {where}; smc_servo {smc_servo.__version__}")
    print("| policy | steps | success (true RMS < 5 px, in view) | median true RMS, px |")
    print("|---|---|---|---|")
    for label, policy in [
        ("SMC (the paper's)", SmcMonitorVector),
        ("u = 0 (standing still)", lambda v: lambda o, i: np.zeros((v.num_envs, 2), np.float32)),
    ]:
        print(row(label, "—", *evaluate(policy, a.eval, eval_seed, env_kw)), flush=True)
    done, started = 0, time.perf_counter()
    while done < a.timesteps:
        chunk = min(a.every, a.timesteps - done)
        model.learn(chunk, reset_num_timesteps=False)
        done += chunk
        print(row(name, done, *evaluate(learned, a.eval, eval_seed, env_kw)), flush=True)
    wall = time.perf_counter() - started
    print(f"trained {done} steps in {wall:.0f} s ({done / wall:.0f} steps/s with learning and evaluation)")
    if a.save:
        model.save(a.save)
    venv.close()


if __name__ == "__main__":
    main()
