"""The actor-critic network, its Gaussian policy and the running observation normalisation.

Observations are normalised with a running mean and variance (Chan et al.'s parallel update, as
Brax does) before both networks; the statistics are part of the policy a checkpoint holds.
"""

from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from training.ppo.config import PPOConfig


class ActorCritic(nn.Module):
    """Separate tanh MLPs for the Gaussian policy mean and the value; state-independent log std."""

    action_size: int
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, x):
        ortho = nn.initializers.orthogonal
        a, c = x, x
        for h in self.hidden:
            a = jnp.tanh(nn.Dense(h, kernel_init=ortho(np.sqrt(2)))(a))
            c = jnp.tanh(nn.Dense(h, kernel_init=ortho(np.sqrt(2)))(c))
        mean = nn.Dense(self.action_size, kernel_init=ortho(0.01))(a)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        value = nn.Dense(1, kernel_init=ortho(1.0))(c)[..., 0]
        return mean, jnp.broadcast_to(log_std, mean.shape), value


def network(config: PPOConfig, action_size: int) -> ActorCritic:
    return ActorCritic(action_size, config.hidden, config.init_log_std)


def gaussian_log_prob(mean, log_std, x):
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e), -1)


# ----------------------------------------------------------------------------- observation statistics


def device_mean(x, axis_name=None, axis=None):
    """Mean over ``axis``, then over the devices of ``axis_name`` (equal shard sizes)."""
    m = jnp.mean(x, axis=axis)
    return m if axis_name is None else jax.lax.pmean(m, axis_name)


class RunningStats(NamedTuple):
    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_stats(size: int) -> RunningStats:
    return RunningStats(jnp.zeros(size, jnp.float32), jnp.ones(size, jnp.float32), jnp.zeros((), jnp.float32))


def update_stats(stats: RunningStats, x, axis_name=None) -> RunningStats:
    """Fold a batch ``x`` (N, d) into the running mean/variance (Chan et al.'s parallel update)."""
    x = x.reshape(-1, x.shape[-1])
    n = x.shape[0] * (1 if axis_name is None else jax.lax.psum(1, axis_name))
    bmean = device_mean(x, axis_name, 0)
    bvar = jnp.maximum(device_mean(jnp.square(x - bmean), axis_name, 0), 0.0)
    total = stats.count + n
    delta = bmean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + bvar * n + jnp.square(delta) * stats.count * n / total
    return RunningStats(mean, m2 / total, total)


def normalize(stats: RunningStats, obs, enabled: bool = True):
    """float32 observation (non-finite entries replaced), standardised and clipped to +-10 when ``enabled``."""
    obs = jnp.nan_to_num(jnp.asarray(obs, jnp.float32), nan=0.0, posinf=1e6, neginf=-1e6)
    if not enabled:
        return obs
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + 1e-8), -10.0, 10.0)


# ----------------------------------------------------------------------------- the policy


def policy_action(config: PPOConfig, action_size: int, params, obs_stats, obs, key=None):
    """Action in [-1, 1] of the policy: its mean, or a Gaussian sample when ``key`` is given."""
    mean, log_std, _ = network(config, action_size).apply(params, normalize(obs_stats, obs, config.normalize_obs))
    if key is not None:
        mean = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.clip(mean, -1.0, 1.0)


def make_policy(config: PPOConfig, action_size: int, params, obs_stats, deterministic: bool = True):
    """``policy(obs[, key]) -> action`` in [-1, 1] (batched or single obs), jitted."""

    @jax.jit
    def policy(obs, key=None):
        return policy_action(config, action_size, params, obs_stats, obs, None if deterministic else key)

    return policy
