"""Marine hydrodynamics for underwater vehicle-manipulator systems (thesis section 2.4, eqs. 2.39-2.58).

The equations of motion of the whole system (vehicle = body 0, arm links = bodies 1..n) are, body
by body in its own frame about its frame origin (Fossen's form, applied to every body)::

    I_i a_i - ad_{V_i}^T I_i V_i + A_i a_ri - ad_{V_ri}^T A_i V_ri = w_i      (+ joint reactions)

with ``V_i`` the body twist, ``V_ri = V_i - (R_0i^T v_c, 0)`` its twist relative to a uniform
ocean current ``v_c`` given in the inertial frame (eq. 2.43; the seed prints ``nu - R_0b nu_c``,
the rotation must be transposed to bring the inertial current into the body frame),
``a_ri = d/dt V_ri`` and ``A_i`` the body's symmetric 6x6 added mass. ``w_i`` collects weight at
the centre of gravity, buoyancy at the centre of buoyancy, linear + quadratic damping on the
relative twist and MuJoCo's optional inertia-box fluid model. Projected on the generalised
velocities this is eq. (2.58)::

    (M_RB + M_A)(q) vdot + C(Q, v) v + D v + n(Q) = tau,    tau = [H^T B u ; tau_q]   (eqs. 2.44, 2.55)

Implementation: the added mass is added to each body's spatial inertia (``M = sum P_i^T (I_i +
A_i) P_i``, section 2.4.3) and the rigid-body algorithms of :mod:`jaxvm.dynamics` run on that
augmented model, with gravity switched off (gravity acts on the rigid mass only and enters as a
per-body weight wrench). With zero current their ``-ad_V^T (I + A) V`` bias is exactly
``C_RB + C_A`` (eq. 2.57 with M = M_RB + M_A); with a current the difference to the textbook
terms, ``A Vdot_c + ad_{V_r}^T A V_r - ad_V^T A V`` with ``Vdot_c = d/dt (R_0i^T v_c, 0)``, is
passed as an external wrench. Nothing here relies on the rigid-body structure of an inertia
(mass, centre of mass, 3x3 tensor): :mod:`jaxvm.dynamics` reads the full 6x6 matrices on both of
its implementations (dense and unrolled, see :mod:`jaxvm.linalg`), so added mass works on either.
The wrenches are written once on an implementation's leaf operations and computed inside the
dynamics algorithms through their body-wrench hook (the :mod:`jaxvm.dynamics` module docstring),
reusing their body twists and carrying gravity and the current down the tree as body-frame
vectors; on the unrolled implementation they stay scalar code, so XLA keeps the fused GPU kernels
whole.

Conventions: twists (v, w), wrenches (force, torque) in each body's frame about its origin;
``Hydro`` holds per-body arrays indexed like ``Model.inertia`` (0 = vehicle).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import checks, dynamics, kinematics, lie
from jaxvm import linalg as la
from jaxvm.model import Model, State, inertia_parameters


# -- parameters -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BodyHydro:
    """Plain-Python hydrodynamic description of one body, in the body's frame.

    Attributes:
      added_mass: M_A about the body's frame origin: a 6-vector (diagonal, e.g. ``-X_udot, ...``)
        or a symmetric positive semi-definite 6x6 matrix (Fossen's sign: positive).
      volume: displaced volume (m^3); buoyancy ``rho * volume * |g|`` acts at ``cob``.
      cob: centre of buoyancy.
      drag_linear, drag_quadratic: D_l and D_q (6-vectors = diagonals, or 6x6), positive: the
        damping wrench at ``drag_center`` is ``-(D_l V_d + D_q (|V_d| * V_d))`` with V_d the
        relative twist at that point.
      drag_center: point of the body where the damping acts (body frame origin by default).
      munk_removed: 0/1 flags for the body axes x, y, z about which the Munk moment is removed
        (default none). The added-mass Coriolis wrench ``C_A(V_r) V_r = (w x a, v_r x a + w x b)``,
        ``(a, b) = M_A V_r``, keeps every term (Kirchhoff, eq. 2.57); a flagged axis k loses the
        Munk moment ``(v_r x a)_k`` and, so that ``C_A`` stays skew-symmetric (no energy is
        made), the force partner ``w_P x a`` with ``w_P = P w``, ``P = diag(flags)``. This is the
        8-entry zeroing of MSS ``remus100.m`` for flags (0, 1, 1), used on hulls without the fins
        and body lift that oppose the Munk moment in reality.
    """

    added_mass: Sequence | None = None
    volume: float = 0.0
    cob: Sequence[float] = (0.0, 0.0, 0.0)
    drag_linear: Sequence | None = None
    drag_quadratic: Sequence | None = None
    drag_center: Sequence[float] = (0.0, 0.0, 0.0)
    munk_removed: Sequence[float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Thrusters:
    """Thruster configuration matrix B (6 x k, eq. 2.44) and per-thruster force limits."""

    matrix: Sequence
    lower: Sequence[float]
    upper: Sequence[float]

    @staticmethod
    def from_geometry(positions, directions, lower, upper) -> Thrusters:
        """B from thruster positions and unit thrust directions in the vehicle frame:
        column j is ``(e_j, r_j x e_j)``."""
        r = np.asarray(positions, float)
        e = np.asarray(directions, float)
        e = e / np.linalg.norm(e, axis=-1, keepdims=True)
        k = len(r)
        return Thrusters(np.vstack([e.T, np.cross(r, e).T]), np.broadcast_to(lower, (k,)),
                         np.broadcast_to(upper, (k,)))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Hydro:
    """Hydrodynamic parameters of a system (a pytree; build it with :func:`build`).

    Per body (index as in ``Model.inertia``): ``added_mass`` (nb, 6, 6), ``volume`` (nb,),
    ``cob`` (nb, 3), ``drag_linear``/``drag_quadratic`` (nb, 6, 6), ``drag_center`` (nb, 3),
    ``munk_removed`` (nb, 3) or ``None`` for none (see :class:`BodyHydro`);
    MuJoCo's inertia box (``box`` full side lengths, ``box_rot`` principal axes in the body
    frame, ``box_com``); fluid ``density`` and dynamic ``viscosity``; thrusters
    ``thruster_matrix`` (6, k) with ``thruster_lower``/``thruster_upper``; ``joint_limit`` (n,)
    symmetric joint-torque limits; ``inertia_box`` (static) switches the box model on.
    """

    added_mass: jax.Array
    volume: jax.Array
    cob: jax.Array
    drag_linear: jax.Array
    drag_quadratic: jax.Array
    drag_center: jax.Array
    box: jax.Array
    box_rot: jax.Array
    box_com: jax.Array
    density: jax.Array
    viscosity: jax.Array
    thruster_matrix: jax.Array
    thruster_lower: jax.Array
    thruster_upper: jax.Array
    joint_limit: jax.Array
    inertia_box: bool = dataclasses.field(default=False, metadata=dict(static=True))
    munk_removed: jax.Array | None = None


def _matrix6(value, what, body, psd):
    if value is None:
        return np.zeros((6, 6))
    arr = np.asarray(value, float)
    if arr.shape == (6,):
        arr = np.diag(arr)
    if arr.shape != (6, 6):
        raise ValueError(f"body {body!r}: {what} must be a 6-vector or 6x6, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"body {body!r}: {what} contains NaN or inf")
    if psd:
        scale = max(1.0, np.abs(arr).max())
        if not np.allclose(arr, arr.T, rtol=0, atol=1e-6 * scale):
            raise ValueError(f"body {body!r}: {what} is not symmetric")
        arr = 0.5 * (arr + arr.T)
        eig = np.linalg.eigvalsh(arr)
        if eig.min() < -1e-9 * scale:
            raise ValueError(f"body {body!r}: {what} is not positive semi-definite "
                             f"(eigenvalues {eig.tolist()})")
    else:  # damping: the symmetric part must dissipate
        eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
        if eig.min() < -1e-9 * max(1.0, np.abs(arr).max()):
            raise ValueError(f"body {body!r}: {what} has a negative eigenvalue in its symmetric part "
                             f"({eig.tolist()}): it would add energy (use positive coefficients)")
    return arr


def _vector3(value, what, body):
    arr = np.asarray(value, float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"body {body!r}: {what} must be a finite 3-vector, got {arr.tolist()}")
    return arr


def inertia_box(I6):
    """MuJoCo's inertia box of a body from its 6x6 spatial inertia: (side lengths, principal
    axes as the columns of a rotation in the body frame, centre of mass).

    ``box_k = sqrt(6 max(I_j + I_l - I_k, 1e-12) / m)`` with I the principal moments
    (``mj_inertiaBoxFluidModel``); zero for a massless body.
    """
    I6 = np.asarray(I6, float)
    if I6[0, 0] <= 0:
        return np.zeros(3), np.eye(3), np.zeros(3)
    mass, com, J = inertia_parameters(I6)
    moments, Q = np.linalg.eigh(J)
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    box = np.sqrt(6.0 * np.maximum(moments.sum() - 2 * moments, 1e-12) / mass)
    return box, Q, com


def build(model: Model, bodies: Mapping[str, BodyHydro] | None = None, density: float = 1025.0,
          viscosity: float = 0.0, thrusters: Thrusters | None = None, joint_limit=None,
          inertia_box_model: bool = False, dtype=None) -> Hydro:
    """Validate and pack the hydrodynamic parameters of ``model``.

    Args:
      bodies: ``{body name: BodyHydro}``; bodies not named get no hydrodynamics.
      density: fluid density rho (kg/m^3); viscosity: dynamic viscosity (Pa s, box model only).
      thrusters: the vehicle's thrusters (none: ``tau`` drives the base directly).
      joint_limit: symmetric joint-torque limits (scalar or n; default unlimited).
      inertia_box_model: add MuJoCo's inertia-box fluid forces (``density``, ``viscosity``,
        current = MuJoCo's ``wind``).

    Raises ``ValueError`` naming the body for an unknown body, a non-symmetric or indefinite added
    mass, a negative volume, a damping that adds energy, NaN/inf or wrong shapes, and for a
    non-positive density, negative viscosity, crossed thruster limits or negative joint limits.
    """
    bodies = dict(bodies or {})
    nb = model.n + 1
    for name in bodies:
        if name not in model.body_names:
            raise ValueError(f"body {name!r}: no such body in the model; bodies are {list(model.body_names)}")
    if not np.isfinite(density) or density <= 0:
        raise ValueError(f"density must be positive, got {density}")
    if not np.isfinite(viscosity) or viscosity < 0:
        raise ValueError(f"viscosity must be non-negative, got {viscosity}")
    A, vol, cob, Dl, Dq, dc, munk, box, box_rot, box_com = ([] for _ in range(10))
    I = np.asarray(model.inertia, float)
    for i, name in enumerate(model.body_names):
        b = bodies.get(name, BodyHydro())
        A.append(_matrix6(b.added_mass, "added mass", name, psd=True))
        if not np.isfinite(b.volume) or b.volume < 0:
            raise ValueError(f"body {name!r}: volume must be non-negative, got {b.volume}")
        if model.base == "fixed" and i == 0 and (b.volume or b.added_mass is not None):
            raise ValueError(f"body {name!r}: the base is fixed; it has no hydrodynamics")
        vol.append(float(b.volume))
        cob.append(_vector3(b.cob, "centre of buoyancy", name))
        Dl.append(_matrix6(b.drag_linear, "linear damping", name, psd=False))
        Dq.append(_matrix6(b.drag_quadratic, "quadratic damping", name, psd=False))
        dc.append(_vector3(b.drag_center, "drag centre", name))
        flags = _vector3(b.munk_removed, "munk_removed", name)
        if not np.all((flags == 0) | (flags == 1)):
            raise ValueError(f"body {name!r}: munk_removed must be 0/1 flags for the axes x, y, z, "
                             f"got {flags.tolist()}")
        munk.append(flags)
        bx, Q, c = inertia_box(I[i])
        box.append(bx)
        box_rot.append(Q)
        box_com.append(c)
    total = I + np.asarray(A)
    if model.base != "fixed":
        eig = np.linalg.eigvalsh(total[0])
        if eig.min() <= 0:
            raise ValueError(f"body {model.body_names[0]!r}: rigid-body plus added mass is not positive "
                             f"definite (eigenvalues {eig.tolist()})")
    if thrusters is None:
        B, lo, hi = np.zeros((6, 0)), np.zeros(0), np.zeros(0)
    else:
        B = np.asarray(thrusters.matrix, float)
        lo, hi = np.asarray(thrusters.lower, float), np.asarray(thrusters.upper, float)
        if B.ndim != 2 or B.shape[0] != 6 or lo.shape != (B.shape[1],) or hi.shape != (B.shape[1],):
            raise ValueError(f"thrusters: B must be 6 x k with k lower and upper limits, got {B.shape}, "
                             f"{lo.shape}, {hi.shape}")
        if not (np.all(np.isfinite(B)) and np.all(lo <= hi)):
            bad = np.nonzero(~(lo <= hi))[0].tolist()
            raise ValueError(f"thrusters: B must be finite and lower <= upper (thrusters {bad})")
    lim = np.full(model.n, np.inf) if joint_limit is None else np.broadcast_to(
        np.asarray(joint_limit, float), (model.n,)).copy()
    if np.any(np.isnan(lim)) or np.any(lim < 0):
        raise ValueError(f"joint_limit must be non-negative, got {lim.tolist()}")
    dtype = dtype or model.inertia.dtype

    def arr(x, shape):
        return jnp.asarray(np.asarray(x, float).reshape(shape), dtype)

    return Hydro(
        added_mass=arr(A, (nb, 6, 6)), volume=arr(vol, (nb,)), cob=arr(cob, (nb, 3)),
        drag_linear=arr(Dl, (nb, 6, 6)), drag_quadratic=arr(Dq, (nb, 6, 6)), drag_center=arr(dc, (nb, 3)),
        munk_removed=arr(munk, (nb, 3)) if np.any(munk) else None,
        box=arr(box, (nb, 3)), box_rot=arr(box_rot, (nb, 3, 3)), box_com=arr(box_com, (nb, 3)),
        density=arr(density, ()), viscosity=arr(viscosity, ()), thruster_matrix=arr(B, B.shape),
        thruster_lower=arr(lo, lo.shape), thruster_upper=arr(hi, hi.shape), joint_limit=arr(lim, (model.n,)),
        inertia_box=bool(inertia_box_model))


# -- strip / closed-form added mass and drag of simple shapes -------------------------------------
def _shift(M6, center):
    """A 6x6 inertia-like matrix given about ``center`` expressed about the frame origin."""
    T = np.asarray(lie.adjoint_inv(np.eye(3), np.asarray(center, float)), float)
    return T.T @ M6 @ T


def cylinder(radius, length, axis: int = 2, center=(0.0, 0.0, 0.0), density: float = 1025.0,
             cd: float = 1.0) -> BodyHydro:
    """A submerged slender cylinder (an arm link) along body axis ``axis`` centred at ``center``.

    Strip theory (Fossen 2021, sec. 8.4.2; Newman 1977): per unit length the transverse added mass
    is ``rho pi r^2`` (2-D circle), none along the axis, so ``A_t = rho pi r^2 L`` in the two
    transverse directions and ``rho pi r^2 L^3 / 12`` about the two transverse axes; volume
    ``pi r^2 L`` with the centre of buoyancy at ``center``; quadratic cross-flow drag
    ``1/2 rho cd (2 r) L`` transversally and ``1/2 rho cd (2 r) L^4 / 32`` (integral of
    ``|x| x^2``) about the transverse axes, acting at ``center``.
    """
    r, L = float(radius), float(length)
    if r <= 0 or L <= 0:
        raise ValueError(f"cylinder: radius and length must be positive, got {r}, {L}")
    t = [j for j in range(3) if j != axis]
    a = density * np.pi * r * r * L
    A = np.zeros(6)
    A[t] = a
    A[[3 + j for j in t]] = a * L * L / 12
    dq = np.zeros(6)
    dq[t] = 0.5 * density * cd * 2 * r * L
    dq[[3 + j for j in t]] = 0.5 * density * cd * 2 * r * L ** 4 / 32
    return BodyHydro(added_mass=_shift(np.diag(A), center), volume=np.pi * r * r * L, cob=tuple(center),
                     drag_quadratic=dq, drag_center=tuple(center))


# -- kinematics of the bodies ----------------------------------------------------------------------
def _bodies(model: Model, state: State):
    """Rotation R_0i of every body in the inertial frame and its body twist V_i, (nb,3,3), (nb,6),
    down the tree: ``R_0i = R_0p R_pi``, ``V_i = Ad_{g_pi}^-1 V_p + X_i qdot_i`` (eq. 2.64)."""
    ops = kinematics.DENSE

    def down(parent, x):
        (R0p, Vp), (fr, X, qd) = parent, x
        return (lie.small_matmul(R0p, fr[0]), ops.add(ops.ad_inv(fr, Vp), ops.scale(qd, X))), None

    xs = (kinematics.joint_transforms(model, state.q), model.joint_twist, state.v[model.m:])
    (R0, V), _ = ops.down(model, down, (state.R, kinematics.base_twist(model, state.v)), xs)
    return R0, V


def _world_vectors(model, current, current_rate, dtype):
    """The inertial-frame vectors the wrenches read: gravity, then the current and its rate."""
    out = [model.gravity]
    if current is not None:
        out.append(jnp.asarray(current, dtype))
        if current_rate is not None:
            out.append(jnp.asarray(current_rate, dtype))
    return out


# -- forces, written once on an implementation's leaf operations (jaxvm.kinematics.ops) ---------
def _box_coefficients(hydro):
    """MuJoCo's inertia-box drag coefficients per body, in the box's principal frame: force
    ``k_lin v + k_quad |v| v`` and torque ``k_ang w + k_ang_quad |w| w``; (nb, 1), (nb, 3), (nb, 1), (nb, 3)."""
    box, rho, mu = hydro.box, hydro.density, hydro.viscosity
    diam = jnp.mean(box, -1, keepdims=True)
    b0, b1, b2 = box[:, 0], box[:, 1], box[:, 2]
    area = jnp.stack([b1 * b2, b0 * b2, b0 * b1], -1)
    arm = jnp.stack([b0 * (b1 ** 4 + b2 ** 4), b1 * (b0 ** 4 + b2 ** 4), b2 * (b0 ** 4 + b1 ** 4)], -1)
    return -3.0 * jnp.pi * diam * mu, -0.5 * rho * area, -jnp.pi * diam ** 3 * mu, -rho * arm / 64.0


def _dense_params(model: Model, hydro: Hydro):
    I = model.inertia
    c = dict(mass=I[:, 0, 0], mc=jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1),  # m c from the m c^ block
             disp=hydro.density * hydro.volume, cob=hydro.cob, added_mass=hydro.added_mass,
             drag_linear=hydro.drag_linear, drag_quadratic=hydro.drag_quadratic, drag_center=hydro.drag_center)
    if hydro.munk_removed is not None:
        c.update(munk_removed=hydro.munk_removed)
    if hydro.inertia_box:
        k_lin, k_quad, k_ang, k_ang_quad = _box_coefficients(hydro)
        c.update(box_rot=hydro.box_rot, box_com=hydro.box_com, box_lin=k_lin[:, 0], box_quad=k_quad,
                 box_ang=k_ang[:, 0], box_ang_quad=k_ang_quad)
    return c


def _unrolled_params(model: Model, hydro: Hydro):
    """:func:`_dense_params` body by body as scalars: Python floats where the parameters are
    concrete (their structural zeros then drop out of the program), array slices where traced."""
    def scalar(x):
        return la.unpack_vector(jnp.reshape(x, (1,)))[0]

    with jax.ensure_compile_time_eval(), la.baked_constants():
        c = _dense_params(model, hydro)
        return [{k: (la.unpack_matrix(x[i]) if x.ndim == 3 else la.unpack_vector(x[i]) if x.ndim == 2
                     else scalar(x[i])) for k, x in c.items()} for i in range(model.n + 1)]


def _params(ops, model: Model, hydro: Hydro):
    """The per-body hydrodynamic numbers as a collection in ``ops``' representation."""
    return _dense_params(model, hydro) if ops is kinematics.DENSE else _unrolled_params(model, hydro)


