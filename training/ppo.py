"""PPO in JAX: rollouts and updates fused into one jitted loop (in the manner of PureJaxRL / Brax).

One training iteration is a pure function ``runner -> (runner, metrics)``:

1. **Rollout**: ``lax.scan`` over ``num_steps`` steps of ``num_envs`` vmapped functional envs
   (``envs.core.FunctionalEnv``), Gaussian policy, automatic reset on device; the value of the
   final observation of a time-limited (truncated) episode is kept for bootstrapping.
2. **Running observation normalisation** (Chan et al.'s parallel mean/variance update) with the
   rollout's observations, before the update (as Brax does).
3. **GAE** (Schulman et al. 2016) with truncation bootstrapping.
4. **Clipped PPO objective** (Schulman et al. 2017) + clipped value loss + entropy bonus, Adam with
   global-norm gradient clipping and a linearly annealed learning rate, ``update_epochs`` passes of
   ``num_minibatches`` minibatches.

All randomness is per environment (each env owns a PRNG key) and minibatch ``m`` takes the same
share of time steps from every env, so the iteration gives the same result when the env axis is
sharded over devices: ``training.distributed`` runs the same function under ``shard_map`` with
``axis_name="data"`` (means become ``lax.pmean``, gradients are averaged across devices).

CLI (progress bar, CSV log, plot, orbax checkpoints and resume, env-steps/s and wall-clock)::

    python -m training.ppo --env SpaceArm --total-steps 2000000 --num-envs 512 --out runs/space

``load_policy(path)`` returns ``policy(obs) -> action`` (deterministic mean, in [-1, 1]) for
``training.evaluate``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import os
import sys
import time
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.wrappers import AutoReset, AutoresetMode


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters. One iteration collects ``num_envs * num_steps`` env steps."""

    env: str = "SpaceArm"
    env_kwargs: str = "{}"  # JSON dict of task constructor arguments, e.g. '{"prediction": "oracle"}'
    residual: str = "none"  # "torque" / "reference" / "rate": correct ShipArm's compensating controller
    # (training.residual)
    residual_scale: tuple[float, ...] = (0.5,)  # residual per unit action, one or per channel (normalised
    # torque, m and rad of the reference, or m/s and rad/s of its shift)
    residual_fade: float = 1.0  # reference and rate residuals: the shift fades out over these seconds before the window
    total_steps: int = 2_000_000
    num_envs: int = 256
    num_steps: int = 64  # rollout length per env and iteration
    num_minibatches: int = 8  # must divide num_steps (each minibatch takes num_steps/M steps of every env)
    update_epochs: int = 4
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_clip: float = 10.0  # clip range of the value update (in units of the scaled return)
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 1.0
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -0.5
    normalize_obs: bool = True
    normalize_advantages: bool = True
    seed: int = 0
    iterations_per_call: int = 1  # iterations fused into one jitted call between host-side logs

    def __post_init__(self):
        for name in ("total_steps", "num_envs", "num_steps", "num_minibatches", "update_epochs",
                     "iterations_per_call"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.num_steps % self.num_minibatches:
            raise ValueError(f"PPOConfig.num_minibatches={self.num_minibatches} must divide "
                             f"num_steps={self.num_steps}")
        from training.residual import KINDS

        if self.residual not in KINDS:
            raise ValueError(f"PPOConfig.residual must be one of {KINDS}, got {self.residual!r}")
        for name in ("learning_rate", "gamma", "gae_lambda", "clip_eps", "max_grad_norm", "reward_scale"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PPOConfig.{name} must be positive and finite, got {v}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        scale = np.atleast_1d(np.asarray(self.residual_scale, float))
        if scale.ndim != 1 or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(f"PPOConfig.residual_scale must be positive and finite, got {self.residual_scale}")
        object.__setattr__(self, "residual_scale", tuple(float(x) for x in scale))

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_iterations(self) -> int:
        """``total_steps / batch_size``, rounded up to whole jitted calls (no recompile for a remainder)."""
        n, k = max(1, self.total_steps // self.batch_size), self.iterations_per_call
        return -(-n // k) * k


def make_env(name: str, env_kwargs: str | dict = "{}", residual: str = "none", residual_scale=0.5,
             residual_fade: float = 1.0):
    """The functional env of task ``name`` (``SpaceArm``, ``ShipArm``, ``AUVArm``: ``envs.TASKS``)
    built with ``env_kwargs`` (a dict or its JSON); ``residual`` wraps it in
    :class:`training.residual.ResidualEnv` (the action corrects the baseline controller)."""
    import envs
    from training import residual as residual_lib

    kwargs = json.loads(env_kwargs) if isinstance(env_kwargs, str) else dict(env_kwargs)
    if not isinstance(kwargs, dict):
        raise ValueError(f"env_kwargs must be a JSON object, got {env_kwargs!r}")
    return residual_lib.wrap(envs.make_functional(name, **kwargs), residual, residual_scale, residual_fade)


def config_env(config: PPOConfig):
    """The (possibly residual) env a PPOConfig trains on."""
    return make_env(config.env, config.env_kwargs, config.residual, config.residual_scale, config.residual_fade)


# ----------------------------------------------------------------------------- networks


class ActorCritic(nn.Module):
    """Separate tanh MLPs for the Gaussian policy mean and the value; state-independent log std."""

    action_size: int
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, x):
        ortho = nn.initializers.orthogonal
        a, c = x, x
        for h in self.hidden:
            a = jnp.tanh(nn.Dense(h, kernel_init=ortho(np.sqrt(2)))(a))
            c = jnp.tanh(nn.Dense(h, kernel_init=ortho(np.sqrt(2)))(c))
        mean = nn.Dense(self.action_size, kernel_init=ortho(0.01))(a)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        value = nn.Dense(1, kernel_init=ortho(1.0))(c)[..., 0]
        return mean, jnp.broadcast_to(log_std, mean.shape), value


def gaussian_log_prob(mean, log_std, x):
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e), -1)


# ----------------------------------------------------------------------------- observation statistics


class RunningStats(NamedTuple):
    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_stats(size: int) -> RunningStats:
    return RunningStats(jnp.zeros(size, jnp.float32), jnp.ones(size, jnp.float32), jnp.zeros((), jnp.float32))


def _mean(x, axis_name=None, axis=None):
    """Mean over ``axis``, then over the devices of ``axis_name`` (equal shard sizes)."""
    m = jnp.mean(x, axis=axis)
    return m if axis_name is None else jax.lax.pmean(m, axis_name)


def update_stats(stats: RunningStats, x, axis_name=None) -> RunningStats:
    """Fold a batch ``x`` (N, d) into the running mean/variance (Chan et al.'s parallel update)."""
    x = x.reshape(-1, x.shape[-1])
    n = x.shape[0] * (1 if axis_name is None else jax.lax.psum(1, axis_name))
    bmean = _mean(x, axis_name, 0)
    bvar = jnp.maximum(_mean(jnp.square(x - bmean), axis_name, 0), 0.0)
    total = stats.count + n
    delta = bmean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + bvar * n + jnp.square(delta) * stats.count * n / total
    return RunningStats(mean, m2 / total, total)


def normalize(stats: RunningStats, obs, enabled: bool = True):
    obs = jnp.nan_to_num(jnp.asarray(obs, jnp.float32), nan=0.0, posinf=1e6, neginf=-1e6)
    if not enabled:
        return obs
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + 1e-8), -10.0, 10.0)


