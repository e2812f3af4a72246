"""Data-parallel PPO and sharded rollouts over a device mesh (``jax.sharding`` + ``shard_map``).

The env axis is split over a 1-D mesh ``Mesh(devices, ("data",))``: the per-env fields of the
PPO runner (the batched envs with their autoreset bookkeeping and the per-env PRNG keys) carry
``NamedSharding(mesh, P("data"))``, the network, optimiser state and observation statistics are
replicated (``P()``). Each device runs the same jitted PPO iteration as ``training.ppo`` on its
``num_envs / N`` envs under ``jax.shard_map``, with ``axis_name="data"``: every mean in the loss,
the advantage normalisation and the observation statistics is a ``lax.pmean`` over the mesh, and
the gradients are averaged with ``lax.pmean`` before the (replicated) Adam step, so every device
keeps identical parameters. Because all randomness is per env and minibatch ``m`` takes the same
time steps from every env, N devices compute the same iteration as one device for the same seed
(to float round-off; tests/test_distributed.py checks 4 CPU devices against 1).

Single host, N GPUs::

    python -m training.distributed --env ShipArm --devices 4 --num-envs 4096 --total-steps 50000000 --out runs/d4

Several hosts (one process per host, each seeing its local GPUs; the mesh spans all of them):
start the same command on every host with ``--coordinator HOST:PORT --num-processes P
--process-id I`` (I = 0 .. P-1), which calls ``jax.distributed.initialize`` before anything
touches a device. ``num_envs`` must be divisible by the total device count. Every process builds
the same initial state from the seed and contributes its addressable shards
(``jax.make_array_from_callback``); checkpoints gather the replicated state to the hosts.
On CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (set before jax is imported) gives 4
devices for testing.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from training import ppo

AXIS = "data"


def make_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first ``devices`` devices (all, across hosts, when None)."""
    available = jax.devices()
    n = len(available) if devices is None else int(devices)
    if not 1 <= n <= len(available):
        raise ValueError(f"--devices {n}: between 1 and the {len(available)} available devices "
                         f"({available[0].platform})")
    return Mesh(np.asarray(available[:n]), (AXIS,))


def runner_specs(runner: ppo.RunnerState) -> ppo.RunnerState:
    """PartitionSpec prefix tree: per-env fields split over the mesh axis, the rest replicated."""
    return ppo.RunnerState(**{f: P(AXIS) if f in ppo.PER_ENV_FIELDS else P() for f in runner._fields})


def _check(config: ppo.PPOConfig, mesh: Mesh):
    if config.num_envs % mesh.size:
        raise ValueError(f"num_envs={config.num_envs} must be divisible by the {mesh.size} devices of the mesh")


def _global_array(x, sharding: NamedSharding):
    """A global jax.Array from a host copy of the full value (every process holds the same one)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def place(runner: ppo.RunnerState, mesh: Mesh) -> ppo.RunnerState:
    """Put a (host or single-device) runner onto the mesh: per-env fields sharded, rest replicated."""
    runner = ppo.to_host(runner)
    specs = runner_specs(runner)
    return ppo.RunnerState(*(
        jax.tree_util.tree_map(functools.partial(_global_array, sharding=NamedSharding(mesh, spec)), field)
        for field, spec in zip(runner, specs, strict=True)))


def sharded(fn, runner_like: ppo.RunnerState, mesh: Mesh, out_extra):
    """``shard_map`` of ``fn(runner) -> (runner, extra)`` over the mesh, jitted.

    ``check_vma=False``: pmap semantics (every value is per device); the replicated outputs are
    equal on all devices because everything replicated is built from ``pmean``-ed quantities.
    """
    specs = runner_specs(runner_like)
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=(specs,), out_specs=(specs, out_extra), check_vma=False))


def make_sharded_chunk(config: ppo.PPOConfig, env, mesh: Mesh, n: int, runner_like: ppo.RunnerState):
    """``n`` data-parallel PPO iterations (global ``config``: the learning-rate schedule is global)."""
    _check(config, mesh)
    return sharded(ppo.make_chunk(config, env, n, axis_name=AXIS), runner_like, mesh, P())


def make_sharded_rollout(config: ppo.PPOConfig, env, mesh: Mesh, runner_like: ppo.RunnerState):
    """The rollout alone, envs sharded: the trajectory (T, num_envs, ...) is split on its env axis."""
    _check(config, mesh)
    return sharded(ppo.make_rollout(config, env), runner_like, mesh, P(None, AXIS))


def train(config: ppo.PPOConfig, env=None, mesh: Mesh | None = None, **kwargs):
    """``training.ppo.train`` with the envs sharded over ``mesh`` and gradients averaged across it."""
    env = ppo.config_env(config) if env is None else env
    mesh = make_mesh() if mesh is None else mesh
    _check(config, mesh)
    runner = kwargs.pop("runner", None)
    runner = ppo.init_runner(config, env) if runner is None else runner
    chunk = functools.lru_cache(lambda n: make_sharded_chunk(config, env, mesh, n, runner))
    return ppo.train(config, env, runner=runner, chunk_fn=chunk, place=lambda r: place(r, mesh), **kwargs)


def main(argv=None):
    parser = ppo.cli.make_parser(__doc__.split("\n\n")[0])
    parser.add_argument("--devices", type=int, default=None, help="devices in the mesh (default: all)")
    parser.add_argument("--coordinator", default=None, help="multi-host: coordinator HOST:PORT "
                        "(jax.distributed.initialize); with --num-processes and --process-id")
    parser.add_argument("--num-processes", type=int, default=None)
    parser.add_argument("--process-id", type=int, default=None)
    args = ppo.cli.parse_args(parser, argv)
    if args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            parser.error("--coordinator needs --num-processes and --process-id")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    try:
        mesh = make_mesh(args.devices)
    except ValueError as e:
        parser.error(str(e))
    if args.num_envs % mesh.size:
        parser.error(f"--num-envs {args.num_envs} must be divisible by the {mesh.size} devices of the mesh")
    print(f"data-parallel PPO: {mesh.size} x {mesh.devices.flat[0].device_kind} ({jax.process_count()} "
          f"process(es)), {args.num_envs // mesh.size} envs per device")
    return ppo.cli.run(args, parser, lambda config, env, **kwargs: train(config, env, mesh, **kwargs))


if __name__ == "__main__":
    main()
