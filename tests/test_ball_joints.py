"""Ball (spherical) joints in the arm, configuration on SO(3) (jaxvm.model), in float64.

The systems: hinge - ball - hinge (:data:`CHAIN`) on an SE(3) base, and the tree of
tests/helpers.BALL_TREE (that chain plus a second ball on the first body, with a slide after it)
on a fixed base; ball centres away from the body origins. Oracles:

* MuJoCo C on the model of ``jaxvm.to_mjcf`` (ball joints with ``pos`` = anchor): ``mj_fullM``
  for M, ``qfrc_bias``, ``mj_forward``'s qacc under an applied ``qfrc_applied`` for the forward
  dynamics; a 1 s rollout against MuJoCo's ODE integrated in its own coordinates (quaternions,
  ``q' = q (0, w) / 2``) by SciPy's DOP853 at tolerance 1e-13, and against ``mj_step`` with RK4;
* Pinocchio with ``JointModelSpherical`` (tests/pinocchio_model.py): crba, rnea, aba,
  nonLinearEffects, computeGeneralizedGravity;
* the structure: ``C v + n`` = RNEA's bias for both Coriolis forms, ``Mdot`` (Proposition 2.1 on
  the ball's local coordinates) against a central difference of M along the motion
  ``Q exp(t w)``, ``Mdot - 2C`` skew for ``form="skew"`` and ``v^T (Mdot - 2C) v = 0`` for
  ``form="lagrange"``; energy conservation of the free rollout; ``jax.grad`` through a rollout
  against central finite differences; the integrators' orders on SO(3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

import jaxvm
from jaxvm import mjcf, properties
from tests.helpers import BALL_TREE, mj_forward, random_ball_model, random_ball_state, random_rotation
from tests.pinocchio_model import to_pinocchio

JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
CHAIN = ((None, "revolute"), (0, "ball"), (1, "revolute"))
SYSTEMS = {"SE3": CHAIN, "fixed": BALL_TREE}  # base: joints


def _max(a, b):
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)), initial=0.0))


def _along(model, state, t):
    """The state moved by t along its own joint velocity: q + t qdot, Q exp(t w)."""
    qd, w = jaxvm.integrate.joint_rates(model, state.v)
    return jaxvm.State(R=state.R, p=state.p, q=state.q + t * qd, v=state.v,
                       ball_R=jaxvm.lie.so3_right_exp(state.ball_R, t * w))


def _mj_ode(mj):
    """MuJoCo C's equations of motion in its own coordinates, unforced: qvel' = mj_forward's qacc,
    hinge/slide qpos' = qvel, quaternions q' = q (0, w) / 2 (w local: the ball's child frame, the
    free joint's body frame), the free joint's position' = its (world) linear qvel."""
    d = mujoco.MjData(mj)

    def ode(_, y):
        d.qpos[:], d.qvel[:] = y[:mj.nq], y[mj.nq:]
        mujoco.mj_forward(mj, d)
        dq = np.zeros(mj.nq)
        for j in range(mj.njnt):
            a, v, jt = mj.jnt_qposadr[j], mj.jnt_dofadr[j], int(mj.jnt_type[j])
            if jt == int(mujoco.mjtJoint.mjJNT_FREE):
                dq[a:a + 3] = d.qvel[v:v + 3]
                a, v = a + 3, v + 3
            if jt in (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)):
                out = np.zeros(4)
                mujoco.mju_mulQuat(out, d.qpos[a:a + 4], np.concatenate([[0.0], d.qvel[v:v + 3]]))
                dq[a:a + 4] = 0.5 * out
            else:
                dq[a] = d.qvel[v]
        return np.concatenate([dq, d.qacc])

    return ode


