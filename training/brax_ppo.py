"""Brax's PPO (``brax.training.agents.ppo.train``) on a jaxvm task, set up as one :class:`PPOConfig`.

``train(config)`` trains Brax's own PPO on ``envs.brax_env.BraxEnv`` (the same functional task that
``training.ppo`` trains on, through Brax's ``wrap``: vmap, episode, auto-reset) with the settings of
``config`` mapped one to one where Brax has them (:func:`brax_kwargs`):

====================================  ==============================================================
``PPOConfig``                         Brax PPO
====================================  ==============================================================
``num_envs``, ``num_steps``           ``num_envs``, ``unroll_length`` (one unroll of every env per
                                      update: ``batch_size * num_minibatches = num_envs``)
``num_minibatches``, ``update_epochs``  ``num_minibatches``, ``num_updates_per_batch`` (same samples
                                      per minibatch, ``num_envs * num_steps / num_minibatches``)
``hidden``                            ``policy_hidden_layer_sizes`` and ``value_hidden_layer_sizes``
network                               tanh MLPs, a Gaussian (``distribution_type="normal"``) with a
                                      state-independent log std (``noise_std_type="log"``,
                                      ``init_noise_std = exp(init_log_std)``), orthogonal weights
                                      (sqrt 2, the mean layer 0.01) as ``training.ppo.networks``
``learning_rate``, ``gamma``, ...     ``learning_rate``, ``discounting``, ``gae_lambda``,
                                      ``clipping_epsilon``, ``entropy_cost``, ``vf_loss_coefficient``,
                                      ``max_grad_norm``, ``reward_scaling``, ``normalize_observations``,
                                      ``normalize_advantage``, ``seed``
``anneal_lr``                         not in Brax (constant rate): must be False (ValueError)
``vf_clip``                           not in Brax's default (no value clipping)
====================================  ==============================================================

Brax's time limit is its ``EpisodeWrapper``'s (``episode_length`` = the task's
``max_episode_steps``); its GAE drops the transition that hits it and bootstraps the one before
from the value of the last observation, where ``training.ppo`` bootstraps the final transition
from ``V(final obs)``. Brax's auto-reset restarts an env from its first state; ``training.ppo``
draws a new scenario.

Brax 0.14 calls ``jax.device_put_replicated``, which jax 0.10 no longer has; :func:`jax_compat`
adds it (a copy on each device, as the removed function made) when it is missing.
"""

from __future__ import annotations

import functools
import math
import time

import jax
import numpy as np

from training.ppo.config import PPOConfig


def device_put_replicated(x, devices):
    """``x`` (a pytree) copied once per device along a new leading axis, placed by ``jax.pmap`` itself
    (an identity), so its arrays are sharded as the outputs of Brax's pmapped functions are and the
    first call of each compiles once, not again on the second."""
    devices = list(devices)
    stacked = jax.tree.map(lambda a: np.stack([np.asarray(a)] * len(devices)), x)
    return jax.pmap(lambda t: t, devices=devices)(stacked)


def jax_compat() -> None:
    """Give jax the ``device_put_replicated`` that Brax 0.14's trainers call, where jax lacks it."""
    try:
        jax.device_put_replicated  # noqa: B018 - the attribute access is the check
    except AttributeError:
        jax.device_put_replicated = device_put_replicated


def network_factory(config: PPOConfig):
    """Brax's PPO networks of the size and kind of ``training.ppo.networks`` (see the module docstring)."""
    import flax.linen as nn
    from brax.training.agents.ppo import networks as ppo_networks

    ortho = jax.nn.initializers.orthogonal
    return functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=config.hidden,
        value_hidden_layer_sizes=config.hidden, activation=nn.tanh, distribution_type="normal",
        noise_std_type="log", init_noise_std=math.exp(config.init_log_std), state_dependent_std=False,
        policy_network_kernel_init_fn=ortho, policy_network_kernel_init_kwargs=dict(scale=math.sqrt(2.0)),
        value_network_kernel_init_fn=ortho, value_network_kernel_init_kwargs=dict(scale=math.sqrt(2.0)),
        mean_kernel_init_fn=ortho, mean_kernel_init_kwargs=dict(scale=0.01))


