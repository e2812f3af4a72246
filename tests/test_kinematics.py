"""jaxvm.kinematics by module: the leaf operations of the two implementations against each other,
the tree traversals, and the trace-time shape checks (float64). The Pinocchio cross-check of the
poses, Jacobians and twists is in test_pinocchio."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import kinematics, lie
from tests.helpers import random_inertia, random_model, random_rotation, random_state

D, U = kinematics.DENSE, kinematics.UNROLLED


def _pack(x):
    return np.asarray(jnp.stack([jnp.asarray(e, jnp.float64) for e in x]))


def test_leaf_operations_agree():
    rng = np.random.default_rng(0)
    R, p = random_rotation(rng), rng.normal(size=3)
    V, Y, F = (rng.normal(size=6) for _ in range(3))
    I = np.zeros((6, 6))
    I[:3, :3] = 2.0 * np.eye(3)
    I[3:, 3:] = random_inertia(rng, 2.0)
    c = rng.normal(size=3) * 0.2
    I[:3, 3:] = -2.0 * lie.hat(jnp.asarray(c))
    I[3:, :3] = I[:3, 3:].T
    fr_d = (jnp.asarray(R), jnp.asarray(p))
    fr_u = (U.matrix(jnp.asarray(R)), U.vector(jnp.asarray(p)))
    for name, d, u in [
        ("ad_inv", D.ad_inv(fr_d, V), U.ad_inv(fr_u, U.vector(V))),
        ("coad_inv", D.coad_inv(fr_d, F), U.coad_inv(fr_u, U.vector(F))),
        ("ad", D.ad(V, Y), U.ad(U.vector(V), U.vector(Y))),
        ("coad_neg", D.coad_neg(V, F), U.coad_neg(U.vector(V), U.vector(F))),
        ("abs_times", D.abs_times(V), U.abs_times(U.vector(V))),
    ]:
        np.testing.assert_allclose(_pack(u), d, rtol=1e-14, atol=1e-14, err_msg=name)
    Ad = np.asarray(lie.adjoint_inv(jnp.asarray(R), jnp.asarray(p)))
    np.testing.assert_allclose(D.ad_inv(fr_d, V), Ad @ V, atol=1e-14)
    np.testing.assert_allclose(D.coad_inv(fr_d, F), Ad.T @ F, atol=1e-14)
    Ip = np.asarray(D.inertia_to_parent(fr_d, jnp.asarray(I)))
    np.testing.assert_allclose(Ip, Ad.T @ I @ Ad, atol=1e-13)
    Iu = np.array([[float(e) for e in row] for row in U.inertia_to_parent(fr_u, U.matrix(jnp.asarray(I)))])
    np.testing.assert_allclose(Iu, Ip, atol=1e-13)


def test_tree_levels():
    rng = np.random.default_rng(1)
    model = random_model(rng, parents=(None, 0, 0, 1, 2, None))
    assert kinematics.tree_levels(model) == ((0, 5), (1, 2), (3, 4))


@pytest.mark.parametrize("parents", [(None, 0, 1, 2, 3, 4), (None, 0, 0, 1, 2, None)])
def test_link_poses_by_traversal_match_composition(monkeypatch, parents):
    """link_poses (the dense down pass, level by level or scanned) composes joint_transforms."""
    rng = np.random.default_rng(2)
    model = random_model(rng, parents=parents)
    q = jnp.asarray(rng.normal(size=model.n))
    Rj, pj = kinematics.joint_transforms(model, q)
    R, p = [np.eye(3)], [np.zeros(3)]
    for k, par in enumerate(model.parent):
        R.append(R[par + 1] @ np.asarray(Rj[k]))
        p.append(R[par + 1] @ np.asarray(pj[k]) + p[par + 1])
    for depth in (8, 0):
        monkeypatch.setattr(kinematics, "SCAN_DEPTH", depth)
        Rb, pb = kinematics.link_poses(model, q)
        np.testing.assert_allclose(Rb, np.stack(R), atol=1e-14)
        np.testing.assert_allclose(pb, np.stack(p), atol=1e-14)


def test_down_and_up_traversals_agree_across_implementations():
    """The same per-joint function run by both implementations' traversals."""
    rng = np.random.default_rng(3)
    model = random_model(rng, parents=(None, 0, 0, 1, 2, None))
    x = rng.normal(size=(model.n, 6))

    def down(ops):
        return ops.down(model, lambda par, xk: (ops.add(ops.scale(2.0, par), xk), ops.dot(par, xk)),
                        ops.vector(jnp.ones(6)), ops.rows(jnp.asarray(x), model.n, 6))

    def up(ops, vals):
        return ops.up(model, lambda acc, xk: (ops.dot(acc, xk), ops.add(acc, xk)), vals,
                      ops.rows(jnp.asarray(x), model.n, 6))

    cd, od = down(D)
    cu, ou = down(U)
    np.testing.assert_allclose(np.stack([_pack(c) for c in cu]), cd, rtol=1e-14)
    np.testing.assert_allclose(_pack(ou), od, rtol=1e-14)
    ad, pd = up(D, cd)
    au, pu = up(U, cu)
    np.testing.assert_allclose(np.stack([_pack(a) for a in au]), ad, rtol=1e-14)
    np.testing.assert_allclose(_pack(pu), pd, rtol=1e-14)


