"""Trace-time argument checks for the public functions: errors that name the argument, the
expected shape and the actual one, raised before JAX broadcasts or clamps anything.

Shapes are static under ``jit``, so these checks cost nothing in a compiled program; under
``vmap`` the batch axis is not visible, so ``shape`` is the per-example shape.
"""

from __future__ import annotations

import jax.numpy as jnp


def shape(name: str, x, expected: tuple[int, ...], where: str = "") -> None:
    """Raise ``ValueError`` unless ``x`` has exactly the shape ``expected``."""
    actual = tuple(jnp.shape(x))
    if actual != tuple(expected):
        at = f"{where}: " if where else ""
        raise ValueError(f"{at}{name} must have shape {tuple(expected)}, got {actual}")


def trailing(name: str, x, expected: tuple[int, ...], where: str = "") -> None:
    """Raise ``ValueError`` unless ``x`` has at least one leading axis and then ``expected``
    (a sequence, e.g. the (T, nv) torques of a rollout)."""
    actual = tuple(jnp.shape(x))
    k = len(expected)
    if len(actual) != k + 1 or actual[1:] != tuple(expected):
        at = f"{where}: " if where else ""
        raise ValueError(f"{at}{name} must have shape (T,) + {tuple(expected)}, got {actual}")
