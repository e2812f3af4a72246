"""Closed-form checks: a free rigid body (Kirchhoff), the 1-DoF prismatic arm of thesis section 2.7
(Fig. 2.2, eqs. 2.105 and 2.107), and revolute arms (a pendulum, a planar arm on an SO(2) base).

Every reference quantity is written out in this file, independently of jaxvm's algorithms.
Conventions: twists (v, w) linear first; ``M vdot + C v + n = tau``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from tests.helpers import random_inertia

ZERO_G = (0.0, 0.0, 0.0)


def skew(a):
    a = np.asarray(a)
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rigid_body_inertia(m, c, Jc):
    """6x6 inertia about the body origin, (v, w) order, written independently of jaxvm."""
    C = skew(c)
    return np.block([[m * np.eye(3), -m * C], [m * C, Jc - m * C @ C]])


def kirchhoff_bias(M, V):
    """C(V) V from Kirchhoff's equations with (P, L) = M V:

        dP/dt = P x w + F,    dL/dt = L x w + P x v + T,
    so ``M Vdot + C V = (F, T)`` with ``C V = -(P x w, L x w + P x v)``."""
    v, w = V[:3], V[3:]
    h = M @ V
    P, L = h[:3], h[3:]
    return -np.concatenate([np.cross(P, w), np.cross(L, w) + np.cross(P, v)])


def single_body(mass, com, inertia, base="SE3"):
    body = jaxvm.BaseBody("hull", mass, inertia, com=com)
    return jaxvm.build_model(base, [], base_body=body, gravity=ZERO_G, dtype=jnp.float64)


SINGLE_BODIES = {
    "diagonal": (3.0, (0.0, 0.0, 0.0), np.diag([1.0, 2.0, 3.0])),
    "full_with_com": (2.5, (0.1, -0.2, 0.3), random_inertia(np.random.default_rng(7), 2.5) + 0.1 * np.eye(3)),
}


# -- (i) a single rigid body on an SE(3) base ---------------------------------------------------
@pytest.mark.parametrize("case", list(SINGLE_BODIES))
def test_single_rigid_body_kirchhoff(case):
    mass, com, Jc = SINGLE_BODIES[case]
    model = single_body(mass, com, Jc)
    assert (model.n, model.m, model.nv) == (0, 6, 6)
    M_ref = rigid_body_inertia(mass, np.asarray(com), Jc)
    rng = np.random.default_rng(3)
    for _ in range(5):
        V = rng.normal(size=6)
        state = jaxvm.State.make(model, v=V, dtype=jnp.float64)
        M = np.asarray(jaxvm.mass_matrix(model, state.q))
        np.testing.assert_allclose(M, M_ref, atol=1e-14)
        bias = kirchhoff_bias(M_ref, V)
        P = M_ref[:3, :3] @ V[:3] + M_ref[:3, 3:] @ V[3:]  # M11 v1 + M12 v2
        L = M_ref[3:, :3] @ V[:3] + M_ref[3:, 3:] @ V[3:]  # M21 v1 + M22 v2
        C_fossen = -np.block([[np.zeros((3, 3)), skew(P)], [skew(P), skew(L)]])  # eq. (2.110)
        for form in ("skew", "lagrange"):
            C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, form))
            np.testing.assert_allclose(C @ V, bias, atol=1e-12, err_msg=form)
            # With no joints both forms reduce to the coadjoint term, i.e. Fossen's matrix.
            np.testing.assert_allclose(C, C_fossen, atol=1e-12, err_msg=form)
            np.testing.assert_allclose(C, -C.T, atol=1e-12)
        np.testing.assert_allclose(jaxvm.bias_forces(model, state), bias, atol=1e-12)
        tau = rng.normal(size=6)
        vdot = jaxvm.forward_dynamics(model, state, jnp.asarray(tau))
        np.testing.assert_allclose(vdot, np.linalg.solve(M_ref, tau - bias), atol=1e-11)


def test_eq_2_109_as_printed_is_a_typo():
    """Eq. (2.109) prints [[(Jw)^, 0], [m v^, (Jw)^]] for a diagonal body: it mixes m and J in the
    top-left block and has the wrong sign bottom-right. The corrected matrix with the same pattern,
    [[m w^, 0], [m v^, -(Jw)^]], reproduces Kirchhoff's C V (and v^ v = 0 makes its bottom-left
    block irrelevant); the printed one does not."""
    mass, com, Jc = SINGLE_BODIES["diagonal"]
    J = np.diag(Jc)
    M_ref = rigid_body_inertia(mass, np.zeros(3), Jc)
    V = np.array([0.3, -0.7, 1.1, 0.5, -0.4, 0.9])
    v, w = V[:3], V[3:]
    printed = np.block([[skew(J * w), np.zeros((3, 3))], [mass * skew(v), skew(J * w)]])
    corrected = np.block([[mass * skew(w), np.zeros((3, 3))], [mass * skew(v), -skew(J * w)]])
    bias = kirchhoff_bias(M_ref, V)
    np.testing.assert_allclose(corrected @ V, bias, atol=1e-14)
    assert np.linalg.norm(printed @ V - bias) > 0.1
    model = single_body(mass, com, Jc)
    C = jaxvm.coriolis_matrix(model, jnp.zeros(0), jnp.asarray(V), "skew")
    np.testing.assert_allclose(C @ V, corrected @ V, atol=1e-12)


# -- (ii) the 1-DoF prismatic arm on an SE(3) base (section 2.7, Fig. 2.2) ---------------------
MB, M1, L1 = 5.0, 1.5, 0.7  # base mass, arm mass, CoM distance l along the base z axis
JB = np.array([0.9, 1.3, 1.1])  # base inertia (diagonal, about its origin = its CoM)
J1 = np.array([0.05, 0.08, 0.11])  # arm link inertia about its CoM (diagonal)


def prismatic_model():
    """Arm frame at the base origin for q1 = 0, sliding along the base y axis (J_1 = e_y, eq. 2.105's
    coupling column [0 m 0 -ml 0 0]), CoM at (0, 0, l) in the arm frame, hence at (0, q1, l) in
    the base frame. This geometry reproduces eq. (2.105) exactly."""
    link = jaxvm.Link("slider", None, "prismatic", axis=(0.0, 1.0, 0.0), mass=M1, inertia=np.diag(J1),
                      com=(0.0, 0.0, L1))
    base = jaxvm.BaseBody("vehicle", MB, np.diag(JB))
    return jaxvm.build_model("SE3", [link], base_body=base, gravity=ZERO_G, dtype=jnp.float64)


def eq_2_105(q1):
    """Eq. (2.105) as printed, with M_b = m_b + m and J_t = J_b + J."""
    m, l, Mb = M1, L1, MB + M1
    Jt = JB + J1
    return jnp.array([
        [Mb, 0, 0, 0, m * l, -m * q1, 0],
        [0, Mb, 0, -m * l, 0, 0, m],
        [0, 0, Mb, m * q1, 0, 0, 0],
        [0, -m * l, m * q1, Jt[0] + m * l**2 + m * q1**2, 0, 0, -m * l],
        [m * l, 0, 0, 0, Jt[1] + m * l**2, -m * l * q1, 0],
        [-m * q1, 0, 0, 0, -m * l * q1, Jt[2] + m * q1**2, 0],
        [0, m, 0, -m * l, 0, 0, m],
    ])


def euler_poincare_bias(Mfun, q, v):
    """C v of ``T = 1/2 v^T M(q) v`` with a body-twist base and Euclidean joints, by autodiff:

        base:   d/dt (dT/dV) - ad_V^T (dT/dV) = tau_V     (Euler-Poincare; Kirchhoff for one body)
        joints: d/dt (dT/dqdot) - dT/dq       = tau_q     (Lagrange)
    with d/dt (M v) = M vdot + (dM/dq . qdot) v; returns everything but M vdot."""
    n = q.shape[0]
    dM = jax.jacfwd(Mfun)(q)  # (nv, nv, n)
    Mdot_v = jnp.einsum("ijk,k,j->i", dM, v[6:], v)
    dT_dq = 0.5 * jnp.einsum("ijk,i,j->k", dM, v, v)
    mu = (Mfun(q) @ v)[:6]
    V = v[:6]
    vb, w = V[:3], V[3:]
    ad = jnp.block([[_jskew(w), _jskew(vb)], [jnp.zeros((3, 3)), _jskew(w)]])  # ad_V, (v, w) order
    coad = ad.T @ mu
    return Mdot_v - jnp.concatenate([coad, jnp.zeros(n)]) - jnp.concatenate([jnp.zeros(6), dT_dq])


def _jskew(a):
    return jnp.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def test_prismatic_arm_mass_matrix_eq_2_105():
    model = prismatic_model()
    for q1 in (0.0, 0.4, -1.3, 2.0):
        M = np.asarray(jaxvm.mass_matrix(model, jnp.array([q1])))
        M_ref = np.asarray(eq_2_105(q1))
        for i in range(7):
            for j in range(7):
                assert abs(M[i, j] - M_ref[i, j]) < 1e-13, (q1, i, j, M[i, j], M_ref[i, j])


def test_prismatic_arm_joint_equation_eq_2_107():
    """The joint's equation of motion (last row of M vdot + C v = tau).

    Derivation: the arm's CoM sits at c = (0, q1, l) in the base frame; the joint force is the base-y
    component of m times its inertial acceleration, expressed in the base frame,
    ``a = vdot + w x v + wdot x c + 2 w x cdot + w x (w x c) + cddot``, which gives

        q1'' + vy' - l wx' + (vx + l wy) wz - vz wx - q1 wx^2 - q1 wz^2 = tau / m,

    i.e. the *final* line of eq. (2.107) is right. Its intermediate line (with the m/2 terms) is not:
    it carries ``-m/2 (vx + l wy) wz`` where ``+m (vx + l wy) wz`` belongs (its wz vx terms cancel)."""
    model = prismatic_model()
    rng = np.random.default_rng(11)
    for _ in range(10):
        q1 = rng.normal()
        v = rng.normal(size=7)
        vdot = rng.normal(size=7)
        vx, vy, vz, wx, wy, wz, qd = v
        dvy, dwx, qdd = vdot[1], vdot[3], vdot[6]
        m, l = M1, L1
        final_line = m * (qdd + dvy - l * dwx + (vx + l * wy) * wz - vz * wx - q1 * wx**2 - q1 * wz**2)
        middle_line = (m * qdd + m * dvy - m * l * dwx + m / 2 * wz * vx - m / 2 * wx * vz - m / 2 * vz * wx
                       - m * q1 * wx**2 - m / 2 * (vx + l * wy) * wz - m * q1 * wz**2)
        state = jaxvm.State.make(model, q=[q1], v=v, dtype=jnp.float64)
        tau = np.asarray(jaxvm.inverse_dynamics(model, state, jnp.asarray(vdot)))
        assert abs(tau[6] - final_line) < 1e-12
        assert abs(middle_line - final_line) > 1e-3  # the printed intermediate line is a typo
        M = np.asarray(jaxvm.mass_matrix(model, state.q))
        for form in ("skew", "lagrange"):
            C = np.asarray(jaxvm.coriolis_matrix(model, state.q, state.v, form))
            np.testing.assert_allclose((M @ vdot + C @ v)[6], final_line, atol=1e-12, err_msg=form)


def test_prismatic_arm_full_bias_matches_euler_poincare_of_eq_2_105():
    """All 7 rows of C v, against the Euler-Poincare/Lagrange equations of the printed M (2.105)."""
    model = prismatic_model()
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = jnp.asarray(rng.normal(size=1))
        v = jnp.asarray(rng.normal(size=7))
        ref = euler_poincare_bias(lambda qq: eq_2_105(qq[0]), q, v)
        state = jaxvm.State.make(model, q=q, v=v, dtype=jnp.float64)
        np.testing.assert_allclose(jaxvm.bias_forces(model, state), ref, atol=1e-12)
        for form in ("skew", "lagrange"):
            C = jaxvm.coriolis_matrix(model, q, v, form)
            np.testing.assert_allclose(C @ v, ref, atol=1e-12, err_msg=form)


# -- revolute arms -----------------------------------------------------------------------------
def test_pendulum_on_fixed_base():
    """Revolute joint about x through the base origin, CoM at distance l below it (q = 0 hangs
    down): M = J_x + m l^2, n = m g l sin q, C = 0."""
    m, l, g, Jx = 2.0, 0.8, 9.81, 0.07
    link = jaxvm.Link("pendulum", None, "revolute", axis=(1.0, 0.0, 0.0), mass=m,
                      inertia=np.diag([Jx, 0.05, 0.03]), com=(0.0, 0.0, -l))
    model = jaxvm.build_model("fixed", [link], gravity=(0.0, 0.0, -g), dtype=jnp.float64)
    assert (model.m, model.nv) == (0, 1)
    for q, qd in ((0.0, 0.0), (0.3, 1.2), (-2.0, -0.5), (np.pi / 2, 3.0)):
        state = jaxvm.State.make(model, q=[q], v=[qd], dtype=jnp.float64)
        M = jaxvm.mass_matrix(model, state.q)
        np.testing.assert_allclose(M, [[Jx + m * l**2]], atol=1e-13)
        np.testing.assert_allclose(jaxvm.gravity(model, state.g0b, state.q), [m * g * l * np.sin(q)], atol=1e-12)
        for form in ("skew", "lagrange"):
            np.testing.assert_allclose(jaxvm.coriolis_matrix(model, state.q, state.v, form), [[0.0]], atol=1e-13)
        tau = 0.7
        qdd = jaxvm.forward_dynamics(model, state, jnp.array([tau]))
        np.testing.assert_allclose(qdd, [(tau - m * g * l * np.sin(q)) / (Jx + m * l**2)], atol=1e-12)
        np.testing.assert_allclose(jaxvm.potential_energy(model, state), -m * g * l * np.cos(q), atol=1e-12)


def test_planar_revolute_arm_on_so2_base():
    """A yawing base (SO(2), inertia J_b about z) carrying a revolute link about z at distance a,
    CoM at l along the link's x axis: the two-link planar arm with theta1 = yaw, theta2 = q.

        M = [[J_b + J_l + m (a^2 + l^2 + 2 a l cos q), J_l + m (l^2 + a l cos q)],
             [J_l + m (l^2 + a l cos q),              J_l + m l^2]]
        C v = [-m a l sin q (2 w q' + q'^2),  m a l sin q w^2]"""
    Jb, Jl, m, a, l = 1.7, 0.09, 1.2, 0.6, 0.35
    base = jaxvm.BaseBody("turntable", 4.0, np.diag([2.0, 2.0, Jb]))
    link = jaxvm.Link("arm", None, "revolute", axis=(0.0, 0.0, 1.0), mass=m, inertia=np.diag([0.05, 0.06, Jl]),
                      pos=(a, 0.0, 0.0), com=(l, 0.0, 0.0))
    model = jaxvm.build_model("SO2", [link], base_body=base, gravity=ZERO_G, dtype=jnp.float64)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, w, qd = rng.normal(size=3)
        c, s = np.cos(q), np.sin(q)
        M_ref = np.array([[Jb + Jl + m * (a * a + l * l + 2 * a * l * c), Jl + m * (l * l + a * l * c)],
                          [Jl + m * (l * l + a * l * c), Jl + m * l * l]])
        bias_ref = np.array([-m * a * l * s * (2 * w * qd + qd**2), m * a * l * s * w**2])
        state = jaxvm.State.make(model, q=[q], v=[w, qd], dtype=jnp.float64)
        np.testing.assert_allclose(jaxvm.mass_matrix(model, state.q), M_ref, atol=1e-13)
        np.testing.assert_allclose(jaxvm.bias_forces(model, state), bias_ref, atol=1e-12)
        for form in ("skew", "lagrange"):
            C = jaxvm.coriolis_matrix(model, state.q, state.v, form)
            np.testing.assert_allclose(C @ state.v, bias_ref, atol=1e-12, err_msg=form)
