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

import jax
import jax.numpy as jnp

from jaxvm import kinematics, lie
from jaxvm import linalg as la
from jaxvm.model import BASE_GROUPS, Model, State


def _inertia_scalars(model: Model):
    return [la.unpack_matrix(model.inertia[i]) for i in range(model.n + 1)]


def _crba(model: Model, frames, inertias):
    """Composite-rigid-body algorithm in body frames: M as scalar rows (eq. 2.13).

    Equal to ``sum_i P_i^T I_i P_i`` for symmetric body inertias: the composite inertia of the
    subtree of body i, ``Ic_i = I_i + sum_c Ad_{g_ic}^{-T} Ic_c Ad_{g_ic}^{-1}``, gives
    ``M_kj = X_k . (Ad^T ... Ic_{j+1} X_j)`` for joint k on the path to joint j, the base columns
    ``H^T (...)`` and the base block ``H^T Ic_0 H``.
    """
    m, n = model.m, model.n
    cols = BASE_GROUPS[model.base]
    Ic = [[list(r) for r in I] for I in inertias]
    for k in reversed(range(n)):
        par = model.parent[k] + 1
        low = kinematics.inertia_to_parent(frames[k], Ic[k + 1])
        for i in range(6):
            for j in range(i + 1):
                Ic[par][i][j] = Ic[par][j][i] = la.add(Ic[par][i][j], low[i][j])
    nv = m + n
    M = [[0.0] * nv for _ in range(nv)]
    for a, ca in enumerate(cols):
        for b, cb in enumerate(cols):
            M[a][b] = Ic[0][ca][cb]
    X = [la.unpack_vector(model.joint_twist[k]) for k in range(n)]
    for k in range(n):
        F = la.matvec(Ic[k + 1], X[k])
        M[m + k][m + k] = la.dot(X[k], F)
        j = k
        while True:
            F = kinematics.coad_inv_apply(frames[j], F)
            j = model.parent[j]
            if j < 0:
                for a, ca in enumerate(cols):
                    M[a][m + k] = M[m + k][a] = F[ca]
                break
            M[m + j][m + k] = M[m + k][m + j] = la.dot(X[j], F)
    return M


def _mass_matrix_dense(model: Model, q):
    P = kinematics.link_jacobians(model, q)
    return jnp.einsum("iam,iab,ibn->mn", P, model.inertia, P)


def mass_matrix(model: Model, q):
    """Inertia matrix M(q), (m+n, m+n), symmetric positive definite (eq. 2.13).

    ``sum_i P_i^T I_i P_i``; on accelerators (see :func:`jaxvm.linalg.use_unrolled`) by the
    composite-rigid-body algorithm unrolled into elementwise operations.
    """
    if model.nv == 0:
        return jnp.zeros((0, 0), model.inertia.dtype)
    if not la.use_unrolled():
        return _mass_matrix_dense(model, q)
    like = jnp.zeros(q.shape[:-1], jnp.result_type(q.dtype, model.inertia.dtype))
    M = _crba(model, kinematics.joint_frames(model, q), _inertia_scalars(model))
    return la.pack_matrix(M, like)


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


def _rnea(model: Model, R0, frames, inertias, v, vdot, f_ext, with_gravity: bool):
    """Recursive Newton-Euler on unrolled scalars; ``vdot=None`` means zero accelerations."""
    m, n = model.m, model.n
    X = [la.unpack_vector(model.joint_twist[k]) for k in range(n)]
    vs = la.unpack_vector(v, model.nv)
    qd = vs[m:]
    V = [kinematics.base_twist_scalars(model, v)]
    if vdot is None:
        acc = (0.0,) * 6
        qdd = (0.0,) * n
    else:
        acc = kinematics.base_twist_scalars(model, vdot)
        qdd = la.unpack_vector(vdot, model.nv)[m:]
    if with_gravity:
        g = la.unpack_vector(model.gravity)
        acc = la.vsub(acc[:3], la.matTvec(R0, g)) + acc[3:]
    a = [acc]
    for k, par in enumerate(model.parent):
        Xqd = la.vscale(qd[k], X[k])
        Vk = la.vadd(kinematics.ad_inv_apply(frames[k], V[par + 1]), Xqd)
        ak = la.vadd(kinematics.ad_inv_apply(frames[k], a[par + 1]), la.vscale(qdd[k], X[k]))
        ak = la.vadd(ak, kinematics.ad_apply(Vk, Xqd))
        V.append(Vk)
        a.append(ak)
    F = []
    for i in range(n + 1):
        I = inertias[i]
        Fi = la.vadd(la.matvec(I, a[i]), kinematics.coad_neg_apply(V[i], la.matvec(I, V[i])))
        if f_ext is not None:
            Fi = la.vsub(Fi, la.unpack_vector(f_ext[..., i, :], 6))
        F.append(Fi)
    for k in reversed(range(n)):
        par = model.parent[k] + 1
        F[par] = la.vadd(F[par], kinematics.coad_inv_apply(frames[k], F[k + 1]))
    tau_b = tuple(F[0][c] for c in BASE_GROUPS[model.base])
    return tau_b + tuple(la.dot(X[k], F[k + 1]) for k in range(n))


