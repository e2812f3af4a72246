"""jaxvm.hydro against closed forms, the textbook (Fossen) form, conservation laws, Galilean
invariance, MuJoCo C's ``qfrc_fluid`` / ``mj_step`` and MJX's inertia-box fluid model.

Measured numbers are printed (``pytest -s``); each test states its reference.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import jaxvm
from jaxvm import hydro, integrate, mjcf, properties
from jaxvm.presets import marine
from tests.helpers import random_model, random_rotation, random_state
from tests.test_mujoco import JIT_OPTIONS, report

F64 = jnp.float64


def _jit(f, **static):
    return jax.jit(f, compiler_options=JIT_OPTIONS, **static)


@functools.partial(_jit, static_argnames=("steps", "integrator"))
def _rollout(model, h, state, dt, steps, current=None, integrator="rkmk4"):
    taus = jnp.zeros((steps, model.nv), state.v.dtype)
    return jaxvm.rollout(jaxvm.System.make(model, hydro=h, current=current, integrator=integrator), state, taus, dt)


def _no_drag(h):
    return dataclasses.replace(h, drag_linear=jnp.zeros_like(h.drag_linear),
                               drag_quadratic=jnp.zeros_like(h.drag_quadratic))


def _psd(rng, scale):
    X = rng.normal(size=(6, 6))
    return scale * (X @ X.T / 6 + 0.1 * np.eye(6))


# -- 1. rest, equilibrium attitude, natural frequencies (REMUS 100) ---------------------------------
REMUS_STEPS = 1500  # one compiled rollout for the REMUS tests (the step size is traced)


def test_neutral_vehicle_at_rest_stays_at_rest():
    """REMUS 100 (W = B, CB above CG) upright at rest: zero acceleration, stays put for 30 s."""
    model, h = marine.remus100(F64)
    s0 = jaxvm.State.make(model, p=[1.0, 2.0, -3.0], dtype=F64)
    vdot = hydro.forward_dynamics(model, h, s0, jnp.zeros(6))
    final, _ = _rollout(model, h, s0, 0.02, steps=REMUS_STEPS)
    drift = max(float(jnp.abs(final.p - s0.p).max()), float(jnp.abs(final.R - s0.R).max()))
    report("rest", vdot=float(jnp.abs(vdot).max()), drift=drift, v=float(jnp.abs(final.v).max()))
    assert float(jnp.abs(vdot).max()) < 1e-13 and drift < 1e-13


def _remus_with_cg(r_g_flu, base="SE3", translation_time=None):
    """REMUS 100 parameters with another CG (FLU), still neutrally buoyant; optionally a shorter
    time constant of the linear translational damping."""
    p = marine.remus100_parameters()
    D_lin = p["D_lin"].copy()
    if translation_time:
        D_lin[:3] = np.diag(p["MA"])[:3] / translation_time + p["m"] / translation_time
    body = jaxvm.BaseBody("remus100", p["m"], np.diag([p["Ix"], p["Iy"], p["Iz"]]), com=r_g_flu)
    model = jaxvm.build_model(base, [], base_body=body, dtype=F64)
    bh = hydro.BodyHydro(added_mass=np.diag(np.diag(p["MA"])), volume=p["volume"], cob=(0, 0, 0),
                         drag_linear=D_lin, drag_quadratic=p["D_quad"])
    th = hydro.Thrusters(np.eye(6)[:, :1], [-p["thrust"]], [p["thrust"]])
    return model, hydro.build(model, {"remus100": bh}, density=p["rho"], thrusters=th, dtype=F64)


def test_released_vehicle_settles_to_predicted_attitude():
    """CG 1 cm forward of and 2 cm below the CB: released tilted and spinning, the vehicle
    settles with the CB straight above the CG, nose down by atan(1/2) = 26.57 deg. (Translation
    damped with a 2 s time constant instead of 20 s, so that the Munk moment of a slowly decaying
    drift does not bias the final attitude.)"""
    r_g = np.array([0.01, 0.0, -0.02])
    model, h = _remus_with_cg(r_g, translation_time=2.0)
    s0 = jaxvm.State.make(model, R=jaxvm.lie.so3_exp(jnp.array([0.4, -0.3, 0.2])),
                          v=[0.1, 0.0, 0.05, 0.5, -0.2, 0.1], dtype=F64)
    final, _ = _rollout(model, h, s0, 0.02, steps=REMUS_STEPS)  # 30 s
    up_body = np.asarray(final.R).T @ np.array([0.0, 0.0, 1.0])
    want = -r_g / np.linalg.norm(r_g)  # CB (origin) minus CG, normalised
    pitch = np.degrees(np.arcsin(-np.asarray(final.R)[2, 0]))
    err = float(np.linalg.norm(up_body - want))
    report("settle", attitude=err, pitch_deg=pitch, w=float(jnp.abs(final.v[3:]).max()))
    assert err < 1e-6 and abs(pitch - np.degrees(np.arctan(0.5))) < 1e-4
    assert float(jnp.abs(final.v[3:]).max()) < 1e-6


def _frequency(model, h, axis, dt):
    """Small-oscillation frequency about ``axis`` (0 roll, 1 pitch), damping off, from the
    upward zero crossings of the tilt (linear interpolation)."""
    w0 = np.zeros(3)
    w0[axis] = 0.01
    s0 = jaxvm.State.make(model, R=jaxvm.lie.so3_exp(jnp.asarray(w0)), dtype=F64)
    _, traj = _rollout(model, _no_drag(h), s0, dt, steps=REMUS_STEPS)
    tilt = np.asarray(traj.R[:, 2, 1] if axis == 0 else -traj.R[:, 2, 0])  # sin(roll), sin(pitch)
    t = dt * np.arange(1, len(tilt) + 1)
    i = np.nonzero((tilt[:-1] < 0) & (tilt[1:] >= 0))[0]
    crossings = t[i] + dt * (-tilt[i]) / (tilt[i + 1] - tilt[i])
    return 2 * np.pi / np.mean(np.diff(crossings))


@pytest.mark.parametrize("base", ["SO3", "SE3"])
def test_remus_roll_pitch_natural_frequencies(base):
    """omega = sqrt(W z_BG / (I + A)) with REMUS 100 values.

    Pinned at the CO (SO3 base) the inertia is Fossen's ``M[3,3]``/``M[4,4]`` of M_RB + M_A at the
    CO (his ``w_roll``, ``w_pitch`` formulas). Free (SE3), sway/surge move too: the inertia is the
    Schur complement ``M44 - M42^2 / M22`` (``M55 - M51^2 / M11``)."""
    p = marine.remus100_parameters()
    model, h = _remus_with_cg(np.array([0.0, 0.0, -p["r_bg"][2]]), base)
    M = np.asarray(p["MA"] + np.asarray(jaxvm.spatial_inertia(p["m"], p["r_bg"], np.diag([p["Ix"], p["Iy"], p["Iz"]]))))
    Wz = p["m"] * 9.81 * p["r_bg"][2]
    if base == "SO3":
        inertia = {0: M[3, 3], 1: M[4, 4]}
    else:
        inertia = {0: M[3, 3] - M[3, 1] ** 2 / M[1, 1], 1: M[4, 4] - M[4, 0] ** 2 / M[0, 0]}
    for axis, dt in ((0, 0.002), (1, 0.01)):
        want = np.sqrt(Wz / inertia[axis])
        got = _frequency(model, h, axis, dt)
        report(f"{base} {'roll' if axis == 0 else 'pitch'}", omega=got, predicted=want,
               rel=abs(got / want - 1), fossen=p["w_roll" if axis == 0 else "w_pitch"])
        assert abs(got / want - 1) < 1e-3
    if base == "SO3":
        assert abs(p["w_roll"] / np.sqrt(Wz / inertia[0]) - 1) < 1e-12


# -- 2. surge deceleration --------------------------------------------------------------------------
def test_surge_deceleration_matches_closed_form():
    """BlueROV2 Heavy, gravity off, u0 = 1.5 m/s: (m + X_udot) du/dt = -X_u u - X_uu |u| u has
    u(t) = d1 u0 / ((d1 + d2 u0) exp(d1 t / m') - d2 u0)."""
    model, h = marine.bluerov2_heavy(F64)
    model = dataclasses.replace(model, gravity=jnp.zeros(3, F64))
    s0 = jaxvm.State.make(model, v=[1.5, 0, 0, 0, 0, 0], dtype=F64)
    dt, steps = 0.0025, 2000
    _, traj = _rollout(model, h, s0, dt, steps=steps)
    m, d1, d2, u0 = 13.5 + 6.36, 13.7, 141.0, 1.5
    t = dt * np.arange(1, steps + 1)
    u = d1 * u0 / ((d1 + d2 * u0) * np.exp(d1 * t / m) - d2 * u0)
    x = m / d2 * np.log((d1 + d2 * u0 - d2 * u0 * np.exp(-d1 * t / m)) / d1)  # integral of u
    err_u = float(np.abs(np.asarray(traj.v[:, 0]) - u).max())
    err_x = float(np.abs(np.asarray(traj.p[:, 0]) - x).max())
    report("surge", u=err_u, x=err_x, u_end=float(traj.v[-1, 0]))
    assert err_u < 1e-8 and err_x < 1e-8
    assert float(jnp.abs(traj.v[:, 1:]).max()) < 1e-14


# -- 3. added mass in M vs the textbook form --------------------------------------------------------
def _S(a):
    return jnp.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _m2c(M, nu):
    """Fossen's C(nu) from a 6x6 M (Handbook 2021, eq. 3.46; ``gnc.m2c``)."""
    M = 0.5 * (M + M.T)
    a = M[:3, :3] @ nu[:3] + M[:3, 3:] @ nu[3:]
    b = M[3:, :3] @ nu[:3] + M[3:, 3:] @ nu[3:]
    Z = jnp.zeros((3, 3))
    return jnp.block([[Z, -_S(a)], [-_S(a), -_S(b)]])


def _textbook_vdot(MRB, MA, Dl, Dq, m, r_g, V, r_b, rho, grav, current, current_rate):
    """Solve M_RB nudot + C_RB(nu) nu + M_A nudot_r + C_A(nu_r) nu_r + D(nu_r) nu_r + g(R) = 0 for
    nudot, with nudot_r = nudot - d/dt(R^T v_c) = nudot + S(w) R^T v_c - R^T vdot_c."""

    def vdot(model, state, tau, f_ext):
        R, nu = state.R, state.v
        uc = R.T @ current
        nu_r = nu - jnp.concatenate([uc, jnp.zeros(3)])
        dnu_c = jnp.concatenate([-_S(nu[3:]) @ uc + R.T @ current_rate, jnp.zeros(3)])
        fg = m * R.T @ grav
        fb = -rho * V * R.T @ grav
        g = -jnp.concatenate([fg + fb, _S(r_g) @ fg + _S(r_b) @ fb])
        rhs = (tau - _m2c(MRB, nu) @ nu - _m2c(MA, nu_r) @ nu_r - Dl @ nu_r - Dq @ (jnp.abs(nu_r) * nu_r)
               - g + MA @ dnu_c)
        return jnp.linalg.solve(MRB + MA, rhs)

    return vdot


def _rkmk4_rollout(model, dyn, state, taus, dt):
    """The trajectory of jaxvm.step's RKMK4 (:func:`jaxvm.integrate.rkmk4`) on the accelerations
    ``dyn(model, state, tau, f_ext)`` of another model."""
    def step(s, tau):
        def field(R, p, q, v, t):
            vdot = dyn(model, jaxvm.State(R=R, p=p, q=q, v=v), tau, None)
            return jaxvm.base_twist(model, v), v[model.m:], vdot, None

        R, p, q, v, _ = integrate.rkmk4(field, s.R, s.p, (jnp.zeros(6, s.v.dtype), s.q, s.v, None), dt)
        s2 = jaxvm.State(R=R, p=p, q=q, v=v)
        return s2, s2

    return jax.lax.scan(step, state, taus)[1]


def test_added_mass_in_M_matches_textbook_form():
    """A vehicle with CG offset, full 6x6 M_A, D_l and D_q, buoyancy at an offset CB, in a
    time-varying current: the accelerations of the augmented-inertia implementation equal the
    textbook form (solved independently here) to round-off, and so do 2 s trajectories run with
    the same integrator on each."""
    rng = np.random.default_rng(3)
    m, r_g, r_b, V, rho = 20.0, np.array([0.02, -0.01, -0.05]), np.array([0.01, 0.02, 0.03]), 0.021, 1025.0
    Jc = np.array([[1.2, 0.1, -0.05], [0.1, 1.5, 0.02], [-0.05, 0.02, 2.0]])
    MA, Dl, Dq = _psd(rng, 5.0), _psd(rng, 3.0), np.diag(rng.uniform(1, 10, 6))
    model = jaxvm.build_model("SE3", [], base_body=jaxvm.BaseBody("auv", m, Jc, com=r_g), dtype=F64)
    h = hydro.build(model, {"auv": hydro.BodyHydro(MA, V, r_b, Dl, Dq)}, density=rho, dtype=F64)
    MRB = jnp.asarray(jaxvm.spatial_inertia(m, r_g, Jc))
    cur, cur_rate = jnp.array([0.4, -0.3, 0.1]), jnp.array([0.05, 0.02, -0.01])
    book = _textbook_vdot(MRB, jnp.asarray(MA), jnp.asarray(Dl), jnp.asarray(Dq), m, jnp.asarray(r_g), V,
                          jnp.asarray(r_b), rho, model.gravity, cur, cur_rate)
    both = _jit(lambda s, tau: (hydro.forward_dynamics(model, h, s, tau, cur, cur_rate), book(model, s, tau, None)))
    errs = []
    for _ in range(5):
        s = jaxvm.State.make(model, R=random_rotation(rng), p=rng.normal(size=3), v=rng.normal(size=6), dtype=F64)
        ours, ref = both(s, jnp.asarray(rng.normal(size=6) * 10))
        errs.append(float(jnp.abs(ours - ref).max() / jnp.abs(ref).max()))
    # trajectories: constant current (its rate zero), the same RKMK4 on both accelerations
    book0 = _textbook_vdot(MRB, jnp.asarray(MA), jnp.asarray(Dl), jnp.asarray(Dq), m, jnp.asarray(r_g), V,
                           jnp.asarray(r_b), rho, model.gravity, cur, jnp.zeros(3))
    taus = jnp.asarray(rng.normal(size=(200, 6)))
    s0 = jaxvm.State.make(model, R=random_rotation(rng), v=rng.normal(size=6), dtype=F64)
    ours = _jit(lambda s: jaxvm.rollout(jaxvm.System.make(model, hydro=h, current=cur), s, taus, 0.01)[1])(s0)
    ref = _jit(lambda s: _rkmk4_rollout(model, book0, s, taus, 0.01))(s0)
    traj_err = max(float(jnp.abs(getattr(ours, k) - getattr(ref, k)).max()) for k in ("R", "p", "v"))
    report("textbook", accel_rel=max(errs), trajectory=traj_err, moved=float(jnp.abs(ours.p[-1]).max()))
    assert max(errs) < 1e-12 and traj_err < 1e-10


def test_time_varying_current_rollout():
    """A scan with one current (and rate) per step (the system's current replaced in each step)
    equals stepping with each in turn."""
    model, h = marine.remus100(F64)
    T = 5
    cur = jnp.linspace(0.0, 1.0, T)[:, None] * jnp.array([1.0, 0.5, 0.0])
    rate = jnp.broadcast_to(jnp.array([0.2, 0.1, 0.0]), (T, 3))
    s0 = jaxvm.State.make(model, R=jaxvm.lie.so3_exp(jnp.array([0.1, 0.2, 0.3])), v=jnp.ones(6) * 0.1, dtype=F64)
    taus = jnp.ones((T, 6))
    system = jaxvm.System.make(model, hydro=h, current=jnp.zeros(3), current_rate=jnp.zeros(3))

    def step(s, tau, c, r):
        return jaxvm.step(dataclasses.replace(system, current=c, current_rate=r), s, tau, 0.05)

    run = _jit(lambda s, c, r: jax.lax.scan(lambda s, x: (step(s, *x), None), s, (taus, c, r))[0])
    one = _jit(step)
    final = run(s0, cur, rate)
    s = s0
    for k in range(T):
        s = one(s, taus[k], cur[k], rate[k])
    const = run(s0, jnp.broadcast_to(cur[0], (T, 3)), rate)
    np.testing.assert_allclose(final.v, s.v, rtol=0, atol=1e-13)
    assert float(jnp.abs(final.v - const.v).max()) > 1e-3


# -- 4. energy ----------------------------------------------------------------------------------
UVMS_STEPS = 800  # one compiled rollout for the BlueROV2 + arm tests (2 s at 2.5 ms)


def test_energy_with_added_mass_is_conserved():
    """BlueROV2 Heavy + 4-DoF arm (added mass on every link), damping off: with gravity and
    buoyancy off the kinetic energy 1/2 v^T (M_RB + M_A) v is conserved; with them on, kinetic +
    potential (weight and buoyancy). 2 s of RKMK4 at dt = 2.5 ms."""
    model, h = marine.bluerov2_alpha5(F64)
    h = _no_drag(h)
    rng = np.random.default_rng(4)
    s0 = jaxvm.State.make(model, R=random_rotation(rng), q=rng.normal(size=model.n) * 0.5,
                          v=rng.normal(size=model.nv) * 0.3, dtype=F64)
    T_rb = float(jaxvm.kinetic_energy(model, s0))
    T0 = float(jaxvm.kinetic_energy(hydro.augmented_model(model, h), s0))
    assert T0 > 1.2 * T_rb  # the added mass is in M
    energy = _jit(lambda mod, s: (jaxvm.kinetic_energy(hydro.augmented_model(mod, h), s)
                                  + hydro.potential_energy(mod, h, s)))
    for g in (0.0, marine.BLUEROV2_G):
        mod = dataclasses.replace(model, gravity=jnp.array([0.0, 0.0, -g]))
        final, _ = _rollout(mod, h, s0, 0.0025, steps=UVMS_STEPS, current=jnp.zeros(3))
        drift = float(abs(energy(mod, final) - energy(mod, s0)) / T0)
        report(f"energy g={g}", rel_drift=drift, moved=float(jnp.abs(final.q - s0.q).max()))
        # g = 0: 3e-13; with weight and buoyancy the swinging arm gives 6.8e-7 at 2.5 ms and 8.3e-6
        # at 5 ms (a 12x fall per halving: RKMK4's discretisation, not a modelling leak)
        assert drift < (1e-10 if g == 0 else 2e-6)
        assert float(jnp.abs(final.q - s0.q).max()) > 0.1


def test_potential_energy_gradient_is_restoring_force():
    """Restoring generalised forces = -dU/dQ: along a base rotation exp(t w^) and a joint motion,
    d/dt U = -(n . v) (finite difference of the potential vs the wrenches)."""
    model, h = marine.rexrov_arm6(F64)
    rng = np.random.default_rng(5)
    s = jaxvm.State.make(model, R=random_rotation(rng), q=rng.normal(size=model.n), v=rng.normal(size=model.nv),
                         dtype=F64)
    n = hydro.generalized_forces(model, s, hydro.restoring_wrenches(model, h, s))
    eps = 1e-6

    def moved(t):
        R, p = jaxvm.lie.compose(s.R, s.p, *jaxvm.lie.se3_exp(t * s.v[:6]))
        return dataclasses.replace(s, R=R, p=p, q=s.q + t * s.v[6:])

    dU = (hydro.potential_energy(model, h, moved(eps)) - hydro.potential_energy(model, h, moved(-eps))) / (2 * eps)
    report("potential", err=float(abs(dU + n @ s.v)), power=float(n @ s.v))
    assert abs(float(dU + n @ s.v)) < 1e-6 * max(1.0, abs(float(n @ s.v)))


def test_skew_symmetry_with_added_mass():
    """Mdot - 2C skew with M = M_RB + M_A (form="skew"), v^T (Mdot - 2C) v = 0 for both forms, and
    C v equals the zero-current bias of the dynamics."""
    model, h = marine.rexrov_arm6(F64)
    aug = hydro.augmented_model(model, h)
    rng = np.random.default_rng(6)
    s = jaxvm.State.make(model, R=random_rotation(rng), q=rng.normal(size=model.n), v=rng.normal(size=model.nv),
                         dtype=F64)
    C = jaxvm.coriolis_matrix(aug, s.q, s.v, "skew")
    Cl = jaxvm.coriolis_matrix(aug, s.q, s.v, "lagrange")
    skew = float(properties.skew_residual(aug, s.q, s.v, "skew"))
    power = float(properties.power_residual(aug, s.q, s.v, "lagrange"))
    bias = jaxvm.bias_forces(aug, s)
    scale = float(jnp.abs(C @ s.v).max())
    report("skew", skew=skew, power=power, Cv=float(jnp.abs(C @ s.v - bias).max()), scale=scale)
    assert skew < 1e-9 * scale and abs(power) < 1e-9 * scale
    assert float(jnp.abs(C @ s.v - bias).max()) < 1e-10 * scale
    assert float(jnp.abs(Cl @ s.v - bias).max()) < 1e-10 * scale
    # the added mass changes C: C_A is there
    C_rb = jaxvm.coriolis_matrix(model, s.q, s.v, "skew")
    assert float(jnp.abs(C - C_rb).max()) > 1e-2 * float(jnp.abs(C).max())


# -- current: Galilean invariance of the whole UVMS ---------------------------------------------------
def test_uvms_in_uniform_current_is_galilean():
    """A UVMS in a uniform current v_c moves like the same system in still water carried along by
    the current: p_c(t) = p(t) + v_c t, same attitude and joints, base twist + (R^T v_c, 0). All
    terms on (damping on the arm links and the vehicle, buoyancy, added mass with its current
    terms); this checks the added-mass current correction and d/dt(R^T v_c) on every body."""
    model, h = marine.bluerov2_alpha5(F64)
    rng = np.random.default_rng(7)
    vc = jnp.array([0.5, -0.3, 0.2])
    s0 = jaxvm.State.make(model, R=random_rotation(rng), q=rng.normal(size=model.n) * 0.5,
                          v=rng.normal(size=model.nv) * 0.5, dtype=F64)
    lift = lambda s: dataclasses.replace(s, v=s.v.at[:3].add(s.R.T @ vc))  # noqa: E731
    dt, steps = 0.0025, UVMS_STEPS
    still, _ = _rollout(model, h, s0, dt, steps=steps, current=jnp.zeros(3))
    moving, _ = _rollout(model, h, lift(s0), dt, steps=steps, current=vc)
    want = dataclasses.replace(lift(still), p=still.p + vc * dt * steps)
    err = {k: float(jnp.abs(getattr(moving, k) - getattr(want, k)).max()) for k in ("R", "p", "q", "v")}
    naive, _ = _rollout(model, h, lift(s0), dt, steps=steps, current=jnp.zeros(3))
    report("galilean", **err, without_current=float(jnp.abs(naive.v - want.v).max()))
    assert max(err.values()) < 1e-9
    assert float(jnp.abs(naive.v - want.v).max()) > 1e-2  # the current matters


# -- 5. MuJoCo's inertia-box fluid model -------------------------------------------------------------
RHO, MU, WIND = 1000.0, 0.3, np.array([0.4, -0.3, 0.2])


def _mujoco_fluid(model):
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model, geoms=False))
    mj.opt.density, mj.opt.viscosity = RHO, MU
    mj.opt.wind[:] = WIND
    return mj


