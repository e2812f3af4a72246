"""A ``gymnasium.vector.VectorEnv`` stepping a batch of jaxvm task envs on device (the
``vector_entry_point`` of ``jaxvm/*-v0``; ``gymnasium.make_vec(id, num_envs=N)``).

One ``step`` is one call of a jitted ``vmap`` of the task's step with the autoreset of
``envs.wrappers.AutoReset`` inside it: no Python loop over the batch and no host round trip (with
``array_type="jax"`` the results stay on the device and the call returns before the device is
done). ``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP`` (Gymnasium's default),
``SAME_STEP`` or ``DISABLED`` (constructor ``autoreset_mode``, the enum or its value string);
``metadata["jax"]`` says whether arrays come out as JAX arrays.

The info dict follows Gymnasium's vector layout: each key ``k`` with its mask ``_k``; the task's
info (``reward_<term>``, ``nonfinite``, ``bad_action``, ``failure``, metrics) for every env; episode
statistics ``episode = {"r", "l"}`` at the step that ends an episode (mask ``_episode``); in
SAME_STEP mode ``final_obs`` (a dense ``(num_envs, obs)`` array) and ``final_info`` where an
episode ended. ``reset(seed=s)`` is deterministic; ``reset(options=...)`` sets nominal task
parameters (per env with a leading ``num_envs`` axis) and ``randomize``, and
``options["reset_mask"]`` resets only the masked envs (Gymnasium's partial reset, for DISABLED).
A step computes resets only for the envs that need one (``reset_chunk``: see
``envs.wrappers.AutoReset``). The env pickles; its compiled functions are rebuilt on unpickling.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from envs import tasks_common as tc
from envs.gym_env import resolve_task, task_spaces
from envs.wrappers import compiled, params_from_options

ARRAY_TYPES = ("numpy", "jax")


def as_autoreset_mode(mode) -> AutoresetMode:
    """The AutoresetMode of an enum member or its value/name string ('NextStep', 'SAME_STEP', ...)."""
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if str(mode) in (m.value, m.name):
            return m
    raise ValueError(f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got {mode!r}")


def _writable(x):
    """A host array the caller may modify (a CPU device_get can be a read-only view)."""
    x = np.asarray(x)
    return x if x.flags.writeable else x.copy()


class JaxvmVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` envs of one jaxvm task on device (see the module docstring)."""

    def __init__(self, task="SpaceArm", num_envs: int = 1, autoreset_mode=AutoresetMode.NEXT_STEP,
                 array_type: str = "numpy", render_mode: str | None = None, render_envs: int = 1,
                 width: int = 480, height: int = 360, camera=None, reset_chunk: int | None = None,
                 **task_kwargs):
        num_envs = tc.check_int("num_envs", num_envs)
        render_envs, width, height = (tc.check_int(k, v) for k, v in
                                      (("render_envs", render_envs), ("width", width), ("height", height)))
        if reset_chunk is not None:
            reset_chunk = tc.check_int("reset_chunk", reset_chunk)
        if array_type not in ARRAY_TYPES:
            raise ValueError(f"array_type must be one of {ARRAY_TYPES}, got {array_type!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = resolve_task(task, task_kwargs)
        self.num_envs, self.array_type, self.render_mode = int(num_envs), array_type, render_mode
        self.autoreset_mode = as_autoreset_mode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": ["rgb_array"],
                         "render_fps": round(1.0 / self.task.dt), "jax": array_type == "jax"}
        self.single_observation_space, self.single_action_space = task_spaces(self.task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._low = jnp.asarray(self.single_observation_space.low)
        self._high = jnp.asarray(self.single_observation_space.high)
        self._reset_chunk = reset_chunk
        self._fns = compiled(self.task, self.autoreset_mode, reset_chunk)
        self._vs = None
        self._render = (max(1, min(int(render_envs), self.num_envs)), width, height, camera)
        self._renderer = None

    # -- conversion --------------------------------------------------------------------------------
    def __getstate__(self):
        """Pickle without the compiled functions and the renderer; unpickling rebuilds them from the task."""
        return dict(self.__dict__, _fns=None, _renderer=None)

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._fns = compiled(self.task, self.autoreset_mode, self._reset_chunk)

    def _out(self, tr, with_step: bool):
        obs, info = jnp.clip(tr.obs, self._low, self._high), dict(tr.info)
        if "final_obs" in info:
            info["final_obs"] = jnp.clip(info["final_obs"], self._low, self._high)
        out = (obs, tr.reward, tr.terminated, tr.truncated, info) if with_step else (obs, info)
        if self.array_type == "jax":
            return out
        return jax.tree_util.tree_map(_writable, jax.device_get(out))

    @property
    def state(self):
        """The batched ``envs.wrappers.VecState`` (JAX arrays)."""
        return self._vs

    # -- the Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be an int or None (one PRNG key seeds the batch), got {seed!r}")
        if mask is not None:
            if self._vs is None:
                raise RuntimeError("options['reset_mask'] needs a previous full reset()")
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                                 f"got {mask.dtype} {mask.shape}")
            if options:
                params, randomize = params_from_options(self.task, options, self.num_envs)
                self._vs = dataclasses.replace(self._vs, base_params=params, randomize=randomize)
            self._vs, tr = self._fns.reset_where(self._vs, jnp.asarray(mask))
            return self._out(tr, with_step=False)
        params, randomize = params_from_options(self.task, options, self.num_envs)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**32 - 1, dtype=np.uint32)))
        self._vs, tr = self._fns.init(key, self.num_envs, params, randomize)
        return self._out(tr, with_step=False)

    def step(self, actions):
        if self._vs is None:
            raise RuntimeError("call reset() before step()")
        if isinstance(actions, jax.Array):
            actions = actions.astype(jnp.float32)
        else:
            actions = jnp.asarray(np.asarray(actions, np.float32))
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {actions.shape}")
        self._vs, tr = self._fns.step(self._vs, actions)
        return self._out(tr, with_step=True)

    def render(self):
        """A tuple of ``(height, width, 3)`` uint8 frames of the first ``render_envs`` envs."""
        if self.render_mode != "rgb_array":
            return None
        if self._vs is None:
            raise RuntimeError("call reset() before render()")
        count, width, height, camera = self._render
        if self._renderer is None:
            from envs.render import MujocoRenderer

            self._renderer = MujocoRenderer(self.task, width, height, camera)
        env_states = jax.device_get(self._vs.env)
        return tuple(self._renderer.render(jax.tree_util.tree_map(lambda x, i=i: x[i], env_states))
                     for i in range(count))

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
