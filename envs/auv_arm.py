"""AUVArm: an underwater vehicle-manipulator system keeps station under a randomised ocean current
while its end effector reaches and holds a target (thesis section 2.4, eqs. 2.39-2.58).

Dynamics: ``jaxvm.presets.marine.bluerov2_alpha5()`` (default: BlueROV2 Heavy with 8 thrusters
and a 4-DoF Alpha-5-like arm) or ``rexrov_arm6()``, with the full marine model of
``jaxvm.hydro`` (added mass on every body, C_A, linear and quadratic damping on the velocity
relative to the current, eq. 2.43, weight and buoyancy), integrated with RKMK4 in ``substeps``
substeps per control step (``impl`` and ``stages``: :class:`jaxvm.System`'s options, ``stages``
``"scan"`` by default as for SpaceArm); the current is constant over an episode.

Action (``8 + n`` for the BlueROV2): ``[thruster commands (k), joint torques (n)]`` in [-1, 1];
a thruster command ``a`` gives the thrust ``a * upper`` for ``a >= 0`` and ``a * |lower|`` for
``a < 0`` (the preset's asymmetric limits: T200 51.5 N forward, 40.2 N reverse), a joint command
the torque ``a * params["torque_limit"]``. Non-finite entries become 0, out-of-range ones are
clipped, both flagged in ``info["bad_action"]``.

Observation (the env's dtype, float32 by default; size ``24 + 3 n``, 36 for the BlueROV2-Alpha):
``[rot6d(R) (6), V_b (6), sin q (n), cos q (n), qdot (n), R^T (target - p) (3),
R^T (p_ee - target) (3), R^T (p_station - p) (3), R^T (current + current_bias) (3)]``: base
attitude (first two columns of R), base body twist (v, w) over ground, joints, target and
end-effector error in the body frame, the station offset and the (biased) current estimate in the
body frame. The station is the origin with the level attitude R = I. ``observation_bounds()``:
+-1 for rot6d(R), sin q and cos q; +-``max_joint_speed`` for qdot and +-``max_station_error`` for
the station offset (``|R^T p| = |p|``), where
termination enforces these, so they hold for every observation of a running episode (a
terminating one may exceed them; the Gymnasium faces clip it into the box); none (inf) for
the twist, the target and end-effector errors and the current estimate (set by reset options).

Reward per step (the sum of these terms, each in ``info["reward_<name>"]``):
``station = -w_station * |p - p_station|`` (m; ``w_station`` 40, was 1);
``attitude = -w_attitude * |log(R)|^2`` (rad^2; ``w_attitude`` 1);
``distance = -w_distance * d`` with ``d = |p_ee - target|`` (m; ``w_distance`` 5, was 1);
``hold = w_hold * [d < hold_radius]`` (``w_hold`` 5, was 1);
``effort = -w_effort * mean(a^2)`` over all commands; ``failure = -w_failure`` on the step that
fails (below). Why the failure term: the other terms but ``hold`` are costs, so without it ending
the episode early paid: PPO learned to drift off station within a few steps (0 % success; weights
of that time: all 1). The default 200 is above the discounted cost (PPO's gamma 0.99) of every
episode of PD station keeping on the 128 held-out scenarios of ``training.evaluate`` (the worst:
-153, mean -5; undiscounted the worst is -336, an episode whose end effector stays 17 cm off in
a 0.5 m/s current), so failing does not pay.
Why hold and distance 5 (issue 22): with all weights 1 PD station keeping succeeds in 24 % of the
held-out scenarios (reach error 6.5 cm, hold +40 per episode against distance -15 and station -3.6,
``python -m benchmarks.residual_noise --env AUVArmResidual``), too little bonus for a residual
policy to learn the reach; with hold and distance 5 a PPO residual on it reached 98.4 % success (1.2 cm).
Why station 40 (issue 22): that policy reached by moving the vehicle (mean station error 6.1 cm
against PD's 1.8 cm). With ``w_station`` 1 below ``w_distance`` 5, moving the vehicle 1 cm to bring
the end effector 1 cm closer paid 4 per m even inside the hold radius (where it cut the final
distance from about 3 to 1.2 cm), and its drift cost -12 per episode against a return of +890
(``residual_noise --policy``). With ``w_station`` above ``w_distance`` the same move costs more
than it earns; the hold bonus (5 per step) still pays for a drift of up to ``5 / w_station`` m
(12 cm at 40) where the arm alone cannot reach. Measured on the 128 held-out scenarios
(docs/measurements/tasks.md): a residual trained at 16,384 envs on an H200 with station 40 and
attitude 1 (3.1e8 env steps) keeps station within 1.21 cm (PD 1.81) at 100 % success, reach error
1.28 cm (PD 6.45), with a 0.078 rad tilt; one trained on the CPU with station 20 and attitude 50
(6 M env steps) kept a smaller tilt but a station error of 2.49 cm, above PD's, at 99.2 %.
Termination: a non-finite state
(``info["nonfinite"]``) or task failure (``info["failure"]``): station error above
``max_station_error`` m, attitude error above ``max_attitude_error`` rad or a joint rate above
``max_joint_speed`` rad/s. Truncation at ``max_episode_steps``. ``info`` also reports
``distance``, ``station_error`` (m) and ``attitude_error`` (rad).

Parameters (``default_params()``; ``sample_params(key, params)`` draws each uniformly around the
given value with the half-width of ``env.randomization``, relative for the torque limit and the
scales; a Gymnasium ``reset(options=...)`` may set the nominal value of any):
``current`` (3,) inertial current (m/s; nominal (0.2, 0, 0), +-(0.3, 0.3, 0.05));
``current_bias`` (3,) error of the observed current estimate (m/s, +-0.05); ``q0`` (n,) initial
joint angles (rad, +-0.2); ``base_offset`` (3,) initial position (m, +-0.1) and ``base_rotvec``
(3,) initial attitude (rad, +-0.1) relative to the station; ``target`` (3,) inertial target (m,
+-0.1 per axis; nominally the end effector's position at joint angles ``q0 + (0.3, -0.3, ...)``
with the vehicle on station); ``torque_limit`` (n,) N m (relative +-0.2; nominal ``joint_accel`` times the
joint's diagonal of M = M_RB + M_A at q0 plus ``hold_margin`` times the static weight-minus-buoyancy
load at q0, capped by the preset's limit); ``added_mass_scale`` ()
and ``drag_scale`` () scaling every body's added mass and damping (relative +-0.2).

Allowed values (``env.param_ranges()``): torque_limit > 0, added_mass_scale and drag_scale >= 0,
base_offset within +-max_station_error and base_rotvec within +-max_attitude_error per axis; values
outside raise ValueError naming the key and its range (``env.check_params``, Gymnasium reset
options; with randomisation the draws must stay inside too). The physics state ``EnvState.sim`` is
an :class:`AUVArmSim`; ``env.episode_hydro(params)`` is the episode's hydrodynamics.

Rendering: ``env.mjcf_model()``, ``env.render_qpos(state)``, ``env.markers(state)`` (target) as in
:mod:`envs.space_arm`; the MJCF carries no fluid forces (it is for drawing).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from envs import tasks_common as tc
from envs.core import EnvState, sanitize_action
from jaxvm import hydro as hydro_lib
from jaxvm import lie
from jaxvm.presets import marine

SYSTEMS = {"bluerov2_alpha5": marine.bluerov2_alpha5, "rexrov_arm6": marine.rexrov_arm6}
_NOMINAL_Q0 = {"bluerov2_alpha5": (0.0, 0.3, 0.6, 0.0), "rexrov_arm6": (0.0, 0.3, 0.6, 0.3, 0.0, 0.0)}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AUVArmSim:
    """AUVArm's physics state (``EnvState.sim``): the vehicle-manipulator's jaxvm.State."""

    physics: jaxvm.State


class AUVArmEnv(tc.ArmTask):
    """Station keeping under a current while reaching (see the module docstring)."""

    def __init__(self, system: str = "bluerov2_alpha5", model: jaxvm.Model | None = None,
                 hydro: hydro_lib.Hydro | None = None, end_effector: str = "end_effector", dt: float = 0.05,
                 substeps: int = 5, max_episode_steps: int = 200, integrator: str = "rkmk4", impl: str = "auto",
                 stages: str = "scan", dtype=jnp.float32, q0=None, joint_accel: float = 5.0, hold_margin: float = 2.0,
                 hold_radius: float = 0.03,
                 w_station: float = 40.0, w_attitude: float = 1.0, w_distance: float = 5.0, w_hold: float = 5.0,
                 w_effort: float = 0.01, w_failure: float = 200.0, max_station_error: float = 1.0,
                 max_attitude_error: float = 1.0, max_joint_speed: float = 10.0, randomization=None):
        if (model is None) != (hydro is None):
            raise ValueError("pass both model and hydro (a custom system), or neither (a preset)")
        tc.check_dtype(dtype)
        if model is None:
            model, hydro = SYSTEMS[tc.check_choice("system", system, SYSTEMS)](dtype)
            q0 = _NOMINAL_Q0[system] if q0 is None else q0
        if not isinstance(hydro, hydro_lib.Hydro):
            raise ValueError(f"hydro must be a jaxvm.hydro.Hydro, got {type(hydro).__name__}")
        model = tc.check_model(model).astype(dtype)
        hydro = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), hydro)
        if model.base != "SE3":
            raise ValueError(f"AUVArm needs an SE3 vehicle base, got base {model.base!r}")
        if hydro.thruster_matrix.shape[1] == 0:
            raise ValueError("AUVArm needs a vehicle with thrusters (hydro.thruster_matrix is 6 x 0)")
        if end_effector not in model.site_names and end_effector not in model.body_names:
            raise ValueError(f"end_effector {end_effector!r} is neither a site nor a body of the model")
        if not model.is_revolute.all():
            raise ValueError("AUVArm needs revolute joints (the observation uses sin/cos of q)")
        dt, substeps, max_episode_steps = tc.check_timing(dt, substeps, max_episode_steps)
        integrator, impl, stages = tc.check_physics(integrator, impl, stages)
        joint_accel = tc.check_number("joint_accel", joint_accel, tc.POSITIVE)
        hold_margin = tc.check_number("hold_margin", hold_margin, tc.NONNEGATIVE)
        hold_radius = tc.check_number("hold_radius", hold_radius, tc.POSITIVE)
        tc.check_weights(w_station=w_station, w_attitude=w_attitude, w_distance=w_distance, w_hold=w_hold,
                         w_effort=w_effort, w_failure=w_failure)
        max_station_error = tc.check_number("max_station_error", max_station_error, tc.POSITIVE)
        max_attitude_error = tc.check_number("max_attitude_error", max_attitude_error, tc.POSITIVE)
        max_joint_speed = tc.check_number("max_joint_speed", max_joint_speed, tc.POSITIVE)
        self.model, self.hydro, self.end_effector, self.dtype = model, hydro, end_effector, dtype
        self.dt, self.substeps, self.max_episode_steps, self.integrator = dt, substeps, max_episode_steps, integrator
        self.impl, self.stages = impl, stages
        n, k = model.n, hydro.thruster_matrix.shape[1]
        self.q0 = np.zeros(n) if q0 is None else np.asarray(q0, float)
        if self.q0.shape != (n,):
            raise ValueError(f"q0 must have {n} entries, got shape {self.q0.shape}")
        q0j = jnp.asarray(self.q0, dtype)
        Mq = np.diag(np.asarray(hydro_lib.mass_matrix(model, hydro, q0j), float))[6:]
        # the static weight-minus-buoyancy load at q0 (inverse dynamics at rest, still water): without
        # it in the limit the arm cannot hold itself up (Alpha-5-like arm: 1.04 N m at its shoulder)
        rest = jaxvm.State.make(model, q=q0j)
        hold = np.abs(np.asarray(hydro_lib.inverse_dynamics(model, hydro, rest, jnp.zeros(model.nv, dtype)), float))[6:]
        self.torque_limit = tc.positive_vector(
            np.minimum(joint_accel * Mq + hold_margin * hold, np.asarray(hydro.joint_limit)), n,
            "torque_limit (joint_accel * M_qq diagonal + hold_margin * static load)")
        self.hold_radius, self.w_station, self.w_attitude = hold_radius, w_station, w_attitude
        self.w_distance, self.w_hold, self.w_effort, self.w_failure = w_distance, w_hold, w_effort, w_failure
        self.max_station_error, self.max_attitude_error = max_station_error, max_attitude_error
        self.max_joint_speed = max_joint_speed
        self._set_randomization(dict(current=(0.3, 0.3, 0.05), current_bias=0.05, q0=0.2, base_offset=0.1,
                                     base_rotvec=0.1, target=0.1, torque_limit=0.2, added_mass_scale=0.2,
                                     drag_scale=0.2), randomization,
                                relative=("torque_limit", "added_mass_scale", "drag_scale"))
        self.n_thrusters = k
        self.action_size = k + n
        self.observation_size = 24 + 3 * n
        tc.check_default_params(self)

    def param_ranges(self) -> dict:
        """The allowed parameter values: the start within the station and attitude limits (per axis),
        positive torque limits, non-negative added-mass and drag scales, finite currents and target."""
        station = tc.Range(-self.max_station_error, self.max_station_error)
        attitude = tc.Range(-self.max_attitude_error, self.max_attitude_error)
        return dict(current=tc.FINITE, current_bias=tc.FINITE, q0=tc.FINITE, base_offset=station,
                    base_rotvec=attitude, target=tc.FINITE, torque_limit=tc.POSITIVE,
                    added_mass_scale=tc.NONNEGATIVE, drag_scale=tc.NONNEGATIVE)

    def observation_bounds(self):
        """(low, high) of the observation, derived from the task (see the module docstring)."""
        n = self.model.n
        return tc.observation_box((6, 1.0), (6, np.inf), (2 * n, tc.joint_feature_bound(self.model)),
                                  (n, self.max_joint_speed), (6, np.inf), (3, self.max_station_error), (3, np.inf))

    # -- parameters ----------------------------------------------------------------------------
    def episode_hydro(self, params):
        """The hydrodynamic parameters of an episode: added mass and damping scaled by ``added_mass_scale``
        and ``drag_scale``."""
        h = self.hydro
        return dataclasses.replace(h, added_mass=h.added_mass * params["added_mass_scale"],
                                   drag_linear=h.drag_linear * params["drag_scale"],
                                   drag_quadratic=h.drag_quadratic * params["drag_scale"])

    def _target_at(self, q):
        s = jaxvm.State.make(self.model, q=q)
        return jaxvm.end_effector_pose(self.model, s, self.end_effector)[1]

    def default_params(self):
        n, d = self.model.n, self.dtype
        offset = 0.3 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        return dict(current=jnp.asarray([0.2, 0.0, 0.0], d), current_bias=jnp.zeros(3, d),
                    q0=jnp.asarray(self.q0, d), base_offset=jnp.zeros(3, d), base_rotvec=jnp.zeros(3, d),
                    target=self._target_at(jnp.asarray(self.q0 + offset, d)),
                    torque_limit=jnp.asarray(self.torque_limit, d), added_mass_scale=jnp.ones((), d),
                    drag_scale=jnp.ones((), d))

    # -- physics ---------------------------------------------------------------------------------
    def generalized_forces(self, params, a):
        """``[H^T B u ; tau_q]`` (eq. 2.55) of a sanitised action a in [-1, 1]^(k+n)."""
        h, k = self.hydro, self.n_thrusters
        u = jnp.where(a[:k] >= 0, a[:k] * h.thruster_upper, -a[:k] * h.thruster_lower)
        return hydro_lib.actuation(self.model, h, u, params["torque_limit"] * a[k:])

    def _physics_step(self, params, s, tau):
        hyd, h = self.episode_hydro(params), self.dt / self.substeps
        system = jaxvm.System.make(self.model, hydro=hyd, current=params["current"], integrator=self.integrator,
                                   impl=self.impl, stages=self.stages)
        return tc.substeps(lambda x: jaxvm.step(system, x, tau, h), s, self.substeps)

    def _evaluate(self, sim, params, action):
        s = sim.physics
        R, p = s.R, s.p
        p_ee = jaxvm.end_effector_pose(self.model, s, self.end_effector)[1]
        err = p_ee - params["target"]
        dist = tc.safe_norm(err)
        station = tc.safe_norm(p)
        att = lie.so3_log(R)
        att2 = jnp.sum(att**2)
        qdot = s.v[6:]
        obs = jnp.concatenate([tc.rotation_6d(R), s.v[:6], tc.joint_features(self.model, s.q), qdot,
                               R.T @ (params["target"] - p), R.T @ err, -R.T @ p,
                               R.T @ (params["current"] + params["current_bias"])])
        failure = ((station > self.max_station_error) | (att2 > self.max_attitude_error**2)
                   | jnp.any(jnp.abs(qdot) > self.max_joint_speed))
        terms = dict(self.reach_terms(dist, action), station=-self.w_station * station,
                     attitude=-self.w_attitude * att2, failure=self.failure_term(failure))
        return obs, terms, dict(distance=dist, station_error=station, attitude_error=jnp.sqrt(att2)), failure

    # -- the functional interface ----------------------------------------------------------------
    def reset(self, key, params=None) -> EnvState:
        key, k_params = jax.random.split(key)
        params = self.sample_params(k_params) if params is None else params
        params = tc.cast_params(params, self.dtype)
        s = jaxvm.State(R=lie.so3_exp(params["base_rotvec"]), p=params["base_offset"], q=params["q0"],
                        v=jnp.zeros(self.model.nv, self.dtype))
        sim = AUVArmSim(physics=s)
        obs, terms, metrics, _ = self._evaluate(sim, params, jnp.zeros(self.action_size, self.dtype))
        return tc.initial_state(sim, obs, terms, metrics, key, params)

    def step(self, state: EnvState, action) -> EnvState:
        a, bad = sanitize_action(action, self.action_size, self.dtype)
        params = state.params
        physics = self._physics_step(params, state.sim.physics, self.generalized_forces(params, a))
        return tc.finish_step(state, AUVArmSim(physics=physics), lambda s: self._evaluate(s, params, a), bad,
                              self.max_episode_steps)
