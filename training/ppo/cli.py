"""``python -m training.ppo``: train, plot, evaluate, optionally render, write ``summary.json``.

Every :class:`PPOConfig` field is a flag (underscores -> dashes); all flags are checked before
anything is built: booleans are ``true``/``false`` (also ``1/0``, ``yes/no``), numbers in their
ranges, ``--env-kwargs`` a JSON object. Exit status: 0 finished, 2 a bad flag or run directory,
:data:`EXIT_DIVERGED` a diverged run, 128 + signal number after SIGINT/SIGTERM (checkpoint written).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from training.ppo import loop
from training.ppo.checkpoint import CheckpointError, checkpoint_dir, latest_step, load_config, to_host
from training.ppo.config import PPOConfig, config_env
from training.ppo.networks import make_policy
from training.ppo.rollout import make_evaluator

EXIT_DIVERGED = 3
DEFAULT_COMPILATION_CACHE = os.path.join("~", ".cache", "jaxvm", "jax")
TRUE, FALSE = ("true", "1", "yes"), ("false", "0", "no")


def parse_bool(text: str) -> bool:
    """``true/1/yes`` -> True, ``false/0/no`` -> False (any case); anything else is an error."""
    t = str(text).strip().lower()
    if t in TRUE or t in FALSE:
        return t in TRUE
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def bounded(kind, low, inclusive: bool = True):
    """argparse type: ``kind(text)`` that is >= ``low`` (``> low`` when not ``inclusive``)."""

    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        if not (v >= low if inclusive else v > low) or (kind is float and not np.isfinite(v)):
            raise argparse.ArgumentTypeError(f"must be {'>=' if inclusive else '>'} {low}, got {text!r}")
        return v

    parse.__name__ = kind.__name__
    return parse


def add_config_args(parser: argparse.ArgumentParser):
    """One ``--flag`` per PPOConfig field, then the run's own flags (``--out``, ``--resume``, ...)."""
    for f in dataclasses.fields(PPOConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, type=parse_bool, default=f.default, metavar="BOOL")
        elif isinstance(f.default, tuple):  # hidden
            parser.add_argument(flag, type=type(f.default[0]), nargs="+", default=list(f.default))
        else:
            parser.add_argument(flag, type=type(f.default), default=f.default)
    parser.add_argument("--out", default="runs/ppo", help="run directory: log.csv, training.png, checkpoints/, "
                        "summary.json (one run: reuse needs --resume or --overwrite)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out "
                        "(flags not given take the saved values; those given must match them)")
    parser.add_argument("--overwrite", action="store_true", help="delete the run in --out and start a new one")
    parser.add_argument("--checkpoint-every", type=bounded(int, 0), default=0,
                        help="iterations between checkpoints (0: by time only)")
    parser.add_argument("--checkpoint-minutes", type=bounded(float, 0.0), default=loop.DEFAULT_CHECKPOINT_MINUTES,
                        help="minutes between checkpoints (0: by iterations only)")
    parser.add_argument("--eval-episodes", type=bounded(int, 1), default=32)
    parser.add_argument("--video", action="store_true", help="render an evaluation episode (envs.render)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--max-wall-s", type=bounded(float, 0.0), default=None,
                        help="stop training after this many seconds (checkpoint and evaluation still run)")
    parser.add_argument("--compilation-cache", default=DEFAULT_COMPILATION_CACHE, metavar="DIR",
                        help="JAX's persistent compilation cache: a second run of the same sizes loads its programs "
                        "instead of compiling them ('none': off; JAX_COMPILATION_CACHE_DIR, when set, wins)")
    return parser


def enable_compilation_cache(path) -> str | None:
    """Turn on JAX's persistent compilation cache in ``path`` for every program, however small (the
    env's eager set-up compiles many; ``None`` or ``"none"``: leave it off). A cache already set up
    (``JAX_COMPILATION_CACHE_DIR``, ``jax.config``) is kept as it is. Returns the cache in use."""
    current = jax.config.jax_compilation_cache_dir
    if current or path is None or str(path).lower() == "none":
        return current or None
    path = os.path.abspath(os.path.expanduser(os.fspath(path)))
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path


