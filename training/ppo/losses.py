"""Generalised advantage estimation and the clipped PPO objective.

GAE (Schulman et al. 2016) bootstraps a truncated episode with the value of its final observation;
the objective is the clipped surrogate (Schulman et al. 2017) plus a clipped value loss and an
entropy bonus. Under ``shard_map`` every mean is also a mean over the devices of ``axis_name``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from training.ppo.config import PPOConfig
from training.ppo.networks import device_mean, gaussian_entropy, gaussian_log_prob, normalize


def gae(traj, last_value, gamma: float, lam: float):
    """Advantages and returns (time-major) of a :class:`training.ppo.rollout.Sample` trajectory
    (``value``, ``reward``, ``done``, ``terminated``, ``final_value``); truncated episodes bootstrap
    V(final obs), terminated ones 0."""
    next_value = jnp.concatenate([traj.value[1:], last_value[None]], 0)
    next_value = jnp.where(traj.done, jnp.where(traj.terminated, 0.0, traj.final_value), next_value)
    delta = traj.reward + gamma * next_value - traj.value
    not_done = 1.0 - traj.done.astype(jnp.float32)

    def back(acc, x):
        d, nd = x
        acc = d + gamma * lam * nd * acc
        return acc, acc

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (delta, not_done), reverse=True)
    return adv, adv + traj.value


def ppo_loss(params, apply_fn, config: PPOConfig, stats, mb, axis_name=None):
    """Clipped surrogate + clipped value loss - entropy bonus over one minibatch
    ``(obs, action, old log prob, old value, advantage, return)``; returns (loss, metrics)."""
    obs, action, old_logp, old_value, adv, ret = mb
    mean, log_std, value = apply_fn(params, normalize(stats, obs, config.normalize_obs))
    logp = gaussian_log_prob(mean, log_std, action)
    ratio = jnp.exp(logp - old_logp)
    if config.normalize_advantages:
        m = device_mean(adv, axis_name)
        std = jnp.sqrt(jnp.maximum(device_mean(jnp.square(adv), axis_name) - m * m, 0.0))
        adv = (adv - m) / (std + 1e-8)
    clipped = jnp.clip(ratio, 1 - config.clip_eps, 1 + config.clip_eps)
    pg = -device_mean(jnp.minimum(ratio * adv, clipped * adv), axis_name)
    v_clipped = old_value + jnp.clip(value - old_value, -config.vf_clip, config.vf_clip)
    vf = 0.5 * device_mean(jnp.maximum(jnp.square(value - ret), jnp.square(v_clipped - ret)), axis_name)
    ent = device_mean(gaussian_entropy(log_std), axis_name)
    total = pg + config.vf_coef * vf - config.ent_coef * ent
    aux = dict(policy_loss=pg, value_loss=vf, entropy=ent,
               approx_kl=device_mean((ratio - 1) - jnp.log(ratio), axis_name),
               clip_frac=device_mean((jnp.abs(ratio - 1) > config.clip_eps).astype(jnp.float32), axis_name))
    return total, aux
