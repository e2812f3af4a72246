"""benchmarks.residual_noise: the baseline plus seeded residual noise, with per-term reward sums."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks import residual_noise
from envs import baselines
from training import evaluate

KW = dict(max_episode_steps=4, substeps=1, integrator="euler")  # cheap to compile


def test_zero_noise_is_the_baseline_and_the_return_is_the_env_reward(unoptimized_xla):
    """sigma 0: the task's baseline stepped by hand on the same scenarios gives the same final
    distance and effort, and the env's own rewards summed up to the episode's end give the return
    (and the sum of the per-term sums); sigma > 0 changes the actions; a policy rollout of the zero
    residual gives every sum of sigma 0."""
    res = envs.make_functional("SpaceArmResidual", **KW)
    task = res.env
    _, states0 = evaluate.scenario_states(task, 2, 1)
    zero = residual_noise.noisy_rollout(res, states0, 0.0)
    step = jax.jit(lambda s: (lambda a: (task.step(s, a), a))(baselines.space_arm_policy(task)(s)))
    for i in range(2):
        s = jax.tree_util.tree_map(lambda x, i=i: x[i], states0)
        total, effort = 0.0, 0.0
        for _ in range(task.max_episode_steps):
            s, a = step(s)
            total += float(s.reward)
            effort += float(jnp.sum((s.params["torque_limit"] * a) ** 2)) * task.dt
            if bool(s.terminated):
                break
        np.testing.assert_allclose(zero["return"][i], total, rtol=1e-5, atol=1e-5)
        terms = sum(zero[k][i] for k in zero if k.startswith("reward_"))
        np.testing.assert_allclose(terms, total, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(zero["reach_error"][i], float(s.info["distance"]), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(zero["effort"][i], effort, rtol=1e-5, atol=1e-7)
    policy = residual_noise.policy_rollout(res, states0, lambda obs: jnp.zeros(res.action_size, obs.dtype))
    assert set(policy) == set(zero)
    for k in zero:
        np.testing.assert_allclose(policy[k], zero[k], rtol=1e-6, atol=1e-7, err_msg=k)
    noisy = residual_noise.noisy_rollout(res, states0, 0.5)
    assert not np.allclose(noisy["effort"], zero["effort"])
    for r in (zero, noisy):  # every failure has one cause
        np.testing.assert_array_equal(r["failed_attitude_error"] + r["failed_other"], r["failed"])
    assert np.all(np.isfinite(noisy["return"]))
