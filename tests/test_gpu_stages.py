"""Issue 22's GPU stages on the CPU at tiny sizes: ``benchmarks.envs``'s sweep (rows in the order
given, the physics pair first, a time budget), ``benchmarks.ppo_scale`` (PPO env-steps/s with MJX
beside it) and the stages' command lines in ``benchmarks/gpu_session.sh``. The runs go in
subprocesses with a deadline, so that a hang fails the test instead of hanging CI."""

import json
import os
import re
import shlex
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEADLINE_S = 900  # a few small compiles (MJX's about 40 s on an idle 2-core CPU), with room for a loaded host


def run_module(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        out = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                             timeout=DEADLINE_S)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"python -m {' '.join(args)} did not return within {DEADLINE_S} s\n{e.stderr}")
    assert out.returncode == 0, out.stderr[-4000:]
    return out


def stage_command(name: str) -> list[str]:
    """The ``python3 -m ...`` arguments of stage ``name`` in benchmarks/gpu_session.sh."""
    with open(os.path.join(ROOT, "benchmarks", "gpu_session.sh")) as f:
        text = f.read().replace("\\\n", " ")
    m = re.search(rf"^\s*{name}\)[^\n]*\n\s*stage {name} (\d+) python3 -m ([^;\n]+)", text, re.M)
    assert m, f"no stage {name} in gpu_session.sh"
    return shlex.split(m.group(2).replace('"$OUT"', "OUT"))


def test_envs_sweep_keeps_the_given_order_and_times_the_physics_pair_first(tmp_path):
    # (MJX's program, the slowest of the CPU compiles, is in the ppo_scale test below)
    run_module("benchmarks.envs", "--quick", "--series", "loop,gymnasium_functional", "--sizes", "4", "2",
               "--steps", "2", "--reps", "1", "--duration", "0.2", "--tag", "sweep", "--out", str(tmp_path))
    with open(tmp_path / "sweep.json") as f:
        result = json.load(f)
    rows = result["rows"]
    assert [r["num_envs"] for r in rows] == [4, 2]
    for r in rows:
        for series in ("loop", "gymnasium_functional"):
            assert r[series] > 0, (series, r)
        assert r["loop_compile_s"] > 0 and r["gymnasium_functional_warmup_s"] > 0 and "mjx" not in r
    assert max(r["loop_wall_s"] for r in rows) < min(r["gymnasium_functional_wall_s"] for r in rows)
    assert result["command"].startswith("python -m benchmarks.envs --quick")
    assert result["compile_workers"] == 0 and "stopped_early" not in result
    assert (tmp_path / "sweep.png").exists()


def test_envs_sweep_starts_no_series_past_its_budget(tmp_path):
    run_module("benchmarks.envs", "--quick", "--series", "loop,gymnasium_functional", "--sizes", "2",
               "--budget-s", "0", "--tag", "budget", "--out", str(tmp_path))
    with open(tmp_path / "budget.json") as f:
        result = json.load(f)
    assert result["rows"] == []
    assert result["stopped_early"] == "time budget 0 s reached before the physics pair at 2 envs"


def test_ppo_scale_rows_have_the_first_call_the_rate_and_mjx_beside_them(tmp_path):
    run_module("benchmarks.ppo_scale", "--quick", "--tasks", "ShipArmResidual", "--tag", "t", "--out", str(tmp_path))
    with open(tmp_path / "ppo_scale_t.json") as f:
        result = json.load(f)
    (row,) = result["rows"]
    assert (row["task"], row["num_envs"], row["env_steps_per_call"]) == ("ShipArmResidual", 8, 8 * 4)
    assert len(row["call_times_s"]) == 2 and row["env_steps_per_s"] > 0
    assert len(row["call_times_quiet_s"]) == 2 and row["env_steps_per_s_quiet"] > 0  # timed again after the rows
    assert row["mjx_steps_per_s_quiet"] == result["mjx"]["8"]["steps_per_s_quiet"] > 0
    parts = row["lower_s"] + max(row["compile_s"], row["init_compile_s"]) + row["init_run_s"] + row["first_execution_s"]
    assert row["first_call_s"] == pytest.approx(parts) and row["compile_s"] > 0
    assert row["mjx_steps_per_s"] == result["mjx"]["8"]["steps_per_s"] > 0
    assert result["mjx"]["8"]["steps_per_call"] == 2 and result["compile_workers"] == 0
    assert result["command"] == "python -m benchmarks.ppo_scale --quick --tasks ShipArmResidual --tag t --out " + str(
        tmp_path)


def test_ppo_scale_and_envs_refuse_bad_flags(capsys):
    from benchmarks import envs as envs_bench
    from benchmarks import ppo_scale

    for main, argv, name in ((envs_bench.main, ["--sizes", "0"], "--sizes"),
                             (envs_bench.main, ["--series", "loop,brax"], "--series"),
                             (envs_bench.main, ["--compile-workers", "-1"], "--compile-workers"),
                             (ppo_scale.main, ["--tasks", "Pendulum"], "--tasks"),
                             (ppo_scale.main, ["--calls", "0"], "--calls"),
                             (ppo_scale.main, ["--mjx-steps", "0"], "--mjx-steps")):
        with pytest.raises(SystemExit):
            main(argv)
        assert name in capsys.readouterr().err


def test_gpu_stages_parse_and_give_both_trainers_the_same_budget():
    """The new stages' flags are accepted; envs_sweep times MJX with ppo_scale's steps per call (so
    it loads ppo_scale's MJX programs from the persistent cache); Brax and ours take the same env
    steps, and the Brax settings are valid."""
    from benchmarks import envs as envs_bench
    from benchmarks import ppo_scale
    from training import brax_ppo, compare
    from training.ppo.cli import config_from_args
    from training.ppo.config import config_env

    scale = stage_command("ppo_scale")
    assert scale[0] == "benchmarks.ppo_scale"
    scale_args = ppo_scale.make_parser().parse_args(scale[1:])
    assert scale_args.num_envs == [4096, 16384, 65536] and set(scale_args.tasks) == set(ppo_scale.TASKS)
    sweep = stage_command("envs_sweep")
    assert sweep[0] == "benchmarks.envs"
    sweep_args = envs_bench.make_parser().parse_args(sweep[1:])
    assert max(sweep_args.sizes) == 2**16 and sweep_args.steps == scale_args.mjx_steps
    assert "gymnasium_functional" in sweep_args.series.split(",")
    cmp = stage_command("brax_compare")
    assert cmp[0] == "training.compare"
    parser = compare.make_parser()
    args = parser.parse_args(cmp[1:])
    config = config_from_args(args, parser)
    compare.check(config, args.trainers, args.num_logs)
    kwargs = brax_ppo.brax_kwargs(config, config_env(config).max_episode_steps, args.num_logs)
    assert brax_ppo.env_steps(kwargs) == config.num_iterations * config.batch_size
    assert args.trainers == ["ours", "brax"] and kwargs["num_evals"] >= 5
