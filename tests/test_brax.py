"""The Brax face of the jaxvm tasks (envs.brax_env) and Brax's own PPO on it (training.brax_ppo).

References: the functional task itself (the face must give its obs, reward and flags exactly, on
the same keys), Brax's registry, Brax's training wrappers (``brax.envs.wrappers.training.wrap``:
vmap, episode, auto-reset) and Brax's PPO trainer, unchanged. A cheap SpaceArm configuration
(Euler, one substep, 3-step episodes); the physics is validated in tests/test_env_tasks.py.
"""

from __future__ import annotations

import functools

import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import wrap

import envs
from envs.brax_env import BACKEND, ENV_NAMES, BraxEnv, make
from tests.test_env_tasks import fast_compiles  # noqa: F401 (autouse: most XLA optimisations off here too)
from training import brax_ppo
from training.ppo.config import PPOConfig

KW = dict(integrator="euler", substeps=1, max_episode_steps=3)
B = 3


def test_brax_env_is_the_task_and_runs_in_brax_wrappers():
    env = brax.envs.get_environment("jaxvm/SpaceArm", **KW)
    task = envs.make_functional("SpaceArm", **KW)
    assert isinstance(env, BraxEnv) and isinstance(env, brax.envs.base.Env) and env.task is task
    assert make("SpaceArm", **KW).task is task and make("jaxvm/SpaceArm", **KW).task is task
    assert set(ENV_NAMES.values()) == set(envs.available_tasks())
    assert (env.observation_size, env.action_size, env.backend, env.episode_length) == (
        task.observation_size, task.action_size, BACKEND, task.max_episode_steps)
    keys = jax.random.split(jax.random.PRNGKey(0), B)  # Brax's raw uint32 keys
    actions = jax.random.uniform(jax.random.PRNGKey(1), (4, B, env.action_size), jnp.float32, -1.5, 1.5)

    # XLA's default fusion emitters for this program (tests/conftest.py turns them off for the suite):
    # the last check wants the wrapped step inside the scan to give the face's float32 reward bit for
    # bit, and the classic emitters fuse the two copies differently (1 ulp apart)
    @functools.partial(jax.jit, compiler_options={"xla_cpu_use_fusion_emitters": True})
    def run(keys, actions):
        b0, t0 = jax.vmap(env.reset)(keys), jax.vmap(task.reset)(keys)
        b1, t1 = jax.vmap(env.step)(b0, actions[0]), jax.vmap(task.step)(t0, actions[0])
        wrapped = wrap(env, episode_length=env.episode_length)  # Brax's own: vmap, episode, auto-reset
        w0 = wrapped.reset(keys)

        def body(s, a):
            s = wrapped.step(s, a)
            return s, (s.obs, s.reward, s.done, s.info["truncation"], s.info["steps"], s.pipeline_state.steps,
                       s.info["episode_metrics"]["sum_reward"])

        _, trace = jax.lax.scan(body, w0, actions)
        return b0, b1, t0, t1, w0, trace

    b0, b1, t0, t1, w0, trace = run(keys, actions)
    for b, t in ((b0, t0), (b1, t1)):
        np.testing.assert_array_equal(b.obs, t.obs)
        np.testing.assert_array_equal(b.reward, t.reward)
        np.testing.assert_array_equal(b.done, np.asarray(t.terminated, float))
        assert b.obs.dtype == b.reward.dtype == jnp.float32 and b.done.dtype == jnp.float64  # x64 on in tests
        assert set(b.metrics) == set(t.info)
        for k, v in t.info.items():
            np.testing.assert_array_equal(b.metrics[k], np.asarray(v, np.float32))
        for x, y in zip(jax.tree_util.tree_leaves(b.pipeline_state), jax.tree_util.tree_leaves(t), strict=True):
            np.testing.assert_array_equal(x, y)
    assert np.any(b1.metrics["bad_action"])  # actions beyond [-1, 1] flagged, as by the task
    obs, reward, done, truncation, steps, task_steps, sum_reward = trace
    # 3-step episodes: the time limit is Brax's (done with truncation at step 3, never the task's
    # `done`), the episode restarts from its first state, and the episode sums are the task's rewards
    np.testing.assert_array_equal(done[2], 1.0)
    np.testing.assert_array_equal(truncation[:3], np.asarray([0.0, 0.0, 1.0])[:, None] * np.ones(B))
    np.testing.assert_array_equal(steps[:3], np.asarray([1, 2, 3])[:, None] * np.ones(B))
    np.testing.assert_array_equal(obs[2], w0.obs)
    np.testing.assert_array_equal(task_steps[2], 0)
    np.testing.assert_array_equal(task_steps[3], 1)
    np.testing.assert_allclose(sum_reward[2], reward[:3].sum(0), rtol=1e-6)
    np.testing.assert_array_equal(reward[0], b1.reward)  # the wrapped first step is the face's


