"""jaxvm against Pinocchio (an independent C++ implementation of the same rigid-body algorithms).

The Pinocchio model is built programmatically from the jaxvm model (tests/pinocchio_model.py): a
free-flyer (or the exact Pinocchio joint of a base subgroup) for the vehicle, unaligned revolute and
prismatic joints for the arm, the jaxvm anchor handled by the joint placement and a body placement
offset. Velocity coordinates are the same numbers in both: the base body twist (v, w) and qdot.

Checked, for random SE(3) chains with mixed revolute/prismatic joints, a two-arm tree, fixed bases
(chain and two arms) and the SE(2)/SO(3)/T(3) subgroup bases (Pinocchio planar/spherical/translation):
  0. the Pinocchio twin obeys jaxvm's documented joint law (numpy, independent of jaxvm.kinematics);
  1. M vs crba;  2. C v + n (both C forms, RNEA) vs nonLinearEffects, n vs computeGeneralizedGravity;
  3. forward/inverse dynamics vs aba/rnea;  4. Mdot (Prop. 2.1, jvp, crba central difference) =
     C + C^T for jaxvm's skew form and for Pinocchio's computeCoriolisMatrix. The two C's are *not*
     equal; they differ by D = 1/2 sum_i P_i^T (W(I_i V_i) - I_i ad_Vi + ad_Vi^T I_i) P_i, skew with
     D v = 0 (asserted), i.e. two valid factorisations;
  5. link poses (oMi, oMf), body Jacobians (joint and frame LOCAL), twists, momentum, energies;
  6. external body wrenches in aba/rnea.
Run ``pytest -s tests/test_pinocchio.py`` to see the measured errors.
"""

from __future__ import annotations

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest

import jaxvm
from tests.helpers import random_model, random_state
from tests.pinocchio_model import to_pinocchio

# name: (base group, parents, prismatic joints, seeds)
SYSTEMS = {
    "se3_chain": ("SE3", (None, 0, 1, 2, 3, 4), (1, 4), (0, 1)),
    "se3_two_arms": ("SE3", (None, 0, 1, None, 3, 4), (2, 5), (0,)),
    "fixed_chain": ("fixed", (None, 0, 1, 2, 3, 4), (3,), (0,)),
    "fixed_two_arms": ("fixed", (None, 0, None, 2, 3), (0,), (0,)),
    "se2_chain": ("SE2", (None, 0, 1, 2), (1,), (0,)),
    "so3_tree": ("SO3", (None, 0, 0, 2), (3,), (0,)),
    "t3_chain": ("T3", (None, 0, 1), (2,), (0,)),
}
CASES = [(name, seed) for name, spec in SYSTEMS.items() for seed in spec[3]]
IDS = [f"{name}-{seed}" for name, seed in CASES]
# Mdot by forward-mode autodiff of mass_matrix (slow eagerly) on these; Prop. 2.1 everywhere.
JVP_CASES = {("se3_chain", 0), ("se3_two_arms", 0), ("fixed_chain", 0), ("se2_chain", 0)}


@functools.cache
def _case(name, seed):
    """A random system, its Pinocchio twin, random inputs and every jaxvm quantity, computed once
    (jaxvm runs eagerly here: jit compiles would dominate the run time)."""
    base, parents, prismatic, _ = SYSTEMS[name]
    rng = np.random.default_rng(1000 * seed + sum(map(ord, name)))
    model = random_model(rng, base=base, parents=parents, prismatic=prismatic)
    state = random_state(rng, model)
    ps = to_pinocchio(model, state)
    c = types.SimpleNamespace(
        name=f"{name}-{seed}", model=model, state=state, ps=ps, pm=ps.model, d=ps.model.createData(),
        q=ps.configuration(state), v=np.asarray(state.v),
        tau=rng.normal(size=model.nv) * 5, a=rng.normal(size=model.nv), f_ext=rng.normal(size=(model.n + 1, 6)) * 3)
    tau, a, f_ext = jnp.asarray(c.tau), jnp.asarray(c.a), jnp.asarray(c.f_ext)
    qdot = state.v[model.m:]
    Mdot_jvp = None
    if (name, seed) in JVP_CASES:
        _, Mdot_jvp = jax.jvp(lambda qq: jaxvm.mass_matrix(model, qq), (state.q,), (qdot,))
    results = dict(
        M=jaxvm.mass_matrix(model, state.q),
        n=jaxvm.gravity(model, state.g0b, state.q),
        C_lagrange=jaxvm.coriolis_matrix(model, state.q, state.v, "lagrange"),
        C_skew=jaxvm.coriolis_matrix(model, state.q, state.v, "skew"),
        bias=jaxvm.bias_forces(model, state),
        vdot=jaxvm.forward_dynamics(model, state, tau),
        tau_id=jaxvm.inverse_dynamics(model, state, a),
        Mdot=jnp.einsum("kij,k->ij", jaxvm.mass_matrix_derivatives(model, state.q), qdot),
        poses=jaxvm.world_link_poses(model, state),
        P=jaxvm.link_jacobians(model, state.q),
        V=jaxvm.link_twists(model, state.q, state.v),
        h=jaxvm.spatial_momentum(model, state),
        T=jaxvm.kinetic_energy(model, state),
        U=jaxvm.potential_energy(model, state),
        vdot_f=jaxvm.forward_dynamics(model, state, tau, f_ext),
        tau_id_f=jaxvm.inverse_dynamics(model, state, a, f_ext),
        bias_f=jaxvm.bias_forces(model, state, f_ext),
    )
    c.j = types.SimpleNamespace(**jax.tree_util.tree_map(np.asarray, results), Mdot_jvp=Mdot_jvp)
    return c


