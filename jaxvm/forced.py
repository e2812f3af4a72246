"""A manipulator on a forced non-inertial base (thesis sections 3.3.3-3.3.4 and 4.3).

The base (a ship) moves along a prescribed motion ``g_0b(t)``, ``V_0b^b(t)``, ``Vdot_0b^b(t)``
that the arm does not influence (eq. 3.16: only the joint rows of eq. 3.11 matter, the base
inertia drops out). A *base motion* is any callable ``t -> (R, p, V, Vdot)`` with ``V`` the body
twist ``(v, w)`` (linear first) and ``Vdot`` its time derivative: :func:`roll_motion` (eq. 3.28),
:func:`from_pose_function` (twist and acceleration of any smooth pose curve by forward-mode
autodiff), or a :class:`SampledBaseMotion` (arrays on a time grid, interpolated on SE(3)).

The joint torque that realises ``(q, qdot, qddot)`` under the base motion, eq. (3.24)/(3.20)::

    tau = M_qq qdd + C_qq qd  +  M_qV Vdot + C_qV V  -  tau_g
          \\__ tracking __/     \\___ inertial ___/   \\ gravity /

computed by the core's RNEA (``jaxvm.inverse_dynamics``) on an SE3 model with the base
acceleration prescribed. The split is made unique as follows: *tracking* is the arm on a fixed,
inertial, gravity-free base (the seed's ``C_qq`` also depends on ``V``; that part, the Coriolis
coupling of base rotation and joint rates, is counted as *inertial*), *gravity* is the static
holding torque ``-tau_g`` (eq. 3.18) at the current base attitude, and *inertial* is everything
else: it vanishes for a static base.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import dynamics, lie, linalg
from jaxvm import hydro as hydro_lib
from jaxvm.model import Model, State

BaseMotion = Callable  # t -> (R (3,3), p (3,), V (6,), Vdot (6,))


class TorqueTerms(NamedTuple):
    """Joint torques of eq. (3.20): ``total = tracking + inertial + gravity``."""

    total: jax.Array
    tracking: jax.Array
    inertial: jax.Array
    gravity: jax.Array


# -- base motions ------------------------------------------------------------------------------
def _rot_x(phi):
    c, s = jnp.cos(phi), jnp.sin(phi)
    o, z = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def roll_motion(A, B, phase=0.0) -> BaseMotion:
    """Roll about the base x axis ``phi = A sin(B t + phase)`` (eq. 3.28, section 3.5.2)."""

    def motion(t):
        t = jnp.asarray(t, jnp.result_type(float))
        phi = A * jnp.sin(B * t + phase)
        dphi = A * B * jnp.cos(B * t + phase)
        ddphi = -A * B**2 * jnp.sin(B * t + phase)
        z = jnp.zeros_like(phi)
        return (_rot_x(phi), jnp.zeros(3, phi.dtype), jnp.stack([z, z, z, dphi, z, z]),
                jnp.stack([z, z, z, ddphi, z, z]))

    return motion


def static_motion(R=None, p=None) -> BaseMotion:
    """A base at rest (case (b) of the planner: the base assumed static and level)."""

    def motion(t):
        dtype = jnp.result_type(jnp.asarray(t).dtype, float)
        RR = jnp.eye(3, dtype=dtype) if R is None else jnp.asarray(R, dtype)
        pp = jnp.zeros(3, dtype) if p is None else jnp.asarray(p, dtype)
        return RR, pp, jnp.zeros(6, dtype), jnp.zeros(6, dtype)

    return motion


def from_pose_function(pose: Callable) -> BaseMotion:
    """Base motion of a smooth pose curve ``t -> (R, p)`` (differentiable in t).

    ``V = (R^T pdot, vee(R^T Rdot))`` (body twist, eq. 2.2) and ``Vdot`` by a second jvp.
    """

    def twist(t):
        (R, p), (dR, dp) = jax.jvp(pose, (t,), (jnp.ones_like(t),))
        Rt = jnp.swapaxes(R, -1, -2)
        return jnp.concatenate([Rt @ dp, lie.vee(Rt @ dR)])

    def motion(t):
        t = jnp.asarray(t, jnp.result_type(float))
        R, p = pose(t)
        V, Vdot = jax.jvp(twist, (t,), (jnp.ones_like(t),))
        return R, p, V, Vdot

    return motion


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SampledBaseMotion:
    """Base motion sampled on a strictly increasing time grid ``t`` (T,).

    ``R`` (T, 3, 3), ``p`` (T, 3), ``V`` (T, 6) body twists, ``Vdot`` (T, 6). Calling it
    interpolates (:func:`interpolate`); a pytree, so it passes through jit/vmap (many sea states).
    """

    t: jax.Array
    R: jax.Array
    p: jax.Array
    V: jax.Array
    Vdot: jax.Array

    def __call__(self, t):
        return interpolate(self, t)

    @staticmethod
    def make(t, R, p, V=None, Vdot=None) -> SampledBaseMotion:
        """Validate the arrays; a missing ``V``/``Vdot`` is estimated by central differences on
        SE(3): ``V_k = log(g_{k-1}^-1 g_{k+1}) / (t_{k+1} - t_{k-1})``, one-sided at the ends."""
        t, R, p = np.asarray(t), np.asarray(R), np.asarray(p)
        T = t.shape[0] if t.ndim == 1 else -1
        if T < 2:
            raise ValueError(f"sampled base motion: t must be a 1-D grid of >= 2 times, got shape {t.shape}")
        if R.shape != (T, 3, 3) or p.shape != (T, 3):
            raise ValueError(f"sampled base motion: R must be ({T}, 3, 3) and p ({T}, 3), got {R.shape}, {p.shape}")
        for name, x in (("t", t), ("R", R), ("p", p), ("V", V), ("Vdot", Vdot)):
            if x is not None and not np.all(np.isfinite(x)):
                raise ValueError(f"sampled base motion: {name} contains NaN or inf")
        if not np.all(np.diff(t) > 0):
            raise ValueError("sampled base motion: the time grid t must be strictly increasing")
        t, R, p = jnp.asarray(t), jnp.asarray(R), jnp.asarray(p)
        est = from_poses(t, R, p)
        V = est.V if V is None else jnp.asarray(V)
        Vdot = _difference(t, lambda i, j: V[j] - V[i]) if Vdot is None else jnp.asarray(Vdot)
        for name, x in (("V", V), ("Vdot", Vdot)):
            if x.shape != (T, 6):
                raise ValueError(f"sampled base motion: {name} must be ({T}, 6), got {x.shape}")
        return SampledBaseMotion(t=t, R=R, p=p, V=V, Vdot=Vdot)


def from_poses(t, R, p) -> SampledBaseMotion:
    """Sampled motion from poses alone (jittable, unvalidated): ``V`` and ``Vdot`` by central
    differences on SE(3) (see :meth:`SampledBaseMotion.make`)."""
    V = _difference(t, lambda i, j: lie.se3_log(*lie.compose(*lie.inverse(R[i], p[i]), R[j], p[j])))
    return SampledBaseMotion(t=t, R=R, p=p, V=V, Vdot=_difference(t, lambda i, j: V[j] - V[i]))


def _difference(t, delta):
    """Central differences on a grid, one-sided at both ends: delta(i, j) / (t_j - t_i)."""
    T = t.shape[0]
    i = jnp.clip(jnp.arange(T) - 1, 0, T - 1)
    j = jnp.clip(jnp.arange(T) + 1, 0, T - 1)
    return delta(i, j) / (t[j] - t[i])[:, None]


def sample(motion: BaseMotion, t) -> SampledBaseMotion:
    """Evaluate a base motion on the grid ``t``."""
    t = jnp.asarray(t)
    R, p, V, Vdot = jax.vmap(motion)(t)
    return SampledBaseMotion(t=t, R=R, p=p, V=V, Vdot=Vdot)


def interpolate(motion: SampledBaseMotion, t):
    """Base motion at time ``t``: the SE(3) geodesic ``g_k exp(s log(g_k^-1 g_{k+1}))`` between
    the neighbouring samples for the pose, linear interpolation for ``V`` and ``Vdot``
    (errors O(h^2) in the grid step h). Clamped to the grid's ends."""
    tg = motion.t
    t = jnp.clip(jnp.asarray(t, tg.dtype), tg[0], tg[-1])
    k = jnp.clip(jnp.searchsorted(tg, t, side="right") - 1, 0, tg.shape[0] - 2)
    s = (t - tg[k]) / (tg[k + 1] - tg[k])
    Rk, pk = motion.R[k], motion.p[k]
    xi = lie.se3_log(*lie.compose(*lie.inverse(Rk, pk), motion.R[k + 1], motion.p[k + 1]))
    R, p = lie.compose(Rk, pk, *lie.se3_exp(s * xi))
    lerp = lambda x: (1 - s) * x[k] + s * x[k + 1]  # noqa: E731
    return R, p, lerp(motion.V), lerp(motion.Vdot)


