"""Residual policies: a learned correction on top of a task's baseline controller, as an env wrapper.

``ResidualEnv(env, kind, scale, fade)`` is the same functional task whose action corrects the
task's reference baseline (the first of ``envs.baselines.task_baselines(env)``). Registered tasks
(``envs.TASKS``, ``jaxvm/<name>-v0``), each this wrapper around ``envs.make_functional(<task>,
**task_kwargs)`` configured by its own kwargs, so any trainer reaches them through the registry:

* ``ShipArmResidual``: around the compensating computed-torque controller of
  ``envs.baselines.ship_arm_policy`` (thesis eqs. 3.19-3.21, a minimum-jerk path that arrives
  when the goal window opens); kwargs ``residual`` (the kind), ``residual_scale``, ``residual_fade``;
* ``SpaceArmResidual``: around the generalized-Jacobian resolved-rate controller
  (``envs.baselines.space_arm_policy``), kind ``"torque"``, kwargs ``residual_scale`` and
  ``residual_reach_fade`` (``reach_fade`` below);
* ``AUVArmResidual``: around PD station keeping plus the resolved-rate arm
  (``envs.baselines.auv_arm_policy``), kind ``"torque"``, kwarg ``residual_scale``::

    envs.make_functional("ShipArmResidual", residual="rate", residual_scale=[0.2, 1.0, 1.0, 2.0], w_shaping=0.0)
    python -m training.ppo --env ShipArmResidual --env-kwargs '{"residual": "rate", "w_shaping": 0.0}'
    python -m training.ppo --env SpaceArmResidual --env-kwargs '{"residual_scale": 0.3}'

``scale`` is a number or one per action channel (e.g. a small rail shift: the carriage's mass
turns reference noise into large forces).

* ``kind="torque"`` (every task): the task's action is ``clip(baseline(s) + g(d) scale a)`` (normalised
  torques, and for AUVArm thruster commands), ``g(d) = 1`` or, with ``reach_fade > 0`` m,
  ``g(d) = clip(d / reach_fade, 0, 1)`` with ``d`` the task's end-effector distance to the target
  (``info["distance"]`` of the current state): the correction fades out as the end effector
  comes within ``reach_fade`` of the target, where the baseline alone converges onto it.
  ``SpaceArmResidual`` fades within 0.1 m by default (``AUVArmResidual``: no fade). Why: the
  SpaceArm policies trained without it end outside the 5 cm hold radius without failing in 9-18 %
  of the 128 held-out scenarios (mean final distance 4.9-5.6 cm), against 0.8 % for the controller
  alone: near the target the controller's torques are small and a small bias of the residual's
  mean holds the arm off it. The H200 policy (trained without the fade) run with ``reach_fade``
  0.1: success 82.8 -> 86.7 %, final distance 5.2 -> 2.1 cm, no scenario lost to the controller
  (``docs/measurements/tasks.md``);
* ``kind="reference"`` (ShipArm): the controller tracks its path shifted by ``f(t) scale a`` (m, rad per unit
  action), ``q_d(t) + f(t) scale a``, at the path's velocity and acceleration: the policy bends the
  motion (e.g. holds the boom up while the ship's motion helps), the controller keeps it
  stabilised and compensates the ship's motion. ``f(t) = clip((t_w - t) / fade, 0, 1)`` fades the
  shift out over the ``fade`` seconds before the goal window opens at ``t_w`` (``fade=0``: no
  fade), so the policy can bend the path but not move its goal.
* ``kind="rate"`` (ShipArm): the action is the *rate* of the reference shift (m/s, rad/s per unit action):
  ``sigma_{k+1} = sigma_k + dt scale a_k``, tracked as ``q_d + f sigma``, ``qd_d + f scale a + f' sigma``.
  The shift is a state of the env (``state.sim.shift``, appended to the observation, so the
  task stays Markov): exploration noise is integrated into a smooth random walk instead of a
  white-noise reference, and the policy can bend the path by radians (the trajopt paths of
  ``training.trajopt`` deviate from the minimum-jerk path by up to 2.2 rad) at the cost of a few
  per-step rate changes. The same fade keeps the goal.

A zero action is the baseline itself, so PPO starts from a policy that reaches the goal.
Rewards, parameters and episode length are the task's own, and so are the observations (``"rate"``
appends the shift ``sigma``). ``augment(state)`` turns a state of the task into one of this env.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs import baselines
from envs.core import EnvState, FunctionalEnv, sanitize_action
from envs.ship_arm import ShipArmEnv
from jaxvm import control

KINDS = ("torque", "reference", "rate")


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class ResidualSim:
    """The state of a ``kind="rate"`` residual env (``EnvState.sim``): the task's own sim, untouched,
    and the reference shift ``sigma`` (action_size,)."""

    task: Any
    shift: jax.Array


class ResidualEnv(FunctionalEnv):
    """A task whose action corrects its reference baseline (``envs.baselines.task_baselines``); the
    path kinds ``"reference"`` and ``"rate"`` need ``envs.ship_arm.ShipArmEnv``.

    For ``kind="torque"`` and ``"reference"`` the states are the task's own; for ``"rate"`` the
    sim is a :class:`ResidualSim` and the observation ends with the shift (``task_state`` gives the
    task's view of a state, ``augment`` the way back)."""

    def __init__(self, env, kind: str = "reference", scale=0.5, fade: float = 1.0, reach_fade: float = 0.0):
        if kind not in KINDS:
            raise ValueError(f"residual kind must be one of {KINDS}, got {kind!r}")
        if kind != "torque" and not isinstance(env, ShipArmEnv):
            raise ValueError(f"residual kind {kind!r} shifts ShipArm's path and needs envs.ship_arm.ShipArmEnv, "
                             f"got {type(env).__name__}; other tasks take kind 'torque'")
        self.baseline = next(iter(baselines.task_baselines(env).values()))  # ValueError for a task without one
        for name in ("observation_size", "action_size", "max_episode_steps", "dt", "dtype"):
            setattr(self, name, getattr(env, name))
        arr = np.asarray(scale, float).reshape(-1)
        if arr.size not in (1, self.action_size) or not np.all(arr > 0):
            raise ValueError(f"residual scale must be positive, one value or {self.action_size}; got {scale}")
        if not fade >= 0:
            raise ValueError(f"residual fade must be >= 0 s, got {fade}")
        if not reach_fade >= 0:
            raise ValueError(f"residual reach_fade must be >= 0 m, got {reach_fade}")
        if reach_fade > 0 and kind != "torque":
            raise ValueError(f"residual reach_fade is for kind 'torque', got kind {kind!r}")
        self.env, self.kind, self.fade, self.reach_fade = env, kind, float(fade), float(reach_fade)
        self.scale = np.broadcast_to(arr, (self.action_size,)).copy()
        self.stateful = kind == "rate"
        if self.stateful:
            self.observation_size = env.observation_size + self.action_size

    def default_params(self):
        return self.env.default_params()

    def sample_params(self, key, params=None):
        return self.env.sample_params(key, params)

    def check_params(self, params, randomize: bool = True) -> None:
        """The task's parameter checks (the parameters are the task's own)."""
        return self.env.check_params(params, randomize)

    def task_state(self, state: EnvState) -> EnvState:
        """The task's view of a state of this env (``kind="rate"``: without the shift)."""
        if not self.stateful:
            return state
        return dataclasses.replace(state, sim=state.sim.task, obs=state.obs[..., :self.env.observation_size])

    def augment(self, state: EnvState, shift=None) -> EnvState:
        """A state of the task as this env's state (``kind="rate"``: with ``shift``, default zero, observed)."""
        if not self.stateful:
            return state
        shift = jnp.zeros(self.action_size, self.dtype) if shift is None else jnp.asarray(shift, self.dtype)
        return dataclasses.replace(state, sim=ResidualSim(state.sim, shift), obs=jnp.concatenate([state.obs, shift]))

    # the task's Gymnasium and rendering hooks (envs.gym_env, envs.render), on the task's view
    def observation_bounds(self):
        low, high = self.env.observation_bounds()
        if self.stateful:  # the shift: unbounded
            unbounded = np.full(self.action_size, np.inf)
            low, high = np.append(low, -unbounded), np.append(high, unbounded)
        return low, high

    def mjcf_model(self) -> str:
        return self.env.mjcf_model()

    def render_qpos(self, state: EnvState):
        return self.env.render_qpos(self.task_state(state))

    def markers(self, state: EnvState) -> dict:
        return self.env.markers(self.task_state(state))

    def reset(self, key, params=None) -> EnvState:
        return self.augment(self.env.reset(key, params))

    def _fade(self, t, t_arrive):
        """``(f(t), f'(t))`` of the fade, 1 until ``fade`` s before the window, then linear to 0."""
        if self.fade <= 0:
            return 1.0, 0.0
        u = (t_arrive - t) / self.fade
        inside = (u > 0) & (u < 1)
        return jnp.clip(u, 0.0, 1.0), jnp.where(inside, -1.0 / self.fade, 0.0)

    def task_action(self, state: EnvState, action):
        """The task's action in [-1, 1] for the residual ``action`` in ``state`` (a state of this env)."""
        a, _ = sanitize_action(action, self.action_size, self.dtype)
        scale = jnp.asarray(self.scale, self.dtype)
        task = self.task_state(state)
        if self.kind == "torque":
            if self.reach_fade > 0:
                scale = scale * jnp.clip(task.info["distance"] / self.reach_fade, 0.0, 1.0)
            return jnp.clip(self.baseline(task) + scale * a, -1.0, 1.0)
        t_arrive = jnp.asarray(self.env.episode_time - self.env.window, self.dtype)
        f, df = self._fade(task.sim.t, t_arrive)  # the task's time (s)
        if self.kind == "reference":
            shift, shift_rate = f * scale * a, 0.0
        else:
            sigma = state.sim.shift
            shift, shift_rate = f * sigma, f * scale * a + df * sigma

        def path(params):
            base = control.MinimumJerk(params["q_start"], params["q_goal"], t_arrive)

            def ref(t):
                q, qd, qdd = base(t)
                return q + shift, qd + shift_rate, qdd

            return ref

        return baselines.ship_arm_policy(self.env, True, path=path)(task)

    def step(self, state: EnvState, action) -> EnvState:
        """The task's step under the corrected controller; a non-finite or out-of-range residual
        action is zeroed or clipped and flagged in ``info["bad_action"]``, as the task's own."""
        a, bad = sanitize_action(action, self.action_size, self.dtype)
        nxt = self.env.step(self.task_state(state), self.task_action(state, a))
        nxt = dataclasses.replace(nxt, info=dict(nxt.info, bad_action=nxt.info["bad_action"] | bad))
        if not self.stateful:
            return nxt
        return self.augment(nxt, state.sim.shift + self.dt * jnp.asarray(self.scale, self.dtype) * a)


# the set-up of the committed ShipArm PPO result (benchmarks/results/ppo_ship_*)
DEFAULT_KIND, DEFAULT_SCALE, DEFAULT_FADE = "rate", (0.2, 1.0, 1.0, 2.0), 1.0
# SpaceArm and AUVArm: a correction of up to half the actuator range on top of the baseline's command
DEFAULT_TORQUE_SCALE = 0.5
# SpaceArm: the correction fades out within 10 cm of the target (twice the hold radius; see ``reach_fade``)
DEFAULT_SPACE_REACH_FADE = 0.1


class ShipArmResidualEnv(ResidualEnv):
    """The task ``ShipArmResidual``: :class:`ResidualEnv` of kind ``residual`` (scale ``residual_scale``,
    fade ``residual_fade`` s) around ``envs.make_functional("ShipArm", **task_kwargs)``."""

    task = "ShipArm"

    def __init__(self, residual: str = DEFAULT_KIND, residual_scale=DEFAULT_SCALE, residual_fade: float = DEFAULT_FADE,
                 **task_kwargs):
        from envs import make_functional

        super().__init__(make_functional(self.task, **task_kwargs), residual, residual_scale, residual_fade)


class SpaceArmResidualEnv(ResidualEnv):
    """The task ``SpaceArmResidual``: ``clip(resolved rate + g(d) residual_scale a)`` (:class:`ResidualEnv`,
    kind ``"torque"``, ``reach_fade = residual_reach_fade`` m) around ``envs.make_functional("SpaceArm",
    **task_kwargs)``."""

    task = "SpaceArm"

    def __init__(self, residual_scale=DEFAULT_TORQUE_SCALE, residual_reach_fade: float = DEFAULT_SPACE_REACH_FADE,
                 **task_kwargs):
        from envs import make_functional

        super().__init__(make_functional(self.task, **task_kwargs), "torque", residual_scale, 0.0,
                         residual_reach_fade)


class AUVArmResidualEnv(SpaceArmResidualEnv):
    """The task ``AUVArmResidual``: ``clip(PD station keeping and resolved-rate arm + g(d) residual_scale a)``
    (:class:`ResidualEnv`, kind ``"torque"``; no fade by default: its policies already end inside the
    hold radius) around ``envs.make_functional("AUVArm", **task_kwargs)``."""

    task = "AUVArm"

    def __init__(self, residual_scale=DEFAULT_TORQUE_SCALE, residual_reach_fade: float = 0.0, **task_kwargs):
        super().__init__(residual_scale, residual_reach_fade, **task_kwargs)


def _signature(cls):
    """The residual's own keywords, then every keyword of its task (what ``**task_kwargs`` accepts)."""
    from envs import task_class

    own = list(inspect.signature(cls.__init__).parameters.values())[1:-1]
    task = [p for p in inspect.signature(task_class(cls.task)).parameters.values()]
    return inspect.Signature(own + task)


for _cls in (ShipArmResidualEnv, SpaceArmResidualEnv, AUVArmResidualEnv):
    _cls.__signature__ = _signature(_cls)
