"""Model and State pytrees, the model builder and its validation (thesis section 2.3.1).

A :class:`Model` is a kinematic tree: a base whose pose lives on SE(3) or one of its subgroups
(Table 2.1), selected by the matrix H of eq. (2.4), and ``n`` arm bodies, each attached to its
parent by a 1-DoF revolute or prismatic joint with a constant twist ``X_k`` (eq. 2.64)::

    g_{parent, i}(q_i) = G_i exp(X_i^ q_i)

with ``G_i`` the fixed offset of body i's frame in its parent's frame at ``q_i = 0`` and ``X_i``
expressed in body i's own frame, or by a spherical (ball) joint, a rotation ``Q_i`` in SO(3)
about the joint's anchor r_i (a point of body i's frame)::

    g_{parent, i}(Q_i) = G_i (Q_i, r_i - Q_i r_i)

Index 0 of every per-body array is the base; arm body ``k`` (joint ``k``) is index ``k + 1``.
Static structure (group, parents, joint types, names) lives in the pytree's metadata, so it
never retraces; parameters are arrays.

Ball joints. Their configuration lives on SO(3), like the base's: it is not part of ``q`` but of
the optional state field ``State.ball_R``, the ``(nb, 3, 3)`` rotations ``Q_i`` in joint order
(``None`` for a model without ball joints, so that every existing model and state is unchanged).
A ball joint's velocity is its angular velocity in the CHILD frame, ``Q_i^T Qdot_i`` (MuJoCo's
ball ``qvel``, Pinocchio's spherical joint velocity), 3 entries of ``v``; its motion subspace is
the constant 6 x 3 ``S_i = [(r_i x e_1, e_1), (r_i x e_2, e_2), (r_i x e_3, e_3)]`` in body i's
frame, the three revolute twists through the anchor (eq. 2.64 with ``q -> exp(w^)``). The counts:

* ``n``: the arm joints (= arm bodies), per-body arrays have ``n + 1`` rows;
* ``nq``: the 1-DoF joints, the length of ``q`` (``q`` lists them in joint order);
* ``nb``: the ball joints, the length of ``ball_R``;
* ``nv = m + nq + 3 nb``: the velocity ``v = [V~, joint rates]``, the joint rates in joint order
  with 1 entry per 1-DoF joint and 3 per ball joint (MuJoCo's dof order for the same tree);
  :attr:`Model.dof_joint` maps each of its arm entries to its joint.

For a model without ball joints ``nq = n`` and ``nv = m + n``, as before.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import lie

# Selected twist components (v_x, v_y, v_z, w_x, w_y, w_z) for each base group: the columns of H
# (Tables 2.1-2.2 and their ten proper subgroups of SE(3), in normal form about the base z axis).
# For the groups of PITCHED_GROUPS the w_z column also moves along z: it is (0, 0, p, 0, 0, 1),
# the screw of pitch p (metres of travel per radian), see :func:`selection_matrix`.
BASE_GROUPS: dict[str, tuple[int, ...]] = {
    "SE3": (0, 1, 2, 3, 4, 5),
    "SO3": (3, 4, 5),
    "SE2": (0, 1, 5),
    "T3": (0, 1, 2),
    "Schoenflies": (0, 1, 2, 5),  # X(z): 3 translations + rotation about z
    "T2": (0, 1),
    "T1": (0,),
    "SO2": (5,),
    "fixed": (),
    "SE2_nonholonomic": (0, 5),  # wheeled base of section 2.6: [v_x, w_z]
    "C1": (2, 5),  # cylindrical C(z): translation along and rotation about z (Table 2.2's C(1))
    "helical": (5,),  # helical H(z, p): the screw exp(s (0, 0, p, 0, 0, 1)^), one DoF (Table 2.2's H)
    "pseudo_planar": (0, 1, 5),  # pseudo-planar Y(z, p): translations in the xy plane + the screw about z
}

PITCHED_GROUPS = ("helical", "pseudo_planar")
"""Base groups whose rotation about z is a screw with the pitch ``Model.base_pitch``: their H
column of w_z is (0, 0, p, 0, 0, 1). With p = 0 they are SO2 and SE2."""

JOINT_TYPES = ("revolute", "prismatic", "ball")
"""Arm joint types: the 1-DoF revolute and prismatic joints (a coordinate in ``q``) and the
spherical joint (a rotation in ``State.ball_R``, see the module docstring)."""


def selection_matrix(base: str, pitch: float = 0.0) -> np.ndarray:
    """H of eq. (2.4): ``V_0b^b = H V~``, a 6 x m matrix.

    Unit columns e_c for the components ``BASE_GROUPS[base]``; for the helical and pseudo-planar
    groups (:data:`PITCHED_GROUPS`) the w_z column is the screw ``(0, 0, pitch, 0, 0, 1)``, so
    that the base advances ``pitch`` metres along z per radian turned about z. ``pitch`` must be
    zero for the other groups; ``ValueError`` otherwise, or for an unknown group or a pitch that
    is not a finite number.
    """
    if base not in BASE_GROUPS:
        raise ValueError(f"unknown base group {base!r}; choose one of {sorted(BASE_GROUPS)}")
    try:
        pitch = float(pitch)
    except (TypeError, ValueError):
        raise ValueError(f"base_pitch must be a real number, got {pitch!r}") from None
    if not np.isfinite(pitch):
        raise ValueError(f"base_pitch must be finite, got {pitch}")
    if pitch != 0.0 and base not in PITCHED_GROUPS:
        raise ValueError(f"base_pitch is defined for the groups {PITCHED_GROUPS} only, got base_pitch={pitch} "
                         f"for base {base!r}")
    cols = BASE_GROUPS[base]
    H = np.zeros((6, len(cols)))
    H[cols, range(len(cols))] = 1.0
    if base in PITCHED_GROUPS:
        H[2, cols.index(5)] = pitch
    return H


def spatial_inertia(mass, com, inertia_com):
    """6x6 spatial inertia about the body frame's origin, in (v, w) order.

    ``[[m I, -m c^], [m c^, J_c - m c^ c^]]`` with c the centre of mass and J_c the full 3x3
    inertia tensor about the centre of mass, both in the body frame.
    """
    mass = jnp.asarray(mass)
    C = lie.hat(jnp.asarray(com))
    eye = jnp.eye(3, dtype=C.dtype)
    top = jnp.concatenate([mass[..., None, None] * eye, -mass[..., None, None] * C], -1)
    bot = jnp.concatenate([mass[..., None, None] * C, inertia_com - mass[..., None, None] * C @ C], -1)
    return jnp.concatenate([top, bot], -2)


def inertia_parameters(I6):
    """Inverse of :func:`spatial_inertia`: (mass, centre of mass, inertia about the centre of mass)."""
    I6 = np.asarray(I6, float)
    mass = I6[0, 0]
    mC = I6[3:, :3]
    com = np.array([mC[2, 1], mC[0, 2], mC[1, 0]]) / mass
    C = np.array([[0, -com[2], com[1]], [com[2], 0, -com[0]], [-com[1], com[0], 0]])
    J = I6[3:, 3:] + mass * C @ C
    return mass, com, 0.5 * (J + J.T)


def composite_inertia(parts):
    """(mass, centre of mass, inertia about the centre of mass) of rigid parts welded together.

    ``parts``: ``(mass, com, J_com)`` triples, all in one frame. Parallel-axis theorem about the
    composite centre of mass c: ``J = sum_i J_i + m_i (|d_i|^2 I - d_i d_i^T)``, ``d_i = c_i - c``.
    Unlike going through :func:`spatial_inertia` and :func:`inertia_parameters` (whose
    ``m c^ c^`` terms about the frame origin cancel), this keeps the principal moments of a small
    part far from the origin to float64 rounding of the result, so a part exactly on the
    triangle bound stays on it. One part is returned as given.
    """
    parts = [(float(m), np.asarray(c, float), np.asarray(J, float)) for m, c, J in parts]
    if len(parts) == 1:
        return parts[0]
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    J = sum(Jc + m * (np.dot(c - com, c - com) * np.eye(3) - np.outer(c - com, c - com)) for m, c, Jc in parts)
    return mass, com, 0.5 * (J + J.T)


@dataclasses.dataclass(frozen=True)
class Link:
    """Plain-Python description of one arm body and the joint that attaches it to its parent.

    Attributes:
      name: unique body name.
      parent: name of the parent body, or ``None`` for the base.
      joint: ``"revolute"``, ``"prismatic"`` or ``"ball"``.
      axis: joint axis in this body's frame (normalised by the builder); ignored for a ball joint
        (stored as zero: a ball has no axis).
      pos, rot: offset G_i of this body's frame in the parent frame at q = 0.
      anchor: a point on a revolute joint's axis, or a ball joint's centre of rotation, in this
        body's frame.
      mass, com, inertia: mass, centre of mass and full 3x3 inertia tensor about the centre of
        mass, in this body's frame.
    """

    name: str
    parent: str | None
    joint: str
    axis: Sequence[float]
    mass: float
    inertia: Sequence[Sequence[float]]
    pos: Sequence[float] = (0.0, 0.0, 0.0)
    rot: Sequence[Sequence[float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    anchor: Sequence[float] = (0.0, 0.0, 0.0)
    com: Sequence[float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class BaseBody:
    """The vehicle: name, mass, centre of mass and inertia tensor about the centre of mass."""

    name: str = "base"
    mass: float = 1.0
    inertia: Sequence[Sequence[float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    com: Sequence[float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Site:
    """A frame rigidly attached to a body (an end effector, a sensor)."""

    name: str
    body: str
    pos: Sequence[float] = (0.0, 0.0, 0.0)
    rot: Sequence[Sequence[float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Model:
    """Vehicle-manipulator model: static structure + array parameters (a pytree).

    Arrays (index 0 = base, k + 1 = arm body k):
      inertia:    (n+1, 6, 6) spatial inertia of each body about its frame origin.
      joint_twist:(n, 6) X_k in body k's frame (eq. 2.64): (p x a, a) revolute, (a, 0) prismatic,
        zero for a ball joint (whose three columns follow from its anchor,
        :func:`jaxvm.kinematics.dof_twists`).
      joint_axis: (n, 3) unit axis a_k (zero for a ball joint); joint_anchor: (n, 3) point on the
        axis, or a ball joint's centre.
      offset_rot, offset_pos: (n, 3, 3), (n, 3) the fixed offsets G_k.
      site_rot, site_pos: (s, 3, 3), (s, 3) site frames in their bodies.
      gravity: (3,) gravitational acceleration in the inertial frame.

    ``base_pitch`` (static): the screw pitch of a helical or pseudo-planar base (metres along z
    per radian about z), zero for every other group; it enters H (:func:`selection_matrix`).
    """

    inertia: jax.Array
    joint_twist: jax.Array
    joint_axis: jax.Array
    joint_anchor: jax.Array
    offset_rot: jax.Array
    offset_pos: jax.Array
    site_rot: jax.Array
    site_pos: jax.Array
    gravity: jax.Array
    base: str = dataclasses.field(metadata=dict(static=True))
    parent: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    joint_types: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    body_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    site_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    site_body: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    base_pitch: float = dataclasses.field(default=0.0, metadata=dict(static=True))

    # -- static sizes and structure ------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of arm joints (= arm bodies), ball joints included."""
        return len(self.parent)

    @property
    def nb(self) -> int:
        """Number of ball joints: the length of ``State.ball_R``."""
        return sum(t == "ball" for t in self.joint_types)

    @property
    def nq(self) -> int:
        """Number of 1-DoF (revolute, prismatic) joints: the length of ``q`` (``n`` without ball joints)."""
        return self.n - self.nb

    @property
    def m(self) -> int:
        """Dimension of the base velocity V~ (columns of H)."""
        return len(BASE_GROUPS[self.base])

    @property
    def nv(self) -> int:
        """Dimension of v: ``m + nq + 3 nb`` (``m + n`` without ball joints)."""
        return self.m + self.nq + 3 * self.nb

    @property
    def joint_dofs(self) -> tuple[int, ...]:
        """Velocity entries of each arm joint: 1 (revolute, prismatic) or 3 (ball)."""
        return tuple(3 if t == "ball" else 1 for t in self.joint_types)

    @property
    def dof_joint(self) -> tuple[int, ...]:
        """The joint of each arm entry of v (``v[m + j]`` belongs to joint ``dof_joint[j]``)."""
        return tuple(k for k, d in enumerate(self.joint_dofs) for _ in range(d))

    @property
    def q_index(self) -> tuple[int, ...]:
        """Per joint, its index in ``q`` (1-DoF joints) or in ``State.ball_R`` (ball joints)."""
        count = {"ball": 0, "dof1": 0}
        out = []
        for t in self.joint_types:
            key = "ball" if t == "ball" else "dof1"
            out.append(count[key])
            count[key] += 1
        return tuple(out)

    @property
    def ball_joints(self) -> tuple[int, ...]:
        """The joint indices of the ball joints, in ``State.ball_R`` order."""
        return tuple(k for k, t in enumerate(self.joint_types) if t == "ball")

    @property
    def H(self) -> np.ndarray:
        """H of eq. (2.4) (:func:`selection_matrix` of the base group and its pitch)."""
        return selection_matrix(self.base, self.base_pitch)

    @property
    def is_revolute(self) -> np.ndarray:
        return np.array([t == "revolute" for t in self.joint_types], bool)

    @property
    def body_parent(self) -> tuple[int, ...]:
        """Parent body index for bodies 1..n (0 is the base)."""
        return tuple(p + 1 for p in self.parent)

    @property
    def support(self) -> np.ndarray:
        """(n+1, n) bool: ``support[i, k]`` iff joint k lies on the path from the base to body i."""
        S = np.zeros((self.n + 1, self.n), bool)
        for k in range(self.n):
            S[k + 1] = S[self.parent[k] + 1]
            S[k + 1, k] = True
        return S

    def body_id(self, name: str) -> int:
        if name not in self.body_names:
            raise KeyError(f"no body named {name!r}; bodies are {list(self.body_names)}")
        return self.body_names.index(name)

    def site_id(self, name: str) -> int:
        if name not in self.site_names:
            raise KeyError(f"no site named {name!r}; sites are {list(self.site_names)}")
        return self.site_names.index(name)

    @property
    def body_mass(self) -> jax.Array:
        return self.inertia[:, 0, 0]

    def astype(self, dtype) -> Model:
        """The same model with every floating-point parameter cast to ``dtype`` (float32 or float64)."""
        dtype = float_dtype(dtype, "Model.astype: dtype")
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), self)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Configuration and velocity of a vehicle-manipulator system.

    Attributes:
      R, p: base pose g_0b in SE(3) (rotation matrix and position in the inertial frame).
      q: (n,) joint positions.
      v: (m + n,) velocity ``[V~_0b^b, qdot]``: the body-frame base twist selected by H (eq. 2.4)
        followed by the joint rates.
      t: time (a scalar) or None. ``jaxvm.step`` advances it by dt when it is set; a system with
        a prescribed base motion (``System.make(..., base_motion=...)``) needs it.
      ball_R: (nb, 3, 3) the rotations Q_i of the model's ball joints (joint order), or None for a
        model without ball joints. Their rates are the child-frame angular velocities in v (see
        the module docstring); ``q`` and ``v`` hold the 1-DoF joints and all joint rates.
    """

    R: jax.Array
    p: jax.Array
    q: jax.Array
    v: jax.Array
    t: jax.Array | None = None
    ball_R: jax.Array | None = None

    @property
    def g0b(self) -> jax.Array:
        """Base pose as a 4x4 homogeneous matrix (eq. 2.1)."""
        top = jnp.concatenate([self.R, self.p[..., None]], -1)
        bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], self.R.dtype),
                                  self.R.shape[:-2] + (1, 4))
        return jnp.concatenate([top, bottom], -2)

    @staticmethod
    def make(model: Model, R=None, p=None, q=None, v=None, dtype=None, ball_R=None) -> State:
        """A state with defaults: identity pose, zero joints, zero velocity, identity ball joints
        (``ball_R`` stays None for a model without ball joints); checked by :func:`check_state`.

        ``dtype`` defaults to the model's parameter dtype. A concrete ``R`` (and every ``ball_R``)
        must be a rotation (``R^T R = I``, ``det R = +1``): a scaled or reflected ``R`` would scale
        gravity and every base quantity (eq. 2.1). Leading batch axes are allowed.
        """
        dtype = model.inertia.dtype if dtype is None else float_dtype(dtype, "State.make: dtype")
        R = jnp.eye(3, dtype=dtype) if R is None else jnp.asarray(R, dtype)
        p = jnp.zeros(3, dtype) if p is None else jnp.asarray(p, dtype)
        q = jnp.zeros(model.nq, dtype) if q is None else jnp.asarray(q, dtype)
        v = jnp.zeros(model.nv, dtype) if v is None else jnp.asarray(v, dtype)
        if ball_R is None and model.nb:
            ball_R = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (model.nb, 3, 3))
        elif ball_R is not None:
            ball_R = jnp.asarray(ball_R, dtype)
        return check_state(model, State(R=R, p=p, q=q, v=v, ball_R=ball_R))

    def check(self, model: Model, atol: float | None = None) -> State:
        """``check_state(model, self, atol)``: this state, or ``ValueError`` naming what is wrong."""
        return check_state(model, self, atol)


ROTATION_ATOL = {np.dtype(np.float64): 1e-6, np.dtype(np.float32): 1e-4}
"""Default bound on ``max |R^T R - I|`` for a state's base rotation, by dtype: 1e-6 in float64
(as for a link's offset rotation), 1e-4 in float32 (about a thousand float32 ulps: room for the
rounding of products of rotations, far below a scaled or sheared R such as 2 I)."""


def check_state(model: Model, state: State, atol: float | None = None) -> State:
    """Check a user-supplied :class:`State` against ``model``; return it unchanged.

    Shapes (leading batch axes allowed): ``R`` (..., 3, 3), ``p`` (..., 3), ``q`` (..., nq),
    ``v`` (..., nv), ``ball_R`` (..., nb, 3, 3) for a model with ball joints (None otherwise),
    all floating point. For concrete arrays also: every entry finite, and each ``R`` and every
    ball rotation (the error names ``State.ball_R`` and the joint) a rotation,
    ``max |R^T R - I| <= atol`` (default :data:`ROTATION_ATOL` of R's dtype) and
    ``det R > 0`` (no reflection). Under ``jit``/``vmap`` tracing only the shapes and
    dtypes are checked: the values do not exist at trace time, and checking them on the device
    (``checkify`` or a host callback) would cost a device-host round trip in every compiled step;
    check a state once where it enters (reset, user input), outside the compiled loop.
    Raises ``ValueError`` naming the field, the expected and the actual value.
    """
    expected = {"R": (3, 3), "p": (3,), "q": (model.nq,), "v": (model.nv,)}
    shapes = {name: tuple(jnp.shape(getattr(state, name))) for name in expected}

    def fits(name):
        k = len(expected[name])
        return len(shapes[name]) >= k and shapes[name][len(shapes[name]) - k:] == expected[name]

    if not (fits("R") and fits("p")):
        raise ValueError(f"State: R must be 3x3 and p a 3-vector, got {shapes['R']} and {shapes['p']}")
    balls = f" (one per 1-DoF joint; the {model.nb} ball joints are in ball_R)" if model.nb else ""
    if not fits("q"):
        raise ValueError(f"State: q must have {model.nq} entries, got shape {shapes['q']}{balls}")
    if not fits("v"):
        size = "m + nq + 3 nb" if model.nb else "m + n"
        raise ValueError(f"State: v must have {size} = {model.nv} entries, got shape {shapes['v']}")
    check_ball_shape(model, state.ball_R, "State")
    if model.nb:
        expected["ball_R"] = (model.nb, 3, 3)
    for name in expected:
        x = getattr(state, name)
        if not jnp.issubdtype(jnp.result_type(x), jnp.floating):
            raise ValueError(f"State.{name} must be floating point, got dtype {jnp.result_type(x)}")
    if any(isinstance(getattr(state, name), jax.core.Tracer) for name in expected):
        return state  # values unknown at trace time (see the docstring)
    for name in expected:
        x = np.asarray(getattr(state, name))
        if not np.all(np.isfinite(x)):
            raise ValueError(f"State.{name} contains NaN or inf")
    check_rotation(state.R, atol)
    check_ball_rotations(model, state.ball_R, atol)
    return state


def check_ball_shape(model: Model, ball_R, where: str) -> None:
    """Raise ``ValueError`` naming ``ball_R`` unless it fits the model: (..., nb, 3, 3) for a
    model with ball joints, None (or an empty (0, 3, 3) array) for one without."""
    if model.nb == 0:
        if ball_R is not None and np.size(ball_R):
            raise ValueError(f"{where}: ball_R must be None for a model without ball joints, got shape "
                             f"{tuple(jnp.shape(ball_R))}")
        return
    names = [model.body_names[k + 1] for k in model.ball_joints]
    if ball_R is None:
        raise ValueError(f"{where}: ball_R is None, but the model has {model.nb} ball joint(s) (bodies {names}): "
                         f"pass their rotations, shape ({model.nb}, 3, 3)")
    shape = tuple(jnp.shape(ball_R))
    if len(shape) < 3 or shape[-3:] != (model.nb, 3, 3):
        raise ValueError(f"{where}: ball_R must have shape (..., {model.nb}, 3, 3) for the ball joints of bodies "
                         f"{names}, got {shape}")


def check_ball_rotations(model: Model, ball_R, atol: float | None = None, what: str = "State.ball_R") -> None:
    """:func:`check_rotation` of each concrete ball rotation, the error naming ``what``, the index
    and the joint's body."""
    if model.nb == 0 or ball_R is None or isinstance(ball_R, jax.core.Tracer):
        return
    for b, k in enumerate(model.ball_joints):
        check_rotation(np.asarray(ball_R)[..., b, :, :], atol,
                       what=f"{what}[{b}] (ball joint of body {model.body_names[k + 1]!r})")


def check_rotation(R, atol: float | None = None, what: str = "State.R") -> None:
    """Raise ``ValueError`` naming ``what`` unless every concrete R (..., 3, 3) is a rotation:
    ``max |R^T R - I| <= atol`` (default :data:`ROTATION_ATOL` of R's dtype) and ``det R > 0``.
    Traced values (under ``jit``/``vmap``) and NaN entries pass: the first are unknown, the second
    are reported where finiteness is checked."""
    if isinstance(R, jax.core.Tracer):
        return
    tol = ROTATION_ATOL.get(np.dtype(jnp.result_type(R)), 1e-4) if atol is None else atol
    R = np.asarray(R, np.float64)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(R)
    if np.any(err > tol) or np.any(det <= 0):
        i = np.unravel_index(np.argmax(np.where(det <= 0, np.inf, np.nan_to_num(err, nan=-1.0))), err.shape)
        at = f" at batch index {tuple(int(k) for k in i)}" if err.ndim else ""
        raise ValueError(f"{what}{at} is not a rotation matrix: max |R^T R - I| = {float(err[i]):.3g} "
                         f"(allowed {tol:g}), det R = {float(det[i]):.6g} (must be +1); R = {R[i].tolist()}")


# -- validation --------------------------------------------------------------------------------
def _as_array(value, shape, what, body):
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"body {body!r}: {what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"body {body!r}: {what} contains NaN or inf: {arr.tolist()}")
    return arr


MJ_MINVAL = 1e-15
"""MuJoCo's ``mjMINVAL``: its compiler rejects a moving body whose mass is below it ("mass and
inertia of moving bodies must be larger than mjMINVAL")."""

MJ_EPS = 1e-14
"""MuJoCo's ``mjEPS``: its compiler rejects a ``fullinertia`` whose smallest eigenvalue is below it
("inertia must have positive eigenvalues"). jaxvm's inertias are full tensors, and
:func:`jaxvm.to_mjcf` writes them as ``fullinertia``, so this is the bound on a principal moment."""

TRIANGLE_RTOL = 1e-12
"""Rounding allowance of the triangle inequality ``A + B >= C`` of the principal moments, relative
to ``A + B + C``. MuJoCo compares its principal moments exactly; principal moments computed from a
rotated or composite (welded) tensor carry a rounding error of a few ulps of the trace, so a body
exactly on the bound (a thin disk, a rod, a point mass) would otherwise be accepted or rejected
by the last bit."""

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def float_dtype(dtype=None, what: str = "dtype") -> np.dtype:
    """The parameter dtype: ``None`` is JAX's default float (float64 under ``jax_enable_x64``,
    float32 otherwise); float32 and float64 are kept (float64 becomes float32 when x64 is off,
    as everywhere in JAX). Anything else (an integer, bool, complex, half-precision or unknown
    dtype) raises ``ValueError``: integer inertias truncate and the dynamics come out NaN."""
    if dtype is None:
        return np.dtype(jax.dtypes.canonicalize_dtype(jnp.float64))
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"{what} must be float32 or float64, got {dtype!r}") from None
    if dt not in FLOAT_DTYPES:
        raise ValueError(f"{what} must be float32 or float64, got {dt}")
    return np.dtype(jax.dtypes.canonicalize_dtype(dt))