def brax_kwargs(config: PPOConfig, episode_length: int, num_logs: int = 20) -> dict:
    """Keyword arguments of ``brax.training.agents.ppo.train.train`` for ``config`` (module docstring);
    about ``num_logs`` points of the training curve over the run (evaluations are off: the curve is
    Brax's mean return of recent training episodes)."""
    if config.anneal_lr:
        raise ValueError("PPOConfig.anneal_lr must be False for Brax's PPO (it has no annealed learning rate)")
    if config.num_envs % config.num_minibatches:
        raise ValueError(f"PPOConfig.num_minibatches must divide PPOConfig.num_envs for Brax's PPO, got "
                         f"{config.num_minibatches} and {config.num_envs}")
    if int(num_logs) < 2:
        raise ValueError(f"num_logs must be >= 2, got {num_logs}")
    # Brax runs num_evals - 1 epochs of equal whole updates: as many as divide the iterations (at most
    # num_logs - 1), so that it takes exactly the config's env steps
    epochs = max(d for d in range(1, int(num_logs)) if config.num_iterations % d == 0)
    return dict(
        num_timesteps=config.num_iterations * config.batch_size, num_envs=config.num_envs,
        episode_length=int(episode_length), unroll_length=config.num_steps,
        batch_size=config.num_envs // config.num_minibatches, num_minibatches=config.num_minibatches,
        num_updates_per_batch=config.update_epochs, learning_rate=config.learning_rate,
        entropy_cost=config.ent_coef, discounting=config.gamma, gae_lambda=config.gae_lambda,
        clipping_epsilon=config.clip_eps, vf_loss_coefficient=config.vf_coef, max_grad_norm=config.max_grad_norm,
        reward_scaling=config.reward_scale, normalize_observations=config.normalize_obs,
        normalize_advantage=config.normalize_advantages, seed=config.seed, network_factory=network_factory(config),
        num_evals=epochs + 1, run_evals=False, log_training_metrics=True,
        training_metrics_steps=max(config.batch_size, config.num_iterations * config.batch_size // int(num_logs)))


def env_steps(kwargs: dict) -> int:
    """The env steps Brax's PPO takes for ``kwargs`` (it rounds ``num_timesteps`` up to whole updates
    in each of its ``num_evals - 1`` epochs)."""
    per_update = kwargs["batch_size"] * kwargs["num_minibatches"] * kwargs["unroll_length"]
    epochs = max(kwargs["num_evals"] - 1, 1)
    return epochs * math.ceil(kwargs["num_timesteps"] / (epochs * per_update)) * per_update


def train(config: PPOConfig, env=None, num_logs: int = 20, on_log=None, log=print):
    """Brax PPO on ``config``'s task; returns ``(policy, curve, summary)``.

    ``policy(obs) -> action`` is the deterministic policy (its mean, clipped to [-1, 1]); ``curve``
    a list of ``{"env_steps", "wall_s", "episode_return", ...}`` (Brax's mean return of the recent
    training episodes, wall-clock from the call, compiles included); ``on_log(curve)`` is called at
    every point. ``env``: a ``BraxEnv`` of the config's task (default: built from ``config``)."""
    import jax.numpy as jnp
    from brax.training.agents.ppo import train as brax_ppo

    from envs.brax_env import BraxEnv
    from training.ppo.config import config_env

    jax_compat()
    env = BraxEnv(config_env(config)) if env is None else env
    kwargs = brax_kwargs(config, env.episode_length, num_logs)
    curve = []
    t0 = time.perf_counter()

    def progress(num_steps, metrics):
        if "episode/sum_reward" not in metrics:
            return
        row = dict(env_steps=int(num_steps), wall_s=time.perf_counter() - t0,
                   episode_return=float(metrics["episode/sum_reward"]),
                   episode_length=float(metrics.get("episode/length", np.nan)))
        curve.append(row)
        log(f"brax ppo: {row['env_steps']} env steps, {row['wall_s']:.1f} s, return {row['episode_return']:.4g}")
        if on_log is not None:
            on_log(curve)

    make_policy, params, _ = brax_ppo.train(environment=env, progress_fn=progress, **kwargs)
    wall = time.perf_counter() - t0
    inference = make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(0)

    def policy(obs):
        return jnp.clip(inference(obs, key)[0], -1.0, 1.0)

    steps = env_steps(kwargs)
    summary = dict(trainer="brax", brax_kwargs={k: v for k, v in kwargs.items() if k != "network_factory"},
                   env_steps=steps, wall_s=wall, env_steps_per_s=steps / wall)
    return policy, curve, summary
