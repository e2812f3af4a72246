"""jaxvm.prediction on signals with known answers: AR processes (closed-form variances, Monte
Carlo), sums of sines (exact recursions, known frequencies), and ship motion (Fig. 4.5 analogue)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal as sps

from jaxvm import prediction as P
from jaxvm import waves

AR_FIT = jax.jit(P.ar_fit, static_argnames="order")
AR_PRED = jax.jit(P.ar_predict, static_argnames="n_steps")
SINE_FIT = jax.jit(P.sine_fit, static_argnames=("n_freqs", "refine", "pad"))
SINE_PRED = jax.jit(P.sine_predict, static_argnames="n_steps")

A_TRUE = np.array([-1.5, 0.75])  # y(t) = 1.5 y(t-1) - 0.75 y(t-2) + e(t): poles 0.866 exp(+-0.52 i)


@functools.cache
def ar2_record(T=20000, sigma=1.0):
    e = sigma * np.random.default_rng(0).standard_normal(T + 500)
    return sps.lfilter([1.0], np.r_[1.0, A_TRUE], e)[500:]  # lfilter's a: y + a1 y(t-1) + a2 y(t-2) = e


def sines(t):
    return 1.0 * np.sin(0.7 * t + 0.3) + 0.5 * np.sin(1.3 * t + 1.0) + 0.2 * np.sin(2.1 * t - 0.5)


def test_ar_recovers_ar2_coefficients():
    model = AR_FIT(ar2_record(), order=2)
    print("AR(2) fit:", np.asarray(model.a), float(model.sigma2))
    np.testing.assert_allclose(model.a, A_TRUE, atol=0.02)  # standard error ~ 0.005
    assert float(model.sigma2) == pytest.approx(1.0, rel=0.03)
    normal = jax.jit(P.ar_fit, static_argnames=("order", "solver"))(ar2_record(), order=2, solver="normal")
    np.testing.assert_allclose(normal.a, model.a, rtol=1e-10)  # eq. (4.9) by Cholesky == SVD


def test_ar_variance_closed_forms():
    # AR(1), phi = 0.8: var_h = sigma^2 (1 - phi^2h) / (1 - phi^2)
    h = np.arange(1, 41)
    var1 = P.ar_variance(P.ARModel(jnp.array([-0.8]), jnp.array(2.0)), 40)
    np.testing.assert_allclose(var1, 2.0 * (1 - 0.8 ** (2 * h)) / (1 - 0.64), rtol=1e-12)
    # AR(2): var_1 = sigma^2, var_inf = gamma_0 = (1 - f2) / ((1 + f2)((1 - f2)^2 - f1^2)) sigma^2
    var2 = np.asarray(P.ar_variance(P.ARModel(jnp.asarray(A_TRUE), jnp.array(1.0)), 300))
    f1, f2 = -A_TRUE
    gamma0 = (1 - f2) / ((1 + f2) * ((1 - f2) ** 2 - f1**2))
    assert var2[0] == pytest.approx(1.0, rel=1e-14)
    assert var2[-1] == pytest.approx(gamma0, rel=1e-12)
    assert np.all(np.diff(var2) >= -1e-12)


def test_ar_multistep_variance_matches_monte_carlo():
    y = ar2_record()
    model = AR_FIT(y, order=2)
    H, W = 20, 8
    starts = np.arange(W, y.size - H, 3)
    windows = y[starts[:, None] + np.arange(-W, 0)]
    truth = y[starts[:, None] + np.arange(H)]
    mean, var = jax.jit(jax.vmap(P.ar_predict, (None, 0, None)), static_argnums=2)(model, windows, H)
    emp = np.mean((truth - mean) ** 2, 0)
    print("h-step error variance, empirical vs model:", np.c_[emp, var[0]][[0, 4, 19]])
    np.testing.assert_allclose(emp, var[0], rtol=0.08)
    assert np.all(np.asarray(var) == np.asarray(var[0]))  # the variance does not depend on the data


def test_ar_and_sines_predict_sum_of_sinusoids():
    dt = 0.5
    y = sines(dt * np.arange(320))
    hist, future = y[:300], y[300:]

    def errors(h):  # max error 10 s (20 steps) ahead
        return {"AR(6)": AR_PRED(AR_FIT(h, order=6), h, n_steps=20)[0],
                "AR(20)": AR_PRED(AR_FIT(h, order=20), h, n_steps=20)[0],
                "sines": SINE_PRED(SINE_FIT(h, dt, n_freqs=3), n_steps=20)}

    exact = {k: float(np.max(np.abs(v - future))) for k, v in errors(hist).items()}
    print("noise-free, max error 10 s ahead:", exact)
    assert exact["AR(6)"] < 1e-8 and exact["AR(20)"] < 1e-8 and exact["sines"] < 1e-10  # 3 sines = exact AR(6)
    # with measurement noise the error goes to zero with the noise (AR over-parameterised: AR(6)
    # itself is biased by noise, the classic errors-in-variables effect)
    rng = np.random.default_rng(1)
    noisy = {level: {k: float(np.max(np.abs(v - future)))
                     for k, v in errors(hist + level * rng.standard_normal(hist.size)).items()}
             for level in (1e-2, 1e-4)}
    print("noisy, max error 10 s ahead:", noisy)
    for k in ("AR(20)", "sines"):
        assert noisy[1e-4][k] < 0.05 * noisy[1e-2][k] and noisy[1e-4][k] < 1e-3


def test_sine_fit_recovers_frequencies_amplitudes_phases():
    dt, T = 0.1, 300
    t = dt * np.arange(T)
    fit = SINE_FIT(sines(t), dt, n_freqs=3)
    order = np.argsort(np.asarray(fit.frequency))
    w, A, b = (np.asarray(x)[order] for x in (fit.frequency, fit.amplitude, fit.phase))
    w_true, A_true = np.array([0.7, 1.3, 2.1]), np.array([1.0, 0.5, 0.2])
    b_true = np.angle(np.exp(1j * (w_true * t[-1] + np.array([0.3, 1.0, -0.5]))))  # phase at the last sample
    np.testing.assert_allclose(w, w_true, atol=1e-9)
    np.testing.assert_allclose(A, A_true, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (b - b_true))), 0, atol=1e-8)
    # the seed's method (peaks of the spectrum only, refine=0): within a fraction of a bin
    seed = SINE_FIT(sines(t), dt, n_freqs=3, refine=0)
    bin_w = 2 * np.pi / (T * dt)
    err = np.max(np.abs(np.sort(np.asarray(seed.frequency)) - w_true))
    print(f"peak-picking frequency error {err:.2e} rad/s = {err / bin_w:.3f} FFT bins")
    assert err < 0.1 * bin_w


@functools.cache
def ship_twist(dt=0.5, T=1600):
    rao = waves.supply_vessel_rao()
    motion = jax.jit(waves.sea_state_motion, static_argnames="n_components")(
        rao, 2.5, 9.0, np.deg2rad(150.0), jax.random.key(7), n_components=96)
    return np.asarray(jax.jit(waves.sample_motion)(motion, dt * np.arange(T))[2])  # body twist (u v w p q r)


def test_error_std_grows_with_horizon(tmp_path):
    dt, V = 0.5, ship_twist()
    stats = {"AR(12)": P.error_std_vs_horizon(V, dt, 16, "ar", order=12, window=240, n_samples=80),
             "sines": P.error_std_vs_horizon(V, dt, 16, "sine", n_freqs=6, window=240, n_samples=80, refine=0)}
    ar, sn = stats["AR(12)"], stats["sines"]
    np.set_printoptions(precision=4)
    print("signal std", V.std(0), "\nAR std h=1,4,16", np.asarray(ar.std)[[0, 3, 15]],
          "\nAR model std", np.asarray(ar.model_std)[[0, 3, 15]], "\nsines std", np.asarray(sn.std)[[0, 3, 15]])
    np.testing.assert_allclose(ar.horizon, dt * np.arange(1, 17))
    std, sstd = np.asarray(ar.std), np.asarray(sn.std)
    assert std.shape == sstd.shape == (16, 6)
    assert np.all(std[-1] > 100 * std[0])  # AR error grows with the horizon, every DoF,
    assert np.all(np.diff(std[[0, 1, 3, 7, 15]], axis=0) > 0)  # steadily,
    assert np.all(std[0] < 1e-2 * V.std(0))  # from accurate one step (0.5 s) ahead
    ratio = std / np.asarray(ar.model_std)  # the AR model's own variance is a usable error estimate
    print("empirical / AR-model std: min", ratio.min(), "max", ratio.max())
    assert np.all((ratio > 0.5) & (ratio < 2.0))
    # a few sines fit a broadband sea poorly (a 6-sine fit explains about a third of a 120 s window's
    # variance): AR beats them at every horizon >= 0.5 s, as in the seed's Fig. 4.5
    assert np.all(sstd > std) and np.all(sstd[-1] > sstd[0])
    assert np.all(np.isnan(sn.model_std))
    fig = P.plot_error_std(stats, tmp_path / "fig45.png")
    assert (tmp_path / "fig45.png").stat().st_size > 10_000
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 6 and all(len(ax.lines) == 3 for ax in visible)  # AR, AR model, sines


def test_per_channel_batched_and_differentiable():
    y = ar2_record()[:200]
    Y = np.stack([y, -2.0 * y[::-1]], 1)
    both = AR_FIT(Y, order=2)
    assert both.a.shape == (2, 2) and both.sigma2.shape == (2,)
    batched = jax.jit(jax.vmap(P.ar_fit, (1, None)), static_argnums=1)(Y, 2)
    np.testing.assert_allclose(both.a, batched.a, atol=1e-12)
    mean, var = AR_PRED(both, Y, n_steps=5)
    assert mean.shape == var.shape == (5, 2)

    def loss(h):
        return jnp.sum(P.ar_predict(P.ar_fit(h, 3), h, 5)[0] ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    x = jnp.asarray(y[:60])
    v = jnp.asarray(np.random.default_rng(2).standard_normal(60))
    eps = 1e-6
    fd = (value_and_grad(x + eps * v)[0] - value_and_grad(x - eps * v)[0]) / (2 * eps)
    g = value_and_grad(x)[1]
    print(f"directional derivative of the AR prediction: grad {float(g @ v):.8f}, FD {float(fd):.8f}")
    assert float(g @ v) == pytest.approx(float(fd), rel=1e-5)


def test_prediction_input_errors():
    y = np.sin(np.arange(50.0))
    with pytest.raises(ValueError, match="order must be a positive int"):
        P.ar_fit(y, 0)
    with pytest.raises(ValueError, match="solver must be one of"):
        P.ar_fit(y, 2, solver="qr")
    with pytest.raises(ValueError, match="at least"):
        P.ar_fit(y[:5], 4)
    with pytest.raises(ValueError, match="n_freqs"):
        P.sine_fit(y, 0.1, 0)
    with pytest.raises(ValueError, match="method must be one of"):
        P.error_std_vs_horizon(y, 0.1, 5, "kalman")
    with pytest.raises(ValueError, match="needs more"):
        P.error_std_vs_horizon(y, 0.1, 5, window=100)