def _check_rotation(rot, what, body):
    """``rot`` as a 3x3 float array; ``ValueError`` unless it is a rotation (orthonormal, det +1)."""
    R = _as_array(rot, (3, 3), what, body)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise ValueError(f"body {body!r}: {what} is not a rotation matrix (R^T R = I, det R = +1), "
                         f"got {R.tolist()} with det {np.linalg.det(R):.6g}")
    return R


def _check_inertia(mass, inertia, body):
    """Mass and inertia about the CoM as MuJoCo's compiler checks a moving body with a full inertia
    (user_objects.cc): mass >= ``MJ_MINVAL``, principal moments >= ``MJ_EPS`` and ``A + B >= C``."""
    try:
        mass = float(mass)
    except (TypeError, ValueError):
        raise ValueError(f"body {body!r}: mass must be a real number, got {mass!r}") from None
    if not np.isfinite(mass):
        raise ValueError(f"body {body!r}: mass is not finite ({mass})")
    if mass < MJ_MINVAL:
        raise ValueError(f"body {body!r}: mass must be positive (>= {MJ_MINVAL:g}, MuJoCo's mjMINVAL), got {mass}")
    J = _as_array(inertia, (3, 3), "inertia tensor", body)
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-7 * max(1e-12, np.abs(J).max())):
        raise ValueError(f"body {body!r}: inertia tensor is not symmetric: {J.tolist()}")
    J = 0.5 * (J + J.T)
    moments = np.diag(J).copy() if np.count_nonzero(J - np.diag(np.diag(J))) == 0 else np.linalg.eigvalsh(J)
    A, B, C = np.sort(moments)
    if A < MJ_EPS:
        raise ValueError(f"body {body!r}: inertia tensor is not positive definite (principal moments "
                         f"{[float(x) for x in (A, B, C)]}; each must be >= {MJ_EPS:g}, MuJoCo's mjEPS for a "
                         "full inertia)")
    if A + B < C - TRIANGLE_RTOL * (A + B + C):
        raise ValueError(f"body {body!r}: inertia tensor violates the triangle inequality A + B >= C of its "
                         f"principal moments (A, B, C) = {(float(A), float(B), float(C))}: no rigid body has "
                         "it, and MuJoCo rejects it")
    return J


