"""DEM step vs full SE(3) free-floating step, by batch size (issue: space benchmark).

The same spacecraft-manipulator (SPART's SC_3DoF or the 7-DoF iiwa satellite) simulated two
ways with RKMK4: the full SE(3) free-floating model (6 + n velocities) and its Dynamically
Equivalent Manipulator on SO(3) (3 + n velocities). Steps/s of ``jit(vmap(scan K x step))`` in
float32, median of repetitions, compile time reported separately (timing helpers shared with
benchmarks/core.py).

    python benchmarks/space.py --max-log2 12            # CPU
    python benchmarks/space.py --max-log2 20 --out $OUT # GPU
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from core import compile_timed, device_slug, time_compiled  # noqa: E402

import jaxvm  # noqa: E402
from jaxvm import dem, presets, space  # noqa: E402


def batch_states(model, B, seed, dtype):
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(B, 4))
    R = jaxvm.lie.quat_to_rot(jnp.asarray(quat / np.linalg.norm(quat, axis=1, keepdims=True), dtype))
    q = jnp.asarray(rng.uniform(-1, 1, size=(B, model.n)), dtype)
    qd = jnp.asarray(0.3 * rng.normal(size=(B, model.n)), dtype)
    make = jax.vmap(lambda R, q, qd: space.free_floating_state(model, R, jnp.zeros(3, dtype), q, qd))
    return make(R, q, qd)


def stepper(steps, dt):
    def rollout(model, state, tau):
        system = jaxvm.System.make(model)
        body = lambda s, _: (jaxvm.step(system, s, tau, dt), None)
        return jax.lax.scan(body, state, None, length=steps)[0]

    return jax.vmap(rollout, in_axes=(None, 0, 0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="satellite_iiwa7", choices=["sc_3dof", "satellite_iiwa7"])
    ap.add_argument("--max-log2", type=int, default=None)
    ap.add_argument("--min-log2", type=int, default=0)
    ap.add_argument("--compile-workers", type=int, default=None, help="compile threads (default 12 on GPU, 1 on CPU)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    args = ap.parse_args(argv)
    dtype = jnp.float32
    dev = jax.devices()[0]
    max_log2 = args.max_log2 if args.max_log2 is not None else (20 if dev.platform == "gpu" else 12)
    model = getattr(presets, args.preset)(dtype)
    dem_model = dem.from_space_manipulator(model, "end_effector")
    run = stepper(args.steps, 1e-3)
    # lower every program first, compile them in threads (XLA releases the GIL), then time
    jobs = {}
    for k in range(args.min_log2, max_log2 + 1, 4):
        B = 2**k
        full = batch_states(model, B, k, dtype)
        eq = jax.vmap(lambda s: dem.to_dem_state(model, s))(full)
        tau_full = jnp.zeros((B, model.nv), dtype).at[:, 6:].set(0.1)
        tau_dem = jnp.zeros((B, dem_model.nv), dtype).at[:, 3:].set(0.1)
        for name, m, s, u in (("full", model, full, tau_full), ("dem", dem_model, eq, tau_dem)):
            jobs[(name, B)] = ((m, s, u), jax.jit(run).lower(m, s, u))

    workers = args.compile_workers if args.compile_workers is not None else (12 if dev.platform == "gpu" else 1)
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        futures = {key: pool.submit(compile_timed, low) for key, (_, low) in jobs.items()}
        rows = []
        for B in sorted({B for _, B in jobs}):
            row = dict(batch=B)
            for name in ("full", "dem"):
                fn, c = futures[(name, B)].result()
                t, _, _ = time_compiled(fn, [jobs[(name, B)][0]], args.reps, 0.05)
                row[f"{name}_steps_per_s"] = B * args.steps / t
                row[f"{name}_compile_s"] = c
            row["dem_speedup"] = row["dem_steps_per_s"] / row["full_steps_per_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    os.makedirs(args.out, exist_ok=True)
    slug = device_slug(dev.device_kind)
    path = os.path.join(args.out, f"space_{slug}.json")
    with open(path, "w") as f:
        json.dump(dict(benchmark="space DEM vs full", device=dev.device_kind, jax=jax.__version__,
                       preset=args.preset, dtype="float32", integrator="rkmk4", steps_per_call=args.steps,
                       implementation=jaxvm.linalg.resolve_impl("auto"), rows=rows), f,
                  indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
