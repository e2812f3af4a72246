"""The planning package (jaxvm.planning), float64: profiles against the seed's closed forms, the
windowed path's derivatives and ends, the window parametrisation and the multi-start optimiser, the
cost against a closed-form integral, gradients against finite differences, and the ordering of the
algorithms of Table 4.1 on a small scenario."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from jaxvm import control, forced, planning, waves

Q0, Q1 = jnp.array([-1.0, 0.0]), jnp.array([1.0, np.pi / 2])
D = 1e-4 * jnp.ones(2)
# the AR fit and prediction, each one compiled program: run eagerly they are a few hundred one-op compiles
predict_base = jax.jit(planning.predict_base, static_argnames=("n_history", "order"))
prediction_error_std = jax.jit(planning.prediction_error_std,
                               static_argnames=("dt", "n_steps", "record_s", "n_history", "order", "n_samples"))


@pytest.fixture(scope="module", autouse=True)
def _quick_xla():
    """Compile time dominates these small problems: most XLA optimisations off in this module."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture(scope="module")
def arm():
    """A 2-DoF deck arm: a 20 kg carriage on a rail along y, a 5 kg 1 m boom about x."""
    links = [
        jaxvm.Link("carriage", None, "prismatic", axis=(0, 1, 0), pos=(0, 0, 0.2), mass=20.0,
                   inertia=0.5 * np.eye(3)),
        jaxvm.Link("boom", "carriage", "revolute", axis=(1, 0, 0), pos=(0, 0, 0.3), mass=5.0, com=(0, 0, 0.5),
                   inertia=np.diag([0.42, 0.42, 0.01])),
    ]
    return jaxvm.build_model("SE3", links, dtype=jnp.float64)


def test_sinusoid_profile_matches_eq_3_26():
    t0, t1 = jnp.array([1.0, 2.5]), jnp.array([4.0, 3.0])
    b = 2 * np.pi / (t1 - t0)
    a = (Q1 - Q0) * b**2 / (2 * np.pi)  # eq. (3.27)
    for t in (0.5, 1.7, 2.8, 3.9, 5.0):
        q, qd, qdd = planning.sinusoid_profile(t, Q0, Q1, t0, t1)
        inside = (t > t0) & (t < t1)
        s = jnp.clip(t - t0, 0, t1 - t0)
        q_ref = jnp.where(t >= t1, Q1, Q0 + a / b * s - a / b**2 * jnp.sin(b * s))  # eq. (3.26)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
        np.testing.assert_allclose(qd, jnp.where(inside, a / b - a / b * jnp.cos(b * s), 0.0), atol=1e-12)
        np.testing.assert_allclose(qdd, jnp.where(inside, a * jnp.sin(b * s), 0.0), atol=1e-12)


