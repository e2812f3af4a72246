"""The Dynamically Equivalent Manipulator (thesis section 2.5.4 and chapter 6, eqs. 2.82, 6.36-6.42).

A free-floating space manipulator with zero linear momentum keeps its centre of mass C fixed. The
DEM (Liang, Xu and Bergerman 1998) is a fixed-base manipulator whose first joint is a passive
spherical joint at C with the spacecraft's attitude, followed by the arm's joints with the same
axes; under the same joint torques it moves exactly as the space manipulator does, and its end
effector is the real end effector. Here the DEM is a jaxvm Model with an ``"SO3"`` base, so its
dynamics (eqs. 6.39-6.42) are on SO(3), with no Euler angles.

Derivation of the mapping (eq. 2.82 in our indexing; body 0 is the spacecraft, bodies 1..n the
links of a serial revolute arm, M the total mass, S_i = m_0 + ... + m_i):

* L_i: from joint i's point (a point on its axis) to the centre of mass of body i (body i frame);
  R_i: from the centre of mass of body i to joint i+1's point (body i frame); for the last body,
  to the end-effector point.
* The system centre of mass is C = sum m_i c_i / M. Writing every c_i as a chain of the L and R
  vectors and collecting terms gives, for the DEM's joint points J'_1 = C + W_0 and
  J'_{i+1} = J'_i + W_i, the link vectors
      W_0 = R_0 m_0 / M,      W_i = R_i S_i / M + L_i S_{i-1} / M,
  its link centres of mass l_ci = L_i S_{i-1} / M from J'_i (l_c0 = 0), and with
  m'_i = m_i M^2 / (S_{i-1} S_i) the DEM's kinetic energy equals the space manipulator's for
  every state with zero linear momentum; I'_i = I_i (about each centre of mass, same axes).
  The end effector J'_n + W_n equals the real one because the fractions telescope
  (S_{i-1} / M + m_i / M = S_i / M). tests/test_space.py checks each of these numerically.

Each DEM body's frame has its real body's axes and its origin at the DEM joint point, so the
attitudes and joint angles of the two systems are the same numbers: the state maps are
``R' = R_0b, q' = q, v' = [w_b, qdot]`` and, back, the base position and linear velocity follow
from C and zero linear momentum.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxvm import dynamics, kinematics, linalg
from jaxvm.model import BaseBody, Link, Model, Site, State, build_model, inertia_parameters


@dataclasses.dataclass(frozen=True)
class DEMLinkVectors:
    """The DEM's parameters in numbers: W_i, l_ci, m'_i (eq. 2.82)."""

    W: np.ndarray
    l_c: np.ndarray
    mass: np.ndarray


def _serial_revolute(model: Model):
    if model.base != "SE3":
        raise ValueError(f"the DEM is built from a free-floating SE3 model, got base {model.base!r}")
    for k, par in enumerate(model.parent):
        if par != k - 1:
            raise ValueError(f"the DEM needs a serial chain: body {model.body_names[k + 1]!r} has parent "
                             f"{model.body_names[par + 1]!r}, not the previous body")
        if model.joint_types[k] != "revolute":
            raise ValueError(f"the DEM needs revolute joints: body {model.body_names[k + 1]!r} is "
                             f"{model.joint_types[k]}")


def dem_link_vectors(model: Model, end_effector: str | None = None) -> DEMLinkVectors:
    """W_i, l_ci and m'_i of eq. (2.82) for a serial revolute space manipulator."""
    _serial_revolute(model)
    n = model.n
    I = np.asarray(model.inertia, float)
    params = [inertia_parameters(I[i]) for i in range(n + 1)]
    mass = np.array([p[0] for p in params])
    com = np.array([p[1] for p in params])
    anchor = np.asarray(model.joint_anchor, float)
    offR, offp = np.asarray(model.offset_rot, float), np.asarray(model.offset_pos, float)
    ee = np.zeros(3) if end_effector is None else _end_point(model, end_effector)
    L = np.zeros((n + 1, 3))
    R = np.zeros((n + 1, 3))
    for i in range(1, n + 1):
        L[i] = com[i] - anchor[i - 1]
    for i in range(n):
        R[i] = offR[i] @ anchor[i] + offp[i] - com[i]  # joint i+1's point in body i's frame
    R[n] = ee - com[n]
    M = mass.sum()
    S = np.cumsum(mass)
    W = np.zeros((n + 1, 3))
    l_c = np.zeros((n + 1, 3))
    dem_mass = mass.copy()
    W[0] = R[0] * mass[0] / M
    for i in range(1, n + 1):
        W[i] = R[i] * S[i] / M + L[i] * S[i - 1] / M
        l_c[i] = L[i] * S[i - 1] / M
        dem_mass[i] = mass[i] * M**2 / (S[i - 1] * S[i])
    return DEMLinkVectors(W=W, l_c=l_c, mass=dem_mass)


