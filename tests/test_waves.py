"""jaxvm.waves against closed forms, scipy quadrature/interpolation/rotations and finite differences."""

import functools
import re
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial.transform import Rotation

from jaxvm import lie, waves

SPEC = jax.jit(waves.spectrum, static_argnames="kind")


@functools.cache
def supply():
    return waves.supply_vessel_rao()


def raw_supply_complex():
    """The embedded numbers read with plain numpy (independent of RAOTable)."""
    path = resources.files("jaxvm") / "data" / "supply_vessel_rao.npz"
    with np.load(path) as d:
        return d["frequency"], d["heading"], d["amplitude"] * np.exp(1j * d["phase"])


# -- spectra -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,Hs,Tp,gamma", [("pm", 2.0, 9.0, 1.0), ("jonswap", 3.5, 7.0, 3.3),
                                             ("jonswap", 1.0, 12.0, 7.0)])
def test_spectrum_m0_and_peak(kind, Hs, Tp, gamma):
    S = lambda w: float(SPEC(w, Hs, Tp, kind, gamma))
    wp = 2 * np.pi / Tp
    m0 = sum(integrate.quad(S, a, b, limit=200, epsabs=1e-14, epsrel=1e-12)[0]
             for a, b in ((1e-3, wp), (wp, 3 * wp), (3 * wp, 40.0), (40.0, np.inf)))
    print(f"{kind} gamma={gamma}: m0 {m0:.12f} vs Hs^2/16 {Hs**2 / 16:.12f}")
    assert m0 == pytest.approx(Hs**2 / 16, rel=1e-10)
    peak = optimize.minimize_scalar(lambda w: -S(w), bounds=(0.8 * wp, 1.2 * wp), method="bounded",
                                    options=dict(xatol=1e-10)).x
    assert peak == pytest.approx(wp, rel=1e-6)


def test_jonswap_textbook_form_and_gamma_one_is_pm():
    w = np.linspace(0.3, 4.0, 400)
    Hs, Tp, gamma = 3.0, 8.0, 3.3
    wp = 2 * np.pi / Tp
    # DNV-RP-C205 eq. (3.5.5.1), written out independently; its A_gamma = 1 - 0.287 ln(gamma)
    sigma = np.where(w <= wp, 0.07, 0.09)
    dnv = (5 / 16 * Hs**2 * wp**4 * w**-5 * np.exp(-1.25 * (w / wp) ** -4)
           * gamma ** np.exp(-0.5 * ((w - wp) / (sigma * wp)) ** 2))
    ours = np.asarray(SPEC(w, Hs, Tp, "jonswap", gamma))
    ratio = ours / dnv
    assert np.ptp(ratio) < 1e-12 * ratio.mean()  # same shape, only the normalisation differs
    assert ratio.mean() == pytest.approx(1 - 0.287 * np.log(gamma), rel=5e-3)
    np.testing.assert_allclose(SPEC(w, Hs, Tp, "jonswap", 1.0), SPEC(w, Hs, Tp, "pm", 1.0), rtol=1e-13, atol=0)
    with pytest.raises(ValueError, match="spectrum"):
        waves.spectrum(w, Hs, Tp, "bretschneider")


@pytest.mark.parametrize("s", [1.0, 4.5, 20.0])
def test_cos2s_spreading_integrates_to_one(s):
    D = lambda b: float(waves.cos2s_spreading(b, 0.7, s))
    assert integrate.quad(D, 0.7 - np.pi, 0.7 + np.pi, epsabs=1e-12)[0] == pytest.approx(1.0, abs=1e-9)
    assert optimize.minimize_scalar(lambda b: -D(b), bounds=(0.0, 1.4), method="bounded").x == pytest.approx(0.7,
                                                                                                          abs=1e-4)


# -- RAO tables --------------------------------------------------------------------------------
INTERP = jax.jit(waves.rao_interp)
BASE = jax.jit(jax.vmap(waves.base_motion, (None, 0)))