def test_inertia_box_matches_mujoco_qfrc_fluid():
    """``d.qfrc_fluid`` of MuJoCo C (density, viscosity, wind; gravity on: MuJoCo's inertia box has
    no buoyancy term) equals T^T sum_i P_i^T w_i of our box wrenches, at random states."""
    rng = np.random.default_rng(8)
    model = random_model(rng)
    mj = _mujoco_fluid(model)
    h = hydro.build(model, density=RHO, viscosity=MU, inertia_box_model=True, dtype=F64)
    fluid = jax.jit(lambda s: hydro.generalized_forces(model, s, hydro.hydro_wrenches(model, h, s, WIND)
                                                       - hydro.restoring_wrenches(model, h, s)))
    d = mujoco.MjData(mj)
    errs, scale = [], []
    for _ in range(4):
        s = random_state(rng, model, speed=1.5)
        d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(model, s)
        mujoco.mj_forward(mj, d)
        ours = mjcf.velocity_transform(model, s).T @ np.asarray(fluid(s))
        errs.append(np.abs(ours - d.qfrc_fluid).max())
        scale.append(np.abs(d.qfrc_fluid).max())
    report("qfrc_fluid", err=max(errs), scale=max(scale))
    assert max(errs) < 1e-10 * max(1.0, max(scale))
    assert min(scale) > 1.0


