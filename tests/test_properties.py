"""Property 1 (boundedness of M) and Property 2 (skew-symmetry of Mdot - 2C) of the paper
(boundedness-skew-symmetry-paper, eqs. 2, 12-16, 21-22, 29, 38), plus Mdot and dM/dq against autodiff.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import integrate, properties
from tests.helpers import random_model

# (base group, parents of the arm bodies, prismatic joints): chains and trees on several groups.
MODELS = {
    "SE3_chain": ("SE3", (None, 0, 1, 2), (2,)),
    "SE3_tree": ("SE3", (None, 0, 1, 1, 0), (2,)),
    "SO3_chain": ("SO3", (None, 0, 1), (1,)),
    "SE2_tree": ("SE2", (None, 0, 0, 2), (1,)),
    "fixed_chain": ("fixed", (None, 0, 1, 2), (3,)),
    "Schoenflies_chain": ("Schoenflies", (None, 0), ()),
    "SE2_nonholonomic_tree": ("SE2_nonholonomic", (None, 0, 0), (2,)),
}


def _samples(rng, model, k=20):
    return (jnp.asarray(rng.normal(size=(k, model.n))), jnp.asarray(rng.normal(size=(k, model.nv))))


def _residuals(model, qs, vs, form):
    """(||N + N^T||, v^T N v, ||N||, ||C_form v - C_skew v||) at each sample, N = Mdot - 2 C_form."""
    def one(q, v):
        N = properties.skew_matrix(model, q, v, form)
        Cv = jaxvm.coriolis_matrix(model, q, v, form) @ v - jaxvm.coriolis_matrix(model, q, v, "skew") @ v
        return (properties.skew_residual(model, q, v, form), properties.power_residual(model, q, v, form),
                jnp.linalg.norm(N), jnp.linalg.norm(Cv))
    return [np.asarray(x) for x in jax.jit(jax.vmap(one))(qs, vs)]


@pytest.mark.parametrize("name", list(MODELS))
def test_skew_form_makes_mdot_minus_2c_skew(name):
    base, parents, prismatic = MODELS[name]
    rng = np.random.default_rng(100 + list(MODELS).index(name))
    model = random_model(rng, base=base, parents=parents, prismatic=prismatic)
    qs, vs = _samples(rng, model)
    skew, power, norm, _ = _residuals(model, qs, vs, "skew")
    print(f"{name}: max ||N + N^T|| = {skew.max():.1e}, min ||N|| = {norm.min():.2f}")
    assert skew.max() < 1e-9, skew.max()
    assert np.abs(power).max() < 1e-9
    assert norm.min() > 1e-2  # N itself is far from zero: the check is not vacuous


def test_lagrange_form_conserves_power_but_is_not_skew():
    rng = np.random.default_rng(21)
    model = random_model(rng)
    qs, vs = _samples(rng, model)
    skew, power, norm, dCv = _residuals(model, qs, vs, "lagrange")
    assert np.abs(power).max() < 1e-9 * norm.max(), np.abs(power).max()
    # Eq. (2.26)'s C is a valid Coriolis matrix (the same C v as the skew form) ...
    assert dCv.max() < 1e-10
    # ... but Mdot - 2C is not skew-symmetric.
    assert skew.min() > 1e-2, skew.min()
    assert np.median(skew / norm) > 0.1
    print(f"lagrange form: max |v^T N v| = {np.abs(power).max():.1e}, min ||N + N^T|| = {skew.min():.2f}")


def test_mass_matrix_dot_and_derivatives_match_autodiff():
    base, parents, prismatic = MODELS["SE3_tree"]
    rng = np.random.default_rng(31)
    model = random_model(rng, base=base, parents=parents, prismatic=prismatic)
    qs, vs = _samples(rng, model, 3)

    @jax.jit
    @jax.vmap
    def both(q, v):
        mass = lambda x: jaxvm.mass_matrix(model, x)
        _, Mdot_ad = jax.jvp(mass, (q,), (v[model.m:],))
        dM_ad = jnp.moveaxis(jax.jacfwd(mass)(q), -1, 0)
        return properties.mass_matrix_dot(model, q, v), Mdot_ad, jaxvm.mass_matrix_derivatives(model, q), dM_ad

    Mdot, Mdot_ad, dM, dM_ad = (np.asarray(x) for x in both(qs, vs))
    np.testing.assert_allclose(Mdot, Mdot_ad, atol=1e-11)
    np.testing.assert_allclose(dM, dM_ad, atol=1e-11)
    assert np.linalg.norm(dM_ad[0]) > 1e-2


def test_boundedness_over_joint_samples():
    rng = np.random.default_rng(41)
    model = random_model(rng)
    samples = jnp.asarray(rng.uniform(-np.pi, np.pi, size=(64, model.n)))
    both = jax.jit(lambda s: (properties.boundedness(model, s), jax.vmap(lambda q: jaxvm.mass_matrix(model, q))(s)))
    (lo, hi), Ms = both(samples)
    eig = np.linalg.eigvalsh(np.asarray(Ms))
    np.testing.assert_allclose([float(lo), float(hi)], [eig.min(), eig.max()], rtol=1e-10)
    assert 0 < float(lo) and float(hi) < np.inf


def test_mass_matrix_bounded_while_euler_angle_inertia_becomes_singular():
    """As the base pitches towards +-90 degrees our M (a function of q only) keeps the same singular
    values, while the Euler-angle inertia M~ = J^-T M J^-1 (eq. 2.46) loses rank."""
    rng = np.random.default_rng(51)
    model = random_model(rng, parents=(None, 0, 1), prismatic=(1,))
    q = jnp.asarray(rng.normal(size=model.n))
    v = jnp.asarray(rng.normal(size=model.nv))
    phi, psi = 0.3, -0.8
    deltas = np.array([1.0, 0.3, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5])
    pitches = np.concatenate([np.pi / 2 - deltas, -np.pi / 2 + deltas])

    @jax.jit
    def at_pitch(th):
        theta = jnp.stack([phi, th, psi])
        state = jaxvm.State.make(model, R=jaxvm.lie.euler_zyx_to_rot(theta), q=q, v=v, dtype=jnp.float64)
        # M from the kinetic energy of the pitched state: the Hessian of T in v.
        M = jax.hessian(lambda vv: jaxvm.kinetic_energy(model, jaxvm.State(state.R, state.p, state.q, vv)))(v)
        Mt = properties.euler_angle_mass_matrix(model, q, theta)
        return (jnp.linalg.svd(M, compute_uv=False), jnp.linalg.svd(Mt, compute_uv=False), M)

    s_ref = np.linalg.svd(np.asarray(jaxvm.mass_matrix(model, q)), compute_uv=False)
    conds = []
    for th in pitches:
        s, st, M = map(np.asarray, at_pitch(th))
        np.testing.assert_allclose(s, s_ref, rtol=1e-12)  # sigma_min, sigma_max constant
        conds.append(st[0] / st[-1])
    conds = np.array(conds).reshape(2, -1)
    cond_M = s_ref[0] / s_ref[-1]
    print(f"cond(M) = {cond_M:.3g} at every pitch; cond(M~) at 90 deg - {deltas}: {conds[0]}")
    assert cond_M < 1e4
    for side in conds:
        assert side[0] < 1e2 * cond_M  # far from the singularity M~ is as well conditioned as M
        assert np.all(np.diff(side) > 0)  # and degrades monotonically towards it
        assert side[list(deltas).index(1e-4)] > 1e6  # within 1e-4 rad of +-90 deg
        assert side[-1] > 1e8
    # Exactly at 90 degrees M~ is singular (rank 6 + n - 1).
    st = np.linalg.svd(np.asarray(properties.euler_angle_mass_matrix(model, q, jnp.array([phi, np.pi / 2, psi]))),
                       compute_uv=False)
    assert st[-1] / st[0] < 1e-14


def test_euler_angle_mass_matrix_gives_the_same_kinetic_energy():
    """M~ is the inertia in the Euler-angle rates: with xi' = J(xi) zeta (eq. 2.56),
    1/2 xi'^T M~ xi' = 1/2 zeta^T M zeta away from the singularity."""
    rng = np.random.default_rng(61)
    model = random_model(rng, parents=(None, 0), prismatic=())
    for base in ("SE3", "SO3"):
        mdl = random_model(rng, base=base, parents=(None, 0), prismatic=()) if base == "SO3" else model
        q = jnp.asarray(rng.normal(size=mdl.n))
        zeta = jnp.asarray(rng.normal(size=mdl.nv))
        theta = jnp.array([0.4, -0.9, 1.7])
        blocks = [integrate.euler_rate_matrix(theta), jnp.eye(mdl.n)]
        if base == "SE3":
            blocks.insert(0, jaxvm.lie.euler_zyx_to_rot(theta))
        J = jax.scipy.linalg.block_diag(*blocks)
        np.testing.assert_allclose(J @ properties.euler_angle_jacobian_inv(mdl, theta), np.eye(mdl.nv), atol=1e-13)
        xid = J @ zeta
        Mt = properties.euler_angle_mass_matrix(mdl, q, theta)
        np.testing.assert_allclose(xid @ Mt @ xid, zeta @ jaxvm.mass_matrix(mdl, q) @ zeta, rtol=1e-12)
    with pytest.raises(ValueError, match="SE3 or SO3"):
        properties.euler_angle_mass_matrix(random_model(rng, base="SE2", parents=(None,), prismatic=()),
                                           jnp.zeros(1), jnp.zeros(3))


def test_unbounded_joints_name_the_prismatic_joints_and_their_causes():
    """Property 1 holds for revolute trees and fails for a prismatic joint downstream of a rotation
    (paper sec. 3.1): M grows like m |w x a|^2 q^2, and unbounded_joints names the joint and the
    rotations. Closed form: a revolute joint about z carrying a prismatic joint along x with a
    body of mass m, I_zz = J + m q^2 exactly, so the growth coefficient is m."""
    rng = np.random.default_rng(41)
    model = random_model(rng)  # SE3 base, revolute joints but joint 2, which is prismatic
    (bad,) = properties.unbounded_joints(model)
    assert (bad.joint, bad.body) == (2, "link2")
    assert bad.causes == ("base w_x", "base w_y", "base w_z", "link0", "link1"), bad.causes
    q = np.zeros(model.n)
    lam = []
    for qk in (np.pi, 100.0):
        q[2] = qk
        lam.append(float(np.linalg.eigvalsh(np.asarray(jaxvm.mass_matrix(model, q))).max()))
    print(f"\n{bad}; largest eigenvalue of M {lam[0]:.4g} at q_2 = pi, {lam[1]:.4g} at q_2 = 100")
    assert lam[1] / lam[0] > 100 and lam[1] / 100.0 ** 2 > 0.5 * bad.growth

    revolute = random_model(rng, prismatic=())
    assert properties.unbounded_joints(revolute) == ()
    assert properties.unbounded_joints(random_model(rng, base="T3", prismatic=(0, 1, 2, 3, 4, 5))) == ()

    def arm(second_axis):
        links = [jaxvm.Link("turn", None, "revolute", axis=(0, 0, 1), mass=1.0, inertia=np.eye(3) * 0.1),
                 jaxvm.Link("slide", "turn", "prismatic", axis=second_axis, mass=2.5, inertia=np.eye(3) * 0.01)]
        return jaxvm.build_model("fixed", links, dtype=jnp.float64)

    (radial,) = properties.unbounded_joints(arm((1, 0, 0)))
    assert radial.causes == ("turn",) and abs(radial.growth - 2.5) < 1e-9, radial
    assert properties.unbounded_joints(arm((0, 0, 1))) == ()  # sliding along the rotation axis: bounded
