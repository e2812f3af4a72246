"""Ship motion from waves: spectra, directional spreading, motion RAOs, superposition (thesis 3.5.2).

The base of a ship-mounted manipulator moves as ``g_0b(t)`` on SE(3). This module builds that
motion two ways and evaluates it exactly:

* :func:`sinusoidal_motion`: one sine per degree of freedom, ``eta_k = A_k sin(w_k t + phi_k)``,
  the thesis' eq. (3.28) (roll ``phi = A sin(B t)``) generalised to all six DoFs.
* :func:`sea_state_motion`: a wave spectrum (JONSWAP or Pierson-Moskowitz, Hs, Tp, gamma, mean
  heading, optional cos-2s spreading) split into components with seeded random phases, each passed
  through the ship's motion RAOs (amplitude and phase per frequency and heading, interpolated
  bilinearly on real and imaginary parts) and superposed (Fossen 2021, ch. 10):
  ``eta_k(t) = sum_i a_i |H_k(w_i, beta_i)| cos(w_i t + arg H_k(w_i, beta_i) + eps_i)``,
  ``a_i = sqrt(2 S(w_i) D(beta_i) dw dbeta)`` (the bin's variance integrated, see :func:`wave_components`).

Both return a :class:`ShipMotion` pytree (``eta_k(t) = offset_k + sum_i A_ki sin(w_ki t + phi_ki)``)
and :func:`base_motion` turns it into the pose, the BODY twist ``V = (v, w)`` (linear first) and
its time derivative. The pose uses the seakeeping zyx Euler convention
``R = Rz(yaw) Ry(pitch) Rx(roll)``, ``p = (surge, sway, heave)``, in jaxvm's z-up inertial frame
(gravity along -z). RAO tables in Fossen's axes (x forward, y starboard, z down, like the
embedded supply vessel) are rotated by pi about x when a motion is built (``axes="z_down"``):
``(surge, sway, heave, roll, pitch, yaw) -> (surge, -sway, -heave, roll, -pitch, -yaw)``.
The ship is at zero forward speed (encounter frequency = wave frequency).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import lie

DOF_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
AXES = ("z_up", "z_down")
# (surge, sway, heave, roll, pitch, yaw) of Fossen's z-down axes seen in the z-up frame (pi about x).
_Z_DOWN_TO_UP = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
TWO_PI = 2.0 * np.pi


def _is_concrete(x) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def _check_positive(name, value):
    if _is_concrete(value):
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"{name} must be finite and > 0, got {arr.tolist()}")


# -- spectra -----------------------------------------------------------------------------------
def _pm_shape(x):
    """Dimensionless PM shape f(x), x = w / w_p, with integral 1: S_PM(w) dw = Hs^2/16 f(x) dx."""
    xs = jnp.where(x > 0, x, 1.0)  # double where: finite gradients at x <= 0
    return jnp.where(x > 0, 5.0 * jnp.exp(-5.0 * jnp.log(xs) - 1.25 * xs**-4), 0.0)


def pierson_moskowitz(w, Hs, Tp):
    """Modified Pierson-Moskowitz (ITTC/Bretschneider) spectrum in (Hs, Tp), m^2 s / rad.

    ``S(w) = 5/16 Hs^2 w_p^4 w^-5 exp(-5/4 (w_p/w)^4)``, ``w_p = 2 pi / Tp``: its zeroth moment is
    exactly ``Hs^2 / 16`` and its peak is at ``w_p``.
    """
    wp = TWO_PI / Tp
    return Hs**2 / 16.0 * _pm_shape(w / wp) / wp


# JONSWAP's gamma factor only differs from 1 within ~7 sigma of the peak: integrate it there.
_X_NORM = np.linspace(0.45, 1.9, 2901)
_W_NORM = np.full(_X_NORM.size, (_X_NORM[1] - _X_NORM[0]) / 3.0) * np.r_[1, np.tile([4, 2], 1449), 4, 1]


def _jonswap_factor(x, gamma):
    sigma = jnp.where(x <= 1.0, 0.07, 0.09)
    return gamma ** jnp.exp(-((x - 1.0) ** 2) / (2.0 * sigma**2))


def jonswap_normalisation(gamma):
    """``1 / integral f(x) gamma^r(x) dx``: scales JONSWAP to m0 = Hs^2/16 exactly (Simpson rule).

    DNV-RP-C205's closed-form approximation is ``1 - 0.287 ln(gamma)``.
    """
    excess = jnp.sum(_W_NORM * _pm_shape(_X_NORM) * (_jonswap_factor(_X_NORM, gamma) - 1.0))
    return 1.0 / (1.0 + excess)


def jonswap(w, Hs, Tp, gamma=3.3):
    """JONSWAP spectrum ``C(gamma) S_PM(w) gamma^r``, ``r = exp(-(w - w_p)^2 / (2 sigma^2 w_p^2))``.

    ``sigma = 0.07`` for ``w <= w_p`` and ``0.09`` above; ``C(gamma)`` (:func:`jonswap_normalisation`)
    keeps ``m0 = Hs^2 / 16``. ``gamma = 1`` gives Pierson-Moskowitz; the peak stays at ``w_p``.
    """
    x = w / (TWO_PI / Tp)
    return jonswap_normalisation(gamma) * pierson_moskowitz(w, Hs, Tp) * _jonswap_factor(x, gamma)


SPECTRA = ("jonswap", "pm")


def spectrum(w, Hs, Tp, kind="jonswap", gamma=3.3):
    """Dispatch on ``kind`` in :data:`SPECTRA`."""
    if kind == "jonswap":
        return jonswap(w, Hs, Tp, gamma)
    if kind == "pm":
        return pierson_moskowitz(w, Hs, Tp)
    raise ValueError(f"spectrum must be one of {SPECTRA}, got {kind!r}")


def cos2s_spreading(beta, beta0, s):
    """Longuet-Higgins cos-2s spreading ``D = G(s) cos^{2s}((beta - beta0)/2)``, integral 1 over 2 pi.

    ``G(s) = Gamma(s + 1) / (2 sqrt(pi) Gamma(s + 1/2))``; larger ``s`` = narrower spreading.
    """
    log_g = jax.scipy.special.gammaln(s + 1.0) - jax.scipy.special.gammaln(s + 0.5)
    c = jnp.abs(jnp.cos(0.5 * (beta - beta0)))
    return jnp.exp(log_g) / (2.0 * jnp.sqrt(jnp.pi)) * c ** (2.0 * s)


# -- wave components ---------------------------------------------------------------------------
def _safe_sqrt(x):
    """sqrt with a zero (not NaN) gradient where x = 0 (bins whose spectrum underflows)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WaveComponents:
    """Regular wave components: elevation ``zeta(t) = sum_i amplitude_i cos(frequency_i t + phase_i)``.

    ``direction_i`` is the propagation direction relative to the ship (the RAO table's heading).
    All fields have shape (N,) (plus leading batch axes under vmap).
    """

    frequency: jax.Array
    direction: jax.Array
    amplitude: jax.Array
    phase: jax.Array


