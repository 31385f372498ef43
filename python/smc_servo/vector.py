"""N episodes of ``smc_servo/VisualServo-v0`` in lock step, stepped in Rust.

``gymnasium.make_vec("smc_servo/VisualServo-v0", num_envs=N,
vectorization_mode="vector_entry_point")`` returns :class:`VisualServoVectorEnv`: every step
completes all N loops, renders their N tracking windows in one GPU submission (one per 256
sub-envs beyond that, all submitted before the first is read), reads them back with one map and
tracks them on the CPU threads — the batch renderer of rendered sweeps — with the GIL released,
on a GPU opened with Mesa's own thread pool (unless ``LP_NUM_THREADS`` was set before
``import smc_servo``, which then holds). Sub-env i is the single environment with the same arguments, reset with seed
``seed + i`` (Gymnasium's convention): the same ψ, the same noise, the same observations,
rewards and ends, bit for bit (tested).

- Observations: ``"state"`` and ``"centroid"`` (for ``"window"`` and ``"image"`` use
  ``vectorization_mode="sync"`` or ``"async"``, which step single environments).
- ``autoreset_mode`` (``metadata["autoreset_mode"]``): ``AutoresetMode.SAME_STEP`` (default) — a
  sub-env that terminates or truncates is reset within the same step; the observation returned
  is the new episode's first, the last one is in ``info["final_obs"]`` and its info (with the
  finished episode's figures and ``is_success``) in ``info["final_info"]`` (masks
  ``info["_final_obs"]``, ``info["_final_info"]``). ``AutoresetMode.NEXT_STEP`` (what
  Gymnasium's vector wrappers such as ``NormalizeObservation`` ask for): the step that ends an
  episode returns its last observation and info (``is_success`` among them); the next step
  resets that sub-env, ignores its action and returns the new episode's first observation with
  reward 0.
- ``max_episode_steps`` (what ``gymnasium.make_vec`` passes from the registration, 1201):
  an episode is also truncated after that many steps.
- ``info`` (arrays, one entry per sub-env, with Gymnasium's ``_key`` masks): ``t``, ``frame``,
  ``seed`` (the episode's noise seed, the command line's), ``psi``, ``true_y``, ``y`` (NaN when
  lost), ``status`` (codes into :data:`smc_servo._spec.STATUS_NAMES`), ``true_rms``,
  ``residual_rms``, ``lost_frames``, ``switches`` (a count); at an episode's end
  ``is_success`` (the true RMS below 5 px and the disc never out of view).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import Scenario, _before_gl, _mesa_pool, _native
from ._spec import EnvSpec, PsiRangeKnob, StateFeatures, check_int, check_options

INFO_KEYS = ("t", "frame", "psi", "true_y", "y", "status", "true_rms", "residual_rms", "lost_frames", "switches")


class VisualServoVectorEnv(PsiRangeKnob, VectorEnv):
    """N visual servo loops in lock step (see the module's documentation). The arguments are
    the single environment's (:class:`smc_servo.env.VisualServoEnv`), and ``num_envs``."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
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
        max_episode_steps: Optional[int] = None,
        autoreset_mode: Union[str, AutoresetMode] = AutoresetMode.SAME_STEP,
    ):
        n = check_int("num_envs", num_envs, 1)
        if obs not in ("centroid", "state"):
            raise ValueError(
                f"obs={obs!r}: the vector environment observes 'state' or 'centroid' only "
                "(for windows and images use vectorization_mode='sync' or 'async')"
            )
        if render_mode is not None:
            raise ValueError(f"render_mode: the vector environment renders nothing to show (got {render_mode!r})")
        try:
            # The mode, its value ("SameStep") or its name ("SAME_STEP").
            by_name = isinstance(autoreset_mode, str) and autoreset_mode in AutoresetMode.__members__
            mode = AutoresetMode[autoreset_mode] if by_name else AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode: expected SAME_STEP or NEXT_STEP, got {autoreset_mode!r}") from None
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(f"autoreset_mode: expected SAME_STEP or NEXT_STEP, got {autoreset_mode!r}")
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self._cfg = EnvSpec(
            scenario, measurement, obs, reward, psi_range, normalize, leave_penalty, action_scale, max_episode_steps
        )
        self.num_envs = n
        self.render_mode = None
        self.single_action_space = self._cfg.action_space()
        self.single_observation_space = self._cfg.observation_space()
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        if measurement == "rendered":
            _before_gl(backend)
        with _mesa_pool():
            self._loop = _native.VecLoop(n, measurement == "rendered", backend)
        self._rngs: List[Optional[np.random.Generator]] = [None] * n
        self._noise_seeds = np.zeros(n, dtype=np.int64)
        self._scenarios: List[Optional[Scenario]] = [None] * n
        self._last_y = np.zeros((n, 2))
        self._state: Optional[Dict[str, np.ndarray]] = None
        self._live = np.zeros(n, dtype=bool)
        #: The state features (``obs="state"`` only: a centroid observation needs none).
        self._features: Optional[StateFeatures] = StateFeatures(self._cfg, n) if obs == "state" else None
        self._steps = np.zeros(n, dtype=np.int64)
        #: NEXT_STEP: the sub-envs whose episode ended at the last step, reset at the next.
        self._pending = np.zeros(n, dtype=bool)

    # -- helpers -------------------------------------------------------------------------

    def _seed_rngs(self, seed: Union[None, int, Sequence[Optional[int]]]) -> None:
        n = self.num_envs
        if seed is None:
            seeds: Sequence[Optional[int]] = [None] * n
        elif isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != n:
                raise ValueError(f"seed: expected one seed per env ({n}), got {len(seed)}")
            seeds = [None if s is None else check_int(f"seed[{i}]", s, 0) for i, s in enumerate(seed)]
        else:
            base = check_int("seed", seed, 0)
            seeds = [base + i for i in range(n)]
        for i, s in enumerate(seeds):
            if s is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(s)

    def _start(self, lanes: np.ndarray, options: Optional[Dict[str, Any]]) -> Dict[str, np.ndarray]:
        """New episodes in ``lanes``, drawn from their generators; returns the batch's state."""
        which, scenarios = [], []
        for i in np.flatnonzero(lanes):
            rng = self._rngs[i]
            if rng is None:
                rng, _ = seeding.np_random(None)
                self._rngs[i] = rng
            sc, noise_seed, _ = self._cfg.draw(rng, options)
            self._noise_seeds[i] = noise_seed
            self._scenarios[i] = sc
            which.append(int(i))
            scenarios.append(sc._inner)
        s = self._loop.reset(which, scenarios)
        # As the single environment: the true centroid until a first measurement.
        y, ty = s["y"], s["true_y"]
        have = ~np.isnan(y[:, 0])
        self._last_y[lanes] = np.where(have[:, None], y, ty)[lanes]
        self._live[lanes] = True
        self._steps[lanes] = 0
        if self._features is not None:
            self._features.start(lanes, s["ym"], y)
            self._features.observe(lanes, self._last_y, y, s["ym"], None)
        return s

    def _obs(self, ym: np.ndarray) -> np.ndarray:
        """Every sub-env's observation (the state features as last updated)."""
        if self._features is not None:
            return self._features.last.copy()
        return self._cfg.centroid(self._last_y, ym)

    def _merge(self, state: Dict[str, np.ndarray], lanes: np.ndarray) -> None:
        """Keep ``state``'s rows of ``lanes`` as the current state (its arrays made at the
        first reset and updated in place from then on; the native arrays are overwritten by
        the next call, so what is kept is copied)."""
        if self._state is None:
            self._state = {k: np.array(v, copy=True) for k, v in state.items()}
            return
        if lanes.all():
            for k, v in state.items():
                np.copyto(self._state[k], v)
            return
        rows = lanes[:, None]
        for k, v in state.items():
            np.copyto(self._state[k], v, where=rows if v.ndim == 2 else lanes)

    def _infos(self, s: Dict[str, np.ndarray]) -> Dict[str, Any]:
        info: Dict[str, Any] = {k: np.array(s[k], copy=True) for k in INFO_KEYS}
        info["seed"] = self._noise_seeds.copy()
        mask = np.ones(self.num_envs, dtype=bool)
        for k in list(info):
            info["_" + k] = mask
        return info

    # -- the Gymnasium API ---------------------------------------------------------------

    def reset(self, *, seed: Union[None, int, Sequence[Optional[int]]] = None, options: Optional[Dict[str, Any]] = None):
        """New episodes in every sub-env: sub-env i's generator seeded with ``seed + i`` (or
        ``seed[i]``; None: advanced from its last episode). ``options`` as the single
        environment's, for all sub-envs."""
        check_options(options)
        self._seed_rngs(seed)
        all_lanes = np.ones(self.num_envs, dtype=bool)
        self._live[:] = False
        self._pending[:] = False
        s = self._start(all_lanes, options)
        self._merge(s, all_lanes)
        return self._obs(self._state["ym"]), self._infos(self._state)

    def step(self, actions):
        if self._state is None or not self._live.all():
            raise RuntimeError("step before reset: call reset() first")
        n = self.num_envs
        a = self._cfg.clipped(self._cfg.check_action(actions, (n, 2)))
        u = a * self._cfg.action_scale if self._cfg.normalize else a
        # NEXT_STEP: the sub-envs that ended at the last step start anew now, their action
        # ignored (held in the loop while the others step).
        fresh = self._pending.copy()
        self._pending[:] = False
        if fresh.any():
            self._start(fresh, None)
        s = self._loop.step(np.ascontiguousarray(u, dtype=np.float64), fresh.tolist() if fresh.any() else None)
        done = s["done"] & ~fresh  # truncated: the last sample's command was the episode's last
        going = ~done & ~fresh
        y = s["y"]
        have = going & ~np.isnan(y[:, 0])
        self._last_y[have] = y[have]
        # A truncated sub-env shows its last sample again, with the episode's final figures (the
        # native state of a sub-env whose episode is over), a fresh one its reset's.
        self._merge(s, np.ones(n, dtype=bool))
        cur = self._state
        self._steps[going] += 1
        if self._features is not None:
            self._features.observe(going, self._last_y, cur["y"], cur["ym"], a)
        obs = self._obs(cur["ym"])
        yr = cur["true_y"] if self._cfg.reward_mode == "true" else self._last_y
        reward = -self._cfg.cost(yr, cur["ym"])
        terminated = going & self._cfg.outside(cur["true_y"])
        if terminated.any():
            reward[terminated] -= self._cfg.penalty(cur["frame"][terminated])
        truncated = done.copy()
        if self._cfg.max_episode_steps is not None:
            truncated |= going & ~terminated & (self._steps >= self._cfg.max_episode_steps)
        reward[fresh] = 0.0
        infos = self._infos(cur)
        ended = terminated | truncated
        if ended.any():
            success = self._cfg.success(cur["true_rms"], terminated) & ended
            if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
                # Same-step autoreset: the ended sub-envs start anew in one batched reset.
                final_obs = np.empty(n, dtype=object)
                for i in np.flatnonzero(ended):
                    final_obs[i] = obs[i].copy()
                final_info = {k: v.copy() for k, v in infos.items()}
                for k in list(final_info):
                    if k.startswith("_"):
                        final_info[k] = ended.copy()
                final_info["is_success"], final_info["_is_success"] = success, ended.copy()
                fresh_now = self._start(ended, None)
                self._merge(fresh_now, ended)
                obs = self._obs(self._state["ym"])
                infos = self._infos(self._state)
                infos["final_obs"], infos["_final_obs"] = final_obs, ended
                infos["final_info"], infos["_final_info"] = final_info, ended
            else:
                infos["is_success"], infos["_is_success"] = success, ended.copy()
                self._pending = ended.copy()
        return obs, reward.astype(np.float64), terminated, truncated, infos

    def scenario(self, i: int) -> Scenario:
        """Sub-env i's current episode as a scenario (its ψ and noise seed set)."""
        sc = self._scenarios[check_int("i", i, 0, self.num_envs - 1)]
        if sc is None:
            raise RuntimeError("no episode yet: call reset() first")
        return sc

    def action_for(self, u) -> np.ndarray:
        """The actions that command wrist velocities u (mm/s, shape (N, 2))."""
        return self._cfg.velocity_action(u)

    @property
    def adapter(self) -> Optional[str]:
        """The GPU adapter in words (None for ideal measurement)."""
        return self._loop.adapter

    def close_extras(self, **kwargs) -> None:
        self._loop.close()
