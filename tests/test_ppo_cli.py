"""training.ppo's CLI and run directory (issue 21.2, 21.3, 21.9): every bad flag is rejected up front
with a message naming it, a run directory belongs to one run, a resumed run continues its log
exactly, and a damaged checkpoint is an error naming the file. In-process: nothing here compiles
more than tests/test_ppo.py's cached point-mass chunk."""

from __future__ import annotations

import csv
import dataclasses
import os

import jax
import pytest

import envs
from tests.test_ppo import CONFIG, ENV, chunk, initial
from training import ppo
from training.ppo import cli


@pytest.fixture
def point_mass(monkeypatch):
    """PointMass as a registered task, for ``--env PointMass``."""
    monkeypatch.setitem(envs.TASKS, "PointMass", ("tests.test_ppo", "PointMass"))


def config_flags(config: ppo.PPOConfig) -> list[str]:
    """The command line of ``config``."""
    argv = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        argv.append("--" + f.name.replace("_", "-"))
        argv += [str(v) for v in value] if isinstance(value, tuple) else [str(value)]
    return argv


def cli_error(argv, capsys) -> str:
    """The CLI's error message for ``argv`` (argparse's exit status 2)."""
    with pytest.raises(SystemExit) as e:
        cli.main([str(a) for a in argv])
    assert e.value.code == 2
    return capsys.readouterr().err


def train_quietly(out, **kwargs):
    return ppo.train(CONFIG, ENV, out=out, progress=False, runner=initial(), chunk_fn=chunk, log=lambda *_: None,
                     **kwargs)


BAD_FLAGS = [
    (["--normalize-obs", "ture"], "argument --normalize-obs: expected true or false, got 'ture'"),
    (["--anneal-lr", "False!"], "argument --anneal-lr: expected true or false, got 'False!'"),
    (["--gamma", "1.5"], "--gamma must be in (0, 1], got 1.5"),
    (["--gae-lambda", "-0.1"], "--gae-lambda must be in [0, 1], got -0.1"),
    (["--learning-rate", "nan"], "--learning-rate must be in (0, inf), got nan"),
    (["--clip-eps", "0"], "--clip-eps must be in (0, inf), got 0.0"),
    (["--hidden", "0"], "--hidden must be one or more layer widths >= 1, got [0]"),
    (["--hidden", "64", "-3"], "--hidden must be one or more layer widths >= 1, got [64, -3]"),
    (["--num-envs", "0"], "--num-envs must be >= 1, got 0"),
    (["--num-minibatches", "3"], "--num-minibatches must divide --num-steps, got 3 and 64"),
    (["--eval-episodes", "0"], "argument --eval-episodes: must be >= 1, got '0'"),
    (["--checkpoint-every", "-1"], "argument --checkpoint-every: must be >= 0, got '-1'"),
    (["--checkpoint-minutes", "inf"], "argument --checkpoint-minutes: must be >= 0.0, got 'inf'"),
    (["--max-wall-s", "-5"], "argument --max-wall-s: must be >= 0.0, got '-5'"),
    (["--env-kwargs", "{bad"], "--env-kwargs must be a JSON object of the task's keyword arguments"),
    (["--env-kwargs", "[1, 2]"], "(a JSON list)"),
    (["--env", "Submarine"], "--env Submarine --env-kwargs {}: unknown task 'Submarine'"),
    (["--env", "PointMass", "--env-kwargs", '{"gain": 2}'], "--env PointMass --env-kwargs {\"gain\": 2}: "),
    (["--resume", "--overwrite"], "resume and overwrite exclude each other"),
]


@pytest.mark.parametrize("argv,message", BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flags_are_rejected_up_front(argv, message, tmp_path, capsys, point_mass):
    out = tmp_path / "run"
    err = cli_error(argv + ["--out", out], capsys)
    assert message in err, err
    assert not out.exists()  # nothing was started


def test_config_values_are_checked_with_their_field_named():
    with pytest.raises(ValueError, match="PPOConfig.normalize_obs must be True or False, got 'False'"):
        ppo.PPOConfig(normalize_obs="False")
    with pytest.raises(ValueError, match=r"PPOConfig.gamma must be in \(0, 1\], got 1.5"):
        ppo.PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match="PPOConfig.total_steps must be an integer, got 1.5"):
        ppo.PPOConfig(total_steps=1.5)
    with pytest.raises(ValueError, match="PPOConfig.env_kwargs must be a JSON object"):
        ppo.PPOConfig(env_kwargs="{'single': 'quotes'}")
    with pytest.raises(ValueError, match="num_episodes must be >= 1, got 0"):
        ppo.make_evaluator(CONFIG, ENV, 0)
    assert ppo.PPOConfig(env_kwargs={"b": 1, "a": 2}).env_kwargs == '{"a": 2, "b": 1}'


