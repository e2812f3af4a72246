"""Boundedness of M and skew-symmetry of Mdot - 2C (thesis ch. 5, paper sections 5.5-5.6).

* :func:`mass_matrix_dot`          Mdot = sum_k dM/dq_k qdot_k (M depends on q only, eq. 2.13)
* :func:`boundedness`              extreme singular values of M over joint samples (Property 1)
* :func:`unbounded_joints`         the prismatic joints that break Property 1, and the rotations
                                   (base or revolute joints) that make M grow with them
* :func:`skew_residual`            ||N + N^T|| with N = Mdot - 2C (Property 2, paper eq. 38)
* :func:`power_residual`           v^T (Mdot - 2C) v, zero for every valid Coriolis form
* :func:`euler_angle_mass_matrix`  the Euler-angle inertia matrix J^-T M J^-1 (eq. 2.46, paper
                                   eq. 12 with eq. 20), which is singular at pitch +-90 degrees
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import block_diag

from jaxvm import checks, dynamics, kinematics, lie
from jaxvm.model import Model


def mass_matrix_dot(model: Model, q, v, *, ball_R=None):
    """Mdot = sum_k dM/dq_k qdot_k (M depends on q only, eq. 2.13); with ball joints (rotations
    ``ball_R``) the derivatives along their child-frame local coordinates times their angular
    velocities (:func:`jaxvm.dynamics.mass_matrix_derivatives`)."""
    kinematics.check_q(model, q, "mass_matrix_dot", ball_R)
    checks.shape("v", v, (model.nv,), "mass_matrix_dot")
    return jnp.einsum("kij,k->ij", dynamics.mass_matrix_derivatives(model, q, ball_R), v[model.m:])


def boundedness(model: Model, samples):
    """(min, max) singular value of M(q) over a batch of joint configurations ``samples`` (B, n).

    Property 1 of the paper (eq. 2): 0 < d1 <= ||M(q)|| <= d2 < inf. M does not depend on the
    base pose g_0b at all, so no base configuration needs sampling. The bounds over samples are
    bounds over all q only where :func:`unbounded_joints` is empty: a prismatic joint downstream
    of a rotation makes M grow like q_k^2, and the largest value here then grows with the range
    sampled.
    """
    checks.trailing("samples", samples, (model.n,), "boundedness")
    s = jax.vmap(lambda q: jnp.linalg.svd(dynamics.mass_matrix(model, q), compute_uv=False))(samples)
    return jnp.min(s), jnp.max(s)


class UnboundedJoint(NamedTuple):
    """A prismatic joint that breaks Property 1 (see :func:`unbounded_joints`).

    Attributes:
      joint: index k of the joint (velocity index ``m + k``); body: the body it moves.
      causes: the rotational degrees of freedom upstream of it whose inertia grows with q_k:
        ``"base w_x"``/``"base w_y"``/``"base w_z"`` (the base's rotation, a column of H) or the
        name of a body moved by a revolute joint on the path from the base to joint k.
      growth: the largest ``d^2 M_ii / dq_k^2 / 2`` over those degrees of freedom i, the
        coefficient of ``q_k^2`` in M: the moment of inertia about rotation i of the bodies that
        joint k carries grows as ``m |w_i x a_k|^2 q_k^2`` (m their mass, a_k the joint axis).
    """

    joint: int
    body: str
    causes: tuple[str, ...]
    growth: float

    def __str__(self) -> str:
        return (f"prismatic joint {self.joint} (body {self.body!r}) makes M grow like {self.growth:.3g} q^2: "
                f"it moves its bodies away from the rotation axes of {', '.join(self.causes)}")


def unbounded_joints(model: Model, configurations: int = 3, seed: int = 0,
                     rtol: float = 1e-9) -> tuple[UnboundedJoint, ...]:
    """The joints for which M(q) is unbounded (Property 1 fails), and why (paper section 3.1).

    M depends on q only (eq. 2.13). A revolute joint changes M through rotations alone, so a tree
    of revolute joints (on any base) has M bounded for all q: its entries are sums of products of
    sines and cosines. A prismatic joint k translates the bodies it carries by ``a_k q_k``, and
    their moment of inertia about every rotation upstream of it, the base's rotations (the
    angular columns of H) and the revolute joints on the path from the base, grows like
    ``m |w x a_k|^2 q_k^2`` unless that rotation axis w stays parallel to a_k (Ghorbel et al.
    1998, cited in the paper, sec. 3.1): then ``||M(q)|| -> inf`` as ``q_k -> inf`` and no d2 of
    eq. (2) exists. A prismatic joint with no rotation upstream (a fixed or translating base,
    prismatic joints only) keeps M bounded.

    M is exactly quadratic in each prismatic q_k (the Jacobian columns upstream of joint k are
    affine in q_k, eq. 2.64), so the coefficient of q_k^2 is ``(M(s) + M(-s) - 2 M(0)) / (2 s^2)``
    at q_k = +-s, 0; it is evaluated at ``configurations`` random settings of the other joints
    (an axis that is parallel at one setting may not be at another) and a diagonal entry above
    ``rtol`` times the largest entry of M marks a cause. Returns one :class:`UnboundedJoint` per
    offending joint, in joint order (empty: M is bounded over all q). Runs eagerly (numpy): its
    answer is structural.
    """
    rot_base = [j for j in range(model.m) if np.any(model.H[3:, j] != 0)]  # the base's rotations
    labels = {j: "base " + ("w_x", "w_y", "w_z")[int(np.argmax(np.abs(model.H[3:, j])))] for j in rot_base}
    mass = jax.jit(jax.vmap(lambda q: dynamics.mass_matrix(model, q)))
    rng = np.random.default_rng(seed)
    support = model.support
    out = []
    for k in np.nonzero(~model.is_revolute)[0]:
        upstream = [model.m + i for i in range(model.n) if model.is_revolute[i] and support[k + 1, i]]
        dofs = rot_base + upstream
        if not dofs:
            continue
        base_q = rng.uniform(-np.pi, np.pi, size=(configurations, model.n))
        s = 10.0
        qs = np.repeat(base_q[:, None], 3, axis=1)
        qs[:, :, k] = [0.0, s, -s]
        M = np.asarray(mass(jnp.asarray(qs.reshape(-1, model.n), model.inertia.dtype)), float)
        M = M.reshape(configurations, 3, model.nv, model.nv)
        quad = (M[:, 1] + M[:, 2] - 2 * M[:, 0]) / (2 * s * s)
        scale = np.abs(M[:, 0]).max()
        growth = np.abs(np.diagonal(quad, axis1=-2, axis2=-1)).max(axis=0)
        causes = [i for i in dofs if growth[i] > rtol * scale]
        if causes:
            out.append(UnboundedJoint(
                joint=int(k), body=model.body_names[k + 1],
                causes=tuple(labels[i] if i < model.m else model.body_names[i - model.m + 1] for i in causes),
                growth=float(max(growth[i] for i in causes))))
    return tuple(out)


def skew_matrix(model: Model, q, v, form: str = "skew", *, ball_R=None):
    """``N = Mdot - 2C`` (paper eq. 38); skew-symmetric for ``form="skew"``. ``ball_R``: the ball
    joints' rotations, for a model with ball joints."""
    return (mass_matrix_dot(model, q, v, ball_R=ball_R)
            - 2 * dynamics.coriolis_matrix(model, q, v, form, ball_R=ball_R))