def _to_origin(ops, F, d):
    """A wrench (f, t) acting at the point d, about the frame origin: (f, t + d x f)."""
    f = ops.head(F)
    return ops.join(f, ops.add(ops.tail(F), ops.cross(d, f)))


def _restoring(ops, c, g):
    """Weight at the centre of gravity and buoyancy at the centre of buoyancy, from gravity g in
    the body frame (the rotation matrices alone, no Euler angles; eq. 2.18 plus buoyancy)."""
    fb = ops.neg(ops.scale(c["disp"], g))
    return ops.join(ops.add(ops.scale(c["mass"], g), fb), ops.add(ops.cross(c["mc"], g), ops.cross(c["cob"], fb)))


def _body_wrench(ops, c, V, vecs, has_current: bool, has_rate: bool, inertia_box: bool, munk: bool = False):
    """All hydrodynamic and gravitational wrenches on one body (or, dense, on all of them), body
    frame about its origin, from its twist V and ``vecs`` (gravity, the current and its rate in the
    body frame): restoring + damping(V_r) + inertia box(V_r) + the current terms of the added mass
    ``A Vdot_c + ad_{V_r}^T A V_r - ad_V^T A V`` (eqs. 2.43-2.57) + (``munk``) the removed Munk
    terms ``(w_P x a, P (v_r x a))`` of :class:`BodyHydro`."""
    g = vecs[0]
    v, w = ops.head(V), ops.tail(V)
    u = vecs[1] if has_current else ops.zeros(3, ops.dtype(V))
    vr = ops.sub(v, u)
    F = _restoring(ops, c, g)
    # linear + quadratic damping at the drag centre, on the relative twist
    d = c["drag_center"]
    Vd = ops.join(ops.add(vr, ops.cross(w, d)), w)
    Fd = ops.neg(ops.add(ops.mv(c["drag_linear"], Vd), ops.mv(c["drag_quadratic"], ops.abs_times(Vd))))
    F = ops.add(F, _to_origin(ops, Fd, d))
    if inertia_box:  # MuJoCo's inertia-box fluid model (mj_inertiaBoxFluidModel)
        Q, cc = c["box_rot"], c["box_com"]
        lin = ops.mtv(Q, ops.add(vr, ops.cross(w, cc)))
        ang = ops.mtv(Q, w)
        f = ops.add(ops.scale(c["box_lin"], lin), ops.emul(c["box_quad"], ops.abs_times(lin)))
        t = ops.add(ops.scale(c["box_ang"], ang), ops.emul(c["box_ang_quad"], ops.abs_times(ang)))
        F = ops.add(F, _to_origin(ops, ops.join(ops.mv(Q, f), ops.mv(Q, t)), cc))
    if has_current:
        A = c["added_mass"]
        z = ops.zeros(3, ops.dtype(V))
        # d/dt (R^T v_c) = -w x (R^T v_c) + R^T vdot_c (body-frame derivative of the fluid twist)
        udot = ops.neg(ops.cross(w, u))
        if has_rate:
            udot = ops.add(udot, vecs[2])
        AV, Au = ops.mv(A, V), ops.mv(A, ops.join(u, z))  # A V_r = A V - A (u, 0)
        F = ops.add(F, ops.mv(A, ops.join(udot, z)))
        F = ops.sub(F, ops.coad_neg(ops.join(vr, w), ops.sub(AV, Au)))
        F = ops.add(F, ops.coad_neg(V, AV))
    if munk:  # C_A(V_r) V_r holds (w x a, v_r x a + ...): give back the flagged skew pair
        P = c["munk_removed"]
        a = ops.head(ops.mv(c["added_mass"], ops.join(vr, w)))
        F = ops.add(F, ops.join(ops.cross(ops.emul(P, w), a), ops.emul(P, ops.cross(vr, a))))
    return F


