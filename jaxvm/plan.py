"""Motion planning that leverages the inertial forces of a forced base (thesis sections 3.4-3.5, 4.5-4.6).

The arm moves from ``q0`` to ``q1`` inside a fixed window ``(T0, T1)`` under a base motion, and
the plan minimises the squared required torque (eqs. 3.22-3.25, 4.17) integrated over the *whole*
window (the joints also pay for holding still against the inertial forces)::

    P = int_{T0}^{T1} tau^T D tau + kappa ||D^1/2 Sigma_tau D^1/2||_F dt

with ``tau`` from :func:`jaxvm.forced.required_torque` (perfect tracking, section 3.4).

* :func:`sinusoid_profile`: the seed's joint profiles (eqs. 3.26-3.27), one window
  ``(t_i0, t_i1)`` per joint; :func:`optimise_windows` finds the windows by multi-start Adam
  (jit + vmap over initial guesses; the seed used fmincon).
* Base motion known, assumed static, predicted (AR, :mod:`jaxvm.prediction`), or predicted with
  the variance term of eq. (4.25): Algs. 1-4 of Table 4.1 (:func:`algorithms`), re-planned in a
  receding horizon (section 4.6.5, :func:`receding_horizon`).
* The variance term: the seed propagates the ship-motion uncertainty to the robot by an EKF-style
  linearisation. With perfect tracking the uncertain quantity is the required torque, so we
  linearise tau in the base motion, ``Sigma_tau = J diag(sigma^2) J^T`` with
  ``J = d tau / d (delta theta, delta V, delta Vdot)`` (15 channels: a body-frame attitude
  perturbation, twist and acceleration errors) and ``sigma`` from the AR prediction-error
  variance of each DoF (eq. 4.26, each DoF normal); the twist and acceleration errors use the
  narrow-band approximation ``sigma_V = w_p sigma``, ``sigma_Vdot = w_p^2 sigma`` with ``w_p``
  the DoF's spectral peak. The norm is Frobenius, as eq. (4.25)'s "Euclidean norm of the matrix".
* :func:`optimise_shape`: beyond the seed, the whole trajectory shape. ``q(t) = sinusoid(t) +
  sum_k c_ik phi_k(x)`` with ``phi_k(x) = 64 (x (1 - x))^3 T_k(2x - 1)`` (Chebyshev), x the
  normalised window time: position, velocity and acceleration boundary conditions hold exactly
  for any ``c`` and the seed's family is the subset ``c = 0``. Torque limits enter as quadratic
  penalties. jit + vmap over initial guesses (and over sea states by the caller).

All times are on a uniform planning grid (the base motion's sample times); integrals are
trapezoidal. Eq. (3.26) has a jerk jump at each window edge, so the discretised cost is smooth in
the windows except for kinks where an edge crosses a grid time. Everything is a pure function of
pytrees: jit, vmap and grad apply.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import optax

from jaxvm import dynamics, forced, lie, prediction, waves
from jaxvm.forced import SampledBaseMotion
from jaxvm.model import Model

N_STD = 15  # variance channels: delta theta (3), delta V (6), delta Vdot (6)


# -- joint profiles ----------------------------------------------------------------------------
def sinusoid_profile(t, q0, q1, t0, t1):
    """Eqs. (3.26)-(3.27): ``qdd_i = a_i sin(b_i (t - t_i0))`` on ``(t_i0, t_i1)``, rest outside.

    With ``s = (t - t0) / (t1 - t0)`` clipped to [0, 1]: ``q = q0 + (q1 - q0)(s - sin(2 pi s)/(2 pi))``.
    Returns ``(q, qdot, qddot)``, each shaped like ``q0``; C^2 in t and smooth in (t0, t1).
    """
    T = t1 - t0
    s = jnp.clip((t - t0) / T, 0.0, 1.0)
    dq, ang = q1 - q0, 2 * jnp.pi * s
    return (q0 + dq * (s - jnp.sin(ang) / (2 * jnp.pi)), dq / T * (1 - jnp.cos(ang)),
            dq * 2 * jnp.pi / T**2 * jnp.sin(ang))


def shape_basis(x, n_basis: int):
    """``phi_k(x) = 64 (x (1 - x))^3 T_k(2x - 1)``, k < n_basis: zero value, slope and curvature at
    x = 0 and 1 (the exact boundary conditions of :func:`optimise_shape`)."""
    z = 2 * x - 1
    cheb = [jnp.ones_like(z), z]
    for _ in range(2, n_basis):
        cheb.append(2 * z * cheb[-1] - cheb[-2])
    return 64 * (x * (1 - x)) ** 3 * jnp.stack(cheb[:n_basis], -1)


def shape_profile(t, q0, q1, t0, t1, coeffs, T0, T1):
    """Sinusoid windows plus the shape basis (coeffs (n, K)); (q, qdot, qddot) by forward-mode AD."""

    def q_of(tt):
        x = jnp.clip((tt - T0) / (T1 - T0), 0.0, 1.0)
        return sinusoid_profile(tt, q0, q1, t0, t1)[0] + coeffs @ shape_basis(x, coeffs.shape[-1])

    qd_of = lambda tt: jax.jvp(q_of, (tt,), (jnp.ones_like(tt),))[1]  # noqa: E731
    q, qd = jax.jvp(q_of, (t,), (jnp.ones_like(t),))
    return q, qd, jax.jvp(qd_of, (t,), (jnp.ones_like(t),))[1]


# -- base motions on the planning grid -----------------------------------------------------------
def sample_ship(motion: waves.ShipMotion, times) -> SampledBaseMotion:
    """A :class:`jaxvm.waves.ShipMotion` on the planning grid (exact twists and accelerations)."""
    times = jnp.asarray(times, motion.amplitude.dtype)
    return SampledBaseMotion(times, *waves.sample_motion(motion, times))


def static_base(times) -> SampledBaseMotion:
    """Case (b): the base assumed static and level."""
    times = jnp.asarray(times)
    n = times.shape[0]
    return SampledBaseMotion(times, jnp.broadcast_to(jnp.eye(3, dtype=times.dtype), (n, 3, 3)),
                             jnp.zeros((n, 3), times.dtype), jnp.zeros((n, 6), times.dtype),
                             jnp.zeros((n, 6), times.dtype))


def eta_motion(times, eta) -> SampledBaseMotion:
    """Base motion from sampled ``eta = (surge, sway, heave, roll, pitch, yaw)`` (T, 6):
    ``R = Rz Ry Rx``, ``p = eta[:3]``, twists and accelerations by central differences on SE(3)."""
    return forced.from_poses(times, lie.euler_zyx_to_rot(eta[:, 3:]), eta[:, :3])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Prediction:
    """Predicted base motion on the planning grid and the std of its 15 error channels (T, 15)."""

    base: SampledBaseMotion
    std: jax.Array


def prediction_error_std(motion: waves.ShipMotion, dt: float, n_steps: int, t_end=0.0, record_s: float = 120.0,
                         n_history: int = 400, order: int = 20, n_samples: int = 40):
    """Empirical AR prediction-error std against horizon per DoF (the analogue of Fig. 4.5), from
    the ``record_s`` seconds of measured ``eta`` before ``t_end``: (n_steps, 6), row h-1 = h steps."""
    n = int(round(record_s / dt))
    rec_t = t_end + dt * (jnp.arange(n) - (n - 1))
    rec = jax.vmap(lambda s: waves.motion_eta(motion, s)[0])(rec_t)
    return prediction.error_std_vs_horizon(rec, dt, n_steps, "ar", order, window=n_history,
                                           n_samples=n_samples).std


def predict_base(motion: waves.ShipMotion, times, t_now, horizon, err_std=None, n_history: int = 400,
                 order: int = 20, taper_s=1.0) -> Prediction:
    """What the planner knows at ``t_now`` (section 4.6.3): ``eta`` measured up to ``t_now`` (the
    last ``n_history`` grid samples fit an AR(``order``) per DoF, eqs. 4.7-4.10), predicted after it.
    Predictions are trusted for ``horizon`` seconds, then tapered (cosine, ``taper_s``) to the
    history's mean attitude at rest. ``times`` is the uniform planning grid; ``t_now`` must lie on it.
    The error std per DoF and horizon is ``err_std`` (n, 6) (:func:`prediction_error_std`), or
    the AR model's own variance if ``None``.
    """
    dt, n = times[1] - times[0], times.shape[0]
    hist_t = t_now + dt * (jnp.arange(n_history) - (n_history - 1))
    hist = jax.vmap(lambda s: waves.motion_eta(motion, s)[0])(hist_t)  # (n_history, 6)
    mean, var = prediction.ar_predict(prediction.ar_fit(hist, order), hist, n)  # (n, 6) at t_now + k dt
    k = jnp.clip(jnp.round((times - t_now) / dt).astype(int) - 1, 0, n - 1)
    ahead = times - t_now
    trust = jnp.where(ahead <= horizon, 1.0, 0.5 * (1 + jnp.cos(jnp.pi * jnp.clip((ahead - horizon) / taper_s, 0, 1))))
    rest = jnp.mean(hist, 0)
    past = jax.vmap(lambda s: waves.motion_eta(motion, s)[0])(times)
    eta = jnp.where((ahead <= 0)[:, None], past, rest + trust[:, None] * (mean[k] - rest))
    w_p = jax.vmap(lambda y: prediction.spectral_peaks(y, dt, 1)[0], in_axes=1)(hist)  # (6,)
    sig = jnp.sqrt(var[k]) if err_std is None else err_std[k]
    sig = jnp.where((ahead <= 0)[:, None], 0.0, sig)  # (n, 6): surge..yaw
    lin, ang = sig[:, :3], sig[:, 3:]
    std = jnp.concatenate([ang, w_p[:3] * lin, w_p[3:] * ang, w_p[:3] ** 2 * lin, w_p[3:] ** 2 * ang], -1)
    return Prediction(eta_motion(times, eta), std)


# -- cost ----------------------------------------------------------------------------------------
def _trapezoid_weights(times, t_from):
    dt = jnp.diff(times)
    w = jnp.zeros_like(times).at[1:].add(0.5 * dt).at[:-1].add(0.5 * dt)
    return w * (times >= t_from - 1e-9)


def _perturbed_torque(model, R, p, V, Vdot, q, qd, qdd, delta):
    """Required torque with the base perturbed by delta = (d theta (body), dV, dVdot) (15,)."""
    Rp = R @ lie.so3_exp(delta[:3])
    return forced.required_torque(model, (Rp, p, V + delta[3:9], Vdot + delta[9:]), None, q, qd, qdd).total


def torque_jacobian(model: Model, R, p, V, Vdot, q, qd, qdd):
    """``J = d tau / d (delta theta, delta V, delta Vdot)`` (n, 15) of :func:`_perturbed_torque` at 0.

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
    that coarser grid; it dominates the cost of a step, the torque term keeps the full grid)."""
    D = jnp.asarray(D)
    Dm = jnp.diag(D) if D.ndim == 1 else D
    t_from = base.t[0] if t_from is None else t_from
    w = _trapezoid_weights(base.t, t_from)
    tau = torque_series(model, base, q, qd, qdd).total
    total = jnp.sum(w * jnp.einsum("ti,ij,tj->t", tau, Dm, tau))
    if std is not None:
        Dh = jnp.sqrt(jnp.diagonal(Dm))

        def var_term(R, p, V, Vdot, a, b, c, s):
            L = Dh[:, None] * torque_jacobian(model, R, p, V, Vdot, a, b, c) * s[None, :]
            return _safe_norm(L @ L.T)

        sub = slice(None, None, var_stride)
        args = [x[sub] for x in (base.R, base.p, base.V, base.Vdot, q, qd, qdd, std)]
        total = total + kappa * jnp.sum(_trapezoid_weights(base.t[sub], t_from) * jax.vmap(var_term)(*args))
    if tau_max is not None:
        excess = jax.nn.relu(jnp.abs(tau) - tau_max)
        total = total + limit_weight * jnp.sum(w * jnp.einsum("ti,i->t", excess**2, jnp.diagonal(Dm)))
    return total


def window_profiles(times, q0, q1, t0, t1):
    return jax.vmap(lambda t: sinusoid_profile(t, q0, q1, t0, t1))(times)


def window_cost(model, base, q0, q1, t0, t1, D, std=None, kappa=0.0, t_from=None, var_stride: int = 1):
    """The seed's cost (eqs. 3.25, 4.17, 4.25) of the sinusoid windows (t0, t1) (n,)."""
    return trajectory_cost(model, base, *window_profiles(base.t, q0, q1, t0, t1), D, std, kappa, t_from,
                           var_stride=var_stride)