def test_inertia_box_rollout_matches_mj_step():
    """0.5 s with fluid forces on: jaxvm RK4 (RKMK4) vs mj_step with mjINT_RK4 at dt = 0.5 ms.

    The two RK4s differ in their attitude update only: at dt = 1 ms the states differ by 3e-8,
    at 0.5 ms by 1.4e-9 (the distance falls ~23x per halving: discretisation, not the model)."""
    rng = np.random.default_rng(9)
    model = random_model(rng, parents=(None, 0, 1), prismatic=(1,))
    mj = _mujoco_fluid(model)
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = 5e-4
    h = hydro.build(model, density=RHO, viscosity=MU, inertia_box_model=True, dtype=F64)
    s0 = random_state(rng, model, speed=1.0)
    final, _ = _rollout(model, h, s0, 5e-4, steps=1000, current=jnp.asarray(WIND))
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(model, s0)
    for _ in range(1000):
        mujoco.mj_step(mj, d)
    ref = mjcf.from_mujoco_state(model, d.qpos, d.qvel, dtype=F64)
    err = {k: float(jnp.abs(getattr(final, k) - getattr(ref, k)).max()) for k in ("R", "p", "q", "v")}
    dry, _ = _rollout(model, dataclasses.replace(h, density=jnp.zeros((), F64), viscosity=jnp.zeros((), F64)), s0,
                      5e-4, steps=1000, current=jnp.asarray(WIND))
    report("box rollout", **err, fluid_effect=float(jnp.abs(dry.v - ref.v).max()))
    assert max(err.values()) < 1e-8
    assert float(jnp.abs(dry.v - ref.v).max()) > 1e-2


