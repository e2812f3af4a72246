"""The functional tasks (envs.space_arm, envs.ship_arm, envs.auv_arm): interface contract (shapes,
dtypes, determinism, jit(vmap) vs a loop, bad actions, non-finite states, domain randomisation),
reward terms recomputed independently (MuJoCo C kinematics, scipy rotations), and physics checks
(free-floating momentum through MuJoCo's subtree momenta, DEM vs full dynamics, jax.grad vs
finite differences)."""

from __future__ import annotations

import dataclasses
import functools
import pickle

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxvm
from envs.auv_arm import AUVArmEnv, AUVArmSim
from envs.core import EnvState
from envs.ship_arm import ShipArmEnv, ShipArmSim
from envs.space_arm import SpaceArmEnv, SpaceArmSim
from envs.wrappers import params_from_options
from jaxvm import lie, waves

# Small, fast configurations for the interface tests (float32, the default dtype).
ENVS = {
    "space": lambda: SpaceArmEnv(integrator="euler", substeps=1, max_episode_steps=4),
    "auv": lambda: AUVArmEnv(integrator="euler", substeps=1, max_episode_steps=4),
    "ship": lambda: ShipArmEnv(motion="roll", prediction="oracle", substeps=1, episode_time=0.4, window=0.2,
                               horizon=2),
}


@pytest.fixture(scope="module", autouse=True)
def fast_compiles():
    """XLA without most optimisations for this module: compile time dominates these tests (the
    computations are tiny); restored afterwards so other modules compile as usual."""
    previous = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", previous)


@functools.cache
def make(name):
    """The env, jitted reset and a jitted step that takes float32 actions (one compile each)."""
    env = ENVS[name]()
    step = jax.jit(env.step)
    return env, jax.jit(env.reset), lambda s, a: step(s, jnp.asarray(a, jnp.float32))


@functools.cache
def jitted_sample_params(name):
    return jax.jit(make(name)[0].sample_params)


@functools.cache
def batched_step(name):
    step = jax.jit(jax.vmap(make(name)[0].step))
    return lambda s, a: step(s, jnp.asarray(a, jnp.float32))


