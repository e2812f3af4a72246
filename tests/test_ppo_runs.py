"""training.ppo's CLI killed and resumed, and diverging, in subprocesses with deadlines (issue 21).

The runs train the point-mass task of tests/test_ppo.py, registered in ``envs.TASKS`` for the
subprocess only, so every run compiles in seconds.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from training import ppo

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ('import sys, envs; envs.TASKS["PointMass"] = ("tests.test_ppo", "PointMass"); '
          'from training.ppo.cli import main; main(sys.argv[1:])')
FLAGS = ["--env", "PointMass", "--num-envs", "8", "--num-steps", "16", "--num-minibatches", "2", "--update-epochs", "1",
         "--hidden", "8", "--eval-episodes", "2", "--no-progress"]
DEADLINE_S = 300


def environment():
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start(args):
    return subprocess.Popen([sys.executable, "-c", SCRIPT, *map(str, args)], cwd=ROOT, env=environment(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def log_iterations(path) -> list[int]:
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [int(r["iteration"]) for r in csv.DictReader(f) if r.get("clip_frac")]  # complete rows only


def log_rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def wait_for_rows(proc, path, n: int):
    """Wait until ``path`` logs ``n`` iterations; fail (killing the run) past the deadline or on an early exit."""
    t0 = time.monotonic()
    while len(log_iterations(path)) < n:
        if proc.poll() is not None:
            raise AssertionError(f"run exited ({proc.returncode}) before {n} iterations:\n{proc.stdout.read()[-4000:]}")
        if time.monotonic() - t0 > DEADLINE_S:
            proc.kill()
            raise AssertionError(f"no {n} iterations within {DEADLINE_S} s:\n{proc.communicate()[0][-4000:]}")
        time.sleep(0.2)


def stop(proc, signum) -> str:
    proc.send_signal(signum)
    try:
        return proc.communicate(timeout=DEADLINE_S)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError(f"no exit within {DEADLINE_S} s of {signal.Signals(signum).name}") from None


def test_sigterm_and_sigint_checkpoint_and_resume_continues_the_log_exactly(tmp_path):
    """SIGTERM writes a checkpoint of the last logged iteration and exits 143; ``--resume`` (no other
    flag: the saved config is taken) continues from it with the log neither duplicated nor missing
    an iteration and the wall-clock accumulated; SIGINT then does the same with exit 130."""
    out = tmp_path / "run"
    log = out / "log.csv"
    proc = start(FLAGS + ["--total-steps", 10**9, "--out", out])  # far more iterations than the test waits for
    wait_for_rows(proc, log, 20)
    text = stop(proc, signal.SIGTERM)
    assert proc.returncode == 128 + signal.SIGTERM, text
    k = ppo.latest_step(out / "checkpoints")
    assert f"SIGTERM: checkpoint of iteration {k}" in text
    assert log_iterations(log) == list(range(1, k + 1)) and k >= 20
    with open(out / "summary.json") as f:
        summary = json.load(f)
    assert summary["status"] == "interrupted" and summary["iterations"] == k and summary["eval_return"] is None
    wall_k = ppo.read_meta(out / "checkpoints")[1]["wall_s"]
    assert wall_k >= float(log_rows(log)[-1]["wall_s"]) > 0

    proc = start(["--resume", "--out", out, "--no-progress"])
    wait_for_rows(proc, log, k + 20)
    text = stop(proc, signal.SIGINT)
    assert proc.returncode == 128 + signal.SIGINT, text
    assert f"resumed from {out / 'checkpoints'} at iteration {k}" in text
    k2 = ppo.latest_step(out / "checkpoints")
    assert f"SIGINT: checkpoint of iteration {k2}" in text
    assert log_iterations(log) == list(range(1, k2 + 1)) and k2 >= k + 20
    walls = [float(r["wall_s"]) for r in log_rows(log)]
    assert all(b >= a for a, b in zip(walls, walls[1:], strict=False)) and walls[k] > wall_k
    assert ppo.read_meta(out / "checkpoints")[1]["wall_s"] >= walls[-1]
    assert ppo.load_config(out) == ppo.load_config(out, k)  # the resumed run kept the config


def test_divergence_stops_with_an_error_and_keeps_the_last_finite_checkpoint(tmp_path):
    """``--learning-rate 1e6 --max-grad-norm 1e30``: the run stops at the first non-finite iteration
    with exit status 3, the summary says so (no evaluation return), and the checkpoint kept is the
    last finite state, whose policy acts finitely."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, *map(str, FLAGS + [
        "--total-steps", 8 * 16 * 20, "--learning-rate", "1e6", "--max-grad-norm", "1e30", "--out", out])],
        cwd=ROOT, env=environment(), capture_output=True, text=True, timeout=DEADLINE_S)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    with open(out / "summary.json") as f:
        summary = json.load(f)
    j = summary["diverged_at_iteration"]
    assert summary["status"] == "diverged" and summary["eval_return"] is None and j >= 1
    assert f"training diverged at iteration {j}" in proc.stderr and summary["nonfinite"]
    assert summary["checkpoint_iteration"] == j - 1 == ppo.latest_step(out / "checkpoints")
    assert log_iterations(out / "log.csv") == list(range(1, j + 1))
    policy = ppo.load_policy(out)
    actions = policy(jax.random.normal(jax.random.PRNGKey(0), (16, 2)))
    assert np.all(np.isfinite(np.asarray(actions)))
