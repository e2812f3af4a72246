"""Is SpaceArm's success reachable? A per-scenario feasibility search with the residual planner.

For each of ``training.evaluate``'s seeded held-out scenarios this looks for a motion that
succeeds in the evaluation's sense (end effector within ``hold_radius`` of the target at the last
step, no failure: base attitude change ``|log(R0^T R)|`` below ``max_attitude_error`` and every
joint rate below ``max_joint_speed`` at every step), within the episode. The resolved-rate
controller's successes are motions that exist; for every other scenario the residual planner of
``training.trajopt`` (``a_t = clip(controller(s_t) + (W u)_t)``, through the differentiable
simulator, one ``vmap`` over scenarios, ``jaxvm.planning``'s adam) minimises a feasibility cost
instead of the reward:

    J(u) = w_reach mean_t d_t + w_end mean_{last k steps} relu(d_t - r_end)^2
           + w_att sum_t relu(|log(R0^T R_t)|^2 - a_max^2) + w_rate sum_t sum_j relu(|qdot_j| - v_max)^2

with margins inside the limits (``r_end = margin_r hold_radius``, ``a_max = margin_a
max_attitude_error``, ``v_max = margin_a max_joint_speed``): a barrier that is zero inside the
margins, so the plan may use all of the attitude budget, and the tracking term
``mean_t d_t`` that rewards reaching early. The free-floating arm with zero momentum moves its
base only through the joint path (eq. 2.79: the attitude change is a path integral of the joint
motion, rate-independent), so the plan looks for a joint path whose base reaction stays inside
the attitude budget. Each plan is then replayed with ``training.evaluate.run_plan`` and scored
with ``training.evaluate.episode_metrics`` exactly as the evaluation scores a policy: the
fraction of scenarios where the controller or a plan succeeds is an upper-bound estimate for any
policy (a lower bound on what is feasible: a scenario no plan solved may still be solvable).

    python -m benchmarks.space_feasibility --episodes 128 --seed 0 --iters 300 \
        --out benchmarks/results/space_feasibility_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import baselines
from envs import tasks_common as tc
from training import evaluate as ev
from training import trajopt


def feasibility_cost(env, W, feedback, w_reach=1.0, w_end=1e3, w_att=1e3, w_rate=10.0, end_steps=20,
                     margin_r=0.6, margin_a=0.94):
    """``cost(u, state0)``: the feasibility cost of the module docstring for the residual plan ``W u``
    on top of ``feedback``, rolled out with ``training.trajopt.rollout`` (rematerialised)."""
    r_end = margin_r * env.hold_radius
    a2_max = (margin_a * env.max_attitude_error) ** 2
    v_max = margin_a * env.max_joint_speed

    def cost(u, state0):
        plan = W @ u

        def body(s, x):
            a = jnp.clip(feedback(s) + x, -1.0, 1.0)
            s = env.step(s, a)
            full = env.physics_state(s)
            att2 = jnp.sum(tc.attitude_error(s.sim.R0, full.R) ** 2)
            return s, (s.info["distance"], att2, full.v[6:])

        _, (d, att2, qdot) = jax.lax.scan(jax.checkpoint(body), state0, plan)
        return (w_reach * jnp.mean(d) + w_end * jnp.mean(jax.nn.relu(d[-end_steps:] - r_end) ** 2)
                + w_att * jnp.sum(jax.nn.relu(att2 - a2_max))
                + w_rate * jnp.sum(jax.nn.relu(jnp.abs(qdot) - v_max) ** 2))

    return cost


def replay(env, states0, plans, feedback):
    """Per-episode metrics of ``training.evaluate`` for the residual plans (B, T, A) on ``feedback``."""
    one = lambda s0, p: ev.run_plan(env, s0, p, feedback)  # noqa: E731
    info, actions, term = jax.device_get(jax.jit(jax.vmap(one))(states0, plans))
    return ev.episode_metrics("SpaceArm", env, states0, info, np.asarray(actions), np.asarray(term))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wide", action="store_true")
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--knots", type=int, default=40, help="knots per joint (0: one per step)")
    ap.add_argument("--all", action="store_true", help="plan for every scenario, not only the controller's misses")
    ap.add_argument("--env-kwargs", default="{}", help="SpaceArm kwargs (the success check is the env's)")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)
    env = envs.make_functional("SpaceArm", **json.loads(args.env_kwargs))
    feedback = next(iter(baselines.task_baselines(env).values()))
    _, states0 = ev.scenario_states(env, args.episodes, args.seed, args.wide)
    t0 = time.perf_counter()
    base = ev.episode_metrics("SpaceArm", env, states0,
                              *ev.run_episodes(env, states0, lambda s, k: feedback(s)))
    ctrl_ok = np.asarray(base["success"], bool)
    todo = np.arange(args.episodes) if args.all else np.flatnonzero(~ctrl_ok)
    print(f"controller: {ctrl_ok.mean():.3f} success, planning {todo.size} scenarios", flush=True)
    sub = jax.tree.map(lambda x: x[todo], states0)
    W = jnp.asarray(trajopt.interpolation_matrix(env.max_episode_steps, args.knots), states0.obs.dtype)
    config = trajopt.TrajoptConfig(method="adam", iters=args.iters, lr=args.lr, knots=args.knots, clip=10.0)
    if todo.size:
        u0 = jnp.zeros((todo.size, W.shape[1], env.action_size), states0.obs.dtype)
        best_u, initial, best, history = trajopt.descend(feasibility_cost(env, W, feedback), u0, sub, config,
                                                         progress=False, log_every=25,
                                                         log=lambda r: print(r, flush=True))
        planned = replay(env, sub, jax.vmap(lambda x: W @ x)(best_u), feedback)
    else:  # the controller succeeds everywhere: nothing to plan
        initial = best = np.zeros(0)
        history, planned = [], dict(success=np.zeros(0, bool), failed=np.zeros(0, bool),
                                    attitude_max=np.zeros(0), reach_error=np.zeros(0))
    plan_ok = np.asarray(planned["success"], bool)
    feasible = ctrl_ok.copy()
    feasible[todo] |= plan_ok
    wall = time.perf_counter() - t0
    per = [dict(scenario=int(i), controller_success=bool(ctrl_ok[i]), controller_failed=bool(base["failed"][i]),
                controller_attitude_max=float(base["attitude_max"][i]),
                controller_reach_error=float(base["reach_error"][i]),
                plan_success=bool(plan_ok[j]), plan_failed=bool(planned["failed"][j]),
                plan_attitude_max=float(planned["attitude_max"][j]), plan_reach_error=float(planned["reach_error"][j]),
                cost_initial=float(initial[j]), cost_best=float(best[j]))
           for j, i in enumerate(todo)]
    summary = dict(controller_success=float(ctrl_ok.mean()), planned=int(todo.size),
                   plans_succeeded=int(plan_ok.sum()), feasible_fraction=float(feasible.mean()),
                   feasible_count=int(feasible.sum()), wall_s=wall)
    print(json.dumps(summary, indent=1))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(dict(command="python -m benchmarks.space_feasibility " + " ".join(
                argv if argv is not None else sys.argv[1:]),
                machine=f"{platform.node()} {jax.devices()[0].device_kind}, load {os.getloadavg()}",
                env_kwargs=args.env_kwargs, episodes=args.episodes, seed=args.seed, wide=args.wide,
                iters=args.iters, lr=args.lr, knots=args.knots, summary=summary, history=history,
                scenarios=per), f, indent=1)
    return summary


if __name__ == "__main__":
    main()
