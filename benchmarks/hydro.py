"""Marine benchmark: RK4 env-steps/s of the UVMS presets with and without hydrodynamics, vs MJX.

Systems: ``presets.marine.bluerov2_alpha5`` (BlueROV2 Heavy + 4-DoF arm, nv = 10) and
``presets.marine.rexrov_arm6`` (RexROV + 6-DoF arm, nv = 12), float32. Series, each
``jit(vmap(scan K x step))`` over a batch of random states with fixed random generalised forces:

* ``rigid``: ``jaxvm.rollout`` of the rigid-body model (no water);
* ``hydro``: ``jaxvm.rollout`` of ``jaxvm.System.make(model, hydro=..., current=...)`` with
  everything on: added mass on every body, linear and quadratic damping on the relative velocity,
  buoyancy, a uniform current (0.3, 0.1, 0) m/s;
* ``hydro_box``: the same plus MuJoCo's inertia-box fluid model;
* ``mjx_box``: ``mjx.step`` (RK4) of the same system (``jaxvm.to_mjcf``, contacts off) with its
  inertia-box fluid model on (density, viscosity, wind = the current): MJX's only fluid model
  (no added mass, no buoyancy, no per-link drag coefficients), so this is not the same physics,
  only its nearest MJX counterpart.

``overhead`` = rigid steps/s / hydro steps/s - 1 (target: below 0.3). Method as in
``benchmarks/core.py`` (compile outside the timing, warm-up, median of ``--reps``).

    python -m benchmarks.hydro --quick --out /tmp/hydro            # CPU smoke (seconds)
    python -m benchmarks.hydro --max-log2 16 --out $OUT             # GPU

Writes ``hydro_<tag>.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from benchmarks.core import compile_timed, mjx_data, mjx_fn, time_compiled
from jaxvm.presets import marine

CURRENT = (0.3, 0.1, 0.0)
SYSTEMS = {"bluerov2_alpha5": marine.bluerov2_alpha5, "rexrov_arm6": marine.rexrov_arm6}


def make_inputs(model, batch, seed, dtype):
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(batch, 4))
    R = jax.vmap(jaxvm.lie.quat_to_rot)(jnp.asarray(quat / np.linalg.norm(quat, axis=1, keepdims=True)))
    state = jaxvm.State(R=R.astype(dtype), p=jnp.asarray(rng.normal(size=(batch, 3)), dtype),
                        q=jnp.asarray(rng.normal(size=(batch, model.n)) * 0.5, dtype),
                        v=jnp.asarray(rng.normal(size=(batch, model.nv)) * 0.3, dtype))
    scale = np.sqrt(np.diag(np.asarray(jaxvm.mass_matrix(model, jnp.zeros(model.n)), float)))
    tau = jnp.asarray(rng.normal(size=(batch, model.nv)) * scale * 0.1, dtype)
    return state, tau


def rollout_fn(steps, dt, h=None):
    current = jnp.asarray(CURRENT)

    def one(model, state, tau):
        if h is None:
            system = jaxvm.System.make(model, integrator="rk4")
        else:
            system = jaxvm.System.make(model, hydro=h, current=current.astype(state.v.dtype), integrator="rk4")

        def body(s, _):
            return jaxvm.step(system, s, tau, dt), None

        return jax.lax.scan(body, state, None, length=steps)[0]

    return jax.vmap(one, in_axes=(None, 0, 0))


def mjx_box_setup(model, h, dt):
    import mujoco
    from mujoco import mjx

    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model, geoms=False))
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = dt
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    mj.opt.density, mj.opt.viscosity = float(h.density), float(h.viscosity)
    mj.opt.wind[:] = CURRENT
    return mj, mjx.put_model(mj, impl="jax")


SERIES = ("rigid", "hydro", "hydro_box", "mjx_box")


def lower_system(name, batches, steps, dt, dtype, series):
    """Trace and lower every (series, batch) program of one system: {(series, batch): (lowered,
    argument sets)}. Compiling is left to the caller's thread pool."""
    model, h = SYSTEMS[name](dtype)
    h_box = dataclasses.replace(h, viscosity=jnp.asarray(1e-3, dtype), inertia_box=True)  # water, 1 mPa s
    jobs = {}
    for batch in batches:
        sets = [make_inputs(model, batch, seed, dtype) for seed in range(3)]
        for key, hh in (("rigid", None), ("hydro", h), ("hydro_box", h_box)):
            if key in series:
                args = [(model, *s) for s in sets]
                jobs[(key, batch)] = (jax.jit(rollout_fn(steps, dt, hh)).lower(*args[0]), args)
        if "mjx_box" in series:
            mj, mx = mjx_box_setup(model, h_box, dt)
            args = [(mx, mjx_data(mj, mx, model, *s)) for s in sets]
            jobs[("mjx_box", batch)] = (jax.jit(mjx_fn(steps)).lower(*args[0]), args)
    return jobs


