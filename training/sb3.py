"""Stable-Baselines3 PPO and SAC on the jaxvm tasks, through the SB3 VecEnv adapter ``envs.sb3``.

For users who live in SB3: the envs step on device as one batch (``envs.sb3.JaxvmVecEnv``), SB3's
torch networks train on the CPU. Observations (and, for PPO, rewards) are normalised with SB3's
``VecNormalize``; logs go to ``--out`` (``progress.csv``, TensorBoard when installed), the model to
``model.zip`` with ``vecnormalize.pkl``. ::

    python -m training.sb3 --env SpaceArm --algo PPO --total-steps 500000 --num-envs 16 --out runs/sb3_ppo
    python -m training.sb3 --env ShipArm --algo SAC --total-steps 200000 --num-envs 4 --out runs/sb3_sac

``load_policy(out) -> callable(obs) -> action`` (deterministic, the normalisation applied) serves
``training.evaluate`` as ``training.ppo.load_policy`` does.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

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


def make_vec_env(task, num_envs: int, seed: int = 0, normalize: bool = True, norm_reward: bool = True):
    """``JaxvmVecEnv`` (a task name or a FunctionalEnv instance), seeded, optionally in ``VecNormalize``."""
    from stable_baselines3.common.vec_env import VecNormalize

    from envs.sb3 import JaxvmVecEnv

    vec = JaxvmVecEnv(task, num_envs=num_envs)
    vec.seed(seed)
    return VecNormalize(vec, norm_obs=True, norm_reward=norm_reward) if normalize else vec


def train(task="SpaceArm", algo: str = "PPO", total_steps: int = 100_000, num_envs: int = 16, seed: int = 0,
          out: str | None = None, progress: bool = True, normalize: bool = True, log=print, **algo_kwargs):
    """Train SB3 ``algo`` on ``task``; returns (model, summary dict). ``algo_kwargs`` go to the SB3 class."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.logger import configure

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if total_steps < 1 or num_envs < 1:
        raise ValueError(f"total_steps and num_envs must be >= 1, got {total_steps}, {num_envs}")
    vec = make_vec_env(task, num_envs, seed, normalize, norm_reward=algo == "PPO")
    cls = getattr(sb3, algo)
    model = cls("MlpPolicy", vec, seed=seed, device="cpu", verbose=0, **algo_kwargs)
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    if out is not None:
        os.makedirs(out, exist_ok=True)
        model.set_logger(configure(out, formats))
    t0 = time.perf_counter()
    model.learn(total_steps, callback=_progress_callback(total_steps, progress))
    wall = time.perf_counter() - t0
    episodes = list(model.ep_info_buffer)
    summary = dict(task=task if isinstance(task, str) else type(task).__name__, algo=algo,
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


def load_policy(path, task=None):
    """``callable(obs) -> action`` from an ``--out`` directory (deterministic; normalisation applied).

    ``task`` (name or instance) is only needed to rebuild ``VecNormalize`` when it was used.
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
    parser.add_argument("--algo-kwargs", default="{}", help="JSON object of further SB3 constructor arguments")
    parser.add_argument("--out", default="runs/sb3")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.gamma > 1:
        parser.error(f"--gamma must be in (0, 1], got {args.gamma}")
    try:
        extra = json.loads(args.algo_kwargs)
    except json.JSONDecodeError as e:
        parser.error(f"--algo-kwargs must be a JSON object, got {args.algo_kwargs!r} ({e})")
    if not isinstance(extra, dict):
        parser.error(f"--algo-kwargs must be a JSON object, got {args.algo_kwargs!r}")
    kwargs = dict(learning_rate=args.learning_rate, gamma=args.gamma, batch_size=args.batch_size)
    if args.algo == "PPO":
        kwargs.update(n_steps=args.n_steps, n_epochs=args.n_epochs)
    else:
        kwargs.update(learning_starts=args.learning_starts)
    kwargs.update(extra)
    _, summary = train(args.env, args.algo, args.total_steps, args.num_envs, args.seed, args.out,
                       progress=not args.no_progress, normalize=not args.no_normalize, **kwargs)
    print(f"wrote {args.out}/progress.csv, model.zip, summary.json")
    return summary


if __name__ == "__main__":
    main()
