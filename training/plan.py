"""Inertia-aware motion planning for a ship manipulator (thesis sections 3.5.4 and 4.6).

``python -m training.plan --scenario ship4dof`` runs the 4-DoF example of section 3.5.4 (roll
``A sin(B t)``, A = 5/(4 pi), B = 2 pi/5, q from [-2.5, 0, 0, 0] to [2.5, pi/2, pi/2, pi/2] in
(0, 10) s, D = 1e-6 I) and prints the cost ``int tau^T D tau dt`` on the true base motion of:
the full-duration baseline (Alg. 1), windows optimised for a static base, for the known motion
(Alg. 2), on AR predictions re-planned after 5 s (Alg. 3), the same with the variance term of
eq. 4.25 (Alg. 4, kappa = 10), and the full-shape optimiser; saves joint and torque plots.
``--scenario seastate`` does the same on an irregular sea state (supply-vessel RAOs, JONSWAP).
``--sensitivity`` measures that example's ordering against the arm's mass, layout and the roll's sign,
``--static-local`` every local optimum of its static-base plan on the true roll.
``--study`` runs the 200-scenario study of Tables 4.8-4.10 (random sea states, horizon sweep)
and writes a table, JSON and plots. ``--quick`` shrinks everything for a CPU smoke run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import planning, presets, waves
from training import progress

LABELS = {"baseline": "Alg. 1 baseline", "static": "static base", "known": "Alg. 2 known",
          "predicted": "Alg. 3 predicted", "variance": "Alg. 4 predicted+variance", "shape": "full shape (known)"}


def _settings(quick: bool) -> dict:
    if quick:
        return dict(n_starts=4, steps=60, shape_starts=2, shape_steps=60, n_basis=6, record_s=60.0, n_samples=8)
    return dict(n_starts=16, steps=200, shape_starts=8, shape_steps=400, n_basis=8, record_s=120.0, n_samples=40)


def roll_scenario():
    """Section 3.5.4's base motion as a ShipMotion: roll A sin(B t)."""
    A, B = 5 / (4 * np.pi), 2 * np.pi / 5
    return waves.sinusoidal_motion(jnp.array([0, 0, 0, A, 0, 0.0]), jnp.array([1, 1, 1, B, 1, 1.0]))


def sea_state(Hs, Tp, heading, key, n_components=64):
    return waves.sea_state_motion(waves.supply_vessel_rao(), Hs, Tp, heading, key, n_components=n_components)


def run_algorithms(model, motion, times, q0, q1, D, key, cfg, horizon=10.0, interval=5.0, kappa=10.0):
    """Plan with every algorithm; return their windows/coefficients and true-motion costs."""
    T0, T1 = float(times[0]), float(times[-1])
    dt = float(times[1] - times[0])
    n = q0.shape[0]
    true = planning.sample_ship(motion, times)
    opt = dict(n_starts=cfg["n_starts"], steps=cfg["steps"])
    err_std = planning.prediction_error_std(motion, dt, times.shape[0], T0, cfg["record_s"], n_samples=cfg["n_samples"])
    n_replans = math.ceil((T1 - T0) / interval - 1e-9)
    rh = dict(horizon=horizon, interval=interval, n_replans=n_replans, err_std=err_std, kappa=kappa, **opt)
    w = {"baseline": (jnp.full(n, T0), jnp.full(n, T1))}
    w["static"] = planning.optimise_windows(model, planning.static_base(times), q0, q1, D, key, **opt)[:2]
    w["predicted"] = planning.receding_horizon(model, motion, times, q0, q1, D, key, **rh)
    w["variance"] = planning.receding_horizon(model, motion, times, q0, q1, D, key, with_variance=True, **rh)
    others = [w[k] for k in ("static", "predicted", "variance")]  # extra starts: Alg. 2 >= all of them
    init = (jnp.stack([a for a, _ in others]), jnp.stack([b for _, b in others]))
    w["known"] = planning.optimise_windows(model, true, q0, q1, D, key, init=init, **opt)[:2]
    # joint limits for the free shape: the rail ends at q0/q1 of joint 1, revolute joints +-pi
    q_lim = jnp.where(jnp.arange(n) == 0, jnp.maximum(jnp.abs(q0), jnp.abs(q1)), jnp.pi)
    t0, t1, c, _ = planning.optimise_shape(model, true, q0, q1, D, key, *w["known"], n_basis=cfg["n_basis"],
                                       n_starts=cfg["shape_starts"], steps=cfg["shape_steps"], q_min=-q_lim,
                                       q_max=q_lim)
    out = {}
    for name in ("baseline", "static", "known", "predicted", "variance"):
        a, b = w[name]
        prof = planning.seed_path(q0, q1, a, b).sample(times)
        out[name] = dict(t0=a, t1=b, profile=prof, **planning.evaluate(model, true, *prof, D))
    prof = planning.seed_path(q0, q1, t0, t1, c, T0, T1).sample(times)
    out["shape"] = dict(t0=t0, t1=t1, coeffs=c, profile=prof, **planning.evaluate(model, true, *prof, D))
    return out