def test_rao_interpolation_nodes_and_bilinear():
    rao = supply()
    f, h, H = raw_supply_complex()
    F, B = np.meshgrid(f, h, indexing="ij")
    # inside cells, incl. the periodic one between 350 deg and 360 deg = 0 deg: scipy's linear
    # RegularGridInterpolator on Re and Im of the table extended by its first heading column
    h_ext = np.r_[h, 2 * np.pi]
    H_ext = np.concatenate([H, H[:, :, :1]], 2)
    rng = np.random.default_rng(0)
    w_q = rng.uniform(f[0], f[-1], 200)
    b_q = np.r_[rng.uniform(0, 2 * np.pi, 190), rng.uniform(h[-1], 2 * np.pi, 10)]
    ref = np.stack([RegularGridInterpolator((f, h_ext), H_ext[k].real)((w_q, b_q))
                    + 1j * RegularGridInterpolator((f, h_ext), H_ext[k].imag)((w_q, b_q)) for k in range(6)])
    # one call: all nodes, the random points, the same shifted by -4 pi, two clamped frequencies
    w_all = np.r_[F.ravel(), w_q, w_q, 0.01, 9.0]
    b_all = np.r_[B.ravel(), b_q, b_q - 4 * np.pi, h[3], h[3]]
    got = np.asarray(INTERP(rao, w_all, b_all))
    nodes, inner, wrapped, clamped = np.split(got, np.cumsum([F.size, 200, 200]), axis=1)
    np.testing.assert_allclose(nodes, H.reshape(6, -1), rtol=0, atol=1e-13)  # every node exactly
    print("RAO interpolation vs scipy: max error", np.max(np.abs(inner - ref)))
    np.testing.assert_allclose(inner, ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(wrapped, inner, atol=1e-13)  # headings are 2 pi periodic
    np.testing.assert_allclose(clamped, H[:, [0, -1], 3], atol=1e-13)  # frequencies clamp to the ends


def test_mirror_headings_rebuilds_the_full_table():
    """The supply vessel's table is port-starboard symmetric: its [0, pi] half mirrors to the whole."""
    rao = supply()
    half = waves.RAOTable(rao.frequency, rao.heading[:19], rao.re[:, :, :19], rao.im[:, :, :19], rao.axes)
    full = waves.mirror_headings(half)
    np.testing.assert_allclose(full.heading, rao.heading, atol=1e-12)
    err = max(float(jnp.max(jnp.abs(full.re - rao.re))), float(jnp.max(jnp.abs(full.im - rao.im))))
    print(f"mirrored half table vs the full ShipX table: {err:.1e}")
    assert err < 1e-5
    with pytest.raises(ValueError, match="headings must lie in"):
        waves.mirror_headings(rao)


def test_rao_file_round_trip(tmp_path):
    rao = supply()
    for suffix in ("npz", "csv"):
        path = tmp_path / f"table.{suffix}"
        waves.save_rao(path, rao)
        back = waves.load_rao(path)
        assert back.axes == "z_down"
        for field in ("frequency", "heading", "re", "im"):
            np.testing.assert_allclose(getattr(back, field), getattr(rao, field), rtol=0, atol=1e-14)
    assert waves.supply_vessel_particulars()["Lpp"] == pytest.approx(82.8, rel=1e-6)


def test_rao_file_errors(tmp_path):
    f, h = np.array([0.5, 1.0]), np.array([0.0, np.pi])
    good = dict(frequency=f, heading=h, amplitude=np.ones((6, 2, 2)), phase=np.zeros((6, 2, 2)))
    cases = {
        "missing": ({k: v for k, v in good.items() if k != "heading"}, "missing key.*heading"),
        "shape": (good | dict(amplitude=np.ones((6, 2, 3))), "amplitude must have shape"),
        "nan": (good | dict(phase=np.full((6, 2, 2), np.nan)), "phase contains NaN"),
        "freq": (good | dict(frequency=np.array([1.0, 0.5])), "frequency must be"),
        "heading": (good | dict(heading=np.array([0.0, 7.0])), "heading must be"),
        "axes": (good | dict(axes=np.array("ned")), "axes must be one of"),
    }
    for name, (content, message) in cases.items():
        np.savez(tmp_path / f"{name}.npz", **content)
        with pytest.raises(ValueError, match=message):
            waves.load_rao(tmp_path / f"{name}.npz")
    (tmp_path / "bad.csv").write_text("dof,frequency,heading,amplitude,phase\nheave,0.5,0.0,1.0,0.0\n")
    with pytest.raises(ValueError, match="not a complete"):
        waves.load_rao(tmp_path / "bad.csv")
    (tmp_path / "hdr.csv").write_text("freq,amp\n0.5,1\n")
    with pytest.raises(ValueError, match="header"):
        waves.load_rao(tmp_path / "hdr.csv")
    with pytest.raises(ValueError, match=".npz or .csv"):
        waves.load_rao(tmp_path / "table.txt")


def _supply_csv_lines(tmp_path):
    path = tmp_path / "supply.csv"
    waves.save_rao(path, supply())
    return path.read_text().splitlines()  # a comment, the header, then 6 x 36 x 36 = 7776 rows


def _write(tmp_path, name, lines):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_rao_csv_errors_name_the_file_line_and_problem(tmp_path):
    """Issue 21.9: one NaN, an extra column, a missing row, a duplicate row, a word for a number."""
    lines = _supply_csv_lines(tmp_path)
    assert len(lines) == 2 + 7776
    last = lambda row, value: row.rsplit(",", 1)[0] + "," + value
    cases = {
        "nan.csv": (lines[:100] + [last(lines[100], "nan")] + lines[101:], r"line 101: phase is 'nan'; every value"),
        "inf.csv": (lines[:7] + [last(lines[7], "-inf")] + lines[8:], "line 8: phase is '-inf'"),
        "nanfreq.csv": (lines[:100] + [lines[100].split(",")[0] + ",nan," + ",".join(lines[100].split(",")[2:])]
                        + lines[101:], "line 101: frequency is 'nan'"),
        "extra_all.csv": (lines[:2] + [row + ",0.0" for row in lines[2:]], "line 3: 6 columns, expected 5"),
        "extra.csv": (lines[:50] + [lines[50] + ",0.0"] + lines[51:],
                      r"line 51: 6 columns, expected 5 \(dof,frequency,heading,amplitude,phase\)"),
        "short.csv": (lines[:50] + [lines[50].rsplit(",", 1)[0]] + lines[51:], "line 51: 4 columns, expected 5"),
        "missing.csv": (lines[:77] + lines[78:], r"not a complete \(dof, frequency, heading\) grid: 7775 rows for "
                        r"6 x 36 x 36 = 7776 entries; 1 missing, e.g. \(surge, 0.251327, 0.523599\)"),
        "dup.csv": (lines + [lines[5]], r"line 7779: duplicate entry for \(surge, .*first given on line 6"),
        "word.csv": (lines[:9] + ["surge,0.1047198,abc,1.0,0.0"] + lines[10:],
                     "line 10: heading 'abc' is not a number"),
        "dof.csv": (lines[:9] + ["swing,0.1047198,0.0,1.0,0.0"] + lines[10:], "line 10: dof 'swing' is not one of"),
        "negative.csv": (lines[:9] + [",".join(lines[9].split(",")[:3]) + ",-1.0,0.0"] + lines[10:],
                         "amplitude must be >= 0, got -1.0 for surge"),
    }
    for name, (content, message) in cases.items():
        path = _write(tmp_path, name, content)
        with pytest.raises(ValueError, match=re.escape(f"RAO file {path}") + ".*" + message):
            waves.load_rao(path)
    empty = _write(tmp_path, "empty.csv", ["# only a comment"])
    with pytest.raises(ValueError, match=re.escape(f"RAO file {empty}") + ": the first non-comment line must be"):
        waves.load_rao(empty)


def test_unreadable_rao_files_name_the_file(tmp_path):
    binary = tmp_path / "image.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ValueError, match=re.escape(f"RAO file {binary}: not a text (UTF-8) CSV file")):
        waves.load_rao(binary)
    for name in ("nowhere.csv", "nowhere.npz"):
        with pytest.raises(FileNotFoundError, match=re.escape(f"RAO file {tmp_path / name}: cannot be read")):
            waves.load_rao(tmp_path / name)
    (tmp_path / "folder.csv").mkdir()
    with pytest.raises(OSError, match=re.escape(f"RAO file {tmp_path / 'folder.csv'}: cannot be read")):
        waves.load_rao(tmp_path / "folder.csv")
    text = tmp_path / "text.npz"
    text.write_text("frequency,heading\n")
    with pytest.raises(ValueError, match=re.escape(f"RAO file {text}: not an .npz (zip) archive")):
        waves.load_rao(text)
    good = tmp_path / "good.npz"
    waves.save_rao(good, supply())
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:4000])
    with pytest.raises(ValueError, match=re.escape(f"RAO file {truncated}: not a readable .npz archive")):
        waves.load_rao(truncated)
    nan = tmp_path / "nan.npz"
    f, h = np.array([0.5, 1.0]), np.array([0.0, np.pi])
    np.savez(nan, frequency=f, heading=h, amplitude=np.ones((6, 2, 2)),
             phase=np.where(np.arange(24).reshape(6, 2, 2) == 13, np.nan, 0.0))
    with pytest.raises(ValueError, match=re.escape(f"RAO file {nan}: phase contains NaN or inf (1 entries, the first "
                                                   "at index (3, 0, 1))")):
        waves.load_rao(nan)


