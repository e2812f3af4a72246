"""benchmarks.space_feasibility: the per-scenario feasibility search of SpaceArm (issue 22)."""

import json

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks import space_feasibility as sf
from envs import baselines
from training import trajopt

KW = dict(max_episode_steps=6, substeps=1, integrator="euler")


def test_feasibility_cost_is_the_tracking_term_inside_the_margins_and_grows_outside():
    """Inside every margin the cost is ``w_reach mean_t d_t`` plus the end term; a hold radius so
    large that the end term vanishes leaves the tracking term alone, and a tight attitude limit
    (the barrier active) raises the cost and gives it a gradient."""
    loose = envs.make_functional("SpaceArm", hold_radius=10.0, **KW)
    s0 = loose.reset(jax.random.PRNGKey(1))
    fb = next(iter(baselines.task_baselines(loose).values()))
    W = jnp.asarray(trajopt.interpolation_matrix(6, 0), s0.obs.dtype)
    u = jnp.zeros((6, loose.action_size), s0.obs.dtype)
    _, (_, info, _) = trajopt.rollout(loose, s0, u, feedback=fb)
    np.testing.assert_allclose(float(sf.feasibility_cost(loose, W, fb)(u, s0)), float(jnp.mean(info["distance"])),
                               rtol=1e-5)
    tight = envs.make_functional("SpaceArm", hold_radius=10.0, max_attitude_error=1e-4, **KW)
    cost = sf.feasibility_cost(tight, W, fb)
    assert float(cost(u, s0)) > float(jnp.mean(info["distance"]))
    assert float(jnp.abs(jax.grad(cost)(u, s0)).max()) > 0


def test_space_feasibility_cli_counts_the_controller_and_the_plans(tmp_path):
    """``--all`` plans every scenario; the feasible count is the scenarios where the controller or
    the replayed plan succeeds, and the JSON records the command."""
    out = tmp_path / "f.json"
    summary = sf.main(["--episodes", "2", "--iters", "2", "--knots", "0", "--all", "--env-kwargs", json.dumps(KW),
                       "--out", str(out)])
    data = json.loads(out.read_text())
    assert summary["planned"] == 2 and data["command"].startswith("python -m benchmarks.space_feasibility")
    ok = [r["controller_success"] or r["plan_success"] for r in data["scenarios"]]
    assert summary["feasible_count"] == sum(ok) and summary["feasible_fraction"] == np.mean(ok)
    assert summary["plans_succeeded"] == sum(r["plan_success"] for r in data["scenarios"])
