"""The Gymnasium and SB3 faces of the jaxvm tasks (envs.gym_env, envs.vector_env, envs.wrappers,
envs.sb3, envs.render, registration in envs/__init__.py).

References: Gymnasium's own ``check_env`` (no warnings allowed), Gymnasium's ``SyncVectorEnv``
(its autoreset in each mode, looping over our single env) and ``RecordEpisodeStatistics`` for the
on-device autoreset and episode statistics, SB3's ``check_env`` and PPO, MuJoCo's renderer and
imageio's reader for the video. Small, cheap task configurations (Euler, one substep, short
episodes): the physics is validated in tests/test_env_tasks.py; here the API semantics are.
"""

from __future__ import annotations

import inspect
import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import envs
from envs.core import EnvState, FunctionalEnv
from envs.vector_env import JaxvmVectorEnv
from envs.wrappers import AutoReset, compiled
from tests.test_env_tasks import fast_compiles  # noqa: F401 (autouse: most XLA optimisations off here too)

# Cheap configurations; every face made with the same kwargs shares one task object and its
# compiled functions (envs.make_functional), which keeps this file's compile time small.
FAST = dict(integrator="euler", substeps=1)
SPACE_KW = dict(FAST, max_episode_steps=6)
# Reference comparisons need resets that do not depend on the PRNG stream (Gymnasium's
# SyncVectorEnv seeds its sub-envs its own way): zero randomisation, so every reset is the same
# nominal episode. A low joint-speed limit makes strong actions end episodes early (staggered).
ZERO = {k: 0.0 for k in envs.make_functional("SpaceArm", **SPACE_KW).randomization}
REF_KW = dict(FAST, max_episode_steps=5, max_joint_speed=0.12, randomization=ZERO)
N = 4


SHIP_KW = dict(substeps=1, episode_time=0.6, window=0.2)  # 6 steps, as SPACE_KW


def tasks_kwargs():
    """(task, kwargs) of every registered task in its cheap configuration (the kwargs it accepts)."""
    out = []
    for name in envs.available_tasks():
        accepted = inspect.signature(envs.task_class(name)).parameters
        out.append((name, {k: v for k, v in {**SPACE_KW, **SHIP_KW}.items() if k in accepted}))
    return out


def staggered_actions(rng, steps, scales=(1.0, 0.0, 0.6, 1.0)):
    """Random-sign actions whose magnitude differs per env, so episodes end at different steps."""
    signs = np.sign(rng.standard_normal((steps, N, 3))).astype(np.float32)
    return signs * np.asarray(scales, np.float32)[None, :, None]


# ------------------------------------------------------------------------------------ registration
def test_registration_entry_points():
    for name in envs.available_tasks():
        spec = gym.spec(f"jaxvm/{name}-v0")
        assert spec.namespace == "jaxvm"
        assert spec.entry_point == "envs.gym_env:JaxvmEnv"
        assert spec.vector_entry_point == "envs.vector_env:JaxvmVectorEnv"
    assert "jaxvm/SpaceArm-v0" in envs.ENV_IDS
    with pytest.raises(ValueError, match="unknown task"):
        envs.task_class("MoonArm")


