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

PRESETS = {f.__name__: f for f in (marine.remus100, marine.remus100_prestero, marine.bluerov2_heavy, marine.rexrov,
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


def test_remus100_is_mss_lamb_and_munk_option():
    """The preset's numbers are MSS's: Lamb's k-factors (closed forms checked against the
    ellipsoid integrals alpha_0 = a b^2 int dl / ((a^2 + l)^(3/2) (b^2 + l)), beta_0 = a b^2 int
    dl / ((a^2 + l)^(1/2) (b^2 + l)^2)), not the Python Vehicle Simulator's beta_0 with the
    logarithm in the denominator. The Munk pitch moment at u = 1.5 m/s, w = 0.1 m/s is
    (m k2 - m k1) u w = 4.29 N m with munk=True, 0 with munk=False (MSS's zeroing), and the
    Python simulator's one-sided zeroing would leave m k1 u w = 0.13 N m. The removed pair does
    no work (power v . dtau = 0)."""
    from scipy.integrate import quad

    a, b = 0.8, 0.095
    k1, k2, kp = marine.lamb_k_factors(a, b)
    alpha0 = a * b * b * quad(lambda t: 1 / ((a * a + t) ** 1.5 * (b * b + t)), 0, np.inf, epsabs=0, epsrel=1e-13)[0]
    beta0 = a * b * b * quad(lambda t: 1 / ((a * a + t) ** 0.5 * (b * b + t) ** 2), 0, np.inf, epsabs=0,
                             epsrel=1e-13)[0]
    np.testing.assert_allclose([k1, k2], [alpha0 / (2 - alpha0), beta0 / (2 - beta0)], rtol=1e-9)
    assert abs(k1 - 0.02704) < 1e-5 and abs(k2 - 0.9487) < 1e-4 and abs(kp - 0.8506) < 1e-4
    e = np.sqrt(1 - (b / a) ** 2)
    beta0_pvs = 1 / e ** 2 - (1 - e ** 2) / (2 * e ** 3 * np.log((1 + e) / (1 - e)))  # remus100.py as written
    assert abs(beta0_pvs / (2 - beta0_pvs) - 1.0264) < 1e-4  # k2 = 1.026 there, 0.949 here
    p = marine.remus100_parameters()
    np.testing.assert_allclose(np.diag(p["MA"]), [p["m"] * k1, p["m"] * k2, p["m"] * k2, 0.3 * p["Ix"], kp * p["Iy"],
                                                  kp * p["Iy"]], rtol=1e-14)
    assert p["D_lin"][5] == p["MA"][5, 5] + p["Iz"]  # T_yaw = 1 s (MSS), not 5 s

    u, w = 1.5, 0.1  # FRD heave w down = -z in the preset's FLU axes
    pitch = {}
    for munk in (True, False):
        model, h = marine.remus100(jnp.float64, munk=munk)
        state = jaxvm.State.make(model, v=[u, 0, -w, 0, 0, 0])
        for impl in ("dense", "unrolled"):
            tau = np.asarray(jaxvm.hydro.inverse_dynamics(model, h, state, jnp.zeros(6), impl=impl))
            pitch[munk, impl] = -tau[4]  # FRD pitch moment of C(v) v: -(FLU y)
    # the removed terms are a skew pair: they change C v but do no work on v
    nu = np.random.default_rng(7).normal(size=6)
    dtau = [np.asarray(jaxvm.hydro.inverse_dynamics(*marine.remus100(jnp.float64, munk=munk),
                                                    jaxvm.State.make(model, v=nu), jnp.zeros(6)))
            for munk in (True, False)]
    assert np.abs(dtau[0] - dtau[1]).max() > 1.0 and abs((dtau[0] - dtau[1]) @ nu) < 1e-12
    munk_moment = (p["MA"][2, 2] - p["MA"][0, 0]) * u * w
    assert abs(munk_moment - 4.29) < 5e-3 and abs(p["MA"][0, 0] * u * w - 0.13) < 5e-3
    for impl in ("dense", "unrolled"):
        assert abs(abs(pitch[True, impl]) - munk_moment) < 1e-12, pitch
        assert abs(pitch[False, impl]) < 1e-12, pitch
    print(f"\nREMUS 100 pitch moment at u = 1.5, w = 0.1 m/s: {abs(pitch[True, 'dense']):.3f} N m with Munk, "
          f"{abs(pitch[False, 'dense']):.1e} without; k1, k2, k' = {k1:.5f}, {k2:.4f}, {kp:.4f}")


def test_remus100_prestero_against_its_tables():
    """remus100_prestero carries Prestero's (2001) numbers: mass W/g, Table A.4 inertia and CG,
    Table C.5 added mass, Table C.2/C.3 drag; jaxvm's Kirchhoff Coriolis of that added mass gives
    his added-mass cross terms (Tables C.6, C.7 = 0, C.8) to their printed 3 digits (Mrp, Npq:
    4.81 from Kpdot - Nrdot against 4.86 printed, 1 %)."""
    c = marine.PRESTERO_COEFFICIENTS
    model, h = marine.remus100_prestero(jnp.float64)
    S = np.diag([1.0, -1, -1, 1, -1, -1])
    assert abs(float(model.inertia[0, 0, 0]) - 2.99e2 / 9.81) < 1e-12
    np.testing.assert_allclose(S @ np.asarray(h.added_mass[0]) @ S, -np.array([
        [c["Xudot"], 0, 0, 0, 0, 0], [0, c["Yvdot"], 0, 0, 0, c["Yrdot"]], [0, 0, c["Zwdot"], 0, c["Zqdot"], 0],
        [0, 0, 0, c["Kpdot"], 0, 0], [0, 0, c["Mwdot"], 0, c["Mqdot"], 0], [0, c["Nvdot"], 0, 0, 0, c["Nrdot"]]]),
        rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.diag(S @ np.asarray(h.drag_quadratic[0]) @ S),
                               [1.62, 1.31e3, 1.31e2, 0.13, 1.88e2, 94.0], rtol=1e-14)
    assert abs(float(h.volume[0]) * 1030 * 9.81 - 308.0) < 1e-10
    # the added-mass part of C(v) v: the preset against the same preset without added mass
    no_added = jaxvm.hydro.build(model, {"remus100": jaxvm.hydro.BodyHydro(
        volume=float(h.volume[0]), drag_quadratic=np.asarray(h.drag_quadratic[0]))}, density=1030.0, dtype=jnp.float64)
    rng = np.random.default_rng(3)
    for nu in rng.normal(size=(4, 6)):
        u, v, w, p, q, r = nu
        state = jaxvm.State.make(model, v=S @ nu)
        CA = S @ (np.asarray(jaxvm.hydro.inverse_dynamics(model, h, state, jnp.zeros(6)))
                  - np.asarray(jaxvm.hydro.inverse_dynamics(model, no_added, state, jnp.zeros(6))))
        terms = [[c["Xwq"] * w * q, c["Xqq"] * q * q, c["Xvr"] * v * r, c["Xrr"] * r * r],
                 [c["Yura"] * u * r, c["Ywp"] * w * p, c["Ypq"] * p * q],
                 [c["Zuqa"] * u * q, c["Zvp"] * v * p, c["Zrp"] * r * p],
                 [0.0],
                 [c["Muwa"] * u * w, c["Muqa"] * u * q, c["Mvp"] * v * p, c["Mrp"] * r * p],
                 [c["Nuva"] * u * v, c["Nura"] * u * r, c["Nwp"] * w * p, c["Npq"] * p * q]]
        table = np.array([sum(t) for t in terms])
        scale = np.array([sum(abs(x) for x in t) for t in terms])
        assert np.all(np.abs(-CA - table) <= 0.011 * scale + 1e-12), (-CA, table)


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