def test_inertia_box_matches_mjx():
    """MJX's ``qfrc_passive`` (its JAX inertia-box model) after ``mjx.forward`` on a small system."""
    rng = np.random.default_rng(10)
    model = random_model(rng, parents=(None, 0), prismatic=())
    mj = _mujoco_fluid(model)
    mx = mjx.put_model(mj)
    h = hydro.build(model, density=RHO, viscosity=MU, inertia_box_model=True, dtype=F64)
    s = random_state(rng, model, speed=1.5)
    qpos, qvel = mjcf.to_mujoco_state(model, s)
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
    out = _jit(mjx.forward)(mx, dx)
    ours = mjcf.velocity_transform(model, s).T @ np.asarray(hydro.generalized_forces(
        model, s, hydro.hydro_wrenches(model, h, s, WIND) - hydro.restoring_wrenches(model, h, s)))
    err = float(np.abs(ours - np.asarray(out.qfrc_passive)).max())
    report("mjx fluid", err=err, scale=float(np.abs(ours).max()))
    assert err < 1e-10 * max(1.0, float(np.abs(ours).max()))


# -- 6. actuation, errors, batching and gradients -------------------------------------------------
def test_thruster_saturation_and_joint_limits():
    """tau = [B clip(u) ; clip(tau_q)] (eqs. 2.44, 2.55) against numpy, for the BlueROV2 + arm."""
    model, h = marine.bluerov2_alpha5(F64)
    B = np.asarray(h.thruster_matrix)
    u = np.array([100.0, -100.0, 10.0, -10.0, 0.0, 60.0, -45.0, 30.0])
    tq = np.array([20.0, -3.0, -50.0, 9.0])
    tau = np.asarray(hydro.actuation(model, h, u, tq))
    lo, hi = -4.1 * 9.80665, 5.25 * 9.80665
    np.testing.assert_allclose(tau[:6], B @ np.clip(u, lo, hi), rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau[6:], [10.0, -3.0, -10.0, 9.0], rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(hydro.thruster_wrench(B, u)), B @ u, rtol=0, atol=1e-12)
    # saturated: more command does not give more thrust
    more = np.asarray(hydro.actuation(model, h, 2 * u, tq))
    np.testing.assert_allclose(more[:6], B @ np.clip(2 * u, lo, hi), atol=1e-12)
    assert np.linalg.matrix_rank(B) == 6  # the heavy frame is fully actuated


