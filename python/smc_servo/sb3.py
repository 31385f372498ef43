"""Stable-Baselines3 on the package's vector environment: ``PPO("MlpPolicy",
smc_servo.sb3.make_vec_env(64))`` trains on 64 loops stepped in lock step in Rust.

:class:`VecEnvAdapter` presents a :class:`smc_servo.vector.VisualServoVectorEnv` as SB3's
``VecEnv``: SB3's step returns ``done = terminated or truncated``, with the episode's last
observation in ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]`` set when it
ended at the duration (what SB3's value bootstrapping needs); ``seed(s)`` seeds sub-env i with
s + i as the Gymnasium vector environment does. Wrap it in ``VecMonitor`` for episode returns
in SB3's logs. Needs ``stable-baselines3`` (not a dependency of the package).
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from .vector import VisualServoVectorEnv


class VecEnvAdapter(VecEnv):
    """SB3's ``VecEnv`` over a :class:`~smc_servo.vector.VisualServoVectorEnv`."""

    def __init__(self, venv: VisualServoVectorEnv):
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: Optional[np.ndarray] = None

    def reset(self):
        seeds = list(self._seeds)
        seed = seeds if any(s is not None for s in seeds) else None
        obs, info = self.venv.reset(seed=seed)
        self._reset_seeds()
        self.reset_infos = self._split(info, np.ones(self.num_envs, dtype=bool))
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait before step_async")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions.reshape(self.num_envs, -1))
        self._actions = None
        dones = terminated | truncated
        infos = self._split(info, np.ones(self.num_envs, dtype=bool))
        # A finished episode's info is its own (its true RMS, switches, lost frames and
        # `is_success`, what Monitor and EvalCallback read), not the next episode's first.
        final = self._split(info["final_info"], info["_final_info"]) if "final_info" in info else None
        for i in np.flatnonzero(dones):
            if final is not None and final[i]:
                infos[i] = final[i]
                infos[i]["is_success"] = bool(infos[i]["is_success"])
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), dones, infos

    def _split(self, info, mask) -> List[dict]:
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
        return [{k: info[k][i] for k in keys} if mask[i] else {} for i in range(self.num_envs)]

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> List[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> List[Any]:
        method = getattr(self.venv, method_name)
        return [method(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> List[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)


def make_vec_env(num_envs: int = 8, **kwargs) -> VecEnvAdapter:
    """SB3's ``VecEnv`` of ``num_envs`` loops in lock step; ``kwargs`` are the environment's
    (``scenario``, ``measurement``, ``obs``, ``psi_range``, ``action_scale``, ...; the
    same-step autoreset SB3 expects)."""
    return VecEnvAdapter(VisualServoVectorEnv(num_envs=num_envs, **kwargs))
