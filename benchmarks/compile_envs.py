"""Compile time of every task's ``reset`` and ``step`` (``envs.TASKS``), the programs a training run
or an env loop compiles first.

Each task is built with its defaults (float32) and its two programs are compiled as a batched user
compiles them, ``jit(vmap(env.reset))`` over ``--num-envs`` keys and ``jit(vmap(env.step))`` over
the states that reset returns with zero actions. For each, the wall time of ``lower(...)`` (tracing)
and of ``compile()``, and the process CPU time of ``compile()``, are measured in a fresh
subprocess, first with an empty persistent compilation cache and then in a second process with the
directory the first one filled (what a user who enabled the cache pays the next time)::

    python -m benchmarks.compile_envs --out benchmarks/results              # CPU
    python -m benchmarks.compile_envs --num-envs 4096 --out $OUT            # GPU

Writes ``compile_envs_<device>.json`` into ``--out`` after every task. Each subprocess has a
deadline (``--timeout-s``); a task that does not compile in time is reported as such.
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

HERE = os.path.dirname(os.path.abspath(__file__))


def measure(task: str, num_envs: int, cache_dir: str | None) -> dict:
    """In this process: lower and compile the task's batched reset and step; wall and CPU seconds."""
    import jax

    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(HERE))
    import envs

    env = envs.make_functional(task)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    row = dict(device=jax.devices()[0].device_kind)
    states = None
    for name, fn, args in (("reset", jax.vmap(env.reset), (keys,)),
                           ("step", jax.vmap(env.step), None)):
        if args is None:
            args = (states, jnp.zeros((num_envs, env.action_size), jnp.float32))
        t = time.perf_counter()
        lowered = jax.jit(fn).lower(*args)
        lower_s = time.perf_counter() - t
        t, c = time.perf_counter(), time.process_time()
        compiled = lowered.compile()
        row[name] = dict(lower_s=lower_s, compile_s=time.perf_counter() - t, compile_cpu_s=time.process_time() - c)
        out = jax.block_until_ready(compiled(*args))
        if name == "reset":
            states = out
    return row


def run_child(task: str, num_envs: int, cache_dir: str | None, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.compile_envs", "--child", task, "--num-envs", str(num_envs)]
    if cache_dir:
        cmd += ["--cache-dir", cache_dir]
    try:
        res = subprocess.run(cmd, cwd=os.path.dirname(HERE), capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return dict(error=f"did not compile within {timeout_s:g} s")
    if res.returncode != 0:
        return dict(error=res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"rc {res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=None, help="comma-separated task names (default: every task of envs.TASKS)")
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--timeout-s", type=float, default=600)
    ap.add_argument("--no-cache", action="store_true", help="skip the second-process (persistent cache) runs")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--tag", default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.num_envs < 1:
        ap.error(f"--num-envs must be >= 1, got {a.num_envs}")
    if a.child is not None:
        print(json.dumps(measure(a.child, a.num_envs, a.cache_dir)))
        return None
    sys.path.insert(0, os.path.dirname(HERE))
    import envs

    tasks = list(envs.TASKS) if a.tasks is None else a.tasks.split(",")
    unknown = sorted(set(tasks) - set(envs.TASKS))
    if unknown:
        ap.error(f"--tasks: unknown {unknown}; known: {sorted(envs.TASKS)}")
    result = dict(benchmark="compile_envs", num_envs=a.num_envs, dtype="float32", host_cpus=os.cpu_count(),
                  python=platform.python_version(), load_average_at_start=os.getloadavg(), rows=[])
    os.makedirs(a.out, exist_ok=True)
    path = None
    for task in tasks:
        with tempfile.TemporaryDirectory() as cache:
            cold = run_child(task, a.num_envs, cache, a.timeout_s)
            warm = None if a.no_cache or "error" in cold else run_child(task, a.num_envs, cache, a.timeout_s)
        result["rows"].append(dict(task=task, cold=cold, cached=warm))
        device = cold.get("device", result.get("device", "unknown"))
        result.setdefault("device", device)
        tag = a.tag or result["device"].lower().replace(" ", "_")
        path = os.path.join(a.out, f"compile_envs_{tag}.json")
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        if "error" in cold:
            print(f"{task}: {cold['error']}")
            continue
        print(f"{task}: reset lower {cold['reset']['lower_s']:.1f} s compile {cold['reset']['compile_s']:.1f} s; "
              f"step lower {cold['step']['lower_s']:.1f} s compile {cold['step']['compile_s']:.1f} s "
              f"({cold['step']['compile_cpu_s']:.1f} CPU s)"
              + ("" if warm is None or "error" in warm else f"; cached step compile {warm['step']['compile_s']:.2f} s"))
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
