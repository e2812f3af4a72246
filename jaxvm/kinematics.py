"""Kinematics of the vehicle-manipulator tree: link poses, twists and Jacobians (eqs. 2.1-2.5).

Conventions: ``g_bi`` is the pose of body i in the base frame, ``V_i = P_i(q) v`` the body twist
of body i in its own frame, with (paper eq. 37)

    P_i(q) = Ad_{g_ib} [H, J_i(q)],    J_i = [.., Ad_{g_bk} X_k, ..]  (k on the path to i)

``J_i`` is the geometric Jacobian of body i relative to the base frame (eq. 2.3). Index 0 is the
base (g_bb = identity, P_0 = [H, 0]).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvm import lie
from jaxvm import linalg as la
from jaxvm.model import BASE_GROUPS, Model, State


def joint_frames(model: Model, q):
    """Pose ``G_k exp(X_k^ q_k)`` of each arm body in its parent's frame, as unrolled scalars.

    Returns a list of n pairs ``(R, p)``: R a tuple of 3 rows of 3 scalars, p a tuple of 3
    (see :mod:`jaxvm.linalg`). For a revolute joint with unit axis a (A = a^) through the
    anchor r, Rodrigues' formula gives ``R = G_R (I + s A + (1 - c) A^2)`` and
    ``p = G_p - G_R (s A + (1 - c) A^2) r``; the products ``G_R A``, ``G_R A^2`` and their
    images of r depend on the model only, so under ``vmap`` over states they are computed once.
    """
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


def joint_transforms(model: Model, q):
    """Pose of each arm body in its parent's frame: ``G_k exp(X_k^ q_k)`` as (R, p), (n, ...)."""
    a, r = model.joint_axis, model.joint_anchor
    s, c = jnp.sin(q)[:, None, None], jnp.cos(q)[:, None, None]
    A = lie.hat(a)
    R_rev = jnp.eye(3, dtype=q.dtype) + s * A + (1 - c) * lie.small_matmul(A, A)
    p_rev = r - lie.small_matvec(R_rev, r)  # rotation about the axis through the anchor
    rev = jnp.asarray(model.is_revolute)
    R_j = jnp.where(rev[:, None, None], R_rev, jnp.eye(3, dtype=q.dtype))
    p_j = jnp.where(rev[:, None], p_rev, a * q[:, None])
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
    cols = BASE_GROUPS[model.base]
    vs = la.unpack_vector(v, model.nv)
    out = [0.0] * 6
    for j, c in enumerate(cols):
        out[c] = vs[j]
    return tuple(out)


def link_poses(model: Model, q):
    """Poses g_bi of all bodies in the base frame: (R, p) of shapes (n+1, 3, 3), (n+1, 3)."""
    Rj, pj = joint_transforms(model, q)
    Rs = [jnp.eye(3, dtype=q.dtype)]
    ps = [jnp.zeros(3, dtype=q.dtype)]
    for k, par in enumerate(model.parent):
        R, p = lie.compose(Rs[par + 1], ps[par + 1], Rj[k], pj[k])
        Rs.append(R)
        ps.append(p)
    return jnp.stack(Rs), jnp.stack(ps)


def world_link_poses(model: Model, state: State):
    """Poses g_0i = g_0b g_bi (eq. 2.2) of all bodies in the inertial frame."""
    R, p = link_poses(model, state.q)
    return lie.compose(state.R, state.p, R, p)


def base_twist(model: Model, v):
    """The full 6-vector body twist ``V_0b^b = H V~`` (eq. 2.4) from the velocity state v."""
    cols = BASE_GROUPS[model.base]
    zero = jnp.zeros(v.shape[:-1], v.dtype)
    out = [zero] * 6
    for j, c in enumerate(cols):
        out[c] = v[..., j]
    return jnp.stack(out, -1)


def joint_twists_in_base(model: Model, R_b, p_b):
    """Columns ``Ad_{g_bk} X_k`` of the geometric Jacobians, (n, 6) in the base frame."""
    Ad = lie.adjoint(R_b[1:], p_b[1:])
    return (Ad @ model.joint_twist[..., None])[..., 0]


def link_jacobians_from_poses(model: Model, R_b, p_b):
    """P_i for every body from precomputed poses: (n+1, 6, m+n) (paper eq. 37)."""
    dtype = R_b.dtype
    S = joint_twists_in_base(model, R_b, p_b)  # (n, 6)
    mask = jnp.asarray(model.support, dtype)  # (n+1, n)
    J = jnp.swapaxes(S, 0, 1)[None] * mask[:, None, :]  # (n+1, 6, n)
    H = jnp.broadcast_to(jnp.asarray(model.H, dtype), (model.n + 1, 6, model.m))
    Ad_ib = lie.adjoint_inv(R_b, p_b)
    return Ad_ib @ jnp.concatenate([H, J], -1)


def link_jacobians(model: Model, q):
    """Body Jacobians P_i(q) of all bodies, (n+1, 6, m+n): ``V_i = P_i v`` (eq. 2.11, 2.12)."""
    R_b, p_b = link_poses(model, q)
    return link_jacobians_from_poses(model, R_b, p_b)


def geometric_jacobians(model: Model, q):
    """J_i(q) of eq. (2.3), relative to the base frame: (n+1, 6, n)."""
    R_b, p_b = link_poses(model, q)
    S = joint_twists_in_base(model, R_b, p_b)
    mask = jnp.asarray(model.support, q.dtype)
    return jnp.swapaxes(S, 0, 1)[None] * mask[:, None, :]


def link_twists(model: Model, q, v):
    """Body twists V_i = P_i v of all bodies, (n+1, 6)."""
    return (link_jacobians(model, q) @ v[..., None])[..., 0]


def _frame(model: Model, name: str):
    """Resolve a body or site name to (body index, offset R, offset p)."""
    if name in model.site_names:
        s = model.site_id(name)
        return model.site_body[s], model.site_rot[s], model.site_pos[s]
    i = model.body_id(name)
    return i, jnp.eye(3, dtype=model.inertia.dtype), jnp.zeros(3, model.inertia.dtype)


def end_effector_pose(model: Model, state: State, name: str):
    """Pose (R, p) of a named body or site in the inertial frame."""
    i, Rs, ps = _frame(model, name)
    R, p = world_link_poses(model, state)
    return lie.compose(R[i], p[i], Rs, ps)


def body_jacobian(model: Model, q, name: str):
    """6 x (m+n) body Jacobian of a named body or site: its body twist is ``body_jacobian @ v``."""
    i, Rs, ps = _frame(model, name)
    return lie.adjoint_inv(Rs, ps) @ link_jacobians(model, q)[i]


def end_effector_twist(model: Model, state: State, name: str, frame: str = "body"):
    """Twist (v, w) of a named body or site: in its own frame (``frame="body"``) or the
    inertial frame's axes at the frame's origin (``frame="world"``, MuJoCo's site velocity)."""
    V = body_jacobian(model, state.q, name) @ state.v
    if frame == "body":
        return V
    if frame != "world":
        raise ValueError(f"frame must be 'body' or 'world', got {frame!r}")
    R, _ = end_effector_pose(model, state, name)
    return jnp.concatenate([R @ V[:3], R @ V[3:]])
