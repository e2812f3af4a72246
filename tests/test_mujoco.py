"""jaxvm against the MuJoCo C library (mujoco.mj_fullM, qfrc_bias, mj_step with RK4).

The free-base systems are written directly as MJCF XML by the generator below (not by
``jaxvm.to_mjcf``) and read with ``jaxvm.from_mjcf``: a free joint on the root, 7+ hinge and
slide joints with random axes and anchors, random body pos/quat offsets, CoM offsets, full
inertia tensors (rotated box inertias, so MuJoCo's triangle inequality holds), bodies without a
joint (welded into their parent) and sites on them.

Coordinates at the boundary: MuJoCo's free joint velocity is (world linear, body angular), jaxvm's
is the body twist (v_b, w); ``v_jaxvm = T v_mj`` with ``T = blockdiag(R^T, I, I)``. Then

    M_mj = T^T M T,     qfrc_bias_mj = T^T (C v + n + M Tdot v_mj),

because ``vdot_jaxvm = T qacc + Tdot v_mj`` and forces map as ``qfrc = T^T tau`` (equal power);
with ``d/dt R^T = -w^ R^T``, ``Tdot v_mj = (-w^ R^T v_world, 0, 0) = (-w x v_b, 0, 0)``.
``test_velocity_transform_rate`` checks that closed form against a finite difference.

Subgroup bases (SO3, T3, SE2, Schoenflies, ...) are checked against the equivalent MuJoCo joints
that ``jaxvm.to_mjcf`` writes (ball; slides; slides + z hinge).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxvm
from jaxvm import mjcf
from tests.helpers import mj_forward, random_model

# Validation runs, not benchmarks: XLA's CPU optimisation passes roughly halve nothing we need
# here but double the compile time, so the jitted rollouts are compiled without them.
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
CHUNK = 100  # steps per jitted rollout call (the step size is traced, so one compile per model)


# -- a random MJCF generator -------------------------------------------------------------------
def _fmt(x):
    return " ".join(f"{float(v):.17g}" for v in np.ravel(x))


def _unit_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _quat_to_rot(q):
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def _inertial_xml(rng):
    """Random mass, CoM offset and full inertia (a rotated solid box: physically consistent)."""
    mass = rng.uniform(0.5, 2.0)
    x, y, z = rng.uniform(0.1, 1.0, size=3)
    R = _quat_to_rot(_unit_quat(rng))
    J = R @ np.diag(mass * np.array([y * y + z * z, x * x + z * z, x * x + y * y]) / 12) @ R.T
    full = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
    return (f'<inertial pos="{_fmt(rng.normal(size=3) * 0.1)}" mass="{mass:.17g}" '
            f'fullinertia="{_fmt(full)}"/>')


def B(name, joint=None, *children, site=None):
    """Body spec: name, joint type (None = welded to its parent), children, optional site."""
    return (name, joint, children, site)


def _body_xml(rng, spec, indent=6):
    name, joint, children, site = spec
    pad = " " * indent
    out = [f'{pad}<body name="{name}" pos="{_fmt(rng.normal(size=3) * 0.3)}" quat="{_fmt(_unit_quat(rng))}">']
    if joint is not None:
        out.append(f'{pad}  <joint name="{name}_joint" type="{joint}" axis="{_fmt(rng.normal(size=3))}" '
                   f'pos="{_fmt(rng.normal(size=3) * 0.1)}"/>')
    out.append(f"{pad}  {_inertial_xml(rng)}")
    if site is not None:
        out.append(f'{pad}  <site name="{site}" pos="{_fmt(rng.normal(size=3) * 0.1)}" '
                   f'quat="{_fmt(_unit_quat(rng))}"/>')
    for child in children:
        out += _body_xml(rng, child, indent + 2)
    out.append(f"{pad}</body>")
    return out


def random_mjcf(rng, bodies, free=True, static=True):
    """MJCF text of a robot: ``bodies`` under a free-floating base (or on the world)."""
    lines = ['<mujoco model="random">',
             '  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">',
             '    <flag contact="disable"/>', "  </option>", "  <worldbody>"]
    if static:  # static world geometry and a static body: not part of the robot
        lines += ['    <geom type="plane" size="5 5 0.1"/>',
                  f'    <body name="pillar" pos="3 0 0">{_inertial_xml(rng)}<geom type="box" size=".1 .1 1"/></body>']
    if free:
        lines += [f'    <body name="base" pos="{_fmt(rng.normal(size=3))}" quat="{_fmt(_unit_quat(rng))}">',
                  '      <freejoint name="root"/>', f"      {_inertial_xml(rng)}",
                  f'      <site name="imu" pos="{_fmt(rng.normal(size=3) * 0.1)}" quat="{_fmt(_unit_quat(rng))}"/>']
        for spec in bodies:
            lines += _body_xml(rng, spec, 6)
        lines.append("    </body>")
    else:
        for spec in bodies:
            lines += _body_xml(rng, spec, 4)
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def two_arm_tree(seed):
    """Two arms on one base (7 joints: hinge/slide mix) with welded bodies placed by the seed.

    The jaxvm structure (bodies, joints, sites) is the same for every seed, so one compiled
    rollout serves all of them; the MJCF trees differ (where the welded bodies sit).
    """
    rng = np.random.default_rng(seed)
    kA = int(rng.integers(0, 3))  # welded body after a_kA
    kB = int(rng.integers(0, 2))  # 0: between base and b0, 1: between b0 and b1
    armA = B("a3", "hinge", B("toolA", None, site="ee_a"))
    for k, (nm, jt) in reversed(list(enumerate([("a0", "hinge"), ("a1", "slide"), ("a2", "hinge")]))):
        child = B("wA", None, armA) if k == kA else armA
        armA = B(nm, jt, child)
    b2 = B("b2", "slide", site="ee_b")
    b1 = B("b1", "hinge", b2)
    armB = B("wB", None, B("b0", "hinge", b1)) if kB == 0 else B("b0", "hinge", B("wB", None, b1))
    return random_mjcf(rng, [armA, armB, B("payload", None, site="cam")])


def chain8():
    rng = np.random.default_rng(10)
    types = ["hinge", "slide", "hinge", "hinge", "slide", "hinge", "hinge", "hinge"]
    spec = B("c7", types[7], site="tip")
    for k in reversed(range(7)):
        spec = B(f"c{k}", types[k], B(f"w{k}", None, spec) if k in (2, 5) else spec)
    return random_mjcf(rng, [spec])


def branching_arm():
    rng = np.random.default_rng(11)
    return random_mjcf(rng, [
        B("a0", "hinge", B("a1", "slide", B("a2", "hinge", B("a3", "slide", site="tip_a")),
                           B("w", None, B("c0", "hinge", B("c1", "hinge", site="tip_c"))))),
        B("mount", None, B("b0", "hinge", B("b1", "hinge"))),
    ])


def fixed_base_arm():
    rng = np.random.default_rng(12)
    spec = B("f5", "hinge", B("tool", None, site="tip"))
    for k, jt in reversed(list(enumerate(["hinge", "hinge", "slide", "hinge", "hinge"]))):
        spec = B(f"f{k}", jt, B("wf", None, spec) if k == 2 else spec)
    return random_mjcf(rng, [B("pedestal", None, spec)], free=False)


TREE_SEEDS = (0, 1, 2, 3, 4)
SYSTEMS = {**{f"tree{s}": functools.partial(two_arm_tree, s) for s in TREE_SEEDS},
           "chain8": chain8, "branching": branching_arm, "fixed": fixed_base_arm}


@functools.cache
def load(name):
    xml = SYSTEMS[name]()
    return xml, mujoco.MjModel.from_xml_string(xml), jaxvm.from_mjcf(xml, dtype=jnp.float64)


def random_mj_state(rng, mj, speed=1.0):
    """Random (qpos, qvel) in MuJoCo's coordinates."""
    qpos = rng.normal(size=mj.nq)
    if mj.njnt and int(mj.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE):
        qpos[3:7] = _unit_quat(rng)
    return qpos, speed * rng.normal(size=mj.nv)