def _wrench_hook(model: Model, hydro: Hydro, current, current_rate, dtype):
    """``(body_wrench, world_vectors)`` for the hook of :mod:`jaxvm.dynamics` (its module docstring)."""
    vectors = _world_vectors(model, current, current_rate, dtype)
    has_current, has_rate = len(vectors) > 1, len(vectors) > 2
    munk = hydro.munk_removed is not None  # None (the default): nothing is added to the program

    def body_wrench(ops, V, vecs):
        def one(c, V, x):
            return _body_wrench(ops, c, V, x, has_current, has_rate, hydro.inertia_box, munk)
        return ops.bodies(one, _params(ops, model, hydro), V, vecs)

    return body_wrench, vectors


def _check_current(current, current_rate, where):
    if current is not None:
        checks.shape("current", current, (3,), where)
    if current_rate is not None:
        checks.shape("current_rate", current_rate, (3,), where)


def restoring_wrenches(model: Model, hydro: Hydro, state: State):
    """Weight at the centre of gravity and buoyancy at the centre of buoyancy of every body,
    from the rotation matrices alone (no Euler angles; eq. 2.18 plus buoyancy): (nb, 6)."""
    kinematics.check_state(model, state, "hydro.restoring_wrenches")
    R0i, _ = _bodies(model, state)
    g_b = lie.small_matvec(jnp.swapaxes(R0i, -1, -2), model.gravity)
    return _restoring(kinematics.DENSE, _dense_params(model, hydro), g_b)


