"""Kinematics of the vehicle-manipulator tree: link poses, twists and Jacobians (eqs. 2.1-2.5).

Conventions: ``g_bi`` is the pose of body i in the base frame, ``V_i = P_i(q) v`` the body twist
of body i in its own frame, with (paper eq. 37)

    P_i(q) = Ad_{g_ib} [H, J_i(q)],    J_i = [.., Ad_{g_bk} X_k, ..]  (k on the path to i)

``J_i`` is the geometric Jacobian of body i relative to the base frame (eq. 2.3). Index 0 is the
base (g_bb = identity, P_0 = [H, 0]).

Ball joints (:mod:`jaxvm.model`): the columns of J are per velocity entry ("dof"), not per joint.
A ball joint k contributes the three columns ``Ad_{g_bk} S_k e_i`` with the constant child-frame
subspace ``S_k = [(r_k x e_i, e_i)]`` (:func:`dof_twists`), so that ``V_k = Ad^-1 V_parent + S_k w_k``
with w_k the child-frame angular velocity. The functions that take ``q`` take the ball rotations
as ``ball_R`` (``State.ball_R``); it must be given exactly when the model has ball joints.
The ``"dense"`` tree traversals serve ball models through :class:`BallDenseOps` (every joint a
6 x 3 subspace, a 1-DoF joint's padded with zero columns); the ``"unrolled"`` implementation has
no ball joints (:func:`ops` raises).

The tree algorithms of :mod:`jaxvm.dynamics` are written once on the leaf operations of an
implementation, :func:`ops` (``"dense"``: :class:`DenseOps`, ``"unrolled"``: :class:`UnrolledOps`):
the representation of vectors, frames and inertias, the spatial algebra on them (Ad, ad and their
duals, eq. 2.64), and the traversals of the tree (``down``: base to leaves, ``up``: leaves to base).
"""

from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import checks, lie
from jaxvm import linalg as la
from jaxvm.model import BASE_GROUPS, Model, State, check_ball_shape


def check_q(model: Model, q, where: str, ball_R=None) -> None:
    """Raise ``ValueError`` naming ``q`` unless it has shape (nq,), or ``ball_R`` unless it is
    (nb, 3, 3) for a model with ball joints and None for one without."""
    checks.shape("q", q, (model.nq,), where)
    check_ball_shape(model, ball_R, where)
    if model.nb:
        checks.shape("ball_R", ball_R, (model.nb, 3, 3), where)


def check_state(model: Model, state: State, where: str) -> None:
    """Raise ``ValueError`` naming the field unless ``state`` has this model's shapes:
    R (3, 3), p (3,), q (nq,), v (nv,), ball_R (nb, 3, 3) or None without ball joints."""
    if not isinstance(state, State):
        raise TypeError(f"{where}: state must be a jaxvm.State, got {type(state).__name__}")
    checks.shape("state.R", state.R, (3, 3), where)
    checks.shape("state.p", state.p, (3,), where)
    checks.shape("state.q", state.q, (model.nq,), where)
    checks.shape("state.v", state.v, (model.nv,), where)
    check_ball_shape(model, state.ball_R, f"{where}: state")
    if model.nb:
        checks.shape("state.ball_R", state.ball_R, (model.nb, 3, 3), where)


def check_batched_state(model: Model, state: State, where: str) -> int:
    """The batch size B of a batched ``state`` (a leading batch axis on every field: R (B, 3, 3),
    p (B, 3), q (B, nq), v (B, nv), t (B,) or None, ball_R (B, nb, 3, 3) or None); raises
    ``ValueError`` naming the field whose shape does not fit."""
    if not isinstance(state, State):
        raise TypeError(f"{where}: state must be a jaxvm.State, got {type(state).__name__}")
    shape = tuple(jnp.shape(state.R))
    if len(shape) != 3:
        raise ValueError(f"{where}: a batched state.R must have shape (B, 3, 3), got {shape}")
    B = shape[0]
    checks.shape("state.R", state.R, (B, 3, 3), where)
    checks.shape("state.p", state.p, (B, 3), where)
    checks.shape("state.q", state.q, (B, model.nq), where)
    checks.shape("state.v", state.v, (B, model.nv), where)
    if state.t is not None:
        checks.shape("state.t", state.t, (B,), where)
    check_ball_shape(model, state.ball_R, f"{where}: state")
    if model.nb:
        checks.shape("state.ball_R", state.ball_R, (B, model.nb, 3, 3), where)
    return B


def batch_last(x):
    """A batched array (B, ...) -> (..., B): the layout of :class:`BatchedOps`."""
    return jnp.moveaxis(x, 0, -1)


def batch_first(x):
    """The inverse of :func:`batch_last`: (..., B) -> (B, ...)."""
    return jnp.moveaxis(x, -1, 0)


def batched_ops(model: Model, batch: int, where: str = "") -> BatchedOps:
    """:class:`BatchedOps` for a batch of ``batch`` states; ``ValueError`` for a model with ball
    joints (the batched implementation has 1-DoF joints only)."""
    if model.nb:
        names = [model.body_names[k + 1] for k in model.ball_joints]
        at = f"{where}: " if where else ""
        raise ValueError(f"{at}the batched implementation does not support ball joints (bodies {names})")
    return BatchedOps(batch)


def dof_twists(model: Model):
    """The twist of each arm velocity entry in its joint's (child) body frame, (nv - m, 6):
    ``X_k`` for a 1-DoF joint (``model.joint_twist`` itself for a model without ball joints),
    ``(r_k x e_i, e_i)``, i = 1..3, for a ball joint with anchor r_k (eq. 2.64 for each axis)."""
    if model.nb == 0:
        return model.joint_twist
    dof_joint = np.asarray(model.dof_joint, int)
    eye = jnp.eye(3, dtype=model.joint_twist.dtype)
    r = model.joint_anchor[dof_joint]  # (nd, 3)
    slot = np.concatenate([np.arange(d) for d in model.joint_dofs])
    e = eye[slot]
    ball = np.asarray([model.joint_types[k] == "ball" for k in dof_joint])[:, None]
    return jnp.where(ball, jnp.concatenate([jnp.cross(r, e), e], -1), model.joint_twist[dof_joint])


def dof_support(model: Model) -> np.ndarray:
    """(n+1, nv - m) bool: whether arm velocity entry j moves body i (:attr:`Model.support` per entry)."""
    return model.support[:, list(model.dof_joint)]


def joint_configuration(model: Model, q, ball_R):
    """What the tree algorithms take as the joint configuration: ``q``, or ``(q, ball_R)`` for a
    model with ball joints (:class:`BallDenseOps`)."""
    return (q, ball_R) if model.nb else q


