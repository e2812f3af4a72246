"""The functional environment interface shared by every jaxvm task (Brax/MJX-Playground shape).

An environment is a static Python object (hashable, safe to close over in `jax.jit`) with two pure
functions:

    state = env.reset(key, params)        # params: the task's parameter pytree (domain randomised
    state = env.step(state, action)       #   through `env.sample_params`); action in [-1, 1]^A

`EnvState` carries the physics state, the observation, the reward and the episode flags, so a
batch of environments is `jax.vmap(env.step)(states, actions)`. `step` never autoresets: the
wrappers in `envs.wrappers` do that on device; a terminated state stepped again stays terminated
until reset. A non-finite physics state terminates the episode
with `info["nonfinite"] = True`; non-finite actions are replaced by zeros and flagged in
`info["bad_action"]`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclass
class EnvState:
    """One environment's state (a pytree; every leaf gains a leading axis when batched)."""

    sim: Any  # the task's physics state (e.g. a jaxvm.State plus task variables)
    obs: jax.Array  # (observation_size,) in the env's dtype (float32 by default)
    reward: jax.Array  # () same dtype, the reward of the transition that led here (0 after reset)
    terminated: jax.Array  # () bool
    truncated: jax.Array  # () bool, time limit
    steps: jax.Array  # () int32, steps since reset
    key: jax.Array  # PRNG key for the task's own randomness
    params: Any  # the task's parameter pytree for this episode
    info: dict = field(default_factory=dict)  # str -> array, same keys after reset and step


class FunctionalEnv:
    """Base class of the pure functional tasks; subclasses set the sizes and implement the methods."""

    observation_size: int
    action_size: int
    max_episode_steps: int
    dt: float

    def default_params(self):
        """The nominal task parameters (a pytree of arrays)."""
        raise NotImplementedError

    def sample_params(self, key, params=None):
        """Domain randomisation: parameters for one episode drawn around `params`."""
        return self.default_params() if params is None else params

    def check_params(self, params, randomize: bool = True) -> None:
        """Raise ValueError for a parameter (or, with ``randomize``, one of its draws) outside the
        task's allowed values. The base class has no parameter table: every finite value is allowed."""

    def reset(self, key, params=None) -> EnvState:
        """A new episode; ``params=None`` draws them with ``sample_params`` from part of ``key``."""
        raise NotImplementedError

    def step(self, state: EnvState, action) -> EnvState:
        raise NotImplementedError


def sanitize_action(action, size: int, dtype=jnp.float32):
    """Clip to [-1, 1] and replace non-finite entries by 0; returns (action, bad_action flag).

    The flag is set for any non-finite entry or any entry outside [-1, 1]."""
    action = jnp.asarray(action, dtype).reshape(size)
    finite = jnp.isfinite(action)
    bad = ~jnp.all(finite) | jnp.any(jnp.abs(jnp.where(finite, action, 0.0)) > 1.0)
    return jnp.clip(jnp.where(finite, action, 0.0), -1.0, 1.0), bad


def tree_all_finite(tree) -> jax.Array:
    """True when every floating leaf of `tree` is finite."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)
