"""Batched gradient-based trajectory optimisation through the differentiable simulator.

For any task of ``envs.TASKS`` (``ShipArm``, ``SpaceArm``, ``AUVArm``) and a batch of seeded
scenarios (``env.reset(key)`` for ``--scenarios`` keys), find open-loop action sequences that
maximise the episode return (the env's own reward: for ShipArm the effort integral
``dt tau^T D tau`` of eq. 3.25 plus the goal terms, i.e. the planning problem of eqs. 3.22-3.24
solved on the exact dynamics instead of the seed's start/stop-time search):

    minimise  J(u) = -sum_t r_t(s_t, a_t),   a = tanh(W u),   s_{t+1} = env.step(s_t, a_t)

``u`` are ``--knots`` values per action channel (0: one per step), ``W`` (T x K) a fixed
piecewise-linear interpolation matrix (smooth plans, fewer unknowns), ``tanh`` keeps the actions
inside [-1, 1] with non-zero gradients. ``--mode residual`` (the SpaceArm and AUVArm default)
optimises a plan added to the task's first baseline controller, ``a_t = clip(controller(s_t) +
(W u)_t)``: it starts as the controller (u = 0) and stays stabilised, where a pure open-loop plan
of an unstable arm over a long horizon is ill-conditioned (single shooting); the gradient flows
through the controller too. ``--mode path`` (ShipArm's default) optimises instead the joint path
that the compensating controller tracks: per joint a motion window and ``--shape-terms`` smooth
shape coefficients (:func:`path_from`, ``jaxvm.planning.WindowedPath``), a path that starts at rest
and is at the goal when the goal window opens; ``--exclude`` drops reward terms from the cost
(ShipArm: its shaping term, which pays for arriving early). The rollout is a ``lax.scan`` whose
body is rematerialised (``jax.checkpoint``) so the backward pass stores one env state per step, not
every intermediate. Every scenario has its own optimiser state: the update is ``vmap``-ed over the
batch (one compile for all). The optimiser is the planners' (``jaxvm.planning.make_step``): ``adam``
(with per-scenario ``clip_by_global_norm``) or ``lbfgs`` (``optax.lbfgs`` with a backtracking
Armijo line search; no clipping, the line search controls the step).

CLI (progress bar, CSV log, plot)::

    python -m training.trajopt --env ShipArm --scenarios 128 --iters 60 --lr 0.1 --out runs/trajopt_ship
    python -m training.trajopt --env SpaceArm --method lbfgs --iters 100 --quick

writes ``trajopt.csv`` (iteration, wall time, best/mean/median/worst cost, mean gradient norm),
``trajopt.png`` (cost curves, best plan's actions) and ``plan.npz`` (the scenarios' keys and
actions), which ``training.evaluate --plan`` replays.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import baselines
from jaxvm import planning
from training import progress as progress_lib

# reward terms the CLI leaves out of the cost: ShipArm's shaping (-0.1 dt |q - q_goal| at every step) pays
# for arriving early, about as much as the whole effort integral, against the task's goal window
DEFAULT_EXCLUDE = {"ShipArm": ("shaping",)}


@dataclasses.dataclass(frozen=True)
class TrajoptConfig:
    """Optimiser settings (all static: one compile per configuration)."""

    method: str = "adam"  # "adam" or "lbfgs"
    iters: int = 200
    lr: float = 0.05
    knots: int = 20  # interpolation knots per action channel (<= horizon); 0: one per step
    clip: float = 10.0  # adam: per-scenario global-norm gradient clipping
    remat: bool = True  # jax.checkpoint the scan body
    horizon: int | None = None  # steps; default env.max_episode_steps
    exclude: tuple[str, ...] = ()  # reward terms left out of the cost (info["reward_<name>"])
    shape_terms: int = 4  # path mode: shape coefficients per joint (planning.WindowedPath)
    min_duration: float = 0.1  # path mode: shortest joint window, fraction of the arrival time

    def __post_init__(self):
        _ = self.optimizer  # validates method, lr and clip
        if self.iters < 1 or self.knots == 1 or self.knots < 0:
            raise ValueError(f"need iters >= 1, knots = 0 or >= 2; got {self}")
        if self.shape_terms < 0 or not 0 < self.min_duration <= 1:
            raise ValueError(f"need shape_terms >= 0 and 0 < min_duration <= 1; got {self}")
        object.__setattr__(self, "exclude", tuple(self.exclude))

    @property
    def optimizer(self) -> planning.Optimizer:
        """The planners' optimiser: adam with per-scenario global-norm clipping, or L-BFGS."""
        return planning.Optimizer(self.method, self.lr, self.clip if self.method == "adam" else None)