@pytest.mark.parametrize("base", list(SYSTEMS))
def test_ball_joints_match_mujoco(base):
    """M, bias and forward dynamics to 1e-10 of MuJoCo C; qpos/qvel and to_mjcf/from_mjcf round
    trips; C v + n, Mdot, skew symmetry; a 1 s rollout to 1e-10 of MuJoCo's ODE; energy."""
    rng = np.random.default_rng(["SE3", "fixed"].index(base))
    model = random_ball_model(rng, base, SYSTEMS[base])
    nb = sum(t == "ball" for _, t in SYSTEMS[base])
    assert (model.n, model.nb) == (len(SYSTEMS[base]), nb) and model.nv == model.m + model.n - nb + 3 * nb
    xml = jaxvm.to_mjcf(model, geoms=False)
    mj = mujoco.MjModel.from_xml_string(xml)
    assert (mj.nq, mj.nv) == (model.nv + model.nb + (base == "SE3"), model.nv)
    state = random_ball_state(rng, model)

    # qpos/qvel round trip; MuJoCo puts every body where jaxvm has it
    qpos, qvel = mjcf.to_mujoco_state(model, state)
    back = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    for k in ("R", "p", "q", "v", "ball_R"):
        assert _max(getattr(back, k), getattr(state, k)) < 1e-14, k
    d, M_mj = mj_forward(mj, qpos, qvel)
    R, p = jaxvm.world_link_poses(model, state)
    ids = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, nm) for nm in model.body_names[1:]]
    assert _max(d.xpos[ids], p[1:]) < 1e-13 and _max(d.xmat[ids], np.asarray(R[1:]).reshape(-1, 9)) < 1e-13

    # to_mjcf -> from_mjcf reads the ball joints back
    again = jaxvm.from_mjcf(xml, dtype=jnp.float64)
    assert again.joint_types == model.joint_types and again.parent == model.parent
    for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(model), strict=True):
        assert _max(a, b) < 1e-12

    @jax.jit
    def evaluate(s, tau):
        C_l = jaxvm.coriolis_matrix(model, s.q, s.v, "lagrange", ball_R=s.ball_R)
        C_s = jaxvm.coriolis_matrix(model, s.q, s.v, "skew", ball_R=s.ball_R)
        Mdot = jnp.einsum("kij,k->ij", jaxvm.mass_matrix_derivatives(model, s.q, s.ball_R), s.v[model.m:])
        return dict(M=jaxvm.mass_matrix(model, s.q, ball_R=s.ball_R), bias=jaxvm.bias_forces(model, s),
                    vdot=jaxvm.forward_dynamics(model, s, tau), n=jaxvm.gravity(model, s, s.q),
                    C_l=C_l, C_s=C_s, Mdot=Mdot, E=jaxvm.total_energy(model, s),
                    Mdot_properties=properties.mass_matrix_dot(model, s.q, s.v, ball_R=s.ball_R),
                    skew_residual=properties.skew_residual(model, s.q, s.v, ball_R=s.ball_R),
                    power_residual=properties.power_residual(model, s.q, s.v, ball_R=s.ball_R))

    qfrc = rng.normal(size=mj.nv) * 3
    T = mjcf.velocity_transform(model, state)
    tau = np.linalg.solve(T.T, qfrc)  # qfrc = T^T tau (power is invariant)
    r = evaluate(state, jnp.asarray(tau))
    d2 = mujoco.MjData(mj)
    d2.qpos[:], d2.qvel[:], d2.qfrc_applied[:] = qpos, qvel, qfrc
    mujoco.mj_forward(mj, d2)
    M_ours, bias_mj = mjcf.to_mujoco_dynamics(model, state)
    v = np.asarray(state.v)
    h = 1e-5
    plus, minus = evaluate(_along(model, state, h), jnp.asarray(tau)), evaluate(_along(model, state, -h), tau)
    N_s, N_l = r["Mdot"] - 2 * r["C_s"], r["Mdot"] - 2 * r["C_l"]
    errors = {
        "M": _max(M_ours, M_mj), "M_raw": _max(T.T @ r["M"] @ T, M_mj), "bias": _max(bias_mj, d.qfrc_bias),
        "vdot": _max(r["vdot"], T @ d2.qacc + mjcf.velocity_transform_rate(model, state)),
        "Cv_n_lagrange": _max(r["C_l"] @ v + r["n"], r["bias"]), "Cv_n_skew": _max(r["C_s"] @ v + r["n"], r["bias"]),
        "skew": _max(N_s, -N_s.T), "power_lagrange": abs(float(v @ N_l @ v)),
        "properties_Mdot": _max(r["Mdot_properties"], r["Mdot"]), "properties_skew": float(r["skew_residual"]),
        "properties_power": abs(float(r["power_residual"])),
    }
    Mdot_fd = (plus["M"] - minus["M"]) / (2 * h)
    print(f"\nball joints on {base}: " + ", ".join(f"{k}={e:.1e}" for k, e in errors.items()),
          f"Mdot vs central difference={_max(r['Mdot'], Mdot_fd):.1e}")
    assert max(errors.values()) < 1e-10, errors
    assert _max(r["Mdot"], Mdot_fd) < 1e-8
    assert _max(N_l, -N_l.T) > 1e-2  # the Lagrange form is a valid C, but not the skew one

    # 1 s: jaxvm RKMK4 at dt = 5e-4 against MuJoCo's ODE (DOP853, 1e-13) and against mj_step RK4
    dt, steps = 5e-4, 2000
    system = jaxvm.System.make(model, integrator="rkmk4")
    final = jax.jit(lambda s: jaxvm.rollout(system, s, jnp.zeros((steps, model.nv)), dt)[0],
                    compiler_options=JIT_OPTIONS)(state)
    sol = solve_ivp(_mj_ode(mj), (0.0, dt * steps), np.concatenate([qpos, qvel]), method="DOP853", rtol=1e-13,
                    atol=1e-13)
    ref = mjcf.from_mujoco_state(model, sol.y[:mj.nq, -1], sol.y[mj.nq:, -1], dtype=jnp.float64)
    mj.opt.timestep, mj.opt.integrator = dt, mujoco.mjtIntegrator.mjINT_RK4
    d3 = mujoco.MjData(mj)
    d3.qpos[:], d3.qvel[:] = qpos, qvel
    for _ in range(steps):
        mujoco.mj_step(mj, d3)
    step_ref = mjcf.from_mujoco_state(model, d3.qpos, d3.qvel, dtype=jnp.float64)
    fields = ("R", "p", "q", "v", "ball_R")
    roll = {k: _max(getattr(final, k), getattr(ref, k)) for k in fields}
    roll_step = {k: _max(getattr(final, k), getattr(step_ref, k)) for k in fields}
    E0, E1 = float(r["E"]), float(evaluate(final, jnp.zeros(model.nv))["E"])
    print("rollout vs DOP853: " + ", ".join(f"{k}={e:.1e}" for k, e in roll.items()),
          "| vs mj_step RK4: " + ", ".join(f"{k}={e:.1e}" for k, e in roll_step.items()),
          f"| energy drift {E1 - E0:.1e}")
    assert _max(final.ball_R, state.ball_R) > 0.1  # the balls turned
    assert max(roll.values()) < 1e-10, roll
    assert max(roll_step.values()) < 1e-8, roll_step
    assert abs(E1 - E0) < 1e-10 * max(1.0, abs(E0)), (E0, E1)
    orth = np.swapaxes(np.asarray(final.ball_R), -1, -2) @ np.asarray(final.ball_R) - np.eye(3)
    assert np.abs(orth).max() < 1e-14