def wave_components(Hs, Tp, key, heading=0.0, spectrum_kind="jonswap", gamma=3.3, n_components=128,
                    spreading=None, n_directions=15, w_range=(0.1, 3.2)):
    """Split a sea state into ``n_components`` frequencies (x ``n_directions`` with spreading).

    Frequencies: one per equal bin of ``w_range`` (rad/s), drawn uniformly inside its bin (so the
    record does not repeat every ``2 pi / dw``); amplitudes ``sqrt(2 D_j int_bin S dw)`` (the bin's
    variance, Simpson's rule), so ``sum a^2 / 2`` is the band's m0; phases uniform
    on [0, 2 pi); all from ``key``. ``spreading``: ``None`` (long-crested, all at ``heading``) or
    the cos-2s exponent ``s``; directions then cover ``heading + [-pi, pi)`` with weights
    ``D(beta_j) dbeta`` normalised to sum 1 (variance preserved).
    """
    _check_positive("Hs", Hs)
    _check_positive("Tp", Tp)
    _check_positive("gamma", gamma)
    w_lo, w_hi = w_range
    if _is_concrete(w_range) and not 0 < float(w_lo) < float(w_hi):
        raise ValueError(f"w_range must satisfy 0 < w_lo < w_hi, got {w_range}")
    if n_components < 1 or n_directions < 1:
        raise ValueError(f"n_components and n_directions must be >= 1, got {n_components}, {n_directions}")
    k_w, k_phase = jax.random.split(key)
    dw = (w_hi - w_lo) / n_components
    lo = w_lo + dw * jnp.arange(n_components)
    w = lo + dw * jax.random.uniform(k_w, (n_components,))
    # each component carries its bin's variance int S dw (Simpson on the bin)
    S = lambda x: spectrum(x, Hs, Tp, spectrum_kind, gamma)
    var_w = (S(lo) + 4.0 * S(lo + 0.5 * dw) + S(lo + dw)) * dw / 6.0  # (nw,)
    heading = jnp.asarray(heading, dtype=w.dtype)
    if spreading is None:
        beta, weight = heading[None], jnp.ones(1, w.dtype)
    else:
        _check_positive("spreading", spreading)
        beta = heading + TWO_PI * (jnp.arange(n_directions) / n_directions - 0.5 + 0.5 / n_directions)
        weight = cos2s_spreading(beta, heading, spreading)
        weight = weight / jnp.sum(weight)
    n = n_components * beta.shape[0]
    amplitude = _safe_sqrt(2.0 * var_w[:, None] * weight[None, :]).reshape(n)
    return WaveComponents(
        frequency=jnp.repeat(w, beta.shape[0]),
        direction=jnp.tile(beta, n_components),
        amplitude=amplitude,
        phase=jax.random.uniform(k_phase, (n,), w.dtype, 0.0, TWO_PI),
    )