def _inverse_dynamics_dense(model: Model, state: State, vdot, f_ext=None, with_gravity: bool = True,
                            body_wrench=None, world_vectors=()):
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
    if body_wrench is not None:  # the hook of aba_scalars, on arrays: (nb, 6) twists, (nb, 3) vectors
        vecs = [[lie.small_matvec(state.R.T, jnp.asarray(x, dtype)) for x in world_vectors]]
        for k, par in enumerate(model.parent):
            vecs.append([lie.small_matvec(Rj[k].T, x) for x in vecs[par + 1]])
        W = body_wrench(jnp.stack(V), [jnp.stack([b[j] for b in vecs]) for j in range(len(world_vectors))])
    F = []
    for i in range(model.n + 1):
        I = model.inertia[i]
        Fi = _mv(I, a[i]) - _mtv(lie.ad(V[i]), _mv(I, V[i]))
        if f_ext is not None:
            Fi = Fi - f_ext[i]
        if body_wrench is not None:
            Fi = Fi - W[i]
        F.append(Fi)
    for k in reversed(range(model.n)):
        par = model.parent[k] + 1
        F[par] = F[par] + _mtv(Ad_ip[k], F[k + 1])
    tau_q = jnp.stack([X[k] @ F[k + 1] for k in range(model.n)]) if model.n else jnp.zeros(0, dtype)
    return jnp.concatenate([H.T @ F[0], tau_q])


def _mv(A, x):
    return (A @ x[..., None])[..., 0]


def _mtv(A, x):
    return (jnp.swapaxes(A, -1, -2) @ x[..., None])[..., 0]


def _out_like(model: Model, state: State, *arrays):
    dtype = jnp.result_type(state.v.dtype, model.inertia.dtype, *[x.dtype for x in arrays if x is not None])
    shape = jnp.broadcast_shapes(state.v.shape[:-1], state.q.shape[:-1], state.R.shape[:-2])
    return jnp.zeros(shape, dtype)


def inverse_dynamics(model: Model, state: State, vdot, f_ext=None, with_gravity: bool = True):
    """Generalised forces tau with ``M vdot + C v + n - sum_i P_i^T f_ext_i = tau``.

    Recursive Newton-Euler on body twists (Featherstone's RNEA written with Ad/ad): gravity enters
    as a base acceleration ``-(R_0b^T g, 0)``. Unrolled into elementwise operations.
    """
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    vdot = jnp.asarray(vdot)
    if not la.use_unrolled():
        return _inverse_dynamics_dense(model, state, vdot, f_ext, with_gravity)
    tau = _rnea(model, la.unpack_matrix(state.R), kinematics.joint_frames(model, state.q),
                _inertia_scalars(model), state.v, vdot, f_ext, with_gravity)
    return la.pack_vector(tau, _out_like(model, state, vdot))


def bias_forces(model: Model, state: State, f_ext=None):
    """``C(q, v) v + n(Q) - sum P_i^T f_ext_i`` (RNEA with zero acceleration)."""
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    if not la.use_unrolled():
        return _inverse_dynamics_dense(model, state, jnp.zeros_like(state.v), f_ext)
    tau = _rnea(model, la.unpack_matrix(state.R), kinematics.joint_frames(model, state.q),
                _inertia_scalars(model), state.v, None, f_ext, True)
    return la.pack_vector(tau, _out_like(model, state))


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


