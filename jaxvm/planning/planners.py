"""The planners: the seed's windows (Algs. 1-4 of Table 4.1, receding horizon) and the full shape.

* :func:`optimise_windows`: sinusoid windows (eqs. 3.26-3.27, one per joint) minimising eq. (4.17)
  or, with the variance term, eq. (4.25), by multi-start Adam (:func:`jaxvm.planning.minimise`;
  the seed used fmincon).
* :func:`receding_horizon`: re-planning on AR predictions (section 4.6.5; Algs. 3 and 4).
* :func:`optimise_shape`: beyond the seed, windows and the shape coefficients of
  :class:`jaxvm.planning.WindowedPath` together; the seed's family is the subset ``coef = 0``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxvm import waves
from jaxvm.forced import SampledBaseMotion
from jaxvm.model import Model
from jaxvm.planning.base import predict_base
from jaxvm.planning.cost import trajectory_cost, trapezoid_weights, window_cost
from jaxvm.planning.optimise import Optimizer, minimise
from jaxvm.planning.paths import initial_window_params, params_from_windows, seed_path, windows_from_params

ALGORITHMS = ("baseline", "static", "known", "predicted", "predicted+variance")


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
    ``var_stride``: see :func:`jaxvm.planning.trajectory_cost`. Returns ``(t0, t1, cost)``.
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
    u, f = minimise(loss, u0, steps, Optimizer("adam", lr))
    best = jnp.argmin(f)
    t0, t1 = windows(u[best])
    return t0, t1, f[best]


@functools.partial(jax.jit, static_argnames=("n_basis", "n_starts", "steps"))
def optimise_shape(model: Model, base: SampledBaseMotion, q0, q1, D, key, t0_init, t1_init, n_basis: int = 8,
                   n_starts: int = 8, steps: int = 300, lr: float = 0.03, min_duration=1.0, tau_max=None,
                   limit_weight=100.0, init_scale=0.05, q_min=None, q_max=None, q_limit_weight=1e3):
    """Full-shape optimisation (beyond the seed): windows and basis coefficients together.

    The path is the seed's sinusoid windows plus ``n_basis`` shape terms over the whole grid
    (:func:`jaxvm.planning.seed_path`): position, velocity and acceleration boundary conditions
    hold exactly for any coefficients. Torque limits enter as quadratic penalties. Guesses: the
    given windows with ``coef = 0`` (so the result is never worse than them) and ``n_starts - 1``
    random coefficient perturbations (``init_scale`` rad or m). Joint limits ``q_min``/``q_max``
    (n,) enter as ``q_limit_weight int |violation|^2 dt`` (a free shape may otherwise swing a rail
    carriage past its ends). Returns ``(t0, t1, coef (n, n_basis), cost)``; ``cost`` includes the
    penalties.
    """
    n = q0.shape[0]
    T0, T1 = base.t[0], base.t[-1]
    lo = jnp.full(n, T0)

    def unpack(x):
        t0, t1 = windows_from_params(x[:2 * n], lo, T1, min_duration)
        return t0, t1, x[2 * n:].reshape(n, n_basis)

    def loss(x):
        t0, t1, c = unpack(x)
        prof = seed_path(q0, q1, t0, t1, c, T0, T1).sample(base.t)
        cost = trajectory_cost(model, base, *prof, D, tau_max=tau_max, limit_weight=limit_weight)
        lo_q = -jnp.inf if q_min is None else q_min
        hi_q = jnp.inf if q_max is None else q_max
        excess = jax.nn.relu(prof[0] - hi_q) + jax.nn.relu(lo_q - prof[0])
        return cost + q_limit_weight * jnp.sum(trapezoid_weights(base.t, T0)[:, None] * excess**2)

    u = params_from_windows(t0_init, t1_init, lo, T1, min_duration, clip=30.0)
    c0 = init_scale * jax.random.normal(key, (n_starts, n * n_basis)) * (jnp.arange(n_starts) > 0)[:, None]
    x0 = jnp.concatenate([jnp.broadcast_to(u, (n_starts, 2 * n)), c0], -1)
    x, f = minimise(loss, x0, steps, Optimizer("adam", lr))
    best = jnp.argmin(f)
    t0, t1, c = unpack(x[best])
    return t0, t1, c, f[best]


@functools.partial(jax.jit, static_argnames=("n_replans", "with_variance", "n_starts", "steps", "n_history",
                                             "order", "var_stride"))
def receding_horizon(model: Model, motion: waves.ShipMotion, times, q0, q1, D, key, horizon, interval,
                     n_replans: int, err_std=None, with_variance: bool = False, kappa=10.0, n_starts: int = 16,
                     steps: int = 200, lr: float = 0.1, min_duration=1.0, n_history: int = 400, order: int = 20,
                     var_stride: int = 1, init=None):
    """Receding-horizon re-planning on predictions (section 4.6.5; Algs. 3 and 4 of Table 4.1).

    At ``t_j = T0 + j interval`` (j < n_replans, and only while ``t_j < T1``) the base motion is
    predicted from the measured past (:func:`jaxvm.planning.predict_base`, trusted for ``horizon``
    s, error std ``err_std``) and the windows of the joints that have not started yet are
    re-optimised over ``[t_j, T1]`` (eq. 4.17, or eq. 4.25 ``with_variance``); joints already moving
    keep their windows. ``horizon`` and ``interval`` may be traced: one compiled function serves
    every horizon (``n_replans`` is then the most any of them needs; re-plans past ``T1`` are
    skipped). ``init``: extra starting windows ``(t0s, t1s)`` (k, n) for every re-plan (e.g. Alg.
    3's plan as a warm start of Alg. 4). Returns the final ``(t0, t1)``.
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
            std = pred.std if with_variance else None
            return optimise_windows(model, pred.base, q0, q1, D, sub, std, kappa, T0, T1, t_now, t0, t1, free,
                                    min_duration, n_starts, steps, lr, init, var_stride)[:2]

        return (*jax.lax.cond(t_now < T1, plan_now, lambda: (t0, t1)), key), None

    carry = (jnp.full(n, T0), jnp.full(n, T1), key)
    (t0, t1, _), _ = jax.lax.scan(replan, carry, jnp.arange(n_replans))
    return t0, t1