def tree_index(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def rollout(env, state, actions):
    """lax.scan of env.step over actions (T, A): final state and the stacked states."""
    def body(s, a):
        s = env.step(s, a)
        return s, s
    return jax.lax.scan(body, state, actions)


def assert_trees_equal(a, b, rtol=0.0, atol=0.0):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(la, lb, strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        y = np.asarray(y)
        # float32: entries are compared on the scale of their whole array (a stiff light wrist's
        # small velocity next to a large one differs by rounding of the large one's size)
        scale = float(np.max(np.abs(y))) if y.size and np.issubdtype(y.dtype, np.floating) else 0.0
        np.testing.assert_allclose(np.asarray(x), y, rtol=rtol, atol=max(atol, rtol * scale))


# -- the interface contract, for every task ------------------------------------------------------
@pytest.mark.parametrize("name", sorted(ENVS))
def test_shapes_dtypes_and_info_keys(name):
    env, reset, step = make(name)
    s0 = reset(jax.random.PRNGKey(0))
    s1 = step(s0, jnp.zeros(env.action_size))
    for s in (s0, s1):
        assert isinstance(s, EnvState)
        assert s.obs.shape == (env.observation_size,) and s.obs.dtype == jnp.float32
        assert s.reward.shape == () and s.reward.dtype == jnp.float32
        assert s.terminated.dtype == jnp.bool_ and s.truncated.dtype == jnp.bool_
        assert s.steps.dtype == jnp.int32
        assert bool(jnp.all(jnp.isfinite(s.obs)))
    assert float(s0.reward) == 0.0 and int(s0.steps) == 0 and int(s1.steps) == 1
    assert sorted(s0.info) == sorted(s1.info)  # Gymnasium needs the same keys after reset and step
    for k in s0.info:
        assert s0.info[k].shape == s1.info[k].shape == () and s0.info[k].dtype == s1.info[k].dtype, k
    assert {"nonfinite", "bad_action", "failure"} <= set(s0.info)
    # the reward is the sum of its reported terms
    terms = [v for k, v in s1.info.items() if k.startswith("reward_")]
    np.testing.assert_allclose(float(s1.reward), float(sum(terms)), rtol=1e-6, atol=1e-6)
    assert not bool(s1.info["bad_action"]) and not bool(s1.info["nonfinite"])


@pytest.mark.parametrize("name", sorted(ENVS))
def test_determinism_and_truncation(name):
    env, reset, step = make(name)
    a = jnp.linspace(-0.5, 0.5, env.action_size)
    runs = []
    for key in (0, 0, 1):
        s = reset(jax.random.PRNGKey(key))
        for _ in range(env.max_episode_steps):
            assert not bool(s.truncated)
            s = step(s, a)
        runs.append(s)
    assert_trees_equal(runs[0], runs[1])
    assert not np.allclose(runs[0].obs, runs[2].obs)  # another key, another episode
    assert bool(runs[0].truncated) or bool(runs[0].terminated)
    assert int(runs[0].steps) == env.max_episode_steps


@pytest.mark.parametrize("name", sorted(ENVS))
def test_jit_vmap_matches_a_python_loop(name):
    env, reset, step = make(name)
    B = 3
    states = [reset(k) for k in jax.random.split(jax.random.PRNGKey(2), B)]
    actions = jax.random.uniform(jax.random.PRNGKey(3), (2, B, env.action_size), minval=-1, maxval=1)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    for t in range(2):
        batch = batched_step(name)(batch, actions[t])
        states = [step(s, actions[t, i]) for i, s in enumerate(states)]
    for i in range(B):
        assert_trees_equal(tree_index(batch, i), states[i], rtol=2e-5, atol=2e-6)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_bad_actions_are_clipped_and_flagged(name):
    env, reset, step = make(name)
    s = reset(jax.random.PRNGKey(4))
    bad = jnp.zeros(env.action_size).at[0].set(jnp.nan)
    if env.action_size > 1:
        bad = bad.at[1].set(jnp.inf)
    clipped = step(s, jnp.full(env.action_size, 3.0))
    for a in (bad, jnp.full(env.action_size, 3.0)):
        out = step(s, a)
        assert bool(out.info["bad_action"]) and not bool(out.info["nonfinite"])
        assert bool(jnp.all(jnp.isfinite(out.obs))) and bool(jnp.isfinite(out.reward))
    # out-of-range actions act as the clipped ones
    assert_trees_equal(clipped.sim, step(s, jnp.ones(env.action_size)).sim)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_nonfinite_state_terminates_with_the_flag(name):
    env, reset, step = make(name)
    s = reset(jax.random.PRNGKey(5))
    nan_sim = jax.tree_util.tree_map(
        lambda x: jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x, s.sim)
    poisoned = dataclasses.replace(s, sim=nan_sim)
    out = step(poisoned, jnp.zeros(env.action_size))
    assert bool(out.terminated) and bool(out.info["nonfinite"]) and not bool(out.truncated)
    assert bool(jnp.all(jnp.isfinite(out.obs))) and float(out.reward) == 0.0
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in out.info.values())
    assert not bool(step(s, jnp.zeros(env.action_size)).info["nonfinite"])


@pytest.mark.parametrize("name", sorted(ENVS) + ["ship_sea_state"])
def test_domain_randomisation_changes_every_parameter(name):
    env = ShipArmEnv() if name == "ship_sea_state" else make(name)[0]
    nominal = env.default_params()
    p1 = env.sample_params(jax.random.PRNGKey(6), nominal)
    p2 = env.sample_params(jax.random.PRNGKey(7), nominal)
    assert sorted(p1) == sorted(nominal) and sorted(env.randomization) == sorted(set(nominal) - {"wave_seed"})
    for k in nominal:
        assert p1[k].shape == jnp.shape(nominal[k]) and p1[k].dtype == nominal[k].dtype, k
        assert not np.allclose(p1[k], p2[k]), k
        assert not np.allclose(p1[k], nominal[k]), k
        if k in env.randomization:  # within the documented half-widths (relative or absolute)
            x0 = np.asarray(nominal[k], float)
            w = np.asarray(env.randomization[k], float) * (np.abs(x0) if k in env.relative_keys else 1.0)
            assert np.all(np.abs(np.asarray(p1[k], float) - x0) <= w + 1e-6), k
    if name == "ship_sea_state":
        return
    # reset(key) draws its episode's parameters with sample_params from part of the key
    key = jax.random.PRNGKey(8)
    s = make(name)[1](key)
    assert_trees_equal(s.params, env.sample_params(jax.random.split(key)[1]), rtol=1e-6)


def documented_layout(name, env):
    """The observation blocks of the module docstrings: (name, size, low, high), written out here."""
    inf, n = np.inf, env.model.n
    unit = [("rot6d", 6, -1.0, 1.0)]
    if name == "space":
        return unit + [("twist", 6, -inf, inf), ("sincos", 2 * n, -1.0, 1.0),
                       ("qdot", n, -env.max_joint_speed, env.max_joint_speed), ("positions", 6, -inf, inf),
                       ("attitude", 3, -min(np.pi, env.max_attitude_error), min(np.pi, env.max_attitude_error))]
    if name == "auv":
        return unit + [("twist", 6, -inf, inf), ("sincos", 2 * n, -1.0, 1.0),
                       ("qdot", n, -env.max_joint_speed, env.max_joint_speed), ("positions", 6, -inf, inf),
                       ("station", 3, -env.max_station_error, env.max_station_error), ("current", 3, -inf, inf)]
    return [("sincos", 6, -1.0, 1.0), ("rail", 1, -env.rail_limit, env.rail_limit),
            ("qdot", n, -env.max_joint_speed, env.max_joint_speed), ("goal_error", n, -inf, inf),
            ("time_left", 1, 0.0, 1.0), ("rot6d", 6, -1.0, 1.0), ("ship", 15 + 6 * env.horizon, -inf, inf)]


def block(layout, name):
    start = 0
    for k, size, _, _ in layout:
        if k == name:
            return slice(start, start + size)
        start += size
    raise KeyError(name)


def beyond_limits(name, env, s):
    """Copies of state s each pushed past one termination limit: {block: state}."""
    def physics(**kw):
        return dataclasses.replace(s, sim=dataclasses.replace(s.sim, physics=dataclasses.replace(s.sim.physics, **kw)))
    fast = 2.0 * env.max_joint_speed
    if name == "ship":
        def sim(**kw):
            return dataclasses.replace(s, sim=dataclasses.replace(s.sim, **kw))
        return {"qdot": sim(qdot=s.sim.qdot.at[1].set(fast)), "rail": sim(q=s.sim.q.at[0].set(1.5 * env.rail_limit))}
    out = {"qdot": physics(v=s.sim.physics.v.at[6].set(fast))}
    if name == "space":
        turn = jnp.array([0.0, 0.0, 1.5 * env.max_attitude_error], jnp.float32)
        out["attitude"] = physics(R=s.sim.R0 @ lie.so3_exp(turn))
    else:
        out["station"] = physics(p=jnp.array([1.5 * env.max_station_error, 0.0, 0.0], jnp.float32))
    return out


@pytest.mark.parametrize("name", sorted(ENVS))
def test_observation_bounds_follow_the_task_and_hold(name):
    """observation_bounds() is the documented box (unit-norm entries, termination limits, inf where
    there is none); every observation of running episodes at random full-scale torques lies in it;
    a state past a termination limit terminates (so the limit bounds every running observation)."""
    env, reset, step = make(name)
    layout = documented_layout(name, env)
    low, high = env.observation_bounds()
    np.testing.assert_array_equal(low, np.concatenate([np.full(n, lo) for _, n, lo, _ in layout]))
    np.testing.assert_array_equal(high, np.concatenate([np.full(n, hi) for _, n, _, hi in layout]))
    B = 3
    keys = jax.random.split(jax.random.PRNGKey(20), B)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[reset(k) for k in keys])
    signs = np.sign(np.random.default_rng(0).standard_normal((env.max_episode_steps, B, env.action_size)))
    running = [np.asarray(batch.obs)]
    for a in signs:
        batch = batched_step(name)(batch, a)
        running.append(np.asarray(batch.obs)[~np.asarray(batch.terminated)])
    running = np.concatenate(running)
    assert np.all((running >= low) & (running <= high))
    s = reset(jax.random.PRNGKey(21))
    for what, pushed in beyond_limits(name, env, s).items():
        out = step(pushed, jnp.zeros(env.action_size))
        assert bool(out.terminated) and bool(out.info["failure"]), what
        # failing is penalised in every task (the other terms are mostly costs, so ending early would pay)
        assert float(out.info["reward_failure"]) == -env.w_failure, what
        obs = np.asarray(out.obs)[block(layout, what)]
        assert np.any((obs < low[block(layout, what)]) | (obs > high[block(layout, what)])), what


