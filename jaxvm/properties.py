"""Boundedness of M and skew-symmetry of Mdot - 2C (thesis ch. 5, paper sections 5.5-5.6).

* :func:`mass_matrix_dot`          Mdot = sum_k dM/dq_k qdot_k (M depends on q only, eq. 2.13)
* :func:`boundedness`              extreme singular values of M over joint samples (Property 1)
* :func:`skew_residual`            ||N + N^T|| with N = Mdot - 2C (Property 2, paper eq. 38)
* :func:`power_residual`           v^T (Mdot - 2C) v, zero for every valid Coriolis form
* :func:`euler_angle_mass_matrix`  the Euler-angle inertia matrix J^-T M J^-1 (eq. 2.46, paper
                                   eq. 12 with eq. 20), which is singular at pitch +-90 degrees
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import block_diag

from jaxvm import checks, dynamics, kinematics, lie
from jaxvm.model import Model


def mass_matrix_dot(model: Model, q, v):
    """Mdot = sum_k dM/dq_k qdot_k (M depends on q only, eq. 2.13)."""
    kinematics.check_q(model, q, "mass_matrix_dot")
    checks.shape("v", v, (model.nv,), "mass_matrix_dot")
    return jnp.einsum("kij,k->ij", dynamics.mass_matrix_derivatives(model, q), v[model.m:])


def boundedness(model: Model, samples):
    """(min, max) singular value of M(q) over a batch of joint configurations ``samples`` (B, n).

    Property 1 of the paper (eq. 2): 0 < d1 <= ||M(q)|| <= d2 < inf. M does not depend on the
    base pose g_0b at all, so no base configuration needs sampling.
    """
    checks.trailing("samples", samples, (model.n,), "boundedness")
    s = jax.vmap(lambda q: jnp.linalg.svd(dynamics.mass_matrix(model, q), compute_uv=False))(samples)
    return jnp.min(s), jnp.max(s)


def skew_matrix(model: Model, q, v, form: str = "skew"):
    """``N = Mdot - 2C`` (paper eq. 38); skew-symmetric for ``form="skew"``."""
    return mass_matrix_dot(model, q, v) - 2 * dynamics.coriolis_matrix(model, q, v, form)


def skew_residual(model: Model, q, v, form: str = "skew"):
    """Frobenius norm of ``N + N^T`` with ``N = Mdot - 2C`` (zero iff N is skew-symmetric)."""
    N = skew_matrix(model, q, v, form)
    return jnp.linalg.norm(N + N.T)


def power_residual(model: Model, q, v, form: str = "lagrange"):
    """``v^T (Mdot - 2C) v``: zero for any valid Coriolis form (energy balance)."""
    return v @ skew_matrix(model, q, v, form) @ v


def euler_rate_matrix_inv(theta):
    """``T_Theta^-1`` of eq. (2.42) (zyx), ``w_b = T_Theta^-1 Theta'``: defined for every Theta,
    singular (rank 2) at pitch theta = +-90 degrees. Written in closed form, not by inversion::

        T^-1 = [[1, 0, -sin th], [0, cos ph, cos th sin ph], [0, -sin ph, cos th cos ph]]
    """
    phi, th = theta[..., 0], theta[..., 1]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(th), jnp.cos(th)
    one, zero = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.stack([jnp.stack([one, zero, -st], -1), jnp.stack([zero, cp, ct * sp], -1),
                      jnp.stack([zero, -sp, ct * cp], -1)], -2)


def euler_angle_jacobian_inv(model: Model, theta):
    """``J^-1(xi)`` for the velocity transformation ``xi' = J(xi) zeta`` of eq. (2.56) / paper
    eq. (20), ``J = blockdiag(R_0b(Theta), T_Theta(Theta), I_n)``, restricted to the base's
    selected directions (SE(3): the full 6 + n; SO(3): blockdiag(T_Theta, I_n)).

    ``J^-1 = blockdiag(R_0b^T, T_Theta^-1, I_n)`` exists in closed form for every Theta.
    """
    if model.base not in ("SE3", "SO3"):
        raise ValueError(f"Euler-angle coordinates need an SE3 or SO3 base, got {model.base!r}")
    theta = jnp.asarray(theta)
    dtype = theta.dtype
    Tinv = euler_rate_matrix_inv(theta)
    blocks = [Tinv]
    if model.base == "SE3":
        blocks = [lie.euler_zyx_to_rot(theta).T, Tinv]
    blocks.append(jnp.eye(model.n, dtype=dtype))
    return block_diag(*blocks)


def euler_angle_mass_matrix(model: Model, q, theta):
    """Inertia matrix in the Euler-angle generalised coordinates xi = (x, y, z, Theta, q):
    ``M~ = J^-T M J^-1`` (thesis eq. 2.46, paper eq. 12 with J of paper eq. 20).

    Unlike M (bounded, independent of the base pose), M~ depends on the base attitude Theta and
    loses rank at pitch theta = +-90 degrees, where T_Theta^-1 is singular (its smallest singular
    value, and with it sigma_min(M~), goes to zero like cos^2 theta).
    """
    Jinv = euler_angle_jacobian_inv(model, theta)
    return Jinv.T @ dynamics.mass_matrix(model, q) @ Jinv