def evaluate(model: Model, base: SampledBaseMotion, q, qd, qdd, D):
    """Torque cost ``int tau^T D tau dt`` on the true base motion, the per-joint max |tau| and the
    per-joint ``int tau_i^2 dt``; also the torque series (T, n)."""
    tau = torque_series(model, base, q, qd, qdd).total
    w = _trapezoid_weights(base.t, base.t[0])
    D = jnp.asarray(D)
    Dm = jnp.diag(D) if D.ndim == 1 else D
    return dict(cost=jnp.sum(w * jnp.einsum("ti,ij,tj->t", tau, Dm, tau)), max_tau=jnp.max(jnp.abs(tau), 0),
                sq_tau=jnp.sum(w[:, None] * tau**2, 0), tau=tau)


# -- optimisers ------------------------------------------------------------------------------------
def adam_best(loss, x0, steps: int, lr: float):
    """Adam from each row of x0 (vmap); returns the best point seen and its loss, per row."""
    opt = optax.adam(lr)
    vg = jax.value_and_grad(loss)

    def run(x):
        def body(carry, _):
            x, st, best_x, best_f = carry
            f, g = vg(x)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            better = f < best_f
            best_x, best_f = jnp.where(better, x, best_x), jnp.where(better, f, best_f)
            upd, st = opt.update(g, st, x)
            return (optax.apply_updates(x, upd), st, best_x, best_f), None

        init = (x, opt.init(x), x, jnp.asarray(jnp.inf, x.dtype))
        (x, _, best_x, best_f), _ = jax.lax.scan(body, init, None, length=steps)
        f = loss(x)
        return jnp.where(f < best_f, x, best_x), jnp.minimum(f, best_f)

    return jax.vmap(run)(x0)


