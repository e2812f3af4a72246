"""jaxvm.linalg by module: the SPD solves of both implementations at every size (no LAPACK call),
and the one check of the ``impl`` option (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import linalg
from tests.helpers import random_model, random_state


@pytest.mark.parametrize("impl", ["unrolled", "dense"])
def test_spd_solve(impl):
    rng = np.random.default_rng(6)
    def solve(A, b):
        return linalg.spd_solve(A, b, impl=impl)

    # above UNROLL_MAX the unrolled impl is the dense one: n = 25 checks the switch, and the dense
    # case covers the larger sizes
    for n in (1, 5, 12, 24, 25, 32) if impl == "dense" else (1, 5, 12, 24, 25):
        A = rng.normal(size=(n, n))
        A = A @ A.T + n * np.eye(n)
        b, B = rng.normal(size=n), rng.normal(size=(n, 3))
        np.testing.assert_allclose(solve(A, b), np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(solve(A, B), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
        As = np.stack([A, 2 * A])
        np.testing.assert_allclose(solve(As, np.stack([b, b])),
                                   np.stack([np.linalg.solve(A, b), np.linalg.solve(2 * A, b)]),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(solve(A, np.stack([B, -B])), np.linalg.solve(A, np.stack([B, -B])),
                                   rtol=1e-10, atol=1e-12)
        # d/dA of b^T A^-1 b is -A^-T b b^T A^-T (lower triangle only is read: symmetrise)
        grad = jax.grad(lambda A, b=b: b @ solve(0.5 * (A + A.T), b))(A)
        x = np.linalg.solve(A, b)
        np.testing.assert_allclose(grad, -np.outer(x, x), rtol=1e-8, atol=1e-12)


def test_spd_solve_of_size_zero():
    for impl in ("dense", "unrolled"):
        assert linalg.spd_solve(jnp.zeros((0, 0)), jnp.zeros(0), impl=impl).shape == (0,)
        assert linalg.spd_solve(jnp.zeros((0, 0)), jnp.zeros((0, 2)), impl=impl).shape == (0, 2)


def _lowered_text(fn, *args):
    return jax.jit(fn).lower(*args).as_text().lower()


@pytest.mark.parametrize("n", [12, 25, 40])
def test_spd_solve_makes_no_lapack_call_at_any_size(n):
    """jaxlib's batched LAPACK potrf waits on the intra-op pool it runs on; two in one program
    deadlocked on a 2-core machine. No size of spd_solve may reach it, on either implementation."""
    A = jnp.eye(n)[None].repeat(4, 0)
    b = jnp.ones((4, n))
    for impl in ("dense", "unrolled"):
        text = _lowered_text(lambda A, b, impl=impl: linalg.spd_solve(A, b, impl=impl), A, b)
        assert "lapack" not in text and "cholesky" not in text and "custom_call" not in text, impl


@pytest.mark.parametrize("joints", [6, 25])
def test_forward_dynamics_makes_no_lapack_call(joints):
    """Batched forward dynamics (the rollouts' hot path) compiles to plain array operations, also
    above linalg.UNROLL_MAX (a 25-joint chain on a free base: nv = 31)."""
    rng = np.random.default_rng(7)
    model = random_model(rng, parents=(None,) + tuple(range(joints - 1)), prismatic=())
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), random_state(rng, model))
    fd = jax.vmap(lambda s: jaxvm.forward_dynamics(model, s, jnp.ones(model.nv), impl="dense"))
    text = _lowered_text(fd, states)
    assert "lapack" not in text and "cholesky" not in text and "custom_call" not in text


def test_resolve_impl():
    assert linalg.resolve_impl("dense") == "dense"
    assert linalg.resolve_impl("unrolled") == "unrolled"
    assert linalg.resolve_impl("auto") == ("dense" if jax.default_backend() == "cpu" else "unrolled")
    for bad in ("fast", "Dense", "", None, 1):
        with pytest.raises(ValueError, match=r"impl must be one of \('auto', 'dense', 'unrolled'\)"):
            linalg.resolve_impl(bad)


def test_no_global_implementation_switch():
    """The implementation is an argument, not module state or an environment variable."""
    assert not hasattr(linalg, "IMPLEMENTATION") and not hasattr(linalg, "use_unrolled")
    import inspect
    for mod in (jaxvm.linalg, jaxvm.dynamics, jaxvm.kinematics, jaxvm.hydro):
        assert "JAXVM_IMPL" not in inspect.getsource(mod)
