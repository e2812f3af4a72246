"""Pieces shared by the jaxvm tasks: observation features, randomisation draws and the common end
of every `step` (non-finite guard, termination, truncation, info dict with fixed keys)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxvm
from envs.core import EnvState, FunctionalEnv, tree_all_finite
from jaxvm import lie, mjcf
from jaxvm.system import STAGES


def rotation_6d(R):
    """First two columns of R, (6,): a continuous rotation representation without singularities
    (Zhou et al. 2019); the third column is their cross product."""
    return jnp.concatenate([R[:, 0], R[:, 1]])


def joint_features(model, q):
    """(sin q, cos q) for the revolute joints and q for the prismatic ones, revolute first."""
    rev = model.is_revolute
    parts = []
    if rev.any():
        parts += [jnp.sin(q[rev]), jnp.cos(q[rev])]
    if (~rev).any():
        parts.append(q[~rev])
    return jnp.concatenate(parts) if parts else jnp.zeros(0, q.dtype)


def joint_feature_size(model) -> int:
    return int(model.n + model.is_revolute.sum())


def joint_feature_bound(model, prismatic=np.inf) -> np.ndarray:
    """The bound |f| <= b of each entry of :func:`joint_features`: 1 for sin and cos, ``prismatic``
    (a scalar or one per prismatic joint; inf: none) for the prismatic joints' q."""
    rev = np.asarray(model.is_revolute)
    return np.concatenate([np.ones(2 * int(rev.sum())), np.broadcast_to(prismatic, (int((~rev).sum()),))])