def report(test, **errors):
    """Print measured errors (visible with ``pytest -s``)."""
    print(f"\n{test}: " + ", ".join(f"{k}={v:.2e}" for k, v in errors.items()))


def maxabs(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max())


def explicit_T_and_rate(model, state):
    """T (v_jaxvm = T v_mj) and Tdot v_mj written out by hand for a free or fixed base."""
    T = np.eye(model.nv)
    Tdv = np.zeros(model.nv)
    if model.base == "SE3":
        R, v = np.asarray(state.R), np.asarray(state.v)
        T[:3, :3] = R.T
        Tdv[:3] = -np.cross(v[3:6], v[:3])  # d/dt (R^T) v_world = -w^ R^T v_world = -w x v_b
    return T, Tdv


# -- mass matrix, Coriolis/centripetal and gravity terms ---------------------------------------
def test_generated_systems_are_what_they_claim():
    for name in SYSTEMS:
        _, mj, model = load(name)
        assert model.n >= 6, name
        assert {"revolute", "prismatic"} <= set(model.joint_types), name
        assert model.base == ("fixed" if name == "fixed" else "SE3"), name
        n_bodies = mj.nbody - 2  # minus the world and the static pillar
        assert n_bodies > model.n + (model.base == "SE3"), f"{name}: no welded body"
    _, _, tree = load("tree0")
    assert tree.parent.count(-1) == 2  # two arms on one base
    assert len(set(tree.parent)) < tree.n  # and a branch


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_mass_matrix_and_bias_match_mujoco(name):
    _, mj, model = load(name)
    rng = np.random.default_rng(100 + list(SYSTEMS).index(name))
    qpos, qvel = random_mj_state(rng, mj)
    d, M_mj = mj_forward(mj, qpos, qvel)
    state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    T, Tdv = explicit_T_and_rate(model, state)
    np.testing.assert_allclose(mjcf.velocity_transform(model, state), T, atol=1e-15)
    np.testing.assert_allclose(mjcf.velocity_transform_rate(model, state), Tdv, atol=1e-14)
    np.testing.assert_allclose(T @ qvel, state.v, atol=1e-14)

    M = np.asarray(jaxvm.mass_matrix(model, state.q))
    np.testing.assert_allclose(T.T @ M @ T, M_mj, rtol=0, atol=1e-10)

    bias = np.asarray(jaxvm.bias_forces(model, state))
    n = np.asarray(jaxvm.gravity(model, state.g0b, state.q))
    assert np.abs(d.qfrc_bias).max() > 1.0  # a real test: velocities and gravity both matter
    np.testing.assert_allclose(T.T @ (bias + M @ Tdv), d.qfrc_bias, rtol=0, atol=1e-10)
    for form in ("lagrange", "skew"):
        C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, form))
        np.testing.assert_allclose(T.T @ (C @ state.v + n + M @ Tdv), d.qfrc_bias, rtol=0, atol=1e-10,
                                   err_msg=form)
    M2, b2 = mjcf.to_mujoco_dynamics(model, state)
    np.testing.assert_allclose(M2, M_mj, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b2, d.qfrc_bias, rtol=0, atol=1e-10)
    C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, "skew"))
    report(f"M/bias {name}", M=maxabs(T.T @ M @ T, M_mj), bias=maxabs(T.T @ (bias + M @ Tdv), d.qfrc_bias),
           Cv_n=maxabs(T.T @ (C @ state.v + n + M @ Tdv), d.qfrc_bias), scale=float(np.abs(d.qfrc_bias).max()))
    if model.base == "SE3":  # the Tdot term is not optional
        assert np.abs(T.T @ bias - d.qfrc_bias).max() > 1e-3


