"""ShipArm: a ship-mounted arm moves from a start to a goal configuration within a time window,
under wave-driven ship motion, with as little actuator effort as possible (thesis sections 3.3-3.5,
4.4; the 4-DoF example of section 3.5.4).

Dynamics: the arm of ``jaxvm.presets.ship.ship_4dof()`` (a rail carriage, a slewing turret and a
two-link boom) on a forced base (``jaxvm.forced``, eq. 3.16: the ship's motion is prescribed and
the arm does not change it). The ship's motion is a ``jaxvm.waves.ShipMotion``: ``motion=
"sea_state"`` (default) draws an irregular 6-DoF motion from a JONSWAP sea state through the
embedded 82.8 m supply vessel's RAOs (``waves.sea_state_motion``), ``motion="roll"`` is the seed's
roll ``phi = A sin(B t + phase)`` (eq. 3.28; nominal A = 5 / (4 pi), B = 2 pi / 5 of section
3.5.4). The joint state is integrated with classical RK4 in ``substeps`` substeps per control step
(time-dependent base motion, actions held over the step).

Action: joint torques (the rail: force) ``tau = params["torque_limit"] * a``, ``a`` in [-1, 1]^4
(non-finite entries become 0, out-of-range ones are clipped, both flagged in
``info["bad_action"]``).

Observation (the env's dtype, float32 by default; size ``37 + 6 H`` with H the prediction
horizon, 0 for ``prediction="none"``):
``[joint features (7: sin q, cos q of the revolute joints, q_rail), qdot (4), q_goal - q (4),
time left / episode time (1), ship rot6d(R) (6), p (3), body twist V (6), Vdot (6),
predicted eta (6 H)]``: with ``prediction="oracle"`` the true future ship motion
``eta = (surge, sway, heave, roll, pitch, yaw)`` at ``t + k horizon_dt``, k = 1..H; with
``prediction="ar"`` its AR(``ar_order``) prediction (``jaxvm.prediction``, eqs. 4.7-4.10) from the
past motion sampled every ``horizon_dt``, the model fitted at reset on the ``ar_history`` samples
before the episode. ``observation_bounds()``: +-1 for sin q, cos q and rot6d(R); [0, 1] for the
time left; +-``rail_limit`` for the carriage position (the first joint, when prismatic) and
+-``max_joint_speed`` for qdot, where
termination enforces these, so they hold for every observation of a running episode (a
terminating one may exceed them; the Gymnasium faces clip it into the box); none (inf) for the
goal error (set by reset options), the ship's position, twist, acceleration and predicted motion.

Reward per step (the sum of these terms, each in ``info["reward_<name>"]``), with
``e = |q - q_goal|`` (m and rad together), ``in_window = t >= episode_time - window`` and dt the
control step: ``effort = -w_effort * dt * tau^T D tau`` (eq. 3.25, ``D = diag(effort_weights)``,
the seed's 1e-6 I by default; with tau held over the step this is the step's exact integral);
``goal = -w_goal * dt * e * in_window``; ``rest = -w_rest * dt * |qdot| * in_window``;
``shaping = -w_shaping * dt * e``; ``failure = -w_failure`` on the step that fails (every other
term is a cost, so without it ending the episode early would pay). Termination: a non-finite
state (``info["nonfinite"]``) or task failure (``info["failure"]``): the carriage beyond
``rail_limit`` m or a joint rate above ``max_joint_speed``. Truncation at ``max_episode_steps =
round(episode_time / dt)``. ``info`` also reports ``goal_error`` (e), ``effort_rate`` (tau^T D tau) and ``time``.

Parameters (``default_params()``; ``sample_params(key, params)`` draws each uniformly around the
given value with the half-width of ``env.randomization`` (relative where marked), and a fresh
``wave_seed``; a Gymnasium ``reset(options=...)`` may set the nominal value of any):
``q_start`` (4,) and ``q_goal`` (4,) (m, rad; nominal ``SHIP4DOF_Q0``/``Q1`` of section 3.5.4,
+-0.3 each); ``torque_limit`` (4,) (N, N m; nominal (3000, 300, 1500, 300): about twice the rail force and
the shoulder and elbow torques that hold the arm out at the example's roll, relative +-0.2);
``payload_scale`` () scaling the forearm's mass and inertia (relative +-0.3); for ``"sea_state"``:
``Hs`` () significant wave height (m, 2.5 +- 1.5), ``Tp`` () peak period (s, 9 +- 3),
``heading`` () relative wave direction (rad, pi/2 = beam sea, +-pi) and ``wave_seed`` () int32
(phases and frequencies; drawn uniformly); for ``"roll"``: ``roll_amplitude`` () (rad, relative
+-0.3), ``roll_frequency`` () (rad/s, relative +-0.3) and ``roll_phase`` () (rad, +-pi).

Allowed values (``env.param_ranges()``): Hs, Tp, payload_scale, roll_frequency and torque_limit
positive, roll_amplitude >= 0, wave_seed an integer in [0, 2^31 - 1], the carriage within +-rail_limit;
options and nominal values outside them raise ValueError naming the key and its range
(``env.check_params``, Gymnasium reset options; with randomisation the draws must stay inside too).
The physics state ``EnvState.sim`` is a :class:`ShipArmSim`; ``env.episode_model(params)`` is the
episode's arm model and ``env.arm_state(sim)`` the arm's jaxvm.State with the ship's acceleration.

Rendering: ``env.mjcf_model()`` (the arm on a free-floating ship body) and ``env.render_qpos(state)``
(the ship's pose at the state's time), ``env.markers(state)`` (the goal end-effector position).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from envs import tasks_common as tc
from envs.core import EnvState, sanitize_action
from jaxvm import forced, prediction, waves
from jaxvm.presets import ship

MOTIONS = ("sea_state", "roll")
PREDICTIONS = ("none", "oracle", "ar")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ShipArmSim:
    """ShipArm's physics state (``EnvState.sim``): the time ``t`` (s), the arm's joints ``q`` (n,)
    and rates ``qdot`` (n,) (eq. 3.16: the base is the ship, prescribed by ``motion``), the episode's
    ship motion and, with ``prediction="ar"``, the AR model fitted at reset (else None)."""

    t: jax.Array
    q: jax.Array
    qdot: jax.Array
    motion: waves.ShipMotion
    ar: prediction.ARModel | None = None


class ShipArmEnv(tc.ArmTask):
    """Start-to-goal motion with minimal effort on a moving ship (see the module docstring)."""

    def __init__(self, motion: str = "sea_state", prediction: str = "none", model: jaxvm.Model | None = None,
                 end_effector: str = "end_effector", dt: float = 0.1, substeps: int = 4,
                 episode_time: float = 10.0, window: float = 2.0, dtype=jnp.float32, q_start=None, q_goal=None,
                 torque_limit=(3000.0, 300.0, 1500.0, 300.0), effort_weights=1e-6, horizon: int = 10,
                 horizon_dt: float = 0.5, ar_order: int = 10, ar_history: int = 120, n_components: int = 64,
                 w_effort: float = 1.0, w_goal: float = 1.0, w_rest: float = 0.5, w_shaping: float = 0.1,
                 w_failure: float = 10.0,
                 rail_limit: float = 4.0, max_joint_speed: float = 5.0, randomization=None):
        tc.check_choice("motion", motion, MOTIONS)
        tc.check_choice("prediction", prediction, PREDICTIONS)
        tc.check_dtype(dtype)
        model = (ship.ship_4dof(dtype) if model is None else tc.check_model(model)).astype(dtype)
        forced.check_model(model)
        if end_effector not in model.site_names and end_effector not in model.body_names:
            raise ValueError(f"end_effector {end_effector!r} is neither a site nor a body of the model")
        dt = tc.check_number("dt", dt, tc.POSITIVE)
        episode_time = tc.check_number("episode_time", episode_time, tc.Range(dt))
        max_episode_steps = int(round(episode_time / dt))
        dt, substeps, max_episode_steps = tc.check_timing(dt, substeps, max_episode_steps)
        window = tc.check_number("window", window, tc.Range(0.0, episode_time, low_open=True))
        horizon = tc.check_int("horizon", horizon)
        horizon_dt = tc.check_number("horizon_dt", horizon_dt, tc.POSITIVE)
        ar_order = tc.check_int("ar_order", ar_order)
        ar_history = tc.check_int("ar_history", ar_history, tc.Range(3 * ar_order))
        n_components = tc.check_int("n_components", n_components)
        tc.check_weights(w_effort=w_effort, w_goal=w_goal, w_rest=w_rest, w_shaping=w_shaping, w_failure=w_failure)
        rail_limit = tc.check_number("rail_limit", rail_limit, tc.POSITIVE)
        max_joint_speed = tc.check_number("max_joint_speed", max_joint_speed, tc.POSITIVE)
        n = model.n
        self.model, self.end_effector, self.dtype = model, end_effector, dtype
        self.motion, self.prediction = motion, prediction
        self.dt, self.substeps, self.max_episode_steps = dt, substeps, max_episode_steps
        self.episode_time, self.window = float(episode_time), float(window)
        self.q_start = np.asarray(ship.SHIP4DOF_Q0 if q_start is None else q_start, float)
        self.q_goal = np.asarray(ship.SHIP4DOF_Q1 if q_goal is None else q_goal, float)
        for name, q in (("q_start", self.q_start), ("q_goal", self.q_goal)):
            if q.shape != (n,):
                raise ValueError(f"{name} must have {n} entries, got shape {q.shape}")
        self.torque_limit = tc.positive_vector(torque_limit, n, "torque_limit")
        self.effort_weights = tc.positive_vector(effort_weights, n, "effort_weights")
        self.horizon = horizon if prediction != "none" else 0
        self.horizon_dt, self.ar_order, self.ar_history = horizon_dt, ar_order, ar_history
        self.n_components = n_components
        self.w_effort, self.w_goal, self.w_rest, self.w_shaping = w_effort, w_goal, w_rest, w_shaping
        self.w_failure = w_failure
        self.rail_limit, self.max_joint_speed = rail_limit, max_joint_speed
        self.rao = waves.supply_vessel_rao() if motion == "sea_state" else None
        defaults = dict(q_start=0.3, q_goal=0.3, torque_limit=0.2, payload_scale=0.3)
        if motion == "sea_state":
            defaults.update(Hs=1.5, Tp=3.0, heading=np.pi)
        else:
            defaults.update(roll_amplitude=0.3, roll_frequency=0.3, roll_phase=np.pi)
        self._set_randomization(defaults, randomization,
                                relative=("torque_limit", "payload_scale", "roll_amplitude", "roll_frequency"))
        self.action_size = n
        self.observation_size = tc.joint_feature_size(model) + 2 * n + 1 + 21 + 6 * self.horizon
        tc.check_default_params(self)

    def param_ranges(self) -> dict:
        """The allowed parameter values: the carriage (a prismatic first joint) within ``rail_limit``,
        positive torque limits, payload scale, significant wave height, peak period and roll
        frequency, a non-negative roll amplitude and an integer wave seed."""
        first_prismatic = not bool(np.asarray(self.model.is_revolute)[0])
        rail = np.where(np.arange(self.model.n) == 0, self.rail_limit, np.inf) if first_prismatic else np.inf
        joints = tc.Range(-rail, rail)
        out = dict(q_start=joints, q_goal=joints, torque_limit=tc.POSITIVE, payload_scale=tc.POSITIVE)
        if self.motion == "sea_state":
            out.update(Hs=tc.POSITIVE, Tp=tc.POSITIVE, heading=tc.FINITE,
                       wave_seed=tc.Range(0, 2**31 - 1, integer=True))
        else:
            out.update(roll_amplitude=tc.NONNEGATIVE, roll_frequency=tc.POSITIVE, roll_phase=tc.FINITE)
        return out

    def observation_bounds(self):
        """(low, high) of the observation, derived from the task (see the module docstring)."""
        m, n = self.model, self.model.n
        prismatic = np.flatnonzero(~np.asarray(m.is_revolute))
        rail = np.where(prismatic == 0, self.rail_limit, np.inf)
        return tc.observation_box((tc.joint_feature_size(m), tc.joint_feature_bound(m, rail)),
                                  (n, self.max_joint_speed), (n, np.inf), (1, (0.0, 1.0)), (6, 1.0),
                                  (3 + 6 + 6 + 6 * self.horizon, np.inf))  # p, V, Vdot, predicted eta

    # -- parameters ----------------------------------------------------------------------------
    def default_params(self):
        d = self.dtype
        params = dict(q_start=jnp.asarray(self.q_start, d), q_goal=jnp.asarray(self.q_goal, d),
                      torque_limit=jnp.asarray(self.torque_limit, d), payload_scale=jnp.ones((), d))
        if self.motion == "sea_state":
            params.update(Hs=jnp.asarray(2.5, d), Tp=jnp.asarray(9.0, d), heading=jnp.asarray(np.pi / 2, d),
                          wave_seed=jnp.zeros((), jnp.int32))
        else:
            params.update(roll_amplitude=jnp.asarray(5 / (4 * np.pi), d), roll_frequency=jnp.asarray(2 * np.pi / 5, d),
                          roll_phase=jnp.zeros((), d))
        return params

    def sample_params(self, key, params=None):
        """Uniform draws around ``params`` (``env.randomization``) and a fresh ``wave_seed``."""
        k1, k2 = jax.random.split(key)
        out = super().sample_params(k1, params)
        if "wave_seed" in out:
            out["wave_seed"] = jax.random.randint(k2, (), 0, 2**31 - 1, jnp.int32)
        return out

    def ship_motion(self, params) -> waves.ShipMotion:
        """The episode's ship motion (a ShipMotion pytree) from its parameters."""
        if self.motion == "sea_state":
            m = waves.sea_state_motion(self.rao, params["Hs"], params["Tp"], params["heading"],
                                       jax.random.PRNGKey(params["wave_seed"]), n_components=self.n_components)
        else:
            z = jnp.zeros((), self.dtype)
            m = waves.sinusoidal_motion(jnp.stack([z, z, z, params["roll_amplitude"], z, z]),
                                        jnp.stack([z, z, z, params["roll_frequency"], z, z]),
                                        jnp.stack([z, z, z, params["roll_phase"], z, z]))
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, self.dtype), m)

    def episode_model(self, params):
        """The arm's model for an episode's parameters (the forearm scaled by ``payload_scale``)."""
        return dataclasses.replace(self.model, inertia=self.model.inertia.at[-1].multiply(params["payload_scale"]))

    # -- physics ---------------------------------------------------------------------------------
    def base_motion(self, sim):
        """Callable t -> (R, p, V, Vdot) of the episode's ship motion (waves.base_motion)."""
        return lambda t: waves.base_motion(sim.motion, t)

    def _joint_step(self, model, sim, tau):
        """The sim after one env step of the arm on the ship's motion (RK4 on the forced system)."""
        motion, h = self.base_motion(sim), self.dt / self.substeps
        system = jaxvm.System.make(model, base_motion=motion, integrator="rk4")
        s = tc.substeps(lambda x: jaxvm.step(system, x, tau, h), forced.state(motion, sim.t, sim.q, sim.qdot),
                        self.substeps)
        return dataclasses.replace(sim, t=s.t, q=s.q, qdot=s.v[6:])

    def _predicted_eta(self, sim):
        if self.prediction == "none":
            return jnp.zeros(0, self.dtype)
        eta = lambda t: waves.motion_eta(sim.motion, t)[0]  # noqa: E731
        if self.prediction == "oracle":
            future = jax.vmap(eta)(sim.t + self.horizon_dt * jnp.arange(1, self.horizon + 1, dtype=self.dtype))
        else:
            past = jax.vmap(eta)(sim.t - self.horizon_dt * jnp.arange(self.ar_order - 1, -1, -1, dtype=self.dtype))
            future = prediction.ar_predict(sim.ar, past, self.horizon)[0]
        return future.reshape(-1)

    def physics_state(self, state: EnvState) -> jaxvm.State:
        """The arm's jaxvm.State with the ship's pose and twist at the state's time."""
        return self.arm_state(state.sim)[0]

    def arm_state(self, sim: ShipArmSim):
        """``(state, Vdot)``: the arm's jaxvm.State with the ship's pose and body twist at ``sim.t``,
        and the ship's body acceleration (``waves.base_motion``, eq. 4.4)."""
        R, p, V, Vdot = waves.base_motion(sim.motion, sim.t)
        return jaxvm.State(R=R, p=p, q=sim.q, v=jnp.concatenate([V, sim.qdot])), Vdot

    def markers(self, state: EnvState) -> dict:
        """The end effector's goal position for the ship's current pose (inertial frame)."""
        s = self.physics_state(state)
        goal = jaxvm.end_effector_pose(self.model, dataclasses.replace(s, q=state.params["q_goal"]), self.end_effector)
        return {"target": np.asarray(goal[1])}

    def _evaluate(self, sim, params, tau):
        q, qdot, t = sim.q, sim.qdot, sim.t
        R, p, V, Vdot = waves.base_motion(sim.motion, t)
        err = params["q_goal"] - q
        e, speed = tc.safe_norm(err), tc.safe_norm(qdot)
        effort_rate = jnp.sum(jnp.asarray(self.effort_weights, self.dtype) * tau**2)
        in_window = (t >= self.episode_time - self.window - 1e-6 * self.dt).astype(self.dtype)
        time_left = jnp.clip(1 - t / self.episode_time, 0.0, 1.0)  # t passes episode_time by round-off
        obs = jnp.concatenate([tc.joint_features(self.model, q), qdot, err, jnp.atleast_1d(time_left),
                               tc.rotation_6d(R), p, V, Vdot, self._predicted_eta(sim)])
        failure = (jnp.abs(q[0]) > self.rail_limit) | jnp.any(jnp.abs(qdot) > self.max_joint_speed)
        terms = dict(effort=-self.w_effort * self.dt * effort_rate, goal=-self.w_goal * self.dt * e * in_window,
                     rest=-self.w_rest * self.dt * speed * in_window, shaping=-self.w_shaping * self.dt * e,
                     failure=self.failure_term(failure))
        return obs, terms, dict(goal_error=e, effort_rate=effort_rate, time=t), failure

    # -- the functional interface ----------------------------------------------------------------
    def reset(self, key, params=None) -> EnvState:
        key, k_params = jax.random.split(key)
        params = self.sample_params(k_params) if params is None else params
        params = tc.cast_params(params, self.dtype)
        n = self.model.n
        motion, ar = self.ship_motion(params), None
        if self.prediction == "ar":
            times = -self.horizon_dt * jnp.arange(self.ar_history - 1, -1, -1, dtype=self.dtype)
            history = jax.vmap(lambda t: waves.motion_eta(motion, t)[0])(times)
            ar = prediction.ar_fit(history, self.ar_order)
        sim = ShipArmSim(t=jnp.zeros((), self.dtype), q=params["q_start"], qdot=jnp.zeros(n, self.dtype),
                         motion=motion, ar=ar)
        obs, terms, metrics, _ = self._evaluate(sim, params, jnp.zeros(n, self.dtype))
        return tc.initial_state(sim, obs, terms, metrics, key, params)

    def step(self, state: EnvState, action) -> EnvState:
        a, bad = sanitize_action(action, self.action_size, self.dtype)
        params = state.params
        tau = params["torque_limit"] * a
        sim = self._joint_step(self.episode_model(params), state.sim, tau)
        return tc.finish_step(state, sim, lambda s: self._evaluate(s, params, tau), bad, self.max_episode_steps)