def print_table(res, file=sys.stdout):
    base = float(res["baseline"]["cost"])
    print("| plan | cost int tau^T D tau | / baseline | max abs tau per joint | windows t0 -> t1 [s] |", file=file)
    print("| --- | ---: | ---: | --- | --- |", file=file)
    for name, r in res.items():
        win = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in zip(np.asarray(r["t0"]), np.asarray(r["t1"]), strict=True))
        mx = ", ".join(f"{x:.0f}" for x in np.asarray(r["max_tau"]))
        print(f"| {LABELS[name]} | {float(r['cost']):.3f} | {float(r['cost']) / base:.3f} | {mx} | {win} |", file=file)


def plot_scenario(res, times, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = res["baseline"]["tau"].shape[1]
    fig, ax = plt.subplots(2, n, figsize=(4 * n, 6), sharex=True)
    units = ["m", "rad", "rad", "rad"]
    for name, r in res.items():
        for i in range(n):
            ax[0, i].plot(times, r["profile"][0][:, i], label=LABELS[name])
            ax[1, i].plot(times, r["tau"][:, i], label=LABELS[name])
    for i in range(n):
        ax[0, i].set_title(f"joint {i + 1}")
        ax[0, i].set_ylabel(f"q [{units[i] if i < len(units) else ''}]")
        ax[1, i].set_ylabel("required torque [N or N m]")
        ax[1, i].set_xlabel("t [s]")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def single(args):
    cfg = _settings(args.quick)
    model = presets.ship_4dof(jnp.float64)
    q0, q1 = jnp.array(presets.SHIP4DOF_Q0), jnp.array(presets.SHIP4DOF_Q1)
    D = 1e-6 * jnp.ones(4)
    times = jnp.linspace(0.0, 10.0, 101 if args.quick else 201)
    if args.scenario == "ship4dof":
        motion, title = roll_scenario(), "roll 5/(4 pi) sin(2 pi t / 5)"
    else:
        motion = sea_state(args.hs, args.tp, math.radians(args.heading_deg), jax.random.PRNGKey(args.seed))
        title = f"sea state Hs {args.hs} m, Tp {args.tp} s, heading {args.heading_deg} deg"
    t = time.time()
    res = run_algorithms(model, motion, times, q0, q1, D, jax.random.PRNGKey(args.seed), cfg)
    jax.block_until_ready(res["shape"]["cost"])
    print(f"{args.scenario}: {title}; D = 1e-6 I; planned in {time.time() - t:.0f} s "
          f"({'quick' if args.quick else 'full'} settings)")
    print_table(res)
    shape, known = float(res["shape"]["cost"]), float(res["known"]["cost"])
    print(f"full-shape optimiser vs time windows (known motion): {100 * (1 - shape / known):.1f}% lower cost")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"plan_{args.scenario}.png")
    plot_scenario(res, np.asarray(times), path, title)
    print("saved", path)


