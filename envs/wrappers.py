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
False; :func:`params_from_options` maps Gymnasium ``reset(options=...)`` onto them.

Resets are computed only where needed, on device (:meth:`AutoReset.reset_masked`), with
control flow at batch level (outside the per-env vmap, so not a select of both branches): the
whole batch is reset under ``lax.cond(any(mask))`` when ``reset_chunk >= num_envs`` (the default
below 64 envs), else a ``lax.while_loop`` resets the envs to reset in gathered chunks of
``reset_chunk`` envs scattered back, ``ceil(m / reset_chunk)`` chunks for ``m`` envs (none when
``m = 0``). A step without an ended episode so costs one batched step, one with a few ends a step
plus one chunk's reset; every env's state is wholly its stepped or wholly its fresh state (never
half reset), with one compiled reset and shape (no host round trip, no retrace). The per-env
reset keys advance every step exactly as if every env drew a reset, so the episodes do not depend
on ``reset_chunk``. Under an outer ``jax.vmap`` of ``step`` the branches become selects (no
saving, same results); the chunked loop is not reverse-differentiable (``jax.grad`` through the
autoreset needs ``reset_chunk >= num_envs``; the tasks' own ``step`` differentiates).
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
    the parameters exactly instead of drawing around them with ``env.sample_params`` (it must be a
    bool). Values are checked by ``env.check_params`` (ranges, and with ``randomize`` the draws too).
    Returns ``(params, randomize)``, batched to ``num_envs`` when given.
    """
    options = dict(options or {})
    randomize = options.pop("randomize", True)
    if not isinstance(randomize, (bool, np.bool_)):
        raise ValueError(f"reset option 'randomize' must be True or False, got {randomize!r}")
    randomize = bool(randomize)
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
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf" or (raw.dtype.kind == "b") != (nominal.dtype.kind == "b"):
            raise ValueError(f"reset option {name!r} must be {'a boolean' if nominal.dtype.kind == 'b' else 'numeric'}"
                             f", got {value!r}")
        if not np.all(np.isfinite(raw)):
            raise ValueError(f"reset option {name!r} must be finite, got {raw.tolist()}")
        if np.issubdtype(nominal.dtype, np.integer) and not np.all(raw == np.round(raw)):
            raise ValueError(f"reset option {name!r} must be a whole number, got {raw.tolist()}")
        arr = raw.astype(nominal.dtype)
        try:
            new[name] = jnp.broadcast_to(jnp.asarray(arr), batch + nominal.shape)
        except ValueError:
            raise ValueError(f"reset option {name!r} has shape {arr.shape}; expected {nominal.shape}"
                             + (f" or {batch + nominal.shape}" if batch else "")) from None
    params = new if isinstance(base, dict) else dataclasses.replace(base, **new)
    env.check_params(jax.device_get(params), randomize)
    return params, jnp.full(batch, randomize)


def default_reset_chunk(num_envs: int) -> int:
    """Envs per gathered reset of :meth:`AutoReset.reset_masked`: ``num_envs // 8`` from 64 envs on
    (steady-state RL has about ``num_envs / episode_length`` ends per step), else all of them."""
    return num_envs // 8 if num_envs >= 64 else num_envs


def split_reset_key(reset_key):
    """One env's reset draw: ``(next reset_key, (k_params, k_env))``."""
    reset_key, k_params, k_env = jax.random.split(reset_key, 3)
    return reset_key, (k_params, k_env)


def tree_take(tree, idx):
    """Rows ``idx`` of every leaf (indices past the end read the last row; see :func:`tree_put`)."""
    return jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=0, mode="clip"), tree)


def tree_put(tree, idx, rows):
    """``tree`` with rows ``idx`` of every leaf replaced by ``rows`` (indices past the end dropped)."""
    return jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y, mode="drop"), tree, rows)


