"""Kinematics of the vehicle-manipulator tree: link poses, twists and Jacobians (eqs. 2.1-2.5).

Conventions: ``g_bi`` is the pose of body i in the base frame, ``V_i = P_i(q) v`` the body twist
of body i in its own frame, with (paper eq. 37)

    P_i(q) = Ad_{g_ib} [H, J_i(q)],    J_i = [.., Ad_{g_bk} X_k, ..]  (k on the path to i)

``J_i`` is the geometric Jacobian of body i relative to the base frame (eq. 2.3). Index 0 is the
base (g_bb = identity, P_0 = [H, 0]).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxvm import lie
from jaxvm.model import Model, State


def joint_transforms(model: Model, q):
    """Pose of each arm body in its parent's frame: ``G_k exp(X_k^ q_k)`` as (R, p), (n, ...)."""
    a, r = model.joint_axis, model.joint_anchor
    s, c = jnp.sin(q)[:, None, None], jnp.cos(q)[:, None, None]
    A = lie.hat(a)
    R_rev = jnp.eye(3, dtype=q.dtype) + s * A + (1 - c) * (A @ A)
    p_rev = r - (R_rev @ r[..., None])[..., 0]  # rotation about the axis through the anchor
    rev = jnp.asarray(model.is_revolute)
    R_j = jnp.where(rev[:, None, None], R_rev, jnp.eye(3, dtype=q.dtype))
    p_j = jnp.where(rev[:, None], p_rev, a * q[:, None])
    return lie.compose(model.offset_rot, model.offset_pos, R_j, p_j)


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
    H = jnp.asarray(model.H, v.dtype)
    return H @ v[..., : model.m]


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