# ----------------------------------------------------------------------------- the single gym.Env
@pytest.mark.parametrize("task,kwargs", tasks_kwargs(), ids=lambda x: x if isinstance(x, str) else "")
def test_check_env_no_warnings(task, kwargs):
    """Gymnasium's full checker (spaces, seeding, options, determinism, render via spec.make) with
    every warning turned into an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(f"jaxvm/{task}-v0", **kwargs)
        check_env(env.unwrapped)
        space = env.observation_space
        assert space.dtype == np.float32 and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
        assert env.action_space.dtype == np.float32
        np.testing.assert_array_equal(env.action_space.low, -1.0)
        np.testing.assert_array_equal(env.action_space.high, 1.0)
        env.close()


def test_single_env_seeding_options_and_bad_actions():
    env = gym.make("jaxvm/SpaceArm-v0", **SPACE_KW).unwrapped
    a = np.full(env.action_space.shape, 0.3, np.float32)
    o1, _ = env.reset(seed=3)
    r1 = env.step(a)
    o2, _ = env.reset(seed=3)
    r2 = env.step(a)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1[0], r2[0])
    assert r1[1] == r2[1]
    o3, _ = env.reset(seed=4)
    assert not np.allclose(o1, o3)  # the seed drives the domain randomisation
    # options set a nominal parameter exactly: the observation's sin(q) block is sin(q0)
    q0 = np.array([0.1, -0.4, 0.9])
    obs, _ = env.reset(seed=0, options={"q0": q0, "randomize": False})
    np.testing.assert_allclose(obs[12:15], np.sin(q0), atol=1e-6)
    np.testing.assert_allclose(obs[15:18], np.cos(q0), atol=1e-6)
    with pytest.raises(ValueError, match="wind_speed"):
        env.reset(options={"wind_speed": 3.0})
    with pytest.raises(ValueError, match="q0"):
        env.reset(options={"q0": np.zeros(5)})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(7, np.float32))
    # NaN / inf / out-of-range actions: no crash, finite observation, flagged
    env.reset(seed=1)
    for bad in ([np.nan, 0.0, 0.0], [np.inf, -np.inf, 0.0], [5.0, 0.0, -3.0]):
        obs, reward, terminated, truncated, info = env.step(np.array(bad, np.float32))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward) and obs in env.observation_space
        assert bool(info["bad_action"])
    obs, reward, terminated, truncated, info = env.step(a)
    assert not bool(info["bad_action"])


# --------------------------------------------------------------------- the vector env vs Gymnasium
def sync_reference(mode):
    fns = [lambda: gym.make("jaxvm/SpaceArm-v0", **REF_KW) for _ in range(N)]
    return gym.wrappers.vector.RecordEpisodeStatistics(gym.vector.SyncVectorEnv(fns, autoreset_mode=mode))


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP], ids=lambda m: m.value)
def test_autoreset_matches_gymnasium_sync_vector_env(mode):
    """Our jit(vmap) step with on-device autoreset reproduces Gymnasium's SyncVectorEnv looping
    over the single env (also the jit(vmap)-vs-loop check): observations, rewards, flags,
    final_obs and the RecordEpisodeStatistics episode returns and lengths, step by step."""
    ours = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=N, autoreset_mode=mode.value, **REF_KW)
    assert isinstance(ours.unwrapped, JaxvmVectorEnv) and ours.metadata["autoreset_mode"] == mode
    ref = sync_reference(mode)
    o0, info = ours.reset(seed=0)
    o_ref, _ = ref.reset(seed=0)
    np.testing.assert_allclose(o0, o_ref, rtol=1e-5, atol=1e-6)
    actions = staggered_actions(np.random.default_rng(0), 14)
    ended, reset_steps, kinds = 0, 0, set()
    prev_done = np.zeros(N, bool)
    for a in actions:
        o, r, te, tr, info = ours.step(a)
        o_ref, r_ref, te_ref, tr_ref, info_ref = ref.step(a)
        np.testing.assert_allclose(o, o_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(r, r_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(te, te_ref)
        np.testing.assert_array_equal(tr, tr_ref)
        np.testing.assert_array_equal(info["_episode"], info_ref.get("_episode", np.zeros(N, bool)))
        done = te | tr
        if done.any():
            np.testing.assert_allclose(info["episode"]["r"][done], info_ref["episode"]["r"][done], rtol=1e-5)
            np.testing.assert_array_equal(info["episode"]["l"][done], info_ref["episode"]["l"][done])
            assert np.all(info["episode"]["l"][tr] == REF_KW["max_episode_steps"])
        if mode == AutoresetMode.SAME_STEP:
            np.testing.assert_array_equal(info["_final_obs"], done)
            for i in np.flatnonzero(done):
                np.testing.assert_allclose(info["final_obs"][i], info_ref["final_obs"][i], rtol=1e-5, atol=1e-6)
                np.testing.assert_array_equal(o[i], o0[i])  # obs is already the next episode's first
        else:  # NEXT_STEP: the step after an end is the reset: reward 0, no flags, action ignored
            assert np.all(r[prev_done] == 0) and not np.any((te | tr)[prev_done])
            np.testing.assert_array_equal(o[prev_done], o0[prev_done])
            reset_steps += int(prev_done.sum())
        assert set(info_ref) - {"final_obs", "_final_obs", "final_info", "_final_info"} <= set(info)
        np.testing.assert_allclose(info["distance"], info_ref["distance"], rtol=1e-5, atol=1e-6)
        # no env is left half reset: each env's step counter is its episode length
        np.testing.assert_array_equal(np.asarray(ours.unwrapped.state.env.steps),
                                      np.asarray(ours.unwrapped.state.episode_length))
        ended += int(done.sum())
        kinds |= {"terminated"} if te.any() else set()
        kinds |= {"truncated"} if tr.any() else set()
        prev_done = done
    assert ended >= 6 and kinds == {"terminated", "truncated"}  # episodes ended both ways and restarted
    if mode == AutoresetMode.NEXT_STEP:
        assert reset_steps >= 3
    ours.close()
    ref.close()


def assert_same_env(got, want, what):
    """Two unbatched EnvStates equal: integers, flags and keys exactly, floats to float32 round-off
    on each array's scale (a vmapped step vs a single one)."""
    flat_got, flat_want = jax.tree_util.tree_flatten_with_path(got)[0], jax.tree_util.tree_leaves(want)
    for (path, x), y in zip(flat_got, flat_want, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        name = f"{what}{jax.tree_util.keystr(path)}"
        if np.issubdtype(y.dtype, np.floating):
            scale = float(np.max(np.abs(y))) if y.size else 0.0
            np.testing.assert_allclose(x, y, rtol=2e-5, atol=2e-5 * scale + 1e-6, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


# Configurations whose single-env step and reset (and SpaceArm's batch init and steps) other tests
# compile. SpaceArm in both modes, AUVArm and ShipArm in one each: the mode logic does not depend on
# the task (and is checked on a toy env below), and each compiled vector step costs ~10-20 s here.
HALF_RESET_CASES = [("SpaceArm", REF_KW, m) for m in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)] + [
    (t, kw, AutoresetMode.NEXT_STEP if t == "AUVArm" else AutoresetMode.SAME_STEP)
    for t, kw in tasks_kwargs() if t != "SpaceArm"]


@pytest.mark.parametrize("task,kwargs,mode", HALF_RESET_CASES,
                         ids=lambda x: x.value if isinstance(x, AutoresetMode) else x if isinstance(x, str) else "")
def test_vector_step_resets_whole_envs_and_survives_bad_actions(task, kwargs, mode):
    """After every step each env is wholly its own stepped state or wholly a fresh reset, as the
    single env's step and reset compute them from the previous batch (never half reset), for every
    task, with NaN, inf and out-of-range actions in three of the four envs: no crash,
    finite observations in the space, the bad actions flagged (the chunked reset is checked on a
    toy env in test_chunked_resets_equal_whole_batch_resets)."""
    vec = JaxvmVectorEnv(task, num_envs=N, autoreset_mode=mode, **kwargs)
    fns = compiled(vec.task)  # the single env's jitted step and reset
    vec.reset(seed=0)
    rng = np.random.default_rng(1)
    size = vec.single_action_space.shape[0]
    resets_per_step = []
    for t in range(vec.task.max_episode_steps + 2):
        actions = rng.uniform(-1, 1, (N, size)).astype(np.float32)
        actions[1, 0] = np.nan
        actions[2, :2] = [np.inf, -np.inf][:size]
        actions[3] = 5.0 * np.sign(actions[3])
        before = jax.device_get(vec.state)
        obs, reward, terminated, truncated, info = vec.step(actions)
        after = vec.state
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward)) and obs in vec.observation_space
        reset_now = []
        for i in range(N):
            prev = jax.tree_util.tree_map(lambda x, i=i: x[i], before)
            stepped = fns.step_one(prev.env, actions[i])
            fresh, key = fns.reset_one(prev.reset_key, prev.base_params, prev.randomize)
            ended = bool(stepped.terminated | stepped.truncated)
            reset = bool(prev.autoreset) if mode == AutoresetMode.NEXT_STEP else ended
            got = jax.tree_util.tree_map(lambda x, i=i: x[i], after.env)
            assert_same_env(got, fresh if reset else stepped, f"step {t} env {i} ({'reset' if reset else 'stepped'})")
            np.testing.assert_array_equal(np.asarray(after.reset_key[i]), np.asarray(key))
            assert not bool(stepped.info["nonfinite"])
            if mode == AutoresetMode.SAME_STEP:  # the step's own flag (final_info where it ended)
                flag = info["final_info"]["bad_action"][i] if ended else info["bad_action"][i]
                assert info["_final_obs"][i] == ended and terminated[i] == bool(stepped.terminated)
                assert bool(flag) == (i > 0), (t, i)
            else:  # a reset step ignores the action and reports the reset info
                assert bool(info["bad_action"][i]) == (i > 0 and not reset), (t, i)
            reset_now.append(reset)
        np.testing.assert_array_equal(np.asarray(after.env.steps), np.asarray(after.episode_length))
        resets_per_step.append(sum(reset_now))
    # steps that reset several envs and steps that kept some
    assert max(resets_per_step) > 1 and min(resets_per_step) < N, resets_per_step
    vec.close()