# ----------------------------------------------------------------------------- runner state


class RunnerState(NamedTuple):
    """Everything a training run carries; leaves of the per-env fields have a leading num_envs axis."""

    params: Any
    opt_state: Any
    obs_stats: RunningStats
    iteration: jax.Array  # () int32, completed iterations
    env_state: Any  # envs.wrappers.VecState: the batched envs with their autoreset bookkeeping
    rng: jax.Array  # (num_envs, 2) uint32, one policy-sampling key per env


# Which RunnerState fields are split over the env axis (training.distributed shards these).
PER_ENV_FIELDS = ("env_state", "rng")


class Transition(NamedTuple):
    obs: jax.Array  # raw observation the action was taken from
    action: jax.Array  # unclipped Gaussian sample
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array  # episode ended at this transition (terminated or truncated)
    terminated: jax.Array
    final_value: jax.Array  # V(final obs) of the ended episode, for truncation bootstrapping
    ep_return: jax.Array  # return of the episode that ended here (0 elsewhere)
    ep_length: jax.Array


def network(config: PPOConfig, action_size: int) -> ActorCritic:
    return ActorCritic(action_size, config.hidden, config.init_log_std)


def optimizer(config: PPOConfig):
    steps_per_iter = config.update_epochs * config.num_minibatches
    lr = (optax.linear_schedule(config.learning_rate, 0.0, config.num_iterations * steps_per_iter)
          if config.anneal_lr else config.learning_rate)
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr, eps=1e-5))


