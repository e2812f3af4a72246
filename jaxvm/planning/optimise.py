"""The one multi-start optimiser of the planners and of trajectory optimisation.

Every planner minimises a loss from several starting points at once (``vmap`` over the rows of
``x0``: random guesses of one problem, or one guess per scenario of a batch) and keeps, per row,
the best point seen, the start included, so a result is never worse than its guess. One step is
:func:`make_step` (value and gradient, non-finite gradient entries zeroed, one optax update);
:func:`minimise` runs ``steps`` of them inside one ``lax.scan`` (it jits and vmaps, e.g. over sea
states); a host loop may call the jitted step itself to log every iteration (training.trajopt).

:class:`Optimizer` names the update: ``adam`` (optionally with global-norm gradient clipping) or
``lbfgs`` (optax's L-BFGS with a backtracking Armijo line search that keeps the gradient of the
accepted point, so one value-and-grad trace serves the line search).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

METHODS = ("adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class Optimizer:
    """The update rule (hashable: a static argument of the planners)."""

    method: str = "adam"
    lr: float = 0.1  # adam's step, a number or a traced scalar (L-BFGS: unused, the line search sets the step)
    clip: float | None = None  # adam: global-norm gradient clipping, None: none

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"Optimizer: method must be one of {METHODS}, got {self.method!r}")
        if isinstance(self.lr, (int, float)) and self.lr <= 0 or self.clip is not None and self.clip <= 0:
            raise ValueError(f"Optimizer: need lr > 0 and clip None or > 0, got lr={self.lr}, clip={self.clip}")

    def transform(self) -> optax.GradientTransformation:
        if self.method == "lbfgs":
            return optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=15,
                                                                                store_grad=True))
        if self.clip is None:
            return optax.adam(self.lr)
        return optax.chain(optax.clip_by_global_norm(self.clip), optax.adam(self.lr))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Descent:
    """One row's optimiser state: the iterate, the optax state, the best point seen and its loss."""

    x: jax.Array
    opt_state: optax.OptState
    best_x: jax.Array
    best_f: jax.Array


def start(optimizer: Optimizer, x0) -> Descent:
    """The state of a descent from ``x0`` (one row; no point seen yet, ``best_f = inf``)."""
    x0 = jnp.asarray(x0)
    return Descent(x0, optimizer.transform().init(x0), x0, jnp.asarray(jnp.inf, x0.dtype))


def make_step(loss, optimizer: Optimizer):
    """``step(descent, *args) -> (descent, value, grad_norm)``: one update of ``loss(x, *args)`` from
    ``descent.x``; ``value`` and ``grad_norm`` are those of the point before the step, which becomes
    the best point when its value is below the best so far."""
    opt = optimizer.transform()

    def step(d: Descent, *args):
        f = lambda x: loss(x, *args)  # noqa: E731
        if optimizer.method == "lbfgs":
            value, g = optax.value_and_grad_from_state(f)(d.x, state=d.opt_state)
        else:
            value, g = jax.value_and_grad(f)(d.x)
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        better = value < d.best_f
        best_x, best_f = jnp.where(better, d.x, d.best_x), jnp.where(better, value, d.best_f)
        if optimizer.method == "lbfgs":
            upd, st = opt.update(g, d.opt_state, d.x, value=value, grad=g, value_fn=f)
        else:
            upd, st = opt.update(g, d.opt_state, d.x)
        return Descent(optax.apply_updates(d.x, upd), st, best_x, best_f), value, optax.tree.norm(g)

    return step


def minimise(loss, x0, steps: int, optimizer: Optimizer = Optimizer()):
    """Minimise ``loss(x)`` from each row of ``x0`` (vmap): ``steps`` updates in one ``lax.scan``, then
    the final iterate's loss; returns the best point seen and its loss, per row."""
    step = make_step(loss, optimizer)

    def run(x):
        d, _ = jax.lax.scan(lambda d, _: (step(d)[0], None), start(optimizer, x), None, length=steps)
        f = loss(d.x)
        return jnp.where(f < d.best_f, d.x, d.best_x), jnp.minimum(f, d.best_f)

    return jax.vmap(run)(x0)
