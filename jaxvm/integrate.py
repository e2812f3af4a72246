"""Time integration on the group (DESIGN.md data flow; paper section 5.3's structure-preserving
integration, Munthe-Kaas 1998).

The state evolves as ``g_0b' = g_0b (H V~)^``, ``q' = qdot``, ``v' = forward_dynamics``. Integrators:

* ``"euler"``: semi-implicit Lie-Euler: v+ = v + h vdot, g+ = g exp(h H V~+), q+ = q + h qdot+.
* ``"rkmk4"`` (alias ``"rk4"``): Runge-Kutta-Munthe-Kaas 4 in exponential coordinates
  g = g_n exp(xi), xi' = dexp^-1_{-xi}(V) (right trivialisation; truncated after the ad^2 term,
  enough for order 4), classical RK4 on (xi, q, v).
* ``"cf4"``: the commutator-free 4th-order method of Celledoni, Marthinsen and Owren (2003),
  written in right-acting form: its stage and update exponentials multiply g from the right, in
  the reverse order of the left-acting original (g' = g V^ is h' = -V^ h for h = g^-1).

Observed global orders (tests/test_integrate.py): 1 for euler, 4 for rkmk4, cf4 and rk4_quaternion
(and 4 for rk4_euler_zyx on motions that stay away from pitch +-90 degrees).

Baselines on the same dynamics, for comparison (the body-frame velocity equations are identical;
only the attitude kinematics differ):

* ``"rk4_euler_zyx"``: classical RK4 on (eta, q, nu) with eta' = J(eta) nu (eqs. 2.39-2.42),
  singular at pitch +-90 degrees. The state keeps R, so the angles are re-extracted from R at the
  start of every step: only the steps that pass near the singularity lose accuracy (an O(1e-2)
  attitude error per crossing at h = 0.01 in the tests, against 1e-10 for RKMK4).
* ``"rk4_quaternion"``: classical RK4 on (p, quaternion, q, nu) with renormalisation.

``g_0b`` always stays on SE(3): every Lie-group update is a product with an exponential.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvm import dynamics, kinematics, lie
from jaxvm.model import Model, State

INTEGRATORS = ("euler", "rk4", "rkmk4", "cf4", "rk4_euler_zyx", "rk4_quaternion")


def _accel(dyn, model, R, p, q, v, tau, f_ext):
    return dyn(model, State(R=R, p=p, q=q, v=v), tau, f_ext)


def _rigid_body(model, state, tau, f_ext):
    return dynamics.forward_dynamics(model, state, tau, f_ext)


def _right_exp(R, p, xi):
    dR, dp = lie.se3_exp(xi)
    return lie.compose(R, p, dR, dp)


def _step_euler(model, s, tau, dt, f_ext, dyn):
    vdot = _accel(dyn, model, s.R, s.p, s.q, s.v, tau, f_ext)
    v = s.v + dt * vdot
    R, p = _right_exp(s.R, s.p, dt * kinematics.base_twist(model, v))
    return State(R=R, p=p, q=s.q + dt * v[model.m:], v=v)


def _step_rkmk4(model, s, tau, dt, f_ext, dyn):
    m = model.m

    def f(xi, q, v):
        # g = g0 exp(xi) with g' = g V^ gives xi' = dexp^-1_{-xi}(V) (right trivialisation):
        # xi' = V + 1/2 [xi, V] + 1/12 [xi, [xi, V]] + O(xi^4). lie.dexp_inv is the left-trivialised
        # dexp^-1_xi (for g' = V^ g), hence the argument -xi; with +xi the method is only 2nd order.
        R, p = _right_exp(s.R, s.p, xi)
        return (lie.dexp_inv(-xi, kinematics.base_twist(model, v)), v[m:],
                _accel(dyn, model, R, p, q, v, tau, f_ext))

    xi0 = jnp.zeros(6, s.v.dtype)
    # first stage at xi = 0: exp(0) = I and dexp^-1_0 = I, written out (XLA keeps float x * 0)
    k1 = (kinematics.base_twist(model, s.v), s.v[m:], _accel(dyn, model, s.R, s.p, s.q, s.v, tau, f_ext))
    k2 = f(*(y + 0.5 * dt * k for y, k in zip((xi0, s.q, s.v), k1, strict=False)))
    k3 = f(*(y + 0.5 * dt * k for y, k in zip((xi0, s.q, s.v), k2, strict=False)))
    k4 = f(*(y + dt * k for y, k in zip((xi0, s.q, s.v), k3, strict=False)))
    xi, q, v = (y + dt / 6 * (a + 2 * b + 2 * c + d)
                for y, a, b, c, d in zip((xi0, s.q, s.v), k1, k2, k3, k4, strict=False))
    R, p = _right_exp(s.R, s.p, xi)
    return State(R=R, p=p, q=q, v=v)


def _step_cf4(model, s, tau, dt, f_ext, dyn):
    m = model.m

    def f(R, p, q, v):
        return kinematics.base_twist(model, v), v[m:], _accel(dyn, model, R, p, q, v, tau, f_ext)

    V1, qd1, a1 = f(s.R, s.p, s.q, s.v)
    R2, p2 = _right_exp(s.R, s.p, 0.5 * dt * V1)
    V2, qd2, a2 = f(R2, p2, s.q + 0.5 * dt * qd1, s.v + 0.5 * dt * a1)
    R3, p3 = _right_exp(s.R, s.p, 0.5 * dt * V2)
    V3, qd3, a3 = f(R3, p3, s.q + 0.5 * dt * qd2, s.v + 0.5 * dt * a2)
    R4, p4 = _right_exp(R2, p2, dt * V3 - 0.5 * dt * V1)
    V4, qd4, a4 = f(R4, p4, s.q + dt * qd3, s.v + dt * a3)
    # Right-acting form of CF4: g+ = g exp(h/12 (3V1+2V2+2V3-V4)) exp(h/12 (-V1+2V2+2V3+3V4)).
    R, p = _right_exp(s.R, s.p, dt / 12 * (3 * V1 + 2 * V2 + 2 * V3 - V4))
    R, p = _right_exp(R, p, dt / 12 * (-V1 + 2 * V2 + 2 * V3 + 3 * V4))
    q = s.q + dt / 6 * (qd1 + 2 * qd2 + 2 * qd3 + qd4)
    v = s.v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return State(R=R, p=p, q=q, v=v)


def euler_rate_matrix(theta):
    """T_Theta of eq. (2.42) (zyx): Theta' = T_Theta(Theta) w_b; undefined at pitch +-90 deg."""
    phi, th = theta[0], theta[1]
    sp, cp, tt, ct = jnp.sin(phi), jnp.cos(phi), jnp.tan(th), jnp.cos(th)
    return jnp.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])