def elevation(waves: WaveComponents, t):
    """Wave elevation at the ship's reference point, ``sum_i a_i cos(w_i t + eps_i)`` (m, up)."""
    t = jnp.asarray(t)[..., None]
    return jnp.sum(waves.amplitude * jnp.cos(waves.frequency * t + waves.phase), -1)


# -- RAO tables --------------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RAOTable:
    """Motion RAOs ``H_k(w, beta)`` of the six DoFs (surge, sway, heave, roll, pitch, yaw).

    Attributes:
      frequency: (nw,) wave frequencies, rad/s, strictly increasing.
      heading: (nh,) relative wave directions, rad, strictly increasing in [0, 2 pi); interpolation
        is periodic in heading, so the table should cover the full circle (or have nh = 1); a
        table for [0, pi] only extends by symmetry with :func:`mirror_headings`.
      re, im: (6, nw, nh) real and imaginary parts: m/m for translations, rad/m for rotations.
      axes: ``"z_up"`` (x forward, y port, z up, jaxvm's frame) or ``"z_down"`` (Fossen's x forward,
        y starboard, z down).
    """

    frequency: jax.Array
    heading: jax.Array
    re: jax.Array
    im: jax.Array
    axes: str = dataclasses.field(default="z_up", metadata=dict(static=True))

    @property
    def amplitude(self):
        return jnp.hypot(self.re, self.im)

    @property
    def phase(self):
        return jnp.arctan2(self.im, self.re)

    @staticmethod
    def from_amplitude_phase(frequency, heading, amplitude, phase, axes="z_up") -> RAOTable:
        """Validated table from amplitude and phase arrays (phase in rad, wrapped or not)."""
        return _table(frequency, heading, amplitude, phase, axes, "RAO table")


