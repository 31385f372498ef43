"""What the single and the vector environment share: arguments checked once, the episode drawn
from a generator, the spaces, the observation's scaling and the reward. One definition, so that
sub-env i of the vector environment and a single environment seeded alike give the same episode.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Dict, Mapping, Optional, Tuple, Union

import numpy as np
from gymnasium import spaces

from . import Scenario, _native, _scenario
from . import _check_int as check_int

#: Normalised centroid observations lie in ±OBS_BOUND (half frame widths from the centre);
#: beyond that they are clipped (a reference that far out of the view carries no information).
OBS_BOUND = 4.0

#: Track status codes of the vector environment's ``info["status"]`` (the library's names, in
#: the order of their codes).
STATUS_NAMES = tuple(_native.STATUS_NAMES)

OPTION_KEYS = ("psi", "noise_seed", "psi_range", "duration", "radius", "phase", "theta0")

#: What one action unit commands by default (``normalize=True``), mm/s: the controllers that
#: succeed command 10–110 mm/s (the paper's SMC: 50 mm/s median, 75–105 at the 99th
#: percentile, transients to 190), the reference moves at about 35 mm/s; SB3's initial
#: exploration (σ = 1 unit) is then of the task's size, not 30× it (at the arm's top speed,
#: 1 100 mm/s, PPO did not learn).
DEFAULT_ACTION_SCALE = 100.0

#: The default leave penalty's horizon: leaving costs the largest step cost this many times
#: (max cost / (1 − γ) for γ = 0.99), bounded whatever the episode's length.
BOUNDED_HORIZON = 100.0

#: An episode is a success when its true-error RMS over the last 10 s is below this (px) and it
#: ran to its end (``info["is_success"]``), as a sweep counts success.
SUCCESS_PX = 5.0

#: ``obs="state"``: px per unit of the error, px/s per unit of the velocities.
STATE_ERROR_PX = 10.0
STATE_SPEED_PX_S = 30.0
#: ``obs="state"`` entries lie in ±STATE_BOUND (clipped).
STATE_BOUND = 10.0
#: The names of ``obs="state"``'s entries, in order.
STATE_NAMES = ("e1", "e2", "ym_dot1", "ym_dot2", "y_dot1", "y_dot2", "a1_prev1", "a1_prev2", "a2_prev1", "a2_prev2", "lost")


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
        action_scale: Union[str, float] = DEFAULT_ACTION_SCALE,
        max_episode_steps: Optional[int] = None,
    ):
        if obs not in ("centroid", "state", "image", "window"):
            raise ValueError(f"obs: expected 'centroid', 'state', 'image' or 'window', got {obs!r}")
        if reward not in ("error", "true"):
            raise ValueError(f"reward: expected 'error' or 'true', got {reward!r}")
        if measurement not in ("rendered", "ideal"):
            raise ValueError(f"measurement: expected 'rendered' or 'ideal', got {measurement!r}")
        if obs in ("image", "window") and measurement != "rendered":
            raise ValueError(f"obs={obs!r} needs measurement='rendered' (ideal measurement has no images)")
        if not isinstance(normalize, (bool, np.bool_)):
            raise ValueError(f"normalize: expected True or False, got {normalize!r}")
        if psi_range is not None:
            psi_range = check_range("psi_range", psi_range)
        if isinstance(leave_penalty, str):
            if leave_penalty not in ("bounded", "worst"):
                raise ValueError(f"leave_penalty: expected 'bounded', 'worst' or a number ≥ 0, got {leave_penalty!r}")
        elif isinstance(leave_penalty, numbers.Real) and not isinstance(leave_penalty, bool):
            if not (math.isfinite(float(leave_penalty)) and float(leave_penalty) >= 0):
                raise ValueError(f"leave_penalty: expected 'bounded', 'worst' or a finite number ≥ 0, got {leave_penalty!r}")
            leave_penalty = float(leave_penalty)
        else:
            raise ValueError(f"leave_penalty: expected 'bounded', 'worst' or a number ≥ 0, got {leave_penalty!r}")
        if max_episode_steps is not None:
            max_episode_steps = check_int("max_episode_steps", max_episode_steps, 1)
        self.base = _scenario(scenario).copy()
        if self.base._inner.plant != "visual-servo":
            raise ValueError(f"the environment needs the visual servo plant, not {self.base._inner.plant}")
        self.measurement, self.obs_mode, self.reward_mode = measurement, obs, reward
        self.psi_range, self.normalize, self.leave_penalty = psi_range, bool(normalize), leave_penalty
        self.frame_size = self.base.frame_size
        w, h = self.frame_size
        self.window = self.base._inner.window
        self.frames = self.base._inner.frames
        self.max_episode_steps = max_episode_steps
        self.period = 1.0 / self.base.fps
        self.v_max = self.base.max_speed
        if isinstance(action_scale, str):
            if action_scale != "max":
                raise ValueError(f"action_scale: expected a speed in mm/s > 0 or 'max', got {action_scale!r}")
            action_scale = self.v_max
        elif isinstance(action_scale, numbers.Real) and not isinstance(action_scale, bool):
            action_scale = float(action_scale)
            if not (math.isfinite(action_scale) and action_scale > 0):
                raise ValueError(f"action_scale: expected a speed in mm/s > 0 or 'max', got {action_scale!r}")
        else:
            raise ValueError(f"action_scale: expected a speed in mm/s > 0 or 'max', got {action_scale!r}")
        #: mm/s per action unit (``normalize=True``), never beyond the arm's top speed.
        self.action_scale = min(action_scale, self.v_max)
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
        if self.obs_mode == "state":
            n = len(STATE_NAMES)
            if self.normalize:
                return spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(n,), dtype=np.float32)
            return spaces.Box(-1e6, 1e6, shape=(n,), dtype=np.float64)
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
        psi_range = self.psi_range
        if "psi_range" in opts:
            psi_range = check_range("options['psi_range']", opts["psi_range"])
        if psi is not None:
            try:
                psi = float(psi)
            except (TypeError, ValueError):
                raise ValueError(f"options['psi']: expected a number (rad), got {psi!r}") from None
            if not math.isfinite(psi):
                raise ValueError(f"options['psi']: expected a finite angle (rad), got {psi!r}")
        elif psi_range is not None:
            psi = float(rng.uniform(*psi_range))
        # Task variety: the episode's length, the reference circle's radius and phase (its
        # direction from where the disc starts), the arm's first pose (where the disc starts).
        settings: Dict[str, Any] = {"seed": noise_seed}
        if "duration" in opts:
            settings["duration"] = check_positive("options['duration']", opts["duration"])
        if "radius" in opts:
            settings["radius"] = check_positive("options['radius']", opts["radius"])
        if "phase" in opts:
            settings["phase"] = check_finite("options['phase']", opts["phase"])
        if "theta0" in opts:
            t0 = check_range("options['theta0']", opts["theta0"], ordered=False)
            settings["theta0"] = (t0[0], t0[1])
        if psi is not None:
            settings["psi"] = psi
        else:
            psi = float("nan")  # the scenario's own ψ and events
        if self.obs_mode == "window":
            settings["tracker"] = "cpu"  # the window's pixels are read back on this path
        sc = self.base.with_episode(**settings)
        return sc, noise_seed, psi

    # -- observations, actions, rewards (arrays: one row per env) ---------------------------

    def centroid(self, y: np.ndarray, ym: np.ndarray) -> np.ndarray:
        """[y, y_m] as observed: px, or scaled about the frame's centre by half its width."""
        o = np.concatenate([y, ym], axis=-1)
        if not self.normalize:
            return o.astype(np.float64)
        c = np.concatenate([self.centre, self.centre])
        return np.clip((o - c) / self.scale, -OBS_BOUND, OBS_BOUND).astype(np.float32)

    def check_action(self, action: Any, shape: Tuple[int, ...]) -> np.ndarray:
        """An action of exactly ``shape``, finite, as float64 (not yet clipped)."""
        a = np.asarray(action)
        if a.shape != shape or a.dtype.kind not in "fiu":
            raise ValueError(f"action: expected a {shape} array of numbers, got {_describe(action)}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected finite values, got {a.tolist()}")
        return a

    def clipped(self, a: np.ndarray) -> np.ndarray:
        """A checked action clipped to the action space (as SB3 clips its policies')."""
        return np.clip(a, -1.0, 1.0) if self.normalize else np.clip(a, -self.v_max, self.v_max)

    def command(self, action: Any, shape: Tuple[int, ...]) -> np.ndarray:
        """The velocity command u (mm/s) of an action of exactly ``shape``, clipped to the
        action space: ``action_scale`` mm/s per unit (``normalize=True``), else mm/s."""
        a = self.clipped(self.check_action(action, shape))
        return a * self.action_scale if self.normalize else a

    def velocity_action(self, u: np.ndarray) -> np.ndarray:
        """The action that commands u (mm/s) (what a policy written in mm/s returns; beyond
        ``action_scale`` it is clipped when stepped)."""
        u = np.asarray(u, dtype=np.float64)
        if self.normalize:
            return (u / self.action_scale).astype(np.float32)
        return u

    def cost(self, y: np.ndarray, ym: np.ndarray) -> np.ndarray:
        """Per step: |y − y_m| clipped at the frame's diagonal (px), or that over the diagonal."""
        e = np.minimum(np.linalg.norm(y - ym, axis=-1), self.max_error)
        return e / self.max_error if self.normalize else e

    def penalty(self, frame: np.ndarray) -> np.ndarray:
        """What leaving the view at sample ``frame`` costs: by default (``"bounded"``) the
        largest step cost × 100 (what a γ = 0.99 learner would discount the worst return to);
        ``"worst"``: the worst return the remaining steps could have had (leaving never pays,
        but one step can cost 1 200 times a step's most); a number: that fixed amount."""
        if self.leave_penalty == "bounded":
            return np.full(np.shape(frame), BOUNDED_HORIZON * self.max_cost)
        if self.leave_penalty == "worst":
            return (self.frames - np.asarray(frame, dtype=np.float64)) * self.max_cost
        return np.full(np.shape(frame), float(self.leave_penalty))

    def success(self, true_rms: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        """Whether finished episodes succeeded: true RMS (last 10 s) below :data:`SUCCESS_PX`
        and not terminated (the disc never left the view)."""
        r = np.asarray(true_rms, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            return (r < SUCCESS_PX) & ~np.asarray(terminated, dtype=bool)

    def outside(self, true_y: np.ndarray) -> np.ndarray:
        w, h = self.frame_size
        x, y = true_y[..., 0], true_y[..., 1]
        return ~((0.0 <= x) & (x < w) & (0.0 <= y) & (y < h))


class StateFeatures:
    """``obs="state"`` for n environments: a Markov observation of one sample (see
    :data:`STATE_NAMES`) — the error e = y − y_m, the reference's velocity ẏ_m, the disc's
    measured image velocity ẏ (0 unless this sample and the one before were measured), the
    last two actions (with the paper's 35 ms latency ≥ one period, the motion measured now
    answers the command of two samples ago), and whether this sample was lost. Normalised: e in
    10 px, velocities in 30 px/s, actions in action units, clipped to ±10."""

    def __init__(self, spec: "EnvSpec", n: int):
        self.spec, self.n = spec, n
        self.prev_ym = np.zeros((n, 2))
        self.prev_y = np.full((n, 2), np.nan)
        self.actions = np.zeros((n, 2, 2))  # [last, the one before], action units
        self.last = np.zeros((n, len(STATE_NAMES)), dtype=np.float32 if spec.normalize else np.float64)

    def start(self, lanes: np.ndarray, ym: np.ndarray, y: np.ndarray) -> None:
        """New episodes in ``lanes`` at their first sample (``y``: NaN where not measured)."""
        self.prev_ym[lanes] = ym[lanes]
        self.prev_y[lanes] = y[lanes]
        self.actions[lanes] = 0.0

    def observe(self, lanes: np.ndarray, last_y: np.ndarray, y: np.ndarray, ym: np.ndarray, acted: Optional[np.ndarray]) -> np.ndarray:
        """The features of every row at a new sample of ``lanes`` (the rows that moved on): ``y``
        measured (NaN where lost), ``last_y`` the last measured, ``ym`` the reference, ``acted``
        the actions just applied (None: the episodes' first samples, after :meth:`start`)."""
        T = self.spec.period
        if acted is not None:
            self.actions[lanes, 1] = self.actions[lanes, 0]
            self.actions[lanes, 0] = acted[lanes]
        moved = lanes[:, None]
        ym_dot = np.where(moved, (ym - self.prev_ym) / T, 0.0)
        both = ~np.isnan(y[:, 0]) & ~np.isnan(self.prev_y[:, 0])
        with np.errstate(invalid="ignore"):
            y_dot = np.where(moved & both[:, None], (y - self.prev_y) / T, 0.0)
        self.prev_ym[lanes] = ym[lanes]
        self.prev_y[lanes] = y[lanes]
        e = last_y - ym
        lost = np.isnan(y[:, 0]).astype(np.float64)[:, None]
        a = self.actions.reshape(self.n, 4)
        if not self.spec.normalize:
            o = np.concatenate([e, ym_dot, y_dot, a, lost], axis=1)
        else:
            o = np.concatenate([e / STATE_ERROR_PX, ym_dot / STATE_SPEED_PX_S, y_dot / STATE_SPEED_PX_S, a, lost], axis=1)
            o = np.clip(o, -STATE_BOUND, STATE_BOUND)
        self.last[lanes] = o[lanes]
        return self.last.copy()


class PsiRangeKnob:
    """``psi_range`` as an attribute of an environment whose ``_cfg`` is an :class:`EnvSpec`."""

    @property
    def psi_range(self) -> Optional[Tuple[float, float]]:
        """Where each episode draws ψ (uniformly), unless its options fix it; None: the
        scenario's own ψ and events. Settable between episodes — a curriculum widens it as
        training goes (SB3: ``venv.set_attr("psi_range", (lo, hi))``)."""
        return self._cfg.psi_range  # type: ignore[attr-defined]

    @psi_range.setter
    def psi_range(self, r: Optional[Tuple[float, float]]) -> None:
        self._cfg.psi_range = None if r is None else check_range("psi_range", r)  # type: ignore[attr-defined]


def check_range(name: str, r: Any, ordered: bool = True) -> Tuple[float, float]:
    """Two finite numbers (low ≤ high unless not ``ordered``)."""
    what = "(low, high) or None" if ordered else "two numbers"
    try:
        if isinstance(r, (str, bytes)) or len(r) != 2:
            raise ValueError
        lo, hi = (float(r[0]), float(r[1]))
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"{name}: expected {what}, got {r!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and (lo <= hi or not ordered)):
        raise ValueError(f"{name}: expected finite {what}{' with low ≤ high' if ordered else ''}, got {r!r}")
    return (lo, hi)


def check_finite(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    return float(v)


def check_positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)) or float(v) <= 0:
        raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
    return float(v)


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