def joint_frames(model: Model, q):
    """Pose ``G_k exp(X_k^ q_k)`` of each arm body in its parent's frame, as unrolled scalars.

    Returns a list of n pairs ``(R, p)``: R a tuple of 3 rows of 3 scalars, p a tuple of 3
    (see :mod:`jaxvm.linalg`). For a revolute joint with unit axis a (A = a^) through the
    anchor r, Rodrigues' formula gives ``R = G_R (I + s A + (1 - c) A^2)`` and
    ``p = G_p - G_R (s A + (1 - c) A^2) r``; the products ``G_R A``, ``G_R A^2`` and their
    images of r depend on the model only, so under ``vmap`` over states they are computed once.
    """
    if model.nb:  # the unrolled implementation has 1-DoF joints only
        ops("unrolled", model, "joint_frames")
    qs = la.unpack_vector(q, model.n)
    with jax.ensure_compile_time_eval():  # model constants stay constants (see linalg.baked_constants)
        consts = joint_frame_constants(model)
        rows = [la.unpack_vector(consts[..., k, :]) for k in range(model.n)]
    frames = []
    for k, jt in enumerate(model.joint_types):
        ck = rows[k]
        GR = tuple(tuple(ck[3 * i + j] for j in range(3)) for i in range(3))
        Gp = tuple(ck[9 + i] for i in range(3))
        if jt == "revolute":
            G1 = tuple(tuple(ck[12 + 3 * i + j] for j in range(3)) for i in range(3))
            G2 = tuple(tuple(ck[21 + 3 * i + j] for j in range(3)) for i in range(3))
            c1 = tuple(ck[30 + i] for i in range(3))
            c2 = tuple(ck[33 + i] for i in range(3))
            s, c = jnp.sin(qs[k]), jnp.cos(qs[k])
            omc = 1 - c
            R = tuple(tuple(la.add(la.add(GR[i][j], la.mul(s, G1[i][j])), la.mul(omc, G2[i][j])) for j in range(3))
                      for i in range(3))
            p = tuple(la.sub(la.sub(Gp[i], la.mul(s, c1[i])), la.mul(omc, c2[i])) for i in range(3))
        else:
            Ga = tuple(ck[36 + i] for i in range(3))
            R = GR
            p = tuple(la.add(Gp[i], la.mul(qs[k], Ga[i])) for i in range(3))
        frames.append((R, p))
    return frames


def joint_frame_constants(model: Model):
    """Model-only terms of :func:`joint_frames`, packed in one (n, 39) array per model:
    ``[G_R (9), G_p (3), G_R A (9), G_R A^2 (9), G_R A r (3), G_R A^2 r (3), G_R a (3)]``.

    Computed with array operations on the model's arrays, so that under ``vmap`` over states
    they are one small unbatched buffer read by the batched kernels (not 39 n separate scalars,
    which would use up XLA's per-kernel operand budget and split the fused kernels).
    """
    a, r, GR = model.joint_axis, model.joint_anchor, model.offset_rot
    A = lie.hat(a)
    eye = jnp.eye(3, dtype=a.dtype)
    A2 = a[..., :, None] * a[..., None, :] - jnp.sum(a * a, -1)[..., None, None] * eye  # (a^)^2

    mm, mv = lie.small_matmul, lie.small_matvec
    G1, G2 = mm(GR, A), mm(GR, A2)
    flat = lambda X: X.reshape(X.shape[:-2] + (9,))
    return jnp.concatenate([flat(GR), model.offset_pos, flat(G1), flat(G2), mv(G1, r), mv(G2, r),
                            mv(GR, a)], -1)


def joint_transforms(model: Model, q, ball_R=None):
    """Pose of each arm body in its parent's frame: ``G_k exp(X_k^ q_k)`` as (R, p), (n, ...);
    ``G_k (Q_k, r_k - Q_k r_k)`` for a ball joint (the rotation Q_k = ``ball_R`` about its anchor)."""
    check_q(model, q, "joint_transforms", ball_R)
    if model.nb:
        return _ball_joint_transforms(model, q, ball_R)
    a, r = model.joint_axis, model.joint_anchor
    s, c = jnp.sin(q)[:, None, None], jnp.cos(q)[:, None, None]
    A = lie.hat(a)
    R_rev = jnp.eye(3, dtype=q.dtype) + s * A + (1 - c) * lie.small_matmul(A, A)
    p_rev = r - lie.small_matvec(R_rev, r)  # rotation about the axis through the anchor
    rev = jnp.asarray(model.is_revolute)
    R_j = jnp.where(rev[:, None, None], R_rev, jnp.eye(3, dtype=q.dtype))
    p_j = jnp.where(rev[:, None], p_rev, a * q[:, None])
    return lie.compose(model.offset_rot, model.offset_pos, R_j, p_j)


def _ball_joint_transforms(model: Model, q, ball_R):
    """:func:`joint_transforms` of a model with ball joints: the 1-DoF joints' ``q`` scattered to
    their joints, the ball rotations in place of their (identity) revolute part."""
    a, r = model.joint_axis, model.joint_anchor
    dtype = jnp.result_type(q, ball_R)
    ball = np.asarray([t == "ball" for t in model.joint_types])
    qi = np.asarray(model.q_index, int)
    qf = (jnp.where(ball, 0.0, jnp.asarray(q, dtype)[np.where(ball, 0, qi)]) if model.nq
          else jnp.zeros(model.n, dtype))
    s, c = jnp.sin(qf)[:, None, None], jnp.cos(qf)[:, None, None]
    A = lie.hat(a)
    R_rev = jnp.eye(3, dtype=dtype) + s * A + (1 - c) * lie.small_matmul(A, A)
    Q = jnp.asarray(ball_R, dtype)[np.where(ball, qi, 0)]
    R_rot = jnp.where(ball[:, None, None], Q, R_rev)
    p_rot = r - lie.small_matvec(R_rot, r)  # rotation about the anchor (the axis point, the ball's centre)
    rev = jnp.asarray(model.is_revolute | ball)
    R_j = jnp.where(rev[:, None, None], R_rot, jnp.eye(3, dtype=dtype))
    p_j = jnp.where(rev[:, None], p_rot, a * qf[:, None])
    return lie.compose(model.offset_rot, model.offset_pos, R_j, p_j)


# -- unrolled spatial algebra (twists (v, w), wrenches (f, tau); see jaxvm.linalg) -------------
def ad_inv_apply(frame, V):
    """``Ad_{g^-1} V = (R^T (v - p x w), R^T w)`` for g = (R, p): parent-frame twist -> child."""
    R, p = frame
    v, w = V[:3], V[3:]
    return la.matTvec(R, la.vsub(v, la.cross(p, w))) + la.matTvec(R, w)


def coad_inv_apply(frame, F):
    """``Ad_{g^-1}^T F = (R f, p x (R f) + R tau)``: child-frame wrench -> parent frame."""
    R, p = frame
    f = la.matvec(R, F[:3])
    return f + la.vadd(la.cross(p, f), la.matvec(R, F[3:]))


def ad_apply(V, Y):
    """``ad_V Y = [V, Y] = (w x y_v + v x y_w, w x y_w)``."""
    v, w = V[:3], V[3:]
    return la.vadd(la.cross(w, Y[:3]), la.cross(v, Y[3:])) + la.cross(w, Y[3:])


def coad_neg_apply(V, h):
    """``-ad_V^T h = (w x h_f, v x h_f + w x h_t)`` for a momentum h = (h_f, h_t)."""
    v, w = V[:3], V[3:]
    return la.cross(w, h[:3]) + la.vadd(la.cross(v, h[:3]), la.cross(w, h[3:]))


def ad_inv_matrix(frame):
    """``Ad_{g^-1} = [[R^T, -R^T p^], [0, R^T]]`` as scalar rows."""
    R, p = frame
    Rt = la.transpose(R)
    B = la.matmul(Rt, lie.hat_scalars(la.vneg(p)))
    return tuple(Rt[i] + B[i] for i in range(3)) + tuple((0.0, 0.0, 0.0) + Rt[i] for i in range(3))