def test_brax_ppo_trains_on_the_face_unchanged():
    config = PPOConfig(env="SpaceArm", env_kwargs=KW, num_envs=4, num_steps=4, num_minibatches=2, update_epochs=1,
                       total_steps=32, hidden=(8,), anneal_lr=False)
    with pytest.raises(ValueError, match="anneal_lr"):
        brax_ppo.brax_kwargs(PPOConfig(env="SpaceArm", anneal_lr=True), 3)
    with pytest.raises(ValueError, match="num_minibatches must divide PPOConfig.num_envs"):
        brax_ppo.brax_kwargs(PPOConfig(env="SpaceArm", num_envs=6, num_steps=4, num_minibatches=4,
                                       anneal_lr=False), 3)
    kwargs = brax_ppo.brax_kwargs(config, 3, num_logs=2)
    assert (kwargs["unroll_length"], kwargs["batch_size"] * kwargs["num_minibatches"]) == (4, 4)
    policy, curve, summary = brax_ppo.train(config, num_logs=2, log=lambda *_: None)
    assert summary["env_steps"] == brax_ppo.env_steps(kwargs) == 32
    assert curve and all(np.isfinite(p["episode_return"]) for p in curve)
    walls = [p["wall_s"] for p in curve]
    assert curve[-1]["env_steps"] <= 32 and walls == sorted(walls)
    task = envs.make_functional("SpaceArm", **KW)
    actions = np.asarray(jax.jit(policy)(jax.vmap(task.reset)(jax.random.split(jax.random.PRNGKey(2), 5)).obs))
    assert actions.shape == (5, task.action_size) and np.all(np.abs(actions) <= 1.0)


def test_comparison_and_sb3_setups_are_checked(tmp_path):
    """training.compare and training.sb3 refuse what they cannot run, before anything is built or
    trained; SB3's PPO gets the config's rollout, minibatch size, epochs and network."""
    from training import compare, sb3

    config = PPOConfig(env="ShipArm", num_envs=8, num_steps=4, num_minibatches=2, hidden=(16, 8), anneal_lr=False)
    with pytest.raises(ValueError, match="trainers must be one or more of"):
        compare.check(config, ["ours", "rllib"], 20)
    with pytest.raises(ValueError, match="anneal_lr must be False"):
        compare.check(PPOConfig(env="ShipArm"), ["ours", "brax"], 20)
    compare.check(PPOConfig(env="ShipArm"), ["ours", "sb3"], 20)  # annealing is fine without Brax
    for prepare, files in ((compare.prepare_out, compare.RESULT_FILES), (sb3.prepare_run_dir, sb3.RUN_FILES)):
        out = tmp_path / prepare.__module__
        out.mkdir()
        (out / files[0]).write_text("{}")
        with pytest.raises(ValueError, match="--overwrite"):
            prepare(str(out), False)
        prepare(str(out), True)
        assert list(out.iterdir()) == []
        (out / "notes.txt").write_text("mine")
        with pytest.raises(ValueError, match="notes.txt"):
            prepare(str(out), True)
        assert (out / "notes.txt").exists()
    kw = sb3.ppo_kwargs(config)
    assert (kw["n_steps"], kw["batch_size"], kw["n_epochs"], kw["learning_rate"]) == (4, 16, 4, 3e-4)
    assert kw["policy_kwargs"]["net_arch"] == dict(pi=[16, 8], vf=[16, 8])
    assert kw["policy_kwargs"]["log_std_init"] == config.init_log_std
    annealed = sb3.ppo_kwargs(PPOConfig(env="ShipArm"))["learning_rate"]
    assert annealed(1.0) == 3e-4 and annealed(0.5) == 1.5e-4  # SB3's progress runs from 1 to 0
    with pytest.raises(ValueError, match="reward_scale must be 1"):
        sb3.ppo_kwargs(PPOConfig(env="ShipArm", reward_scale=0.1))
