"""The base groups C(1), helical H(z, p) and pseudo-planar Y(z, p) of thesis Tables 2.1-2.2
against MuJoCo C, in float64.

MuJoCo has no screw joint. The MuJoCo model of :func:`jaxvm.to_mjcf` spans the same motions with
root slides and a z hinge (C1: slide z + hinge z; pseudo-planar: slides x, y, z + hinge z) and,
for the screw, the joint equality ``z = p yaw``. MuJoCo enforces that equality as a soft
constraint, so the oracle is MuJoCo's unconstrained ``M`` and ``qfrc_bias`` restricted to the
constraint's tangent space: with ``qvel = G v`` (v jaxvm's velocity, G of full column rank and
``G^T J_eq^T = 0``)::

    M_jaxvm = G^T M_mj G,     bias_jaxvm = G^T (qfrc_bias + M_mj Gdot v)

(project ``M_mj qacc + qfrc_bias = qfrc + J_eq^T lambda`` with ``qacc = G vdot + Gdot v``),
exact: no constraint softness enters. The 1 s rollout is that reduced MuJoCo ODE, integrated in
MuJoCo's coordinates by SciPy's DOP853 at tolerance 1e-13, against ``jaxvm.rollout`` (RK4,
dt = 5e-4). For C1 no constraint is needed and ``G`` is the identity.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxvm
from jaxvm import mjcf, properties
from tests.helpers import mj_forward

GROUPS = {"C1": 0.0, "helical": 0.35, "pseudo_planar": -0.2}
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _rotated_box(rng, mass):
    x, y, z = rng.uniform(0.1, 0.6, size=3)
    d = mass * np.array([y * y + z * z, x * x + z * z, x * x + y * y]) / 12
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, _unit(rng.normal(size=4)))
    R = R.reshape(3, 3)
    return R @ np.diag(d) @ R.T, R


def _unit(x):
    return x / np.linalg.norm(x)


def group_model(base, seed=0):
    """A 3-joint tree (revolute, prismatic, revolute; one branch) on the base group ``base``."""
    rng = np.random.default_rng(seed)
    links = []
    for k, (parent, joint) in enumerate(((None, "revolute"), (0, "prismatic"), (0, "revolute"))):
        J, R = _rotated_box(rng, 1.0)
        links.append(jaxvm.Link(f"l{k}", None if parent is None else f"l{parent}", joint, axis=rng.normal(size=3),
                                mass=rng.uniform(0.5, 1.5), inertia=J, pos=rng.normal(size=3) * 0.3, rot=R,
                                anchor=rng.normal(size=3) * 0.1, com=rng.normal(size=3) * 0.1))
    J, _ = _rotated_box(rng, 6.0)
    body = jaxvm.BaseBody("vehicle", 6.0, J, com=rng.normal(size=3) * 0.1)
    return jaxvm.build_model(base, links, base_body=body, dtype=jnp.float64, base_pitch=GROUPS[base])


def group_state(model, rng, speed=0.7):
    """A state in the subgroup: R = Rz(yaw), p in the group's translations."""
    yaw = rng.uniform(-2, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    p = {"C1": np.array([0, 0, rng.normal()]), "helical": np.array([0, 0, model.base_pitch * yaw]),
         "pseudo_planar": np.array([*rng.normal(size=2), model.base_pitch * yaw])}[model.base]
    return jaxvm.State.make(model, R=R, p=p, q=rng.normal(size=model.n), v=speed * rng.normal(size=model.nv))


def velocity_map(model, yaw, v):
    """G (qvel = G v) and Gdot v, written out by hand for the MuJoCo joints of to_mjcf."""
    n, pitch = model.n, model.base_pitch
    c, s = np.cos(yaw), np.sin(yaw)
    if model.base == "C1":  # [v_z, w_z] are MuJoCo's slide z and hinge rates (R = Rz leaves z alone)
        return np.eye(model.nv), np.zeros(model.nv)
    if model.base == "helical":  # qvel = [p w, w, qdot]
        G = np.zeros((n + 2, n + 1))
        G[0, 0], G[1, 0] = pitch, 1.0
        G[2:, 1:] = np.eye(n)
        return G, np.zeros(n + 2)
    # pseudo_planar: qvel = [Rz2 (v_x, v_y), p w, w, qdot]
    G = np.zeros((n + 4, n + 3))
    G[:2, :2] = [[c, -s], [s, c]]
    G[2, 2], G[3, 2] = pitch, 1.0
    G[4:, 3:] = np.eye(n)
    Gdv = np.zeros(n + 4)
    Gdv[:2] = v[2] * np.array([[-s, -c], [c, -s]]) @ v[:2]
    return G, Gdv


def reduced_mj_acceleration(model, mj, qpos, qvel, v):
    """jaxvm's vdot from MuJoCo's M and qfrc_bias on the constraint's tangent space (tau = 0)."""
    d, M_mj = mj_forward(mj, qpos, qvel)
    yaw = qpos[model.m] if model.base != "C1" else qpos[1]
    G, Gdv = velocity_map(model, yaw, v)
    return np.linalg.solve(G.T @ M_mj @ G, -G.T @ (d.qfrc_bias + M_mj @ Gdv))


@pytest.mark.parametrize("base", list(GROUPS))
def test_group_matches_mujoco(base):
    """M, bias forces and forward dynamics to 1e-10 of MuJoCo C; to_mjcf/from_mjcf round trip;
    a 1 s rollout to 1e-10 of MuJoCo's reduced ODE; Mdot - 2C skew; energy conserved."""
    rng = np.random.default_rng(list(GROUPS).index(base))
    model = group_model(base, seed=list(GROUPS).index(base))
    xml = jaxvm.to_mjcf(model, geoms=False)
    mj = mujoco.MjModel.from_xml_string(xml)
    assert mj.neq == (base != "C1") and mj.nv == model.nv + (base != "C1")

    # H of eq. (2.4): the screw column (0, 0, p, 0, 0, 1)
    col = np.zeros(6)
    col[[2, 5]] = model.base_pitch, 1.0
    np.testing.assert_array_equal(model.H[:, -1], col)

    state = group_state(model, rng)
    qpos, qvel = mjcf.to_mujoco_state(model, state)
    back = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    for k in ("R", "p", "q", "v"):
        np.testing.assert_allclose(getattr(back, k), getattr(state, k), rtol=0, atol=1e-14)
    d, M_mj = mj_forward(mj, qpos, qvel)
    np.testing.assert_allclose(d.xpos[1], state.p, rtol=0, atol=1e-14)  # the screw puts the base where jaxvm has it
    np.testing.assert_allclose(d.xmat[1], np.asarray(state.R).ravel(), rtol=0, atol=1e-14)
    v = np.asarray(state.v)
    G, Gdv = velocity_map(model, np.arctan2(state.R[1, 0], state.R[0, 0]), v)
    np.testing.assert_allclose(G @ v, qvel, rtol=0, atol=1e-14)
    errors = {}
    # the unrolled implementation once, on the group with both unit and screw columns
    for impl in ("dense", "unrolled") if base == "pseudo_planar" else ("dense",):
        M, bias, vdot = jax.jit(lambda s, impl=impl: (
            jaxvm.mass_matrix(model, s.q, impl=impl), jaxvm.bias_forces(model, s, impl=impl),
            jaxvm.forward_dynamics(model, s, jnp.zeros(model.nv), impl=impl)), compiler_options=JIT_OPTIONS)(state)
        errors[f"M_{impl}"] = np.abs(M - G.T @ M_mj @ G).max()
        errors[f"bias_{impl}"] = np.abs(bias - G.T @ (d.qfrc_bias + M_mj @ Gdv)).max()
        errors[f"vdot_{impl}"] = np.abs(vdot - reduced_mj_acceleration(model, mj, qpos, qvel, v)).max()

    @jax.jit
    def coriolis(s):
        C = jaxvm.coriolis_matrix(model, s.q, s.v, "lagrange")
        H = jnp.asarray(model.H)
        base_block = H.T @ jaxvm.lie.coad_skew(jaxvm.system_momentum(model, s.q, s.v)) @ H
        return (C @ s.v + jaxvm.gravity(model, s.g0b, s.q), base_block, properties.skew_residual(model, s.q, s.v),
                jaxvm.total_energy(model, s))

    Cv_n, base_block, skew, E0 = coriolis(state)
    errors["Cv_n"] = np.abs(Cv_n - G.T @ (d.qfrc_bias + M_mj @ Gdv)).max()
    # the base block of the Table 2.2 Coriolis matrix is zero for the abelian C1 and H, not for Y
    assert (np.abs(np.asarray(base_block)).max() > 0.1) == (base == "pseudo_planar"), base_block
    errors["skew"] = float(skew)
    print(f"\n{base} (p = {model.base_pitch}): " + ", ".join(f"{k}={e:.1e}" for k, e in errors.items()))
    assert max(errors.values()) < 1e-10, errors

    # from_mjcf reads the group (and the pitch, from the equality's polycoef) back
    again = jaxvm.from_mjcf(xml, dtype=jnp.float64)
    assert (again.base, again.base_pitch) == (base, model.base_pitch)
    for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(model), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)

    # 1 s: jaxvm RK4 at dt = 5e-4 against MuJoCo's reduced ODE (DOP853, tolerance 1e-13)
    system = jaxvm.System.make(model, integrator="rk4", impl="dense")
    roll = jax.jit(lambda s: jaxvm.rollout(system, s, jnp.zeros((2000, model.nv)), 5e-4)[0],
                   compiler_options=JIT_OPTIONS)
    final = roll(state)
    nq = len(qpos)
    k = model.m - (base == "C1")  # MuJoCo's yaw coordinate index (C1: [z, yaw])

    def ode(_, y):
        qp, qv = y[:nq], y[nq:]
        yaw = qp[k]
        G, _ = velocity_map(model, yaw, np.zeros(model.nv))
        vv = np.linalg.lstsq(G, qv, rcond=None)[0]
        vd = reduced_mj_acceleration(model, mj, qp, qv, vv)
        G, Gdv = velocity_map(model, yaw, vv)
        return np.concatenate([qv, G @ vd + Gdv])

    sol = solve_ivp(ode, (0.0, 1.0), np.concatenate([qpos, qvel]), method="DOP853", rtol=1e-13, atol=1e-13)
    ref = mjcf.from_mujoco_state(model, sol.y[:nq, -1], sol.y[nq:, -1], dtype=jnp.float64)
    assert np.abs(np.asarray(final.q - state.q)).max() > 0.1  # it moved
    roll_err = {k: float(np.abs(np.asarray(getattr(final, k)) - np.asarray(getattr(ref, k))).max())
                for k in ("R", "p", "q", "v")}
    E0, E1 = float(E0), float(coriolis(final)[3])
    print(f"rollout {base}: " + ", ".join(f"{k}={e:.1e}" for k, e in roll_err.items()), f"energy drift={E1 - E0:.1e}")
    assert max(roll_err.values()) < 1e-10, roll_err
    assert abs(E1 - E0) < 1e-10 * max(1.0, abs(E0)), (E0, E1)


def test_pitch_validation():
    """The pitch belongs to the screw groups only; it must be a finite number."""
    with pytest.raises(ValueError, match="base_pitch is defined for the groups"):
        jaxvm.selection_matrix("SE3", 0.1)
    with pytest.raises(ValueError, match="base_pitch must be finite"):
        jaxvm.selection_matrix("helical", np.inf)
    with pytest.raises(ValueError, match="base_pitch is defined"):
        jaxvm.build_model("C1", [], dtype=jnp.float64, base_pitch=0.2)
    np.testing.assert_array_equal(jaxvm.selection_matrix("pseudo_planar", 0.5),
                                  [[1, 0, 0], [0, 1, 0], [0, 0, 0.5], [0, 0, 0], [0, 0, 0], [0, 0, 1]])
    # with p = 0 the screw groups are SO(2) and SE(2)
    np.testing.assert_array_equal(jaxvm.selection_matrix("helical"), jaxvm.selection_matrix("SO2"))
    np.testing.assert_array_equal(jaxvm.selection_matrix("pseudo_planar"), jaxvm.selection_matrix("SE2"))