def inertia_to_parent(frame, Ic):
    """``Ad_{g^-1}^T Ic Ad_{g^-1}`` for a symmetric 6x6 Ic (scalar rows) given in the frame of
    g = (R, p): the same inertia expressed in g's parent frame (lower triangle read and returned
    as full symmetric rows). With ``Ic = [[A, B], [B^T, C]]``, ``A' = R A R^T`` (and B', C'
    alike) and ``P = p^``::

        [[A', B' - A' P], [(B' - A' P)^T, C' + P (B' - A' P) + (P B')^T]]
    """
    R, p = frame
    A = tuple(tuple(Ic[max(i, j)][min(i, j)] for j in range(3)) for i in range(3))
    C = tuple(tuple(Ic[3 + max(i, j)][3 + min(i, j)] for j in range(3)) for i in range(3))
    B = tuple(tuple(Ic[3 + j][i] for j in range(3)) for i in range(3))  # B[i][j] = Ic[i][3+j]
    Rt = la.transpose(R)

    def rot_sym(S):
        T = la.matmul(R, S)
        out = [[0.0] * 3 for _ in range(3)]
        for i in range(3):
            for j in range(i + 1):
                out[i][j] = out[j][i] = la.dot(T[i], R[j])
        return out

    A1, C1 = rot_sym(A), rot_sym(C)
    B1 = la.matmul(la.matmul(R, B), Rt)
    TR = [la.vsub(B1[i], la.cross(A1[i], p)) for i in range(3)]  # row i of A'P is a'_i x p
    TRc = la.transpose(TR)
    B1c = la.transpose(B1)
    PTR = [la.cross(p, TRc[j]) for j in range(3)]  # PTR[j] = column j of P TR
    PB = [la.cross(p, B1c[j]) for j in range(3)]  # PB[j] = column j of P B'
    out = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(3):
            out[i][j] = A1[i][j]
            out[i][3 + j] = out[3 + j][i] = TR[i][j]
    for i in range(3):
        for j in range(i + 1):
            # (P TR)[i][j] + (P B')^T[i][j] = PTR[j][i] + PB[i][j]
            out[3 + i][3 + j] = out[3 + j][3 + i] = la.add(la.add(C1[i][j], PTR[j][i]), PB[i][j])
    return out


def base_twist_scalars(model: Model, v):
    """``H V~`` as 6 scalars with structural zeros for the directions the base group lacks."""
    vs = la.unpack_vector(v, model.nv)
    return la.matvec(model.H.tolist(), vs[:model.m])


def link_poses(model: Model, q, ball_R=None):
    """Poses g_bi of all bodies in the base frame (eq. 2.2): (R, p) of shapes (n+1, 3, 3), (n+1, 3),
    by ``g_bi = g_bp g_pi`` down the tree."""
    check_q(model, q, "link_poses", ball_R)
    q = jnp.asarray(q)
    dtype = q.dtype if ball_R is None else jnp.result_type(q, ball_R)

    def down(parent, frame):
        return lie.compose(*parent, *frame), None

    root = (jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype=dtype))
    poses, _ = DENSE.down(model, down, root, joint_transforms(model, q, ball_R))
    return poses


def world_link_poses(model: Model, state: State):
    """Poses g_0i = g_0b g_bi (eq. 2.2) of all bodies in the inertial frame."""
    check_state(model, state, "world_link_poses")
    R, p = link_poses(model, state.q, state.ball_R)
    return lie.compose(state.R, state.p, R, p)


def base_twist(model: Model, v):
    """The full 6-vector body twist ``V_0b^b = H V~`` (eq. 2.4) from the velocity state v."""
    if model.base_pitch:  # a screw column (0, 0, p, 0, 0, 1): H is not a 0/1 selection
        return v[..., :model.m] @ jnp.asarray(model.H.T, v.dtype)
    cols = BASE_GROUPS[model.base]
    zero = jnp.zeros(v.shape[:-1], v.dtype)
    out = [zero] * 6
    for j, c in enumerate(cols):
        out[c] = v[..., j]
    return jnp.stack(out, -1)


def joint_twists_in_base(model: Model, R_b, p_b):
    """Columns ``Ad_{g_bk} X_k`` of the geometric Jacobians, (nv - m, 6) in the base frame (one
    per arm velocity entry: ``n`` of them without ball joints)."""
    Ad = lie.adjoint(R_b[1:], p_b[1:])
    if model.nb:
        Ad = Ad[np.asarray(model.dof_joint, int)]
    return (Ad @ dof_twists(model)[..., None])[..., 0]


def link_jacobians_from_poses(model: Model, R_b, p_b):
    """P_i for every body from precomputed poses: (n+1, 6, nv) (paper eq. 37)."""
    dtype = R_b.dtype
    S = joint_twists_in_base(model, R_b, p_b)  # (nv - m, 6)
    mask = jnp.asarray(dof_support(model), dtype)  # (n+1, nv - m)
    J = jnp.swapaxes(S, 0, 1)[None] * mask[:, None, :]  # (n+1, 6, nv - m)
    H = jnp.broadcast_to(jnp.asarray(model.H, dtype), (model.n + 1, 6, model.m))
    Ad_ib = lie.adjoint_inv(R_b, p_b)
    return Ad_ib @ jnp.concatenate([H, J], -1)


def link_jacobians(model: Model, q, ball_R=None):
    """Body Jacobians P_i(q) of all bodies, (n+1, 6, nv): ``V_i = P_i v`` (eq. 2.11, 2.12)."""
    check_q(model, q, "link_jacobians", ball_R)
    R_b, p_b = link_poses(model, q, ball_R)
    return link_jacobians_from_poses(model, R_b, p_b)


def geometric_jacobians(model: Model, q, ball_R=None):
    """J_i(q) of eq. (2.3), relative to the base frame: (n+1, 6, nv - m)."""
    check_q(model, q, "geometric_jacobians", ball_R)
    R_b, p_b = link_poses(model, q, ball_R)
    S = joint_twists_in_base(model, R_b, p_b)
    mask = jnp.asarray(dof_support(model), R_b.dtype)
    return jnp.swapaxes(S, 0, 1)[None] * mask[:, None, :]


def link_twists(model: Model, q, v, ball_R=None):
    """Body twists V_i = P_i v of all bodies, (n+1, 6)."""
    check_q(model, q, "link_twists", ball_R)
    checks.shape("v", v, (model.nv,), "link_twists")
    return (link_jacobians(model, q, ball_R) @ v[..., None])[..., 0]


def _frame(model: Model, name: str):
    """Resolve a body or site name to (body index, offset R, offset p)."""
    if name in model.site_names:
        s = model.site_id(name)
        return model.site_body[s], model.site_rot[s], model.site_pos[s]
    i = model.body_id(name)
    return i, jnp.eye(3, dtype=model.inertia.dtype), jnp.zeros(3, model.inertia.dtype)


def end_effector_pose(model: Model, state: State, name: str):
    """Pose (R, p) of a named body or site in the inertial frame."""
    check_state(model, state, "end_effector_pose")
    i, Rs, ps = _frame(model, name)
    R, p = world_link_poses(model, state)
    return lie.compose(R[i], p[i], Rs, ps)


def body_jacobian(model: Model, q, name: str, ball_R=None):
    """6 x nv body Jacobian of a named body or site: its body twist is ``body_jacobian @ v``."""
    check_q(model, q, "body_jacobian", ball_R)
    i, Rs, ps = _frame(model, name)
    return lie.adjoint_inv(Rs, ps) @ link_jacobians(model, q, ball_R)[i]


def end_effector_twist(model: Model, state: State, name: str, frame: str = "body"):
    """Twist (v, w) of a named body or site: in its own frame (``frame="body"``) or the
    inertial frame's axes at the frame's origin (``frame="world"``, MuJoCo's site velocity)."""
    check_state(model, state, "end_effector_twist")
    V = body_jacobian(model, state.q, name, state.ball_R) @ state.v
    if frame == "body":
        return V
    if frame != "world":
        raise ValueError(f"frame must be 'body' or 'world', got {frame!r}")
    R, _ = end_effector_pose(model, state, name)
    return jnp.concatenate([R @ V[:3], R @ V[3:]])