def test_a_run_directory_belongs_to_one_run(tmp_path, capsys, point_mass):
    """Reusing ``--out`` without ``--resume`` is an error; ``--overwrite`` clears the old run (its
    checkpoints too) but never a directory holding other files; ``--resume`` needs a checkpoint."""
    out = tmp_path / "run"
    err = cli_error(config_flags(CONFIG) + ["--resume", "--out", out], capsys)
    assert f"--resume: no checkpoint in {out / 'checkpoints'}; start the run without --resume" in err
    train_quietly(out, checkpoint_every=10)  # 20 iterations, checkpoints 10 and 20
    (out / "summary.json").write_text("{}")
    err = cli_error(config_flags(CONFIG) + ["--out", out], capsys)
    assert f"--out {out} already holds a run (checkpoints, log.csv, summary.json); pass --resume" in err
    with pytest.raises(ppo.RunError, match="already holds a run"):
        train_quietly(out)
    train_quietly(out, overwrite=True, max_wall_s=0.0)  # stops after 10 iterations
    assert sorted(os.listdir(out)) == ["checkpoints", "log.csv"]
    assert ppo.latest_step(out / "checkpoints") == 10 and len(log_rows(out)) == 10
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ppo.RunError, match=r"holds files that are not a run's \(notes.txt\)"):
        train_quietly(out, overwrite=True)
    assert (out / "notes.txt").exists() and ppo.latest_step(out / "checkpoints") == 10


def log_rows(out) -> list[dict]:
    with open(out / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_resume_cuts_rows_past_the_checkpoint_and_accumulates_wall_clock(tmp_path):
    """A hard kill can log iterations past the last checkpoint; the resumed run drops them, so the
    log holds every iteration once, and its wall-clock continues from the checkpoint's."""
    train_quietly(tmp_path, max_wall_s=0.0)  # checkpoint at 10
    rows = log_rows(tmp_path)
    with open(tmp_path / "log.csv", "a", newline="") as f:  # what a SIGKILL after iteration 13 leaves
        writer = csv.DictWriter(f, fieldnames=ppo.CSV_FIELDS)
        for i in (11, 12, 13):
            writer.writerow(dict(rows[-1], iteration=i))
        f.write("1")  # the start of iteration 14's row: "14,..." cut after one character
    wall10 = ppo.read_meta(tmp_path / "checkpoints")[1]["wall_s"]
    runner, history = train_quietly(tmp_path, resume=True)
    assert int(runner.iteration) == 20 and [h["iteration"] for h in history] == list(range(11, 21))
    rows = log_rows(tmp_path)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 21))
    assert wall10 >= float(rows[9]["wall_s"]) and all(float(r["wall_s"]) > wall10 for r in rows[10:])
    assert ppo.read_meta(tmp_path / "checkpoints")[1]["wall_s"] >= float(rows[-1]["wall_s"])


def test_resume_names_every_config_difference(tmp_path, capsys, point_mass):
    """``--num-envs`` (and any other flag) different from the checkpoint's is an error naming each
    difference, before anything is built; flags not given take the saved values."""
    ppo.save_checkpoint(tmp_path / "checkpoints", initial(), CONFIG, ENV)
    err = cli_error(["--resume", "--out", tmp_path, "--num-envs", 16, "--gamma", 0.9], capsys)
    assert ("the checkpoint of iteration 0 in " + str(tmp_path / "checkpoints") + " was saved with another "
            "configuration: num_envs: saved 32, given 16; gamma: saved 0.97, given 0.9") in err
    other = dataclasses.replace(CONFIG, num_envs=16)
    with pytest.raises(ppo.RunError, match="num_envs: saved 32, given 16"):
        ppo.train(other, ENV, out=tmp_path, resume=True, progress=False)
    args = cli.parse_args(cli.make_parser(), ["--resume", "--out", str(tmp_path), "--seed", "0"])
    assert ppo.config_from_args(cli.resume_defaults(args, None)) == CONFIG


def corrupt(path):
    with open(path, "wb") as f:
        f.write(b"\xff\xfe not a checkpoint")