def test_shape_profile_boundary_conditions_are_exact():
    c = jnp.asarray(np.random.default_rng(0).normal(size=(2, 6)))
    prof = jax.jit(lambda t: planning.seed_path(Q0, Q1, jnp.array([1.0, 0.0]), jnp.array([9.0, 10.0]), c, 0.0, 10.0)(t))
    for t, q_end in ((0.0, Q0), (10.0, Q1)):
        q, qd, qdd = prof(t)
        np.testing.assert_allclose(q, q_end, atol=1e-12)
        np.testing.assert_allclose(qd, 0.0, atol=1e-12)
        np.testing.assert_allclose(qdd, 0.0, atol=1e-10)
    # derivatives are those of q (central differences)
    h = 1e-4
    q, qd, qdd = prof(3.3)
    np.testing.assert_allclose(qd, (prof(3.3 + h)[0] - prof(3.3 - h)[0]) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(qdd, (prof(3.3 + h)[1] - prof(3.3 - h)[1]) / (2 * h), rtol=1e-6)


def test_windowed_path_derivatives_ends_and_windows():
    """planning.WindowedPath (minimum-jerk windows): velocity and acceleration are the central
    differences of the position (1e-7), each joint rests outside its window and at q1 from t_end on,
    with the shape bumps too; with full windows and no shape it is the closed-form minimum-jerk path."""
    ev = jax.jit(lambda path, t: path.sample(t))
    q0, q1 = jnp.array([-2.5, 0.0, 0.3]), jnp.array([2.5, 1.5, -0.6])
    coef = jnp.array([[0.3, -0.2, 0.1], [0.0, 0.5, -0.4], [0.2, 0.0, 0.0]])
    p = planning.WindowedPath(q0, q1, t0=jnp.array([0.0, 3.0, 1.0]), duration=jnp.array([8.0, 4.0, 2.0]),
                              t_end=jnp.asarray(8.0), coef=coef)
    ts, h = jnp.linspace(0.05, 7.95, 23), 1e-4
    (q, qd, qdd), plus, minus = ev(p, ts), ev(p, ts + h), ev(p, ts - h)
    np.testing.assert_allclose(qd, (plus[0] - minus[0]) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(qdd, (plus[1] - minus[1]) / (2 * h), atol=1e-7)
    qt, vt, at = ev(p, jnp.array([-1.0, 0.0, 8.0, 9.5]))
    np.testing.assert_allclose(qt, jnp.stack([q0, q0, q1, q1]), atol=1e-14)
    np.testing.assert_allclose(vt, 0.0, atol=1e-14)
    np.testing.assert_allclose(at, 0.0, atol=1e-12)
    # joint 3's window is [1, 3], but its shape term bends it until t_end
    assert abs(float(ev(p, jnp.array([5.0]))[0][0, 2] - q1[2])) > 1e-3
    no_shape = planning.WindowedPath(q0, q1, jnp.array([0.0, 3.0, 1.0]), jnp.array([8.0, 4.0, 2.0]),
                                     jnp.asarray(8.0), jnp.zeros((3, 0)))
    q, qd, _ = ev(no_shape, jnp.array([2.9, 3.1]))
    assert float(q[0, 1]) == 0.0 and float(qd[1, 1]) > 0  # joint 2 waits for its window
    full = planning.WindowedPath(q0, q1, jnp.zeros(3), jnp.full(3, 8.0), jnp.asarray(8.0), jnp.zeros((3, 0)))
    for a, b in zip(ev(full, ts), jax.vmap(control.MinimumJerk(q0, q1, jnp.asarray(8.0)))(ts), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-13)
    # the bumps vanish with two derivatives at 0 and 1 (d2 b / du2 = O(u) there: 384 u for k = 0)
    basis = lambda u: planning.shape_basis(u, 4)  # noqa: E731
    ends = jnp.array([1e-9, 1 - 1e-9])
    for f in (basis, jax.jacfwd(basis), jax.jacfwd(jax.jacfwd(basis))):
        np.testing.assert_allclose(jax.jit(jax.vmap(f))(ends), 0.0, atol=1e-6)


def test_seed_path_without_shape_is_the_sinusoid_profile():
    """The seed's windows as a WindowedPath (no shape terms): exactly eqs. (3.26)-(3.27) of
    planning.sinusoid_profile, and the same path with zero shape coefficients (derivatives by AD)."""
    t0, t1 = jnp.array([1.0, 2.5]), jnp.array([4.0, 3.0])
    ts = jnp.linspace(0.0, 5.0, 41)
    path = planning.seed_path(Q0, Q1, t0, t1)
    ref = jax.vmap(lambda t: planning.sinusoid_profile(t, Q0, Q1, t0, t1))(ts)
    for a, b in zip(path.sample(ts), ref, strict=True):
        np.testing.assert_array_equal(a, b)
    zero = planning.seed_path(Q0, Q1, t0, t1, jnp.zeros((2, 3)), 0.0, 5.0)
    for a, b in zip(jax.jit(zero.sample)(ts), ref, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    with pytest.raises(ValueError, match="profile"):
        planning.WindowedPath(Q0, Q1, t0, t1 - t0, 5.0, jnp.zeros((2, 0)), profile="cubic")


def test_window_parametrisation_is_feasible_and_inverts():
    """windows_from_params maps any logits into lo <= t0, t0 + min_duration <= t1 <= hi, and
    params_from_windows inverts it (inside the clip)."""
    lo, hi, m = jnp.array([0.0, 2.0]), 10.0, 1.5
    u = jnp.asarray(np.random.default_rng(2).normal(scale=3.0, size=(50, 4)))
    t0, t1 = jax.vmap(lambda x: planning.windows_from_params(x, lo, hi, m))(u)
    assert bool(jnp.all((t0 >= lo) & (t1 - t0 >= m - 1e-12) & (t1 <= hi + 1e-12)))
    back = jax.vmap(lambda a, b: planning.params_from_windows(a, b, lo, hi, m, clip=30.0))(t0, t1)
    np.testing.assert_allclose(back, u, atol=1e-9)


def test_minimise_keeps_the_best_point_of_every_start():
    """The one multi-start optimiser: from each start the result is never worse than the start,
    it finds the minimum of a quadratic, and a non-finite gradient entry does not poison the
    iterate; adam's clipping and L-BFGS step through the same make_step."""
    loss = lambda x: jnp.sum((x - 1.0) ** 2)  # noqa: E731
    x0 = jnp.array([[1.0, 1.0], [5.0, -3.0], [0.0, 0.0]])
    x, f = jax.jit(lambda x0: planning.minimise(loss, x0, 200, planning.Optimizer("adam", 0.1)))(x0)
    np.testing.assert_allclose(x[0], 1.0)  # started at the optimum: kept
    np.testing.assert_allclose(x, 1.0, atol=1e-3)
    assert bool(jnp.all(f <= jax.vmap(loss)(x0)))
    nan_grad = lambda x: jnp.sum(jnp.sqrt(x[:1] - 2.0 + jnp.abs(x[:1] - 2.0))) + (x[1] - 1.0) ** 2  # noqa: E731
    x, f = planning.minimise(nan_grad, jnp.array([[2.0, 3.0]]), 50, planning.Optimizer("adam", 0.1))
    assert bool(jnp.all(jnp.isfinite(x))) and float(f[0]) < nan_grad(jnp.array([2.0, 3.0]))
    for opt in (planning.Optimizer("adam", 0.5, clip=1.0), planning.Optimizer("lbfgs")):
        x, f = jax.jit(lambda x0, opt=opt: planning.minimise(loss, x0, 20, opt))(x0[1:2])
        assert float(f[0]) < 1e-3 * float(loss(x0[1])), (opt, f)
    with pytest.raises(ValueError, match="method"):
        planning.Optimizer("sgd")
    with pytest.raises(ValueError, match="lr"):
        planning.Optimizer("adam", -1.0)


def test_cost_against_closed_form(arm):
    """Level static base, boom held upright while the carriage moves: the rail torque is
    m_total qdd and the boom must resist m_b c qdd (its CoM sits c = 0.5 m above the pivot), so
    int tau^T D tau = D (m_total^2 + (m_b c)^2) 2 pi^2 dq^2 / T^3."""
    times = jnp.linspace(0.0, 10.0, 1001)
    q1 = Q1.at[1].set(0.0)
    t0, t1 = jnp.array([2.0, 0.0]), jnp.array([7.0, 10.0])
    cost = jax.jit(lambda b: planning.window_cost(arm, b, Q0, q1, t0, t1, D))(planning.static_base(times))
    ref = D[0] * (25.0**2 + 2.5**2) * 2 * np.pi**2 * 2.0**2 / 5.0**3
    np.testing.assert_allclose(cost, ref, rtol=1e-6)


def _scenario(key):
    motion = waves.sea_state_motion(waves.supply_vessel_rao(), 3.0, 9.0, 1.3, key, n_components=32)
    return motion, jnp.linspace(0.0, 6.0, 61)


def test_cost_gradients_against_finite_differences(arm):
    """Window edges off the grid: eq. (3.26) has a jerk jump at each edge, so the discretised cost
    has a kink wherever an edge crosses a grid time."""
    motion, times = _scenario(jax.random.PRNGKey(4))
    times = times[::2]
    pred = predict_base(motion, times, 0.0, 6.0, None, n_history=100, order=8)

    def cost(x):
        t0, t1 = x[:2], x[2:]
        return planning.window_cost(arm, pred.base, Q0, Q1, t0, t1, D, pred.std * 50.0, 10.0)

    def shape_cost(c):
        prof = planning.seed_path(Q0, Q1, jnp.array([0.5, 1.0]), jnp.array([5.0, 4.0]), c.reshape(2, 3), 0.0,
                                  6.0).sample(times)
        return planning.trajectory_cost(arm, pred.base, *prof, D, tau_max=jnp.array([30.0, 20.0]))

    for f, x in ((cost, jnp.array([0.73, 1.27, 4.11, 5.33])), (shape_cost, 0.1 * jnp.arange(6.0))):
        f = jax.jit(f)
        g = jax.jit(jax.grad(f))(x)
        h = 1e-6
        fd = jnp.array([(f(x.at[i].add(h)) - f(x.at[i].add(-h))) / (2 * h) for i in range(x.shape[0])])
        print("grad", np.asarray(g), "fd", np.asarray(fd))
        np.testing.assert_allclose(g, fd, rtol=2e-5, atol=1e-9 * float(jnp.abs(fd).max()))


def test_algorithm_ordering_small_scenario(arm):
    """Table 4.1 on a small sea state, costs on the true motion: the plans on predictions (Algs. 3
    and 4) beat the full-duration baseline (Alg. 1); known motion (Alg. 2, whose multi-start also
    tries the other plans) <= both (Table 4.8: Alg. 2 < Alg. 3 < Alg. 4 < Alg. 1); the full-shape
    optimiser <= Alg. 2; and under the prediction Alg. 4 has the smaller variance term."""
    motion, times = _scenario(jax.random.PRNGKey(7))
    true = planning.sample_ship(motion, times)
    key = jax.random.PRNGKey(0)
    opts = dict(n_starts=4, steps=60)
    evaluate = jax.jit(lambda t0, t1: planning.evaluate(arm, true, *planning.seed_path(Q0, Q1, t0, t1).sample(times),
                                                        D)["cost"])
    base = evaluate(jnp.zeros(2), jnp.full(2, 6.0))
    err_std = prediction_error_std(motion, 0.1, 61, record_s=40.0, n_history=100, order=8, n_samples=8)
    pred = predict_base(motion, times, 0.0, 6.0, err_std, n_history=100, order=8)
    p0, p1, _ = planning.optimise_windows(arm, pred.base, Q0, Q1, D, key, **opts)
    kappa = 1e3  # large enough that the variance term moves this plan (eq. 4.25; the seed used 10)
    v0, v1, _ = planning.optimise_windows(arm, pred.base, Q0, Q1, D, key, pred.std, kappa,
                                          init=(p0[None], p1[None]), **opts)
    k0, k1, known = planning.optimise_windows(arm, true, Q0, Q1, D, key,
                                              init=(jnp.stack([p0, v0]), jnp.stack([p1, v1])), **opts)
    _, _, _, shape = planning.optimise_shape(arm, true, Q0, Q1, D, key, k0, k1, n_basis=4, n_starts=2, steps=60)
    costs = dict(baseline=base, known=known, predicted=evaluate(p0, p1), variance=evaluate(v0, v1), shape=shape)
    print({k: round(float(v / base), 4) for k, v in costs.items()})
    assert max(costs["predicted"], costs["variance"]) < base
    assert costs["known"] <= min(costs["predicted"], costs["variance"]) * (1 + 1e-6)
    assert costs["shape"] <= costs["known"] * (1 + 1e-6)
    on_pred = jax.jit(lambda t0, t1, kappa: planning.window_cost(arm, pred.base, Q0, Q1, t0, t1, D, pred.std, kappa))
    torque3, torque4 = on_pred(p0, p1, 0.0), on_pred(v0, v1, 0.0)
    var3, var4 = on_pred(p0, p1, 1.0) - torque3, on_pred(v0, v1, 1.0) - torque4  # the variance integral
    print(f"under the prediction: Alg 3 torque {float(torque3):.5g} var {float(var3):.5g}; "
          f"Alg 4 torque {float(torque4):.5g} var {float(var4):.5g}")
    # Alg. 4 minimises eq. 4.25 (it also starts from Alg. 3's plan) and lowers the variance term.
    # The effect is small on this arm: the rail force from the uncertain sway acceleration,
    # (total mass) x (sway acceleration), does not depend on the configuration.
    assert torque4 + kappa * var4 <= (torque3 + kappa * var3) * (1 + 1e-9)
    assert var4 <= var3 * (1 + 1e-9)


def test_torque_jacobian_closed_form_columns_match_autodiff(arm):
    """The variance term's linearisation (eq. 4.25): the attitude columns -M_qV[:, :3] hat(R^T g)
    and the acceleration columns M_qV of planning.torque_jacobian against forward-mode AD of the
    required torque under the perturbed base (15 channels)."""
    rng = np.random.default_rng(3)
    R = jaxvm.lie.so3_exp(jnp.asarray(rng.normal(size=3)))
    p, V, Vdot = (jnp.asarray(rng.normal(size=k)) for k in (3, 6, 6))
    q, qd, qdd = (jnp.asarray(rng.normal(size=2)) for _ in range(3))
    J = jax.jit(lambda *a: planning.torque_jacobian(arm, *a))(R, p, V, Vdot, q, qd, qdd)
    ref = jax.jit(jax.jacfwd(lambda d: planning.perturbed_torque(arm, R, p, V, Vdot, q, qd, qdd, d)))(jnp.zeros(15))
    print("max |J - AD|", float(jnp.abs(J - ref).max()), "scale", float(jnp.abs(ref).max()))
    np.testing.assert_allclose(J, ref, rtol=1e-12, atol=1e-12 * float(jnp.abs(ref).max()))


def test_receding_horizon_traced_interval_skips_replans_past_the_window(arm):
    """One compiled planner for every horizon (traced horizon and interval, n_replans the most any
    needs): on a 6 s window, interval 6 s and 600 s both plan once at t = 0 and skip the other
    re-plans (t_j >= T1), so they agree exactly; interval 2 s (re-plans at 2 and 4 s, same
    compiled function) keeps every window feasible."""
    motion, times = _scenario(jax.random.PRNGKey(5))
    times = times[::2]
    key = jax.random.PRNGKey(0)
    run = jax.jit(lambda h, iv: planning.receding_horizon(arm, motion, times, Q0, Q1, D, key, h, iv, 3, n_starts=2,
                                                          steps=5, n_history=60, order=4))
    once, far = run(6.0, 6.0), run(6.0, 600.0)
    np.testing.assert_array_equal(np.asarray(once), np.asarray(far))
    t0, t1 = run(6.0, 2.0)
    assert bool(jnp.all((t0 >= 0) & (t1 <= 6.0 + 1e-12) & (t1 - t0 >= 1.0 - 1e-9)))


def test_jit_vmap_over_sea_states(arm):
    """Known-motion window optimisation for several sea states at once (vmap of the jitted planner)."""
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    times = jnp.linspace(0.0, 6.0, 31)
    bases = jax.vmap(lambda k: planning.sample_ship(_scenario(k)[0], times))(keys)
    run = jax.vmap(lambda b: planning.optimise_windows(arm, b, Q0, Q1, D, jax.random.PRNGKey(0), n_starts=2, steps=10))
    t0, t1, cost = run(bases)
    assert t0.shape == (3, 2) and bool(jnp.all(jnp.isfinite(cost)))
    again = jax.jit(jax.vmap(lambda b, a, c: planning.window_cost(arm, b, Q0, Q1, a, c, D)))(bases, t0, t1)
    np.testing.assert_allclose(cost, again, rtol=1e-6)  # each returned cost is that of its windows
    assert bool(jnp.all((t0 >= 0) & (t1 <= 6.0 + 1e-12) & (t1 - t0 >= 1.0 - 1e-9)))


def test_plan_errors(arm):
    fixed = jaxvm.build_model("fixed", [jaxvm.Link("a", None, "revolute", (0, 0, 1), 1.0, np.eye(3))])
    with pytest.raises(ValueError, match="SE3"):
        planning.window_cost(fixed, planning.static_base(jnp.linspace(0, 1, 5)), Q0[:1], Q1[:1], jnp.zeros(1),
                         jnp.ones(1), D[:1])
    assert forced.check_model(arm) is None


def test_static_local_optima_cli_reports_every_optimum_against_the_baseline(tmp_path):
    """``training.plan --static-local``: local optima of the static-base plan (section 3.5.4),
    each evaluated on the true roll against the full-window baseline; the optimised static cost is
    below the baseline's static cost (the optimiser works) and the report is written."""
    import re

    from training import plan as plan_cli

    plan_cli.main(["--static-local", "--quick", "--starts", "3", "--out", str(tmp_path)])
    text = (tmp_path / "ship4dof_static_local_optima.md").read_text()
    base = float(re.search(r"static-base cost ([\d.]+)", text).group(1))
    best = float(re.search(r"static cost ([\d.]+) to", text).group(1))
    assert best < base
    assert re.search(r"worse than the baseline on the true roll: \d+ of 3", text)