def _reset_one(env, key):
    k_reset, k_params = jax.random.split(key)
    return env.reset(k_reset, env.sample_params(k_params, env.default_params()))


def autoreset(env) -> AutoReset:
    """SAME_STEP autoreset: an ended episode's final obs stays available for bootstrapping."""
    return AutoReset(env, AutoresetMode.SAME_STEP)


def init_runner(config: PPOConfig, env, compiler_options: dict | None = None) -> RunnerState:
    """Fresh network, optimiser, statistics and ``num_envs`` reset envs, all from ``config.seed`` (jitted;
    ``compiler_options`` go to ``jax.jit``, e.g. ``{"xla_backend_optimization_level": 0}``)."""
    return jax.jit(functools.partial(_init_runner, config, env), compiler_options=compiler_options)()


def _init_runner(config: PPOConfig, env) -> RunnerState:
    key = jax.random.PRNGKey(config.seed)
    k_net, k_env, k_rng = jax.random.split(key, 3)
    params = network(config, env.action_size).init(k_net, jnp.zeros((env.observation_size,), jnp.float32))
    env_state, _ = autoreset(env).init(k_env, config.num_envs)
    return RunnerState(
        params=params,
        opt_state=optimizer(config).init(params),
        obs_stats=init_stats(env.observation_size),
        iteration=jnp.zeros((), jnp.int32),
        env_state=env_state,
        rng=jax.random.split(k_rng, config.num_envs),
    )


# ----------------------------------------------------------------------------- rollout


def make_rollout(config: PPOConfig, env):
    """``runner -> (runner, Transition with leaves (num_steps, num_envs, ...))``; pure, per-env random."""
    net = network(config, env.action_size)
    wrapper = autoreset(env)

    def rollout(runner: RunnerState):
        keys = jax.vmap(lambda k: jax.random.split(k, config.num_steps + 1))(runner.rng)  # (E, T+1, 2)
        step_keys = jnp.swapaxes(keys[:, 1:], 0, 1)

        def one_step(vs, key_t):
            obs = jnp.asarray(vs.env.obs, jnp.float32)
            mean, log_std, value = net.apply(runner.params, normalize(runner.obs_stats, obs, config.normalize_obs))
            noise = jax.vmap(lambda k: jax.random.normal(k, (env.action_size,), jnp.float32))(key_t)
            action = mean + jnp.exp(log_std) * noise
            vs, out = wrapper.step(vs, jnp.clip(action, -1.0, 1.0))
            reward = jnp.nan_to_num(jnp.asarray(out.reward, jnp.float32), nan=0.0, posinf=0.0, neginf=0.0)
            terminated = jnp.asarray(out.terminated, bool)
            done = terminated | jnp.asarray(out.truncated, bool)
            final_obs = normalize(runner.obs_stats, out.info["final_obs"], config.normalize_obs)
            _, _, final_value = net.apply(runner.params, final_obs)
            episode = out.info["episode"]
            tr = Transition(obs, action, gaussian_log_prob(mean, log_std, action), value, reward, done, terminated,
                            final_value, jnp.nan_to_num(jnp.asarray(episode["r"], jnp.float32)), episode["l"])
            return vs, tr

        env_state, traj = jax.lax.scan(one_step, runner.env_state, step_keys)
        return runner._replace(env_state=env_state, rng=keys[:, 0]), traj

    return rollout


def gae(traj: Transition, last_value, gamma: float, lam: float):
    """Generalised advantage estimates and returns (time-major); truncated episodes bootstrap V(final obs)."""
    next_value = jnp.concatenate([traj.value[1:], last_value[None]], 0)
    next_value = jnp.where(traj.done, jnp.where(traj.terminated, 0.0, traj.final_value), next_value)
    delta = traj.reward + gamma * next_value - traj.value
    not_done = 1.0 - traj.done.astype(jnp.float32)

    def back(acc, x):
        d, nd = x
        acc = d + gamma * lam * nd * acc
        return acc, acc

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (delta, not_done), reverse=True)
    return adv, adv + traj.value