def hydro_wrenches(model: Model, hydro: Hydro, state: State, current=None, current_rate=None):
    """All hydrodynamic and gravitational wrenches on every body, (nb, 6), for the augmented
    model of :func:`augmented_model` (body frames, about the origins):

    restoring + damping(V_r) + inertia box(V_r) + the current terms of the added mass
    ``A Vdot_c + ad_{V_r}^T A V_r - ad_V^T A V`` (zero without current).
    ``current`` is the inertial-frame fluid velocity (3,), ``current_rate`` its time derivative.
    """
    kinematics.check_state(model, state, "hydro.hydro_wrenches")
    _check_current(current, current_rate, "hydro.hydro_wrenches")
    R0i, V = _bodies(model, state)
    body_wrench, vectors = _wrench_hook(model, hydro, current, current_rate, state.v.dtype)
    RT = jnp.swapaxes(R0i, -1, -2)
    return body_wrench(kinematics.DENSE, V, [lie.small_matvec(RT, jnp.asarray(x, V.dtype)) for x in vectors])


def generalized_forces(model: Model, state: State, wrenches):
    """``sum_i P_i^T w_i``: per-body wrenches (nb, 6) as generalised forces (m+n,) (eq. 2.14)."""
    kinematics.check_state(model, state, "hydro.generalized_forces")
    checks.shape("wrenches", wrenches, (model.n + 1, 6), "hydro.generalized_forces")
    P = kinematics.link_jacobians(model, state.q)
    return jnp.einsum("iaj,ia->j", P, wrenches)