# -- the two implementations' leaf operations and tree traversals --------------------------------
def tree_levels(model: Model) -> tuple[tuple[int, ...], ...]:
    """Joint indices grouped by depth in the tree (level 0: the joints on the base)."""
    depth: list[int] = []
    for par in model.parent:
        depth.append(0 if par < 0 else depth[par] + 1)
    return tuple(tuple(k for k, d in enumerate(depth) if d == lv) for lv in range(max(depth, default=-1) + 1))


SCAN_DEPTH = 8
"""Trees deeper than this are traversed by ``lax.scan`` over their levels on the dense
implementation (one traced level, whatever the depth); shallower ones level by level in Python,
which lets XLA fuse across levels."""


class OneDofJoints:
    """The joint algebra of trees of 1-DoF joints, shared by both implementations: a joint's twist
    ``X qdot`` and its generalised force ``X . F`` (:class:`BallDenseOps` has the 6 x 3 forms)."""

    def motion(self, X, qd):
        """A joint's twist from its subspace and its rate: ``qd X``."""
        return self.scale(qd, X)

    def project(self, X, F):
        """A joint's generalised force from a body wrench: ``X . F``."""
        return self.dot(X, F)


class UnrolledOps(OneDofJoints):
    """Leaf operations of the ``"unrolled"`` implementation (see :mod:`jaxvm.linalg`).

    A vector is a tuple of scalars, a matrix a tuple of rows, a frame ``(R, p)``; a collection
    over bodies or joints is a Python list of such values, and a tree is traversed one joint at a
    time, unrolled into the traced program.
    """

    name = "unrolled"

    # representation
    @staticmethod
    def vector(x, n=None):
        return la.unpack_vector(x, n)

    @staticmethod
    def matrix(A):
        return la.unpack_matrix(A)

    @staticmethod
    def rows(x, count, width):
        """(..., count, width) array -> a collection of ``count`` vectors."""
        return [la.unpack_vector(x[..., i, :], width) for i in range(count)]

    @staticmethod
    def zeros(k, dtype=None):
        return (0.0,) * k

    @staticmethod
    def dtype(x):
        """The dtype the structural zeros stand for: none (they are Python numbers)."""
        return None

    @staticmethod
    def inertias(model: Model):
        """The body inertias as symmetric scalar rows (entry (i, j) and (j, i) the same scalar, read
        from the lower triangle, so that the traced sums built from them are shared)."""
        out = []
        for i in range(model.n + 1):
            A = la.unpack_matrix(model.inertia[i])
            out.append([[A[max(r, c)][min(r, c)] for c in range(6)] for r in range(6)])
        return out

    @staticmethod
    def joint_twists(model: Model):
        return [la.unpack_vector(model.joint_twist[k]) for k in range(model.n)]

    joint_frames, base_twist = staticmethod(joint_frames), staticmethod(base_twist_scalars)

    @staticmethod
    def split(model: Model, v):
        """A generalised vector (m + n) -> its base part (an m-vector) and its joint part (a
        per-joint collection of scalars)."""
        vs = la.unpack_vector(v, model.nv)
        return tuple(vs[:model.m]), list(vs[model.m:])

    @staticmethod
    def joint_zeros(model: Model, dtype=None):
        return [0.0] * model.n

    @staticmethod
    def base_columns(model: Model, cols):
        """``H^T`` applied to a collection of n 6-vectors: (m, n) rows."""
        rows = [la.matTvec(model.H.tolist(), c) for c in cols]
        return [[r[j] for r in rows] for j in range(model.m)]

    @staticmethod
    def leaf_articulation(model: Model):
        """Per joint whose body is a leaf, ``(U, 1/D, I^a)`` of the articulated-body algorithm
        (``U = I X``, ``D = X . U``, ``I^a = I - U U^T / D``), which depend on the model only:
        computed from one packed (n, 43) array, so that under ``vmap`` they are one unbatched
        buffer read by the fused kernels; ``None`` for the other joints."""
        with jax.ensure_compile_time_eval():  # model constants stay constants (see linalg.baked_constants)
            I, X = model.inertia[..., 1:, :, :], model.joint_twist
            U = jnp.sum(I * X[..., None, :], -1)
            invD = 1.0 / jnp.sum(X * U, -1)
            Ia = I - U[..., :, None] * U[..., None, :] * invD[..., None, None]
            packed = jnp.concatenate([U, invD[..., None], Ia.reshape(Ia.shape[:-2] + (36,))], -1)
            rows = [la.unpack_vector(packed[..., k, :]) for k in range(model.n)]
        has_child = set(model.parent)
        return [None if k in has_child else
                (tuple(r[:6]), r[6], [[r[7 + 6 * i + j] for j in range(6)] for i in range(6)])
                for k, r in enumerate(rows)]

    @staticmethod
    def item(coll, i):
        return coll[i]

    @staticmethod
    def rest(coll):
        """The collection without its first item (the bodies without the base)."""
        return coll[1:]

    @staticmethod
    def field(coll, j):
        """Component j of a collection of tuples."""
        return [x[j] for x in coll]

    @staticmethod
    def base_values(model: Model, F):
        """``H^T F`` of a 6-vector (structural zeros of H skipped)."""
        return la.matTvec(model.H.tolist(), F)

    @staticmethod
    def base_block(model: Model, A):
        """``H^T A H`` of a 6x6 matrix."""
        H = model.H.tolist()
        return [list(row) for row in la.matmul(la.transpose(H), la.matmul(A, H))]

    @staticmethod
    def lift_base(model: Model, x):
        """``H x``: base-group coordinates as a 6-vector."""
        return la.matvec(model.H.tolist(), x)

    @staticmethod
    def solve(M, b):
        return la.spd_solve_unrolled(M, b)

    @staticmethod
    def concat(model: Model, base, joints):
        """Base part and per-joint values -> one generalised vector (a tuple of scalars)."""
        return tuple(base) + tuple(joints)

    # arithmetic on vectors
    add, sub, neg = staticmethod(la.vadd), staticmethod(la.vsub), staticmethod(la.vneg)
    scale, dot, cross = staticmethod(la.vscale), staticmethod(la.dot), staticmethod(la.cross)
    mv, mtv = staticmethod(la.matvec), staticmethod(la.matTvec)
    s_add, s_sub, s_mul = staticmethod(la.add), staticmethod(la.sub), staticmethod(la.mul)

    @staticmethod
    def recip(x):
        return 1.0 / x

    @staticmethod
    def head(x):
        return tuple(x[:3])

    @staticmethod
    def tail(x):
        return tuple(x[3:])

    @staticmethod
    def join(a, b):
        return tuple(a) + tuple(b)

    @staticmethod
    def emul(a, b):
        """Elementwise product of two vectors."""
        return tuple(la.mul(x, y) for x, y in zip(a, b, strict=True))

    @staticmethod
    def abs_times(x):
        """``|x| x`` elementwise."""
        return tuple(abs(e) * e if la.is_const(e) else jnp.abs(e) * e for e in x)

    @staticmethod
    def sym_rank1_sub(A, a, b):
        """``A - a b^T`` for a symmetric result (lower triangle computed and mirrored)."""
        out = [[0.0] * 6 for _ in range(6)]
        for r in range(6):
            for s in range(r + 1):
                out[r][s] = out[s][r] = la.sub(A[r][s], la.mul(a[r], b[s]))
        return out

    # spatial algebra, twists (v, w) and wrenches (f, tau): this module's scalar functions
    ad_inv, coad_inv = staticmethod(ad_inv_apply), staticmethod(coad_inv_apply)
    ad, coad_neg = staticmethod(ad_apply), staticmethod(coad_neg_apply)
    inertia_to_parent = staticmethod(inertia_to_parent)

    @staticmethod
    def coad_inv_columns(frame, cols):
        return [coad_inv_apply(frame, c) for c in cols]

    @staticmethod
    def dot_columns(x, cols):
        return [la.dot(x, c) for c in cols]

    @staticmethod
    def unit_columns(model: Model, F):
        """Per body a block of n 6-vectors: body k+1 holds ``F[k]`` in column k, zeros elsewhere."""
        z = (0.0,) * 6
        return [[z] * model.n] + [[F[k] if j == k else z for j in range(model.n)] for k in range(model.n)]

    @staticmethod
    def symmetric_arm_block(model: Model, L):
        """``M_qq`` from ``L[k][j] = M_kj`` given for j in the subtree of k (zero elsewhere)."""
        S = model.support
        return [[L[k][j] if S[j + 1, k] else L[j][k] for j in range(model.n)] for k in range(model.n)]

    @staticmethod
    def assemble(model: Model, Mbb, Mbq, Mqq):
        m = model.m
        top = [list(Mbb[a]) + [Mbq[a][k] for k in range(model.n)] for a in range(m)]
        low = [[Mbq[a][k] for a in range(m)] + list(Mqq[k]) for k in range(model.n)]
        return top + low

    # collections and traversals
    @staticmethod
    def bodies(f, *colls):
        """``f`` applied to every item of the collections."""
        return [f(*xs) for xs in zip(*colls, strict=True)]

    @staticmethod
    def zip(*colls):
        return list(zip(*colls, strict=True))

    @staticmethod
    def down(model: Model, f, root, xs):
        """Base to leaves: ``carry_k, out_k = f(carry_parent, xs[k])``; returns the carries of all
        bodies (root first) and the outputs of all joints."""
        carry, outs = [root], []
        for k, par in enumerate(model.parent):
            c, o = f(carry[par + 1], xs[k])
            carry.append(c)
            outs.append(o)
        return carry, outs

    @staticmethod
    def up(model: Model, f, acc, xs):
        """Leaves to base: ``out_k, contribution = f(acc_child, xs[k])``, the contribution added to
        the parent's ``acc``; returns the accumulated values and the outputs of all joints."""
        acc, outs = list(acc), [None] * model.n
        for k in reversed(range(model.n)):
            par = model.parent[k] + 1
            outs[k], contrib = f(acc[k + 1], xs[k])
            acc[par] = _nested_add(acc[par], contrib)
        return acc, outs


