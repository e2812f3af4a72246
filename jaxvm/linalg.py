"""Small dense linear algebra for the forward dynamics (M is SPD and bounded, eq. 2.13)."""

from __future__ import annotations

import jax.scipy.linalg as jsl


def spd_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive-definite M by Cholesky."""
    return jsl.cho_solve(jsl.cho_factor(M, lower=True), b)
