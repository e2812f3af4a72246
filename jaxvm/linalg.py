"""Small dense linear algebra for the dynamics (M is SPD and bounded, thesis eq. 2.13), and the
choice of implementation.

Two implementations trace the same algorithms (:mod:`jaxvm.kinematics` ``ops``):

* ``"dense"``: small array operations over the bodies of a tree level (the CPU default);
* ``"unrolled"``: *unrolled scalars*, where a vector is a tuple of scalars and a matrix a tuple of
  rows, each scalar a JAX array (any shape; under ``vmap`` a batch of numbers) or a plain Python
  number standing for a structural constant (0 or 1: an entry of H, a zero block of Ad, the zero
  acceleration of the bias forces). The helpers below drop products with a structural zero and
  multiplications by a structural one at trace time, so the traced program holds only the
  arithmetic that is needed and is made of elementwise operations alone: XLA fuses a whole
  forward-dynamics evaluation into a few loop kernels (the accelerator default).

:func:`resolve_impl` is the one place where an ``impl`` argument is checked and ``"auto"`` resolved.
:func:`spd_solve` is a Cholesky factorisation and two triangular solves, unrolled into scalars
(``"unrolled"``, n <= :data:`UNROLL_MAX`) or in column-by-column array operations
(:func:`spd_solve_columns`) otherwise; it makes no LAPACK call at any size.
"""

from __future__ import annotations

import contextlib
import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np

UNROLL_MAX = 24
"""Largest matrix size that :func:`spd_solve` factorises into unrolled scalars (O(n^3) traced
operations); larger systems use :func:`spd_solve_columns` on every implementation."""

IMPLS = ("auto", "dense", "unrolled")
"""Values of the ``impl`` argument of the dynamics functions."""


def resolve_impl(impl: str) -> str:
    """Check an ``impl`` argument and resolve ``"auto"``: ``"dense"`` on the CPU (whose XLA
    compiler duplicates large elementwise graphs per output and compiles the unrolled code
    slowly), ``"unrolled"`` on other backends. Raises ``ValueError`` naming ``impl`` otherwise."""
    if not isinstance(impl, str) or impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    if impl == "auto":
        return "dense" if jax.default_backend() == "cpu" else "unrolled"
    return impl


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
    program (its structural zeros are dropped), as the unrolled hydrodynamic parameters of
    :mod:`jaxvm.hydro` use it."""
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
    operations, one column per step, with no LAPACK call (jaxlib's batched ``potrf`` waits on the
    intra-op thread pool it runs on, and two of them in one program can deadlock a 2-core CPU).

    Right-looking: column j of L is column j of the updated M over the root of its pivot, then M
    loses ``l_j l_j^T``; the triangular solves run column by column the same way. O(n) traced
    operations. Only the lower triangle of M is read.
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


def spd_solve(M, b, *, impl: str = "auto"):
    """Solve ``M x = b`` for a symmetric positive-definite M (..., n, n) by Cholesky.

    ``b`` is (..., n) or (..., n, k). With ``impl="unrolled"`` (see :func:`resolve_impl`) and
    n <= :data:`UNROLL_MAX` the factorisation and the solves are unrolled into elementwise
    operations (fusible, no cuSOLVER/cuBLAS call); otherwise :func:`spd_solve_columns`. No size
    reaches LAPACK. Only the lower triangle of M is read.
    """
    impl = resolve_impl(impl)
    M = jnp.asarray(M)
    b = jnp.asarray(b)
    n = M.shape[-1]
    dtype = jnp.result_type(M.dtype, b.dtype)
    M = M.astype(dtype)
    b = b.astype(dtype)
    vector = b.ndim == M.ndim - 1
    if n == 0:
        return jnp.zeros(jnp.broadcast_shapes(M.shape[:-2], b.shape[:-1] if vector else b.shape[:-2])
                         + ((0,) if vector else (0, b.shape[-1])), dtype)
    if impl == "dense" or n > UNROLL_MAX:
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
