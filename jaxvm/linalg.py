"""Small dense linear algebra for the dynamics (M is SPD and bounded, eq. 2.13).

The hot path of the library works on *unrolled scalars*: a vector is a tuple of scalars and a
matrix a tuple of rows, where each scalar is either a JAX array (any shape; under ``vmap`` a
batch of numbers) or a plain Python number standing for a structural constant (0 or 1: an
entry of H, a zero block of Ad, the zero acceleration of the bias forces). The helpers below drop
products with a structural zero and multiplications by a structural one at trace time, so the
traced program holds only the arithmetic that is really needed, and it is made of elementwise
operations alone: XLA fuses a whole forward-dynamics evaluation into a few loop kernels instead
of launching batched matrix products and LAPACK-style factorisations for 6x6 and 12x12 blocks.

:func:`spd_solve` is the public entry point: a Cholesky factorisation and two triangular solves,
unrolled or in column-by-column array operations (:func:`spd_solve_columns`, no LAPACK call) for
static sizes up to :data:`UNROLL_MAX`, ``jax.scipy.linalg.cho_solve`` beyond that.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

UNROLL_MAX = 24
"""Largest matrix size that :func:`spd_solve` factorises unrolled (O(n^3) traced operations)."""

IMPLEMENTATION = os.environ.get("JAXVM_IMPL", "auto")
"""Which formulation the dynamics and :func:`spd_solve` trace: ``"unrolled"`` (elementwise
scalar code: a few fused loop kernels on a GPU), ``"dense"`` (small batched matrix products and
LAPACK-style factorisations) or ``"auto"`` (the default: unrolled unless the default JAX backend is
the CPU, whose XLA compiler duplicates large elementwise graphs per output and compiles the
unrolled code very slowly). Set it here or through the environment variable ``JAXVM_IMPL``. Both
compute the same functions; the choice is made when a function is traced."""


def use_unrolled() -> bool:
    """Whether the unrolled formulation is traced now (see :data:`IMPLEMENTATION`)."""
    impl = IMPLEMENTATION
    if impl == "auto":
        return jax.default_backend() != "cpu"
    if impl not in ("unrolled", "dense"):
        raise ValueError(f"jaxvm.linalg.IMPLEMENTATION must be 'auto', 'unrolled' or 'dense', got {impl!r}")
    return impl == "unrolled"


# -- structural scalars ---------------------------------------------------------------------------
def is_const(x) -> bool:
    return isinstance(x, numbers.Number)


def is_zero(x) -> bool:
    return isinstance(x, numbers.Number) and x == 0


def is_one(x) -> bool:
    return isinstance(x, numbers.Number) and x == 1


def add(a, b):
    if is_zero(a):
        return b
    if is_zero(b):
        return a
    return a + b


def sub(a, b):
    if is_zero(b):
        return a
    if is_zero(a):
        return -b
    return a - b


def neg(a):
    return 0.0 if is_zero(a) else -a


def mul(a, b):
    if is_zero(a) or is_zero(b):
        return 0.0
    if is_one(a):
        return b
    if is_one(b):
        return a
    return a * b


def dot(xs, ys):
    """sum_i xs[i] ys[i], skipping structural zeros."""
    acc = 0.0
    for x, y in zip(xs, ys, strict=True):
        acc = add(acc, mul(x, y))
    return acc


def vadd(x, y):
    return tuple(add(a, b) for a, b in zip(x, y, strict=True))


def vsub(x, y):
    return tuple(sub(a, b) for a, b in zip(x, y, strict=True))


def vscale(s, x):
    return tuple(mul(s, a) for a in x)


def vneg(x):
    return tuple(neg(a) for a in x)


def cross(a, b):
    return (sub(mul(a[1], b[2]), mul(a[2], b[1])),
            sub(mul(a[2], b[0]), mul(a[0], b[2])),
            sub(mul(a[0], b[1]), mul(a[1], b[0])))


def matvec(A, x):
    return tuple(dot(row, x) for row in A)


def matTvec(A, x):
    """A^T x."""
    return tuple(dot([row[j] for row in A], x) for j in range(len(A[0])))


def matmul(A, B):
    cols = list(zip(*B, strict=True))
    return tuple(tuple(dot(row, col) for col in cols) for row in A)


def transpose(A):
    return tuple(tuple(col) for col in zip(*A, strict=True))


_BAKE = [False]


@contextlib.contextmanager
def baked_constants():
    """Inside this context, :func:`unpack_vector` and :func:`unpack_matrix` turn concrete (non-traced)
    1-D and 2-D arrays into Python floats: the model's numbers become constants of the traced
    program (its structural zeros are dropped), as a fused GPU kernel (jaxvm.fused) needs."""
    _BAKE.append(True)
    try:
        yield
    finally:
        _BAKE.pop()


def _bakeable(x, ndim):
    return _BAKE[-1] and not isinstance(x, jax.core.Tracer) and np.ndim(x) == ndim


def unpack_vector(x, n: int | None = None):
    """Array (..., n) -> tuple of n arrays (...); a tuple or list of scalars passes through."""
    if isinstance(x, (tuple, list)):
        return tuple(x)
    if _bakeable(x, 1):
        return tuple(float(e) for e in np.asarray(x))
    n = x.shape[-1] if n is None else n
    return tuple(x[..., i] for i in range(n))


def unpack_matrix(A):
    """Array (..., r, c) -> tuple of r rows of c arrays (...); nested tuples pass through."""
    if isinstance(A, (tuple, list)):
        return tuple(tuple(row) for row in A)
    if _bakeable(A, 2):
        return tuple(tuple(float(e) for e in row) for row in np.asarray(A))
    return tuple(tuple(A[..., i, j] for j in range(A.shape[-1])) for i in range(A.shape[-2]))


def sqrt(x):
    return math.sqrt(x) if is_const(x) else jnp.sqrt(x)


def _materialise(x, like):
    if is_const(x):
        return jnp.full(like.shape, x, like.dtype)
    return jnp.broadcast_to(x, like.shape).astype(like.dtype)


def pack_vector(xs, like):
    """Tuple of scalars -> array (..., n); ``like`` gives batch shape and dtype."""
    return jnp.stack([_materialise(x, like) for x in xs], -1)


def pack_matrix(rows, like):
    return jnp.stack([pack_vector(r, like) for r in rows], -2)


# -- unrolled Cholesky ------------------------------------------------------------------------------
def cholesky_unrolled(M):
    """Lower Cholesky factor of a symmetric positive-definite matrix given as scalar rows.

    Returns ``(L, inv_diag)``: L as rows of scalars (only ``j <= i`` used) and the reciprocals of
    its diagonal, so the solves multiply instead of divide. Only the lower triangle of M is read.
    """
    n = len(M)
    L = [[0.0] * n for _ in range(n)]
    inv = [0.0] * n
    for j in range(n):
        s = M[j][j]
        for k in range(j):
            s = sub(s, mul(L[j][k], L[j][k]))
        d = sqrt(s)
        L[j][j] = d
        inv[j] = 1.0 / d
        for i in range(j + 1, n):
            s = M[i][j]
            for k in range(j):
                s = sub(s, mul(L[i][k], L[j][k]))
            L[i][j] = mul(s, inv[j])
    return L, inv


def cholesky_solve_unrolled(L, inv, b):
    """Solve ``L L^T x = b`` for scalar b entries (each may carry trailing right-hand-side axes)."""
    n = len(L)
    y = [0.0] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = sub(s, mul(L[i][k], y[k]))
        y[i] = mul(s, inv[i])
    x = [0.0] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = sub(s, mul(L[k][i], x[k]))
        x[i] = mul(s, inv[i])
    return tuple(x)


def spd_solve_unrolled(M, b):
    """Solve ``M x = b`` with M (scalar rows, SPD) and b a tuple of scalars."""
    L, inv = cholesky_unrolled(M)
    return cholesky_solve_unrolled(L, inv, b)


def spd_solve_columns(M, B):
    """Solve ``M X = B`` (M (..., n, n) SPD, B (..., n, k)) by a Cholesky factorisation in array
    operations, one column per step: the dense formulation for n <= :data:`UNROLL_MAX`.

    It replaces LAPACK's batched ``potrf`` on the CPU: jaxlib 0.10.2 splits a batched ``potrf``
    over the intra-op thread pool and waits for the pieces on that pool, so two of them in one
    program can deadlock on a 2-core machine (both workers wait for work queued behind them).
    Right-looking: column j of L is column j of the updated M over the root of its pivot, then M loses
    ``l_j l_j^T``; the solves run column by column the same way. O(n) traced operations, no
    custom call. On a 2-core CPU, for 1024 systems already on the device, it takes 1.2-1.6x LAPACK's
    time at n = 12 and 1.7-2.2x at n = 18 (float32 in two runs, float64 in one); that is the price of
    never hanging.
    """
    n = M.shape[-1]
    batch = jnp.broadcast_shapes(M.shape[:-2], B.shape[:-2])
    A = jnp.broadcast_to(M, batch + (n, n))
    B = jnp.broadcast_to(B, batch + B.shape[-2:])
    rows = jnp.arange(n)
    cols, inv = [], []
    for j in range(n):
        r = jax.lax.rsqrt(A[..., j, j])
        col = jnp.where(rows >= j, A[..., :, j] * r[..., None], 0)  # only the lower triangle is read
        cols.append(col)
        inv.append(r[..., None])
        if j + 1 < n:
            A = A - col[..., :, None] * col[..., None, :]
    L = jnp.stack(cols, -1)
    ys = []
    for j in range(n):  # L Y = B
        ys.append(B[..., j, :] * inv[j])
        B = B - L[..., :, j, None] * ys[j][..., None, :]
    Y = jnp.stack(ys, -2)
    xs = [None] * n
    for i in reversed(range(n)):  # L^T X = Y
        xs[i] = Y[..., i, :] * inv[i]
        Y = Y - L[..., i, :, None] * xs[i][..., None, :]
    return jnp.stack(xs, -2)


def spd_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive-definite M (..., n, n) by Cholesky.

    ``b`` is (..., n) or (..., n, k). With the unrolled formulation (:func:`use_unrolled`) and
    n <= :data:`UNROLL_MAX` the factorisation and the solves are unrolled into elementwise
    operations (fusible, no cuSOLVER/cuBLAS call); with the dense one, :func:`spd_solve_columns`;
    beyond ``UNROLL_MAX``, ``jax.scipy.linalg.cho_solve``.
    Only the lower triangle of M is read.
    """
    M = jnp.asarray(M)
    b = jnp.asarray(b)
    n = M.shape[-1]
    if n > UNROLL_MAX or n == 0:
        return jsl.cho_solve(jsl.cho_factor(M, lower=True), b)
    dtype = jnp.result_type(M.dtype, b.dtype)
    M = M.astype(dtype)
    b = b.astype(dtype)
    vector = b.ndim == M.ndim - 1
    if not use_unrolled():
        return spd_solve_columns(M, b[..., None])[..., 0] if vector else spd_solve_columns(M, b)
    if vector:
        Ms = unpack_matrix(M)
        bs = unpack_vector(b)
    else:
        Ms = tuple(tuple(e[..., None] for e in row) for row in unpack_matrix(M))
        bs = tuple(b[..., i, :] for i in range(n))
    x = spd_solve_unrolled(Ms, bs)
    shape = jnp.broadcast_shapes(M.shape[:-2], b.shape[:-1] if vector else b.shape[:-2])
    if vector:
        return jnp.stack([jnp.broadcast_to(xi, shape) for xi in x], -1)
    k = b.shape[-1]
    return jnp.stack([jnp.broadcast_to(xi, shape + (k,)) for xi in x], -2)
