"""A single ``gymnasium.Env`` over any jaxvm FunctionalEnv (the ``entry_point`` of ``jaxvm/*-v0``).

Spaces: actions ``Box(-1, 1, (action_size,), float32)`` (the tasks' normalised actuator
commands); observations ``Box(low, high, (observation_size,), float32)`` with the task's
``observation_bounds() -> (low, high)`` (derived from the task: unit-norm rotation entries, sin and
cos in [-1, 1], limits that termination enforces; ``inf`` where there is no bound), or no bounds
for a task without one. An infinite bound is written as float32's largest finite value
(``UNBOUNDED``, as Gymnasium's CartPole does): every finite float32 lies inside, and Gymnasium's
``check_env`` warns about infinite Box bounds. Observations are clipped to the box, so they are
always in the space (only a terminating observation beyond a termination limit is changed).

Seeding follows Gymnasium: ``reset(seed=...)`` seeds ``self.np_random``, which draws the JAX
PRNG key of the episode. ``reset(options=...)`` drives the domain randomisation: any key of the
task's ``default_params()`` sets that nominal parameter, ``options["randomize"] = False`` uses the
parameters exactly (see ``envs.wrappers.params_from_options``).

``step`` takes any array-like action: non-finite or out-of-range entries are replaced or clipped
by the task and flagged in ``info["bad_action"]``; a non-finite physics state ends the episode
with ``info["nonfinite"]``. The episode is truncated at the task's ``max_episode_steps``.
Compiled functions are shared by every env of the same task object (``envs.make_functional``),
so ``gymnasium.make`` twice does not recompile. The env pickles (``pickle.dumps(env)``): the
compiled functions and the renderer are left out and rebuilt on unpickling. Stepping an ended
episode again without ``reset()`` keeps reporting ``terminated`` (or ``truncated``).
"""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np

from envs import make_functional
from envs import tasks_common as tc
from envs.core import FunctionalEnv
from envs.wrappers import compiled, params_from_options

UNBOUNDED = float(np.finfo(np.float32).max)


def observation_bounds(task: FunctionalEnv) -> tuple[np.ndarray, np.ndarray]:
    """float32 (low, high) of the task's observation box, +-inf as +-UNBOUNDED (see the module docstring)."""
    n = task.observation_size
    bounds = task.observation_bounds() if hasattr(task, "observation_bounds") else (-np.inf, np.inf)
    try:
        low, high = (np.broadcast_to(np.asarray(b, np.float64), (n,)) for b in bounds)
    except ValueError:
        raise ValueError(f"{type(task).__name__}.observation_bounds must broadcast to ({n},)") from None
    if np.any(np.isnan(low)) or np.any(np.isnan(high)) or not np.all(low < high):
        raise ValueError(f"{type(task).__name__}.observation_bounds must have low < high (no NaN)")
    return (np.clip(low, -UNBOUNDED, UNBOUNDED).astype(np.float32),
            np.clip(high, -UNBOUNDED, UNBOUNDED).astype(np.float32))


def task_spaces(task: FunctionalEnv) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation_space, action_space) of one env of ``task``."""
    low, high = observation_bounds(task)
    obs_space = gym.spaces.Box(low, high, (task.observation_size,), np.float32)
    return obs_space, gym.spaces.Box(-1.0, 1.0, (task.action_size,), np.float32)


def resolve_task(task, task_kwargs) -> FunctionalEnv:
    """A FunctionalEnv from a task name (built with ``task_kwargs``) or an instance."""
    if isinstance(task, FunctionalEnv):
        if task_kwargs:
            raise ValueError(f"task kwargs {sorted(task_kwargs)} given with a built FunctionalEnv")
        return task
    return make_functional(task, **task_kwargs)


def check_action(action, shape) -> np.ndarray:
    """Action as float32 of ``shape`` (a wrong shape is a ValueError; values are the task's business)."""
    a = np.asarray(action, dtype=np.float32)
    if a.shape != tuple(shape):
        raise ValueError(f"action must have shape {tuple(shape)}, got {a.shape}")
    return a


def host_info(info: dict) -> dict:
    """Fresh numpy copies of an info dict (Gymnasium's checker forbids shared objects)."""
    return {k: host_info(v) if isinstance(v, dict) else np.array(v) for k, v in info.items()}


class JaxvmEnv(gym.Env):
    """One environment of a jaxvm task (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task="SpaceArm", render_mode: str | None = None, width: int = 480, height: int = 360,
                 camera=None, **task_kwargs):
        width, height = tc.check_int("width", width), tc.check_int("height", height)
        self.task = resolve_task(task, task_kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.task.dt))
        self.render_mode = render_mode
        self.observation_space, self.action_space = task_spaces(self.task)
        self._low, self._high = self.observation_space.low, self.observation_space.high
        self._fns = compiled(self.task)
        self._state = None
        self._render_args = (width, height, camera)
        self._renderer = None

    def __getstate__(self):
        """Pickle without the compiled functions and the renderer; unpickling rebuilds them from the task."""
        return dict(self.__dict__, _fns=None, _renderer=None)

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._fns = compiled(self.task)

    def _obs(self):
        return np.clip(np.asarray(self._state.obs, np.float32), self._low, self._high)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        params, randomize = params_from_options(self.task, options)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**32 - 1, dtype=np.uint32)))
        self._state, _ = self._fns.reset_one(key, params, randomize)
        return self._obs(), host_info(self._state.info)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._state = self._fns.step_one(self._state, check_action(action, self.action_space.shape))
        s = self._state
        return self._obs(), float(s.reward), bool(s.terminated), bool(s.truncated), host_info(s.info)

    @property
    def state(self):
        """The current EnvState (JAX arrays)."""
        return self._state

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from envs.render import MujocoRenderer

            self._renderer = MujocoRenderer(self.task, *self._render_args)
        return self._renderer.render(self._state)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