# ----------------------------------------------------------------------------- update


def ppo_loss(params, apply_fn, config: PPOConfig, stats, mb, axis_name=None):
    """Clipped surrogate + clipped value loss - entropy bonus over one minibatch (means over devices)."""
    obs, action, old_logp, old_value, adv, ret = mb
    mean, log_std, value = apply_fn(params, normalize(stats, obs, config.normalize_obs))
    logp = gaussian_log_prob(mean, log_std, action)
    ratio = jnp.exp(logp - old_logp)
    if config.normalize_advantages:
        m = _mean(adv, axis_name)
        std = jnp.sqrt(jnp.maximum(_mean(jnp.square(adv), axis_name) - m * m, 0.0))
        adv = (adv - m) / (std + 1e-8)
    pg = -_mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - config.clip_eps, 1 + config.clip_eps) * adv), axis_name)
    v_clipped = old_value + jnp.clip(value - old_value, -config.vf_clip, config.vf_clip)
    vf = 0.5 * _mean(jnp.maximum(jnp.square(value - ret), jnp.square(v_clipped - ret)), axis_name)
    ent = _mean(gaussian_entropy(log_std), axis_name)
    total = pg + config.vf_coef * vf - config.ent_coef * ent
    aux = dict(policy_loss=pg, value_loss=vf, entropy=ent,
               approx_kl=_mean((ratio - 1) - jnp.log(ratio), axis_name),
               clip_frac=_mean((jnp.abs(ratio - 1) > config.clip_eps).astype(jnp.float32), axis_name))
    return total, aux


def make_iteration(config: PPOConfig, env, axis_name: str | None = None):
    """One PPO iteration ``runner -> (runner, metrics)``; with ``axis_name`` it runs under shard_map."""
    net = network(config, env.action_size)
    tx = optimizer(config)
    rollout = make_rollout(config, env)
    T, M = config.num_steps, config.num_minibatches
    grad_fn = jax.grad(ppo_loss, has_aux=True)

    def iteration(runner: RunnerState):
        runner, traj = rollout(runner)
        rng, k_upd = jnp.moveaxis(jax.vmap(jax.random.split)(runner.rng), 1, 0)
        runner = runner._replace(rng=rng)
        _, _, last_value = net.apply(runner.params, normalize(runner.obs_stats, runner.env_state.env.obs,
                                                              config.normalize_obs))
        # the value network predicts returns of the scaled reward
        adv, ret = gae(traj._replace(reward=traj.reward * config.reward_scale), last_value, config.gamma,
                       config.gae_lambda)
        stats = update_stats(runner.obs_stats, traj.obs, axis_name) if config.normalize_obs else runner.obs_stats
        batch = (traj.obs, traj.action, traj.log_prob, traj.value, adv, ret)

        def epoch(carry, keys):  # keys (E, 2): one permutation of the time steps per env
            params, opt_state = carry
            perm = jax.vmap(lambda k: jax.random.permutation(k, T))(keys).T  # (T, E)

            def shuffle(x):
                idx = perm.reshape(perm.shape + (1,) * (x.ndim - 2))
                return jnp.take_along_axis(x, idx, axis=0).reshape((M, T // M) + x.shape[1:])

            def minibatch(carry, mb):
                params, opt_state = carry
                grads, aux = grad_fn(params, net.apply, config, stats, mb, axis_name)
                if axis_name is not None:
                    grads = jax.lax.pmean(grads, axis_name)
                updates, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), aux

            return jax.lax.scan(minibatch, (params, opt_state), jax.tree_util.tree_map(shuffle, batch))

        upd_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, config.update_epochs))(k_upd), 0, 1)
        (params, opt_state), aux = jax.lax.scan(epoch, (runner.params, runner.opt_state), upd_keys)
        runner = runner._replace(params=params, opt_state=opt_state, obs_stats=stats, iteration=runner.iteration + 1)

        psum = (lambda x: x) if axis_name is None else functools.partial(jax.lax.psum, axis_name=axis_name)
        episodes = psum(jnp.sum(traj.done.astype(jnp.float32)))
        metrics = {k: jnp.mean(v) for k, v in aux.items()}
        metrics.update(
            episodes=episodes,
            episode_return=psum(jnp.sum(traj.ep_return)) / jnp.maximum(episodes, 1.0),
            episode_length=psum(jnp.sum(traj.ep_length).astype(jnp.float32)) / jnp.maximum(episodes, 1.0),
            step_reward=_mean(traj.reward, axis_name),
            value=_mean(traj.value, axis_name),
        )
        return runner, metrics

    return iteration