# -- the augmented model and the dynamics ---------------------------------------------------------
def augmented_model(model: Model, hydro: Hydro) -> Model:
    """The model with ``I_i + A_i`` as body inertias and no gravity (section 2.4.3)."""
    return dataclasses.replace(model, inertia=model.inertia + hydro.added_mass,
                               gravity=jnp.zeros_like(model.gravity))


def mass_matrix(model: Model, hydro: Hydro, q):
    """``M = M_RB + M_A = sum_i P_i^T (I_i + A_i) P_i`` (eq. 2.13, section 2.4.3)."""
    return dynamics.mass_matrix(augmented_model(model, hydro), q)


def potential_energy(model: Model, hydro: Hydro, state: State):
    """Potential of weight and buoyancy: ``-g . sum_i (m_i x_cg,i - rho V_i x_cb,i)``."""
    R, p = kinematics.world_link_poses(model, state)
    I = model.inertia
    mc = jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1)
    first = I[:, 0, 0][:, None] * p + lie.small_matvec(R, mc)
    disp = hydro.density * hydro.volume
    first = first - disp[:, None] * p - lie.small_matvec(R, disp[:, None] * hydro.cob)
    return -jnp.sum(first @ model.gravity)


def thruster_wrench(B, u, lower=None, upper=None):
    """Vehicle wrench ``B sat(u)`` (eq. 2.44) with each thruster clipped to [lower, upper]."""
    u = jnp.asarray(u)
    if lower is not None or upper is not None:
        u = jnp.clip(u, lower, upper)
    return lie.small_matvec(jnp.asarray(B, u.dtype), u)