class Countdown(FunctionalEnv):
    """Toy task for the autoreset's bookkeeping: an episode lasts a random 1..8 steps (drawn at
    reset; terminated for even lengths, else truncated), reward = step count + action, obs =
    (steps, length, a random number of the reset) + the episode's random offset parameter."""

    observation_size, action_size, max_episode_steps, dt = 3, 1, 8, 1.0
    reward_dtype = jnp.float32

    def default_params(self):
        return {"offset": jnp.zeros((), jnp.float32)}

    def sample_params(self, key, params=None):
        return {"offset": params["offset"] + jax.random.uniform(key, (), jnp.float32)}

    def reset(self, key, params=None):
        k_len, k_obs = jax.random.split(key)
        sim = {"length": jax.random.randint(k_len, (), 1, 9, jnp.int32),
               "draw": jax.random.uniform(k_obs, (), jnp.float32)}
        return self._state(sim, jnp.zeros((), jnp.int32), jnp.zeros((), self.reward_dtype), False, key, params)

    def _state(self, sim, steps, reward, ended, key, params):
        obs = jnp.stack([steps.astype(jnp.float32), sim["length"].astype(jnp.float32), sim["draw"]])
        terminated = ended & (sim["length"] % 2 == 0)
        return EnvState(sim, obs + params["offset"], reward, terminated, ended & ~terminated, steps, key, params,
                        {"bad_action": jnp.asarray(False)})

    def step(self, state, action):
        steps = state.steps + 1
        return self._state(state.sim, steps, steps + action[0], steps >= state.sim["length"], state.key, state.params)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP], ids=lambda m: m.value)