@pytest.mark.parametrize("name", ["tree0", "chain8", "fixed"])
def test_gravity_matches_mujoco_at_rest(name):
    _, mj, model = load(name)
    rng = np.random.default_rng(7)
    qpos, _ = random_mj_state(rng, mj)
    d, _ = mj_forward(mj, qpos, np.zeros(mj.nv))
    state = mjcf.from_mujoco_state(model, qpos, np.zeros(mj.nv), dtype=jnp.float64)
    T = mjcf.velocity_transform(model, state)
    n = np.asarray(jaxvm.gravity(model, state.g0b, state.q))
    assert np.abs(d.qfrc_bias).max() > 1.0
    np.testing.assert_allclose(T.T @ n, d.qfrc_bias, rtol=0, atol=1e-10)
    report(f"gravity {name}", n=maxabs(T.T @ n, d.qfrc_bias))


def test_velocity_transform_rate():
    """Tdot v_mj = (-w x v_b, 0): central difference of T(R(t)) along R' = R w^ at fixed v_mj."""
    _, mj, model = load("tree1")
    rng = np.random.default_rng(3)
    qpos, qvel = random_mj_state(rng, mj)
    state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    w = np.asarray(state.v[3:6])
    eps = 1e-6

    def T_at(t):
        R = np.asarray(state.R) @ np.asarray(jaxvm.lie.so3_exp(jnp.asarray(w * t)))
        return mjcf.velocity_transform(model, jaxvm.State.make(model, R=R, p=state.p, q=state.q, v=state.v))

    fd = (T_at(eps) - T_at(-eps)) / (2 * eps) @ qvel
    np.testing.assert_allclose(mjcf.velocity_transform_rate(model, state), fd, atol=1e-8)
    report("Tdot", fd=maxabs(mjcf.velocity_transform_rate(model, state), fd))


