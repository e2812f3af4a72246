"""Baseline controllers (jaxvm.control) against independent references.

* the feed-forward of eqs. 3.19-3.21 on a moving base equals MuJoCo's inverse dynamics
  (``mj_inverse``) of the same system with the base's acceleration prescribed;
* closed loop on a forced base (the base follows a prescribed roll/pitch/surge/heave motion, the
  arm obeys eq. 3.16 integrated with RK4 from M (Jacobian sum, eq. 2.13) and the bias): the
  compensating controllers reproduce the reference exactly (to integration error), the
  computed-torque error follows the closed-form critically damped response, and the controller
  that ignores the base motion does not track;
* the generalized-Jacobian resolved-rate command produces the commanded end-effector velocity
  on the free-floating system and drives the end-effector error down in an RKMK4 simulation that
  conserves momentum; station keeping brings the base and joints back to the reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxvm
from jaxvm import control, mjcf, presets, space
from tests.helpers import random_model

F64 = jnp.float64
DT = 0.01
STEPS = 200
OMEGA = 10.0  # computed-torque gains kp = OMEGA^2, kd = 2 OMEGA: critically damped error
# validation runs: XLA's expensive CPU passes double the compile time and buy nothing here
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def base_pose(t):
    """A ship-like forced base motion: roll, pitch, surge and heave sinusoids (R, p)."""
    R = jaxvm.lie.so3_exp(jnp.stack([0.25 * jnp.sin(1.3 * t), 0.15 * jnp.sin(0.9 * t + 0.4), 0.0 * t]))
    p = jnp.stack([0.5 * jnp.sin(0.7 * t), 0.0 * t, 1.0 * jnp.sin(1.1 * t)])
    return R, p


def base_motion(t):
    """(R, p, V, Vdot) with the body twist ``V = (R^T pdot, vee(R^T Rdot))`` by forward-mode autodiff."""

    def twist(t):
        (R, p), (dR, dp) = jax.jvp(base_pose, (t,), (jnp.ones_like(t),))
        return jnp.concatenate([R.T @ dp, jaxvm.lie.vee(R.T @ dR)])

    R, p = base_pose(t)
    V, Vdot = jax.jvp(twist, (t,), (jnp.ones_like(t),))
    return R, p, V, Vdot


@pytest.fixture(scope="module")
def arm():
    return random_model(np.random.default_rng(3), parents=(None, 0, 1), prismatic=(1,))


@pytest.fixture(scope="module")
def path(arm):
    return control.MinimumJerk(q0=jnp.array([0.1, -0.2, 0.3]), q1=jnp.array([1.0, 0.3, -0.6]),
                               duration=jnp.asarray(1.5), t0=jnp.asarray(0.2))


def test_minimum_jerk_is_rest_to_rest_and_consistent(path):
    ts = jnp.linspace(0.0, 2.0, 41)
    q, qd, qdd = jax.jit(jax.vmap(path))(ts)
    dq = jax.jit(jax.vmap(jax.jacfwd(lambda t: path(t)[0])))(ts)
    ddq = jax.jit(jax.vmap(jax.jacfwd(jax.jacfwd(lambda t: path(t)[0]))))(ts)
    np.testing.assert_allclose(qd, dq, atol=1e-12)
    np.testing.assert_allclose(qdd, ddq, atol=1e-9)
    for t, qe in ((0.2, path.q0), (1.7, path.q1)):
        q_, qd_, qdd_ = path(jnp.asarray(t))
        np.testing.assert_allclose(q_, qe, atol=1e-14)
        np.testing.assert_allclose(qd_, 0.0, atol=1e-14)
        np.testing.assert_allclose(qdd_, 0.0, atol=1e-12)
    # the peak speed of the quintic is 15/8 of the mean speed
    np.testing.assert_allclose(jnp.abs(path(jnp.asarray(0.95))[1]), 15 / 8 * jnp.abs(path.q1 - path.q0) / 1.5,
                               rtol=1e-12)


def test_feedforward_equals_mujoco_inverse_dynamics(arm, path):
    """At zero tracking error both laws output the joint rows of MuJoCo's mj_inverse with the
    base's acceleration prescribed (free joint: qacc = T^-1 (Vdot - Tdot v_mj))."""
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(arm))
    d = mujoco.MjData(mj)
    m = arm.m
    laws = jax.jit(lambda s, ref, a: (control.computed_torque(arm, s, ref, 50.0, 5.0, a),
                                      control.augmented_pd(arm, s, ref, 50.0, 5.0, a),
                                      control.computed_torque(arm, s, ref, 50.0, 5.0, a, compensate=False)),
                   compiler_options=JIT_OPTIONS)
    for t in (0.4, 0.9, 1.3):
        R, p, V, Vdot = base_motion(jnp.asarray(t))
        q_d, qd_d, qdd_d = path(jnp.asarray(t))
        state = jaxvm.State(R=R, p=p, q=q_d, v=jnp.concatenate([V, qd_d]))
        ref = (q_d, qd_d, qdd_d)
        qpos, qvel = mjcf.to_mujoco_state(arm, state)
        T = mjcf.velocity_transform(arm, state)
        vdot = np.concatenate([Vdot, qdd_d])
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.qacc[:] = np.linalg.solve(T, vdot - mjcf.velocity_transform_rate(arm, state))
        mujoco.mj_inverse(mj, d)
        expected = d.qfrc_inverse[m:]
        assert np.abs(expected).max() > 1.0
        tau_ct, tau_apd, tau_ign = laws(state, ref, Vdot)
        np.testing.assert_allclose(tau_ct, expected, rtol=0, atol=1e-10)
        np.testing.assert_allclose(tau_apd, expected, rtol=0, atol=1e-10)
        # ignoring the base is a real difference here (not a test that cannot fail)
        assert np.abs(tau_ign - expected).max() > 0.1


