"""Excitation search for the rigid-body recovery of :mod:`benchmarks.sysid` (issue 20): a
coordinate search over a few physical knobs of :func:`jaxvm.sysid.record.simulate_mujoco`'s
excitation, each candidate judged by :func:`jaxvm.sysid.design.predicted_errors` (the estimator's
first-order errors under the acceptance noise model, ``draws`` noise draws, common to all
candidates) on its noiseless MuJoCo C record. float64.

Knobs (multipliers of the multisine accelerations, of order ``x`` rad/s^2 or m/s^2 on diag M(0)):
``force`` (base surge, sway, heave), ``roll_pitch`` (base roll and pitch moments), ``yaw_moment``
(base yaw moment), ``yaw_joint`` (arm joint 1), ``joints`` (joints 2-4), ``f_rot`` (the top
frequency of the base moments' and the yaw joint's multisines, Hz), ``yaw_bw`` (the yaw joint's PD
bandwidth, Hz). The default experiment is 3, 3, 3, 3, 3, 1.5, 0.5.

    python -m benchmarks.sysid_design --seconds 10 --draws 8 --out benchmarks/results

Writes ``sysid_design_<tag>.json`` after every candidate: the knobs, the predicted RMS error
of every base parameter (error scale of docs/sysid.md) for both weightings, and the motion's
ranges (joint angles and rates, vehicle speed and angular rate, joint torques).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxvm.presets import marine  # noqa: E402
from jaxvm.sysid import design, inertial, record  # noqa: E402

DEFAULT = dict(force=3.0, roll_pitch=3.0, yaw_moment=3.0, yaw_joint=3.0, joints=3.0, f_rot=1.5, yaw_bw=0.5)
"""The knobs of the default experiment (``simulate_mujoco``'s defaults)."""


def experiment(knobs) -> dict:
    """Keyword arguments of :func:`jaxvm.sysid.record.simulate_mujoco` for the knobs (module docstring)."""
    k = {**DEFAULT, **knobs}
    unknown = set(knobs) - set(DEFAULT)
    if unknown:
        raise ValueError(f"experiment: unknown knobs {sorted(unknown)}; the knobs are {sorted(DEFAULT)}")
    amplitude = [k["force"]] * 3 + [k["roll_pitch"]] * 2 + [k["yaw_moment"]] + [k["yaw_joint"]] + [k["joints"]] * 3
    f_max = [1.5] * 3 + [k["f_rot"]] * 4 + [1.5] * 3
    return dict(amplitude=amplitude, f_max=f_max, joint_bandwidth=[k["yaw_bw"], 0.5, 0.5, 0.5])


def motion(rec, m):
    """The ranges of a record: what an experiment asks of the vehicle and the arm."""
    speed = np.linalg.norm(rec.v[:, :3], axis=1)
    rate = np.linalg.norm(rec.v[:, 3:6], axis=1)
    return dict(max_abs_q=np.abs(rec.q).max(0).tolist(), max_abs_qdot=np.abs(rec.v[:, m:]).max(0).tolist(),
                max_joint_torque=np.abs(rec.tau[:, m:]).max(0).tolist(), max_speed=float(speed.max()),
                rms_speed=float(np.sqrt(np.mean(speed ** 2))), max_rate=float(rate.max()),
                rms_rate=float(np.sqrt(np.mean(rate ** 2))))


def evaluate(model, knobs, seconds, draws, reference, width=200):
    """Predicted errors (both weightings) and motion ranges of one candidate."""
    t0 = time.perf_counter()
    rec = record.simulate_mujoco(model, seconds, sample_dt=0.001, seed=0, **experiment(knobs))
    regression = inertial.filtered_regression(model, rec, width)
    idx, beta = reference if reference is not None else inertial.base_parameters(regression[0])
    out = dict(knobs={**DEFAULT, **knobs}, seconds=seconds, draws=draws, motion=motion(rec, model.m))
    names = [f"{inertial.PARAMETER_NAMES[i % 10]}[{model.body_names[i // 10]}]" for i in idx]
    for weighting in inertial.WEIGHTINGS:
        p = design.predicted_errors(model, rec, 0.01, draws, seed=11, width=width, weighting=weighting,
                                    beta=beta, independent=idx, regression=regression)
        rms = p.rms()
        order = np.argsort(rms)[::-1]
        out[weighting] = dict(worst=float(rms.max()), worst_at_30s=float(rms.max() * np.sqrt(seconds / 30.0)),
                              top=[(names[i], float(rms[i])) for i in order[:4]], rms=rms.tolist())
    out["eval_s"] = time.perf_counter() - t0
    return out, (idx, beta)


def benchmark_draws(model, knobs, seconds, seeds, reference, width=200):
    """The predicted errors on the noise draws of :mod:`benchmarks.sysid`'s rigid rows
    (``add_noise(rec, 0.01, default_rng(100 + seed))``), per seed and weighting: the count within
    2 % and the largest errors of the nonzero and the zero base parameters, as its table reports
    them, for a comparison with the real estimator's rows."""
    rec = record.simulate_mujoco(model, seconds, sample_dt=0.001, seed=0, **experiment(knobs))
    regression = inertial.filtered_regression(model, rec, width)
    idx, beta = reference
    rows = []
    for seed in range(seeds):
        for weighting in inertial.WEIGHTINGS:
            p = design.predicted_errors(model, rec, 0.01, 1, seed=100 + seed, width=width, weighting=weighting,
                                        beta=beta, independent=idx, regression=regression)
            err = np.abs(p.errors[0]) / p.scale
            nonzero = np.abs(p.truth) > 1e-9 * p.scale
            rows.append(dict(seed=seed, weighting=weighting, n_within_2pct=int((err <= 0.02).sum()),
                             max_err_nonzero=float(err[nonzero].max()), max_err_zero=float(err[~nonzero].max())))
            print(f"predicted {seconds:g} s seed {seed} {weighting}: {rows[-1]['n_within_2pct']}/{len(err)} within 2 %,"
                  f" nonzero {rows[-1]['max_err_nonzero']:.4f}, zero {rows[-1]['max_err_zero']:.4f}", flush=True)
    return dict(knobs={**DEFAULT, **knobs}, seconds=seconds, motion=motion(rec, model.m), rows=rows)


def markdown(runs) -> str:
    """One table of the candidates of several search runs (their JSON files' contents) and of
    their predictions on the benchmark's draws."""
    short = dict(force="F", roll_pitch="RP", yaw_moment="Y", yaw_joint="q1", joints="q2-4", f_rot="f", yaw_bw="bw")
    lines = ["| run | knobs (" + ", ".join(f"{v} = {k}" for k, v in short.items()) + ") | predicted RMS error, worst "
             "base parameter, covariance / rms weighting | x sqrt(T / 30 s), covariance | max vehicle speed (m/s) | "
             "max vehicle rate (rad/s) | max joint rates (rad/s) | max joint angles (rad) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for i, run in enumerate(runs):
        for c in run.get("candidates", []):
            m = c["motion"]
            knobs = ", ".join(f"{short[k]} {v:g}" for k, v in c["knobs"].items() if DEFAULT[k] != v) or "default"
            cov, rms = c["covariance"], c["rms"]
            lines.append(f"| {i + 1} | {knobs} | {100 * cov['worst']:.1f} % / {100 * rms['worst']:.1f} % "
                         f"| {100 * cov['worst_at_30s']:.1f} % | {m['max_speed']:.2f} | {m['max_rate']:.2f} | "
                         + ", ".join(f"{x:.1f}" for x in m["max_abs_qdot"]) + " | "
                         + ", ".join(f"{x:.2f}" for x in m["max_abs_q"]) + " |")
    draws = [b for run in runs for b in run.get("benchmark_draws", [])]
    if draws:
        lines += ["", "| knobs | record | seed | weighting | predicted within 2 % | predicted max error, nonzero | "
                  "predicted max error, zero ones |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for b in draws:
            knobs = ", ".join(f"{short[k]} {v:g}" for k, v in b["knobs"].items() if DEFAULT[k] != v) or "default"
            for r in b["rows"]:
                lines.append(f"| {knobs} | {b['seconds']:g} s | {r['seed']} | {r['weighting']} | "
                             f"{r['n_within_2pct']}/38 | {100 * r['max_err_nonzero']:.2f} % | "
                             f"{100 * r['max_err_zero']:.1f} % |")
    lines += ["", "Made by: " + "; ".join(f"`{run['command']}` (load {run['load_average_at_start'][0]:.1f})"
                                       for run in runs) + f"; machine {runs[0].get('machine', '?')} (2-core CPU)."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--tag", default="cpu")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--passes", type=int, default=1, help="coordinate-search passes")
    p.add_argument("--grid", type=json.loads, default=None,
                   help='JSON {knob: [values]} to search (default: a grid around the default experiment)')
    p.add_argument("--start", type=json.loads, default={}, help="JSON {knob: value}: the starting point")
    p.add_argument("--limits", type=json.loads, default={},
                   help='JSON {"max_rate": rad/s, "max_speed": m/s, "max_qdot": rad/s}: a candidate whose record '
                        "exceeds one is evaluated but not taken")
    p.add_argument("--benchmark-draws", type=json.loads, default=None,
                   help="JSON list of knob dicts: only predict each on the benchmark's noise draws (seeds 0-2)")
    p.add_argument("--table", nargs="*", default=None, help="JSON files of runs: write their table to --out and stop")
    a = p.parse_args(argv)
    if a.table is not None:
        runs = []
        for name in a.table:
            with open(name) as f:
                runs.append(json.load(f))
        with open(a.out, "w") as f:
            f.write(markdown(runs))
        return
    grid = a.grid or dict(roll_pitch=[1.0, 6.0, 9.0], yaw_joint=[1.0, 9.0], yaw_moment=[1.0, 6.0],
                          force=[1.0, 6.0], joints=[1.0, 6.0], f_rot=[3.0], yaw_bw=[0.2, 1.5])
    model, _ = marine.bluerov2_alpha5(dtype=jnp.float64)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, f"sysid_design_{a.tag}.json")
    out = dict(command="python -m benchmarks.sysid_design " + shlex.join(argv if argv is not None else sys.argv[1:]),
               machine=platform.processor() or platform.machine(), load_average_at_start=os.getloadavg(),
               objective="min over the two weightings of the largest predicted RMS error (error scale)",
               candidates=[])
    # the base parameters of the default experiment's noiseless record, as in benchmarks/sysid.py
    ref_rec = record.simulate_mujoco(model, a.seconds, sample_dt=0.001, seed=0)
    reference = inertial.base_parameters(inertial.filtered_regression(model, ref_rec, 200)[0])
    if a.benchmark_draws is not None:
        out["benchmark_draws"] = []
        for knobs in a.benchmark_draws:
            out["benchmark_draws"].append(benchmark_draws(model, knobs, a.seconds, 3, reference))
            with open(path, "w") as f:
                json.dump(out, f, indent=1)
        return

    def within(c):
        m = c["motion"]
        lim = {k: a.limits.get(k, np.inf) for k in ("max_rate", "max_speed", "max_qdot")}
        return (m["max_rate"] <= lim["max_rate"] and m["max_speed"] <= lim["max_speed"]
                and max(m["max_abs_qdot"]) <= lim["max_qdot"])

    def score(c):
        return min(c["rms"]["worst"], c["covariance"]["worst"]) if within(c) else np.inf
    best = dict(a.start)
    seen = {}

    def run(knobs):
        key = json.dumps({**DEFAULT, **knobs}, sort_keys=True)
        if key not in seen:
            c, _ = evaluate(model, knobs, a.seconds, a.draws, reference)
            seen[key] = c
            out["candidates"].append(c)
            print(f"{key}: rms {c['rms']['worst']:.4f} covariance {c['covariance']['worst']:.4f} "
                  f"(x sqrt(T/30): {c['covariance']['worst_at_30s']:.4f}); top {c['covariance']['top'][:2]}; "
                  f"|q| {np.round(c['motion']['max_abs_q'], 2).tolist()} |qdot| "
                  f"{np.round(c['motion']['max_abs_qdot'], 1).tolist()} speed {c['motion']['max_speed']:.2f} "
                  f"rate {c['motion']['max_rate']:.2f}; {c['eval_s']:.0f} s", flush=True)
            with open(path, "w") as f:
                json.dump(out, f, indent=1)
        return seen[key]

    current = run(best)
    for _ in range(a.passes):
        for knob, values in grid.items():
            for v in values:
                c = run({**best, knob: v})
                if score(c) < score(current):
                    best, current = {**best, knob: v}, c
        out["best"] = dict(knobs={**DEFAULT, **best}, score=score(current), limits=a.limits)
        with open(path, "w") as f:
            json.dump(out, f, indent=1)
    print("best", json.dumps({**DEFAULT, **best}), score(current))


if __name__ == "__main__":
    main()
