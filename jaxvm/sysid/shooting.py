"""Identification by gradient descent through batched rollouts on multiple shooting windows.

The record (:class:`jaxvm.sysid.record.Record`) is cut into W windows of K samples. Window w
starts from its own initial state ``x_w = x~_w (+) S delta_w`` (the measured state moved by a
free correction ``delta_w`` in units of the channel scales S: ``R exp(S_R dtheta^)``,
``p + S_p dp``, ``q + S_q dq``, ``v + S_v dv``) and is integrated
with :func:`jaxvm.rollout` under the recorded forces (held over each sample period). The loss
is the mean square of the weighted differences between the simulated and the measured samples
of every window, the initial one included (which anchors ``delta_w``)::

    L(theta, delta) = 1/(W (K + 1)) sum_w sum_k |S^-1 (x_wk(theta, delta_w) - x~_wk)|^2

(attitude difference ``log(R~^T R)``; S the per-channel scale of :func:`channel_scales`). The
windows are independent rollouts, so they run under one ``jit(vmap)``, and the gradient reaches
the parameters theta and the corrections through ``jax.grad`` of the rollout; short windows keep
an unstable or badly initialised model from diverging (multiple shooting, Bock and Plitt 1984),
where one long rollout (single shooting) would. The optimiser is optax's L-BFGS (``"lbfgs"``,
with its zoom line search) or Adam (``"adam"``).

Parameters and their constraints (:class:`Parametrisation`), all unconstrained numbers theta:
diagonal added mass ``a = a0 exp(theta)`` (positive) or a full added mass ``A = S L L^T S``
(positive definite, log-Cholesky :func:`jaxvm.sysid.inertial.spd`); linear and quadratic damping
``d = s theta^2`` (non-negative); body inertias through the pseudo-inertia log-Cholesky factor
(:func:`jaxvm.sysid.inertial.pseudo_inertia_parameters`: positive mass, positive-definite
inertia). Scales come from the initial guess, so theta is of order one.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvm import lie
from jaxvm.hydro import Hydro
from jaxvm.integrate import rollout
from jaxvm.model import Model, State
from jaxvm.sysid import inertial
from jaxvm.sysid.record import Record
from jaxvm.system import System

QUANTITIES = ("added_mass", "drag_linear", "drag_quadratic", "inertia")
ADDED_MASS_FORMS = ("diagonal", "full")


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """What is identified: per quantity, the names of the bodies whose values are free.

    ``added_mass``, ``drag_linear``, ``drag_quadratic``: bodies whose hydrodynamic diagonal (or,
    with ``added_mass_form="full"``, whole added mass) is fitted; ``inertia``: bodies whose 10
    inertial parameters are fitted. Everything else keeps the initial guess.
    """

    added_mass: tuple[str, ...] = ()
    drag_linear: tuple[str, ...] = ()
    drag_quadratic: tuple[str, ...] = ()
    inertia: tuple[str, ...] = ()
    added_mass_form: str = "diagonal"

    def check(self, model: Model) -> Parametrisation:
        if self.added_mass_form not in ADDED_MASS_FORMS:
            raise ValueError(f"Parametrisation: added_mass_form must be one of {ADDED_MASS_FORMS}, "
                             f"got {self.added_mass_form!r}")
        for q in QUANTITIES:
            names = getattr(self, q)
            if isinstance(names, str) or not isinstance(names, Sequence):
                raise TypeError(f"Parametrisation: {q} must be a tuple of body names, got {names!r}")
            for name in names:
                if name not in model.body_names:
                    raise ValueError(f"Parametrisation: {q}: no body named {name!r}; bodies are "
                                     f"{list(model.body_names)}")
        if not any(getattr(self, q) for q in QUANTITIES):
            raise ValueError("Parametrisation: nothing to identify (every body list is empty)")
        return self


def _scale(x):
    """Per-entry scales of a diagonal guess: the entry, or where it is zero the mean of the
    nonzero entries of its kind (force or moment), or 1."""
    x = np.abs(np.asarray(x, float))
    out = x.copy()
    for block in (slice(0, 3), slice(3, 6)):
        nz = x[block][x[block] > 0]
        fill = nz.mean() if nz.size else 1.0
        out[block] = np.where(x[block] > 0, x[block], fill)
    return out


def initial_parameters(model: Model, hydro: Hydro, spec: Parametrisation):
    """(theta, scales): the unconstrained numbers that reproduce the guess ``(model, hydro)`` and
    the scales that :func:`apply` multiplies them by (a pytree of arrays, a static-shaped dict)."""
    spec.check(model)
    theta, scales = {}, {}
    A, Dl, Dq = (np.asarray(x, float) for x in (hydro.added_mass, hydro.drag_linear, hydro.drag_quadratic))
    if spec.added_mass:
        idx = [model.body_id(b) for b in spec.added_mass]
        if spec.added_mass_form == "diagonal":
            a0 = np.stack([np.diagonal(A[i]) for i in idx])
            s = np.stack([_scale(a) for a in a0])
            theta["added_mass"] = np.log(np.maximum(a0, 1e-6 * s) / s)
        else:
            s = np.stack([_scale(np.diagonal(A[i])) for i in idx])
            theta["added_mass"] = np.stack([np.asarray(inertial.spd_inverse(
                A[i] / np.sqrt(np.outer(si, si)) + 1e-9 * np.eye(6))) for i, si in zip(idx, s, strict=True)])
        scales["added_mass"] = s
    for q, D in (("drag_linear", Dl), ("drag_quadratic", Dq)):
        if getattr(spec, q):
            d0 = np.stack([np.diagonal(D[model.body_id(b)]) for b in getattr(spec, q)])
            s = np.stack([_scale(d) for d in d0])
            theta[q] = np.sqrt(np.where(d0 > 0, d0 / s, 1.0))  # a zero guess starts at the scale (x = 0 is flat)
            scales[q] = s
    if spec.inertia:
        idx = [model.body_id(b) for b in spec.inertia]
        pi = np.asarray(inertial.parameters_from_inertia(model.inertia), float)[idx]
        theta["inertia"] = np.asarray(inertial.pseudo_inertia_inverse(pi))
        scales["inertia"] = np.ones_like(pi)
    dtype = model.inertia.dtype
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), theta), jax.tree.map(lambda x: jnp.asarray(x, dtype), scales)


def apply(model: Model, hydro: Hydro, spec: Parametrisation, theta, scales) -> tuple[Model, Hydro]:
    """The (model, hydro) of parameters theta (differentiable in theta; :func:`initial_parameters`)."""
    A, Dl, Dq, I = hydro.added_mass, hydro.drag_linear, hydro.drag_quadratic, model.inertia
    d = jnp.arange(6)
    for j, b in enumerate(spec.added_mass):
        i = model.body_id(b)
        s = scales["added_mass"][j]
        if spec.added_mass_form == "diagonal":
            A = A.at[i, d, d].set(s * jnp.exp(theta["added_mass"][j]))
        else:
            r = jnp.sqrt(s)
            A = A.at[i].set(r[:, None] * inertial.spd(theta["added_mass"][j], 6) * r[None, :])
    for j, b in enumerate(spec.drag_linear):
        Dl = Dl.at[model.body_id(b), d, d].set(scales["drag_linear"][j] * theta["drag_linear"][j] ** 2)
    for j, b in enumerate(spec.drag_quadratic):
        Dq = Dq.at[model.body_id(b), d, d].set(scales["drag_quadratic"][j] * theta["drag_quadratic"][j] ** 2)
    for j, b in enumerate(spec.inertia):
        I = I.at[model.body_id(b)].set(inertial.inertia_from_parameters(
            inertial.pseudo_inertia_parameters(theta["inertia"][j])))
    model = dataclasses.replace(model, inertia=I)
    return model, dataclasses.replace(hydro, added_mass=A, drag_linear=Dl, drag_quadratic=Dq)


# -- windows and the loss -----------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Windows:
    """W shooting windows of K steps: measured states (W, K + 1, ...) and forces (W, K, nv)."""

    R: jax.Array
    p: jax.Array
    q: jax.Array
    v: jax.Array
    tau: jax.Array
    dt: jax.Array


def windows(record: Record, steps: int, stride: int | None = None) -> Windows:
    """Cut ``record`` into windows of ``steps`` sample periods, one every ``stride`` samples
    (default ``steps``: adjacent windows share their end samples)."""
    N = len(record)
    stride = steps if stride is None else stride
    if not (isinstance(steps, int) and 1 <= steps < N):
        raise ValueError(f"windows: steps must be an int in [1, {N - 1}] (the record has {N} samples), got {steps!r}")
    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"windows: stride must be a positive int, got {stride!r}")
    starts = np.arange(0, N - steps, stride)
    take = starts[:, None] + np.arange(steps + 1)[None]
    return Windows(R=jnp.asarray(record.R[take]), p=jnp.asarray(record.p[take]), q=jnp.asarray(record.q[take]),
                   v=jnp.asarray(record.v[take]), tau=jnp.asarray(record.tau[take[:, :-1]]),
                   dt=jnp.asarray(record.dt))


def channel_scales(record: Record, floor: float = 1e-6):
    """Per-channel scales S of the loss: the standard deviation over the record of p (3), q (n)
    and v (m + n), 1 rad for the attitude; at least ``floor`` times the largest of their kind."""
    def std(x):
        s = np.std(x, 0)
        return np.maximum(s, floor * max(s.max(initial=0.0), 1e-300))

    return dict(rot=jnp.ones(3), p=jnp.asarray(std(record.p)), q=jnp.asarray(std(record.q)),
                v=jnp.asarray(std(record.v)))


def _perturbed(w: Windows, delta, scales):
    """The initial states of the windows moved by the corrections delta, which are in units of
    the channel scales (so that they are of the size of the parameters theta, and the problem
    well conditioned for the optimiser)."""
    R = w.R[:, 0] @ jax.vmap(lie.so3_exp)(delta["rot"] * scales["rot"])
    return State(R=R, p=w.p[:, 0] + delta["p"] * scales["p"], q=w.q[:, 0] + delta["q"] * scales["q"],
                 v=w.v[:, 0] + delta["v"] * scales["v"])


def zero_corrections(w: Windows):
    """The corrections delta = 0 of every window (the measured initial states)."""
    W = w.R.shape[0]
    return {k: jnp.zeros((W, getattr(w, k).shape[-1] if k != "rot" else 3), w.v.dtype)
            for k in ("rot", "p", "q", "v")}


def shooting_loss(system: System, w: Windows, delta, scales, integrator_substeps: int = 1):
    """The multiple-shooting loss of ``system`` on windows ``w`` with corrections ``delta`` (in
    units of ``scales``, :func:`channel_scales`; module docstring); jit, vmap over windows
    inside, and grad in ``system``'s arrays and delta."""
    x0 = _perturbed(w, delta, scales)
    sub = integrator_substeps

    def one(s0, taus):
        _, traj = rollout(system, s0, jnp.repeat(taus, sub, axis=0), w.dt / sub)
        pick = lambda x: jnp.concatenate([s0_leaf(x, s0), getattr(traj, x)[sub - 1::sub]], 0)
        return pick("R"), pick("p"), pick("q"), pick("v")

    def s0_leaf(name, s0):
        return getattr(s0, name)[None]

    R, p, q, v = jax.vmap(one)(x0, w.tau)
    rot = jax.vmap(jax.vmap(lie.so3_log))(jnp.swapaxes(w.R, -1, -2) @ R)
    terms = [rot / scales["rot"], (p - w.p) / scales["p"], (q - w.q) / scales["q"], (v - w.v) / scales["v"]]
    return sum(jnp.mean(jnp.sum(t ** 2, -1)) for t in terms)