def _check(what, a, b, tol):
    err = float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)), initial=0.0))
    print(f"{what:<60s} max err {err:.2e}")
    assert err < tol, f"{what}: max error {err:.3e} >= {tol}"
    return err


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _ad(V):
    """ad_V = [[w^, v^], [0, w^]] (numpy, independent of jaxvm.lie)."""
    return np.block([[_hat(V[3:]), _hat(V[:3])], [np.zeros((3, 3)), _hat(V[3:])]])


def _coad_skew(mu):
    """W(mu) with W(mu) V = -ad_V^T mu."""
    P, L = _hat(mu[:3]), _hat(mu[3:])
    return -np.block([[np.zeros((3, 3)), P], [P, L]])


def _sym_upper(M):
    return np.triu(M) + np.triu(M, 1).T


def test_conversion_sizes_and_masses():
    for name, seed in CASES:
        c = _case(name, seed)
        assert c.pm.nv == c.model.nv
        assert c.pm.nq == c.q.size
        assert len(c.ps.joint_ids) == c.model.n + 1
        masses = sum(inert.mass for inert in c.pm.inertias)
        np.testing.assert_allclose(masses, float(jnp.sum(c.model.body_mass)), rtol=1e-14)


def test_converter_reproduces_the_joint_parameterisation():
    """The Pinocchio twin obeys jaxvm's documented joint law ``g_parent,k = G_k exp(X_k^ q_k)``,
    written here in numpy from model.py's definition (not from jaxvm.kinematics): a revolute joint
    turns about ``axis`` through ``anchor`` (body-k coordinates), a prismatic one slides along it."""
    for name, seed in CASES:
        c = _case(name, seed)
        m, ps = c.model, c.ps
        pin.forwardKinematics(c.pm, c.d, c.q)
        poses = [c.d.oMi[jid] * ps.body_from_joint(i) for i, jid in enumerate(ps.joint_ids)]
        for k, par in enumerate(m.parent):
            a, r = np.asarray(m.joint_axis[k]), np.asarray(m.joint_anchor[k])
            qk = float(c.state.q[k])
            if m.joint_types[k] == "revolute":
                A = _hat(a)
                Rj = np.eye(3) + np.sin(qk) * A + (1 - np.cos(qk)) * A @ A
                pj = r - Rj @ r
            else:
                Rj, pj = np.eye(3), a * qk
            G = np.asarray(m.offset_rot[k]), np.asarray(m.offset_pos[k])
            expected = np.c_[G[0] @ Rj, G[0] @ pj + G[1]]
            rel = poses[par + 1].inverse() * poses[k + 1]
            _check(f"[{c.name}] joint {k} law in the Pinocchio twin", np.c_[rel.rotation, rel.translation],
                   expected, 1e-12)


