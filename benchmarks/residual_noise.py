"""Diagnosis of a torque residual (``envs.residual``, kind "torque") before training: what PPO starts from.

For the task's reference baseline plus Gaussian residual noise of each given std (in units of the
residual action, i.e. ``clip(baseline(s) + scale * sigma * n)``, n ~ N(0, I) per step), on the
held-out scenarios of ``training.evaluate``: success, failure (and its cause), the undiscounted
return and the sum of each reward term (``info["reward_<name>"]``) up to the end of the episode. The
row ``sigma = exp(init_log_std)`` is what the first PPO rollouts see. ``--policy DIR [DIR ...]``
adds the row ``policy`` (several: ``policy DIR`` each): a trained residual policy (``training.ppo``
checkpoint, deterministic) acting in the same env, so its per-term sums are under the weights of
``--env-kwargs`` (the observation does not depend on them), not necessarily those it was trained
with: what a change of weights would have paid it; with sigma 0 among the stds also ``lost`` and
``won``, the fractions of scenarios where the baseline succeeds and the policy does not, and the
reverse, and ``lost_failed``, those of ``lost`` where the policy fails. ::

    python -m benchmarks.residual_noise --env SpaceArmResidual --sigmas 0 0.135 0.37 --episodes 128 --seed 0
    python -m benchmarks.residual_noise --env AUVArmResidual --sigmas 0 --policy benchmarks/policies/AUVArm
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys

import jax
import jax.numpy as jnp
import numpy as np

import envs
from training import evaluate as ev

LIMITS = ("attitude_error", "station_error")
"""The ``info`` metrics whose task limit (``env.max_<metric>``) :func:`episode_sums` names as a failure's cause."""


@functools.lru_cache(maxsize=8)
def rollout_fn(res_env):
    """``jit((states0, sigma) -> (info, actions, terminated))`` of the baseline plus noise of std
    ``sigma`` (traced: every std runs the one compiled rollout), noise seeded by each episode's key."""

    def run(states0, sigma):
        def act(s, k):
            noise = jax.random.normal(jax.random.fold_in(s.key, k), (res_env.action_size,), s.obs.dtype)
            return sigma.astype(s.obs.dtype) * noise

        return ev.episodes_fn(res_env, act)(states0)

    return jax.jit(run)


def noisy_rollout(res_env, states0, sigma: float):
    """Per-episode arrays (:func:`episode_sums`) of the baseline plus noise of std ``sigma``."""
    info, actions, term = jax.device_get(rollout_fn(res_env)(states0, jnp.asarray(sigma, jnp.float32)))
    return episode_sums(res_env, states0, info, actions, term)


def policy_rollout(res_env, states0, policy):
    """Per-episode arrays (:func:`episode_sums`) of ``policy(obs) -> residual action`` in ``res_env``."""
    if not hasattr(res_env, "augment"):
        raise ValueError(f"res_env must be a residual env (envs.residual), got {type(res_env).__name__}")
    info, actions, term = jax.device_get(jax.jit(ev.episodes_fn(res_env, lambda s, k: policy(s.obs)))(
        jax.vmap(res_env.augment)(states0)))
    return episode_sums(res_env, states0, info, actions, term)


def episode_sums(res_env, states0, info, actions, term):
    """Per-episode arrays: the task's metrics (``training.evaluate.episode_metrics``), the
    undiscounted return, each reward term's sum up to and including the first termination, the
    episode length and the failure's cause: ``failed_<metric>`` where ``info[<metric>]`` exceeded the
    task's limit ``max_<metric>`` (:data:`LIMITS`: attitude, station) on the failing step,
    ``failed_other`` for any other (a joint rate above ``max_joint_speed``, a non-finite state)."""
    task = res_env.env
    actions, term = np.asarray(actions), np.asarray(term)
    m = ev.episode_metrics(ev.task_name(task), task, states0, info, actions, term)
    # steps up to and including the first termination
    ended_before = np.concatenate([np.zeros_like(term[:, :1]), np.cumsum(term, 1)[:, :-1] > 0], 1)
    alive = ~ended_before
    out = {k: np.asarray(v, float) for k, v in m.items()}
    terms = [k for k in info if k.startswith("reward_")]
    out["return"] = sum((np.asarray(info[k]) * alive).sum(1) for k in terms)
    for k in terms:
        out[k] = (np.asarray(info[k]) * alive).sum(1)
    out["episode_length"] = alive.sum(1).astype(float)
    failed = term.any(1)
    first = np.argmax(term, 1)
    other = failed.copy()
    for metric in LIMITS:
        if metric in info and hasattr(task, f"max_{metric}"):
            at_end = np.take_along_axis(np.asarray(info[metric]), first[:, None], 1)[:, 0]
            cause = failed & (at_end > getattr(task, f"max_{metric}"))
            out[f"failed_{metric}"], other = cause.astype(float), other & ~cause
    out["failed_other"] = other.astype(float)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="SpaceArmResidual", choices=("SpaceArmResidual", "AUVArmResidual"))
    ap.add_argument("--env-kwargs", default="{}")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.135, 0.37])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wide", action="store_true")
    ap.add_argument("--policy", nargs="+", default=None, help="residual policies' checkpoint directories "
                    "(training.ppo --out): the row 'policy' (several: 'policy DIR'), acting in --env with --env-kwargs")
    ap.add_argument("--out", default=None, help="JSON file for the table")
    args = ap.parse_args(argv)
    res_env = envs.make_functional(args.env, **json.loads(args.env_kwargs))
    _, states0 = ev.scenario_states(res_env.env, args.episodes, args.seed, args.wide)
    rows, base = {}, None
    for sigma in args.sigmas:
        r = noisy_rollout(res_env, states0, sigma)
        if sigma == 0:
            base = {"success": r["success"].astype(bool)}
        rows[f"{sigma:g}"] = {k: float(np.mean(v)) for k, v in r.items()}
        print(f"sigma {sigma:g}: " + ", ".join(f"{k} {v:.4g}" for k, v in rows[f"{sigma:g}"].items()), flush=True)
    for path in args.policy or ():
        from training.ppo import load_config, load_policy

        cfg = load_config(path)
        if cfg.env != args.env:
            raise ValueError(f"--policy {path} was trained on {cfg.env}, not --env {args.env}")
        r = policy_rollout(res_env, states0, load_policy(path))
        name = "policy" if len(args.policy) == 1 else f"policy {path}"
        rows[name] = {k: float(np.mean(v)) for k, v in r.items()}
        if base is not None:  # per scenario against the baseline (sigma 0)
            rows[name]["lost"] = float(np.mean(base["success"] & ~r["success"].astype(bool)))
            rows[name]["won"] = float(np.mean(~base["success"] & r["success"].astype(bool)))
            rows[name]["lost_failed"] = float(np.mean(base["success"] & r["failed"].astype(bool)))
        print(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in rows[name].items()), flush=True)
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            task = res_env.env
            weights = {k: float(getattr(task, k)) for k in sorted(vars(task)) if k.startswith("w_")}
            json.dump(dict(command="python -m benchmarks.residual_noise " + " ".join(argv if argv is not None
                                                                                    else sys.argv[1:]),
                           machine=f"{platform.node()} {jax.devices()[0].device_kind}, load {os.getloadavg()}",
                           env=args.env, env_kwargs=args.env_kwargs, reward_weights=weights,
                           scale=res_env.scale.tolist(),
                           episodes=args.episodes, seed=args.seed, wide=args.wide, policy=args.policy,
                           rows=rows), f, indent=1)
    return rows


if __name__ == "__main__":
    main()
