"""Steps per second of the environment: the single environment for each observation mode (the
SMC policy acting), the package's vector environment (``vectorization_mode="vector_entry_point"``)
at several sizes against Gymnasium's own sync and async vectorisation of single environments
(a proportional law in numpy acting, so that the policy costs next to nothing), and a rendered
run for scale. Rendered, on whatever adapter ``auto`` opens.

    python python/examples/bench_env.py [SECONDS_PER_CASE]
"""

import sys
import time

import gymnasium
import numpy as np

import smc_servo
from smc_servo.policies import SmcMonitor

ENV = "smc_servo/VisualServo-v0"
seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0


def p_law(obs):
    o = np.asarray(obs, dtype=np.float64)
    return np.clip(4.0 * (o[..., 2:4] - o[..., 0:2]), -1, 1).astype(np.float32)


def vector_rate(venv, n):
    obs, _ = venv.reset(seed=0)
    for _ in range(10):  # warm: first frames search whole
        obs, *_ = venv.step(p_law(obs))
    steps, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        obs, *_ = venv.step(p_law(obs))
        steps += 1
    rate = steps * n / (time.perf_counter() - started)
    venv.close()
    return rate


for obs in ["centroid", "window", "image"]:
    env = gymnasium.make(ENV, obs=obs)
    policy = SmcMonitor(env)
    o, info = env.reset(seed=0)
    started, n = time.perf_counter(), 0
    while time.perf_counter() - started < seconds:
        o, r, terminated, truncated, info = env.step(policy(o, info))
        n += 1
        if terminated or truncated:
            o, info = env.reset()
    rate = n / (time.perf_counter() - started)
    print(f"single env obs={obs:8}            {rate:8.0f} steps/s")
    env.close()

for n in [8, 16, 64, 256, 1024]:
    venv = gymnasium.make_vec(ENV, num_envs=n, vectorization_mode="vector_entry_point")
    print(f"vector_entry_point num_envs={n:3}     {vector_rate(venv, n):8.0f} env steps/s (summed)")
for mode in ["sync", "async"]:
    n = 8
    venv = gymnasium.make_vec(ENV, num_envs=n, vectorization_mode=mode)
    print(f"{mode:5} (single envs) num_envs={n:3}  {vector_rate(venv, n):8.0f} env steps/s (summed)")

started = time.perf_counter()
r = smc_servo.run("paper")
print(f"smc_servo.run('paper') rendered:        {len(r.log['t']) / (time.perf_counter() - started):8.0f} frames/s")