# -- dynamics under the forced base ------------------------------------------------------------
def check_model(model: Model):
    """The forced base moves in all six directions: the model's base group must be SE3."""
    if model.base != "SE3":
        raise ValueError(
            f"forced base: model base group must be 'SE3' (the prescribed base twist has 6 "
            f"components), got {model.base!r}; build the arm with base='SE3' (the base inertia "
            f"does not enter eq. 3.16)")


def evaluate(base_motion, t):
    """``(R, p, V, Vdot)`` of a base motion at time t (a callable, or that tuple itself)."""
    if isinstance(base_motion, (tuple, list)):
        return tuple(base_motion)
    if t is None:
        raise ValueError("forced base: the state's time t is None; a prescribed base motion needs it "
                         "(jaxvm.forced.state(base_motion, t, q, qdot) or State(..., t=t))")
    return base_motion(t)


def state(base_motion, t, q, qdot) -> State:
    """The :class:`jaxvm.State` of the arm at time t: the prescribed base pose and twist, the joint
    positions and rates, and ``t`` (what ``jaxvm.step`` advances for a forced-base system)."""
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)
    t = jnp.asarray(t, q.dtype)
    R, p, V, _ = evaluate(base_motion, t)
    return State(R=R, p=p, q=q, v=jnp.concatenate([V, qdot]), t=t)


