"""On-device autoreset and episode statistics over a batch of functional envs (pure functions).

``AutoReset(env, mode)`` turns a :class:`envs.core.FunctionalEnv` into a batched, autoresetting
environment whose whole step, resets included, is one jittable function of device arrays:

    wrapper = AutoReset(env, AutoresetMode.SAME_STEP)
    vs, out = wrapper.init(key, num_envs)              # VecState, Transition (reset obs and info)
    vs, out = jax.jit(wrapper.step)(vs, actions)       # actions (num_envs, action_size)

The semantics are Gymnasium's (``gymnasium.vector.AutoresetMode``, as ``SyncVectorEnv`` does them):

- ``NEXT_STEP``: the step after an episode ended ignores its action and returns the reset
  observation with reward 0, ``terminated = truncated = False`` and the reset info.
- ``SAME_STEP``: the step that ends an episode returns its reward and flags, the reset
  observation and reset info, and the transition's own observation and info in
  ``info["final_obs"]`` / ``info["final_info"]`` (masks ``_final_obs`` / ``_final_info``).
- ``DISABLED``: no autoreset; reset ended envs with :meth:`AutoReset.reset_where`.

Every info entry ``info[k]`` comes with its mask ``info["_k"]`` (which envs have it); the episode
statistics of ``gymnasium.wrappers.vector.RecordEpisodeStatistics`` are reported at the step
that ends an episode as ``info["episode"] = {"r": return, "l": length}`` with mask
``info["_episode"]``. Unlike ``SyncVectorEnv``, ``final_obs`` is a dense ``(num_envs, obs)``
array (valid where ``_final_obs``), so nothing leaves the device.

A reset draws the episode's parameters with ``env.sample_params(key, base)`` around the nominal
``base`` parameters held (batched) in the state, or uses ``base`` exactly where ``randomize`` is
False; :func:`params_from_options` maps Gymnasium ``reset(options=...)`` onto them. Both
branches (stepped and reset) are computed for every env and selected leafwise, so a step never
leaves the batch half reset and has one compiled shape (no host round trip, no retrace).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from envs.core import EnvState, FunctionalEnv

__all__ = ["AutoReset", "AutoresetMode", "Transition", "VecState", "params_from_options", "tree_where"]

RESERVED_OPTIONS = ("randomize", "reset_mask")


@jax.tree_util.register_dataclass
@dataclass
class VecState:
    """A batch of envs plus the autoreset bookkeeping (every leaf has a leading num_envs axis)."""

    env: EnvState
    autoreset: jax.Array  # (N,) bool: NEXT_STEP resets these envs on the next step
    episode_return: jax.Array  # (N,) float32, return of the running episode
    episode_length: jax.Array  # (N,) int32
    reset_key: jax.Array  # (N, 2) PRNG keys for the resets' draws
    base_params: Any  # nominal task parameters, batched
    randomize: jax.Array  # (N,) bool: draw params around base_params at reset (else use them as is)


class Transition(NamedTuple):
    """What a vector env step returns (leaves batched): Gymnasium's (obs, reward, term, trunc, info)."""

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict


def tree_where(pred, a, b):
    """Leafwise ``where(pred, a, b)`` with ``pred`` of shape (N,) broadcast over trailing axes."""
    def sel(x, y):
        return jnp.where(pred.reshape(pred.shape + (1,) * (x.ndim - pred.ndim)), x, y)
    return jax.tree_util.tree_map(sel, a, b)


def with_masks(info: dict, mask) -> dict:
    """Gymnasium's vector info layout: ``info[k]`` plus ``info["_k"] = mask`` (recursively)."""
    out = {}
    for k, v in info.items():
        out[k] = with_masks(v, mask) if isinstance(v, dict) else v
        out[f"_{k}"] = mask
    return out


