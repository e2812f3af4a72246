"""A Stable-Baselines3 ``VecEnv`` over a batch of jaxvm task envs stepped on device.

SB3's conventions (``stable_baselines3.common.vec_env.VecEnv``, as its ``DummyVecEnv`` does them):
same-step autoreset (``envs.vector_env.JaxvmVectorEnv`` in ``AutoresetMode.SAME_STEP`` underneath),
``dones = terminated | truncated``, a list of per-env info dicts where an ended episode's info has
``terminal_observation`` (the last observation of that episode; the returned one is the next
episode's first), ``TimeLimit.truncated`` (truncated and not terminated, for bootstrapping) and
``episode = {"r", "l", "t"}`` as SB3's ``Monitor`` writes it (``ep_info_buffer``). Seeds and
options given through ``seed()`` / ``set_options()`` apply at the next ``reset()``, as in SB3.

    from stable_baselines3 import PPO
    vec = JaxvmVecEnv("SpaceArm", num_envs=64)
    PPO("MlpPolicy", vec).learn(100_000)
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from envs.vector_env import JaxvmVectorEnv


def _scalar(x):
    return x.item() if np.ndim(x) == 0 else np.array(x)


class JaxvmVecEnv(VecEnv):
    """SB3 VecEnv adapter (see the module docstring)."""

    def __init__(self, task="SpaceArm", num_envs: int = 1, render_mode: str | None = None, **kwargs):
        self.venv = JaxvmVectorEnv(task, num_envs, autoreset_mode=AutoresetMode.SAME_STEP, array_type="numpy",
                                   render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions = None
        self._t0 = time.time()

    @property
    def task(self):
        return self.venv.task

    def reset(self):
        seed = self._seeds[0]
        options = self._options[0] or None
        obs, info = self.venv.reset(seed=seed, options=options)
        self.reset_infos = self._split(info, None)
        self._reset_seeds()
        self._reset_options()
        self._t0 = time.time()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, np.float32).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = self._split(info, dones)
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["episode"] = {"r": float(info["episode"]["r"][i]), "l": int(info["episode"]["l"][i]),
                                   "t": round(time.time() - self._t0, 6)}
        return obs, reward.astype(np.float32), dones, infos

    def _split(self, info: dict, dones) -> list[dict[str, Any]]:
        """Per-env info dicts: the task's info entries (for an ended episode, those of its last step)."""
        source = info if dones is None else {k: np.where(dones, info["final_info"][k], info[k])
                                             for k in info["final_info"] if not k.startswith("_")}
        keys = [k for k in source if not k.startswith("_") and k not in ("final_obs", "final_info", "episode")]
        return [{k: _scalar(source[k][i]) for k in keys} for i in range(self.num_envs)]

    def close(self) -> None:
        self.venv.close()

    def get_images(self):
        frames = self.venv.render() or ()
        return list(frames) + [None] * (self.num_envs - len(frames))

    # -- attribute access: one task object serves every env -----------------------------------------
    def _indices(self, indices):
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        target = self if attr_name in ("render_mode",) else self.venv.task
        return [getattr(target, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"jaxvm envs are immutable pure functions; cannot set {attr_name!r} "
                             "(pass task kwargs or reset options instead)")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        method = getattr(self.venv.task, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """True for SB3's ``Monitor`` (each ended episode's info has its ``episode`` statistics, raw
        rewards, as ``Monitor`` writes them: SB3's ``evaluate_policy`` reads them), False otherwise."""
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor for _ in self._indices(indices)]