def check_same_types(fresh, stepped, name: str):
    """ValueError naming the first leaf where batches of reset and of stepped states differ in
    structure, per-env shape or dtype (the batch sizes may differ: a chunk of resets, all envs)."""
    if jax.tree_util.tree_structure(fresh) != jax.tree_util.tree_structure(stepped):
        raise ValueError(f"{name}.reset and {name}.step return states of different structure: "
                         f"{jax.tree_util.tree_structure(fresh)} vs {jax.tree_util.tree_structure(stepped)}")
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(fresh)[0], jax.tree_util.tree_leaves(stepped),
                            strict=True):
        if (x.shape[1:], x.dtype) != (jnp.shape(y)[1:], jnp.result_type(y)):
            raise ValueError(f"{name}.reset and {name}.step disagree on state{jax.tree_util.keystr(path)}: "
                             f"reset gives {x.dtype}{list(x.shape[1:])}, step {jnp.result_type(y)}"
                             f"{list(jnp.shape(y)[1:])} per env")


class AutoReset:
    """Batched autoreset over a FunctionalEnv (see the module docstring). A static, hashable object.

    ``reset_chunk`` (None: :func:`default_reset_chunk` of the batch size) is the number of envs
    one gathered reset handles (see :meth:`reset_masked`)."""

    def __init__(self, env: FunctionalEnv, mode: AutoresetMode = AutoresetMode.NEXT_STEP,
                 reset_chunk: int | None = None):
        if not isinstance(mode, AutoresetMode):
            raise ValueError(f"mode must be a gymnasium.vector.AutoresetMode, got {mode!r}")
        if reset_chunk is not None and int(reset_chunk) < 1:
            raise ValueError(f"reset_chunk must be None or >= 1, got {reset_chunk}")
        self.env, self.mode = env, mode
        self.reset_chunk = None if reset_chunk is None else int(reset_chunk)

    def __hash__(self):
        return hash((id(self.env), self.mode, self.reset_chunk))

    def __eq__(self, other):
        return (isinstance(other, AutoReset) and other.env is self.env and other.mode == self.mode
                and other.reset_chunk == self.reset_chunk)

    # -- resets ------------------------------------------------------------------------------------
    def _reset_drawn(self, draw, base, randomize) -> EnvState:
        k_params, k_env = draw
        params = self.env.sample_params(k_params, base)
        params = jax.tree_util.tree_map(lambda d, b: jnp.where(randomize, d, b), params, base)
        return self.env.reset(k_env, params)

    def _reset_one(self, reset_key, base, randomize):
        reset_key, draw = split_reset_key(reset_key)
        return self._reset_drawn(draw, base, randomize), reset_key

    def reset_masked(self, env: EnvState, mask, draws, base_params, randomize) -> EnvState:
        """``env`` (batched) with the envs where ``mask`` (N,) replaced by fresh resets from
        ``draws`` (per env, from :func:`split_reset_key`); the reset is computed only for as many
        envs as needed (see the module docstring)."""
        n = mask.shape[0]
        chunk = min(n, self.reset_chunk or default_reset_chunk(n))
        inputs = (draws, base_params, randomize)

        def fresh_states(rows, env):  # the reset traced once, checked against the stepped states there
            fresh = jax.vmap(self._reset_drawn)(*rows)
            check_same_types(fresh, env, type(self.env).__name__)
            return fresh

        if chunk >= n:  # the whole batch, only when some env needs it
            return jax.lax.cond(jnp.any(mask), lambda e: tree_where(mask, fresh_states(inputs, e), e),
                                lambda e: e, env)

        def reset_chunk(carry):  # the first `chunk` envs still to reset (then index n: dropped)
            env, todo = carry
            idx = jnp.nonzero(todo, size=chunk, fill_value=n)[0]
            env = tree_put(env, idx, fresh_states(tree_take(inputs, idx), env))
            return env, todo.at[idx].set(False, mode="drop")

        return jax.lax.while_loop(lambda carry: jnp.any(carry[1]), reset_chunk, (env, mask))[0]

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

    def _reset_masked_vs(self, vs: VecState, env: EnvState, mask):
        """``reset_masked`` with the draws of ``vs.reset_key``; returns (env, advanced keys)."""
        keys, draws = jax.vmap(split_reset_key)(vs.reset_key)
        return self.reset_masked(env, mask, draws, vs.base_params, vs.randomize), keys

    def reset_where(self, vs: VecState, mask):
        """Reset the envs where ``mask`` (N,) (Gymnasium's ``options["reset_mask"]``), keep the rest."""
        mask = jnp.asarray(mask, bool)
        env, keys = self._reset_masked_vs(vs, vs.env, mask)
        vs = dataclasses.replace(vs, env=env, autoreset=vs.autoreset & ~mask,
                                 episode_return=jnp.where(mask, 0.0, vs.episode_return),
                                 episode_length=jnp.where(mask, 0, vs.episode_length),
                                 reset_key=tree_where(mask, keys, vs.reset_key))
        return vs, Transition(env.obs, env.reward, env.terminated, env.truncated, with_masks(env.info, mask))

    # -- the step ----------------------------------------------------------------------------------
    def step(self, vs: VecState, actions) -> tuple[VecState, Transition]:
        """One batched step with autoreset in ``self.mode``; pure, jittable, no host round trip."""
        n = vs.autoreset.shape[0]
        all_true = jnp.ones(n, bool)
        stepped = jax.vmap(self.env.step)(vs.env, actions)
        if self.mode == AutoresetMode.SAME_STEP:  # reset where this step ended an episode
            done = stepped.terminated | stepped.truncated
            carried, keys = self._reset_masked_vs(vs, stepped, done)
            info = with_masks(carried.info, all_true)
            info.update(final_obs=stepped.obs, _final_obs=done, final_info=with_masks(stepped.info, done),
                        _final_info=done)
            out = Transition(carried.obs, stepped.reward, stepped.terminated, stepped.truncated, info)
            ep_ret, ep_len = vs.episode_return + stepped.reward, vs.episode_length + 1
            next_ret, next_len = jnp.where(done, 0.0, ep_ret), jnp.where(done, 0, ep_len)
            autoreset = jnp.zeros_like(done)
        else:  # NEXT_STEP: reset where the previous step ended an episode; DISABLED: never
            if self.mode == AutoresetMode.NEXT_STEP:
                was_reset = vs.autoreset
                carried, keys = self._reset_masked_vs(vs, stepped, was_reset)
            else:
                was_reset, carried, keys = jnp.zeros(n, bool), stepped, vs.reset_key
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