def _leaf_constants(model: Model):
    """Per joint k, as if body k+1 were a leaf: ``[U (6), 1/D, I^a (36)]`` with ``U = I X_k``,
    ``D = X_k . U`` and ``I^a = I - U U^T / D``: model-only terms of the articulated-body
    algorithm, packed in one (n, 43) array so that under ``vmap`` they are one unbatched buffer."""
    I, X = model.inertia[..., 1:, :, :], model.joint_twist
    U = jnp.sum(I * X[..., None, :], -1)
    invD = 1.0 / jnp.sum(X * U, -1)
    Ia = I - U[..., :, None] * U[..., None, :] * invD[..., None, None]
    return jnp.concatenate([U, invD[..., None], Ia.reshape(Ia.shape[:-2] + (36,))], -1)


def aba_scalars(model: Model, R, q, v, tau, f_ext=None, body_wrench=None, world_vectors=()):
    """Articulated-body algorithm (Featherstone) on unrolled scalars, floating base included.

    Solves the same equations as ``M vdot = tau - C v - n + sum P_i^T f_ext_i`` (the RNEA of
    :func:`inverse_dynamics` run backwards), in O(n): no M and no (m+n)-sized factorisation.
    Gravity is a base acceleration offset ``a_g = -(R^T g, 0)``; the base block is
    ``(H^T I^A_0 H) vdot_b = tau_b - H^T (I^A_0 a_g + p^A_0)``, solved by an unrolled Cholesky.
    R (3x3), q, v, tau are arrays or tuples of scalars (:mod:`jaxvm.linalg`); returns nv scalars.

    ``body_wrench(i, V_i, vectors_i) -> 6 scalars`` adds a state-dependent wrench on body i (body
    frame, about its origin) from the body twist V_i of the first pass and ``vectors_i``, the
    inertial-frame 3-vectors ``world_vectors`` (e.g. gravity, an ocean current) expressed in body
    i's frame by the same recursion (``x_i = R_pi^T x_p``); :mod:`jaxvm.hydro` uses it so that its
    forces reuse the algorithm's kinematics instead of recomputing them.
    """
    m, n = model.m, model.n
    cols = BASE_GROUPS[model.base]
    frames = kinematics.joint_frames(model, q)
    inertias = _inertia_scalars(model)
    X = [la.unpack_vector(model.joint_twist[k]) for k in range(n)]
    vs = la.unpack_vector(v, model.nv)
    ts = la.unpack_vector(tau, model.nv)
    qd = vs[m:]
    # pass 1: velocities, velocity-product accelerations, bias forces
    V = [kinematics.base_twist_scalars(model, vs)]
    c = [None]
    for k, par in enumerate(model.parent):
        Xqd = la.vscale(qd[k], X[k])
        Vk = la.vadd(kinematics.ad_inv_apply(frames[k], V[par + 1]), Xqd)
        V.append(Vk)
        c.append(kinematics.ad_apply(Vk, Xqd))
    if body_wrench is not None:
        Rs = la.unpack_matrix(R)
        vecs = [[la.matTvec(Rs, la.unpack_vector(x, 3)) for x in world_vectors]]
        for k, par in enumerate(model.parent):
            vecs.append([la.matTvec(frames[k][0], x) for x in vecs[par + 1]])
    IA = [[list(r) for r in I] for I in inertias]
    pA = []
    for i in range(n + 1):
        pi = kinematics.coad_neg_apply(V[i], la.matvec(inertias[i], V[i]))
        if f_ext is not None:
            pi = la.vsub(pi, la.unpack_vector(f_ext[..., i, :], 6))
        if body_wrench is not None:
            pi = la.vsub(pi, body_wrench(i, V[i], vecs[i]))
        pA.append(list(pi))
    # pass 2: articulated inertias, leaves to base
    U, invD, u = [None] * n, [None] * n, [None] * n
    with jax.ensure_compile_time_eval():  # model constants stay constants (see linalg.baked_constants)
        leaf = _leaf_constants(model)
        leaf = [la.unpack_vector(leaf[..., k, :]) for k in range(n)]
    has_child = {par for par in model.parent}
    for k in reversed(range(n)):
        i, par = k + 1, model.parent[k] + 1
        if k in has_child:
            Uk = la.matvec(IA[i], X[k])
            invD[k] = 1.0 / la.dot(X[k], Uk)
            Ud = la.vscale(invD[k], Uk)
            Ia = [[la.sub(IA[i][r][s], la.mul(Ud[r], Uk[s])) if s <= r else 0.0 for s in range(6)]
                  for r in range(6)]
            for r in range(6):
                for s in range(r):
                    Ia[s][r] = Ia[r][s]
        else:  # a leaf: U, D and I^a depend on the model only
            lk = leaf[k]
            Uk = tuple(lk[r] for r in range(6))
            invD[k] = lk[6]
            Ia = [[lk[7 + 6 * r + s] for s in range(6)] for r in range(6)]
        u[k] = la.sub(ts[m + k], la.dot(X[k], pA[i]))
        U[k] = Uk
        pa = la.vadd(la.vadd(pA[i], la.matvec(Ia, c[i])), la.vscale(la.mul(u[k], invD[k]), Uk))
        low = kinematics.inertia_to_parent(frames[k], Ia)
        for r in range(6):
            for s in range(r + 1):
                IA[par][r][s] = IA[par][s][r] = la.add(IA[par][r][s], low[r][s])
        pA[par] = list(la.vadd(pA[par], kinematics.coad_inv_apply(frames[k], pa)))
    # base: gravity offset and the m x m articulated base block
    g = la.unpack_vector(model.gravity)
    a_g = la.vneg(la.matTvec(la.unpack_matrix(R), g)) + (0.0, 0.0, 0.0)
    if m:
        rhs0 = la.vadd(la.matvec(IA[0], a_g), pA[0])
        Mb = [[IA[0][ca][cb] for cb in cols] for ca in cols]
        vdot_b = la.spd_solve_unrolled(Mb, [la.sub(ts[a], rhs0[ca]) for a, ca in enumerate(cols)])
        a0 = list(a_g)
        for a, ca in enumerate(cols):
            a0[ca] = la.add(a0[ca], vdot_b[a])
    else:
        vdot_b, a0 = (), a_g
    # pass 3: accelerations, base to leaves
    acc = [tuple(a0)]
    qdd = [0.0] * n
    for k, par in enumerate(model.parent):
        ak = la.vadd(kinematics.ad_inv_apply(frames[k], acc[par + 1]), c[k + 1])
        qdd[k] = la.mul(la.sub(u[k], la.dot(U[k], ak)), invD[k])
        acc.append(la.vadd(ak, la.vscale(qdd[k], X[k])))
    return tuple(vdot_b) + tuple(qdd)


