"""MJCF/URDF <-> Model through MuJoCo's own parser, and state conversion at the boundary.

``from_mjcf`` reads a model with ``mujoco.MjModel`` (so every MJCF default, include and URDF
feature that MuJoCo understands is honoured), then maps it:

* a free joint on the root body -> an SE3 base whose frame is the root body's own frame
  (``base=`` may select a subgroup of SE3 instead, e.g. ``"SO3"``);
* no joint between the world and the robot -> a fixed base (the world frame);
* hinge -> revolute, slide -> prismatic; q follows MuJoCo's joint order one to one;
* bodies without a joint are welded into their parent (their inertia is added to it).

Unsupported elements raise ``ValueError`` naming the element: ball or free joints inside the arm,
bodies with several joints, tendons and equality constraints.

MuJoCo's free joint uses the world-frame linear and body-frame angular velocity; jaxvm uses the
body-frame twist. :func:`to_mujoco_state` and :func:`from_mujoco_state` convert explicitly:
``v_jaxvm = T v_mujoco`` with ``T = blockdiag(R^T, I, I)``.
"""

from __future__ import annotations

import os
import warnings

import mujoco
import numpy as np

from jaxvm.model import BaseBody, Link, Model, Site, State, build_model


def _quat_to_rot(q):
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def _rot_to_quat(R):
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return q


def _hat(c):
    return np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])


def _spatial(mass, com, Jc):
    C = _hat(com)
    return np.block([[mass * np.eye(3), -mass * C], [mass * C, Jc - mass * C @ C]])


def _parameters(I6):
    """Spatial inertia -> (mass, centre of mass, inertia tensor about the centre of mass)."""
    mass = I6[0, 0]
    mC = I6[3:, :3]
    com = np.array([mC[2, 1], mC[0, 2], mC[1, 0]]) / mass
    C = _hat(com)
    return mass, com, I6[3:, 3:] + mass * C @ C


def _adjoint_inv(R, p):
    Rt = R.T
    return np.block([[Rt, -Rt @ _hat(p)], [np.zeros((3, 3)), Rt]])


def _load(source) -> mujoco.MjModel:
    if isinstance(source, mujoco.MjModel):
        return source
    text = str(source)
    if text.lstrip().startswith("<"):
        return mujoco.MjModel.from_xml_string(text)
    if not os.path.exists(text):
        raise FileNotFoundError(f"no MJCF/URDF file at {text!r}")
    return mujoco.MjModel.from_xml_path(text)


def _name(mj, objtype, i, prefix):
    name = mujoco.mj_id2name(mj, objtype, i)
    return name if name else f"{prefix}{i}"


