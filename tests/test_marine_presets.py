"""The marine presets: parameters as published, consistent models, MuJoCo export for rendering."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxvm
from jaxvm import presets
from jaxvm.presets import marine

PRESETS = {f.__name__: f for f in (marine.remus100, marine.bluerov2_heavy, marine.rexrov,
                                    marine.bluerov2_alpha5, marine.rexrov_arm6)}


@pytest.mark.parametrize("name", PRESETS)
def test_preset_exports_to_mujoco(name):
    """to_mjcf loads in MuJoCo with the same bodies, total mass and inertia matrix at q = 0."""
    model, h = PRESETS[name](jnp.float64)
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model))
    assert mj.nbody == model.n + 2 and mj.nv == model.nv
    np.testing.assert_allclose(mj.body_mass[1:].sum(), float(model.inertia[:, 0, 0].sum()), rtol=1e-12)
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    M = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, M)
    np.testing.assert_allclose(M, np.asarray(jaxvm.mass_matrix(model, jnp.zeros(model.n))), atol=1e-9)
    assert h.added_mass.shape == (model.n + 1, 6, 6) and h.thruster_matrix.shape[0] == 6


def test_remus100_numbers():
    """Fossen's remus100: spheroid mass 4/3 pi rho a b^2 = 31.03 kg, W = B, Lamb's k-factors of a
    1.6 m x 0.19 m spheroid (k1 ~ 0.027, k2 ~ 0.95), w_roll = 6.21 rad/s, w_pitch = 0.903 rad/s."""
    p = marine.remus100_parameters()
    assert abs(p["m"] - 4 / 3 * np.pi * 1026 * 0.8 * 0.095 ** 2) < 1e-12
    assert abs(p["m"] - p["volume"] * p["rho"]) < 1e-12
    k = np.diag(p["MA"])[:3] / p["m"]
    assert 0.02 < k[0] < 0.04 and 0.9 < k[1] == k[2] < 1.0
    assert abs(p["w_roll"] - 6.2067) < 1e-3 and abs(p["w_pitch"] - 0.9030) < 1e-3
    assert abs(p["thrust"] - 116.26) < 0.01


def test_bluerov2_heavy_numbers_and_allocation():
    """von Benzon et al. (2022): 13.5 kg, 0.0134 m^3 (1 N negative in fresh water), 4 vectored
    horizontal thrusters at 45 deg and 4 vertical ones pushing up (FLU z); B has full rank."""
    model, h = marine.bluerov2_heavy(jnp.float64)
    B = np.asarray(h.thruster_matrix)
    net = (float(h.density * h.volume[0]) - 13.5) * marine.BLUEROV2_G
    assert -1.5 < net < -0.5
    np.testing.assert_allclose(np.abs(B[:2, :4]), np.sqrt(0.5), atol=1e-12)
    np.testing.assert_allclose(B[:3, 4:], np.tile([[0.0], [0.0], [1.0]], (1, 4)), atol=1e-12)
    assert np.linalg.matrix_rank(B) == 6
    # all four horizontal thrusters forward-pushing together give no yaw moment
    np.testing.assert_allclose(B[5, :4].sum(), 0.0, atol=1e-3)  # the published angles are rounded


def test_rexrov_added_mass_and_thrusters():
    """UUV Simulator RexROV: the published 6x6 added mass is (nearly) symmetric and positive
    definite; the 8 thrusters (+-2000 N) span all six directions; slightly positive buoyancy."""
    model, h = marine.rexrov(jnp.float64)
    A = np.asarray(h.added_mass[0])
    assert np.abs(A - marine.REXROV_ADDED_MASS).max() < 1e-3
    assert np.linalg.eigvalsh(A).min() > 0
    assert np.linalg.matrix_rank(np.asarray(h.thruster_matrix)) == 6
    assert float(h.thruster_upper.max()) == 2000.0
    assert 0 < float(h.density * h.volume[0]) - 1862.87 < 30


@pytest.mark.parametrize("name, reach, arm_mass", [("bluerov2_alpha5", 0.4, 1.2), ("rexrov_arm6", 1.9, 95.0)])
def test_uvms_arms(name, reach, arm_mass):
    """The arms: reach and dry mass as their datasheets give; every link has volume and added mass."""
    model, h = PRESETS[name](jnp.float64)
    R, p = jaxvm.end_effector_pose(model, jaxvm.State.make(model), "end_effector")
    mount = np.asarray(model.offset_pos[0])
    assert abs(float(np.linalg.norm(np.asarray(p) - mount)) - reach) < 0.05 * reach
    assert abs(float(model.inertia[1:, 0, 0].sum()) - arm_mass) < 1e-9
    assert np.all(np.asarray(h.volume[1:]) > 0) and np.all(np.asarray(h.added_mass[1:, 1, 1]) > 0)


ALL_PRESETS = PRESETS | {f.__name__: f for f in (presets.sc_3dof, presets.satellite_iiwa7, presets.ship_4dof)}


@pytest.mark.parametrize("name", list(ALL_PRESETS))
def test_preset_dtype_follows_jax(name):
    """Issue 20.4: no dtype = JAX's default float (x64 is on in the tests); float32 asked for is kept;
    a marine preset's hydrodynamics take the model's dtype."""
    def dtypes(out):
        return {leaf.dtype for leaf in jax.tree_util.tree_leaves(out) if jnp.issubdtype(leaf.dtype, jnp.floating)}

    assert dtypes(ALL_PRESETS[name]()) == {jnp.dtype(jnp.float64)}
    assert dtypes(ALL_PRESETS[name](jnp.float32)) == {jnp.dtype(jnp.float32)}
    with jax.enable_x64(False):
        assert dtypes(ALL_PRESETS[name]()) == {jnp.dtype(jnp.float32)}
    with pytest.raises(ValueError, match="dtype must be float32 or float64, got int32"):
        ALL_PRESETS[name](jnp.int32)
