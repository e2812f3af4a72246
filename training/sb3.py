"""Stable-Baselines3 PPO and SAC on the jaxvm tasks, through the SB3 VecEnv adapter ``envs.sb3``.

For users who live in SB3: the envs step on device as one batch (``envs.sb3.JaxvmVecEnv``), SB3's
torch networks train on the CPU. Observations (and, for PPO, rewards) are normalised with SB3's
``VecNormalize``; logs go to ``--out`` (``progress.csv``, TensorBoard when installed), the model to
``model.zip`` with ``vecnormalize.pkl``. ::

    python -m training.sb3 --env SpaceArm --algo PPO --total-steps 500000 --num-envs 16 --out runs/sb3_ppo
    python -m training.sb3 --env ShipArm --algo SAC --total-steps 200000 --num-envs 4 --out runs/sb3_sac

A run directory belongs to one run (``--overwrite`` deletes it first). After training the CLI
evaluates the deterministic policy (:func:`evaluate_run`, ``evaluation.json``) with SB3's own
``evaluate_policy`` and with the task's metrics (success, effort, ...) on seeded scenarios beside
the task's baselines. ``load_policy(out) -> callable(obs) -> action`` (deterministic, the
normalisation applied) and its jax-traceable form :func:`jax_policy` serve ``training.evaluate`` and
``training.compare``; :func:`ppo_kwargs` maps a ``training.ppo.PPOConfig`` to SB3's PPO.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from training import rundir

ALGOS = ("PPO", "SAC")


def _progress_callback(total: int, enabled: bool):
    from stable_baselines3.common.callbacks import BaseCallback

    from training import progress

    class Progress(BaseCallback):
        """Progress bar with the recent mean episode return."""

        def _on_training_start(self):
            self.bar, self.last = progress.bar(total, enabled), self.model.num_timesteps

        def _on_step(self):
            buf = self.model.ep_info_buffer
            text = f"return {np.mean([e['r'] for e in buf]):.3g}" if buf else ""
            self.bar.update(self.model.num_timesteps - self.last)
            self.bar.set_postfix_str(text)
            self.last = self.model.num_timesteps
            return True

        def _on_training_end(self):
            self.bar.close()

    return Progress()


RUN_FILES = ("progress.csv", "model.zip", "vecnormalize.pkl", "summary.json", "evaluation.json")
"""What an SB3 run directory holds (``--overwrite`` clears only a directory of these)."""


def make_vec_env(task, num_envs: int, seed: int = 0, normalize: bool = True, norm_reward: bool = True,
                 env_kwargs: dict | None = None):
    """``JaxvmVecEnv`` (a task name or a FunctionalEnv instance, built with ``env_kwargs``), seeded,
    optionally in ``VecNormalize``."""
    from stable_baselines3.common.vec_env import VecNormalize

    from envs.sb3 import JaxvmVecEnv

    vec = JaxvmVecEnv(task, num_envs=num_envs, **(env_kwargs or {}))
    vec.seed(seed)
    return VecNormalize(vec, norm_obs=True, norm_reward=norm_reward) if normalize else vec


def ppo_kwargs(config) -> dict:
    """SB3 ``PPO`` arguments for a ``training.ppo.PPOConfig``: the same rollout (``n_steps``), minibatch
    size (``num_envs * num_steps / num_minibatches``), epochs, learning rate (linearly annealed to 0
    when ``anneal_lr``, as ours), GAE, clipping, coefficients and network (separate tanh MLPs of
    ``hidden`` for the policy and the value, orthogonal weights, state-independent log std from
    ``init_log_std``). SB3 has no reward scale or value clip in units of ours: ``reward_scale`` must be 1."""
    import torch

    if config.reward_scale != 1.0:
        raise ValueError(f"PPOConfig.reward_scale must be 1 for SB3's PPO, got {config.reward_scale}")
    lr = config.learning_rate
    return dict(n_steps=config.num_steps, batch_size=config.batch_size // config.num_minibatches,
                n_epochs=config.update_epochs, learning_rate=(lambda progress: lr * progress) if config.anneal_lr
                else lr, gamma=config.gamma, gae_lambda=config.gae_lambda, clip_range=config.clip_eps,
                ent_coef=config.ent_coef, vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm,
                normalize_advantage=config.normalize_advantages,
                policy_kwargs=dict(net_arch=dict(pi=list(config.hidden), vf=list(config.hidden)),
                                   activation_fn=torch.nn.Tanh, log_std_init=config.init_log_std, ortho_init=True))


def prepare_run_dir(out, overwrite: bool) -> None:
    """``out`` for a new run: empty or new; with ``overwrite`` a directory of :data:`RUN_FILES` is cleared."""
    rundir.claim(out, RUN_FILES, overwrite, what="an SB3 run")


def train(task="SpaceArm", algo: str = "PPO", total_steps: int = 100_000, num_envs: int = 16, seed: int = 0,
          out: str | None = None, progress: bool = True, normalize: bool = True, log=print, norm_reward=None,
          env_kwargs: dict | None = None, overwrite: bool = False, curve: list | None = None, **algo_kwargs):
    """Train SB3 ``algo`` on ``task``; returns (model, summary dict). ``algo_kwargs`` go to the SB3 class;
    ``norm_reward`` (default: for PPO) normalises rewards in ``VecNormalize``; ``curve``, a list, gets
    ``{"env_steps", "wall_s", "episode_return"}`` after every rollout (mean of SB3's recent episodes)."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.logger import configure

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if total_steps < 1 or num_envs < 1:
        raise ValueError(f"total_steps and num_envs must be >= 1, got {total_steps}, {num_envs}")
    if out is not None:
        prepare_run_dir(out, overwrite)
    norm_reward = algo == "PPO" if norm_reward is None else bool(norm_reward)
    vec = make_vec_env(task, num_envs, seed, normalize, norm_reward, env_kwargs)
    cls = getattr(sb3, algo)
    model = cls("MlpPolicy", vec, seed=seed, device="cpu", verbose=0, **algo_kwargs)
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    if out is not None:
        model.set_logger(configure(out, formats))
    callbacks = [_progress_callback(total_steps, progress)]
    t0 = time.perf_counter()
    if curve is not None:
        callbacks.append(_curve_callback(curve, t0))
    model.learn(total_steps, callback=callbacks)
    wall = time.perf_counter() - t0
    episodes = list(model.ep_info_buffer)
    summary = dict(task=task if isinstance(task, str) else type(task).__name__, algo=algo,
                   env_kwargs=env_kwargs or {}, seed=seed, num_envs=num_envs, algo_kwargs=_jsonable(algo_kwargs),
                   env_steps=int(model.num_timesteps), wall_s=wall, env_steps_per_s=model.num_timesteps / wall,
                   recent_episode_return=float(np.mean([e["r"] for e in episodes])) if episodes else None,
                   episodes_in_buffer=len(episodes))
    log(f"{algo} on {summary['task']}: {model.num_timesteps} env steps in {wall:.1f} s "
        f"({summary['env_steps_per_s']:.3g} env-steps/s), recent episode return {summary['recent_episode_return']}")
    if out is not None:
        model.save(os.path.join(out, "model.zip"))
        if normalize:
            vec.save(os.path.join(out, "vecnormalize.pkl"))
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
    return model, summary


def _jsonable(value):
    """JSON text of SB3 arguments (a schedule or class by its name)."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    return getattr(value, "__name__", repr(value))


def _curve_callback(curve: list, t0: float):
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        """Appends the recent mean episode return after every rollout."""

        def _on_step(self):
            return True

        def _on_rollout_end(self):
            buf = self.model.ep_info_buffer
            if buf:
                curve.append(dict(env_steps=int(self.model.num_timesteps), wall_s=time.perf_counter() - t0,
                                  episode_return=float(np.mean([e["r"] for e in buf])),
                                  episode_length=float(np.mean([e["l"] for e in buf]))))

    return Curve()


def load_policy(path, task=None):
    """``callable(obs) -> action`` from an ``--out`` directory (deterministic; normalisation applied).

    ``task`` is not needed (kept for the signature of ``training.ppo.load_policy``'s callers): only the
    saved ``VecNormalize`` statistics are used.
    """
    import pickle

    import stable_baselines3 as sb3

    with open(os.path.join(path, "summary.json")) as f:
        summary = json.load(f)
    model = getattr(sb3, summary["algo"]).load(os.path.join(path, "model.zip"), device="cpu")
    norm_path = os.path.join(path, "vecnormalize.pkl")
    norm = None
    if os.path.exists(norm_path):
        with open(norm_path, "rb") as f:
            norm = pickle.load(f)  # VecNormalize without its venv: only its statistics are used

    def policy(obs):
        obs = np.asarray(obs, np.float32)
        if norm is not None:
            obs = norm.normalize_obs(obs)
        return model.predict(obs, deterministic=True)[0]

    return policy


def jax_policy(path, task=None):
    """:func:`load_policy` as a jax-traceable ``policy(obs) -> action`` (float32, one host call per
    batch through ``jax.pure_callback``), for ``training.evaluate`` and ``training.compare``."""
    import jax

    host = load_policy(path, task)

    def policy(obs):
        size = np.asarray(host(np.zeros((1,) + tuple(obs.shape[-1:]), np.float32))).shape[-1]
        shape = jax.ShapeDtypeStruct(tuple(obs.shape[:-1]) + (size,), np.float32)
        # under vmap the callback gets the batch (expand_dims) and returns one action per observation
        return jax.pure_callback(lambda o: np.asarray(host(o), np.float32).reshape(o.shape[:-1] + (size,)), shape,
                                 obs, vmap_method="expand_dims")

    return policy


def evaluate_run(path, episodes: int = 128, seed: int = 0, sb3_episodes: int = 64, baselines: bool = True) -> dict:
    """Evaluate a saved run: SB3's own ``evaluate_policy`` (deterministic, raw rewards, ``sb3_episodes``
    episodes on a ``JaxvmVecEnv`` seeded with ``seed``) and the task's metrics on ``episodes`` seeded
    scenarios (``training.compare.scenario_evaluation``), with ``baselines`` the task's baselines on
    the same scenarios beside them; writes ``evaluation.json``."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    from training.compare import baseline_evaluation, scenario_evaluation
    from training.ppo.config import PPOConfig

    with open(os.path.join(path, "summary.json")) as f:
        summary = json.load(f)
    model = getattr(sb3, summary["algo"]).load(os.path.join(path, "model.zip"), device="cpu")
    vec = make_vec_env(summary["task"], min(sb3_episodes, 16), seed, normalize=False,
                       env_kwargs=summary["env_kwargs"])
    norm_path = os.path.join(path, "vecnormalize.pkl")
    if os.path.exists(norm_path):
        vec = VecNormalize.load(norm_path, vec)
        vec.training, vec.norm_reward = False, False
    mean, std = evaluate_policy(model, vec, n_eval_episodes=sb3_episodes, deterministic=True)
    config = PPOConfig(env=summary["task"], env_kwargs=summary["env_kwargs"])
    result = dict(evaluate_policy=dict(mean_return=float(mean), std_return=float(std), episodes=sb3_episodes,
                                       seed=seed),
                  scenarios=scenario_evaluation(config, jax_policy(path), episodes, seed))
    if baselines:
        result["baselines"] = baseline_evaluation(config, episodes, seed)
    with open(os.path.join(path, "evaluation.json"), "w") as f:
        json.dump(result, f, indent=1)
    return result


def main(argv=None):
    from training.ppo.cli import bounded

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--env", default="SpaceArm", help="a task of envs.TASKS (SpaceArm, ShipArm, AUVArm, ...)")
    parser.add_argument("--algo", default="PPO", choices=ALGOS)
    parser.add_argument("--total-steps", type=bounded(int, 1), default=200_000)
    parser.add_argument("--num-envs", type=bounded(int, 1), default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-rate", type=bounded(float, 0.0, inclusive=False), default=3e-4)
    parser.add_argument("--gamma", type=bounded(float, 0.0, inclusive=False), default=0.99, help="in (0, 1]")
    parser.add_argument("--n-steps", type=bounded(int, 1), default=128, help="PPO: rollout length per env")
    parser.add_argument("--batch-size", type=bounded(int, 1), default=256)
    parser.add_argument("--n-epochs", type=bounded(int, 1), default=10, help="PPO: epochs per update")
    parser.add_argument("--learning-starts", type=bounded(int, 0), default=1000, help="SAC: steps before updates")
    parser.add_argument("--no-normalize", action="store_true")
    parser.add_argument("--hidden", type=bounded(int, 1), nargs="+", default=[64, 64],
                        help="hidden layer widths of the policy and of the value network")
    parser.add_argument("--log-std-init", type=float, default=0.0, help="initial log std of the Gaussian policy")
    parser.add_argument("--env-kwargs", default="{}", help="JSON object of the task's constructor arguments")
    parser.add_argument("--algo-kwargs", default="{}", help="JSON object of further SB3 constructor arguments")
    parser.add_argument("--eval-episodes", type=bounded(int, 1), default=128,
                        help="seeded scenarios of the final evaluation (evaluation.json)")
    parser.add_argument("--eval-seed", type=int, default=0, help="seed of the evaluation scenarios")
    parser.add_argument("--no-baselines", action="store_true", help="evaluate without the baselines' rows")
    parser.add_argument("--out", default="runs/sb3", help="run directory (a new one, or --overwrite)")
    parser.add_argument("--overwrite", action="store_true", help="delete the run in --out and start a new one")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.gamma > 1:
        parser.error(f"--gamma must be in (0, 1], got {args.gamma}")
    parsed = {}
    for flag in ("env_kwargs", "algo_kwargs"):
        text = getattr(args, flag)
        try:
            parsed[flag] = json.loads(text)
        except json.JSONDecodeError as e:
            parser.error(f"--{flag.replace('_', '-')} must be a JSON object, got {text!r} ({e})")
        if not isinstance(parsed[flag], dict):
            parser.error(f"--{flag.replace('_', '-')} must be a JSON object, got {text!r}")
    try:
        prepare_run_dir(args.out, args.overwrite)
    except ValueError as e:
        parser.error(str(e))
    kwargs = dict(learning_rate=args.learning_rate, gamma=args.gamma, batch_size=args.batch_size,
                  policy_kwargs=dict(net_arch=list(args.hidden), log_std_init=args.log_std_init))
    if args.algo == "PPO":
        kwargs.update(n_steps=args.n_steps, n_epochs=args.n_epochs)
        kwargs["policy_kwargs"]["net_arch"] = dict(pi=list(args.hidden), vf=list(args.hidden))
    else:
        kwargs.update(learning_starts=args.learning_starts)
    kwargs.update(parsed["algo_kwargs"])
    _, summary = train(args.env, args.algo, args.total_steps, args.num_envs, args.seed, args.out,
                       progress=not args.no_progress, normalize=not args.no_normalize,
                       env_kwargs=parsed["env_kwargs"], overwrite=True, **kwargs)
    evaluation = evaluate_run(args.out, args.eval_episodes, args.eval_seed, baselines=not args.no_baselines)
    row = evaluation["scenarios"]["metrics"]
    print(f"evaluate_policy: return {evaluation['evaluate_policy']['mean_return']:.4g} +- "
          f"{evaluation['evaluate_policy']['std_return']:.2g}; {args.eval_episodes} seeded scenarios: success "
          f"{100 * row['success']:.1f} %, effort {row['effort']:.4g}")
    print(f"wrote {args.out}/progress.csv, model.zip, summary.json, evaluation.json")
    return dict(summary, evaluation=evaluation)


if __name__ == "__main__":
    main()
