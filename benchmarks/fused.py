"""Time ``jaxvm.fused.rollout`` (one Pallas/Triton kernel for K RKMK4 steps of a block of
environments) against the XLA path (``jit(vmap(scan K x jaxvm.step))``, benchmarks/core.py's RK4
series) on the benchmark system of ``benchmarks/core.py``, over kernel block sizes, warps and
step-loop unroll depths.

Every configuration is compiled and timed in its own subprocess under a deadline
(``--compile-timeout-s``): a Triton compile that runs away is killed and reported, and the
next configuration runs. The JSON is rewritten after every configuration. The fused result is
compared with the XLA path's from the same states (both re-orthonormalise R after every step).

    python benchmarks/fused.py --out $OUT                                   # GPU, ~8 minutes at most
    python benchmarks/fused.py --batch 64 --steps 4 --blocks 32 --warps 1 --unrolls 1 \\
        --interpret --out /tmp/fused                                        # CPU smoke (Pallas interpreter)

Writes ``fused_<device>.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def measure(what, batch, steps, block, warps, unroll, interpret, reps, min_rep_s):
    """In this process: compile and time one configuration ("xla" or "fused")."""
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(HERE))
    import jaxvm
    from benchmarks import core

    dtype = jnp.float32
    dt = 1e-3
    model = core.make_arm(dtype)
    state, tau = core.make_inputs(model, batch, 100, dtype)
    if what == "xla":
        fn = jax.jit(lambda s, u: core.rk4_fn(steps, dt)(model, s, u))
    else:
        fn = jax.jit(lambda s, u: jaxvm.fused.rollout(model, s, u, dt, steps, block=block, num_warps=warps,
                                                      unroll=unroll, interpret=interpret, backend="pallas"))
    t = time.perf_counter()
    compiled = fn.lower(state, tau).compile()
    compile_s = time.perf_counter() - t
    sec, raw, _ = core.time_compiled(compiled, [(state, tau)], reps, min_rep_s)
    out = compiled(state, tau)
    row = dict(compile_s=compile_s, s_per_call=sec, steps_per_s=batch * steps / sec, reps_s=raw,
               finite=bool(jnp.all(jnp.isfinite(out.v))), device=jax.devices()[0].device_kind)
    if what == "fused":
        ref = jax.jit(lambda s, u: core.rk4_fn(steps, dt)(model, s, u))(state, tau)
        row["vs_xla"] = core.state_errors(core.to_mujoco(out), core.to_mujoco(ref))
    return row


def run_child(cfg, args):
    from benchmarks import core

    t = time.perf_counter()
    row = core.run_json_child([sys.executable, os.path.abspath(__file__), "--child", json.dumps(cfg)],
                              args.compile_timeout_s)
    row["wall_s"] = time.perf_counter() - t
    return row


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        print(json.dumps(measure(**json.loads(argv[1]))))
        return None
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=2**20)
    ap.add_argument("--steps", type=int, default=16, help="RKMK4 steps per call (K)")
    ap.add_argument("--blocks", default="128,256,64", help="environments per kernel instance")
    ap.add_argument("--warps", default="4,2")
    ap.add_argument("--unrolls", default="1,2", help="steps per iteration of the kernel's step loop")
    ap.add_argument("--interpret", action="store_true", help="the Pallas interpreter (CPU smoke test)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--min-rep-s", type=float, default=0.05)
    ap.add_argument("--compile-timeout-s", type=float, default=150)
    ap.add_argument("--budget-s", type=float, default=300, help="start no configuration after this much wall time")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--tag", default=None)
    args = ap.parse_args(argv)

    sys.path.insert(0, os.path.dirname(HERE))
    from benchmarks import core

    path, result = core.result_file("fused", args.out, args.tag)
    result.update(batch=args.batch, steps_per_call=args.steps, dtype="float32",
                  interpret=args.interpret, system="6R arm on an SE3 base (benchmarks/core.py)", rows=[])
    common = dict(batch=args.batch, steps=args.steps, interpret=args.interpret, reps=args.reps,
                  min_rep_s=args.min_rep_s, block=0, warps=0, unroll=1)
    configs = [dict(common, what="xla")]
    configs += [dict(common, what="fused", block=int(b), warps=int(w), unroll=int(u))
                for u in args.unrolls.split(",") for b in args.blocks.split(",") for w in args.warps.split(",")]
    t0 = time.perf_counter()
    for cfg in configs:
        if time.perf_counter() - t0 > args.budget_s:
            result["stopped_early"] = f"budget {args.budget_s} s reached"
            break
        row = dict(what=cfg["what"], block=cfg["block"], warps=cfg["warps"], unroll=cfg["unroll"])
        row.update(run_child(cfg, args))
        if "steps_per_s" in row and result["rows"] and "steps_per_s" in result["rows"][0]:
            row["ratio_vs_xla"] = row["steps_per_s"] / result["rows"][0]["steps_per_s"]
        result["rows"].append(row)
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        print(json.dumps({k: v for k, v in row.items() if k != "reps_s"}), flush=True)
    print("wrote", path)
    return result


if __name__ == "__main__":
    main()