def _table(frequency, heading, amplitude, phase, axes, where):
    """The validated :class:`RAOTable`; errors start with ``where`` (the table or the file)."""
    arrays = {}
    for name, value in (("frequency", frequency), ("heading", heading), ("amplitude", amplitude),
                        ("phase", phase)):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {name} is not numeric ({err})") from None
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{where}: {name} contains NaN or inf ({len(bad)} entries, the first at index "
                             f"{tuple(int(i) for i in bad[0])})")
        arrays[name] = arr
    f, h = arrays["frequency"], arrays["heading"]
    if f.ndim != 1 or f.size < 2 or np.any(np.diff(f) <= 0) or f[0] <= 0:
        raise ValueError(f"{where}: frequency must be a 1-D, positive, strictly increasing array of "
                         f">= 2 values, got shape {f.shape}")
    if h.ndim != 1 or h.size < 1 or np.any(np.diff(h) <= 0) or h[0] < 0 or h[-1] >= TWO_PI:
        raise ValueError(f"{where}: heading must be a 1-D strictly increasing array in [0, 2 pi) rad, "
                         f"got {h.tolist() if h.size < 40 else h.shape}")
    shape = (6, f.size, h.size)
    for name in ("amplitude", "phase"):
        if arrays[name].shape != shape:
            raise ValueError(f"{where}: {name} must have shape (6 DoF, n_frequency, n_heading) = {shape}, "
                             f"got {arrays[name].shape}")
    amp, ph = arrays["amplitude"], arrays["phase"]
    if np.any(amp < 0):
        k, i, j = np.argwhere(amp < 0)[0]
        raise ValueError(f"{where}: amplitude must be >= 0, got {amp[k, i, j]} for {DOF_NAMES[k]} at "
                         f"frequency {f[i]} rad/s, heading {h[j]} rad")
    if axes not in AXES:
        raise ValueError(f"{where}: axes must be one of {AXES}, got {axes!r}")
    return RAOTable(jnp.asarray(f), jnp.asarray(h), jnp.asarray(amp * np.cos(ph)), jnp.asarray(amp * np.sin(ph)), axes)


def _interp_index(grid, x):
    """Left bracket index and weight of ``x`` in the sorted ``grid`` (clamped at the ends)."""
    x = jnp.clip(x, grid[0], grid[-1])
    i = jnp.clip(jnp.searchsorted(grid, x, side="right") - 1, 0, grid.shape[0] - 2)
    return i, (x - grid[i]) / (grid[i + 1] - grid[i])


def rao_interp(rao: RAOTable, w, beta):
    """Complex RAOs, shape ``(6,) + broadcast(w, beta).shape``, bilinear in Re and Im.

    Frequencies outside the table are clamped to its ends; headings are periodic with period 2 pi.
    Reproduces the table at its nodes and is linear in Re/Im between them along each axis.
    """
    w, beta = jnp.broadcast_arrays(jnp.asarray(w, rao.re.dtype), jnp.asarray(beta, rao.re.dtype))
    i, tw = _interp_index(rao.frequency, w)
    nh = rao.heading.shape[0]
    if nh == 1:
        j = j1 = jnp.zeros_like(i)
        tb = jnp.zeros_like(tw)
    else:
        h_ext = jnp.concatenate([rao.heading, rao.heading[:1] + TWO_PI])
        b = rao.heading[0] + jnp.mod(beta - rao.heading[0], TWO_PI)
        j = jnp.clip(jnp.searchsorted(h_ext, b, side="right") - 1, 0, nh - 1)
        tb = (b - h_ext[j]) / (h_ext[j + 1] - h_ext[j])
        j1 = jnp.where(j + 1 == nh, 0, j + 1)

    def bilinear(T):
        return ((1 - tw) * (1 - tb) * T[:, i, j] + tw * (1 - tb) * T[:, i + 1, j]
                + (1 - tw) * tb * T[:, i, j1] + tw * tb * T[:, i + 1, j1])

    return bilinear(rao.re) + 1j * bilinear(rao.im)


