"""Where a learned policy's saving comes from: one plot per task, the policy beside the task's baseline.

On the same held-out scenarios (``training.evaluate.scenario_states``), over one episode:

- SpaceArm: the base attitude disturbance ``|log(R0^T R)|`` (rad) against time, mean and the
  band of the 10th-90th percentiles over scenarios (the reaction the arm puts into the base);
- AUVArm: the thrusters' force on the vehicle ``|(H^T B u)_force|`` (N, eq. 2.55) against the
  inertial reaction of the arm's acceleration on the vehicle, ``M_bq qdd`` (the vehicle rows of
  ``jaxvm.hydro.inverse_dynamics`` with the arm's acceleration alone, less those at rest:
  rigid-body and added-mass coupling), mean over scenarios against time.

``--videos K`` also writes ``policy_<env>_<i>.mp4`` for the first K scenarios: the baseline (left)
and the policy (right) rendered by MuJoCo (``envs.render.MujocoRenderer`` on the task's MJCF) from
the same recorded episodes, the target drawn green, each frame held once its episode has ended. ::

    python -m benchmarks.policy_plots --env SpaceArm --policy benchmarks/policies/SpaceArm --episodes 16 --out DIR
    python -m benchmarks.policy_plots --env AUVArm --policy benchmarks/policies/AUVArm --videos 2 --out DIR
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from envs import baselines
from training import evaluate as ev


def rollouts(env, policy_dir, episodes: int, seed: int):
    """``{name: (info, actions, states)}`` of the baseline and the policy on the same scenarios;
    ``states`` is the physics jaxvm.State per step (episodes, steps)."""
    from training.ppo import load_config, load_policy

    _, states0 = ev.scenario_states(env, episodes, seed)
    cfg = load_config(policy_dir)
    policy_env, pstates0, act = ev.policy_runner(env, states0, (load_policy(policy_dir), cfg))
    out = {}
    name, base = next(iter(baselines.task_baselines(env).items()))
    for label, e, s0, fn in ((name, env, states0, lambda s, k: base(s)), ("PPO", policy_env, pstates0,
                                                                         lambda s, k: act(s.obs))):
        task_action = getattr(e, "task_action", lambda s, a: a)
        task_state = getattr(e, "task_state", lambda s: s)

        def one(s0, e=e, fn=fn, task_action=task_action, task_state=task_state):
            def body(s, k):
                a = fn(s, k)
                s2 = e.step(s, a)
                return s2, (s2.info, task_action(s, a), env.physics_state(task_state(s2)))

            return jax.lax.scan(body, s0, jnp.arange(env.max_episode_steps))[1]

        info, actions, phys = jax.device_get(jax.jit(jax.vmap(one))(s0))
        out[label] = (info, np.asarray(actions), phys)
    return out, states0


def write_video(env, runs, states0, episode: int, path, width: int = 480, height: int = 360):
    """Side-by-side MP4 of scenario ``episode``: each run of ``runs`` (label -> (info, actions,
    states)) in one panel, labelled, every panel frozen from the step its episode ends."""
    from PIL import Image, ImageDraw

    from envs.render import MujocoRenderer, VideoWriter
    from jaxvm import mjcf

    renderer = MujocoRenderer(env, width, height)
    target = np.asarray(states0.params["target"][episode])
    first = jax.tree_util.tree_map(lambda x: np.asarray(x)[episode], env.physics_state(states0))
    panels = []
    for label, (info, _, phys) in runs.items():
        ended = np.logical_or.accumulate(np.asarray(info["failure"][episode]) | np.asarray(info["nonfinite"][episode]))
        end = int(np.argmax(ended)) if ended.any() else len(ended) - 1
        frames = []
        for t in range(-1, env.max_episode_steps):
            k = min(t, end)
            s = first if t < 0 else jax.tree_util.tree_map(lambda x, k=k: np.asarray(x)[episode, k], phys)
            image = Image.fromarray(renderer.draw(mjcf.to_mujoco_state(env.model, s)[0], {"target": target}))
            status = "failed" if ended.any() and t >= end else f"t = {(t + 1) * env.dt:4.1f} s"
            ImageDraw.Draw(image).text((8, 8), f"{label}  {status}", fill=(255, 255, 255))
            frames.append(np.asarray(image))
        panels.append(frames)
    renderer.close()
    with VideoWriter(path, fps=1.0 / env.dt) as video:
        for row in zip(*panels, strict=True):
            video.append(np.concatenate(row, axis=1))
    return path


def arm_reaction(env, params, state, qdd):
    """The force (3,) on the vehicle that the arm's acceleration ``qdd`` causes with the vehicle held
    (vehicle rows of the inverse dynamics at zero base acceleration, less those at zero arm acceleration)."""
    from jaxvm import hydro as hydro_lib

    hyd = env.episode_hydro(params)
    zero = jnp.zeros(6, qdd.dtype)
    moving = hydro_lib.inverse_dynamics(env.model, hyd, state, jnp.concatenate([zero, qdd]))
    still = hydro_lib.inverse_dynamics(env.model, hyd, state, jnp.zeros_like(state.v))
    return (moving - still)[:3]


def main(argv=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from training.ppo import load_config

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, choices=("SpaceArm", "AUVArm"))
    ap.add_argument("--policy", required=True)
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--videos", type=int, default=0, help="side-by-side videos of the first K scenarios")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from training.ppo import config_env

    policy_env = config_env(load_config(args.policy))
    env = getattr(policy_env, "env", policy_env)
    runs, states0 = rollouts(env, args.policy, args.episodes, args.seed)
    t = env.dt * np.arange(1, env.max_episode_steps + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, (info, actions, phys) in runs.items():
        if args.env == "SpaceArm":
            y = info["attitude_error"]
            ax.set_ylabel("base attitude change |log(R0^T R)| (rad)")
        else:
            k = env.n_thrusters
            wrench = jax.vmap(jax.vmap(lambda p, a: env.generalized_forces(p, jnp.asarray(a)), (None, 0)))(
                states0.params, actions)
            thrust = np.linalg.norm(np.asarray(wrench)[..., :3], axis=-1)
            qd = np.asarray(phys.v)[..., 6:]
            qdd = np.gradient(qd, env.dt, axis=1)
            react = jax.vmap(jax.vmap(lambda p, s, a: arm_reaction(env, p, s, a), (None, 0, 0)))(
                states0.params, phys, jnp.asarray(qdd))
            y = thrust
            ax.plot(t, np.linalg.norm(np.asarray(react), axis=-1).mean(0), ls="--", label=f"{label}: arm reaction")
            ax.set_ylabel(f"force on the vehicle (N), {k} thrusters")
        ax.plot(t, np.mean(y, 0), label=f"{label}" + (": thrust" if args.env == "AUVArm" else ""))
        if args.env == "SpaceArm":
            ax.fill_between(t, np.percentile(y, 10, 0), np.percentile(y, 90, 0), alpha=0.2)
    ax.set_xlabel("time (s)")
    ax.legend()
    ax.set_title(f"{args.env}: baseline vs PPO, {args.episodes} held-out scenarios")
    fig.tight_layout()
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"policy_{args.env}.png")
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    for i in range(min(args.videos, args.episodes)):
        print(f"wrote {write_video(env, runs, states0, i, os.path.join(args.out, f'policy_{args.env}_{i}.mp4'))}")


if __name__ == "__main__":
    main()
