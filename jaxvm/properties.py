"""Boundedness of M and skew-symmetry of Mdot - 2C (thesis ch. 5, paper section 5.5-5.6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvm import dynamics
from jaxvm.model import Model


def mass_matrix_dot(model: Model, q, v):
    """Mdot = sum_k dM/dq_k qdot_k (M depends on q only, eq. 2.13)."""
    return jnp.einsum("kij,k->ij", dynamics.mass_matrix_derivatives(model, q), v[model.m:])


def boundedness(model: Model, samples):
    """(min, max) singular value of M(q) over a batch of joint configurations ``samples`` (B, n).

    Property 1 of the paper (eq. 2): 0 < d1 <= ||M(q)|| <= d2 < inf.
    """
    s = jax.vmap(lambda q: jnp.linalg.svd(dynamics.mass_matrix(model, q), compute_uv=False))(samples)
    return jnp.min(s), jnp.max(s)


def skew_residual(model: Model, q, v, form: str = "skew"):
    """Frobenius norm of ``N + N^T`` with ``N = Mdot - 2C`` (zero iff N is skew-symmetric)."""
    N = mass_matrix_dot(model, q, v) - 2 * dynamics.coriolis_matrix(model, q, v, form)
    return jnp.linalg.norm(N + N.T)


def power_residual(model: Model, q, v, form: str = "lagrange"):
    """``v^T (Mdot - 2C) v``: zero for any valid Coriolis form (energy balance)."""
    N = mass_matrix_dot(model, q, v) - 2 * dynamics.coriolis_matrix(model, q, v, form)
    return v @ N @ v