def test_chunked_resets_equal_whole_batch_resets(mode):
    """AutoReset with reset_chunk 1 and 2 (a while loop of gathered resets) gives exactly the states
    and transitions of the whole-batch reset (reset_chunk >= num_envs, the path the SyncVectorEnv
    comparison checks), over steps that reset none, one, several and more than a chunk of envs."""
    toy, n = Countdown(), 8
    wrappers = [AutoReset(toy, mode, chunk) for chunk in (None, 1, 2)]
    steps = [jax.jit(w.step) for w in wrappers]
    vs, _ = wrappers[0].init(jax.random.PRNGKey(0), n)
    states = [vs] * 3
    counts = []
    for t in range(24):
        a = jnp.full((n, 1), 0.5 * t, jnp.float32)
        outs = [step(s, a) for step, s in zip(steps, states, strict=True)]
        states = [o[0] for o in outs]
        for o in outs[1:]:
            for x, y in zip(jax.tree_util.tree_leaves(o), jax.tree_util.tree_leaves(outs[0]), strict=True):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        ended = outs[0][1].terminated | outs[0][1].truncated
        counts.append(int(np.sum(ended)))
        np.testing.assert_array_equal(np.asarray(states[0].env.steps), np.asarray(states[0].episode_length))
    assert {0, 1} <= set(counts) and max(counts) > 2, counts  # none, one, more than a chunk of 2
    assert AutoReset(toy, mode, 2) != AutoReset(toy, mode) and AutoReset(toy, mode, 2) == AutoReset(toy, mode, 2)
    with pytest.raises(ValueError, match="reset_chunk"):
        AutoReset(toy, mode, 0)
    wrong = Countdown()
    wrong.reward_dtype = jnp.float64  # a reset whose reward dtype differs from the step's
    vs, _ = AutoReset(wrong, mode).init(jax.random.PRNGKey(0), n)
    with pytest.raises(ValueError, match=r"disagree on state.*reward.*float64"):
        AutoReset(wrong, mode).step(vs, jnp.zeros((n, 1), jnp.float32))