def windows_from_params(u, lo, T1, min_duration):
    """Unconstrained (2n,) -> windows with ``lo <= t0``, ``t0 + min_duration <= t1 <= T1``."""
    a, b = jnp.split(u, 2)
    t0 = lo + (T1 - lo - min_duration) * jax.nn.sigmoid(a)
    return t0, t0 + min_duration + (T1 - t0 - min_duration) * jax.nn.sigmoid(b)


def params_from_windows(t0, t1, lo, T1, min_duration, clip=4.0):
    """Inverse of :func:`windows_from_params` (logits clipped to +-clip)."""
    logit = lambda x: jnp.clip(jnp.log(x) - jnp.log1p(-x), -clip, clip)  # noqa: E731
    f0 = jnp.clip((t0 - lo) / (T1 - lo - min_duration), 1e-6, 1 - 1e-6)
    f1 = jnp.clip((t1 - t0 - min_duration) / jnp.maximum(T1 - t0 - min_duration, 1e-9), 1e-6, 1 - 1e-6)
    return jnp.concatenate([logit(f0), logit(f1)])


def initial_window_params(key, n_starts: int, lo, T1, min_duration):
    """(n_starts, 2n) window parameters: random windows in ``[lo, T1]`` of at least ``min_duration``,
    the first one the baseline's (every window from ``lo`` to ``T1``)."""
    n = lo.shape[0]
    k0, k1 = jax.random.split(key)
    start = jax.random.uniform(k0, (n_starts, n), minval=lo, maxval=T1 - min_duration)
    dur = min_duration + (T1 - start - min_duration) * jax.random.uniform(k1, (n_starts, n))
    u0 = jax.vmap(lambda a, b: params_from_windows(a, a + b, lo, T1, min_duration))(start, dur)
    return u0.at[0].set(params_from_windows(lo, jnp.full(n, T1), lo, T1, min_duration))  # baseline guess


