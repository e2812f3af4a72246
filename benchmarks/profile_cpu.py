"""Where the CPU time of the RK4 step goes: the compiled HLO of ``benchmarks/core.py``'s RK4 series
(``jit(vmap(scan K x jaxvm.step))``, 6R arm on SE(3), float32; ``--impls batched``: its batched
series, ``jit(jaxvm.rollout)`` of a batched State) counted by kind, with the time per step.
Kernels inside loops (the RK4 stages' scan, the batched path's scans over the tree levels) are
counted once, not per iteration.

For each ``--impls`` x ``--stages`` pair it reports the compile time (wall, process CPU), the
number of kernels XLA emits for one scan iteration (fusions and unfused ops in the loop body),
the ``dot``/``reduce`` ops left, a histogram of the kernels' minor (contiguous) output dimension
(a kernel whose minor dimension is 3 or 6 loops over a vector component, not over the batch, and
does not vectorise), the optimised HLO's size, and the RK4 steps/s and seconds per kernel per step.

    python benchmarks/profile_cpu.py --batch 256 --out benchmarks/results

Writes ``profile_cpu.json`` after every configuration; ``--dump DIR`` also writes each optimised
HLO module there (the text XLA_FLAGS=--xla_dump_to would give for it).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks import core  # noqa: E402

_INSTR = re.compile(r"^\s*(?:ROOT )?%?[\w.\-]+ = (\w+)\[([\d,]*)\][^ ]* (\w[\w\-]*)\(")


def hlo_stats(text):
    """Counts over the optimised HLO text: per computation, its instructions by opcode and the
    minor output dimension of each fusion/op in the entry and loop bodies."""
    comps, cur = {}, None
    for line in text.splitlines():
        if line and not line.startswith(" ") and "{" in line:
            cur = line.split()[1] if line.startswith("ENTRY") else line.split()[0]
            comps[cur] = []
        elif cur and (m := _INSTR.match(line)):
            comps[cur].append((m.group(3), m.group(2)))
    # computations called by a fusion, a wrapped op or a reduction run inside one kernel
    fused = {"%" + n.lstrip("%") for n in re.findall(r"(?:calls|to_apply)=(%?[\w.\-]+)", text)}
    fused |= {n for n in comps if "%" + n.lstrip("%") in fused}
    kernels = collections.Counter()
    minor = collections.Counter()
    ops = collections.Counter()
    for name, instrs in comps.items():
        for op, shape in instrs:
            ops[op] += 1
            if name in fused or op in ("parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while",
                                       "copy-start", "copy-done"):
                continue
            kernels[op] += 1
            dims = [int(d) for d in shape.split(",") if d]
            minor[dims[-1] if dims else 1] += 1
    return dict(kernels=sum(kernels.values()), kernels_by_op=dict(kernels.most_common()),
                kernel_minor_dim=dict(sorted(minor.items())), dot_ops=ops["dot"], reduce_ops=ops["reduce"],
                hlo_instructions=sum(ops.values()), hlo_lines=text.count("\n"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--impls", default="dense")
    ap.add_argument("--stages", default="scan,inline")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--dump", default=None)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    args = ap.parse_args(argv)
    dtype = jnp.float32
    model = core.make_arm(dtype)
    state, tau = core.make_inputs(model, args.batch, 1, dtype)
    result = dict(benchmark="profile_cpu", device=jax.devices()[0].device_kind, jax_version=jax.__version__,
                  host_cpus=os.cpu_count(), batch=args.batch, steps_per_call=args.steps, dtype="float32", rows=[])
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "profile_cpu.json")
    for impl in args.impls.split(","):
        for stages in args.stages.split(","):
            row = dict(impl=impl, stages=stages, load_average_at_start=os.getloadavg())
            fn = (core.rk4_batched_fn(args.steps, 2e-3, stages) if impl == "batched"
                  else core.rk4_fn(args.steps, 2e-3, impl, stages))
            lowered = jax.jit(fn).lower(model, state, tau)
            t, c = time.perf_counter(), time.process_time()
            compiled = lowered.compile()
            row.update(compile_s=time.perf_counter() - t, compile_cpu_s=time.process_time() - c)
            text = compiled.as_text()
            if args.dump:
                os.makedirs(args.dump, exist_ok=True)
                with open(os.path.join(args.dump, f"rk4_{impl}_{stages}.hlo.txt"), "w") as f:
                    f.write(text)
            row.update(hlo_stats(text))
            sec, raw, _ = core.time_compiled(compiled, [(model, state, tau)], args.reps, 0.2)
            row.update(steps_per_s=args.batch * args.steps / sec, s_per_step=sec / args.steps, reps_s=raw,
                       s_per_kernel_per_step=sec / args.steps / max(row["kernels"], 1))
            result["rows"].append(row)
            with open(path, "w") as f:
                json.dump(result, f, indent=1)
            print(json.dumps({k: v for k, v in row.items() if k != "reps_s"}), flush=True)
    print("wrote", path)


if __name__ == "__main__":
    main()