def build_model(
    base: str,
    links: Sequence[Link],
    base_body: BaseBody | None = None,
    sites: Sequence[Site] = (),
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    dtype=None,
    base_pitch: float = 0.0,
) -> Model:
    """Build and validate a :class:`Model`.

    ``base_pitch``: the screw pitch p of a ``"helical"`` or ``"pseudo_planar"`` base, metres of
    travel along the base z axis per radian about it (H's w_z column (0, 0, p, 0, 0, 1),
    :func:`selection_matrix`); it must be zero for the other groups.

    ``dtype``: the parameter dtype, float32 or float64; ``None`` is JAX's default float (float64
    under ``jax_enable_x64``, float32 otherwise; see :func:`float_dtype`).

    Raises ``ValueError`` naming the offending body (or site) for what MuJoCo's compiler rejects
    (a mass below ``MJ_MINVAL`` = 1e-15, a principal moment of inertia below ``MJ_EPS`` = 1e-14,
    principal moments that violate the triangle inequality ``A + B >= C`` beyond
    ``TRIANGLE_RTOL``) and besides for a non-float ``dtype``, an asymmetric inertia tensor, a
    zero-length joint axis, NaN/inf, mismatched shapes, a link or site rotation that is not a
    rotation matrix (scaled, sheared or a reflection), duplicate body or site names, an unknown
    joint type (``JOINT_TYPES``: revolute, prismatic, ball; a ball joint's ``axis`` is ignored)
    or base group, and a parent that is not an earlier body (the tree must be listed
    parents first; a parent that is the body itself or a later body would make a cycle).
    """
    dtype = float_dtype(dtype, "build_model: dtype")
    selection_matrix(base, base_pitch)  # validates the group name and the pitch
    base_body = base_body or BaseBody()
    names = [base_body.name]
    inertias = []
    if base == "fixed":
        inertias.append(np.zeros((6, 6)))
    else:
        J = _check_inertia(base_body.mass, base_body.inertia, base_body.name)
        com = _as_array(base_body.com, (3,), "centre of mass", base_body.name)
        inertias.append(np.asarray(spatial_inertia(base_body.mass, com, J), float))
    parents, types, twists, axes, anchors, offR, offp = [], [], [], [], [], [], []
    for _k, link in enumerate(links):
        body = link.name
        if body in names:
            raise ValueError(f"body {body!r}: duplicate body name")
        if link.parent is None or link.parent == base_body.name:
            parent = -1
        elif link.parent == body:
            raise ValueError(f"body {body!r}: parent is the body itself, not a tree")
        elif link.parent in names:
            parent = names.index(link.parent) - 1
        else:
            raise ValueError(
                f"body {body!r}: parent {link.parent!r} is not an earlier body "
                f"(list parents before children; known: {names})")
        if link.joint not in JOINT_TYPES:
            raise ValueError(f"body {body!r}: joint type must be one of {JOINT_TYPES}, got {link.joint!r}")
        if link.joint == "ball":  # a ball has no axis: its three columns follow from the anchor
            axis = np.zeros(3)
        else:
            axis = _as_array(link.axis, (3,), "joint axis", body)
            norm = np.linalg.norm(axis)
            if norm < 1e-12:
                raise ValueError(f"body {body!r}: joint axis has zero length")
            axis = axis / norm
        anchor = _as_array(link.anchor, (3,), "joint anchor", body)
        pos = _as_array(link.pos, (3,), "offset position", body)
        rot = _check_rotation(link.rot, "offset rotation", body)
        J = _check_inertia(link.mass, link.inertia, body)
        com = _as_array(link.com, (3,), "centre of mass", body)
        if link.joint == "revolute":
            twist = np.concatenate([np.cross(anchor, axis), axis])
        elif link.joint == "ball":
            twist = np.zeros(6)
        else:
            twist = np.concatenate([axis, np.zeros(3)])
        names.append(body)
        parents.append(parent)
        types.append(link.joint)
        twists.append(twist)
        axes.append(axis)
        anchors.append(anchor)
        offR.append(rot)
        offp.append(pos)
        inertias.append(np.asarray(spatial_inertia(link.mass, com, J), float))

    s_names, s_body, s_rot, s_pos = [], [], [], []
    for site in sites:
        if site.body not in names:
            raise ValueError(f"site {site.name!r}: unknown body {site.body!r}")
        if site.name in s_names:
            raise ValueError(f"site {site.name!r}: duplicate site name (on bodies "
                             f"{names[s_body[s_names.index(site.name)]]!r} and {site.body!r})")
        s_names.append(site.name)
        s_body.append(names.index(site.body))
        s_rot.append(_check_rotation(site.rot, f"site {site.name!r} rotation", site.body))
        s_pos.append(_as_array(site.pos, (3,), f"site {site.name!r} position", site.body))
    g = _as_array(gravity, (3,), "gravity", "<model>")
    n = len(links)

    def arr(x, shape):
        return jnp.asarray(np.asarray(x, float).reshape(shape), dtype)

    return Model(
        inertia=arr(inertias, (n + 1, 6, 6)),
        joint_twist=arr(twists, (n, 6)),
        joint_axis=arr(axes, (n, 3)),
        joint_anchor=arr(anchors, (n, 3)),
        offset_rot=arr(offR, (n, 3, 3)),
        offset_pos=arr(offp, (n, 3)),
        site_rot=arr(s_rot, (len(sites), 3, 3)),
        site_pos=arr(s_pos, (len(sites), 3)),
        gravity=arr(g, (3,)),
        base=base,
        parent=tuple(parents),
        joint_types=tuple(types),
        body_names=tuple(names),
        site_names=tuple(s_names),
        site_body=tuple(s_body),
        base_pitch=float(base_pitch),
    )
