"""training.trajopt: the gradient through the simulator matches finite differences, and both optimisers
lower the cost of every scenario in a batch (SpaceArm, free-floating spacecraft, float64; a short
horizon keeps the compile small)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from jaxvm import planning
from training import trajopt

HORIZON = 6
# validation runs: XLA's expensive CPU passes double the compile time and buy nothing here
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _problem(**kwargs):
    env = envs.make_functional("SpaceArm", dtype=jnp.float64, max_episode_steps=HORIZON, substeps=1, dt=0.1,
                           integrator="euler", **kwargs)
    _, states0 = trajopt.scenarios(env, 2, seed=3)
    return env, states0


@pytest.fixture(scope="module")
def problem():
    """The full free-floating SE(3) model."""
    return _problem()


@pytest.fixture(scope="module")
def dem_problem():
    """The same task on the Dynamically Equivalent Manipulator (SO(3) base: a smaller compile)."""
    return _problem(dem=True)


def test_interpolation_matrix_is_a_partition_of_unity():
    W = trajopt.interpolation_matrix(11, 6, np.float64)
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-15)
    np.testing.assert_allclose(W[0], np.eye(6)[0])
    np.testing.assert_allclose(W[-1], np.eye(6)[-1])
    np.testing.assert_allclose(W @ np.arange(6.0), np.linspace(0, 5, 11), atol=1e-14)  # linear data exactly
    with pytest.raises(ValueError, match="knots"):
        trajopt.interpolation_matrix(5, 1)
    with pytest.raises(ValueError, match="method"):
        trajopt.TrajoptConfig(method="sgd")
    with pytest.raises(ValueError, match="lr"):
        trajopt.TrajoptConfig(lr=0.0)


def test_gradient_matches_finite_differences(problem):
    env, states0 = problem
    W = jnp.asarray(trajopt.interpolation_matrix(HORIZON, 3, np.float64))
    cost = trajopt.make_objective(env, W, remat=True)
    s0 = jax.tree_util.tree_map(lambda x: x[0], states0)
    rng = np.random.default_rng(0)
    u = jnp.asarray(0.5 * rng.normal(size=(3, env.action_size)))
    d = jnp.asarray(rng.normal(size=u.shape))
    value_and_grad = jax.jit(jax.value_and_grad(cost), compiler_options=JIT_OPTIONS)  # one compile
    _, g = value_and_grad(u, s0)
    eps = 1e-5
    fd = (value_and_grad(u + eps * d, s0)[0] - value_and_grad(u - eps * d, s0)[0]) / (2 * eps)
    ad = jnp.sum(g * d)
    print(f"directional derivative: autodiff {float(ad):.10g}, central FD {float(fd):.10g}")
    assert abs(float(ad)) > 1e-3  # the plan really changes the return
    np.testing.assert_allclose(float(ad), float(fd), rtol=1e-6)


@pytest.mark.parametrize("method,iters,lr", [("adam", 15, 0.1), ("lbfgs", 4, 1.0)])
def test_optimizers_lower_the_cost_of_every_scenario(dem_problem, method, iters, lr):
    env, states0 = dem_problem
    config = trajopt.TrajoptConfig(method=method, iters=iters, lr=lr, knots=3)
    u0 = jnp.zeros((2, 3, env.action_size))
    res = trajopt.optimize(env, states0, config, u0=u0, progress=False, log_every=1, compiler_options=JIT_OPTIONS)
    assert res.actions.shape == (2, HORIZON, env.action_size)
    assert np.all(np.abs(res.actions) < 1)
    # per scenario: the optimised plan beats the initial one (zero actions)
    zero = res.initial_cost
    print(f"{method}: costs {zero.tolist()} -> {res.cost.tolist()} in {iters} iterations")
    assert np.all(res.cost < zero - 1e-3 * np.abs(zero)), (res.cost, zero)
    costs = [r["mean"] for r in res.history]
    assert costs[-1] < costs[0]


@pytest.fixture(scope="module")
def ship():
    """ShipArm on the seed's roll motion (eq. 3.28), float64 (no rollout: only its controller is compiled)."""
    return envs.make_functional("ShipArm", motion="roll", dtype=jnp.float64)


