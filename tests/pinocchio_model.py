"""Build a Pinocchio model programmatically from a jaxvm :class:`~jaxvm.Model` (no MJCF/URDF).

Frames. jaxvm parameterises joint k as ``g_parent,k(q) = G_k exp(X_k^ q)``; for a revolute joint
``exp(X_k^ q) = T(r) Rot(a, q) T(-r)`` with ``r`` the anchor (a point on the axis, in body k's
frame), for a prismatic joint ``exp(X_k^ q) = T(a q)`` (the anchor plays no role, ``r = 0``).
A Pinocchio joint rotates about its own frame origin, so the Pinocchio joint frame of body k is
put at the anchor::

    J_k = B_k T(r_k)          (B_k: jaxvm body frame, same orientation as J_k)
    placement(parent joint -> J_k) = T(-r_parent) G_k T(r_k)
    body inertia of k placed at T(-r_k) in J_k (its own jaxvm-frame inertia, unchanged)

A ball joint is a ``JointModelSpherical`` put at its centre the same way: ``exp`` becomes
``T(r) Rot(Q) T(-r)``, its configuration the quaternion of ``State.ball_R`` (Pinocchio's
(x, y, z, w)) and its velocity the angular velocity in the joint frame, which has the body
frame's orientation: jaxvm's child-frame w. So the joint coordinates q_k and rates qdot_k are
literally the same numbers, the joint axis is
the same vector (J_k and B_k share orientation), and body-frame quantities differ from Pinocchio's
joint-local ones only by the constant translation ``g_{B_k J_k} = T(r_k)``. A Pinocchio operational
frame named after each jaxvm body is added at ``T(-r_k)`` in J_k, which *is* the jaxvm body frame.

Base. ``"SE3"`` uses a free-flyer (identity placement, configuration ``[p, quat_xyzw(R)]``,
velocity = body twist (v, w), as jaxvm's V_0b^b). The subgroups with an exact Pinocchio joint whose
velocity is the selected body twist (``"SO3"``: spherical, ``"SE2"``: planar, ``"T3"``:
translation, ``"T1"``: PX, ``"SO2"``: RZ) use that joint placed at the current base pose g_0b with
its neutral configuration. ``"fixed"`` attaches the arm roots to the universe at g_0b G_k T(r_k).
Pinocchio body indices: joint 0 is the universe, the base joint is 1 (floating bases), arm joint k
is ``k + 1 + (base != fixed)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

BASE_JOINTS = {
    "SE3": pin.JointModelFreeFlyer,
    "SO3": pin.JointModelSpherical,
    "SE2": pin.JointModelPlanar,
    "T3": pin.JointModelTranslation,
    "T1": pin.JointModelPX,
    "SO2": pin.JointModelRZ,
}


def _se3(R=None, p=None) -> pin.SE3:
    R = np.eye(3) if R is None else np.asarray(R, float)
    p = np.zeros(3) if p is None else np.asarray(p, float)
    return pin.SE3(R, p)


def inertia_parameters(I6) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com, inertia about the com) from a 6x6 (v, w) spatial inertia about the frame origin:
    the inverse of :func:`jaxvm.spatial_inertia`."""
    I6 = np.asarray(I6, float)
    mass = I6[0, 0]
    mc_hat = I6[3:, :3]  # m c^
    com = np.array([mc_hat[2, 1], mc_hat[0, 2], mc_hat[1, 0]]) / mass
    C = mc_hat / mass
    J_com = I6[3:, 3:] + mass * C @ C
    return mass, com, 0.5 * (J_com + J_com.T)