# Port-starboard symmetry of a ship: H_k(2 pi - beta) = s_k H_k(beta) (sway, roll, yaw flip sign).
_MIRROR_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def mirror_headings(rao: RAOTable) -> RAOTable:
    """Extend a table given for headings in [0, pi] to the full circle by port-starboard symmetry.

    ``H_k(2 pi - beta) = s_k H_k(beta)`` with ``s = (+1, -1, +1, -1, +1, -1)`` for (surge, sway,
    heave, roll, pitch, yaw): the usual form of RAO tables of laterally symmetric hulls.
    """
    h = np.asarray(rao.heading)
    if h.size < 2 or h[-1] > np.pi + 1e-9:
        raise ValueError(f"mirror_headings: headings must lie in [0, pi] (>= 2 of them), got {h.tolist()}")
    keep = (h > 1e-9) & (h < np.pi - 1e-9)  # 0 and pi map onto themselves
    new_h = np.r_[h, (TWO_PI - h[keep])[::-1]]
    sign = _MIRROR_SIGN[:, None, None]
    flip = lambda T: np.concatenate([np.asarray(T), sign * np.asarray(T)[:, :, keep][:, :, ::-1]], 2)
    return RAOTable(jnp.asarray(rao.frequency), jnp.asarray(new_h), jnp.asarray(flip(rao.re)),
                    jnp.asarray(flip(rao.im)), rao.axes)


# -- files -------------------------------------------------------------------------------------
RAO_FILE_KEYS = ("frequency", "heading", "amplitude", "phase", "axes")
_CSV_COLUMNS = ("dof", "frequency", "heading", "amplitude", "phase")


def save_rao(path, rao: RAOTable, **extra):
    """Write ``rao`` as ``.npz`` or ``.csv`` (chosen by the suffix); see :func:`load_rao`."""
    path = os.fspath(path)
    f, h = np.asarray(rao.frequency), np.asarray(rao.heading)
    amp, ph = np.asarray(rao.amplitude), np.asarray(rao.phase)
    if path.endswith(".npz"):
        np.savez(path, frequency=f, heading=h, amplitude=amp, phase=ph, axes=np.array(rao.axes), **extra)
    elif path.endswith(".csv"):
        with open(path, "w", newline="") as fh:
            fh.write(f"# jaxvm RAO table; axes={rao.axes}; frequency rad/s, heading rad, phase rad\n")
            writer = csv.writer(fh)
            writer.writerow(_CSV_COLUMNS)
            for k in range(6):
                for a in range(f.size):
                    for b in range(h.size):
                        writer.writerow([DOF_NAMES[k]] + [repr(float(x)) for x in (f[a], h[b], amp[k, a, b],
                                                                                   ph[k, a, b])])
    else:
        raise ValueError(f"RAO file must end in .npz or .csv, got {path!r}")


def _read_text(path):
    try:
        with open(path, newline="") as fh:
            return fh.read()
    except UnicodeDecodeError as err:
        raise ValueError(f"RAO file {path}: not a text (UTF-8) CSV file ({err.reason} at byte {err.start})") from None
    except OSError as err:
        raise type(err)(err.errno, f"RAO file {path}: cannot be read ({err.strerror})") from None