def _closed_loop(model, controller, q0, qd0):
    """RK4 on the forced-base arm (eq. 3.16); the control law is evaluated at every stage (continuous
    feedback), the plant uses M of eq. 2.13 (Jacobian sum) and the bias C v + n."""
    m = model.m

    def f(t, x):
        q, qd = x
        R, p, V, Vdot = base_motion(t)
        state = jaxvm.State(R=R, p=p, q=q, v=jnp.concatenate([V, qd]))
        tau = controller(state, t, Vdot)
        M = jaxvm.mass_matrix(model, q)
        b = jaxvm.bias_forces(model, state)[m:]
        qdd = jnp.linalg.solve(M[m:, m:], tau - b - M[m:, :m] @ Vdot)
        return qd, qdd

    def body(x, t):
        k1 = f(t, x)
        k2 = f(t + DT / 2, jax.tree_util.tree_map(lambda a, b: a + DT / 2 * b, x, k1))
        k3 = f(t + DT / 2, jax.tree_util.tree_map(lambda a, b: a + DT / 2 * b, x, k2))
        k4 = f(t + DT, jax.tree_util.tree_map(lambda a, b: a + DT * b, x, k3))
        x = jax.tree_util.tree_map(lambda a, b, c, d, e: a + DT / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4)
        return x, x[0]

    ts = jnp.arange(STEPS) * DT
    _, qs = jax.lax.scan(body, (q0, qd0), ts)
    return ts + DT, qs


@pytest.fixture(scope="module")
def loops(arm, path):
    """Computed torque in closed loop from the reference's start and from an offset (one compile)."""
    ctrl = control.tracking_controller(arm, "computed_torque")
    params = control.TrackingParams(path, OMEGA**2, 2 * OMEGA)
    run = jax.jit(jax.vmap(lambda dq0: _closed_loop(arm, lambda s, t, a: ctrl(params, s, t, a), path.q0 + dq0,
                                                    jnp.zeros(arm.n))), compiler_options=JIT_OPTIONS)
    offset = jnp.array([0.05, -0.03, 0.02])
    ts, qs = run(jnp.stack([jnp.zeros(arm.n), offset]))
    return ts[0], qs[0], qs[1], offset


