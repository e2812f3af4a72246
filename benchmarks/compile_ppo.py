"""Time to the first PPO iteration per task, and where it goes (tracing, lowering, XLA compile).

For each task (with its ``benchmarks.ppo_tasks.PRESETS`` set-up) a fresh subprocess imports the
trainer, builds the env and calls ``training.ppo.train`` for one jitted call (``--num-envs`` envs x
``--num-steps`` steps, ``--iterations-per-call`` iterations): its wall time is the time to the first
iteration. JAX's own compile events (``jax.monitoring``: jaxpr tracing, jaxpr to MLIR, XLA
backend compile, each with the name of the program) say where it went, split into the env's
construction (eager ops, one small XLA program each), ``init`` (the jitted runner initialisation)
and ``chunk`` (the jitted rollout and update). The child also counts how often ``env.step``,
``env.reset``, the residual task's baseline and ``jaxvm.step`` are traced during the call, times a
second ``train`` call in the same process (``recompiles``: XLA compiles it needed) and, in the run
with the persistent cache warm, the HLO of the chunk (op counts of the StableHLO and of XLA's
optimised module). Each task runs twice: with an empty persistent compilation cache (``cold``) and
again in a new process with the directory the first one filled (``cached``).

``--components TASKS`` instead compiles the pieces of one iteration one by one (env step, env reset,
autoreset step, rollout, iteration, init), to say which part of the chunk's compile is the env's.

``--baseline-src DIR`` runs every child a second time with another source tree on ``PYTHONPATH``
(an export of the commit before a change, with this script), alternating with this tree's, so that both see the
same machine load::

    python -m benchmarks.compile_ppo --out benchmarks/results --tag cpu
    python -m benchmarks.compile_ppo --tasks SpaceArm --baseline-src /tmp/before --out /tmp/r
    python -m benchmarks.compile_ppo --components SpaceArm,SpaceArmResidual --out benchmarks/results --tag cpu

Writes ``compile_ppo_<tag>.json`` into ``--out`` after every task, with the device, the command and
the load average (``os.getloadavg``) at the start and end of every child.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
LOWER_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
STAGES = {TRACE_EVENT: "trace_s", LOWER_EVENT: "lower_s", COMPILE_EVENT: "compile_s"}


def program_of(fun_name: str) -> str:
    """The part of a training start a compile event belongs to: ``init``, ``chunk``, ``evaluator``
    (``training.evaluate.PolicyEvaluator``'s rollout), ``scenarios`` (its ``vmap(env.reset)`` of the
    held-out scenarios) or ``other`` (the env's eager set-up and any other small program)."""
    name = fun_name.removeprefix("jit(").removesuffix(")")
    if "init_runner" in name:
        return "init"
    if name in ("<lambda>", "chunk", "run_chunk") or "chunk" in name:
        return "chunk"
    if name == "policy_evaluation":
        return "evaluator"
    if name == "reset":
        return "scenarios"
    return "other"


class Events:
    """Sums of JAX's compile-event durations per (part, stage), from a ``jax.monitoring`` listener."""

    def __init__(self):
        import jax

        self.rows = []
        self.cache_hits = 0
        jax.monitoring.register_event_duration_secs_listener(self._record)
        jax.monitoring.register_event_listener(self._hit)

    def _hit(self, event, **kwargs):
        self.cache_hits += event == "/jax/compilation_cache/cache_hits"

    def _record(self, event, duration, **kwargs):
        if event in STAGES:
            self.rows.append((program_of(str(kwargs.get("fun_name", ""))), STAGES[event], float(duration)))

    def summary(self, since: int = 0) -> dict:
        out = collections.defaultdict(lambda: dict(trace_s=0.0, lower_s=0.0, compile_s=0.0, compiles=0))
        for part, stage, d in self.rows[since:]:
            out[part][stage] += d
            out[part]["compiles"] += stage == "compile_s"
        return {k: dict(v) for k, v in sorted(out.items())}


def count_traces(env, counts: collections.Counter) -> None:
    """Count the traces (Python calls) of the env's step, reset and baseline and of ``jaxvm.step``."""
    import jaxvm

    def wrap(obj, name, label):
        fn = getattr(obj, name)

        def counted(*args, **kwargs):
            counts[label] += 1
            return fn(*args, **kwargs)

        setattr(obj, name, counted)

    wrap(jaxvm, "step", "jaxvm.step")
    wrap(env, "step", "env.step")
    wrap(env, "reset", "env.reset")
    if hasattr(env, "baseline"):  # a residual task: its baseline and the task inside
        wrap(env, "baseline", "baseline")
        wrap(env.env, "step", "task.step")
        wrap(env.env, "reset", "task.reset")


def hlo_stats(lowered) -> dict:
    """Op counts of a lowered program: StableHLO ops, and XLA's optimised HLO (ops, fusions, loops)."""
    text = lowered.as_text()
    stable = collections.Counter(m.group(1) for m in re.finditer(r"= (?:\"?)(stablehlo\.[a-z_]+|func\.call)", text))
    compiled = lowered.compile()
    hlo = collections.Counter()
    for line in compiled.as_text().splitlines():
        _, eq, rest = line.partition(" = ")
        op = re.search(r"(?<![\w.])([a-z][a-z0-9-]*)\(", rest) if eq else None
        if op:
            hlo[op.group(1)] += 1
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return dict(stablehlo_ops=sum(stable.values()), stablehlo_while=stable["stablehlo.while"],
                stablehlo_calls=stable["func.call"], hlo_ops=sum(hlo.values()), hlo_fusions=hlo["fusion"],
                hlo_while=hlo["while"], hlo_conditional=hlo["conditional"], hlo_custom_calls=hlo["custom-call"],
                flops=float(cost.get("flops", 0.0)) if cost else None)


def components(task: str, num_envs: int, num_steps: int) -> dict:
    """Lowering and XLA compile (wall and process CPU seconds) of the pieces of one PPO iteration,
    each its own program in this process: the batched env step and reset, the autoreset step
    (step plus the masked reset), the rollout, the iteration (rollout plus update), and ``init``."""
    import jax
    import jax.numpy as jnp

    from benchmarks.ppo_tasks import preset
    from envs.wrappers import AutoReset, AutoresetMode
    from training import ppo

    config = ppo.PPOConfig(env=task, **preset(task), num_envs=num_envs, num_steps=num_steps,
                           total_steps=num_envs * num_steps)
    env = ppo.config_env(config)
    runner = ppo.init_runner(config, env)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    actions = jnp.zeros((num_envs, env.action_size), jnp.float32)
    pieces = (("env step", jax.vmap(env.step), (runner.env_state.env, actions)),
              ("env reset", jax.vmap(env.reset), (keys,)),
              ("autoreset step", AutoReset(env, AutoresetMode.SAME_STEP).step, (runner.env_state, actions)),
              ("rollout", ppo.make_rollout(config, env), (runner,)),
              ("iteration", ppo.make_iteration(config, env), (runner,)),
              ("init", ppo.Programs(config, env).init, ()))
    out = {}
    for name, fn, args in pieces:
        t, c = time.perf_counter(), time.process_time()
        lowered = (fn if hasattr(fn, "lower") else jax.jit(fn)).lower(*args)
        lower = (time.perf_counter() - t, time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        compiled = lowered.compile()
        out[name] = dict(lower_s=lower[0], lower_cpu_s=lower[1], compile_s=time.perf_counter() - t,
                         compile_cpu_s=time.process_time() - c, hlo_ops=compiled.as_text().count(" = "))
    return dict(device=jax.devices()[0].device_kind, num_envs=num_envs, num_steps=num_steps, pieces=out,
                load_average=os.getloadavg())


def measure(task: str, num_envs: int, num_steps: int, iterations_per_call: int, cache_dir: str | None,
            hlo: bool, env_kwargs: dict | None = None) -> dict:
    """In this process: import, build the env, train one jitted call, then a second; see the module docstring."""
    t_start, c_start = time.perf_counter(), time.process_time()
    load_start = os.getloadavg()
    import jax

    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    events = Events()
    from benchmarks.ppo_tasks import preset
    from training import ppo

    row = dict(device=jax.devices()[0].device_kind, import_s=time.perf_counter() - t_start)
    batch = num_envs * num_steps
    config = ppo.PPOConfig(env=task, **preset(task, env_kwargs), num_envs=num_envs, num_steps=num_steps,
                           total_steps=batch * iterations_per_call, iterations_per_call=iterations_per_call)
    t = time.perf_counter()
    env = ppo.config_env(config)
    row["env_s"] = time.perf_counter() - t
    row["env_events"] = events.summary()
    counts = collections.Counter()
    count_traces(env, counts)
    mark, hits = len(events.rows), events.cache_hits
    t, c = time.perf_counter(), time.process_time()
    runner, history = ppo.train(config, env, progress=False, log=lambda *a: None)
    row["first_iteration_s"] = time.perf_counter() - t
    row["first_iteration_cpu_s"] = time.process_time() - c
    row["events"] = events.summary(mark)
    row["cache_hits"] = events.cache_hits - hits
    row["traces"] = dict(sorted(counts.items()))
    row["total_s"] = time.perf_counter() - t_start  # from the process's start: import, env, first iteration
    row["total_cpu_s"] = time.process_time() - c_start
    mark = len(events.rows)
    t = time.perf_counter()
    ppo.train(config, env, progress=False, log=lambda *a: None)
    row["second_call_s"] = time.perf_counter() - t
    row["second_call_events"] = events.summary(mark)
    row["recompiles"] = sum(1 for _, stage, _ in events.rows[mark:] if stage == "compile_s")
    row["episode_return"] = history[-1]["episode_return"]  # the same seed gives the same number
    row["policy_loss"] = history[-1]["policy_loss"]
    if hlo:
        row["hlo"] = hlo_stats(jax.jit(ppo.make_chunk(config, env, iterations_per_call)).lower(runner))
    row["load_average"] = dict(start=load_start, end=os.getloadavg())
    return row


def run_child(task: str, a, cache_dir: str, src: str, hlo: bool) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.compile_ppo", "--child", task, "--num-envs", str(a.num_envs),
           "--num-steps", str(a.num_steps), "--iterations-per-call", str(a.iterations_per_call),
           "--cache-dir", cache_dir, "--env-kwargs", json.dumps(a.env_kwargs)]
    if hlo:
        cmd.append("--hlo")
    paths = [src] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))  # src's trainer, envs, jaxvm and this benchmark
    try:
        res = subprocess.run(cmd, cwd=src, env=env, capture_output=True, text=True, timeout=a.timeout_s)
    except subprocess.TimeoutExpired:
        return dict(error=f"did not finish within {a.timeout_s:g} s")
    if res.returncode != 0:
        return dict(error=res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"rc {res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def brief(r: dict) -> str:
    if "error" in r:
        return r["error"]
    ev = r["events"]
    parts = ", ".join(f"{k} {v['trace_s'] + v['lower_s']:.1f}+{v['compile_s']:.1f}" for k, v in ev.items())
    return (f"first iteration {r['first_iteration_s']:.1f} s ({parts} s trace+lower+compile), env {r['env_s']:.1f} s, "
            f"second call {r['second_call_s']:.2f} s ({r['recompiles']} compiles)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=None, help="comma-separated tasks (default: every task of ppo_tasks.PRESETS)")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--num-steps", type=int, default=32)
    ap.add_argument("--iterations-per-call", type=int, default=1)
    ap.add_argument("--timeout-s", type=float, default=900)
    ap.add_argument("--env-kwargs", type=json.loads, default={}, metavar="JSON",
                    help="merged over every preset's env kwargs, e.g. '{\"stages\": \"scan\"}'")
    ap.add_argument("--no-cache", action="store_true", help="skip the second-process (persistent cache) runs")
    ap.add_argument("--baseline-src", default=None, help="another source tree to time beside this one")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--tag", default=None)
    ap.add_argument("--components", default=None, metavar="TASKS",
                    help="instead: compile the pieces of an iteration (env step, reset, autoreset step, rollout, "
                    "iteration, init) of these comma-separated tasks, in this process")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--hlo", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    for name in ("num_envs", "num_steps", "iterations_per_call"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.child is not None:
        print(json.dumps(measure(a.child, a.num_envs, a.num_steps, a.iterations_per_call, a.cache_dir, a.hlo,
                                 a.env_kwargs)))
        return None
    if a.components is not None:  # in this process, no persistent cache
        sys.path.insert(0, ROOT)
        result = dict(benchmark="compile_ppo --components", command="python -m benchmarks.compile_ppo " + " ".join(
            sys.argv[1:] if argv is None else argv), host_cpus=os.cpu_count(), load_average_at_start=os.getloadavg(),
            started=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), rows=[])
        os.makedirs(a.out, exist_ok=True)
        for task in a.components.split(","):
            result["rows"].append(dict(task=task, **components(task, a.num_envs, a.num_steps)))
            result["device"] = result["rows"][-1]["device"]
            path = os.path.join(a.out, f"compile_ppo_components_{a.tag or result['device'].lower()}.json")
            with open(path, "w") as f:
                json.dump(result, f, indent=1)
            print(task, {k: round(v["compile_cpu_s"], 1) for k, v in result["rows"][-1]["pieces"].items()}, flush=True)
        return result
    sys.path.insert(0, ROOT)
    from benchmarks.ppo_tasks import PRESETS

    tasks = list(PRESETS) if a.tasks is None else a.tasks.split(",")
    unknown = sorted(set(tasks) - set(PRESETS))
    if unknown:
        ap.error(f"--tasks: unknown {unknown}; known: {sorted(PRESETS)}")
    trees = {"this": ROOT} if a.baseline_src is None else {"this": ROOT, "baseline": os.path.abspath(a.baseline_src)}
    result = dict(benchmark="compile_ppo", command="python -m benchmarks.compile_ppo " + " ".join(
        sys.argv[1:] if argv is None else argv), num_envs=a.num_envs, num_steps=a.num_steps,
        iterations_per_call=a.iterations_per_call, host_cpus=os.cpu_count(), python=platform.python_version(),
        load_average_at_start=os.getloadavg(), started=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        trees=trees, xla_flags=os.environ.get("XLA_FLAGS", ""), rows=[])
    os.makedirs(a.out, exist_ok=True)
    path = None
    for task in tasks:
        row = dict(task=task)
        caches = {label: tempfile.mkdtemp(prefix=f"compile_ppo_{label}_") for label in trees}
        for phase in ("cold",) + (() if a.no_cache else ("cached",)):
            for label, src in trees.items():  # alternating the trees: both see the same load
                r = run_child(task, a, caches[label], src, hlo=phase == "cached")
                row.setdefault(label, {})[phase] = r
                print(f"{task} {label} {phase}: {brief(r)}", flush=True)
        for d in caches.values():
            subprocess.run(["rm", "-rf", d], check=False)
        result["rows"].append(row)
        first = row["this"]["cold"]
        result.setdefault("device", first.get("device", "unknown"))
        tag = a.tag or result["device"].lower().replace(" ", "_")
        path = os.path.join(a.out, f"compile_ppo_{tag}.json")
        result["load_average_at_end"] = os.getloadavg()
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
