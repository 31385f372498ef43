"""Steps per second of the rendered environment for each observation mode (the SMC policy
acting), and of a rendered run through `smc_servo.run` for scale.

    python python/examples/bench_env.py [STEPS]
"""

import sys
import time

import gymnasium

import smc_servo
from smc_servo.policies import SmcMonitor

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2400
for obs in ["centroid", "window", "image"]:
    env = gymnasium.make("smc_servo/VisualServo-v0", obs=obs)
    policy = SmcMonitor(env)
    o, info = env.reset(seed=0)
    started, n = time.perf_counter(), 0
    while n < steps:
        o, r, terminated, truncated, info = env.step(policy(o, info))
        n += 1
        if terminated or truncated:
            o, info = env.reset(seed=n)
    rate = n / (time.perf_counter() - started)
    print(f"obs={obs:8}  {rate:7.0f} steps/s")
    env.close()
started = time.perf_counter()
r = smc_servo.run("paper")
print(f"smc_servo.run('paper') rendered: {len(r.log['t']) / (time.perf_counter() - started):7.0f} frames/s")