# -- superposition -----------------------------------------------------------------------------
COMPONENTS = jax.jit(waves.wave_components, static_argnames=("spectrum_kind", "n_components", "n_directions",
                                                             "w_range"))


def test_elevation_variance_matches_m0():
    Hs, Tp = 2.5, 8.0
    comp = COMPONENTS(Hs, Tp, jax.random.key(3), 0.3, n_components=400, w_range=(0.05, 6.0))
    # a 12 h record at 1 Hz, in 1 h chunks: its time-averaged variance -> sum a^2 / 2 as T -> inf
    chunks = jnp.arange(12 * 3600.0).reshape(12, 3600)
    sums = jax.jit(lambda c: jax.lax.map(lambda t: jnp.stack([jnp.sum(waves.elevation(c, t)),
                                                              jnp.sum(waves.elevation(c, t) ** 2)]), chunks))(comp)
    mean, var = float(sums[:, 0].sum() / chunks.size), float(sums[:, 1].sum() / chunks.size)
    discrete_m0 = float(jnp.sum(comp.amplitude**2) / 2)
    band = integrate.quad(lambda w: float(SPEC(w, Hs, Tp)), 0.05, 6.0, points=[2 * np.pi / Tp], limit=200)[0]
    print(f"m0 {Hs**2 / 16:.6f}, in band {band:.6f}, components {discrete_m0:.6f}, 12 h record {var - mean**2:.6f}")
    assert discrete_m0 == pytest.approx(band, rel=1e-5)
    assert band == pytest.approx(Hs**2 / 16, rel=1e-3)
    assert var - mean**2 == pytest.approx(discrete_m0, rel=2e-3)  # measured 2.2e-4
    assert abs(mean) < 1e-3 * Hs
    # spreading keeps the variance, centres the directions on the heading, changes only directions
    spread = COMPONENTS(Hs, Tp, jax.random.key(3), 0.3, n_components=400, spreading=4.0, n_directions=9,
                        w_range=(0.05, 6.0))
    assert float(jnp.sum(spread.amplitude**2) / 2) == pytest.approx(discrete_m0, rel=1e-12)
    weights = spread.amplitude**2
    mean_dir = np.angle(np.sum(weights * np.exp(1j * spread.direction)))
    assert mean_dir == pytest.approx(0.3, abs=1e-9)


