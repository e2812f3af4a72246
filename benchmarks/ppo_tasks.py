"""PPO on each task at GPU scale: for every (task, num_envs, seed) one wall-clock-budgeted training run.

Each run trains ``training.ppo`` (one jitted call per ``--iterations-per-call`` iterations: a
``lax.scan`` over iterations, each the ``lax.scan`` rollout of ``num_envs`` envs with the PPO update
inside, ``training.ppo.make_chunk``) for ``--budget-s`` seconds after its first call, evaluating the
deterministic policy every ``--eval-every-s`` seconds on ``--eval-episodes`` held-out seeded
scenarios (``training.evaluate.PolicyEvaluator``: one program for the training and the wide
distribution, compiled once in a second thread, its time kept apart from the training's). It records:

- ``first_call_s``: setup plus the first jitted training call (compilation included), the time to
  the first iteration, and where it went: ``env_s`` (building the env, ``env_compiles`` XLA
  programs: its eager set-up), ``start_s`` (``training.ppo.Programs.start``: ``init`` and the
  chunk traced, lowered and compiled, ``init``'s compile beside the chunk's tracing), ``first_exec_s``
  (the first call itself); ``compile_s``: the chunk's tracing, lowering and compile alone (JAX's
  compile events); ``programs``: per program (``env`` set-up and other small programs as
  ``other``, ``init``, ``chunk``, ``scenarios``, ``evaluator``) the seconds of tracing, lowering
  and XLA compile and the number of XLA compiles (``benchmarks.compile_ppo.Events``);
  ``eval_compile_s``: drawing the evaluation scenarios and compiling the evaluator (one program
  for both distributions, ``training.evaluate.PolicyEvaluator``) in a second thread, beside the
  training's compile on an accelerator and beside the first call on the CPU; ``eval_wait_s``: what
  of it the first evaluation still waited for (counted in ``eval_s``); per process ``import_s``
  and ``backend_s`` (the backend's start);
- ``env_steps_per_s``: env steps of the whole loop (rollout plus update) per second after the first call;
- ``curve``: (wall_s, env_steps, success, return) at every evaluation, wall-clock from the run's start
  with compiles included and evaluations excluded; ``wall_to_target_s``: the first evaluation with
  success >= ``--target`` (None if never); ``wall_to_best_s``: the first one at the best success;
- ``final``: success and the task's metrics (``training.evaluate.episode_metrics``) of the final
  policy on the training distribution and on the wide one (``training.evaluate.WIDE``), beside the
  task's reference baseline on the same scenarios;

and saves the final policy as a small checkpoint (policy and config only, ``training.ppo.save_checkpoint``
with ``policy_only``) under ``<out>/policies/<task>_n<num_envs>_s<seed>`` that
``python -m training.evaluate --env <task> --policy <dir>`` re-evaluates. ``<out>/ppo_tasks.json``
is rewritten after every evaluation; ``--pack`` also packs the policies into ``<out>/policies.tgz``
after each run. The persistent compilation cache (``--cache``, default ``<out>/jax_cache``; give a
folder that outlives ``--out`` where that is emptied between calls) makes a second call with the
same sizes skip compilation. Task set-ups
(residual policy or not, reward scale, initial exploration) are :data:`PRESETS`, passed to the
task-free trainer as a PPOConfig (env id, env kwargs, hyper-parameters). ::

    python -m benchmarks.ppo_tasks --tasks SpaceArmResidual --num-envs 4096 16384 65536 --budget-s 90 \
        --cache /tmp/jax_cache --pack --out $OUT
    python -m benchmarks.ppo_tasks --quick --out /tmp/ppo_tasks      # CPU smoke run: tiny sizes
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import tarfile
import time

# PPOConfig fields per task (env ids of envs.TASKS); the residual tasks correct the task's baseline
PRESETS = {
    "SpaceArm": dict(reward_scale=0.05, init_log_std=-0.5),
    "AUVArm": dict(reward_scale=0.05, init_log_std=-0.5),
    "ShipArm": dict(env_kwargs='{"w_shaping": 0.0}', init_log_std=-1.0, learning_rate=1e-3),
    # the CPU runs of docs/measurements/tasks.md (issue 22), on the tasks' default reward weights since
    # then: SpaceArm distance 2, hold 5, attitude 1; AUVArm station 40, attitude 1, distance 5, hold 5
    "SpaceArmResidual": dict(reward_scale=0.02, init_log_std=-1.0),
    "AUVArmResidual": dict(reward_scale=0.02, init_log_std=-1.0),
    "ShipArmResidual": dict(env_kwargs='{"w_shaping": 0.0}', init_log_std=-1.0, learning_rate=1e-3),
}
METRICS = ("success", "failed", "effort", "attitude_max", "station_error", "attitude_error", "reach_error",
           "goal_error", "window_error")


def preset(task: str, env_kwargs: dict | None = None) -> dict:
    """The PPOConfig fields of ``task``'s preset, with ``env_kwargs`` merged over its env kwargs."""
    fields = dict(PRESETS[task])
    if env_kwargs:
        fields["env_kwargs"] = json.dumps({**json.loads(fields.get("env_kwargs", "{}")), **env_kwargs})
    return fields