def test_computed_torque_tracks_exactly_on_a_forced_base(path, loops):
    """Closed loop with the true dynamics reproduces the reference (integration error only)."""
    ts, qs, _, _ = loops
    err = np.abs(qs - jax.vmap(path)(ts)[0]).max()
    print(f"computed torque: max tracking error on the forced base {err:.2e} rad (RK4, h = {DT})")
    assert err < 1e-7


def test_computed_torque_error_is_the_closed_form_response(path, loops):
    """With kp = w^2, kd = 2 w every joint's error is ``e0 (1 + w t) exp(-w t)`` (e0' = 0)."""
    ts, _, qs, offset = loops
    err = np.asarray(qs - jax.vmap(path)(ts)[0])
    ts = np.asarray(ts)
    expected = np.asarray(offset)[None] * ((1 + OMEGA * ts) * np.exp(-OMEGA * ts))[:, None]
    dev = np.abs(err - expected).max()
    print(f"computed torque: deviation from the closed-form error response {dev:.2e} rad (e0 = 0.05)")
    assert dev < 1e-6


def test_tracking_controller_vmaps_and_rejects_unknown_law(arm, path):
    ctrl = control.tracking_controller(arm, "computed_torque")
    params = control.TrackingParams(path, OMEGA**2, 2 * OMEGA)
    rng = np.random.default_rng(0)
    states = jaxvm.State(R=jnp.tile(jnp.eye(3), (4, 1, 1)), p=jnp.zeros((4, 3)),
                         q=jnp.asarray(rng.normal(size=(4, 3))), v=jnp.asarray(rng.normal(size=(4, arm.nv))))
    ts = jnp.linspace(0.0, 1.5, 4)
    batched = jax.jit(jax.vmap(ctrl, in_axes=(None, 0, 0)), compiler_options=JIT_OPTIONS)(params, states, ts)
    single = jax.jit(ctrl, compiler_options=JIT_OPTIONS)
    for i in range(4):
        one = single(params, jax.tree_util.tree_map(lambda x, i=i: x[i], states), ts[i])
        np.testing.assert_allclose(batched[i], one, atol=1e-12)
    with pytest.raises(ValueError, match="law must be one of"):
        control.tracking_controller(arm, "pid")


# -- free-floating spacecraft ------------------------------------------------------------------
@pytest.fixture(scope="module")
def sc():
    model = presets.sc_3dof(F64)
    s = space.free_floating_state(model, jnp.eye(3), jnp.zeros(3), jnp.array([0.3, 0.5, 1.5]), jnp.zeros(3))
    return model, s


def test_resolved_rate_commands_the_end_effector_velocity(sc):
    """Rates from the generalized Jacobian move the end effector at gain * error on the free-floating
    system (base reaction included); the fixed-base Jacobian's rates miss by the base's reaction."""
    model, s = sc
    _, p_ee = jaxvm.end_effector_pose(model, s, "end_effector")
    target = p_ee + jnp.array([0.15, -0.1, -0.1])
    qdot = control.resolved_rate(model, s, target, "end_effector", gain=2.0, damping=0.0)
    moving = space.free_floating_state(model, s.R, s.p, s.q, qdot)  # base twist from zero momentum
    v_ee = jaxvm.end_effector_twist(model, moving, "end_effector", frame="world")[:3]
    np.testing.assert_allclose(v_ee, 2.0 * (target - p_ee), atol=1e-10)
    J = jaxvm.body_jacobian(model, s.q, "end_effector")
    R_ee, _ = jaxvm.end_effector_pose(model, s, "end_effector")
    qdot_fixed = jnp.linalg.solve(R_ee @ J[:3, model.m:], 2.0 * (target - p_ee))
    moving = space.free_floating_state(model, s.R, s.p, s.q, qdot_fixed)
    v_fixed = jaxvm.end_effector_twist(model, moving, "end_effector", frame="world")[:3]
    miss = float(jnp.linalg.norm(v_fixed - 2.0 * (target - p_ee)) / jnp.linalg.norm(2.0 * (target - p_ee)))
    print(f"fixed-base Jacobian misses the commanded EE velocity by {100 * miss:.1f}%")
    assert miss > 0.05


