"""Evaluate a policy, a trajectory-optimisation plan and the baselines on the same seeded scenarios.

Every method runs the same ``--episodes`` scenarios (``env.reset(key)`` with the keys of
``training.trajopt.scenarios(env, n, seed)``), one jitted ``vmap`` over episodes of a ``lax.scan``
over steps, and one table is printed (mean over episodes, +- one standard deviation):

* ``ShipArm`` (envs.ship_arm): success = goal error |q - q_goal| < ``--tol`` at the end and no
  failure; effort = ``integral tau^T D tau dt`` (eq. 3.25, the env's D); saving = 1 - effort /
  effort of the compensating controller (the thesis's claim: >= 30 % with the same success).
  Baselines: the computed-torque controller that compensates the ship's motion (eqs. 3.19-3.21)
  on a minimum-jerk path, and the same controller ignoring the ship's motion.
* ``SpaceArm`` (envs.space_arm): success = end-effector distance < hold radius at the end and no
  failure; base attitude disturbance = max |log(R0^T R)| over the episode; effort with D = I.
  Baseline: generalized-Jacobian resolved rate.
* ``AUVArm`` (envs.auv_arm): success as for SpaceArm; station-keeping error = mean |p - p_station|;
  attitude error; final reach error; effort with D = I on the generalised forces.
  Baseline: PD station keeping + resolved-rate arm.

Methods: the baselines always; ``--policy DIR`` a PPO checkpoint (``training.ppo.load_policy``; a
policy trained on a wrapped task, e.g. ``ShipArmResidual`` (``envs.residual``), acts through its
wrapper, as in training, with the task arguments it was trained with; ``--env-kwargs JSON`` is
merged over them, or passed to the task without a policy); ``--plan plan.npz`` a plan saved by
``training.trajopt`` (same env, seed and episodes) or ``--trajopt-iters N`` to optimise plans here
on the same scenarios. ``--trajopt-mode``: ``path`` (ShipArm: per-joint motion windows and a smooth
shape, ``trajopt.path_from``, tracked by the compensating controller: the path arrives at the goal
when the window opens and is exact there), ``residual`` (one value per step added to the first
baseline controller, ``clip(controller(s) + plan_t)``: it starts as the controller and stays
stabilised) or ``open-loop`` (actions warm-started from the controller's; ill-conditioned over long
horizons for unstable arms). The plans know the scenario (the ship's future motion), as the thesis's
planner does (ch. 3-4). ShipArm also reports ``window_error`` (mean goal error over the goal window)
and the **hold floor**: the effort of holding ``q_goal`` at rest through the goal window under each
episode's ship motion (``integral tau_hold^T D tau_hold dt`` with ``tau_hold`` the inverse dynamics
of eq. 3.16 at ``q = q_goal``, ``qdot = qddot = 0``), which no plan that holds the goal in the
window can avoid: ``1 - floor / effort(compensating)`` bounds the possible saving. Writes
``evaluate.json`` and ``evaluate.csv`` to ``--out``::

    python -m training.evaluate --env ShipArm --episodes 128 --trajopt-iters 300 --policy runs/ppo_ship
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import baselines
from training import trajopt

TASKS = ("ShipArm", "SpaceArm", "AUVArm")
"""The tasks (``envs.TASKS`` names) whose metrics :func:`episode_metrics` knows."""

WIDE = {
    "SpaceArm": dict(q0=0.45, target=0.45, base_rotvec=0.3, torque_limit=0.35, base_inertia_scale=0.4),
    "AUVArm": dict(current=(0.5, 0.5, 0.1), current_bias=0.1, q0=0.3, base_offset=0.15, target=0.15,
                   torque_limit=0.35, added_mass_scale=0.4, drag_scale=0.4),
    "ShipArm": dict(q_start=0.45, q_goal=0.45, torque_limit=0.35, payload_scale=0.6, Hs=2.0, Tp=4.0),
}
"""``--wide``: randomisation half-widths beyond the training ones (``env.randomization``; e.g. SpaceArm's
base inertia +-40 % instead of +-20 %, AUVArm's current +-(0.5, 0.5, 0.1) m/s instead of +-(0.3, 0.3,
0.05) and added mass and drag +-40 %, ShipArm's payload +-60 % instead of +-30 % and Hs 2.5 +- 2 m)."""


