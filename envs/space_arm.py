"""SpaceArm: a free-floating spacecraft-manipulator reaches and holds an inertial target point
while disturbing its base attitude as little as possible (thesis section 2.5, chapter 6).

Dynamics: the full SE(3) model of ``jaxvm.presets.sc_3dof()`` (default) or ``satellite_iiwa7()``
with zero base wrench (free-floating: the spatial momentum, zero at reset, is conserved, eq. 2.79),
integrated with RKMK4 in ``substeps`` substeps per control step. ``impl`` and ``stages`` pick the
dynamics' implementation and how the RK4 stages are traced (:class:`jaxvm.System`; the same
numbers to rounding, another compile time and speed). ``stages`` is ``"scan"`` by default, also on
a GPU, where ``jaxvm.System`` would trace the four stages inline: for PPO at 16,384 envs on an H200
it compiled the training chunk in 30 s instead of 83 s, at 7 % fewer env steps/s (6.4e6 against
6.9e6; docs/measurements/tasks.md). ``dem=True`` integrates the
Dynamically Equivalent Manipulator instead (``jaxvm.dem``: an SO(3)-based fixed manipulator at the
system centre of mass, eqs. 2.82, 6.36-6.42), which gives the same joint and attitude motion for
zero linear momentum; the observation is then computed from the equivalent full state
(``jaxvm.dem.from_dem_state``), so both variants have the same observation and reward.

Action: joint torques ``tau_q = params["torque_limit"] * a``, ``a`` in [-1, 1]^n (non-finite
entries are replaced by 0 and out-of-range ones clipped, both flagged in ``info["bad_action"]``).

Observation (float32 by default: the env's ``dtype``; size ``21 + 3 n`` for n revolute joints):
``[rot6d(R) (6), V_b (6), sin q (n), cos q (n), qdot (n), R^T (target - p) (3),
R^T (p_ee - target) (3), log(R0^T R) (3)]`` with (R, p) the base pose, V_b its body twist
(v, w), p_ee the end-effector position and R0 the base attitude at reset. ``observation_bounds()``:
+-1 for rot6d(R), sin q and cos q; +-``max_joint_speed`` for qdot and
+-``min(pi, max_attitude_error)`` for the rotation vector log(R0^T R) (``|log| <= pi``), where
termination enforces these, so they hold for every observation of a running episode (a
terminating one may exceed them; the Gymnasium faces clip it into the box); none (inf) for V_b and the positions.

Reward per step (the sum of these terms, each reported in ``info["reward_<name>"]``):
``distance = -w_distance * d`` with ``d = |p_ee - target|`` (m; ``w_distance`` 2, was 1);
``hold = w_hold * [d < hold_radius]`` (``w_hold`` 5, was 1);
``attitude = -w_attitude * |log(R0^T R)|^2`` (rad^2; ``w_attitude`` 1, was 10);
``effort = -w_effort * mean(a^2)``;
``failure = -w_failure`` on the step that fails (below). Why: every other term but ``hold`` is a
cost, so without it ending the episode early paid: PPO learned to fail within a few steps (return
about -16 against -147 for a zero action held over 200 steps, 0 % success; weights of that time:
distance 1, hold 1, attitude 10). The default 200 is above the discounted cost of a running
episode at the typical distances: a zero action held over 200 steps costs about -294 at distance
weight 2 (-147 measured at weight 1), but 127 of it discounted with PPO's gamma 0.99, and an episode
that reaches earns the hold bonus, so failing does not pay.
Why the weights of distance, hold and attitude changed (issue 22): with distance 1, hold 1,
attitude 10 the attitude cost outweighed the reach. Summed over the episodes of the resolved-rate
controller on the 128 held-out scenarios of ``training.evaluate`` (``python -m
benchmarks.residual_noise``, seed 0) the terms were attitude -164, hold +110, distance -28, failure
-33, and a PPO residual on that controller learned to stop short of the target while the base
attitude was still small (6.2 % success against the controller's 82.8 %). Raising the hold bonus
to 5 alone was not enough (41 % success after 1.1 M env steps, final reach error 9 cm): near the
target the attitude term's slope (``2 w_attitude |log|`` per rad, about 6 per m of end-effector
motion at 0.3 rad) is steeper than the distance term's (``w_distance`` per m), so the last
centimetres before the hold radius cost more than they earn until the bonus is hit; the same with
distance 10 (35 %, 11 cm). With attitude 1 and distance 2 the distance slope dominates the
attitude slope below the failure limit (``2 x 1 x 0.5 = 1 < 2``), the hold bonus of a step (5) is
20 times the largest attitude cost of a running step (``w_attitude * max_attitude_error^2``), and
the base attitude is still bounded by the failure limit and ranked by the attitude term.
Three optional terms, off by default (weight 0), tried for issue 22's stopping short (the policies
ended 4-6 cm from the target, outside the hold radius, in 9-18 % of the held-out scenarios):
``near = w_near max(0, 1 - d / near_radius)`` (a cone bonus: a slope of ``w_near / near_radius``
per m within ``near_radius``, 0.2 m by default, where the hold bonus alone is flat);
``barrier = -w_barrier (max(0, |log(R0^T R)| - barrier_start) / (max_attitude_error -
barrier_start))^2`` (an attitude cost that rises to ``w_barrier`` at the failure limit, from
``barrier_start``, 0.35 rad by default); ``final = -w_final d`` on the step that truncates a
running episode (missing the target at the end costs; the observation has no time, so the value
function sees it as noise). Measured (one seed, 2 M env steps, 128 envs; ``docs/measurements/tasks.md``):
``w_near`` 5 gave 70.3 % success against 71.9 % for the defaults and the same 5.5 cm final distance;
``w_barrier`` 20 gave 6.2 % (the policy stopped 17 cm short to keep the base still). The stopping
short came from the residual, not the reward: ``envs.residual``'s ``reach_fade`` (SpaceArmResidual's
default) removes it.
Termination: a non-finite state (``info["nonfinite"]``), or task failure (``info["failure"]``):
base attitude change above ``max_attitude_error`` rad or a joint rate above ``max_joint_speed``
rad/s. Truncation at ``max_episode_steps``. ``info`` also reports ``distance`` and
``attitude_error`` (rad).

Parameters (``default_params()``, a dict; ``sample_params(key, params)`` draws each one uniformly
around the given nominal value with the half-width in ``env.randomization`` (same keys; relative
for ``torque_limit`` and ``base_inertia_scale``), so a Gymnasium ``reset(options=...)`` may set the
nominal value of any of them):
``q0`` (n,) initial joint angles (rad, +-0.3 by default); ``qdot0`` (n,) initial joint rates
(rad/s, +-0.05); ``base_rotvec`` (3,) initial base attitude as a rotation vector (rad, +-0.2);
``target`` (3,) target point in the inertial frame (m, +-0.3 per axis): nominally the end
effector's position at joint angles ``q0 + (0.5, -0.5, 0.5, ...)`` with the base at its initial
attitude and the system centre of mass at the origin, where it stays (zero momentum);
``torque_limit`` (n,) N m (relative +-0.2); and, for the full dynamics only (the DEM is built from
the nominal masses), ``base_inertia_scale`` () scaling the spacecraft body's mass and inertia
(relative +-0.2).

Allowed values (``env.param_ranges()``): torque_limit and base_inertia_scale > 0, |qdot0| <=
max_joint_speed; values outside raise ValueError naming the key and its range (``env.check_params``,
Gymnasium reset options; with randomisation the draws must stay inside too). The physics state
``EnvState.sim`` is a :class:`SpaceArmSim`.

Rendering (for the Gymnasium face): ``env.mjcf_model()`` is the MJCF of ``env.model`` (a free
joint at the root) and ``env.render_qpos(state)`` the matching ``MjData.qpos`` of one (unbatched)
state; ``env.physics_state(state)`` is the full jaxvm.State (jit/vmap-able) and
``env.markers(state)`` the target position.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from envs import tasks_common as tc
from envs.core import EnvState, sanitize_action
from jaxvm import dem as dem_lib
from jaxvm import lie, presets, space

ARMS = {"sc_3dof": presets.sc_3dof, "iiwa7": presets.satellite_iiwa7}
_NOMINAL_Q0 = {"sc_3dof": (0.0, 0.6, 1.2), "iiwa7": (0.0, 0.5, 0.0, -1.0, 0.0, 0.5, 0.0)}
# Joint torque limits (N m) giving about 2-5 rad/s^2 per joint alone at the nominal q0 (the
# diagonal of the reduced mass matrix M_r, eq. 2.85; the iiwa's wrist links are very light).
_TORQUE_LIMIT = {"sc_3dof": (5.0, 5.0, 5.0), "iiwa7": (5.0, 5.0, 1.0, 1.0, 0.05, 0.05, 0.005)}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SpaceArmSim:
    """SpaceArm's physics state (``EnvState.sim``): the jaxvm.State of the full free-floating model
    (``dem=True``: of the DEM, eq. 2.82) and the base attitude ``R0`` at reset."""

    physics: jaxvm.State
    R0: jax.Array


class SpaceArmEnv(tc.ArmTask):
    """Free-floating reach-and-hold (see the module docstring for observation, reward, params)."""

    def __init__(self, arm: str = "sc_3dof", model: jaxvm.Model | None = None, dem: bool = False,
                 end_effector: str = "end_effector", dt: float = 0.05, substeps: int = 5,
                 max_episode_steps: int = 200, integrator: str = "rkmk4", impl: str = "auto",
                 stages: str = "scan", dtype=jnp.float32,
                 q0=None, torque_limit=None, hold_radius: float = 0.05, w_distance: float = 2.0,
                 w_hold: float = 5.0, w_attitude: float = 1.0, w_effort: float = 0.01,
                 w_failure: float = 200.0, max_attitude_error: float = 0.5, max_joint_speed: float = 10.0,
                 w_near: float = 0.0, near_radius: float = 0.2, w_barrier: float = 0.0, barrier_start: float = 0.35,
                 w_final: float = 0.0, randomization=None):
        tc.check_dtype(dtype)
        dem = tc.check_bool("dem", dem)
        if model is None:
            model = ARMS[tc.check_choice("arm", arm, ARMS)](dtype)
            q0 = _NOMINAL_Q0[arm] if q0 is None else q0
            torque_limit = _TORQUE_LIMIT[arm] if torque_limit is None else torque_limit
        model = tc.check_model(model).astype(dtype)
        if model.base != "SE3":
            raise ValueError(f"SpaceArm needs a free-floating SE3 base, got base {model.base!r}")
        if np.any(np.asarray(model.gravity) != 0):
            raise ValueError(f"SpaceArm needs zero gravity, got gravity {np.asarray(model.gravity).tolist()}")
        if end_effector not in model.site_names and end_effector not in model.body_names:
            raise ValueError(f"end_effector {end_effector!r} is neither a site nor a body of the model")
        if not model.is_revolute.all():
            raise ValueError("SpaceArm needs revolute joints (the observation uses sin/cos of q)")
        dt, substeps, max_episode_steps = tc.check_timing(dt, substeps, max_episode_steps)
        integrator, impl, stages = tc.check_physics(integrator, impl, stages)
        hold_radius = tc.check_number("hold_radius", hold_radius, tc.POSITIVE)
        tc.check_weights(w_distance=w_distance, w_hold=w_hold, w_attitude=w_attitude, w_effort=w_effort,
                         w_failure=w_failure, w_near=w_near, w_barrier=w_barrier, w_final=w_final)
        max_attitude_error = tc.check_number("max_attitude_error", max_attitude_error, tc.POSITIVE)
        near_radius = tc.check_number("near_radius", near_radius, tc.POSITIVE)
        # the barrier's start must lie below the failure limit only where the barrier is on
        barrier_start = tc.check_number("barrier_start", barrier_start,
                                        tc.Range(0.0, max_attitude_error, high_open=True) if w_barrier > 0
                                        else tc.NONNEGATIVE)
        max_joint_speed = tc.check_number("max_joint_speed", max_joint_speed, tc.POSITIVE)
        self.model, self.dem, self.end_effector, self.dtype = model, dem, end_effector, dtype
        self.dem_model = dem_lib.from_space_manipulator(model, end_effector) if dem else None
        self.dt, self.substeps, self.max_episode_steps, self.integrator = dt, substeps, max_episode_steps, integrator
        self.impl, self.stages = impl, stages
        n = model.n
        self.q0 = np.zeros(n) if q0 is None else np.asarray(q0, float)
        if self.q0.shape != (n,):
            raise ValueError(f"q0 must have {n} entries, got shape {self.q0.shape}")
        self.torque_limit = tc.positive_vector(5.0 if torque_limit is None else torque_limit, n, "torque_limit")
        self.hold_radius, self.w_distance, self.w_hold = hold_radius, w_distance, w_hold
        self.w_attitude, self.w_effort, self.w_failure = w_attitude, w_effort, w_failure
        self.max_attitude_error, self.max_joint_speed = max_attitude_error, max_joint_speed
        self.w_near, self.near_radius, self.w_final = w_near, near_radius, w_final
        self.w_barrier, self.barrier_start = w_barrier, barrier_start
        defaults = dict(q0=0.3, qdot0=0.05, base_rotvec=0.2, target=0.3, torque_limit=0.2)
        if not self.dem:
            defaults["base_inertia_scale"] = 0.2
        self._set_randomization(defaults, randomization, relative=("torque_limit", "base_inertia_scale"))
        self.action_size = n
        self.observation_size = 21 + 3 * n
        tc.check_default_params(self)

    def param_ranges(self) -> dict:
        """The allowed parameter values: initial joint rates within ``max_joint_speed``, positive torque
        limits and base inertia scale, finite angles and positions."""
        out = dict(q0=tc.FINITE, qdot0=tc.Range(-self.max_joint_speed, self.max_joint_speed), base_rotvec=tc.FINITE,
                   target=tc.FINITE, torque_limit=tc.POSITIVE)
        if not self.dem:
            out["base_inertia_scale"] = tc.POSITIVE
        return out

    def observation_bounds(self):
        """(low, high) of the observation, derived from the task (see the module docstring)."""
        n = self.model.n
        return tc.observation_box((6, 1.0), (6, np.inf), (2 * n, tc.joint_feature_bound(self.model)),
                                  (n, self.max_joint_speed), (6, np.inf), (3, min(np.pi, self.max_attitude_error)))

    # -- parameters ----------------------------------------------------------------------------
    def _model(self, params):
        if "base_inertia_scale" not in params:
            return self.model
        return dataclasses.replace(self.model, inertia=self.model.inertia.at[0].multiply(params["base_inertia_scale"]))

    def _target_at(self, params, q):
        """End-effector position at joint angles q, base at its initial attitude, CoM at 0."""
        model = self._model(params)
        R0 = lie.so3_exp(params["base_rotvec"])
        s = jaxvm.State(R=R0, p=jnp.zeros(3, self.dtype), q=q, v=jnp.zeros(model.nv, self.dtype))
        com, _ = space.system_com(model, s)
        return jaxvm.end_effector_pose(model, s, self.end_effector)[1] - com

    def default_params(self):
        n, d = self.model.n, self.dtype
        params = dict(q0=jnp.asarray(self.q0, d), qdot0=jnp.zeros(n, d), base_rotvec=jnp.zeros(3, d),
                      torque_limit=jnp.asarray(self.torque_limit, d))
        if not self.dem:
            params["base_inertia_scale"] = jnp.ones((), d)
        offset = 0.5 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        params["target"] = self._target_at(params, jnp.asarray(self.q0 + offset, d))
        return params

    # -- physics ---------------------------------------------------------------------------------
    def physics_state(self, state: EnvState) -> jaxvm.State:
        """The full free-floating jaxvm.State of an (unbatched) env state (also in DEM mode)."""
        return self._full_state(state.sim)

    def _full_state(self, sim):
        """Full-model state of a sim (in DEM mode mapped back from the DEM's, eq. 2.82)."""
        return dem_lib.from_dem_state(self.model, sim.physics) if self.dem else sim.physics

    def _physics_step(self, params, s, tau_q):
        h = self.dt / self.substeps
        if self.dem:
            model, tau = self.dem_model, jnp.concatenate([jnp.zeros(3, self.dtype), tau_q])
        else:
            model, tau = self._model(params), jnp.concatenate([jnp.zeros(6, self.dtype), tau_q])
        system = jaxvm.System.make(model, integrator=self.integrator, impl=self.impl, stages=self.stages)
        return tc.substeps(lambda x: jaxvm.step(system, x, tau, h), s, self.substeps)

    def _evaluate(self, sim, params, action, last=False):
        full = self._full_state(sim)
        model = self._model(params)
        R, p = full.R, full.p
        p_ee = jaxvm.end_effector_pose(model, full, self.end_effector)[1]
        err = p_ee - params["target"]
        dist = tc.safe_norm(err)
        att = tc.attitude_error(sim.R0, R)
        att2 = jnp.sum(att**2)
        q, qdot = full.q, full.v[6:]
        obs = jnp.concatenate([tc.rotation_6d(R), full.v[:6], tc.joint_features(model, q), qdot,
                               R.T @ (params["target"] - p), R.T @ err, att])
        failure = (att2 > self.max_attitude_error**2) | jnp.any(jnp.abs(qdot) > self.max_joint_speed)
        if self.w_barrier > 0:
            att = jnp.sqrt(att2 + jnp.finfo(att2.dtype).tiny)
            over = jnp.maximum(att - self.barrier_start, 0.0) / (self.max_attitude_error - self.barrier_start)
        else:
            over = jnp.zeros_like(att2)
        terms = dict(self.reach_terms(dist, action), attitude=-self.w_attitude * att2,
                     failure=self.failure_term(failure),
                     near=self.w_near * jnp.maximum(1.0 - dist / self.near_radius, 0.0),
                     barrier=-self.w_barrier * over**2,
                     final=-self.w_final * dist * jnp.asarray(last, dist.dtype))
        metrics = dict(distance=dist, attitude_error=jnp.sqrt(att2))
        return obs, terms, metrics, failure

    # -- the functional interface ----------------------------------------------------------------
    def reset(self, key, params=None) -> EnvState:
        key, k_params = jax.random.split(key)
        params = self.sample_params(k_params) if params is None else params
        params = tc.cast_params(params, self.dtype)
        model = self._model(params)
        R0 = lie.so3_exp(params["base_rotvec"])
        s0 = jaxvm.State(R=R0, p=jnp.zeros(3, self.dtype), q=params["q0"], v=jnp.zeros(model.nv, self.dtype))
        com, _ = space.system_com(model, s0)  # place the system centre of mass at the origin
        full = space.free_floating_state(model, R0, -com, params["q0"], params["qdot0"])
        sim = SpaceArmSim(physics=dem_lib.to_dem_state(model, full) if self.dem else full, R0=R0)
        obs, terms, metrics, _ = self._evaluate(sim, params, jnp.zeros(self.action_size, self.dtype))
        return tc.initial_state(sim, obs, terms, metrics, key, params)

    def step(self, state: EnvState, action) -> EnvState:
        a, bad = sanitize_action(action, self.action_size, self.dtype)
        params = state.params
        physics = self._physics_step(params, state.sim.physics, params["torque_limit"] * a)
        sim = dataclasses.replace(state.sim, physics=physics)
        last = state.steps + 1 >= self.max_episode_steps  # the step that truncates a running episode
        return tc.finish_step(state, sim, lambda s: self._evaluate(s, params, a, last), bad, self.max_episode_steps)
