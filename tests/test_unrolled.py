"""The unrolled (accelerator) formulation against the dense one, in float64.

``jaxvm.linalg.IMPLEMENTATION`` picks the formulation when a function is traced: "auto" uses the
unrolled scalar code (CRBA, RNEA, articulated-body algorithm, unrolled Cholesky) on GPUs and the
dense matrix code on the CPU, so CI (CPU) would otherwise never run the GPU path. These tests run
it eagerly (no jit: the CPU compiler is slow on large unrolled graphs) and compare.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import linalg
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


def _both(monkeypatch, fn, *args):
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "unrolled")
    a = fn(*args)
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "dense")
    b = fn(*args)
    assert a.shape == b.shape and a.dtype == b.dtype
    return np.asarray(a), np.asarray(b)


@pytest.mark.parametrize("base,parents", CASES)
def test_unrolled_matches_dense(monkeypatch, base, parents):
    rng = np.random.default_rng(sum(map(ord, base)) + 7 * len(parents))
    model = random_model(rng, base=base, parents=parents, prismatic=(1,))
    state = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv))
    vdot = jnp.asarray(rng.normal(size=model.nv))
    f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
    checks = [
        (jaxvm.mass_matrix, (model, state.q)),
        (jaxvm.bias_forces, (model, state, f_ext)),
        (jaxvm.inverse_dynamics, (model, state, vdot, f_ext)),
        (lambda m, s, a: jaxvm.inverse_dynamics(m, s, a, with_gravity=False), (model, state, vdot)),
        (jaxvm.forward_dynamics, (model, state, tau)),
        (jaxvm.forward_dynamics, (model, state, tau, f_ext)),
    ]
    for fn, args in checks:
        a, b = _both(monkeypatch, fn, *args)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_unrolled_forward_dynamics_inverts_rnea_and_differentiates(monkeypatch):
    rng = np.random.default_rng(5)
    model = random_model(rng)
    state = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv))
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "unrolled")
    vdot = jaxvm.forward_dynamics(model, state, tau)
    np.testing.assert_allclose(jaxvm.inverse_dynamics(model, state, vdot), tau, atol=1e-10)

    def loss(q):
        return jnp.sum(jaxvm.forward_dynamics(model, state.__class__(state.R, state.p, q, state.v), tau) ** 2)

    g_unrolled = jax.grad(loss)(state.q)
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "dense")
    np.testing.assert_allclose(g_unrolled, jax.grad(loss)(state.q), rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("impl", ["unrolled", "dense"])
def test_spd_solve(monkeypatch, impl):
    rng = np.random.default_rng(6)
    monkeypatch.setattr(linalg, "IMPLEMENTATION", impl)
    for n in (1, 5, 12, 24):
        A = rng.normal(size=(n, n))
        A = A @ A.T + n * np.eye(n)
        b, B = rng.normal(size=n), rng.normal(size=(n, 3))
        np.testing.assert_allclose(linalg.spd_solve(A, b), np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(linalg.spd_solve(A, B), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
        As = np.stack([A, 2 * A])
        np.testing.assert_allclose(linalg.spd_solve(As, np.stack([b, b])),
                                   np.stack([np.linalg.solve(A, b), np.linalg.solve(2 * A, b)]),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(linalg.spd_solve(A, np.stack([B, -B])), np.linalg.solve(A, np.stack([B, -B])),
                                   rtol=1e-10, atol=1e-12)
        # d/dA of b^T A^-1 b is -A^-T b b^T A^-T (lower triangle only is read: symmetrise)
        grad = jax.grad(lambda A, b=b: b @ linalg.spd_solve(0.5 * (A + A.T), b))(A)
        x = np.linalg.solve(A, b)
        np.testing.assert_allclose(grad, -np.outer(x, x), rtol=1e-8, atol=1e-12)


def test_dense_spd_solve_makes_no_lapack_call(monkeypatch):
    """jaxlib 0.10.2's batched LAPACK potrf waits on the intra-op pool; two in one program
    deadlocked on a 2-core machine (the README quickstart hung in 3 runs of 13). The dense path of
    spd_solve (the CPU default) must compile to plain array operations."""
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "dense")
    rng = np.random.default_rng(7)
    model = random_model(rng)
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), random_state(rng, model))
    fd = jax.jit(jax.vmap(lambda s: jaxvm.forward_dynamics(model, s, jnp.ones(model.nv))))
    text = fd.lower(states).as_text()
    assert "lapack" not in text.lower() and "cholesky" not in text.lower()


def test_implementation_switch_rejects_unknown(monkeypatch):
    monkeypatch.setattr(linalg, "IMPLEMENTATION", "fast")
    with pytest.raises(ValueError, match="IMPLEMENTATION"):
        linalg.use_unrolled()