def _joint_rows(model, R, p, q, qdot, V, Vdot, qddot, with_gravity, impl):
    st = State(R=R, p=p, q=q, v=jnp.concatenate([V, qdot]))
    return dynamics.inverse_dynamics(model, st, jnp.concatenate([Vdot, qddot]),
                                     with_gravity=with_gravity, impl=impl)[6:]


def required_torque(model: Model, base_motion, t, q, qdot, qddot, *, impl: str = "auto") -> TorqueTerms:
    """Joint torques realising ``(q, qdot, qddot)`` at time t under the base motion (eq. 3.24),
    split into tracking, inertial and gravity terms (eq. 3.20; see the module docstring).

    ``base_motion`` is a callable ``t -> (R, p, V, Vdot)`` or that tuple itself; ``impl`` as in
    :func:`jaxvm.inverse_dynamics`.
    """
    check_model(model)
    R, p, V, Vdot = evaluate(base_motion, t)
    dtype = jnp.result_type(q.dtype, V.dtype)
    eye, z3, z6 = jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype), jnp.zeros(6, dtype)
    total = _joint_rows(model, R, p, q, qdot, V, Vdot, qddot, True, impl)
    tracking = _joint_rows(model, eye, z3, q, qdot, z6, z6, qddot, False, impl)
    grav = _joint_rows(model, R, p, q, jnp.zeros_like(qdot), z6, z6, jnp.zeros_like(qddot), True, impl)
    return TorqueTerms(total=total, tracking=tracking, inertial=total - tracking - grav, gravity=grav)


def joint_mass_matrix(model: Model, q, *, impl: str = "auto"):
    """``M_qq(q)``: the joint block of the system inertia matrix (eq. 3.11)."""
    return dynamics.mass_matrix(model, q, impl=impl)[6:, 6:]


def forward_dynamics(model: Model, base_motion, t, q, qdot, tau, hydro=None, current=None, current_rate=None,
                     f_ext=None, *, impl: str = "auto"):
    """Joint accelerations of the forced arm (eq. 3.16): ``qdd = M_qq^-1 (tau - tau_0)`` with
    ``tau_0`` the joint rows of the inverse dynamics at ``qdd = 0`` under the prescribed base
    acceleration (:func:`required_torque`'s total).

    With ``hydro`` (a :class:`jaxvm.hydro.Hydro`) the arm is in water: the added mass enters
    ``M_qq`` and the hydrodynamic wrenches (with ``current``, ``current_rate``) ``tau_0``
    (eq. 2.58); ``f_ext`` (nb, 6) are extra body wrenches, as in :func:`jaxvm.forward_dynamics`.
    ``impl`` as there; the solve is :func:`jaxvm.linalg.spd_solve` (no LAPACK call).
    """
    if hydro is None and f_ext is None:
        bias = required_torque(model, base_motion, t, q, qdot, jnp.zeros_like(q), impl=impl).total
        return linalg.spd_solve(joint_mass_matrix(model, q, impl=impl), tau - bias, impl=impl)
    R, p, V, Vdot = evaluate(base_motion, t)
    st = State(R=R, p=p, q=q, v=jnp.concatenate([V, qdot]))
    vdot = jnp.concatenate([Vdot, jnp.zeros_like(q)])
    if hydro is None:
        bias = dynamics.inverse_dynamics(model, st, vdot, f_ext, impl=impl)[6:]
        return linalg.spd_solve(joint_mass_matrix(model, q, impl=impl), tau - bias, impl=impl)
    bias = hydro_lib.inverse_dynamics(model, hydro, st, vdot, current, current_rate, impl=impl)
    if f_ext is not None:
        bias = bias - hydro_lib.generalized_forces(model, st, f_ext)
    Mqq = joint_mass_matrix(hydro_lib.augmented_model(model, hydro), q, impl=impl)
    return linalg.spd_solve(Mqq, tau - bias[6:], impl=impl)
