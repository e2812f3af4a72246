"""PPO in JAX: rollouts and updates fused into one jitted loop (in the manner of PureJaxRL / Brax).

The trainer knows no task: it trains on ``envs.make_functional(config.env, **env_kwargs)``, any
``envs.core.FunctionalEnv`` of the registry ``envs.TASKS`` (or one passed to :func:`train`). The
package is split by concern:

- ``config``: :class:`PPOConfig` (a frozen, validated value) and the env it names;
- ``networks``: the actor-critic, its Gaussian policy, the running observation normalisation;
- ``losses``: GAE and the clipped PPO objective;
- ``rollout``: the runner state and one iteration ``runner -> (runner, metrics)`` (a ``lax.scan``
  rollout with the update inside; ``make_chunk`` fuses several into one jitted call), evaluation;
- ``checkpoint``: orbax checkpoints, :func:`load_policy`, :func:`load_config`;
- ``loop``: :func:`train`, the host loop (CSV log, checkpoints, resume, signals, divergence);
- ``cli``: ``python -m training.ppo`` (flags, plots, video, ``summary.json``).

CLI (progress bar, CSV log, plot, orbax checkpoints and resume, env-steps/s and wall-clock)::

    python -m training.ppo --env SpaceArm --total-steps 2000000 --num-envs 512 --out runs/space
    python -m training.ppo --env ShipArmResidual --env-kwargs '{"residual": "rate"}' --out runs/ship

A run directory belongs to one run: reusing it needs ``--resume`` (continue from its latest
checkpoint, same flags) or ``--overwrite`` (delete it). SIGINT/SIGTERM write a checkpoint before
exiting; a diverged run (non-finite losses or parameters) exits non-zero with its last finite
checkpoint kept.

``load_policy(path)`` returns ``policy(obs) -> action`` (deterministic mean, in [-1, 1]) for
``training.evaluate``.
"""

from training.ppo.checkpoint import (
    CheckpointError,
    checkpoint_dir,
    latest_step,
    load_config,
    load_policy,
    read_meta,
    restore_runner,
    save_checkpoint,
    to_host,
)
from training.ppo.cli import add_config_args, config_from_args, finish, main, plot_history, record_video
from training.ppo.config import PPOConfig, config_env, differences, parse_env_kwargs
from training.ppo.loop import (
    CSV_FIELDS,
    DEFAULT_CHECKPOINT_MINUTES,
    RunError,
    TrainingDiverged,
    TrainingInterrupted,
    steady_rate,
    train,
)
from training.ppo.losses import gae, ppo_loss
from training.ppo.networks import (
    ActorCritic,
    RunningStats,
    gaussian_entropy,
    gaussian_log_prob,
    init_stats,
    make_policy,
    network,
    normalize,
    policy_action,
    update_stats,
)
from training.ppo.rollout import (
    PER_ENV_FIELDS,
    Programs,
    RunnerState,
    Sample,
    autoreset,
    evaluate,
    init_runner,
    make_chunk,
    make_evaluator,
    make_iteration,
    make_rollout,
    optimizer,
    programs,
)

__all__ = [
    "CSV_FIELDS", "DEFAULT_CHECKPOINT_MINUTES", "PER_ENV_FIELDS", "ActorCritic", "CheckpointError", "PPOConfig",
    "Programs", "RunError", "RunnerState", "RunningStats", "Sample", "TrainingDiverged", "TrainingInterrupted",
    "add_config_args", "autoreset", "checkpoint_dir", "config_env", "config_from_args", "differences",
    "evaluate", "finish", "gae", "gaussian_entropy", "gaussian_log_prob", "init_runner", "init_stats",
    "latest_step", "load_config", "load_policy", "main", "make_chunk", "make_evaluator", "make_iteration",
    "make_policy", "make_rollout", "network", "normalize", "optimizer", "parse_env_kwargs", "plot_history",
    "policy_action", "ppo_loss", "programs", "read_meta", "record_video", "restore_runner", "save_checkpoint",
    "steady_rate", "to_host", "train", "update_stats",
]