def interpolation_matrix(horizon: int, knots: int, dtype=np.float32) -> np.ndarray:
    """(horizon, knots) piecewise-linear interpolation from knots spread evenly over the horizon;
    ``knots=0`` is the identity (one free action per step)."""
    if knots == 0:
        return np.eye(horizon, dtype=dtype)
    if not 2 <= knots <= max(horizon, 2):
        raise ValueError(f"knots must be in [2, horizon = {horizon}], got {knots}")
    s = np.linspace(0.0, knots - 1.0, horizon)
    return np.maximum(0.0, 1.0 - np.abs(s[:, None] - np.arange(knots)[None, :])).astype(dtype)


def actions_from(u, W):
    """Actions (T, A) in (-1, 1) from knot values u (K, A)."""
    return jnp.tanh(W @ u)


def rollout(env, state0, plan, remat: bool = True, feedback=None):
    """Run ``env.step`` over a plan (T, A) with ``lax.scan``; returns the final EnvState and the
    per-step (reward, info, terminated). The actions are the plan itself, or with ``feedback``
    (``feedback(env_state) -> action``, e.g. a jaxvm.control baseline) ``clip(feedback(s) + plan_t)``:
    a residual on top of a stabilising controller. ``remat`` checkpoints the step (memory O(T))."""

    def body(s, x):
        a = x if feedback is None else jnp.clip(feedback(s) + x, -1.0, 1.0)
        s = env.step(s, a)
        return s, (s.reward, s.info, s.terminated)

    return jax.lax.scan(jax.checkpoint(body) if remat else body, state0, plan)


def plan_from(u, W, feedback=None):
    """The plan (T, A) of knots u: actions ``tanh(W u)``, or residuals ``W u`` with feedback."""
    return actions_from(u, W) if feedback is None else W @ u


def episode_cost(rewards, info, exclude=()):
    """``-(sum of the rewards)`` of an episode, without the reward terms named in ``exclude``."""
    return -jnp.sum(rewards - sum((info[f"reward_{k}"] for k in exclude), jnp.zeros_like(rewards)))


def make_objective(env, W, remat: bool = True, feedback=None, exclude=()):
    """``cost(u, state0) = -(episode return)`` of the plan of knots u from ``state0`` (open loop,
    or the residual plan on top of ``feedback``; see :func:`rollout`), less the ``exclude`` terms."""

    def cost(u, state0):
        _, (rewards, info, _) = rollout(env, state0, plan_from(u, W, feedback), remat, feedback)
        return episode_cost(rewards, info, exclude)

    return cost


# -- ShipArm path plans: joint windows + shape, tracked by the compensating controller ----------------
def path_from(theta, params, t_end, min_duration: float = 0.1):
    """The :class:`jaxvm.planning.WindowedPath` (minimum-jerk windows) of plan parameters ``theta``
    (n, 2 + K) for one episode, from ``q_start`` to ``q_goal``: per joint the window
    ``planning.windows_from_params(theta_:2)`` in ``[0, t_end]``, at least ``min_duration t_end``
    long, and K shape coefficients ``theta_2:`` (m, rad) over ``[0, t_end]``."""
    t_end = jnp.asarray(t_end, theta.dtype)
    lo = jnp.zeros(theta.shape[0], theta.dtype)
    t0, t1 = planning.windows_from_params(theta[:, :2].T.reshape(-1), lo, t_end, min_duration * t_end)
    return planning.WindowedPath(params["q_start"], params["q_goal"], t0, t1 - t0, t_end, theta[:, 2:])


def path_policy(env, theta, min_duration: float = 0.1):
    """``act(env_state) -> action``: the compensating computed torque (``envs.baselines.ship_arm_policy``)
    tracking the path of ``theta``, which arrives when the goal window opens."""
    t_end = env.episode_time - env.window
    return baselines.ship_arm_policy(env, True, path=lambda params: path_from(theta, params, t_end, min_duration))


