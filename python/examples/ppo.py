"""PPO (Stable-Baselines3) on the package's vector environment, compared with the paper's SMC
policy on the same seeds, by the sweep's metrics: true-error RMS over the last 10 s and success
(that RMS < 5 px, the episode run to its end).

    pip install stable-baselines3          # brings torch
    python python/examples/ppo.py [TIMESTEPS] [--envs N] [--eval K] [--measurement M] [--save F]

Rendered on this machine's lavapipe unless ``--measurement ideal``. The table it prints is the
README's.
"""

import argparse
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor

import smc_servo
from smc_servo.policies import SmcMonitorVector
from smc_servo.sb3 import make_vec_env
from smc_servo.vector import VisualServoVectorEnv

SUCCESS_PX = 5.0


def evaluate(policy_for, k, seed, measurement):
    """One episode in each of k sub-envs seeded seed + i (the same ψ and noise for every policy);
    returns (terminated, true RMS) per episode. ``policy_for(venv)`` gives ``act(obs, info)``."""
    venv = VisualServoVectorEnv(num_envs=k, measurement=measurement)
    act = policy_for(venv)
    obs, info = venv.reset(seed=seed)
    ended = np.zeros(k, dtype=bool)
    terminated = np.zeros(k, dtype=bool)
    rms = np.full(k, np.nan)
    while not ended.all():
        obs, _, te, tr, info = venv.step(act(obs, info))
        new = (te | tr) & ~ended
        if new.any():
            terminated[new] = te[new]
            rms[new] = info["final_info"]["true_rms"][new]
            ended |= new
    venv.close()
    return terminated, rms


def row(name, terminated, rms):
    ok = ~terminated & (rms < SUCCESS_PX)
    kept = rms[~terminated]
    med = f"{np.median(kept):.2f}" if kept.size else "—"
    return f"| {name} | {ok.sum()}/{ok.size} | {terminated.sum()} | {med} |"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("timesteps", nargs="?", type=int, default=500_000)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--eval", type=int, default=64, help="evaluation episodes (seeds 10000 + i)")
    ap.add_argument("--measurement", default="rendered", choices=["rendered", "ideal"])
    ap.add_argument("--save", default=None, help="save the trained model here")
    ap.add_argument("--load", default=None, help="evaluate this saved model instead of training one")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--stack",
        type=int,
        default=4,
        help="observations stacked (a memoryless policy cannot tell ψ from one [y, y_m]; "
        "the last few show how the disc answers the commands)",
    )
    a = ap.parse_args()

    if a.load:
        model, train_s = PPO.load(a.load, device="cpu"), float("nan")
    else:
        venv = VecMonitor(make_vec_env(a.envs, measurement=a.measurement))
        if a.stack > 1:
            venv = VecFrameStack(venv, a.stack)
        venv.seed(a.seed)
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=128,
            batch_size=2048,
            n_epochs=5,
            gamma=0.99,
            learning_rate=3e-4,
            seed=a.seed,
            device="cpu",
            verbose=0,
        )
        started = time.perf_counter()
        model.learn(a.timesteps)
        train_s = time.perf_counter() - started
        venv.close()
        if a.save:
            model.save(a.save)

    def ppo(venv):
        # The training stack, kept per sub-env (zeroed at an episode's start, as VecFrameStack).
        hist = np.zeros((venv.num_envs, 4 * a.stack), dtype=np.float32)

        def act(obs, info):
            start = info["frame"] == 0
            hist[start] = 0.0
            hist[:, :-4] = hist[:, 4:]
            hist[:, -4:] = obs
            return model.predict(hist if a.stack > 1 else obs, deterministic=True)[0]

        return act

    eval_seed = 10_000
    results = {
        "PPO": evaluate(ppo, a.eval, eval_seed, a.measurement),
        "SMC (the paper's)": evaluate(SmcMonitorVector, a.eval, eval_seed, a.measurement),
        "u = 0 (standing still)": evaluate(lambda v: lambda o, i: np.zeros((v.num_envs, 2), np.float32), a.eval, eval_seed, a.measurement),
    }
    if a.load:
        print(f"PPO: loaded from {a.load}, {a.stack} observations stacked; smc_servo {smc_servo.__version__}")
    else:
        print(
            f"PPO: {a.timesteps} steps on {a.envs} {a.measurement} envs, {a.stack} observations stacked, "
            f"in {train_s:.0f} s ({a.timesteps / train_s:.0f} steps/s with learning); smc_servo {smc_servo.__version__}"
        )
    print(f"evaluation: {a.eval} episodes, seeds {eval_seed}…{eval_seed + a.eval - 1} (ψ uniform in (−π, π))")
    print("| policy | success (true RMS < 5 px) | left the view | median true RMS, px |")
    print("|---|---|---|---|")
    for name, (te, rms) in results.items():
        print(row(name, te, rms))


if __name__ == "__main__":
    main()