def _nested_add(a, b):
    """Elementwise sum of nested tuples/lists of scalars (a tuple and a list of the same length
    match: scalar matrices are built both ways)."""
    if isinstance(a, (tuple, list)):
        return [_nested_add(x, y) for x, y in zip(a, b, strict=True)]
    return la.add(a, b)


def _mv(A, x):
    return lie.small_matvec(A, x)


def _mtv(A, x):
    return lie.small_matvec(jnp.swapaxes(A, -1, -2), x)


class DenseOps(OneDofJoints):
    """Leaf operations of the ``"dense"`` implementation: vectors are arrays (..., k), a
    collection over bodies or joints is a pytree of arrays with the body (joint) axis first, and
    a tree is traversed one level at a time, every body of the level in one array operation
    (``lax.scan`` over the levels of trees deeper than :attr:`scan_depth`)."""

    name = "dense"

    @staticmethod
    def vector(x, n=None):
        return jnp.asarray(x)

    @staticmethod
    def matrix(A):
        return jnp.asarray(A)

    @staticmethod
    def rows(x, count, width):
        return jnp.asarray(x)

    @staticmethod
    def zeros(k, dtype=None):
        return jnp.zeros(k, dtype)

    @staticmethod
    def dtype(x):
        return jnp.result_type(x)

    @staticmethod
    def inertias(model: Model):
        return model.inertia

    @staticmethod
    def joint_twists(model: Model):
        return model.joint_twist

    @staticmethod
    def joint_frames(model: Model, q):
        return joint_transforms(model, q)

    @staticmethod
    def base_twist(model: Model, v):
        return base_twist(model, v)

    @staticmethod
    def split(model: Model, v):
        return v[..., :model.m], v[..., model.m:]

    @staticmethod
    def joint_zeros(model: Model, dtype=None):
        return jnp.zeros(model.n, dtype)

    @staticmethod
    def base_columns(model: Model, cols):
        return jnp.swapaxes(DenseOps.base_values(model, cols), -1, -2)

    @staticmethod
    def leaf_articulation(model: Model):
        return None

    @staticmethod
    def item(coll, i):
        return jax.tree_util.tree_map(lambda a: a[i], coll)

    @staticmethod
    def rest(coll):
        return jax.tree_util.tree_map(lambda a: a[1:], coll)

    @staticmethod
    def field(coll, j):
        return coll[j]

    @staticmethod
    def base_values(model: Model, F):
        if model.base_pitch:  # H^T F with a screw column
            return F @ jnp.asarray(model.H, F.dtype)
        return F[..., np.asarray(BASE_GROUPS[model.base], int)]

    @staticmethod
    def base_block(model: Model, A):
        if model.base_pitch:
            H = jnp.asarray(model.H, A.dtype)
            return H.T @ A @ H
        cols = np.asarray(BASE_GROUPS[model.base], int)
        return A[..., cols[:, None], cols[None, :]]

    @staticmethod
    def lift_base(model: Model, x):
        return base_twist(model, x)

    @staticmethod
    def solve(M, b):
        return la.spd_solve_columns(M, b[..., None])[..., 0]

    @staticmethod
    def concat(model: Model, base, joints):
        return jnp.concatenate([base, joints], -1)

    add = s_add = staticmethod(operator.add)
    sub = s_sub = staticmethod(operator.sub)
    emul = s_mul = staticmethod(operator.mul)
    neg = staticmethod(operator.neg)

    @staticmethod
    def scale(s, x):
        return jnp.asarray(s)[..., None] * x

    @staticmethod
    def dot(x, y):
        return jnp.sum(x * y, -1)

    @staticmethod
    def cross(a, b):
        return jnp.cross(a, b)

    @staticmethod
    def mv(A, x):
        """``A x``; a concrete diagonal A (drag, added mass usually are) is an elementwise product."""
        if not isinstance(A, jax.core.Tracer):
            An = np.asarray(A)
            diag = np.einsum("...ii->...i", An)
            if not np.any(An - diag[..., None] * np.eye(An.shape[-1])):
                return jnp.asarray(diag, x.dtype) * x
        return _mv(A, x)

    mtv = staticmethod(_mtv)

    @staticmethod
    def recip(x):
        return 1.0 / x

    @staticmethod
    def head(x):
        return x[..., :3]

    @staticmethod
    def tail(x):
        return x[..., 3:]

    @staticmethod
    def join(a, b):
        a, b = jnp.broadcast_arrays(a, b)
        return jnp.concatenate([a, b], -1)

    @staticmethod
    def abs_times(x):
        return jnp.abs(x) * x

    @staticmethod
    def sym_rank1_sub(A, a, b):
        return A - a[..., :, None] * b[..., None, :]

    @staticmethod
    def ad_inv(frame, V):
        R, p = frame
        v, w = V[..., :3], V[..., 3:]
        return jnp.concatenate([_mtv(R, v - jnp.cross(p, w)), _mtv(R, w)], -1)

    @staticmethod
    def coad_inv(frame, F):
        R, p = frame
        f = _mv(R, F[..., :3])
        return jnp.concatenate([f, jnp.cross(p, f) + _mv(R, F[..., 3:])], -1)

    @staticmethod
    def ad(V, Y):
        v, w = V[..., :3], V[..., 3:]
        return jnp.concatenate([jnp.cross(w, Y[..., :3]) + jnp.cross(v, Y[..., 3:]), jnp.cross(w, Y[..., 3:])], -1)

    @staticmethod
    def coad_neg(V, h):
        v, w = V[..., :3], V[..., 3:]
        return jnp.concatenate([jnp.cross(w, h[..., :3]), jnp.cross(v, h[..., :3]) + jnp.cross(w, h[..., 3:])], -1)

    @staticmethod
    def inertia_to_parent(frame, I):
        A = lie.adjoint_inv(*frame)
        return lie.small_matmul(jnp.swapaxes(A, -1, -2), lie.small_matmul(I, A))

    @staticmethod
    def coad_inv_columns(frame, cols):
        R, p = frame
        return DenseOps.coad_inv((R[..., None, :, :], p[..., None, :]), cols)

    @staticmethod
    def dot_columns(x, cols):
        return jnp.sum(x[..., None, :] * cols, -1)

    @staticmethod
    def unit_columns(model: Model, F):
        n = model.n
        eye = jnp.eye(n, dtype=F.dtype)
        return jnp.concatenate([jnp.zeros((1, n, 6), F.dtype), eye[:, :, None] * F[:, None, :]], 0)

    @staticmethod
    def symmetric_arm_block(model: Model, L):
        S = np.asarray(model.support[1:].T, bool)  # S[k, j]: joint k on the path to body j + 1
        return jnp.where(S, L, jnp.swapaxes(L, -1, -2))

    @staticmethod
    def assemble(model: Model, Mbb, Mbq, Mqq):
        return jnp.concatenate([jnp.concatenate([Mbb, Mbq], -1),
                                jnp.concatenate([jnp.swapaxes(Mbq, -1, -2), Mqq], -1)], -2)

    @staticmethod
    def bodies(f, *colls):
        return f(*colls)

    @staticmethod
    def zip(*colls):
        return tuple(colls)

    @property
    def scan_depth(self) -> int:
        """Trees deeper than this are traversed by ``lax.scan`` over their levels (:data:`SCAN_DEPTH`)."""
        return SCAN_DEPTH

    def down(self, model: Model, f, root, xs):
        """As :meth:`UnrolledOps.down`, one tree level per array operation."""
        tm = jax.tree_util.tree_map
        levels, n = tree_levels(model), model.n
        parent = np.asarray(model.parent, int)
        if len(levels) <= self.scan_depth:
            carry, outs = [root] + [None] * n, [None] * n
            for lev in levels:
                idx = np.asarray(lev, int)
                c, o = f(tm(lambda *a: jnp.stack(a), *[carry[p + 1] for p in parent[idx]]), _take(xs, idx))
                for j, k in enumerate(lev):
                    carry[k + 1] = tm(lambda a, j=j: a[j], c)
                    outs[k] = tm(lambda a, j=j: a[j], o)
            stack = lambda items: tm(lambda *a: jnp.stack(a), *items)  # noqa: E731
            return stack(carry), (stack(outs) if n else None)
        # lax.scan over levels 1..D-1 on buffers with a scratch row (body n + 1, joint n) for padding
        lev0 = np.asarray(levels[0], int)
        c0, o0 = f(tm(lambda r: jnp.broadcast_to(r, (len(lev0),) + jnp.shape(r)), root), _take(xs, lev0))
        carry = tm(lambda r, c: jnp.zeros((n + 2,) + c.shape[1:], c.dtype).at[0].set(r).at[lev0 + 1].set(c),
                   root, c0)
        outs = tm(lambda o: jnp.zeros((n + 1,) + o.shape[1:], o.dtype).at[lev0].set(o), o0)

        def level(bufs, t):
            carry, outs = bufs
            c, o = f(tm(lambda a: a[t["par_r"]], carry), _take(xs, t["j"]))
            return (tm(lambda a, v: a.at[t["body_w"]].set(v), carry, c),
                    tm(lambda a, v: a.at[t["out_w"]].set(v), outs, o)), None

        (carry, outs), _ = jax.lax.scan(level, (carry, outs), _level_tables(levels[1:], parent, n))
        return tm(lambda a: a[:n + 1], carry), tm(lambda a: a[:n], outs)

    def up(self, model: Model, f, acc, xs):
        """As :meth:`UnrolledOps.up`, one tree level per array operation (deepest first)."""
        tm = jax.tree_util.tree_map
        levels, n = tree_levels(model), model.n
        parent = np.asarray(model.parent, int)
        if n == 0:
            return acc, None
        if len(levels) <= self.scan_depth:
            acc_l = [tm(lambda a, i=i: a[i], acc) for i in range(n + 1)]
            outs = [None] * n
            for lev in reversed(levels):
                idx = np.asarray(lev, int)
                o, contrib = f(tm(lambda *a: jnp.stack(a), *[acc_l[k + 1] for k in lev]), _take(xs, idx))
                for j, k in enumerate(lev):
                    outs[k] = tm(lambda a, j=j: a[j], o)
                    p = parent[k] + 1
                    acc_l[p] = tm(lambda a, c, j=j: a + c[j], acc_l[p], contrib)
            stack = lambda items: tm(lambda *a: jnp.stack(a), *items)  # noqa: E731
            return stack(acc_l), stack(outs)
        # the deepest level first, then lax.scan over the others on buffers with scratch rows
        jd = np.asarray(levels[-1], int)
        o0, contrib = f(tm(lambda a: a[jd + 1], acc), _take(xs, jd))
        bufs = tm(lambda a: jnp.concatenate([a, jnp.zeros((1,) + a.shape[1:], a.dtype)], 0), acc)
        bufs = tm(lambda a, c: a.at[parent[jd] + 1].add(c), bufs, contrib)
        outs = tm(lambda o: jnp.zeros((n + 1,) + o.shape[1:], o.dtype).at[jd].set(o), o0)

        def level(state, t):
            bufs, outs = state
            o, contrib = f(tm(lambda a: a[t["body_r"]], bufs), _take(xs, t["j"]))
            return (tm(lambda a, c: a.at[t["par_w"]].add(c), bufs, contrib),
                    tm(lambda a, v: a.at[t["out_w"]].set(v), outs, o)), None

        (bufs, outs), _ = jax.lax.scan(level, (bufs, outs), _level_tables(levels[-2::-1], parent, n))
        return tm(lambda a: a[:n + 1], bufs), tm(lambda a: a[:n], outs)


