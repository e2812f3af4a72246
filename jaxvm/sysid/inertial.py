"""Inertial parameters: the linear-in-parameters regressor and the physical parametrisations.

Each body's 6x6 spatial inertia about its frame origin, ``[[m 1, -h^], [h^, I_o]]`` (thesis eq.
2.11 with ``h = m c``; :func:`jaxvm.spatial_inertia`), is linear in the 10 parameters::

    pi = (m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)

(``I_o`` the inertia tensor about the body frame's origin, in the body frame; Pinocchio's order
of ``Inertia.toDynamicParameters``). The equations of motion (eq. 2.14), computed by the
recursive Newton-Euler algorithm as ``tau = sum_i P_i^T (I_i a_i - ad_{V_i}^T I_i V_i)`` with
gravity as a base acceleration, are therefore linear in the stacked parameters of all bodies::

    Y(Q, v, vdot) pi = tau,        Y: (m + n) x 10 (n + 1)

:func:`regressor` obtains Y as the exact Jacobian of :func:`jaxvm.inverse_dynamics` with respect
to pi (forward-mode differentiation of a linear map: no finite differences, no second code path
for the dynamics).

Physical consistency. A parameter vector is realisable by a mass density iff its pseudo-inertia
``J = [[Sigma, h], [h^T, m]]``, ``Sigma = 1/2 tr(I_o) 1 - I_o``, is positive definite (Wensing,
Kim and Slotine 2017). :func:`pseudo_inertia_parameters` maps 10 unconstrained numbers to such a
vector through the log-Cholesky factor ``J = U U^T`` (U upper triangular with a positive, exp
diagonal; Rucker and Wensing 2022): positive mass, positive-definite inertia, the triangle
inequality, by construction. :func:`spd` does the same for a k x k positive-definite matrix (an
added mass), ``A = L L^T``. Each has its inverse, for initial values and round trips.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import dynamics, lie
from jaxvm.model import Model, State

PARAMETER_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
"""The 10 inertial parameters of one body, in the order of :func:`parameters_from_inertia`."""

_SYM = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))  # (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)


def inertia_from_parameters(pi):
    """Spatial inertias (..., 6, 6) about the frame origin from parameters (..., 10) (linear)."""
    pi = jnp.asarray(pi)
    m, h = pi[..., 0], pi[..., 1:4]
    I = jnp.zeros(pi.shape[:-1] + (3, 3), pi.dtype)
    for j, (a, b) in enumerate(_SYM):
        I = I.at[..., a, b].set(pi[..., 4 + j])
        I = I.at[..., b, a].set(pi[..., 4 + j])
    H = lie.hat(h)
    top = jnp.concatenate([m[..., None, None] * jnp.eye(3, dtype=pi.dtype), -H], -1)
    return jnp.concatenate([top, jnp.concatenate([H, I], -1)], -2)


def parameters_from_inertia(I6):
    """Parameters (..., 10) of spatial inertias (..., 6, 6): the inverse of :func:`inertia_from_parameters`."""
    I6 = jnp.asarray(I6)
    m = I6[..., 0, 0]
    Hm = I6[..., 3:, :3]
    h = jnp.stack([Hm[..., 2, 1], Hm[..., 0, 2], Hm[..., 1, 0]], -1)
    I = I6[..., 3:, 3:]
    return jnp.concatenate([m[..., None], h, jnp.stack([I[..., a, b] for a, b in _SYM], -1)], -1)


def model_parameters(model: Model):
    """The stacked parameters (10 (n + 1),) of every body of ``model`` (base first)."""
    return parameters_from_inertia(model.inertia).reshape(-1)


def with_parameters(model: Model, pi) -> Model:
    """``model`` with the inertias of the stacked parameters ``pi`` (10 (n + 1),)."""
    pi = jnp.asarray(pi, model.inertia.dtype)
    expected = (10 * (model.n + 1),)
    if pi.shape != expected:
        raise ValueError(f"with_parameters: pi must have shape {expected} (10 per body), got {pi.shape}")
    return dataclasses.replace(model, inertia=inertia_from_parameters(pi.reshape(model.n + 1, 10)))


def transform_parameters(pi, R, p):
    """Parameters (..., 10) of the same body in frame B, from its parameters in frame A, with
    ``(R, p)`` the pose of B in A: ``I_B = Ad_g^T I_A Ad_g`` (kinetic energy is frame-invariant;
    linear in pi)."""
    Ad = lie.adjoint(jnp.asarray(R), jnp.asarray(p))
    return parameters_from_inertia(jnp.swapaxes(Ad, -1, -2) @ inertia_from_parameters(pi) @ Ad)


def regressor(model: Model, state: State, vdot, *, impl: str = "auto"):
    """Y (m + n, 10 (n + 1)) with ``Y pi = jaxvm.inverse_dynamics(model, state, vdot)`` (eq. 2.14,
    gravity included) for every parameter vector pi; the Jacobian of the inverse dynamics in pi.

    The columns of the base (body 0) are zero for a ``"fixed"`` base. jit/vmap over states.
    """
    def tau(pi):
        return dynamics.inverse_dynamics(with_parameters(model, pi), state, vdot, impl=impl)

    pi0 = model_parameters(model)
    return jax.jacfwd(tau)(pi0)


def momentum_and_bias(model: Model, state: State, *, impl: str = "auto"):
    """(P, b), each (m + n,), of the momentum form of eq. 2.14 at ``model``'s parameters: the
    generalised momentum ``P = M(q) v`` (eq. 2.13) and ``b = C(q, v) v + g - Mdot v``, so that
    ``tau = dP/dt + b``, which needs no acceleration.

    ``Mdot v`` is the derivative of ``M(q) v`` along the joint rates ``qdot = v[m:]`` (M depends
    on the joint angles only, eq. 2.13) and ``C v + g`` is :func:`jaxvm.inverse_dynamics` at
    zero acceleration. jit/vmap over states.
    """
    P, Mdot_v = jax.jvp(lambda q: dynamics.mass_matrix(model, q, impl=impl) @ state.v, (state.q,),
                        (state.v[model.m:],))
    b = dynamics.inverse_dynamics(model, state, jnp.zeros_like(state.v), impl=impl) - Mdot_v
    return P, b


def momentum_regressors(model: Model, state: State, *, impl: str = "auto"):
    """(Y_P, Y_b), each (m + n, 10 (n + 1)), with ``Y_P pi = P`` and ``Y_b pi = b`` of
    :func:`momentum_and_bias` for every parameter vector pi: the Jacobians in pi of that linear
    map, so ``Y_P vdot + Y_P' qdot v + Y_b = regressor``: the same dynamics, by the same code.
    jit/vmap over states.
    """
    return jax.jacfwd(lambda pi: momentum_and_bias(with_parameters(model, pi), state, impl=impl))(
        model_parameters(model))


CHUNK = 1024
"""Samples per batch of :func:`filtered_regression`'s regressors (bounds its memory)."""