# -- SpaceArm: reward terms and physics ---------------------------------------------------------
def mujoco_kinematics(env, state):
    """MuJoCo's forward kinematics of the exported model at the env's qpos: (data, base rotation)."""
    mj = mujoco.MjModel.from_xml_string(env.mjcf_model())
    d = mujoco.MjData(mj)
    d.qpos[:] = env.render_qpos(state)
    mujoco.mj_kinematics(mj, d)
    return d, Rotation.from_quat(np.roll(d.qpos[3:7], -1))  # MuJoCo (w, x, y, z) -> scipy (x, y, z, w)


def run_actions(name, key, actions):
    env, reset, step = make(name)
    s = reset(jax.random.PRNGKey(key))
    for a in actions:
        s = step(s, a)
    return env, s


def test_space_arm_reward_terms_against_mujoco_kinematics():
    a = jnp.array([0.9, -0.7, 0.4])
    env, s = run_actions("space", 9, [a] * 3)
    d, R = mujoco_kinematics(env, s)
    target = np.asarray(s.params["target"], float)
    dist = np.linalg.norm(d.site("end_effector").xpos - target)
    R0 = Rotation.from_rotvec(np.asarray(s.params["base_rotvec"], float))
    angle = (R0.inv() * R).magnitude()
    expected = dict(distance=-env.w_distance * dist, hold=env.w_hold * float(dist < env.hold_radius),
                    attitude=-env.w_attitude * angle**2, effort=-env.w_effort * float(np.mean(np.asarray(a) ** 2)),
                    failure=0.0)
    assert not bool(s.terminated)
    for k, v in expected.items():
        np.testing.assert_allclose(float(s.info[f"reward_{k}"]), v, rtol=1e-4, atol=1e-6, err_msg=k)
    np.testing.assert_allclose(float(s.reward), sum(expected.values()), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(float(s.info["distance"]), dist, rtol=1e-5)
    np.testing.assert_allclose(float(s.info["attitude_error"]), angle, rtol=1e-3, atol=1e-6)
    # observation blocks: target and end-effector error in the base frame
    Rm = R.as_matrix()
    np.testing.assert_allclose(s.obs[-9:-6], Rm.T @ (target - d.qpos[:3]), atol=1e-5)
    np.testing.assert_allclose(s.obs[-6:-3], Rm.T @ (d.site("end_effector").xpos - target), atol=1e-5)


def test_space_arm_near_barrier_and_final_terms():
    """The optional terms of envs.space_arm: the cone bonus ``w_near max(0, 1 - d / near_radius)``,
    the attitude barrier ``-w_barrier (max(0, |att| - barrier_start) / (max_attitude_error -
    barrier_start))^2`` and the final-distance cost ``-w_final d`` on the truncating step only."""
    env = SpaceArmEnv(dtype=jnp.float64, integrator="euler", substeps=1, max_episode_steps=4, w_near=3.0,
                      near_radius=2.0, w_barrier=7.0, barrier_start=0.001, w_final=11.0)
    s = env.reset(jax.random.PRNGKey(5))
    assert float(s.info["reward_near"]) == float(s.info["reward_final"]) == 0.0  # reset reports zeros
    a = jnp.array([1.0, -1.0, 1.0])
    for k in range(4):
        s = env.step(s, a)
        d, att = float(s.info["distance"]), float(s.info["attitude_error"])
        assert not bool(s.terminated) and bool(s.truncated) == (k == 3)
        np.testing.assert_allclose(float(s.info["reward_near"]), 3.0 * max(0.0, 1.0 - d / 2.0), rtol=1e-12)
        over = max(0.0, att - 0.001) / (env.max_attitude_error - 0.001)
        np.testing.assert_allclose(float(s.info["reward_barrier"]), -7.0 * over**2, rtol=1e-9, atol=1e-300)
        np.testing.assert_allclose(float(s.info["reward_final"]), -11.0 * d if k == 3 else 0.0, rtol=1e-12)
        assert k == 0 or att > 0.001  # the barrier is active after the first step
        terms = sum(float(v) for name, v in s.info.items() if name.startswith("reward_"))
        np.testing.assert_allclose(float(s.reward), terms, rtol=1e-12)
    off = SpaceArmEnv(dtype=jnp.float64, integrator="euler", substeps=1, max_episode_steps=4, w_near=0.0,
                      w_barrier=0.0, w_final=0.0).step(env.reset(jax.random.PRNGKey(5)), a)
    assert all(float(off.info[f"reward_{k}"]) == 0.0 for k in ("near", "barrier", "final"))
    with pytest.raises(ValueError, match="barrier_start"):
        SpaceArmEnv(w_barrier=1.0, barrier_start=0.5)
    SpaceArmEnv(max_attitude_error=0.2)  # the barrier off: its default start may exceed the limit
    with pytest.raises(ValueError, match="near_radius"):
        SpaceArmEnv(near_radius=0.0)


@functools.cache
def space64(dem):
    env = SpaceArmEnv(dem=dem, dtype=jnp.float64, max_episode_steps=40)
    actions = jax.random.uniform(jax.random.PRNGKey(10), (40, 3), jnp.float64, -1, 1)
    params = env.default_params()
    s0 = env.reset(jax.random.PRNGKey(11), params)
    _, traj = jax.jit(lambda s, u: rollout(env, s, u))(s0, actions)
    return env, traj


def test_space_arm_free_floating_momentum_stays_zero():
    """An episode of random torques (2 s, RKMK4, float64): MuJoCo's subtree momenta of the
    exported model at the env's (qpos, qvel) stay zero, and the system CoM stays at the origin."""
    from jaxvm import mjcf
    env, traj = space64(False)
    mj = mujoco.MjModel.from_xml_string(env.mjcf_model())
    d = mujoco.MjData(mj)
    total_mass = float(np.sum(mj.body_mass))
    assert not bool(jnp.any(traj.terminated))
    base = mj.body(1)
    for i in (0, 13, 26, 39):
        s = tree_index(traj, i)
        d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(env.model, env.physics_state(s))
        mujoco.mj_forward(mj, d)
        mujoco.mj_subtreeVel(mj, d)
        lin = total_mass * d.subtree_linvel[1]
        ang = d.subtree_angmom[1]  # about the system CoM
        # scales: the base's own momentum, which the arm's cancels
        lin_scale = base.mass[0] * np.linalg.norm(d.qvel[:3])
        ang_scale = base.inertia.max() * np.linalg.norm(d.qvel[3:6])
        assert lin_scale > 1e-2 and ang_scale > 1e-2  # the arm does move the base
        print(f"step {i}: |p| = {np.linalg.norm(lin):.2e} of {lin_scale:.2e}, |L| = {np.linalg.norm(ang):.2e} of "
              f"{ang_scale:.2e} (RKMK4 h = 0.01 truncation), |com| = {np.linalg.norm(d.subtree_com[1]):.1e}")
        assert np.linalg.norm(lin) < 1e-7 * lin_scale + 1e-12
        assert np.linalg.norm(ang) < 1e-7 * ang_scale + 1e-12
        np.testing.assert_allclose(d.subtree_com[1], 0.0, atol=1e-9)


def test_space_arm_dem_runs_the_same_episode():
    """dem=True (SO(3) DEM dynamics) and the full free-floating model under the same torques."""
    full_env, full = space64(False)
    _, dem = space64(True)
    print(f"DEM vs full: max obs difference {float(jnp.abs(dem.obs - full.obs).max()):.1e}")
    np.testing.assert_allclose(dem.obs, full.obs, atol=1e-8)
    np.testing.assert_allclose(dem.reward, full.reward, atol=1e-8)
    assert float(jnp.abs(full.obs[-1] - full.obs[0]).max()) > 1e-2


def test_space_arm_gradient_matches_finite_differences():
    env = SpaceArmEnv(dtype=jnp.float64, integrator="euler", substeps=1)
    s0 = env.reset(jax.random.PRNGKey(12), env.default_params())

    def ret(actions):
        _, traj = rollout(env, s0, actions)
        return jnp.sum(traj.reward)

    value_and_grad = jax.jit(jax.value_and_grad(ret))  # one compile serves the gradient and the FD values
    u = 0.3 * jax.random.uniform(jax.random.PRNGKey(13), (3, 3), jnp.float64, -1, 1)
    g = value_and_grad(u)[1]
    eps = 1e-6
    fd = np.array([(value_and_grad(u.at[i, j].add(eps))[0] - value_and_grad(u.at[i, j].add(-eps))[0]) / (2 * eps)
                   for i in range(3) for j in range(3)]).reshape(3, 3)
    print(f"grad vs central FD: max rel error {np.abs(g - fd).max() / np.abs(g).max():.1e}")
    assert np.abs(g).max() > 1e-4
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)


