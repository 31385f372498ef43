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

from . import Scenario
from .rig import Servo


class SmcMonitor:
    """The episode scenario's own controller — by default the paper's unit vector control with
    the monitoring function (``controller.kind = "smc"``; ``kind`` picks another, e.g.
    ``"smc-refined"``) — as a :class:`smc_servo.Servo` (with its lost-target policy: hold,
    coast, resume) acting on the measured centroid in ``info``. It sees what the
    environment's agent sees (t and the measured y), and reports its switches to the
    environment, so the camera schedule of the paper's scenario follows them as in a
    ``smc_servo.run``: with ``normalize=False`` (mm/s actions) the same scenario and seed give
    the same run bit for bit; normalised actions are float32, so the run is that to float32's
    precision.

    For the vector environment: :class:`SmcMonitorVector`."""

    def __init__(self, env, kind: Optional[str] = None):
        self.env = env.unwrapped
        self.kind = kind
        self._servo: Optional[Servo] = None

    def reset(self) -> None:
        """Start afresh (done by itself at an episode's first frame)."""
        sc: Scenario = self.env.scenario
        if self.kind is not None:
            sc = sc.copy().set("controller.kind", self.kind)
        self._servo = Servo(sc)

    def __call__(self, obs: Any, info: Dict[str, Any]) -> np.ndarray:
        if self._servo is None or info["frame"] == 0:
            self.reset()
        step = self._servo.step(info["t"], info["y"])
        if step.switch is not None:
            self.env.record_switch(step.switch)
        # In the environment's action units: mm/s as is (normalize=False: bit for bit the
        # command line's run), else over the arm's top speed as float32.
        return self.env.action_for(step.u)


class SmcMonitorVector:
    """:class:`SmcMonitor` for each sub-env of :class:`smc_servo.vector.VisualServoVectorEnv`
    (a controller per sub-env, restarted at each of its episodes): ``policy(obs, info)`` gives
    the (N, 2) actions. The vector environment records no switches, so the paper's camera
    schedule (ψ events after the second switch) does not follow them; with ``psi_range`` the
    environment draws ψ and has no events anyway."""

    def __init__(self, venv, kind: Optional[str] = None):
        self.venv = venv.unwrapped if hasattr(venv, "unwrapped") else venv
        self.kind = kind
        self._servos: list = [None] * self.venv.num_envs

    def __call__(self, obs: Any, info: Dict[str, Any]) -> np.ndarray:
        n = self.venv.num_envs
        u = np.zeros((n, 2))
        for i in range(n):
            if self._servos[i] is None or info["frame"][i] == 0:
                sc = self.venv.scenario(i)
                if self.kind is not None:
                    sc = sc.copy().set("controller.kind", self.kind)
                self._servos[i] = Servo(sc)
            y = info["y"][i]
            y = None if np.isnan(y[0]) else [float(y[0]), float(y[1])]
            u[i] = self._servos[i].step(float(info["t"][i]), y).u
        return self.venv.action_for(u)