def ship_state(env, t=0.0, **params):
    """A reset ShipArm state at time t with some parameters overridden."""
    s = env.reset(jax.random.PRNGKey(0), dict(env.default_params(), **params))
    return dataclasses.replace(s, sim=dataclasses.replace(s.sim, t=jnp.asarray(t, jnp.float64)))


def test_path_plan_gradient_matches_finite_differences(ship):
    """ShipArm path plans (joint windows + shape, tracked by the compensating computed torque): the
    gradient of the commanded action w.r.t. the plan parameters (through the path's forward-mode
    derivatives, the ship's motion and RNEA) vs central FD (1e-6); the windows end by the goal
    window's start and last at least ``min_duration`` of it."""
    env = ship
    config = trajopt.TrajoptConfig(shape_terms=2)
    s0 = ship_state(env, 3.0, roll_phase=jnp.asarray(0.7))  # inside the windows, the ship rolling
    rng = np.random.default_rng(1)
    theta = trajopt.initial_path_params(env, 1, config, jnp.float64)[0] + jnp.asarray(rng.normal(size=(4, 4)))
    theta = theta.at[:, 2:].multiply(0.05)  # shape terms of a few cm / degrees
    t_end = env.episode_time - env.window
    path = trajopt.path_from(theta, s0.params, t_end, config.min_duration)
    assert np.all(np.asarray(path.t0) >= 0) and np.all(np.asarray(path.t0 + path.duration) <= t_end + 1e-12)
    assert np.all(np.asarray(path.duration) >= config.min_duration * t_end - 1e-12)
    # the planners' window parametrisation, scaled to [0, t_end]
    t0, t1 = planning.windows_from_params(theta[:, :2].T.reshape(-1), jnp.zeros(4), t_end,
                                          config.min_duration * t_end)
    np.testing.assert_array_equal(path.t0, t0)
    np.testing.assert_array_equal(path.duration, t1 - t0)
    q, qd, _ = path(s0.sim.t)  # the arm on its path: the torque is mostly the path's feed-forward
    s0 = dataclasses.replace(s0, sim=dataclasses.replace(s0.sim, q=q + 0.01, qdot=qd))
    w = jnp.asarray(rng.normal(size=4))
    # the torque (unclipped action) of the controller, weighted: its gradient flows through everything
    def f(th):
        a = trajopt.path_policy(env, th)(s0)
        return jnp.sum(w * a), a

    value_and_grad = jax.jit(jax.value_and_grad(f, has_aux=True), compiler_options=JIT_OPTIONS)
    (_, a), g = value_and_grad(theta)
    assert np.all(np.abs(np.asarray(a)) < 1), a  # not clipped: the gradient is the controller's
    d = jnp.asarray(rng.normal(size=theta.shape))
    eps = 1e-6
    fd = (value_and_grad(theta + eps * d)[0][0] - value_and_grad(theta - eps * d)[0][0]) / (2 * eps)
    ad = float(jnp.sum(g * d))
    print(f"path plan directional derivative: autodiff {ad:.10g}, central FD {float(fd):.10g}")
    assert abs(ad) > 1e-6
    np.testing.assert_allclose(ad, float(fd), rtol=1e-6)


def test_hold_floor_is_the_static_holding_effort(ship):
    """training.evaluate.hold_floor on a still ship: at q_goal the boom is horizontal and the forearm
    hangs, so only the shoulder holds, g (m_boom c_boom + m_forearm l_boom) = 9.81 x 66 N m, and the
    floor is window x 1e-6 x that squared (closed form)."""
    from training import evaluate

    env = ship
    states0 = jax.tree_util.tree_map(lambda x: x[None], ship_state(env, roll_amplitude=jnp.zeros((), jnp.float64)))
    floor = evaluate.hold_floor(env, states0, n_points=5)
    tau = 9.81 * (50.0 * 0.6 + 30.0 * 1.2)
    print(f"hold floor {floor[0]:.12g} vs closed form {env.window * 1e-6 * tau**2:.12g}")
    np.testing.assert_allclose(floor, env.window * 1e-6 * tau**2, rtol=1e-12)