def test_brief_systems_are_covered():
    """SE(3) base + 6 mixed revolute/prismatic joints, a two-arm tree and a fixed base are in SYSTEMS."""
    base, parents, prismatic, _ = SYSTEMS["se3_chain"]
    assert base == "SE3" and len(parents) == 6 and 0 < len(prismatic) < 6
    assert SYSTEMS["se3_two_arms"][1].count(None) == 2
    assert SYSTEMS["fixed_chain"][0] == "fixed" and SYSTEMS["fixed_two_arms"][1].count(None) == 2


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_mass_matrix_vs_crba(name, seed):
    c = _case(name, seed)
    _check(f"[{c.name}] M vs crba", c.j.M, _sym_upper(pin.crba(c.pm, c.d, c.q)), 1e-10)


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_coriolis_gravity_vs_nonlinear_effects(name, seed):
    c = _case(name, seed)
    nle = pin.nonLinearEffects(c.pm, c.d, c.q, c.v)
    _check(f"[{c.name}] n vs computeGeneralizedGravity", c.j.n, pin.computeGeneralizedGravity(c.pm, c.d, c.q), 1e-10)
    _check(f"[{c.name}] C_lagrange v + n vs nonLinearEffects", c.j.C_lagrange @ c.v + c.j.n, nle, 1e-10)
    _check(f"[{c.name}] C_skew v + n vs nonLinearEffects", c.j.C_skew @ c.v + c.j.n, nle, 1e-10)
    _check(f"[{c.name}] bias_forces vs nonLinearEffects", c.j.bias, nle, 1e-10)


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_forward_inverse_dynamics_vs_aba_rnea(name, seed):
    c = _case(name, seed)
    _check(f"[{c.name}] forward_dynamics vs aba", c.j.vdot, pin.aba(c.pm, c.d, c.q, c.v, c.tau), 1e-9)
    _check(f"[{c.name}] inverse_dynamics vs rnea", c.j.tau_id, pin.rnea(c.pm, c.d, c.q, c.v, c.a), 1e-10)


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_skew_symmetry_and_pinocchio_coriolis(name, seed):
    c = _case(name, seed)
    Mdot = c.j.Mdot
    if (name, seed) in JVP_CASES:
        _check(f"[{c.name}] Mdot: Prop. 2.1 vs jvp of mass_matrix", Mdot, c.j.Mdot_jvp, 1e-10)
    # Pinocchio's M does not depend on the base pose either (body-twist base coordinates), so its
    # Mdot along the motion is a central difference of crba along pin.integrate.
    h = 1e-6
    Mp = [_sym_upper(pin.crba(c.pm, c.d, pin.integrate(c.pm, c.q, s * h * c.v))) for s in (1, -1)]
    _check(f"[{c.name}] Mdot vs crba central difference", Mdot, (Mp[0] - Mp[1]) / (2 * h), 1e-7)

    C_skew = c.j.C_skew
    _check(f"[{c.name}] Mdot = C_skew + C_skew^T", C_skew + C_skew.T, Mdot, 1e-10)
    C_pin = pin.computeCoriolisMatrix(c.pm, c.d, c.q, c.v).copy()
    _check(f"[{c.name}] Mdot = C_pin + C_pin^T", C_pin + C_pin.T, Mdot, 1e-10)
    nle_minus_g = pin.nonLinearEffects(c.pm, c.d, c.q, c.v) - pin.computeGeneralizedGravity(c.pm, c.d, c.q)
    _check(f"[{c.name}] C_pin v vs nle - g", C_pin @ c.v, nle_minus_g, 1e-10)
    # Two factorisations with Mdot = C + C^T and the same C v differ by D, skew with D v = 0:
    # that is all that must hold; whether D = 0 is reported, not asserted.
    D = C_skew - C_pin
    _check(f"[{c.name}] D = C_skew - C_pin: D + D^T", D + D.T, 0.0, 1e-10)
    _check(f"[{c.name}] D v", D @ c.v, 0.0, 1e-10)
    # And D is exactly the body-frame form of Pinocchio's factorisation (Featherstone world-frame
    # C = J^T (I Jdot + 1/2 (v x* I - I v x + (I v) xbar*)) J pulled back to body frames):
    #   C_pin = sum_i P_i^T [I_i Pdot_i + 1/2 (I_i ad_Vi - ad_Vi^T I_i + W(I_i V_i))] P_i,
    #   C_skew = sum_i P_i^T [I_i Pdot_i + W(I_i V_i)] P_i,
    # so D = 1/2 sum_i P_i^T (W(I_i V_i) - I_i ad_Vi + ad_Vi^T I_i) P_i.
    D_pred = 0.0
    for Pi, Ii, Vi in zip(c.j.P, np.asarray(c.model.inertia), c.j.V, strict=True):
        A, W = _ad(Vi), _coad_skew(Ii @ Vi)
        D_pred = D_pred + 0.5 * Pi.T @ (W - Ii @ A + A.T @ Ii) @ Pi
    _check(f"[{c.name}] D vs 1/2 sum P^T (W(IV) - I ad_V + ad_V^T I) P", D, D_pred, 1e-10)
    C_lag = c.j.C_lagrange
    print(f"[{c.name}] info: max|C_skew - C_pin| = {np.abs(D).max():.3e}, "
          f"max|C_lagrange - C_pin| = {np.abs(C_lag - C_pin).max():.3e}, "
          f"max|C_lagrange + C_lagrange^T - Mdot| = {np.abs(C_lag + C_lag.T - Mdot).max():.3e}")


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_kinematics_vs_pinocchio(name, seed):
    c = _case(name, seed)
    pm, d, ps = c.pm, c.d, c.ps
    pin.forwardKinematics(pm, d, c.q, c.v)
    pin.updateFramePlacements(pm, d)
    pin.computeJointJacobians(pm, d, c.q)
    R, p = c.j.poses
    for i, jid in enumerate(ps.joint_ids):
        body = d.oMi[jid] * ps.body_from_joint(i)  # jaxvm body frame i from Pinocchio's joint frame
        _check(f"[{c.name}] body {i} pose vs oMi", np.c_[R[i], p[i]], np.c_[body.rotation, body.translation], 1e-12)
        frame = d.oMf[ps.frame_ids[i]]
        _check(f"[{c.name}] body {i} pose vs oMf", np.c_[R[i], p[i]], np.c_[frame.rotation, frame.translation], 1e-12)
        # Body Jacobian: V_B = Ad_{g_BJ} V_J with g_BJ = T(r_i), the inverse of body_from_joint.
        J_local = pin.getJointJacobian(pm, d, jid, pin.LOCAL) if jid else np.zeros((6, pm.nv))
        P_pin = ps.body_from_joint(i).inverse().action @ J_local
        _check(f"[{c.name}] P_{i} vs getJointJacobian LOCAL", c.j.P[i], P_pin, 1e-12)
        _check(f"[{c.name}] P_{i} vs getFrameJacobian LOCAL", c.j.P[i],
               pin.getFrameJacobian(pm, d, ps.frame_ids[i], pin.LOCAL), 1e-12)
        V_pin = ps.body_from_joint(i).actInv(d.v[jid]).vector if jid else np.zeros(6)
        _check(f"[{c.name}] V_{i} = P_{i} v vs data.v", c.j.V[i], V_pin, 1e-12)

    # Momentum: Pinocchio's centroidal momentum is about the CoM in world axes; shift it to the origin.
    hg = pin.computeCentroidalMomentum(pm, d, c.q, c.v)
    com = d.com[0].copy()
    _check(f"[{c.name}] spatial_momentum vs computeCentroidalMomentum", c.j.h,
           np.concatenate([hg.linear, hg.angular + np.cross(com, hg.linear)]), 1e-10)
    hg2 = pin.ccrba(pm, d, c.q, c.v) @ c.v
    _check(f"[{c.name}] spatial_momentum vs ccrba Ag v", c.j.h,
           np.concatenate([hg2[:3], hg2[3:] + np.cross(d.com[0], hg2[:3])]), 1e-10)
    _check(f"[{c.name}] kinetic_energy vs computeKineticEnergy", c.j.T, pin.computeKineticEnergy(pm, d, c.q, c.v),
           1e-10)
    _check(f"[{c.name}] potential_energy vs computePotentialEnergy", c.j.U, pin.computePotentialEnergy(pm, d, c.q),
           1e-10)


