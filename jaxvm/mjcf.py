"""MJCF/URDF <-> Model through MuJoCo's own parser, and state conversion at the boundary.

``from_mjcf`` reads a model with ``mujoco.MjModel`` (so every MJCF default, include and URDF
feature that MuJoCo understands is honoured), then maps it:

* a free joint on the root body -> an SE3 base whose frame is the root body's own frame
  (``base=`` may select a subgroup of SE3 instead, e.g. ``"SO3"``);
* the joints that :func:`to_mjcf` writes for subgroup bases, on the root body, -> that base:
  a ball joint -> SO3; slides x, y, z -> T3; slides x, y -> T2; slides x, y + hinge z -> SE2
  (or ``base="SE2_nonholonomic"``); slides x, y, z + hinge z -> Schoenflies; slide z + hinge z ->
  C1 (cylindrical); the same with a joint equality ``base_z = p * base_yaw`` (``polycoef="0 p 0 0
  0"``) -> helical / pseudo-planar with pitch p (MuJoCo has no screw joint, so the coupling is a
  soft equality constraint there: exact in jaxvm, enforced to the solver's softness in
  MuJoCo); a single slide x
  or hinge z only with ``base="T1"`` / ``base="SO2"`` (otherwise it is an arm joint on a fixed
  base);
* no joint between the world and the robot -> a fixed base (the world frame);
* hinge -> revolute, slide -> prismatic; q follows MuJoCo's qpos one to one (a joint ``ref`` is
  folded into the body offset, since MuJoCo moves the body by ``qpos - ref``);
* ball inside the arm -> a ball joint about its ``pos`` (the anchor; MuJoCo's ball has no axis):
  its qpos quaternion (w, x, y, z) is ``State.ball_R``, its qvel (the child-frame angular
  velocity) is its 3 entries of v, unchanged;
* bodies without a joint are welded into their parent (their inertia is added to it, their
  sites are re-expressed in the parent's frame).

Unsupported elements raise ``ValueError`` naming the element: free joints inside the arm,
bodies with several joints, tendons and equality constraints (but the screw equality of a
helical or pseudo-planar base). Joint armature, damping,
stiffness and friction loss are ignored with a warning; joint limits, actuators and contacts are
ignored.

Velocity coordinates differ at the boundary: MuJoCo's free joint uses the world-frame linear and
body-frame angular velocity, slide joints on the root move along the (fixed) world axes, while
jaxvm uses the body-frame twist. :func:`to_mujoco_state` and :func:`from_mujoco_state` convert
explicitly, :func:`velocity_transform` gives ``T`` with ``v_jaxvm = T(Q) v_mujoco``, and
:func:`to_mujoco_dynamics` maps M and the bias forces to MuJoCo's coordinates::

    M_mj = T^T M T,        qfrc_bias_mj = T^T (C v + n + M Tdot v_mj),

where ``Tdot v_mj`` has the linear part ``-w x v_b`` (w, v_b the base's body angular and linear
velocity) on the translational base directions and zero elsewhere: ``d/dt R^T = -w^ R^T``.
The state conversions are for the MuJoCo model of :func:`to_mjcf` (root body at the world
origin when q = 0): for subgroup bases the base pose must lie in the subgroup itself.
"""

from __future__ import annotations

import os
import warnings

import mujoco
import numpy as np

from jaxvm.model import (
    BASE_GROUPS,
    MJ_MINVAL,
    PITCHED_GROUPS,
    BaseBody,
    Link,
    Model,
    Site,
    State,
    build_model,
    composite_inertia,
    float_dtype,
    inertia_parameters,
)

# Joint types as plain ints: a pybind enum on the left of ``==`` (as in ``x in (enum, ...)``) is
# never equal to a numpy integer such as ``mj.jnt_type[j]``, so compare ints only.
_FREE, _BALL, _SLIDE, _HINGE = (int(t) for t in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL,
                                                  mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE))


def _quat_to_rot(q):
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def _qpos_rotation(quat, where):
    """R of a qpos quaternion, normalised first as MuJoCo's ``mj_kinematics`` does."""
    quat = np.asarray(quat, float)
    norm = np.linalg.norm(quat)
    if not norm >= MJ_MINVAL:  # also NaN
        raise ValueError(f"from_mujoco_state: the {where} quaternion in qpos has no direction: {quat.tolist()}")
    return _quat_to_rot(quat / norm)