def initial_path_params(env, batch: int, config: TrajoptConfig, dtype=jnp.float32):
    """theta (B, n, 2 + K): the baseline's guess of the planners (``planning.initial_window_params``),
    every window over the whole approach (logits clipped to +-4), and no shape."""
    n = env.action_size
    lo, hi = jnp.zeros(n, dtype), jnp.asarray(1.0, dtype)  # the logits do not depend on the length t_end
    u = planning.params_from_windows(lo, jnp.full(n, hi), lo, hi, jnp.asarray(config.min_duration, dtype))
    theta = jnp.concatenate([u.reshape(2, n).T, jnp.zeros((n, config.shape_terms), dtype)], 1)
    return jnp.broadcast_to(theta, (batch,) + theta.shape)


def make_path_objective(env, config: TrajoptConfig):
    """``cost(theta, state0)``: -(episode return, less ``config.exclude``) of the path plan theta."""
    horizon = config.horizon or env.max_episode_steps

    def cost(theta, state0):
        zeros = jnp.zeros((horizon, env.action_size), state0.obs.dtype)
        _, (rewards, info, _) = rollout(env, state0, zeros, config.remat, path_policy(env, theta, config.min_duration))
        return episode_cost(rewards, info, config.exclude)

    return cost


@dataclasses.dataclass
class Result:
    """Best knots per scenario (B, K, A), their plans (B, T, A: actions, or residuals when optimised
    with feedback), initial and best costs (B,), and the per-iteration history (batch statistics)."""

    u: np.ndarray
    actions: np.ndarray
    initial_cost: np.ndarray
    cost: np.ndarray
    history: list


def optimize(env, states0, config: TrajoptConfig = TrajoptConfig(), u0=None, key=None, progress: bool = True,
             log_every: int = 10, log=None, compiler_options=None, feedback=None) -> Result:
    """Optimise a plan for every scenario in the batch ``states0`` (EnvStates with a leading axis).

    ``u0`` (B, K, A) initial knots; default small random values from ``key`` (zeros with
    ``feedback``: the residual plan starts as the controller itself). ``log(row)`` is
    called every ``log_every`` iterations with a dict of cost statistics. Returns each scenario's
    best iterate (u0 included, so never worse than the start); one compile: the final iterate's
    cost comes from one more (discarded) update, which reports the cost before its step.
    """
    horizon = config.horizon or env.max_episode_steps
    dtype = states0.obs.dtype
    W = jnp.asarray(interpolation_matrix(horizon, config.knots), dtype)
    batch = states0.obs.shape[0]
    if u0 is None and feedback is not None:
        u0 = jnp.zeros((batch, W.shape[1], env.action_size), dtype)
    elif u0 is None:
        key = jax.random.PRNGKey(0) if key is None else key
        u0 = 0.1 * jax.random.normal(key, (batch, W.shape[1], env.action_size), dtype)
    cost = make_objective(env, W, config.remat, feedback, config.exclude)
    best_u, initial, best, history = descend(cost, jnp.asarray(u0, dtype), states0, config, progress, log_every,
                                             log, compiler_options)
    plans = jax.vmap(lambda x: plan_from(x, W, feedback))(best_u)
    return Result(u=np.asarray(best_u), actions=np.asarray(plans), initial_cost=np.asarray(initial),
                  cost=np.asarray(best), history=history)


def optimize_paths(env, states0, config: TrajoptConfig = TrajoptConfig(), theta0=None, progress: bool = True,
                   log_every: int = 10, log=None, compiler_options=None) -> Result:
    """ShipArm path plans (:func:`path_from`) for every scenario in ``states0``: the joint windows and
    shapes that the compensating controller tracks; ``theta0`` default :func:`initial_path_params`.
    Returns the best theta per scenario in ``Result.u`` and its closed-loop actions in ``actions``."""
    dtype = states0.obs.dtype
    theta0 = initial_path_params(env, states0.obs.shape[0], config, dtype) if theta0 is None else theta0
    best_u, initial, best, history = descend(make_path_objective(env, config), jnp.asarray(theta0, dtype), states0,
                                             config, progress, log_every, log, compiler_options)
    actions = path_actions(env, states0, best_u, config.min_duration, config.horizon)
    return Result(u=np.asarray(best_u), actions=np.asarray(actions), initial_cost=np.asarray(initial),
                  cost=np.asarray(best), history=history)