def from_mjcf(source, base: str | None = None, dtype=None) -> Model:
    """Build a :class:`Model` from an MJCF/URDF path, an XML string or an ``mujoco.MjModel``."""
    import jax.numpy as jnp

    mj = _load(source)
    dtype = dtype or jnp.float32
    if mj.ntendon:
        raise ValueError(f"unsupported element: tendon {_name(mj, mujoco.mjtObj.mjOBJ_TENDON, 0, 'tendon')!r}")
    if mj.neq:
        raise ValueError(
            f"unsupported element: equality constraint {_name(mj, mujoco.mjtObj.mjOBJ_EQUALITY, 0, 'equality')!r}")
    body_name = [_name(mj, mujoco.mjtObj.mjOBJ_BODY, i, "body") for i in range(mj.nbody)]
    joints_of = [[] for _ in range(mj.nbody)]
    for j in range(mj.njnt):
        joints_of[mj.jnt_bodyid[j]].append(j)

    # The robot's root: the world child whose subtree has degrees of freedom.
    has_dof = np.zeros(mj.nbody, bool)
    for b in range(mj.nbody - 1, 0, -1):
        has_dof[b] |= bool(joints_of[b])
        has_dof[mj.body_parentid[b]] |= has_dof[b]
    roots = [b for b in range(1, mj.nbody) if mj.body_parentid[b] == 0 and has_dof[b]]
    free_roots = [b for b in roots if joints_of[b] and mj.jnt_type[joints_of[b][0]] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free_roots) > 1 or (free_roots and len(roots) > 1):
        raise ValueError(f"unsupported: several floating bodies {[body_name[b] for b in roots]}; "
                         "jaxvm models one vehicle per model")

    # Local rigid transform and inertia of every MuJoCo body.
    R_loc = [_quat_to_rot(mj.body_quat[b]) for b in range(mj.nbody)]
    p_loc = [mj.body_pos[b].copy() for b in range(mj.nbody)]
    I_loc = [_spatial(mj.body_mass[b], mj.body_ipos[b],
                      _quat_to_rot(mj.body_iquat[b]) @ np.diag(mj.body_inertia[b])
                      @ _quat_to_rot(mj.body_iquat[b]).T) for b in range(mj.nbody)]

    # owner[b] = (jaxvm body index, R, p of MuJoCo body b in that body's frame); -1 = world/base.
    owner = {}
    if free_roots:
        root = free_roots[0]
        group = base or "SE3"
        owner[root] = (0, np.eye(3), np.zeros(3))
        base_I = I_loc[root]
        base_name = body_name[root]
        start = root
    else:
        if base not in (None, "fixed"):
            raise ValueError(f"base={base!r} needs a free joint on the root body; this model has none")
        group = "fixed"
        owner[0] = (0, np.eye(3), np.zeros(3))
        base_I = None
        base_name = "world"
        start = 0

    links, index_of = [], {}
    base_extra = np.zeros((6, 6))
    for b in range(1, mj.nbody):
        if b == start:
            continue
        par = mj.body_parentid[b]
        if par not in owner:
            continue  # a static world body or outside the robot
        own, Rpo, ppo = owner[par]
        R = Rpo @ R_loc[b]
        p = Rpo @ p_loc[b] + ppo
        joints = joints_of[b]
        if not joints:
            owner[b] = (own, R, p)
            Ib = _adjoint_inv(R, p).T @ I_loc[b] @ _adjoint_inv(R, p)
            if own == 0:
                base_extra += Ib
            else:
                links[own - 1]["I"] += Ib
            continue
        if len(joints) > 1:
            raise ValueError(f"unsupported: body {body_name[b]!r} has {len(joints)} joints; "
                             "jaxvm needs one joint per body")
        j = joints[0]
        jtype = mj.jnt_type[j]
        jname = _name(mj, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")
        if jtype in (mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_FREE):
            kind = "ball" if jtype == mujoco.mjtJoint.mjJNT_BALL else "free"
            raise ValueError(f"unsupported element: {kind} joint {jname!r} in body {body_name[b]!r} "
                             "inside the arm (only hinge and slide joints are supported there)")
        for attr, label in (("dof_armature", "armature"), ("dof_damping", "damping"),
                            ("jnt_stiffness", "stiffness"), ("dof_frictionloss", "frictionloss")):
            arr = getattr(mj, attr)
            idx = mj.jnt_dofadr[j] if attr.startswith("dof") else j
            if arr[idx] != 0:
                warnings.warn(f"joint {jname!r}: {label}={arr[idx]} is ignored by jaxvm", stacklevel=2)
        axis = mj.jnt_axis[j].copy()
        anchor = mj.jnt_pos[j].copy()
        joint = "revolute" if jtype == mujoco.mjtJoint.mjJNT_HINGE else "prismatic"
        ref = mj.qpos0[mj.jnt_qposadr[j]]
        if ref != 0:  # MuJoCo moves the joint by qpos - ref: fold exp(-X ref) into the offset
            if joint == "revolute":
                a = axis / np.linalg.norm(axis)
                Rr = _quat_to_rot(np.concatenate([[np.cos(-ref / 2)], np.sin(-ref / 2) * a]))
                p = R @ (anchor - Rr @ anchor) + p
                R = R @ Rr
            else:
                p = p - R @ (axis / np.linalg.norm(axis)) * ref
        index_of[b] = len(links) + 1
        owner[b] = (len(links) + 1, np.eye(3), np.zeros(3))
        links.append(dict(name=body_name[b], parent=own, joint=joint, axis=axis, anchor=anchor,
                          R=R, p=p, I=I_loc[b].copy(), jname=jname))

    names = [base_name] + [lk["name"] for lk in links]
    link_objs = []
    for lk in links:
        mass, com, Jc = _parameters(lk["I"])
        link_objs.append(Link(name=lk["name"], parent=names[lk["parent"]] if lk["parent"] else None,
                              joint=lk["joint"], axis=lk["axis"], anchor=lk["anchor"], pos=lk["p"],
                              rot=lk["R"], mass=mass, com=com, inertia=Jc))
    if base_I is not None:
        mass, com, Jc = _parameters(base_I + base_extra)
        base_body = BaseBody(name=base_name, mass=mass, com=com, inertia=Jc)
    else:
        base_body = BaseBody(name=base_name)
    sites = []
    for s in range(mj.nsite):
        b = mj.site_bodyid[s]
        if b not in owner:
            continue
        own, Ro, po = owner[b]
        sites.append(Site(name=_name(mj, mujoco.mjtObj.mjOBJ_SITE, s, "site"), body=names[own],
                          pos=Ro @ mj.site_pos[s] + po, rot=Ro @ _quat_to_rot(mj.site_quat[s])))
    return build_model(group, link_objs, base_body=base_body, sites=sites,
                       gravity=mj.opt.gravity.copy(), dtype=dtype)


def _fmt(x):
    return " ".join(f"{float(v):.17g}" for v in np.ravel(x))


def to_mjcf(model: Model, geoms: bool = True, name: str = "jaxvm") -> str:
    """An MJCF string of the same system for rendering and MuJoCo/MJX validation.

    The SE3 base becomes a free joint on the root body; a fixed base puts the arm on the world.
    Inertias are exact (``fullinertia``); capsule geoms between joint origins are for looks only
    (no contacts). Subgroup bases are exported with their equivalent MuJoCo joints (SO3: ball;
    T3/T2/T1: slides; SE2/SO2/Schoenflies: slides and a z hinge), whose velocity coordinates
    differ from jaxvm's body twist.
    """
    I = np.asarray(model.inertia, float)
    n = model.n
    children = {i: [] for i in range(n + 1)}
    for k, par in enumerate(model.parent):
        children[par + 1].append(k + 1)

    def inertial(i):
        mass, com, Jc = _parameters(I[i])
        full = [Jc[0, 0], Jc[1, 1], Jc[2, 2], Jc[0, 1], Jc[0, 2], Jc[1, 2]]
        return f'<inertial pos="{_fmt(com)}" mass="{mass:.17g}" fullinertia="{_fmt(full)}"/>'

    def body_xml(i, indent):
        k = i - 1
        pad = " " * indent
        R = np.asarray(model.offset_rot[k], float)
        pos = np.asarray(model.offset_pos[k], float)
        axis = np.asarray(model.joint_axis[k], float)
        anchor = np.asarray(model.joint_anchor[k], float)
        jt = "hinge" if model.joint_types[k] == "revolute" else "slide"
        out = [f'{pad}<body name="{model.body_names[i]}" pos="{_fmt(pos)}" quat="{_fmt(_rot_to_quat(R))}">',
               f'{pad}  <joint name="{model.body_names[i]}_joint" type="{jt}" axis="{_fmt(axis)}" '
               f'pos="{_fmt(anchor)}"/>',
               f"{pad}  {inertial(i)}"]
        if geoms:
            for c in children[i]:
                cp = np.asarray(model.offset_pos[c - 1], float)
                if np.linalg.norm(cp) > 1e-6:
                    out.append(f'{pad}  <geom type="capsule" fromto="0 0 0 {_fmt(cp)}" size="0.02" '
                               'rgba="0.8 0.5 0.2 1"/>')
            out.append(f'{pad}  <geom type="sphere" size="0.03" rgba="0.3 0.3 0.8 1"/>')
        for s, sb in enumerate(model.site_body):
            if sb == i:
                out.append(f'{pad}  <site name="{model.site_names[s]}" pos="{_fmt(model.site_pos[s])}" '
                           f'quat="{_fmt(_rot_to_quat(np.asarray(model.site_rot[s], float)))}" size="0.01"/>')
        for c in children[i]:
            out += body_xml(c, indent + 2)
        out.append(f"{pad}</body>")
        return out

    def slides(axes):
        return [f'<joint name="base_{a}" type="slide" axis="{ax}"/>' for a, ax in
                (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")) if a in axes]

    yaw = ['<joint name="base_yaw" type="hinge" axis="0 0 1"/>']
    base_joints = {
        "SE3": ['<freejoint name="base"/>'],
        "SO3": ['<joint name="base" type="ball"/>'],
        "T3": slides("xyz"),
        "T2": slides("xy"),
        "T1": slides("x"),
        "SE2": slides("xy") + yaw,
        "SE2_nonholonomic": slides("xy") + yaw,
        "Schoenflies": slides("xyz") + yaw,
        "SO2": yaw,
    }
    g = np.asarray(model.gravity, float)
    lines = [f'<mujoco model="{name}">', f'  <option gravity="{_fmt(g)}">', '    <flag contact="disable"/>',
             "  </option>", "  <worldbody>", '    <light pos="0 0 3" dir="0 0 -1"/>']
    if model.base == "fixed":
        for c in children[0]:
            lines += body_xml(c, 4)
    else:
        lines.append(f'    <body name="{model.body_names[0]}">')
        lines += ["      " + j for j in base_joints[model.base]]
        lines.append("      " + inertial(0))
        if geoms:
            mass, com, Jc = _parameters(I[0])
            half = np.sqrt(np.maximum(np.linalg.eigvalsh(Jc), 1e-9) * 6 / mass).clip(0.05, 2.0) / 2
            lines.append(f'      <geom type="box" size="{_fmt(half)}" pos="{_fmt(com)}" rgba="0.9 0.8 0.1 1"/>')
        for s, sb in enumerate(model.site_body):
            if sb == 0:
                lines.append(f'      <site name="{model.site_names[s]}" pos="{_fmt(model.site_pos[s])}" size="0.01"/>')
        for c in children[0]:
            lines += body_xml(c, 6)
        lines.append("    </body>")
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def to_mujoco_state(model: Model, state: State):
    """(qpos, qvel) of the ``to_mjcf``/``from_mjcf`` MuJoCo model for an SE3 or fixed base."""
    R, p = np.asarray(state.R, float), np.asarray(state.p, float)
    q, v = np.asarray(state.q, float), np.asarray(state.v, float)
    if model.base == "fixed":
        return q.copy(), v.copy()
    if model.base != "SE3":
        raise ValueError(f"state conversion is defined for SE3 and fixed bases, not {model.base!r}")
    qpos = np.concatenate([p, _rot_to_quat(R), q])
    qvel = np.concatenate([R @ v[:3], v[3:6], v[6:]])
    return qpos, qvel


def from_mujoco_state(model: Model, qpos, qvel, dtype=None) -> State:
    """jaxvm State from MuJoCo's (qpos, qvel); inverse of :func:`to_mujoco_state`."""
    qpos, qvel = np.asarray(qpos, float), np.asarray(qvel, float)
    if model.base == "fixed":
        return State.make(model, q=qpos, v=qvel, dtype=dtype)
    if model.base != "SE3":
        raise ValueError(f"state conversion is defined for SE3 and fixed bases, not {model.base!r}")
    R = _quat_to_rot(qpos[3:7])
    v = np.concatenate([R.T @ qvel[:3], qvel[3:6], qvel[6:]])
    return State.make(model, R=R, p=qpos[:3], q=qpos[7:], v=v, dtype=dtype)


def velocity_transform(model: Model, state: State) -> np.ndarray:
    """T with ``v_jaxvm = T v_mujoco`` (so ``M_mujoco = T^T M T``)."""
    T = np.eye(model.nv)
    if model.base == "SE3":
        T[:3, :3] = np.asarray(state.R, float).T
    return T