@pytest.mark.parametrize("case, match", [
    (dict(bodies={"remus100": hydro.BodyHydro(added_mass=[1, 1, -1, 1, 1, 1])}), "not positive semi-definite"),
    (dict(bodies={"remus100": hydro.BodyHydro(added_mass=np.triu(np.ones((6, 6))))}), "not symmetric"),
    (dict(bodies={"remus100": hydro.BodyHydro(volume=-0.1)}), "volume must be non-negative"),
    (dict(bodies={"remus100": hydro.BodyHydro(drag_linear=[1, 1, -2, 1, 1, 1])}), "add energy"),
    (dict(bodies={"remus100": hydro.BodyHydro(cob=[0, np.nan, 0])}), "centre of buoyancy"),
    (dict(bodies={"remus100": hydro.BodyHydro(added_mass=np.ones(5))}), "6-vector or 6x6"),
    (dict(bodies={"rudder": hydro.BodyHydro()}), "'rudder': no such body"),
    (dict(density=-1.0), "density must be positive"),
    (dict(viscosity=-1.0), "viscosity"),
    (dict(thrusters=hydro.Thrusters(np.eye(6)[:, :2], [1.0, 0.0], [0.0, 1.0])), "lower <= upper"),
    (dict(thrusters=hydro.Thrusters(np.eye(5), [0.0] * 5, [1.0] * 5)), "6 x k"),
])
def test_bad_parameters_raise(case, match):
    model, _ = marine.remus100(F64)
    with pytest.raises(ValueError, match=match):
        hydro.build(model, **case)


