"""``smc_servo/VisualServo-v0``: the paper's visual servoing loop as a Gymnasium environment.

Each step is one camera frame (1/30 s in the paper): the agent's action is the Cartesian
velocity command u of the arm's wrist, which acts after the scenario's latency (35 ms in the
paper) for one period; the next frame is rendered through the camera (rotated by ψ about its
optical axis, unknown to the agent) and tracked.

- **normalize** (default True): actions ``Box(-1, 1, (2,), float32)`` in units of
  ``action_scale`` mm/s (default 100: the size of what the task needs — the paper's SMC commands
  about 50 mm/s — so SB3's initial exploration is of the task's size; ``"max"``: the wrist's top
  speed, 1100 mm/s for the paper's arm); observations float32; rewards in
  frame diagonals. ``normalize=False``: mm/s actions ``Box(-v, v, float64)`` (v the top speed),
  px observations, px rewards. Actions outside the box are clipped to it; an action that is not
  exactly shape (2,) raises ValueError.
- **observation** (``obs=``): ``"state"`` — a Markov observation of the sample, 11 entries
  (:data:`smc_servo._spec.STATE_NAMES`): the error e = y − y_m (in 10 px), the reference's velocity
  ẏ_m and the disc's measured image velocity ẏ (in 30 px/s; ẏ is 0 unless this sample and the
  one before were measured), the last two actions (with the paper's latency ≥ one period the
  motion measured now answers the command of two samples ago — what makes ψ identifiable), and
  1 if this sample was lost; clipped to ±10 (``normalize=False``: px, px/s, mm/s).
  ``"centroid"`` (default) ``[y1, y2, ym1, ym2]`` — the measured disc
  centroid (the last one while the target is lost) and the reference y_m, scaled about the
  frame's centre by half its width and clipped to ±4; ``"image"`` the
  camera's frame ``(480, 640, 4)`` uint8 RGBA; ``"window"`` the tracker's ``N×N`` window
  (100 px; the camera's pixels there, noise included) — where the tracker looked in this
  frame, or, on a frame searched whole (the first, after a loss), the window's size around the
  centroid found.
- **reward** (``reward=``): −|y − y_m| with the measured y (``"error"``, the default: what a real
  system knows) or the analytic centroid (``"true"``), clipped at the frame's diagonal D (800 px)
  and, normalised, divided by it: a step costs at most 1 (D px). **Leaving the view** terminates
  the episode and costs ``leave_penalty``: ``"bounded"`` (default) 100 × the largest step cost
  (the worst discounted return for γ = 0.99: leaving at once scores below standing still, and
  no single step dominates the value targets); ``"worst"`` the worst return the remaining
  steps could have had (remaining steps × the largest cost, up to 1 200 step costs at once); a
  number: that fixed amount; 0: nothing (which a learner exploits).
- **terminated** when the disc's true centroid leaves the frame; **truncated** at the
  scenario's duration (a step after either raises: reset first).
- **reset(seed=...)**: Gymnasium's convention — the environment's generator is seeded at the
  first ``reset(seed=s)`` and advanced by later unseeded resets, so every episode draws fresh
  noise and ψ. Each episode draws its noise seed, then ψ uniformly from ``psi_range`` (default
  (−π, π): the uncalibrated setting; ``None`` keeps the scenario's ψ and its events).
  ``info["seed"]`` is the episode's noise seed, the command line's ``seed``: the episode is
  ``smc-servo run --set seed=<info seed> --set camera.psi.initial=<info psi> --set
  camera.psi.events=[]`` driven by the agent. ``options`` (task variety, a curriculum):
  ``{"psi": ψ}`` fixes the angle, ``{"psi_range": (lo, hi)}`` draws it there this episode,
  ``{"noise_seed": n}`` the noise seed (``n`` = the scenario's own seed reproduces the command
  line's run of it), ``{"duration": s}`` the episode's length, ``{"radius": px}`` the
  reference circle's radius, ``{"phase": rad}`` its direction from where the disc starts (the
  circle turned about y(0)), ``{"theta0": (θ1, θ2)}`` the arm's first pose (rad: where the disc
  starts in the image). ``psi_range`` is also an attribute, settable between episodes (a
  curriculum widening it as training goes).
- ``info``: ``t``, ``frame``, ``y`` (measured, None when lost), ``status``, ``true_y``,
  ``theta``, ``psi``, ``seed``, ``window_origin`` (``obs="window"``: the window's top-left
  pixel), and the episode so far: ``switches``, ``true_rms``, ``residual_rms`` (over the last
  10 s), ``lost_frames``; at the episode's end (terminated or truncated) ``is_success``: the
  true RMS below 5 px and the disc never out of view (what SB3's ``Monitor`` and
  ``EvalCallback`` report).
- Registered with ``max_episode_steps=1201`` (the paper's 40 s at 30 fps; the episode also
  ends at its scenario's duration).

``measurement="ideal"`` needs no GPU (the exact output plus the scenario's noise) and has no
render mode: ``render_mode="rgb_array"`` with it raises ``TypeError`` (what SB3's
``make_vec_env`` expects of an environment without that mode, retrying without it). The paper's controller is a policy: :class:`smc_servo.policies.SmcMonitor`. Many
episodes in lock step: :mod:`smc_servo.vector`.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Tuple, Union

import gymnasium as gym
import numpy as np

from . import Scenario, _before_gl, _native
from ._spec import EnvSpec, PsiRangeKnob, StateFeatures, check_int, check_options

ENV_ID = "smc_servo/VisualServo-v0"


def register() -> None:
    """Register ``smc_servo/VisualServo-v0`` with Gymnasium (done on ``import smc_servo``): the
    environment, and for ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``
    the package's vector environment (:class:`smc_servo.vector.VisualServoVectorEnv`)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="smc_servo.env:VisualServoEnv",
            vector_entry_point="smc_servo.vector:VisualServoVectorEnv",
            max_episode_steps=1201,
        )