def make_chunk(config: PPOConfig, env, n: int, axis_name: str | None = None):
    """``n`` iterations fused by ``lax.scan`` (not jitted: the caller jits or shard_maps it)."""
    it = make_iteration(config, env, axis_name)
    return lambda runner: jax.lax.scan(lambda r, _: it(r), runner, None, length=n)


# ----------------------------------------------------------------------------- policy and evaluation


def policy_action(config: PPOConfig, action_size: int, params, obs_stats, obs, key=None):
    """Action in [-1, 1] of the policy: its mean, or a Gaussian sample when ``key`` is given."""
    mean, log_std, _ = network(config, action_size).apply(params, normalize(obs_stats, obs, config.normalize_obs))
    if key is not None:
        mean = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.clip(mean, -1.0, 1.0)


def make_policy(config: PPOConfig, action_size: int, params, obs_stats, deterministic: bool = True):
    """``policy(obs[, key]) -> action`` in [-1, 1] (batched or single obs), jitted."""

    @jax.jit
    def policy(obs, key=None):
        return policy_action(config, action_size, params, obs_stats, obs, None if deterministic else key)

    return policy


def make_evaluator(config: PPOConfig, env, num_episodes: int = 16, compiler_options: dict | None = None):
    """Jitted ``(params, obs_stats, key) -> mean return`` of the deterministic policy (one compile)."""

    @functools.partial(jax.jit, compiler_options=compiler_options)
    def run(params, obs_stats, key):
        policy = functools.partial(policy_action, config, env.action_size, params, obs_stats)
        return evaluate(env, policy, key, num_episodes)

    return run


def evaluate(env, policy, key, num_episodes: int = 16, params=None):
    """Mean undiscounted return of ``policy`` over ``num_episodes`` full episodes (vmapped, scanned)."""

    def episode(k):
        state = _reset_one(env, k) if params is None else env.reset(k, params)

        def body(carry, _):
            s, ret, alive = carry
            s = env.step(s, policy(s.obs))
            ret = ret + jnp.where(alive, jnp.nan_to_num(s.reward), 0.0)
            return (s, ret, alive & ~(s.terminated | s.truncated)), None

        (_, ret, _), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32), jnp.asarray(True)), None,
                                      length=env.max_episode_steps)
        return ret

    return jnp.mean(jax.vmap(episode)(jax.random.split(key, num_episodes)))


# ----------------------------------------------------------------------------- checkpoints (orbax)


def _manager(directory, create=True):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=3, create=create)
    return ocp.CheckpointManager(os.path.abspath(os.fspath(directory)), options=options)


def _config_json(config: PPOConfig, env) -> dict:
    return dict(dataclasses.asdict(config), observation_size=int(env.observation_size),
                action_size=int(env.action_size))


def to_host(tree):
    """Host (numpy) copy of a pytree whose arrays may be sharded over several hosts."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def save_checkpoint(directory, runner: RunnerState, config: PPOConfig, env):
    """Save the full runner state (for resume), the policy (for ``load_policy``) and the config."""
    import orbax.checkpoint as ocp

    runner = to_host(runner)
    policy = {"params": runner.params, "obs_stats": runner.obs_stats._asdict()}
    with _manager(directory) as mgr:
        mgr.save(int(runner.iteration), args=ocp.args.Composite(
            state=ocp.args.StandardSave(runner), policy=ocp.args.StandardSave(policy),
            config=ocp.args.JsonSave(_config_json(config, env))), force=True)
        mgr.wait_until_finished()


def latest_step(directory):
    if not os.path.isdir(os.fspath(directory)):
        return None
    with _manager(directory, create=False) as mgr:
        return mgr.latest_step()


def restore_runner(directory, target: RunnerState, step=None) -> RunnerState:
    """Restore the full runner state saved by :func:`save_checkpoint` into ``target``'s structure."""
    import orbax.checkpoint as ocp

    with _manager(directory, create=False) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise ValueError(f"no checkpoint in {directory}")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, target)
        out = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
    # uncommitted arrays, like a fresh init's: committed ones would make the jitted chunk recompile
    return jax.tree_util.tree_map(jnp.asarray, jax.device_get(out.state))


