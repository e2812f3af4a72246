"""Vehicle-manipulator dynamics ``M(q) vdot + C(q, v) v + n(Q) = tau`` (thesis eq. 2.8, 2.14).

* :func:`mass_matrix`             M = sum_i P_i^T I_i P_i                  (eqs. 2.11-2.13, paper 21)
* :func:`mass_matrix_derivatives` dM/dq_k via Proposition 2.1              (eqs. 2.64-2.65, 2.95)
* :func:`coriolis_matrix`         ``form="lagrange"``: eq. (2.26)/Table 2.2;
                                  ``form="skew"``: paper eqs. (22), (29), (38)
* :func:`gravity`                 n(Q)                                     (eqs. 2.16-2.18)
* :func:`inverse_dynamics`        recursive Newton-Euler in body frames (O(n))
* :func:`forward_dynamics`        vdot by Cholesky of M

The base enters as body 0 with ``P_0 = [H, 0]`` and its full 6x6 inertia. The coadjoint term of
the base (the S-matrix part of eq. 2.15) is ``H^T W(mu) H`` with ``W(mu) V = -ad_V^T mu`` and mu the
full 6-vector momentum of the whole system in the base frame; this is the correct sign and also
covers the non-holonomic wheeled base, whose velocity directions are not a subalgebra. (The seed's
Table 2.2 writes ``-ad^T_{(Mv)_V}`` for SE(3), ``+(Mv)^`` for SO(3) and zero for SE(2) and X(z);
for the non-abelian groups SE(2) and X(z) that zero is a misprint, see tests/test_mujoco.py.)

External wrenches ``f_ext`` are (n+1, 6) arrays of (force, torque) on each body, expressed in the
body's own frame about its frame origin; ``tau`` is collocated with v (eq. 2.14).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxvm import kinematics, lie, linalg
from jaxvm.model import Model, State


def _mv(A, x):
    return (A @ x[..., None])[..., 0]


def _mtv(A, x):
    return (jnp.swapaxes(A, -1, -2) @ x[..., None])[..., 0]


def mass_matrix(model: Model, q):
    """Inertia matrix M(q), (m+n, m+n), symmetric positive definite (eq. 2.13)."""
    P = kinematics.link_jacobians(model, q)
    return jnp.einsum("iam,iab,ibn->mn", P, model.inertia, P)


def _mass_matrix_derivatives_from_jacobians(model: Model, P):
    """dM/dq_k from the body Jacobians (Proposition 2.1).

    With ``Y_ik = Ad_{g_ik} X_k`` (joint k's twist in body i's frame, i.e. column m+k of P_i)::

        dP_i/dq_k = -ad_{Y_ik} P_i D_k,      D_k = keeps the base columns and joints on the path to k
        dM/dq_k   = sum_i dP_i^T I_i P_i + P_i^T I_i dP_i
    """
    m, n = model.m, model.n
    Y = jnp.swapaxes(P[:, :, m:], 1, 2)  # (n+1, n, 6), zero where k is not on the path to i
    keep = jnp.concatenate(
        [jnp.ones((n, m), P.dtype), jnp.asarray(model.support[1:], P.dtype)], -1)  # (n, m+n)
    dP = -(lie.ad(Y) @ P[:, None]) * keep[None, :, None, :]  # (n+1, n, 6, m+n)
    IP = model.inertia @ P  # (n+1, 6, m+n)
    half = jnp.einsum("ikaj,ial->kjl", dP, IP)
    return half + jnp.swapaxes(half, -1, -2)


def mass_matrix_derivatives(model: Model, q):
    """``dM/dq_k`` for every joint, (n, m+n, m+n) (Proposition 2.1, eqs. 2.64-2.65)."""
    return _mass_matrix_derivatives_from_jacobians(model, kinematics.link_jacobians(model, q))


def system_momentum(model: Model, q, v):
    """Full 6-vector spatial momentum of the whole system in the base frame, about its origin."""
    R_b, p_b = kinematics.link_poses(model, q)
    P = kinematics.link_jacobians_from_poses(model, R_b, p_b)
    h = model.inertia @ (P @ v[..., None])  # (n+1, 6, 1) body momenta in body frames
    Ad_ib = lie.adjoint_inv(R_b, p_b)
    return jnp.sum(jnp.swapaxes(Ad_ib, -1, -2) @ h, 0)[..., 0]


def coriolis_matrix(model: Model, q, v, form: str = "lagrange"):
    """Coriolis and centripetal matrix C(q, v), (m+n, m+n).

    ``form="lagrange"`` (eq. 2.26, Table 2.2)::

        C = sum_k dM/dq_k qdot_k + [[H^T W(mu) H, 0], [-1/2 A, -1/2 B]],
        [A B]_{k,:} = (dM/dq_k v)^T

    ``form="skew"`` (paper eq. 22 with the time derivative on the right, as its proof of eq. 38
    requires; W_i from each body's own twist, paper eq. 29)::

        C = sum_i P_i^T I_i Pdot_i + P_i^T W(I_i P_i v) P_i

    for which Mdot - 2C is skew-symmetric. Both give the same C v.
    """
    m, n = model.m, model.n
    P = kinematics.link_jacobians(model, q)
    dM = _mass_matrix_derivatives_from_jacobians(model, P)
    qdot = v[m:]
    if form == "lagrange":
        C = jnp.einsum("kij,k->ij", dM, qdot)
        Cq = -0.5 * (dM @ v)  # (n, m+n): row k is -1/2 (dM/dq_k v)^T
        C = C.at[m:, :].add(Cq)
        if m:
            mu = system_momentum(model, q, v)
            H = jnp.asarray(model.H, v.dtype)
            C = C.at[:m, :m].add(H.T @ lie.coad_skew(mu) @ H)
        return C
    if form == "skew":
        Y = jnp.swapaxes(P[:, :, m:], 1, 2)
        keep = jnp.concatenate([jnp.ones((n, m), P.dtype), jnp.asarray(model.support[1:], P.dtype)], -1)
        dP = -(lie.ad(Y) @ P[:, None]) * keep[None, :, None, :]
        Pdot = jnp.einsum("ikaj,k->iaj", dP, qdot)
        V = P @ v  # (n+1, 6) body twists
        W = lie.coad_skew(jnp.einsum("iab,ib->ia", model.inertia, V))
        return jnp.einsum("iam,iab,ibn->mn", P, model.inertia, Pdot) + jnp.einsum(
            "iam,iab,ibn->mn", P, W, P)
    raise ValueError(f"form must be 'lagrange' or 'skew', got {form!r}")


def inverse_dynamics(model: Model, state: State, vdot, f_ext=None, with_gravity: bool = True):
    """Generalised forces tau with ``M vdot + C v + n - sum_i P_i^T f_ext_i = tau``.

    Recursive Newton-Euler on body twists (Featherstone's RNEA written with Ad/ad): gravity enters
    as a base acceleration ``-(R_0b^T g, 0)``.
    """
    m = model.m
    dtype = state.v.dtype
    H = jnp.asarray(model.H, dtype)
    Rj, pj = kinematics.joint_transforms(model, state.q)
    Ad_ip = lie.adjoint_inv(Rj, pj)  # (n, 6, 6) maps parent-frame twists into child frames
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
    tau_q = jnp.stack([X[k] @ F[k + 1] for k in range(model.n)]) if model.n else jnp.zeros(0, dtype)
    return jnp.concatenate([H.T @ F[0], tau_q])


def bias_forces(model: Model, state: State, f_ext=None):
    """``C(q, v) v + n(Q) - sum P_i^T f_ext_i`` (RNEA with zero acceleration)."""
    return inverse_dynamics(model, state, jnp.zeros_like(state.v), f_ext)


def gravity(model: Model, g0b, q):
    """Gravity vector n(Q) of eqs. (2.16)-(2.18), centre-of-mass offsets included.

    ``g0b`` is the base pose as a 4x4 matrix, a (R, p) pair or a :class:`State`.
    """
    if isinstance(g0b, State):
        R = g0b.R
    elif isinstance(g0b, (tuple, list)):
        R = g0b[0]
    else:
        R = g0b[..., :3, :3]
    st = State(R=R, p=jnp.zeros(3, q.dtype), q=q, v=jnp.zeros(model.nv, q.dtype))
    return bias_forces(model, st)


def forward_dynamics(model: Model, state: State, tau, f_ext=None):
    """Accelerations ``vdot = M^-1 (tau - C v - n + sum P_i^T f_ext_i)`` by Cholesky of M."""
    M = mass_matrix(model, state.q)
    rhs = tau - bias_forces(model, state, f_ext)
    return linalg.spd_solve(M, rhs)


def kinetic_energy(model: Model, state: State):
    """T = 1/2 v^T M(q) v (eq. 2.13)."""
    return 0.5 * state.v @ mass_matrix(model, state.q) @ state.v


def potential_energy(model: Model, state: State):
    """Gravitational potential ``-sum_i m_i g . c_0i`` of all bodies (base included)."""
    R, p = kinematics.world_link_poses(model, state)
    I = model.inertia
    mass = I[:, 0, 0]
    mc = jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1)  # m * c from the m c^ block
    com_world = p * mass[:, None] + (R @ mc[..., None])[..., 0]
    return -jnp.sum(com_world @ model.gravity)


def spatial_momentum(model: Model, state: State):
    """Total spatial momentum (linear, angular about the inertial origin) in the inertial frame:
    ``h_0 = Ad_{g_0b}^{-T} mu_b``."""
    mu = system_momentum(model, state.q, state.v)
    return lie.adjoint_inv(state.R, state.p).T @ mu


def total_energy(model: Model, state: State):
    return kinetic_energy(model, state) + potential_energy(model, state)

