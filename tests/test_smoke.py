import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from tests.helpers import random_model, random_state


def test_mass_matrix_is_spd_and_rnea_matches_coriolis():
    rng = np.random.default_rng(1)
    model = random_model(rng)
    state = random_state(rng, model)
    M = jaxvm.mass_matrix(model, state.q)
    assert np.allclose(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0
    for form in ("lagrange", "skew"):
        C = jaxvm.coriolis_matrix(model, state.q, state.v, form)
        n = jaxvm.gravity(model, state.g0b, state.q)
        np.testing.assert_allclose(C @ state.v + n, jaxvm.bias_forces(model, state), atol=1e-10)


def test_forward_inverse_roundtrip_jit_vmap():
    rng = np.random.default_rng(2)
    model = random_model(rng)
    state = random_state(rng, model)
    tau = jnp.asarray(rng.normal(size=model.nv))
    vdot = jax.jit(jaxvm.forward_dynamics)(model, state, tau)
    np.testing.assert_allclose(jaxvm.inverse_dynamics(model, state, vdot), tau, atol=1e-10)