class VisualServoEnv(PsiRangeKnob, gym.Env):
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
        normalize: bool = True,
        leave_penalty: Union[str, float] = "bounded",
        action_scale: Union[str, float] = 100.0,
    ):
        self._cfg = EnvSpec(scenario, measurement, obs, reward, psi_range, normalize, leave_penalty, action_scale)
        # Ideal measurement renders nothing: it declares no render mode.
        self.metadata = {"render_modes": ["rgb_array"] if measurement == "rendered" else [], "render_fps": 30}
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        if render_mode == "rgb_array" and measurement != "rendered":
            # (A TypeError, as for a render mode an environment does not take: SB3's
            # make_vec_env then makes it without one.)
            raise TypeError("render_mode='rgb_array' needs measurement='rendered' (ideal measurement renders nothing)")
        sp = self._cfg
        self.base = sp.base
        self.measurement, self.obs_mode, self.reward_mode = measurement, obs, reward
        self.psi_range, self.render_mode = sp.psi_range, render_mode
        self.scenario = self.base
        self.window = sp.window
        self.action_space = sp.action_space()
        self.observation_space = sp.observation_space()
        if measurement == "rendered":
            _before_gl(backend)
        self._loop = _native.Loop(backend)
        self._state: Optional[Dict[str, Any]] = None
        self._over: Optional[str] = None
        self._last_y = np.zeros(2)
        self._switch = None
        self._seed = self.base.seed
        self._frame_image: Optional[np.ndarray] = None
        self._window = np.zeros((self.window, self.window, 4), dtype=np.uint8)
        self._features = StateFeatures(self._cfg, 1)

    # -- helpers -----------------------------------------------------------------------

    def _observe(self, s: Dict[str, Any], acted: Optional[np.ndarray] = None, first: bool = False) -> np.ndarray:
        if s["y"] is not None:
            self._last_y = np.asarray(s["y"], dtype=np.float64)
        if "image" in s:
            self._frame_image = s["image"]
        if "window" in s:
            self._window = s["window"]
        if self.obs_mode == "state":
            y = np.full((1, 2), np.nan) if s["y"] is None else np.asarray(s["y"], dtype=np.float64)[None]
            ym = np.asarray(s["ym"], dtype=np.float64)[None]
            one = np.ones(1, dtype=bool)
            if first:
                self._features.start(one, ym, y)
            return self._features.observe(one, self._last_y[None], y, ym, None if acted is None else acted[None])[0]
        if self.obs_mode == "centroid":
            return self._cfg.centroid(self._last_y, np.asarray(s["ym"], dtype=np.float64))
        if self.obs_mode == "image":
            return self._frame_image
        # The tracking window (the last one while frames are dropped).
        return self._window

    def _info(self, s: Dict[str, Any]) -> Dict[str, Any]:
        keys = ("t", "frame", "y", "status", "true_y", "theta", "psi", "switches", "true_rms", "residual_rms", "lost_frames")
        info = {k: s[k] for k in keys}
        info["seed"] = self._seed
        if "window_origin" in s:
            info["window_origin"] = s["window_origin"]
        return info

    def _reward(self, s: Dict[str, Any]) -> float:
        ym = np.asarray(s["ym"])
        y = np.asarray(s["true_y"]) if self.reward_mode == "true" else self._last_y
        return -float(self._cfg.cost(y, ym))

    # -- the Gymnasium API -------------------------------------------------------------

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Start an episode: its noise seed and then ψ drawn from the environment's generator
        (seeded by ``seed``, else advanced from the last episode). ``options``: ``{"psi": ψ}``
        fixes the angle, ``{"noise_seed": n}`` the noise seed."""
        if seed is not None:
            seed = check_int("seed", seed, 0)
        check_options(options)
        super().reset(seed=seed)
        sc, self._seed, _ = self._cfg.draw(self.np_random, options)
        self.scenario = sc
        frames = self.obs_mode == "image" or self.render_mode == "rgb_array"
        windows = self.obs_mode == "window"
        self._last_y = np.zeros(2)
        self._switch = None
        self._over = None
        self._window = np.zeros((self.window, self.window, 4), dtype=np.uint8)
        s = self._loop.reset(sc._inner, self.measurement == "rendered", frames, windows)
        if s["y"] is None:
            self._last_y = np.asarray(s["true_y"], dtype=np.float64)
        self._state = s
        self._obs = self._observe(s, first=True)
        return self._obs, self._info(s)

    def step(self, action):
        if self._state is None:
            raise RuntimeError(self._over or "step before reset: call reset() first")
        a = self._cfg.clipped(self._cfg.check_action(action, (2,)))
        u = a * self._cfg.action_scale if self._cfg.normalize else a
        switch, self._switch = self._switch, None
        s = self._loop.step([float(u[0]), float(u[1])], switch)
        if s["done"]:
            # The last sample's command was the run's last: the episode ends at its duration
            # (the native loop's last observation again, with the episode's final figures; the
            # window's origin stays the last step's).
            prev = {**self._state, **s}
            self._state = None
            self._over = "the episode was truncated at its duration: call reset() first"
            info = self._info(prev)
            info["is_success"] = bool(self._cfg.success(prev["true_rms"], False))
            return self._obs, self._reward(prev), False, True, info
        self._state = s
        self._obs = self._observe(s, acted=a)  # (the reward's measured y is this sample's)
        terminated = bool(self._cfg.outside(np.asarray(s["true_y"])))
        reward = self._reward(s)
        info = self._info(s)
        if terminated:
            reward -= float(self._cfg.penalty(s["frame"]))
            self._state = None
            self._over = "the episode terminated (the disc left the view): call reset() first"
            info["is_success"] = False
        return self._obs, reward, terminated, False, info

    def render(self):
        """The last camera frame (``render_mode="rgb_array"``): (480, 640, 3) uint8 RGB, as
        Gymnasium's convention asks (``obs="image"`` keeps the camera's RGBA)."""
        if self.render_mode == "rgb_array" and self._frame_image is not None:
            return np.ascontiguousarray(self._frame_image[..., :3])
        return None

    def action_for(self, u) -> np.ndarray:
        """The action that commands the wrist velocity u (mm/s): what a policy written in
        mm/s (such as :class:`smc_servo.policies.SmcMonitor`) returns."""
        return self._cfg.velocity_action(u)

    def record_switch(self, switch: Tuple[float, int, int, int]) -> None:
        """A switch (t, k, from, to) of the agent's monitoring function at the current sample,
        recorded with the next step (the paper's camera schedule follows the switches)."""
        self._switch = switch

    def close(self) -> None:
        self._loop.close()
        super().close()