MOTION = jax.jit(waves.sea_state_motion, static_argnames=("spectrum", "n_components", "n_directions", "w_range"))


def test_motion_response_spectrum_matches_table():
    """Each DoF's variance sum(A^2)/2 equals int |H_k(w, beta)|^2 S(w) dw computed from the raw table."""
    f, h, H = raw_supply_complex()
    Hs, Tp, j = 3.0, 9.0, 15  # 150 deg: bow quartering sea, every DoF responds
    motion = MOTION(supply(), Hs, Tp, h[j], jax.random.key(0), n_components=2000, w_range=(f[0], f[-1]))
    w = np.linspace(f[0], f[-1], 20001)
    S = np.asarray(SPEC(w, Hs, Tp))
    ref = [integrate.trapezoid(np.abs(np.interp(w, f, H[k, :, j].real) + 1j * np.interp(w, f, H[k, :, j].imag)) ** 2
                               * S, w) for k in range(6)]
    got = np.asarray(jnp.sum(motion.amplitude**2, -1) / 2)
    print("response variances", got, "reference", np.array(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-3)  # measured <= 1.3e-4 (quadrature of the components)
    # eta is linear in Hs (same key -> same frequencies and phases)
    double = MOTION(supply(), 2 * Hs, Tp, h[j], jax.random.key(0), n_components=2000, w_range=(f[0], f[-1]))
    np.testing.assert_allclose(double.amplitude, 2 * motion.amplitude, rtol=1e-12)


def test_long_wave_heave_follows_elevation():
    """z-down table -> z-up motion: a long wave lifts the ship with it (heave = +zeta, in phase)."""
    rao = supply()
    comp = waves.WaveComponents(*(jnp.array([v]) for v in (float(rao.frequency[0]), 0.0, 0.5, 0.4)))
    motion = jax.jit(waves.motion_from_waves)(rao, comp)
    t = np.linspace(0, 60, 21)
    heave = BASE(motion, t)[1][:, 2]
    err = np.max(np.abs(heave - waves.elevation(comp, t)))
    print(f"long-wave heave vs elevation (amplitude 0.5): {err:.1e}")
    assert err < 1e-3 * 0.5


# -- base motion -------------------------------------------------------------------------------


def test_pure_roll_closed_form():
    A, B = 5 / (4 * np.pi), 2 * np.pi / 5  # eq. (3.28) as in section 3.5.4
    motion = waves.sinusoidal_motion(np.r_[0, 0, 0, A, 0, 0], np.r_[0, 0, 0, B, 0, 0])
    t = np.linspace(0, 10, 21)  # 21 times, N = 1: the same compiled BASE as the long-wave test
    R, p, V, Vdot = BASE(motion, t)
    phi = A * np.sin(B * t)
    np.testing.assert_allclose(R, Rotation.from_euler("x", phi[:, None]).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(p, 0, atol=0)
    zeros = np.zeros_like(t)
    np.testing.assert_allclose(V, np.stack([zeros] * 3 + [A * B * np.cos(B * t), zeros, zeros], 1), atol=1e-14)
    np.testing.assert_allclose(Vdot, np.stack([zeros] * 3 + [-A * B**2 * np.sin(B * t), zeros, zeros], 1),
                               atol=1e-14)


def test_base_motion_twist_matches_finite_differences():
    rng = np.random.default_rng(1)
    amp = np.r_[rng.uniform(0.5, 2, 3), rng.uniform(0.1, 0.3, 3)]
    motion = waves.ShipMotion(jnp.asarray(np.stack([amp, 0.5 * amp], 1)), jnp.asarray(rng.uniform(0.3, 1.5, (6, 2))),
                              jnp.asarray(rng.uniform(0, 6, (6, 2))), jnp.asarray(rng.uniform(-0.2, 0.2, 6)))
    t = np.array([0.0, 1.3, 7.7])
    e = 1e-5
    R, p, V, Vdot = BASE(motion, t)
    Rp, pp, Vp, _ = BASE(motion, t + e)
    Rm, pm, Vm, _ = BASE(motion, t - e)
    arg = np.asarray(motion.frequency)[None] * t[:, None, None] + np.asarray(motion.phase)[None]
    eta = np.asarray(motion.offset) + np.sum(np.asarray(motion.amplitude) * np.sin(arg), -1)  # (3, 6) numpy
    ref_R = Rotation.from_euler("ZYX", np.asarray(eta[:, [5, 4, 3]])).as_matrix()  # Rz(yaw) Ry(pitch) Rx(roll)
    np.testing.assert_allclose(R, ref_R, atol=1e-14)
    np.testing.assert_allclose(p, eta[:, :3], atol=1e-15)
    RT = np.swapaxes(R, -1, -2)
    w_fd = lie.vee(RT @ (Rp - Rm) / (2 * e))
    v_fd = np.einsum("tij,tj->ti", RT, (pp - pm) / (2 * e))
    err_V = np.max(np.abs(np.concatenate([v_fd, w_fd], 1) - V))
    err_Vdot = np.max(np.abs((Vp - Vm) / (2 * e) - Vdot))
    print(f"V vs FD of the pose: {err_V:.2e}; Vdot vs FD of V: {err_Vdot:.2e} (|V| ~ {np.abs(V).max():.2f})")
    assert err_V < 1e-8 and err_Vdot < 1e-8


def test_batched_jitted_and_differentiable():
    rao = supply()
    Hs = jnp.array([1.0, 2.0, 4.0])
    keys = jax.random.split(jax.random.key(5), 3)
    build = jax.vmap(lambda hs, k: waves.sea_state_motion(rao, hs, 10.0, 2.5, k, n_components=32))
    motions = jax.jit(build)(Hs, keys)
    assert motions.amplitude.shape == (3, 6, 32)
    t = jnp.array([0.5, 4.0])
    batched = jax.jit(jax.vmap(jax.vmap(waves.base_motion, (None, 0)), (0, None)))(motions, t)
    assert batched[2].shape == (3, 2, 6)

    def accel2(hs, tp, w_lo):  # |Vdot|^2 at t = 4 s of the first sea state, unbatched
        m = waves.sea_state_motion(rao, hs, tp, 2.5, keys[0], n_components=32, w_range=(w_lo, rao.frequency[-1]))
        return jnp.sum(waves.base_motion(m, 4.0)[3] ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(accel2, (0, 1)))
    value, _ = value_and_grad(1.0, 10.0, rao.frequency[0])
    assert float(value) == pytest.approx(float(jnp.sum(batched[3][0, 1] ** 2)), rel=1e-12)  # vmap == single
    # w_lo = 0.02 rad/s: the lowest bin's spectrum underflows to 0, the gradient must stay finite
    _, (g_hs, g_tp) = value_and_grad(1.0, 10.0, 0.02)
    e = 1e-5
    fd_hs = float(value_and_grad(1.0 + e, 10.0, 0.02)[0] - value_and_grad(1.0 - e, 10.0, 0.02)[0]) / (2 * e)
    fd_tp = float(value_and_grad(1.0, 10.0 + e, 0.02)[0] - value_and_grad(1.0, 10.0 - e, 0.02)[0]) / (2 * e)
    print(f"d|Vdot|^2/dHs: grad {float(g_hs):.12f}, FD {fd_hs:.12f}; d/dTp: grad {float(g_tp):.12f}, FD {fd_tp:.12f}")
    assert float(g_hs) == pytest.approx(fd_hs, rel=1e-6) and float(g_tp) == pytest.approx(fd_tp, rel=1e-5)


def test_input_errors():
    with pytest.raises(ValueError, match="amplitude must have 6"):
        waves.sinusoidal_motion(np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="Hs must be"):
        waves.sea_state_motion(supply(), -1.0, 8.0, 0.0, jax.random.key(0))
    with pytest.raises(ValueError, match="frequency contains NaN"):
        waves.sinusoidal_motion(np.ones(6), np.full(6, np.nan))