def given_flags(argv) -> frozenset:
    """The destinations of the flags written in ``argv`` (the parser takes no abbreviations)."""
    given = set()
    for token in sys.argv[1:] if argv is None else argv:
        if token == "--":
            break
        if token.startswith("--"):
            given.add(token[2:].split("=", 1)[0].replace("-", "_"))
    return frozenset(given)


def resume_defaults(args, parser: argparse.ArgumentParser):
    """With ``--resume``, every PPOConfig flag not written on the command line takes the value saved
    in the checkpoint (the flags written are compared with it by :func:`training.ppo.loop.train`)."""
    if not args.resume or latest_step(checkpoint_dir(args.out)) is None:
        return args
    try:
        saved = load_config(args.out)
    except CheckpointError as e:
        parser.error(str(e))
    given = getattr(args, "given_flags", frozenset())
    for name, value in saved.to_json().items():
        if name not in given:
            setattr(args, name, value)
    return args


def config_from_args(args, parser: argparse.ArgumentParser | None = None) -> PPOConfig:
    """The PPOConfig of parsed flags; a bad value is ``parser.error`` naming the flag (else ValueError)."""
    try:
        return PPOConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(PPOConfig)})
    except ValueError as e:
        message = str(e)
        for name in sorted((f.name for f in dataclasses.fields(PPOConfig)), key=len, reverse=True):
            message = message.replace(f"PPOConfig.{name}", "--" + name.replace("_", "-"))
        if parser is None:
            raise ValueError(message) from None
        parser.error(message)


def plot_history(history, path, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["env_steps"] for h in history]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
    ax[0].plot(steps, [h["episode_return"] for h in history])
    ax[0].set_ylabel("episode return")
    ax[1].plot(steps, [h["value_loss"] for h in history])
    ax[1].set_ylabel("value loss")
    ax[1].set_yscale("log")
    ax[2].plot(steps, [h["entropy"] for h in history])
    ax[2].set_ylabel("policy entropy")
    for a in ax:
        a.set_xlabel("env steps")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def record_video(env, policy, path, seed: int = 0):
    """Render one evaluation episode of ``policy`` in the functional env ``env`` (any task or wrapper
    with the rendering hooks) to ``path`` (.gif/.mp4) with ``envs.render`` (MuJoCo's headless
    renderer); returns (return, frames), or None (with the reason printed) when rendering fails."""
    from envs.gym_env import JaxvmEnv
    from envs.render import record_episode

    try:
        gym_env = JaxvmEnv(env, render_mode="rgb_array")
    except Exception as e:  # noqa: BLE001 - rendering is optional
        print(f"no video: {e}")
        return None
    try:
        return record_episode(gym_env, lambda obs: np.asarray(policy(jnp.asarray(obs))), path, seed=seed)
    except Exception as e:  # noqa: BLE001 - never lose a finished run to a rendering failure
        print(f"no video: {type(e).__name__}: {e}")
        return None
    finally:
        gym_env.close()


def write_summary(out, summary: dict):
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)


def base_summary(config: PPOConfig, status: str, iterations: int, history) -> dict:
    return dict(status=status, config=config.to_json(), iterations=iterations,
                env_steps=iterations * config.batch_size,
                final_train_return=history[-1]["episode_return"] if history else None,
                wall_s=history[-1]["wall_s"] if history else None,
                device=str(jax.devices()[0].device_kind), devices=jax.device_count())