def path_actions(env, states0, theta, min_duration: float = 0.1, steps=None):
    """Closed-loop actions (B, T, A) of the path plans theta (B, n, 2 + K)."""
    steps = steps or env.max_episode_steps

    def one(s0, th):
        act = path_policy(env, th, min_duration)
        return jax.lax.scan(lambda s, _: (env.step(s, act(s)), act(s)), s0, None, length=steps)[1]

    return jax.jit(jax.vmap(one))(states0, jnp.asarray(theta))


def descend(cost, u0, states0, config: TrajoptConfig, progress: bool = True, log_every: int = 10, log=None,
            compiler_options=None):
    """Run ``config.iters`` steps of the planners' optimiser (:func:`jaxvm.planning.make_step`, jitted
    and vmapped over the scenarios: one compile) on ``cost(u, state0)`` from ``u0``, logging every
    ``log_every`` iterations; returns each scenario's best iterate (u0 included), its initial and
    best costs and the history. The final iterate's cost comes from one more (discarded) step."""
    opt = config.optimizer
    step = jax.jit(jax.vmap(planning.make_step(cost, opt)), compiler_options=compiler_options)
    d = jax.vmap(lambda x: planning.start(opt, x))(u0)
    bar = progress_lib.bar(config.iters, progress, unit="it")
    history, t0, initial = [], time.perf_counter(), None
    for it in range(config.iters + 1):
        d, values, gnorm = step(d, states0)  # values: the cost before the step
        initial = values if initial is None else initial
        if it == config.iters:  # the last call only evaluated the final iterate
            break
        if it % log_every == 0 or it == config.iters - 1:
            v = np.asarray(values)
            row = dict(iteration=it, wall_s=time.perf_counter() - t0, best=float(v.min()), mean=float(v.mean()),
                       median=float(np.median(v)), worst=float(v.max()), grad_norm=float(np.mean(np.asarray(gnorm))),
                       best_so_far_mean=float(np.mean(np.asarray(d.best_f))))
            history.append(row)
            if log is not None:
                log(row)
            bar.update(it + 1 - bar.n)
            bar.set_postfix_str(f"mean cost {row['mean']:.4g} (best so far {row['best_so_far_mean']:.4g})")
    bar.close()
    return d.best_x, initial, d.best_f, history


def closed_loop_actions(env, states0, act, steps=None):
    """Actions (B, T, A) of the feedback law ``act(env_state) -> action`` from every start state."""
    steps = steps or env.max_episode_steps

    def one(s0):
        def body(s, _):
            a = act(s)
            return env.step(s, a), a

        return jax.lax.scan(body, s0, None, length=steps)[1]

    return jax.jit(jax.vmap(one))(states0)


def warm_start(env, states0, config: TrajoptConfig):
    """Initial knots u0 (B, K, A) that reproduce the first baseline's closed-loop actions:
    ``u0 = W^+ artanh(a)`` (exact for ``knots=0``), so the optimiser starts from a feasible plan
    and looks for one with less effort nearby."""
    horizon = config.horizon or env.max_episode_steps
    act = next(iter(baselines.task_baselines(env).values()))
    a = closed_loop_actions(env, states0, act, horizon)
    W = jnp.asarray(interpolation_matrix(horizon, config.knots), a.dtype)
    return jnp.linalg.pinv(W) @ jnp.arctanh(jnp.clip(a, -0.995, 0.995))