def test_space_arm_rejects_bad_configuration():
    import jaxvm
    from jaxvm import presets
    with pytest.raises(ValueError, match="arm must be one of"):
        SpaceArmEnv(arm="hubble")
    with pytest.raises(ValueError, match="zero gravity"):
        SpaceArmEnv(model=jaxvm.build_model("SE3", [jaxvm.Link("l", None, "revolute", (0, 0, 1), 1.0, np.eye(3))],
                                            sites=[jaxvm.Site("end_effector", "l")]))
    with pytest.raises(ValueError, match="torque_limit"):
        SpaceArmEnv(model=presets.sc_3dof(), torque_limit=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="randomization"):
        SpaceArmEnv(randomization={"gravity": 1.0})


@pytest.mark.parametrize("name", ["SpaceArm", "AUVArm"])
def test_physics_options_reach_the_system_and_keep_the_numbers(name, monkeypatch):
    """impl and stages are passed to jaxvm.System (seen by a spy on System.make while env.step is
    traced), give the same episode to rounding in float64, and bad values raise naming the option."""
    import jaxvm
    cls = {"SpaceArm": SpaceArmEnv, "AUVArm": AUVArmEnv}[name]
    seen, make = [], jaxvm.System.make
    monkeypatch.setattr(jaxvm.System, "make", lambda *a, **kw: seen.append(kw) or make(*a, **kw))
    envs = [cls(dtype=jnp.float64, substeps=2, impl="dense", stages=stages) for stages in ("scan", "inline")]
    key = jax.random.PRNGKey(3)
    trajs = []
    for env in envs:
        s0 = env.reset(key, env.default_params())
        actions = 0.5 * jax.random.uniform(jax.random.PRNGKey(4), (3, env.action_size), jnp.float64, -1, 1)
        trajs.append(rollout(env, s0, actions)[1])
    assert {(kw["impl"], kw["stages"]) for kw in seen} == {("dense", "scan"), ("dense", "inline")}
    np.testing.assert_allclose(trajs[0].obs, trajs[1].obs, rtol=1e-12, atol=1e-12)
    assert float(jnp.abs(trajs[0].obs[-1] - trajs[0].obs[0]).max()) > 1e-4
    for option, value in (("impl", "batched"), ("stages", "unrolled"), ("integrator", "rk5")):
        with pytest.raises(ValueError, match=f"{option} must be one of"):
            cls(**{option: value})


# -- AUVArm: reward terms and physics ------------------------------------------------------------
def test_auv_arm_reward_terms_against_mujoco_kinematics():
    a = jnp.linspace(-0.8, 0.8, 12)
    env, s = run_actions("auv", 14, [a] * 3)
    d, R = mujoco_kinematics(env, s)
    target, p = np.asarray(s.params["target"], float), d.qpos[:3]
    dist = np.linalg.norm(d.site("end_effector").xpos - target)
    angle = R.magnitude()  # the station attitude is the identity
    expected = dict(distance=-env.w_distance * dist, hold=env.w_hold * float(dist < env.hold_radius),
                    station=-env.w_station * np.linalg.norm(p), attitude=-env.w_attitude * angle**2,
                    effort=-env.w_effort * float(np.mean(np.asarray(a) ** 2)), failure=0.0)
    assert not bool(s.terminated)
    for k, v in expected.items():
        np.testing.assert_allclose(float(s.info[f"reward_{k}"]), v, rtol=1e-4, atol=1e-6, err_msg=k)
    np.testing.assert_allclose(float(s.reward), sum(expected.values()), rtol=1e-4, atol=1e-5)
    Rm = R.as_matrix()
    c = np.asarray(s.params["current"] + s.params["current_bias"], float)
    np.testing.assert_allclose(s.obs[-12:], np.concatenate([Rm.T @ (target - p), Rm.T @ (d.site("end_effector").xpos
                               - target), -Rm.T @ p, Rm.T @ c]), atol=1e-5)


