"""Baseline policies of the jaxvm tasks: the model-based controllers of :mod:`jaxvm.control` applied
to each task's typed state and mapped to its normalised actions.

Each factory returns ``policy(env_state) -> action`` in [-1, 1]: pure, jittable and vmappable over
env states. They read the task's public state only (``ShipArmSim``, ``SpaceArmSim``,
``AUVArmSim``, the parameter dict and the env's public attributes and methods).

* :func:`ship_arm_policy` (envs.ship_arm): a minimum-jerk path tracked by computed torque or the
  augmented PD law (eqs. 3.19-3.21), compensating the ship's motion or ignoring it;
* :func:`space_arm_policy` (envs.space_arm): generalized-Jacobian resolved rate;
* :func:`auv_arm_policy` (envs.auv_arm): PD station keeping plus a resolved-rate arm.

:func:`task_baselines` lists the baselines of a task by name (``training.evaluate`` runs them all).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from envs.auv_arm import AUVArmEnv
from envs.ship_arm import ShipArmEnv
from envs.space_arm import SpaceArmEnv
from jaxvm import control, dynamics
from jaxvm import hydro as hydro_lib

LAWS = {"computed_torque": control.computed_torque, "augmented_pd": control.augmented_pd}


def ship_arm_policy(env: ShipArmEnv, compensate: bool = True, law: str = "computed_torque", omega: float = 4.0,
                    path=None):
    """Tracking controller on envs.ship_arm: a minimum-jerk path from ``q_start`` to ``q_goal`` that
    arrives when the goal window opens (``episode_time - window``), followed by
    :func:`jaxvm.control.computed_torque` (gains ``omega^2``, ``2 omega``; the episode's model, the
    measured ship motion and acceleration) or :func:`jaxvm.control.augmented_pd` (the same bandwidth
    in torque units: gains scaled by the joint inertias at the goal); ``compensate=False`` ignores the
    ship's motion (level, at rest). ``path(env_params) -> callable t -> (q_d, qd_d, qdd_d)`` replaces
    the minimum-jerk path (e.g. a planned ``WindowedPath``)."""
    if law not in LAWS:
        raise ValueError(f"law must be one of {sorted(LAWS)}, got {law!r}")
    fn = LAWS[law]
    m = env.model.m

    def policy(state):
        sim, params = state.sim, state.params
        model = env.episode_model(params)
        s, Vdot = env.arm_state(sim)
        ref = (control.MinimumJerk(params["q_start"], params["q_goal"], jnp.asarray(env.episode_time - env.window))
               if path is None else path(params))
        if law == "computed_torque":
            kp, kd = omega**2, 2 * omega
        else:
            Mq = jnp.diag(dynamics.mass_matrix(model, params["q_goal"])[m:, m:])
            kp, kd = omega**2 * Mq, 2 * omega * Mq
        tau = fn(model, s, ref(sim.t), kp, kd, Vdot, compensate)
        return control.to_action(tau, params["torque_limit"])

    return policy


def space_arm_policy(env: SpaceArmEnv, gain: float = 1.0, kv: float = 10.0, max_rate: float = 0.5,
                     damping: float = 1e-2):
    """Generalized-Jacobian resolved rate (:func:`jaxvm.control.resolved_rate_controller`) on envs.space_arm."""
    ctrl = control.resolved_rate_controller(env.model, env.end_effector, damping)

    def policy(state):
        params = state.params
        s = env.physics_state(state)
        p = control.ResolvedRateParams(params["target"], jnp.asarray(gain, s.q.dtype), jnp.asarray(kv, s.q.dtype),
                                       jnp.asarray(max_rate, s.q.dtype))
        return control.to_action(ctrl(p, s), params["torque_limit"])

    return policy


def auv_arm_policy(env: AUVArmEnv, kp_pos: float = 1000.0, kd_pos: float = 300.0, kp_att: float = 20.0,
                   kd_att: float = 5.0, gain: float = 1.0, kv: float = 4.0, max_rate: float = 0.5):
    """Station keeping (:func:`jaxvm.control.station_keeping`, PD on the pose at the station: origin,
    level) plus a resolved-rate arm with the fixed-base Jacobian on envs.auv_arm, both with the
    static restoring forces (weight and buoyancy, eq. 2.49) fed forward. The body wrench goes to the
    thrusters by least squares on the thruster matrix B (``u = B^+ F``), the joint torques
    ``M_qq kv (qdot_cmd - qdot) + n_q`` (M_qq with added mass) to the joint channels. Default gains
    suit the BlueROV2-Alpha at the env's 20 Hz control rate (attitude gains above ~40/8 oscillate)."""
    model, h = env.model, env.hydro
    B_pinv = jnp.linalg.pinv(jnp.asarray(h.thruster_matrix))
    kp = jnp.stack([kp_pos] * 3 + [kp_att] * 3)
    kd = jnp.stack([kd_pos] * 3 + [kd_att] * 3)

    def policy(state):
        params = state.params
        s = state.sim.physics
        dt = s.q.dtype
        hyd = env.episode_hydro(params)
        static = hydro_lib.inverse_dynamics(model, hyd, dataclasses.replace(s, v=jnp.zeros_like(s.v)),
                                            jnp.zeros_like(s.v))
        F = control.station_keeping(model, s, jnp.eye(3, dtype=dt), jnp.zeros(3, dt), s.q, kp, kd, 0.0, 0.0)[:6] \
            + static[:6]
        u = B_pinv @ F
        a_thr = jnp.where(u >= 0, u / h.thruster_upper, -u / h.thruster_lower)
        qdot = control.resolved_rate(model, s, params["target"], env.end_effector, gain, max_rate=max_rate,
                                     jacobian="fixed")
        Mqq = hydro_lib.mass_matrix(model, hyd, s.q)[6:, 6:]
        tau_q = control.rate_servo(model, s, qdot, kv, Mqq) + static[6:]
        return jnp.clip(jnp.concatenate([a_thr, tau_q / params["torque_limit"]]), -1.0, 1.0)

    return policy


def task_baselines(env) -> dict:
    """The baseline policies of a task env by name, the reference one first (``training.evaluate``
    reports effort savings against it): ShipArm's compensating and base-ignoring computed torque,
    SpaceArm's resolved rate, AUVArm's PD station keeping."""
    if isinstance(env, ShipArmEnv):
        return {"compensating CT": ship_arm_policy(env, True), "CT ignoring base": ship_arm_policy(env, False)}
    if isinstance(env, SpaceArmEnv):
        return {"resolved rate": space_arm_policy(env)}
    if isinstance(env, AUVArmEnv):
        return {"PD station keeping": auv_arm_policy(env)}
    raise ValueError(f"no baselines for {type(env).__name__}; tasks with baselines: ShipArmEnv, SpaceArmEnv, "
                     f"AUVArmEnv")