# -- rollouts against mj_step with RK4 ---------------------------------------------------------
@functools.partial(jax.jit, compiler_options=JIT_OPTIONS)
def _rollout_chunk(model, state, dt):
    system = jaxvm.System.make(model, integrator="rk4")
    final, _ = jaxvm.rollout(system, state, jnp.zeros((CHUNK, model.nv), state.v.dtype), dt)
    return final


def jaxvm_rollout(model, state, dt, duration=1.0):
    for _ in range(int(round(duration / (CHUNK * dt)))):
        state = _rollout_chunk(model, state, dt)
    return state


def mujoco_rollout(mj, qpos, qvel, dt, duration=1.0):
    mj.opt.timestep = dt
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = qpos, qvel
    for _ in range(int(round(duration / dt))):
        mujoco.mj_step(mj, d)
    return d


def state_errors(model, d, state):
    """Max errors in q, base position, base rotation (as matrices: quaternions have two signs)
    and velocity between MuJoCo's data and a jaxvm state."""
    s = mjcf.from_mujoco_state(model, d.qpos, d.qvel, dtype=jnp.float64)
    return {k: float(np.abs(np.asarray(getattr(s, k)) - np.asarray(getattr(state, k))).max())
            for k in ("q", "p", "R", "v")}


@pytest.mark.parametrize("name", [f"tree{s}" for s in TREE_SEEDS] + ["fixed"])
def test_rk4_rollout_matches_mj_step(name):
    """1 s at dt = 1e-3 with jaxvm.step(integrator="rk4") vs mj_step with mjINT_RK4."""
    _, mj, model = load(name)
    rng = np.random.default_rng(200 + list(SYSTEMS).index(name))
    qpos, qvel = random_mj_state(rng, mj, speed=1.0)
    state0 = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    ours = jaxvm_rollout(model, state0, 1e-3)
    d = mujoco_rollout(mj, qpos, qvel, 1e-3)
    err = state_errors(model, d, ours)
    assert float(np.abs(np.asarray(ours.q - state0.q)).max()) > 0.1  # it moved
    report(f"rollout {name}", **err)
    for k in ("q", "p", "R"):
        assert err[k] < 1e-8, err
    assert err["v"] < 1e-7, err


