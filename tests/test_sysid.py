"""jaxvm.sysid: the regressor against the RNEA and Pinocchio, the parametrisations, the shooting
loss' gradient, recovery on small noiseless problems, the predicted errors of an experiment, the
fitted-parameter files and the CLI."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm.presets import marine
from jaxvm.sysid import __main__ as cli
from jaxvm.sysid import design, fitted, inertial, record, shooting
from tests import helpers


def _small_model(rng):
    return helpers.random_model(rng, parents=(None, 0, 1), prismatic=(1,))


def test_regressor_is_the_rnea_and_pinocchios_regressor():
    """Y pi == inverse_dynamics (1e-10); Y == Pinocchio's computeJointTorqueRegressor with its
    joint-frame parameters mapped to the jaxvm body frames (1e-10)."""
    import pinocchio as pin

    from tests.pinocchio_model import to_pinocchio

    rng = np.random.default_rng(0)
    model = _small_model(rng)
    state = helpers.random_state(rng, model)
    vdot = rng.normal(size=model.nv)
    Y = np.asarray(jax.jit(lambda s, a: inertial.regressor(model, s, a))(state, vdot))
    pi = np.asarray(inertial.model_parameters(model))
    tau = np.asarray(jaxvm.inverse_dynamics(model, state, vdot))
    np.testing.assert_allclose(Y @ pi, tau, rtol=0, atol=1e-10 * max(1.0, np.abs(tau).max()))

    ps = to_pinocchio(model)
    Yp = np.array(pin.computeJointTorqueRegressor(ps.model, ps.model.createData(), ps.configuration(state),
                                                  np.asarray(state.v), vdot))
    blocks = []
    for i, jid in enumerate(ps.joint_ids):
        g = ps.body_from_joint(i).inverse()  # pose of the Pinocchio joint frame in jaxvm body frame i
        T = jax.jacfwd(lambda x, g=g: inertial.transform_parameters(x, g.rotation, g.translation))(jnp.zeros(10))
        blocks.append(Yp[:, 10 * (jid - 1):10 * jid] @ np.asarray(T))
    np.testing.assert_allclose(np.concatenate(blocks, 1), Y, rtol=0, atol=1e-10 * np.abs(Y).max())


def test_base_parameters_and_least_squares_recover_a_noiseless_model():
    """From exact torques at random samples, least squares recovers every identifiable
    combination to 1e-8 and leaves the null space at the prior; the null space of Y is exactly
    what beta removes."""
    rng = np.random.default_rng(1)
    model = _small_model(rng)
    N = 40
    states = jax.vmap(lambda R, p, q, v: jaxvm.State(R=R, p=p, q=q, v=v))(
        jnp.asarray(np.stack([helpers.random_rotation(rng) for _ in range(N)])), jnp.asarray(rng.normal(size=(N, 3))),
        jnp.asarray(rng.normal(size=(N, model.n))), jnp.asarray(rng.normal(size=(N, model.nv))))
    vdots = jnp.asarray(rng.normal(size=(N, model.nv)))
    Y = np.asarray(inertial.stacked_regressor(model, states, vdots))
    pi = np.asarray(inertial.model_parameters(model))
    tau = Y @ pi
    independent, beta = inertial.base_parameters(Y)
    r = len(independent)
    assert 0 < r < pi.size  # revolute axes and the prismatic joint make some directions unidentifiable
    prior = pi * rng.uniform(0.5, 1.5, pi.size)
    est = inertial.least_squares(Y, tau, prior=prior)
    np.testing.assert_allclose(beta @ est, beta @ pi, rtol=1e-8, atol=1e-10)
    _, s, Vt = np.linalg.svd(Y.reshape(-1, pi.size))
    null = Vt[r:].T
    assert s[r] < 1e-9 * s[0]
    np.testing.assert_allclose(beta @ null, 0, atol=1e-8)
    # the estimate moved only within the identifiable directions from the prior
    np.testing.assert_allclose(null.T @ (est - prior), 0, atol=1e-8)


def test_filtered_regression_is_exact_on_a_mujoco_record():
    """On a noiseless MuJoCo C record (the base wrench held in the body frame, as recorded), the
    Hann-filtered momentum form of eq. 2.14 holds to 1e-5 of the filtered forces, and its least
    squares recovers every base parameter: the nonzero ones to 1e-4 relative, the zero ones to
    1e-2 of the body's m rho^2 (rho its radius of gyration about its origin), with either
    weighting."""
    model, _ = marine.bluerov2_alpha5(dtype=jnp.float64)
    rec = record.simulate_mujoco(model, 1.0, sample_dt=0.001, seed=1)
    pi = np.asarray(inertial.model_parameters(model))
    Y, F = inertial.filtered_regression(model, rec, 100, 2)
    np.testing.assert_allclose(Y @ pi, F, rtol=0, atol=1e-5 * np.abs(F).max())
    for weighting in inertial.WEIGHTINGS:
        res = inertial.fit_regression(model, Y, F, weighting)
        bt, be = res.base(pi), res.base()
        body = res.independent // 10
        scale = np.asarray([0.5 * (pi[10 * k + 4] + pi[10 * k + 6] + pi[10 * k + 9]) for k in body])
        nonzero = np.abs(bt) > 1e-9 * scale
        np.testing.assert_allclose(be[nonzero], bt[nonzero], rtol=1e-4)
        np.testing.assert_array_less(np.abs(be[~nonzero]), 1e-2 * scale[~nonzero])
        assert np.all(res.base_std > 0) and res.base_std.shape == be.shape
    # identify is filtered_regression + fit_regression (default weighting: rms)
    np.testing.assert_allclose(inertial.identify(model, rec, width=100, grid=2).pi,
                               inertial.fit_regression(model, Y, F).pi, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="weighting must be one of"):
        inertial.identify(model, rec, width=100, grid=2, weighting="equal")


def test_generalised_least_squares_is_the_closed_form_gls_and_exact_without_noise():
    """residual_whitening whitens a residual (T Sigma T^T = 1 for its covariance Sigma); with
    T^T T = Sigma^-1 of a known Sigma, least_squares(whitening=T) is the closed-form GLS
    (sum_k Y_k^T W Y_k)^-1 sum_k Y_k^T W tau_k to 1e-10; the feasible GLS from the data is
    within 5 % of the known-Sigma GLS' error from it and better than the RMS scaling on strongly correlated
    errors, and exact (1e-10) on noiseless equations."""
    rng = np.random.default_rng(4)
    N, nv, P = 4000, 4, 6
    Y = rng.normal(size=(N, nv, P)) * np.array([1.0, 3.0, 0.1, 1.0])[None, :, None]
    pi = rng.normal(size=P)
    # errors: one common source in all coordinates (as the noise of v enters through M(q) v) plus a little more
    common = rng.normal(size=(N, 1)) * np.array([1.0, 2.0, 0.1, -1.0])[None]
    e = 0.05 * (common + 0.05 * rng.normal(size=(N, nv)))
    tau = Y @ pi + e
    Sigma = 0.05 ** 2 * (np.outer([1.0, 2.0, 0.1, -1.0], [1.0, 2.0, 0.1, -1.0]) + 0.05 ** 2 * np.eye(nv))
    T = inertial.residual_whitening(e)
    np.testing.assert_allclose(T @ np.cov(e.T, bias=True) @ T.T, np.eye(nv), atol=1e-6)
    W = np.linalg.inv(Sigma)
    closed = np.linalg.solve(np.einsum("kap,ab,kbq->pq", Y, W, Y), np.einsum("kap,ab,kb->p", Y, W, tau))
    L = np.linalg.cholesky(W)
    np.testing.assert_allclose(inertial.least_squares(Y, tau, whitening=L.T), closed, rtol=0, atol=1e-10)
    est, T_fit = inertial.generalised_least_squares(Y, tau)
    err_gls, err_rms = np.abs(est - pi).max(), np.abs(inertial.least_squares(Y, tau) - pi).max()
    assert np.abs(est - closed).max() < 0.05 * np.abs(closed - pi).max()
    assert err_gls < 0.2 * err_rms
    exact, _ = inertial.generalised_least_squares(Y, Y @ pi)
    np.testing.assert_allclose(exact, pi, rtol=0, atol=1e-10)
    # a coordinate without residual (a fixed base's zero rows) keeps the whitening finite
    Y0 = Y.copy()
    Y0[:, 2] = 0.0
    exact0, T0 = inertial.generalised_least_squares(Y0, Y0 @ pi)
    assert np.all(np.isfinite(T0))
    np.testing.assert_allclose(exact0, pi, rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="whitening must be a finite"):
        inertial.least_squares(Y, tau, whitening=np.eye(3))
    with pytest.raises(ValueError, match="residual must be"):
        inertial.residual_whitening(e[:, 0])
    with pytest.raises(ValueError, match="iterations must be a positive int"):
        inertial.generalised_least_squares(Y, tau, iterations=0)


def test_simulate_mujoco_per_coordinate_excitation():
    """Per-coordinate amplitudes and per-joint loop bandwidths: equal values give the record of
    the scalar arguments; a larger amplitude on one joint changes its commanded force; bad shapes
    are rejected with the argument's name."""
    model, _ = marine.bluerov2_alpha5(dtype=jnp.float64)
    a = record.simulate_mujoco(model, 0.2, sample_dt=0.001, seed=2)
    b = record.simulate_mujoco(model, 0.2, sample_dt=0.001, seed=2, amplitude=[3.0] * model.nv,
                               f_max=[1.5] * model.nv, joint_amplitude=[3.0] * model.n,
                               joint_bandwidth=[0.5] * model.n)
    for f in record.FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    c = record.simulate_mujoco(model, 0.2, sample_dt=0.001, seed=2, joint_amplitude=[9.0, 3.0, 3.0, 3.0])
    np.testing.assert_array_equal(c.tau[0, :model.m + 1] != a.tau[0, :model.m + 1],
                                  [False] * model.m + [True])  # the first command: feed-forward of joint 1 only
    with pytest.raises(ValueError, match="joint_amplitude must be"):
        record.simulate_mujoco(model, 0.2, sample_dt=0.001, joint_amplitude=[1.0, 2.0])
    with pytest.raises(ValueError, match="f_max must exceed"):
        record.simulate_mujoco(model, 0.2, sample_dt=0.001, f_max=0.05)


