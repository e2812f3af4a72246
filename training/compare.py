"""PPO trainers side by side on one task and one :class:`PPOConfig`: ours, Brax's and SB3's.

``python -m training.compare --trainers ours brax --env ShipArm --num-envs 256 ... --out DIR`` trains
each trainer in turn with the same env-step budget, the same network (``--hidden``) and the settings
of the same config (``training.brax_ppo`` and ``training.sb3.ppo_kwargs`` say how each maps them),
then evaluates each final deterministic policy on the same seeded scenarios (``training.evaluate``'s
scenarios and metrics: success, effort, the task's errors, and the return), and last the task's
baselines on those scenarios.

``DIR/comparison.json`` is rewritten after every logged point and every finished trainer (the device,
the config, per trainer its learning curve, wall-clock, env-steps/s and evaluation);
``DIR/comparison.png`` plots the training-episode return against env steps and against wall-clock
(compiles included) for every trainer, redrawn after each trainer's training and evaluation. A
directory that already holds a comparison needs ``--overwrite``. ::

    python -m training.compare --trainers ours brax --env ShipArm --num-envs 4096 --num-steps 32 \\
        --num-minibatches 4 --total-steps 20000000 --anneal-lr false --out runs/compare_ship
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import envs
from training import evaluate as evaluation
from training import rundir
from training.ppo.config import PPOConfig, config_env

TRAINERS = ("ours", "brax", "sb3")
RESULT_FILES = ("comparison.json", "comparison.png", "ours", "sb3")


def task_system(env) -> str:
    """The task name (``training.evaluate.TASKS``) whose metrics apply to ``env`` or the task it wraps."""
    base = getattr(env, "env", env)
    for name in evaluation.TASKS:
        if isinstance(base, envs.task_class(name)):
            return name
    raise ValueError(f"no evaluation for {type(base).__name__}; known: {evaluation.TASKS}")


def scenario_evaluation(config: PPOConfig, policy, episodes: int = 128, seed: int = 0) -> dict:
    """``policy(obs) -> action`` (jax-traceable) of a policy trained on ``config``'s task, on the
    ``episodes`` seeded scenarios of ``training.evaluate`` (``training.trajopt.scenarios``; a policy
    of a wrapped task, e.g. ``ShipArmResidual``, acts through its wrapper): the task's metrics
    (``training.evaluate.episode_metrics``, means; ``success`` and ``failed`` as fractions) and
    ``return``, the mean undiscounted return up to the end of each episode."""
    from training import trajopt

    env = config_env(config)
    system = task_system(env)
    base = getattr(env, "env", env)
    _, states0 = trajopt.scenarios(base, episodes, seed)
    policy_env, policy_states0, act = evaluation.policy_runner(base, states0, (policy, config))
    info, actions, term = evaluation.run_episodes(policy_env, policy_states0, lambda s, k: act(s.obs))
    metrics = evaluation.episode_metrics(system, base, states0, info, actions, term)
    reward = sum(np.asarray(v) for k, v in info.items() if k.startswith("reward_"))
    alive = np.concatenate([np.ones_like(term[:, :1]), ~np.cumsum(term, 1)[:, :-1].astype(bool)], 1)
    out = {k: float(np.mean(v)) for k, v in metrics.items()}
    out["return"] = float(np.mean((reward * alive).sum(1)))
    return dict(system=system, episodes=episodes, seed=seed, metrics=out)


def baseline_evaluation(config: PPOConfig, episodes: int = 128, seed: int = 0) -> dict:
    """The task's baselines on the same scenarios as :func:`scenario_evaluation` (``training.evaluate``):
    ``{method: {metric: mean}}``."""
    env = config_env(config)
    system = task_system(env)
    results = evaluation.evaluate(system, getattr(env, "env", env), episodes, seed, log=lambda *_: None)
    return {name: {k: float(np.mean(v)) for k, v in r.items()} for name, r in results.items()}


def train_ours(config: PPOConfig, out: str, log=print):
    """``training.ppo.train`` on ``config`` in ``out`` (its run directory); (policy, curve, summary)."""
    from training.ppo import loop
    from training.ppo.checkpoint import to_host
    from training.ppo.networks import make_policy

    env = config_env(config)
    t0 = time.perf_counter()
    runner, history = loop.train(config, env, out=out, progress=False, log=log)
    wall = time.perf_counter() - t0
    runner = to_host(runner)
    curve = [dict(env_steps=h["env_steps"], wall_s=h["wall_s"], episode_return=h["episode_return"],
                  episode_length=h["episode_length"]) for h in history if h["episodes"] > 0]  # an episode ended
    steps = config.num_iterations * config.batch_size
    summary = dict(trainer="ours", env_steps=steps, wall_s=wall, env_steps_per_s=steps / wall,
                   steady_env_steps_per_s=loop.steady_rate(history, config.iterations_per_call))
    return make_policy(config, env.action_size, runner.params, runner.obs_stats), curve, summary


def train_sb3(config: PPOConfig, out: str, log=print):
    """SB3's PPO (torch, CPU) on ``config`` through ``envs.sb3`` (``training.sb3.ppo_kwargs``)."""
    from training import sb3

    curve = []
    model, summary = sb3.train(config.env, "PPO", config.num_iterations * config.batch_size, config.num_envs,
                               config.seed, out=out, progress=False, normalize=config.normalize_obs,
                               norm_reward=False, env_kwargs=json.loads(config.env_kwargs), curve=curve, log=log,
                               **sb3.ppo_kwargs(config))
    return sb3.jax_policy(out, config.env), curve, dict(summary, trainer="sb3")


