"""PPO (training/ppo/) on a 1-D point-mass reach task, against the LQR optimum of the same task.

The task is linear-quadratic, so the discrete-time LQR (scipy's Riccati solver) gives an
independent near-optimal reference return: PPO has to close most of the gap between its initial
policy and that reference in a few iterations. Also: checkpoint round trip (identical actions),
resume (bit-identical continuation), GAE against a direct sum, running statistics against numpy.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from envs import baselines
from envs.core import EnvState, FunctionalEnv, sanitize_action, tree_all_finite
from training import ppo

DT, GAIN, Q_E, Q_V, R_U = 0.1, 2.0, 1.0, 0.1, 0.01


class PointMass(FunctionalEnv):
    """Reach a random target on a line: x'' = GAIN u, reward -(e^2 + 0.1 v^2 + 0.01 u^2), 50 steps."""

    observation_size = 2
    action_size = 1
    max_episode_steps = 50
    dt = DT

    def default_params(self):
        return {"gain": jnp.asarray(GAIN, jnp.float32)}

    def reset(self, key, params=None):
        params = self.default_params() if params is None else params
        k1, k2, k3 = jax.random.split(key, 3)
        x, target = jax.random.uniform(k1, (2,), jnp.float32, -1.0, 1.0)
        sim = {"x": x, "v": jnp.zeros((), jnp.float32), "target": target}
        return EnvState(sim, self._obs(sim), jnp.zeros((), jnp.float32), jnp.asarray(False), jnp.asarray(False),
                        jnp.zeros((), jnp.int32), k3, params, {"bad_action": jnp.asarray(False)})

    def _obs(self, sim):
        return jnp.stack([sim["x"] - sim["target"], sim["v"]]).astype(jnp.float32)

    def step(self, state, action):
        u, bad = sanitize_action(action, 1)
        sim = dict(state.sim)
        sim["v"] = sim["v"] + DT * state.params["gain"] * u[0]
        sim["x"] = sim["x"] + DT * sim["v"]
        e = sim["x"] - sim["target"]
        reward = -(Q_E * e**2 + Q_V * sim["v"] ** 2 + R_U * u[0] ** 2)
        steps = state.steps + 1
        return EnvState(sim, self._obs(sim), reward.astype(jnp.float32), ~tree_all_finite(sim),
                        steps >= self.max_episode_steps, steps, state.key, state.params, {"bad_action": bad})


ENV = PointMass()
# XLA's expensive CPU passes roughly double the compile time and buy nothing at these sizes
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
CONFIG = ppo.PPOConfig(env="PointMass", total_steps=20 * 32 * 32, num_envs=32, num_steps=32, num_minibatches=4,
                       update_epochs=4, learning_rate=3e-3, hidden=(32, 32), gamma=0.97, seed=0,
                       iterations_per_call=10)


@functools.lru_cache
def chunk(n, config=CONFIG):
    return jax.jit(ppo.make_chunk(config, ENV, n), compiler_options=JIT_OPTIONS)


@functools.lru_cache
def initial():
    return ppo.init_runner(CONFIG, ENV, JIT_OPTIONS)


@functools.lru_cache
def trained():
    """20 iterations (2 jitted calls of 10), shared by the tests below."""
    return ppo.train(CONFIG, ENV, progress=False, runner=initial(), chunk_fn=chunk, log=lambda *_: None)


def lqr_policy():
    """Infinite-horizon discounted LQR gain for the same dynamics and cost, saturated to |u| <= 1."""
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([[DT * DT * GAIN], [DT * GAIN]])
    # reward is charged on the next state: cost (A z + B u)^T Q (A z + B u) + R u^2
    Q = np.diag([Q_E, Q_V])
    g = CONFIG.gamma
    P = scipy.linalg.solve_discrete_are(np.sqrt(g) * A, np.sqrt(g) * B, Q, np.array([[R_U]]))
    # cost-to-go with the next-state cost: V(z) = z^T P z - z^T Q z, so Ptilde = P - Q on the next state
    S = Q + g * (P - Q)
    K = np.linalg.solve(R_U + B.T @ S @ B, B.T @ S @ A)
    K = jnp.asarray(K, jnp.float32)
    return lambda obs: jnp.clip(-(K @ obs), -1.0, 1.0)


EVAL_KEY = jax.random.PRNGKey(123)
evaluate_ppo = ppo.make_evaluator(CONFIG, ENV, num_episodes=64, compiler_options=JIT_OPTIONS)


def eval_return(policy):
    run = jax.jit(lambda k: ppo.evaluate(ENV, policy, k, num_episodes=64), compiler_options=JIT_OPTIONS)
    return float(run(EVAL_KEY))


def test_ppo_improves_towards_lqr():
    runner0 = initial()
    before = float(evaluate_ppo(runner0.params, runner0.obs_stats, EVAL_KEY))
    runner, history = trained()
    after = float(evaluate_ppo(runner.params, runner.obs_stats, EVAL_KEY))
    best = eval_return(lqr_policy())
    closed = (after - before) / (best - before)
    print(f"eval return: init {before:.3f}, PPO(20 it) {after:.3f}, LQR {best:.3f}; "
          f"gap closed {closed:.2%}")
    assert int(runner.iteration) == 20 and len(history) == 20
    assert best >= after - 0.05 * abs(best)  # LQR is (near) optimal: PPO must not beat it by much
    assert closed > 0.8
    ended = [h["episode_return"] for h in history if h["episodes"] > 0]  # all envs end every 50 steps
    assert len(ended) >= 10 and ended[-1] > ended[0]
    assert all(np.isfinite(h["value_loss"]) and np.isfinite(h["approx_kl"]) for h in history)


def test_gae_matches_direct_sum():
    """GAE(lambda) of ppo.gae against the explicit double sum, with a termination and a truncation."""
    rng = np.random.default_rng(0)
    T, E = 7, 3
    r, v, fv = rng.normal(size=(3, T, E)).astype(np.float32)
    last = rng.normal(size=E).astype(np.float32)
    term = np.zeros((T, E), bool)
    trunc = np.zeros((T, E), bool)
    term[2, 0] = True
    trunc[4, 1] = True
    done = term | trunc
    tr = ppo.Sample(None, None, None, jnp.asarray(v), jnp.asarray(r), jnp.asarray(done), jnp.asarray(term),
                        jnp.asarray(fv), None, None)
    g, lam = 0.9, 0.8
    adv, ret = ppo.gae(tr, jnp.asarray(last), g, lam)
    ref = np.zeros((T, E))
    for e in range(E):
        for t in range(T):
            total, coef = 0.0, 1.0
            for k in range(t, T):
                nxt = (0.0 if term[k, e] else fv[k, e]) if done[k, e] else (v[k + 1, e] if k + 1 < T else last[e])
                total += coef * (r[k, e] + g * nxt - v[k, e])
                if done[k, e]:
                    break
                coef *= g * lam
            ref[t, e] = total
    np.testing.assert_allclose(np.asarray(adv), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ref + v, rtol=1e-5, atol=1e-5)


def test_running_stats_match_numpy():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (5, 17, 64)]
    stats = ppo.init_stats(4)
    for b in batches:
        stats = ppo.update_stats(stats, jnp.asarray(b))
    full = np.concatenate(batches)
    np.testing.assert_allclose(np.asarray(stats.mean), full.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), full.var(0), rtol=1e-4)
    assert float(stats.count) == len(full)


def test_checkpoint_round_trip_and_resume(tmp_path):
    """load_policy gives identical actions; 10 + resume 10 iterations equal 20 straight, bit for bit."""
    runner20, _ = trained()
    runner10, _ = chunk(10)(initial())
    ppo.save_checkpoint(tmp_path / "checkpoints", runner10, CONFIG, ENV)
    assert ppo.latest_step(tmp_path / "checkpoints") == 10 and ppo.load_config(tmp_path) == CONFIG
    messages = []
    resumed, hist = ppo.train(CONFIG, ENV, out=tmp_path, resume=True, progress=False, runner=initial(),
                              chunk_fn=chunk, log=messages.append)
    assert "resumed" in messages[0] and int(resumed.iteration) == 20 and len(hist) == 10
    for a, b in zip(jax.tree_util.tree_leaves(resumed.params), jax.tree_util.tree_leaves(runner20.params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(resumed.env_state.env.obs), np.asarray(runner20.env_state.env.obs))
    # the final checkpoint of the resumed run (iteration 20) -> load_policy -> identical actions
    policy = ppo.load_policy(tmp_path)
    direct = ppo.make_policy(CONFIG, 1, runner20.params, runner20.obs_stats)
    obs = jax.random.normal(jax.random.PRNGKey(5), (256, 2)) * 2.0
    np.testing.assert_array_equal(np.asarray(policy(obs)), np.asarray(direct(obs)))
    assert policy(obs[0]).shape == (1,)
    assert np.all(np.abs(np.asarray(policy(obs))) <= 1.0)
    with open(tmp_path / "log.csv") as f:
        assert len(f.readlines()) == 11  # header + 10 resumed iterations


def test_a_second_training_call_compiles_nothing_and_repeats_the_first():
    """``train`` compiles its programs once per process (``training.ppo.programs``): a second call
    with the same config and env needs no XLA compile (not even a persistent-cache lookup) and gives
    the same result bit for bit; the programs compiled together (``Programs.start``) give what
    ``init_runner`` and a separately jitted chunk give."""
    config = dataclasses.replace(CONFIG, total_steps=2 * CONFIG.batch_size, iterations_per_call=2)
    compiles = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kwargs.get("fun_name"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        first, history = ppo.train(config, ENV, progress=False, log=lambda *_: None)
        compiled_first = list(compiles)
        second, history2 = ppo.train(config, ENV, progress=False, log=lambda *_: None)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert {"jit(_init_runner)", "jit(chunk)"} <= set(compiled_first), compiled_first
    assert compiles == compiled_first, compiles[len(compiled_first):]  # nothing compiled by the second call
    separate, _ = jax.jit(ppo.make_chunk(config, ENV, 2))(ppo.init_runner(config, ENV))
    for runner in (second, separate):
        for a, b in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(runner), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    timing = ("wall_s", "env_steps_per_s")
    assert [{k: v for k, v in r.items() if k not in timing} for r in history] == [
        {k: v for k, v in r.items() if k not in timing} for r in history2]


def test_start_hands_the_runner_shapes_to_a_program_compiled_beside_the_chunk():
    """``Programs.start(n, lowered)`` calls ``lowered`` once the chunk is lowered, before its compile,
    with the runner's shapes (how ``benchmarks.ppo_tasks`` starts its evaluator's compile beside
    the chunk's on an accelerator): a program compiled ahead of time from them runs on the runner
    that ``start`` returns, with the numbers of the same program jitted on it; a second start
    (nothing left to compile) hands over the same shapes."""
    config = dataclasses.replace(CONFIG, total_steps=CONFIG.batch_size, iterations_per_call=1)
    progs = ppo.Programs(config, ENV, JIT_OPTIONS)
    seen = []
    runner = progs.start(1, seen.append)
    progs.start(1, seen.append)
    real = jax.eval_shape(lambda: runner)
    assert len(seen) == 2 and all(jax.tree_util.tree_structure(s) == jax.tree_util.tree_structure(real) for s in seen)
    for s in seen:
        assert [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(s)] == [
            (x.shape, x.dtype) for x in jax.tree_util.tree_leaves(real)]
    compiled = evaluate_ppo.lower(seen[0].params, seen[0].obs_stats, EVAL_KEY).compile()
    assert float(compiled(runner.params, runner.obs_stats, EVAL_KEY)) == float(
        evaluate_ppo(runner.params, runner.obs_stats, EVAL_KEY))


def test_the_wall_clock_of_a_run_counts_its_compile():
    """The rows' ``wall_s`` start before ``Programs.start`` compiles ``init`` and the chunk (a
    comparison of trainers on wall-clock, ``training.compare``, counts every trainer's compile): the
    first row's is at least the longest of those compiles. A fresh env and an odd network size keep
    both programs out of the in-process and persistent caches."""
    config = dataclasses.replace(CONFIG, total_steps=2 * CONFIG.batch_size, iterations_per_call=2, hidden=(7,))
    compiles = {}

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles[kwargs.get("fun_name")] = duration

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        _, history = ppo.train(config, PointMass(), progress=False, log=lambda *_: None)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert {"jit(_init_runner)", "jit(chunk)"} <= set(compiles), compiles
    assert history[0]["wall_s"] >= max(compiles["jit(_init_runner)"], compiles["jit(chunk)"])


def test_wall_clock_budget_stops_after_the_call_that_spends_it(tmp_path):
    """``max_wall_s=0`` stops after the first jitted call (10 of 20 iterations), checkpointed there."""
    messages = []
    runner, hist = ppo.train(CONFIG, ENV, out=tmp_path, progress=False, runner=initial(), chunk_fn=chunk,
                             log=messages.append, max_wall_s=0.0)
    assert int(runner.iteration) == 10 and len(hist) == 10
    assert any("wall-clock budget" in m for m in messages)
    assert ppo.latest_step(tmp_path / "checkpoints") == 10


def test_only_process_zero_writes_the_log_of_a_multi_host_run(tmp_path, monkeypatch):
    """The processes of a multi-host run share ``out``: a process other than 0 writes no ``log.csv``
    (orbax, which also asks ``jax.process_index``, leaves the checkpoint files to process 0)."""
    monkeypatch.setattr(jax, "process_index", lambda *args, **kwargs: 1)
    _, hist = ppo.train(CONFIG, ENV, out=tmp_path, progress=False, runner=initial(), chunk_fn=chunk,
                        log=lambda *_: None, max_wall_s=0.0)
    assert len(hist) == 10 and not (tmp_path / "log.csv").exists()


def test_nan_observations_do_not_crash():
    """A non-finite observation (an env that blew up) yields a finite action and value."""
    runner, _ = trained()
    policy = ppo.make_policy(CONFIG, 1, runner.params, runner.obs_stats)
    a = policy(jnp.array([jnp.nan, jnp.inf], jnp.float32))
    assert np.all(np.isfinite(np.asarray(a)))


def test_sb3_script_runs_updates(tmp_path):
    """training.sb3: PPO and SAC on the SB3 adapter make their updates; load_policy matches predict."""
    import csv

    from training import sb3

    model, summary = sb3.train(ENV, "PPO", total_steps=128, num_envs=4, out=str(tmp_path), progress=False,
                               log=lambda *_: None, n_steps=16, batch_size=32, n_epochs=2)
    assert summary["env_steps"] == 128 and model._n_updates == 4  # 2 rollouts x 2 epochs
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    # SB3 dumps its log before each update, so the CSV shows the first update's metrics
    assert [int(float(r["train/n_updates"])) for r in rows if r.get("train/n_updates")] == [2]
    assert all(np.isfinite(float(r["train/value_loss"])) for r in rows if r.get("train/value_loss"))
    policy = sb3.load_policy(str(tmp_path))
    obs = np.random.default_rng(0).normal(size=(8, 2)).astype(np.float32)
    expected = model.predict(model.get_env().normalize_obs(obs), deterministic=True)[0]
    np.testing.assert_array_equal(policy(obs), expected)
    sac, summary = sb3.train(ENV, "SAC", total_steps=32, num_envs=4, out=None, progress=False,
                             log=lambda *_: None, learning_starts=16, batch_size=16)
    assert summary["env_steps"] == 32 and sac._n_updates == 4  # one gradient step per vector step after 16


def test_cli_flags_and_config_errors():
    """Every PPOConfig field is a CLI flag; bad settings raise ValueErrors naming the parameter."""
    import argparse

    args = ppo.add_config_args(argparse.ArgumentParser()).parse_args(
        ["--env", "ShipArm", "--total-steps", "4096", "--num-envs", "8", "--hidden", "32", "16",
         "--anneal-lr", "false", "--env-kwargs", '{"prediction": "oracle"}', "--out", "/tmp/x"])
    config = ppo.config_from_args(args)
    assert (config.env, config.total_steps, config.num_envs, config.hidden, config.anneal_lr) == (
        "ShipArm", 4096, 8, (32, 16), False)
    assert config.num_iterations == 4096 // (8 * 64) and args.out == "/tmp/x"
    assert ppo.PPOConfig(total_steps=10 * 64, num_envs=1, iterations_per_call=4).num_iterations == 12
    with pytest.raises(ValueError, match="num_minibatches must divide PPOConfig.num_steps, got 4 and 30"):
        ppo.PPOConfig(num_steps=30, num_minibatches=4)
    with pytest.raises(ValueError, match="learning_rate"):
        ppo.PPOConfig(learning_rate=float("nan"))
    with pytest.raises(ValueError, match="num_envs"):
        ppo.PPOConfig(num_envs=0)
    with pytest.raises(ValueError, match="unknown task"):
        ppo.config_env(ppo.PPOConfig(env="Submarine"))


def residual_acceleration(env, wrapped):
    """``jit((state, residual action) -> qddot)``: the forced-base forward dynamics (eq. 3.16) under
    the torques the residual env commands."""
    from jaxvm import forced, waves

    @functools.partial(jax.jit, compiler_options=JIT_OPTIONS)
    def accel(state, a):
        sim, params = wrapped.task_state(state).sim, state.params
        tau = params["torque_limit"] * wrapped.task_action(state, a)
        return forced.forward_dynamics(env.episode_model(params), lambda t: waves.base_motion(sim.motion, t), sim.t,
                                       sim.q, sim.qdot, tau)

    return accel


def test_residual_ship_env_corrects_the_compensating_controller():
    """envs.residual on ShipArm (float64, the seed's roll): from rest at the start, a reference
    shift of ``scale a`` makes the compensating computed-torque law command the joint acceleration
    ``omega^2 scale a`` (omega = 4), which the forced-base forward dynamics (eq. 3.16, Cholesky of
    M_qq) reproduces to 1e-9; a zero action (the baseline itself) holds the arm still on the rolling ship;
    in the goal window the shift has faded out (the action changes nothing)."""
    import envs
    from envs import residual

    env = envs.make_functional("ShipArm", motion="roll", dtype=jnp.float64)
    ref = residual.ResidualEnv(env, "reference", 0.5)
    s = env.reset(jax.random.PRNGKey(0), dict(env.default_params(), roll_phase=jnp.asarray(0.7, jnp.float64)))
    actions = jnp.array([[0.0, 0.0, 0.0, 0.0], [0.1, -0.2, 0.3, -0.1]])

    accel = residual_acceleration(env, ref)
    qdd = jax.vmap(accel, (None, 0))(s, actions)
    np.testing.assert_allclose(qdd, 16.0 * 0.5 * actions, atol=1e-9)
    # same shapes: no recompile
    late = dataclasses.replace(s, sim=dataclasses.replace(s.sim, t=jnp.asarray(8.5, jnp.float64)))
    qdd_late = np.asarray(jax.vmap(accel, (None, 0))(late, actions))
    np.testing.assert_array_equal(qdd_late[0], qdd_late[1])
    assert ref.observation_size == env.observation_size
    torque = ppo.config_env(ppo.PPOConfig(env="ShipArmResidual", env_kwargs={
        "residual": "torque", "residual_scale": [0.1, 0.25, 0.25, 0.25]}))
    assert torque.kind == "torque" and np.all(torque.scale == [0.1, 0.25, 0.25, 0.25])
    with pytest.raises(ValueError, match="residual"):
        envs.make_functional("ShipArmResidual", residual="bogus")
    with pytest.raises(ValueError, match="ShipArm"):
        residual.ResidualEnv(ENV, "torque")


def test_rate_residual_integrates_the_shift_and_keeps_it_in_the_observation():
    """``kind="rate"`` (float64, the seed's roll): the action is the rate of the reference shift, so
    after k steps of a constant action the shift is ``k dt scale a`` and ends the observation; from
    rest at the start with a shift sigma the compensating computed torque commands the joint
    acceleration ``omega^2 sigma + 2 omega scale a`` (omega = 4), which the forced-base forward
    dynamics reproduces; a zero action with zero shift is the baseline controller; reset clears the
    shift; in the goal window the shift has faded out."""
    import envs
    from envs import residual

    env = envs.make_functional("ShipArm", motion="roll", dtype=jnp.float64)
    scale = np.array([0.2, 1.0, 1.0, 2.0])
    rate = residual.ResidualEnv(env, "rate", scale)
    assert rate.observation_size == env.observation_size + 4
    s0 = rate.reset(jax.random.PRNGKey(0), dict(env.default_params(), roll_phase=jnp.asarray(0.7, jnp.float64)))
    np.testing.assert_array_equal(s0.sim.shift, 0.0)
    np.testing.assert_array_equal(s0.obs[:-4], env.reset(jax.random.PRNGKey(0), s0.params).obs)
    baseline = baselines.ship_arm_policy(env, True)(rate.task_state(s0))
    np.testing.assert_allclose(rate.task_action(s0, jnp.zeros(4)), baseline, atol=1e-12)
    a = jnp.array([0.5, -0.3, 0.8, -0.6])
    step = jax.jit(rate.step, compiler_options=JIT_OPTIONS)
    s = s0
    for _ in range(3):
        s = step(s, a)
    np.testing.assert_allclose(s.sim.shift, 3 * env.dt * scale * np.asarray(a), rtol=1e-12)
    np.testing.assert_array_equal(s.obs[-4:], s.sim.shift)
    sigma = jnp.array([0.1, 0.2, -0.3, 0.4])

    accel = residual_acceleration(env, rate)
    shifted = rate.augment(rate.task_state(s0), sigma)
    np.testing.assert_allclose(accel(shifted, a), 16.0 * sigma + 8.0 * scale * np.asarray(a), atol=1e-9)
    task_late = rate.task_state(shifted)
    late_sim = dataclasses.replace(task_late.sim, t=jnp.asarray(8.5, jnp.float64))
    late = rate.augment(dataclasses.replace(task_late, sim=late_sim), sigma)
    np.testing.assert_array_equal(accel(late, a), accel(late, jnp.zeros(4)))
    np.testing.assert_array_equal(rate.reset(jax.random.PRNGKey(1)).sim.shift, 0.0)
    bad = step(s, jnp.array([jnp.nan, 0.0, 3.0, 0.0]))  # NaN -> 0, 3 -> 1, flagged; the shift stays finite
    assert bool(bad.info["bad_action"]) and not bool(s.info["bad_action"])
    np.testing.assert_allclose(bad.sim.shift, s.sim.shift + env.dt * scale * np.array([0, 0, 1, 0]), rtol=1e-12)
    with pytest.raises(ValueError, match="residual"):
        residual.ResidualEnv(env, "bogus")


def test_rate_residual_policy_of_a_config_runs_on_the_task_scenarios():
    """The env of a rate-residual PPOConfig (the registered task ``ShipArmResidual``) wraps the same
    ShipArm object the scenarios come from (``envs.make_functional`` caches it); from the baselines'
    scenario states augmented with a zero shift, a zero policy is the compensating controller
    itself, step for step."""
    import envs
    from training import evaluate, trajopt

    cfg = ppo.PPOConfig(env="ShipArmResidual", env_kwargs={"residual": "rate", "residual_scale": [0.2, 1.0, 1.0, 2.0],
                                                           "episode_time": 1.0, "window": 0.5})
    policy_env = ppo.config_env(cfg)
    env = policy_env.env
    assert env is envs.make_functional("ShipArm", episode_time=1.0, window=0.5)
    _, states0 = trajopt.scenarios(env, 2, 0)
    assert policy_env.observation_size == env.observation_size + 4
    info, _, _ = evaluate.run_episodes(policy_env, jax.vmap(policy_env.augment)(states0),
                                       lambda s, k: jnp.zeros(4))
    baseline = baselines.task_baselines(env)["compensating CT"]
    info_ct, _, _ = evaluate.run_episodes(env, states0, lambda s, k: baseline(s))
    np.testing.assert_allclose(info["effort_rate"], info_ct["effort_rate"], rtol=1e-5)  # float32
    np.testing.assert_allclose(info["goal_error"], info_ct["goal_error"], rtol=1e-5, atol=1e-6)


def test_rate_residual_env_is_a_checked_gymnasium_env_and_records_video(tmp_path):
    """The residual env behind Gymnasium's single-env face: ``check_env`` passes with no warning
    (the shift's observation entries unbounded), and ``training.ppo.record_video`` renders an
    evaluation episode of a residual policy through MuJoCo's renderer (the task's own hooks)."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    import envs
    from envs import residual
    from envs.gym_env import JaxvmEnv

    task = envs.make_functional("ShipArm", episode_time=4.0, window=1.0, dt=0.2, substeps=1)
    wrapped = residual.ResidualEnv(task, "rate", (0.2, 1.0, 1.0, 2.0))
    env = JaxvmEnv(wrapped)
    assert env.observation_space.shape == (task.observation_size + 4,)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    result = ppo.record_video(wrapped, lambda obs: jnp.zeros(4), tmp_path / "eval.gif")
    assert result is not None, "rendering failed"
    total, frames = result
    assert frames == task.max_episode_steps + 1 and np.isfinite(total)
    assert (tmp_path / "eval.gif").stat().st_size > 1000


def test_torque_residual_reach_fade_scales_the_correction_by_the_distance():
    """``residual_reach_fade`` (envs.residual): the correction is ``clip(d / reach_fade, 0, 1) scale a``
    with d the end-effector distance of the current state: the full residual far from the target, a
    fraction of it inside ``reach_fade``, none at the target; off (the default) it is ``scale a``;
    a negative value and a path kind are refused."""
    import envs
    from envs import residual

    kw = dict(max_episode_steps=4, substeps=1, integrator="euler")
    assert envs.make_functional("SpaceArmResidual", **kw).reach_fade == 0.1  # the default (envs.residual)
    assert envs.make_functional("AUVArmResidual", **kw).reach_fade == 0.0
    for name in ("SpaceArmResidual", "AUVArmResidual"):
        a = np.linspace(-1.0, 1.0, envs.make_functional(name, **kw).action_size)
        for fade in (0.0, 0.5, 100.0):
            env = envs.make_functional(name, residual_scale=0.25, residual_reach_fade=fade, **kw)
            s = env.reset(jax.random.PRNGKey(3))
            base = np.asarray(env.task_action(s, jnp.zeros(env.action_size)))
            d = float(s.info["distance"])
            g = 1.0 if fade == 0 else min(d / fade, 1.0)
            assert fade != 100.0 or g < 0.01  # deep inside the fade: almost no correction
            np.testing.assert_allclose(np.asarray(env.task_action(s, a)), np.clip(base + 0.25 * g * a, -1, 1),
                                       rtol=1e-5, atol=1e-6)
            at = dataclasses.replace(s, info=dict(s.info, distance=jnp.zeros_like(s.info["distance"])))
            expect = base if fade else np.clip(base + 0.25 * a, -1, 1)
            np.testing.assert_allclose(np.asarray(env.task_action(at, a)), expect, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reach_fade"):
        envs.make_functional("SpaceArmResidual", residual_reach_fade=-0.1, **kw)
    with pytest.raises(ValueError, match="reach_fade"):
        residual.ResidualEnv(envs.make_functional("ShipArm"), "rate", 0.5, 1.0, reach_fade=0.1)


def test_torque_residual_on_space_and_auv_and_the_held_out_evaluation(tmp_path, unoptimized_xla):
    """``SpaceArmResidual`` / ``AUVArmResidual`` (envs.residual, kind "torque"): a zero action is the
    task's reference baseline, a residual adds ``scale a`` to it (clipped to [-1, 1]), and the path
    kinds are refused off ShipArm. ``training.evaluate.make_policy_evaluator`` reports the task's
    own actions (its effort is the baseline's for a zero policy, not the zero residual's), and the
    wide scenarios spread beyond the training draws. A policy-only checkpoint acts like the full
    one and is refused for resume."""
    import envs
    from envs import residual
    from training import evaluate

    kw = dict(max_episode_steps=4, substeps=1, integrator="euler")  # cheap to compile
    for name, task in (("SpaceArmResidual", "SpaceArm"), ("AUVArmResidual", "AUVArm")):
        env = envs.make_functional(name, residual_scale=0.25, **kw)
        assert env.env is envs.make_functional(task, **kw) and env.kind == "torque"
        s = env.reset(jax.random.PRNGKey(3))
        base = np.asarray(baselines.task_baselines(env.env)[next(iter(baselines.task_baselines(env.env)))](s))
        a = np.linspace(-1.0, 1.0, env.action_size)
        np.testing.assert_array_equal(np.asarray(env.task_action(s, jnp.zeros(env.action_size))), base)
        np.testing.assert_allclose(np.asarray(env.task_action(s, a)), np.clip(base + 0.25 * a, -1, 1), atol=1e-6)
        with pytest.raises(ValueError, match="ShipArm"):
            residual.ResidualEnv(env.env, "rate")
    space = envs.make_functional("SpaceArm", **kw)
    narrow = np.asarray(evaluate.scenario_states(space, 64, 0)[1].params["base_inertia_scale"])
    wide = np.asarray(evaluate.scenario_states(space, 64, 0, wide=True)[1].params["base_inertia_scale"])
    assert np.abs(narrow - 1).max() <= 0.2 + 1e-6 < np.abs(wide - 1).max() <= 0.4 + 1e-6

    cfg = ppo.PPOConfig(env="SpaceArmResidual", env_kwargs=dict(kw, residual_scale=0.25), num_envs=2,
                        num_steps=4, num_minibatches=1, hidden=(8,))
    runner = ppo.init_runner(cfg, ppo.config_env(cfg), JIT_OPTIONS)
    zero = jax.tree_util.tree_map(jnp.zeros_like, runner.params)  # mean 0: the baseline itself
    m = evaluate.make_policy_evaluator(cfg, episodes=3, seed=5)(zero, runner.obs_stats)
    # both distributions through one program, compiled once from the parameters' shapes
    both = evaluate.PolicyEvaluator(cfg, episodes=3, seed=5)
    shapes = jax.eval_shape(lambda: (runner.params, runner.obs_stats))
    compiles = []
    listener = lambda event, duration, **kw: compiles.append(kw.get("fun_name")) if (  # noqa: E731
        event == "/jax/core/compile/backend_compile_duration") else None
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        both.compile(*shapes)
        train, wide = both(zero, runner.obs_stats, "train"), both(zero, runner.obs_stats, "wide")
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles.count("jit(policy_evaluation)") == 1, compiles
    wide_alone = evaluate.make_policy_evaluator(cfg, episodes=3, seed=5, wide=True)(zero, runner.obs_stats)
    for k in m:
        np.testing.assert_array_equal(train[k], m[k], err_msg=k)
        np.testing.assert_array_equal(wide[k], wide_alone[k], err_msg=k)
    with pytest.raises(ValueError, match="distributions"):
        evaluate.PolicyEvaluator(cfg, distributions=("test",))
    _, states0 = evaluate.scenario_states(space, 3, 5)
    ref = evaluate.episode_metrics("SpaceArm", space, states0, *evaluate.run_episodes(
        space, states0, lambda st, k: baselines.space_arm_policy(space)(st)))
    for k in ("success", "effort", "attitude_max", "reach_error"):
        np.testing.assert_allclose(m[k], ref[k], rtol=1e-5, atol=1e-7, err_msg=k)
    assert np.all(m["effort"] > 0)
    ppo.save_checkpoint(tmp_path / "policy", runner, cfg, ppo.config_env(cfg), policy_only=True)
    obs = runner.env_state.env.obs
    np.testing.assert_allclose(ppo.load_policy(tmp_path / "policy")(obs),
                               ppo.make_policy(cfg, 3, runner.params, runner.obs_stats)(obs), rtol=1e-6)
    with pytest.raises(ppo.CheckpointError):
        ppo.restore_runner(tmp_path / "policy", runner)