def compiled(env: FunctionalEnv, mode: AutoresetMode = AutoresetMode.NEXT_STEP,
             reset_chunk: int | None = None) -> Compiled:
    """Jitted functions for ``env`` (cached per env object, mode and ``reset_chunk``, so a new face
    doesn't retrace; the mode-independent ones are shared across modes). Nothing is donated: the
    returned observations share values with the carried state, and a caller may keep them."""
    shared = _COMPILED.get(id(env))
    if shared is None or shared.env is not env:
        base = AutoReset(env)
        shared = _COMPILED[id(env)] = Compiled(env, jax.jit(base.init, static_argnums=1), None, None,
                                               jax.jit(base._reset_one), jax.jit(env.step))
    chunk_key = (id(env), reset_chunk)  # reset_where does not depend on the mode
    if chunk_key not in _COMPILED or _COMPILED[chunk_key].env is not env:
        _COMPILED[chunk_key] = shared._replace(reset_where=jax.jit(AutoReset(env, reset_chunk=reset_chunk).reset_where))
    key = (id(env), mode, reset_chunk)
    if key not in _COMPILED or _COMPILED[key].env is not env:
        _COMPILED[key] = _COMPILED[chunk_key]._replace(step=jax.jit(AutoReset(env, mode, reset_chunk).step))
    return _COMPILED[key]