def test_auv_arm_default_weights_make_moving_the_vehicle_to_reach_a_loss():
    """The default weights (envs.auv_arm docstring, issue 22): the same episode started with the
    vehicle 1 cm off station towards the target (arm and all, so the end effector starts 1 cm
    closer) pays less, station plus distance after one step, than started on station; with the
    weights of the first AUVArm PPO run (station 1, distance 5) it paid more."""
    env, reset, step = make("auv")
    params = env.default_params()
    s = jaxvm.State.make(env.model, q=params["q0"])
    p_ee = jaxvm.end_effector_pose(env.model, s, env.end_effector)[1]
    towards = (params["target"] - p_ee) / jnp.linalg.norm(params["target"] - p_ee)
    zero = np.zeros(env.action_size)
    on, off = (step(reset(jax.random.PRNGKey(0), dict(params, base_offset=shift)), zero)
               for shift in (jnp.zeros(3), 0.01 * towards))
    d_station = float(off.info["station_error"] - on.info["station_error"])
    d_distance = float(on.info["distance"] - off.info["distance"])
    assert 0.008 < d_station < 0.012 and 0.008 < d_distance < 0.012  # the offset, little changed in a step
    assert float(on.info["reward_hold"]) == float(off.info["reward_hold"]) == 0.0  # both outside the hold radius
    gain = lambda s: float(s.info["reward_station"] + s.info["reward_distance"])  # noqa: E731
    assert gain(on) > gain(off)
    assert 1.0 * d_station < 5.0 * d_distance  # the old weights


