"""How much of ShipArm's effort saving needs the sea state: one path for every scenario.

Replays a ``training.trajopt`` plan file (per-scenario path parameters, ``--mode path``) on its own
scenarios twice: each scenario with its own plan, and every scenario with the mean of the plans'
parameters (one shared, sea-state-independent path), both tracked by the compensating controller.
Prints the mean effort (integral tau^T D tau dt), the largest final goal error and the saving
against the compensating controller on the minimum-jerk path::

    python -m benchmarks.ship_shared_plan --plan benchmarks/results/trajopt_ship_cpu_plan.npz
"""

from __future__ import annotations

import argparse
import dataclasses

import jax.numpy as jnp
import numpy as np

import envs
from envs import baselines
from training import evaluate, trajopt


def effort_and_error(env, states0, act):
    """Per-episode effort and final goal error, as ``training.evaluate`` reports them."""
    m = evaluate.episode_metrics("ShipArm", env, states0, *evaluate.run_episodes(env, states0, act))
    return np.asarray(m["effort"]), np.asarray(m["goal_error"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plan", default="benchmarks/results/trajopt_ship_cpu_plan.npz")
    args = ap.parse_args(argv)
    plan = np.load(args.plan)
    if str(plan["mode"]) != "path" or str(plan["env"]) != "ShipArm":
        raise SystemExit(f"{args.plan} is not a ShipArm path plan (mode {plan['mode']}, env {plan['env']})")
    env = envs.make_functional("ShipArm")
    theta = jnp.asarray(plan["path"])
    _, states0 = trajopt.scenarios(env, theta.shape[0], int(plan["seed"]))
    min_duration = float(plan["min_duration"])
    baseline = baselines.task_baselines(env)["compensating CT"]
    rows = {"compensating CT (minimum-jerk path)": effort_and_error(env, states0, lambda s, k: baseline(s))}
    # each episode carries its plan in its parameters, so one vmapped rollout runs every (scenario, plan) pair
    act = lambda s, k: trajopt.path_policy(env, s.params["plan"], min_duration)(s)  # noqa: E731
    shared = jnp.broadcast_to(theta.mean(0), theta.shape)
    for name, th in (("per-scenario plans", theta), ("one shared plan (mean parameters)", shared)):
        with_plan = dataclasses.replace(states0, params=dict(states0.params, plan=th))
        rows[name] = effort_and_error(env, with_plan, act)
    base = rows["compensating CT (minimum-jerk path)"][0].mean()
    for name, (effort, err) in rows.items():
        print(f"{name:40s} effort {effort.mean():.4g} +- {effort.std():.2g}  max goal error {err.max():.2g}  "
              f"saving {100 * (1 - effort.mean() / base):.1f} %")


if __name__ == "__main__":
    main()