@functools.partial(jax.jit, static_argnames=("n_starts", "steps", "var_stride"))
def optimise_windows(model: Model, base: SampledBaseMotion, q0, q1, D, key, std=None, kappa=0.0,
                     T0=None, T1=None, t_from=None, fixed_t0=None, fixed_t1=None, free=None,
                     min_duration=1.0, n_starts: int = 16, steps: int = 200, lr: float = 0.1, init=None,
                     var_stride: int = 1):
    """Sinusoid windows minimising eq. (4.17) (``std=None``) or (4.25) under ``base``.

    Multi-start Adam over ``n_starts`` guesses (the baseline full-window guess among them). For
    re-planning, joints with ``free[i] = False`` keep ``(fixed_t0[i], fixed_t1[i])`` and free
    joints start no earlier than ``t_from``. ``init``: optional extra starting windows
    ``(t0s, t1s)``, each (k, n) (e.g. other plans: the result is then at least as good as each).
    ``var_stride``: see :func:`trajectory_cost`. Returns ``(t0, t1, cost)``.
    """
    n = q0.shape[0]
    T0 = base.t[0] if T0 is None else T0
    T1 = base.t[-1] if T1 is None else T1
    t_from = T0 if t_from is None else t_from
    free = jnp.ones(n, bool) if free is None else free
    fixed_t0 = jnp.full(n, T0) if fixed_t0 is None else fixed_t0
    fixed_t1 = jnp.full(n, T1) if fixed_t1 is None else fixed_t1
    lo = jnp.where(free, t_from, T0) * jnp.ones(n)

    def windows(u):
        t0, t1 = windows_from_params(u, lo, T1, min_duration)
        return jnp.where(free, t0, fixed_t0), jnp.where(free, t1, fixed_t1)

    def loss(u):
        return window_cost(model, base, q0, q1, *windows(u), D, std, kappa, t_from, var_stride)

    u0 = initial_window_params(key, n_starts, lo, T1, min_duration)
    if init is not None:
        extra = jax.vmap(lambda a, b: params_from_windows(a, b, lo, T1, min_duration, clip=30.0))(*init)
        u0 = jnp.concatenate([u0, extra])
    u, f = adam_best(loss, u0, steps, lr)
    best = jnp.argmin(f)
    t0, t1 = windows(u[best])
    return t0, t1, f[best]