def _strong(tree):
    """The leaves without JAX's weak types, so that a jitted step sees one signature from its
    first call on (optax's initial states hold weakly typed scalars)."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, jnp.result_type(x)), tree)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The fitted (model, hydro), the final theta and corrections, and the loss history."""

    model: Model
    hydro: Hydro
    theta: dict
    delta: dict
    losses: np.ndarray


@functools.cache
def _optimizer(name: str, learning_rate: float):
    return optax.lbfgs() if name == "lbfgs" else optax.adam(learning_rate)


def _fit_loss(params, model, hydro, w, S, scales, spec, integrator, substeps, fit_initial_states):
    m, h = apply(model, hydro, spec, params["theta"], scales)
    delta = params["delta"] if fit_initial_states else jax.lax.stop_gradient(params["delta"])
    return shooting_loss(System.make(m, hydro=h, integrator=integrator), w, delta, S, substeps)


@functools.partial(jax.jit, static_argnames=("spec", "optimizer", "learning_rate", "integrator", "substeps",
                                             "fit_initial_states"))
def _update(params, state, model, hydro, w, S, scales, spec, optimizer, learning_rate, integrator, substeps,
            fit_initial_states):
    """One optimiser step; jitted once per problem shape (the data are arguments, not constants)."""
    opt = _optimizer(optimizer, learning_rate)
    loss = functools.partial(_fit_loss, model=model, hydro=hydro, w=w, S=S, scales=scales, spec=spec,
                             integrator=integrator, substeps=substeps, fit_initial_states=fit_initial_states)
    if optimizer == "lbfgs":
        value, grad = optax.value_and_grad_from_state(loss)(params, state=state)
        updates, state = opt.update(grad, state, params, value=value, grad=grad, value_fn=loss)
    else:
        value, grad = jax.value_and_grad(loss)(params)
        updates, state = opt.update(grad, state, params)
    return _strong((optax.apply_updates(params, updates), state, value))