def task_name(env) -> str:
    """The :data:`TASKS` name of a task env or of the task inside a wrapper (``envs.residual``)."""
    task = getattr(env, "env", env)
    for name in TASKS:
        if type(task) is envs.task_class(name):
            return name
    raise ValueError(f"no evaluation metrics for {type(task).__name__}; tasks: {TASKS}")


def scenario_states(env, episodes: int, seed: int, wide: bool = False):
    """The seeded held-out scenarios of a task env (``trajopt.scenarios``); ``wide``: drawn with the
    :data:`WIDE` half-widths around the same nominal parameters (the dynamics are the env's)."""
    if wide:
        name = task_name(env)
        env = copy.copy(env)  # the same task; only the draws of reset change
        env.randomization = dict(env.randomization, **{k: v for k, v in WIDE[name].items() if k in env.randomization})
    return trajopt.scenarios(env, episodes, seed)


DISTRIBUTIONS = {"train": False, "wide": True}
"""The scenario distributions of :class:`PolicyEvaluator`: name -> ``wide`` of :func:`scenario_states`."""


class PolicyEvaluator:
    """``evaluator(params, obs_stats, distribution="train") -> {metric: per-episode array}``: the
    deterministic PPO policy of ``config`` (``training.ppo.PPOConfig``) on ``episodes`` held-out
    scenarios of its task for each of ``distributions`` (:data:`DISTRIBUTIONS`: "train", the
    training draws; "wide", :data:`WIDE`; :func:`scenario_states`); a residual policy acts through
    its wrapper, as in training. The scenario states are an argument of one jitted rollout (every
    distribution has the same shapes), so all distributions share one program: :meth:`compile`
    (from the parameters' shapes, e.g. in a thread beside the trainer's compile) draws the
    scenarios (a reset program per distribution: its half-widths are constants of ``env.reset``)
    and compiles the rollout once; a call before it compiles on first use."""

    def __init__(self, config, episodes: int = 128, seed: int = 10_000, distributions=tuple(DISTRIBUTIONS),
                 tol: float = 0.05):
        from training.ppo import config_env, policy_action

        unknown = sorted(set(distributions) - set(DISTRIBUTIONS))
        if unknown or not distributions:
            raise ValueError(f"distributions must be some of {sorted(DISTRIBUTIONS)}, got {distributions!r}")
        self.config, self.episodes, self.seed, self.tol = config, int(episodes), int(seed), tol
        self.distributions = tuple(distributions)
        self.policy_env = policy_env = config_env(config)
        self.env = getattr(policy_env, "env", policy_env)
        self.system = task_name(self.env)
        self.states0, self.pstates0 = {}, {}
        self.compiled = None

        def policy_evaluation(params, obs_stats, pstates0):
            act = lambda s, k: policy_action(config, policy_env.action_size, params, obs_stats, s.obs)  # noqa: E731
            return episodes_fn(policy_env, act)(pstates0)

        self.rollout = jax.jit(policy_evaluation)

    def scenarios(self) -> None:
        """Draw every distribution's scenarios (once)."""
        for name in self.distributions:
            if name not in self.states0:
                _, states0 = scenario_states(self.env, self.episodes, self.seed, DISTRIBUTIONS[name])
                self.states0[name] = states0
                self.pstates0[name] = (states0 if self.policy_env is self.env
                                       else jax.vmap(self.policy_env.augment)(states0))

    def lower(self, params, obs_stats):
        """The rollout lowered for parameters and statistics of these shapes (arrays or ``jax.ShapeDtypeStruct``)."""
        self.scenarios()
        return self.rollout.lower(params, obs_stats, self.pstates0[self.distributions[0]])

    def compile(self, params, obs_stats):
        """Draw the scenarios and compile the rollout (AOT) for parameters of these shapes; returns self."""
        self.compiled = self.lower(params, obs_stats).compile()
        return self

    def __call__(self, params, obs_stats, distribution: str = "train") -> dict:
        if distribution not in self.distributions:
            raise ValueError(f"distribution must be one of {self.distributions}, got {distribution!r}")
        self.scenarios()
        run = self.compiled or self.rollout
        info, actions, term = jax.device_get(run(params, obs_stats, self.pstates0[distribution]))
        return episode_metrics(self.system, self.env, self.states0[distribution], info, np.asarray(actions),
                               np.asarray(term), tol=self.tol)