def _end_point(model: Model, name: str) -> np.ndarray:
    if name in model.site_names:
        s = model.site_id(name)
        if model.site_body[s] != model.n:
            raise ValueError(f"end effector {name!r} must be on the last body {model.body_names[-1]!r}")
        return np.asarray(model.site_pos[s], float)
    if model.body_id(name) != model.n:
        raise ValueError(f"end effector {name!r} must be the last body {model.body_names[-1]!r}")
    return np.asarray(inertia_parameters(np.asarray(model.inertia[-1], float))[1])


def from_space_manipulator(model: Model, end_effector: str | None = None) -> Model:
    """The fixed-base DEM of a free-floating serial revolute space manipulator (SO3 base at C).

    The DEM has a site ``"dem_end_effector"`` at the (real) end-effector point: a site on the last
    body or, if ``end_effector`` is None, the last body's centre of mass.
    """
    vec = dem_link_vectors(model, end_effector)
    I = np.asarray(model.inertia, float)
    names = model.body_names
    m0, _, J0 = inertia_parameters(I[0])
    links = []
    for i in range(1, model.n + 1):
        _, _, Ji = inertia_parameters(I[i])
        links.append(Link(
            name=names[i], parent=names[i - 1] if i > 1 else None, joint="revolute",
            axis=np.asarray(model.joint_axis[i - 1], float), anchor=(0.0, 0.0, 0.0),
            pos=vec.W[i - 1], rot=np.asarray(model.offset_rot[i - 1], float),
            mass=vec.mass[i], com=vec.l_c[i], inertia=Ji))
    sites = [Site("dem_end_effector", names[-1], pos=vec.W[-1])]
    return build_model("SO3", links, base_body=BaseBody(names[0] + "_dem", m0, J0), sites=sites,
                       gravity=(0.0, 0.0, 0.0), dtype=model.inertia.dtype)


def _system_com_in_base(model: Model, q):
    R, p = kinematics.link_poses(model, q)
    I = model.inertia
    mass = I[:, 0, 0]
    mc = jnp.stack([I[:, 5, 1], I[:, 3, 2], I[:, 4, 0]], -1)
    return jnp.sum(p * mass[:, None] + (R @ mc[..., None])[..., 0], 0) / jnp.sum(mass)


def to_dem_state(model: Model, state: State) -> State:
    """DEM state of a free-floating state (its linear momentum must be zero for equivalence)."""
    C = state.R @ _system_com_in_base(model, state.q) + state.p
    return State(R=state.R, p=C, q=state.q, v=jnp.concatenate([state.v[3:6], state.v[6:]]))


def from_dem_state(model: Model, dem_state: State) -> State:
    """Space-manipulator state of a DEM state: base position from the fixed centre of mass,
    base linear velocity from zero linear momentum."""
    R, q = dem_state.R, dem_state.q
    w, qdot = dem_state.v[:3], dem_state.v[3:]
    p = dem_state.p - R @ _system_com_in_base(model, q)
    Mfull = dynamics.mass_matrix(model, q)
    # linear momentum in the base frame: M_ll v_b + M_la w + M_lq qdot = 0
    Mll, Mla, Mlq = Mfull[:3, :3], Mfull[:3, 3:6], Mfull[:3, 6:]
    v_lin = -linalg.spd_solve(Mll, Mla @ w + Mlq @ qdot)
    return State(R=R, p=p, q=q, v=jnp.concatenate([v_lin, w, qdot]))