def observation_box(*blocks) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` of an observation made of consecutive blocks, each ``(size, bound)`` for
    ``[-bound, bound]`` (a scalar or (size,); ``np.inf``: no bound) or ``(size, (low, high))``."""
    lows, highs = [], []
    for size, bound in blocks:
        low, high = bound if isinstance(bound, tuple) else (-np.asarray(bound, float), bound)
        lows.append(np.broadcast_to(np.asarray(low, float), (size,)))
        highs.append(np.broadcast_to(np.asarray(high, float), (size,)))
    return np.concatenate(lows), np.concatenate(highs)


def safe_norm(x):
    """Euclidean norm with a finite gradient at 0."""
    return jnp.sqrt(jnp.sum(x**2) + jnp.finfo(x.dtype).tiny)


def attitude_error(R0, R):
    """Rotation vector log(R0^T R) of the base's attitude change since R0 (so(3), rad)."""
    return lie.so3_log(R0.T @ R)


def uniform(key, half_width, shape=(), dtype=jnp.float32):
    """Uniform draw in [-half_width, half_width] (half_width broadcasts; 0 gives exactly 0)."""
    return jnp.asarray(half_width, dtype) * jax.random.uniform(key, shape, dtype, -1.0, 1.0)


def scale_draw(key, nominal, relative, dtype=jnp.float32):
    """nominal * (1 + U(-relative, relative)), elementwise."""
    nominal = jnp.asarray(nominal, dtype)
    return nominal * (1 + uniform(key, relative, nominal.shape, dtype))


def randomize(key, params: dict, half_widths: dict, dtype, relative=()) -> dict:
    """Domain randomisation of a parameter dict: ``params[k] + U(-w, w)`` for each ``k: w`` of
    ``half_widths`` that is a key of ``params``, ``params[k] * (1 + U(-w, w))`` for the keys in
    ``relative``; other keys are copied. One subkey per name (sorted), so a draw does not depend
    on which other names are present."""
    out = dict(params)
    names = sorted(half_widths)
    for sub, name in zip(jax.random.split(key, len(names)), names, strict=True):
        if name in params:
            x = jnp.asarray(params[name], dtype)
            out[name] = scale_draw(sub, x, half_widths[name], dtype) if name in relative else \
                x + uniform(sub, half_widths[name], x.shape, dtype)
    return out


def cast_params(params, dtype):
    """The floating leaves of a parameter pytree in ``dtype`` (integer seeds stay integers)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else jnp.asarray(x),
        params)


def tree_select(pred, a, b):
    """Leafwise ``where(pred, a, b)`` for two pytrees of the same structure."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _clean(x, dtype):
    return jnp.nan_to_num(jnp.asarray(x, dtype), nan=0.0, posinf=0.0, neginf=0.0)


def make_info(terms, metrics, nonfinite, bad_action, failure, dtype):
    """The info dict every task returns, after reset and after step (same keys; floats in the
    env's dtype, flags bool): ``reward_<term>`` for each reward term, the task's metrics, and the
    flags ``nonfinite``, ``bad_action`` and ``failure``."""
    info = {f"reward_{k}": _clean(v, dtype) for k, v in terms.items()}
    info.update({k: _clean(v, dtype) for k, v in metrics.items()})
    info.update(nonfinite=jnp.asarray(nonfinite), bad_action=jnp.asarray(bad_action),
                failure=jnp.asarray(failure))
    return info


def initial_state(sim, obs, terms, metrics, key, params) -> EnvState:
    """EnvState right after reset: reward 0, no flags, every reward term reported as 0. Floats
    (observation, reward, info) take the observation's dtype (the env's: float32 by default)."""
    dtype = obs.dtype
    zero_terms = {k: jnp.zeros((), dtype) for k in terms}
    false = jnp.asarray(False)
    return EnvState(sim=sim, obs=_clean(obs, dtype), reward=jnp.zeros((), dtype), terminated=false,
                    truncated=false, steps=jnp.zeros((), jnp.int32), key=key, params=params,
                    info=make_info(zero_terms, metrics, false, false, false, dtype))


def finish_step(state: EnvState, new_sim, evaluate, bad_action, max_episode_steps, key=None) -> EnvState:
    """Common end of a step.

    ``evaluate(sim) -> (obs, terms, metrics, failure)`` computes the observation, the reward terms
    (summed into the reward), diagnostic metrics and the task-failure flag of a physics state.
    A non-finite physics state (or observation, or reward) terminates the episode with
    ``info["nonfinite"]``; the state then keeps the previous (finite) physics, a zero reward and
    an observation with non-finite entries replaced by 0, so nothing downstream sees a NaN.
    Stepping a terminated state again (no reset) keeps ``terminated`` True.
    """
    finite = tree_all_finite(new_sim)
    sim = tree_select(finite, new_sim, state.sim)
    obs, terms, metrics, failure = evaluate(sim)
    dtype = obs.dtype
    reward = sum(terms.values())
    finite = finite & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward)
    terms = {k: jnp.where(finite, v, 0.0) for k, v in terms.items()}
    failure = finite & failure
    terminated = state.terminated | ~finite | failure  # an ended episode stays ended until reset
    steps = state.steps + 1
    truncated = (steps >= max_episode_steps) & ~terminated
    return EnvState(sim=sim, obs=_clean(obs, dtype), reward=_clean(jnp.where(finite, reward, 0.0), dtype),
                    terminated=terminated, truncated=truncated, steps=steps,
                    key=state.key if key is None else key, params=state.params,
                    info=make_info(terms, metrics, ~finite, bad_action, failure, dtype))


def substeps(fn, x, n: int):
    """Apply ``x <- fn(x)`` n times inside one jitted step (``lax.fori_loop``)."""
    return jax.lax.fori_loop(0, n, lambda _, y: fn(y), x)


# -- validation of task options and parameters ----------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Range:
    """The allowed values of an option or parameter: the interval from ``low`` to ``high`` (scalars,
    or arrays for per-entry bounds), each end excluded where ``low_open``/``high_open`` (infinite
    ends are always open); ``integer``: whole numbers only."""

    low: float | np.ndarray = -np.inf
    high: float | np.ndarray = np.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def __str__(self):
        def end(x):
            x = np.asarray(x, float)
            return f"{float(x):.10g}" if x.ndim == 0 else "[" + ", ".join(f"{v:.10g}" for v in x.ravel()) + "]"

        lo = "(" if self.low_open or np.all(np.isneginf(self.low)) else "["
        hi = ")" if self.high_open or np.all(np.isposinf(self.high)) else "]"
        return f"{lo}{end(self.low)}, {end(self.high)}{hi}" + (" (integers)" if self.integer else "")

    def contains(self, x) -> np.ndarray:
        """Elementwise: is ``x`` (floats, broadcast against the bounds) inside?"""
        x = np.asarray(x, float)
        above = x > self.low if self.low_open else x >= self.low
        below = x < self.high if self.high_open else x <= self.high
        return above & below


FINITE = Range()
POSITIVE = Range(0.0, low_open=True)
NONNEGATIVE = Range(0.0)
COUNT = Range(1, integer=True)


def _numeric_array(name, value, where):
    """``value`` as a float64 array, or ValueError naming ``name`` (booleans and strings are not numbers)."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or np.asarray(value).dtype.kind in "bUSO":
        raise ValueError(f"{where}{name} must be a number, got {value!r}")
    try:
        return np.asarray(value, float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}{name} must be a number, got {value!r}") from None


def check_value(name: str, value, rng: Range = FINITE, where: str = "") -> np.ndarray:
    """``value`` (a number or an array) as float64 after checking it against ``rng``: ValueError
    naming ``name``, the first offending entry and the range for a non-finite value, a value out of
    range or (``rng.integer``) a fractional one."""
    at = f"{where}: " if where else ""
    arr = _numeric_array(name, value, at)
    try:
        shape = np.broadcast_shapes(arr.shape, np.shape(rng.low), np.shape(rng.high))
    except ValueError:
        raise ValueError(f"{at}{name} has shape {arr.shape}, which does not match its bounds {rng}") from None
    inside = np.broadcast_to(rng.contains(arr) & np.isfinite(arr), shape)
    whole = np.broadcast_to(arr == np.round(arr), shape) if rng.integer else np.ones(shape, bool)
    if not np.all(inside & whole):
        idx = tuple(int(i) for i in np.argwhere(~(inside & whole))[0])
        entry = f"{name}[{', '.join(map(str, idx))}]" if idx else name
        bad = float(np.broadcast_to(arr, shape)[idx])
        # the range of this entry (per-entry bounds, e.g. the rail joint's, as scalars)
        here = dataclasses.replace(rng, low=float(np.broadcast_to(rng.low, shape)[idx]),
                                   high=float(np.broadcast_to(rng.high, shape)[idx]))
        what = "is not a whole number in" if inside[idx] else "is outside its range"
        raise ValueError(f"{at}{entry} = {bad:.7g} {what} {here}")
    return arr


def check_number(name: str, value, rng: Range = FINITE, where: str = "") -> float:
    """A scalar option checked by :func:`check_value`; returns it as a float."""
    arr = check_value(name, value, rng, where)
    if arr.ndim:
        raise ValueError(f"{where + ': ' if where else ''}{name} must be a single number, got shape {arr.shape}")
    return float(arr)


def check_int(name: str, value, rng: Range = COUNT, where: str = "") -> int:
    """A whole-number option (``5`` or ``5.0``, not ``5.5``, ``True`` or ``"5"``) in ``rng``; returns an int."""
    return int(check_number(name, value, dataclasses.replace(rng, integer=True), where))


def check_bool(name: str, value, where: str = "") -> bool:
    """A boolean option: ``True``/``False`` (or a numpy bool) only; ``"False"``, 0 and 1 are errors."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{where + ': ' if where else ''}{name} must be True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value, choices, where: str = ""):
    """``value`` if it is one of ``choices``, else ValueError listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{where + ': ' if where else ''}{name} must be one of {sorted(choices)}, got {value!r}")
    return value


def positive_vector(value, n, what):
    """``value`` broadcast to (n,) floats, or ValueError naming ``what`` unless positive and finite."""
    arr = check_value(what, value, POSITIVE)
    try:
        return np.broadcast_to(arr, (n,)).copy()
    except ValueError:
        raise ValueError(f"{what} must be one value or {n}, got shape {arr.shape}") from None


PHYSICS_IMPLS = ("auto", "dense", "unrolled")
"""The ``impl`` values a task accepts: those of :data:`jaxvm.system.IMPLS` that step one state (the
envs are vmapped, so ``"batched"`` does not apply)."""


def check_physics(integrator, impl, stages):
    """``(integrator, impl, stages)``, the task's options of :class:`jaxvm.System` (the integrator, the
    dynamics' implementation and how the RK4 stages are traced: the same numbers to rounding, another
    compile time and speed; ``benchmarks/compile_envs.py`` measures them), or ValueError naming the
    bad one."""
    return (check_choice("integrator", integrator, jaxvm.INTEGRATORS), check_choice("impl", impl, PHYSICS_IMPLS),
            check_choice("stages", stages, STAGES))


def check_timing(dt, substeps, max_episode_steps):
    """``(dt, substeps, max_episode_steps)`` as (float > 0, int >= 1, int >= 1), or ValueError naming the bad one."""
    return (check_number("dt", dt, POSITIVE), check_int("substeps", substeps),
            check_int("max_episode_steps", max_episode_steps))


def check_weights(**weights) -> None:
    """Reward weights must be finite and >= 0 (each reward term's sign is part of the task)."""
    for name, w in weights.items():
        check_number(name, w, NONNEGATIVE)


def check_dtype(dtype):
    """A floating dtype for the task's arrays (float32 or float64)."""
    try:
        d = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be a floating dtype (float32, float64), got {dtype!r}") from None
    if d.kind != "f":
        raise ValueError(f"dtype must be a floating dtype (float32, float64), got {dtype!r}")
    return dtype


def check_model(model):
    """``model`` if it is a :class:`jaxvm.Model`, else ValueError."""
    if not isinstance(model, jaxvm.Model):
        raise ValueError(f"model must be a jaxvm.Model, got {type(model).__name__}")
    return model


def check_params(task, params, randomize: bool = True) -> None:
    """Check a parameter dict of ``task`` (host values) against ``task.param_ranges()``: each value
    in its range, and with ``randomize`` every draw of ``task.sample_params`` too (the nominal value
    plus or minus ``task.randomization``'s half-width, relative where ``task.relative_keys``).
    Values may carry leading per-env axes. ValueError names the key, the entry and the range."""
    ranges = task.param_ranges()
    for name, value in params.items():
        if name not in ranges:
            continue
        rng = ranges[name]
        x = check_value(f"parameter {name}", value, rng)
        w = np.asarray(task.randomization.get(name, 0.0), float) if randomize else np.zeros(())
        if not np.any(w):
            continue
        relative = name in task.relative_keys
        for sign in (-1.0, 1.0):
            draw = x * (1 + sign * w) if relative else x + sign * w
            if not np.all(rng.contains(draw)):
                raise ValueError(f"parameter {name}: draws of {name} +- {'relative ' if relative else ''}half-width "
                                 f"{w.tolist()} (env.randomization[{name!r}]) reach {draw.tolist()}, outside its "
                                 f"range {rng}; narrow the randomization or reset with randomize=False")


def check_default_params(task) -> None:
    """``task.check_params(task.default_params())`` at construction, with the nominal parameters
    computed by one jitted program: one XLA compile instead of one per eager operation (SpaceArm's
    ``default_params`` alone is 108 of the 137 small programs its construction compiled). Only the
    check sees these values, never the task: the entries it computes (the targets, from the model's
    kinematics) are only checked for being finite, which rounding cannot change, and the others are
    casts of the constructor's numbers, the same either way."""
    task.check_params(jax.jit(task.default_params)())


class ArmTask(FunctionalEnv):
    """Shared parts of the arm tasks: randomisation table, MuJoCo rendering hooks, reach terms.

    Subclasses set ``self.model`` (a jaxvm Model with an SE3 base), ``self.randomization`` and
    implement ``physics_state`` if ``state.sim.physics`` is not already the model's State.
    """

    model: jaxvm.Model

    def _set_randomization(self, defaults: dict, overrides, relative=()):
        """``self.randomization``: half-widths by parameter name (``overrides`` may change them;
        0 switches one off); those named in ``relative`` are relative (``x (1 + U(-w, w))``)."""
        self.relative_keys = tuple(relative)
        self.randomization = dict(defaults)
        if overrides is not None:
            if not isinstance(overrides, dict):
                raise ValueError(f"randomization must be a dict of half-widths by parameter name, got {overrides!r}")
            unknown = set(overrides) - set(defaults)
            if unknown:
                raise ValueError(f"unknown randomization keys {sorted(unknown)}; known: {sorted(defaults)}")
            self.randomization.update(overrides)
        for name, w in self.randomization.items():
            relative = name in self.relative_keys
            check_value(f"randomization[{name!r}]", w, Range(0.0, 1.0, high_open=True) if relative else NONNEGATIVE,
                        "relative half-width" if relative else "half-width")

    def param_ranges(self) -> dict:
        """Parameter name -> :class:`Range` of its allowed values (the task's parameter table)."""
        raise NotImplementedError

    def check_params(self, params, randomize: bool = True) -> None:
        """ValueError unless every parameter (with ``randomize``, every draw) is in range (:func:`check_params`)."""
        check_params(self, params, randomize)

    def sample_params(self, key, params=None):
        """Each parameter drawn uniformly around ``params`` (default: the nominal ones) with the
        half-widths of ``self.randomization`` (see :func:`randomize`)."""
        params = self.default_params() if params is None else dict(params)
        return randomize(key, params, self.randomization, self.dtype, self.relative_keys)

    def physics_state(self, state: EnvState) -> jaxvm.State:
        """The jaxvm.State of ``self.model`` in an (unbatched or batched) env state."""
        return state.sim.physics

    def mjcf_model(self) -> str:
        """MJCF of ``self.model`` (free joint at the root), for MuJoCo's renderer."""
        return jaxvm.to_mjcf(self.model)

    def render_qpos(self, state: EnvState) -> np.ndarray:
        """``MjData.qpos`` of :meth:`mjcf_model` for one unbatched state (host side)."""
        return mjcf.to_mujoco_state(self.model, self.physics_state(state))[0]

    def markers(self, state: EnvState) -> dict:
        """Points to draw, inertial frame: the target."""
        return {"target": np.asarray(state.params["target"])}

    def reach_terms(self, dist, action):
        """The reach-and-hold and effort reward terms shared by the tasks."""
        return dict(distance=-self.w_distance * dist,
                    hold=self.w_hold * (dist < self.hold_radius).astype(dist.dtype),
                    effort=-self.w_effort * jnp.mean(action**2))

    def failure_term(self, failure):
        """``-w_failure`` on the step that fails, else 0: the reward term that makes ending an episode
        early cost more than any episode that runs to its end (every other term of the tasks is
        bounded per step, and mostly a cost, so without it a policy learns to fail fast)."""
        return -self.w_failure * jnp.asarray(failure).astype(self.dtype)