def _load_csv(path):
    """(frequency, heading, amplitude, phase, axes) of a CSV table; errors name the file and line."""
    axes = "z_up"
    rows = []  # (line number, fields)
    for lineno, line in enumerate(_read_text(path).splitlines(), 1):
        if line.startswith("#"):
            for field in line[1:].split(";"):
                k, _, v = field.partition("=")
                if k.strip() == "axes":
                    axes = v.strip()
        elif line.strip():
            rows.append((lineno, next(csv.reader([line]))))
    header = ",".join(_CSV_COLUMNS)
    if not rows or tuple(c.strip() for c in rows[0][1]) != _CSV_COLUMNS:
        found = f"line {rows[0][0]} is {','.join(rows[0][1])!r}" if rows else "the file has no rows"
        raise ValueError(f"RAO file {path}: the first non-comment line must be the header {header}; {found}")
    entries = {}  # (dof, frequency, heading) -> (amplitude, phase, line)
    for lineno, r in rows[1:]:
        at = f"RAO file {path}, line {lineno}"
        if len(r) != len(_CSV_COLUMNS):
            raise ValueError(f"{at}: {len(r)} columns, expected {len(_CSV_COLUMNS)} ({header}): {','.join(r)!r}")
        name = r[0].strip()
        if name in DOF_NAMES:
            dof = DOF_NAMES.index(name)
        elif name in ("0", "1", "2", "3", "4", "5"):
            dof = int(name)
        else:
            raise ValueError(f"{at}: dof {name!r} is not one of {DOF_NAMES} or 0-5")
        values = []
        for column, text in zip(_CSV_COLUMNS[1:], r[1:], strict=True):
            try:
                x = float(text)
            except ValueError:
                raise ValueError(f"{at}: {column} {text.strip()!r} is not a number") from None
            if not np.isfinite(x):
                raise ValueError(f"{at}: {column} is {text.strip()!r}; every value must be a finite number")
            values.append(x)
        freq, head, amp, ph = values
        key = (dof, freq, head)
        if key in entries:
            raise ValueError(f"{at}: duplicate entry for ({DOF_NAMES[dof]}, frequency {freq}, heading {head}), "
                             f"first given on line {entries[key][2]}")
        entries[key] = (amp, ph, lineno)
    f = np.unique([k[1] for k in entries])
    h = np.unique([k[2] for k in entries])
    if len(entries) != 6 * f.size * h.size:
        missing = [(d, a, b) for d in range(6) for a in f for b in h if (d, a, b) not in entries]
        first = ", ".join(f"({DOF_NAMES[d]}, {a:g}, {b:g})" for d, a, b in missing[:3])
        raise ValueError(f"RAO file {path}: the table is not a complete (dof, frequency, heading) grid: "
                         f"{len(entries)} rows for 6 x {f.size} x {h.size} = {6 * f.size * h.size} entries; "
                         f"{len(missing)} missing, e.g. {first} (every dof needs a row for every frequency "
                         "and heading that appears in the file, with the same numbers)")
    amp = np.empty((6, f.size, h.size))
    ph = np.empty_like(amp)
    for (d, a, b), (A, P, _) in entries.items():
        i, j = np.searchsorted(f, a), np.searchsorted(h, b)
        amp[d, i, j], ph[d, i, j] = A, P
    return f, h, amp, ph, axes