@pytest.mark.parametrize(("name", "seed"), CASES, ids=IDS)
def test_external_wrenches_vs_aba_rnea(name, seed):
    c = _case(name, seed)
    fext = c.ps.force_list(c.f_ext)
    vdot_pin = pin.aba(c.pm, c.d, c.q, c.v, c.tau, fext)
    # The wrenches must matter: without them the answer is different.
    assert np.abs(vdot_pin - pin.aba(c.pm, c.d, c.q, c.v, c.tau)).max() > 1e-3
    _check(f"[{c.name}] forward_dynamics(f_ext) vs aba(fext)", c.j.vdot_f, vdot_pin, 1e-9)
    _check(f"[{c.name}] inverse_dynamics(f_ext) vs rnea(fext)", c.j.tau_id_f,
           pin.rnea(c.pm, c.d, c.q, c.v, c.a, fext), 1e-10)
    zero = np.zeros(c.model.nv)
    rnea0, rnea0_f = pin.rnea(c.pm, c.d, c.q, c.v, zero).copy(), pin.rnea(c.pm, c.d, c.q, c.v, zero, fext).copy()
    _check(f"[{c.name}] bias_forces(f_ext) vs rnea(0, fext)", c.j.bias_f, rnea0_f, 1e-10)
    # sum_i P_i^T f_i (jaxvm body Jacobians) is the generalised force of the wrenches.
    gen = np.einsum("iak,ia->k", c.j.P, c.f_ext)
    _check(f"[{c.name}] sum P_i^T f_i vs rnea(0) - rnea(0, fext)", gen, rnea0 - rnea0_f, 1e-10)
