"""Lie-group helpers for SO(3) and SE(3) (thesis section 2.3, Murray-Li-Sastry conventions).

Twists are ``V = (v, w)``: linear first, angular second.

* ``Ad_g = [[R, p^ R], [0, R]]``                     (eq. 2.3)
* ``ad_V = [[w^, v^], [0, w^]]``                     (eq. 2.19)
* ``coad_skew(mu) V = -ad_V^T mu``                   (Kirchhoff / eq. 2.110)

All functions act on the trailing axes and broadcast over leading ones, so they jit, vmap and
differentiate. Exponentials use Taylor branches near zero with a "double where" so gradients stay
finite at the identity. The operations an integrator step calls on every stage (compose, inverse,
exponentials, dexp^-1) are written as elementwise products and sums of 3-vectors rather than
matrix products: under vmap a ``@`` becomes a batched dot, which on a GPU is a kernel of its own
with a round trip through memory, while elementwise code fuses with the dynamics around it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxvm import linalg as la


def hat(w):
    """3-vector -> 3x3 skew matrix with ``hat(w) @ x == cross(w, x)`` (eq. 2.2's ``w^``).

    A NumPy input gives a NumPy output in its own dtype (the model builders work in float64
    NumPy whatever JAX's default float is); anything else gives a JAX array."""
    xp = np if isinstance(w, np.ndarray) else jnp
    w = xp.asarray(w)
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    z = xp.zeros_like(w0)
    return xp.stack(
        [xp.stack([z, -w2, w1], -1), xp.stack([w2, z, -w0], -1), xp.stack([-w1, w0, z], -1)],
        -2,
    )


def hat_scalars(w):
    """:func:`hat` on unrolled scalars (:mod:`jaxvm.linalg`): a tuple of three rows."""
    return ((0.0, la.neg(w[2]), w[1]), (w[2], 0.0, la.neg(w[0])), (la.neg(w[1]), w[0], 0.0))


def vee(W):
    """3x3 skew matrix -> 3-vector (inverse of :func:`hat`)."""
    return jnp.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def twist_hat(V):
    """Twist (v, w) -> 4x4 element of se(3)."""
    top = jnp.concatenate([hat(V[..., 3:]), V[..., :3, None]], -1)
    bottom = jnp.zeros(V.shape[:-1] + (1, 4), V.dtype)
    return jnp.concatenate([top, bottom], -2)


def small_matmul(A, B):
    """``A @ B`` for small matrices as a sum of broadcast products (fuses; no batched dot)."""
    return sum(A[..., :, k, None] * B[..., None, k, :] for k in range(A.shape[-1]))


def small_matvec(A, x):
    """``A @ x`` for a small matrix and vector as a sum of broadcast products."""
    return sum(A[..., :, k] * x[..., None, k] for k in range(A.shape[-1]))


def _dot3(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _cross(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _blocks(a, b, c, d):
    return jnp.concatenate([jnp.concatenate([a, b], -1), jnp.concatenate([c, d], -1)], -2)


def adjoint(R, p):
    """``Ad_g`` of g = (R, p): maps twists in the frame of g's target to g's source frame."""
    Z = jnp.zeros_like(R)
    return _blocks(R, small_matmul(hat(p), R), Z, R)


def adjoint_inv(R, p):
    """``Ad_{g^-1}`` without forming the inverse: ``[[R^T, -R^T p^], [0, R^T]]``."""
    Rt = jnp.swapaxes(R, -1, -2)
    Z = jnp.zeros_like(R)
    return _blocks(Rt, -small_matmul(Rt, hat(p)), Z, Rt)


def ad(V):
    """``ad_V = [[w^, v^], [0, w^]]`` so that ``ad(V1) @ V2`` is the Lie bracket [V1, V2]."""
    W = hat(V[..., 3:])
    return _blocks(W, hat(V[..., :3]), jnp.zeros_like(W), W)


def coad_skew(mu):
    """Skew matrix ``W(mu)`` with ``W(mu) @ V == -ad(V).T @ mu`` for a momentum mu = (P, L).

    ``W = -[[0, P^], [P^, L^]]``: the rigid-body Coriolis matrix of Kirchhoff's equations
    (thesis eq. 2.110, paper eq. 29). It is skew-symmetric.
    """
    P = hat(mu[..., :3])
    L = hat(mu[..., 3:])
    return -_blocks(jnp.zeros_like(P), P, P, L)


def compose(R1, p1, R2, p2):
    """(R1, p1) * (R2, p2)."""
    return small_matmul(R1, R2), small_matvec(R1, p2) + p1


def inverse(R, p):
    Rt = jnp.swapaxes(R, -1, -2)
    return Rt, -small_matvec(Rt, p)


def right_exp(R, p, xi):
    """``g exp(xi^)`` for g = (R, p) and a body twist xi = (v, w): the right-acting group update
    of the integrators (:mod:`jaxvm.integrate`)."""
    dR, dp = se3_exp(xi)
    return compose(R, p, dR, dp)


def right_exp_scalars(R, p, xi):
    """:func:`right_exp` on unrolled scalars (Rodrigues, Taylor-safe); a structural zero xi
    returns g itself."""
    if all(la.is_zero(x) for x in xi):
        return R, p
    v, w = xi[:3], xi[3:]
    A, B, C = so3_coefficients(la.dot(w, w))
    W = hat_scalars(w)
    W2 = la.matmul(W, W)
    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    dR = tuple(tuple(la.add(la.add(eye[i][j], la.mul(A, W[i][j])), la.mul(B, W2[i][j])) for j in range(3))
               for i in range(3))
    J = tuple(tuple(la.add(la.add(eye[i][j], la.mul(B, W[i][j])), la.mul(C, W2[i][j])) for j in range(3))
              for i in range(3))
    return la.matmul(R, dR), la.vadd(p, la.matvec(R, la.matvec(J, v)))


def reorthonormalize(R):
    """One Newton step of the polar projection onto SO(3): ``R (3 I - R^T R) / 2``.

    For ``R^T R = I + E`` it leaves an error ``O(|E|^2)``, so applied after every step it keeps
    the rotation on the group to rounding without changing the order of the scheme (the
    correction is of the size of the scheme's own drift off the group, which is at rounding
    level for the exponential updates). Elementwise code, like :func:`compose`."""
    E = small_matmul(jnp.swapaxes(R, -1, -2), R)
    return small_matmul(R, 1.5 * jnp.eye(3, dtype=R.dtype) - 0.5 * E)


def reorthonormalize_scalars(R):
    """:func:`reorthonormalize` on unrolled scalars (a tuple of 3 rows, :mod:`jaxvm.linalg`),
    the same operations in the same order."""
    E = la.matmul(la.transpose(R), R)
    S = tuple(tuple(la.sub(1.5 if i == j else 0.0, la.mul(0.5, E[i][j])) for j in range(3)) for i in range(3))
    return la.matmul(R, S)


def _so3_coefficients(w):
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3, with Taylor branches."""
    return so3_coefficients(_dot3(w, w))


def so3_coefficients(theta2):
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3 from t^2 = |w|^2 (elementwise
    operations only, so that it also runs on unrolled and batch-last scalars); Taylor branches for t^2 < 1e-2."""
    small = theta2 < 1e-2
    t2s = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2s)
    s = jnp.sin(t)
    half = jnp.sin(0.5 * t) / (0.5 * t)
    A = jnp.where(small, 1 - theta2 / 6 + theta2**2 / 120 - theta2**3 / 5040, s / t)
    B = jnp.where(small, 0.5 - theta2 / 24 + theta2**2 / 720 - theta2**3 / 40320, 0.5 * half**2)
    C = jnp.where(
        small,
        1 / 6 - theta2 / 120 + theta2**2 / 5040 - theta2**3 / 362880 + theta2**4 / 39916800,
        (t - s) / (t2s * t),
    )
    return A, B, C


def so3_exp(w):
    """Rodrigues' formula: exp(w^) for a rotation vector w."""
    A, B, _ = _so3_coefficients(w)
    return _rodrigues(w, A, B)


def _rodrigues(w, A, B):
    """``I + A w^ + B w^2`` with ``w^2 = w w^T - |w|^2 I``."""
    W = hat(w)
    W2 = w[..., :, None] * w[..., None, :] - _dot3(w, w)[..., None, None] * jnp.eye(3, dtype=w.dtype)
    return jnp.eye(3, dtype=w.dtype) + A[..., None, None] * W + B[..., None, None] * W2


def se3_exp(V):
    """exp of the twist V = (v, w): returns (R, p) with p = (I + B w^ + C w^2) v."""
    v, w = V[..., :3], V[..., 3:]
    A, B, C = _so3_coefficients(w)
    wv = _cross(w, v)
    return _rodrigues(w, A, B), v + B[..., None] * wv + C[..., None] * _cross(w, wv)


def so3_log(R):
    """Rotation vector of R, valid up to and including rotation angles of pi.

    Near zero the factor t / (2 sin t) is a Taylor series; near pi the axis comes from the
    symmetric part ``a a^T = ((R + R^T)/2 - cos t I) / (1 - cos t)``, its sign from R - R^T.
    """
    cos_t = jnp.clip(0.5 * (jnp.trace(R, axis1=-2, axis2=-1) - 1), -1.0, 1.0)
    skew = vee(R - jnp.swapaxes(R, -1, -2))  # = 2 sin(t) * axis
    sin2 = 0.25 * jnp.sum(skew * skew, -1)
    near_zero = cos_t > 1 - 1e-6
    near_pi = cos_t < -0.9
    sin_t = jnp.sqrt(jnp.where(near_zero, 1.0, sin2))
    t = jnp.arctan2(sin_t, cos_t)
    safe_sin = jnp.where(near_zero | near_pi, 1.0, sin_t)
    # t / (2 sin t) = 1/2 + t^2/12 + ... with t^2 = 2 (1 - cos t) + O(t^4)
    factor = jnp.where(near_zero, 0.5 + (1 - cos_t) / 6, t / (2 * safe_sin))
    generic = factor[..., None] * skew
    # near pi: the column of the symmetric part with the largest diagonal gives the axis
    S = 0.5 * (R + jnp.swapaxes(R, -1, -2)) - cos_t[..., None, None] * jnp.eye(3, dtype=R.dtype)
    S = S / jnp.where(near_pi, 1 - cos_t, 1.0)[..., None, None]
    k = jnp.argmax(jnp.diagonal(S, axis1=-2, axis2=-1), -1)
    col = jnp.take_along_axis(S, k[..., None, None], -1)[..., 0]
    diag = jnp.take_along_axis(jnp.diagonal(S, axis1=-2, axis2=-1), k[..., None], -1)
    axis = col / jnp.sqrt(jnp.maximum(diag, 1e-30))
    axis = axis * jnp.where(jnp.sum(axis * skew, -1, keepdims=True) < 0, -1.0, 1.0)
    return jnp.where(near_pi[..., None], t[..., None] * axis, generic)


def se3_log(R, p):
    """Twist ``xi = (v, w)`` with ``exp(xi^) = (R, p)``: ``w = log R``, ``v = J_l(w)^-1 p``."""
    w = so3_log(R)
    th2 = jnp.sum(w * w, -1)
    small = th2 < 1e-6
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    # J_l^-1 = I - 1/2 w^ + (1/th^2 - (1 + cos th) / (2 th sin th)) w^2
    c = jnp.where(small, 1 / 12 + th2 / 720, 1 / th2s - (1 + jnp.cos(th)) / (2 * th * jnp.sin(th)))
    W = hat(w)
    Jinv = jnp.eye(3, dtype=R.dtype) - 0.5 * W + c[..., None, None] * (W @ W)
    return jnp.concatenate([(Jinv @ p[..., None])[..., 0], w], -1)


def dexp_inv(xi, V):
    """Left-trivialised ``dexp^-1_xi(V) = V - 1/2 [xi, V] + 1/12 [xi, [xi, V]]``, truncated at the
    order RKMK4 needs (Munthe-Kaas 1998), for ``g = exp(xi) g_0`` with ``g' = V^ g``. For the
    right-acting update ``g = g_0 exp(xi)``, ``g' = g V^`` (body twists) use ``dexp_inv(-xi, V)``."""
    aV = _bracket(xi, V)
    return V - 0.5 * aV + _bracket(xi, aV) / 12.0


def so3_dexp_inv(theta, w):
    """:func:`dexp_inv` on so(3): ``w - 1/2 theta x w + 1/12 theta x (theta x w)`` (the angular
    part of :func:`dexp_inv` of (0, theta), (0, w)); for a ball joint's right-acting update
    ``Q = Q_0 exp(theta^)`` with ``Q' = Q w^`` use ``so3_dexp_inv(-theta, w)``."""
    a = _cross(theta, w)
    return w - 0.5 * a + _cross(theta, a) / 12.0


def so3_right_exp(R, w):
    """``R exp(w^)`` (the right-acting update of a rotation, like :func:`right_exp` of a pose)."""
    return small_matmul(R, so3_exp(w))


def _bracket(X, V):
    """``ad_X V = (w x v + u x o, w x o)`` for X = (u, w), V = (v, o): the Lie bracket [X, V]."""
    u, w, v, o = X[..., :3], X[..., 3:], V[..., :3], V[..., 3:]
    return jnp.concatenate([_cross(w, v) + _cross(u, o), _cross(w, o)], -1)


def bracket_scalars(X, V):
    """The Lie bracket ``[X, V] = ad_X V`` (eq. 2.19) on unrolled scalars."""
    u, w = X[:3], X[3:]
    return la.vadd(la.cross(w, V[:3]), la.cross(u, V[3:])) + la.cross(w, V[3:])


def dexp_inv_right_scalars(xi, V):
    """``dexp^-1_{-xi}(V) = V + 1/2 [xi, V] + 1/12 [xi, [xi, V]]`` (:func:`dexp_inv` at -xi, the
    right trivialisation of ``g = g_0 exp(xi)``) on unrolled scalars."""
    if all(la.is_zero(x) for x in xi):
        return tuple(V)
    a = bracket_scalars(xi, V)
    return la.vadd(la.vadd(V, la.vscale(0.5, a)), la.vscale(1.0 / 12.0, bracket_scalars(xi, a)))


def quat_to_rot(qw):
    """Unit quaternion (w, x, y, z) -> rotation matrix (MuJoCo's ordering)."""
    qw = qw / jnp.linalg.norm(qw, axis=-1, keepdims=True)
    w, x, y, z = qw[..., 0], qw[..., 1], qw[..., 2], qw[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rot_to_quat(R):
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                       R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22,
                       R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0],
                       1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0],
                       R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )
    diag = jnp.stack([tr, m00, m11, m22], -1)
    best = jnp.argmax(diag, -1)
    q = jnp.take_along_axis(cands, best[..., None, None], -2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def euler_zyx_to_rot(theta):
    """Fossen's zyx Euler angles (roll phi, pitch theta, yaw psi) -> R_0b = Rz(psi) Ry(theta) Rx(phi)."""
    cphi, sphi = jnp.cos(theta[..., 0]), jnp.sin(theta[..., 0])
    cth, sth = jnp.cos(theta[..., 1]), jnp.sin(theta[..., 1])
    cpsi, spsi = jnp.cos(theta[..., 2]), jnp.sin(theta[..., 2])
    return jnp.stack(
        [
            jnp.stack([cpsi * cth, -spsi * cphi + cpsi * sth * sphi,
                       spsi * sphi + cpsi * cphi * sth], -1),
            jnp.stack([spsi * cth, cpsi * cphi + sphi * sth * spsi,
                       -cpsi * sphi + sth * spsi * cphi], -1),
            jnp.stack([-sth, cth * sphi, cth * cphi], -1),
        ],
        -2,
    )


def rot_to_euler_zyx(R):
    """R_0b -> zyx Euler angles (phi, theta, psi); singular at theta = +-pi/2."""
    phi = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    theta = -jnp.arcsin(jnp.clip(R[..., 2, 0], -1.0, 1.0))
    psi = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([phi, theta, psi], -1)