def sensitivity(args):
    """Section 3.5.4's ordering against the arm's mass (``presets.ship_4dof(arm_scale=...)``), its
    layout at q = 0 (``boom_zero``: upright, or horizontal as in a DH reading of the seed's angles)
    and the roll's sign: baseline, static-base plan and known-motion plan on the true roll, one
    jit(vmap) over the arm variants."""
    variants = [(layout, float(x)) for layout in args.layouts.split(",") for x in args.scales.split(",")]
    models = [presets.ship_4dof(jnp.float64, arm_scale=m, boom_zero=layout) for layout, m in variants]
    models = jax.tree.map(lambda *x: jnp.stack(x), *models)
    q0, q1 = jnp.array(presets.SHIP4DOF_Q0), jnp.array(presets.SHIP4DOF_Q1)
    D, times, key = 1e-6 * jnp.ones(4), jnp.linspace(0.0, 10.0, 101), jax.random.PRNGKey(args.seed)
    opt = dict(n_starts=4 if args.quick else 8, steps=40 if args.quick else 100)
    n = len(variants)
    flat = planning.static_base(times)
    static = jax.vmap(lambda m: planning.optimise_windows(m, flat, q0, q1, D, key, **opt)[:2])(models)
    cost = jax.jit(jax.vmap(lambda m, b, a, c: planning.evaluate(m, b, *planning.seed_path(q0, q1, a, c).sample(times),
                                                                 D)["cost"], in_axes=(0, None, 0, 0)))
    known = jax.jit(jax.vmap(lambda m, b, a, c: planning.optimise_windows(m, b, q0, q1, D, key, init=(a[None], c[None]),
                                                                          **opt)[2], in_axes=(0, None, 0, 0)))
    lines = ["| boom at q = 0 | arm mass scale | roll | baseline | static-base plan / baseline | "
             "known-motion plan / baseline |", "| --- | ---: | --- | ---: | ---: | ---: |"]
    for sign in (1.0, -1.0):
        A, B = sign * 5 / (4 * np.pi), 2 * np.pi / 5
        true = planning.sample_ship(waves.sinusoidal_motion(jnp.array([0, 0, 0, A, 0, 0.0]),
                                                            jnp.array([1, 1, 1, B, 1, 1.0])), times)
        base = cost(models, true, jnp.zeros((n, 4)), jnp.full((n, 4), 10.0))
        st, kn = cost(models, true, *static), known(models, true, *static)
        for i, (layout, m) in enumerate(variants):
            lines.append(f"| {layout} | {m:g} | {'+' if sign > 0 else '-'}A sin(Bt) | {float(base[i]):.2f} | "
                         f"{float(st[i] / base[i]):.3f} | {float(kn[i] / base[i]):.3f} |")
    text = "\n".join(lines)
    print(text)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "ship4dof_sensitivity.md"), "w") as f:
        f.write(f"# Section 3.5.4 ordering vs arm mass and layout ({opt})\n\n" + text + "\n")


def static_local_optima(args):
    """Is section 3.5.4's static-base result an optimiser artefact? Adam from ``--starts`` random
    windows (the baseline's among them) on the static base; every local optimum's cost on the
    static base and on the true roll, relative to the baseline's (the seed's static plan: 21 / 19)."""
    model = presets.ship_4dof(jnp.float64)
    q0, q1 = jnp.array(presets.SHIP4DOF_Q0), jnp.array(presets.SHIP4DOF_Q1)
    D, times, n, T1, min_duration = 1e-6 * jnp.ones(4), jnp.linspace(0.0, 10.0, 101), 4, 10.0, 1.0
    true, static, lo = planning.sample_ship(roll_scenario(), times), planning.static_base(times), jnp.zeros(n)
    windows = lambda u: planning.windows_from_params(u, lo, T1, min_duration)  # noqa: E731
    cost = jax.jit(jax.vmap(lambda base, u: planning.window_cost(model, base, q0, q1, *windows(u), D), (None, 0)))
    u0 = planning.initial_window_params(jax.random.PRNGKey(args.seed), args.starts, lo, T1, min_duration)
    steps = 60 if args.quick else 300
    adam = planning.Optimizer("adam", lr=0.1)
    u, _ = jax.jit(lambda x: planning.minimise(lambda v: cost(static, v[None])[0], x, steps, adam))(u0)
    full = planning.params_from_windows(lo, jnp.full(n, T1), lo, T1, min_duration, clip=30.0)[None]
    base_static, base_true = float(cost(static, full)[0]), float(cost(true, full)[0])
    f_static, f_true = np.asarray(cost(static, u)), np.asarray(cost(true, u)) / base_true
    near = f_static <= 1.05 * f_static.min()
    text = (f"# Section 3.5.4: local optima of the static-base problem ({args.starts} Adam starts, {steps} steps)\n\n"
            f"Baseline (full windows): static-base cost {base_static:.3f}, on the true roll {base_true:.2f}.\n"
            f"Static-base local optima: static cost {f_static.min():.3f} to {f_static.max():.3f}; on the true roll "
            f"{f_true.min():.3f} to {f_true.max():.3f} of the baseline (those within 5 % of the best static cost: "
            f"{f_true[near].min():.3f} to {f_true[near].max():.3f}, {int(near.sum())} of {args.starts}); "
            f"worse than the baseline on the true roll: {int(np.sum(f_true > 1))} of {args.starts} "
            f"(the seed: 21 / 19 = 1.11).\n")
    print(text)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "ship4dof_static_local_optima.md"), "w") as f:
        f.write(text)


