"""Command line of :mod:`jaxvm.sysid`: simulate a record, fit a preset to it, write the fit.

    python -m jaxvm.sysid simulate --preset bluerov2_alpha5 --seconds 60 --noise 0.01 --out rec.npz
    python -m jaxvm.sysid fit-hydro --preset bluerov2_alpha5 --record rec.npz --out fitted.json
    python -m jaxvm.sysid simulate --preset bluerov2_alpha5 --source mujoco --seconds 30 --dt 0.001 \\
        --noise 0.01 --out rigid.npz
    python -m jaxvm.sysid fit-rigid --preset bluerov2_alpha5 --record rigid.npz --out rigid.json

``fit-hydro`` identifies the diagonal added mass and linear and quadratic damping of ``--bodies``
(default: the vehicle) by multiple shooting (:func:`jaxvm.sysid.shooting.fit`) from the preset's
values as the initial guess (``--guess-scale`` scales them); ``fit-rigid`` the inertial
parameters of every body by least squares on the regressor (:func:`jaxvm.sysid.inertial.identify`).
Both write a JSON file that :func:`jaxvm.sysid.fitted.apply_file` loads back into the preset.
Everything runs in float64.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys


def presets():
    from jaxvm.presets import marine

    return {"bluerov2_heavy": marine.bluerov2_heavy, "bluerov2_alpha5": marine.bluerov2_alpha5,
            "rexrov": marine.rexrov, "rexrov_arm6": marine.rexrov_arm6, "remus100": marine.remus100}


PRESET_NAMES = ("bluerov2_heavy", "bluerov2_alpha5", "rexrov", "rexrov_arm6", "remus100")
HYDRO_QUANTITIES = ("added_mass", "drag_linear", "drag_quadratic")


def _positive(kind):
    def parse(text):
        try:
            x = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a positive {kind.__name__}, got {text!r}") from None
        if not x > 0:
            raise argparse.ArgumentTypeError(f"expected a positive {kind.__name__}, got {text!r}")
        return x
    return parse


def _nonnegative(text):
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}") from None
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return x


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m jaxvm.sysid", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate an excitation experiment and write a record (.npz)")
    s.add_argument("--preset", choices=PRESET_NAMES, required=True)
    s.add_argument("--source", choices=("jaxvm", "mujoco"), default="jaxvm",
                   help="jaxvm: with hydrodynamics (thruster excitation); mujoco: the rigid system in MuJoCo C")
    s.add_argument("--seconds", type=_positive(float), default=60.0)
    s.add_argument("--dt", type=_positive(float), default=None, help="sample period (jaxvm 0.02 s, mujoco 0.001 s)")
    s.add_argument("--noise", type=_nonnegative, default=0.01, help="measurement noise level (fraction of each "
                   "channel's standard deviation)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    h = sub.add_parser("fit-hydro", help="fit added mass and damping by multiple shooting")
    h.add_argument("--preset", choices=PRESET_NAMES, required=True)
    h.add_argument("--record", required=True)
    h.add_argument("--bodies", default=None, help="comma-separated body names (default: the vehicle)")
    h.add_argument("--quantities", default=",".join(HYDRO_QUANTITIES), help="comma-separated, of "
                   f"{', '.join(HYDRO_QUANTITIES)}")
    h.add_argument("--guess-scale", type=_positive(float), default=1.0, help="initial guess = preset x this")
    h.add_argument("--window-steps", type=_positive(int), default=25)
    h.add_argument("--iterations", type=_positive(int), default=300)
    h.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs")
    h.add_argument("--out", required=True)
    r = sub.add_parser("fit-rigid", help="fit the inertial parameters by least squares on the regressor")
    r.add_argument("--preset", choices=PRESET_NAMES, required=True)
    r.add_argument("--record", required=True)
    r.add_argument("--method", choices=("filtered", "acceleration"), default="filtered",
                   help="filtered: Hann-windowed momentum form, no differentiation; acceleration: Savitzky-Golay")
    r.add_argument("--width", type=_positive(int), default=200, help="filtered: Hann window (samples, even)")
    r.add_argument("--grid", type=_positive(int), default=1, help="filtered: every grid-th sample in the sums")
    r.add_argument("--window", type=_positive(int), default=201, help="acceleration: Savitzky-Golay window (odd)")
    r.add_argument("--stride", type=_positive(int), default=5, help="acceleration: every stride-th sample")
    r.add_argument("--weighting", choices=("rms", "covariance"), default="rms",
                   help="rms: each coordinate scaled by the RMS of its forces; covariance: generalised least "
                        "squares (the inverse residual covariance across the coordinates)")
    r.add_argument("--out", required=True)
    return p


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    for name in ("record",):
        path = getattr(args, name, None)
        if path is not None and not os.path.isfile(path):
            p.error(f"--{name}: no such file {path!r}")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        p.error(f"--out: directory {out_dir!r} does not exist")

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxvm
    from jaxvm.sysid import fitted, inertial, record, shooting

    model, hyd = presets()[args.preset](dtype=jnp.float64)
    try:
        if args.command == "simulate":
            if args.source == "mujoco":
                rec = record.simulate_mujoco(model, args.seconds, sample_dt=args.dt or 0.001, seed=args.seed)
            else:
                dt = args.dt or 0.02
                t, inputs, command = record.thruster_excitation(model, hyd, args.seconds, dt, seed=args.seed)
                rec = record.simulate(jaxvm.System.make(model, hydro=hyd), jaxvm.State.make(model), t, inputs,
                                      command, substeps=4)
            rec = record.add_noise(rec, args.noise, np.random.default_rng(args.seed + 1))
            record.save(args.out, rec)
            print(f"wrote {args.out}: {len(rec)} samples, dt = {rec.dt:g} s, noise {args.noise:g}")
            return 0
        rec = record.load(args.record, model, hyd)
        if args.command == "fit-rigid":
            res = inertial.identify(model, rec, args.method, width=args.width, grid=args.grid, window=args.window,
                                    stride=args.stride, weighting=args.weighting)
            fitted.save(args.out, fitted.collect(res.model, None, {"inertia": model.body_names}, args.preset))
            print(f"wrote {args.out}: {len(res.independent)} identifiable combinations of {res.pi.size} parameters")
            return 0
        bodies = tuple(args.bodies.split(",")) if args.bodies else (model.body_names[0],)
        quantities = tuple(args.quantities.split(","))
        bad = [q for q in quantities if q not in HYDRO_QUANTITIES]
        if bad:
            p.error(f"--quantities: {bad} not among {HYDRO_QUANTITIES}")
        spec = shooting.Parametrisation(**{q: bodies for q in quantities})
        spec.check(model)
        guess = hyd
        if args.guess_scale != 1.0:
            guess = dataclasses.replace(hyd, **{q: getattr(hyd, q) * args.guess_scale for q in quantities})
        res = shooting.fit(model, guess, rec, spec, window_steps=args.window_steps, iterations=args.iterations,
                           optimizer=args.optimizer)
        fitted.save(args.out, fitted.collect(res.model, res.hydro, {q: bodies for q in quantities}, args.preset))
        print(f"wrote {args.out}: loss {res.losses[0]:.4g} -> {res.losses[-1]:.4g} in {len(res.losses) - 1} iterations")
        return 0
    except ValueError as e:
        p.error(str(e))


if __name__ == "__main__":
    sys.exit(main())