@functools.partial(jax.jit, static_argnames=("impl",))
def stacked_momentum_regressors(model: Model, states: State, *, impl: str = "auto"):
    """:func:`momentum_regressors` of a batch of samples, each (N, m + n, 10 (n + 1)), jitted once
    per model structure and batch shape."""
    return jax.vmap(lambda s: momentum_regressors(model, s, impl=impl))(states)


@functools.partial(jax.jit, static_argnames=("impl",))
def stacked_momentum_and_bias(model: Model, states: State, *, impl: str = "auto"):
    """:func:`momentum_and_bias` of a batch of samples, each (N, m + n)."""
    return jax.vmap(lambda s: momentum_and_bias(model, s, impl=impl))(states)


def filtered_regression(model: Model, record, width: int, grid: int = 1, *, impl: str = "auto"):
    """(Y, F): the momentum form of eq. 2.14 weighted by a smooth window and integrated, so that
    no measurement is differentiated: ``Y_k pi = F_k`` for windows k.

    With ``phi`` a Hann window of ``width`` sample periods on ``[t_a, t_a + W]`` (``phi = 0`` at
    both ends) and ``tau = dP/dt + b`` (:func:`momentum_regressors`), integration by parts gives::

        int phi tau dt = int (-phi' Y_P + phi Y_b) dt pi

    exactly for any trajectory: the filter acts on both sides of the same linear equation, so it
    biases nothing (filtering the signals before a nonlinear regressor would), and the velocities
    enter weighted by ``phi'`` instead of differentiated (noise averaged over the window, not
    amplified by 1 / dt). The forces are integrated as recorded, held over each sample period
    (exact weights of the antiderivative of phi). On the nodes, every ``grid``-th sample, the
    momentum term is summed by parts, ``sum_j phi(t_{j+1/2}) (P_{j+1} - P_j)`` (the trapezoidal
    rule on ``phi' P`` would leave an end error ``h^2 phi'' Delta P / 12``, as phi'' is not zero at
    the ends), and ``phi b`` by the trapezoidal rule. Windows overlap by half. Returns
    Y (windows, m + n, 10 (n + 1)) and F (windows, m + n).
    """
    return _filtered(stacked_momentum_regressors, model, record, width, grid, impl, "filtered_regression")


