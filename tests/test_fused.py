"""jaxvm.fused: the fused RKMK4 kernel computes the same steps as jaxvm.step (float64).

The scalar step is run eagerly against jaxvm.step for several base groups (jaxvm.step itself is
validated against MuJoCo's RK4 and Pinocchio in test_mujoco/test_pinocchio); the Pallas plumbing
(field split, padding, baked constants, custom VJP) runs in the Pallas interpreter on a small model.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import fused
from jaxvm import linalg as la
from tests.helpers import random_model, random_state


def _scalars(x):
    return tuple(jnp.asarray(e) for e in np.asarray(x).reshape(-1))


@pytest.mark.parametrize("base", ["SE3", "SO3", "SE2", "fixed"])
def test_scalar_step_equals_jaxvm_step(base):
    rng = np.random.default_rng(7)
    model = random_model(rng, base=base, parents=(None, 0, 0), prismatic=(1,))
    state = random_state(rng, model, speed=1.5)
    tau = jnp.asarray(rng.normal(size=model.nv))
    ref = jaxvm.step(jaxvm.System.make(model), state, tau, 2e-2)
    R = _scalars(state.R)
    with la.baked_constants():
        R1, p1, q1, v1 = fused.rkmk4_step_scalars(
            fused.constant_model(model), (R[0:3], R[3:6], R[6:9]), _scalars(state.p), _scalars(state.q),
            _scalars(state.v), _scalars(tau), 2e-2)
    got = lambda xs: np.array([float(x) for x in xs])  # noqa: E731
    np.testing.assert_allclose(got(sum(R1, ())), np.asarray(ref.R).reshape(-1), atol=1e-13)
    np.testing.assert_allclose(got(p1), ref.p, atol=1e-13)
    np.testing.assert_allclose(got(q1), ref.q, atol=1e-13)
    np.testing.assert_allclose(got(v1), ref.v, atol=1e-12)


def test_pallas_rollout_matches_and_differentiates():
    rng = np.random.default_rng(3)
    model = random_model(rng, base="T1", parents=(None,), prismatic=())
    B, steps, dt = 6, 3, 1e-2  # B not a multiple of the block: padding is exercised
    states = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[random_state(rng, model) for _ in range(B)])
    taus = jnp.asarray(rng.normal(size=(B, model.nv)))
    # one interpreted call gives the final states and, through the custom VJP (backward by the
    # unfused rollout), a gradient that is checked against central differences of the XLA path
    def fused_loss(u):
        out = fused.rollout(model, states, u, dt, steps, block=4, interpret=True, unroll=2)  # 3 = 2 + 1 steps
        return jnp.sum(out.v ** 2), out

    (_, out), g = jax.value_and_grad(fused_loss, has_aux=True)(taus)
    ref = fused.rollout(model, states, taus, dt, steps, backend="xla")
    one = jaxvm.rollout(jaxvm.System.make(model), jax.tree_util.tree_map(lambda x: x[2], states),
                        jnp.tile(taus[2], (steps, 1)), dt)[0]
    for a, b in ((out.q, ref.q), (out.v, ref.v), (out.p, ref.p), (out.R, ref.R)):
        np.testing.assert_allclose(a, b, atol=1e-13)
    np.testing.assert_allclose(out.v[2], one.v, atol=1e-13)
    xla_loss = lambda u: jnp.sum(fused.rollout(model, states, u, dt, steps, backend="xla").v ** 2)  # noqa: E731
    e = jnp.zeros_like(taus).at[1, 0].set(1e-6)
    np.testing.assert_allclose(g[1, 0], (xla_loss(taus + e) - xla_loss(taus - e)) / 2e-6, rtol=1e-6)


def test_traced_model_is_refused():
    rng = np.random.default_rng(0)
    model = random_model(rng, base="T1", parents=(None,), prismatic=())
    states = jax.tree_util.tree_map(lambda x: x[None], random_state(rng, model))
    with pytest.raises(ValueError, match="concrete model"):
        jax.jit(lambda m: fused.rollout(m, states, jnp.zeros(model.nv), 1e-2, 2).v)(model)