def _classical_rk4(fun, y, dt):
    k1 = fun(y)
    k2 = fun(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dt * b, y, k1))
    k3 = fun(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dt * b, y, k2))
    k4 = fun(jax.tree_util.tree_map(lambda a, b: a + dt * b, y, k3))
    return jax.tree_util.tree_map(
        lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), y, k1, k2, k3, k4)


def _step_rk4_euler_zyx(model, s, tau, dt, f_ext, dyn):
    m = model.m

    def fun(y):
        p, theta, q, v = y
        R = lie.euler_zyx_to_rot(theta)
        V = kinematics.base_twist(model, v)
        return (R @ V[:3], euler_rate_matrix(theta) @ V[3:], v[m:],
                _accel(dyn, model, R, p, q, v, tau, f_ext))

    p, theta, q, v = _classical_rk4(fun, (s.p, lie.rot_to_euler_zyx(s.R), s.q, s.v), dt)
    return State(R=lie.euler_zyx_to_rot(theta), p=p, q=q, v=v)


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _step_rk4_quaternion(model, s, tau, dt, f_ext, dyn):
    m = model.m

    def fun(y):
        p, quat, q, v = y
        R = lie.quat_to_rot(quat)
        V = kinematics.base_twist(model, v)
        dquat = 0.5 * _quat_mul(quat, jnp.concatenate([jnp.zeros(1, v.dtype), V[3:]]))
        return R @ V[:3], dquat, v[m:], _accel(dyn, model, R, p, q, v, tau, f_ext)

    p, quat, q, v = _classical_rk4(fun, (s.p, lie.rot_to_quat(s.R), s.q, s.v), dt)
    return State(R=lie.quat_to_rot(quat / jnp.linalg.norm(quat)), p=p, q=q, v=v)


_STEPPERS = {
    "euler": _step_euler,
    "rk4": _step_rkmk4,
    "rkmk4": _step_rkmk4,
    "cf4": _step_cf4,
    "rk4_euler_zyx": _step_rk4_euler_zyx,
    "rk4_quaternion": _step_rk4_quaternion,
}


def step(model: Model, state: State, tau, dt, integrator: str = "rkmk4", f_ext=None,
         dynamics=None) -> State:
    """Advance one step of length dt under generalised forces tau (held constant in the step).

    ``dynamics(model, state, tau, f_ext) -> vdot`` replaces the rigid-body
    :func:`jaxvm.forward_dynamics` (e.g. :func:`jaxvm.hydro.forward_dynamics` with its
    parameters bound); it is evaluated at every stage of the integrator.
    """
    if integrator not in _STEPPERS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    dyn = _rigid_body if dynamics is None else dynamics
    return _STEPPERS[integrator](model, state, jnp.asarray(tau, state.v.dtype), dt, f_ext, dyn)


def rollout(model: Model, state: State, taus, dt, integrator: str = "rkmk4", f_ext=None, dynamics=None):
    """Integrate over a sequence of generalised forces ``taus`` (T, m+n) with ``lax.scan``.

    Returns the final state and the stacked trajectory (each leaf with a leading T axis) of the
    states *after* each step.
    """

    def body(s, tau):
        s2 = step(model, s, tau, dt, integrator, f_ext, dynamics)
        return s2, s2

    return jax.lax.scan(body, state, taus)
