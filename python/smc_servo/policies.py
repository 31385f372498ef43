"""Policies for ``smc_servo/VisualServo-v0``: the paper's controller, to compare a learned policy
with in a few lines::

    env = gymnasium.make("smc_servo/VisualServo-v0")
    policy = smc_servo.policies.SmcMonitor(env)
    obs, info = env.reset(seed=1)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        if terminated or truncated:
            break
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from . import Scenario, _native


class SmcMonitor:
    """The episode scenario's own controller — by default the paper's unit vector control with
    the monitoring function (``controller.kind = "smc"``; ``kind`` picks another, e.g.
    ``"smc-refined"``) — acting on the measured centroid in ``info``. It sees what the
    environment's agent sees (t and the measured y), and reports its switches to the
    environment, so the camera schedule of the paper's scenario follows them as in a
    ``smc_servo.run``: the same scenario and seed give the same run."""

    def __init__(self, env, kind: Optional[str] = None):
        self.env = env.unwrapped
        self.kind = kind
        self._controller: Optional[_native.Controller] = None

    def reset(self) -> None:
        """Start afresh (done by itself at an episode's first frame)."""
        sc: Scenario = self.env.scenario
        if self.kind is not None:
            sc = sc.copy().set("controller.kind", self.kind)
        self._controller = _native.Controller(sc._inner)

    def __call__(self, obs: Any, info: Dict[str, Any]) -> np.ndarray:
        if self._controller is None or info["frame"] == 0:
            self.reset()
        u, switch = self._controller.act(info["t"], info["y"])
        if switch is not None:
            self.env.record_switch(switch)
        return np.asarray(u, dtype=np.float64)