def enable_cache(path):
    """Persistent XLA compilation cache in ``path`` (every compiled program, however fast)."""
    import jax

    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def summarize(metrics: dict) -> dict:
    """Mean and standard deviation over episodes of each metric present."""
    import numpy as np

    return {k: dict(mean=float(np.mean(metrics[k])), std=float(np.std(metrics[k]))) for k in METRICS if k in metrics}


def baseline_rows(config, episodes: int, seed: int) -> dict:
    """The task's reference baseline on the evaluation scenarios (training and wide distributions)."""
    from envs import baselines
    from training import evaluate as ev
    from training.ppo import config_env

    policy_env = config_env(config)
    task = getattr(policy_env, "env", policy_env)  # the task a residual wraps, built once
    system = ev.task_name(task)
    name, act = next(iter(baselines.task_baselines(task).items()))
    out = {"name": name}
    for label, wide in (("train", False), ("wide", True)):
        _, states0 = ev.scenario_states(task, episodes, seed, wide)
        out[label] = summarize(ev.episode_metrics(system, task, states0,
                                                  *ev.run_episodes(task, states0, lambda s, k: act(s))))
    return out


def train_run(config, args, record: dict, write, events) -> None:
    """One budgeted run; fills ``record`` (see the module docstring) and calls ``write()`` after each
    evaluation. ``events``: a ``benchmarks.compile_ppo.Events`` recorder of JAX's compile events."""
    import jax

    from training import evaluate as ev
    from training import ppo

    mark = len(events.rows)
    t0 = time.perf_counter()
    env = ppo.config_env(config)
    record["env_s"] = time.perf_counter() - t0
    record["env_compiles"] = sum(v["compiles"] for v in events.summary(mark).values())
    evaluator = ev.PolicyEvaluator(config, args.eval_episodes, args.eval_seed, ("train", "wide"))
    progs = ppo.programs(config, env)
    # the evaluator's scenarios and program compile in a second thread, off the training's critical
    # path: on an accelerator once the chunk is lowered, beside its XLA compile (which releases the
    # GIL; the evaluator's tracing would otherwise share the GIL with the chunk's), on the CPU while
    # the first chunk runs (one XLA CPU compile at a time: training.ppo.Programs.start)
    pool = concurrent.futures.ThreadPoolExecutor(1)
    prepared = []

    def prepare(info):
        def run():
            t = time.perf_counter()
            evaluator.compile(info.params, info.obs_stats)
            return time.perf_counter() - t

        prepared.append(pool.submit(run))

    beside = jax.default_backend() != "cpu"
    t = time.perf_counter()
    runner = progs.start(config.iterations_per_call, prepare if beside else None)  # init beside the chunk's tracing
    record["start_s"] = time.perf_counter() - t
    chunk = progs.chunk(config.iterations_per_call)
    if not beside:
        prepare(runner)
    eval_s = 0.0  # evaluation time, kept out of the training wall-clock

    def evaluate(label):
        nonlocal eval_s
        t = time.perf_counter()
        if "eval_compile_s" not in record:
            record["eval_compile_s"] = prepared[0].result()
            record["eval_wait_s"] = time.perf_counter() - t
            pool.shutdown()
            record["programs"] = events.summary(mark)  # compile events of the env, init, chunk and evaluator
            chunk_events = record["programs"].get("chunk", {})
            record["compile_s"] = sum(chunk_events.get(k, 0.0) for k in ("trace_s", "lower_s", "compile_s"))
        metrics = evaluator(runner.params, runner.obs_stats, label)
        eval_s += time.perf_counter() - t
        return metrics

    steps_per_call = config.batch_size * config.iterations_per_call
    calls, last_eval, curve = 0, None, record["curve"]
    steady_s = 0.0  # time in the training calls after the first
    while True:
        t_call = time.perf_counter()
        runner, metrics = chunk(runner)
        metrics = jax.device_get(metrics)  # waits for the call
        now = time.perf_counter()
        calls += 1
        wall = now - t0 - eval_s
        if calls == 1:
            record["first_call_s"] = wall
            record["first_exec_s"] = now - t_call  # the first call itself (dispatch and run)
        else:
            steady_s += now - t_call
        done = wall - record["first_call_s"] >= args.budget_s
        if last_eval is None or wall - last_eval >= args.eval_every_s or done:
            m = evaluate("train")
            success = float(m["success"].mean())
            curve.append(dict(wall_s=wall, env_steps=calls * steps_per_call, success=success,
                              episode_return=float(metrics["episode_return"][-1])))
            last_eval = wall
            if record["wall_to_target_s"] is None and success >= args.target:
                record["wall_to_target_s"], record["env_steps_to_target"] = wall, calls * steps_per_call
            if success > record["best_success"]:
                record.update(best_success=success, wall_to_best_s=wall, env_steps_to_best=calls * steps_per_call)
            record.update(env_steps=calls * steps_per_call, wall_s=wall, eval_s=eval_s,
                          env_steps_per_s=(calls - 1) * steps_per_call / steady_s if calls > 1 else None)
            write()
        if done:
            break
    record["final"] = {"train": summarize(m), "wide": summarize(evaluate("wide"))}
    path = os.path.join(args.out, "policies", f"{config.env}_n{config.num_envs}_s{config.seed}")
    ppo.save_checkpoint(path, runner, config, env, record["wall_s"], policy_only=True)
    record["policy"] = os.path.relpath(path, args.out)
    if args.pack:
        with tarfile.open(os.path.join(args.out, "policies.tgz"), "w:gz") as tar:
            tar.add(os.path.join(args.out, "policies"), arcname="policies")
    write()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["SpaceArmResidual"], choices=sorted(PRESETS))
    ap.add_argument("--num-envs", type=int, nargs="+", default=[4096, 16384, 65536])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--num-steps", type=int, default=16)
    ap.add_argument("--num-minibatches", type=int, default=8)
    ap.add_argument("--update-epochs", type=int, default=4)
    ap.add_argument("--iterations-per-call", type=int, default=1)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--env-kwargs", type=json.loads, default={}, metavar="JSON",
                    help='merged over every preset\'s env kwargs, e.g. \'{"impl": "dense", "stages": "scan"}\'')
    ap.add_argument("--total-steps", type=int, default=200_000_000,
                    help="sets the learning-rate schedule; the runs stop on --budget-s")
    ap.add_argument("--budget-s", type=float, default=90.0, help="training seconds per run after its first call")
    ap.add_argument("--deadline-s", type=float, default=470.0,
                    help="start no run that would end past this many seconds of the whole call (its budget plus "
                         "the previous run's first call and evaluations)")
    ap.add_argument("--eval-every-s", type=float, default=20.0)
    ap.add_argument("--eval-episodes", type=int, default=128)
    ap.add_argument("--eval-seed", type=int, default=10_000, help="held-out scenarios (training draws other keys)")
    ap.add_argument("--target", type=float, default=0.95, help="success rate whose wall-clock is reported")
    ap.add_argument("--cache", default=None, help="persistent compilation cache (default <out>/jax_cache)")
    ap.add_argument("--pack", action="store_true", help="after each run, pack <out>/policies into <out>/policies.tgz "
                    "(for a transfer that keeps no deep folders)")
    ap.add_argument("--no-baselines", action="store_true", help="skip the baselines' evaluation (the same scenarios "
                    "give the same rows on any device: evaluate them elsewhere with --baselines-only)")
    ap.add_argument("--baselines-only", action="store_true", help="evaluate the baselines and train nothing")
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: 8 envs, 4 steps, 4 episodes, 1 s budget")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if args.quick:
        args.num_envs, args.num_steps, args.num_minibatches, args.update_epochs = [8], 4, 2, 1
        args.eval_episodes, args.budget_s, args.eval_every_s, args.deadline_s = 4, 1.0, 0.5, float("inf")
    t_start = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    enable_cache(args.cache or os.path.join(args.out, "jax_cache"))
    import jax

    from benchmarks.compile_ppo import Events
    from training import ppo

    import_s = time.perf_counter() - t_start
    devices = jax.devices()  # the backend's start
    events = Events()
    result = dict(device=devices[0].device_kind, platform=devices[0].platform, jax=jax.__version__,
                  args={k: v for k, v in vars(args).items()}, xla_flags=os.environ.get("XLA_FLAGS", ""),
                  load_average=os.getloadavg(), import_s=import_s, backend_s=time.perf_counter() - t_start - import_s,
                  baselines={}, runs=[])
    path = os.path.join(args.out, "ppo_tasks.json")

    def write():
        with open(path + ".tmp", "w") as f:
            json.dump(result, f, indent=1)
        os.replace(path + ".tmp", path)

    quick_kwargs = dict(SpaceArm={"max_episode_steps": 8}, AUVArm={"max_episode_steps": 8},
                        ShipArm={"w_shaping": 0.0, "episode_time": 0.8, "window": 0.2})
    for task in args.tasks:
        quick = quick_kwargs[task.removesuffix("Residual")] if args.quick else {}
        fields = preset(task, {**quick, **args.env_kwargs})
        for n in args.num_envs:
            for seed in args.seeds:
                prev = result["runs"][-1] if result["runs"] else {}
                expected = args.budget_s + prev.get("first_call_s", 0.0) + prev.get("eval_s", 0.0)
                if time.perf_counter() - t_start + expected > args.deadline_s:
                    print(f"deadline: {task} with {n} envs, seed {seed} not started (would end after "
                          f"{time.perf_counter() - t_start + expected:.0f} s)", flush=True)
                    result["skipped"] = result.get("skipped", []) + [dict(task=task, num_envs=n, seed=seed)]
                    continue
                config = ppo.PPOConfig(env=task, num_envs=n, num_steps=args.num_steps,
                                       num_minibatches=args.num_minibatches, update_epochs=args.update_epochs,
                                       iterations_per_call=args.iterations_per_call, hidden=tuple(args.hidden),
                                       total_steps=args.total_steps, seed=seed, **fields)
                if task not in result["baselines"] and not args.no_baselines:
                    result["baselines"][task] = baseline_rows(config, args.eval_episodes, args.eval_seed)
                    write()
                if args.baselines_only:
                    continue
                record = dict(task=task, num_envs=n, seed=seed, config=config.to_json(), curve=[], best_success=-1.0,
                              wall_to_target_s=None, env_steps_to_target=None)
                result["runs"].append(record)
                train_run(config, args, record, write, events)
                f = record["final"]
                print(f"{task} {n} envs seed {seed}: first call {record['first_call_s']:.1f} s (compile "
                      f"{record['compile_s']:.1f} s), {record['env_steps_per_s'] or 0:.3g} env-steps/s, "
                      f"success {f['train']['success']['mean']:.3f} (wide {f['wide']['success']['mean']:.3f}) "
                      f"after {record['env_steps']} env steps, {record['wall_s']:.1f} s", flush=True)
    result["total_s"] = time.perf_counter() - t_start
    result["load_average_end"] = os.getloadavg()
    write()
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