def _take(xs, idx):
    """Rows ``idx`` of every leaf of a per-joint collection (a slice when they are static and
    contiguous)."""
    if isinstance(idx, np.ndarray) and len(idx) and np.all(np.diff(idx) == 1):
        lo, hi = int(idx[0]), int(idx[-1]) + 1
        return jax.tree_util.tree_map(lambda a: a[lo:hi], xs)
    return jax.tree_util.tree_map(lambda a: a[idx], xs)


def _level_tables(levels, parent, n):
    """Per level, padded to the widest: the joints to read (``j``), the bodies to read and write
    (``body_r``, ``body_w``), their parents (``par_r``, ``par_w``) and the joint outputs to write
    (``out_w``). Padding reads joint 0, body 1 and the base (finite values, so that gradients stay
    finite) and writes only the scratch rows (body n + 1, joint n)."""
    W = max(len(lv) for lv in levels)
    shape = (len(levels), W)
    t = dict(j=np.zeros(shape, np.int32), body_r=np.ones(shape, np.int32), body_w=np.full(shape, n + 1, np.int32),
             par_r=np.zeros(shape, np.int32), par_w=np.full(shape, n + 1, np.int32),
             out_w=np.full(shape, n, np.int32))
    for d, lev in enumerate(levels):
        lev = np.asarray(lev, int)
        w = len(lev)
        t["j"][d, :w] = t["out_w"][d, :w] = lev
        t["body_r"][d, :w] = t["body_w"][d, :w] = lev + 1
        t["par_r"][d, :w] = t["par_w"][d, :w] = parent[lev] + 1
    return {k: jnp.asarray(v) for k, v in t.items()}


