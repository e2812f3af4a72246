"""The forward dynamics as it was before the unrolled rewrite (jaxvm commit 3e01daa), kept only
so that ``benchmarks/core.py --baseline`` can time old and new code side by side in one run.

Batched 3x3/6x6 matrix products (``@``/``einsum``), an einsum mass matrix
``sum_i P_i^T I_i P_i`` and ``jax.scipy.linalg.cho_solve``. Not part of the library.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl

from jaxvm import lie
from jaxvm.model import Model, State


def _mv(A, x):
    return (A @ x[..., None])[..., 0]


def _mtv(A, x):
    return (jnp.swapaxes(A, -1, -2) @ x[..., None])[..., 0]


def joint_transforms(model: Model, q):
    a, r = model.joint_axis, model.joint_anchor
    s, c = jnp.sin(q)[:, None, None], jnp.cos(q)[:, None, None]
    A = lie.hat(a)
    R_rev = jnp.eye(3, dtype=q.dtype) + s * A + (1 - c) * (A @ A)
    p_rev = r - (R_rev @ r[..., None])[..., 0]
    rev = jnp.asarray(model.is_revolute)
    R_j = jnp.where(rev[:, None, None], R_rev, jnp.eye(3, dtype=q.dtype))
    p_j = jnp.where(rev[:, None], p_rev, a * q[:, None])
    return lie.compose(model.offset_rot, model.offset_pos, R_j, p_j)


def link_poses(model: Model, q):
    Rj, pj = joint_transforms(model, q)
    Rs = [jnp.eye(3, dtype=q.dtype)]
    ps = [jnp.zeros(3, dtype=q.dtype)]
    for k, par in enumerate(model.parent):
        R, p = lie.compose(Rs[par + 1], ps[par + 1], Rj[k], pj[k])
        Rs.append(R)
        ps.append(p)
    return jnp.stack(Rs), jnp.stack(ps)


def link_jacobians(model: Model, q):
    R_b, p_b = link_poses(model, q)
    dtype = R_b.dtype
    Ad = lie.adjoint(R_b[1:], p_b[1:])
    S = (Ad @ model.joint_twist[..., None])[..., 0]
    mask = jnp.asarray(model.support, dtype)
    J = jnp.swapaxes(S, 0, 1)[None] * mask[:, None, :]
    H = jnp.broadcast_to(jnp.asarray(model.H, dtype), (model.n + 1, 6, model.m))
    return lie.adjoint_inv(R_b, p_b) @ jnp.concatenate([H, J], -1)


def mass_matrix(model: Model, q):
    P = link_jacobians(model, q)
    return jnp.einsum("iam,iab,ibn->mn", P, model.inertia, P)


def inverse_dynamics(model: Model, state: State, vdot, f_ext=None, with_gravity: bool = True):
    m = model.m
    dtype = state.v.dtype
    H = jnp.asarray(model.H, dtype)
    Rj, pj = joint_transforms(model, state.q)
    Ad_ip = lie.adjoint_inv(Rj, pj)
    X = model.joint_twist
    qd, qdd = state.v[m:], vdot[m:]
    V = [H @ state.v[:m]]
    a = [H @ vdot[:m]]
    if with_gravity:
        a[0] = a[0] - jnp.concatenate([state.R.T @ model.gravity, jnp.zeros(3, dtype)])
    for k, par in enumerate(model.parent):
        Vk = _mv(Ad_ip[k], V[par + 1]) + X[k] * qd[k]
        ak = _mv(Ad_ip[k], a[par + 1]) + X[k] * qdd[k] + _mv(lie.ad(Vk), X[k] * qd[k])
        V.append(Vk)
        a.append(ak)
    F = []
    for i in range(model.n + 1):
        I = model.inertia[i]
        Fi = _mv(I, a[i]) - _mtv(lie.ad(V[i]), _mv(I, V[i]))
        if f_ext is not None:
            Fi = Fi - f_ext[i]
        F.append(Fi)
    for k in reversed(range(model.n)):
        par = model.parent[k] + 1
        F[par] = F[par] + _mtv(Ad_ip[k], F[k + 1])
    tau_q = jnp.stack([X[k] @ F[k + 1] for k in range(model.n)])
    return jnp.concatenate([H.T @ F[0], tau_q])


def forward_dynamics(model: Model, state: State, tau, f_ext=None):
    M = mass_matrix(model, state.q)
    rhs = tau - inverse_dynamics(model, state, jnp.zeros_like(state.v), f_ext)
    return jsl.cho_solve(jsl.cho_factor(M, lower=True), rhs)