def test_parametrisations_round_trip_and_stay_physical():
    rng = np.random.default_rng(2)
    model = _small_model(rng)
    pi = inertial.parameters_from_inertia(model.inertia)
    np.testing.assert_allclose(inertial.inertia_from_parameters(pi), model.inertia, atol=1e-15)
    theta = inertial.pseudo_inertia_inverse(pi)
    np.testing.assert_allclose(inertial.pseudo_inertia_parameters(theta), pi, rtol=0, atol=1e-12)
    # any numbers give a physical body: positive mass, positive-definite inertia about the CoM, triangle inequality
    for I6 in np.asarray(inertial.inertia_from_parameters(inertial.pseudo_inertia_parameters(
            2 * rng.normal(size=(20, 10))))):
        m, com, J = jaxvm.model.inertia_parameters(I6)
        e = np.linalg.eigvalsh(J)
        assert m > 0 and e.min() > 0 and e[0] + e[1] >= e[2] * (1 - 1e-12)
    bad = np.asarray(pi[1]).copy()
    bad[4] = bad[6] + bad[9] + 1.0  # I_xx above I_yy + I_zz: no mass density has it
    with pytest.raises(ValueError, match="positive definite"):
        inertial.pseudo_inertia_inverse(bad)
    A = rng.normal(size=(6, 6))
    A = A @ A.T + 0.1 * np.eye(6)
    np.testing.assert_allclose(inertial.spd(inertial.spd_inverse(A), 6), A, atol=1e-12)
    with pytest.raises(ValueError, match="positive definite"):
        inertial.spd_inverse(-A)
    # the hydrodynamic parametrisation reproduces its guess; the fitted file loads back
    m2, hyd = marine.bluerov2_heavy(dtype=jnp.float64)
    b = m2.body_names[0]
    spec = shooting.Parametrisation(added_mass=(b,), drag_quadratic=(b,), inertia=(b,))
    th, sc = shooting.initial_parameters(m2, hyd, spec)
    m3, h3 = shooting.apply(m2, hyd, spec, th, sc)
    np.testing.assert_allclose(h3.added_mass, hyd.added_mass, atol=1e-12)
    np.testing.assert_allclose(h3.drag_quadratic, hyd.drag_quadratic, atol=1e-12)
    np.testing.assert_allclose(m3.inertia, m2.inertia, atol=1e-12)
    spec_full = dataclasses.replace(spec, added_mass_form="full")
    th, sc = shooting.initial_parameters(m2, hyd, spec_full)
    np.testing.assert_allclose(shooting.apply(m2, hyd, spec_full, th, sc)[1].added_mass, hyd.added_mass, atol=1e-6)
    doubled = dataclasses.replace(hyd, added_mass=2 * hyd.added_mass)
    blob = fitted.collect(m2, doubled, {"added_mass": (b,), "inertia": (b,)}, "bluerov2_heavy")
    m4, h4 = fitted.apply(m2, hyd, blob)
    np.testing.assert_allclose(h4.added_mass, doubled.added_mass)
    np.testing.assert_allclose(m4.inertia, m2.inertia)
    with pytest.raises(ValueError, match="no body named 'hull'"):
        fitted.apply(m2, hyd, {"bodies": {"hull": {}}})