def test_vector_env_shapes_dtypes_masks_and_jax_arrays():
    vec = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=N, autoreset_mode="SameStep", **REF_KW)
    obs, info = vec.reset(seed=1)
    assert obs.shape == vec.observation_space.shape == (N, vec.unwrapped.task.observation_size)
    assert obs.dtype == np.float32 and obs in vec.observation_space
    assert vec.action_space.shape == (N, 3) and vec.single_action_space.shape == (3,)
    a = vec.action_space.sample()
    a[0] = [np.nan, np.inf, 7.0]  # bad actions in one env: flagged there, nothing crashes
    obs, r, te, tr, info = vec.step(a)
    assert r.shape == te.shape == tr.shape == (N,) and r.dtype == np.float32 and te.dtype == tr.dtype == np.bool_
    # SAME_STEP: where the step ended an episode, its own info is in final_info
    bad = np.where(info["_final_info"], info["final_info"]["bad_action"], info["bad_action"])
    assert np.all(np.isfinite(obs)) and bad[0] and not np.any(bad[1:])
    for k in list(info):
        if not k.startswith("_"):
            assert info[f"_{k}"].shape == (N,) and info[f"_{k}"].dtype == np.bool_
    assert np.all(info["_distance"])
    np.testing.assert_array_equal(info["_final_obs"], te | tr)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((N + 1, 3), np.float32))
    # JAX arrays out: device arrays, same values as the numpy face for the same seed and actions
    jvec = JaxvmVectorEnv("SpaceArm", num_envs=N, autoreset_mode="SameStep", array_type="jax", **REF_KW)
    assert jvec.metadata["jax"]
    jobs, _ = jvec.reset(seed=1)
    assert isinstance(jobs, jax.Array)
    vec.reset(seed=1)
    b = np.zeros((N, 3), np.float32)
    out_np, out_jax = vec.step(b), jvec.step(jnp.asarray(b))
    assert all(isinstance(x, jax.Array) for x in out_jax[:4])
    for x, y in zip(out_np[:4], out_jax[:4], strict=True):
        np.testing.assert_array_equal(x, np.asarray(y))
    # partial reset (Gymnasium's reset_mask): only the masked env restarts
    mask = np.array([True] + [False] * (N - 1))
    before = np.asarray(jvec.state.env.steps)
    jvec.reset(options={"reset_mask": mask})
    steps = np.asarray(jvec.state.env.steps)
    assert steps[0] == 0 and np.all(steps[1:] == before[1:]) and before[1] == 1
    vec.close()


def test_vector_determinism_and_randomisation_options():
    vec = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=N, **SPACE_KW)
    a = np.random.default_rng(1).uniform(-1, 1, (3, N, 3)).astype(np.float32)

    def run(seed, options=None):
        out = [vec.reset(seed=seed, options=options)[0]]
        out += [vec.step(x)[0] for x in a]
        return np.stack(out)

    x1, x2, x3 = run(5), run(5), run(6)
    np.testing.assert_array_equal(x1, x2)
    assert not np.allclose(x1[0], x3[0])
    assert len({tuple(np.round(o, 5)) for o in x1[0]}) == N  # each env draws its own parameters
    # per-env nominal parameters through options (leading num_envs axis), used exactly
    q0 = np.linspace(-0.5, 0.5, N)[:, None] * np.ones(3)
    x4 = run(0, {"q0": q0, "randomize": False})
    np.testing.assert_allclose(x4[0][:, 12:15], np.sin(q0), atol=1e-6)
    vec.close()


