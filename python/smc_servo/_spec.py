"""What the single and the vector environment share: arguments checked once, the episode drawn
from a generator, the spaces, the observation's scaling and the reward. One definition, so that
sub-env i of the vector environment and a single environment seeded alike give the same episode.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Mapping, Optional, Tuple, Union

import numpy as np
from gymnasium import spaces

from . import Scenario, _scenario
from . import _check_int as check_int

#: Normalised centroid observations lie in ±OBS_BOUND (half frame widths from the centre);
#: beyond that they are clipped (a reference that far out of the view carries no information).
OBS_BOUND = 4.0

#: Track status codes of the vector environment's ``info["status"]``.
STATUS_NAMES = ("acquired", "ok", "lost", "dropped", "ideal")

OPTION_KEYS = ("psi", "noise_seed")


class EnvSpec:
    """The checked arguments of an environment and what follows from them."""

    def __init__(
        self,
        scenario: Union[Scenario, str],
        measurement: str,
        obs: str,
        reward: str,
        psi_range: Optional[Tuple[float, float]],
        normalize: bool,
        leave_penalty: Union[str, float],
    ):
        if obs not in ("centroid", "image", "window"):
            raise ValueError(f"obs: expected 'centroid', 'image' or 'window', got {obs!r}")
        if reward not in ("error", "true"):
            raise ValueError(f"reward: expected 'error' or 'true', got {reward!r}")
        if measurement not in ("rendered", "ideal"):
            raise ValueError(f"measurement: expected 'rendered' or 'ideal', got {measurement!r}")
        if obs != "centroid" and measurement != "rendered":
            raise ValueError(f"obs={obs!r} needs measurement='rendered' (ideal measurement has no images)")
        if not isinstance(normalize, (bool, np.bool_)):
            raise ValueError(f"normalize: expected True or False, got {normalize!r}")
        if psi_range is not None:
            try:
                lo, hi = (float(psi_range[0]), float(psi_range[1]))
            except (TypeError, ValueError, IndexError):
                raise ValueError(f"psi_range: expected (low, high) or None, got {psi_range!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"psi_range: expected finite (low, high) with low ≤ high, got {psi_range!r}")
            psi_range = (lo, hi)
        if isinstance(leave_penalty, str):
            if leave_penalty != "worst":
                raise ValueError(f"leave_penalty: expected 'worst' or a number ≥ 0, got {leave_penalty!r}")
        elif isinstance(leave_penalty, numbers.Real) and not isinstance(leave_penalty, bool):
            if not (math.isfinite(float(leave_penalty)) and float(leave_penalty) >= 0):
                raise ValueError(f"leave_penalty: expected 'worst' or a finite number ≥ 0, got {leave_penalty!r}")
            leave_penalty = float(leave_penalty)
        else:
            raise ValueError(f"leave_penalty: expected 'worst' or a number ≥ 0, got {leave_penalty!r}")
        self.base = _scenario(scenario).copy()
        if self.base._inner.plant != "visual-servo":
            raise ValueError(f"the environment needs the visual servo plant, not {self.base._inner.plant}")
        self.measurement, self.obs_mode, self.reward_mode = measurement, obs, reward
        self.psi_range, self.normalize, self.leave_penalty = psi_range, bool(normalize), leave_penalty
        self.frame_size = self.base.frame_size
        w, h = self.frame_size
        self.window = self.base._inner.window
        self.frames = self.base._inner.frames
        self.v_max = self.base.max_speed
        self.centre = np.array([w / 2.0, h / 2.0])
        self.scale = max(w, h) / 2.0
        #: The largest error a step is charged, px: the frame's diagonal.
        self.max_error = math.hypot(w, h)
        #: What a step costs at most (the reward's unit).
        self.max_cost = 1.0 if self.normalize else self.max_error

    # -- spaces ----------------------------------------------------------------------------

    def action_space(self) -> spaces.Box:
        if self.normalize:
            return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        return spaces.Box(-self.v_max, self.v_max, shape=(2,), dtype=np.float64)

    def observation_space(self) -> spaces.Box:
        w, h = self.frame_size
        if self.obs_mode == "centroid":
            if self.normalize:
                return spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(4,), dtype=np.float32)
            return spaces.Box(-1e5, 1e5, shape=(4,), dtype=np.float64)
        if self.obs_mode == "image":
            return spaces.Box(0, 255, shape=(h, w, 4), dtype=np.uint8)
        return spaces.Box(0, 255, shape=(self.window, self.window, 4), dtype=np.uint8)

    # -- the episode -----------------------------------------------------------------------

    def draw(self, rng: np.random.Generator, options: Optional[Mapping[str, Any]]) -> Tuple[Scenario, int, float]:
        """The episode's scenario from the generator: the noise seed first, then ψ (uniform in
        ``psi_range``), unless ``options`` fix them. Returns (scenario, noise seed, ψ)."""
        opts = check_options(options)
        noise_seed = int(rng.integers(0, 2**31 - 1))
        if "noise_seed" in opts:
            noise_seed = check_int("options['noise_seed']", opts["noise_seed"], 0, 2**63 - 1)
        psi = opts.get("psi")
        if psi is not None:
            try:
                psi = float(psi)
            except (TypeError, ValueError):
                raise ValueError(f"options['psi']: expected a number (rad), got {psi!r}") from None
            if not math.isfinite(psi):
                raise ValueError(f"options['psi']: expected a finite angle (rad), got {psi!r}")
        elif self.psi_range is not None:
            psi = float(rng.uniform(*self.psi_range))
        sc = self.base.copy().set("seed", noise_seed)
        if psi is not None:
            sc.set("camera.psi.initial", psi).set("camera.psi.events", [])
        else:
            psi = float("nan")  # the scenario's own ψ and events
        if self.obs_mode == "window":
            sc.set("tracker.path", "cpu")  # the window's pixels are read back on this path
        return sc, noise_seed, psi

    # -- observations, actions, rewards (arrays: one row per env) ---------------------------

    def centroid(self, y: np.ndarray, ym: np.ndarray) -> np.ndarray:
        """[y, y_m] as observed: px, or scaled about the frame's centre by half its width."""
        o = np.concatenate([y, ym], axis=-1)
        if not self.normalize:
            return o.astype(np.float64)
        c = np.concatenate([self.centre, self.centre])
        return np.clip((o - c) / self.scale, -OBS_BOUND, OBS_BOUND).astype(np.float32)

    def command(self, action: Any, shape: Tuple[int, ...]) -> np.ndarray:
        """The velocity command u (mm/s) of an action of exactly ``shape``, clipped to the
        action space (out-of-bounds actions are clipped, as SB3 clips its policies')."""
        a = np.asarray(action)
        if a.shape != shape or a.dtype.kind not in "fiu":
            raise ValueError(f"action: expected a {shape} array of numbers, got {_describe(action)}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected finite values, got {a.tolist()}")
        if self.normalize:
            return np.clip(a, -1.0, 1.0) * self.v_max
        return np.clip(a, -self.v_max, self.v_max)

    def velocity_action(self, u: np.ndarray) -> np.ndarray:
        """The action that commands u (mm/s) (what a policy written in mm/s returns)."""
        u = np.asarray(u, dtype=np.float64)
        if self.normalize:
            return (u / self.v_max).astype(np.float32)
        return u

    def cost(self, y: np.ndarray, ym: np.ndarray) -> np.ndarray:
        """Per step: |y − y_m| clipped at the frame's diagonal (px), or that over the diagonal."""
        e = np.minimum(np.linalg.norm(y - ym, axis=-1), self.max_error)
        return e / self.max_error if self.normalize else e

    def penalty(self, frame: np.ndarray) -> np.ndarray:
        """What leaving the view at sample ``frame`` costs: by default the worst return the
        remaining steps could have had (so leaving never pays), else the fixed amount."""
        if self.leave_penalty == "worst":
            return (self.frames - np.asarray(frame, dtype=np.float64)) * self.max_cost
        return np.full(np.shape(frame), float(self.leave_penalty))

    def outside(self, true_y: np.ndarray) -> np.ndarray:
        w, h = self.frame_size
        x, y = true_y[..., 0], true_y[..., 1]
        return ~((0.0 <= x) & (x < w) & (0.0 <= y) & (y < h))


def check_options(options: Any) -> Mapping[str, Any]:
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options: expected a dict (keys {', '.join(OPTION_KEYS)}) or None, got {options!r}")
    unknown = [k for k in options if k not in OPTION_KEYS]
    if unknown:
        raise ValueError(f"options: unknown key {unknown[0]!r} (expected {', '.join(OPTION_KEYS)})")
    return options


def _describe(a: Any) -> str:
    try:
        arr = np.asarray(a)
        return f"shape {arr.shape} {arr.dtype}"
    except Exception:  # noqa: BLE001 - only for the message
        return repr(a)