def test_ball_joints_match_pinocchio():
    """M, RNEA, ABA, nonlinear effects and gravity against Pinocchio's JointModelSpherical."""
    rng = np.random.default_rng(7)
    for base in ("SE3", "fixed"):
        model = random_ball_model(rng, base)
        state = random_ball_state(rng, model)
        ps = to_pinocchio(model, state)
        pm, data, q = ps.model, ps.model.createData(), ps.configuration(state)
        assert (pm.nq, pm.nv) == (model.nv + model.nb + (base == "SE3"), model.nv)
        v, a, tau = np.asarray(state.v), rng.normal(size=model.nv), rng.normal(size=model.nv) * 5
        r = jax.jit(lambda s, a, tau, model=model: dict(
            M=jaxvm.mass_matrix(model, s.q, ball_R=s.ball_R), tau=jaxvm.inverse_dynamics(model, s, a),
            vdot=jaxvm.forward_dynamics(model, s, tau), bias=jaxvm.bias_forces(model, s),
            n=jaxvm.gravity(model, s, s.q)), compiler_options=JIT_OPTIONS)(state, jnp.asarray(a), jnp.asarray(tau))
        M_pin = pin.crba(pm, data, q)
        errors = {"M": _max(r["M"], np.triu(M_pin) + np.triu(M_pin, 1).T),
                  "rnea": _max(r["tau"], pin.rnea(pm, data, q, v, a)),
                  "aba": _max(r["vdot"], pin.aba(pm, data, q, v, tau)),
                  "nle": _max(r["bias"], pin.nonLinearEffects(pm, data, q, v)),
                  "gravity": _max(r["n"], pin.computeGeneralizedGravity(pm, data, q))}
        print(f"\nPinocchio {base}: " + ", ".join(f"{k}={e:.1e}" for k, e in errors.items()))
        assert max(errors.values()) < 1e-10, errors


