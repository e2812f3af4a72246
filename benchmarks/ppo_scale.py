"""PPO whole-loop env-steps/s against num_envs for each task, with MJX's physics-only steps/s beside it.

Issue 22's throughput table: for every task (its ``benchmarks.ppo_tasks.PRESETS`` set-up) and
every ``--num-envs``, the two programs that ``training.ppo.train`` runs (``training.ppo.Programs``:
``init``, the fresh runner, and the chunk of ``--iterations-per-call`` iterations, each the
``lax.scan`` rollout of ``num_envs`` envs with the PPO update inside) are traced and compiled,
then the chunk is called ``--calls`` times after its first call. No learning is measured: a few
iterations per size. Per (task, num_envs) the JSON holds

- ``lower_s`` (tracing and lowering of both programs), ``compile_s`` (the chunk's XLA compile),
  ``init_compile_s``, ``init_run_s`` (the first runner) and ``first_execution_s`` (the chunk's first call);
- ``first_call_s``: ``lower_s + max(compile_s, init_compile_s) + init_run_s + first_execution_s``,
  the time to the first iteration of a lone run (``Programs.start`` compiles the two side by side)
  after the env is built (``env_s``, once per task);
- ``env_steps_per_s``: ``num_envs * num_steps * iterations_per_call`` over the median call, timed
  as soon as the row's programs are compiled, while later rows' programs may still compile; and
  ``env_steps_per_s_quiet``, the same calls again after every row (with nothing compiling), where
  the budget leaves time for it (``mjx_steps_per_s_quiet`` likewise);
- ``mjx_steps_per_s``: MJX's physics-only env-steps/s at the same num_envs in the same run
  (``benchmarks.envs``'s ``mjx`` series: SpaceArm's physics, ``--mjx-steps`` control steps a call,
  RK4 at its substep), also in ``mjx`` per num_envs.

On a GPU (``--compile-workers``, default 12 there) every program is traced first, in the order of
the rows, and compiled concurrently in threads, so ``compile_s`` includes the contention of the
others (``wall_s`` of each row is its time from the start); on the CPU they compile one at a time
as they are traced, all before the first row.
``cache_hits`` counts the programs loaded from a persistent compilation cache
(``JAX_COMPILATION_CACHE_DIR``) instead of compiled. No row starts after ``--budget-s``; the JSON
``ppo_scale_<tag>.json`` is rewritten after every row. ::

    python -m benchmarks.ppo_scale --num-envs 4096 16384 65536 --budget-s 205 --out $OUT    # GPU stage ppo_scale
    python -m benchmarks.ppo_scale --quick --out /tmp/ppo_scale                              # CPU smoke: tiny sizes
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
TASKS = ("SpaceArmResidual", "AUVArmResidual", "ShipArmResidual")
QUICK_ENV_KWARGS = dict(SpaceArm={"max_episode_steps": 8, "integrator": "euler", "substeps": 1},
                        AUVArm={"max_episode_steps": 8}, ShipArm={"w_shaping": 0.0, "episode_time": 0.8,
                                                                  "window": 0.2})


def timed_calls(chunk, runner, calls: int):
    """``(runner, first call s, [s per later call])`` of a compiled chunk."""
    import jax

    t = time.perf_counter()
    runner, metrics = chunk(runner)
    jax.block_until_ready(metrics)
    first, times = time.perf_counter() - t, []
    for _ in range(calls):
        t = time.perf_counter()
        runner, metrics = chunk(runner)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t)
    return runner, first, times


def run(args, write=lambda result: None) -> dict:
    import jax

    from benchmarks.compile_ppo import Events
    from benchmarks.core import compile_pool, compile_timed, default_compile_workers, time_compiled
    from benchmarks.envs import MJXPhysics, size_inputs, submit
    from benchmarks.ppo_tasks import preset
    from envs.wrappers import AutoReset
    from training import ppo

    t0 = time.perf_counter()
    events = Events()
    gpu = jax.devices()[0].platform == "gpu"
    workers = args.compile_workers if args.compile_workers is not None else default_compile_workers(gpu)
    pool = compile_pool(workers)
    result = dict(benchmark="ppo_scale", command="python -m benchmarks.ppo_scale " + " ".join(args.argv),
                  device=jax.devices()[0].device_kind, platform=jax.devices()[0].platform, jax=jax.__version__,
                  compile_workers=workers, xla_flags=os.environ.get("XLA_FLAGS", ""),
                  cache_dir=getattr(jax.config, "jax_compilation_cache_dir", None),
                  load_average_at_start=os.getloadavg(),
                  args={k: v for k, v in vars(args).items() if k != "argv"}, mjx={}, rows=[])
    programs, mjx_inputs = {}, {}
    live = {}  # compiled programs and their inputs, kept for the second timing

    def quick(task):
        return QUICK_ENV_KWARGS[task.removesuffix("Residual")] if args.quick else {}

    # MJX: SpaceArm's physics (the task of SpaceArmResidual), one inputs program and one loop per size
    space = ppo.config_env(ppo.PPOConfig(env="SpaceArm", env_kwargs={**quick("SpaceArm"), **args.env_kwargs}))
    physics = MJXPhysics(space) if not args.no_mjx else None
    key = jax.random.PRNGKey(0)

    def submit_mjx(n):
        programs[("mjx_inputs", n)] = submit(pool, size_inputs(AutoReset(space), n, ("mjx",), physics=physics), key)
        programs[("mjx", n)] = submit(pool, physics.loop(args.mjx_steps), *programs[("mjx_inputs", n)][2]["mjx"], key)

    envs_s, configs = {}, {}
    for task in args.tasks:
        t = time.perf_counter()
        env = ppo.config_env(ppo.PPOConfig(env=task, **preset(task, {**quick(task), **args.env_kwargs})))
        envs_s[task] = time.perf_counter() - t
        for n in args.num_envs:
            config = ppo.PPOConfig(env=task, **preset(task, {**quick(task), **args.env_kwargs}), num_envs=n,
                                   num_steps=args.num_steps, num_minibatches=args.num_minibatches,
                                   update_epochs=args.update_epochs, iterations_per_call=args.iterations_per_call,
                                   hidden=tuple(args.hidden), total_steps=10**9)
            configs[(task, n)] = config
            if physics is not None and n not in mjx_inputs:  # MJX at this size before the first task's row
                mjx_inputs[n] = None
                submit_mjx(n)
            t = time.perf_counter()
            p = ppo.Programs(config, env)
            lowered_init = p.init.lower()
            init_lower_s = time.perf_counter() - t
            programs[("init", task, n)] = (pool.submit(compile_timed, lowered_init), init_lower_s, None)
            t = time.perf_counter()
            lowered = p.chunk(config.iterations_per_call).lower(lowered_init.out_info)
            programs[("chunk", task, n)] = (pool.submit(compile_timed, lowered), time.perf_counter() - t, None)
    result.update(env_s=envs_s, lower_s_total=sum(v[1] for v in programs.values()),
                  traced_s=time.perf_counter() - t0)
    print(f"traced and lowered {len(programs)} programs in {result['traced_s']:.1f} s (compile workers: {workers})",
          flush=True)
    write(result)

    def out_of_time(what):
        if args.budget_s is not None and time.perf_counter() - t0 > args.budget_s:
            result.setdefault("stopped_early", f"time budget {args.budget_s:g} s reached before {what}")
            return True
        return False

    def mjx_row(n):
        make, inputs_compile_s = programs.pop(("mjx_inputs", n))[0].result()
        fn, compile_s = programs.pop(("mjx", n))[0].result()
        d, target = make(key)["mjx"]
        live[("mjx", n)] = (fn, (d, target, jax.random.PRNGKey(1)))
        sec, times, _ = time_compiled(fn, [live[("mjx", n)][1]], args.reps, args.min_rep_s)
        mjx_inputs[n] = dict(num_envs=n, steps_per_call=args.mjx_steps, steps_per_s=n * args.mjx_steps / sec,
                             compile_s=compile_s, inputs_compile_s=inputs_compile_s, times=times,
                             wall_s=time.perf_counter() - t0)
        result["mjx"][str(n)] = mjx_inputs[n]
        print(f"MJX (SpaceArm physics) {n} envs: {mjx_inputs[n]['steps_per_s']:.3g} env-steps/s "
              f"(compile {compile_s:.1f} s)", flush=True)

    for (task, n), config in configs.items():
        if out_of_time(f"{task} at {n} envs"):
            break
        if physics is not None and mjx_inputs.get(n) is None:
            mjx_row(n)
            write(result)
        hits = events.cache_hits
        init_future, init_lower_s, _ = programs.pop(("init", task, n))
        chunk_future, chunk_lower_s, _ = programs.pop(("chunk", task, n))
        (init, init_compile_s), (chunk, compile_s) = init_future.result(), chunk_future.result()
        lower_s = init_lower_s + chunk_lower_s
        t = time.perf_counter()
        runner = jax.block_until_ready(init())
        init_run_s = time.perf_counter() - t
        runner, first, times = timed_calls(chunk, runner, args.calls)
        steps_per_call = config.batch_size * config.iterations_per_call
        row = dict(task=task, num_envs=n, num_steps=config.num_steps, iterations_per_call=config.iterations_per_call,
                   env_steps_per_call=steps_per_call, env_s=envs_s[task], lower_s=lower_s, compile_s=compile_s,
                   init_compile_s=init_compile_s, init_run_s=init_run_s, first_execution_s=first,
                   first_call_s=lower_s + max(compile_s, init_compile_s) + init_run_s + first,
                   call_times_s=times, env_steps_per_s=steps_per_call / statistics.median(times) if times else None,
                   mjx_steps_per_s=(mjx_inputs.get(n) or {}).get("steps_per_s"),
                   cache_hits_since_last_row=events.cache_hits - hits, wall_s=time.perf_counter() - t0)
        result["rows"].append(row)
        result["cache_hits"] = events.cache_hits
        write(result)
        mjx = f", MJX {row['mjx_steps_per_s']:.3g}" if row["mjx_steps_per_s"] else ""
        print(f"{task} {n} envs: {row['env_steps_per_s'] or 0:.3g} env-steps/s{mjx}; first call "
              f"{row['first_call_s']:.1f} s (lower {lower_s:.1f}, compile {compile_s:.1f}, init compile "
              f"{init_compile_s:.1f}), at {row['wall_s']:.0f} s", flush=True)
        live[(task, n)] = (chunk, runner, row)
    pool.shutdown(wait=False, cancel_futures=True)
    # the rows above were timed while later programs compiled (on a GPU their autotuning runs kernels
    # too): time them again with nothing else running, where the budget leaves time
    for k, v in live.items():
        if out_of_time("the second timing"):
            break
        if k[0] == "mjx":
            sec, times, _ = time_compiled(v[0], [v[1]], args.reps, args.min_rep_s)
            result["mjx"][str(k[1])].update(steps_per_s_quiet=k[1] * args.mjx_steps / sec, times_quiet=times)
        else:
            chunk, runner, row = v
            _, _, times = timed_calls(chunk, runner, args.calls)
            row.update(call_times_quiet_s=times,
                       env_steps_per_s_quiet=row["env_steps_per_call"] / statistics.median(times))
    for row in result["rows"]:
        row["mjx_steps_per_s_quiet"] = result["mjx"].get(str(row["num_envs"]), {}).get("steps_per_s_quiet")
    live.clear()
    result.update(total_s=time.perf_counter() - t0, load_average_at_end=os.getloadavg(),
                  cache_hits=events.cache_hits)
    write(result)
    return result


def make_parser() -> argparse.ArgumentParser:
    """This benchmark's command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks of benchmarks.ppo_tasks.PRESETS")
    ap.add_argument("--num-envs", type=int, nargs="+", default=[4096, 16384, 65536])
    ap.add_argument("--num-steps", type=int, default=16)
    ap.add_argument("--num-minibatches", type=int, default=8)
    ap.add_argument("--update-epochs", type=int, default=4)
    ap.add_argument("--iterations-per-call", type=int, default=1)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--calls", type=int, default=3, help="timed chunk calls after the first")
    ap.add_argument("--env-kwargs", type=json.loads, default={}, metavar="JSON",
                    help="merged over every preset's env kwargs (and MJX's SpaceArm)")
    ap.add_argument("--mjx-steps", type=int, default=10, help="control steps per MJX call")
    ap.add_argument("--reps", type=int, default=3, help="MJX: timed repetitions")
    ap.add_argument("--min-rep-s", type=float, default=0.05, help="MJX: least seconds per repetition")
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--compile-workers", type=int, default=None,
                    help="compile threads (default 12 on a GPU, 0 on the CPU: one compile at a time)")
    ap.add_argument("--budget-s", type=float, default=None, help="start no row after this many seconds")
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: 8 envs, 4 steps, short episodes")
    ap.add_argument("--tag", default=None, help="file name ppo_scale_<tag>.json (default: the platform)")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    return ap


def main(argv=None):
    ap = make_parser()
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    from benchmarks.ppo_tasks import PRESETS

    unknown = sorted(set(args.tasks) - set(PRESETS))
    if unknown:
        ap.error(f"--tasks: unknown {unknown}; known: {sorted(PRESETS)}")
    for name in ("num_steps", "num_minibatches", "update_epochs", "iterations_per_call", "mjx_steps", "reps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if min(args.num_envs) < 1 or args.calls < 1:
        ap.error(f"--num-envs and --calls must be >= 1, got {args.num_envs} and {args.calls}")
    if args.compile_workers is not None and args.compile_workers < 0:
        ap.error(f"--compile-workers must be >= 0, got {args.compile_workers}")
    if args.quick:
        args.num_envs, args.num_steps, args.num_minibatches, args.update_epochs = [8], 4, 2, 1
        args.calls, args.mjx_steps, args.reps = 2, 2, 1
    sys.path.insert(0, os.path.dirname(HERE))
    import jax

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"ppo_scale_{args.tag or jax.devices()[0].platform}.json")

    def write(result):
        with open(path + ".tmp", "w") as f:
            json.dump(result, f, indent=1)
        os.replace(path + ".tmp", path)

    result = run(args, write)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
