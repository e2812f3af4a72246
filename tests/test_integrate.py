"""Integrators on the group: convergence orders, conservation laws, the Euler-angle singularity,
gradients through rollouts, batching, and every base group (jaxvm.integrate).

Compile time dominates on CPU, so every test shares one jitted driver (:func:`advance`) and one
model structure (:func:`arm`): a 2-joint arm on an SE(3) base. Models with the same
structure but other parameters (masses, gravity) reuse the compiled code.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import lie
from tests.helpers import DEFAULT_COMPILE, random_model, random_state

ARM = dict(parents=(None, 0), prismatic=(1,))  # a revolute then a prismatic joint on an SE(3) base


def arm(seed=0, gravity=None):
    model = random_model(np.random.default_rng(seed), **ARM)
    if gravity is not None:
        model = dataclasses.replace(model, gravity=jnp.asarray(gravity, jnp.float64))
    return model


@functools.partial(jax.jit, static_argnames=("integrator", "stages"))
def advance(model, state, tau, dt, n_steps, integrator, stages="auto"):
    """n_steps steps of length dt under a constant tau (dt and n_steps are traced: no retrace)."""
    system = jaxvm.System.make(model, integrator=integrator, stages=stages)
    return jax.lax.fori_loop(0, n_steps, lambda i, s: jaxvm.step(system, s, tau, dt), state)


def distance(a, b):
    """Group distance ||log(R_a^T R_b)|| + |p_a - p_b| + |q_a - q_b| + |v_a - v_b|."""
    return float(jnp.linalg.norm(lie.so3_log(a.R.T @ b.R)) + jnp.linalg.norm(a.p - b.p)
                 + jnp.linalg.norm(a.q - b.q) + jnp.linalg.norm(a.v - b.v))


def orthonormality(R):
    return float(jnp.max(jnp.linalg.norm(jnp.swapaxes(R, -1, -2) @ R - jnp.eye(3), axis=(-2, -1))))


def observed_orders(errors):
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


# -- convergence order -------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _convergence_problem():
    rng = np.random.default_rng(1)
    model = arm()
    state = random_state(rng, model, speed=1.0)
    tau = jnp.asarray(rng.normal(size=model.nv))
    return model, state, tau


T_END = 1.0


def _solve(integrator, n):
    model, state, tau = _convergence_problem()
    return advance(model, state, tau, T_END / n, n, integrator)


@functools.lru_cache(maxsize=1)
def _reference():
    return _solve("cf4", 1024)


def test_rk4_is_an_alias_of_rkmk4():
    model, state, tau = _convergence_problem()
    rk4, rkmk4 = (advance(model, state, tau, 0.01, 3, name) for name in ("rk4", "rkmk4"))
    for a, b in zip(jax.tree_util.tree_leaves(rk4), jax.tree_util.tree_leaves(rkmk4), strict=True):
        np.testing.assert_array_equal(a, b)
    assert set(jaxvm.INTEGRATORS) == {"euler", "rk4", "rkmk4", "cf4", "rk4_euler_zyx", "rk4_quaternion"}


def test_stages_scan_and_inline_agree():
    """The RK4 tableau's stages traced once in a lax.scan or four times inline: the same numbers
    (same operations in the same order), for RKMK4 and the classical-RK4 baseline; a bad value is
    an error naming the option."""
    model, state, tau = _convergence_problem()
    assert jaxvm.integrate.resolve_stages("auto") == ("scan" if jax.default_backend() == "cpu" else "inline")
    for integrator in ("rkmk4", "rk4_quaternion"):
        scan, inline = (advance(model, state, tau, 0.01, 5, integrator, stages) for stages in ("scan", "inline"))
        for a, b in zip(jax.tree_util.tree_leaves(scan), jax.tree_util.tree_leaves(inline), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="stages must be one of"):
        jaxvm.System.make(model, stages="unrolled")
    with pytest.raises(ValueError, match="stages must be one of"):
        jaxvm.integrate.resolve_stages("fast")


def test_reference_solutions_agree():
    # Two different 4th-order methods at the tiny step agree far below the errors measured next.
    assert distance(_reference(), _solve("rkmk4", 1024)) < 1e-11


@pytest.mark.parametrize("integrator, steps, order", [
    ("euler", (64, 128, 256), 1.0),
    ("rkmk4", (16, 32, 64), 4.0),
    ("cf4", (16, 32, 64), 4.0),
    ("rk4_quaternion", (16, 32, 64), 4.0),
])
def test_convergence_order(integrator, steps, order):
    ref = _reference()
    errors = [distance(_solve(integrator, n), ref) for n in steps]
    orders = observed_orders(errors)
    print(f"{integrator}: errors {np.array(errors)}, observed orders {orders}")
    assert np.all(np.abs(orders - order) < 0.25), (errors, orders)


def test_quaternion_baseline_normalised_and_agrees_with_rkmk4_to_its_order():
    diffs = []
    for n in (16, 32, 64):
        quat, rkmk = _solve("rk4_quaternion", n), _solve("rkmk4", n)
        assert orthonormality(quat.R) < 1e-13
        assert abs(float(jnp.linalg.det(quat.R)) - 1) < 1e-13
        assert abs(float(jnp.linalg.norm(lie.rot_to_quat(quat.R))) - 1) < 1e-14
        diffs.append(distance(quat, rkmk))
    # Both are 4th order with different error constants: their difference shrinks like h^4.
    print(f"|rk4_quaternion - rkmk4|: {np.array(diffs)}, orders {observed_orders(diffs)}")
    assert np.all(np.abs(observed_orders(diffs) - 4) < 0.5), diffs
    assert diffs[-1] < 1e-6


# -- conservation ------------------------------------------------------------------------------
def test_rkmk4_conserves_energy_momentum_and_stays_on_so3():
    """Zero gravity and torque: total energy and inertial spatial momentum are first integrals.
    RKMK4 at dt = 1e-3 for 10^4 steps under jit, checked every 1000 steps. (The loop is the
    lax.fori_loop of :func:`advance`, compiled once for the whole module; rollout's lax.scan is
    exercised by the gradient and non-holonomic tests.)"""
    rng = np.random.default_rng(2)
    model = arm(seed=3, gravity=(0.0, 0.0, 0.0))
    state = random_state(rng, model, speed=0.5)
    tau = jnp.zeros(model.nv)
    invariants = jax.jit(lambda s: (jaxvm.total_energy(model, s), jaxvm.spatial_momentum(model, s)))
    E0, h0 = (np.asarray(x) for x in invariants(state))
    assert E0 > 0.1
    s, E_drift, h_drift, ortho = state, 0.0, 0.0, 0.0
    for _ in range(10):
        s = advance(model, s, tau, 1e-3, 1000, "rkmk4")
        E, h = (np.asarray(x) for x in invariants(s))
        E_drift = max(E_drift, abs(float(E - E0)) / E0)
        h_drift = max(h_drift, float(np.linalg.norm(h - h0) / np.linalg.norm(h0)))
        ortho = max(ortho, orthonormality(s.R))
    assert distance(s, state) > 1.0 and np.all(np.isfinite(np.asarray(s.v)))  # it really moved
    print(f"energy drift {E_drift:.2e}, momentum drift {h_drift:.2e}, |R^T R - I| {ortho:.2e}")
    assert E_drift < 1e-8
    assert h_drift < 1e-8
    assert ortho < 1e-12


def test_float32_rollout_stays_on_so3_for_a_million_steps():
    """Issue 21.7: 10^6 float32 RKMK4 steps (dt = 1e-3, 1000 s) of a torque-free asymmetric
    rotor that also translates, one lax.scan. With the per-step polar projection (the System's
    default ``orthonormalize=True``) ``|R^T R - I|`` stays at float32 rounding; the energy and
    the inertial momentum drift are printed and bounded. (Without the projection the same run
    ends at |R^T R - I| = 5e-2 and a momentum drift of 3e-2 relative.)"""
    J = np.diag([1.0, 2.0, 3.0])
    J[0, 1] = J[1, 0] = 0.1
    model = jaxvm.build_model("SE3", [], base_body=jaxvm.BaseBody("rotor", 2.0, J), gravity=(0.0, 0.0, 0.0),
                              dtype=jnp.float32)
    s0 = jaxvm.State.make(model, v=[0.1, 0.0, 0.0, 1.0, 0.5, 2.0], dtype=jnp.float32)
    system = jaxvm.System.make(model)
    steps = 10**6

    # compiled as a user's program is (the suite's conftest lowers XLA's optimisation level): a
    # million float32 steps measure the rounding of the code that runs
    @functools.partial(jax.jit, compiler_options=DEFAULT_COMPILE)
    def run(s):
        return jax.lax.scan(lambda s, _: (jaxvm.step(system, s, jnp.zeros(6, jnp.float32), 1e-3), None), s, None,
                            length=steps)[0]

    final = run(s0)
    assert final.R.dtype == jnp.float32
    ortho = orthonormality(final.R)
    E0, E1 = float(jaxvm.kinetic_energy(model, s0)), float(jaxvm.kinetic_energy(model, final))
    h0, h1 = (np.asarray(jaxvm.spatial_momentum(model, s), float) for s in (s0, final))
    E_drift, h_drift = abs(E1 - E0) / E0, float(np.linalg.norm(h1 - h0) / np.linalg.norm(h0))
    print(f"float32, 1e6 RKMK4 steps: |R^T R - I| {ortho:.2e}, energy drift {E_drift:.2e}, "
          f"momentum drift {h_drift:.2e}")
    assert ortho < 1e-5
    assert E_drift < 1e-3 and h_drift < 1e-3


# -- the Euler-angle singularity ---------------------------------------------------------------
def _free_sphere():
    body = jaxvm.BaseBody("sphere", 2.0, 0.4 * np.eye(3))
    return jaxvm.build_model("SE3", [], base_body=body, gravity=(0.0, 0.0, 0.0), dtype=jnp.float64)


def _sphere_exact(R0, p0, V0, t):
    """Torque-free isotropic body: w is constant in the body, the world velocity R v is constant."""
    w = V0[3:]
    return R0 @ np.asarray(lie.so3_exp(jnp.asarray(t * w))), p0 + t * R0 @ V0[:3]


def _sphere_errors(R0, V0, integrators, t_end=3.0, n=300):
    model = _free_sphere()
    p0 = np.array([0.1, -0.2, 0.3])
    state = jaxvm.State.make(model, R=R0, p=p0, v=V0, dtype=jnp.float64)
    R_ex, p_ex = _sphere_exact(R0, p0, V0, t_end)
    out = {}
    for integ in integrators:
        s = advance(model, state, jnp.zeros(6), t_end / n, n, integ)
        out[integ] = float(jnp.linalg.norm(s.R - R_ex) + jnp.linalg.norm(s.p - p_ex))
    return out


def test_euler_angle_baseline_fails_through_pitch_90_while_rkmk4_does_not():
    """A tumbling body whose attitude passes within 1e-3 rad of pitch 90 degrees (gimbal lock) at
    t = 1.5 s: there T_Theta (eq. 2.42) blows up (|T| ~ 1e3) and the zyx-Euler RK4 steps across it
    lose the solution, whereas RKMK4 on SE(3) follows the exact solution R0 exp(t w^) to 1e-10. The
    same Euler-angle integrator is accurate on a motion that stays away from the singularity.
    (A near miss is used because the error of an exact hit depends on where it falls in a step.)"""
    w = np.array([0.6, 0.8, -0.5])
    V0 = np.concatenate([[0.2, 0.0, -0.1], w])
    R_lock = np.asarray(lie.euler_zyx_to_rot(jnp.array([0.3, np.pi / 2 - 1e-3, 0.5])))
    R0 = R_lock @ np.asarray(lie.so3_exp(jnp.asarray(-1.5 * w)))
    err = _sphere_errors(R0, V0, ("rkmk4", "rk4_euler_zyx"))
    V1 = np.array([0.2, 0.0, -0.1, 0.1, 0.1, 1.0])  # spinning about z from upright: |pitch| < 20 deg
    err_far = _sphere_errors(np.eye(3), V1, ("rkmk4", "rk4_euler_zyx"))
    print("through the singularity", err, "away from it", err_far)
    assert err["rkmk4"] < 1e-8 and err_far["rkmk4"] < 1e-8, (err, err_far)
    assert err_far["rk4_euler_zyx"] < 1e-8, err_far
    assert not np.isfinite(err["rk4_euler_zyx"]) or err["rk4_euler_zyx"] > 1e-3, err
    assert err["rk4_euler_zyx"] > 1e5 * err_far["rk4_euler_zyx"]


# -- gradients ---------------------------------------------------------------------------------
def test_rollout_gradients_match_finite_differences():
    """jax.grad of a 50-step RKMK4 rollout loss w.r.t. the torque sequence and a mass scale of one
    link (its whole spatial inertia, i.e. its density) against central differences."""
    rng = np.random.default_rng(4)
    model = arm(seed=5)
    state = random_state(rng, model, speed=0.5)
    taus0 = jnp.asarray(0.5 * rng.normal(size=(50, model.nv)))
    ee = model.body_names[-1]

    def loss(taus, alpha):
        mdl = dataclasses.replace(model, inertia=model.inertia.at[2].multiply(alpha))
        final, traj = jaxvm.rollout(jaxvm.System.make(mdl), state, taus, 0.01)
        _, p_ee = jaxvm.end_effector_pose(mdl, final, ee)
        return (jnp.sum(p_ee**2) + jnp.sum(final.p**2) + jnp.sum(final.q**2)
                + 0.1 * jnp.mean(jnp.sum(traj.v**2, -1)))

    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    L, (g_tau, g_alpha) = vg(taus0, 1.0)
    f = lambda t, a: float(vg(t, a)[0])
    assert np.all(np.isfinite(np.asarray(g_tau))) and float(jnp.linalg.norm(g_tau)) > 1e-3

    def rel(a, b):
        return abs(a - b) / max(abs(b), 1e-12)

    eps = 1e-5
    d = jnp.asarray(rng.normal(size=taus0.shape))
    fd_dir = (f(taus0 + eps * d, 1.0) - f(taus0 - eps * d, 1.0)) / (2 * eps)
    assert rel(fd_dir, float(jnp.sum(g_tau * d))) < 1e-6, (fd_dir, float(jnp.sum(g_tau * d)))
    flat = np.abs(np.asarray(g_tau)).ravel()
    for idx in (int(np.argmax(flat)), int(np.argsort(flat)[-7]), 3 * model.nv + 1):
        e = jnp.zeros(taus0.size).at[idx].set(eps).reshape(taus0.shape)
        fd = (f(taus0 + e, 1.0) - f(taus0 - e, 1.0)) / (2 * eps)
        g = float(g_tau.ravel()[idx])
        assert abs(fd - g) < 1e-6 * max(abs(g), 1e-3 * flat.max()), (idx, fd, g)
    fd_alpha = (f(taus0, 1.0 + eps) - f(taus0, 1.0 - eps)) / (2 * eps)
    print(f"grad vs central differences: direction rel. err {rel(fd_dir, float(jnp.sum(g_tau * d))):.1e}, "
          f"mass scale rel. err {rel(fd_alpha, float(g_alpha)):.1e}")
    assert abs(float(g_alpha)) > 1e-4
    assert rel(fd_alpha, float(g_alpha)) < 1e-6, (fd_alpha, float(g_alpha))


# -- batching ----------------------------------------------------------------------------------
def _random_batch(rng, model, B):
    quats = rng.normal(size=(B, 4))
    R = lie.quat_to_rot(jnp.asarray(quats))
    return jaxvm.State(R=R, p=jnp.asarray(rng.normal(size=(B, 3))), q=jnp.asarray(rng.normal(size=(B, model.n))),
                       v=jnp.asarray(rng.normal(size=(B, model.nv)))), jnp.asarray(rng.normal(size=(B, model.nv)))


def test_vmap_step_matches_loop_and_does_not_retrace():
    rng = np.random.default_rng(6)
    model = arm()
    traces = []

    def batched_step(states, taus, dt):
        traces.append(1)  # a Python side effect: runs once per trace
        return jax.vmap(lambda s, t: jaxvm.step(jaxvm.System.make(model), s, t, dt))(states, taus)

    stepper = jax.jit(batched_step)
    states, taus = _random_batch(rng, model, 1024)
    out = stepper(states, taus, 0.01)
    states2, taus2 = _random_batch(rng, model, 1024)
    out2 = stepper(states2, taus2, 0.02)
    assert len(traces) == 1
    assert not np.allclose(np.asarray(out.v), np.asarray(out2.v))
    for i in rng.choice(1024, size=16, replace=False):
        s_i = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        ref = advance(model, s_i, taus[i], 0.01, 1, "rkmk4")
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out), strict=True):
            np.testing.assert_allclose(b[i], a, rtol=0, atol=1e-12)


# -- every base group --------------------------------------------------------------------------
# Allowed rotation ("any", "z" or "none") and translation directions of each subgroup (Table 2.1).
SUBGROUP = {
    "SE3": ("any", (0, 1, 2)), "SO3": ("any", ()), "SE2": ("z", (0, 1)), "T3": ("none", (0, 1, 2)),
    "Schoenflies": ("z", (0, 1, 2)), "T2": ("none", (0, 1)), "T1": ("none", (0,)), "SO2": ("z", ()),
    "fixed": ("none", ()), "SE2_nonholonomic": ("z", (0, 1)), "C1": ("z", (2,)), "helical": ("z", (2,)),
    "pseudo_planar": ("z", (0, 1, 2)),
}


def test_subgroup_table_covers_every_base_group():
    assert set(SUBGROUP) == set(jaxvm.BASE_GROUPS)


@pytest.mark.parametrize("base", list(jaxvm.BASE_GROUPS))
def test_every_base_group_steps_and_stays_in_its_subgroup(base):
    """200 RKMK4 steps under random torques: finite, R on SO(3), and g0^-1 g stays in the subgroup.
    A bare vehicle (no arm; the fixed base carries one link) keeps the 10 compilations cheap; the
    arm-vehicle coupling on the non-holonomic base is covered below."""
    rng = np.random.default_rng(7)
    model = random_model(rng, base=base, parents=(None,) if base == "fixed" else (), prismatic=())
    state = random_state(rng, model, speed=1.0)
    tau = jnp.asarray(rng.normal(size=model.nv))
    s = advance(model, state, tau, 0.01, 200, "rkmk4")
    for leaf in jax.tree_util.tree_leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert orthonormality(s.R) < 1e-13 and abs(float(jnp.linalg.det(s.R)) - 1) < 1e-13
    Rh, ph = lie.compose(*lie.inverse(state.R, state.p), s.R, s.p)
    Rh, ph = np.asarray(Rh), np.asarray(ph)
    rot, trans = SUBGROUP[base]
    if rot == "none":
        np.testing.assert_allclose(Rh, np.eye(3), atol=1e-12)
    elif rot == "z":
        np.testing.assert_allclose(Rh[2], [0, 0, 1], atol=1e-12)
    off = [i for i in range(3) if i not in trans]
    np.testing.assert_allclose(ph[off], 0.0, atol=1e-12)
    if model.m:  # the base moved (so the checks above are not vacuous)
        assert np.linalg.norm(ph) + np.linalg.norm(Rh - np.eye(3)) > 1e-3


def test_nonholonomic_base_never_slips_sideways():
    """SE2_nonholonomic: the base velocity is (v_x, w_z) only, so the world velocity of the base
    origin (finite differences of the integrated trajectory) points along the body x axis, with
    magnitude v_x, and the base stays in its plane."""
    rng = np.random.default_rng(8)
    model = random_model(rng, base="SE2_nonholonomic", parents=(None, 0), prismatic=(1,))
    R0 = np.asarray(lie.so3_exp(jnp.array([0.0, 0.0, 0.7])))
    state = jaxvm.State.make(model, R=R0, p=[1.0, 2.0, 0.5], q=rng.normal(size=model.n),
                             v=[1.0, 0.8, *rng.normal(size=model.n)], dtype=jnp.float64)
    dt = 1e-3
    tau = np.concatenate([[0.0, 0.0], rng.normal(size=model.n)])  # drive the arm only
    taus = jnp.asarray(np.tile(tau, (2000, 1)))
    _, traj = jax.jit(lambda s: jaxvm.rollout(jaxvm.System.make(model), s, taus, dt))(state)
    R, p, v = np.asarray(traj.R), np.asarray(traj.p), np.asarray(traj.v)
    np.testing.assert_allclose(p[:, 2], 0.5, atol=1e-12)
    np.testing.assert_allclose(R[:, 2], np.broadcast_to([0, 0, 1], R[:, 2].shape), atol=1e-12)
    # World velocity of the base origin by the 5-point stencil, O(dt^4) accurate (the motion is
    # violent: the arm's reaction accelerates the base at up to ~50 /s^2).
    vel = (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * dt)
    body_vel = np.einsum("tji,tj->ti", R[2:-2], vel)  # R^T pdot
    heading = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    assert np.ptp(heading) > 0.5 and np.ptp(v[:, 0]) > 1e-3  # it turned, and the arm pushed it
    lateral = np.max(np.abs(body_vel[:, 1]))
    print(f"max lateral velocity {lateral:.1e}, forward speed up to {np.abs(body_vel[:, 0]).max():.2f}")
    assert lateral < 1e-6 * np.abs(body_vel[:, 0]).max()  # measured 4e-8 (and ~dt^4)
    np.testing.assert_allclose(body_vel[:, 0], v[2:-2, 0], atol=1e-5)


# -- the batched (batch-innermost) path ------------------------------------------------------------
def test_batched_step_and_rollout_match_vmap_dense(monkeypatch):
    """A batch of states stepped at once (``impl="batched"``, and ``"auto"`` on the CPU) equals
    ``jax.vmap`` of the dense one-state step and rollout in float64 (chunks of 2 states, the last
    padded, so that the chunked path runs), and bad shapes raise errors naming the argument. (The
    gradient of the batched forward dynamics is checked in test_dynamics; a gradient through
    the batched rollout compiles for about 40 CPU s, beyond the suite's budget.)"""
    monkeypatch.setattr(jaxvm.integrate, "BATCH_CHUNK", 2)
    rng = np.random.default_rng(11)
    model = arm(seed=3)
    B, T, dt = 5, 4, 0.01
    states, taus1 = _random_batch(rng, model, B)
    states = jaxvm.State(R=states.R, p=states.p, q=states.q, v=0.5 * states.v, t=jnp.zeros(B))
    taus = taus1[:, None] * jnp.linspace(0.5, 1.5, T)[None, :, None]
    dense = jaxvm.System.make(model, impl="dense")
    batched = jaxvm.System.make(model, impl="batched")
    assert jaxvm.integrate.uses_batched(jaxvm.System.make(model)) == (jax.default_backend() == "cpu")

    @jax.jit
    def both(states, taus):
        ref = jax.vmap(lambda s, u: jaxvm.rollout(dense, s, u, dt))(states, taus)
        return ref, jaxvm.rollout(batched, states, taus, dt), jaxvm.step(batched, states, taus[:, 0], dt)

    (ref_final, ref_traj), (final, traj), one = both(states, taus)
    for a, b in zip(jax.tree_util.tree_leaves((ref_final, ref_traj)), jax.tree_util.tree_leaves((final, traj)),
                    strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    for a, b in zip(jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[:, 0], ref_traj)),
                    jax.tree_util.tree_leaves(one), strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)

    with pytest.raises(ValueError, match="tau must have shape"):
        jaxvm.step(batched, states, taus1[:B - 1], dt)
    with pytest.raises(ValueError, match="taus of a batch"):
        jaxvm.rollout(batched, states, taus[:, :, :2], dt)
    with pytest.raises(ValueError, match="state.q must have shape"):
        jaxvm.step(batched, dataclasses.replace(states, q=states.q[:2]), taus1, dt)
    with pytest.raises(ValueError, match='impl="batched" steps a batch'):
        jaxvm.step(batched, jax.tree_util.tree_map(lambda x: x[0], states), taus1[0], dt)
    with pytest.raises(ValueError, match='impl="batched" steps rigid systems'):
        jaxvm.System.make(model, impl="batched", integrator="euler")
