"""The host loop: jitted chunks of iterations, the CSV log, checkpoints, resume, signals, divergence.

A run directory (``out``) belongs to one run: ``log.csv`` (one row per iteration), ``checkpoints/``
(orbax, ``training.ppo.checkpoint``) and, from the CLI, ``summary.json``, ``training.png``.

- Starting a run in a directory that already holds one is a :class:`RunError` unless
  ``overwrite=True``, which clears it first (only a directory that holds nothing but a run's files).
- ``resume=True`` needs a checkpoint; it compares the saved config with the given one and names
  every difference, restores the runner, cuts ``log.csv`` back to the checkpoint's iteration (a
  hard kill may have logged past it) and accumulates the saved wall-clock time.
- Checkpoints are written every ``checkpoint_every`` iterations and every ``checkpoint_minutes``
  minutes (default :data:`DEFAULT_CHECKPOINT_MINUTES`), at the end, and on SIGINT/SIGTERM: the
  signal is taken after the running jitted call, the checkpoint written, then
  :class:`TrainingInterrupted` raised.
- A non-finite loss metric or parameter stops the run with :class:`TrainingDiverged`, naming the
  iteration; the diverged state is not saved, the last finite one is (the chunk's start).
- A multi-host run (``training.distributed``) shares ``out``: only process 0 writes ``log.csv``;
  every process takes part in the orbax checkpoints, as orbax requires.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import signal
import threading
import time

import jax

from training import progress as progress_lib
from training import rundir
from training.ppo.checkpoint import latest_step, read_meta, restore_runner, save_checkpoint
from training.ppo.config import PPOConfig, config_env, differences
from training.ppo.rollout import RunnerState, init_runner, programs

CSV_FIELDS = ("iteration", "env_steps", "wall_s", "env_steps_per_s", "episodes", "episode_return",
              "episode_length", "step_reward", "value", "policy_loss", "value_loss", "entropy", "approx_kl",
              "clip_frac")
DEFAULT_CHECKPOINT_MINUTES = 10.0
# what a run directory may hold (so that overwrite never clears a directory that is not a run's)
RUN_FILES = ("log.csv", "checkpoints", "summary.json", "training.png", "eval.gif")


class RunError(ValueError):
    """A run directory or resume request that does not fit the run (the message says what to pass)."""


class TrainingInterrupted(Exception):
    """SIGINT or SIGTERM during training; a checkpoint of ``iteration`` was written first (when the
    run has a directory)."""

    def __init__(self, signum: int, iteration: int, history: list):
        self.signum, self.iteration, self.history = signum, iteration, history
        super().__init__(f"{signal.Signals(signum).name} at iteration {iteration}")


class TrainingDiverged(RuntimeError):
    """A non-finite loss or parameter at ``iteration``; ``checkpoint_iteration`` is the last finite
    state saved (None when the run has no directory)."""

    def __init__(self, iteration: int, what: str, checkpoint_iteration: int | None, history: list):
        self.iteration, self.what, self.history = iteration, what, history
        self.checkpoint_iteration = checkpoint_iteration
        kept = ("no checkpoint (no run directory)" if checkpoint_iteration is None
                else f"the last finite checkpoint is iteration {checkpoint_iteration}")
        super().__init__(f"training diverged at iteration {iteration}: {what} not finite; {kept}")


def prepare_run_dir(out, resume: bool, overwrite: bool) -> str:
    """Check (and with ``overwrite`` clear) ``out`` for a new or resumed run; returns its checkpoint dir."""
    out = os.fspath(out)
    ckpt_dir = os.path.join(out, "checkpoints")
    if resume and overwrite:
        raise RunError("resume and overwrite exclude each other: --resume continues the run in --out, "
                       "--overwrite deletes it")
    if os.path.exists(out) and not os.path.isdir(out):
        raise RunError(f"--out {out} is a file, not a run directory")
    if resume:
        if latest_step(ckpt_dir) is None:
            raise RunError(f"--resume: no checkpoint in {ckpt_dir}; start the run without --resume")
        return ckpt_dir
    rundir.claim(out, RUN_FILES, overwrite, hint="pass --resume to continue it or --overwrite to delete it and start "
                 "again", error=RunError)
    return ckpt_dir


def check_resume(ckpt_dir, config: PPOConfig, env) -> dict:
    """The saved run record (sizes, ``wall_s``) when the checkpoint's config equals ``config``; a
    RunError naming every difference otherwise."""
    step, meta, saved = read_meta(ckpt_dir)
    diffs = differences(saved, config)
    for name in ("observation_size", "action_size"):
        if meta[name] != int(getattr(env, name)):
            diffs.append(f"env {name}: saved {meta[name]}, given {int(getattr(env, name))}")
    if diffs:
        raise RunError(f"--resume: the checkpoint of iteration {step} in {ckpt_dir} was saved with another "
                       f"configuration: " + "; ".join(diffs))
    return dict(meta, step=step)


def truncate_log(path, iteration: int) -> int:
    """Keep the header and the complete rows up to ``iteration`` of a log.csv (rows a hard kill wrote
    past the checkpoint go, and a line it cut short); returns the rows kept."""
    def row_iteration(row):
        if any(row.get(k) in (None, "") for k in CSV_FIELDS):  # a line cut short by the kill
            return None
        try:
            return int(float(row["iteration"]))
        except ValueError:
            return None

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    kept = [r for r in rows if row_iteration(r) is not None and row_iteration(r) <= iteration]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(kept)
    return len(kept)


@contextlib.contextmanager
def caught_signals(enabled: bool = True):
    """Record SIGINT/SIGTERM in ``box["signum"]`` instead of dying (main thread only); a second
    signal acts at once (KeyboardInterrupt, or exit status 128 + signum)."""
    box = {"signum": None}
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield box
        return

    def handler(signum, frame):
        if box["signum"] is not None:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        box["signum"] = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield box
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def nonfinite(row: dict) -> list[str]:
    """Names of a metrics row's non-finite values (``parameters`` for ``params_finite == 0``)."""
    bad = [k for k, v in row.items() if k != "params_finite" and not math.isfinite(v)]
    return bad + (["parameters"] if row.get("params_finite", 1.0) != 1.0 else [])


