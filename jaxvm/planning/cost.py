"""The planners' cost: the squared required torque of a joint path under a sampled base motion
(thesis eqs. 3.22-3.25, 4.17), with the variance term of eq. (4.25).

With perfect tracking (section 3.4) the torque is :func:`jaxvm.forced.required_torque`. The seed
propagates the ship-motion uncertainty to the robot by an EKF-style linearisation; here the
uncertain quantity is the required torque, linearised in the base motion,
``Sigma_tau = J diag(sigma^2) J^T`` with ``J = d tau / d (delta theta, delta V, delta Vdot)`` (15
channels: a body-frame attitude perturbation, twist and acceleration errors; :func:`torque_jacobian`)
and ``sigma`` from :func:`jaxvm.planning.predict_base`. The norm is Frobenius, as eq. (4.25)'s
"Euclidean norm of the matrix". All times are on a uniform grid; integrals are trapezoidal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvm import dynamics, forced, lie
from jaxvm.forced import SampledBaseMotion
from jaxvm.model import Model
from jaxvm.planning.paths import seed_path


def trapezoid_weights(times, t_from):
    """Trapezoid-rule weights (T,) on the grid ``times``, zero before ``t_from``."""
    dt = jnp.diff(times)
    w = jnp.zeros_like(times).at[1:].add(0.5 * dt).at[:-1].add(0.5 * dt)
    return w * (times >= t_from - 1e-9)


def perturbed_torque(model: Model, R, p, V, Vdot, q, qd, qdd, delta):
    """Required torque with the base perturbed by delta = (d theta (body), dV, dVdot) (15,)."""
    Rp = R @ lie.so3_exp(delta[:3])
    return forced.required_torque(model, (Rp, p, V + delta[3:9], Vdot + delta[9:]), None, q, qd, qdd).total


def torque_jacobian(model: Model, R, p, V, Vdot, q, qd, qdd):
    """``J = d tau / d (delta theta, delta V, delta Vdot)`` (n, 15) of :func:`perturbed_torque` at 0.

    tau is linear in ``Vdot`` with coefficient ``M_qV`` (eq. 3.24), and gravity enters the RNEA
    as the base acceleration ``-R^T g``; a body-frame attitude error turns ``R^T g`` by
    ``hat(R^T g) delta theta``, so its columns are ``-M_qV[:, :3] hat(R^T g)``. Only the twist
    columns need forward-mode AD (6 tangents instead of 15)."""
    MqV = dynamics.mass_matrix(model, q)[6:, :6]
    JV = jax.jacfwd(lambda x: forced.required_torque(model, (R, p, x, Vdot), None, q, qd, qdd).total)(V)
    gb = R.T @ model.gravity.astype(R.dtype)
    return jnp.concatenate([-MqV[:, :3] @ lie.hat(gb), JV, MqV], -1)


def _safe_norm(x):
    sq = jnp.sum(x * x)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def torque_series(model: Model, base: SampledBaseMotion, q, qd, qdd):
    """Required torques (T, n) along a sampled joint trajectory (T, n) under a sampled base."""
    fn = lambda R, p, V, Vdot, a, b, c: forced.required_torque(model, (R, p, V, Vdot), None, a, b, c)  # noqa: E731
    return jax.vmap(fn)(base.R, base.p, base.V, base.Vdot, q, qd, qdd)


def trajectory_cost(model: Model, base: SampledBaseMotion, q, qd, qdd, D, std=None, kappa=0.0, t_from=None,
                    tau_max=None, limit_weight=100.0, var_stride: int = 1):
    """Eq. (4.25) on the grid: ``sum_k w_k (tau_k^T D tau_k + kappa ||D^1/2 Sigma_tau,k D^1/2||_F)``,
    plus ``limit_weight sum_k w_k sum_i D_ii relu(|tau_ik| - tau_max_i)^2`` when ``tau_max`` is given.
    Only grid times ``>= t_from`` count (receding horizon: the past is sunk). ``var_stride`` > 1
    integrates the variance term on every ``var_stride``-th grid time only (trapezoid weights of
    that coarser grid; the variance term dominates the cost of an evaluation, the torque term keeps
    the full grid)."""
    D = jnp.asarray(D)
    Dm = jnp.diag(D) if D.ndim == 1 else D
    t_from = base.t[0] if t_from is None else t_from
    w = trapezoid_weights(base.t, t_from)
    tau = torque_series(model, base, q, qd, qdd).total
    total = jnp.sum(w * jnp.einsum("ti,ij,tj->t", tau, Dm, tau))
    if std is not None:
        Dh = jnp.sqrt(jnp.diagonal(Dm))

        def var_term(R, p, V, Vdot, a, b, c, s):
            L = Dh[:, None] * torque_jacobian(model, R, p, V, Vdot, a, b, c) * s[None, :]
            return _safe_norm(L @ L.T)

        sub = slice(None, None, var_stride)
        args = [x[sub] for x in (base.R, base.p, base.V, base.Vdot, q, qd, qdd, std)]
        total = total + kappa * jnp.sum(trapezoid_weights(base.t[sub], t_from) * jax.vmap(var_term)(*args))
    if tau_max is not None:
        excess = jax.nn.relu(jnp.abs(tau) - tau_max)
        total = total + limit_weight * jnp.sum(w * jnp.einsum("ti,i->t", excess**2, jnp.diagonal(Dm)))
    return total


def window_cost(model, base, q0, q1, t0, t1, D, std=None, kappa=0.0, t_from=None, var_stride: int = 1):
    """The seed's cost (eqs. 3.25, 4.17, 4.25) of the sinusoid windows (t0, t1) (n,)."""
    return trajectory_cost(model, base, *seed_path(q0, q1, t0, t1).sample(base.t), D, std, kappa, t_from,
                           var_stride=var_stride)


def evaluate(model: Model, base: SampledBaseMotion, q, qd, qdd, D):
    """Torque cost ``int tau^T D tau dt`` on the true base motion, the per-joint max |tau| and the
    per-joint ``int tau_i^2 dt``; also the torque series (T, n)."""
    tau = torque_series(model, base, q, qd, qdd).total
    w = trapezoid_weights(base.t, base.t[0])
    D = jnp.asarray(D)
    Dm = jnp.diag(D) if D.ndim == 1 else D
    return dict(cost=jnp.sum(w * jnp.einsum("ti,ij,tj->t", tau, Dm, tau)), max_tau=jnp.max(jnp.abs(tau), 0),
                sq_tau=jnp.sum(w[:, None] * tau**2, 0), tau=tau)
