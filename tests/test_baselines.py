"""The tasks' baseline policies (envs.baselines): the controllers of jaxvm.control applied to the
typed task state.

* each policy is the controller it names, evaluated on the task's public state (the episode's model
  and hydrodynamics, the ship's measured motion), mapped to the normalised action;
* closed loop on the nominal episode of each task: the compensating computed torque brings the
  ship's arm to its goal while the one that ignores the ship's motion does not; resolved rate
  reaches the space arm's target; station keeping holds the AUV near its station while its arm
  reaches;
* the layering: ``jaxvm.control`` knows no task, and no module of envs/ or training/evaluate.py
  reads another module's private names.
"""

from __future__ import annotations

import ast
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm
from envs import baselines
from envs.auv_arm import AUVArmEnv
from envs.ship_arm import ShipArmEnv
from envs.space_arm import SpaceArmEnv
from jaxvm import control
from jaxvm import hydro as hydro_lib
from tests.test_env_tasks import fast_compiles  # noqa: F401 (autouse: most XLA optimisations off here too)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def episode(env, policy, params=None, key=0):
    """The nominal episode (``params`` exactly, no randomisation) under ``policy``: stacked states."""
    s0 = env.reset(jax.random.PRNGKey(key), env.default_params() if params is None else params)

    def body(s, _):
        s = env.step(s, policy(s))
        return s, s

    return s0, jax.jit(lambda s: jax.lax.scan(body, s, None, length=env.max_episode_steps)[1])(s0)


# -- each policy is its controller on the task's state ------------------------------------------------
def test_ship_arm_policy_is_computed_torque_on_the_measured_ship_motion():
    env = ShipArmEnv(motion="roll", dtype=jnp.float64, substeps=2)
    params = dict(env.default_params(), payload_scale=jnp.asarray(1.3))
    s = env.reset(jax.random.PRNGKey(0), params)
    s = env.step(env.step(s, jnp.full(4, 0.2)), jnp.full(4, -0.1))  # t = 0.2 s, the arm moving
    model = env.episode_model(params)
    assert not np.allclose(model.inertia, env.model.inertia)  # the episode's payload
    R, p, V, Vdot = jaxvm.waves.base_motion(s.sim.motion, s.sim.t)
    state = jaxvm.State(R=R, p=p, q=s.sim.q, v=jnp.concatenate([V, s.sim.qdot]))
    ref = control.MinimumJerk(params["q_start"], params["q_goal"], env.episode_time - env.window)(s.sim.t)
    for compensate in (True, False):
        tau = control.computed_torque(model, state, ref, 16.0, 8.0, Vdot, compensate)
        np.testing.assert_allclose(baselines.ship_arm_policy(env, compensate)(s),
                                   jnp.clip(tau / params["torque_limit"], -1, 1), rtol=1e-12, atol=1e-12)
    Mq = jnp.diag(jaxvm.mass_matrix(model, params["q_goal"])[6:, 6:])
    tau = control.augmented_pd(model, state, ref, 16.0 * Mq, 8.0 * Mq, Vdot, True)
    np.testing.assert_allclose(baselines.ship_arm_policy(env, law="augmented_pd")(s),
                               jnp.clip(tau / params["torque_limit"], -1, 1), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="law must be one of"):
        baselines.ship_arm_policy(env, law="lqr")


def test_auv_arm_policy_uses_the_episodes_hydrodynamics():
    env = AUVArmEnv(dtype=jnp.float64)
    params = dict(env.default_params(), added_mass_scale=jnp.asarray(1.2), drag_scale=jnp.asarray(0.8))
    s = env.reset(jax.random.PRNGKey(1), params)
    hyd = env.episode_hydro(params)
    np.testing.assert_allclose(hyd.added_mass, 1.2 * env.hydro.added_mass)
    np.testing.assert_allclose(hyd.drag_quadratic, 0.8 * env.hydro.drag_quadratic)
    a = baselines.auv_arm_policy(env)(s)
    x = s.sim.physics
    static = hydro_lib.inverse_dynamics(env.model, hyd, dataclasses.replace(x, v=jnp.zeros_like(x.v)),
                                        jnp.zeros_like(x.v))
    qdot = control.resolved_rate(env.model, x, params["target"], env.end_effector, 1.0, max_rate=0.5,
                                 jacobian="fixed")
    tau_q = control.rate_servo(env.model, x, qdot, 4.0, hydro_lib.mass_matrix(env.model, hyd, x.q)[6:, 6:])
    np.testing.assert_allclose(a[env.n_thrusters:], jnp.clip((tau_q + static[6:]) / params["torque_limit"], -1, 1),
                               rtol=1e-12, atol=1e-12)
    assert a.shape == (env.action_size,) and bool(jnp.all(jnp.abs(a) <= 1))