def _shape_model():
    rng = np.random.default_rng(11)
    model = random_model(rng, parents=(None, 0, 1))  # SE3 base, nv = 9
    return model, random_state(rng, model)


def _bad_calls():
    model, s = _shape_model()
    n = model.n
    short_q = jnp.zeros(n - 1)
    return [
        ("link_poses q short", lambda: kinematics.link_poses(model, short_q), r"link_poses: q must have shape \(3,\)"),
        ("link_jacobians q long", lambda: kinematics.link_jacobians(model, jnp.zeros(n + 1)),
         r"link_jacobians: q must have shape \(3,\), got \(4,\)"),
        ("geometric_jacobians q short", lambda: kinematics.geometric_jacobians(model, short_q),
         r"geometric_jacobians: q must have shape \(3,\), got \(2,\)"),
        ("joint_transforms q (1, n)", lambda: kinematics.joint_transforms(model, jnp.zeros((1, n))),
         r"joint_transforms: q must have shape \(3,\), got \(1, 3\)"),
        ("link_twists v short", lambda: kinematics.link_twists(model, s.q, s.v[:-1]),
         r"link_twists: v must have shape \(9,\), got \(8,\)"),
        ("world_link_poses q short", lambda: kinematics.world_link_poses(model, dataclasses.replace(s, q=short_q)),
         r"world_link_poses: state.q must have shape \(3,\), got \(2,\)"),
        ("end_effector_pose p (2,)", lambda: kinematics.end_effector_pose(model, dataclasses.replace(
            s, p=jnp.zeros(2)), "link2"), r"end_effector_pose: state.p must have shape \(3,\), got \(2,\)"),
        ("body_jacobian q long", lambda: kinematics.body_jacobian(model, jnp.zeros(n + 1), "link2"),
         r"body_jacobian: q must have shape \(3,\), got \(4,\)"),
        ("end_effector_twist v long", lambda: kinematics.end_effector_twist(model, dataclasses.replace(
            s, v=jnp.zeros(model.nv + 1)), "link2"),
         r"end_effector_twist: state.v must have shape \(9,\), got \(10,\)"),
    ]


@pytest.mark.parametrize("case", range(len(_bad_calls())), ids=[c[0] for c in _bad_calls()])
def test_wrong_shapes_are_errors_naming_the_argument(case):
    name, call, match = _bad_calls()[case]
    with pytest.raises(ValueError, match=match):
        call()


def test_kinematics_jit_and_vmap():
    model, s = _shape_model()
    qs = jnp.stack([s.q, -s.q])
    P = jax.jit(jax.vmap(lambda q: kinematics.link_jacobians(model, q)))(qs)
    np.testing.assert_allclose(P[1], kinematics.link_jacobians(model, -s.q), atol=1e-14)
    assert jaxvm.kinematics.end_effector_twist(model, s, "link2", frame="world").shape == (6,)