@functools.partial(jax.jit, static_argnames=("n_basis", "n_starts", "steps"))
def optimise_shape(model: Model, base: SampledBaseMotion, q0, q1, D, key, t0_init, t1_init, n_basis: int = 8,
                   n_starts: int = 8, steps: int = 300, lr: float = 0.03, min_duration=1.0, tau_max=None,
                   limit_weight=100.0, init_scale=0.05, q_min=None, q_max=None, q_limit_weight=1e3):
    """Full-shape optimisation (beyond the seed): windows and basis coefficients together.

    Guesses: the given windows with ``c = 0`` (so the result is never worse than them) and
    ``n_starts - 1`` random coefficient perturbations (``init_scale`` rad or m). Joint limits
    ``q_min``/``q_max`` (n,) enter as ``q_limit_weight int |violation|^2 dt`` (a free shape may
    otherwise swing a rail carriage past its ends). Returns ``(t0, t1, coeffs (n, n_basis),
    cost)``; ``cost`` includes the penalties.
    """
    n = q0.shape[0]
    T0, T1 = base.t[0], base.t[-1]
    lo = jnp.full(n, T0)

    def unpack(x):
        t0, t1 = windows_from_params(x[:2 * n], lo, T1, min_duration)
        return t0, t1, x[2 * n:].reshape(n, n_basis)

    def loss(x):
        t0, t1, c = unpack(x)
        prof = jax.vmap(lambda t: shape_profile(t, q0, q1, t0, t1, c, T0, T1))(base.t)
        cost = trajectory_cost(model, base, *prof, D, tau_max=tau_max, limit_weight=limit_weight)
        lo_q = -jnp.inf if q_min is None else q_min
        hi_q = jnp.inf if q_max is None else q_max
        excess = jax.nn.relu(prof[0] - hi_q) + jax.nn.relu(lo_q - prof[0])
        return cost + q_limit_weight * jnp.sum(_trapezoid_weights(base.t, T0)[:, None] * excess**2)

    u = params_from_windows(t0_init, t1_init, lo, T1, min_duration, clip=30.0)
    c0 = init_scale * jax.random.normal(key, (n_starts, n * n_basis)) * (jnp.arange(n_starts) > 0)[:, None]
    x0 = jnp.concatenate([jnp.broadcast_to(u, (n_starts, 2 * n)), c0], -1)
    x, f = adam_best(loss, x0, steps, lr)
    best = jnp.argmin(f)
    t0, t1, c = unpack(x[best])
    return t0, t1, c, f[best]