@functools.cache
def _heavy_record(seconds=1.0, dt=0.05, substeps=1):
    """A noiseless BlueROV2 Heavy record (Euler), made once per session for the tests that read it."""
    model, hyd = marine.bluerov2_heavy(dtype=jnp.float64)
    t, inputs, command = record.thruster_excitation(model, hyd, seconds, dt, amplitude=0.5, seed=3, f_max=2.0)
    system = jaxvm.System.make(model, hydro=hyd, integrator="euler")
    state = jaxvm.State.make(model, v=np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.4]))
    return model, hyd, record.simulate(system, state, t, inputs, command, substeps=substeps)


def test_shooting_loss_gradient_matches_finite_differences():
    model, hyd, rec = _heavy_record()
    b = model.body_names[0]
    spec = shooting.Parametrisation(added_mass=(b,), drag_linear=(b,), drag_quadratic=(b,))
    w = shooting.windows(rec, 4)
    S = shooting.channel_scales(rec)
    guess = dataclasses.replace(hyd, added_mass=1.3 * hyd.added_mass)
    theta, scales = shooting.initial_parameters(model, guess, spec)
    rng = np.random.default_rng(4)
    delta = jax.tree.map(lambda x: 1e-2 * jnp.asarray(rng.normal(size=x.shape)), shooting.zero_corrections(w))

    @jax.jit
    def loss(params):
        m, h = shooting.apply(model, guess, spec, params["theta"], scales)
        return shooting.shooting_loss(jaxvm.System.make(m, hydro=h, integrator="euler"), w, params["delta"], S)

    params = dict(theta=theta, delta=delta)
    grad = jax.grad(loss)(params)
    flat, unravel = jax.flatten_util.ravel_pytree(params)
    g = jax.flatten_util.ravel_pytree(grad)[0]
    pick = rng.choice(flat.size, 12, replace=False)
    h = 1e-6
    for i in pick:
        e = jnp.zeros_like(flat).at[i].set(h)
        fd = (loss(unravel(flat + e)) - loss(unravel(flat - e))) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-5, atol=1e-9)