# --------------------------------------------------------------------------------------------- SB3
def test_sb3_check_env_adapter_and_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from envs.sb3 import JaxvmVecEnv

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make("jaxvm/SpaceArm-v0", **SPACE_KW).unwrapped)
    vec = JaxvmVecEnv("SpaceArm", num_envs=N, **REF_KW)
    ref = sync_reference(AutoresetMode.SAME_STEP)
    vec.seed(0)
    obs = vec.reset()
    o_ref, _ = ref.reset(seed=0)
    np.testing.assert_allclose(obs, o_ref, rtol=1e-5, atol=1e-6)
    seen_truncated = seen_terminated = False
    for a in staggered_actions(np.random.default_rng(0), 8):
        obs, rewards, dones, infos = vec.step(a)
        o_ref, r_ref, te_ref, tr_ref, info_ref = ref.step(a)
        np.testing.assert_array_equal(dones, te_ref | tr_ref)
        np.testing.assert_allclose(rewards, r_ref, rtol=1e-5, atol=1e-6)
        assert obs.dtype == np.float32 and rewards.dtype == np.float32 and len(infos) == N
        for i in np.flatnonzero(dones):
            np.testing.assert_allclose(infos[i]["terminal_observation"], info_ref["final_obs"][i], rtol=1e-5,
                                       atol=1e-6)
            assert infos[i]["TimeLimit.truncated"] == bool(tr_ref[i] and not te_ref[i])
            assert infos[i]["episode"]["l"] == info_ref["episode"]["l"][i]
            seen_truncated |= infos[i]["TimeLimit.truncated"]
            seen_terminated |= not infos[i]["TimeLimit.truncated"]
        assert all("terminal_observation" not in infos[i] for i in np.flatnonzero(~dones))
    assert seen_truncated and seen_terminated
    model = PPO("MlpPolicy", vec, n_steps=8, batch_size=16, n_epochs=2, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=3 * 8 * N)
    assert model.num_timesteps == 3 * 8 * N and len(model.ep_info_buffer) > 0
    assert any(not np.allclose(b.numpy(), p.detach().numpy()) for b, p in zip(before, model.policy.parameters(),
                                                                                strict=True))
    # SB3's own evaluation reads the Monitor-style episode statistics of the adapter (no warning)
    assert vec.env_is_wrapped(Monitor) == [True] * N and vec.env_is_wrapped(gym.Wrapper) == [False] * N
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        returns, lengths = evaluate_policy(model, vec, n_eval_episodes=N, deterministic=True,
                                           return_episode_rewards=True)
    assert len(returns) == N and np.all(np.isfinite(returns))
    assert all(1 <= n <= REF_KW["max_episode_steps"] for n in lengths)
    vec.close()


# --------------------------------------------------------------------------------------- rendering
def test_render_rgb_array_and_video(tmp_path):
    import imageio.v3 as iio

    from envs.render import VideoWriter, ffmpeg_subprocess, record_episode

    env = gym.make("jaxvm/SpaceArm-v0", render_mode="rgb_array", width=160, height=120, **SPACE_KW)
    env.reset(seed=0, options={"q0": np.zeros(3), "randomize": False})
    img0 = env.render()
    assert img0.shape == (120, 160, 3) and img0.dtype == np.uint8
    assert img0.std() > 5 and len(np.unique(img0.reshape(-1, 3), axis=0)) > 20  # really rendered
    env.reset(seed=0, options={"q0": np.array([1.5, 1.2, -1.0]), "randomize": False})
    img1 = env.render()
    assert np.mean(np.any(img0 != img1, axis=-1)) > 0.002  # the arm moved in the picture
    total, frames = record_episode(env, lambda obs: np.zeros(3, np.float32), tmp_path / "run.mp4", seed=0)
    assert frames == SPACE_KW["max_episode_steps"] + 1 and np.isfinite(total)
    with ffmpeg_subprocess():
        video = iio.imread(tmp_path / "run.mp4")
    assert video.shape == (frames, 120, 160, 3)
    with VideoWriter(tmp_path / "frames", fps=10) as w:
        w.append(img0)
        w.append(img1)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["frame_00000.png", "frame_00001.png"]
    with pytest.raises(ValueError, match="uint8"):
        VideoWriter(tmp_path / "x", fps=10).append(img0.astype(np.float32))
    vec = JaxvmVectorEnv("SpaceArm", num_envs=N, render_mode="rgb_array", render_envs=2, width=64, height=48,
                         **SPACE_KW)
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (48, 64, 3) and frames[0].std() > 1
    env.close()
    vec.close()