def filtered_model_forces(model: Model, record, width: int, grid: int = 1, *, impl: str = "auto"):
    """(G, F): the two sides of :func:`filtered_regression` at ``model``'s parameters,
    ``G_k = int (-phi' P + phi b) dt`` (:func:`momentum_and_bias`, no Jacobian in the parameters)
    and ``F_k = int phi tau dt``, each (windows, m + n); ``G = Y pi`` with pi the parameters of
    ``model``, at a fiftieth of the cost of Y. ``F - G`` is the residual of the regression at
    these parameters (its noise, when they are the true ones)."""
    return _filtered(stacked_momentum_and_bias, model, record, width, grid, impl, "filtered_model_forces")


def _filtered(stacked, model, record, width, grid, impl, where):
    """The Hann-window integrals of :func:`filtered_regression` of ``stacked(model, states)``
    = (momentum part, bias part) at the nodes (the regressors or their values at the parameters)."""
    if not (isinstance(grid, int) and grid >= 1 and isinstance(width, int) and width >= 2 * grid
            and width % (2 * grid) == 0):
        raise ValueError(f"{where}: width must be a positive multiple of 2 grid = {2 * grid!r} "
                         f"(grid >= 1), got width = {width!r}, grid = {grid!r}")
    N = len(record)
    half = width // 2
    K = (N - 1 - width) // half + 1
    if N - 1 < width:
        raise ValueError(f"{where}: the record ({N} samples) is shorter than width = {width}")
    dt = record.dt
    W = width * dt
    nodes = np.arange(0, (K - 1) * half + width + 1, grid)
    # in chunks of one shape (one compile; the memory of a chunk, not of the record)
    chunk = min(CHUNK, len(nodes))
    padded = np.concatenate([nodes, np.full(-len(nodes) % chunk, nodes[-1])])
    parts = [stacked(model, jax.tree.map(lambda x, c=c: x[c], record.states()), impl=impl)
             for c in padded.reshape(-1, chunk)]
    YP, Yb = (np.concatenate([np.asarray(p[i]) for p in parts])[:len(nodes)] for i in (0, 1))
    s = np.arange(width // grid + 1) * grid * dt  # node times in a window
    w_b = grid * dt * np.sin(np.pi * s / W) ** 2
    w_dP = np.sin(np.pi * (s[1:] + s[:-1]) / (2 * W)) ** 2  # phi at the midpoints, times P_{j+1} - P_j
    starts = np.arange(K) * (half // grid)
    take = starts[:, None] + np.arange(width // grid + 1)[None]
    dP = YP[take[:, 1:]] - YP[take[:, :-1]]
    Y = np.einsum("j,kj...->k...", w_dP, dP) + np.einsum("j,kj...->k...", w_b, Yb[take])
    Hs = lambda x: x / 2 - W / (4 * np.pi) * np.sin(2 * np.pi * x / W)  # antiderivative of phi
    edges = np.arange(width + 1) * dt
    w_tau = Hs(edges[1:]) - Hs(edges[:-1])
    tk = np.arange(K)[:, None] * half + np.arange(width)[None]
    F = np.einsum("j,kja->ka", w_tau, record.tau[tk])
    return Y, F


# -- physical parametrisations ------------------------------------------------------------------
def _flip(A):
    return A[..., ::-1, ::-1]


def _tril_from_vector(x, k):
    """Lower-triangular k x k with an exp diagonal from k (k + 1) / 2 numbers (row by row)."""
    rows, cols = np.tril_indices(k)
    L = jnp.zeros(x.shape[:-1] + (k, k), x.dtype).at[..., rows, cols].set(x)
    d = jnp.arange(k)
    return L.at[..., d, d].set(jnp.exp(L[..., d, d]))


def _vector_from_tril(L):
    k = L.shape[-1]
    d = np.arange(k)
    L = L.at[..., d, d].set(jnp.log(L[..., d, d]))
    rows, cols = np.tril_indices(k)
    return L[..., rows, cols]


def spd(x, k: int):
    """A k x k symmetric positive-definite matrix ``L L^T`` from k (k + 1) / 2 unconstrained numbers
    (log-Cholesky: L lower triangular, diagonal ``exp``)."""
    L = _tril_from_vector(jnp.asarray(x), k)
    return L @ jnp.swapaxes(L, -1, -2)


def spd_inverse(A):
    """The numbers of :func:`spd` for a symmetric positive-definite matrix A (..., k, k)."""
    A = jnp.asarray(A)
    _check_pd(A, "spd_inverse: A")
    return _vector_from_tril(jnp.linalg.cholesky(A))


def pseudo_inertia(pi):
    """J (..., 4, 4) = [[Sigma, h], [h^T, m]], ``Sigma = 1/2 tr(I_o) 1 - I_o``, of parameters (..., 10)."""
    I6 = inertia_from_parameters(pi)
    I = I6[..., 3:, 3:]
    Sigma = 0.5 * jnp.trace(I, axis1=-2, axis2=-1)[..., None, None] * jnp.eye(3, dtype=I.dtype) - I
    h = jnp.asarray(pi)[..., 1:4]
    m = jnp.asarray(pi)[..., :1]
    top = jnp.concatenate([Sigma, h[..., :, None]], -1)
    return jnp.concatenate([top, jnp.concatenate([h, m], -1)[..., None, :]], -2)


def pseudo_inertia_parameters(theta):
    """Physically consistent parameters (..., 10) from 10 unconstrained numbers each:
    ``J = U U^T`` with U upper triangular, ``exp`` diagonal (log-Cholesky; module docstring);
    ``m = J_44``, ``h = J_{1:3,4}``, ``I_o = tr(Sigma) 1 - Sigma``."""
    U = _flip(_tril_from_vector(jnp.asarray(theta), 4))
    J = U @ jnp.swapaxes(U, -1, -2)
    Sigma, h, m = J[..., :3, :3], J[..., :3, 3], J[..., 3, 3]
    I = jnp.trace(Sigma, axis1=-2, axis2=-1)[..., None, None] * jnp.eye(3, dtype=J.dtype) - Sigma
    return jnp.concatenate([m[..., None], h, jnp.stack([I[..., a, b] for a, b in _SYM], -1)], -1)


def pseudo_inertia_inverse(pi):
    """The numbers of :func:`pseudo_inertia_parameters` for consistent parameters (..., 10);
    ``ValueError`` where the pseudo-inertia is not positive definite (no mass density has them)."""
    J = pseudo_inertia(pi)
    _check_pd(J, "pseudo_inertia_inverse: the pseudo-inertia of pi")
    return _vector_from_tril(jnp.linalg.cholesky(_flip(J)))


def _check_pd(A, what):
    if isinstance(A, jax.core.Tracer):
        return
    eig = np.linalg.eigvalsh(np.asarray(A, float))
    if eig.min() <= 0:
        raise ValueError(f"{what} must be positive definite, got smallest eigenvalue {eig.min():.3g}")


# -- least squares on the regressor -------------------------------------------------------------
def stacked_regressor(model: Model, states: State, vdots, *, impl: str = "auto"):
    """The regressors of a batch of samples, (N, m + n, 10 (n + 1)), by ``jit(vmap(regressor))``."""
    return jax.jit(jax.vmap(lambda s, a: regressor(model, s, a, impl=impl)))(states, vdots)


def base_parameters(Y, rtol: float = 1e-8):
    """The identifiable combinations (base parameters) of a stacked regressor Y (rows, P).

    QR with column pivoting (Gautier 1990): the ``r`` columns ``B`` of largest independent norm
    span the column space, the others are ``Y_D = Y_B K``, so ``Y pi = Y_B (pi_B + K pi_D)`` and
    the base parameters are ``beta pi`` with ``beta = [1, K]`` in the pivoted order. Columns whose
    share of the diagonal of R is below ``rtol`` times the largest count as dependent (for a
    floating base: mass, first moment and line inertia along each revolute axis can be moved to
    the parent; a prismatic joint's rotational inertia can be moved to the parent).

    Returns ``(independent, beta)``: the indices of the columns in B (r,) and beta (r, P).
    """
    from scipy import linalg

    Y = np.asarray(Y, float).reshape(-1, np.shape(Y)[-1])
    _, R, perm = linalg.qr(Y, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    r = int(np.sum(d > rtol * d[0]))
    K = linalg.solve_triangular(R[:r, :r], R[:r, r:])
    beta = np.zeros((r, Y.shape[1]))
    beta[:, perm[:r]] = np.eye(r)
    beta[:, perm[r:]] = K
    return perm[:r], beta


def least_squares(Y, tau, prior=None, row_scale=None, whitening=None):
    """Least-squares parameters of ``Y pi = tau`` (Y (N, nv, P), tau (N, nv)).

    Each generalised coordinate j is scaled by ``1 / row_scale[j]`` (default: the RMS of tau_j, so
    forces and torques of different units weigh alike). ``whitening`` (nv, nv), if given, replaces
    that scaling: every sample's equations are multiplied by it, ``T (Y pi - tau)``, so that the
    fit minimises ``sum_k r_k^T T^T T r_k`` (generalised least squares with the weight ``T^T T``,
    :func:`residual_whitening`). Unidentifiable directions (the null space of Y) are not moved
    from ``prior`` (default zero): the solution is ``prior + delta`` with the minimum-norm
    ``delta``. Returns pi (P,).
    """
    Y, tau = np.asarray(Y, float), np.asarray(tau, float)
    if Y.ndim != 3 or tau.shape != Y.shape[:2]:
        raise ValueError(f"least_squares: Y must be (N, nv, P) and tau (N, nv), got {Y.shape} and {tau.shape}")
    prior = np.zeros(Y.shape[-1]) if prior is None else np.asarray(prior, float)
    T = _row_transform(tau, row_scale, whitening, "least_squares")
    A = np.einsum("ab,kbp->kap", T, Y).reshape(-1, Y.shape[-1])
    b = ((tau - Y @ prior) @ T.T).reshape(-1)
    delta, *_ = np.linalg.lstsq(A, b, rcond=1e-10)
    return prior + delta


def _row_transform(tau, row_scale, whitening, where):
    """The (nv, nv) matrix applied to every sample's equations: ``whitening``, or the diagonal
    ``1 / row_scale`` (default: 1 / RMS of tau_j)."""
    nv = tau.shape[1]
    if whitening is not None:
        T = np.asarray(whitening, float)
        if T.shape != (nv, nv) or not np.all(np.isfinite(T)):
            raise ValueError(f"{where}: whitening must be a finite ({nv}, {nv}) matrix, got shape {T.shape}")
        return T
    scale = np.sqrt(np.mean(tau ** 2, 0)) if row_scale is None else np.asarray(row_scale, float)
    if scale.shape != (nv,):
        raise ValueError(f"{where}: row_scale must have shape ({nv},), got {scale.shape}")
    return np.diag(1.0 / np.where(scale > 0, scale, 1.0))


def residual_whitening(residual, floor=None):
    """T (nv, nv) with ``T^T T = Sigma^-1``, Sigma the covariance across the generalised coordinates
    of a residual (N, nv) (rows the samples or windows of one fit): the weight of generalised
    least squares, which is the best linear unbiased estimate when the equations of one sample
    have correlated errors of covariance Sigma (Aitken 1935) and is what the filtered regression's
    rows have: the measurement noise of v enters every coordinate through ``M(q) v`` (eq. 2.13).

    A coordinate whose residual standard deviation is below ``floor`` (nv,) (default 1e-12 of the
    largest) is weighed with that floor instead (a fixed base's zero rows, an exactly fitted
    coordinate), so T stays finite; the correlations are regularised by 1e-10 on the diagonal.
    """
    r = np.asarray(residual, float)
    if r.ndim != 2 or r.shape[0] < 2:
        raise ValueError(f"residual_whitening: residual must be (N >= 2, nv), got shape {r.shape}")
    r = r - r.mean(0)
    s = np.sqrt(np.mean(r ** 2, 0))
    floor = 1e-12 * max(s.max(), np.finfo(float).tiny) if floor is None else np.asarray(floor, float)
    small = s <= floor
    s = np.where(small, floor, s)
    u = r / s
    C = (u.T @ u) / len(u)
    C[small, :] = 0.0
    C[:, small] = 0.0
    C[np.diag_indices_from(C)] = np.where(small, 1.0, np.diag(C)) + 1e-10
    L = np.linalg.cholesky(np.linalg.inv(C))  # C^-1 = L L^T
    return L.T / s[None, :]


GLS_ITERATIONS = 3
"""Refits of :func:`generalised_least_squares` (and so of ``weighting="covariance"``)."""


def generalised_least_squares(Y, tau, prior=None, iterations: int = GLS_ITERATIONS):
    """Feasible generalised least squares of ``Y pi = tau`` (Y (N, nv, P), tau (N, nv)): an RMS-scaled
    :func:`least_squares` fit, then ``iterations`` refits, each weighted by the inverse covariance
    of the previous fit's residual across the generalised coordinates (:func:`residual_whitening`).
    Unidentifiable directions stay at ``prior``, as in :func:`least_squares`.
    Returns (pi (P,), T (nv, nv): the whitening of the last refit).
    """
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"generalised_least_squares: iterations must be a positive int, got {iterations!r}")
    Y, tau = np.asarray(Y, float), np.asarray(tau, float)
    pi = least_squares(Y, tau, prior)
    for _ in range(iterations):
        T = residual_whitening(tau - Y @ pi)
        pi = least_squares(Y, tau, prior, whitening=T)
    return pi, T


@dataclasses.dataclass(frozen=True)
class RegressionResult:
    """Least-squares inertial parameters of a record: the fitted model, its stacked parameters
    pi (10 (n + 1),), the base-parameter map (``independent``, ``beta``, :func:`base_parameters`)
    and the standard errors of the base parameters ``base_std`` (r,): ``sigma^2 (A_B^T A_B)^-1``
    of the row-scaled (or whitened) least squares, sigma^2 from its residual (windows taken as
    independent)."""

    model: Model
    pi: np.ndarray
    independent: np.ndarray
    beta: np.ndarray
    base_std: np.ndarray

    def base(self, pi=None) -> np.ndarray:
        """The base parameters ``beta pi`` of this fit (or of another parameter vector ``pi``)."""
        return self.beta @ (self.pi if pi is None else np.asarray(pi, float))


METHODS = ("filtered", "acceleration")
WEIGHTINGS = ("rms", "covariance")


def identify(model: Model, record, method: str = "filtered", *, width: int = 200, grid: int = 1,
             window: int = 201, polyorder: int = 3, stride: int = 5, weighting: str = "rms",
             impl: str = "auto") -> RegressionResult:
    """The classical identification of the rigid-body parameters from a record (method (b)):
    least squares on a regressor of eq. 2.14, linear in the parameters.

    * ``"filtered"`` (default): :func:`filtered_regression`, Hann windows of ``width`` samples,
      the momentum term on every ``grid``-th sample. No measurement is differentiated and the
      filter is applied to both sides of the equation: exact on noiseless data whatever the
      window.
    * ``"acceleration"``: the velocities smoothed and differentiated by a Savitzky-Golay filter
      of ``window`` samples (:func:`jaxvm.sysid.record.smoothed`; q and tau get the same filter),
      every ``stride``-th sample (the first and last ``window`` dropped) into :func:`regressor`.
      Filtering the signals before the nonlinear regressor biases the estimate (by the
      filter's error on ``C(q, v) v`` and ``M(q) vdot``), however long the record.

    ``weighting``: ``"rms"`` (default) scales each coordinate by the RMS of its forces
    (:func:`least_squares`' default); ``"covariance"`` weighs the equations of each window by the
    inverse covariance of the residual across the coordinates (:func:`generalised_least_squares`,
    three refits): the noise of v, q and the attitude enters all coordinates through ``M(q) v``
    and ``b``, so the rows of one window are correlated (0.9 and more between the base's pitch
    moment and the two pitch joints of the BlueROV2 + Alpha 5 arm). docs/sysid.md compares the
    two; ``"covariance"`` has the smaller errors on most noisy records, not on all.

    Unidentifiable directions keep ``model``'s values (the prior); :attr:`RegressionResult.base`
    gives the identifiable combinations.
    """
    if method not in METHODS:
        raise ValueError(f"identify: method must be one of {METHODS}, got {method!r}")
    if weighting not in WEIGHTINGS:
        raise ValueError(f"identify: weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if method == "filtered":
        Y, F = filtered_regression(model, record, width, grid, impl=impl)
    else:
        Y, F = acceleration_regression(model, record, window, polyorder, stride, impl=impl)
    return fit_regression(model, Y, F, weighting)


def acceleration_regression(model: Model, record, window: int = 201, polyorder: int = 3, stride: int = 5, *,
                            impl: str = "auto"):
    """(Y, F): :func:`regressor` at every ``stride``-th sample of the Savitzky-Golay-smoothed record
    (:func:`jaxvm.sysid.record.smoothed`, ``window`` samples; the first and last ``window``
    dropped) with the smoothed forces: the textbook regression of :func:`identify`'s
    ``"acceleration"`` method. Y (samples, m + n, 10 (n + 1)), F (samples, m + n)."""
    from jaxvm.sysid.record import smoothed

    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"acceleration_regression: stride must be a positive int, got {stride!r}")
    rec, vdot = smoothed(record, window, polyorder)
    keep = slice(window, len(rec) - window, stride)
    if len(range(len(rec))[keep]) < 1:
        raise ValueError(f"acceleration_regression: the record ({len(rec)} samples) is too short for "
                         f"window = {window}")
    states = jax.tree.map(lambda x: x[keep], rec.states())
    return np.asarray(stacked_regressor(model, states, jnp.asarray(vdot[keep]), impl=impl)), rec.tau[keep]


def fit_regression(model: Model, Y, F, weighting: str = "rms") -> RegressionResult:
    """The least-squares fit of a regression ``Y pi = F`` (Y (N, nv, P), F (N, nv); the rows of
    :func:`filtered_regression` or of :func:`regressor`), weighted as ``weighting`` says
    (:func:`identify`), with ``model``'s parameters as the prior of the unidentifiable directions,
    the base parameters of Y and their standard errors."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"fit_regression: weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    Y, F = np.asarray(Y, float), np.asarray(F, float)
    independent, beta = base_parameters(Y)
    prior = np.asarray(model_parameters(model), float)
    if weighting == "covariance":
        pi, T = generalised_least_squares(Y, F, prior)
    else:
        pi, T = least_squares(Y, F, prior), _row_transform(F, None, None, "fit_regression")
    A = np.einsum("ab,kbp->kap", T, Y[..., independent]).reshape(-1, len(independent))
    r = ((Y @ pi - F) @ T.T).reshape(-1)
    sigma2 = float(r @ r) / max(r.size - len(independent), 1)
    base_std = np.sqrt(sigma2 * np.diag(np.linalg.pinv(A.T @ A)))
    return RegressionResult(with_parameters(model, pi), pi, independent, beta, base_std)