def train(config: PPOConfig, env=None, out=None, resume: bool = False, overwrite: bool = False,
          checkpoint_every: int = 0, checkpoint_minutes: float = DEFAULT_CHECKPOINT_MINUTES, progress: bool = True,
          runner: RunnerState | None = None, chunk_fn=None, place=None, log=print, max_wall_s: float | None = None,
          catch_signals: bool = True):
    """Run PPO for ``config.num_iterations`` iterations; returns (runner, history of metric dicts).

    ``out``: the run directory (see the module docstring for ``resume`` and ``overwrite``).
    ``checkpoint_every`` (iterations, 0: none by count) and ``checkpoint_minutes`` (0: none by time)
    set the periodic checkpoints. ``chunk_fn(n)`` / ``place(runner)`` let ``training.distributed``
    substitute a sharded chunk and placement; by default the jitted single-device programs of
    ``training.ppo.rollout.programs(config, env)``: compiled once per process (a second call with the
    same config and env compiles nothing), ``init``'s compile beside the first chunk's tracing
    (``Programs.start``). ``max_wall_s`` stops after the first jitted call that ends past that many
    seconds of this call (a wall-clock budget; the learning-rate schedule still follows
    ``config.total_steps``). ``catch_signals``: SIGINT/SIGTERM checkpoint and raise
    :class:`TrainingInterrupted`. A diverged run raises :class:`TrainingDiverged`. The rows'
    ``wall_s`` (and the checkpoints') count from before the programs' compile (plus a resumed run's
    saved wall-clock), so the first row's includes the compile, wherever it happens.
    """
    if int(checkpoint_every) < 0 or not float(checkpoint_minutes) >= 0:
        raise ValueError(f"checkpoint_every and checkpoint_minutes must be >= 0, got {checkpoint_every}, "
                         f"{checkpoint_minutes}")
    if max_wall_s is not None and not float(max_wall_s) >= 0:
        raise ValueError(f"max_wall_s must be None or >= 0, got {max_wall_s}")
    if resume and out is None:
        raise ValueError("resume needs out, the run directory to continue")
    env = config_env(config) if env is None else env
    ckpt_dir = None if out is None else prepare_run_dir(out, resume, overwrite)
    record = check_resume(ckpt_dir, config, env) if resume and ckpt_dir is not None else None
    left = config.num_iterations - (int(record["step"]) if record is not None else 0)  # step: iteration saved
    t0 = time.perf_counter()  # the run's wall-clock starts before its programs compile (Programs.start)
    if runner is None and chunk_fn is None:  # the programs of (config, env), compiled once per process
        progs = programs(config, env)
        runner = progs.start(min(config.iterations_per_call, left)) if left > 0 else progs.init()
        chunk_fn = progs.chunk
    elif runner is None:
        runner = init_runner(config, env)
    wall_offset = 0.0
    if record is not None:
        runner = restore_runner(ckpt_dir, runner)
        wall_offset = record["wall_s"]
        log(f"resumed from {ckpt_dir} at iteration {int(runner.iteration)}")
    place = place or (lambda r: r)
    runner = place(runner)
    if chunk_fn is None:
        chunk_fn = programs(config, env).chunk

    start = int(runner.iteration)
    saved_at = start if record is not None else None  # iteration of the newest checkpoint on disk
    todo = config.num_iterations - start
    history, writer, csv_file = [], None, None
    if out is not None and jax.process_index() == 0:  # a multi-host run shares ``out``: one writer
        path = os.path.join(os.fspath(out), "log.csv")
        append = record is not None and os.path.exists(path)
        if append:
            truncate_log(path, start)
        csv_file = open(path, "a" if append else "w", newline="")
        writer = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if not append:
            writer.writeheader()
    bar = progress_lib.bar(todo * config.batch_size, progress)
    last_save = time.perf_counter()
    t_first = None
    done = 0

    def save(r, iteration):
        nonlocal saved_at, last_save
        if ckpt_dir is not None and saved_at != iteration:
            save_checkpoint(ckpt_dir, r, config, env, wall_offset + time.perf_counter() - t0)
            saved_at, last_save = iteration, time.perf_counter()

    def emit(rows):
        history.extend(rows)
        if writer is not None:
            writer.writerows(rows)
            csv_file.flush()

    try:
        with caught_signals(catch_signals) as caught:
            while done < todo:
                n = min(config.iterations_per_call, todo - done)
                t_call = time.perf_counter()
                new, metrics = chunk_fn(n)(runner)
                metrics = jax.device_get(metrics)  # the only host transfer: once per chunk
                now = time.perf_counter()
                if t_first is None:
                    t_first = now - t0  # includes compilation (in Programs.start or in this call)
                rows = []
                for i in range(n):
                    row = {k: float(v[i]) for k, v in metrics.items()}
                    row.update(iteration=start + done + i + 1, env_steps=(start + done + i + 1) * config.batch_size,
                               wall_s=wall_offset + now - t0)
                    row["env_steps_per_s"] = n * config.batch_size / max(now - t_call, 1e-9)
                    rows.append(row)
                bad = next(((i, nonfinite(r)) for i, r in enumerate(rows) if nonfinite(r)), None)
                if bad is not None:
                    emit(rows[:bad[0] + 1])
                    save(runner, start + done)  # the chunk's start: the last finite state
                    raise TrainingDiverged(start + done + bad[0] + 1, ", ".join(bad[1]), saved_at, history)
                runner = new
                emit(rows)
                done += n
                last = history[-1]
                bar.update(n * config.batch_size)
                bar.set_postfix_str(f"return {last['episode_return']:.3g} sps {last['env_steps_per_s']:.3g}")
                if caught["signum"] is not None:
                    save(runner, start + done)
                    log(f"{signal.Signals(caught['signum']).name}: " + (
                        f"checkpoint of iteration {start + done} in {ckpt_dir}" if ckpt_dir is not None
                        else f"stopping at iteration {start + done} (no run directory: nothing saved)"))
                    raise TrainingInterrupted(caught["signum"], start + done, history)
                if (checkpoint_every and (start + done) % checkpoint_every == 0) or (
                        checkpoint_minutes and now - last_save >= 60.0 * checkpoint_minutes):
                    save(runner, start + done)
                if max_wall_s is not None and now - t0 > max_wall_s and done < todo:
                    log(f"stopping at iteration {start + done} of {config.num_iterations}: wall-clock budget "
                        f"{max_wall_s:g} s spent")
                    todo = done
            if caught["signum"] is not None:  # a signal while nothing was left to run
                save(runner, start + done)
                raise TrainingInterrupted(caught["signum"], start + done, history)
            save(runner, start + done)
    finally:
        bar.close()
        if csv_file is not None:
            csv_file.close()
    wall = time.perf_counter() - t0
    if todo > 0:
        steady = (wall - t_first) if todo > config.iterations_per_call else wall
        steady_steps = (todo - min(config.iterations_per_call, todo)) * config.batch_size
        log(f"{todo * config.batch_size} env steps in {wall:.1f} s wall-clock (first call incl. compile "
            f"{t_first:.1f} s); {todo * config.batch_size / wall:.3g} env-steps/s overall"
            + (f", {steady_steps / steady:.3g} env-steps/s after compile" if steady_steps else ""))
    return runner, history


def steady_rate(history, iterations_per_call: int):
    """Env-steps/s after the first jitted call (which includes the compilation); None if only one call."""
    if len(history) <= iterations_per_call:
        return None
    first, last = history[iterations_per_call - 1], history[-1]
    return (last["env_steps"] - first["env_steps"]) / max(last["wall_s"] - first["wall_s"], 1e-9)