def test_bad_shapes_raise():
    model, _ = marine.bluerov2_alpha5(F64)
    with pytest.raises(ValueError, match="joint_limit"):
        hydro.build(model, joint_limit=-1.0)
    with pytest.raises(ValueError, match="radius and length"):
        hydro.cylinder(-0.1, 1.0)


def test_batched_jitted_step_and_gradient():
    """vmap over a batch equals per-state steps (one trace), and jax.grad of the hydrodynamic
    forward dynamics of the BlueROV2 Heavy in a current w.r.t. its 8 thruster commands and its
    velocity matches central finite differences (float64). (Gradients through rollouts are
    tested for the integrators in tests/test_integrate.py; this covers the hydro terms.)"""
    model, h = marine.bluerov2_heavy(F64)
    rng = np.random.default_rng(11)
    states = [jaxvm.State.make(model, R=random_rotation(rng), v=rng.normal(size=model.nv) * 0.3, dtype=F64)
              for _ in range(4)]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    cur = jnp.array([0.2, 0.1, 0.0])
    traces = []

    def one(s, u):
        traces.append(1)
        return jaxvm.step(jaxvm.System.make(model, hydro=h, current=cur), s, hydro.actuation(model, h, u), 0.01)

    step = _jit(jax.vmap(one, in_axes=(0, None)))
    u = jnp.asarray(rng.normal(size=8) * 20)
    step(batch, u)
    out = step(batch, u + 1.0)
    assert len(traces) == 1  # traced once for both calls
    single = _jit(one)(states[2], u + 1.0)
    np.testing.assert_allclose(out.v[2], single.v, rtol=0, atol=1e-12)

    def accel(u, v):  # quadratic drag, current, thrusters: the whole right-hand side
        s = dataclasses.replace(states[0], v=v)
        return jnp.sum(jnp.sin(hydro.forward_dynamics(model, h, s, hydro.actuation(model, h, u), cur)))

    g = _jit(jax.grad(accel, argnums=(0, 1)))(u, states[0].v)
    f = _jit(accel)
    eps = 1e-6
    x = np.concatenate([np.asarray(u), np.asarray(states[0].v)])
    split = lambda x: (jnp.asarray(x[:8]), jnp.asarray(x[8:]))  # noqa: E731
    fd = np.array([(f(*split(x + eps * e)) - f(*split(x - eps * e))) / (2 * eps) for e in np.eye(len(x))])
    rel = float(np.abs(np.concatenate([np.asarray(g[0]), np.asarray(g[1])]) - fd).max() / np.abs(fd).max())
    report("grad", rel=rel)
    assert rel < 1e-6


