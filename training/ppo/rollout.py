"""The runner state and one PPO iteration as a pure function ``runner -> (runner, metrics)``.

1. **Rollout**: ``lax.scan`` over ``num_steps`` steps of ``num_envs`` vmapped functional envs
   (``envs.core.FunctionalEnv``) behind ``envs.wrappers.AutoReset`` in SAME_STEP mode (reset on
   device; the final observation of a truncated episode stays available for bootstrapping).
2. **Running observation normalisation** with the rollout's observations, before the update.
3. **GAE** with truncation bootstrapping (``training.ppo.losses``).
4. **Clipped PPO objective**, Adam with global-norm gradient clipping and a linearly annealed
   learning rate, ``update_epochs`` passes of ``num_minibatches`` minibatches.

All randomness is per environment (each env owns a PRNG key) and minibatch ``m`` takes the same
share of time steps from every env, so the iteration gives the same result when the env axis is
sharded over devices (``training.distributed``: ``axis_name="data"``, means become ``lax.pmean``).
``make_chunk`` fuses ``n`` iterations into one ``lax.scan``: one jitted call, one host transfer.
"""

from __future__ import annotations

import concurrent.futures
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from envs.core import tree_all_finite
from envs.wrappers import AutoReset, AutoresetMode
from training.ppo.config import PPOConfig
from training.ppo.losses import gae, ppo_loss
from training.ppo.networks import (
    RunningStats,
    device_mean,
    gaussian_log_prob,
    init_stats,
    network,
    normalize,
    policy_action,
    update_stats,
)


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


class Sample(NamedTuple):
    """One rollout step as the update uses it (leaves (num_steps, num_envs, ...)); what the env
    returned is ``envs.wrappers.Transition``, this adds the policy's side."""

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


def optimizer(config: PPOConfig):
    steps_per_iter = config.update_epochs * config.num_minibatches
    lr = (optax.linear_schedule(config.learning_rate, 0.0, config.num_iterations * steps_per_iter)
          if config.anneal_lr else config.learning_rate)
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr, eps=1e-5))


def autoreset(env) -> AutoReset:
    """SAME_STEP autoreset: an ended episode's final obs stays available for bootstrapping."""
    return AutoReset(env, AutoresetMode.SAME_STEP)


def init_runner(config: PPOConfig, env, compiler_options: dict | None = None) -> RunnerState:
    """Fresh network, optimiser, statistics and ``num_envs`` reset envs, all from ``config.seed`` (jitted
    once per (config, env, options): :func:`programs`; ``compiler_options`` go to ``jax.jit``, e.g.
    ``{"xla_backend_optimization_level": 0}``)."""
    return programs(config, env, compiler_options).init()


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


def make_rollout(config: PPOConfig, env):
    """``runner -> (runner, Sample with leaves (num_steps, num_envs, ...))``; pure, per-env random."""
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
            tr = Sample(obs, action, gaussian_log_prob(mean, log_std, action), value, reward, done, terminated,
                        final_value, jnp.nan_to_num(jnp.asarray(episode["r"], jnp.float32)), episode["l"])
            return vs, tr

        env_state, traj = jax.lax.scan(one_step, runner.env_state, step_keys)
        return runner._replace(env_state=env_state, rng=keys[:, 0]), traj

    return rollout


def make_iteration(config: PPOConfig, env, axis_name: str | None = None):
    """One PPO iteration ``runner -> (runner, metrics)``; with ``axis_name`` it runs under shard_map.
    ``metrics["params_finite"]`` is 1.0 while every parameter is finite after the update (the host
    loop stops a diverged run on it)."""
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
            step_reward=device_mean(traj.reward, axis_name),
            value=device_mean(traj.value, axis_name),
            params_finite=tree_all_finite(params).astype(jnp.float32),
        )
        return runner, metrics

    return iteration


def make_chunk(config: PPOConfig, env, n: int, axis_name: str | None = None):
    """``n`` iterations fused by ``lax.scan`` (not jitted: the caller jits or shard_maps it; the
    iteration is traced once, whatever ``n``)."""
    it = make_iteration(config, env, axis_name)

    def chunk(runner):
        return jax.lax.scan(lambda r, _: it(r), runner, None, length=n)

    return chunk


