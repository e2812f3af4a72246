"""Vehicle-manipulator dynamics ``M(q) vdot + C(q, v) v + n(Q) = tau`` (thesis eq. 2.8, 2.14).

* :func:`mass_matrix`             M = sum_i P_i^T I_i P_i                  (eqs. 2.11-2.13, paper 21)
* :func:`mass_matrix_derivatives` dM/dq_k via Proposition 2.1              (eqs. 2.64-2.65, 2.95)
* :func:`coriolis_matrix`         ``form="lagrange"``: eq. (2.26)/Table 2.2;
                                  ``form="skew"``: paper eqs. (22), (29), (38)
* :func:`gravity`                 n(Q)                                     (eqs. 2.16-2.18)
* :func:`inverse_dynamics`        recursive Newton-Euler in body frames (O(n))
* :func:`forward_dynamics`        vdot by the articulated-body algorithm (O(n))

Each tree algorithm (:func:`crba`, :func:`rnea`, :func:`aba`) is written once on the leaf
operations ``ops`` of an implementation (:func:`jaxvm.kinematics.ops`): ``"dense"`` arrays over
the bodies of a tree level, or ``"unrolled"`` scalars (:mod:`jaxvm.linalg`). The public functions
take ``impl="auto" | "dense" | "unrolled"`` (checked by :func:`jaxvm.linalg.resolve_impl`); both
implementations compute the same functions.

The base enters as body 0 with ``P_0 = [H, 0]`` and its full 6x6 inertia. The coadjoint term of
the base (the S-matrix part of eq. 2.15) is ``H^T W(mu) H`` with ``W(mu) V = -ad_V^T mu`` and mu the
full 6-vector momentum of the whole system in the base frame; this is the correct sign and also
covers the non-holonomic wheeled base, whose velocity directions are not a subalgebra. (The seed's
Table 2.2 writes ``-ad^T_{(Mv)_V}`` for SE(3), ``+(Mv)^`` for SO(3) and zero for SE(2) and X(z);
for the non-abelian groups SE(2) and X(z) that zero is a misprint, see tests/test_mujoco.py.)

External wrenches ``f_ext`` are (n+1, 6) arrays of (force, torque) on each body, expressed in the
body's own frame about its frame origin; ``tau`` is collocated with v (eq. 2.14).

State-dependent body wrenches (:mod:`jaxvm.hydro`) plug in through one hook, the same on both
implementations: ``body_wrench(ops, V, vectors) -> W``, with V the body twists of the algorithm's
first pass (a collection over the n+1 bodies), ``vectors`` the inertial-frame 3-vectors
``world_vectors`` (gravity, an ocean current, ...) carried down the tree into every body frame
(``x_i = R_pi^T x_p``), and W a collection of body wrenches (body frame, about its origin) that
acts like ``f_ext``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxvm import checks, kinematics, lie
from jaxvm import linalg as la
from jaxvm.model import Model, State


# -- the tree algorithms, written once on an implementation's leaf operations -------------------
def crba(ops, model: Model, q):
    """Composite-rigid-body algorithm in body frames: M(q) (eq. 2.13) in ``ops``' representation.

    Equal to ``sum_i P_i^T I_i P_i`` for symmetric body inertias. The composite inertia of the
    subtree of body i, ``Ic_i = I_i + sum_c Ad_{g_ic}^{-T} Ic_c Ad_{g_ic}^{-1}``, gives the force
    ``F_k = Ic_{k+1} X_k`` of joint k; carried up the tree into each ancestor's frame it gives
    ``M_jk = X_j . F_k`` for the joints j on the path to k, the base columns ``H^T F_k`` and the
    base block ``H^T Ic_0 H``.
    """
    frames, X = ops.joint_frames(model, q), ops.joint_twists(model)
    Ic, _ = ops.up(model, lambda Ic_c, fr: (None, ops.inertia_to_parent(fr, Ic_c)), ops.inertias(model), frames)
    F = ops.bodies(ops.mv, ops.rest(Ic), X)
    B, _ = ops.up(model, lambda B_c, fr: (None, ops.coad_inv_columns(fr, B_c)), ops.unit_columns(model, F), frames)
    Mqq = ops.symmetric_arm_block(model, ops.bodies(ops.dot_columns, X, ops.rest(B)))
    return ops.assemble(model, ops.base_block(model, ops.item(Ic, 0)), ops.base_columns(model, ops.item(B, 0)), Mqq)


def _body_vectors(ops, R, world_vectors):
    return [ops.mtv(R, ops.vector(x, 3)) for x in world_vectors]


def _bias_wrenches(ops, model, I, V, vecs, f_ext, body_wrench):
    """Per body ``-ad_V^T I V - f_ext - body_wrench``: the velocity-product momentum rate less the
    applied wrenches."""
    p = ops.bodies(lambda I, V: ops.coad_neg(V, ops.mv(I, V)), I, V)
    if f_ext is not None:
        p = ops.bodies(ops.sub, p, ops.rows(f_ext, model.n + 1, 6))
    if body_wrench is not None:
        p = ops.bodies(ops.sub, p, body_wrench(ops, V, vecs))
    return p


def rnea(ops, model: Model, R, q, v, vdot=None, f_ext=None, with_gravity: bool = True, body_wrench=None,
         world_vectors=()):
    """Recursive Newton-Euler in body frames (Featherstone's RNEA written with Ad/ad, eq. 2.14):
    generalised forces ``M vdot + C v + n - sum_i P_i^T (f_ext_i + W_i)``, W from ``body_wrench``.
    Gravity enters as a base acceleration ``-(R_0b^T g, 0)``; ``vdot=None`` means zero
    accelerations (the bias forces). A joint's twist is ``ops.motion(X_k, qdot_k)`` (``X_k qdot_k``
    for a 1-DoF joint, ``S_k w_k`` for a ball joint, :class:`jaxvm.kinematics.BallDenseOps`), its
    velocity-product acceleration ``ad_{V_k} (S_k w_k)`` and its force ``S_k^T F_k``; ``q`` is the
    joint configuration of :func:`jaxvm.kinematics.joint_configuration`."""
    dtype = ops.dtype(v)
    frames, X, I = ops.joint_frames(model, q), ops.joint_twists(model), ops.inertias(model)
    Rm = ops.matrix(R)
    _, qd = ops.split(model, v)
    if vdot is None:
        a0, qdd = ops.zeros(6, dtype), ops.joint_zeros(model, dtype)
    else:
        a0, (_, qdd) = ops.base_twist(model, vdot), ops.split(model, vdot)
    if with_gravity:
        a0 = ops.sub(a0, ops.join(ops.mtv(Rm, ops.vector(model.gravity, 3)), ops.zeros(3, dtype)))

    def down(parent, x):
        Vp, ap, vecs = parent
        fr, Xk, qdk, qddk = x
        Xqd = ops.motion(Xk, qdk)
        Vk = ops.add(ops.ad_inv(fr, Vp), Xqd)
        ak = ops.add(ops.add(ops.ad_inv(fr, ap), ops.motion(Xk, qddk)), ops.ad(Vk, Xqd))
        return (Vk, ak, [ops.mtv(fr[0], y) for y in vecs]), None

    root = (ops.base_twist(model, v), a0, _body_vectors(ops, Rm, world_vectors))
    carry, _ = ops.down(model, down, root, ops.zip(frames, X, qd, qdd))
    V, a, vecs = (ops.field(carry, j) for j in range(3))
    F = ops.bodies(ops.add, ops.bodies(ops.mv, I, a), _bias_wrenches(ops, model, I, V, vecs, f_ext, body_wrench))
    F, _ = ops.up(model, lambda F_c, fr: (None, ops.coad_inv(fr, F_c)), F, frames)
    return ops.concat(model, ops.base_values(model, ops.item(F, 0)), ops.bodies(ops.project, X, ops.rest(F)))


def aba(ops, model: Model, R, q, v, tau, f_ext=None, body_wrench=None, world_vectors=()):
    """Articulated-body algorithm (Featherstone), floating base included: the vdot with
    ``M vdot = tau - C v - n + sum_i P_i^T (f_ext_i + W_i)`` (the :func:`rnea` run backwards), in
    O(n), with no M and no (m+n)-sized factorisation.

    Gravity is a base acceleration offset ``a_g = -(R^T g, 0)``; the base block is
    ``(H^T I^A_0 H) vdot_b = tau_b - H^T (I^A_0 a_g + p^A_0)``, an m x m Cholesky solve.
    """
    dtype = ops.dtype(v)
    frames, X, I = ops.joint_frames(model, q), ops.joint_twists(model), ops.inertias(model)
    Rm = ops.matrix(R)
    _, qd = ops.split(model, v)
    tau_b, tau_q = ops.split(model, tau)

    # pass 1: velocities, velocity-product accelerations c, body vectors; then the bias forces
    def down(parent, x):
        Vp, vecs = parent
        fr, Xk, qdk = x
        Xqd = ops.scale(qdk, Xk)
        Vk = ops.add(ops.ad_inv(fr, Vp), Xqd)
        return (Vk, [ops.mtv(fr[0], y) for y in vecs]), ops.ad(Vk, Xqd)

    carry, c = ops.down(model, down, (ops.base_twist(model, v), _body_vectors(ops, Rm, world_vectors)),
                        ops.zip(frames, X, qd))
    V, vecs = ops.field(carry, 0), ops.field(carry, 1)
    pA = _bias_wrenches(ops, model, I, V, vecs, f_ext, body_wrench)

    # pass 2: articulated inertias and bias forces, leaves to base
    def up(acc, x):
        IA, pAi = acc
        fr, Xk, ck, tk, leaf = x
        if leaf is None:
            Uk = ops.mv(IA, Xk)
            invD = ops.recip(ops.dot(Xk, Uk))
            Ia = ops.sym_rank1_sub(IA, ops.scale(invD, Uk), Uk)
        else:  # a leaf body: U, D and I^a depend on the model only
            Uk, invD, Ia = leaf
        u = ops.s_sub(tk, ops.dot(Xk, pAi))
        pa = ops.add(ops.add(pAi, ops.mv(Ia, ck)), ops.scale(ops.s_mul(u, invD), Uk))
        return (Uk, invD, u), (ops.inertia_to_parent(fr, Ia), ops.coad_inv(fr, pa))

    acc, art = ops.up(model, up, ops.zip(I, pA), ops.zip(frames, X, c, tau_q, ops.leaf_articulation(model)))
    IA0, pA0 = ops.item(acc, 0)

    # the base: gravity offset and the m x m articulated base block
    a0 = ops.neg(ops.join(ops.mtv(Rm, ops.vector(model.gravity, 3)), ops.zeros(3, dtype)))
    if model.m:
        rhs0 = ops.add(ops.mv(IA0, a0), pA0)
        vdot_b = ops.solve(ops.base_block(model, IA0), ops.sub(tau_b, ops.base_values(model, rhs0)))
        a0 = ops.add(a0, ops.lift_base(model, vdot_b))
    else:
        vdot_b = tau_b

    # pass 3: accelerations, base to leaves
    def down3(ap, x):
        fr, ck, (Uk, invD, u), Xk = x
        ak = ops.add(ops.ad_inv(fr, ap), ck)
        qdd = ops.s_mul(ops.s_sub(u, ops.dot(Uk, ak)), invD)
        return ops.add(ak, ops.scale(qdd, Xk)), qdd

    _, qdd = ops.down(model, down3, a0, ops.zip(frames, c, art, X))
    return ops.concat(model, vdot_b, ops.joint_zeros(model, dtype) if qdd is None else qdd)


# -- the public functions ---------------------------------------------------------------------
def _out(ops, model: Model, x, *like):
    """An algorithm's generalised vector as an array (unrolled scalars packed with the dtype of
    the model and of ``like``)."""
    if isinstance(ops, kinematics.DenseOps):
        return x
    dtype = jnp.result_type(model.inertia.dtype, *[jnp.result_type(a) for a in like])
    return la.pack_vector(x, jnp.zeros((), dtype))


def _check_f_ext(model: Model, f_ext, where):
    if f_ext is not None:
        checks.shape("f_ext", f_ext, (model.n + 1, 6), where)


def mass_matrix(model: Model, q, *, impl: str = "auto", ball_R=None):
    """Inertia matrix M(q), (nv, nv), symmetric positive definite (eq. 2.13), by :func:`crba`;
    for a model with ball joints (rotations ``ball_R``) as ``sum_i P_i^T I_i P_i`` (eq. 2.13) on
    the body Jacobians, whose ball columns are the child-frame subspaces S_k."""
    ops = kinematics.ops(impl, model, "mass_matrix")
    kinematics.check_q(model, q, "mass_matrix", ball_R)
    if model.nv == 0:
        return jnp.zeros((0, 0), model.inertia.dtype)
    q = jnp.asarray(q)
    if model.nb:
        P = kinematics.link_jacobians(model, q, ball_R)
        M = jnp.einsum("iam,iab,ibn->mn", P, model.inertia, P)
        return 0.5 * (M + jnp.swapaxes(M, -1, -2))
    M = crba(ops, model, q)
    if ops is kinematics.DENSE:
        return M
    return la.pack_matrix(M, jnp.zeros((), jnp.result_type(q.dtype, model.inertia.dtype)))


def _derivative_keep(model: Model, dtype):
    """(nv - m, nv) mask D_k of Proposition 2.1 per arm velocity entry k: the base columns and the
    entries of the joints on the path to k's joint, less the other entries of k's own ball joint
    (its subspace is constant in the child frame, so they do not turn with k's local coordinate)."""
    dj = np.asarray(model.dof_joint, int)
    keep = model.support[1:][np.ix_(dj, dj)]
    if model.nb:
        keep = keep & ((dj[:, None] != dj[None, :]) | np.eye(len(dj), dtype=bool))
    return jnp.concatenate([jnp.ones((len(dj), model.m), dtype), jnp.asarray(keep, dtype)], -1)


def _jacobian_derivatives(model: Model, P):
    """``dP_i/dq_k = -ad_{Y_ik} P_i D_k`` (Proposition 2.1) for every body i and arm entry k:
    (n+1, nv - m, 6, nv)."""
    Y = jnp.swapaxes(P[:, :, model.m:], 1, 2)  # (n+1, nv-m, 6), zero where k is not on the path to i
    return -(lie.ad(Y) @ P[:, None]) * _derivative_keep(model, P.dtype)[None, :, None, :]


def _mass_matrix_derivatives_from_jacobians(model: Model, P):
    """dM/dq_k from the body Jacobians (Proposition 2.1).

    With ``Y_ik = Ad_{g_ik} X_k`` (joint k's twist in body i's frame, i.e. column m+k of P_i)::

        dP_i/dq_k = -ad_{Y_ik} P_i D_k,      D_k = keeps the base columns and joints on the path to k
        dM/dq_k   = sum_i dP_i^T I_i P_i + P_i^T I_i dP_i

    For the entry k = (ball joint, axis e_i) q_k is the local coordinate of ``Q -> Q exp(q_k e_i^)``
    at q_k = 0 (the child-frame rotation the ball's rate w_i generates), and D_k leaves out the
    ball's other two columns (:func:`_derivative_keep`).
    """
    dP = _jacobian_derivatives(model, P)  # (n+1, nv-m, 6, nv)
    IP = model.inertia @ P  # (n+1, 6, nv)
    half = jnp.einsum("ikaj,ial->kjl", dP, IP)
    return half + jnp.swapaxes(half, -1, -2)


def mass_matrix_derivatives(model: Model, q, ball_R=None):
    """``dM/dq_k`` for every arm velocity entry, (nv - m, nv, nv) (Proposition 2.1, eqs. 2.64-2.65;
    (n, m+n, m+n) without ball joints). For a ball joint's entries, the derivatives along its
    child-frame local coordinates (:func:`_mass_matrix_derivatives_from_jacobians`), so that
    ``Mdot = sum_k dM/dq_k v_{m+k}`` along any motion."""
    kinematics.check_q(model, q, "mass_matrix_derivatives", ball_R)
    return _mass_matrix_derivatives_from_jacobians(model, kinematics.link_jacobians(model, q, ball_R))


def system_momentum(model: Model, q, v, ball_R=None):
    """Full 6-vector spatial momentum of the whole system in the base frame, about its origin."""
    kinematics.check_q(model, q, "system_momentum", ball_R)
    checks.shape("v", v, (model.nv,), "system_momentum")
    R_b, p_b = kinematics.link_poses(model, q, ball_R)
    P = kinematics.link_jacobians_from_poses(model, R_b, p_b)
    h = model.inertia @ (P @ v[..., None])  # (n+1, 6, 1) body momenta in body frames
    Ad_ib = lie.adjoint_inv(R_b, p_b)
    return jnp.sum(jnp.swapaxes(Ad_ib, -1, -2) @ h, 0)[..., 0]


def coriolis_matrix(model: Model, q, v, form: str = "lagrange", *, impl: str = "auto", ball_R=None):
    """Coriolis and centripetal matrix C(q, v), (nv, nv).

    ``form="lagrange"`` (eq. 2.26, Table 2.2)::

        C = sum_k dM/dq_k qdot_k + [[H^T W(mu) H, 0], [-1/2 A, -1/2 B]],
        [A B]_{k,:} = (dM/dq_k v)^T

    With ball joints (``ball_R``) the sums run over the arm velocity entries, dM/dq_k along the
    ball's local coordinates (:func:`mass_matrix_derivatives`), and each ball joint adds, like
    the base's ``H^T W(mu) H``, the structure term of its quasi-velocity w (Hamel's equations
    on SO(3); for one free rigid body they are Euler's ``J wdot + w x J w``) on its own 3 x 3
    diagonal block: ``-h^`` with ``h = (M v)_ball`` the angular momentum of its subtree about
    the ball's centre, in the child frame.

    ``form="skew"`` (paper eq. 22 with the time derivative on the right, as its proof of eq. 38
    requires; W_i from each body's own twist, paper eq. 29)::

        C = sum_i P_i^T I_i Pdot_i + P_i^T W(I_i P_i v) P_i

    for which Mdot - 2C is skew-symmetric. Both give the same C v. Both are written once, in array
    operations on the body Jacobians, for either ``impl`` (which is checked, for the common
    signature of the dynamics functions).
    """
    la.resolve_impl(impl)
    kinematics.ops(impl, model, "coriolis_matrix")
    kinematics.check_q(model, q, "coriolis_matrix", ball_R)
    checks.shape("v", v, (model.nv,), "coriolis_matrix")
    m = model.m
    P = kinematics.link_jacobians(model, q, ball_R)
    dM = _mass_matrix_derivatives_from_jacobians(model, P)
    qdot = v[m:]
    if form == "lagrange":
        C = jnp.einsum("kij,k->ij", dM, qdot)
        Cq = -0.5 * (dM @ v)  # (n, m+n): row k is -1/2 (dM/dq_k v)^T
        C = C.at[m:, :].add(Cq)
        if m:
            mu = system_momentum(model, q, v, ball_R)
            H = jnp.asarray(model.H, v.dtype)
            C = C.at[:m, :m].add(H.T @ lie.coad_skew(mu) @ H)
        if model.nb:
            h = jnp.einsum("iam,iab,ibn,n->m", P, model.inertia, P, v)  # M v
            for start in _ball_starts(model):
                sl = slice(start, start + 3)
                C = C.at[sl, sl].add(-lie.hat(h[sl]))
        return C
    if form == "skew":
        Pdot = jnp.einsum("ikaj,k->iaj", _jacobian_derivatives(model, P), qdot)
        V = P @ v  # (n+1, 6) body twists
        W = lie.coad_skew(jnp.einsum("iab,ib->ia", model.inertia, V))
        return jnp.einsum("iam,iab,ibn->mn", P, model.inertia, Pdot) + jnp.einsum(
            "iam,iab,ibn->mn", P, W, P)
    raise ValueError(f"form must be 'lagrange' or 'skew', got {form!r}")


def _ball_starts(model: Model) -> list[int]:
    """Index in v of the first of each ball joint's three entries."""
    starts, j = [], model.m
    for t, d in zip(model.joint_types, model.joint_dofs, strict=True):
        if t == "ball":
            starts.append(j)
        j += d
    return starts


def inverse_dynamics(model: Model, state: State, vdot, f_ext=None, with_gravity: bool = True, *,
                     impl: str = "auto", body_wrench=None, world_vectors=()):
    """Generalised forces tau with ``M vdot + C v + n - sum_i P_i^T f_ext_i = tau`` (eq. 2.14), by
    :func:`rnea`; ``body_wrench``/``world_vectors`` as in the module docstring."""
    ops = kinematics.ops(impl, model, "inverse_dynamics")
    kinematics.check_state(model, state, "inverse_dynamics")
    checks.shape("vdot", vdot, (model.nv,), "inverse_dynamics")
    _check_f_ext(model, f_ext, "inverse_dynamics")
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    vdot = jnp.asarray(vdot)
    q = kinematics.joint_configuration(model, state.q, state.ball_R)
    tau = rnea(ops, model, state.R, q, state.v, vdot, f_ext, with_gravity, body_wrench, world_vectors)
    return _out(ops, model, tau, state.v, state.q, vdot)


def bias_forces(model: Model, state: State, f_ext=None, *, impl: str = "auto", body_wrench=None,
                world_vectors=()):
    """``C(q, v) v + n(Q) - sum P_i^T f_ext_i`` (eq. 2.14; :func:`rnea` with zero acceleration)."""
    ops = kinematics.ops(impl, model, "bias_forces")
    kinematics.check_state(model, state, "bias_forces")
    _check_f_ext(model, f_ext, "bias_forces")
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    q = kinematics.joint_configuration(model, state.q, state.ball_R)
    tau = rnea(ops, model, state.R, q, state.v, None, f_ext, True, body_wrench, world_vectors)
    return _out(ops, model, tau, state.v, state.q)


def gravity(model: Model, g0b, q, *, impl: str = "auto", ball_R=None):
    """Gravity vector n(Q) of eqs. (2.16)-(2.18), centre-of-mass offsets included.

    ``g0b`` is the base pose as a 4x4 matrix, a (R, p) pair or a :class:`State`; ``ball_R`` the
    ball joints' rotations (taken from the State when ``g0b`` is one).
    """
    if isinstance(g0b, State):
        R = g0b.R
        ball_R = g0b.ball_R if ball_R is None else ball_R
    elif isinstance(g0b, (tuple, list)):
        R = g0b[0]
    else:
        checks.shape("g0b", g0b, (4, 4), "gravity")
        R = g0b[..., :3, :3]
    kinematics.check_q(model, q, "gravity", ball_R)
    q = jnp.asarray(q)
    st = State(R=R, p=jnp.zeros(3, q.dtype), q=q, v=jnp.zeros(model.nv, q.dtype), ball_R=ball_R)
    return bias_forces(model, st, impl=impl)


def forward_dynamics(model: Model, state: State, tau, f_ext=None, *, impl: str = "auto", body_wrench=None,
                     world_vectors=()):
    """Accelerations ``vdot = M^-1 (tau - C v - n + sum P_i^T f_ext_i)`` by :func:`aba` (eq. 2.14).

    ``impl="unrolled"`` traces the algorithm into elementwise scalar code, which under
    ``jit(vmap(...))`` XLA fuses into a few loop kernels (no batched GEMM or cuSOLVER call);
    ``"dense"`` into array operations over the bodies of each tree level. Neither makes a LAPACK
    call. ``body_wrench``/``world_vectors`` as in the module docstring. A model with ball joints
    has the dense implementation only (``impl="auto"`` picks it, ``"unrolled"`` raises
    ``ValueError``): ``M vdot = tau - bias`` with M as :func:`mass_matrix`, the bias by
    :func:`rnea`, and one SPD solve.
    """
    ops = kinematics.ops(impl, model, "forward_dynamics")
    kinematics.check_state(model, state, "forward_dynamics")
    checks.shape("tau", tau, (model.nv,), "forward_dynamics")
    _check_f_ext(model, f_ext, "forward_dynamics")
    tau = jnp.asarray(tau)
    if model.nv == 0:
        return jnp.zeros((0,), state.v.dtype)
    if model.nb:  # dense: M (eq. 2.13) and the bias forces by RNEA, one SPD solve
        q = (state.q, state.ball_R)
        bias = rnea(ops, model, state.R, q, state.v, None, f_ext, True, body_wrench, world_vectors)
        M = mass_matrix(model, state.q, impl="dense", ball_R=state.ball_R)
        return ops.solve(M, tau - bias)
    vdot = aba(ops, model, state.R, state.q, state.v, tau, f_ext, body_wrench, world_vectors)
    return _out(ops, model, vdot, state.v, state.q, tau)


def forward_dynamics_batched(model: Model, state: State, tau, f_ext=None):
    """:func:`forward_dynamics` of a batch of states at once (every field of ``state`` with a
    leading batch axis B, ``tau`` (B, nv); returns (B, nv)): :func:`aba` on the batch-innermost
    leaf operations :class:`jaxvm.kinematics.BatchedOps` (the batch the contiguous axis of every
    array, so that XLA's CPU kernels vectorise over it), the same numbers as ``jax.vmap`` of
    :func:`forward_dynamics` to rounding. For models with 1-DoF joints; ``f_ext`` (n+1, 6) is
    shared by the batch."""
    where = "forward_dynamics_batched"
    B = kinematics.check_batched_state(model, state, where)
    checks.shape("tau", tau, (B, model.nv), where)
    _check_f_ext(model, f_ext, where)
    ops = kinematics.batched_ops(model, B, where)
    bl = kinematics.batch_last
    return kinematics.batch_first(aba(ops, model, bl(state.R), bl(state.q), bl(state.v), bl(jnp.asarray(tau)), f_ext))


def kinetic_energy(model: Model, state: State, *, impl: str = "auto"):
    """T = 1/2 v^T M(q) v (eq. 2.13)."""
    kinematics.check_state(model, state, "kinetic_energy")
    return 0.5 * state.v @ mass_matrix(model, state.q, impl=impl, ball_R=state.ball_R) @ state.v


def potential_energy(model: Model, state: State):
    """Gravitational potential ``-sum_i m_i g . c_0i`` of all bodies (base included, eq. 2.16)."""
    kinematics.check_state(model, state, "potential_energy")
    R, p = kinematics.world_link_poses(model, state)
    I = model.inertia
    mass = I[:, 0, 0]
    mc = jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1)  # m * c from the m c^ block
    com_world = p * mass[:, None] + (R @ mc[..., None])[..., 0]
    return -jnp.sum(com_world @ model.gravity)


def spatial_momentum(model: Model, state: State):
    """Total spatial momentum (linear, angular about the inertial origin) in the inertial frame:
    ``h_0 = Ad_{g_0b}^{-T} mu_b``."""
    kinematics.check_state(model, state, "spatial_momentum")
    mu = system_momentum(model, state.q, state.v, state.ball_R)
    return lie.adjoint_inv(state.R, state.p).T @ mu


def total_energy(model: Model, state: State, *, impl: str = "auto"):
    """Kinetic plus gravitational potential energy (eqs. 2.13, 2.16)."""
    return kinetic_energy(model, state, impl=impl) + potential_energy(model, state)