def test_grad_through_rollout():
    """jax.grad through a 20-step RKMK4 rollout w.r.t. an initial ball velocity and a ball torque
    vs central differences."""
    rng = np.random.default_rng(3)
    model = random_ball_model(rng, "fixed", CHAIN)
    state = random_ball_state(rng, model)
    j = model.m + 1  # the ball's first entry in v
    system = jaxvm.System.make(model, integrator="rkmk4")
    target = jnp.asarray(random_rotation(rng))

    def loss(x):
        w0, torque = x[:3], x[3:]
        s = jaxvm.State(R=state.R, p=state.p, q=state.q, v=state.v.at[j:j + 3].set(w0), ball_R=state.ball_R)
        taus = jnp.zeros((20, model.nv)).at[:, j:j + 3].set(torque)
        final, _ = jaxvm.rollout(system, s, taus, 0.01)
        R, p = jaxvm.world_link_poses(model, final)
        return jnp.sum(p[-1] ** 2) + jnp.sum(final.ball_R[0] * target)

    x0 = jnp.concatenate([state.v[j:j + 3], jnp.asarray([0.3, -0.2, 0.5])])
    value_and_grad = jax.jit(jax.value_and_grad(loss), compiler_options=JIT_OPTIONS)
    _, g = value_and_grad(x0)
    eps = 1e-6
    fd = np.array([(value_and_grad(x0.at[i].add(eps))[0] - value_and_grad(x0.at[i].add(-eps))[0]) / (2 * eps)
                   for i in range(6)])
    print(f"\ngrad vs central differences: {_max(g, fd):.1e} (|grad| = {np.abs(np.asarray(g)).max():.2f})")
    assert _max(g, fd) < 1e-6 * max(1.0, np.abs(fd).max())


def test_integrators_keep_balls_on_so3():
    """Every integrator keeps the ball rotations on SO(3); RKMK4, CF4 and the RK4 baselines
    converge at 4th order, Lie-Euler at 1st (T steps at h and 2 T at h / 2 against RKMK4 at h / 8)."""
    rng = np.random.default_rng(3)
    model = random_ball_model(rng, "fixed", CHAIN)
    state = random_ball_state(rng, model)
    T, h = 10, 0.04
    runs = {}
    for name in ("rkmk4", "cf4", "euler", "rk4_quaternion", "rk4_euler_zyx"):
        sysi = jaxvm.System.make(model, integrator=name)
        run = jax.jit(lambda s, dt, sysi=sysi: jaxvm.rollout(sysi, s, jnp.zeros((T, model.nv)), dt)[0],
                      compiler_options=JIT_OPTIONS)
        runs[name] = run

    def chained(name, k):
        s = state
        for _ in range(k):
            s = runs[name](s, h / k)
        return s

    ref = chained("rkmk4", 8)

    def err(s):
        return max(_max(s.ball_R, ref.ball_R), _max(s.v, ref.v), _max(s.R, ref.R))

    ratios = {}
    for name in runs:
        e1, e2 = err(chained(name, 1)), err(chained(name, 2))
        ratios[name] = e1 / e2
        final = chained(name, 1)
        orth = np.swapaxes(np.asarray(final.ball_R), -1, -2) @ np.asarray(final.ball_R) - np.eye(3)
        assert np.abs(orth).max() < 1e-14, name
        print(f"{name}: error {e1:.1e} at h, {e2:.1e} at h/2, ratio {e1 / e2:.1f}")
    for name in ("rkmk4", "cf4", "rk4_quaternion", "rk4_euler_zyx"):
        assert 12 < ratios[name] < 24, ratios
    assert 1.6 < ratios["euler"] < 2.6, ratios