def finish(config, env, runner, history, args):
    """Plot, evaluate the deterministic policy, optionally render, write summary.json."""
    out = args.out
    if history:
        plot_history(history, os.path.join(out, "training.png"), f"PPO on {config.env}")
    policy = make_policy(config, env.action_size, runner.params, runner.obs_stats)
    eval_return = float(make_evaluator(config, env, args.eval_episodes)(runner.params, runner.obs_stats,
                                                                        jax.random.PRNGKey(config.seed + 1)))
    summary = base_summary(config, "finished", int(runner.iteration), history)
    summary.update(eval_return=eval_return, env_steps_per_s=loop.steady_rate(history, config.iterations_per_call))
    if args.video:
        path = os.path.join(out, "eval.gif")
        video = record_video(env, policy, path, config.seed)
        summary["video"] = None if video is None else dict(path=path, episode_return=video[0], frames=video[1])
    write_summary(out, summary)
    print(f"evaluation return (deterministic, {args.eval_episodes} episodes): {eval_return:.4g}")
    print(f"wrote {out}/log.csv, training.png, summary.json, checkpoints/")
    return summary


def run(args, parser: argparse.ArgumentParser, train_fn=loop.train):
    """Train from parsed flags with ``train_fn(config, env, **kwargs)`` (``training.ppo.train``, or the
    data-parallel one), then :func:`finish` on process 0. A diverged run writes ``summary.json``
    (status ``diverged``) and exits with :data:`EXIT_DIVERGED`; SIGINT/SIGTERM exit with 128 + signum."""
    t_start = time.perf_counter()
    enable_compilation_cache(getattr(args, "compilation_cache", None))  # before the first compile
    config = config_from_args(resume_defaults(args, parser), parser)
    try:
        env = config_env(config)
    except (TypeError, ValueError) as e:
        parser.error(f"--env {config.env} --env-kwargs {config.env_kwargs}: {e}")
    lead = jax.process_index() == 0
    print(f"PPO on {config.env}: {config.num_iterations} iterations x {config.batch_size} env steps "
          f"({config.num_envs} envs x {config.num_steps} steps) on {jax.devices()[0].device_kind}")
    try:
        runner, history = train_fn(config, env, out=args.out, resume=args.resume, overwrite=args.overwrite,
                                   checkpoint_every=args.checkpoint_every,
                                   checkpoint_minutes=args.checkpoint_minutes,
                                   progress=not args.no_progress and lead, max_wall_s=args.max_wall_s)
    except (loop.RunError, CheckpointError) as e:
        parser.error(str(e))
    except loop.TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        if lead:
            summary = base_summary(config, "diverged", e.iteration - 1, e.history)
            summary.update(diverged_at_iteration=e.iteration, nonfinite=e.what,
                           checkpoint_iteration=e.checkpoint_iteration, eval_return=None, message=str(e))
            write_summary(args.out, summary)
        sys.exit(EXIT_DIVERGED)
    except loop.TrainingInterrupted as e:
        print(f"{e}: checkpoint written; continue with --resume --out {args.out}", file=sys.stderr)
        if lead:
            write_summary(args.out, dict(base_summary(config, "interrupted", e.iteration, e.history),
                                         eval_return=None, message=str(e)))
        sys.exit(128 + e.signum)
    runner = to_host(runner)
    summary = finish(config, env, runner, history, args) if lead else None
    print(f"total wall-clock (setup, compile, training, evaluation): {time.perf_counter() - t_start:.1f} s")
    return summary


def make_parser(description: str | None = None) -> argparse.ArgumentParser:
    import training.ppo

    doc = training.ppo.__doc__
    return add_config_args(argparse.ArgumentParser(description=description or doc.split("\n\n")[0], epilog=doc,
                                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                                   allow_abbrev=False))


def parse_args(parser: argparse.ArgumentParser, argv=None):
    """``parser.parse_args(argv)`` with ``given_flags`` (what :func:`resume_defaults` keeps)."""
    args = parser.parse_args(argv)
    args.given_flags = given_flags(argv)
    return args


def main(argv=None):
    parser = make_parser()
    return run(parse_args(parser, argv), parser)