def params_from_options(env: FunctionalEnv, options: dict | None, num_envs: int | None = None):
    """Nominal parameters and the randomise flag from Gymnasium ``reset(options=...)``.

    Any key of ``env.default_params()`` (a dict or a dataclass) sets that nominal parameter (for a
    vector env a leading ``num_envs`` axis sets it per env); ``options["randomize"] = False`` uses
    the parameters exactly instead of drawing around them with ``env.sample_params``.
    Returns ``(params, randomize)``, batched to ``num_envs`` when given.
    """
    options = dict(options or {})
    randomize = bool(options.pop("randomize", True))
    options.pop("reset_mask", None)
    base = env.default_params()
    fields = base if isinstance(base, dict) else {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown} for {type(env).__name__}; "
                         f"known: {sorted(fields) + list(RESERVED_OPTIONS)}")
    batch = () if num_envs is None else (num_envs,)
    new = {}
    for name, nominal in fields.items():
        nominal = jnp.asarray(nominal)
        value = options.get(name, nominal)
        arr = np.asarray(value, dtype=nominal.dtype)
        if not np.all(np.isfinite(arr)) and np.issubdtype(arr.dtype, np.inexact):
            raise ValueError(f"reset option {name!r} must be finite, got {arr.tolist()}")
        try:
            new[name] = jnp.broadcast_to(jnp.asarray(arr), batch + nominal.shape)
        except ValueError:
            raise ValueError(f"reset option {name!r} has shape {arr.shape}; expected {nominal.shape}"
                             + (f" or {batch + nominal.shape}" if batch else "")) from None
    params = new if isinstance(base, dict) else dataclasses.replace(base, **new)
    return params, jnp.full(batch, randomize)


class AutoReset:
    """Batched autoreset over a FunctionalEnv (see the module docstring). A static, hashable object."""

    def __init__(self, env: FunctionalEnv, mode: AutoresetMode = AutoresetMode.NEXT_STEP):
        if not isinstance(mode, AutoresetMode):
            raise ValueError(f"mode must be a gymnasium.vector.AutoresetMode, got {mode!r}")
        self.env, self.mode = env, mode

    def __hash__(self):
        return hash((id(self.env), self.mode))

    def __eq__(self, other):
        return isinstance(other, AutoReset) and other.env is self.env and other.mode == self.mode

    # -- resets ------------------------------------------------------------------------------------
    def _reset_one(self, reset_key, base, randomize):
        reset_key, k_params, k_env = jax.random.split(reset_key, 3)
        params = self.env.sample_params(k_params, base)
        params = jax.tree_util.tree_map(lambda d, b: jnp.where(randomize, d, b), params, base)
        return self.env.reset(k_env, params), reset_key

    def init(self, key, num_envs: int, base_params=None, randomize=True):
        """Fresh batch: ``(VecState, Transition)`` with the reset observations and info.

        ``base_params`` (batched, as from :func:`params_from_options`) defaults to the env's
        nominal parameters; ``randomize`` (bool or (N,) bool) draws around them.
        """
        if base_params is None:
            base_params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,) + jnp.shape(x)),
                                                 self.env.default_params())
        randomize = jnp.broadcast_to(jnp.asarray(randomize, bool), (num_envs,))
        keys = jax.random.split(key, num_envs)
        states, keys = jax.vmap(self._reset_one)(keys, base_params, randomize)
        false = jnp.zeros(num_envs, bool)
        vs = VecState(env=states, autoreset=false, episode_return=jnp.zeros(num_envs, jnp.float32),
                      episode_length=jnp.zeros(num_envs, jnp.int32), reset_key=keys,
                      base_params=base_params, randomize=randomize)
        return vs, Transition(states.obs, states.reward, false, false, with_masks(states.info, ~false))

    def reset_where(self, vs: VecState, mask):
        """Reset the envs where ``mask`` (N,) (Gymnasium's ``options["reset_mask"]``), keep the rest."""
        fresh, keys = jax.vmap(self._reset_one)(vs.reset_key, vs.base_params, vs.randomize)
        mask = jnp.asarray(mask, bool)
        env = tree_where(mask, fresh, vs.env)
        vs = dataclasses.replace(vs, env=env, autoreset=vs.autoreset & ~mask,
                                 episode_return=jnp.where(mask, 0.0, vs.episode_return),
                                 episode_length=jnp.where(mask, 0, vs.episode_length),
                                 reset_key=tree_where(mask, keys, vs.reset_key))
        return vs, Transition(env.obs, env.reward, env.terminated, env.truncated, with_masks(env.info, mask))

    # -- the step ----------------------------------------------------------------------------------
    def step(self, vs: VecState, actions) -> tuple[VecState, Transition]:
        """One batched step with autoreset in ``self.mode``; pure, jittable, no host round trip."""
        n = vs.autoreset.shape[0]
        stepped = jax.vmap(self.env.step)(vs.env, actions)
        if self.mode == AutoresetMode.DISABLED:
            return self._finish(vs, stepped, stepped, jnp.zeros(n, bool), vs.reset_key)
        fresh, keys = jax.vmap(self._reset_one)(vs.reset_key, vs.base_params, vs.randomize)
        if self.mode == AutoresetMode.NEXT_STEP:
            return self._finish(vs, stepped, tree_where(vs.autoreset, fresh, stepped), vs.autoreset, keys)
        return self._finish(vs, stepped, fresh, None, keys)

    def _finish(self, vs, stepped, new, was_reset, keys):
        """Episode statistics, info masks and the new VecState. ``was_reset`` None means SAME_STEP."""
        n = vs.autoreset.shape[0]
        all_true = jnp.ones(n, bool)
        if was_reset is None:  # SAME_STEP: ``new`` is the fresh batch, taken where the episode ended
            done = stepped.terminated | stepped.truncated
            carried = tree_where(done, new, stepped)
            info = with_masks(carried.info, all_true)
            info.update(final_obs=stepped.obs, _final_obs=done, final_info=with_masks(stepped.info, done),
                        _final_info=done)
            out = Transition(carried.obs, stepped.reward, stepped.terminated, stepped.truncated, info)
            ep_ret, ep_len = vs.episode_return + stepped.reward, vs.episode_length + 1
            next_ret, next_len = jnp.where(done, 0.0, ep_ret), jnp.where(done, 0, ep_len)
            autoreset = jnp.zeros_like(done)
        else:  # NEXT_STEP (``new`` already selected) or DISABLED (``was_reset`` all False)
            carried = new
            done = carried.terminated | carried.truncated
            out = Transition(carried.obs, carried.reward, carried.terminated, carried.truncated,
                             with_masks(carried.info, all_true))
            ep_ret = jnp.where(was_reset, 0.0, vs.episode_return + carried.reward)
            ep_len = jnp.where(was_reset, 0, vs.episode_length + 1)
            next_ret, next_len, autoreset = ep_ret, ep_len, done
        out.info.update(episode={"r": jnp.where(done, ep_ret, 0.0), "l": jnp.where(done, ep_len, 0),
                                 "_r": done, "_l": done}, _episode=done)
        vs = dataclasses.replace(vs, env=carried, autoreset=autoreset, episode_return=next_ret,
                                 episode_length=next_len, reset_key=keys)
        return vs, out