def make_policy_evaluator(config, episodes: int = 128, seed: int = 10_000, wide: bool = False, tol: float = 0.05):
    """``evaluate(params, obs_stats) -> {metric: per-episode array}`` of the deterministic PPO policy
    of ``config`` on ``episodes`` held-out scenarios of one distribution (:class:`PolicyEvaluator`,
    ``wide``: :data:`WIDE`). The rollout is compiled once, so a trainer can call it on every new
    set of parameters; :class:`PolicyEvaluator` evaluates both distributions with one program."""
    name = "wide" if wide else "train"
    return functools.partial(PolicyEvaluator(config, episodes, seed, (name,), tol), distribution=name)


def episodes_fn(env, act, steps=None):
    """``states0 -> (info, actions, terminated)`` (not jitted): ``act(env_state, k) -> action`` rolled
    out from every state of the batch ``states0``, vmapped over episodes, scanned over steps. The
    actions are the task's: for a residual env (``envs.residual``) its ``task_action``."""
    steps = steps or env.max_episode_steps
    task_action = getattr(env, "task_action", lambda s, a: a)

    def one(s0):
        def body(s, k):
            a = act(s, k)
            s2 = env.step(s, a)
            return s2, (s2.info, task_action(s, a), s2.terminated)

        _, (info, actions, term) = jax.lax.scan(body, s0, jnp.arange(steps))
        return info, actions, term

    return jax.vmap(one)


def run_episodes(env, states0, act, steps=None):
    """Roll out ``act(env_state, k) -> action`` from every state in the batch ``states0``.

    Returns per-step arrays with leading axes (episodes, steps): the info dict, the task's actions
    and ``terminated``; the step after a failure keeps running (no autoreset), ``alive`` marks the
    steps before the first termination.
    """
    info, actions, term = jax.jit(episodes_fn(env, act, steps))(states0)
    return jax.device_get(info), np.asarray(actions), np.asarray(term)


def generalized_torque(system: str, env, params, a):
    """The generalised forces of a normalised action (joint torques; AUV: thrusters' wrench too)."""
    if system == "AUVArm":
        return env.generalized_forces(params, a)
    return params["torque_limit"] * a


def episode_metrics(system: str, env, states0, info, actions, term, tol: float = 0.05) -> dict:
    """Per-episode metrics (arrays over episodes) for the table; see the module docstring."""
    failed = term.any(1)
    params = states0.params
    tau = np.asarray(jax.vmap(jax.vmap(lambda p, a: generalized_torque(system, env, p, a), (None, 0)))(
        params, jnp.asarray(actions)))
    if system == "ShipArm":
        effort = info["effort_rate"].sum(1) * env.dt
        err = info["goal_error"][:, -1]
        window = np.asarray(info["time"]) > env.episode_time - env.window + 1e-3 * env.dt
        window_error = (info["goal_error"] * window).sum(1) / np.maximum(window.sum(1), 1)
        return dict(success=(err < tol) & ~failed, effort=effort, goal_error=err, window_error=window_error,
                    failed=failed)
    effort = (tau**2).sum((1, 2)) * env.dt
    dist = info["distance"][:, -1]
    success = (dist < env.hold_radius) & ~failed
    if system == "SpaceArm":
        return dict(success=success, effort=effort, attitude_max=info["attitude_error"].max(1), reach_error=dist,
                    failed=failed)
    return dict(success=success, effort=effort, station_error=info["station_error"].mean(1),
                attitude_error=info["attitude_error"].mean(1), reach_error=dist, failed=failed)


