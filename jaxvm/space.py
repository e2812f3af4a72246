"""Free-floating and free-flying spacecraft-manipulators (thesis section 2.5, eqs. 2.75-2.88).

A spacecraft-manipulator is a Model with an SE3 base and zero gravity. Free-flying: the base wrench
tau_V (thrusters) and the joint torques act. Free-floating: tau_V = 0, so the system's spatial
momentum h_0 (inertial frame) is constant, and the base twist follows from the joint motion:

    mu_b = Ad_{g_0b}^T h_0 = M_VV V + M_qV^T qdot      =>  V = M_VV^-1 (Ad_{g_0b}^T h_0 - M_qV^T qdot)

(eq. 2.79 for any momentum, not only zero). Eliminating V from eq. (2.83) with tau_V = 0 gives the
reduced dynamics (eq. 2.85-2.88; the seed's eq. 2.85 lost the inverse):

    M_r = M_qq - M_qV M_VV^-1 M_qV^T
    M_r qddot = tau_q - b_q + M_qV M_VV^-1 b_V,    Vdot = -M_VV^-1 (M_qV^T qddot + b_V)

with b = C v the velocity-product forces. Also: the generalized Jacobian of an end effector
(Umetani and Yoshida 1989), the reaction null space (Nenchev et al. 1999), and the system centre of
mass and its velocity.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvm import dynamics, kinematics, lie, linalg
from jaxvm.model import Model, State


def check_floating(model: Model):
    """The spacecraft functions need a free base: the model's base group must be SE3."""
    if model.base != "SE3":
        raise ValueError(f"spacecraft functions need an SE3 base, got {model.base!r}")


def _blocks(model: Model, q, impl):
    M = dynamics.mass_matrix(model, q, impl=impl)
    m = model.m
    return M[:m, :m], M[m:, :m], M[m:, m:]


def reduced_mass_matrix(model: Model, q, *, impl: str = "auto"):
    """M_r = M_qq - M_qV M_VV^-1 M_qV^T (eq. 2.85 with its inverse restored), (n, n)."""
    check_floating(model)
    Mvv, Mqv, Mqq = _blocks(model, q, impl)
    return Mqq - Mqv @ linalg.spd_solve(Mvv, Mqv.T, impl=impl)


def base_twist_from_momentum(model: Model, R, p, q, qdot, h0, *, impl: str = "auto"):
    """Base body twist V with total inertial momentum h0 (eq. 2.79, non-zero momentum allowed)."""
    check_floating(model)
    Mvv, Mqv, _ = _blocks(model, q, impl)
    mu_b = lie.adjoint(R, p).T @ h0
    return linalg.spd_solve(Mvv, mu_b - Mqv.T @ qdot, impl=impl)


def free_floating_state(model: Model, R, p, q, qdot, h0=None, *, impl: str = "auto") -> State:
    """The full State of a free-floating system with joint rates qdot and inertial momentum h0."""
    h0 = jnp.zeros(6, q.dtype) if h0 is None else h0
    V = base_twist_from_momentum(model, R, p, q, qdot, h0, impl=impl)
    return State(R=R, p=p, q=q, v=jnp.concatenate([V, qdot]))


def reduced_forward_dynamics(model: Model, state: State, tau_q, f_ext=None, *, impl: str = "auto"):
    """(Vdot, qddot) of the free-floating system from the reduced equations (eqs. 2.87, 2.88)."""
    check_floating(model)
    Mvv, Mqv, _ = _blocks(model, state.q, impl)
    b = dynamics.bias_forces(model, state, f_ext, impl=impl)
    m = model.m
    bV, bq = b[:m], b[m:]
    Mvv_inv_bV = linalg.spd_solve(Mvv, bV, impl=impl)
    Mr = reduced_mass_matrix(model, state.q, impl=impl)
    qddot = linalg.spd_solve(Mr, tau_q - bq + Mqv @ Mvv_inv_bV, impl=impl)
    Vdot = -linalg.spd_solve(Mvv, Mqv.T @ qddot, impl=impl) - Mvv_inv_bV
    return Vdot, qddot


def reduced_coriolis_matrix(model: Model, q, qdot):
    """C_r = sum_k dM_r/dq_k qdot_k - 1/2 d/dq (M_r qdot)^T (eq. 2.86) for zero momentum, where
    the reduced Lagrangian 1/2 qdot^T M_r qdot governs the joints (eq. 2.87)."""
    dMr = jax.jacfwd(reduced_mass_matrix, argnums=1)(model, q)  # (n, n, k)
    return jnp.einsum("ijk,k->ij", dMr, qdot) - 0.5 * jnp.einsum("jlk,l->kj", dMr, qdot)


def system_com(model: Model, state: State):
    """Centre of mass of the whole system in the inertial frame and its total mass."""
    R, p = kinematics.world_link_poses(model, state)
    I = model.inertia
    mass = I[:, 0, 0]
    mc = jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1)
    com = jnp.sum(p * mass[:, None] + (R @ mc[..., None])[..., 0], 0) / jnp.sum(mass)
    return com, jnp.sum(mass)


def system_com_velocity(model: Model, state: State):
    """Velocity of the system centre of mass in the inertial frame: total linear momentum / mass."""
    h0 = dynamics.spatial_momentum(model, state)
    return h0[:3] / jnp.sum(model.inertia[:, 0, 0])


def generalized_jacobian(model: Model, state: State, name: str, h0=None):
    """Generalized Jacobian of a body or site for a free-floating system (Umetani-Yoshida).

    Returns (J_star, drift) with the frame's body twist ``V_ee = J_star qdot + drift``: J_star is
    ``J_q - J_V M_VV^-1 M_qV^T`` and drift ``J_V M_VV^-1 Ad_{g_0b}^T h0`` (zero for zero momentum).
    """
    check_floating(model)
    m = model.m
    J = kinematics.body_jacobian(model, state.q, name)
    Mvv, Mqv, _ = _blocks(model, state.q, "auto")
    JV, Jq = J[:, :m], J[:, m:]
    J_star = Jq - JV @ linalg.spd_solve(Mvv, Mqv.T)
    h0 = jnp.zeros(6, state.q.dtype) if h0 is None else h0
    drift = JV @ linalg.spd_solve(Mvv, lie.adjoint(state.R, state.p).T @ h0)
    return J_star, drift


def reaction_null_space(model: Model, q):
    """Orthonormal basis (n, k) of joint rates that leave the base angular velocity zero at zero
    momentum (the reaction null space); k = n - 3 for a generic arm with n >= 3."""
    check_floating(model)
    Mvv, Mqv, _ = _blocks(model, q, "auto")
    A = linalg.spd_solve(Mvv, Mqv.T)[3:]  # (3, n): base angular velocity per joint rate
    _, _, Vt = jnp.linalg.svd(A, full_matrices=True)
    return Vt[min(3, model.n):].T  # A has full row rank away from dynamic singularities
