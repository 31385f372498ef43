"""``smc_servo/VisualServo-v0``: the paper's visual servoing loop as a Gymnasium environment.

Each step is one camera frame (1/30 s in the paper): the agent's action is the Cartesian
velocity command u (mm/s) of the arm's wrist, which acts after the scenario's latency (35 ms in
the paper) for one period; the next frame is rendered through the camera (rotated by ψ about
its optical axis, unknown to the agent) and tracked.

- **action**: ``Box(-v, v, (2,), float64)``, v = the arm's joint-speed limit × its reach (the
  fastest the wrist can move; faster commands are cut by the arm's joint-speed limit).
- **observation** (``obs=``): ``"centroid"`` (default) ``[y1, y2, ym1, ym2]`` — the measured disc
  centroid (the last one while the target is lost) and the reference y_m, px; ``"image"`` the
  camera's frame ``(480, 640, 4)`` uint8 RGBA; ``"window"`` the tracker's ``N×N`` window
  (100 px; the camera's pixels there, noise included) — where the tracker looked in this
  frame, or, on a frame searched whole (the first, after a loss), the window's size around the
  centroid found.
- **reward** (``reward=``): ``"error"`` (default) −|y − y_m| with the measured y (what a real
  system knows), or ``"true"`` −|y_true − y_m| with the analytic centroid.
- **terminated** when the disc's true centroid leaves the frame; **truncated** at the
  scenario's duration.
- **reset(seed=...)**: ψ drawn uniformly from ``psi_range`` (default (−π, π): the uncalibrated
  setting; ``None`` keeps the scenario's ψ and its events) and the noise seed from the seed, so
  an episode is deterministic for a seed.
- ``info``: ``t``, ``frame``, ``y`` (measured, None when lost), ``status``, ``true_y``,
  ``theta``, ``psi``, ``seed`` (the episode's noise seed), ``window_origin`` (``obs="window"``:
  the window's top-left pixel), and the episode so far: ``switches``, ``true_rms``, ``residual_rms``
  (over the last 10 s), ``lost_frames``.

The paper's controller is a policy: :class:`smc_servo.policies.SmcMonitor`.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import Scenario, _native, _scenario

ENV_ID = "smc_servo/VisualServo-v0"


def register() -> None:
    """Register ``smc_servo/VisualServo-v0`` with Gymnasium (done on ``import smc_servo``)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="smc_servo.env:VisualServoEnv")


