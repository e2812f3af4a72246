"""One system, one step: ``jaxvm.step`` on a rigid, a marine, a forced-base and a reduced (and a
DEM) system against the stepping functions it replaces, and the compositions they could not do.

The reference ``tests/data/step_reference.npz`` holds the outputs of the old entry points
(``jaxvm.step(model, ...)``, ``hydro.step``, ``forced.rollout``, ``space.reduced_step``) on fixed
float64 inputs, 10 steps of 0.01 s each. It was made by ``tests/data/make_step_reference.py`` at
commit 22c9551 (``git show 22c9551:tests/data/make_step_reference.py``; run from the repository
root of that commit with ``PYTHONPATH=. python tests/data/make_step_reference.py``), before the
old functions were removed.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import dem, forced, hydro
from jaxvm.presets import marine
from tests.helpers import random_model
from tests.test_space import random_space_manipulator

REF = np.load(pathlib.Path(__file__).parent / "data" / "step_reference.npz")
STEPS, DT, TOL = 10, 0.01, 1e-12


def _state(prefix):
    return jaxvm.State(*(jnp.asarray(REF[f"{prefix}/in/{k}"]) for k in ("R", "p", "q", "v")))


def _run(system, state, tau, dt=DT):
    return jax.jit(lambda s: jaxvm.rollout(system, s, jnp.tile(tau, (STEPS, 1)), dt)[0])(state)


def _check(final, prefix, keys=("R", "p", "q", "v")):
    for k in keys:
        np.testing.assert_allclose(getattr(final, k), REF[f"{prefix}/{k}"], rtol=0, atol=TOL, err_msg=f"{prefix}/{k}")


@pytest.mark.parametrize("integrator", jaxvm.INTEGRATORS)
@pytest.mark.parametrize("with_f_ext", [False, True])
def test_rigid_matches_the_old_step(integrator, with_f_ext):
    model = random_model(np.random.default_rng(0))
    f_ext = REF["rigid/f_ext"] if with_f_ext else None
    system = jaxvm.System.make(model, f_ext=f_ext, integrator=integrator)
    final = _run(system, _state("rigid"), jnp.asarray(REF["rigid/tau"]))
    _check(final, f"rigid{'_fext' if with_f_ext else ''}/{integrator}")


@pytest.mark.parametrize("integrator", jaxvm.INTEGRATORS)
@pytest.mark.parametrize("with_f_ext", [False, True])
def test_marine_matches_hydro_step(integrator, with_f_ext):
    """Marine system with a current, its rate and (composition) external wrenches, every integrator."""
    model, h = marine.bluerov2_alpha5(jnp.float64)
    f_ext = REF["marine/f_ext"] if with_f_ext else None
    system = jaxvm.System.make(model, hydro=h, current=REF["marine/current"], current_rate=REF["marine/current_rate"],
                               f_ext=f_ext, integrator=integrator)
    final = _run(system, _state("marine"), jnp.asarray(REF["marine/tau"]))
    _check(final, f"marine{'_fext' if with_f_ext else ''}/{integrator}")


def test_forced_base_matches_forced_rollout():
    """The arm on a rolling base (eq. 3.28) as a jaxvm.State with time, against classical RK4 in
    (t, q, qdot) of the old ``forced.rollout`` (RKMK4 reduces to it on the joints)."""
    model = random_model(np.random.default_rng(2))
    roll = forced.roll_motion(0.2, 1.3, 0.1)
    s0 = forced.state(roll, REF["forced/t0"], REF["forced/q0"], REF["forced/qd0"])
    system = jaxvm.System.make(model, base_motion=roll)
    final = _run(system, s0, jnp.asarray(REF["forced/tau"]))
    np.testing.assert_allclose(final.q, REF["forced/q"], rtol=0, atol=TOL)
    np.testing.assert_allclose(final.v[6:], REF["forced/qd"], rtol=0, atol=TOL)
    np.testing.assert_allclose(final.t, REF["forced/t"], rtol=0, atol=1e-14)
    R, p, V, _ = roll(final.t)  # the base is the prescribed one at the final time
    np.testing.assert_allclose(final.R, R, atol=1e-15)
    np.testing.assert_allclose(final.v[:6], V, atol=1e-15)


def test_reduced_and_dem_match_the_old_steps():
    model = random_space_manipulator(np.random.default_rng(3), 4)
    system = jaxvm.System.make(model, reduced=True)
    _check(_run(system, _state("reduced"), jnp.asarray(REF["reduced/tau"])), "reduced/rkmk4")
    dem_model = dem.from_space_manipulator(model, "ee")
    for integrator in ("rkmk4", "cf4"):
        final = _run(jaxvm.System.make(dem_model, integrator=integrator), _state("dem"), jnp.asarray(REF["dem/tau"]))
        _check(final, f"dem/{integrator}")


# -- compositions the old entry points could not express ---------------------------------------------
def _marine_arm():
    model, h = marine.bluerov2_alpha5(jnp.float64)
    return model, h


@pytest.mark.parametrize("integrator", jaxvm.INTEGRATORS)
def test_underwater_arm_on_a_prescribed_base(integrator):
    """Marine + forced base: the joint accelerations are those of the free marine system whose
    base acceleration happens to equal the prescribed one (eq. 3.16 with eq. 2.58), and every
    integrator gives the joint motion of RKMK4: the 4th-order ones to 1e-9, Lie-Euler with its
    first order (the light last link accelerates at 3e4 rad/s^2 here: Euler needs dt <= 1e-4)."""
    model, h = _marine_arm()
    roll = forced.roll_motion(0.15, 1.1)
    cur, f_ext = jnp.asarray([0.2, 0.1, 0.0]), jnp.asarray(np.random.default_rng(5).normal(size=(model.n + 1, 6)))
    system = jaxvm.System.make(model, hydro=h, current=cur, base_motion=roll, f_ext=f_ext, integrator=integrator)
    rng = np.random.default_rng(6)
    s = forced.state(roll, 0.4, rng.normal(size=model.n), rng.normal(size=model.n))
    tau_q = jnp.asarray(rng.normal(size=model.n))
    # the joint rows of the full marine dynamics at the resulting accelerations reproduce tau_q
    vdot = system.acceleration(system.constrain(s), tau_q)
    tau_full = hydro.inverse_dynamics(model, h, s, vdot, cur) - hydro.generalized_forces(model, s, f_ext)
    np.testing.assert_allclose(tau_full[6:], tau_q, atol=1e-10)
    dt = 1e-4 if integrator == "euler" else DT
    final = _run(system, s, tau_q, dt)
    ref = _run(jaxvm.System.make(model, hydro=h, current=cur, base_motion=roll, f_ext=f_ext, integrator="rkmk4"),
               s, tau_q, dt)
    np.testing.assert_allclose(float(final.t), 0.4 + STEPS * dt, atol=1e-14)
    if integrator != "euler":
        np.testing.assert_allclose(final.q, ref.q, atol=1e-9)
        return
    fine = jax.jit(lambda s: jaxvm.rollout(system, s, jnp.tile(tau_q, (10 * STEPS, 1)), dt / 10)[0])(s)
    errs = [float(jnp.abs(x.q - ref.q).max()) for x in (final, fine)]
    print("Lie-Euler joint errors at dt = 1e-4, 1e-5:", errs)
    assert errs[0] < 3e-3 and 8 < errs[0] / errs[1] < 12


def test_marine_f_ext_is_an_extra_body_wrench():
    """Marine + f_ext: the wrench enters as ``sum P_i^T f_i`` in the generalised forces."""
    model, h = _marine_arm()
    rng = np.random.default_rng(7)
    s = jaxvm.State.make(model, q=rng.normal(size=model.n), v=0.3 * rng.normal(size=model.nv), dtype=jnp.float64)
    f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
    tau = jnp.asarray(rng.normal(size=model.nv))
    with_f = jaxvm.System.make(model, hydro=h, f_ext=f_ext).acceleration(s, tau)
    without = jaxvm.System.make(model, hydro=h).acceleration(s, tau + hydro.generalized_forces(model, s, f_ext))
    np.testing.assert_allclose(with_f, without, atol=1e-10)


def test_reduced_any_integrator_conserves_momentum():
    model = random_space_manipulator(np.random.default_rng(3), 4)
    s0 = _state("reduced")
    h0 = jaxvm.spatial_momentum(model, s0)
    ref = None
    for integrator in ("rkmk4", "cf4", "rk4_quaternion"):
        final = _run(jaxvm.System.make(model, reduced=True, integrator=integrator), s0, jnp.asarray(REF["reduced/tau"]))
        np.testing.assert_allclose(jaxvm.spatial_momentum(model, final), h0, atol=1e-12)
        ref = final if ref is None else ref
        np.testing.assert_allclose(final.q, ref.q, atol=1e-9)


def test_system_is_a_pytree_through_jit_with_a_sampled_base_motion():
    """A System is an argument of jit (its options static, its arrays traced); a sampled base
    motion (arrays) is a pytree child, and time advances in State.t for any system."""
    model = random_model(np.random.default_rng(2))
    roll = forced.roll_motion(0.2, 1.3, 0.1)
    sampled = forced.sample(roll, jnp.linspace(0.0, 1.0, 201))
    s0 = forced.state(sampled, 0.3, REF["forced/q0"], REF["forced/qd0"])
    tau = jnp.asarray(REF["forced/tau"])
    step = jax.jit(jaxvm.step)
    a = step(jaxvm.System.make(model, base_motion=sampled), s0, tau, DT)
    b = jaxvm.step(jaxvm.System.make(model, base_motion=roll), s0, tau, DT)
    np.testing.assert_allclose(a.q, b.q, atol=1e-6)  # the sampled motion interpolates the roll
    np.testing.assert_allclose(float(a.t), 0.3 + DT, atol=1e-15)
    rigid = step(jaxvm.System.make(model), jaxvm.State(R=s0.R, p=s0.p, q=s0.q, v=s0.v, t=1.0),
                 jnp.zeros(model.nv), DT)
    np.testing.assert_allclose(float(rigid.t), 1.0 + DT, atol=1e-15)


# -- validation -------------------------------------------------------------------------------------------
def test_make_and_step_reject_bad_arguments():
    model = random_model(np.random.default_rng(0))
    s = _state("rigid")
    system = jaxvm.System.make(model)
    with pytest.raises(TypeError, match="System.make"):
        jaxvm.step(model, s, jnp.zeros(model.nv), DT)
    with pytest.raises(ValueError, match=r"tau must have shape \(12,\), got \(1, 12\)"):
        jaxvm.step(system, s, jnp.zeros((1, model.nv)), DT)
    with pytest.raises(ValueError, match=r"taus must have shape \(T,\) \+ \(12,\), got \(12,\)"):
        jaxvm.rollout(system, s, jnp.zeros(model.nv), DT)
    with pytest.raises(ValueError, match=r"state.q must have shape \(6,\), got \(5,\)"):
        jaxvm.step(system, jaxvm.State(R=s.R, p=s.p, q=s.q[:5], v=s.v), jnp.zeros(model.nv), DT)
    with pytest.raises(ValueError, match=r"state.v must have shape \(12,\), got \(13,\)"):
        jaxvm.step(system, jaxvm.State(R=s.R, p=s.p, q=s.q, v=jnp.zeros(13)), jnp.zeros(model.nv), DT)
    with pytest.raises(ValueError, match="integrator must be one of"):
        jaxvm.System.make(model, integrator="rk5")
    with pytest.raises(ValueError, match="impl must be one of"):
        jaxvm.System.make(model, impl="fast")
    with pytest.raises(ValueError, match=r"f_ext must have shape \(7, 6\)"):
        jaxvm.System.make(model, f_ext=jnp.zeros((5, 6)))
    with pytest.raises(ValueError, match="current is given but hydro is None"):
        jaxvm.System.make(model, current=jnp.zeros(3))
    with pytest.raises(ValueError, match="exclude each other"):
        jaxvm.System.make(model, base_motion=forced.roll_motion(0.1, 1.0), reduced=True)
    with pytest.raises(ValueError, match="state.t is None"):
        jaxvm.step(jaxvm.System.make(model, base_motion=forced.roll_motion(0.1, 1.0)), s, jnp.zeros(model.n), DT)
    with pytest.raises(TypeError, match="reduced must be a bool"):
        jaxvm.System.make(model, reduced="yes")


def test_step_and_rollout_reject_a_base_rotation_that_is_not_one():
    """A State built by hand with R = 2 I (gravity doubled) or a reflection is an error where it
    enters a step or a rollout called with concrete values (issue 21.6); under jit the check is
    skipped (no values at trace time) and the step's projection keeps R on SO(3)."""
    model = random_model(np.random.default_rng(0))
    s = _state("rigid")
    system = jaxvm.System.make(model)
    tau = jnp.zeros(model.nv)
    for bad in (2.0 * jnp.eye(3, dtype=s.R.dtype), jnp.diag(jnp.array([1.0, 1.0, -1.0], s.R.dtype))):
        hand_built = jaxvm.State(R=bad, p=s.p, q=s.q, v=s.v)
        with pytest.raises(ValueError, match=r"jaxvm.step: state.R is not a rotation matrix"):
            jaxvm.step(system, hand_built, tau, DT)
        with pytest.raises(ValueError, match=r"jaxvm.rollout: state.R is not a rotation matrix"):
            jaxvm.rollout(system, hand_built, jnp.zeros((2, model.nv)), DT)
    nan = jaxvm.State(R=jnp.full((3, 3), jnp.nan, s.R.dtype), p=s.p, q=s.q, v=s.v)
    assert not np.isfinite(np.asarray(jaxvm.step(system, nan, tau, DT).v)).any()  # NaN propagates, no error
    np.testing.assert_allclose(jaxvm.step(system, s, tau, DT).R, jax.jit(jaxvm.step, static_argnums=3)(
        system, s, tau, DT).R, atol=1e-14)
