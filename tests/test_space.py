"""Spacecraft-manipulators: DEM equivalence, free-floating conservation, reduced dynamics,
generalized Jacobian, reaction null space, MuJoCo with gravity off (thesis 2.5, ch. 6)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxvm
from jaxvm import dem, mjcf, presets, space
from tests.helpers import random_inertia, random_rotation


def random_space_manipulator(rng, n_joints):
    links = []
    for k in range(n_joints):
        mass = rng.uniform(1.0, 8.0)
        links.append(jaxvm.Link(
            f"link{k}", None if k == 0 else f"link{k - 1}", "revolute", axis=rng.normal(size=3), mass=mass,
            inertia=random_inertia(rng, mass), pos=rng.normal(size=3) * 0.4, rot=random_rotation(rng),
            anchor=rng.normal(size=3) * 0.1, com=rng.normal(size=3) * 0.2))
    base = jaxvm.BaseBody("spacecraft", rng.uniform(50, 150), random_inertia(rng, 100.0) * 3,
                          com=rng.normal(size=3) * 0.1)
    sites = [jaxvm.Site("ee", f"link{n_joints - 1}", pos=rng.normal(size=3) * 0.2)]
    return jaxvm.build_model("SE3", links, base_body=base, sites=sites, gravity=(0, 0, 0), dtype=jnp.float64)


def initial_state(rng, model, angular_momentum=0.0):
    R = jnp.asarray(random_rotation(rng))
    h0 = jnp.concatenate([jnp.zeros(3), angular_momentum * jnp.asarray(rng.normal(size=3))])
    return space.free_floating_state(model, R, jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=model.n)),
                                     0.5 * jnp.asarray(rng.normal(size=model.n)), h0)


def _rollout(model, state, taus, dt):
    return jax.jit(lambda s, u: jaxvm.rollout(jaxvm.System.make(model), s, u, dt))(state, taus)


@pytest.mark.parametrize("n_joints,h", [(3, 0.0), (5, 2.0), (7, 0.0)])
def test_dem_matches_the_free_floating_model(n_joints, h):
    rng = np.random.default_rng(n_joints)
    model = random_space_manipulator(rng, n_joints)
    dem_model = dem.from_space_manipulator(model, "ee")
    state = initial_state(rng, model, angular_momentum=h)
    dem_state = dem.to_dem_state(model, state)
    # same state, same energy, same end effector
    np.testing.assert_allclose(jaxvm.kinetic_energy(dem_model, dem_state), jaxvm.kinetic_energy(model, state),
                               rtol=1e-12)
    np.testing.assert_allclose(jaxvm.end_effector_pose(dem_model, dem_state, "dem_end_effector")[1],
                               jaxvm.end_effector_pose(model, state, "ee")[1], atol=1e-12)
    dt, T = 1e-3, 5000
    tau_q = jnp.asarray(np.repeat(rng.normal(size=(50, n_joints)), T // 50, axis=0))
    _, full = _rollout(model, state, jnp.concatenate([jnp.zeros((T, 6)), tau_q], -1), dt)
    _, eq = _rollout(dem_model, dem_state, jnp.concatenate([jnp.zeros((T, 3)), tau_q], -1), dt)
    assert float(jnp.abs(full.q - eq.q).max()) < 1e-9
    assert float(jnp.abs(full.R - eq.R).max()) < 1e-9
    last = jax.tree_util.tree_map(lambda x: x[-1], full)
    last_dem = jax.tree_util.tree_map(lambda x: x[-1], eq)
    np.testing.assert_allclose(jaxvm.end_effector_pose(dem_model, last_dem, "dem_end_effector")[1],
                               jaxvm.end_effector_pose(model, last, "ee")[1], atol=1e-9)
    back = dem.from_dem_state(model, last_dem)
    np.testing.assert_allclose(back.v, last.v, atol=1e-9)
    np.testing.assert_allclose(back.p, last.p, atol=1e-9)


def test_free_floating_conservation():
    rng = np.random.default_rng(11)
    model = random_space_manipulator(rng, 6)
    state = initial_state(rng, model, angular_momentum=1.0)
    h0 = jaxvm.spatial_momentum(model, state)
    E0 = jaxvm.kinetic_energy(model, state)
    com0, _ = space.system_com(model, state)
    # a torque-free 4 s flight: energy and momentum are conserved
    _, traj = _rollout(model, state, jnp.zeros((4000, model.nv)), 1e-3)
    h = jax.vmap(lambda s: jaxvm.spatial_momentum(model, s))(traj)
    E = jax.vmap(lambda s: jaxvm.kinetic_energy(model, s))(traj)
    com = jax.vmap(lambda s: space.system_com(model, s)[0])(traj)
    vcom = jax.vmap(lambda s: space.system_com_velocity(model, s))(traj)
    assert float(jnp.abs(h[:, :3]).max()) < 1e-10  # linear momentum stays zero
    assert float(jnp.abs(vcom).max()) < 1e-10
    assert float(jnp.abs(com - com0).max()) < 1e-10
    np.testing.assert_allclose(h[:, 3:], jnp.broadcast_to(h0[3:], h[:, 3:].shape), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(E, jnp.full_like(E, E0), rtol=1e-10)


def test_reduced_dynamics_agree_with_the_full_model():
    rng = np.random.default_rng(5)
    model = random_space_manipulator(rng, 4)
    full, reduced = jaxvm.System.make(model), jaxvm.System.make(model, reduced=True)
    for h in (0.0, 1.5):
        state = initial_state(rng, model, angular_momentum=h)
        tau = jnp.asarray(rng.normal(size=model.n))
        vdot = jaxvm.forward_dynamics(model, state, jnp.concatenate([jnp.zeros(6), tau]))
        Vdot, qddot = space.reduced_forward_dynamics(model, state, tau)
        np.testing.assert_allclose(qddot, vdot[6:], atol=1e-11)
        np.testing.assert_allclose(Vdot, vdot[:6], atol=1e-11)
        # the reduced step reproduces the full rollout
        s_full, s_red = state, state
        step_full = jax.jit(lambda s, tau=tau: jaxvm.step(full, s, jnp.concatenate([jnp.zeros(6), tau]), 1e-3))
        step_red = jax.jit(lambda s, tau=tau: jaxvm.step(reduced, s, tau, 1e-3))
        for _ in range(200):
            s_full, s_red = step_full(s_full), step_red(s_red)
        np.testing.assert_allclose(s_red.q, s_full.q, atol=1e-10)
        np.testing.assert_allclose(s_red.R, s_full.R, atol=1e-10)
    # eq. (2.85) with its inverse restored, against an independent Schur complement
    M = np.asarray(jaxvm.mass_matrix(model, state.q))
    np.testing.assert_allclose(space.reduced_mass_matrix(model, state.q),
                               M[6:, 6:] - M[6:, :6] @ np.linalg.solve(M[:6, :6], M[:6, 6:]), atol=1e-12)
    # zero momentum: the reduced Lagrangian 1/2 qdot^T M_r qdot (eqs. 2.86, 2.87) governs the joints
    state = initial_state(rng, model, 0.0)
    qd = state.v[6:]
    Cr = space.reduced_coriolis_matrix(model, state.q, qd)
    Mr = space.reduced_mass_matrix(model, state.q)
    qdd = jnp.linalg.solve(Mr, tau - Cr @ qd)
    _, qdd_full = space.reduced_forward_dynamics(model, state, tau)
    np.testing.assert_allclose(qdd, qdd_full, atol=1e-10)


def test_generalized_jacobian_predicts_the_end_effector_twist():
    rng = np.random.default_rng(7)
    model = random_space_manipulator(rng, 5)
    for h in (0.0, 2.0):
        state = initial_state(rng, model, angular_momentum=h)
        h0 = jaxvm.spatial_momentum(model, state)
        J_star, drift = space.generalized_jacobian(model, state, "ee", h0)
        predicted = J_star @ state.v[6:] + drift
        np.testing.assert_allclose(predicted, jaxvm.end_effector_twist(model, state, "ee"), atol=1e-12)
        # and from the simulated motion: finite difference of the end-effector pose
        dt = 1e-5
        tau = jnp.zeros(model.nv)
        plus = jaxvm.step(jaxvm.System.make(model), state, tau, dt)
        minus = jaxvm.step(jaxvm.System.make(model), state, tau, -dt)
        (Rp, pp), (Rm, pm) = (jaxvm.end_effector_pose(model, s, "ee") for s in (plus, minus))
        R0, _ = jaxvm.end_effector_pose(model, state, "ee")
        v_fd = R0.T @ (pp - pm) / (2 * dt)
        w_fd = jaxvm.lie.so3_log(Rm.T @ Rp) / (2 * dt)
        np.testing.assert_allclose(jnp.concatenate([v_fd, w_fd]), predicted, atol=1e-7)


def test_reaction_null_space_leaves_the_attitude_fixed():
    rng = np.random.default_rng(9)
    model = random_space_manipulator(rng, 5)
    state = initial_state(rng, model, 0.0)
    N = space.reaction_null_space(model, state.q)
    assert N.shape == (5, 2)
    np.testing.assert_allclose(N.T @ N, np.eye(2), atol=1e-12)
    u = jnp.asarray(rng.normal(size=5))

    def rates(q):  # joint rates in the reaction null space: the projector N N^T is smooth in q
        Nq = space.reaction_null_space(model, q)
        return Nq @ (Nq.T @ u)

    def base_rate(R, p, q):
        return space.base_twist_from_momentum(model, R, p, q, rates(q), jnp.zeros(6))

    rates, base_rate = jax.jit(rates), jax.jit(base_rate)  # 500 eager evaluations cost a minute
    R, p, q = state.R, state.p, state.q
    R0 = R
    dt = 1e-2
    for _ in range(100):  # kinematic RK4 on (p, q); the attitude must not move
        V = base_rate(R, p, q)
        assert float(jnp.abs(V[3:]).max()) < 1e-11
        k1 = rates(q)
        k2 = rates(q + 0.5 * dt * k1)
        k3 = rates(q + 0.5 * dt * k2)
        k4 = rates(q + dt * k3)
        p = p + dt * (R @ V[:3])
        q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert float(jnp.abs(q - state.q).max()) > 0.1  # the arm really moved
    np.testing.assert_allclose(R, R0, atol=1e-12)


def test_free_floating_model_matches_mujoco_with_gravity_off():
    model = presets.sc_3dof(dtype=jnp.float64)
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model))
    assert np.allclose(mj.opt.gravity, 0)
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = 1e-3
    d = mujoco.MjData(mj)
    rng = np.random.default_rng(3)
    state = initial_state(rng, model, 0.5)
    d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(model, state)
    tau_q = np.array([0.5, -0.3, 0.2])
    d.qfrc_applied[6:] = tau_q
    final, _ = _rollout(model, state, jnp.tile(jnp.concatenate([jnp.zeros(6), jnp.asarray(tau_q)]), (1000, 1)), 1e-3)
    for _ in range(1000):
        mujoco.mj_step(mj, d)
    qpos, _ = mjcf.to_mujoco_state(model, final)
    np.testing.assert_allclose(qpos[7:], d.qpos[7:], atol=1e-6)
    np.testing.assert_allclose(qpos[:3], d.qpos[:3], atol=1e-6)
    R_mj = np.zeros(9)
    mujoco.mju_quat2Mat(R_mj, d.qpos[3:7])
    np.testing.assert_allclose(np.asarray(final.R), R_mj.reshape(3, 3), atol=1e-6)


def test_presets():
    sc = presets.sc_3dof()
    assert sc.n == 3 and float(jnp.sum(sc.body_mass)) == pytest.approx(130.0)
    assert float(sc.body_mass[0]) == pytest.approx(105.0)  # spacecraft + welded 5 kg mast
    sat = presets.satellite_iiwa7()
    assert sat.n == 7 and float(jnp.sum(sat.body_mass[1:])) == pytest.approx(17.5)
    for model in (sc, sat):
        d = dem.from_space_manipulator(model.astype(jnp.float64), "end_effector")
        assert d.base == "SO3" and d.n == model.n


def test_dem_rejects_trees_and_prismatic_joints():
    rng = np.random.default_rng(0)
    from tests.helpers import random_model

    with pytest.raises(ValueError, match="serial chain"):
        dem.from_space_manipulator(random_model(rng, parents=(None, 0, 0), prismatic=()))
    with pytest.raises(ValueError, match="revolute"):
        dem.from_space_manipulator(random_model(rng, parents=(None, 0, 1), prismatic=(1,)))


def test_free_floating_model_matches_mjx_with_gravity_off():
    from mujoco import mjx

    from tests.test_mujoco import JIT_OPTIONS

    model = presets.sc_3dof(dtype=jnp.float64)
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model, geoms=False))
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = 2e-3
    mx = mjx.put_model(mj)
    state = initial_state(np.random.default_rng(4), model, 0.5)
    qpos, qvel = mjcf.to_mujoco_state(model, state)
    tau = jnp.concatenate([jnp.zeros(6), jnp.array([0.5, -0.3, 0.2])])
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), qfrc_applied=tau)
    steps = 20
    out = jax.jit(lambda d: jax.lax.fori_loop(0, steps, lambda i, d: mjx.step(mx, d), d),
                  compiler_options=JIT_OPTIONS)(dx)
    system = jaxvm.System.make(model, integrator="rk4")
    ours = jax.jit(lambda s: jaxvm.rollout(system, s, jnp.tile(tau, (steps, 1)), 2e-3)[0],
                   compiler_options=JIT_OPTIONS)(state)
    theirs = mjcf.from_mujoco_state(model, np.asarray(out.qpos), np.asarray(out.qvel), dtype=jnp.float64)
    assert float(jnp.abs(ours.q - state.q).max()) > 1e-3  # it moved
    np.testing.assert_allclose(theirs.q, ours.q, atol=1e-9)
    np.testing.assert_allclose(theirs.p, ours.p, atol=1e-9)
    # attitude and velocities: MJX 3.x's RK4 moved the quaternion by one averaged exponential (2nd
    # order, up to 1e-7 here); MJX 4.1 agrees to round-off (tests/test_mjx.py)
    np.testing.assert_allclose(theirs.R, ours.R, atol=1e-7)
    np.testing.assert_allclose(theirs.v, ours.v, atol=1e-7)
    assert float(jnp.abs(jaxvm.spatial_momentum(model, theirs)[:3]).max()) < 1e-9