class VisualServoEnv(gym.Env):
    """The rendered (or ideal) visual servo loop; see the module's documentation."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        scenario: Union[Scenario, str] = "paper",
        measurement: str = "rendered",
        obs: str = "centroid",
        reward: str = "error",
        psi_range: Optional[Tuple[float, float]] = (-math.pi, math.pi),
        backend: str = "auto",
        render_mode: Optional[str] = None,
    ):
        if obs not in ("centroid", "image", "window"):
            raise ValueError(f"obs: expected 'centroid', 'image' or 'window', got {obs!r}")
        if reward not in ("error", "true"):
            raise ValueError(f"reward: expected 'error' or 'true', got {reward!r}")
        if measurement not in ("rendered", "ideal"):
            raise ValueError(f"measurement: expected 'rendered' or 'ideal', got {measurement!r}")
        if obs != "centroid" and measurement != "rendered":
            raise ValueError(f"obs={obs!r} needs measurement='rendered' (ideal measurement has no images)")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        if render_mode == "rgb_array" and measurement != "rendered":
            raise ValueError("render_mode='rgb_array' needs measurement='rendered'")
        if psi_range is not None:
            lo, hi = (float(psi_range[0]), float(psi_range[1]))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"psi_range: expected finite (low, high) with low ≤ high, got {psi_range!r}")
            psi_range = (lo, hi)
        self.base = _scenario(scenario).copy()
        if self.base._inner.plant != "visual-servo":
            raise ValueError(f"the environment needs the visual servo plant, not {self.base._inner.plant}")
        self.measurement, self.obs_mode, self.reward_mode = measurement, obs, reward
        self.psi_range, self.render_mode = psi_range, render_mode
        self.scenario = self.base
        w, h = self.base.frame_size
        self.window = self.base._inner.window
        v = self.base.max_speed
        self.action_space = spaces.Box(-v, v, shape=(2,), dtype=np.float64)
        if obs == "centroid":
            self.observation_space = spaces.Box(-1e5, 1e5, shape=(4,), dtype=np.float64)
        elif obs == "image":
            self.observation_space = spaces.Box(0, 255, shape=(h, w, 4), dtype=np.uint8)
        else:
            self.observation_space = spaces.Box(0, 255, shape=(self.window, self.window, 4), dtype=np.uint8)
        self._loop = _native.Loop(backend)
        self._state: Optional[Dict[str, Any]] = None
        self._last_y = np.zeros(2)
        self._switch = None
        self._frame_image: Optional[np.ndarray] = None
        self._window = np.zeros((self.window, self.window, 4), dtype=np.uint8)

    # -- helpers -----------------------------------------------------------------------

    def _observe(self, s: Dict[str, Any]) -> np.ndarray:
        if s["y"] is not None:
            self._last_y = np.asarray(s["y"], dtype=np.float64)
        if "image" in s:
            self._frame_image = s["image"]
        if "window" in s:
            self._window = s["window"]
        if self.obs_mode == "centroid":
            return np.concatenate([self._last_y, np.asarray(s["ym"], dtype=np.float64)])
        if self.obs_mode == "image":
            return self._frame_image
        # The tracking window (the last one while frames are dropped).
        return self._window

    def _info(self, s: Dict[str, Any]) -> Dict[str, Any]:
        keys = ("t", "frame", "y", "status", "true_y", "theta", "psi", "switches", "true_rms", "residual_rms", "lost_frames")
        info = {k: s[k] for k in keys}
        info["seed"] = self.scenario.seed
        if "window_origin" in s:
            info["window_origin"] = s["window_origin"]
        return info

    def _reward(self, s: Dict[str, Any]) -> float:
        ym = np.asarray(s["ym"])
        y = np.asarray(s["true_y"]) if self.reward_mode == "true" else self._last_y
        return -float(np.linalg.norm(y - ym))

    # -- the Gymnasium API -------------------------------------------------------------

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Start an episode: ψ drawn from ``psi_range`` with the environment's generator, the
        noise seed from it too (``seed`` makes both deterministic). ``options``:
        ``{"psi": ψ}`` to fix the angle for this episode."""
        super().reset(seed=seed)
        sc = self.base.copy()
        sc.set("seed", int(self.np_random.integers(0, 2**31 - 1)) if seed is not None else self.base.seed)
        psi = (options or {}).get("psi")
        if psi is None and self.psi_range is not None:
            psi = float(self.np_random.uniform(*self.psi_range))
        if psi is not None:
            sc.set("camera.psi.initial", float(psi)).set("camera.psi.events", [])
        self.scenario = sc
        frames = self.obs_mode == "image" or self.render_mode == "rgb_array"
        windows = self.obs_mode == "window"
        if windows:
            sc.set("tracker.path", "cpu")  # the window's pixels are read back on this path
        self._last_y = np.zeros(2)
        self._switch = None
        self._window = np.zeros((self.window, self.window, 4), dtype=np.uint8)
        s = self._loop.reset(sc._inner, self.measurement == "rendered", frames, windows)
        if s["y"] is None:
            self._last_y = np.asarray(s["true_y"], dtype=np.float64)
        self._state = s
        return self._observe(s), self._info(s)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("step before reset")
        u = np.asarray(action, dtype=np.float64).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"action: expected 2 finite values (mm/s), got {action!r}")
        switch, self._switch = self._switch, None
        s = self._loop.step([float(u[0]), float(u[1])], switch)
        if s["done"]:
            # The last sample's command was the run's last: the episode ends at its duration.
            prev = dict(self._state)
            for k in ("switches", "true_rms", "residual_rms", "lost_frames"):
                prev[k] = s[k]
            self._state = None
            return self._observe(prev), self._reward(prev), False, True, self._info(prev)
        self._state = s
        w, h = self.scenario.frame_size
        ty = s["true_y"]
        terminated = not (0.0 <= ty[0] < w and 0.0 <= ty[1] < h)
        return self._observe(s), self._reward(s), terminated, False, self._info(s)

    def render(self):
        """The last camera frame (``render_mode="rgb_array"``), RGBA."""
        if self.render_mode == "rgb_array":
            return self._frame_image
        return None

    def record_switch(self, switch: Tuple[float, int, int, int]) -> None:
        """A switch (t, k, from, to) of the agent's monitoring function at the current sample,
        recorded with the next step (the paper's camera schedule follows the switches)."""
        self._switch = switch

    def close(self) -> None:
        self._loop.close()
        super().close()