def _rot_to_quat(R):
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return q


def _load(source) -> mujoco.MjModel:
    if isinstance(source, mujoco.MjModel):
        return source
    text = str(source)
    if text.lstrip().startswith("<"):
        return mujoco.MjModel.from_xml_string(text)
    if not os.path.exists(text):
        raise FileNotFoundError(f"no MJCF/URDF file at {text!r}")
    return mujoco.MjModel.from_xml_path(text)


def _describe(source) -> str:
    """The source in an error message: its path, 'the XML string' or 'the MjModel'."""
    if isinstance(source, mujoco.MjModel):
        return "the MjModel"
    text = str(source)
    return "the XML string" if text.lstrip().startswith("<") else repr(text)


def _name(mj, objtype, i, prefix):
    name = mujoco.mj_id2name(mj, objtype, i)
    return name if name else f"{prefix}{i}"


# Root-joint signatures of the base groups, as to_mjcf writes them ("sx" = slide along x, "hz" =
# hinge about z through the body origin). T1 and SO2 look like one arm joint on a fixed base, so
# they are read as a base only when asked for with ``base=``.
_ROOT_PATTERNS = {
    ("free",): "SE3",
    ("ball",): "SO3",
    ("sx", "sy", "sz"): "T3",
    ("sx", "sy"): "T2",
    ("sx", "sy", "hz"): "SE2",
    ("sx", "sy", "sz", "hz"): "Schoenflies",
    ("sz", "hz"): "C1",
    ("sx",): "T1",
    ("hz",): "SO2",
}


def _joint_signature(mj, j):
    jtype = int(mj.jnt_type[j])
    if jtype == _FREE:
        return "free"
    if jtype == _BALL:
        return "ball" if np.allclose(mj.jnt_pos[j], 0, atol=1e-12) else None
    axis = mj.jnt_axis[j] / np.linalg.norm(mj.jnt_axis[j])
    label = next((c for c, e in zip("xyz", np.eye(3), strict=True) if np.allclose(axis, e, atol=1e-12)), None)
    if label is None or mj.qpos0[mj.jnt_qposadr[j]] != 0:
        return None
    if jtype == _SLIDE:
        return "s" + label
    return "hz" if label == "z" and np.allclose(mj.jnt_pos[j], 0, atol=1e-12) else None


# The screw groups: the root joints of their p = 0 group plus the equality base_z = p * base_yaw.
_SCREW_OF = {"C1": "helical", "Schoenflies": "pseudo_planar"}


def _screw_pitch(mj, joints):
    """(index of the equality, pitch p) if the model's one equality is a joint equality
    ``slide z = p * hinge z`` between two of the root's ``joints``; ``None`` otherwise."""
    if mj.neq != 1 or int(mj.eq_type[0]) != int(mujoco.mjtEq.mjEQ_JOINT):
        return None
    j1, j2 = int(mj.eq_obj1id[0]), int(mj.eq_obj2id[0])
    coef = np.asarray(mj.eq_data[0][:5], float)
    sig = {j: _joint_signature(mj, j) for j in joints}
    if sig.get(j1) != "sz" or sig.get(j2) != "hz" or coef[0] != 0 or np.any(coef[2:] != 0):
        return None
    return 0, float(coef[1])


def _root_group(mj, b, joints, base, body_name):
    """The base group of a world child whose joints make a vehicle, or None for an arm root."""
    sig = tuple(_joint_signature(mj, j) for j in joints)
    group = _ROOT_PATTERNS.get(sig)
    if group in _SCREW_OF and _screw_pitch(mj, joints) is not None:
        group = _SCREW_OF[group]
    if group is None:
        if any(int(mj.jnt_type[j]) in (_BALL, _FREE) for j in joints):
            raise ValueError(
                f"unsupported root joints {[_name(mj, mujoco.mjtObj.mjOBJ_JOINT, j, 'joint') for j in joints]} "
                f"on body {body_name[b]!r}: a vehicle needs one free joint, one ball joint at the body origin "
                "or the slide/hinge joints that to_mjcf writes")
        return None
    if group in ("T1", "SO2") and base != group:
        return None  # one hinge/slide on a world child: an arm joint on a fixed base
    if base is None or base == group:
        return group
    if group == "SE3" and base != "fixed":
        return base  # a subgroup of the free body's motion
    if group == "SE2" and base == "SE2_nonholonomic":
        return base
    raise ValueError(f"base={base!r} does not match the root joints of body {body_name[b]!r}, "
                     f"which make a {group} base")