class Compiled(NamedTuple):
    """The jitted functions of one (env, mode), shared by every Gymnasium/SB3 face built on them."""

    env: FunctionalEnv
    init: Any  # (key, num_envs static, base_params, randomize) -> (VecState, Transition)
    step: Any  # (VecState, actions) -> (VecState, Transition), autoreset in the given mode
    reset_where: Any  # (VecState, mask) -> (VecState, Transition)
    reset_one: Any  # (key, base_params, randomize) -> (EnvState, key): one unbatched reset
    step_one: Any  # (EnvState, action) -> EnvState: one unbatched step, no autoreset


_COMPILED: dict = {}


def compiled(env: FunctionalEnv, mode: AutoresetMode = AutoresetMode.NEXT_STEP) -> Compiled:
    """Jitted functions for ``env`` (cached per env object and mode, so a new face doesn't retrace;
    the mode-independent ones are shared across modes). Nothing is donated: the returned
    observations share values with the carried state, and a caller may keep them."""
    shared = _COMPILED.get(id(env))
    if shared is None or shared.env is not env:
        base = AutoReset(env)
        shared = _COMPILED[id(env)] = Compiled(env, jax.jit(base.init, static_argnums=1), None,
                                               jax.jit(base.reset_where), jax.jit(base._reset_one),
                                               jax.jit(env.step))
    key = (id(env), mode)
    if key not in _COMPILED or _COMPILED[key].env is not env:
        _COMPILED[key] = shared._replace(step=jax.jit(AutoReset(env, mode).step))
    return _COMPILED[key]
