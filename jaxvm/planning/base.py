"""Base motions on the planning grid: the true ship motion, a static base, and what the planner
predicts at a time of planning (thesis sections 4.4-4.6)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxvm import forced, lie, prediction, waves
from jaxvm.forced import SampledBaseMotion

N_STD = 15  # variance channels: delta theta (3), delta V (6), delta Vdot (6)


def sample_ship(motion: waves.ShipMotion, times) -> SampledBaseMotion:
    """A :class:`jaxvm.waves.ShipMotion` on the planning grid (exact twists and accelerations)."""
    times = jnp.asarray(times, motion.amplitude.dtype)
    return SampledBaseMotion(times, *waves.sample_motion(motion, times))


def static_base(times) -> SampledBaseMotion:
    """Case (b) of section 3.5.4: the base assumed static and level."""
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
    the AR model's own variance if ``None``. The twist and acceleration errors use the narrow-band
    approximation ``sigma_V = w_p sigma``, ``sigma_Vdot = w_p^2 sigma`` with ``w_p`` the DoF's
    spectral peak (eq. 4.26, each DoF normal).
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