def from_mjcf(source, base: str | None = None, dtype=None) -> Model:
    """Build a :class:`Model` from an MJCF/URDF path, an XML string or a ``mujoco.MjModel``.

    Args:
      source: a file path (MJCF or URDF; includes resolve relative to it), an XML string
        (starting with ``<``) or a compiled ``mujoco.MjModel`` (e.g. from ``mujoco.MjSpec``, the
        way to put a URDF robot on a free joint: MuJoCo's URDF import has none).
      base: the base group; ``None`` reads it from the root body's joints (see the module
        docstring). With a free joint any group but ``"fixed"`` may be asked for (the vehicle is
        then restricted to that subgroup); ``"T1"``/``"SO2"`` read a lone root slide/hinge as
        the base instead of an arm joint.
      dtype: parameter dtype, float32 or float64; ``None`` is JAX's default float (float64
        under ``jax_enable_x64``, float32 otherwise).

    Raises ``ValueError`` naming the element for what jaxvm cannot represent (tendons, equality
    constraints, free joints inside the arm, bodies with several joints, several moving
    root bodies), for a document without bodies or without any joint (nothing would move), for
    what :func:`jaxvm.build_model` rejects, and ``FileNotFoundError`` for a missing file.
    """
    dtype = float_dtype(dtype, "from_mjcf: dtype")
    mj = _load(source)
    if mj.ntendon:
        raise ValueError(f"unsupported element: tendon {_name(mj, mujoco.mjtObj.mjOBJ_TENDON, 0, 'tendon')!r}")
    if mj.nbody < 2:
        raise ValueError(f"{_describe(source)} has no bodies: MuJoCo compiled only the world body, "
                         "so there is no robot to model")
    if mj.njnt == 0:
        raise ValueError(f"{_describe(source)} has no joints: its bodies ({mj.nbody - 1}) are all welded to the "
                         "world, so nothing moves (add a free joint for a vehicle, hinge/slide joints for an arm)")
    body_name = [_name(mj, mujoco.mjtObj.mjOBJ_BODY, i, "body") for i in range(mj.nbody)]
    joints_of = [[] for _ in range(mj.nbody)]
    for j in range(mj.njnt):
        joints_of[mj.jnt_bodyid[j]].append(j)

    # The robot's root: the world child whose subtree has degrees of freedom. It is the vehicle
    # when its own joints form one of the base patterns (free, ball, the slides/hinge of to_mjcf).
    has_dof = np.zeros(mj.nbody, bool)
    for b in range(mj.nbody - 1, 0, -1):
        has_dof[b] |= bool(joints_of[b])
        has_dof[mj.body_parentid[b]] |= has_dof[b]
    roots = [b for b in range(1, mj.nbody) if mj.body_parentid[b] == 0 and has_dof[b]]
    vehicles = [(b, g) for b in roots if (g := _root_group(mj, b, joints_of[b], base, body_name)) is not None]
    pitch = 0.0
    if vehicles and vehicles[0][1] in PITCHED_GROUPS:
        pitch = _screw_pitch(mj, joints_of[vehicles[0][0]])[1]
    elif mj.neq:  # only the screw coupling of a helical / pseudo-planar base is understood
        raise ValueError(
            f"unsupported element: equality constraint {_name(mj, mujoco.mjtObj.mjOBJ_EQUALITY, 0, 'equality')!r}")
    if vehicles and len(roots) > 1:
        raise ValueError(f"unsupported: several moving root bodies {[body_name[b] for b in roots]}; "
                         "jaxvm models one vehicle per model")

    # Local rigid transform and inertia (mass, CoM, inertia about the CoM) of every MuJoCo body.
    R_loc = [_quat_to_rot(mj.body_quat[b]) for b in range(mj.nbody)]
    p_loc = [mj.body_pos[b].copy() for b in range(mj.nbody)]
    part = [(mj.body_mass[b], mj.body_ipos[b].copy(), _quat_to_rot(mj.body_iquat[b]) @ np.diag(mj.body_inertia[b])
             @ _quat_to_rot(mj.body_iquat[b]).T) for b in range(mj.nbody)]

    # owner[b] = (jaxvm body index, R, p of MuJoCo body b in that body's frame); -1 = world/base.
    owner = {}
    if vehicles:
        root, group = vehicles[0]
        owner[root] = (0, np.eye(3), np.zeros(3))
        base_parts = [part[root]]
        base_name = body_name[root]
        start = root
    else:
        if base not in (None, "fixed"):
            raise ValueError(f"base={base!r} needs a free joint (or the joints to_mjcf writes for that group) "
                             "on the root body; this model has none")
        group = "fixed"
        owner[0] = (0, np.eye(3), np.zeros(3))
        base_parts = None
        base_name = "world"
        start = 0

    links = []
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
            mass, com, Jc = part[b]
            welded = (mass, R @ com + p, R @ Jc @ R.T)  # body b's inertia in its owner's frame
            if own == 0:
                if base_parts is not None:  # (a body welded to a fixed base moves nothing)
                    base_parts.append(welded)
            else:
                links[own - 1]["parts"].append(welded)
            continue
        if len(joints) > 1:
            raise ValueError(f"unsupported: body {body_name[b]!r} has {len(joints)} joints; "
                             "jaxvm needs one joint per body")
        j = joints[0]
        jtype = int(mj.jnt_type[j])
        jname = _name(mj, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")
        if jtype == _FREE:
            raise ValueError(f"unsupported element: free joint {jname!r} in body {body_name[b]!r} "
                             "inside the arm (only hinge, slide and ball joints are supported there)")
        for attr, label in (("dof_armature", "armature"), ("dof_damping", "damping"),
                            ("jnt_stiffness", "stiffness"), ("dof_frictionloss", "frictionloss")):
            arr = getattr(mj, attr)
            idx = mj.jnt_dofadr[j] if attr.startswith("dof") else j
            if arr[idx] != 0:
                warnings.warn(f"joint {jname!r}: {label}={arr[idx]} is ignored by jaxvm", stacklevel=2)
        axis = mj.jnt_axis[j].copy()
        anchor = mj.jnt_pos[j].copy()
        if jtype not in (_HINGE, _SLIDE, _BALL):
            raise ValueError(f"unsupported joint type {jtype} of joint {jname!r}")
        joint = {_HINGE: "revolute", _SLIDE: "prismatic", _BALL: "ball"}[jtype]
        # a ball's qpos0 is the identity quaternion (MuJoCo's ball has no ref)
        ref = 0.0 if jtype == _BALL else mj.qpos0[mj.jnt_qposadr[j]]
        if ref != 0:  # MuJoCo moves the joint by qpos - ref: fold exp(-X ref) into the offset
            if joint == "revolute":
                a = axis / np.linalg.norm(axis)
                Rr = _quat_to_rot(np.concatenate([[np.cos(-ref / 2)], np.sin(-ref / 2) * a]))
                p = R @ (anchor - Rr @ anchor) + p
                R = R @ Rr
            else:
                p = p - R @ (axis / np.linalg.norm(axis)) * ref
        owner[b] = (len(links) + 1, np.eye(3), np.zeros(3))
        links.append(dict(name=body_name[b], parent=own, joint=joint, axis=axis, anchor=anchor,
                          R=R, p=p, parts=[part[b]], jname=jname))

    names = [base_name] + [lk["name"] for lk in links]
    link_objs = []
    for lk in links:
        mass, com, Jc = composite_inertia(lk["parts"])
        link_objs.append(Link(name=lk["name"], parent=names[lk["parent"]] if lk["parent"] else None,
                              joint=lk["joint"], axis=lk["axis"], anchor=lk["anchor"], pos=lk["p"],
                              rot=lk["R"], mass=mass, com=com, inertia=Jc))
    if base_parts is not None:
        mass, com, Jc = composite_inertia(base_parts)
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
    gravity = mj.opt.gravity.copy()
    if int(mj.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY):
        gravity[:] = 0.0
    if mj.opt.density or mj.opt.viscosity:
        warnings.warn("fluid forces (option density/viscosity) are ignored by jaxvm", stacklevel=2)
    return build_model(group, link_objs, base_body=base_body, sites=sites, gravity=gravity, dtype=dtype,
                       base_pitch=pitch)


def _fmt(x):
    return " ".join(f"{float(v):.17g}" for v in np.ravel(x))


def to_mjcf(model: Model, geoms: bool = True, name: str = "jaxvm") -> str:
    """An MJCF string of the same system for rendering and MuJoCo/MJX validation.

    The SE3 base becomes a free joint on the root body; a fixed base puts the arm on the world.
    Inertias are exact (``fullinertia``); capsule geoms between joint origins are for looks only
    (no contacts). Subgroup bases are exported with their equivalent MuJoCo joints (SO3: ball;
    T3/T2/T1: slides; SE2/SO2/Schoenflies: slides and a z hinge; C1: slide z and hinge z),
    whose velocity coordinates differ from jaxvm's body twist. MuJoCo has no helical joint: a
    helical or pseudo-planar base is written as the joints of C1 / Schoenflies plus the joint
    equality ``base_z = pitch * base_yaw``, which MuJoCo enforces as a soft constraint.
    """
    I = np.asarray(model.inertia, float)
    n = model.n
    children = {i: [] for i in range(n + 1)}
    for k, par in enumerate(model.parent):
        children[par + 1].append(k + 1)

    def inertial(i):
        mass, com, Jc = inertia_parameters(I[i])
        full = [Jc[0, 0], Jc[1, 1], Jc[2, 2], Jc[0, 1], Jc[0, 2], Jc[1, 2]]
        return f'<inertial pos="{_fmt(com)}" mass="{mass:.17g}" fullinertia="{_fmt(full)}"/>'

    def sites_xml(i, indent):
        return [f'{" " * indent}<site name="{model.site_names[s]}" pos="{_fmt(model.site_pos[s])}" '
                f'quat="{_fmt(_rot_to_quat(np.asarray(model.site_rot[s], float)))}" size="0.01"/>'
                for s, sb in enumerate(model.site_body) if sb == i]

    def body_xml(i, indent):
        k = i - 1
        pad = " " * indent
        R = np.asarray(model.offset_rot[k], float)
        pos = np.asarray(model.offset_pos[k], float)
        axis = np.asarray(model.joint_axis[k], float)
        anchor = np.asarray(model.joint_anchor[k], float)
        jt = {"revolute": "hinge", "prismatic": "slide", "ball": "ball"}[model.joint_types[k]]
        axis_attr = "" if jt == "ball" else f' axis="{_fmt(axis)}"'  # a ball has no axis
        out = [f'{pad}<body name="{model.body_names[i]}" pos="{_fmt(pos)}" quat="{_fmt(_rot_to_quat(R))}">',
               f'{pad}  <joint name="{model.body_names[i]}_joint" type="{jt}"{axis_attr} '
               f'pos="{_fmt(anchor)}"/>',
               f"{pad}  {inertial(i)}"]
        if geoms:
            for c in children[i]:
                cp = np.asarray(model.offset_pos[c - 1], float)
                if np.linalg.norm(cp) > 1e-6:
                    out.append(f'{pad}  <geom type="capsule" fromto="0 0 0 {_fmt(cp)}" size="0.02" '
                               'rgba="0.8 0.5 0.2 1"/>')
            out.append(f'{pad}  <geom type="sphere" size="0.03" rgba="0.3 0.3 0.8 1"/>')
        out += sites_xml(i, indent + 2)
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
        "C1": slides("z") + yaw,
        "helical": slides("z") + yaw,
        "pseudo_planar": slides("xyz") + yaw,
    }
    g = np.asarray(model.gravity, float)
    lines = [f'<mujoco model="{name}">', f'  <option gravity="{_fmt(g)}">', '    <flag contact="disable"/>',
             "  </option>", "  <worldbody>", '    <light pos="0 0 3" dir="0 0 -1"/>']
    if model.base == "fixed":
        lines += sites_xml(0, 4)
        for c in children[0]:
            lines += body_xml(c, 4)
    else:
        lines.append(f'    <body name="{model.body_names[0]}">')
        lines += ["      " + j for j in base_joints[model.base]]
        lines.append("      " + inertial(0))
        if geoms:
            mass, com, Jc = inertia_parameters(I[0])
            half = np.sqrt(np.maximum(np.linalg.eigvalsh(Jc), 1e-9) * 6 / mass).clip(0.05, 2.0) / 2
            lines.append(f'      <geom type="box" size="{_fmt(half)}" pos="{_fmt(com)}" rgba="0.9 0.8 0.1 1"/>')
        lines += sites_xml(0, 6)
        for c in children[0]:
            lines += body_xml(c, 6)
        lines.append("    </body>")
    lines.append("  </worldbody>")
    if model.base in PITCHED_GROUPS:  # the screw: z = p * yaw (MuJoCo has no helical joint)
        lines += ["  <equality>", f'    <joint name="base_screw" joint1="base_z" joint2="base_yaw" '
                  f'polycoef="0 {model.base_pitch:.17g} 0 0 0"/>', "  </equality>"]
    lines.append("</mujoco>")
    return "\n".join(lines)