def test_rk4_convergence_orders():
    """Both RK4s converge at 4th order to one trajectory (unit-scale speeds, 1 s).

    The reference is jaxvm at dt = 1e-3. MuJoCo's RK4 at dt = 1e-2, 5e-3, 2.5e-3 and jaxvm's
    RKMK4 at dt = 1e-2, 5e-3 approach it with error ratios ~16 per halving. (MuJoCo's RK4 applies
    the stage-averaged angular velocity through one quaternion exponential; measured here, that
    is 4th order as well.)
    """
    _, mj, model = load("tree2")
    rng = np.random.default_rng(5)
    qpos, qvel = random_mj_state(rng, mj, speed=2.0)
    state0 = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    ref = jaxvm_rollout(model, state0, 1e-3)

    def total(err):
        return max(err.values())

    mj_err = [total(state_errors(model, mujoco_rollout(mj, qpos, qvel, dt), ref)) for dt in (1e-2, 5e-3, 2.5e-3)]
    ours = [jaxvm_rollout(model, state0, dt) for dt in (1e-2, 5e-3)]
    d_ref = mujoco_rollout(mj, qpos, qvel, 1e-3)
    ref_err = total(state_errors(model, d_ref, ref))
    jv_err = []
    for s in ours:
        jv_err.append(max(float(np.abs(np.asarray(getattr(s, k)) - np.asarray(getattr(ref, k))).max())
                          for k in ("q", "p", "R", "v")))
    mj_orders = np.log2(np.array(mj_err[:-1]) / np.array(mj_err[1:]))
    jv_order = np.log2(jv_err[0] / jv_err[1])
    report("convergence", mj_1e2=mj_err[0], mj_5e3=mj_err[1], mj_2p5e3=mj_err[2], mj_order_a=mj_orders[0],
           mj_order_b=mj_orders[1], jaxvm_1e2=jv_err[0], jaxvm_5e3=jv_err[1], jaxvm_order=jv_order,
           mj_1e3_vs_ref=ref_err)
    assert mj_err[0] > 1e-8, mj_err  # the errors are truncation errors, far above round-off
    assert np.all((mj_orders > 3.5) & (mj_orders < 4.5)), (mj_err, mj_orders)
    assert 3.5 < jv_order < 4.5, (jv_err, jv_order)
    assert ref_err < mj_err[-1] / 10, (ref_err, mj_err)


# -- subgroup bases against their MuJoCo equivalents ---------------------------------------------
SUBGROUPS = ("SO3", "T3", "SE2", "Schoenflies", "T2", "T1", "SO2", "SE3")


def _subgroup_system(base):
    rng = np.random.default_rng(300 + SUBGROUPS.index(base))
    model = random_model(rng, base=base, parents=(None, 0, 1, 0), prismatic=(1,))
    xml = jaxvm.to_mjcf(model, geoms=False)
    mj = mujoco.MjModel.from_xml_string(xml)
    return rng, model, mj