def test_multiple_shooting_recovers_a_noiseless_model():
    """Diagonal added mass and quadratic damping of the BlueROV2 from a 1.3x / 0.7x guess, from
    a noiseless record of the same discretisation: recovered to 1e-4 (L-BFGS, the default)."""
    model, hyd, rec = _heavy_record()
    b = model.body_names[0]
    spec = shooting.Parametrisation(added_mass=(b,), drag_quadratic=(b,))
    guess = dataclasses.replace(hyd, added_mass=1.3 * hyd.added_mass, drag_quadratic=0.7 * hyd.drag_quadratic)
    res = shooting.fit(model, guess, rec, spec, window_steps=5, iterations=60, integrator="euler")
    assert res.losses[-1] < 1e-8 * res.losses[0]
    for q in ("added_mass", "drag_quadratic"):
        np.testing.assert_allclose(np.diagonal(getattr(res.hydro, q)[0]), np.diagonal(getattr(hyd, q)[0]),
                                   rtol=1e-4)


def test_cli_rejects_bad_input(tmp_path, capsys):
    def fails(argv, match):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 2
        assert match in capsys.readouterr().err

    out = str(tmp_path / "fit.json")
    fails(["simulate", "--preset", "nautilus", "--out", out], "invalid choice: 'nautilus'")
    fails(["simulate", "--preset", "bluerov2_heavy", "--seconds", "-1", "--out", out], "expected a positive float")
    fails(["simulate", "--preset", "bluerov2_heavy", "--noise", "-0.1", "--out", out], "non-negative")
    fails(["simulate", "--preset", "bluerov2_heavy", "--out", str(tmp_path / "no" / "r.npz")], "--out: directory")
    fails(["fit-rigid", "--preset", "bluerov2_heavy", "--record", str(tmp_path / "none.npz"), "--out", out],
          "--record: no such file")
    bad = tmp_path / "bad.npz"
    N = 5
    np.savez(bad, t=np.arange(N) * 0.1, R=np.tile(np.eye(3), (N, 1, 1)), p=np.zeros((N, 3)), q=np.zeros((N, 0)),
             v=np.zeros((N, 5)), tau=np.zeros((N, 6)))
    fails(["fit-hydro", "--preset", "bluerov2_heavy", "--record", str(bad), "--out", out],
          "v must have shape (5, 6)")
    np.savez(bad, t=np.arange(N) * 0.1, R=np.tile(np.eye(3), (N, 1, 1)), p=np.zeros((N, 3)), q=np.zeros((N, 0)),
             v=np.zeros((N, 6)))
    fails(["fit-hydro", "--preset", "bluerov2_heavy", "--record", str(bad), "--out", out], "missing arrays")
    np.savez(bad, t=np.arange(N) * 0.1, R=np.tile(np.eye(3), (N, 1, 1)), p=np.zeros((N, 3)), q=np.zeros((N, 0)),
             v=np.zeros((N, 6)), tau=np.zeros((N, 6)))
    fails(["fit-hydro", "--preset", "bluerov2_heavy", "--record", str(bad), "--bodies", "hull", "--out", out],
          "no body named 'hull'")
    fails(["fit-hydro", "--preset", "bluerov2_heavy", "--record", str(bad), "--quantities", "lift", "--out", out],
          "--quantities: ['lift']")