def test_ball_joint_errors_and_mjcf():
    """Bad input gets errors naming the argument and the joint; MJCF reads an arm ball joint."""
    rng = np.random.default_rng(11)
    model = random_ball_model(rng, "SE3")
    good = random_ball_state(rng, model)
    with pytest.raises(ValueError, match=r"State.ball_R\[1\] \(ball joint of body 'link3'\) is not a rotation"):
        jaxvm.State.make(model, ball_R=np.stack([np.eye(3), 2 * np.eye(3)]))
    with pytest.raises(ValueError, match=r"ball_R must have shape \(\.\.\., 2, 3, 3\)"):
        jaxvm.State.make(model, ball_R=np.eye(3))
    with pytest.raises(ValueError, match="ball_R is None, but the model has 2 ball joint"):
        jaxvm.mass_matrix(model, good.q)
    with pytest.raises(ValueError, match="q must have 3 entries"):
        jaxvm.State.make(model, q=np.zeros(model.n))
    plain = jaxvm.build_model("SE3", [jaxvm.Link("a", None, "revolute", (0, 0, 1), 1.0, np.eye(3))])
    with pytest.raises(ValueError, match="ball_R must be None for a model without ball joints"):
        jaxvm.State.make(plain, ball_R=np.eye(3)[None])
    with pytest.raises(ValueError, match=r'impl="unrolled" does not support ball joints.*link1'):
        jaxvm.forward_dynamics(model, good, jnp.zeros(model.nv), impl="unrolled")
    with pytest.raises(ValueError, match=r'impl="unrolled" does not support ball joints'):
        jaxvm.System.make(model, impl="unrolled")
    with pytest.raises(ValueError, match=r'joint_frames: impl="unrolled" does not support ball joints'):
        jaxvm.kinematics.joint_frames(model, good.q)  # the unrolled scalars have no balls
    with pytest.raises(ValueError, match="hydro.*with ball joints"):
        jaxvm.System.make(model, hydro=jaxvm.hydro.build(model, dtype=jnp.float64))
    bad = jaxvm.State(R=good.R, p=good.p, q=good.q, v=good.v, ball_R=good.ball_R.at[0].multiply(1.1))
    with pytest.raises(ValueError, match=r"jaxvm.step: state.ball_R\[0\] \(ball joint of body 'link1'\)"):
        jaxvm.step(jaxvm.System.make(model), bad, jnp.zeros(model.nv), 0.01)
    qpos, qvel = mjcf.to_mujoco_state(model, good)
    qpos[7 + 1:7 + 5] = 0.0  # link1's quaternion
    with pytest.raises(ValueError, match="ball joint 'link1''s quaternion in qpos has no direction"):
        mjcf.from_mujoco_state(model, qpos, qvel)
    # an MJCF ball joint inside the arm (no axis, pos = its centre), a hinge after it
    xml = """<mujoco><worldbody><body name="base"><freejoint/><inertial pos="0 0 0" mass="5" diaginertia="1 1 1"/>
      <body name="upper" pos="0 0 0.2"><joint name="shoulder" type="ball" pos="0 0 -0.05"/>
        <inertial pos="0 0 0.1" mass="1" diaginertia="0.02 0.02 0.01"/>
        <body name="lower" pos="0 0 0.3"><joint name="elbow" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 0.1" mass="0.5" diaginertia="0.01 0.01 0.005"/></body></body></body>
      </worldbody></mujoco>"""
    arm = jaxvm.from_mjcf(xml, dtype=jnp.float64)
    assert arm.joint_types == ("ball", "revolute") and (arm.nq, arm.nb, arm.nv) == (1, 1, 10)
    np.testing.assert_allclose(arm.joint_anchor[0], [0, 0, -0.05])
    np.testing.assert_array_equal(arm.joint_twist[0], np.zeros(6))
    S = np.asarray(jaxvm.kinematics.dof_twists(arm))
    np.testing.assert_allclose(S[:3], np.concatenate([np.cross([0, 0, -0.05], np.eye(3)), np.eye(3)], -1), atol=1e-15)