@pytest.mark.parametrize("base", SUBGROUPS)
def test_subgroup_base_matches_mujoco_joints(base):
    rng, model, mj = _subgroup_system(base)
    assert mj.nv == model.nv
    qpos = rng.normal(size=mj.nq)
    if base in ("SO3", "SE3"):
        q0 = 3 if base == "SE3" else 0
        qpos[q0:q0 + 4] = _unit_quat(rng)
    qvel = rng.normal(size=mj.nv)
    d, M_mj = mj_forward(mj, qpos, qvel)
    state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    # the base pose of the state is MuJoCo's root body pose
    np.testing.assert_allclose(state.p, d.xpos[1], atol=1e-14)
    np.testing.assert_allclose(np.asarray(state.R).ravel(), d.xmat[1], atol=1e-14)

    # T written out by hand: body-frame base twist from MuJoCo's (world-axis) slide rates.
    R = np.asarray(state.R)
    T = np.eye(model.nv)
    Tdv = np.zeros(model.nv)
    nt = {"SE3": 3, "T3": 3, "Schoenflies": 3, "SE2": 2, "T2": 2, "T1": 1}.get(base, 0)
    T[:nt, :nt] = R.T[:nt, :nt]
    V = np.asarray(jaxvm.base_twist(model, state.v))
    Tdv[:nt] = -np.cross(V[3:], V[:3])[:nt]  # -w x v_b on the translational directions
    np.testing.assert_allclose(mjcf.velocity_transform(model, state), T, atol=1e-15)
    np.testing.assert_allclose(mjcf.velocity_transform_rate(model, state), Tdv, atol=1e-14)

    M = np.asarray(jaxvm.mass_matrix(model, state.q))
    np.testing.assert_allclose(T.T @ M @ T, M_mj, rtol=0, atol=1e-10)
    bias = np.asarray(jaxvm.bias_forces(model, state))
    np.testing.assert_allclose(T.T @ (bias + M @ Tdv), d.qfrc_bias, rtol=0, atol=1e-10)
    n = np.asarray(jaxvm.gravity(model, state.g0b, state.q))
    C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, "lagrange"))
    np.testing.assert_allclose(T.T @ (C @ state.v + n + M @ Tdv), d.qfrc_bias, rtol=0, atol=1e-10)
    report(f"subgroup {base}", M=maxabs(T.T @ M @ T, M_mj), bias=maxabs(T.T @ (bias + M @ Tdv), d.qfrc_bias),
           Cv_n=maxabs(T.T @ (C @ state.v + n + M @ Tdv), d.qfrc_bias), Tdot_term=float(np.abs(T.T @ M @ Tdv).max()))


@pytest.mark.parametrize("base", ["SE2", "Schoenflies"])
def test_table_2_2_zero_base_coriolis_block_is_a_misprint(base):
    """Table 2.2 lists C_VV = 0 for SE(2) and X(z). Dropping the base's coadjoint term
    ``H^T W(mu) H`` from C (that is what a zero entry means) breaks agreement with MuJoCo, while
    the full C agrees: for these non-abelian groups the term is w_z x (linear momentum)."""
    rng, model, mj = _subgroup_system(base)
    qpos, qvel = rng.normal(size=mj.nq), rng.normal(size=mj.nv)
    d, M_mj = mj_forward(mj, qpos, qvel)
    state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=jnp.float64)
    T = mjcf.velocity_transform(model, state)
    M = np.asarray(jaxvm.mass_matrix(model, state.q))
    Tdv = mjcf.velocity_transform_rate(model, state)
    n = np.asarray(jaxvm.gravity(model, state.g0b, state.q))
    C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, "lagrange"))
    H = model.H
    mu = np.asarray(jaxvm.system_momentum(model, state.q, state.v))
    S = H.T @ np.asarray(jaxvm.lie.coad_skew(jnp.asarray(mu))) @ H
    assert np.abs(S).max() > 0.1
    C_table = C.copy()
    C_table[:model.m, :model.m] -= S
    full = T.T @ (C @ state.v + n + M @ Tdv)
    table = T.T @ (C_table @ state.v + n + M @ Tdv)
    np.testing.assert_allclose(full, d.qfrc_bias, rtol=0, atol=1e-10)
    assert np.abs(table - d.qfrc_bias).max() > 0.1
    report(f"Table 2.2 {base}", full=maxabs(full, d.qfrc_bias), table_zero_CVV=maxabs(table, d.qfrc_bias))