def _load_npz(path):
    """(frequency, heading, amplitude, phase, axes) of an .npz table; errors name the file."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as err:
        raise type(err)(err.errno, f"RAO file {path}: cannot be read ({err.strerror})") from None
    if magic != b"PK\x03\x04":  # every .npz is a zip archive
        raise ValueError(f"RAO file {path}: not an .npz (zip) archive; it starts with {magic!r}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:  # zipfile and format errors all mean a corrupt archive
        raise ValueError(f"RAO file {path}: not a readable .npz archive ({type(err).__name__}: {err})") from None
    with data:
        missing = [k for k in RAO_FILE_KEYS[:4] if k not in data.files]
        if missing:
            raise ValueError(f"RAO file {path}: missing key(s) {missing}; an RAO .npz needs {RAO_FILE_KEYS[:4]} "
                             f"(+ optional 'axes'), found {sorted(data.files)}")
        try:
            f, h, amp, ph = (data[k] for k in RAO_FILE_KEYS[:4])
            axes = str(data["axes"]) if "axes" in data.files else "z_up"
        except Exception as err:  # a truncated or corrupt member
            raise ValueError(f"RAO file {path}: corrupt entry in the .npz archive ({type(err).__name__}: "
                             f"{err})") from None
    return f, h, amp, ph, axes


def load_rao(path) -> RAOTable:
    """Read a user RAO table (plain files, no jaxvm objects inside).

    ``.npz`` keys: ``frequency`` (nw,) rad/s; ``heading`` (nh,) rad in [0, 2 pi), increasing;
    ``amplitude`` (6, nw, nh) m/m or rad/m; ``phase`` (6, nw, nh) rad (response of DoF k to
    ``zeta = a cos(w t)`` is ``a amplitude cos(w t + phase)``); optional ``axes`` (``"z_up"``
    default, or ``"z_down"``). ``.csv``: header ``dof,frequency,heading,amplitude,phase``, one row
    per (dof, frequency, heading), dof a name (surge...yaw) or 0-5; a comment line
    ``# axes=z_down`` sets the axes. Every error names the file and the problem: ``ValueError``
    for a malformed or incomplete table (the CSV line, the column, the missing grid entries),
    NaN or inf, a corrupt archive or a binary file; ``FileNotFoundError`` (an ``OSError``) for a
    file that cannot be opened.
    """
    path = os.fspath(path)
    if path.endswith(".csv"):
        f, h, amp, ph, axes = _load_csv(path)
    elif path.endswith(".npz"):
        f, h, amp, ph, axes = _load_npz(path)
    else:
        raise ValueError(f"RAO file must end in .npz or .csv, got {path!r}")
    return _table(f, h, amp, ph, axes, f"RAO file {path}")


def supply_vessel_rao() -> RAOTable:
    """Motion RAOs of an 82.8 m offshore supply vessel at zero speed (ShipX via Fossen's MSS toolbox).

    36 frequencies (0.105-3.14 rad/s) x 36 headings (0-350 deg, 0 = following sea, pi = head sea,
    pi/2 = waves travelling towards starboard), Fossen's z-down axes; see ``jaxvm/data/README.md``.
    """
    with resources.as_file(resources.files("jaxvm") / "data" / "supply_vessel_rao.npz") as path:
        return load_rao(path)


def supply_vessel_particulars() -> dict:
    """Main particulars of the embedded supply vessel (Lpp, B, T, m, GM_T, ...; SI units)."""
    with resources.as_file(resources.files("jaxvm") / "data" / "supply_vessel_rao.npz") as path:
        with np.load(path) as data:
            return {k[5:]: float(data[k]) for k in data.files if k.startswith("main_")} | {
                k: np.asarray(data[k]) for k in ("CG", "CB") if k in data.files}


# -- ship motion -------------------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ShipMotion:
    """Six-DoF ship motion ``eta_k(t) = offset_k + sum_i amplitude_ki sin(frequency_ki t + phase_ki)``.

    ``eta = (surge, sway, heave, roll, pitch, yaw)`` (m, rad) in jaxvm's z-up frame.
    Fields: ``amplitude``, ``frequency`` (rad/s), ``phase`` (rad): (6, N); ``offset``: (6,).
    A batch of motions is the same pytree with leading axes (vmap over it).
    """

    amplitude: jax.Array
    frequency: jax.Array
    phase: jax.Array
    offset: jax.Array


def sinusoidal_motion(amplitude, frequency, phase=None, offset=None) -> ShipMotion:
    """``eta_k = offset_k + A_k sin(w_k t + phi_k)`` per DoF: eq. (3.28) is roll ``A sin(B t)``."""
    amplitude = jnp.asarray(amplitude, dtype=float)
    frequency = jnp.asarray(frequency, dtype=amplitude.dtype)
    phase = jnp.zeros(6, amplitude.dtype) if phase is None else jnp.asarray(phase, amplitude.dtype)
    offset = jnp.zeros(6, amplitude.dtype) if offset is None else jnp.asarray(offset, amplitude.dtype)
    for name, x in (("amplitude", amplitude), ("frequency", frequency), ("phase", phase), ("offset", offset)):
        if x.shape[-1:] != (6,):
            raise ValueError(f"sinusoidal_motion: {name} must have 6 entries (surge..yaw), got shape {x.shape}")
        if _is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
            raise ValueError(f"sinusoidal_motion: {name} contains NaN or inf")
    return ShipMotion(amplitude[..., None], frequency[..., None], phase[..., None], offset)


def motion_from_waves(rao: RAOTable, waves: WaveComponents) -> ShipMotion:
    """Pass each wave component through the RAOs: ``a |H| cos(w t + arg H + eps)`` (Fossen 2021, ch. 10)."""
    H = rao_interp(rao, waves.frequency, waves.direction)  # (6, N)
    if rao.axes == "z_down":
        H = H * _Z_DOWN_TO_UP[:, None]
    amplitude = waves.amplitude * jnp.abs(H)
    phase = jnp.angle(H) + waves.phase + 0.5 * jnp.pi  # cos(x) = sin(x + pi/2)
    frequency = jnp.broadcast_to(waves.frequency, amplitude.shape)
    return ShipMotion(amplitude, frequency, phase, jnp.zeros(6, amplitude.dtype))


def sea_state_motion(rao: RAOTable, Hs, Tp, heading, key, spectrum="jonswap", gamma=3.3,
                     n_components=128, spreading=None, n_directions=15, w_range=None) -> ShipMotion:
    """Irregular 6-DoF ship motion for a sea state (Hs m, Tp s, mean relative heading rad).

    ``spectrum``: ``"jonswap"`` (with ``gamma``) or ``"pm"``; ``spreading``: ``None`` or the cos-2s
    exponent s; ``w_range`` defaults to the RAO table's frequency range. Seeded by ``key``; jit with
    ``spectrum``, ``n_components``, ``n_directions`` static, vmap over (Hs, Tp, heading, key).
    """
    if w_range is None:
        w_range = (rao.frequency[0], rao.frequency[-1])
    waves = wave_components(Hs, Tp, key, heading, spectrum, gamma, n_components, spreading, n_directions, w_range)
    return motion_from_waves(rao, waves)


def motion_eta(motion: ShipMotion, t):
    """``eta(t)`` and its first two time derivatives (closed form), each (6,)."""
    arg = motion.frequency * t + motion.phase
    a, w = motion.amplitude, motion.frequency
    return (motion.offset + jnp.sum(a * jnp.sin(arg), -1), jnp.sum(a * w * jnp.cos(arg), -1),
            -jnp.sum(a * w**2 * jnp.sin(arg), -1))


def euler_rates_to_body(theta, theta_dot):
    """zyx Euler rates -> body angular velocity ``(R^T Rdot)^vee`` (Fossen's ``T(Theta)^-1``)."""
    sphi, cphi = jnp.sin(theta[0]), jnp.cos(theta[0])
    sth, cth = jnp.sin(theta[1]), jnp.cos(theta[1])
    dphi, dth, dpsi = theta_dot
    return jnp.stack([dphi - dpsi * sth, dth * cphi + dpsi * cth * sphi, -dth * sphi + dpsi * cth * cphi])


def _pose_twist(motion, t):
    eta, eta_dot, _ = motion_eta(motion, t)
    R = lie.euler_zyx_to_rot(eta[3:])
    V = jnp.concatenate([R.T @ eta_dot[:3], euler_rates_to_body(eta[3:], eta_dot[3:])])
    return V, (R, eta[:3])


def base_motion(motion: ShipMotion, t):
    """Ship pose and body twist at time ``t``: ``(R (3,3), p (3,), V (6,), Vdot (6,))``.

    ``R = Rz(yaw) Ry(pitch) Rx(roll)``, ``p = (surge, sway, heave)``: g_0b(t) in the inertial frame;
    ``V = (R^T pdot, (R^T Rdot)^vee)`` the body twist V_0b^b (linear first) and ``Vdot = dV/dt`` of
    its body-frame components (the quantities of eq. 4.4), exact through ``jax.jvp`` in t.
    Scalar ``t``: vmap over times and/or over a batch of motions.
    """
    t = jnp.asarray(t, motion.amplitude.dtype)
    V, Vdot, (R, p) = jax.jvp(lambda s: _pose_twist(motion, s), (t,), (jnp.ones_like(t),), has_aux=True)
    return R, p, V, Vdot


def sample_motion(motion: ShipMotion, times):
    """:func:`base_motion` at each of ``times`` (T,): (R (T,3,3), p (T,3), V (T,6), Vdot (T,6))."""
    return jax.vmap(base_motion, (None, 0))(motion, jnp.asarray(times, motion.amplitude.dtype))