def _checkpoint_dir(path):
    directory = os.fspath(path)
    inner = os.path.join(directory, "checkpoints")
    return inner if os.path.isdir(inner) else directory


def _restore_config(mgr, step, path):
    import orbax.checkpoint as ocp

    step = mgr.latest_step() if step is None else step
    if step is None:
        raise ValueError(f"no checkpoint in {path}")
    meta = mgr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore())).config
    fields = {f.name for f in dataclasses.fields(PPOConfig)}
    return step, meta, PPOConfig(**{k: v for k, v in meta.items() if k in fields})


def load_config(path, step=None) -> PPOConfig:
    """The PPOConfig saved with a checkpoint (``--out`` dir or its ``checkpoints``)."""
    with _manager(_checkpoint_dir(path), create=False) as mgr:
        return _restore_config(mgr, step, path)[2]


def load_policy(path, step=None, deterministic: bool = True):
    """``callable(obs) -> action`` from a checkpoint directory (``--out`` dir or its ``checkpoints``).
    For a residual policy (``config.residual``) this is the residual action: see
    :func:`training.residual.ResidualEnv.task_action` and :func:`load_config`."""
    import orbax.checkpoint as ocp

    with _manager(_checkpoint_dir(path), create=False) as mgr:
        step, meta, config = _restore_config(mgr, step, path)
        net = network(config, meta["action_size"])
        size = meta["observation_size"]
        abstract = jax.eval_shape(lambda: {"params": net.init(jax.random.PRNGKey(0), jnp.zeros(size, jnp.float32)),
                                           "obs_stats": init_stats(size)._asdict()})
        pol = mgr.restore(step, args=ocp.args.Composite(policy=ocp.args.StandardRestore(abstract))).policy
    return make_policy(config, meta["action_size"], pol["params"], RunningStats(**pol["obs_stats"]), deterministic)


# ----------------------------------------------------------------------------- host loop


class _Progress:
    """tqdm when installed, else a one-line text bar on stderr."""

    def __init__(self, total, enabled=True):
        self.total, self.n, self.enabled, self.bar = total, 0, enabled, None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, n, text=""):
        self.n += n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(n)
            self.bar.set_postfix_str(text)
        else:
            frac = self.n / max(self.total, 1)
            sys.stderr.write(f"\r[{'#' * int(30 * frac):<30}] {self.n:>10d}/{self.total} {text}")
            sys.stderr.flush()

    def close(self):
        if self.bar is not None:
            self.bar.close()
        elif self.enabled:
            sys.stderr.write("\n")


CSV_FIELDS = ("iteration", "env_steps", "wall_s", "env_steps_per_s", "episodes", "episode_return",
              "episode_length", "step_reward", "value", "policy_loss", "value_loss", "entropy", "approx_kl",
              "clip_frac")


