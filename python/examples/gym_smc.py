"""A Gymnasium loop with the paper's controller as the policy, beside a random policy: the
camera angle ψ is drawn at every reset (the uncalibrated setting), and the SMC tracks anyway.

    python python/examples/gym_smc.py
"""

import gymnasium
import numpy as np

import smc_servo  # noqa: F401  (registers smc_servo/VisualServo-v0)
from smc_servo.policies import SmcMonitor

env = gymnasium.make("smc_servo/VisualServo-v0")  # rendered, obs = [y, y_m] scaled, reward = −|e| / diagonal
smc = SmcMonitor(env)
rng = np.random.default_rng(0)


def random_policy(obs, info):
    return rng.uniform(-0.05, 0.05, size=2).astype(np.float32)  # ±55 mm/s


for name, policy in [("smc", smc), ("random", random_policy)]:
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        total, steps = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs, info))
            total += reward
            steps += 1
            if terminated or truncated:
                break
        end = "left the view" if terminated else f"true-error RMS (last 10 s) {info['true_rms']:.2f} px"
        print(f"{name:6} ψ = {np.degrees(info['psi']):7.1f}°: {steps} steps, return {total:8.1f}, {end}")
env.close()
