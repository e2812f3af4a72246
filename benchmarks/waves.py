"""Ship-motion throughput by batch size: sea-state synthesis, base_motion, AR fit + predict.

Three float32 workloads of ``jit(vmap(...))`` over a batch of B sea states (JONSWAP through the
embedded supply-vessel RAOs, 128 components): building the ShipMotion pytrees, evaluating
``base_motion`` (pose, body twist and its derivative) at one time each, and the planner's
receding-horizon step (AR(12) fit on 400 samples of 6 DoFs + 20-step prediction with variances,
SVD least squares and normal equations).
Median of repetitions, compile time reported separately (timing helpers of benchmarks/core.py).

    python -m benchmarks.waves --quick --out /tmp/waves     # CPU smoke
    python -m benchmarks.waves --out benchmarks/results     # GPU: batches 1 .. 2^16
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from core import compile_fn, device_slug, time_compiled  # noqa: E402

from jaxvm import prediction, waves  # noqa: E402

N_COMPONENTS, AR_ORDER, HISTORY, HORIZON = 128, 12, 400, 20


def sea_states(rao, Hs, Tp, heading, keys):
    return jax.vmap(lambda h, t, b, k: waves.sea_state_motion(rao, h, t, b, k, n_components=N_COMPONENTS))(
        Hs, Tp, heading, keys)


def evaluate(motions, t):
    return jax.vmap(waves.base_motion)(motions, t)


def history(motion):
    """eta at 2 Hz over the last HISTORY samples: (HISTORY, 6)."""
    return jax.vmap(lambda s: waves.motion_eta(motion, s)[0])(0.5 * jnp.arange(HISTORY, dtype=jnp.float32))


def ar_step(solver):
    def one(h):
        return prediction.ar_predict(prediction.ar_fit(h, AR_ORDER, solver), h, HORIZON)

    return jax.vmap(one)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-log2", type=int, default=None)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="small batches and few repetitions (CPU smoke)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    args = ap.parse_args(argv)
    dev = jax.devices()[0]
    max_log2 = args.max_log2 if args.max_log2 is not None else (6 if args.quick else 16 if dev.platform == "gpu"
                                                                 else 10)
    reps = 2 if args.quick else args.reps
    rao = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), waves.supply_vessel_rao())
    rows = []
    for k in range(0, max_log2 + 1, 2):
        B = 2**k
        rng = np.random.default_rng(k)
        Hs = jnp.asarray(rng.uniform(1.0, 5.0, B), jnp.float32)
        Tp = jnp.asarray(rng.uniform(6.0, 14.0, B), jnp.float32)
        heading = jnp.asarray(rng.uniform(0.0, 2 * np.pi, B), jnp.float32)
        keys = jax.random.split(jax.random.key(k), B)
        row = dict(batch=B)
        fn, row["sea_state_compile_s"] = compile_fn(sea_states, rao, Hs, Tp, heading, keys)
        t, _, _ = time_compiled(fn, [(rao, Hs, Tp, heading, keys)], reps, 0.05)
        row["sea_states_per_s"] = B / t
        motions = fn(rao, Hs, Tp, heading, keys)
        times = jnp.asarray(rng.uniform(0.0, 600.0, B), jnp.float32)
        fn, row["base_motion_compile_s"] = compile_fn(evaluate, motions, times)
        t, _, _ = time_compiled(fn, [(motions, times)], reps, 0.05)
        row["base_motion_evals_per_s"] = B / t
        histories = jax.jit(jax.vmap(history))(motions)
        for solver in prediction.SOLVERS:
            fn, row[f"ar_{solver}_compile_s"] = compile_fn(ar_step(solver), histories)
            t, _, _ = time_compiled(fn, [(histories,)], reps, 0.05)
            row[f"ar_{solver}_fit_predict_per_s"] = B / t
        rows.append(row)
        print(json.dumps(row), flush=True)
    os.makedirs(args.out, exist_ok=True)
    slug = device_slug(dev.device_kind)
    path = os.path.join(args.out, f"waves_{slug}{'_quick' if args.quick else ''}.json")
    with open(path, "w") as f:
        json.dump(dict(benchmark="ship motion", device=dev.device_kind, jax=jax.__version__, dtype="float32",
                       n_components=N_COMPONENTS, ar_order=AR_ORDER, history=HISTORY, horizon=HORIZON,
                       rows=rows), f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
