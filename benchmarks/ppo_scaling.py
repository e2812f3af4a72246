"""PPO scaling over devices: env-steps/s of sharded rollouts and of full data-parallel PPO iterations.

For each device count N (weak scaling: ``--envs-per-device`` envs on each device, so the global
batch grows with N) the benchmark builds ``training.distributed``'s mesh of the first N devices and
times, after compilation (timed separately):

- ``rollout``: ``num_steps`` steps of the sharded rollout (policy inference + env step + autoreset),
- ``ppo``: full PPO iterations (rollout, GAE, ``update_epochs`` x ``num_minibatches`` Adam steps with
  gradients ``pmean``-ed over the mesh), ``--iterations`` per jitted call,

each ``--reps`` times (median reported), and the scaling efficiency ``sps(N) / (N sps(1))``.
Writes ``ppo_scaling_<tag>.json`` and a plot to ``--out``. ::

    python -m benchmarks.ppo_scaling --env ShipArm --devices 1 2 4 8 --out benchmarks/results --tag h100
    python -m benchmarks.ppo_scaling --quick --out /tmp/bench      # CPU smoke: 2 host devices, tiny sizes
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def _time(fn, arg, reps):
    import jax

    out = fn(arg)  # warm-up (compiled already)
    jax.block_until_ready(out)
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - t)
    return times


def run(args):
    import jax

    from training import distributed, ppo

    env = ppo.config_env(ppo.PPOConfig(env=args.env, env_kwargs=args.env_kwargs))
    rows = []
    for n in args.devices:
        if n > jax.device_count():
            print(f"skipping {n} devices: only {jax.device_count()} available", file=sys.stderr)
            continue
        mesh = distributed.make_mesh(n)
        config = ppo.PPOConfig(env=args.env, env_kwargs=args.env_kwargs, num_envs=args.envs_per_device * n,
                               num_steps=args.num_steps, num_minibatches=args.num_minibatches,
                               update_epochs=args.update_epochs, total_steps=10**9, hidden=tuple(args.hidden))
        runner = distributed.place(ppo.init_runner(config, env), mesh)
        row = dict(devices=n, num_envs=config.num_envs, num_steps=config.num_steps)
        for name, jitted, steps in (
                ("rollout", distributed.make_sharded_rollout(config, env, mesh, runner), config.batch_size),
                ("ppo", distributed.make_sharded_chunk(config, env, mesh, args.iterations, runner),
                 config.batch_size * args.iterations)):
            t = time.perf_counter()
            fn = jitted.lower(runner).compile()
            row[f"{name}_compile_s"] = time.perf_counter() - t
            times = _time(fn, runner, args.reps)
            row[f"{name}_times_s"] = times
            row[f"{name}_env_steps_per_s"] = steps / statistics.median(times)
        rows.append(row)
        print(f"{n} device(s), {config.num_envs} envs: rollout {row['rollout_env_steps_per_s']:.3g} env-steps/s, "
              f"PPO {row['ppo_env_steps_per_s']:.3g} env-steps/s (compile {row['ppo_compile_s']:.1f} s)", flush=True)
    base = next((r for r in rows if r["devices"] == 1), None)
    for r in rows:
        for name in ("rollout", "ppo"):
            r[f"{name}_efficiency"] = (r[f"{name}_env_steps_per_s"] / (r["devices"] * base[f"{name}_env_steps_per_s"])
                                       if base else None)
    return dict(env=args.env, env_kwargs=args.env_kwargs, device=jax.devices()[0].device_kind,
                platform=jax.devices()[0].platform, device_count=jax.device_count(),
                envs_per_device=args.envs_per_device, iterations_per_call=args.iterations,
                update_epochs=args.update_epochs, num_minibatches=args.num_minibatches, hidden=args.hidden,
                reps=args.reps, rows=rows)


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    n = [r["devices"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for name in ("rollout", "ppo"):
        ax[0].plot(n, [r[f"{name}_env_steps_per_s"] for r in rows], "o-", label=name)
        ax[1].plot(n, [r[f"{name}_efficiency"] for r in rows], "o-", label=name)
    ax[0].set_ylabel("env-steps/s")
    ax[1].set_ylabel("scaling efficiency sps(N) / (N sps(1))")
    ax[1].axhline(0.85, color="gray", ls="--", lw=0.8)
    for a in ax:
        a.set_xlabel("devices")
        a.set_xscale("log", base=2)
        a.legend()
    fig.suptitle(f"PPO on {result['env']}, {result['envs_per_device']} envs/device, {result['device']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ShipArm")
    ap.add_argument("--env-kwargs", default="{}")
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--envs-per-device", type=int, default=2048)
    ap.add_argument("--num-steps", type=int, default=32)
    ap.add_argument("--num-minibatches", type=int, default=4)
    ap.add_argument("--update-epochs", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=5, help="PPO iterations per timed call")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: 2 host devices, tiny sizes")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--tag", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        if "jax" in sys.modules:
            raise RuntimeError("--quick must set XLA_FLAGS before jax is imported")
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
        args.devices, args.envs_per_device, args.num_steps, args.iterations, args.reps = [1, 2], 8, 8, 1, 1
        args.num_minibatches, args.update_epochs = 2, 1
        args.tag = args.tag or "quick"
    result = run(args)
    import jax

    tag = args.tag or jax.devices()[0].platform
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"ppo_scaling_{tag}.json")
    with open(path, "w") as f:
        json.dump(result, f, indent=1)
    if result["rows"]:
        plot(result, os.path.join(args.out, f"ppo_scaling_{tag}.png"))
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