def test_task_baselines_names_each_tasks_policies():
    assert list(baselines.task_baselines(ShipArmEnv(motion="roll"))) == ["compensating CT", "CT ignoring base"]
    assert list(baselines.task_baselines(SpaceArmEnv())) == ["resolved rate"]
    assert list(baselines.task_baselines(AUVArmEnv())) == ["PD station keeping"]
    with pytest.raises(ValueError, match="no baselines for"):
        baselines.task_baselines(object())


# -- closed loop on the nominal episodes -----------------------------------------------------------------
def test_ship_arm_compensation_reaches_the_goal_and_ignoring_the_ship_does_not():
    env = ShipArmEnv(motion="roll", substeps=2)
    errors = {}
    for compensate in (True, False):
        _, traj = episode(env, baselines.ship_arm_policy(env, compensate))
        assert not bool(traj.terminated.any()), compensate
        errors[compensate] = float(traj.info["goal_error"][-1])
    assert errors[True] < 0.05, errors
    assert errors[False] > 3 * errors[True], errors


def test_space_arm_resolved_rate_reaches_the_target():
    env = SpaceArmEnv()
    s0, traj = episode(env, baselines.space_arm_policy(env))
    assert not bool(traj.terminated.any())
    assert float(traj.info["distance"][-1]) < env.hold_radius < float(s0.info["distance"])


def test_auv_arm_station_keeping_holds_the_station_while_reaching():
    env = AUVArmEnv()
    s0, traj = episode(env, baselines.auv_arm_policy(env))
    assert not bool(traj.terminated.any())
    assert float(traj.info["station_error"].max()) < 0.1
    assert float(traj.info["distance"][-1]) < env.hold_radius < float(s0.info["distance"])


# -- layering --------------------------------------------------------------------------------------------
def test_the_core_knows_no_task():
    """jaxvm.control has no task adapters; its source names no env attribute or task state."""
    for name in ("ship_arm_policy", "space_arm_policy", "auv_arm_policy"):
        assert not hasattr(control, name) and callable(getattr(baselines, name))
    source = (ROOT / "jaxvm" / "control.py").read_text()
    for pattern in ("env.", "state.sim", "params[", "envs."):
        assert pattern not in source.replace("``envs.baselines``", ""), pattern


NAMEDTUPLE_METHODS = {"_replace", "_asdict", "_fields", "_make"}


def private_uses(source: str, name: str) -> list[str]:
    """``from m import _x`` and ``obj._x`` in ``source`` where ``_x`` is not defined in the file itself
    (``self._x``, ``cls._x``, ``super()._x`` and namedtuple methods are the object's own), sorted by line."""
    tree = ast.parse(source)
    defined = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            defined.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            defined.add(node.attr)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found += [(node.lineno, f"{name}:{node.lineno} imports {a.name}") for a in node.names
                      if a.name.startswith("_")]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = node.value
            own = (isinstance(owner, ast.Name) and owner.id in ("self", "cls")) or (
                isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super")
            if not own and node.attr not in defined | NAMEDTUPLE_METHODS:
                found.append((node.lineno, f"{name}:{node.lineno} reads {ast.unparse(node)}"))
    return [text for _, text in sorted(found)]


def test_no_module_reads_another_modules_private_names():
    files = sorted((ROOT / "envs").glob("*.py")) + [ROOT / "training" / "evaluate.py", ROOT / "jaxvm" / "control.py"]
    assert [x for f in files for x in private_uses(f.read_text(), f.name)] == []
    # the check finds what it is for, and passes a module's own private names
    probe = "import envs\nx = envs.ship_arm._hidden\nfrom a import _b\ndef _own():\n    pass\ny = m._own\n"
    assert private_uses(probe, "probe.py") == ["probe.py:2 reads envs.ship_arm._hidden", "probe.py:3 imports _b"]