def actuation(model: Model, hydro: Hydro, u, tau_q=None):
    """Generalised forces ``[H^T B sat(u) ; sat(tau_q)]`` (eq. 2.55) from thruster commands u (k,)
    and joint torques tau_q (n,), both saturated at the limits of :func:`build`."""
    H = jnp.asarray(model.H, hydro.thruster_matrix.dtype)
    tau_b = H.T @ thruster_wrench(hydro.thruster_matrix, u, hydro.thruster_lower, hydro.thruster_upper)
    if tau_q is None:
        tau_q = jnp.zeros(model.n, tau_b.dtype)
    tau_q = jnp.clip(jnp.asarray(tau_q, tau_b.dtype), -hydro.joint_limit, hydro.joint_limit)
    return jnp.concatenate([tau_b, tau_q], -1)


def forward_dynamics(model: Model, hydro: Hydro, state: State, tau, current=None, current_rate=None,
                     f_ext=None, *, impl: str = "auto"):
    """Accelerations vdot of eq. (2.58) with added mass, damping, restoring forces, current.

    ``tau`` (m+n,) are generalised forces (see :func:`actuation` for thrusters and joint limits),
    ``current`` the inertial-frame current (3,) or ``None``, ``current_rate`` its derivative
    (for a time-varying current), ``f_ext`` extra (nb, 6) body wrenches. The wrenches are computed
    inside the articulated-body algorithm (:func:`jaxvm.dynamics.aba`) through its body-wrench
    hook, from its body twists, on either implementation ``impl``.

    For an accelerating current the model is Fossen's: the fluid acceleration enters through
    ``M_A nudot_r`` only; the Froude-Krylov (pressure-gradient) force ``rho V R^T vdot_c`` of an
    accelerating flow is not included.
    """
    _check_current(current, current_rate, "hydro.forward_dynamics")
    body_wrench, vectors = _wrench_hook(model, hydro, current, current_rate, jnp.result_type(state.v))
    return dynamics.forward_dynamics(augmented_model(model, hydro), state, tau, f_ext, impl=impl,
                                     body_wrench=body_wrench, world_vectors=vectors)


def inverse_dynamics(model: Model, hydro: Hydro, state: State, vdot, current=None, current_rate=None, *,
                     impl: str = "auto"):
    """Generalised forces tau that produce ``vdot`` (the inverse of :func:`forward_dynamics`), by
    :func:`jaxvm.dynamics.rnea` with the same body-wrench hook."""
    _check_current(current, current_rate, "hydro.inverse_dynamics")
    body_wrench, vectors = _wrench_hook(model, hydro, current, current_rate, jnp.result_type(state.v))
    return dynamics.inverse_dynamics(augmented_model(model, hydro), state, vdot, None, with_gravity=False,
                                     impl=impl, body_wrench=body_wrench, world_vectors=vectors)