class BallDenseOps(DenseOps):
    """:class:`DenseOps` for a model with ball joints: every joint has a 6 x 3 motion subspace
    (``(n, 6, 3)`` for the tree, :func:`dof_twists` per column; a 1-DoF joint's ``X_k`` in column
    0 and zero columns beside it), its rates and forces are 3-vectors (zero padded), and the
    joint configuration is ``(q, ball_R)`` (:func:`joint_configuration`). The velocity-product
    term of a ball joint is ``ad_V (S w)``, the same expression as a 1-DoF joint's
    ``ad_V (X qdot)``: it is not three revolute joints with massless bodies between them."""

    name = "dense"

    @staticmethod
    def _slots(model: Model):
        """(joint, column) of each arm velocity entry."""
        return (np.asarray(model.dof_joint, int),
                np.concatenate([np.arange(d) for d in model.joint_dofs]).astype(int))

    @staticmethod
    def joint_twists(model: Model):
        k, c = BallDenseOps._slots(model)
        X = dof_twists(model)
        return jnp.zeros((model.n, 3, 6), X.dtype).at[k, c].set(X).swapaxes(-1, -2)

    @staticmethod
    def joint_frames(model: Model, q):
        return joint_transforms(model, *q)

    @staticmethod
    def split(model: Model, v):
        k, c = BallDenseOps._slots(model)
        return v[..., :model.m], jnp.zeros((model.n, 3), v.dtype).at[k, c].set(v[model.m:])

    @staticmethod
    def joint_zeros(model: Model, dtype=None):
        return jnp.zeros((model.n, 3), dtype)

    @staticmethod
    def concat(model: Model, base, joints):
        """Base part and per-joint padded 3-vectors -> one generalised vector (nv,)."""
        k, c = BallDenseOps._slots(model)
        return jnp.concatenate([base, joints[k, c]], -1)

    @staticmethod
    def motion(X, qd):
        return jnp.sum(X * qd[..., None, :], -1)

    @staticmethod
    def project(X, F):
        return jnp.sum(X * F[..., :, None], -2)


DENSE, UNROLLED, BALL_DENSE = DenseOps(), UnrolledOps(), BallDenseOps()


def ops(impl: str = "auto", model: Model | None = None, where: str = ""):
    """The leaf operations of an implementation (``impl`` resolved by :func:`jaxvm.linalg.resolve_impl`).

    For a ``model`` with ball joints: :class:`BallDenseOps`; ``impl="auto"`` resolves to it on
    every backend, ``impl="unrolled"`` raises ``ValueError`` (the unrolled implementation has no
    ball joints)."""
    resolved = la.resolve_impl(impl)
    if model is not None and model.nb:
        if impl == "unrolled":
            at = f"{where}: " if where else ""
            names = [model.body_names[k + 1] for k in model.ball_joints]
            raise ValueError(f'{at}impl="unrolled" does not support ball joints (the ball joint(s) of bodies {names}); '
                             'use impl="dense" or impl="auto" (which picks "dense" for such a model)')
        return BALL_DENSE
    return DENSE if resolved == "dense" else UNROLLED


# -- the batch-innermost implementation ------------------------------------------------------------
def _bl_sum(terms):
    """The sum of a list of arrays, added in order: the small-axis sums of the batch-last
    products are explicit adds (elementwise kernels), not XLA ``reduce`` ops, which XLA's CPU
    fusion recomputes for every element of a consumer."""
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _bl_mv(A, x):
    """``A x`` on batch-last arrays: A (..., r, c, B), x (..., c, B) -> (..., r, B)."""
    return _bl_sum([A[..., :, k, :] * x[..., None, k, :] for k in range(A.shape[-2])])


def _bl_mtv(A, x):
    """``A^T x`` on batch-last arrays: A (..., r, c, B), x (..., r, B) -> (..., c, B)."""
    return _bl_sum([A[..., k, :, :] * x[..., None, k, :] for k in range(A.shape[-3])])


def _bl_mm(A, C):
    """``A C`` on batch-last arrays: (..., i, k, B) x (..., k, j, B) -> (..., i, j, B)."""
    return _bl_sum([A[..., :, k, None, :] * C[..., None, k, :, :] for k in range(A.shape[-2])])


def _bl_dot(x, y):
    """``x . y`` over the component axis of batch-last vectors (..., k, B) -> (..., B)."""
    return _bl_sum([x[..., k, :] * y[..., k, :] for k in range(x.shape[-2])])


def _bl_cross(a, b):
    """``a x b`` of batch-last 3-vectors (..., 3, B): a stack of the three components."""
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    b0, b1, b2 = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -2)