def hold_floor(env, states0, n_points: int = 201):
    """Per episode: ``integral tau_hold^T D tau_hold dt`` over the goal window, ``tau_hold`` the joint
    torque that holds ``q_goal`` at rest under the episode's ship motion (eq. 3.16; trapezoidal rule)."""
    from jaxvm import forced, waves

    times = jnp.linspace(env.episode_time - env.window, env.episode_time, n_points, dtype=states0.obs.dtype)
    D = jnp.asarray(env.effort_weights, states0.obs.dtype)

    def one(s0):
        params, motion = s0.params, s0.sim.motion
        q, model = params["q_goal"], env.episode_model(params)
        z = jnp.zeros_like(q)
        tau = jax.vmap(lambda t: forced.required_torque(model, lambda s: waves.base_motion(motion, s),
                                                        t, q, z, z).total)(times)
        return jnp.trapezoid(jnp.sum(D * tau**2, -1), times)

    return np.asarray(jax.jit(jax.vmap(one))(states0))


PLAN_NAMES = {"path": "trajopt (planned path + compensation)", "residual": "trajopt (baseline + residual)",
              "open-loop": "trajopt plan (open loop)"}


def evaluate(system: str, env, episodes: int = 128, seed: int = 0, policy=None, plan=None, trajopt_config=None,
             tol: float = 0.05, log=print, mode: str = "residual", wide: bool = False) -> dict:
    """Run every method on the same scenarios; returns ``{method: {metric: per-episode array}}``.
    ``policy(obs)`` or ``(policy, PPOConfig)`` (a residual policy); ``plan`` per-step values (B, T, A), or path
    parameters (B, n, 2 + K) with ``mode="path"``; ``wide``: the scenarios of :func:`scenario_states`."""
    if mode not in PLAN_NAMES:
        raise ValueError(f"mode must be one of {sorted(PLAN_NAMES)}, got {mode!r}")
    if mode == "path" and system != "ShipArm":
        raise ValueError("path plans are for ShipArm (--env ShipArm)")
    keys, states0 = scenario_states(env, episodes, seed, wide)
    results = {}
    for name, act in baselines.task_baselines(env).items():
        log(f"running {name} ...")
        results[name] = episode_metrics(system, env, states0, *run_episodes(env, states0, lambda s, k, f=act: f(s)),
                                        tol=tol)
    if policy is not None:
        log("running PPO policy ...")
        policy_env, policy_states0, act = policy_runner(env, states0, policy)
        results["PPO"] = episode_metrics(system, env, states0,
                                         *run_episodes(policy_env, policy_states0, lambda s, k: act(s.obs)), tol=tol)
    feedback = next(iter(baselines.task_baselines(env).values())) if mode == "residual" else None
    min_duration = trajopt_config.min_duration if trajopt_config is not None else trajopt.TrajoptConfig.min_duration
    if plan is None and trajopt_config is not None:
        log(f"optimising {episodes} trajopt plans ({trajopt_config.method}, {trajopt_config.iters} iterations, "
            f"{mode}) ...")
        if mode == "path":
            plan = trajopt.optimize_paths(env, states0, trajopt_config).u
        else:
            u0 = None if mode == "residual" else trajopt.warm_start(env, states0, trajopt_config)
            plan = trajopt.optimize(env, states0, trajopt_config, u0=u0, feedback=feedback).actions
    if plan is not None:
        plan = jnp.asarray(plan, states0.obs.dtype)
        if plan.shape[0] != episodes:
            raise ValueError(f"the plan has {plan.shape[0]} episodes, the evaluation {episodes}")
        zeros = jnp.zeros((env.max_episode_steps, env.action_size), plan.dtype)
        if mode == "path":
            one = lambda s0, p: run_plan(env, s0, zeros, trajopt.path_policy(env, p, min_duration))  # noqa: E731
        else:
            one = lambda s0, p: run_plan(env, s0, p, feedback)  # noqa: E731
        info, actions, term = jax.device_get(jax.jit(jax.vmap(one))(states0, plan))
        results[PLAN_NAMES[mode]] = episode_metrics(system, env, states0, info, np.asarray(actions),
                                                    np.asarray(term), tol=tol)
    if system == "ShipArm":
        results["hold floor (lower bound)"] = dict(effort=hold_floor(env, states0))
    return results


