"""Compile time of jaxvm's step and rollout on the benchmark system of ``benchmarks/core.py`` (a 6R
arm on a free SE(3) base), and of the same programs in a second process through JAX's persistent
compilation cache.

Programs (float32, RK4 = RKMK4, ``jit(vmap(...))`` over a batch of ``--batch`` states; with
``--impls batched``, ``jit(...)`` of the batched State itself, the batch-innermost path):

* ``step``: one ``jaxvm.step``;
* ``rollout``: ``jaxvm.rollout`` over ``--steps`` generalised forces.

Each is timed for every ``--impls`` x ``--stages`` pair (``stages`` is the System option: the four
RK4 stages traced once in a ``lax.scan``, or four times inline), as the wall time of
``lower(...)`` (tracing) and of ``compile()``, and the process CPU time of ``compile()`` (on a
machine shared with other jobs the CPU time is the cost; on an idle core the two agree). Every
measurement runs in a fresh subprocess (no in-memory cache), first with an empty persistent cache
directory and then again with the directory the first one filled: the second is what a user who
enabled the cache pays when they recompile the same program in a new process::

    jax.config.update("jax_compilation_cache_dir", "/path/to/cache")
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # optional: cache everything

    python benchmarks/compile.py --out benchmarks/results                       # CPU
    python benchmarks/compile.py --impls unrolled,dense --out $OUT              # GPU

Writes ``compile_<device>.json`` into ``--out`` after every measurement. Each subprocess has a
deadline (``--timeout-s``); a program that does not compile in time is reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def measure(program, impl, stages, batch, steps, cache_dir):
    """In this process: lower and compile one program; wall and CPU seconds."""
    import jax

    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(HERE))
    import jaxvm
    from benchmarks import core

    dtype = jnp.float32
    model = core.make_arm(dtype)
    state, tau = core.make_inputs(model, batch, 0, dtype)
    system = jaxvm.System.make(model, integrator="rk4", impl=impl, stages=stages)
    dt = 1e-3
    batched = impl == "batched"  # the batch-innermost path: the batched State itself, no vmap
    if program == "step":
        fn = (lambda s, u: jaxvm.step(system, s, u, dt)) if batched else jax.vmap(
            lambda s, u: jaxvm.step(system, s, u, dt))
        args = (state, tau)
    elif program == "rollout":
        fn = (lambda s, u: jaxvm.rollout(system, s, u, dt)[0]) if batched else jax.vmap(
            lambda s, u: jaxvm.rollout(system, s, u, dt)[0])
        args = (state, jnp.broadcast_to(tau[:, None], (batch, steps, model.nv)))
    else:
        raise ValueError(f"program must be 'step' or 'rollout', got {program!r}")
    t = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    lower_s = time.perf_counter() - t
    t, c = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    compile_s, compile_cpu_s = time.perf_counter() - t, time.process_time() - c
    jax.block_until_ready(compiled(*args))
    return dict(lower_s=lower_s, compile_s=compile_s, compile_cpu_s=compile_cpu_s,
                device=jax.devices()[0].device_kind,
                impl_resolved="batched" if batched else jaxvm.linalg.resolve_impl(impl),
                stages_resolved=jaxvm.integrate.resolve_stages(stages))


def run_child(program, impl, stages, batch, steps, cache_dir, timeout_s):
    from benchmarks import core

    cmd = [sys.executable, os.path.abspath(__file__), "--child", program, impl, stages, str(batch), str(steps),
           cache_dir or ""]
    return core.run_json_child(cmd, timeout_s)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        program, impl, stages, batch, steps, cache_dir = argv[1:7]
        print(json.dumps(measure(program, impl, stages, int(batch), int(steps), cache_dir or None)))
        return None
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--programs", default="step,rollout")
    ap.add_argument("--impls", default="dense", help="comma-separated impl values (unrolled compiles for "
                    "minutes on the CPU)")
    ap.add_argument("--stages", default="scan,inline")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=100, help="generalised forces per rollout")
    ap.add_argument("--timeout-s", type=float, default=900)
    ap.add_argument("--no-cache", action="store_true", help="skip the second-process (persistent cache) runs")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--tag", default=None)
    args = ap.parse_args(argv)

    sys.path.insert(0, os.path.dirname(HERE))
    from benchmarks import core

    path, result = core.result_file("compile", args.out, args.tag)
    result.update(batch=args.batch, rollout_steps=args.steps, dtype="float32", integrator="rk4 (RKMK4)",
                  system="6R arm on an SE3 base (benchmarks/core.py)", rows=[])
    for program in args.programs.split(","):
        for impl in args.impls.split(","):
            for stages in args.stages.split(","):
                row = dict(program=program, impl=impl, stages=stages, load_average_at_start=os.getloadavg())
                with tempfile.TemporaryDirectory() as cache:
                    row["fresh"] = run_child(program, impl, stages, args.batch, args.steps, cache, args.timeout_s)
                    if not args.no_cache and "error" not in row["fresh"]:
                        row["cached"] = run_child(program, impl, stages, args.batch, args.steps, cache,
                                                  args.timeout_s)
                        row["cache_files"] = len(os.listdir(cache))
                result["rows"].append(row)
                with open(path, "w") as f:
                    json.dump(result, f, indent=1)
                print(json.dumps(row), flush=True)
    print("wrote", path)
    return result


if __name__ == "__main__":
    main()
