"""Forced non-inertial base (jaxvm.forced) against independent references, float64:

* the block form of eq. (3.16) from the CRBA mass matrix and the Lagrange Coriolis matrix
  (Proposition 2.1) instead of the RNEA;
* the full free-floating model (jaxvm.rollout, validated against MuJoCo) with a very heavy base
  driven along the same motion;
* the closed form of the 1-DoF example (eq. 3.29, re-derived);
* interpolation on SE(3) against the analytic motion, and autodiff twists against closed forms.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import forced, lie, presets
from tests.helpers import random_inertia, random_model

F64 = jnp.float64


def _pose(t):
    """A smooth 6-DoF test motion: rotation exp(w(t)), position p(t)."""
    w = jnp.stack([0.3 * jnp.sin(1.3 * t), 0.2 * jnp.cos(0.7 * t), 0.4 * jnp.sin(0.5 * t + 0.2)])
    p = jnp.stack([0.5 * jnp.sin(0.9 * t), 0.1 * t**2, 0.3 * jnp.cos(1.1 * t)])
    return lie.so3_exp(w), p


MOTION = forced.from_pose_function(_pose)


def _desired(t):
    """Joint trajectory (q, qdot, qddot) for a 3-joint arm."""
    a, w, c = jnp.array([0.6, -0.4, 0.3]), jnp.array([1.1, 0.8, 1.7]), jnp.array([0.1, 0.5, -0.2])
    return c + a * jnp.sin(w * t), a * w * jnp.cos(w * t), -a * w**2 * jnp.sin(w * t)


@pytest.fixture(scope="module")
def model():
    return random_model(np.random.default_rng(3), parents=(None, 0, 1), prismatic=(1,))


def test_from_pose_function_matches_closed_form_roll():
    A, B = 5 / (4 * np.pi), 2 * np.pi / 5
    roll = forced.roll_motion(A, B)
    auto = forced.from_pose_function(lambda t: roll(t)[:2])
    for t in (0.0, 0.7, 3.1):
        for x, y in zip(roll(t), auto(t), strict=True):
            np.testing.assert_allclose(x, y, atol=1e-13)


def test_body_twist_integrates_to_the_pose():
    """V from autodiff is the body twist: g(t + h) = g(t) exp(h V + h^2/2 Vdot) + O(h^3)."""
    t, h = 0.8, 1e-3
    R, p, V, Vdot = jax.jit(MOTION)(t)
    R2, p2 = lie.compose(R, p, *lie.se3_exp(h * V + 0.5 * h**2 * Vdot))
    Rn, pn = _pose(t + h)
    err = max(float(jnp.abs(R2 - Rn).max()), float(jnp.abs(p2 - pn).max()))
    assert err < 5e-9, err


def _block_form(model, t, q, qd, qdd):
    R, p, V, Vdot = MOTION(t)
    M = jaxvm.mass_matrix(model, q)
    v = jnp.concatenate([V, qd])
    v0 = v.at[:6].set(0.0)
    Cv = jaxvm.coriolis_matrix(model, q, v) @ v
    Cv0 = jaxvm.coriolis_matrix(model, q, v0) @ v0
    tracking = M[6:, 6:] @ qdd + Cv0[6:]
    inertial = M[6:, :6] @ Vdot + Cv[6:] - Cv0[6:]
    return forced.TorqueTerms(tracking + inertial + jaxvm.gravity(model, (R, p), q)[6:], tracking, inertial,
                              jaxvm.gravity(model, (R, p), q)[6:])


def test_terms_against_block_form_of_eq_3_16(model):
    """RNEA split vs M_qq, M_qV (CRBA) and C(q, v) (eq. 2.26) assembled as in eqs. 3.16-3.20."""
    rng = np.random.default_rng(0)
    ours = jax.jit(lambda *a: forced.required_torque(model, MOTION, *a))
    ref = jax.jit(lambda *a: _block_form(model, *a))
    for t in (0.0, 1.3):
        args = (t,) + tuple(jnp.asarray(rng.normal(size=3)) for _ in range(3))
        terms, block = ours(*args), ref(*args)
        for name, x, y in zip(terms._fields, terms, block, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-10, err_msg=name)
        np.testing.assert_allclose(terms.total, terms.tracking + terms.inertial + terms.gravity, atol=1e-12)
        print("max |RNEA - block form|", max(float(jnp.abs(x - y).max()) for x, y in zip(terms, block, strict=True)))


def test_static_base_inertial_term_vanishes(model):
    rng = np.random.default_rng(1)
    q, qd, qdd = (jnp.asarray(rng.normal(size=3)) for _ in range(3))
    R = jnp.asarray(lie.so3_exp(jnp.array([0.2, -0.3, 0.1])))
    terms = forced.required_torque(model, forced.static_motion(R), 0.0, q, qd, qdd)
    np.testing.assert_allclose(terms.inertial, 0.0, atol=1e-12)
    # gravity term equals the static holding torque and depends on the base attitude only
    still = forced.required_torque(model, forced.static_motion(R, p=(4.0, 5.0, 6.0)), 0.0, q, 0 * qd, 0 * qdd)
    np.testing.assert_allclose(still.total, terms.gravity, atol=1e-12)


def test_one_dof_closed_form():
    """Prismatic joint along y at height l1 on a base rolling about x, point mass m:
    tau = m (qdd - l1 phidd - q phid^2 + g sin(phi)) (eq. 3.29 re-derived from the Lagrangian;
    the seed prints -g sin(phi) for its sign conventions of phi and g)."""
    m, l1, g = 2.0, 0.7, 9.81
    link = jaxvm.Link("slider", None, "prismatic", axis=(0, 1, 0), pos=(0, 0, l1), mass=m,
                      inertia=1e-3 * np.eye(3))
    mdl = jaxvm.build_model("SE3", [link], gravity=(0, 0, -g), dtype=F64)
    A, B = 0.2, 2.0
    roll = forced.roll_motion(A, B)
    for t, q, qd, qdd in ((0.3, 0.4, -0.2, 1.1), (1.7, -1.2, 0.5, -0.3)):
        phi, dphi, ddphi = A * np.sin(B * t), A * B * np.cos(B * t), -A * B**2 * np.sin(B * t)
        ref = m * (qdd - l1 * ddphi - q * dphi**2 + g * np.sin(phi))
        tau = forced.required_torque(mdl, roll, t, jnp.array([q]), jnp.array([qd]), jnp.array([qdd])).total
        np.testing.assert_allclose(tau[0], ref, rtol=1e-12)


def _base_wrench(model, R, V, Vdot):
    """Newton-Euler wrench that moves the base body alone along (V, Vdot), gravity included."""
    I0 = model.inertia[0]
    a = Vdot - jnp.concatenate([R.T @ model.gravity, jnp.zeros(3)])
    return I0 @ a - lie.ad(V).T @ (I0 @ V)


def _heavy_copy(model, mass):
    """The same arm on a base of the given mass (inertia of a solid box of that mass)."""
    J = jnp.asarray(random_inertia(np.random.default_rng(9), mass))
    return dataclasses.replace(model, inertia=model.inertia.at[0].set(jaxvm.spatial_inertia(mass, jnp.zeros(3), J)))


@jax.jit
def _heavy_base_errors(mdl):
    dt, n = 2e-3, 500

    def tau_at(t):
        R, p, V, Vdot = MOTION(t)
        q, qd, qdd = _desired(t)
        tq = forced.required_torque(mdl, (R, p, V, Vdot), t, q, qd, qdd).total
        return jnp.concatenate([_base_wrench(mdl, R, V, Vdot), tq])

    R0, p0, V0, _ = MOTION(0.0)
    q0, qd0, _ = _desired(0.0)
    s0 = jaxvm.State(R=R0, p=p0, q=q0, v=jnp.concatenate([V0, qd0]))
    taus = jax.vmap(tau_at)(dt * (jnp.arange(n) + 0.5))  # midpoint torques
    _, traj = jaxvm.rollout(jaxvm.System.make(mdl), s0, taus, dt)
    t_end = dt * jnp.arange(1, n + 1)
    return (jnp.abs(traj.q - jax.vmap(_desired)(t_end)[0]).max(),
            jnp.abs(traj.p - jax.vmap(_pose)(t_end)[1]).max())


def test_full_free_model_with_heavy_base(model):
    """Drive the free SE3 model's very heavy base with the wrench that moves it (alone) along the
    motion, and the joints with required_torque along q_d(t): RKMK4 over 1 s must track q_d, to an
    error O(arm mass / base mass) + O(dt^2)."""
    errs = {}
    for mass in (1e5, 1e7, 1e9):
        q_err, p_err = (float(e) for e in _heavy_base_errors(_heavy_copy(model, mass)))
        errs[mass] = q_err
        print(f"base mass {mass:g}: max |q - q_d| = {q_err:.2e}, max |p - p_d| = {p_err:.2e}")
        assert p_err < 1e3 / mass + 1e-5
    assert errs[1e9] < 1e-5  # the floor is the midpoint-torque discretisation, O(dt^2) = 4e-6
    assert errs[1e5] / errs[1e7] > 30  # the error falls with the base mass


def test_forced_forward_dynamics_and_rollout(model):
    """Forward dynamics inverts required_torque; jaxvm.step of the forced-base system (RK4 on the
    joints) under the feed-forward torque, evaluated at every stage, reproduces q_d(t) (4th order
    in dt)."""
    roll = forced.roll_motion(0.4, 1.3)

    def roundtrip(t):
        q, qd, qdd = _desired(t)
        tau = forced.required_torque(model, roll, t, q, qd, qdd).total
        return forced.forward_dynamics(model, roll, t, q, qd, tau) - qdd

    np.testing.assert_allclose(jax.jit(roundtrip)(0.4), 0.0, atol=1e-10)

    def ff(t, q, qd):
        return forced.required_torque(model, roll, t, *_desired(t)).total

    system = jaxvm.System.make(model, base_motion=roll)

    def torque(s):
        return ff(s.t, s.q, s.v[6:])

    @jax.jit
    def run(q0, qd0, dt):
        def body(s, _):
            s = jaxvm.step(system, s, torque, dt)
            return s, s.q

        _, qs = jax.lax.scan(body, forced.state(roll, 0.0, q0, qd0), None, length=50)
        return None, jnp.concatenate([q0[None], qs]), None

    q0, qd0, _ = _desired(0.0)
    _, coarse, _ = run(q0, qd0, 0.02)  # coarse[25] and fine[50] are both at t = 0.5
    _, fine, _ = run(q0, qd0, 0.01)
    ref = _desired(0.5)[0]
    errs = [float(jnp.abs(coarse[25] - ref).max()), float(jnp.abs(fine[50] - ref).max())]
    print("forced RK4 errors at dt = 0.02, 0.01:", errs, "order", np.log2(errs[0] / errs[1]))
    assert errs[1] < 1e-7 and errs[0] / errs[1] > 10


def test_sampled_motion_interpolation():
    fine = jax.jit(lambda tg: forced.sample(MOTION, tg))(jnp.linspace(0.0, 2.0, 81))
    coarse = jax.tree_util.tree_map(lambda x: x[::2], fine)
    tt = jnp.linspace(0.03, 1.97, 37)
    ref = jax.jit(jax.vmap(MOTION))(tt)
    at = jax.jit(jax.vmap(forced.interpolate, in_axes=(None, 0)))
    errs = [max(float(jnp.abs(a - b).max()) for a, b in zip(at(sm, tt), ref, strict=True)) for sm in (coarse, fine)]
    print("interpolation errors at h = 0.05, 0.025:", errs)
    assert errs[1] < 2e-4 and errs[0] / errs[1] > 3.5
    # exact at the nodes; V, Vdot estimated by central differences on SE(3) when not given
    for x, y in zip(at(fine, fine.t), (fine.R, fine.p, fine.V, fine.Vdot), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)
    est = forced.SampledBaseMotion.make(fine.t, fine.R, fine.p)
    np.testing.assert_allclose(est.V[1:-1], fine.V[1:-1], atol=2e-3)
    np.testing.assert_allclose(est.Vdot[2:-2], fine.Vdot[2:-2], atol=1e-2)


def test_jit_vmap_grad(model):
    """Batched over sea states (vmap over roll amplitudes) and differentiable in the motion."""

    def cost(A):
        q, qd, qdd = _desired(0.9)
        return jnp.sum(forced.required_torque(model, forced.roll_motion(A, 1.2), 0.9, q, qd, qdd).total ** 2)

    batched = jax.jit(jax.vmap(cost))(jnp.array([0.1, 0.2, 0.2 + 1e-6, 0.2 - 1e-6]))
    value, g = jax.jit(jax.value_and_grad(cost))(0.2)
    np.testing.assert_allclose(batched[1], value, rtol=1e-12)
    fd = (batched[2] - batched[3]) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=1e-7)


def test_errors(model):
    fixed = jaxvm.build_model("fixed", [jaxvm.Link("a", None, "revolute", (0, 0, 1), 1.0, np.eye(3))])
    with pytest.raises(ValueError, match="SE3"):
        forced.required_torque(fixed, MOTION, 0.0, jnp.zeros(1), jnp.zeros(1), jnp.zeros(1))
    tg = jnp.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="increasing"):
        forced.SampledBaseMotion.make(tg[::-1], jnp.tile(jnp.eye(3), (5, 1, 1)), jnp.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        forced.SampledBaseMotion.make(tg, jnp.tile(jnp.eye(3), (5, 1, 1)), jnp.full((5, 3), jnp.nan))
    with pytest.raises(ValueError, match=r"p \(5, 3\)"):
        forced.SampledBaseMotion.make(tg, jnp.tile(jnp.eye(3), (5, 1, 1)), jnp.zeros((4, 3)))


def test_ship_4dof_layouts_are_one_arm_offset_by_a_quarter_turn():
    """``boom_zero="horizontal"`` is the upright arm with joint 3 offset by -pi/2: the same torques
    under the section-3.5.4 roll, and the boom along +y at q = 0."""
    up, flat = (presets.ship_4dof(jnp.float64, boom_zero=b) for b in ("up", "horizontal"))
    roll = forced.roll_motion(5 / (4 * np.pi), 2 * np.pi / 5)
    q, qd, qdd = jnp.array([0.7, 0.4, 0.3, -0.8]), jnp.array([0.2, -0.3, 0.5, 0.1]), jnp.array([1.0, 0.5, -0.7, 0.3])
    offset = jnp.array([0.0, 0.0, -np.pi / 2, 0.0])
    for t in (0.0, 1.3):
        np.testing.assert_allclose(forced.required_torque(flat, roll, t, q, qd, qdd).total,
                                   forced.required_torque(up, roll, t, q + offset, qd, qdd).total, rtol=1e-10,
                                   atol=1e-8)
    R, p = jaxvm.kinematics.link_poses(flat, jnp.zeros(4))
    i = flat.site_body[flat.site_id("end_effector")]
    np.testing.assert_allclose(R[i] @ flat.site_pos[0] + p[i], [0.0, 2.2, 1.1], atol=1e-12)
    with pytest.raises(ValueError, match="boom_zero"):
        presets.ship_4dof(boom_zero="down")
