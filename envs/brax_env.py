"""A Brax face of the jaxvm tasks: each task of ``envs.TASKS`` as a ``brax.envs.base.Env``.

``BraxEnv(task, **task_kwargs)`` (or ``envs.brax_env.make(name, **task_kwargs)``, or, once this
module is imported, ``brax.envs.get_environment("jaxvm/<Task>", **task_kwargs)``) wraps the
functional task (``envs.core.FunctionalEnv``) so that Brax's trainers and wrappers run on it
unchanged::

    from brax.training.agents.ppo import train as ppo
    from envs.brax_env import make
    env = make("ShipArm")
    make_policy, params, metrics = ppo.train(environment=env, num_timesteps=1_000_000, num_envs=256,
                                             episode_length=env.episode_length)

Brax's ``State`` carries:

- ``pipeline_state``: the task's whole ``EnvState`` (physics, step count, episode parameters, its
  PRNG key), so Brax's ``AutoResetWrapper`` restores a complete episode start;
- ``obs``, ``reward``: the task's; ``done``: the task's ``terminated`` (1.0/0.0) in jax's default
  float dtype, as Brax's wrappers make their episode flags (float64 with x64 on);
- ``metrics``: every entry of the task's ``info`` (reward terms, the task's metrics, the flags
  ``nonfinite``, ``bad_action``, ``failure``) as float32 scalars; Brax's ``EpisodeWrapper`` sums
  them over the episode;
- ``info``: left to Brax's wrappers (``steps``, ``truncation``, ...); ``step`` passes it on, and
  any metric a wrapper added.

The time limit is Brax's, as for every Brax env: ``done`` never reports truncation; pass
``episode_length=env.episode_length`` (the task's ``max_episode_steps``) to
``brax.envs.wrappers.training.wrap`` or to the trainer, whose ``truncation`` flag then bootstraps
(Brax PPO's ``bootstrap_on_timeout=True``). Brax's ``AutoResetWrapper`` restarts an ended episode
from that env's first state (the same scenario again), unlike ``envs.wrappers.AutoReset``, which
draws a new one.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from brax.envs import register_environment
from brax.envs.base import Env, State

import envs
from envs.gym_env import resolve_task

BACKEND = "jaxvm"
ENV_NAMES = {f"jaxvm/{name}": name for name in envs.available_tasks()}
"""Brax registry name -> task name of ``envs.TASKS`` (registered when this module is imported)."""


def done_dtype():
    """jax's default float (float32, float64 with x64): the dtype of Brax's wrappers' ``done`` arithmetic."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def task_metrics(info: dict) -> dict:
    """The task's info dict as Brax metrics: float32 scalars (flags as 1.0/0.0)."""
    return {k: jnp.asarray(v, jnp.float32) for k, v in info.items()}


class BraxEnv(Env):
    """One jaxvm task as a ``brax.envs.base.Env`` (see the module docstring)."""

    def __init__(self, task="SpaceArm", **task_kwargs):
        self.task = resolve_task(task, task_kwargs)

    def _state(self, s, metrics: dict, info: dict) -> State:
        return State(pipeline_state=s, obs=s.obs, reward=jnp.asarray(s.reward, jnp.float32),
                     done=jnp.asarray(s.terminated, done_dtype()), metrics=dict(metrics, **task_metrics(s.info)),
                     info=info)

    def reset(self, rng) -> State:
        """A new episode of the task from the PRNG key ``rng`` (parameters drawn by the task)."""
        return self._state(self.task.reset(rng), {}, {})

    def step(self, state: State, action) -> State:
        """One task step from ``state.pipeline_state``; the wrappers' entries of ``state.info`` and
        ``state.metrics`` (e.g. Brax's ``EvalWrapper``'s ``reward``) are kept."""
        return self._state(self.task.step(state.pipeline_state, action), state.metrics, state.info)

    @property
    def observation_size(self) -> int:
        return self.task.observation_size

    @property
    def action_size(self) -> int:
        return self.task.action_size

    @property
    def backend(self) -> str:
        return BACKEND

    @property
    def episode_length(self) -> int:
        """The task's time limit in steps, to give Brax's wrappers and trainers."""
        return self.task.max_episode_steps

    @property
    def dt(self) -> float:
        return self.task.dt


def make(name: str, **task_kwargs) -> BraxEnv:
    """The Brax env of task ``name`` (``envs.TASKS``; the Brax name ``jaxvm/<Task>`` too) built with ``task_kwargs``."""
    return BraxEnv(ENV_NAMES.get(name, name), **task_kwargs)


def register_all() -> list[str]:
    """Register every task in Brax's registry as ``jaxvm/<Task>`` (idempotent); returns the names."""
    for brax_name, task in ENV_NAMES.items():
        register_environment(brax_name, functools.partial(BraxEnv, task))
    return list(ENV_NAMES)


register_all()