def prepare_out(out: str, overwrite: bool) -> None:
    """``out`` for a new comparison: empty, or (with ``overwrite``) holding only a comparison's files."""
    rundir.claim(out, RESULT_FILES, overwrite, what="a comparison",
                 hint="pass --overwrite to replace it or choose another --out")


def plot(result: dict, path: str) -> None:
    """Training-episode return against env steps and against wall-clock, one line per trainer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for name, r in result["trainers"].items():
        c = r.get("curve") or []
        if not c:
            continue
        ret = [p["episode_return"] for p in c]
        ax[0].plot([p["env_steps"] for p in c], ret, label=name)
        ax[1].plot([p["wall_s"] for p in c], ret, label=name)
    ax[0].set_xlabel("env steps")
    ax[1].set_xlabel("wall-clock s (compiles included)")
    ax[0].set_ylabel("training episode return")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    cfg = result["config"]
    fig.suptitle(f"PPO on {cfg['env']}: {cfg['num_envs']} envs, hidden {cfg['hidden']} ({result['device']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check(config: PPOConfig, trainers, num_logs: int) -> None:
    """ValueError for trainers outside :data:`TRAINERS` or a config a trainer cannot take."""
    unknown = [t for t in trainers if t not in TRAINERS]
    if unknown or not trainers:
        raise ValueError(f"trainers must be one or more of {TRAINERS}, got {list(trainers)}")
    if "brax" in trainers:
        from training import brax_ppo

        brax_ppo.brax_kwargs(config, config_env(config).max_episode_steps, num_logs)


def compare(config: PPOConfig, trainers=("ours", "brax"), out: str = "runs/compare", episodes: int = 128,
            eval_seed: int = 0, overwrite: bool = False, num_logs: int = 20, baselines: bool = True,
            log=print) -> dict:
    """Train and evaluate every trainer in ``trainers`` on ``config``, then (``baselines``) the task's
    baselines on the same scenarios; returns (and writes) the result."""
    check(config, trainers, num_logs)
    prepare_out(out, overwrite)
    result = dict(device=str(jax.devices()[0].device_kind), platform=jax.devices()[0].platform,
                  config=config.to_json(), eval_episodes=episodes, eval_seed=eval_seed, trainers={})
    path = os.path.join(out, "comparison.json")

    def write():
        with open(path, "w") as f:
            json.dump(result, f, indent=1)

    write()
    for name in trainers:
        log(f"--- training {name} ---")
        entry = result["trainers"][name] = dict(status="running", curve=[])

        def on_log(curve, entry=entry):
            entry["curve"] = list(curve)
            write()

        if name == "ours":
            policy, curve, summary = train_ours(config, os.path.join(out, "ours"), log=log)
        elif name == "brax":
            from training import brax_ppo

            policy, curve, summary = brax_ppo.train(config, num_logs=num_logs, on_log=on_log, log=log)
        else:
            policy, curve, summary = train_sb3(config, os.path.join(out, "sb3"), log=log)
        entry.update(summary, curve=curve, status="trained")
        write()
        plot(result, os.path.join(out, "comparison.png"))  # the curves, before the evaluation's compiles
        log(f"--- evaluating {name} on {episodes} seeded scenarios ---")
        entry["evaluation"] = scenario_evaluation(config, policy, episodes, eval_seed)
        entry["status"] = "finished"
        write()
        plot(result, os.path.join(out, "comparison.png"))
        row = entry["evaluation"]["metrics"]
        log(f"{name}: {summary['env_steps']} env steps in {summary['wall_s']:.1f} s; success "
            f"{100 * row['success']:.1f} %, effort {row['effort']:.4g}, return {row['return']:.4g}")
    if baselines:
        log(f"--- the task's baselines on the same {episodes} scenarios ---")
        result["baselines"] = baseline_evaluation(config, episodes, eval_seed)
        write()
    return result


def make_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m training.compare``: the PPOConfig flags and the comparison's."""
    from training.ppo.cli import add_config_args, bounded

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    add_config_args(parser)
    parser.add_argument("--trainers", nargs="+", default=["ours", "brax"], choices=TRAINERS)
    parser.add_argument("--eval-seed", type=int, default=0, help="evaluation scenarios' seed")
    parser.add_argument("--num-logs", type=bounded(int, 2), default=20, help="Brax: logged points over the run")
    parser.add_argument("--no-baselines", action="store_true", help="skip the baselines' rows")
    parser.set_defaults(out="runs/compare", eval_episodes=128)
    return parser


def main(argv=None):
    from training.ppo.cli import config_from_args

    parser = make_parser()
    args = parser.parse_args(argv)
    for flag, default in (("resume", False), ("video", False), ("max_wall_s", None), ("checkpoint_every", 0)):
        if getattr(args, flag) != default:
            parser.error(f"--{flag.replace('_', '-')} is a flag of training.ppo runs, not of a comparison")
    config = config_from_args(args, parser)
    try:
        check(config, args.trainers, args.num_logs)
        prepare_out(args.out, args.overwrite)
    except ValueError as e:
        parser.error(str(e))
    return compare(config, args.trainers, args.out, args.eval_episodes, args.eval_seed, overwrite=True,
                   num_logs=args.num_logs, baselines=not args.no_baselines)


if __name__ == "__main__":
    main()
