"""Joint paths of the planners: one shape basis, one windowed path, one window parametrisation.

* :func:`shape_basis`: Chebyshev bumps ``phi_k(x) = (4 x (1 - x))^3 T_k(2x - 1)`` that vanish with
  their first two derivatives at x = 0 and 1, so a path plus any combination of them keeps its
  end points, velocities and accelerations.
* :class:`WindowedPath`: a rest-to-rest joint path, one motion window per joint, with the seed's
  half-sine acceleration profile (thesis eqs. 3.26-3.27) or the minimum-jerk profile
  (:class:`jaxvm.control.MinimumJerk`), plus the shape bumps over a fixed interval.
* :func:`windows_from_params` / :func:`params_from_windows`: feasible windows from unconstrained
  parameters (two sigmoids per joint) and back; :func:`initial_window_params` draws multi-start
  guesses.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxvm.control import MinimumJerk

PROFILES = ("sinusoid", "minimum_jerk")


# -- shape basis -----------------------------------------------------------------------------------
def shape_basis(x, n_terms: int):
    """``phi_k(x) = (4 x (1 - x))^3 T_k(2x - 1)``, k < n_terms (Chebyshev polynomials T_k), stacked on
    the last axis; x is clipped to [0, 1], so every bump is 0 outside it. Each vanishes with its
    first two derivatives at x = 0 and 1."""
    x = jnp.clip(x, 0.0, 1.0)
    z = 2 * x - 1
    cheb = [jnp.ones_like(z), z]
    for _ in range(2, n_terms):
        cheb.append(2 * z * cheb[-1] - cheb[-2])
    return (4 * x * (1 - x)) ** 3 * jnp.stack(cheb[:n_terms], -1)


# -- window profiles -------------------------------------------------------------------------------
def _sinusoid(t, q0, q1, t0, duration):
    s = jnp.clip((t - t0) / duration, 0.0, 1.0)
    dq, ang = q1 - q0, 2 * jnp.pi * s
    return (q0 + dq * (s - jnp.sin(ang) / (2 * jnp.pi)), dq / duration * (1 - jnp.cos(ang)),
            dq * 2 * jnp.pi / duration**2 * jnp.sin(ang))


def sinusoid_profile(t, q0, q1, t0, t1):
    """Eqs. (3.26)-(3.27): ``qdd_i = a_i sin(b_i (t - t_i0))`` on ``(t_i0, t_i1)``, rest outside.

    With ``s = (t - t0) / (t1 - t0)`` clipped to [0, 1]: ``q = q0 + (q1 - q0)(s - sin(2 pi s)/(2 pi))``.
    Returns ``(q, qdot, qddot)``, each shaped like ``q0``; C^2 in t and smooth in (t0, t1).
    """
    return _sinusoid(t, q0, q1, t0, t1 - t0)


# -- the windowed path -----------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WindowedPath:
    """Rest-to-rest joint path with a motion window per joint and a free shape (a plan's path).

    ``q_j(t) = p(t; q0_j, q1_j, t0_j, duration_j) + sum_k coef_jk phi_k((t - t_start) / (t_end - t_start))``

    with ``p`` the window profile (``profile``: ``"sinusoid"``, the seed's half-sine acceleration
    of eqs. 3.26-3.27, or ``"minimum_jerk"``, the quintic of :class:`jaxvm.control.MinimumJerk`)
    and ``phi_k`` the bumps of :func:`shape_basis` over ``[t_start, t_end]``. Joint j moves in its
    own window ``[t0_j, t0_j + duration_j]``; the shape terms bend the whole path, which still starts
    at rest at q0 and is at rest at q1 from ``t_end`` on when every window ends by then. ``coef``
    (n, K); K = 0 gives the windows alone, whose velocity and acceleration are then the profile's
    closed forms; with shape terms they are exact time derivatives of the position (forward-mode
    ``jax.jvp``).
    """

    q0: jax.Array
    q1: jax.Array
    t0: jax.Array
    duration: jax.Array
    t_end: jax.Array
    coef: jax.Array
    t_start: jax.Array = 0.0
    profile: str = dataclasses.field(default="minimum_jerk", metadata=dict(static=True))

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"WindowedPath: profile must be one of {PROFILES}, got {self.profile!r}")

    def _window(self, t):
        if self.profile == "sinusoid":
            return _sinusoid(t, self.q0, self.q1, self.t0, self.duration)
        return MinimumJerk(self.q0, self.q1, self.duration, self.t0)(t)

    def position(self, t):
        """q_d at time t."""
        q = self._window(t)[0]
        if not self.coef.shape[-1]:
            return q
        x = (t - self.t_start) / (self.t_end - self.t_start)
        return q + self.coef @ shape_basis(x, self.coef.shape[-1])

    def __call__(self, t):
        """(q_d, qd_d, qdd_d) at time t."""
        t = jnp.asarray(t, jnp.result_type(self.q0))
        if not self.coef.shape[-1]:
            return self._window(t)
        velocity = lambda s: jax.jvp(self.position, (s,), (jnp.ones_like(s),))  # noqa: E731
        (q, qd), (_, qdd) = jax.jvp(velocity, (t,), (jnp.ones_like(t),))
        return q, qd, qdd

    def sample(self, times):
        """(q, qdot, qddot) on the grid ``times`` (T,): each (T, n)."""
        return jax.vmap(self)(times)


def seed_path(q0, q1, t0, t1, coef=None, t_start=0.0, t_end=1.0) -> WindowedPath:
    """The seed's windows ``(t0, t1)`` (n,) with the sinusoid profile of eqs. (3.26)-(3.27), plus the
    shape terms ``coef`` (n, K) over ``[t_start, t_end]`` (none by default)."""
    coef = jnp.zeros((q0.shape[-1], 0), q0.dtype) if coef is None else coef
    return WindowedPath(q0, q1, t0, t1 - t0, t_end, coef, t_start, "sinusoid")


# -- window parametrisation ------------------------------------------------------------------------
def windows_from_params(u, lo, hi, min_duration):
    """Unconstrained (2n,) -> windows ``(t0, t1)`` with ``lo <= t0``, ``t0 + min_duration <= t1 <= hi``:
    ``t0 = lo + (hi - lo - min_duration) sigmoid(u_:n)``,
    ``t1 = t0 + min_duration + (hi - t0 - min_duration) sigmoid(u_n:)``."""
    a, b = jnp.split(u, 2)
    t0 = lo + (hi - lo - min_duration) * jax.nn.sigmoid(a)
    return t0, t0 + min_duration + (hi - t0 - min_duration) * jax.nn.sigmoid(b)


def params_from_windows(t0, t1, lo, hi, min_duration, clip=4.0):
    """Inverse of :func:`windows_from_params` (logits clipped to +-clip)."""
    logit = lambda x: jnp.clip(jnp.log(x) - jnp.log1p(-x), -clip, clip)  # noqa: E731
    f0 = jnp.clip((t0 - lo) / (hi - lo - min_duration), 1e-6, 1 - 1e-6)
    f1 = jnp.clip((t1 - t0 - min_duration) / jnp.maximum(hi - t0 - min_duration, 1e-9), 1e-6, 1 - 1e-6)
    return jnp.concatenate([logit(f0), logit(f1)])


def initial_window_params(key, n_starts: int, lo, hi, min_duration):
    """(n_starts, 2n) window parameters: random windows in ``[lo, hi]`` of at least ``min_duration``,
    the first one the baseline's (every window from ``lo`` to ``hi``)."""
    n = lo.shape[0]
    k0, k1 = jax.random.split(key)
    start = jax.random.uniform(k0, (n_starts, n), minval=lo, maxval=hi - min_duration)
    dur = min_duration + (hi - start - min_duration) * jax.random.uniform(k1, (n_starts, n))
    u0 = jax.vmap(lambda a, b: params_from_windows(a, a + b, lo, hi, min_duration))(start, dur)
    return u0.at[0].set(params_from_windows(lo, jnp.full(n, hi), lo, hi, min_duration))  # baseline guess