def train(config: PPOConfig, env=None, out=None, resume: bool = False, checkpoint_every: int = 0,
          progress: bool = True, runner: RunnerState | None = None, chunk_fn=None, place=None,
          log=print, max_wall_s: float | None = None):
    """Run PPO for ``config.num_iterations`` iterations; returns (runner, history of metric dicts).

    ``out``: directory for ``log.csv``, ``checkpoints/`` and ``training.png``. ``resume`` restores the
    latest checkpoint in ``out`` and continues from its iteration. ``checkpoint_every`` (iterations,
    0 = only at the end). ``chunk_fn(n)`` / ``place(runner)`` let ``training.distributed`` substitute
    a sharded chunk and placement; by default a jitted single-device chunk. ``max_wall_s`` stops
    after the first jitted call that ends past that many seconds (a wall-clock budget; the learning
    rate schedule still follows ``config.total_steps``).
    """
    env = config_env(config) if env is None else env
    if runner is None:
        runner = init_runner(config, env)
    ckpt_dir = None if out is None else os.path.join(os.fspath(out), "checkpoints")
    if resume and ckpt_dir is not None and latest_step(ckpt_dir) is not None:
        runner = restore_runner(ckpt_dir, runner)
        log(f"resumed from {ckpt_dir} at iteration {int(runner.iteration)}")
    place = place or (lambda r: r)
    runner = place(runner)
    if chunk_fn is None:
        chunk_fn = functools.lru_cache(lambda n: jax.jit(make_chunk(config, env, n)))

    start = int(runner.iteration)
    todo = config.num_iterations - start
    history, writer, csv_file = [], None, None
    if out is not None:
        os.makedirs(out, exist_ok=True)
        path = os.path.join(out, "log.csv")
        append = resume and start > 0 and os.path.exists(path)
        csv_file = open(path, "a" if append else "w", newline="")
        writer = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if not append:
            writer.writeheader()
    bar = _Progress(todo * config.batch_size, progress)
    t0 = time.perf_counter()
    t_first = None
    done = 0
    try:
        while done < todo:
            n = min(config.iterations_per_call, todo - done)
            t_call = time.perf_counter()
            runner, metrics = chunk_fn(n)(runner)
            metrics = jax.device_get(metrics)  # the only host transfer: once per chunk
            now = time.perf_counter()
            if t_first is None:
                t_first = now - t_call  # includes compilation
            for i in range(n):
                row = {k: float(v[i]) for k, v in metrics.items()}
                row.update(iteration=start + done + i + 1, env_steps=(start + done + i + 1) * config.batch_size,
                           wall_s=now - t0)
                row["env_steps_per_s"] = n * config.batch_size / max(now - t_call, 1e-9)
                history.append(row)
                if writer is not None:
                    writer.writerow(row)
            done += n
            if csv_file is not None:
                csv_file.flush()
            last = history[-1]
            bar.update(n * config.batch_size, f"return {last['episode_return']:.3g} sps {last['env_steps_per_s']:.3g}")
            if ckpt_dir is not None and checkpoint_every and (start + done) % checkpoint_every == 0:
                save_checkpoint(ckpt_dir, runner, config, env)
            if max_wall_s is not None and now - t0 > max_wall_s and done < todo:
                log(f"stopping at iteration {start + done} of {config.num_iterations}: wall-clock budget "
                    f"{max_wall_s:g} s spent")
                todo = done
        if ckpt_dir is not None and done and not (checkpoint_every and (start + done) % checkpoint_every == 0):
            save_checkpoint(ckpt_dir, runner, config, env)
    finally:
        bar.close()
        if csv_file is not None:
            csv_file.close()
    wall = time.perf_counter() - t0
    if todo > 0:
        steady = (wall - t_first) if todo > config.iterations_per_call else wall
        steady_steps = (todo - min(config.iterations_per_call, todo)) * config.batch_size
        log(f"{todo * config.batch_size} env steps in {wall:.1f} s wall-clock (first call incl. compile "
            f"{t_first:.1f} s); {todo * config.batch_size / wall:.3g} env-steps/s overall"
            + (f", {steady_steps / steady:.3g} env-steps/s after compile" if steady_steps else ""))
    return runner, history


def steady_rate(history, iterations_per_call: int):
    """Env-steps/s after the first jitted call (which includes the compilation); None if only one call."""
    if len(history) <= iterations_per_call:
        return None
    first, last = history[iterations_per_call - 1], history[-1]
    return (last["env_steps"] - first["env_steps"]) / max(last["wall_s"] - first["wall_s"], 1e-9)


def plot_history(history, path, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["env_steps"] for h in history]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
    ax[0].plot(steps, [h["episode_return"] for h in history])
    ax[0].set_ylabel("episode return")
    ax[1].plot(steps, [h["value_loss"] for h in history])
    ax[1].set_ylabel("value loss")
    ax[1].set_yscale("log")
    ax[2].plot(steps, [h["entropy"] for h in history])
    ax[2].set_ylabel("policy entropy")
    for a in ax:
        a.set_xlabel("env steps")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def record_video(task, policy, path, seed: int = 0, env_kwargs: str | dict = "{}"):
    """Render one evaluation episode of ``policy`` to ``path`` (.gif/.mp4) with ``envs.render``
    (MuJoCo's headless renderer) in ``jaxvm/<task>-v0``, or in a functional env instance such as a
    residual env (``envs.gym_env.JaxvmEnv(task)``); returns (return, frames), or None (with the
    reason printed) when no OpenGL backend is available."""
    import gymnasium as gym

    import envs  # noqa: F401 - registers jaxvm/*
    from envs.gym_env import JaxvmEnv
    from envs.render import record_episode

    try:
        if isinstance(task, str):
            kwargs = json.loads(env_kwargs) if isinstance(env_kwargs, str) else dict(env_kwargs)
            env = gym.make(f"jaxvm/{task}-v0", render_mode="rgb_array", **kwargs)
        else:
            env = JaxvmEnv(task, render_mode="rgb_array")
    except Exception as e:  # noqa: BLE001 - rendering is optional
        print(f"no video: {e}")
        return None
    try:
        return record_episode(env, lambda obs: np.asarray(policy(jnp.asarray(obs))), path, seed=seed)
    except Exception as e:  # noqa: BLE001 - never lose a finished run to a rendering failure
        print(f"no video: {type(e).__name__}: {e}")
        return None
    finally:
        env.close()