def time_system(name, jobs, futures, steps, reps, min_rep_s):
    """Time the compiled programs of one system, largest batch first (a cut-off run keeps the
    numbers that matter most): one row per batch."""
    rows = []
    for batch in sorted({b for _, b in jobs}, reverse=True):
        row = dict(batch=batch, steps_per_call=steps)
        for key in SERIES:
            if (key, batch) not in jobs:
                continue
            fn, c = futures[(key, batch)].result()
            sec, raw, _ = time_compiled(fn, jobs[(key, batch)][1], reps, min_rep_s)
            row[f"{key}_steps_per_s"] = batch * steps / sec
            row[f"{key}_compile_s"] = c
            row[f"{key}_raw_s"] = raw
        for key in ("hydro", "hydro_box"):
            if f"{key}_steps_per_s" in row and "rigid_steps_per_s" in row:
                row["overhead" + key[5:]] = row["rigid_steps_per_s"] / row[f"{key}_steps_per_s"] - 1
        print(f"{name} batch {batch:>8}: " + "  ".join(
            f"{k} {row[k + '_steps_per_s']:.3e}" for k in SERIES if k + "_steps_per_s" in row)
            + (f"  hydro overhead {100 * row['overhead']:+.0f}%" if "overhead" in row else ""), flush=True)
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--tag", default=None)
    ap.add_argument("--quick", action="store_true", help="CPU smoke: the BlueROV2 + arm, batch 4, 5 steps, 1 rep")
    ap.add_argument("--min-log2", type=int, default=0)
    ap.add_argument("--max-log2", type=int, default=None, help="default 16 on GPU, 10 on CPU")
    ap.add_argument("--log2-step", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--min-rep-s", type=float, default=0.05)
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--series", default=",".join(SERIES), help="comma list of " + ", ".join(SERIES))
    ap.add_argument("--compile-workers", type=int, default=None,
                    help="compile threads (default 12 on GPU; 0 = one at a time in the main thread)")
    a = ap.parse_args(argv)
    if a.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float32 if a.dtype == "float32" else jnp.float64
    gpu = jax.default_backend() != "cpu"
    systems = a.systems.split(",")
    if a.quick:
        batches, steps, reps, min_rep, systems = [4], 5, 1, 0.0, ["bluerov2_alpha5"]
    else:
        top = a.max_log2 if a.max_log2 is not None else (16 if gpu else 10)
        batches = [2 ** k for k in range(a.min_log2, top + 1, a.log2_step)]
        steps, reps, min_rep = a.steps, a.reps, a.min_rep_s
    device = jax.devices()[0]
    result = dict(device=getattr(device, "device_kind", str(device)), backend=jax.default_backend(),
                  platform=platform.platform(), jax=jax.__version__, dtype=a.dtype, dt=a.dt, current=CURRENT,
                  jaxvm_implementation=jaxvm.linalg.resolve_impl("auto"), quick=a.quick, systems={})
    os.makedirs(a.out, exist_ok=True)
    tag = a.tag or ("quick" if a.quick else result["device"].replace(" ", "_").lower())
    path = os.path.join(a.out, f"hydro_{tag}.json")
    series = tuple(s for s in a.series.split(",") if not (s == "mjx_box" and a.no_mjx))
    workers = a.compile_workers if a.compile_workers is not None else (12 if gpu else 0)
    pool = concurrent.futures.ThreadPoolExecutor(workers) if workers else None
    jobs, futures = {}, {}
    for name in systems:  # lower everything first; on a GPU the compiles run in threads meanwhile
        jobs[name] = lower_system(name, batches, steps, a.dt, dtype, series)
        for key, (low, _) in jobs[name].items():
            futures[name, key] = pool.submit(compile_timed, low) if pool else _Later(low)
    for name in systems:  # the JSON is rewritten after each system: a cut-off run keeps what it timed
        mine = {key: futures[name, key] for key in jobs[name]}
        result["systems"][name] = time_system(name, jobs[name], mine, steps, reps, min_rep)
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        print("wrote", path, flush=True)
    if pool:
        pool.shutdown(cancel_futures=True)


class _Later:
    """Compile in the main thread when asked (CPU: concurrent XLA CPU compiles can hang a 2-core box)."""

    def __init__(self, lowered):
        self.lowered = lowered

    def result(self):
        return compile_timed(self.lowered)




if __name__ == "__main__":
    main()