class BatchedOps(OneDofJoints):
    """Leaf operations of the ``"batched"`` implementation: the batch as the last, contiguous axis
    of every array, so that every elementwise kernel XLA emits loops over the batch innermost and
    vectorises (:class:`DenseOps` under ``vmap`` has the batch first and a 3- or 6-vector's
    components innermost).

    A scalar is an array (B,), a vector (k, B), a matrix (r, c, B), a collection over bodies or
    joints the same with the body (joint) axis first; products are broadcast multiplies and sums
    over a small axis (no ``dot_general``). The model's constants are broadcast to the batch
    (``batch``, the size B this instance serves), so that every value of a traversal has one
    shape. The tree traversals are :class:`DenseOps`' (they act on the leading body axis only).
    For models with 1-DoF joints only (:func:`ops` raises for ball joints).
    """

    name = "batched"

    def __init__(self, batch: int):
        self.batch = int(batch)

    def _b(self, x):
        """A model constant (...) -> (..., B)."""
        x = jnp.asarray(x)
        return jnp.broadcast_to(x[..., None], x.shape + (self.batch,))

    # representation
    def vector(self, x, n=None):
        """A constant vector (k,) (gravity) broadcast to the batch; a batch-last (k, B) one as is."""
        x = jnp.asarray(x)
        return x if x.ndim == 2 else self._b(x)

    @staticmethod
    def matrix(A):
        return jnp.asarray(A)

    def rows(self, x, count, width):
        """A constant (count, width) array (``f_ext``) -> a collection of batch-last vectors."""
        return self._b(x)

    def zeros(self, k, dtype=None):
        return jnp.zeros((k, self.batch), dtype)

    @staticmethod
    def dtype(x):
        return jnp.result_type(x)

    def inertias(self, model: Model):
        return self._b(model.inertia)

    def joint_twists(self, model: Model):
        return self._b(model.joint_twist)

    def joint_frames(self, model: Model, q):
        """``G_k exp(X_k^ q_k)`` for q (n, B) from the model-only products of
        :func:`joint_frame_constants`: ``R = G_R + s G_R A + (1 - c) G_R A^2``,
        ``p = G_p - s G_R A r - (1 - c) G_R A^2 r`` (revolute), ``R = G_R, p = G_p + q G_R a``
        (prismatic); (R (n, 3, 3, B), p (n, 3, B))."""
        n = model.n
        with jax.ensure_compile_time_eval():
            k = joint_frame_constants(model)[..., None]  # (n, 39, 1)
        GR, Gp = k[:, 0:9].reshape(n, 3, 3, 1), k[:, 9:12]
        G1, G2 = k[:, 12:21].reshape(n, 3, 3, 1), k[:, 21:30].reshape(n, 3, 3, 1)
        c1, c2, Ga = k[:, 30:33], k[:, 33:36], k[:, 36:39]
        s, omc = jnp.sin(q)[:, None, :], 1 - jnp.cos(q)[:, None, :]
        rev = np.asarray(model.is_revolute, bool)
        R, p = GR + s[:, None] * G1 + omc[:, None] * G2, Gp - s * c1 - omc * c2
        if not rev.all():
            R = jnp.where(rev[:, None, None, None], R, GR)
            p = jnp.where(rev[:, None, None], p, Gp + q[:, None, :] * Ga)
        return R, p

    def base_twist(self, model: Model, v):
        """``H V~`` (6, B) from v (nv, B) (eq. 2.4)."""
        if model.base_pitch:
            return _bl_mv(self._b(model.H), v[:model.m])
        out = [jnp.zeros(v.shape[1:], v.dtype)] * 6
        for j, c in enumerate(BASE_GROUPS[model.base]):
            out[c] = v[j]
        return jnp.stack(out, 0)

    @staticmethod
    def split(model: Model, v):
        return v[:model.m], v[model.m:]

    def joint_zeros(self, model: Model, dtype=None):
        return jnp.zeros((model.n, self.batch), dtype)

    @staticmethod
    def leaf_articulation(model: Model):
        return None

    item, rest, field = staticmethod(DenseOps.item), staticmethod(DenseOps.rest), staticmethod(DenseOps.field)
    bodies, zip = staticmethod(DenseOps.bodies), staticmethod(DenseOps.zip)
    down, up = DenseOps.down, DenseOps.up
    scan_depth = 1
    """Every tree deeper than one level is traversed by ``lax.scan`` over its levels: the joint
    frames and the other per-joint inputs are then materialised once as the scan's operands (XLA's
    CPU fusion would otherwise recompute their sines and cosines in every kernel that reads a
    frame), and each pass is traced once whatever the depth."""

    def base_values(self, model: Model, F):
        """``H^T F`` of batch-last 6-vectors (..., 6, B) -> (..., m, B)."""
        if model.base_pitch:
            return _bl_mtv(self._b(model.H), F)
        return F[..., np.asarray(BASE_GROUPS[model.base], int), :]

    def base_block(self, model: Model, A):
        """``H^T A H`` of a batch-last 6 x 6 matrix."""
        if model.base_pitch:
            H = self._b(model.H)
            return _bl_mm(jnp.swapaxes(H, 0, 1), _bl_mm(A, H))
        cols = np.asarray(BASE_GROUPS[model.base], int)
        return A[..., cols[:, None], cols[None, :], :]

    def lift_base(self, model: Model, x):
        return self.base_twist(model, x)

    @staticmethod
    def solve(M, b):
        """``M x = b`` for a batch-last SPD M (m, m, B), b (m, B): the unrolled Cholesky of
        :func:`jaxvm.linalg.spd_solve_unrolled` on the batch vectors of the entries."""
        m = M.shape[0]
        x = la.spd_solve_unrolled([[M[i, j] for j in range(m)] for i in range(m)], [b[i] for i in range(m)])
        return jnp.stack(x, 0)

    @staticmethod
    def concat(model: Model, base, joints):
        return jnp.concatenate([base, joints], 0)

    add = s_add = staticmethod(operator.add)
    sub = s_sub = staticmethod(operator.sub)
    emul = s_mul = staticmethod(operator.mul)
    neg = staticmethod(operator.neg)

    @staticmethod
    def scale(s, x):
        return jnp.asarray(s)[..., None, :] * x

    dot, cross = staticmethod(_bl_dot), staticmethod(_bl_cross)
    mv, mtv = staticmethod(_bl_mv), staticmethod(_bl_mtv)

    @staticmethod
    def recip(x):
        return 1.0 / x

    @staticmethod
    def head(x):
        return x[..., :3, :]

    @staticmethod
    def tail(x):
        return x[..., 3:, :]

    @staticmethod
    def join(a, b):
        a, b = jnp.broadcast_arrays(a, b)
        return jnp.concatenate([a, b], -2)

    @staticmethod
    def abs_times(x):
        return jnp.abs(x) * x

    @staticmethod
    def sym_rank1_sub(A, a, b):
        return A - a[..., :, None, :] * b[..., None, :, :]

    @staticmethod
    def ad_inv(frame, V):
        R, p = frame
        v, w = V[..., :3, :], V[..., 3:, :]
        return jnp.concatenate([_bl_mtv(R, v - _bl_cross(p, w)), _bl_mtv(R, w)], -2)

    @staticmethod
    def coad_inv(frame, F):
        R, p = frame
        f = _bl_mv(R, F[..., :3, :])
        return jnp.concatenate([f, _bl_cross(p, f) + _bl_mv(R, F[..., 3:, :])], -2)

    @staticmethod
    def ad(V, Y):
        v, w = V[..., :3, :], V[..., 3:, :]
        return jnp.concatenate([_bl_cross(w, Y[..., :3, :]) + _bl_cross(v, Y[..., 3:, :]),
                                _bl_cross(w, Y[..., 3:, :])], -2)

    @staticmethod
    def coad_neg(V, h):
        v, w = V[..., :3, :], V[..., 3:, :]
        return jnp.concatenate([_bl_cross(w, h[..., :3, :]),
                                _bl_cross(v, h[..., :3, :]) + _bl_cross(w, h[..., 3:, :])], -2)

    @staticmethod
    def inertia_to_parent(frame, I):
        """``Ad_{g^-1}^T I Ad_{g^-1}`` in 3 x 3 blocks: with ``I = [[A, B], [B^T, C]]`` in the
        child frame, ``A' = R A R^T``, ``B' = R B R^T``, ``C' = R C R^T`` and ``P = p^``, it is
        ``[[A', B' - A' P], [(B' - A' P)^T, C' + P (B' - A' P) + (P B')^T]]``
        (as :func:`inertia_to_parent` on scalars)."""
        R, p = frame
        Rt = jnp.swapaxes(R, -2, -3)

        def rot(S):
            return _bl_mm(_bl_mm(R, S), Rt)

        A1, B1, C1 = rot(I[..., :3, :3, :]), rot(I[..., :3, 3:, :]), rot(I[..., 3:, 3:, :])
        P = _bl_hat(p)
        T = B1 - _bl_mm(A1, P)
        low = C1 + _bl_mm(P, T) + jnp.swapaxes(_bl_mm(P, B1), -2, -3)
        Tt = jnp.swapaxes(T, -2, -3)
        return jnp.concatenate([jnp.concatenate([A1, T], -2), jnp.concatenate([Tt, low], -2)], -3)


def _bl_hat(w):
    """``w^`` of batch-last 3-vectors (..., 3, B) -> (..., 3, 3, B)."""
    x, y, z = w[..., 0, :], w[..., 1, :], w[..., 2, :]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -2), jnp.stack([z, o, -x], -2), jnp.stack([-y, x, o], -2)], -3)
