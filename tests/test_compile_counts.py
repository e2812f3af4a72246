"""How many XLA programs a training start compiles (issue 22's time to the first PPO iteration): counts,
not times, so that a change which adds eager dispatches or a second copy of a program shows.

Each count is taken in a fresh interpreter (a subprocess) with an empty persistent compilation
cache, from JAX's own compile events (``jax.monitoring``, ``benchmarks.compile_ppo.Events``):

- building a task (``envs.make_functional``, first in its process): its eager set-up, one small
  XLA program per distinct operation (the preset model; AUVArm's torque limits from the mass
  matrix and the static load) and one jitted program of the nominal parameters for their check
  (``envs.tasks_common.check_default_params``; before it, SpaceArm's 108 eager programs);
- ``training.ppo.train`` for one jitted call: ``init`` and the chunk, nothing else;
- ``benchmarks.ppo_tasks`` up to its first evaluation: the same two, one evaluator program for
  both scenario distributions (``training.evaluate.PolicyEvaluator``) and a reset program per
  distribution for its scenarios.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHEAP = {"substeps": 1, "integrator": "euler", "max_episode_steps": 4}  # small programs; construction unchanged

# the pinned counts (update them with the change that moves them, and say why in its commit)
ENV_COMPILES = {"SpaceArmResidual": 29, "AUVArmResidual": 233}

COUNT = r"""
import json, sys
import jax
from benchmarks.compile_ppo import Events
events = Events()
import envs
from training import ppo
task, kwargs = sys.argv[1], sys.argv[2]
env = envs.make_functional(task, **json.loads(kwargs))
out = {"env": sum(v["compiles"] for v in events.summary().values())}
if "--train" in sys.argv:
    config = ppo.PPOConfig(env=task, env_kwargs=kwargs, num_envs=2, num_steps=4, num_minibatches=1, update_epochs=1,
                           hidden=(8,), total_steps=8)
    mark = len(events.rows)
    ppo.train(config, progress=False, log=lambda *a: None)
    out["train"] = {k: v["compiles"] for k, v in events.summary(mark).items()}
print("RESULT " + json.dumps(out))
"""


def child(args) -> dict:
    """The RESULT line of a subprocess (its stderr in the failure message)."""
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=child_env(), capture_output=True, text=True,
                          timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-4000:]
    return json.loads(lines[-1][len("RESULT "):])


def child_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}  # no shared cache
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_compiles_of_building_an_env_and_of_the_first_ppo_iteration():
    space = child(["-c", COUNT, "SpaceArmResidual", json.dumps(CHEAP), "--train"])
    assert space["env"] == ENV_COMPILES["SpaceArmResidual"]
    assert space["train"] == {"init": 1, "chunk": 1}  # the env is built: no eager program before or after
    assert child(["-c", COUNT, "AUVArmResidual", json.dumps(CHEAP)])["env"] == ENV_COMPILES["AUVArmResidual"]


def test_compiles_of_a_ppo_tasks_run_up_to_its_first_evaluation(tmp_path):
    cmd = [sys.executable, "-m", "benchmarks.ppo_tasks", "--quick", "--tasks", "SpaceArmResidual", "--no-baselines",
           "--env-kwargs", json.dumps(CHEAP), "--budget-s", "0", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    run = json.loads((tmp_path / "ppo_tasks.json").read_text())["runs"][0]
    programs = {k: v["compiles"] for k, v in run["programs"].items()}
    assert run["env_compiles"] == ENV_COMPILES["SpaceArmResidual"]
    # besides the env's set-up: the scenarios' keys (PRNGKey, split) and one copy of a constant (JAX's
    # eager ``stage``), then the four programs
    assert programs == {"other": run["env_compiles"] + 3, "init": 1, "chunk": 1, "evaluator": 1, "scenarios": 2}
    assert run["first_call_s"] >= run["env_s"] + run["start_s"] and run["eval_wait_s"] <= run["eval_s"]