def forward_dynamics(model: Model, state: State, tau, f_ext=None):
    """Accelerations ``vdot = M^-1 (tau - C v - n + sum P_i^T f_ext_i)``.

    On the CPU (see :func:`jaxvm.linalg.use_unrolled`): M by :func:`mass_matrix`, the bias by
    RNEA and a Cholesky solve. On accelerators: the articulated-body algorithm unrolled into
    elementwise operations, which under ``jit(vmap(...))`` XLA fuses into a few loop kernels (no
    batched GEMM or cuSOLVER call). Both solve the same equations (M is SPD, eq. 2.13).
    """
    tau = jnp.asarray(tau)
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    if not la.use_unrolled():
        return forward_dynamics_dense(model, state, tau, f_ext)
    return forward_dynamics_unrolled(model, state, tau, f_ext)


def forward_dynamics_dense(model: Model, state: State, tau, f_ext=None, body_wrench=None, world_vectors=()):
    """:func:`forward_dynamics` by M, RNEA and a Cholesky solve (the CPU path). ``body_wrench(V,
    vectors) -> (nb, 6)`` is :func:`aba_scalars`'s hook on arrays: the stacked body twists (nb, 6) and
    the ``world_vectors`` in every body frame, each (nb, 3)."""
    M = _mass_matrix_dense(model, state.q)
    rhs = jnp.asarray(tau) - _inverse_dynamics_dense(model, state, jnp.zeros_like(state.v), f_ext,
                                                     body_wrench=body_wrench, world_vectors=world_vectors)
    return la.spd_solve(M, rhs)


def forward_dynamics_unrolled(model: Model, state: State, tau, f_ext=None, body_wrench=None, world_vectors=()):
    """:func:`forward_dynamics` by :func:`aba_scalars` (the accelerator path), with its
    ``body_wrench`` hook for state-dependent body wrenches."""
    tau = jnp.asarray(tau)
    vdot = aba_scalars(model, state.R, state.q, state.v, tau, f_ext, body_wrench, world_vectors)
    return la.pack_vector(vdot, _out_like(model, state, tau))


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

