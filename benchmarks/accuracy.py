"""float32 accuracy of the RK4 step against a float64 reference, on the benchmark system of
``benchmarks/core.py`` (a 6R arm on a free SE(3) base), for jaxvm's dense and unrolled paths and MJX.

For a batch of random states and forces (``core.make_inputs``), each candidate integrates K RK4
steps in float32 from the same initial states; the reference is jaxvm's dense path in float64 from
the same inputs before rounding to float32, and MJX's float32 runs are compared with MJX in float64. The
two float64 runs are compared too: both apply the same body-fixed generalised forces (MJX through the
motors of ``core.actuated_mjcf``), so they agree to rounding and neither reference carries a model error.
Each float32 run is repeated under ``jax_default_matmul_precision`` "default" and
"highest": on Hopper GPUs "default" lets float32 matrix products use TF32 (10-bit mantissa), which
elementwise code does not use.

The error of a state is ``max_i |qvel32_i - qvel64_i| / max(max_i |qvel64_i|, 1)`` in MuJoCo's velocity
convention (world linear, body angular); the median and maximum over the batch are reported, with
the qpos error beside it.

    python benchmarks/accuracy.py --batch 4096 --out benchmarks/results      # CPU
    python benchmarks/accuracy.py --batch 65536 --out $OUT                    # GPU

Writes ``accuracy_<device>.json`` into ``--out`` after every measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import jax

# the parent runs the float64 reference; float32 candidates run in a worker process without x64,
# as a float32 user would (MJX promotes to float64 under x64)
WORKER = "--worker" in sys.argv
jax.config.update("jax_enable_x64", not WORKER)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jaxvm  # noqa: E402
from benchmarks import core  # noqa: E402


def _cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda x: x.astype(dtype) if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating) else x,
        tree)


CHUNK = 16
"""Steps per compiled call: every checkpoint is a multiple of it, so each candidate compiles once."""


def _chunked(fn, x, checkpoints):
    """Apply a compiled CHUNK-step function until each checkpoint; the states there."""
    out, done = [], 0
    for k in checkpoints:
        while done < k:
            x, done = fn(x), done + CHUNK
        out.append(x)
    return out


def mjx_finals(mj, mx, model, state, tau, checkpoints, dtype):
    d = _cast(core.mjx_data(mj, mx, model, state, tau), dtype)
    mx = _cast(mx, dtype)
    t = time.perf_counter()
    fn = jax.jit(core.mjx_fn(CHUNK)).lower(mx, d).compile()
    compile_s = time.perf_counter() - t
    return [core.mjx_final(out) for out in _chunked(lambda d: fn(mx, d), d, checkpoints)], compile_s


def jaxvm_finals(model, state, tau, checkpoints, dt, impl):
    t = time.perf_counter()
    fn = jax.jit(core.rk4_fn(CHUNK, dt, impl)).lower(model, state, tau).compile()
    compile_s = time.perf_counter() - t
    finals = _chunked(lambda s: fn(model, s, tau), state, checkpoints)
    return [tuple(np.asarray(x, np.float64) for x in core.to_mujoco(s)) for s in finals], compile_s


def worker(path_in, path_out, what, checkpoints, dt, precision):
    """Run one float32 candidate on the inputs saved by the parent (a float32 process) and save its
    state at each checkpoint (step counts, multiples of one compiled chunk)."""
    z = np.load(path_in)
    model = core.make_arm(jnp.float32)
    state = jaxvm.State(R=jnp.asarray(z["R"]), p=jnp.asarray(z["p"]), q=jnp.asarray(z["q"]), v=jnp.asarray(z["v"]))
    tau = jnp.asarray(z["tau"])
    with jax.default_matmul_precision(precision):
        if what == "mjx":
            mj, mx = core.mjx_setup(model, dt)
            finals, compile_s = mjx_finals(mj, mx, model, state, tau, checkpoints, jnp.float32)
        else:
            finals, compile_s = jaxvm_finals(model, state, tau, checkpoints, dt, what)
    np.savez(path_out, qpos=np.stack([f[0] for f in finals]), qvel=np.stack([f[1] for f in finals]),
             compile_s=compile_s)


def run_worker(inputs, what, checkpoints, dt, precision):
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "out.npz")
        subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", inputs, out, what,
                        ",".join(map(str, checkpoints)), str(dt), precision], check=True, timeout=1800)
        z = np.load(out)
        return list(zip(z["qpos"], z["qvel"], strict=True)), float(z["compile_s"])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        _, path_in, path_out, what, steps, dt, precision = argv
        return worker(path_in, path_out, what, [int(k) for k in steps.split(",")], float(dt), precision)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", default="16,1008", help="comma-separated step counts (rounded to multiples of 16)")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--impls", default="dense,unrolled")
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--runs", default=None, metavar="WHAT:PRECISION,...",
                    help="only these float32 runs, e.g. mjx:highest,dense:default (default: every candidate at both)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    ap.add_argument("--tag", default=None)
    args = ap.parse_args(argv)

    dev = jax.devices()[0]
    device = getattr(dev, "device_kind", dev.platform)
    if dev.platform == "cpu":
        device = f"cpu ({platform.processor() or platform.machine()})"
    tag = args.tag or ("cpu" if dev.platform == "cpu" else core.device_slug(device))
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"accuracy_{tag}.json")
    import mujoco

    result = dict(device=device, jax_version=jax.__version__, mujoco_version=mujoco.__version__,
                  batch=args.batch, dt=args.dt, seed=args.seed, system="6R arm on SE(3) (benchmarks/core.py)",
                  metric="max|dqvel| / max(max|qvel64|, 1) per state; qpos max abs", rows=[])

    def save():
        with open(path, "w") as f:
            json.dump(result, f, indent=1)

    model64 = core.make_arm(jnp.float64)
    s64, tau64 = core.make_inputs(model64, args.batch, args.seed, jnp.float64)
    s32, tau32 = _cast(s64, jnp.float32), tau64.astype(jnp.float32)  # the float32 user's rounded inputs
    mj, mx = (None, None) if args.no_mjx else core.mjx_setup(model64, args.dt)
    inputs = os.path.join(tempfile.mkdtemp(), "inputs.npz")
    np.savez(inputs, R=np.asarray(s32.R), p=np.asarray(s32.p), q=np.asarray(s32.q), v=np.asarray(s32.v),
             tau=np.asarray(tau32))
    candidates = ([] if mj is None else ["mjx"]) + args.impls.split(",")  # MJX first: the other side of the GPU gap

    checkpoints = sorted(CHUNK * max(1, round(int(k) / CHUNK)) for k in args.steps.split(","))
    result["checkpoints"] = checkpoints
    t = time.perf_counter()
    refs = {"jaxvm": jaxvm_finals(model64, s64, tau64, checkpoints, args.dt, "dense")[0]}
    result["reference_s"] = time.perf_counter() - t
    result["rows"] = [dict(steps=k, max_abs_qvel64=float(np.abs(r[1]).max()))
                      for k, r in zip(checkpoints, refs["jaxvm"], strict=True)]
    if mj is not None:
        refs["mjx"] = mjx_finals(mj, mx, model64, s64, tau64, checkpoints, jnp.float64)[0]
        for row, m, j in zip(result["rows"], refs["mjx"], refs["jaxvm"], strict=True):
            row["mjx_float64_vs_jaxvm_float64"] = core.state_errors(m, j)
    save()
    for precision in ("default", "highest"):
        for what in candidates:
            if what == "unrolled" and precision == "highest":
                continue  # elementwise code: no matrix product for the precision to act on
            if args.runs is not None and f"{what}:{precision}" not in args.runs.split(","):
                continue
            outs, compile_s = run_worker(inputs, what, checkpoints, args.dt, precision)
            name = "mjx" if what == "mjx" else f"jaxvm_{what}"
            ref_of = refs["mjx" if what == "mjx" else "jaxvm"]  # float64 run of the same program
            for row, out, ref in zip(result["rows"], outs, ref_of, strict=True):
                row[f"{name}_float32_{precision}"] = dict(core.state_errors(out, ref), compile_s=compile_s)
            save()
            print(name, precision, json.dumps([r[f"{name}_float32_{precision}"] for r in result["rows"]]),
                  flush=True)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