def test_auv_arm_thruster_mapping_against_the_thruster_geometry():
    """Thrust per command from the preset's limits, base wrench = sum over thrusters of
    (f e_j, r_j x f e_j) from the published geometry (von Benzon et al. 2022, eq. 14)."""
    env, _, _ = make("auv")
    a = jnp.array([1.0, -1.0, 0.5, -0.5, 0.25, 0.0, -0.25, 1.0, 0.5, -0.5, 1.0, -1.0])
    tau = np.asarray(env.generalized_forces(env.default_params(), a))
    s2 = 1 / np.sqrt(2)
    flip = np.diag([1.0, -1.0, -1.0])  # the paper's NED axes -> the preset's FLU
    rz = [Rotation.from_euler("z", t).as_matrix() for t in (0.0, 5.05, 1.91, np.pi)]
    pos = [flip @ R @ [0.156, 0.111, 0.085] for R in rz]
    dirs = [flip @ Rotation.from_euler("z", b).as_matrix() @ [s2, -s2, 0.0]
            for b in (0, np.pi / 2, 3 * np.pi / 2, np.pi)]
    rz = [Rotation.from_euler("z", t).as_matrix() for t in (0.0, 4.15, 1.01, np.pi)]
    pos += [flip @ R @ [0.120, 0.218, 0.0] for R in rz]
    dirs += [flip @ [0.0, 0.0, -1.0]] * 4
    g = 9.80665
    f = [float(x) * (5.25 * g if x >= 0 else 4.1 * g) for x in np.asarray(a[:8])]
    wrench = sum(np.concatenate([fj * e, np.cross(r, fj * e)]) for fj, e, r in zip(f, dirs, pos, strict=True))
    np.testing.assert_allclose(tau[:6], wrench, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(tau[6:], np.asarray(a[8:]) * env.torque_limit, rtol=1e-6)


def test_auv_arm_current_is_galilean():
    """The hydrodynamic forces depend on the velocity relative to the water only (eq. 2.43), and
    weight and buoyancy do not depend on position: an episode in a current c equals one in still
    water started with the velocity shifted by -c, translated by c t (float64, RKMK4)."""
    env = AUVArmEnv(dtype=jnp.float64, max_episode_steps=30, substeps=4)
    params = env.default_params()
    c = jnp.array([0.3, -0.2, 0.05])
    still = dict(params, current=jnp.zeros(3))
    actions = 0.5 * jax.random.uniform(jax.random.PRNGKey(15), (30, env.action_size), jnp.float64, -1, 1)
    run = jax.jit(lambda s: rollout(env, s, actions)[1])
    s_c = env.reset(jax.random.PRNGKey(0), dict(params, current=c))
    s0 = env.reset(jax.random.PRNGKey(0), still)
    phys = s0.sim.physics
    s0 = dataclasses.replace(s0, sim=AUVArmSim(physics=dataclasses.replace(phys, v=phys.v.at[:3].add(-phys.R.T @ c))))
    traj_c, traj_0 = run(s_c), run(s0)
    t = env.dt * jnp.arange(1, 31)[:, None]
    pc, p0 = traj_c.sim.physics.p, traj_0.sim.physics.p
    assert float(jnp.abs(pc - pc[0]).max()) > 0.05  # it does move
    # exact for the flow; RKMK4's SE(3) exponential at h = 0.0125 s breaks it at ~1e-7 (a current
    # applied in the wrong frame or as an absolute velocity would be off by ~c t ~ 0.1 m)
    print(f"Galilean: max position difference {float(jnp.abs(pc - p0 - c * t).max()):.1e}")
    np.testing.assert_allclose(pc, p0 + c * t, atol=1e-6)
    np.testing.assert_allclose(traj_c.sim.physics.R, traj_0.sim.physics.R, atol=1e-6)
    np.testing.assert_allclose(traj_c.sim.physics.q, traj_0.sim.physics.q, atol=1e-6)


# -- ShipArm: reward terms, ship motion, prediction and physics ------------------------------------
def eta_numpy(motion, t):
    """eta(t) and its two derivatives from the ShipMotion's sums of sines, in numpy."""
    A, w, ph = (np.asarray(x, float) for x in (motion.amplitude, motion.frequency, motion.phase))
    arg = w * t + ph
    return (np.asarray(motion.offset, float) + np.sum(A * np.sin(arg), -1), np.sum(A * w * np.cos(arg), -1),
            -np.sum(A * w**2 * np.sin(arg), -1))


def test_ship_arm_reward_terms_and_ship_observation():
    a = jnp.array([0.6, -0.4, 0.9, -1.0])
    env, s = run_actions("ship", 16, [a] * 4)  # the last 2 of the 4 steps are in the window
    tau = np.asarray(a) * np.asarray(s.params["torque_limit"], float)
    q, qdot = np.asarray(s.sim.q, float), np.asarray(s.sim.qdot, float)
    e = np.linalg.norm(np.asarray(s.params["q_goal"], float) - q)
    failed = abs(q[0]) > env.rail_limit or np.any(np.abs(qdot) > env.max_joint_speed)
    expected = dict(effort=-env.w_effort * env.dt * np.sum(1e-6 * tau**2), goal=-env.w_goal * env.dt * e,
                    rest=-env.w_rest * env.dt * np.linalg.norm(qdot), shaping=-env.w_shaping * env.dt * e,
                    failure=-env.w_failure * float(failed))
    for k, v in expected.items():
        np.testing.assert_allclose(float(s.info[f"reward_{k}"]), v, rtol=1e-4, err_msg=k)
    # the ship block of the observation: pose from eta with scipy's zyx Euler angles
    t = float(s.sim.t)
    np.testing.assert_allclose(t, 0.4, rtol=1e-6)
    eta, eta_d, _ = eta_numpy(s.sim.motion, t)
    R = Rotation.from_euler("ZYX", eta[[5, 4, 3]]).as_matrix()
    nj = 7 + 4 + 4 + 1
    np.testing.assert_allclose(s.obs[nj:nj + 6], np.concatenate([R[:, 0], R[:, 1]]), atol=1e-5)
    np.testing.assert_allclose(s.obs[nj + 6:nj + 9], eta[:3], atol=1e-5)
    np.testing.assert_allclose(s.obs[nj + 9:nj + 12], R.T @ eta_d[:3], atol=1e-5)
    assert np.abs(eta[3:]).max() > 1e-3  # the ship does roll/pitch/yaw
    # rendering hooks: MuJoCo's kinematics at render_qpos puts the ship at eta and the arm at q
    d, R_mj = mujoco_kinematics(env, s)
    np.testing.assert_allclose(d.qpos[:3], eta[:3], atol=1e-5)
    np.testing.assert_allclose(R_mj.as_matrix(), R, atol=1e-5)
    np.testing.assert_allclose(d.qpos[7:], q, atol=1e-6)
    assert np.linalg.norm(env.markers(s)["target"] - d.site("end_effector").xpos) > 0.1  # the goal is elsewhere


def test_ship_arm_predictions():
    """Oracle: the true future eta. AR: exact on the seed's pure roll (a sinusoid obeys the
    AR(2) recursion y(k+1) = 2 cos(w h) y(k) - y(k-1)), so it matches the oracle."""
    kw = dict(motion="roll", horizon=5, horizon_dt=0.5, ar_order=4, ar_history=40, dtype=jnp.float64)
    oracle, ar = ShipArmEnv(prediction="oracle", **kw), ShipArmEnv(prediction="ar", **kw)
    params = oracle.sample_params(jax.random.PRNGKey(17))
    so, sa = jax.jit(oracle.reset)(jax.random.PRNGKey(0), params), jax.jit(ar.reset)(jax.random.PRNGKey(0), params)
    truth = np.stack([eta_numpy(so.sim.motion, 0.5 * k)[0] for k in range(1, 6)])
    assert np.abs(truth[:, 3]).max() > 0.1
    np.testing.assert_allclose(so.obs[-30:].reshape(5, 6), truth, atol=1e-12)
    np.testing.assert_allclose(sa.obs[-30:].reshape(5, 6), truth, atol=1e-7)


def test_ship_arm_dynamics_against_mujoco():
    """The forced-base arm (eq. 3.16) against MuJoCo C: the ship as a chain of slides x, y, z and
    hinges z, y, x driven along eta(t), the arm's rows of MuJoCo's M and bias give
    qdd = M_qq^-1 (tau - bias_q - M_qe eta_dd); RK4 on that, as the env does, in float64."""
    env = ShipArmEnv(dtype=jnp.float64, substeps=2, n_components=8)
    s = jax.jit(env.reset)(jax.random.PRNGKey(18), env.default_params())
    xml = env.mjcf_model().replace('<freejoint name="base"/>', "".join(
        f'<joint name="ship_{n}" type="{k}" axis="{ax}"/>' for n, k, ax in
        (("x", "slide", "1 0 0"), ("y", "slide", "0 1 0"), ("z", "slide", "0 0 1"),
         ("yaw", "hinge", "0 0 1"), ("pitch", "hinge", "0 1 0"), ("roll", "hinge", "1 0 0"))))
    mj = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(mj)
    motion = s.sim.motion
    M = np.zeros((mj.nv, mj.nv))

    def qdd(t, q, qd, tau):
        eta, eta_d, eta_dd = eta_numpy(motion, t)
        d.qpos[:] = np.concatenate([eta[:3], eta[[5, 4, 3]], q])
        d.qvel[:] = np.concatenate([eta_d[:3], eta_d[[5, 4, 3]], qd])
        mujoco.mj_forward(mj, d)
        mujoco.mj_fullM(mj, d, M)
        base_acc = np.concatenate([eta_dd[:3], eta_dd[[5, 4, 3]]])
        return np.linalg.solve(M[6:, 6:], tau - d.qfrc_bias[6:] - M[6:, :6] @ base_acc)

    # the joint chain reproduces the ship's pose R = Rz(yaw) Ry(pitch) Rx(roll), p = (surge, sway, heave)
    qdd(0.3, np.asarray(s.sim.q), np.zeros(4), np.zeros(4))
    R_env, p_env, _, _ = jax.jit(lambda m: waves.base_motion(m, 0.3))(motion)
    np.testing.assert_allclose(d.xmat[1].reshape(3, 3), R_env, atol=1e-12)
    np.testing.assert_allclose(d.xpos[1], p_env, atol=1e-12)

    step = jax.jit(env.step)
    actions = np.array([[0.2, -0.3, 0.9, 0.4], [-0.5, 0.1, 0.7, -0.2], [0.3, 0.6, 0.8, 0.1]])
    t, q, qd = 0.0, np.asarray(s.sim.q, float), np.zeros(4)
    h = env.dt / env.substeps
    for a in actions:
        s = step(s, jnp.asarray(a))
        tau = a * np.asarray(s.params["torque_limit"])
        f = lambda t, q, qd, tau=tau: (qd, qdd(t, q, qd, tau))  # noqa: E731
        for _ in range(env.substeps):
            k1 = f(t, q, qd)
            k2 = f(t + h / 2, q + h / 2 * k1[0], qd + h / 2 * k1[1])
            k3 = f(t + h / 2, q + h / 2 * k2[0], qd + h / 2 * k2[1])
            k4 = f(t + h, q + h * k3[0], qd + h * k3[1])
            q, qd = (q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                     qd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))
            t += h
    assert np.abs(qd).max() > 0.1
    dq, dqd = np.abs(s.sim.q - q).max(), np.abs(s.sim.qdot - qd).max()
    print(f"ShipArm vs MuJoCo: max |dq| {dq:.1e}, |dqdot| {dqd:.1e}")
    np.testing.assert_allclose(s.sim.q, q, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(s.sim.qdot, qd, rtol=1e-9, atol=1e-10)


# -- typed task state, ended episodes, pickling --------------------------------------------------
@pytest.mark.parametrize("name", sorted(ENVS))
def test_task_state_is_a_typed_pytree(name):
    """EnvState.sim is the task's dataclass (ShipArmSim, SpaceArmSim, AUVArmSim), after reset and step."""
    env, reset, step = make(name)
    kind = {"space": SpaceArmSim, "auv": AUVArmSim, "ship": ShipArmSim}[name]
    s = reset(jax.random.PRNGKey(30))
    out = step(s, jnp.zeros(env.action_size))
    assert type(s.sim) is kind and type(out.sim) is kind
    assert jax.tree_util.tree_structure(s.sim) == jax.tree_util.tree_structure(out.sim)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_an_ended_episode_stays_terminated(name):
    """Stepping a terminated state again (no reset) reports terminated=True, even where the physics
    is back inside every limit (here: the fresh reset physics under the terminated flags)."""
    env, reset, step = make(name)
    s = reset(jax.random.PRNGKey(21))
    for what, pushed in beyond_limits(name, env, s).items():
        out = step(pushed, jnp.zeros(env.action_size))
        assert bool(out.terminated), what
        back = dataclasses.replace(out, sim=s.sim)  # inside the limits again
        again = step(back, jnp.zeros(env.action_size))
        assert bool(again.terminated) and not bool(again.truncated), what
        assert not bool(step(s, jnp.zeros(env.action_size)).terminated)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_functional_envs_pickle(name):
    env, reset, _ = make(name)
    clone = pickle.loads(pickle.dumps(env))
    key = jax.random.PRNGKey(31)
    a = jnp.full(env.action_size, 0.4, jnp.float32)
    assert_trees_equal(jax.jit(clone.step)(jax.jit(clone.reset)(key), a), make(name)[2](reset(key), a))


# -- option and parameter validation (issue 21.8) --------------------------------------------------
BAD_OPTIONS = [  # (task, kwargs, the key the error must name)
    (ShipArmEnv, dict(motion="waves"), "motion"), (ShipArmEnv, dict(prediction="perfect"), "prediction"),
    (ShipArmEnv, dict(dt=0.0), "dt"), (ShipArmEnv, dict(dt=-0.1), "dt"),
    (ShipArmEnv, dict(substeps=0), "substeps"), (ShipArmEnv, dict(substeps=2.5), "substeps"),
    (ShipArmEnv, dict(substeps=True), "substeps"), (ShipArmEnv, dict(episode_time=0.0), "episode_time"),
    (ShipArmEnv, dict(window=0.0), "window"), (ShipArmEnv, dict(window=20.0), "window"),
    (ShipArmEnv, dict(prediction="oracle", horizon=0), "horizon"),
    (ShipArmEnv, dict(prediction="oracle", horizon_dt=0.0), "horizon_dt"),
    (ShipArmEnv, dict(prediction="ar", ar_order=0), "ar_order"),
    (ShipArmEnv, dict(prediction="ar", ar_history=5), "ar_history"),
    (ShipArmEnv, dict(n_components=0), "n_components"), (ShipArmEnv, dict(w_effort=-1.0), "w_effort"),
    (ShipArmEnv, dict(w_failure=float("nan")), "w_failure"), (ShipArmEnv, dict(rail_limit=0.0), "rail_limit"),
    (ShipArmEnv, dict(max_joint_speed=-1.0), "max_joint_speed"),
    (ShipArmEnv, dict(torque_limit=(3000.0, -300.0, 1500.0, 300.0)), "torque_limit"),
    (ShipArmEnv, dict(effort_weights=0.0), "effort_weights"),
    (ShipArmEnv, dict(q_start=(5.0, 0.0, 0.0, 0.0)), r"q_start\[0\]"),
    (ShipArmEnv, dict(randomization={"Hs": -1.0}), "Hs"),
    (ShipArmEnv, dict(randomization={"Hs": 3.0}), "Hs"),  # 2.5 +- 3 m reaches a negative wave height
    (ShipArmEnv, dict(randomization={"torque_limit": 1.5}), "torque_limit"),  # relative: flips the sign
    (ShipArmEnv, dict(randomization=[("Hs", 1.0)]), "randomization"),
    (ShipArmEnv, dict(dtype=jnp.int32), "dtype"), (ShipArmEnv, dict(model="ship_4dof"), "model"),
    (SpaceArmEnv, dict(dem="False"), "dem"), (SpaceArmEnv, dict(dem=1), "dem"),
    (SpaceArmEnv, dict(max_episode_steps=0), "max_episode_steps"), (SpaceArmEnv, dict(hold_radius=0.0), "hold_radius"),
    (SpaceArmEnv, dict(w_attitude=-10.0), "w_attitude"), (SpaceArmEnv, dict(w_failure=-1.0), "w_failure"),
    (AUVArmEnv, dict(w_failure=float("inf")), "w_failure"),
    (SpaceArmEnv, dict(max_attitude_error=0.0), "max_attitude_error"),
    (SpaceArmEnv, dict(max_joint_speed=0.0), "max_joint_speed"),
    (SpaceArmEnv, dict(randomization={"base_inertia_scale": 1.0}), "base_inertia_scale"),
    (SpaceArmEnv, dict(randomization={"qdot0": 20.0}), "qdot0"),
    (SpaceArmEnv, dict(integrator="rk45"), "integrator"), (AUVArmEnv, dict(integrator="leapfrog"), "integrator"),
    (AUVArmEnv, dict(system="nautilus"), "system"), (AUVArmEnv, dict(joint_accel=0.0), "joint_accel"),
    (AUVArmEnv, dict(hold_margin=-1.0), "hold_margin"), (AUVArmEnv, dict(hold_radius=-0.1), "hold_radius"),
    (AUVArmEnv, dict(w_station=-1.0), "w_station"), (AUVArmEnv, dict(max_station_error=0.0), "max_station_error"),
    (AUVArmEnv, dict(randomization={"drag_scale": -0.1}), "drag_scale"),
    (AUVArmEnv, dict(randomization={"base_offset": 2.0}), "base_offset"),
]


@pytest.mark.parametrize("task,kwargs,key", BAD_OPTIONS,
                         ids=[f"{t.__name__}-{'-'.join(k)}-{i}" for i, (t, k, _) in enumerate(BAD_OPTIONS)])
def test_bad_task_options_raise_naming_the_key(task, kwargs, key):
    with pytest.raises(ValueError, match=key):
        task(**kwargs)


def options_error(env, options):
    """The message of the ValueError that Gymnasium reset options raise (envs.wrappers.params_from_options)."""
    with pytest.raises(ValueError) as err:
        params_from_options(env, options)
    return str(err.value)


def test_bad_ship_arm_parameters_are_errors_not_clamped():
    env = ShipArmEnv(substeps=1, episode_time=0.4, window=0.2)
    fixed = dict(randomize=False)
    assert "Tp = 0 is outside its range (0, inf)" in options_error(env, dict(fixed, Tp=0.0))
    assert "Tp = -2 is outside its range (0, inf)" in options_error(env, dict(fixed, Tp=-2.0))
    assert "Hs = -1 is outside its range (0, inf)" in options_error(env, dict(fixed, Hs=-1.0))
    assert "wave_seed" in options_error(env, dict(fixed, wave_seed=1.7))
    assert "wave_seed = -1 is outside" in options_error(env, dict(fixed, wave_seed=-1))
    assert "payload_scale = -1 is outside its range (0, inf)" in options_error(env, dict(fixed, payload_scale=-1.0))
    assert "payload_scale = 0 is outside" in options_error(env, dict(fixed, payload_scale=0.0))
    assert "torque_limit[1] = -300 is outside" in options_error(env, dict(fixed, torque_limit=[3e3, -300, 1.5e3, 300]))
    assert "q_goal[0] = 6 is outside" in options_error(env, dict(fixed, q_goal=[6.0, 0.0, 0.0, 0.0]))
    # with randomisation the draws must stay in range too: Hs 1 +- 1.5 m reaches -0.5 m
    assert "draws of Hs" in options_error(env, dict(Hs=1.0))
    params, _ = params_from_options(env, dict(fixed, Tp=4.0, Hs=0.5, wave_seed=7))  # good values pass as given
    assert float(params["Tp"]) == 4.0 and float(params["Hs"]) == 0.5 and int(params["wave_seed"]) == 7
    roll = make("ship")[0]
    assert "roll_amplitude = -0.1 is outside its range [0, inf)" in options_error(
        roll, dict(fixed, roll_amplitude=-0.1))
    assert "roll_frequency = 0 is outside" in options_error(roll, dict(fixed, roll_frequency=0.0))


def test_bad_space_and_auv_parameters_are_errors():
    space, auv = make("space")[0], make("auv")[0]
    fixed = dict(randomize=False)
    assert "base_inertia_scale = 0 is outside its range (0, inf)" in options_error(
        space, dict(fixed, base_inertia_scale=0.0))
    assert "torque_limit[2] = -1 is outside" in options_error(space, dict(fixed, torque_limit=[1.0, 1.0, -1.0]))
    assert "qdot0[0] = 20 is outside" in options_error(space, dict(fixed, qdot0=[20.0, 0.0, 0.0]))
    assert "drag_scale = -1 is outside its range [0, inf)" in options_error(auv, dict(fixed, drag_scale=-1.0))
    assert "added_mass_scale = -0.5 is outside its range [0, inf)" in options_error(
        auv, dict(fixed, added_mass_scale=-0.5))
    assert "torque_limit[0] = -2 is outside" in options_error(auv, dict(fixed, torque_limit=[-2.0, 1.0, 1.0, 1.0]))
    assert "base_offset[0] = 2 is outside" in options_error(auv, dict(fixed, base_offset=[2.0, 0.0, 0.0]))
    # the draws of a randomised nominal value: added_mass_scale 0.1 (1 +- 0.2) stays >= 0, drag_scale 0 too
    params_from_options(auv, dict(added_mass_scale=0.1, drag_scale=0.0))


@pytest.mark.parametrize("value", ["False", 0, 1, None, np.array([True, False])])
def test_randomize_must_be_a_boolean(value):
    env = make("space")[0]
    assert "'randomize' must be True or False" in options_error(env, dict(randomize=value))
    assert "must be numeric" in options_error(env, dict(q0="0.1"))
    assert "must be numeric" in options_error(env, dict(torque_limit=True))


def test_reset_rotations_are_orthonormal_for_any_rotation_option():
    """The envs take no State from the user: the base attitude is a rotation-vector parameter,
    mapped by the exponential map (orthonormal for any finite value, even |r| >> pi)."""
    for name in ("space", "auv"):
        env, reset, _ = make(name)
        params = dict(env.default_params(), base_rotvec=jnp.array([0.3, -0.2, 0.5 if name == "auv" else 9.0]))
        R = np.asarray(env.physics_state(reset(jax.random.PRNGKey(0), params)).R, float)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
        assert np.linalg.det(R) > 0