def test_a_corrupt_checkpoint_is_an_error_naming_the_file(tmp_path, capsys, point_mass):
    ckpt = tmp_path / "checkpoints"
    ppo.save_checkpoint(ckpt, initial(), CONFIG, ENV)
    corrupt(ckpt / "0" / "state" / "_METADATA")
    with pytest.raises(ppo.CheckpointError, match=f"checkpoint {ckpt / '0' / 'state'} cannot be read"):
        ppo.restore_runner(ckpt, initial())
    corrupt(ckpt / "0" / "policy" / "_METADATA")
    with pytest.raises(ppo.CheckpointError, match=f"checkpoint {ckpt / '0' / 'policy'} cannot be read"):
        ppo.load_policy(tmp_path)
    corrupt(ckpt / "0" / "config" / "metadata")
    with pytest.raises(ppo.CheckpointError, match=f"checkpoint {ckpt / '0' / 'config'} cannot be read"):
        ppo.load_config(tmp_path)
    err = cli_error(["--resume", "--out", tmp_path], capsys)
    assert f"checkpoint {ckpt / '0' / 'config'} cannot be read" in err
    with pytest.raises(ppo.CheckpointError, match="no checkpoint of step 7"):
        ppo.load_policy(tmp_path, step=7)


def test_a_checkpoint_of_the_old_residual_config_is_an_error_saying_what_replaced_it(tmp_path):
    import orbax.checkpoint as ocp

    meta = dict(CONFIG.to_json(), residual="rate", residual_scale=[0.5], residual_fade=1.0, observation_size=2,
                action_size=1)
    runner = jax.device_get(initial())
    with ocp.CheckpointManager(str(tmp_path)) as mgr:
        mgr.save(0, args=ocp.args.Composite(state=ocp.args.StandardSave(runner),
                                            config=ocp.args.JsonSave(meta)), force=True)
        mgr.wait_until_finished()
    with pytest.raises(ppo.CheckpointError, match="fields this version does not know.*ShipArmResidual"):
        ppo.load_config(tmp_path)


SB3_BAD_FLAGS = [
    (["--algo-kwargs", "{x"], "--algo-kwargs must be a JSON object, got '{x'"),
    (["--algo-kwargs", "[1]"], "--algo-kwargs must be a JSON object, got '[1]'"),
    (["--gamma", "1.5"], "--gamma must be in (0, 1], got 1.5"),
    (["--num-envs", "0"], "argument --num-envs: must be >= 1, got '0'"),
]


@pytest.mark.parametrize("argv,message", SB3_BAD_FLAGS, ids=[" ".join(a) for a, _ in SB3_BAD_FLAGS])
def test_sb3_bad_flags_are_rejected_up_front(argv, message, tmp_path, capsys):
    from training import sb3

    with pytest.raises(SystemExit) as e:
        sb3.main(argv + ["--out", str(tmp_path / "run")])
    assert e.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_trainer_imports_no_task():
    """No module of training/ppo imports a task, the residual wrapper or the task controllers."""
    import ast
    from pathlib import Path

    forbidden = ("jaxvm.control", "envs.baselines", "envs.residual", "training.residual", "envs.ship_arm",
                 "envs.space_arm", "envs.auv_arm")
    found = []
    for path in sorted((Path(__file__).resolve().parents[1] / "training" / "ppo").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found += [f"{path.name}: {n}" for n in names if n.startswith(forbidden)]
    assert len(list((Path(__file__).resolve().parents[1] / "training" / "ppo").glob("*.py"))) >= 7
    assert found == []


def test_the_cli_turns_on_the_persistent_compilation_cache_once(tmp_path):
    """``--compilation-cache DIR`` turns JAX's persistent cache on for every program in a process that
    has none (a fresh interpreter); ``none`` leaves it off; a cache already set up (this test
    session's, ``JAX_COMPILATION_CACHE_DIR``) is kept, whatever the flag says."""
    import subprocess
    import sys
    from pathlib import Path

    session = jax.config.jax_compilation_cache_dir
    assert session and cli.enable_compilation_cache(tmp_path / "other") == session
    assert jax.config.jax_compilation_cache_dir == session and not (tmp_path / "other").exists()
    code = ("import sys, jax; from training.ppo.cli import enable_compilation_cache as enable; "
            "print(enable(sys.argv[1]), jax.config.jax_compilation_cache_dir, "
            "jax.config.jax_persistent_cache_min_compile_time_secs)")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, env.get("PYTHONPATH", "")])
    outputs = [subprocess.run([sys.executable, "-c", code, arg], env=env, cwd=root, capture_output=True, text=True,
                              check=True).stdout.split() for arg in (str(tmp_path / "cache"), "none")]
    assert outputs[0] == [str(tmp_path / "cache")] * 2 + ["0.0"] and (tmp_path / "cache").is_dir()
    assert outputs[1][:2] == ["None", "None"]