def scenarios(env, n: int, seed: int = 0):
    """``n`` seeded scenarios: the keys (n, 2) and the EnvStates ``vmap(env.reset)(keys)``."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return keys, jax.jit(jax.vmap(env.reset))(keys)


def save_plot(result: Result, path: str, env):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = result.history
    fig, ax = plt.subplots(2, 1, figsize=(7, 7))
    it = [r["iteration"] for r in h]
    for k in ("best", "median", "mean", "worst"):
        ax[0].plot(it, [r[k] for r in h], label=k)
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("cost = -return")
    ax[0].set_yscale("symlog")
    ax[0].legend()
    best = int(np.argmin(result.cost))
    t = np.arange(result.actions.shape[1]) * env.dt
    ax[1].plot(t, result.actions[best])
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("plan (normalised action or residual)")
    ax[1].set_title(f"best plan (scenario {best}, cost {result.cost[best]:.4g})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--env", default="ShipArm", choices=sorted(envs.TASKS))
    parser.add_argument("--scenarios", type=int, default=128, help="seeded scenarios optimised at once (vmap)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (training.evaluate uses the same)")
    parser.add_argument("--method", default="adam", choices=("adam", "lbfgs"))
    parser.add_argument("--iters", type=int, default=200)
    parser.add_argument("--lr", type=float, default=0.005, help="adam step (residual plans are in action units)")
    parser.add_argument("--knots", type=int, default=0, help="knots per action channel (0: one per step)")
    parser.add_argument("--mode", default=None, choices=("path", "residual", "open-loop", "random"),
                        help="path (ShipArm, the default there): joint windows + shape tracked by the "
                             "compensating controller; residual (default otherwise): a plan added to the first "
                             "baseline controller (starts as the controller, stays stabilised); open-loop: "
                             "actions warm-started from the controller's; random: open-loop from small random knots")
    parser.add_argument("--shape-terms", type=int, default=4, help="path mode: shape coefficients per joint")
    parser.add_argument("--min-duration", type=float, default=0.1,
                        help="path mode: shortest joint window (fraction of the time to the goal window)")
    parser.add_argument("--exclude", nargs="*", default=None,
                        help="reward terms left out of the cost (default: shaping for ShipArm, none otherwise)")
    parser.add_argument("--clip", type=float, default=10.0)
    parser.add_argument("--no-remat", action="store_true", help="store every intermediate (more memory)")
    parser.add_argument("--horizon", type=int, default=None, help="steps (default: the episode length)")
    parser.add_argument("--quick", action="store_true", help="CPU smoke run: 4 scenarios, 10 iterations")
    parser.add_argument("--out", default="runs/trajopt")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.scenarios, args.iters = 4, 10
    args.mode = args.mode or ("path" if args.env == "ShipArm" else "residual")
    if args.mode == "path" and args.env != "ShipArm":
        raise ValueError(f"--mode path is for ShipArm, got --env {args.env}")
    exclude = DEFAULT_EXCLUDE.get(args.env, ()) if args.exclude is None else tuple(args.exclude)
    config = TrajoptConfig(method=args.method, iters=args.iters, lr=args.lr, knots=args.knots, clip=args.clip,
                           remat=not args.no_remat, horizon=args.horizon, exclude=exclude,
                           shape_terms=args.shape_terms, min_duration=args.min_duration)
    env = envs.make_functional(args.env)
    os.makedirs(args.out, exist_ok=True)
    keys, states0 = scenarios(env, args.scenarios, args.seed)
    csv_path = os.path.join(args.out, "trajopt.csv")
    with open(csv_path, "w", newline="") as fh:
        writer = None

        def log(row):
            nonlocal writer
            if writer is None:
                writer = csv.DictWriter(fh, fieldnames=list(row))
                writer.writeheader()
            writer.writerow(row)
            fh.flush()

        unknowns = (f"{config.shape_terms} shape terms + window" if args.mode == "path" else f"{config.knots} knots")
        print(f"trajopt {args.env} ({args.mode}): {args.scenarios} scenarios x {env.max_episode_steps} steps, "
              f"{config.method}, {config.iters} iterations, {unknowns} x {env.action_size} joints/actions, cost "
              f"without {list(config.exclude)}")
        if args.mode == "path":
            result = optimize_paths(env, states0, config, progress=not args.no_progress, log=log)
        else:
            feedback = next(iter(baselines.task_baselines(env).values())) if args.mode == "residual" else None
            u0 = warm_start(env, states0, config) if args.mode == "open-loop" else None
            result = optimize(env, states0, config, u0=u0, key=jax.random.PRNGKey(args.seed + 1),
                              progress=not args.no_progress, log=log, feedback=feedback)
    first, last = result.history[0], result.history[-1]
    c = result.cost
    print(f"mean cost {first['mean']:.5g} -> {float(c.mean()):.5g} (median {float(np.median(c)):.5g}, "
          f"best {float(c.min()):.5g}) in {last['wall_s']:.1f} s")
    extra = dict(path=result.u, min_duration=config.min_duration) if args.mode == "path" else {}
    np.savez(os.path.join(args.out, "plan.npz"), keys=np.asarray(keys), actions=result.actions, cost=result.cost,
             env=args.env, seed=args.seed, mode=args.mode, **extra)
    save_plot(result, os.path.join(args.out, "trajopt.png"), env)
    print(f"wrote {csv_path}, trajopt.png, plan.npz in {args.out}")
    return result


if __name__ == "__main__":
    main()
