"""Orbax checkpoints of a PPO run: the full runner (to resume), the policy (to act) and the run record.

A checkpoint directory (``<out>/checkpoints``) holds one orbax step per saved iteration (the last
three are kept). Each step has three items: ``state`` (the whole :class:`RunnerState`), ``policy``
(network parameters and observation statistics, all :func:`load_policy` needs) and ``config``
(JSON: the :class:`PPOConfig` fields, the env's observation and action sizes, and ``wall_s``, the
run's wall-clock time when it was saved, so a resumed run accumulates it). Every read that fails
on a damaged step raises :class:`CheckpointError` naming the step's directory and the problem.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

from training.ppo.config import PPOConfig
from training.ppo.networks import RunningStats, init_stats, make_policy, network
from training.ppo.rollout import RunnerState

META_KEYS = ("observation_size", "action_size", "wall_s")


class CheckpointError(ValueError):
    """A checkpoint that is missing or cannot be read; the message names the directory or file."""


def manager(directory, create: bool = True):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=3, create=create)
    return ocp.CheckpointManager(os.path.abspath(os.fspath(directory)), options=options)


def checkpoint_dir(path) -> str:
    """``path/checkpoints`` when it exists (``path`` is a run's ``--out``), else ``path`` itself."""
    directory = os.fspath(path)
    inner = os.path.join(directory, "checkpoints")
    return inner if os.path.isdir(inner) else directory


def to_host(tree):
    """Host (numpy) copy of a pytree whose arrays may be sharded over several hosts."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def save_checkpoint(directory, runner: RunnerState, config: PPOConfig, env, wall_s: float = 0.0,
                    policy_only: bool = False):
    """Save the full runner state (for resume), the policy (for ``load_policy``) and the config with
    the env's sizes and the run's wall-clock ``wall_s`` so far, as step ``runner.iteration``.
    ``policy_only``: without the runner state (a small checkpoint to act from, not to resume; its
    size does not grow with ``num_envs``)."""
    import orbax.checkpoint as ocp

    runner = to_host(runner)
    policy = {"params": runner.params, "obs_stats": runner.obs_stats._asdict()}
    meta = dict(config.to_json(), observation_size=int(env.observation_size), action_size=int(env.action_size),
                wall_s=float(wall_s))
    items = dict(policy=ocp.args.StandardSave(policy), config=ocp.args.JsonSave(meta))
    if not policy_only:
        items["state"] = ocp.args.StandardSave(runner)
    with manager(directory) as mgr:
        mgr.save(int(runner.iteration), args=ocp.args.Composite(**items), force=True)
        mgr.wait_until_finished()


def latest_step(directory):
    """The latest saved iteration in ``directory``, or None when it holds no checkpoint."""
    if not os.path.isdir(os.fspath(directory)):
        return None
    with manager(directory, create=False) as mgr:
        return mgr.latest_step()


def _step(mgr, directory, step):
    step = mgr.latest_step() if step is None else int(step)
    if step is None:
        raise CheckpointError(f"no checkpoint in {os.fspath(directory)}")
    if step not in mgr.all_steps():
        raise CheckpointError(f"no checkpoint of step {step} in {os.fspath(directory)}; saved: {mgr.all_steps()}")
    return step


def _restore(mgr, directory, step, item: str, args):
    """``mgr.restore`` of one item; any failure is a CheckpointError naming the item's directory."""
    import orbax.checkpoint as ocp

    try:
        return getattr(mgr.restore(step, args=ocp.args.Composite(**{item: args})), item)
    except Exception as e:  # noqa: BLE001 - orbax, tensorstore and json raise many types for a damaged file
        path = os.path.join(os.path.abspath(os.fspath(directory)), str(step), item)
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(e).__name__}: {e})") from e


def read_meta(directory, step=None) -> tuple[int, dict, PPOConfig]:
    """``(step, meta, config)`` of a checkpoint: meta holds the env's sizes and the saved ``wall_s``."""
    import orbax.checkpoint as ocp

    with manager(directory, create=False) as mgr:
        step = _step(mgr, directory, step)
        meta = _restore(mgr, directory, step, "config", ocp.args.JsonRestore())
    path = os.path.join(os.path.abspath(os.fspath(directory)), str(step), "config")
    if not isinstance(meta, dict) or any(k not in meta for k in META_KEYS[:2]):
        raise CheckpointError(f"checkpoint {path} holds no PPO config (got {type(meta).__name__})")
    fields = {k: v for k, v in meta.items() if k not in META_KEYS}
    try:
        config = PPOConfig.from_json(fields, where=f"checkpoint {path}")
    except ValueError as e:
        raise CheckpointError(str(e)) from None
    return step, dict(observation_size=int(meta["observation_size"]), action_size=int(meta["action_size"]),
                      wall_s=float(meta.get("wall_s", 0.0))), config


def restore_runner(directory, target: RunnerState, step=None) -> RunnerState:
    """Restore the full runner state saved by :func:`save_checkpoint` into ``target``'s structure."""
    import orbax.checkpoint as ocp

    with manager(directory, create=False) as mgr:
        step = _step(mgr, directory, step)
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, target)
        state = _restore(mgr, directory, step, "state", ocp.args.StandardRestore(abstract))
    # uncommitted arrays, like a fresh init's: committed ones would make the jitted chunk recompile
    return jax.tree_util.tree_map(jnp.asarray, jax.device_get(state))


def load_config(path, step=None) -> PPOConfig:
    """The PPOConfig saved with a checkpoint (``--out`` dir or its ``checkpoints``)."""
    return read_meta(checkpoint_dir(path), step)[2]


def load_policy(path, step=None, deterministic: bool = True):
    """``callable(obs) -> action`` from a checkpoint directory (``--out`` dir or its ``checkpoints``):
    the action in the env of :func:`load_config` (for a residual env, ``envs.residual``, the residual)."""
    import orbax.checkpoint as ocp

    directory = checkpoint_dir(path)
    step, meta, config = read_meta(directory, step)
    net = network(config, meta["action_size"])
    size = meta["observation_size"]
    abstract = jax.eval_shape(lambda: {"params": net.init(jax.random.PRNGKey(0), jnp.zeros(size, jnp.float32)),
                                       "obs_stats": init_stats(size)._asdict()})
    with manager(directory, create=False) as mgr:
        pol = _restore(mgr, directory, step, "policy", ocp.args.StandardRestore(abstract))
    return make_policy(config, meta["action_size"], pol["params"], RunningStats(**pol["obs_stats"]), deterministic)