# ----------------------------------------------------------------- pickling, ended episodes, options
def test_gym_and_vector_envs_pickle_and_continue_the_same_episode():
    """pickle.dumps works for the single, vector and SB3 faces (the compiled functions are left out
    and rebuilt on unpickling); the copy continues the episode exactly."""
    import pickle

    from envs.sb3 import JaxvmVecEnv

    a = np.full(3, 0.3, np.float32)
    env = gym.make("jaxvm/SpaceArm-v0", **SPACE_KW).unwrapped
    env.reset(seed=2)
    env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    for x, y in zip(env.step(a)[:4], clone.step(a)[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    vec = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=N, **SPACE_KW)
    vec.reset(seed=3)
    vclone = pickle.loads(pickle.dumps(vec))
    b = np.full((N, 3), -0.2, np.float32)
    for x, y in zip(vec.step(b)[:4], vclone.step(b)[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    sb = JaxvmVecEnv("SpaceArm", N, **SPACE_KW)
    sb.seed(4)
    sb.reset()
    sclone = pickle.loads(pickle.dumps(sb))
    sb.step_async(b)
    sclone.step_async(b)
    np.testing.assert_array_equal(sb.step_wait()[0], sclone.step_wait()[0])
    vec.close()


def test_stepping_an_ended_episode_keeps_reporting_it():
    """The single env after termination (no reset): terminated stays True on every further step."""
    env = gym.make("jaxvm/SpaceArm-v0", **REF_KW).unwrapped
    env.reset(seed=0)
    flags = [env.step(np.ones(3, np.float32))[2] for _ in range(REF_KW["max_episode_steps"])]
    first = flags.index(True)  # full torque breaks the 0.12 rad/s joint-speed limit early
    assert first < len(flags) - 1 and all(flags[first:])
    env.reset(seed=0)
    assert not env.step(np.zeros(3, np.float32))[2]


def test_face_options_are_validated():
    env = gym.make("jaxvm/SpaceArm-v0", **SPACE_KW).unwrapped
    for bad in ("False", 0, None):
        with pytest.raises(ValueError, match="'randomize' must be True or False"):
            env.reset(options={"randomize": bad})
    with pytest.raises(ValueError, match="base_inertia_scale = 0 is outside its range"):
        env.reset(options={"base_inertia_scale": 0.0, "randomize": False})
    vec = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=N, **SPACE_KW)
    with pytest.raises(ValueError, match="'randomize' must be True or False"):
        vec.reset(options={"randomize": "False"})
    scales = np.array([1.0, 0.5, -0.5, 1.0])  # per env: the third is an error
    with pytest.raises(ValueError, match=r"base_inertia_scale\[2\] = -0.5 is outside"):
        vec.reset(options={"base_inertia_scale": scales, "randomize": False})
    vec.close()
    for kwargs, key in ((dict(num_envs=2.5), "num_envs"), (dict(num_envs=0), "num_envs"),
                        (dict(num_envs=2, width=0), "width"), (dict(num_envs=2, reset_chunk=0), "reset_chunk")):
        with pytest.raises(ValueError, match=key):
            JaxvmVectorEnv("SpaceArm", **kwargs, **SPACE_KW)
    with pytest.raises(ValueError, match="height"):
        gym.make("jaxvm/SpaceArm-v0", height=-1, **SPACE_KW)
