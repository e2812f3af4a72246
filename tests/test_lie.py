"""jaxvm.lie, the one home of the Lie algebra: hat/vee, exp/log on SO(3) and SE(3), Ad and ad,
dexp^-1, the right-acting update and the polar projection, each array form against its scalar
form (the unrolled code of the dynamics and the batched integrator) and against closed forms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxvm import lie
from jaxvm import linalg as la
from tests.helpers import random_rotation


def _rng(seed=0):
    return np.random.default_rng(seed)


def _scalars(x):
    return tuple(jnp.asarray(e) for e in np.asarray(x).reshape(-1))


def _rows(R):
    s = _scalars(R)
    return (s[0:3], s[3:6], s[6:9])


def _array(xs):
    return np.array([float(x) for x in xs])


def _twist_hat4(V):
    return np.asarray(lie.twist_hat(jnp.asarray(V)))


def test_hat_vee_and_cross():
    rng = _rng()
    w, x = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(np.asarray(lie.hat(jnp.asarray(w))) @ x, np.cross(w, x), atol=1e-15)
    np.testing.assert_allclose(lie.vee(lie.hat(jnp.asarray(w))), w, atol=0)
    # a NumPy input stays NumPy in its own dtype (the builders' float64, whatever JAX's default)
    H = lie.hat(w.astype(np.float64))
    assert isinstance(H, np.ndarray) and H.dtype == np.float64
    np.testing.assert_array_equal(H, np.asarray(lie.hat(jnp.asarray(w))))
    # the scalar form is the same matrix
    np.testing.assert_array_equal(np.array([[float(e) for e in row] for row in lie.hat_scalars(_scalars(w))]), H)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-7, np.pi])
def test_so3_exp_log_roundtrip_and_matrix_exponential(angle):
    rng = _rng(1)
    axis = rng.normal(size=3)
    w = angle * axis / np.linalg.norm(axis)
    R = np.asarray(lie.so3_exp(jnp.asarray(w)))
    np.testing.assert_allclose(R, scipy.linalg.expm(np.asarray(lie.hat(w))), atol=1e-14)
    back = np.asarray(lie.so3_log(jnp.asarray(R)))
    if angle < np.pi:
        np.testing.assert_allclose(back, w, atol=1e-7 if angle > 3 else 1e-13)
    np.testing.assert_allclose(np.asarray(lie.so3_exp(jnp.asarray(back))), R, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.7, 2.5])
def test_se3_exp_log_roundtrip_and_matrix_exponential(angle):
    rng = _rng(2)
    axis = rng.normal(size=3)
    V = np.concatenate([rng.normal(size=3), angle * axis / np.linalg.norm(axis)])
    R, p = (np.asarray(x) for x in lie.se3_exp(jnp.asarray(V)))
    G = scipy.linalg.expm(_twist_hat4(V))
    np.testing.assert_allclose(R, G[:3, :3], atol=1e-14)
    np.testing.assert_allclose(p, G[:3, 3], atol=1e-14)
    np.testing.assert_allclose(lie.se3_log(jnp.asarray(R), jnp.asarray(p)), V, atol=1e-12)


def test_right_exp_array_and_scalar_forms():
    rng = _rng(3)
    R, p, xi = random_rotation(rng), rng.normal(size=3), 0.4 * rng.normal(size=6)
    R1, p1 = lie.right_exp(jnp.asarray(R), jnp.asarray(p), jnp.asarray(xi))
    dR, dp = lie.se3_exp(jnp.asarray(xi))
    np.testing.assert_allclose(R1, R @ np.asarray(dR), atol=1e-15)
    np.testing.assert_allclose(p1, R @ np.asarray(dp) + p, atol=1e-15)
    Rs, ps = lie.right_exp_scalars(_rows(R), _scalars(p), _scalars(xi))
    np.testing.assert_allclose(_array(sum(Rs, ())), np.asarray(R1).reshape(-1), atol=1e-15)
    np.testing.assert_allclose(_array(ps), p1, atol=1e-15)
    # a structural zero twist is the identity update, exactly
    assert lie.right_exp_scalars(_rows(R), _scalars(p), (0.0,) * 6) == (_rows(R), _scalars(p))


def test_adjoint_and_bracket():
    """``Ad_g ad_V Ad_g^-1 = ad_{Ad_g V}``, ``Ad_{g^-1} = (Ad_g)^-1``, ``ad(X) V = [X, V]`` of the
    4x4 matrices, and the scalar bracket."""
    rng = _rng(4)
    R, p = jnp.asarray(random_rotation(rng)), jnp.asarray(rng.normal(size=3))
    X, V = rng.normal(size=6), rng.normal(size=6)
    Ad, Ad_inv = np.asarray(lie.adjoint(R, p)), np.asarray(lie.adjoint_inv(R, p))
    np.testing.assert_allclose(Ad @ Ad_inv, np.eye(6), atol=1e-14)
    np.testing.assert_allclose(Ad @ np.asarray(lie.ad(jnp.asarray(V))) @ Ad_inv, lie.ad(jnp.asarray(Ad @ V)),
                               atol=1e-13)
    XV = np.asarray(lie.ad(jnp.asarray(X))) @ V
    Xh, Vh = _twist_hat4(X), _twist_hat4(V)
    np.testing.assert_allclose(_twist_hat4(XV), Xh @ Vh - Vh @ Xh, atol=1e-14)
    np.testing.assert_allclose(_array(lie.bracket_scalars(_scalars(X), _scalars(V))), XV, atol=1e-15)
    # coad_skew(mu) V = -ad_V^T mu, skew
    mu = rng.normal(size=6)
    W = np.asarray(lie.coad_skew(jnp.asarray(mu)))
    np.testing.assert_allclose(W @ V, -np.asarray(lie.ad(jnp.asarray(V))).T @ mu, atol=1e-14)
    np.testing.assert_allclose(W, -W.T, atol=0)


def test_dexp_inv_right_is_the_derivative_of_the_right_update():
    """``d/dt exp(xi(t)) = exp(xi) (dexp_{-xi} xi')^`` so ``xi' = dexp^-1_{-xi}(V)`` moves
    ``exp(xi)`` with body twist V, to the truncation order O(|xi|^3 |V|); scalar form equal."""
    rng = _rng(5)
    V = rng.normal(size=6)
    for scale in (1e-1, 5e-2):
        xi = scale * rng.normal(size=6)
        xid = np.asarray(lie.dexp_inv(-jnp.asarray(xi), jnp.asarray(V)))
        # body twist of exp(xi(t)) with xi(t) = xi + t xid, by a central difference
        e = 1e-6
        Rp, pp = (np.asarray(x) for x in lie.se3_exp(jnp.asarray(xi + e * xid)))
        Rm, pm = (np.asarray(x) for x in lie.se3_exp(jnp.asarray(xi - e * xid)))
        R0, p0 = (np.asarray(x) for x in lie.se3_exp(jnp.asarray(xi)))
        body = np.concatenate([R0.T @ (pp - pm) / (2 * e), np.asarray(lie.vee(R0.T @ (Rp - Rm) / (2 * e)))])
        assert np.linalg.norm(body - V) < 10 * scale**3 * np.linalg.norm(V)
        np.testing.assert_allclose(_array(lie.dexp_inv_right_scalars(_scalars(xi), _scalars(V))), xid, atol=1e-15)


def test_reorthonormalize_is_quadratic_and_keeps_rotations():
    rng = _rng(6)
    R = random_rotation(rng)
    np.testing.assert_allclose(lie.reorthonormalize(jnp.asarray(R)), R, atol=1e-15)
    for eps in (1e-3, 1e-5):
        Rn = R + eps * rng.normal(size=(3, 3))
        P = np.asarray(lie.reorthonormalize(jnp.asarray(Rn)))
        err0 = np.abs(Rn.T @ Rn - np.eye(3)).max()
        err1 = np.abs(P.T @ P - np.eye(3)).max()
        assert err1 < 3 * err0**2 + 1e-15
        # the polar factor of Rn (the nearest rotation) to the same order
        U, _, Wt = np.linalg.svd(Rn)
        assert np.abs(P - U @ Wt).max() < 3 * err0**2 + 1e-15
    batch = jnp.asarray(np.stack([random_rotation(rng) for _ in range(4)]))
    np.testing.assert_allclose(jax.vmap(lie.reorthonormalize)(batch), batch, atol=1e-15)


def test_quaternion_and_euler_roundtrips():
    rng = _rng(7)
    R = random_rotation(rng)
    q = np.asarray(lie.rot_to_quat(jnp.asarray(R)))
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
    np.testing.assert_allclose(lie.quat_to_rot(jnp.asarray(q)), R, atol=1e-15)
    theta = np.array([0.3, -0.7, 1.9])
    np.testing.assert_allclose(lie.rot_to_euler_zyx(lie.euler_zyx_to_rot(jnp.asarray(theta))), theta, atol=1e-14)


def test_so3_coefficients_taylor_branch_is_continuous():
    """Both sides of t^2 = 1e-2, 2e-11 apart: they differ by the slope (|dA/dt^2| = 1/6) times the
    gap plus the truncation of the series (~1e-14), not by more."""
    t2 = jnp.asarray([1e-2 * (1 - 1e-9), 1e-2 * (1 + 1e-9)])
    for c in lie.so3_coefficients(t2):
        assert abs(float(c[0] - c[1])) < 1e-11
    # and the scalar code (structural constants pass through linalg's helpers)
    assert la.is_zero(lie.hat_scalars((0.0, 0.0, 0.0))[0][0])
