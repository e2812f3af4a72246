"""Recorded trajectories: the data the identification reads, their checks, files, noise and filters.

A :class:`Record` holds N samples at a fixed period: time ``t`` (N,), base pose ``R`` (N, 3, 3) and
``p`` (N, 3), joint angles ``q`` (N, n), velocities ``v`` (N, m + n) = [body twist V~_0b^b,
qdot] (eq. 2.4) and the commanded generalised forces ``tau`` (N, m + n), held constant from each
sample to the next (zero-order hold, as a controller sends them). Thruster commands enter as
generalised forces through :func:`jaxvm.hydro.actuation` (eq. 2.55): :func:`from_arrays` takes
either ``tau`` or ``thrust`` (N, k) with ``joint_torque`` (N, n).

Two simulators write records: :func:`simulate_mujoco` (MuJoCo C, ``mujoco.mj_step`` on the
:func:`jaxvm.to_mjcf` export: rigid-body data that jaxvm does not generate itself) and
:func:`simulate` (``jaxvm.rollout`` of a :class:`jaxvm.System`, e.g. with hydrodynamics).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import dynamics, hydro, lie, mjcf
from jaxvm.integrate import rollout
from jaxvm.model import Model, State
from jaxvm.system import System

FIELDS = ("t", "R", "p", "q", "v", "tau")


@dataclasses.dataclass(frozen=True)
class Record:
    """N samples of a trajectory (module docstring); numpy arrays, float64."""

    t: np.ndarray
    R: np.ndarray
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)

    def states(self) -> State:
        """The samples as one batched :class:`jaxvm.State` (leading axis N)."""
        return State(R=jnp.asarray(self.R), p=jnp.asarray(self.p), q=jnp.asarray(self.q), v=jnp.asarray(self.v))

    def slice(self, start: int, stop: int) -> Record:
        return Record(*(getattr(self, f)[start:stop] for f in FIELDS))


def from_arrays(model: Model, arrays, hydro_params: hydro.Hydro | None = None, where: str = "record") -> Record:
    """A checked :class:`Record` from a mapping of arrays (an ``np.load`` of a ``.npz``).

    Needs ``t, R, p, q, v`` and either ``tau`` or ``thrust`` + ``joint_torque`` (converted with
    ``hydro_params``' thrusters, :func:`jaxvm.hydro.actuation`). ``ValueError`` names the missing
    or misshapen array, the expected and the actual shape, non-finite values, a non-uniform time
    step, and rotations that are not rotations.
    """
    keys = set(arrays.keys())
    missing = [k for k in ("t", "R", "p", "q", "v") if k not in keys]
    if "tau" not in keys and not {"thrust", "joint_torque"} <= keys:
        missing.append("tau (or thrust and joint_torque)")
    if missing:
        raise ValueError(f"{where}: missing arrays {missing}; it has {sorted(keys)}")
    out = {k: np.asarray(arrays[k], float) for k in ("t", "R", "p", "q", "v")}
    N = out["t"].shape[0] if out["t"].ndim == 1 else -1
    if N < 3:
        raise ValueError(f"{where}: t must be a 1-D array of at least 3 sample times, got shape {out['t'].shape}")
    if "tau" in keys:
        out["tau"] = np.asarray(arrays["tau"], float)
    else:
        if hydro_params is None or hydro_params.thruster_matrix.shape[1] == 0:
            raise ValueError(f"{where}: has thrust and joint_torque but the model has no thrusters to map "
                             f"them to generalised forces; record tau instead")
        k = hydro_params.thruster_matrix.shape[1]
        for name, shape in (("thrust", (N, k)), ("joint_torque", (N, model.n))):
            if np.shape(arrays[name]) != shape:
                raise ValueError(f"{where}: {name} must have shape {shape}, got {np.shape(arrays[name])}")
        act = jax.vmap(lambda u, tq: hydro.actuation(model, hydro_params, u, tq))
        out["tau"] = np.asarray(act(jnp.asarray(arrays["thrust"], float), jnp.asarray(arrays["joint_torque"], float)))
    expected = {"t": (N,), "R": (N, 3, 3), "p": (N, 3), "q": (N, model.n), "v": (N, model.nv),
                "tau": (N, model.nv)}
    for name, shape in expected.items():
        if out[name].shape != shape:
            raise ValueError(f"{where}: {name} must have shape {shape} (N = {N} samples, n = {model.n} joints, "
                             f"m + n = {model.nv} velocities), got {out[name].shape}")
        if not np.all(np.isfinite(out[name])):
            raise ValueError(f"{where}: {name} contains NaN or inf")
    dts = np.diff(out["t"])
    if dts.min() <= 0 or np.ptp(dts) > 1e-6 * dts.mean():
        raise ValueError(f"{where}: t must be uniformly spaced and increasing, got steps from {dts.min()} "
                         f"to {dts.max()}")
    err = np.abs(np.swapaxes(out["R"], -1, -2) @ out["R"] - np.eye(3)).max()
    if err > 1e-6 or np.linalg.det(out["R"]).min() <= 0:
        raise ValueError(f"{where}: R must hold rotation matrices, got max |R^T R - I| = {err:.3g}")
    return Record(**out)


def save(path, record: Record) -> None:
    """Write a record as ``.npz`` (the arrays of :data:`FIELDS`)."""
    np.savez(path, **{f: getattr(record, f) for f in FIELDS})


def load(path, model: Model, hydro_params: hydro.Hydro | None = None) -> Record:
    """Read and check a ``.npz`` record (:func:`from_arrays`)."""
    with np.load(path) as data:
        return from_arrays(model, {k: data[k] for k in data.files}, hydro_params, where=f"record {path}")


def add_noise(record: Record, level: float, rng: np.random.Generator) -> Record:
    """Gaussian measurement noise: on p, q, v and tau, of standard deviation ``level`` times each
    channel's standard deviation over the record; on the attitude, ``R exp(xi^)`` with xi of
    standard deviation ``level`` rad."""
    if not (np.isfinite(level) and level >= 0):
        raise ValueError(f"add_noise: level must be a non-negative number, got {level}")

    def noisy(x):
        return x + level * np.std(x, 0) * rng.standard_normal(x.shape)

    xi = level * rng.standard_normal((len(record), 3))
    R = record.R @ np.asarray(jax.vmap(lie.so3_exp)(jnp.asarray(xi)))
    return Record(record.t, R, noisy(record.p), noisy(record.q), noisy(record.v), noisy(record.tau))


def smoothed(record: Record, window: int = 31, polyorder: int = 3):
    """(record with q, v, tau smoothed, vdot): Savitzky-Golay filtering of the velocities and
    their derivative, the same filter on q and tau (so that the regression sees consistently
    filtered signals); R and p are kept."""
    from scipy.signal import savgol_filter

    if window % 2 == 0 or window <= polyorder or window > len(record):
        raise ValueError(f"smoothed: window must be odd, above polyorder = {polyorder} and at most the record "
                         f"length {len(record)}, got {window}")

    def f(x, deriv=0):
        return savgol_filter(x, window, polyorder, deriv=deriv, delta=record.dt, axis=0, mode="interp")

    rec = Record(record.t, record.R, record.p, f(record.q), f(record.v), f(record.tau))
    return rec, f(record.v, 1)


# -- excitation and simulators ------------------------------------------------------------------
def multisine(rng: np.random.Generator, t, channels: int, f_min: float = 0.1, f_max: float = 1.5,
              components: int = 6):
    """(len(t), channels) sums of ``components`` sines of random frequency in [f_min, f_max] Hz
    (``f_max`` a number or one per channel) and random phase, each channel of unit RMS: a
    persistently exciting input."""
    f = rng.uniform(f_min, np.broadcast_to(np.asarray(f_max, float), (channels,)), (components, channels))
    ph = rng.uniform(0, 2 * np.pi, (components, channels))
    x = np.sin(2 * np.pi * f[None] * np.asarray(t)[:, None, None] + ph[None]).sum(1)
    return x / np.sqrt(np.mean(x ** 2, 0))


def _joint_gains(model: Model, bandwidth=0.5):
    """PD gains (kp, kd) of the joints for a critically damped loop of ``bandwidth`` Hz (a number
    or one per joint) on diag M(0)."""
    Mjj = np.diag(np.asarray(dynamics.mass_matrix(model, jnp.zeros(model.n, model.inertia.dtype))))[model.m:]
    w = 2 * np.pi * np.asarray(bandwidth, float)
    return Mjj * w * w, 2 * Mjj * w


def _per_coordinate(x, k: int, name: str) -> np.ndarray:
    """A number or a (k,) array as a (k,) array of finite non-negative floats."""
    a = np.asarray(x, float)
    if a.ndim == 0:
        a = np.full(k, float(a))
    if a.shape != (k,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be a non-negative number or {k} of them, got {x!r}")
    return a


def _with_base_wrench_actuators(xml: str) -> str:
    """The MJCF of :func:`jaxvm.to_mjcf` with a site at the base body's origin and six actuators
    that apply a wrench (force, moment) given in the base body frame (gear = unit wrench)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    base = root.find("worldbody/body")
    ET.SubElement(base, "site", name="sysid_base", pos="0 0 0")
    act = root.find("actuator")
    if act is None:
        act = ET.SubElement(root, "actuator")
    for i in range(6):
        ET.SubElement(act, "general", name=f"sysid_base_{i}", site="sysid_base",
                      gear=" ".join("1" if j == i else "0" for j in range(6)))
    return ET.tostring(root, encoding="unicode")


def simulate_mujoco(model: Model, seconds: float, sample_dt: float = 0.005, timestep: float = 0.001,
                    amplitude=3.0, seed: int = 0, f_max=1.5, joint_amplitude=None,
                    joint_bandwidth=0.5) -> Record:
    """A record of the rigid system simulated by MuJoCo C (``mujoco.mj_step``, RK4, ``timestep``)
    on ``jaxvm.to_mjcf(model)`` (SE3 or fixed base), sampled every ``sample_dt``.

    The commanded forces are a multisine (:func:`multisine`, frequencies in [0.1, ``f_max``] Hz)
    scaled per coordinate by diag M(0) (accelerations of order ``amplitude``; ``joint_amplitude``,
    default ``amplitude``, on the joints), plus the weight of the whole system held by the base
    (as buoyancy would) and a PD loop of ``joint_bandwidth`` Hz (critically damped on diag M(0))
    that keeps the joints near zero; they are held constant over each sample period.
    ``amplitude`` and ``f_max`` are a number or one per coordinate (m + n,), ``joint_amplitude``
    and ``joint_bandwidth`` a number or one per joint (n,): an experiment can move one joint
    faster than the others. ``tau`` is recorded in jaxvm's coordinates: the base wrench in the
    body frame (eq. 2.4), applied by six site actuators on the base body so that MuJoCo holds it
    constant in the body frame over each step, as the record says (the ``qfrc_applied`` of a
    free joint holds its force constant in the world frame, which differs from the recorded
    body-frame force by about ``|omega| dt`` over a step); the joint torques through
    ``qfrc_applied``.
    """
    import mujoco

    if model.base not in ("SE3", "fixed"):
        raise ValueError(f"simulate_mujoco: the base must be 'SE3' or 'fixed', got {model.base!r}")
    sub = round(sample_dt / timestep)
    if sub < 1 or abs(sub * timestep - sample_dt) > 1e-9:
        raise ValueError(f"simulate_mujoco: sample_dt must be a multiple of timestep = {timestep}, got {sample_dt}")
    xml = mjcf.to_mjcf(model, geoms=False)
    if model.base == "SE3":
        xml = _with_base_wrench_actuators(xml)
    mj = mujoco.MjModel.from_xml_string(xml)
    mj.opt.timestep = timestep
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(seed)
    N = int(round(seconds / sample_dt)) + 1
    t = np.arange(N) * sample_dt
    M0 = np.diag(np.asarray(dynamics.mass_matrix(model, jnp.zeros(model.n, model.inertia.dtype))))
    gain = _per_coordinate(amplitude, model.nv, "amplitude")
    if joint_amplitude is not None:
        gain[model.m:] = _per_coordinate(joint_amplitude, model.n, "joint_amplitude")
    f_max = _per_coordinate(f_max, model.nv, "f_max")
    if np.any(f_max <= 0.1):
        raise ValueError(f"simulate_mujoco: f_max must exceed the lowest frequency 0.1 Hz, got {f_max}")
    ff = gain * M0 * multisine(rng, t, model.nv, f_max=f_max)
    kp, kd = _joint_gains(model, _per_coordinate(joint_bandwidth, model.n, "joint_bandwidth"))
    weight = -float(np.sum(np.asarray(model.body_mass))) * np.asarray(model.gravity, float)
    out = {k: [] for k in FIELDS[1:]}
    floating = model.base == "SE3"
    R = np.eye(3)
    for k in range(N):
        qpos, qvel = data.qpos, data.qvel
        if floating:  # MuJoCo's free joint: world linear velocity, body angular (jaxvm.mjcf.to_mujoco_state)
            mujoco.mju_quat2Mat(R.reshape(-1), qpos[3:7] / np.linalg.norm(qpos[3:7]))
            p, q, v = qpos[:3].copy(), qpos[7:].copy(), np.concatenate([R.T @ qvel[:3], qvel[3:]])
        else:
            p, q, v = np.zeros(3), qpos.copy(), qvel.copy()
        tau = ff[k].copy()
        tau[model.m:] -= kp * q + kd * v[model.m:]
        qfrc = tau.copy()
        if floating:
            tau[:3] += R.T @ weight
            tau[:3] -= M0[:3] * 1.0 * v[:3]  # a little damping keeps the base speed bounded
            tau[3:6] -= M0[3:6] * 2.0 * v[3:6]
            data.ctrl[-6:] = tau[:6]  # the body-frame base wrench, through the site actuators
            qfrc[:6] = 0.0
        for name, x in zip(FIELDS[1:], (R.copy(), p, q, v, tau), strict=True):
            out[name].append(x)
        data.qfrc_applied[:] = qfrc
        for _ in range(sub):
            mujoco.mj_step(mj, data)
    return Record(t, *(np.asarray(out[f]) for f in FIELDS[1:]))


def thruster_excitation(model: Model, hydro_params: hydro.Hydro, seconds: float, sample_dt: float,
                        amplitude: float = 0.3, seed: int = 0, f_max: float = 0.5):
    """(t, inputs, command) for :func:`simulate`: a multisine body wrench of ``amplitude`` times
    the largest wrench the thrusters reach along each axis (0.6, 0.6, 0.5 of it
    for the moments), mapped to thruster commands by the
    pseudo-inverse of B and saturated (eq. 2.44), with a PD loop that keeps the vehicle upright
    (torque ``k e_z x R^T e_z``) and the joints near zero, and a multisine on the joints of
    order diag M(0) rad/s^2. ``command(state, inputs_k)`` gives the generalised forces."""
    rng = np.random.default_rng(seed)
    N = int(round(seconds / sample_dt)) + 1
    t = np.arange(N) * sample_dt
    B = np.asarray(hydro_params.thruster_matrix, float)
    lim = np.minimum(-np.asarray(hydro_params.thruster_lower), np.asarray(hydro_params.thruster_upper))
    reach = np.abs(B) @ lim
    M0 = np.diag(np.asarray(dynamics.mass_matrix(model, jnp.zeros(model.n, model.inertia.dtype))))
    wrench = amplitude * reach * np.array([1.0, 1.0, 1.0, 0.6, 0.6, 0.5]) * multisine(rng, t, 6, f_max=f_max)
    joints = 3.0 * M0[model.m:] * multisine(rng, t, model.n, f_max=f_max)
    kp, kd = (jnp.asarray(x) for x in _joint_gains(model))
    k_up = 0.5 * reach[3:5].min()
    Bpinv = jnp.asarray(np.linalg.pinv(B))
    H = jnp.asarray(model.H)
    ez = jnp.array([0.0, 0.0, 1.0])

    def command(s, x):
        w_ff, tq = x
        V = H @ s.v[:model.m]
        up = jnp.cross(ez, s.R.T @ ez)
        w = w_ff + jnp.concatenate([jnp.zeros(3), k_up * (up - V[3:] * jnp.array([1.0, 1.0, 0.0]))])
        return hydro.actuation(model, hydro_params, Bpinv @ w, tq - kp * s.q - kd * s.v[model.m:])

    return t, (jnp.asarray(wrench), jnp.asarray(joints)), command


def simulate(system: System, state: State, t, inputs, command=None, substeps: int = 2) -> Record:
    """A record of ``jaxvm.rollout`` of ``system`` from ``state`` at the sample times ``t``.

    ``inputs``: a pytree of arrays with a leading axis N (one entry per sample); the generalised
    forces of sample k are ``command(state_k, inputs_k)`` (a controller that sees the sampled
    state, e.g. :func:`thruster_excitation`'s), or ``inputs`` themselves (N, m + n) without a
    command. They are held over the sample period, recorded, and the integrator takes
    ``substeps`` steps per period.
    """
    t = np.asarray(t, float)
    dt = float(t[1] - t[0]) / substeps
    nv = system.model.nv

    def body(s, x):
        g = x if command is None else command(s, x)
        s2, _ = rollout(system, s, jnp.broadcast_to(g, (substeps, nv)), dt)
        return s2, (s, g)

    _, (states, taus) = jax.jit(lambda s0, xs: jax.lax.scan(body, s0, xs))(state, inputs)
    return Record(t, *(np.asarray(x) for x in (states.R, states.p, states.q, states.v)), np.asarray(taus))