@dataclasses.dataclass
class PinSystem:
    """A Pinocchio model of a jaxvm model plus the bookkeeping to compare frames."""

    model: pin.Model
    anchors: np.ndarray  # (n, 3) effective anchors r_k (zero for prismatic joints)
    joint_ids: list[int]  # Pinocchio joint id of jaxvm body i (index 0: base joint, 0 if fixed)
    frame_ids: list[int]  # Pinocchio operational frame at jaxvm body frame i (arm bodies, base)
    base: str
    base_pose: pin.SE3  # pose of the jaxvm base frame in Pinocchio's frame joint_ids[0]
    joint_types: tuple[str, ...] = ()  # the jaxvm arm joints' types

    def configuration(self, state) -> np.ndarray:
        """Pinocchio configuration vector of a jaxvm state (base pose baked in unless SE3)."""
        q = np.asarray(state.q, float)
        if state.ball_R is not None:  # per joint: q_k, or the ball's quaternion (x, y, z, w)
            q1 = iter(q)
            balls = iter(np.asarray(state.ball_R, float))
            q = np.concatenate([pin.Quaternion(next(balls)).coeffs() if t == "ball" else [next(q1)]
                                for t in self.joint_types])
        if self.base == "SE3":
            quat = pin.Quaternion(np.asarray(state.R, float)).coeffs()  # (x, y, z, w)
            return np.concatenate([np.asarray(state.p, float), quat, q])
        q_base = pin.neutral(self.model)[: self.model.nq - q.size]
        return np.concatenate([q_base, q])

    def body_from_joint(self, i: int) -> pin.SE3:
        """Pose of jaxvm body frame i in Pinocchio joint frame ``joint_ids[i]``: T(-r_i) for the arm;
        for the base, identity, or g_0b in the universe for a fixed base."""
        return _se3(p=-self.anchors[i - 1]) if i > 0 else self.base_pose

    def force_list(self, f_ext) -> pin.StdVec_Force:
        """jaxvm (n+1, 6) body-frame wrenches about each body origin -> Pinocchio joint-local fext.

        ``F_J = Ad_{g_BJ}^T F_B``: the same force, torque about the joint origin
        ``tau_J = tau_B + (-r) x f`` (the body origin sits at -r in the joint frame).
        """
        f_ext = np.asarray(f_ext, float)
        out = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            out.append(pin.Force.Zero())
        for i, jid in enumerate(self.joint_ids):
            if jid == 0:  # fixed base: a wrench on the (immobile) base does no work
                continue
            out[jid] = self.body_from_joint(i).act(pin.Force(f_ext[i]))
        return out


def to_pinocchio(model, state=None) -> PinSystem:
    """Pinocchio model of a jaxvm model (float64). ``state`` supplies the base pose g_0b, needed
    for every base but ``"SE3"`` (whose pose is in the configuration vector)."""
    if model.base != "SE3" and model.base != "fixed" and model.base not in BASE_JOINTS:
        raise NotImplementedError(f"no exact Pinocchio joint for base group {model.base!r}")
    g0b = _se3() if state is None else _se3(state.R, state.p)
    pm = pin.Model()
    pm.name = "jaxvm"
    pm.gravity = pin.Motion(np.asarray(model.gravity, float), np.zeros(3))
    rev = model.is_revolute
    ball = np.asarray([t == "ball" for t in model.joint_types], bool)
    anchors = np.where((rev | ball)[:, None], np.asarray(model.joint_anchor, float), 0.0)
    axes = np.asarray(model.joint_axis, float)
    offR = np.asarray(model.offset_rot, float)
    offp = np.asarray(model.offset_pos, float)
    inertia = np.asarray(model.inertia, float)

    joint_ids = [0]
    frame_ids = []
    if model.base == "fixed":
        base_parent_from_joint = g0b  # universe -> (virtual) base frame
        frame_ids.append(pm.addFrame(pin.Frame(model.body_names[0], 0, g0b, pin.FrameType.OP_FRAME)))
    else:
        placement = _se3() if model.base == "SE3" else g0b
        jid = pm.addJoint(0, BASE_JOINTS[model.base](), placement, model.body_names[0])
        m, c, J = inertia_parameters(inertia[0])
        pm.appendBodyToJoint(jid, pin.Inertia(m, c, J), _se3())
        joint_ids[0] = jid
        base_parent_from_joint = _se3()
        frame_ids.append(pm.addFrame(pin.Frame(model.body_names[0], jid, _se3(), pin.FrameType.OP_FRAME)))

    for k, par in enumerate(model.parent):
        G = _se3(offR[k], offp[k])
        if par < 0:
            parent_jid = joint_ids[0]
            pre = base_parent_from_joint
        else:
            parent_jid = joint_ids[par + 1]
            pre = _se3(p=-anchors[par])
        placement = pre * G * _se3(p=anchors[k])
        if ball[k]:
            jm = pin.JointModelSpherical()
        else:
            jm = pin.JointModelRevoluteUnaligned(axes[k]) if rev[k] else pin.JointModelPrismaticUnaligned(axes[k])
        jid = pm.addJoint(parent_jid, jm, placement, f"joint_{model.body_names[k + 1]}")
        m, c, J = inertia_parameters(inertia[k + 1])
        pm.appendBodyToJoint(jid, pin.Inertia(m, c, J), _se3(p=-anchors[k]))
        joint_ids.append(jid)
        frame_ids.append(pm.addFrame(
            pin.Frame(model.body_names[k + 1], jid, _se3(p=-anchors[k]), pin.FrameType.OP_FRAME)))
    return PinSystem(model=pm, anchors=anchors, joint_ids=joint_ids, frame_ids=frame_ids, base=model.base,
                     base_pose=base_parent_from_joint, joint_types=tuple(model.joint_types))