def test_resolved_rate_reaches_in_free_floating_simulation(sc):
    model, s = sc
    _, p_ee = jaxvm.end_effector_pose(model, s, "end_effector")
    target = p_ee + jnp.array([0.15, -0.1, -0.1])
    ctrl = control.resolved_rate_controller(model, "end_effector")
    params = control.ResolvedRateParams(target, jnp.asarray(2.0), jnp.asarray(10.0), jnp.asarray(1.0))

    def body(st, _):
        tau = jnp.concatenate([jnp.zeros(model.m), ctrl(params, st)])
        st = jaxvm.step(jaxvm.System.make(model), st, tau, 0.02)
        return st, jnp.linalg.norm(jaxvm.end_effector_pose(model, st, "end_effector")[1] - target)

    final, err = jax.jit(lambda st: jax.lax.scan(body, st, None, length=150), compiler_options=JIT_OPTIONS)(s)
    e0 = float(jnp.linalg.norm(p_ee - target))
    h = jaxvm.spatial_momentum(model, final)
    h_max = float(jnp.abs(h).max())
    print(f"resolved rate: EE error {e0:.3f} -> {float(err[-1]):.2e} m in 3 s; |momentum| {h_max:.1e}")
    assert float(err[-1]) < 2e-3 * e0
    assert h_max < 1e-5  # zero up to RKMK4 error: the base was never pushed
    assert float(jnp.linalg.norm(jaxvm.lie.so3_log(final.R))) > 1e-3  # and the base did turn


def test_station_keeping_returns_to_the_reference(sc):
    model, _ = sc
    R0 = jaxvm.lie.so3_exp(jnp.array([0.1, -0.05, 0.08]))
    s = jaxvm.State.make(model, R=R0, p=[0.1, -0.05, 0.08], q=[0.2, 0.5, -0.4],
                         v=jnp.asarray(np.random.default_rng(1).normal(size=model.nv) * 0.05), dtype=F64)
    q_ref = jnp.array([0.0, 0.4, -0.8])
    params = control.StationKeepingParams(jnp.eye(3), jnp.zeros(3), q_ref, jnp.asarray(520.0), jnp.asarray(520.0),
                                          jnp.array([30.0, 60.0, 30.0]), jnp.array([8.0, 40.0, 8.0]))
    ctrl = control.station_keeping_controller(model)

    def error(st):
        return jnp.concatenate([st.p, jaxvm.lie.so3_log(st.R), st.q - q_ref])

    def body(st, _):
        st = jaxvm.step(jaxvm.System.make(model), st, ctrl(params, st), 0.02)
        return st, jnp.abs(error(st)).max()

    final, err = jax.jit(lambda st: jax.lax.scan(body, st, None, length=400), compiler_options=JIT_OPTIONS)(s)
    e0 = float(jnp.abs(error(s)).max())
    print(f"station keeping: pose/joint error {e0:.3f} -> {float(err[-1]):.2e} in 8 s")
    assert float(err[-1]) < 1e-3 * e0


def test_to_action_scales_and_clips():
    np.testing.assert_allclose(control.to_action(jnp.array([5.0, -30.0, 0.0]), jnp.array([10.0, 10.0, 1.0])),
                               [0.5, -1.0, 0.0])