# -- the study of Tables 4.8-4.10 ---------------------------------------------------------------
def _study_settings(quick: bool) -> dict:
    """The study plans 8 times per sea state (Table 4.10's sweep included), so it runs leaner than
    ``--scenario``: plans on 51 grid times (dt 0.2 s; the AR(20) predictor runs at that rate on 40 s
    of history), 4 starts x 40 Adam steps; Alg. 4 (eq. 4.25, whose variance term costs ~8 torque
    evaluations per time and is integrated on every second grid time) starts from Alg. 3's plan of
    the same stage, the full-window guess and one random guess, 20 steps. Every plan is evaluated on the true
    motion on 201 grid times (dt 0.05 s)."""
    cfg = dict(n_starts=4, steps=40, var_starts=2, var_steps=20, var_stride=2, n_grid=51, n_eval=201,
               n_history=200, record_s=120.0, n_samples=40, chunk=25)
    if quick:  # 4 sea states
        cfg.update(steps=20, var_steps=10, record_s=60.0, n_samples=8, chunk=4)
    return cfg


def study(args):
    """Tables 4.8-4.10: every stage is one jit(vmap) over a chunk of sea states; the receding-horizon
    stages (both cost functions, every horizon) share one compiled function (horizon, interval and
    the variance switch are traced)."""
    cfg = _study_settings(args.quick)
    n_sc = args.n or (4 if args.quick else 200)
    horizons = [float(h) for h in (args.horizons or ("3,5" if args.quick else "1,3,4,5,6,7")).split(",")]
    model = presets.ship_4dof(jnp.float64)
    q0, q1 = jnp.array(presets.SHIP4DOF_Q0), jnp.array(presets.SHIP4DOF_Q1)
    D = 1e-6 * jnp.ones(4)
    times = jnp.linspace(0.0, 10.0, cfg["n_grid"])
    T0, T1, dt = 0.0, 10.0, float(times[1] - times[0])
    rng = np.random.default_rng(args.seed)
    Hs, Tp = rng.uniform(2.0, 4.0, n_sc), rng.uniform(8.0, 12.0, n_sc)
    heading = rng.uniform(0.9, 2.2, n_sc)  # beam-ish seas: roll and sway matter
    keys = jax.random.split(jax.random.PRNGKey(args.seed), n_sc)
    opt = dict(n_starts=cfg["n_starts"], steps=cfg["steps"])
    key = jax.random.PRNGKey(0)
    # (name, horizon, re-plan interval, variance term): Alg. 3/4 as in section 4.6.3, then Table 4.10
    rh_stages = [("predicted", 10.0, 5.0, False), ("variance", 10.0, 5.0, True)]
    rh_stages += [(f"H{h:g}/{v}", h, h, v == "variance") for h in horizons for v in ("predicted", "variance")]
    n_rep = max(math.ceil((T1 - T0) / iv - 1e-9) for _, _, iv, _ in rh_stages)

    eval_times = jnp.linspace(T0, T1, cfg["n_eval"])

    @jax.jit
    def setup(Hs, Tp, heading, keys):
        motions = jax.vmap(sea_state)(Hs, Tp, heading, keys)
        truth = jax.vmap(lambda m: planning.sample_ship(m, times))(motions)
        fine = jax.vmap(lambda m: planning.sample_ship(m, eval_times))(motions)
        err_std = jax.vmap(lambda m: planning.prediction_error_std(m, dt, times.shape[0], T0, cfg["record_s"],
                                                               cfg["n_history"], n_samples=cfg["n_samples"]))(motions)
        return motions, truth, fine, err_std

    @jax.jit
    def evaluate(fine, t0, t1):
        def one(b, a, c):
            r = planning.evaluate(model, b, *planning.seed_path(q0, q1, a, c).sample(eval_times), D)
            return r["cost"], r["max_tau"], r["sq_tau"]

        return jax.vmap(one)(fine, t0, t1)

    # Alg. 2 also starts from every predicted plan (as in run_algorithms): the known-motion optimum
    # is then at least as good as each of them on the planning grid
    known = jax.jit(jax.vmap(lambda b, a, c: planning.optimise_windows(model, b, q0, q1, D, key, init=(a, c),
                                                                       **opt)[:2]))
    rh = dict(kappa=10.0, var_stride=cfg["var_stride"], n_history=cfg["n_history"])
    predicted = jax.jit(jax.vmap(
        lambda m, e, h, iv: planning.receding_horizon(model, m, times, q0, q1, D, key, h, iv, n_rep, e, **rh, **opt),
        in_axes=(0, 0, None, None)))
    variance = jax.jit(jax.vmap(
        lambda m, e, h, iv, a, b: planning.receding_horizon(model, m, times, q0, q1, D, key, h, iv, n_rep, e, True,
                                                        n_starts=cfg["var_starts"], steps=cfg["var_steps"],
                                                        init=(a[None], b[None]), **rh),
        in_axes=(0, 0, None, None, 0, 0)))

    names = ["baseline", "known"] + [name for name, *_ in rh_stages]
    results = {name: dict(cost=[], max_tau=[], sq_tau=[]) for name in names}
    chunk = min(cfg["chunk"], n_sc)
    n_chunks = math.ceil(n_sc / chunk)
    bar, t_start = progress.bar(n_chunks * (len(names) - 1), unit="stage"), time.time()
    for c in range(n_chunks):
        idx = np.arange(c * chunk, (c + 1) * chunk) % n_sc  # the last chunk wraps (same shapes: no retrace)
        keep = (c * chunk + np.arange(chunk)) < n_sc
        motions, truth, fine, err_std = setup(jnp.asarray(Hs[idx]), jnp.asarray(Tp[idx]), jnp.asarray(heading[idx]),
                                              keys[idx])
        plans = {"baseline": (jnp.zeros((chunk, 4)), jnp.full((chunk, 4), T1))}
        for name, h, iv, var in rh_stages:  # each Alg. 4 stage follows its Alg. 3 stage (warm start)
            bar.set_postfix_str(f"chunk {c + 1}/{n_chunks} {name}")
            h, iv = jnp.asarray(h), jnp.asarray(iv)
            warm = plans[name.replace("variance", "predicted")] if var else None
            plans[name] = jax.block_until_ready(variance(motions, err_std, h, iv, *warm) if var else
                                                predicted(motions, err_std, h, iv))
            bar.update(1)
        bar.set_postfix_str(f"chunk {c + 1}/{n_chunks} known")
        others = [plans[name] for name, *_ in rh_stages]
        plans["known"] = jax.block_until_ready(known(truth, jnp.stack([a for a, _ in others], 1),
                                                     jnp.stack([b for _, b in others], 1)))
        bar.update(1)
        for name, (t0, t1) in plans.items():
            for k, v in zip(("cost", "max_tau", "sq_tau"), evaluate(fine, t0, t1), strict=True):
                results[name][k].append(np.asarray(v)[keep])
    bar.close()
    results = {name: {k: np.concatenate(v) for k, v in r.items()} for name, r in results.items()}
    write_study(results, horizons, n_sc, args.out, time.time() - t_start,
                dict(Hs=Hs, Tp=Tp, heading=heading, settings=cfg))