class Programs:
    """The jitted programs of one run, (config, env, compiler options): ``init`` (``() -> runner``)
    and ``chunk(n)`` (``runner -> (runner, metrics)``, :func:`make_chunk`), each traced and compiled
    once however often it is called (a second ``training.ppo.train`` of the same config and env
    compiles nothing; as with any jitted closure, an env changed in place is not traced again);
    :meth:`start` compiles ``init`` while the first chunk is traced."""

    def __init__(self, config: PPOConfig, env, compiler_options: dict | None = None):
        self.config, self.env, self.compiler_options = config, env, compiler_options
        self.init = jax.jit(functools.partial(_init_runner, config, env), compiler_options=compiler_options)
        self.chunks: dict = {}
        self.started: set = set()

    def chunk(self, n: int):
        """The jitted chunk of ``n`` iterations (one jit object per ``n``)."""
        if n not in self.chunks:
            self.chunks[n] = jax.jit(make_chunk(self.config, self.env, n), compiler_options=self.compiler_options)
        return self.chunks[n]

    def start(self, n: int, lowered=None) -> RunnerState:
        """A fresh runner (as :func:`init_runner`), with ``chunk(n)`` compiled for it: XLA compiles
        ``init`` in a second thread (the compile releases the GIL) while the chunk is traced and
        lowered; on an accelerator the chunk's compile runs beside it too, on the CPU it waits (two
        concurrent XLA CPU compiles hung once on a 2-core machine, docs/measurements/history.md).
        ``lowered(runner_info)``, when given, is called once the chunk is lowered, before its XLA
        compile, with the runner's shapes (``jax.ShapeDtypeStruct`` leaves): a caller can start
        another program there (e.g. an evaluator, ``training.evaluate.PolicyEvaluator.compile``, in
        its own thread), so that its Python tracing does not hold the GIL while the chunk is traced."""
        if n not in self.started:
            init = self.init.lower()
            with concurrent.futures.ThreadPoolExecutor(1) as pool:
                init_compiled = pool.submit(init.compile)
                chunk = self.chunk(n).lower(init.out_info)
                if lowered is not None:
                    lowered(init.out_info)
                if jax.default_backend() == "cpu":
                    init_compiled.result()
                chunk.compile()
                init_compiled.result()
            self.started.add(n)
        elif lowered is not None:
            lowered(jax.eval_shape(self.init))
        return self.init()  # the executable compiled above (jax's cache of jit(...).lower().compile())


@functools.lru_cache(maxsize=8)
def _programs(config: PPOConfig, env, options: tuple) -> Programs:
    return Programs(config, env, dict(options) or None)


def programs(config: PPOConfig, env, compiler_options: dict | None = None) -> Programs:
    """The :class:`Programs` of (config, env, options), shared by every call (the 8 latest kept);
    an env that is not hashable gets new ones each time."""
    options = tuple(sorted((compiler_options or {}).items()))
    try:
        hash((config, env, options))
    except TypeError:
        return Programs(config, env, compiler_options)
    return _programs(config, env, options)


# ----------------------------------------------------------------------------- evaluation


def reset_one(env, key):
    """One env reset with parameters drawn around the nominal ones (as the training resets draw them)."""
    k_reset, k_params = jax.random.split(key)
    return env.reset(k_reset, env.sample_params(k_params, env.default_params()))


def evaluate(env, policy, key, num_episodes: int = 16, params=None):
    """Mean undiscounted return of ``policy`` over ``num_episodes`` full episodes (vmapped, scanned)."""
    if int(num_episodes) < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")

    def episode(k):
        state = reset_one(env, k) if params is None else env.reset(k, params)

        def body(carry, _):
            s, ret, alive = carry
            s = env.step(s, policy(s.obs))
            ret = ret + jnp.where(alive, jnp.nan_to_num(s.reward), 0.0)
            return (s, ret, alive & ~(s.terminated | s.truncated)), None

        (_, ret, _), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32), jnp.asarray(True)), None,
                                      length=env.max_episode_steps)
        return ret

    return jnp.mean(jax.vmap(episode)(jax.random.split(key, num_episodes)))


def make_evaluator(config: PPOConfig, env, num_episodes: int = 16, compiler_options: dict | None = None):
    """Jitted ``(params, obs_stats, key) -> mean return`` of the deterministic policy (one compile)."""
    if int(num_episodes) < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")

    @functools.partial(jax.jit, compiler_options=compiler_options)
    def run(params, obs_stats, key):
        policy = functools.partial(policy_action, config, env.action_size, params, obs_stats)
        return evaluate(env, policy, key, num_episodes)

    return run