def test_predicted_errors_match_the_estimator_on_the_same_noise():
    """design.predicted_errors (first order in the noise, no regressor on the noisy record) gives
    the errors of inertial.identify's estimate on the same add_noise draws: on a 1 s MuJoCo C record
    at 0.1 % noise (first order holds; docs/sysid.md compares them at 1 % on 10 and 30 s), within
    5 % of the largest error, with either weighting. And
    error_scales is the body's m, m rho, m rho^2 (3.2 cm, 2.6e-4 kg m^2 for the first arm link)."""
    model, _ = marine.bluerov2_alpha5(dtype=jnp.float64)
    rec = record.simulate_mujoco(model, 1.0, sample_dt=0.001, seed=1)
    pi = np.asarray(inertial.model_parameters(model))
    scale = design.error_scales(pi)
    np.testing.assert_allclose(scale[10:20], [0.25] + [0.25 * np.sqrt(1.0333e-3)] * 3 + [0.25 * 1.0333e-3] * 6,
                               rtol=1e-4)
    Y, F = inertial.filtered_regression(model, rec, 100, 2)
    np.testing.assert_allclose(inertial.filtered_model_forces(model, rec, 100, 2)[0], Y @ pi, rtol=1e-12,
                               atol=1e-12 * np.abs(F).max())
    for weighting in inertial.WEIGHTINGS:
        p = design.predicted_errors(model, rec, 1e-3, 2, seed=3, width=100, grid=2, weighting=weighting)
        rng = np.random.default_rng(3)
        for d in range(2):
            full = inertial.fit_regression(model, *inertial.filtered_regression(
                model, record.add_noise(rec, 1e-3, rng), 100, 2), weighting)
            err = p.beta @ (full.pi - pi)
            assert np.max(np.abs(err) / p.scale) > 1e-3  # the noise moves the estimate
            np.testing.assert_array_less(np.abs(err - p.errors[d]) / p.scale,
                                         0.05 * np.max(np.abs(err) / p.scale))
        assert p.worst() == np.max(np.sqrt(np.mean(p.errors ** 2, 0)) / p.scale)
    with pytest.raises(ValueError, match="weighting must be one of"):
        design.predicted_errors(model, rec, 0.01, weighting="equal", width=100, grid=2)
    with pytest.raises(ValueError, match="pi must be a 1-D array"):
        design.error_scales(pi[:15])
