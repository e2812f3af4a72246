"""jaxvm.dynamics by module: the two implementations against each other, the tree traversals,
the ``impl`` option and the trace-time shape checks of the public functions (float64).

The oracle cross-checks (MuJoCo, Pinocchio, closed forms) are in test_mujoco, test_pinocchio and
test_closed_forms; they run the CPU default, ``impl="dense"``. Here the ``"unrolled"``
implementation (the accelerator default) runs on the CPU, eagerly (no jit: the CPU compiler is
slow on large unrolled graphs), against the dense one.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import hydro, kinematics
from jaxvm.presets import marine
from tests.helpers import random_model, random_state

CASES = [
    ("SE3", (None, 0, 1, 2, 3, 4)),
    ("SE3", (None, 0, 0, 1, 2, None)),  # a tree with two branches off the base
    ("SO3", (None, 0, 1)),
    ("SE2", (None, 0, 1)),
    ("SE2_nonholonomic", (None, 0, 1)),
    ("Schoenflies", (None, 0)),
    ("T1", (None, 0)),
    ("fixed", (None, 0, 1, 2)),
]


def _case(base, parents):
    rng = np.random.default_rng(sum(map(ord, base)) + 7 * len(parents))
    model = random_model(rng, base=base, parents=parents, prismatic=(1,))
    state = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv))
    vdot = jnp.asarray(rng.normal(size=model.nv))
    f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
    return model, state, tau, vdot, f_ext


def _checks(model, state, tau, vdot, f_ext):
    return [
        (jaxvm.mass_matrix, (model, state.q)),
        (jaxvm.bias_forces, (model, state, f_ext)),
        (jaxvm.inverse_dynamics, (model, state, vdot, f_ext)),
        (lambda m, s, a, impl: jaxvm.inverse_dynamics(m, s, a, with_gravity=False, impl=impl), (model, state, vdot)),
        (jaxvm.forward_dynamics, (model, state, tau)),
        (jaxvm.forward_dynamics, (model, state, tau, f_ext)),
        (jaxvm.gravity, (model, state.g0b, state.q)),
        (jaxvm.dynamics.kinetic_energy, (model, state)),
    ]


@pytest.mark.parametrize("base,parents", CASES)
def test_unrolled_matches_dense(base, parents):
    model, state, tau, vdot, f_ext = _case(base, parents)
    for fn, args in _checks(model, state, tau, vdot, f_ext):
        a, b = fn(*args, impl="unrolled"), fn(*args, impl="dense")
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("base,parents", CASES)
def test_dense_scan_over_levels_matches_level_by_level(monkeypatch, base, parents):
    """Deep trees are traversed by lax.scan over their levels (kinematics.SCAN_DEPTH): the same
    numbers as the level-by-level traversal, here forced on small trees."""
    model, state, tau, vdot, f_ext = _case(base, parents)
    for fn, args in _checks(model, state, tau, vdot, f_ext):
        b = fn(*args, impl="dense")
        monkeypatch.setattr(kinematics, "SCAN_DEPTH", 0)
        a = jax.jit(lambda *x, fn=fn: fn(*x, impl="dense"))(*args)
        monkeypatch.setattr(kinematics, "SCAN_DEPTH", 8)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_forward_dynamics_inverts_rnea_and_differentiates_on_both_implementations():
    rng = np.random.default_rng(5)
    model = random_model(rng)
    state = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv))
    vdot = jaxvm.forward_dynamics(model, state, tau, impl="unrolled")
    np.testing.assert_allclose(jaxvm.inverse_dynamics(model, state, vdot, impl="unrolled"), tau, atol=1e-10)

    def loss(q, impl):
        return jnp.sum(jaxvm.forward_dynamics(model, state.__class__(state.R, state.p, q, state.v), tau,
                                              impl=impl) ** 2)

    np.testing.assert_allclose(jax.grad(loss)(state.q, "unrolled"), jax.grad(loss)(state.q, "dense"),
                               rtol=1e-8, atol=1e-9)


def test_gradient_through_the_scanned_traversal(monkeypatch):
    """Gradients through the lax.scan traversal (padded levels read finite rows) equal those of
    the level-by-level one, on a tree with levels of different widths."""
    model, state, tau, _, _ = _case("SE3", (None, 0, 0, 1, 2, None))

    def loss(q):
        return jnp.sum(jaxvm.forward_dynamics(model, state.__class__(state.R, state.p, q, state.v), tau,
                                              impl="dense") ** 2)

    g = jax.grad(loss)(state.q)
    monkeypatch.setattr(kinematics, "SCAN_DEPTH", 0)
    g_scan = jax.grad(loss)(state.q)
    assert np.all(np.isfinite(g_scan))
    np.testing.assert_allclose(g_scan, g, rtol=1e-10, atol=1e-12)


def test_impl_is_a_static_value_jit_sees():
    """``impl`` selects the implementation per call, under one jit each (no global)."""
    model, state, tau, _, _ = _case("SE3", (None, 0, 1))
    fd = jax.jit(jaxvm.forward_dynamics, static_argnames="impl")
    a, b = fd(model, state, tau, impl="unrolled"), fd(model, state, tau, impl="dense")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(fd(model, state, tau, impl="auto"), b)  # the CPU resolves "auto" to dense


@pytest.mark.parametrize("fn", ["mass_matrix", "bias_forces", "inverse_dynamics", "forward_dynamics",
                                "gravity", "coriolis_matrix", "kinetic_energy", "total_energy",
                                "hydro.forward_dynamics", "hydro.inverse_dynamics"])
def test_unknown_impl_is_an_error_naming_it(fn):
    model, state, tau, vdot, f_ext = _case("SE3", (None, 0))
    h = hydro.build(model)
    calls = {
        "mass_matrix": lambda impl: jaxvm.mass_matrix(model, state.q, impl=impl),
        "bias_forces": lambda impl: jaxvm.bias_forces(model, state, impl=impl),
        "inverse_dynamics": lambda impl: jaxvm.inverse_dynamics(model, state, vdot, impl=impl),
        "forward_dynamics": lambda impl: jaxvm.forward_dynamics(model, state, tau, impl=impl),
        "gravity": lambda impl: jaxvm.gravity(model, state.g0b, state.q, impl=impl),
        "coriolis_matrix": lambda impl: jaxvm.coriolis_matrix(model, state.q, state.v, impl=impl),
        "kinetic_energy": lambda impl: jaxvm.dynamics.kinetic_energy(model, state, impl=impl),
        "total_energy": lambda impl: jaxvm.dynamics.total_energy(model, state, impl=impl),
        "hydro.forward_dynamics": lambda impl: hydro.forward_dynamics(model, h, state, tau, impl=impl),
        "hydro.inverse_dynamics": lambda impl: hydro.inverse_dynamics(model, h, state, vdot, impl=impl),
    }
    with pytest.raises(ValueError, match=r"impl must be one of \('auto', 'dense', 'unrolled'\), got 'fast'"):
        calls[fn]("fast")


def test_hydro_dynamics_on_both_implementations():
    """The hydrodynamic wrenches are written once; forward and inverse dynamics agree across the
    implementations and invert each other (BlueROV2 + arm, inertia box, accelerating current)."""
    rng = np.random.default_rng(3)
    model, h = marine.bluerov2_alpha5(jnp.float64)
    h = dataclasses.replace(h, viscosity=jnp.asarray(1e-3), inertia_box=True)
    s = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv) * 20)
    kw = dict(current=jnp.array([0.3, 0.1, -0.2]), current_rate=jnp.array([0.05, -0.02, 0.01]))
    fd = {impl: hydro.forward_dynamics(model, h, s, tau, **kw, impl=impl) for impl in ("dense", "unrolled")}
    np.testing.assert_allclose(fd["unrolled"], fd["dense"], rtol=1e-12, atol=1e-12)
    for impl in ("dense", "unrolled"):
        np.testing.assert_allclose(hydro.inverse_dynamics(model, h, s, fd[impl], **kw, impl=impl), tau,
                                   rtol=1e-10, atol=1e-10)


# -- trace-time shape checks (issue 21.5): each of these returned wrong numbers or failed deep in JAX
def _shape_model():
    rng = np.random.default_rng(11)
    model = random_model(rng, parents=(None, 0, 1))  # SE3 base, nv = 9
    return model, random_state(rng, model)


def _with(state, **kw):
    return dataclasses.replace(state, **kw)


def _bad_calls():
    model, s = _shape_model()
    nv, n = model.nv, model.n
    tau, vdot = jnp.zeros(nv), jnp.zeros(nv)
    h = hydro.build(model)
    return [
        ("fd v one short", lambda: jaxvm.forward_dynamics(model, _with(s, v=s.v[:-1]), tau),
         r"forward_dynamics: state.v must have shape \(9,\), got \(8,\)"),
        ("fd v one long", lambda: jaxvm.forward_dynamics(model, _with(s, v=jnp.zeros(nv + 1)), tau),
         r"forward_dynamics: state.v must have shape \(9,\), got \(10,\)"),
        ("fd tau (1, nv)", lambda: jaxvm.forward_dynamics(model, s, jnp.zeros((1, nv))),
         r"forward_dynamics: tau must have shape \(9,\), got \(1, 9\)"),
        ("fd tau one short", lambda: jaxvm.forward_dynamics(model, s, jnp.zeros(nv - 1)),
         r"forward_dynamics: tau must have shape \(9,\), got \(8,\)"),
        ("fd q wrong length", lambda: jaxvm.forward_dynamics(model, _with(s, q=jnp.zeros(n + 1)), tau),
         r"forward_dynamics: state.q must have shape \(3,\), got \(4,\)"),
        ("fd R not 3x3", lambda: jaxvm.forward_dynamics(model, _with(s, R=jnp.eye(4)), tau),
         r"forward_dynamics: state.R must have shape \(3, 3\), got \(4, 4\)"),
        ("fd f_ext (n, 6)", lambda: jaxvm.forward_dynamics(model, s, tau, jnp.zeros((n, 6))),
         r"forward_dynamics: f_ext must have shape \(4, 6\), got \(3, 6\)"),
        ("id vdot one short", lambda: jaxvm.inverse_dynamics(model, s, vdot[:-1]),
         r"inverse_dynamics: vdot must have shape \(9,\), got \(8,\)"),
        ("id v one short", lambda: jaxvm.inverse_dynamics(model, _with(s, v=s.v[:-1]), vdot),
         r"inverse_dynamics: state.v must have shape \(9,\), got \(8,\)"),
        ("bias v one long", lambda: jaxvm.bias_forces(model, _with(s, v=jnp.zeros(nv + 1))),
         r"bias_forces: state.v must have shape \(9,\), got \(10,\)"),
        ("M q wrong length", lambda: jaxvm.mass_matrix(model, jnp.zeros(n - 1)),
         r"mass_matrix: q must have shape \(3,\), got \(2,\)"),
        ("M q batched", lambda: jaxvm.mass_matrix(model, jnp.zeros((2, n))),
         r"mass_matrix: q must have shape \(3,\), got \(2, 3\)"),
        ("C v one short", lambda: jaxvm.coriolis_matrix(model, s.q, s.v[:-1]),
         r"coriolis_matrix: v must have shape \(9,\), got \(8,\)"),
        ("gravity q wrong length", lambda: jaxvm.gravity(model, s.g0b, jnp.zeros(n + 1)),
         r"gravity: q must have shape \(3,\), got \(4,\)"),
        ("gravity g0b 3x3", lambda: jaxvm.gravity(model, jnp.eye(3), s.q),
         r"gravity: g0b must have shape \(4, 4\), got \(3, 3\)"),
        ("kinetic energy v one short", lambda: jaxvm.dynamics.kinetic_energy(model, _with(s, v=s.v[:-1])),
         r"kinetic_energy: state.v must have shape \(9,\), got \(8,\)"),
        ("dM/dq q wrong length", lambda: jaxvm.dynamics.mass_matrix_derivatives(model, jnp.zeros(n + 1)),
         r"mass_matrix_derivatives: q must have shape \(3,\), got \(4,\)"),
        ("hydro fd v one short", lambda: hydro.forward_dynamics(model, h, _with(s, v=s.v[:-1]), tau),
         r"forward_dynamics: state.v must have shape \(9,\), got \(8,\)"),
        ("hydro fd current (2,)", lambda: hydro.forward_dynamics(model, h, s, tau, current=jnp.zeros(2)),
         r"hydro.forward_dynamics: current must have shape \(3,\), got \(2,\)"),
        ("hydro id vdot one short", lambda: hydro.inverse_dynamics(model, h, s, vdot[:-1]),
         r"inverse_dynamics: vdot must have shape \(9,\), got \(8,\)"),
        ("hydro generalized_forces (n, 6)",
         lambda: hydro.generalized_forces(model, s, jnp.zeros((n, 6))),
         r"hydro.generalized_forces: wrenches must have shape \(4, 6\), got \(3, 6\)"),
    ]


@pytest.mark.parametrize("case", range(len(_bad_calls())), ids=[c[0] for c in _bad_calls()])
def test_wrong_shapes_are_errors_naming_the_argument(case):
    name, call, match = _bad_calls()[case]
    with pytest.raises(ValueError, match=match):
        call()


def test_shape_checks_hold_under_jit_and_vmap():
    """Shapes are checked when traced: under vmap the per-example shape is checked."""
    model, s = _shape_model()
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), s)
    fd = jax.vmap(lambda st, t: jaxvm.forward_dynamics(model, st, t))
    assert fd(batch, jnp.zeros((2, model.nv))).shape == (2, model.nv)
    with pytest.raises(ValueError, match=r"tau must have shape \(9,\), got \(8,\)"):
        jax.jit(fd)(batch, jnp.zeros((2, model.nv - 1)))


def test_a_state_of_the_wrong_type_is_a_type_error():
    model, s = _shape_model()
    with pytest.raises(TypeError, match="state must be a jaxvm.State, got tuple"):
        jaxvm.forward_dynamics(model, (s.R, s.p, s.q, s.v), jnp.zeros(model.nv))


def test_batched_forward_dynamics_matches_dense_and_checks_shapes():
    """``forward_dynamics_batched`` (the batch-innermost implementation, kinematics.BatchedOps)
    equals ``jax.vmap`` of the dense forward dynamics on a branched tree on SE(3) and on a screw
    (helical) base, with f_ext, to 1e-12; bad shapes name the argument."""
    for base, parents in [CASES[1], ("helical", (None, 0))]:
        rng = np.random.default_rng(len(parents) + sum(map(ord, base)))
        model = random_model(rng, base=base, parents=parents, prismatic=(1,))
        states = [random_state(rng, model) for _ in range(3)]
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
        tau = jnp.asarray(rng.normal(size=(3, model.nv)))
        f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
        ref, out = jax.jit(lambda b, t, f, m=model: (
            jax.vmap(lambda s, u: jaxvm.forward_dynamics(m, s, u, f, impl="dense"))(b, t),
            jaxvm.dynamics.forward_dynamics_batched(m, b, t, f)))(batch, tau, f_ext)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12, err_msg=f"{base} {parents}")
    # gradient (a chain on SE(3) through its joint angles, rates and torques) against central differences
    def loss(q, v, t):
        return jnp.sum(jnp.sin(jaxvm.dynamics.forward_dynamics_batched(model, dataclasses.replace(batch, q=q, v=v), t)))

    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))
    _, g = vg(batch.q, batch.v, tau)
    d = [jnp.asarray(rng.normal(size=x.shape)) for x in (batch.q, batch.v, tau)]
    eps = 1e-6
    plus = vg(*(x + eps * dx for x, dx in zip((batch.q, batch.v, tau), d, strict=True)))[0]
    minus = vg(*(x - eps * dx for x, dx in zip((batch.q, batch.v, tau), d, strict=True)))[0]
    fd, an = float(plus - minus) / (2 * eps), float(sum(jnp.sum(a * b) for a, b in zip(g, d, strict=True)))
    assert abs(fd - an) < 1e-7 * max(abs(fd), 1.0), (fd, an)
    with pytest.raises(ValueError, match=r"forward_dynamics_batched: tau must have shape \(3, "):
        jaxvm.dynamics.forward_dynamics_batched(model, batch, tau[:2])
    with pytest.raises(ValueError, match=r"state.v must have shape \(3, "):
        jaxvm.dynamics.forward_dynamics_batched(model, dataclasses.replace(batch, v=batch.v[:, :1]), tau)
    with pytest.raises(ValueError, match=r"a batched state.R must have shape \(B, 3, 3\)"):
        jaxvm.dynamics.forward_dynamics_batched(model, states[0], tau[0])
