"""Ship-motion prediction: AR(n) least squares and a superposition of sines (thesis section 4.4).

* AR(n), eqs. (4.7)-(4.10): ``y(t) = -a_1 y(t-1) - ... - a_n y(t-n) + e(t)``. The regressor of
  y(t) is ``phi(t-1) = [-y(t-1), ..., -y(t-n)]`` (the seed's eq. 4.8 writes ``-y(t) ... -y(t-n+1)``,
  the regressor of y(t+1) in eq. 4.10), ``theta = (Phi^T Phi)^-1 Phi^T Y`` (eq. 4.9, solved by
  SVD least squares). Multi-step prediction iterates eq. (4.10) on its own outputs; the h-step
  error variance is ``sigma^2 sum_{j<h} psi_j^2`` with the MA(inf) weights ``psi_0 = 1``,
  ``psi_j = -sum_i a_i psi_{j-i}`` and sigma^2 the residual variance of the fit.
* Sines, eqs. (4.11)-(4.13) (Chung et al. 1990): ``xi(t) = sum_i A_i sin(w_i t + b_i)
  = sum_i a_{2i-1} sin(w_i t) + a_{2i} cos(w_i t)``; the ``w_i`` are the largest peaks of the
  (Hann-windowed, zero-padded) periodogram, refined by parabolic interpolation and optionally by
  Gauss-Newton on the full nonlinear least squares (``refine`` iterations, 0 = the seed's method);
  the ``a`` follow from eq. (4.9) with the regressor ``[sin(w_1 t), cos(w_1 t), ...]``.
* :func:`error_std_vs_horizon`: prediction-error standard deviation against horizon per DoF, from
  many prediction starts along a record (the analogue of the thesis' Fig. 4.5), and
  :func:`plot_error_std`.

Signals are ``(T,)`` or ``(T, d)`` (time first; channels fitted independently). Everything jits
(sizes static) and vmaps.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np


def _per_channel(fn_1d, history, *args, out_axes=-1):
    """Apply ``fn_1d(y (T,), *args)`` to each column of a (T, d) history (args batched on axis 0)."""
    if history.ndim == 1:
        return fn_1d(history, *args)
    if history.ndim != 2:
        raise ValueError(f"history must be (T,) or (T, d), got shape {history.shape}")
    return jax.vmap(fn_1d, in_axes=(1,) + (0,) * len(args), out_axes=out_axes)(history, *args)


# -- AR(n) -------------------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ARModel:
    """AR(n) coefficients ``a`` (n,) [(d, n) per channel] and residual variance ``sigma2`` () [(d,)]."""

    a: jax.Array
    sigma2: jax.Array

    @property
    def order(self) -> int:
        return self.a.shape[-1]


def _normal_equations(Phi, Y):
    """eq. (4.9) as written, ``(Phi^T Phi)^-1 Phi^T Y`` by Cholesky, with a ridge of a few ulps."""
    G = Phi.T @ Phi
    G = G + 10 * jnp.finfo(G.dtype).eps * jnp.trace(G) / G.shape[0] * jnp.eye(G.shape[0], dtype=G.dtype)
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(G), Phi.T @ Y)


SOLVERS = ("lstsq", "normal")


def _ar_fit_1d(y, order, solver):
    T = y.shape[0]
    idx = jnp.arange(order, T)[:, None] - jnp.arange(1, order + 1)[None, :]
    Phi, Y = -y[idx], y[order:]  # eq. (4.8), rows phi(t-1)^T
    theta = jnp.linalg.lstsq(Phi, Y)[0] if solver == "lstsq" else _normal_equations(Phi, Y)  # eq. (4.9)
    resid = Y - Phi @ theta
    return theta, jnp.sum(resid**2) / (T - 2 * order)


def ar_fit(history, order: int, solver: str = "lstsq") -> ARModel:
    """Least-squares AR(``order``) fit of a ``(T,)`` or ``(T, d)`` history (eqs. 4.7-4.9).

    ``solver="lstsq"`` (SVD: robust, also for rank-deficient noise-free signals) or ``"normal"``
    (Cholesky on the normal equations: several times faster, for noisy/measured signals).
    """
    history = jnp.asarray(history)
    if not isinstance(order, int | np.integer) or order < 1:
        raise ValueError(f"ar_fit: order must be a positive int, got {order!r}")
    if solver not in SOLVERS:
        raise ValueError(f"ar_fit: solver must be one of {SOLVERS}, got {solver!r}")
    if history.shape[0] < 3 * order:
        raise ValueError(f"ar_fit: need at least 3 * order = {3 * order} samples, got {history.shape[0]}")
    fit = functools.partial(_ar_fit_1d, order=order, solver=solver)
    a, s2 = jax.vmap(fit, in_axes=1)(history) if history.ndim == 2 else fit(history)
    return ARModel(a, s2)


def _ar_recursion(a, start, n_steps):
    """Iterate ``y(t+1) = -a . [y(t), ..., y(t-n+1)]`` (eq. 4.10) from ``start`` (newest first)."""

    def step(buf, _):
        y_next = -a @ buf
        return jnp.concatenate([y_next[None], buf[:-1]]), y_next

    return jax.lax.scan(step, start, None, length=n_steps)[1]


def _ar_predict_1d(y, a, sigma2, n_steps):
    n = a.shape[0]
    mean = _ar_recursion(a, y[-n:][::-1], n_steps)
    psi = _ar_recursion(a, jnp.zeros(n, a.dtype).at[0].set(1.0), n_steps - 1)  # psi_1 ... psi_{h-1}
    var = sigma2 * jnp.cumsum(jnp.concatenate([jnp.ones(1, a.dtype), psi]) ** 2)
    return mean, var


def ar_predict(model: ARModel, history, n_steps: int):
    """Predict ``n_steps`` samples past the end of ``history``: ``(mean, var)``, each (n_steps[, d]).

    ``var[h-1]`` is the h-step prediction-error variance ``sigma^2 sum_{j<h} psi_j^2`` (exact for
    an AR process with the model's coefficients; what the planner's eq. 4.25 needs).
    """
    history = jnp.asarray(history)
    if history.shape[0] < model.order:
        raise ValueError(f"ar_predict: history has {history.shape[0]} samples, the AR order is {model.order}")
    return _per_channel(functools.partial(_ar_predict_1d, n_steps=n_steps), history, model.a, model.sigma2)


def ar_variance(model: ARModel, n_steps: int):
    """The h-step prediction-error variances alone, h = 1..n_steps (shape (n_steps[, d]))."""
    fn = lambda a, s2: _ar_predict_1d(jnp.zeros(a.shape[0], a.dtype), a, s2, n_steps)[1]
    return fn(model.a, model.sigma2) if model.a.ndim == 1 else jax.vmap(fn, out_axes=-1)(model.a, model.sigma2)


# -- superposition of sines --------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SineFit:
    """``xi(t) = sum_i coeffs[2i] sin(w_i t) + coeffs[2i+1] cos(w_i t)``, t = 0 at the last sample.

    ``frequency`` (N,) rad/s, ``coeffs`` (2N,) (eq. 4.13), ``dt`` the sample time (per channel:
    leading axis d on every field).
    """

    frequency: jax.Array
    coeffs: jax.Array
    dt: jax.Array

    @property
    def amplitude(self):
        """A_i of eq. (4.11)."""
        return jnp.hypot(self.coeffs[..., 0::2], self.coeffs[..., 1::2])

    @property
    def phase(self):
        """b_i of eq. (4.11) at t = 0 (the last fitted sample): a_{2i-1} = A cos b, a_{2i} = A sin b."""
        return jnp.arctan2(self.coeffs[..., 1::2], self.coeffs[..., 0::2])


def _sine_regressor(w, t):
    """(T, 2N) regressor ``[sin(w_1 t), cos(w_1 t), ...]`` (eq. 4.13's phi(t))."""
    arg = t[:, None] * w[None, :]
    return jnp.stack([jnp.sin(arg), jnp.cos(arg)], -1).reshape(t.shape[0], -1)


def spectral_peaks(y, dt, n_freqs: int, pad: int = 8):
    """The ``n_freqs`` largest local maxima of the Hann-windowed periodogram (rad/s), parabolically
    interpolated on log power; DC excluded."""
    T = y.shape[0]
    nfft = pad * T
    P = jnp.abs(jnp.fft.rfft((y - jnp.mean(y)) * jnp.hanning(T), n=nfft)) ** 2
    logP = jnp.log(P + 1e-300)
    inner = (P[1:-1] > P[:-2]) & (P[1:-1] >= P[2:])
    score = jnp.where(inner, P[1:-1], -1.0).at[0].set(-1.0)  # index k <-> bin k + 1; bin 1 is DC-adjacent
    k = jax.lax.top_k(score, n_freqs)[1] + 1
    lm, l0, lp = logP[k - 1], logP[k], logP[k + 1]
    denom = lm - 2.0 * l0 + lp
    delta = jnp.where(jnp.abs(denom) > 0, 0.5 * (lm - lp) / jnp.where(denom == 0, 1.0, denom), 0.0)
    return 2.0 * jnp.pi * (k + jnp.clip(delta, -0.5, 0.5)) / (nfft * dt)


def _sine_fit_1d(y, dt, n_freqs, refine, pad):
    T = y.shape[0]
    t = (jnp.arange(T) - (T - 1)) * dt
    w = spectral_peaks(y, dt, n_freqs, pad)
    coeffs = jnp.linalg.lstsq(_sine_regressor(w, t), y)[0]  # eq. (4.9) with eq. (4.13)'s regressor

    def resid_jac(p):  # residual and its Jacobian in p = (w, a) (analytic)
        w, a = p[:n_freqs], p[n_freqs:]
        arg = t[:, None] * w[None, :]
        s, c = jnp.sin(arg), jnp.cos(arg)
        Phi = jnp.stack([s, c], -1).reshape(T, -1)
        return Phi @ a - y, jnp.concatenate([t[:, None] * (a[0::2] * c - a[1::2] * s), Phi], 1)

    def gauss_newton(_, p):  # accept a step only if it lowers the residual
        r, J = resid_jac(p)
        step = jnp.linalg.lstsq(J, -r)[0]
        better = jnp.sum(resid_jac(p + step)[0] ** 2) < jnp.sum(r**2)
        return jnp.where(better, p + step, p)

    p = jax.lax.fori_loop(0, refine, gauss_newton, jnp.concatenate([w, coeffs]))
    return p[:n_freqs], p[n_freqs:]


def sine_fit(history, dt, n_freqs: int, refine: int = 5, pad: int = 8) -> SineFit:
    """Fit ``n_freqs`` sines to a ``(T,)`` or ``(T, d)`` history sampled every ``dt`` s (eqs. 4.11-4.13)."""
    history = jnp.asarray(history)
    if not isinstance(n_freqs, int | np.integer) or n_freqs < 1:
        raise ValueError(f"sine_fit: n_freqs must be a positive int, got {n_freqs!r}")
    if history.shape[0] < 4 * n_freqs:
        raise ValueError(f"sine_fit: need at least 4 * n_freqs = {4 * n_freqs} samples, got {history.shape[0]}")
    fit = functools.partial(_sine_fit_1d, dt=dt, n_freqs=n_freqs, refine=refine, pad=pad)
    w, c = _per_channel(fit, history, out_axes=0)
    return SineFit(w, c, jnp.broadcast_to(jnp.asarray(dt, c.dtype), c.shape[:-1]))


def sine_predict(fit: SineFit, n_steps: int):
    """The fitted sines at ``t = dt, 2 dt, ..., n_steps dt`` after the last sample: (n_steps[, d])."""

    def one(w, c, dt):
        return _sine_regressor(w, dt * jnp.arange(1, n_steps + 1)) @ c

    if fit.frequency.ndim == 1:
        return one(fit.frequency, fit.coeffs, fit.dt)
    return jax.vmap(one, out_axes=-1)(fit.frequency, fit.coeffs, fit.dt)


# -- error against horizon (Fig. 4.5) ------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HorizonStats:
    """``horizon`` (H,) s; ``std`` (H, d) the empirical prediction-error standard deviation (RMS
    about zero over the prediction starts); ``model_std`` (H, d) the AR model's own sqrt(var)
    (RMS over starts; NaN for sines)."""

    horizon: jax.Array
    std: jax.Array
    model_std: jax.Array


METHODS = ("ar", "sine")


@functools.partial(jax.jit, static_argnames=("n_steps", "method", "order", "n_freqs", "window", "starts",
                                             "refine"))
def _horizon_errors(signal, dt, n_steps, method, order, n_freqs, window, starts, refine):
    def one(s):
        hist = jax.lax.dynamic_slice_in_dim(signal, s - window, window)
        truth = jax.lax.dynamic_slice_in_dim(signal, s, n_steps)
        if method == "ar":
            mean, var = ar_predict(ar_fit(hist, order), hist, n_steps)
        else:
            mean, var = sine_predict(sine_fit(hist, dt, n_freqs, refine), n_steps), jnp.full(truth.shape, jnp.nan)
        return truth - mean, var

    err, var = jax.vmap(one)(jnp.asarray(starts))
    return jnp.sqrt(jnp.mean(err**2, 0)), jnp.sqrt(jnp.mean(var, 0))


def error_std_vs_horizon(signal, dt, n_steps: int, method: str = "ar", order: int = 20, n_freqs: int = 5,
                         window: int = 400, n_samples: int = 200, refine: int = 5) -> HorizonStats:
    """Prediction-error std against horizon per channel (the analogue of Fig. 4.5).

    ``signal`` (T,) or (T, d) sampled every ``dt``; ``n_samples`` prediction starts evenly spread
    over the record, each fitting ``method`` (``"ar"`` of ``order`` or ``"sine"`` with ``n_freqs``)
    on the preceding ``window`` samples and predicting ``n_steps`` ahead.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    signal = jnp.asarray(signal)
    squeeze = signal.ndim == 1
    signal = signal[:, None] if squeeze else signal
    T = signal.shape[0]
    if T < window + n_steps + 1:
        raise ValueError(f"signal has {T} samples; window + n_steps = {window + n_steps} needs more")
    starts = tuple(int(s) for s in np.unique(np.linspace(window, T - n_steps, n_samples).astype(int)))
    std, model_std = _horizon_errors(signal, dt, n_steps, method, order, n_freqs, window, starts, refine)
    if squeeze:
        std, model_std = std[:, 0], model_std[:, 0]
    return HorizonStats(dt * jnp.arange(1, n_steps + 1), std, model_std)


def plot_error_std(stats: dict, path=None, dof_names=("u", "v", "w", "p", "q", "r"), units=None):
    """One panel per DoF, one line per method (``{"AR(20)": HorizonStats, "sines": ...}``), the AR
    model's own std dashed. Saves to ``path`` if given; returns the matplotlib figure."""
    import matplotlib.pyplot as plt

    first = next(iter(stats.values()))
    d = 1 if np.ndim(first.std) == 1 else np.shape(first.std)[1]
    cols = min(d, 3)
    rows = -(-d // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False, sharex=True)
    for k in range(d):
        ax = axes.flat[k]
        for name, s in stats.items():
            std = np.asarray(s.std).reshape(len(s.horizon), -1)[:, k]
            (line,) = ax.plot(np.asarray(s.horizon), std, label=name)
            model = np.asarray(s.model_std).reshape(len(s.horizon), -1)[:, k]
            if np.all(np.isfinite(model)):
                ax.plot(np.asarray(s.horizon), model, "--", color=line.get_color(), label=f"{name} model")
        ax.set_title(dof_names[k] if k < len(dof_names) else f"dof {k}")
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel("error std" + (f" ({units[k]})" if units else ""))
        ax.grid(alpha=0.3)
    for ax in axes.flat[d:]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
