"""Excitation design for the rigid-body regression: the error that the estimator of
:func:`jaxvm.sysid.inertial.identify` (filtered momentum form of thesis eq. 2.14, least squares)
will make on a candidate experiment, predicted from its noiseless record.

The acceptance noise model is :func:`jaxvm.sysid.record.add_noise` (Gaussian, ``level`` times each
channel's standard deviation on p, q, v and tau, ``level`` rad on the attitude). The noise enters
both sides of the regression ``Y pi = F`` (:func:`jaxvm.sysid.inertial.filtered_regression`):
the forces F, and the regressor Y through the states (``M(q) v`` of eq. 2.13, the Coriolis and
gravity terms of eq. 2.14). To first order in the noise, the least-squares error is

    delta pi = (A^T A)^+ A^T T r,      A = T Y (noiseless),   r = F~ - Y~ pi,

with ``Y~ pi`` and ``F~`` the two sides evaluated on the noisy record at the true parameters:
``Y~ pi`` is the filtered momentum and bias of the true model at the noisy states
(:func:`jaxvm.sysid.inertial.filtered_model_forces`), a fiftieth of the cost of the regressor Y
itself. :func:`predicted_errors` draws the noise ``draws`` times, so the prediction carries every
channel, the window and the weighting of the real estimator; only the product of the noise in Y
with the estimation error (second order) is left out. tests/test_sysid.py compares it with the
full estimator on the same noise draws.

Error scale (docs/sysid.md, the acceptance's definition): ``|estimate - truth| / max(|truth|,
scale)``, scale the body's m, m rho or m rho^2 for masses, first moments and inertias
(:func:`error_scales`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxvm.model import Model
from jaxvm.sysid import inertial, record


def error_scales(pi) -> np.ndarray:
    """Per parameter of the stacked parameters ``pi`` (10 per body): the body's m, m rho, m rho^2
    for its mass, first moment and inertia, rho the radius of gyration about the body's origin,
    ``rho^2 = tr(I_o) / 2 m``."""
    pi = np.asarray(pi, float)
    if pi.ndim != 1 or pi.size % 10 or pi.size == 0:
        raise ValueError(f"error_scales: pi must be a 1-D array of 10 parameters per body, got shape {pi.shape}")
    out = []
    for b in range(len(pi) // 10):
        m = pi[10 * b]
        I = np.asarray(inertial.inertia_from_parameters(pi[10 * b:10 * b + 10]))[3:, 3:]
        if not (m > 0 and np.trace(I) > 0):
            raise ValueError(f"error_scales: body {b} must have a positive mass and inertia trace, got m = {m}")
        rho = np.sqrt(np.trace(I) / (2 * m))
        out += [m] + [m * rho] * 3 + [m * rho * rho] * 6
    return np.asarray(out)


@dataclasses.dataclass(frozen=True)
class Prediction:
    """Predicted base-parameter errors of one experiment.

    ``errors`` (draws, r): ``beta (pi_hat - pi)`` for each noise draw, to first order;
    ``truth`` (r,): ``beta pi``; ``scale`` (r,): the error scale of each base parameter
    (``max(|truth|, body scale)``); ``independent``, ``beta``: the base parameters
    (:func:`jaxvm.sysid.inertial.base_parameters`)."""

    errors: np.ndarray
    truth: np.ndarray
    scale: np.ndarray
    independent: np.ndarray
    beta: np.ndarray

    def rms(self) -> np.ndarray:
        """(r,): the predicted RMS error of each base parameter, in the error scale."""
        return np.sqrt(np.mean(self.errors ** 2, 0)) / self.scale

    def worst(self) -> float:
        """The objective: the largest predicted RMS error over the base parameters (error scale)."""
        return float(self.rms().max())


def predicted_errors(model: Model, rec: record.Record, level: float, draws: int = 8, seed: int = 0, *,
                     width: int = 200, grid: int = 1, weighting: str = "rms", beta=None, independent=None,
                     regression=None) -> Prediction:
    """The errors of the rigid-body estimate (``inertial.identify(model, noisy, width=width,
    grid=grid, weighting=weighting)``) on ``draws`` noisy copies of the noiseless record ``rec``
    (:func:`jaxvm.sysid.record.add_noise` at ``level``, ``numpy.random.default_rng(seed)``), to
    first order in the noise (module docstring). ``model`` holds the true parameters.

    ``weighting``: the estimator's steps on the linearised problem: ``"rms"``, each coordinate
    scaled by the RMS of its noisy forces; ``"covariance"``, then ``inertial.GLS_ITERATIONS``
    refits, each window whitened by the inverse covariance of the previous fit's residual
    (:func:`jaxvm.sysid.inertial.generalised_least_squares`). ``beta``,
    ``independent``: the base parameters to judge (default: those of the noiseless regression).
    ``regression``: the noiseless ``(Y, F)``, if already computed.
    """
    if weighting not in inertial.WEIGHTINGS:
        raise ValueError(f"predicted_errors: weighting must be one of {inertial.WEIGHTINGS}, got {weighting!r}")
    if not (isinstance(draws, int) and draws >= 1):
        raise ValueError(f"predicted_errors: draws must be a positive int, got {draws!r}")
    if not (np.isfinite(level) and level > 0):
        raise ValueError(f"predicted_errors: level must be a positive number, got {level!r}")
    Y, _ = inertial.filtered_regression(model, rec, width, grid) if regression is None else regression
    if (beta is None) != (independent is None):
        raise ValueError("predicted_errors: give both beta and independent, or neither")
    if beta is None:
        independent, beta = inertial.base_parameters(Y)
    beta = np.asarray(beta, float)
    pi = np.asarray(inertial.model_parameters(model), float)
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(draws):
        noisy = record.add_noise(rec, level, rng)
        G, F = inertial.filtered_model_forces(model, noisy, width, grid)
        r = F - G
        # the estimator's weighting steps (inertial.fit_regression), on the linearised problem
        T, delta = np.diag(1.0 / np.sqrt(np.mean(F ** 2, 0))), np.zeros(Y.shape[-1])
        for step in range(1 + (inertial.GLS_ITERATIONS if weighting == "covariance" else 0)):
            if step:
                T = inertial.residual_whitening(r - Y @ delta)
            A = np.einsum("ab,kbp->kap", T, Y).reshape(-1, Y.shape[-1])
            delta, *_ = np.linalg.lstsq(A, (r @ T.T).reshape(-1), rcond=1e-10)
        errors.append(beta @ delta)
    truth = beta @ pi
    scale = np.maximum(np.abs(truth), error_scales(pi)[np.asarray(independent)])
    return Prediction(np.asarray(errors), truth, scale, np.asarray(independent), beta)
