"""Pieces shared by the jaxvm tasks: observation features, randomisation draws and the common end
of every `step` (non-finite guard, termination, truncation, info dict with fixed keys)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.core import EnvState, tree_all_finite
from jaxvm import lie


def rotation_6d(R):
    """First two columns of R, (6,): a continuous rotation representation without singularities
    (Zhou et al. 2019); the third column is their cross product."""
    return jnp.concatenate([R[:, 0], R[:, 1]])


def joint_features(model, q):
    """(sin q, cos q) for the revolute joints and q for the prismatic ones, revolute first."""
    rev = model.is_revolute
    parts = []
    if rev.any():
        parts += [jnp.sin(q[rev]), jnp.cos(q[rev])]
    if (~rev).any():
        parts.append(q[~rev])
    return jnp.concatenate(parts) if parts else jnp.zeros(0, q.dtype)


def joint_feature_size(model) -> int:
    return int(model.n + model.is_revolute.sum())


def attitude_error(R0, R):
    """Rotation vector log(R0^T R) of the base's attitude change since R0 (so(3), rad)."""
    return lie.so3_log(R0.T @ R)


def uniform(key, half_width, shape=(), dtype=jnp.float32):
    """Uniform draw in [-half_width, half_width] (half_width broadcasts; 0 gives exactly 0)."""
    return jnp.asarray(half_width, dtype) * jax.random.uniform(key, shape, dtype, -1.0, 1.0)


def scale_draw(key, nominal, relative, dtype=jnp.float32):
    """nominal * (1 + U(-relative, relative)), elementwise."""
    nominal = jnp.asarray(nominal, dtype)
    return nominal * (1 + uniform(key, relative, nominal.shape, dtype))


def tree_select(pred, a, b):
    """Leafwise ``where(pred, a, b)`` for two pytrees of the same structure."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _clean(x, dtype):
    return jnp.nan_to_num(jnp.asarray(x, dtype), nan=0.0, posinf=0.0, neginf=0.0)


def make_info(terms, metrics, nonfinite, bad_action, failure, dtype):
    """The info dict every task returns, after reset and after step (same keys; floats in the
    env's dtype, flags bool): ``reward_<term>`` for each reward term, the task's metrics, and the
    flags ``nonfinite``, ``bad_action`` and ``failure``."""
    info = {f"reward_{k}": _clean(v, dtype) for k, v in terms.items()}
    info.update({k: _clean(v, dtype) for k, v in metrics.items()})
    info.update(nonfinite=jnp.asarray(nonfinite), bad_action=jnp.asarray(bad_action),
                failure=jnp.asarray(failure))
    return info


def initial_state(sim, obs, terms, metrics, key, params) -> EnvState:
    """EnvState right after reset: reward 0, no flags, every reward term reported as 0. Floats
    (observation, reward, info) take the observation's dtype (the env's: float32 by default)."""
    dtype = obs.dtype
    zero_terms = {k: jnp.zeros((), dtype) for k in terms}
    false = jnp.asarray(False)
    return EnvState(sim=sim, obs=_clean(obs, dtype), reward=jnp.zeros((), dtype), terminated=false,
                    truncated=false, steps=jnp.zeros((), jnp.int32), key=key, params=params,
                    info=make_info(zero_terms, metrics, false, false, false, dtype))


def finish_step(state: EnvState, new_sim, evaluate, bad_action, max_episode_steps, key=None) -> EnvState:
    """Common end of a step.

    ``evaluate(sim) -> (obs, terms, metrics, failure)`` computes the observation, the reward terms
    (summed into the reward), diagnostic metrics and the task-failure flag of a physics state.
    A non-finite physics state (or observation, or reward) terminates the episode with
    ``info["nonfinite"]``; the state then keeps the previous (finite) physics, a zero reward and
    an observation with non-finite entries replaced by 0, so nothing downstream sees a NaN.
    """
    finite = tree_all_finite(new_sim)
    sim = tree_select(finite, new_sim, state.sim)
    obs, terms, metrics, failure = evaluate(sim)
    dtype = obs.dtype
    reward = sum(terms.values())
    finite = finite & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward)
    terms = {k: jnp.where(finite, v, 0.0) for k, v in terms.items()}
    failure = finite & failure
    terminated = ~finite | failure
    steps = state.steps + 1
    truncated = (steps >= max_episode_steps) & ~terminated
    return EnvState(sim=sim, obs=_clean(obs, dtype), reward=_clean(jnp.where(finite, reward, 0.0), dtype),
                    terminated=terminated, truncated=truncated, steps=steps,
                    key=state.key if key is None else key, params=state.params,
                    info=make_info(terms, metrics, ~finite, bad_action, failure, dtype))


def substeps(fn, x, n: int):
    """Apply ``x <- fn(x)`` n times inside one jitted step (``lax.fori_loop``)."""
    return jax.lax.fori_loop(0, n, lambda _, y: fn(y), x)