def policy_runner(env, states0, policy):
    """``(env, states0, policy(obs))`` to roll out ``policy(obs)`` or ``(policy, PPOConfig)`` on the
    scenarios ``states0`` of ``env``: a policy trained on a wrapped task (``config.env``, e.g.
    ``ShipArmResidual``, whose action corrects the baseline controller) runs in that wrapper around
    the same task states; its info (effort, goal error) is the task's own."""
    if not isinstance(policy, tuple):
        return env, states0, policy
    from training.ppo import config_env

    fn, cfg = policy
    policy_env = config_env(cfg)
    if policy_env is env:
        return env, states0, fn
    return policy_env, jax.vmap(policy_env.augment)(states0), fn


def run_plan(env, s0, plan, feedback=None):
    """One episode of a plan (T, A) as in :func:`training.trajopt.rollout`: (info, actions, terminated)."""

    def body(s, x):
        a = x if feedback is None else jnp.clip(feedback(s) + x, -1.0, 1.0)
        s2 = env.step(s, a)
        return s2, (s2.info, a, s2.terminated)

    return jax.lax.scan(body, s0, plan)[1]


def table(system: str, results: dict) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of the summary table; effort saving relative to the first baseline."""
    names = list(results)
    ref = float(np.mean(results[names[0]]["effort"]))
    metrics = [k for k in results[names[0]] if k not in ("success", "failed")]
    header = ["method", "success %", "failed %"] + metrics + ["effort saving %"]
    rows = []
    pct = lambda r, k: f"{100 * np.mean(r[k]):.1f}" if k in r else "-"  # noqa: E731
    for name in names:
        r = results[name]
        row = [name, pct(r, "success"), pct(r, "failed")]
        row += [f"{np.mean(r[k]):.4g} +- {np.std(r[k]):.2g}" if k in r else "-" for k in metrics]
        row.append(f"{100 * (1 - np.mean(r['effort']) / ref):.1f}" if ref > 0 else "-")
        rows.append(row)
    return header, rows


def format_table(header, rows) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    line = lambda xs: " | ".join(str(x).ljust(w) for x, w in zip(xs, widths, strict=True))  # noqa: E731
    return "\n".join([line(header), "-+-".join("-" * w for w in widths)] + [line(r) for r in rows])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--env", default="ShipArm", choices=TASKS)
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default=None, help="PPO checkpoint directory (training.ppo --out)")
    parser.add_argument("--env-kwargs", default="{}",
                        help="JSON object of the task's arguments, merged over those the policy was trained with "
                             "(e.g. '{\"residual_reach_fade\": 0.0}' for the residual as it was before the fade)")
    parser.add_argument("--plan", default=None, help="plan.npz from training.trajopt (same env/seed/episodes)")
    parser.add_argument("--trajopt-iters", type=int, default=0, help="optimise plans here (0: no trajopt row)")
    parser.add_argument("--trajopt-method", default="adam", choices=("adam", "lbfgs"))
    parser.add_argument("--trajopt-lr", type=float, default=0.005, help="adam step (the plans start feasible)")
    parser.add_argument("--trajopt-mode", default=None, choices=sorted(PLAN_NAMES),
                        help="plan family (default: path for ShipArm, residual otherwise)")
    parser.add_argument("--shape-terms", type=int, default=4, help="path mode: shape coefficients per joint")
    parser.add_argument("--tol", type=float, default=0.05, help="ShipArm goal tolerance (m and rad)")
    parser.add_argument("--wide", action="store_true", help="scenarios beyond the training ranges (WIDE: "
                        "currents, payloads, inertias, torque limits)")
    parser.add_argument("--quick", action="store_true", help="CPU smoke run: 4 episodes, 5 trajopt iterations")
    parser.add_argument("--out", default="runs/evaluate")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes = 4
        args.trajopt_iters = min(args.trajopt_iters, 5) if args.trajopt_iters else 5
    mode = args.trajopt_mode or ("path" if args.env == "ShipArm" else "residual")
    from training.ppo import parse_env_kwargs

    try:
        overrides = parse_env_kwargs(args.env_kwargs)
    except ValueError as e:
        parser.error(f"--env-kwargs: {e}")
    policy = None
    if args.policy:
        from training.ppo import config_env, load_config, load_policy

        cfg = load_config(args.policy)
        if overrides:
            cfg = dataclasses.replace(cfg, env_kwargs=json.dumps({**parse_env_kwargs(cfg.env_kwargs), **overrides}))
        policy = (load_policy(args.policy), cfg)
        # the task the policy was trained on, with its arguments (e.g. its observation's motion
        # prediction), inside its wrapper if it had one; the seeded scenarios and the metrics do
        # not depend on them
        policy_env = config_env(cfg)
        env = getattr(policy_env, "env", policy_env)
        if type(env) is not type(envs.make_functional(args.env)):
            raise ValueError(f"{args.policy} was trained on {cfg.env}, a {type(env).__name__}, not {args.env}")
    else:
        env = envs.make_functional(args.env, **overrides)
    plan, config = None, None
    if args.plan:
        data = np.load(args.plan)
        if str(data["env"]) != args.env or int(data["seed"]) != args.seed:
            raise ValueError(f"{args.plan} was made for env {data['env']} seed {data['seed']}, not {args.env} "
                             f"seed {args.seed}")
        mode = str(data["mode"]) if "mode" in data else "open-loop"
        plan = data["path"] if mode == "path" else data["actions"]
        if mode == "path":
            config = trajopt.TrajoptConfig(min_duration=float(data["min_duration"]))
    if args.trajopt_iters and plan is None:
        config = trajopt.TrajoptConfig(method=args.trajopt_method, iters=args.trajopt_iters,
                                       knots=0, lr=args.trajopt_lr, shape_terms=args.shape_terms,
                                       exclude=trajopt.DEFAULT_EXCLUDE.get(args.env, ()))
    results = evaluate(args.env, env, args.episodes, args.seed, policy, plan, config, args.tol, mode=mode,
                       wide=args.wide)
    header, rows = table(args.env, results)
    print(f"\n{args.env}: {args.episodes} seeded scenarios (seed {args.seed}{', wide' if args.wide else ''})")
    print(format_table(header, rows))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "evaluate.csv"), "w", newline="") as fh:
        csv.writer(fh).writerows([header] + rows)
    summary = {name: {k: float(np.mean(v)) for k, v in r.items()} for name, r in results.items()}
    ref = summary[next(iter(summary))]["effort"]
    for r in summary.values():
        r["effort_saving"] = 1 - r["effort"] / ref
    with open(os.path.join(args.out, "evaluate.json"), "w") as fh:
        json.dump(dict(env=args.env, episodes=args.episodes, seed=args.seed, wide=args.wide, results=summary), fh,
                  indent=2)
    print(f"wrote evaluate.csv, evaluate.json in {args.out}")
    return results


if __name__ == "__main__":
    main()