def skew_residual(model: Model, q, v, form: str = "skew", *, ball_R=None):
    """Frobenius norm of ``N + N^T`` with ``N = Mdot - 2C`` (zero iff N is skew-symmetric)."""
    N = skew_matrix(model, q, v, form, ball_R=ball_R)
    return jnp.linalg.norm(N + N.T)


def power_residual(model: Model, q, v, form: str = "lagrange", *, ball_R=None):
    """``v^T (Mdot - 2C) v``: zero for any valid Coriolis form (energy balance)."""
    return v @ skew_matrix(model, q, v, form, ball_R=ball_R) @ v


def euler_rate_matrix_inv(theta):
    """``T_Theta^-1`` of eq. (2.42) (zyx), ``w_b = T_Theta^-1 Theta'``: defined for every Theta,
    singular (rank 2) at pitch theta = +-90 degrees. Written in closed form, not by inversion::

        T^-1 = [[1, 0, -sin th], [0, cos ph, cos th sin ph], [0, -sin ph, cos th cos ph]]
    """
    phi, th = theta[..., 0], theta[..., 1]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(th), jnp.cos(th)
    one, zero = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.stack([jnp.stack([one, zero, -st], -1), jnp.stack([zero, cp, ct * sp], -1),
                      jnp.stack([zero, -sp, ct * cp], -1)], -2)


def euler_angle_jacobian_inv(model: Model, theta):
    """``J^-1(xi)`` for the velocity transformation ``xi' = J(xi) zeta`` of eq. (2.56) / paper
    eq. (20), ``J = blockdiag(R_0b(Theta), T_Theta(Theta), I_n)``, restricted to the base's
    selected directions (SE(3): the full 6 + n; SO(3): blockdiag(T_Theta, I_n)).

    ``J^-1 = blockdiag(R_0b^T, T_Theta^-1, I_n)`` exists in closed form for every Theta.
    """
    if model.base not in ("SE3", "SO3"):
        raise ValueError(f"Euler-angle coordinates need an SE3 or SO3 base, got {model.base!r}")
    theta = jnp.asarray(theta)
    dtype = theta.dtype
    Tinv = euler_rate_matrix_inv(theta)
    blocks = [Tinv]
    if model.base == "SE3":
        blocks = [lie.euler_zyx_to_rot(theta).T, Tinv]
    blocks.append(jnp.eye(model.n, dtype=dtype))
    return block_diag(*blocks)


def euler_angle_mass_matrix(model: Model, q, theta):
    """Inertia matrix in the Euler-angle generalised coordinates xi = (x, y, z, Theta, q):
    ``M~ = J^-T M J^-1`` (thesis eq. 2.46, paper eq. 12 with J of paper eq. 20).

    Unlike M (bounded, independent of the base pose), M~ depends on the base attitude Theta and
    loses rank at pitch theta = +-90 degrees, where T_Theta^-1 is singular (its smallest singular
    value, and with it sigma_min(M~), goes to zero like cos^2 theta).
    """
    Jinv = euler_angle_jacobian_inv(model, theta)
    return Jinv.T @ dynamics.mass_matrix(model, q) @ Jinv