# -- state conversion at the boundary ---------------------------------------------------------
def _rz(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _translations(model: Model) -> list[int]:
    """Translational base directions (indices into V~ = into the base columns of v)."""
    return [j for j, c in enumerate(BASE_GROUPS[model.base]) if c < 3]


def _translation_axes(model: Model) -> list[int]:
    """The world axes (0, 1, 2 = x, y, z) of :func:`_translations`, in the same order."""
    return [c for c in BASE_GROUPS[model.base] if c < 3]


def _check_base(model: Model, velocities: bool = False):
    if model.base == "SE2_nonholonomic":
        raise ValueError("state conversion is undefined for the 'SE2_nonholonomic' base: its MuJoCo "
                         "model (slides x, y + hinge z) has 3 velocities where jaxvm has 2")
    if velocities and model.base in PITCHED_GROUPS:
        raise ValueError(f"no square velocity transform for the {model.base!r} base: its MuJoCo model has a slide z "
                         "tied to the z hinge by an equality constraint, one velocity more than jaxvm; MuJoCo's "
                         "qvel is G v with G the identity but for the slide z row (pitch * yaw rate) and, for "
                         "pseudo_planar, Rz(yaw) on x, y")


def _screw_pose(model: Model, R, p):
    """(yaw, expected R, expected p) of a helical / pseudo-planar pose: the angle turned is
    p_z / pitch (not wrapped to (-pi, pi]: a screw that turned 2 pi has risen one pitch)."""
    pitch = model.base_pitch
    yaw = p[2] / pitch if pitch else np.arctan2(R[1, 0], R[0, 0])
    p_expected = np.array([p[0], p[1], pitch * yaw]) if model.base == "pseudo_planar" else np.array(
        [0.0, 0.0, pitch * yaw])
    return yaw, _rz(yaw), p_expected


def _check_in_subgroup(model: Model, R, p, R_expected, p_expected, tol=1e-6):
    if np.abs(R - R_expected).max() > tol or np.abs(p - p_expected).max() > tol:
        raise ValueError(f"the base pose is not in the {model.base} subgroup that to_mjcf's root joints reach "
                         f"from the identity (R={R.tolist()}, p={p.tolist()})")


def arm_qpos(model: Model, q, ball_R=None) -> np.ndarray:
    """The arm's part of MuJoCo's qpos: per joint in order, q_k (hinge, slide) or the unit
    quaternion (w, x, y, z) of the ball rotation (``ball_R``); ``q`` itself without ball joints."""
    q = np.asarray(q, float)
    if not model.nb:
        return q.copy()
    ball_R = np.asarray(ball_R, float)
    parts = [_rot_to_quat(ball_R[i]) if t == "ball" else q[i:i + 1]
             for t, i in zip(model.joint_types, model.q_index, strict=True)]
    return np.concatenate(parts) if parts else np.zeros(0)


def arm_from_qpos(model: Model, qpos_arm):
    """Inverse of :func:`arm_qpos`: ``(q, ball_R)`` (``ball_R`` None without ball joints); a ball
    quaternion that is not of unit length is normalised, as MuJoCo's kinematics do."""
    qpos_arm = np.asarray(qpos_arm, float)
    if not model.nb:
        return qpos_arm.copy(), None
    expected = model.nq + 4 * model.nb
    if qpos_arm.shape != (expected,):
        raise ValueError(f"from_mujoco_state: the arm's qpos must have nq + 4 nb = {expected} entries "
                         f"(a quaternion per ball joint), got shape {qpos_arm.shape}")
    q, balls, j = [], [], 0
    for k, t in enumerate(model.joint_types):
        if t == "ball":
            balls.append(_qpos_rotation(qpos_arm[j:j + 4], f"ball joint {model.body_names[k + 1]!r}'s"))
            j += 4
        else:
            q.append(qpos_arm[j])
            j += 1
    return np.asarray(q, float), np.stack(balls)


def to_mujoco_state(model: Model, state: State):
    """(qpos, qvel) of the :func:`to_mjcf` MuJoCo model (and of from_mjcf's source for SE3/fixed).

    Below, ``q`` stands for the arm's qpos (:func:`arm_qpos`: with ball joints their quaternions
    in joint order among the 1-DoF coordinates); the arm's qvel is v's joint part itself (a ball's
    is its child-frame angular velocity in both).

    SE3: ``qpos = [p, quat(R), q]``, ``qvel = [R v_b, w_b, qdot]``; SO3 (ball): ``[quat(R), q]``,
    ``[w_b, qdot]``; T3/T2/T1 (slides): position and world velocity; SE2/Schoenflies/SO2/C1
    (slides + z hinge): ``[x, y, (z,) yaw]`` and ``[R v_b, w_z]`` (C1: ``[z, yaw]``, ``[v_z,
    w_z]``); helical and pseudo-planar (slides + z hinge + the screw equality): ``[(x, y,) pitch *
    yaw, yaw]``, ``[(R v_b,) pitch * w_z, w_z]``, with yaw = ``p_z / pitch``. For a subgroup base
    the pose must lie in the subgroup itself (e.g. SE2: ``R = Rz(yaw)``, ``p_z = 0``; helical:
    ``p = (0, 0, pitch * yaw)``); ``ValueError`` otherwise.
    """
    _check_base(model)
    R, p = np.asarray(state.R, float), np.asarray(state.p, float)
    q, v = arm_qpos(model, state.q, state.ball_R), np.asarray(state.v, float)
    base = model.base
    m = model.m
    if base == "fixed":
        return q.copy(), v.copy()
    if base == "SE3":
        return np.concatenate([p, _rot_to_quat(R), q]), np.concatenate([R @ v[:3], v[3:6], v[6:]])
    if base == "SO3":
        _check_in_subgroup(model, R, p, R, np.zeros(3))
        return np.concatenate([_rot_to_quat(R), q]), v.copy()
    if base in PITCHED_GROUPS:
        yaw, R_expected, p_expected = _screw_pose(model, R, p)
        _check_in_subgroup(model, R, p, R_expected, p_expected)
        n_t = m - 1  # x, y of pseudo_planar
        qvel_t = R[:n_t, :n_t] @ v[:n_t]
        return (np.concatenate([p[:n_t], [p_expected[2], yaw], q]),
                np.concatenate([qvel_t, [model.base_pitch * v[n_t], v[n_t]], v[m:]]))
    trans, axes = _translations(model), _translation_axes(model)
    n_t = len(trans)
    yaw = np.arctan2(R[1, 0], R[0, 0]) if n_t < m else 0.0
    p_expected = np.zeros(3)
    p_expected[axes] = p[axes]
    _check_in_subgroup(model, R, p, _rz(yaw), p_expected)
    qpos = np.concatenate([p[axes], [yaw] if n_t < m else [], q])
    qvel = v.copy()
    qvel[:n_t] = R[np.ix_(axes, axes)] @ v[:n_t]
    return qpos, qvel


def from_mujoco_state(model: Model, qpos, qvel, dtype=None) -> State:
    """jaxvm State from MuJoCo's (qpos, qvel); inverse of :func:`to_mujoco_state`.

    A base quaternion that is not of unit length is normalised, as MuJoCo's kinematics do; one of
    zero length (or NaN) is a ``ValueError``.
    """
    _check_base(model)
    qpos, qvel = np.asarray(qpos, float), np.asarray(qvel, float)
    base = model.base
    m = model.m

    def make(R, p, arm, v):
        q, ball_R = arm_from_qpos(model, arm)
        return State.make(model, R=R, p=p, q=q, v=v, dtype=dtype, ball_R=ball_R)

    if base == "fixed":
        return make(None, None, qpos, qvel)
    if base == "SE3":
        R = _qpos_rotation(qpos[3:7], "free joint's")
        v = np.concatenate([R.T @ qvel[:3], qvel[3:6], qvel[6:]])
        return make(R, qpos[:3], qpos[7:], v)
    if base == "SO3":
        return make(_qpos_rotation(qpos[:4], "ball joint's"), np.zeros(3), qpos[4:], qvel)
    if base in PITCHED_GROUPS:  # qpos = [(x, y,) z, yaw, q]: z follows from the yaw
        n_t = m - 1
        yaw = qpos[n_t + 1]
        R = _rz(yaw)
        p = np.array([*qpos[:n_t], *np.zeros(2 - n_t), model.base_pitch * yaw])
        v = np.concatenate([R[:n_t, :n_t].T @ qvel[:n_t], [qvel[n_t + 1]], qvel[m + 1:]])
        return make(R, p, qpos[m + 1:], v)
    axes = _translation_axes(model)
    n_t = len(axes)
    R = _rz(qpos[n_t]) if n_t < m else np.eye(3)
    p = np.zeros(3)
    p[axes] = qpos[:n_t]
    v = qvel.copy()
    v[:n_t] = R[np.ix_(axes, axes)].T @ qvel[:n_t]
    return make(R, p, qpos[m:], v)


def velocity_transform(model: Model, state: State) -> np.ndarray:
    """T(Q) with ``v_jaxvm = T v_mujoco`` (so ``M_mujoco = T^T M T``), for :func:`to_mujoco_state`.

    ``T = blockdiag(R^T, I)`` on the translational base directions (all of R^T for SE3, its
    z-rotation block for SE2/Schoenflies, the identity for T3/T2/T1), the identity elsewhere.
    """
    _check_base(model, velocities=True)
    T = np.eye(model.nv)
    trans, axes = _translations(model), _translation_axes(model)
    if trans:
        R = np.asarray(state.R, float)
        T[np.ix_(trans, trans)] = R.T[np.ix_(axes, axes)]
    return T


def velocity_transform_rate(model: Model, state: State) -> np.ndarray:
    """``Tdot v_mujoco`` in jaxvm's velocity coordinates (``vdot_jaxvm = T vdot_mj + Tdot v_mj``).

    From ``d/dt R^T = -w^ R^T``: the translational base entries are those of ``-w x v_b`` (w and
    v_b the base's body angular and linear velocity), all other entries are zero.
    """
    from jaxvm.kinematics import base_twist

    _check_base(model, velocities=True)
    out = np.zeros(model.nv)
    trans = _translations(model)
    if trans:
        V = np.asarray(base_twist(model, state.v), float)
        out[trans] = -np.cross(V[3:], V[:3])[_translation_axes(model)]
    return out


def to_mujoco_dynamics(model: Model, state: State):
    """(M, qfrc_bias) in MuJoCo's coordinates for the MuJoCo model of :func:`to_mjcf`.

    ``M_mj = T^T M T`` and ``qfrc_bias_mj = T^T (C v + n + M Tdot v_mj)``: MuJoCo's equation
    ``M_mj qacc + qfrc_bias_mj = qfrc`` is jaxvm's ``M vdot + C v + n = tau`` with
    ``vdot = T qacc + Tdot v_mj`` and ``qfrc = T^T tau`` (power is invariant).
    """
    from jaxvm.dynamics import bias_forces, mass_matrix

    T = velocity_transform(model, state)
    M = np.asarray(mass_matrix(model, state.q, ball_R=state.ball_R), float)
    b = np.asarray(bias_forces(model, state), float)
    return T.T @ M @ T, T.T @ (b + M @ velocity_transform_rate(model, state))