@functools.partial(jax.jit, static_argnames=("spec", "optimizer", "learning_rate", "integrator", "substeps",
                                             "fit_initial_states"))
def _final_loss(params, model, hydro, w, S, scales, spec, optimizer, learning_rate, integrator, substeps,
                fit_initial_states):
    return _fit_loss(params, model, hydro, w, S, scales, spec, integrator, substeps, fit_initial_states)


def fit(model: Model, hydro: Hydro, record: Record, spec: Parametrisation, *, window_steps: int = 25,
        iterations: int = 300, optimizer: str = "lbfgs", learning_rate: float = 1e-2, integrator: str = "rkmk4",
        integrator_substeps: int = 1, fit_initial_states: bool = True, tol: float = 1e-10,
        callback=None) -> FitResult:
    """Fit the parameters of ``spec`` to ``record`` from the initial guess ``(model, hydro)``.

    ``window_steps`` sample periods per shooting window; ``iterations`` optimiser steps at most
    (L-BFGS: each with its line search; it stops once the relative decrease of the loss over an
    iteration is below ``tol``); ``fit_initial_states`` frees the windows' initial states
    (multiple shooting proper) or keeps the measured ones; ``integrator_substeps`` integrator
    steps per sample period. ``callback(i, loss)`` is called after every iteration. Returns a
    :class:`FitResult`.
    """
    spec.check(model)
    if optimizer not in ("lbfgs", "adam"):
        raise ValueError(f"fit: optimizer must be 'lbfgs' or 'adam', got {optimizer!r}")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"fit: iterations must be a positive int, got {iterations!r}")
    w = windows(record, window_steps)
    S = channel_scales(record)
    theta0, scales = initial_parameters(model, hydro, spec)
    params = dict(theta=theta0, delta=zero_corrections(w))
    static = dict(spec=spec, optimizer=optimizer, learning_rate=float(learning_rate), integrator=integrator,
                  substeps=int(integrator_substeps), fit_initial_states=bool(fit_initial_states))
    params, state = _strong((params, _optimizer(optimizer, float(learning_rate)).init(params)))
    losses = []
    for i in range(iterations):
        params, state, value = _update(params, state, model, hydro, w, S, scales, **static)
        losses.append(float(value))
        if callback is not None:
            callback(i, losses[-1])
        if i > 0 and abs(losses[-2] - losses[-1]) <= tol * max(abs(losses[-2]), 1e-300):
            break
    if optimizer == "lbfgs":  # the line search left the loss at the final parameters in the state
        final = float(optax.tree_utils.tree_get(state, "value"))
    else:
        final = float(_final_loss(params, model, hydro, w, S, scales, **static))
    fitted_model, fitted_hydro = apply(model, hydro, spec, params["theta"], scales)
    return FitResult(fitted_model, fitted_hydro, params["theta"], params["delta"], np.asarray(losses + [final]))