def add_config_args(parser: argparse.ArgumentParser):
    """One ``--flag`` per PPOConfig field (underscores -> dashes)."""
    for f in dataclasses.fields(PPOConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=f.default,
                                metavar="BOOL")
        elif isinstance(f.default, tuple):  # hidden, residual_scale
            parser.add_argument(flag, type=type(f.default[0]), nargs="+", default=list(f.default))
        else:
            parser.add_argument(flag, type=type(f.default), default=f.default)
    parser.add_argument("--out", default="runs/ppo", help="directory for log.csv, training.png, checkpoints/")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    parser.add_argument("--checkpoint-every", type=int, default=0, help="iterations between checkpoints")
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--video", action="store_true", help="render an evaluation episode (envs.render)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--max-wall-s", type=float, default=None,
                        help="stop training after this many seconds (checkpoint and evaluation still run)")
    return parser


def config_from_args(args) -> PPOConfig:
    return PPOConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(PPOConfig)})


def finish(config, env, runner, history, args):
    """Plot, evaluate the deterministic policy, optionally render, write summary.json."""
    out = args.out
    if history:
        plot_history(history, os.path.join(out, "training.png"), f"PPO on {config.env}")
    policy = make_policy(config, env.action_size, runner.params, runner.obs_stats)
    eval_return = float(make_evaluator(config, env, args.eval_episodes)(runner.params, runner.obs_stats,
                                                                        jax.random.PRNGKey(config.seed + 1)))
    summary = dict(config=dataclasses.asdict(config), iterations=int(runner.iteration),
                   env_steps=int(runner.iteration) * config.batch_size, eval_return=eval_return,
                   final_train_return=history[-1]["episode_return"] if history else None,
                   wall_s=history[-1]["wall_s"] if history else None,
                   env_steps_per_s=steady_rate(history, config.iterations_per_call),
                   device=str(jax.devices()[0].device_kind), devices=jax.device_count())
    if args.video:  # a residual policy acts in its residual env (the task's own renderer)
        task = config.env if config.residual == "none" else env
        video = record_video(task, policy, os.path.join(out, "eval.gif"), config.seed, config.env_kwargs)
        summary["video"] = None if video is None else dict(path=os.path.join(out, "eval.gif"), episode_return=video[0],
                                                           frames=video[1])
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(f"evaluation return (deterministic, {args.eval_episodes} episodes): {eval_return:.4g}")
    print(f"wrote {out}/log.csv, training.png, summary.json, checkpoints/")
    return summary


def main(argv=None):
    parser = add_config_args(argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                                     formatter_class=argparse.RawDescriptionHelpFormatter))
    args = parser.parse_args(argv)
    t_start = time.perf_counter()
    config = config_from_args(args)
    env = config_env(config)
    print(f"PPO on {config.env}: {config.num_iterations} iterations x {config.batch_size} env steps "
          f"({config.num_envs} envs x {config.num_steps} steps) on {jax.devices()[0].device_kind}")
    runner, history = train(config, env, out=args.out, resume=args.resume, checkpoint_every=args.checkpoint_every,
                            progress=not args.no_progress, max_wall_s=args.max_wall_s)
    summary = finish(config, env, runner, history, args)
    print(f"total wall-clock (setup, compile, training, evaluation): {time.perf_counter() - t_start:.1f} s")
    return summary


if __name__ == "__main__":
    main()