# -- the four algorithms of Table 4.1 ---------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("n_replans", "with_variance", "n_starts", "steps", "n_history",
                                             "order", "var_stride"))
def receding_horizon(model: Model, motion: waves.ShipMotion, times, q0, q1, D, key, horizon, interval,
                     n_replans: int, err_std=None, with_variance: bool = False, kappa=10.0, n_starts: int = 16,
                     steps: int = 200, lr: float = 0.1, min_duration=1.0, n_history: int = 400, order: int = 20,
                     var_stride: int = 1, init=None):
    """Receding-horizon re-planning on predictions (section 4.6.5; Algs. 3 and 4 of Table 4.1).

    At ``t_j = T0 + j interval`` (j < n_replans, and only while ``t_j < T1``) the base motion is
    predicted from the measured past (:func:`predict_base`, trusted for ``horizon`` s, error std
    ``err_std``) and the windows of the joints that have not started yet are re-optimised over
    ``[t_j, T1]`` (eq. 4.17, or eq. 4.25 ``with_variance``); joints already moving keep their
    windows. ``horizon`` and ``interval`` may be traced: one compiled function serves every horizon
    (``n_replans`` is then the most any of them needs; re-plans past ``T1`` are skipped).
    ``init``: extra starting windows ``(t0s, t1s)`` (k, n) for every re-plan (e.g. Alg. 3's plan
    as a warm start of Alg. 4). Returns the final ``(t0, t1)``.
    """
    n = q0.shape[0]
    T0, T1 = times[0], times[-1]

    def replan(carry, j):
        t0, t1, key = carry
        key, sub = jax.random.split(key)
        t_now = T0 + j * interval

        def plan_now():
            pred = predict_base(motion, times, t_now, horizon, err_std, n_history, order)
            free = t0 >= t_now - 1e-9

            def optimise(std):
                return optimise_windows(model, pred.base, q0, q1, D, sub, std, kappa, T0, T1, t_now, t0, t1, free,
                                        min_duration, n_starts, steps, lr, init, var_stride)[:2]

            return optimise(pred.std if with_variance else None)

        return (*jax.lax.cond(t_now < T1, plan_now, lambda: (t0, t1)), key), None

    carry = (jnp.full(n, T0), jnp.full(n, T1), key)
    (t0, t1, _), _ = jax.lax.scan(replan, carry, jnp.arange(n_replans))
    return t0, t1


ALGORITHMS = ("baseline", "static", "known", "predicted", "predicted+variance")