def test_unrolled_formulation_handles_full_added_mass():
    """The accelerator ("unrolled") path computes the hydrodynamic wrenches on scalars inside the
    articulated-body algorithm: the same accelerations as the dense path, for RexROV's full added
    mass in a current (jitted, its parameters traced) and for the BlueROV2 + arm with the
    inertia box and an accelerating current (eager: the CPU compiler is slow on the unrolled arm)."""
    rng = np.random.default_rng(12)
    cur, rate = jnp.array([0.3, 0.1, -0.2]), jnp.array([0.05, -0.02, 0.01])
    model, h = marine.rexrov(F64)
    s = jaxvm.State.make(model, R=random_rotation(rng), v=rng.normal(size=6), dtype=F64)
    tau = jnp.asarray(rng.normal(size=6) * 100)
    cases = [("rexrov, jit", model, h, s, tau, dict(current=cur), True)]
    arm, h_arm = marine.bluerov2_alpha5(F64)
    h_arm = dataclasses.replace(h_arm, viscosity=jnp.asarray(1e-3), inertia_box=True)
    s_arm = jaxvm.State.make(arm, R=random_rotation(rng), q=rng.normal(size=arm.n), v=rng.normal(size=arm.nv),
                             dtype=F64)
    tau_arm = jnp.asarray(rng.normal(size=arm.nv) * 50)
    for kw in (dict(), dict(current=cur), dict(current=cur, current_rate=rate)):
        cases.append((f"bluerov2_alpha5 box {sorted(kw)}", arm, h_arm, s_arm, tau_arm, kw, False))
    for name, m, hh, st, t, kw, jit in cases:
        def fd(m, hh, st, t, impl, kw=kw):
            return hydro.forward_dynamics(m, hh, st, t, **kw, impl=impl)
        dense = fd(m, hh, st, t, "dense")
        unrolled = (jax.jit(fd, static_argnames="impl") if jit else fd)(m, hh, st, t, "unrolled")
        err = float(jnp.abs(unrolled - dense).max() / jnp.abs(dense).max())
        report(name, rel=err)
        assert err < 1e-13, name