def write_study(results, horizons, n_sc, out, seconds, meta=None):
    """ship_study.md (tables), ship_study.csv (one row per sea state: cost / baseline of every plan),
    ship_study.json (raw per-scenario costs, max and squared torques) and ship_study.png."""
    os.makedirs(out, exist_ok=True)
    algs = ["baseline", "known", "predicted", "variance"]
    # Table 4.8: squared torque, per joint normalised by the baseline, averaged over joints and samples
    sq = {a: float(np.mean(results[a]["sq_tau"] / results["baseline"]["sq_tau"])) for a in algs}
    cost = {a: float(np.mean(results[a]["cost"] / results["baseline"]["cost"])) for a in algs}
    # Table 4.9: max torque per joint, averaged, the largest algorithm scaled to 1
    mx = {a: float(np.mean(results[a]["max_tau"] / results["baseline"]["max_tau"])) for a in algs}
    top = max(mx.values())
    mx = {a: v / top for a, v in mx.items()}
    h_cost = {v: [float(np.mean(results[f"H{h:g}/{v}"]["cost"] / results["baseline"]["cost"])) for h in horizons]
              for v in ("predicted", "variance")}
    ref = h_cost["predicted"][0]
    row = lambda title, d: f"| {title} | " + " | ".join(f"{d[a]:.3f}" for a in algs) + " |"  # noqa: E731
    lines = [f"# Ship study: {n_sc} random sea states ({seconds:.0f} s)", "",
             "| | Alg. 1 baseline | Alg. 2 known | Alg. 3 predicted | Alg. 4 predicted+variance |",
             "| --- | ---: | ---: | ---: | ---: |",
             row("squared torque, per joint / baseline, mean (Table 4.8)", sq),
             row("cost int tau^T D tau / baseline, mean", cost),
             row("max torque, mean, largest = 1 (Table 4.9)", mx), "",
             "| horizon = re-plan interval [s] | Alg. 3 | Alg. 4 |", "| ---: | ---: | ---: |"]
    for i, h in enumerate(horizons):
        lines.append(f"| {h:g} | {h_cost['predicted'][i] / ref:.3f} | {h_cost['variance'][i] / ref:.3f} |")
    lines.append("(Table 4.10's normalisation: cost / baseline, Alg. 3 at the first horizon = 1)")
    rel = {k: r["cost"] / results["baseline"]["cost"] for k, r in results.items()}
    lines += ["", "| plan | median cost / baseline | share of sea states below baseline |", "| --- | ---: | ---: |"]
    lines += [f"| {k} | {np.median(v):.3f} | {np.mean(v < 1):.2f} |" for k, v in rel.items() if k != "baseline"]
    order = sorted(algs, key=lambda a: sq[a])
    lines += ["", "ordering by mean squared torque (Table 4.8): " + " < ".join(LABELS[a] for a in order)]
    if meta is not None:
        lines.append(f"settings: {meta['settings']}")
    text = "\n".join(lines)
    print(text)
    with open(os.path.join(out, "ship_study.md"), "w") as f:
        f.write(text + "\n")
    with open(os.path.join(out, "ship_study.csv"), "w") as f:
        cols = ["Hs", "Tp", "heading"] if meta is not None else []
        plans = [k for k in rel if k != "baseline"]
        f.write(",".join(["scenario", *cols, "baseline_cost", *[f"{k}/baseline" for k in plans]]) + "\n")
        for i in range(n_sc):
            vals = [f"{meta[c][i]:.4f}" for c in cols] + [f"{results['baseline']['cost'][i]:.6g}"]
            f.write(",".join([str(i), *vals, *[f"{rel[k][i]:.5f}" for k in plans]]) + "\n")
    with open(os.path.join(out, "ship_study.json"), "w") as f:
        json.dump({k: {kk: vv.tolist() for kk, vv in v.items()} for k, v in results.items()}
                  | {"horizons": horizons}, f)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    names = [LABELS[a] for a in algs]
    ax[0].bar(names, [sq[a] for a in algs])
    ax[0].set_title("squared torque / baseline (Table 4.8)")
    ax[1].bar(names, [mx[a] for a in algs])
    ax[1].set_title("max torque, largest = 1 (Table 4.9)")
    for a in ax[:2]:
        a.tick_params(axis="x", labelrotation=25, labelsize=7)
    ax[2].plot(horizons, np.array(h_cost["predicted"]) / ref, "o-", label="Alg. 3")
    ax[2].plot(horizons, np.array(h_cost["variance"]) / ref, "s-", label="Alg. 4")
    ax[2].set_xlabel("horizon = re-plan interval [s]")
    ax[2].set_title("cost vs horizon (Table 4.10)")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "ship_study.png"), dpi=120)
    plt.close(fig)
    print("saved", os.path.join(out, "ship_study.md"), "and .csv, .json, .png")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", choices=("ship4dof", "seastate"), default="ship4dof")
    parser.add_argument("--study", action="store_true", help="the 200-scenario study (Tables 4.8-4.10)")
    parser.add_argument("--n", type=int, default=None, help="study: number of sea states (200; 4 with --quick)")
    parser.add_argument("--horizons", default=None, help="study: comma-separated horizons in s (1,3,4,5,6,7)")
    parser.add_argument("--sensitivity", action="store_true", help="section 3.5.4's ordering vs arm mass, roll sign")
    parser.add_argument("--scales", default="0.5,1,2,4", help="sensitivity: arm mass scales")
    parser.add_argument("--layouts", default="up,horizontal", help="sensitivity: boom_zero layouts of ship_4dof")
    parser.add_argument("--static-local", action="store_true",
                        help="3.5.4: every local optimum of the static-base plan on the true roll")
    parser.add_argument("--starts", type=int, default=96, help="static-local: random starts")
    parser.add_argument("--quick", action="store_true", help="small CPU smoke run")
    parser.add_argument("--hs", type=float, default=3.0)
    parser.add_argument("--tp", type=float, default=11.0)
    parser.add_argument("--heading-deg", type=float, default=70.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="plan_results")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # the planners' validation runs are float64
    if args.static_local:
        return static_local_optima(args)
    study(args) if args.study else sensitivity(args) if args.sensitivity else single(args)


if __name__ == "__main__":
    main()
