"""Baseline controllers for vehicle-manipulators (thesis section 3.4, eqs. 3.19-3.21).

All controllers are pure functions of pytrees, so they jit, vmap over a batch of states and
differentiate. Conventions as everywhere in jaxvm: the base velocity is the body twist (v, w),
linear first; torques are collocated with ``v = [V_b, qdot]``; the arm's torques are ``tau_q``.

* :class:`MinimumJerk`: the quintic rest-to-rest joint path (zero velocity and acceleration at
  both ends) that the tracking controllers follow.
* :func:`augmented_pd`: eqs. (3.19)-(3.21), ``tau = tau_ff + K_P e + K_D edot`` with the feed-forward
  ``M_qq qdd_d + C_qq qd_d + M_qV Vdot + C_qV V + n_q`` that cancels the inertial forces of a
  moving (forced) base and gravity in the base's actual attitude (eq. 3.16, 3.18).
* :func:`computed_torque`: the exact feedback-linearising law
  ``tau = [M (Vdot, qdd_d + K_P e + K_D edot) + C v + n]_q`` on the same model (eq. 3.16).
  Both take ``compensate=False`` for "the same controller ignoring the base motion": the base is
  taken as at rest (V = Vdot = 0) in its nominal attitude (gravity along the base's -z).
* :func:`resolved_rate`: for a free-floating spacecraft, joint rates from the generalized
  Jacobian (Umetani-Yoshida, :func:`jaxvm.space.generalized_jacobian`) that drive the end
  effector to a target, by damped least squares; :func:`rate_servo` turns them into torques.
* :func:`station_keeping`: PD on the base pose (body-frame wrench) plus joint PD, the AUV baseline.

Each has a uniform ``controller(params, state, t) -> tau`` face built by :func:`tracking_controller`,
:func:`resolved_rate_controller` and :func:`station_keeping_controller`, and :func:`to_action`
maps a torque to an environment's normalised action in [-1, 1]. The policies that apply these
controllers to the jaxvm tasks live with the tasks (``envs.baselines``): this module knows no task.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxvm import dynamics, kinematics, lie, space
from jaxvm.model import Model, State


# -- reference paths ---------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MinimumJerk:
    """Rest-to-rest minimum-jerk joint path from ``q0`` to ``q1`` over ``[t0, t0 + duration]``.

    ``q(t) = q0 + (q1 - q0) s(u)``, ``s = 10 u^3 - 15 u^4 + 6 u^5``, ``u = (t - t0) / duration``
    clipped to [0, 1]: the path holds q0 before t0 and q1 after the end (zero velocity and
    acceleration at both ends, so it is C^2).
    """

    q0: jax.Array
    q1: jax.Array
    duration: jax.Array
    t0: jax.Array = 0.0

    def __call__(self, t):
        """(q_d, qd_d, qdd_d) at time t."""
        T = jnp.asarray(self.duration)
        u = jnp.clip((t - self.t0) / T, 0.0, 1.0)
        s = u**3 * (10 - 15 * u + 6 * u**2)
        ds = 30 * u**2 * (1 - u) ** 2 / T
        dds = 60 * u * (1 - u) * (1 - 2 * u) / T**2
        dq = jnp.asarray(self.q1) - jnp.asarray(self.q0)
        return self.q0 + dq * s, dq * ds, dq * dds


# -- tracking laws of eqs. 3.19-3.21 -------------------------------------------------------------
def _base_at_rest(model: Model, state: State, R_nominal=None):
    """The state as the base-ignoring controller believes it: base at rest in its nominal attitude."""
    R = jnp.eye(3, dtype=state.R.dtype) if R_nominal is None else jnp.asarray(R_nominal, state.R.dtype)
    v = state.v.at[: model.m].set(0.0)
    return State(R=R, p=state.p, q=state.q, v=v)


def _believed(model, state, base_accel, compensate, R_nominal):
    m = model.m
    base_accel = jnp.zeros(m, state.v.dtype) if base_accel is None else jnp.asarray(base_accel, state.v.dtype)
    if not compensate:
        return _base_at_rest(model, state, R_nominal), jnp.zeros_like(base_accel)
    return state, base_accel


def augmented_pd(model: Model, state: State, ref, kp, kd, base_accel=None, compensate: bool = True,
                 R_nominal=None):
    """Augmented PD law of eqs. (3.19)-(3.21): joint torques tau_q, (n,).

    ``tau = M_qq qdd_d + C_qq qd_d + M_qV Vdot + C_qV V + n_q(Q) + K_P (q_d - q) + K_D (qd_d - qdot)``

    with ``C = C(q, v)`` the Lagrangian Coriolis matrix of eq. (2.26) at the measured state (the
    thesis's C-bar of eq. 3.11), ``V``/``Vdot`` the measured base body twist and its derivative
    (``base_accel``, (m,)), and ``n_q`` the gravity torques of eq. (3.18) in the base's measured
    attitude ``state.R``. ``ref = (q_d, qd_d, qdd_d)``; kp, kd scalars or (n,) gains in N m/rad and
    N m s/rad. ``compensate=False`` drops the base terms (the base at rest in ``R_nominal``, default
    level): the thesis's controller that ignores the vehicle's motion.
    """
    m = model.m
    q_d, qd_d, qdd_d = ref
    s, Vdot = _believed(model, state, base_accel, compensate, R_nominal)
    # RNEA gives M_qq qdd_d + M_qV Vdot + C_qV V + C_qq qdot + n_q; eq. 3.20 has C_qq qd_d instead.
    tau = dynamics.inverse_dynamics(model, s, jnp.concatenate([Vdot, qdd_d]))[m:]
    C_qq = dynamics.coriolis_matrix(model, s.q, s.v, form="lagrange")[m:, m:]
    tau = tau + C_qq @ (qd_d - s.v[m:])
    return tau + kp * (q_d - state.q) + kd * (qd_d - state.v[m:])


def computed_torque(model: Model, state: State, ref, kp, kd, base_accel=None, compensate: bool = True,
                    R_nominal=None):
    """Computed-torque (inverse-dynamics) law on eq. (3.16): joint torques tau_q, (n,).

    ``tau = [M (Vdot, a) + C(q, v) v + n(Q)]_q`` with ``a = qdd_d + kp (q_d - q) + kd (qd_d - qdot)``
    (gains in 1/s^2 and 1/s): on an exact model the tracking error obeys ``e'' + kd e' + kp e = 0``
    whatever the base does. Evaluated by RNEA (:func:`jaxvm.inverse_dynamics`); see
    :func:`augmented_pd` for ``base_accel``, ``compensate`` and ``R_nominal``.
    """
    m = model.m
    q_d, qd_d, qdd_d = ref
    s, Vdot = _believed(model, state, base_accel, compensate, R_nominal)
    a = qdd_d + kp * (q_d - state.q) + kd * (qd_d - state.v[m:])
    return dynamics.inverse_dynamics(model, s, jnp.concatenate([Vdot, a]))[m:]


# -- free-floating spacecraft --------------------------------------------------------------------
def resolved_rate(model: Model, state: State, target_p, name: str, gain=1.0, damping=1e-2, h0=None,
                  max_rate=None, jacobian: str = "generalized"):
    """Joint rates that move frame ``name`` toward the inertial point ``target_p`` (free floating).

    With the generalized Jacobian ``V_ee = J* qdot + drift`` (body twist, momentum h0) the
    inertial velocity of the frame's origin is ``R_ee (J*_v qdot + drift_v)``; the rates solve
    ``R_ee J*_v qdot = gain (target_p - p_ee) - R_ee drift_v`` by damped least squares,
    ``qdot = A^T (A A^T + damping^2 I)^-1 b``. They include the base's reaction (the base turns
    as the arm moves), which the fixed-base Jacobian would miss. Optionally scaled so that
    ``max |qdot_k| <= max_rate``. ``jacobian="fixed"`` uses the joint columns of the ordinary body
    Jacobian instead (the base assumed held still, e.g. by station keeping; no drift term).
    """
    if jacobian == "generalized":
        J_star, drift = space.generalized_jacobian(model, state, name, h0)
    elif jacobian == "fixed":
        J_star = kinematics.body_jacobian(model, state.q, name)[:, model.m:]
        drift = jnp.zeros(6, J_star.dtype)
    else:
        raise ValueError(f"jacobian must be 'generalized' or 'fixed', got {jacobian!r}")
    R_ee, p_ee = kinematics.end_effector_pose(model, state, name)
    A = R_ee @ J_star[:3]
    b = gain * (jnp.asarray(target_p) - p_ee) - R_ee @ drift[:3]
    qdot = A.T @ jnp.linalg.solve(A @ A.T + damping**2 * jnp.eye(3, dtype=A.dtype), b)
    if max_rate is not None:
        qdot = qdot / jnp.maximum(1.0, jnp.max(jnp.abs(qdot)) / max_rate)
    return qdot


def rate_servo(model: Model, state: State, qdot_cmd, kv, inertia=None):
    """Joint torques ``inertia @ (kv (qdot_cmd - qdot))`` that servo the joint rates to a command.

    With ``inertia`` the joints' (reduced) mass matrix, kv is a bandwidth in 1/s, equal for every
    joint; without it (identity) kv is a damping gain in N m s/rad.
    """
    u = kv * (qdot_cmd - state.v[model.m:])
    return u if inertia is None else inertia @ u


# -- AUV station keeping -------------------------------------------------------------------------
def station_keeping(model: Model, state: State, R_ref, p_ref, q_ref, kp_base, kd_base, kp_joint, kd_joint):
    """PD station keeping of the base plus joint PD: tau (m + n,) collocated with v.

    Base wrench in the body frame (collocated with the body twist V_b)::

        F_b = K_p (R^T (p_ref - p), log(R^T R_ref)) - K_d V_b

    (a 6-vector, reduced to the base group's directions by H^T); joints
    ``K_P (q_ref - q) - K_D qdot``. kp_base, kd_base: scalars or (6,) gains in the body axes.
    """
    m = model.m
    e = jnp.concatenate([state.R.T @ (jnp.asarray(p_ref) - state.p), lie.so3_log(state.R.T @ jnp.asarray(R_ref))])
    V = kinematics.base_twist(model, state.v)
    H = jnp.asarray(model.H, state.v.dtype)
    F = H.T @ (kp_base * e - kd_base * V)
    tau_q = kp_joint * (jnp.asarray(q_ref) - state.q) - kd_joint * state.v[m:]
    return jnp.concatenate([F, tau_q])


# -- uniform faces: controller(params, state, t) -> tau ------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrackingParams:
    """Parameters of a tracking controller: the path and the PD gains."""

    path: MinimumJerk
    kp: jax.Array
    kd: jax.Array


def tracking_controller(model: Model, law: str = "computed_torque", compensate: bool = True, R_nominal=None):
    """``controller(params: TrackingParams, state, t, base_accel=None) -> tau_q`` for ``law`` in
    ``("computed_torque", "augmented_pd")``; ``compensate=False`` ignores the base motion."""
    laws = {"computed_torque": computed_torque, "augmented_pd": augmented_pd}
    if law not in laws:
        raise ValueError(f"law must be one of {sorted(laws)}, got {law!r}")
    fn = laws[law]

    def controller(params: TrackingParams, state: State, t, base_accel=None):
        return fn(model, state, params.path(t), params.kp, params.kd, base_accel, compensate, R_nominal)

    return controller


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ResolvedRateParams:
    """Target point of the end effector, task-space gain (1/s), joint-rate servo bandwidth (1/s) and
    joint-rate limit (rad/s)."""

    target_p: jax.Array
    gain: jax.Array
    kv: jax.Array
    max_rate: jax.Array


def resolved_rate_controller(model: Model, name: str, damping: float = 1e-2):
    """``controller(params: ResolvedRateParams, state, t) -> tau_q`` for a free-floating system
    at zero momentum: :func:`resolved_rate`, then :func:`rate_servo` weighted by the reduced mass
    matrix M_r of eq. (2.87) (kv in 1/s)."""

    def controller(params: ResolvedRateParams, state: State, t=0.0):
        qdot = resolved_rate(model, state, params.target_p, name, params.gain, damping, max_rate=params.max_rate)
        return rate_servo(model, state, qdot, params.kv, space.reduced_mass_matrix(model, state.q))

    return controller


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StationKeepingParams:
    """Reference base pose and joint configuration, and the four PD gains of :func:`station_keeping`."""

    R_ref: jax.Array
    p_ref: jax.Array
    q_ref: jax.Array
    kp_base: jax.Array
    kd_base: jax.Array
    kp_joint: jax.Array
    kd_joint: jax.Array


def station_keeping_controller(model: Model):
    """``controller(params: StationKeepingParams, state, t) -> tau`` (base wrench + joint torques)."""

    def controller(p: StationKeepingParams, state: State, t=0.0):
        return station_keeping(model, state, p.R_ref, p.p_ref, p.q_ref, p.kp_base, p.kd_base, p.kp_joint,
                               p.kd_joint)

    return controller


def to_action(tau, scale):
    """A torque as an environment's normalised action: ``clip(tau / scale, -1, 1)``."""
    return jnp.clip(tau / scale, -1.0, 1.0)
