"""Recovery study of :mod:`jaxvm.sysid`: recovered parameters against the truth, the noise level
and the record length (issue 20, point 5). float64.

* ``rigid``: the BlueROV2 + 4-DoF arm preset (``presets.marine.bluerov2_alpha5``, rigid part)
  simulated by MuJoCo C (``jaxvm.to_mjcf`` + ``mujoco.mj_step``, RK4, 1 kHz, multisine forces;
  :func:`jaxvm.sysid.record.simulate_mujoco`), noise on every channel
  (:func:`jaxvm.sysid.record.add_noise`), least squares on the regressor
  (:func:`jaxvm.sysid.inertial.identify`). The 50 parameters have 38 identifiable combinations
  (base parameters, QR with pivoting); each is compared with the same combination of the true
  parameters. Error of a base parameter: ``|estimate - truth| / max(|truth|, scale)`` with scale
  the body's m, m rho or m rho^2 for masses, first moments and inertias (rho^2 = tr(I_o) / 2m, the
  body's radius of gyration about its origin): the relative error where the truth is not small,
  an error in units of the body's own size where the truth is zero (products of inertia of the
  symmetric links). The same data go through Pinocchio's ``computeJointTorqueRegressor`` (the
  Pinocchio twin of tests/pinocchio_model.py): its least-squares base parameters are compared
  with jaxvm's.
* ``hydro``: the BlueROV2 Heavy (``presets.marine.bluerov2_heavy``) simulated by jaxvm with
  thruster excitation (:func:`jaxvm.sysid.record.thruster_excitation`, 50 Hz, 4 RKMK4 substeps
  per sample); diagonal added mass, linear and quadratic damping (18 numbers) fitted by multiple
  shooting (:func:`jaxvm.sysid.shooting.fit`, 0.5 s windows, one RKMK4 step per sample, L-BFGS)
  from a guess 0.7-1.3 x the truth (2 N s/m, 2 N m s where the truth is zero). Relative errors
  where the truth is nonzero; the three zero linear dampings are reported as absolute values.

    python -m benchmarks.sysid --out benchmarks/results            # the committed study
    python -m benchmarks.sysid --quick --out /tmp/sysid             # a smoke run (tiny sizes)
    python -m benchmarks.sysid --only hydro --hydro-lengths 60 --hydro-noises 0.01 --tag h100 --out $OUT

Writes ``sysid_<tag>.json`` into ``--out`` after every fit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxvm  # noqa: E402
from jaxvm.presets import marine  # noqa: E402
from jaxvm.sysid import design, inertial, record, shooting  # noqa: E402


def pinocchio_base_parameters(model, rec, window, stride, beta):
    """Least-squares base parameters from Pinocchio's regressor on the same filtered samples, in
    jaxvm's parameters (each body's joint-frame parameters moved to the jaxvm body frame)."""
    import pinocchio as pin

    from tests.pinocchio_model import to_pinocchio

    ps = to_pinocchio(model)
    data = ps.model.createData()
    srec, vdot = record.smoothed(rec, window)
    keep = range(window, len(srec) - window, stride)
    rows, taus = [], []
    for k in keep:
        s = jaxvm.State(R=srec.R[k], p=srec.p[k], q=srec.q[k], v=srec.v[k])
        rows.append(np.array(pin.computeJointTorqueRegressor(ps.model, data, ps.configuration(s), srec.v[k],
                                                             vdot[k])))
        taus.append(srec.tau[k])
    Y = np.asarray(rows)  # columns: 10 per Pinocchio joint 1.., jaxvm body i <-> joint ps.joint_ids[i]
    cols = np.concatenate([np.arange(10) + 10 * (jid - 1) for jid in ps.joint_ids])
    Y = Y[:, :, cols]
    pi_joint = inertial.least_squares(Y, np.asarray(taus))
    pi_body = []
    for i in range(model.n + 1):
        g = ps.body_from_joint(i)  # pose of jaxvm body frame i in the Pinocchio joint frame
        pi_body.append(np.asarray(inertial.transform_parameters(pi_joint[10 * i:10 * i + 10], g.rotation,
                                                                 g.translation)))
    return beta @ np.concatenate(pi_body)


EXPERIMENTS = {
    "default": {},
    # the yaw joint driven 3 x harder than the others (multisine accelerations of order 9 rad/s^2)
    "yaw": {"joint_amplitude": [9.0, 3.0, 3.0, 3.0]},
    # the coordinate search of benchmarks/sysid_design.py under the limits of docs/sysid.md: the base's
    # roll and pitch moments driven 2 x harder, its forces and yaw moment and the joints' multisines cut
    # to a third or less (the knobs force 1, roll_pitch 6, yaw_moment 1, yaw_joint 0.3, joints 1)
    "roll_pitch": {"amplitude": [1.0, 1.0, 1.0, 6.0, 6.0, 1.0, 0.3, 1.0, 1.0, 1.0],
                   "f_max": [1.5] * 10, "joint_bandwidth": [0.5] * 4},
}
"""Rigid-body excitation experiments: keyword arguments of :func:`jaxvm.sysid.record.simulate_mujoco`."""


def rigid_study(noises, lengths, width, grid, window, stride, seeds, out, quick, experiment="default",
                weightings=inertial.WEIGHTINGS):
    model, _ = marine.bluerov2_alpha5(dtype=jnp.float64)
    t0 = time.perf_counter()
    full = record.simulate_mujoco(model, max(lengths), sample_dt=0.001, seed=0, **EXPERIMENTS[experiment])
    sim_s = time.perf_counter() - t0
    pi_true = np.asarray(inertial.model_parameters(model))
    scale = design.error_scales(pi_true)
    # the base parameters, once: pivoted QR of the default experiment's noiseless record's filtered
    # regression, so that every fit of every experiment is compared on the same combinations
    # (pivoting on a noisy regression, another window or another record can choose other, equally
    # valid ones)
    ref = full if experiment == "default" else record.simulate_mujoco(model, max(lengths), sample_dt=0.001, seed=0)
    idx, beta = inertial.base_parameters(inertial.filtered_regression(model, ref, width, grid)[0])
    middle = sorted(noises)[len(noises) // 2]
    cases = [(length, noise, seed, "filtered") for length in lengths for noise in noises
             for seed in range(seeds if noise > 0 else 1)]
    # the Savitzky-Golay path on the longest record, for the comparison (and Pinocchio's regressor)
    if experiment == "default":
        cases += [(max(lengths), noise, 0, "acceleration") for noise in sorted(noises) if noise <= middle]
    rows = list(out.get("rigid", {}).get("rows", []))  # rows of --merge'd runs come first
    for length, noise, seed, method in cases:
        base_rec = full.slice(0, int(round(length / full.dt)) + 1)
        rec = record.add_noise(base_rec, noise, np.random.default_rng(100 + seed))
        t0 = time.perf_counter()
        if method == "filtered":
            Y, F = inertial.filtered_regression(model, rec, width, grid)
        else:
            Y, F = inertial.acceleration_regression(model, rec, window, stride=stride)
        regression_s = time.perf_counter() - t0
        for weighting in weightings:
            t0 = time.perf_counter()
            res = inertial.fit_regression(model, Y, F, weighting)
            fit_s = regression_s + time.perf_counter() - t0
            bt, be = beta @ pi_true, beta @ res.pi
            err = np.abs(be - bt) / np.maximum(np.abs(bt), scale[idx])
            # standard errors of these combinations (the fit's own base set may differ)
            G = np.linalg.lstsq(res.beta.T, beta.T, rcond=None)[0].T  # beta = G res.beta
            std = np.sqrt(np.einsum("ij,j,ij->i", G, res.base_std ** 2, G))
            z = np.abs(be - bt) / std
            nonzero = np.abs(bt) > 1e-9 * scale[idx]
            row = dict(length_s=length, noise=noise, seed=seed, method=method, weighting=weighting,
                       experiment=experiment, fit_s=fit_s, n_base=int(len(idx)),
                       max_err_nonzero=float(err[nonzero].max()), max_err_zero=float(err[~nonzero].max()),
                       max_z=float(z.max()), n_nonzero=int(nonzero.sum()), n_within_2pct=int((err <= 0.02).sum()),
                       base=[dict(name=f"{inertial.PARAMETER_NAMES[i % 10]}[{model.body_names[i // 10]}]",
                                  truth=float(a), estimate=float(b), std=float(s), error=float(e))
                             for i, a, b, s, e in zip(idx, bt, be, std, err, strict=True)])
            if method == "acceleration" and noise == middle and weighting == "rms":
                bp = pinocchio_base_parameters(model, rec, window, stride, beta)
                row["pinocchio_max_rel_diff"] = float(np.max(np.abs(bp - be) / np.maximum(np.abs(be), scale[idx])))
            rows.append(row)
            print(f"rigid {experiment} {method} {weighting} {length:5.1f} s noise {noise:.3f} seed {seed}: max error "
                  f"{row['max_err_nonzero']:.4f} (nonzero truth), {row['max_err_zero']:.4f} (zero truth, body units), "
                  f"{row['max_z']:.1f} std; {row['n_within_2pct']}/{row['n_base']} within 2 %"
                  + (f"; vs Pinocchio {row['pinocchio_max_rel_diff']:.2e}" if "pinocchio_max_rel_diff" in row
                     else ""), flush=True)
        out["rigid"] = dict(preset="bluerov2_alpha5", simulator="MuJoCo C mj_step RK4, 1 kHz", sim_s=sim_s,
                            width=width, grid=grid, window=window, stride=stride, rows=rows,
                            experiments={k: v for k, v in EXPERIMENTS.items()
                                         if k in {r.get("experiment", "default") for r in rows}})
        yield


def hydro_guess(hyd, rng):
    f = lambda x: x * rng.uniform(0.7, 1.3, x.shape)
    arrays = {}
    for q in ("added_mass", "drag_linear", "drag_quadratic"):
        A = np.asarray(getattr(hyd, q)).copy()
        d = np.diagonal(A[0])
        A[0] = np.diag(np.where(d > 0, f(d), 2.0))
        arrays[q] = jnp.asarray(A)
    return dataclasses.replace(hyd, **arrays)


def hydro_study(noises, lengths, window_steps, iterations, out, quick, substeps=1, seeds=1):
    model, hyd = marine.bluerov2_heavy(dtype=jnp.float64)
    dt = 0.02
    t, inputs, command = record.thruster_excitation(model, hyd, max(lengths), dt, seed=0)
    full = record.simulate(jaxvm.System.make(model, hydro=hyd), jaxvm.State.make(model), t, inputs, command,
                           substeps=4)
    body = model.body_names[0]
    spec = shooting.Parametrisation(added_mass=(body,), drag_linear=(body,), drag_quadratic=(body,))
    guess = hydro_guess(hyd, np.random.default_rng(5))
    rows = list(out.get("hydro", {}).get("rows", []))  # rows of --merge'd runs come first
    for length in lengths:
        base_rec = full.slice(0, int(round(length / dt)) + 1)
        for noise, seed in [(n, s) for n in noises for s in range(seeds if n > 0 else 1)]:
            rec = record.add_noise(base_rec, noise, np.random.default_rng(7 + seed))
            t0 = time.perf_counter()
            res = shooting.fit(model, guess, rec, spec, window_steps=window_steps, iterations=iterations,
                               integrator_substeps=substeps)
            fit_s = time.perf_counter() - t0
            row = dict(length_s=length, noise=noise, seed=seed, fit_s=fit_s, iterations=len(res.losses) - 1,
                       loss_first=float(res.losses[0]), loss_last=float(res.losses[-1]))
            worst = 0.0
            for q in ("added_mass", "drag_linear", "drag_quadratic"):
                tr = np.diagonal(np.asarray(getattr(hyd, q))[0])
                es = np.diagonal(np.asarray(getattr(res.hydro, q))[0])
                g = np.diagonal(np.asarray(getattr(guess, q))[0])
                rel = np.where(tr > 0, np.abs(es - tr) / np.where(tr > 0, tr, 1.0), np.nan)
                worst = max(worst, float(np.nanmax(rel)))
                row[q] = dict(truth=tr.tolist(), estimate=es.tolist(), guess=g.tolist(), rel_error=rel.tolist())
            row["max_rel_error"] = worst
            rows.append(row)
            zero = [row["drag_linear"]["estimate"][j] for j in (1, 3, 5)]
            print(f"hydro {length:5.1f} s noise {noise:.3f} seed {seed}: max rel error {worst:.4f}; zero linear "
                  f"dampings estimated {np.round(zero, 3).tolist()}; {row['iterations']} iterations, {fit_s:.0f} s",
                  flush=True)
            out["hydro"] = dict(preset="bluerov2_heavy", simulator="jaxvm rollout RKMK4 4 x 5 ms per 20 ms sample",
                                window_steps=window_steps, dt=dt, rows=rows)
            yield


def markdown(out) -> str:
    """The study's tables (docs/sysid.md includes them)."""
    lines = []
    if "rigid" in out:
        r = out["rigid"]
        lines += [f"Rigid body, {r['preset']} ({r['simulator']}), least squares on the regressor: "
                  f"filtered (Hann windows of {r['width']} samples, no differentiation) or acceleration "
                  f"(Savitzky-Golay window {r['window']} samples, every {r['stride']}th sample); "
                  f"{r['rows'][0]['n_base']} base parameters, {r['rows'][0]['n_nonzero']} of them nonzero. Weighting: "
                  "covariance (generalised least squares, the inverse residual covariance across the coordinates) "
                  "or rms (each coordinate scaled by the RMS of its forces). Experiments (keyword arguments of "
                  "`record.simulate_mujoco`): " + "; ".join(f"{k}: {json.dumps(v) if v else 'the defaults'}"
                                                          for k, v in r.get("experiments", {}).items()) + ".", "",
                  "| experiment | record | noise | seed | method | weighting | max error, nonzero base parameters | "
                  "max error, zero ones (body units) | max error / standard error | within 2 % | fit (s) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in r["rows"]:
            lines.append(f"| {row.get('experiment', 'default')} | {row['length_s']:g} s | {100 * row['noise']:g} % | "
                         f"{row['seed']} | {row['method']} | {row.get('weighting', 'rms')} | "
                         f"{100 * row['max_err_nonzero']:.2f} % | {100 * row['max_err_zero']:.1f} % | "
                         f"{row['max_z']:.1f} | {row['n_within_2pct']}/{row['n_base']} | {row['fit_s']:.0f} |")
        pin = [row for row in r["rows"] if "pinocchio_max_rel_diff" in row]
        if pin:
            lines += ["", f"Pinocchio's `computeJointTorqueRegressor` on the same samples "
                      f"({pin[0]['length_s']:g} s, {100 * pin[0]['noise']:g} % noise): its base parameters differ "
                      f"from jaxvm's by at most {pin[0]['pinocchio_max_rel_diff']:.1e} (relative)."]
    if "hydro" in out:
        h = out["hydro"]
        lines += ["", f"Hydrodynamics, {h['preset']} ({h['simulator']}), multiple shooting, "
                  f"{h['window_steps']}-sample windows of {h['dt']:g} s, L-BFGS; relative errors of the 15 nonzero "
                  "coefficients and the estimates of the 3 zero linear dampings (v, p, r):", "",
                  "| record | noise | seed | max rel. error | added mass (max) | linear damping (max) | quadratic "
                  "damping (max) | zero linear dampings | iterations | fit (s) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in h["rows"]:
            mx = {q: 100 * np.nanmax(np.asarray(row[q]["rel_error"], float))
                  for q in ("added_mass", "drag_linear", "drag_quadratic")}
            zero = ", ".join(f"{row['drag_linear']['estimate'][j]:.3f}" for j in (1, 3, 5))
            lines.append(f"| {row['length_s']:g} s | {100 * row['noise']:g} % | {row.get('seed', 0)} | "
                         f"{100 * row['max_rel_error']:.2f} % | "
                         f"{mx['added_mass']:.2f} % | {mx['drag_linear']:.2f} % | {mx['drag_quadratic']:.2f} % | "
                         f"{zero} | {row['iterations']} | {row['fit_s']:.0f} |")
    if out.get("commands"):
        load = out.get("load_average_at_start")
        lines += ["", "Made by (in this order, each run merging the previous file): "
                  + "; ".join(f"`{c}`" for c in out["commands"])
                  + f". Machine: {out.get('machine', '?')}, {out.get('device', '?')}"
                  + (f", load average {', '.join(f'{x:.1f}' for x in load)} (1, 5, 15 min) at the start of the last"
                     " run" if load else "") + "."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--tag", default="cpu")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run of the pipeline")
    p.add_argument("--only", choices=("rigid", "hydro"), default=None)
    p.add_argument("--merge", nargs="*", default=(), help="JSON files of earlier runs whose studies are kept")
    p.add_argument("--rigid-lengths", type=float, nargs="+", default=[10.0, 30.0], help="record lengths (s)")
    p.add_argument("--rigid-noises", type=float, nargs="+", default=[0.0, 0.01, 0.03], help="noise levels")
    p.add_argument("--rigid-seeds", type=int, default=3, help="noise seeds per rigid row")
    p.add_argument("--rigid-experiment", choices=tuple(EXPERIMENTS), default="default",
                   help="the excitation of the rigid record (EXPERIMENTS)")
    p.add_argument("--rigid-weightings", nargs="+", choices=inertial.WEIGHTINGS, default=list(inertial.WEIGHTINGS))
    p.add_argument("--hydro-lengths", type=float, nargs="+", default=[30.0, 60.0], help="record lengths (s)")
    p.add_argument("--hydro-noises", type=float, nargs="+", default=[0.0, 0.01, 0.03], help="noise levels")
    p.add_argument("--hydro-substeps", type=int, default=1, help="RKMK4 steps per sample period in the fit")
    p.add_argument("--hydro-iterations", type=int, default=1000, help="L-BFGS iterations at most")
    p.add_argument("--hydro-seeds", type=int, default=2, help="noise seeds per noisy row")
    a = p.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    os.makedirs(a.out, exist_ok=True)
    out = dict(machine=platform.processor() or platform.machine(), device=str(jax.devices()[0]),
               dtype="float64", command="python -m benchmarks.sysid " + " ".join(argv or []),
               load_average_at_start=os.getloadavg())
    path = os.path.join(a.out, f"sysid_{a.tag}.json")
    commands = []
    for other in a.merge:
        with open(other) as f:
            earlier = json.load(f)
        out.update({k: v for k, v in earlier.items() if k in ("rigid", "hydro")})
        commands += earlier.get("commands", [earlier["command"]] if "command" in earlier else [])
    out["commands"] = commands + [out["command"]]  # the runs whose rows the file holds, this one last
    if a.quick:
        studies = [rigid_study([0.01], [2.0], 100, 5, 51, 20, 1, out, True),
                   hydro_study([0.01], [4.0], 10, 5, out, True)]
    else:
        studies = [rigid_study(a.rigid_noises, a.rigid_lengths, 200, 1, 201, 5, a.rigid_seeds, out, False,
                               a.rigid_experiment, a.rigid_weightings),
                   hydro_study(a.hydro_noises, a.hydro_lengths, 25, a.hydro_iterations, out, False,
                               a.hydro_substeps, a.hydro_seeds)]
    if a.only:
        studies = [studies[0 if a.only == "rigid" else 1]]
    for study in studies:
        for _ in study:
            with open(path, "w") as f:
                json.dump(out, f, indent=1)
            with open(path[:-5] + ".md", "w") as f:
                f.write(markdown(out))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
