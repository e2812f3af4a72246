"""Fused rollouts: K RKMK4 steps of a whole batch in one GPU kernel (Pallas, Triton backend).

``jaxvm.rollout`` under ``jit(vmap(...))`` lets XLA fuse the unrolled articulated-body algorithm
(:func:`jaxvm.dynamics.aba_scalars`) into loop kernels, but a step still becomes several kernels
whose intermediates go through GPU memory. Here one kernel instance takes a block of environments,
keeps their state in registers for all K steps (``lax.fori_loop`` inside the kernel) and writes
the final state once: the same RKMK4 stages as :func:`jaxvm.step` with ``integrator="rkmk4"``
(:func:`jaxvm.integrate.rkmk4` on unrolled scalars, see :mod:`jaxvm.integrate`), with the model's numbers
baked into the kernel as constants (:func:`jaxvm.linalg.baked_constants`, so its structural zeros
cost nothing).

:func:`rollout` is the public entry point: the fused kernel on a GPU, ``interpret=True`` for the
Pallas interpreter (tests on CPU), and the plain ``jaxvm.rollout`` elsewhere. It is
differentiable: the backward pass is ``jax.vjp`` of the unfused rollout (same function).
The model must be concrete (not traced): it is compiled into the kernel; its generalised forces
are held constant over the K steps, as an environment holds an action over its substeps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import dynamics, integrate, kinematics, lie
from jaxvm import linalg as la
from jaxvm.model import Model, State
from jaxvm.system import System


# -- the RKMK4 step on unrolled scalars -------------------------------------------------------------
def rkmk4_step_scalars(model: Model, R, p, q, v, tau, dt, orthonormalize: bool = True):
    """One step of :func:`jaxvm.integrate.rkmk4` (the same stages as ``jaxvm.step`` with
    ``integrator="rkmk4"``) on tuples of scalars, with :func:`jaxvm.dynamics.aba_scalars`; with
    ``orthonormalize`` R is projected back onto SO(3) after the step as ``jaxvm.step`` does
    (:func:`jaxvm.lie.reorthonormalize_scalars`)."""
    m = model.m

    def field(Rs, ps, qs, vs, t):
        V = kinematics.base_twist_scalars(model, vs)
        return V, tuple(vs[m:]), tuple(dynamics.aba_scalars(model, Rs, qs, vs, tau)), None

    y0 = ((0.0,) * 6, tuple(q), tuple(v), None)
    R1, p1, q1, v1, _ = integrate.rkmk4(field, R, p, y0, dt, integrate.SCALAR_OPS)
    if orthonormalize:
        R1 = lie.reorthonormalize_scalars(R1)
    return R1, p1, q1, v1


# -- the kernel ----------------------------------------------------------------------------------------
def constant_model(model: Model) -> Model:
    """The model with numpy leaves, so that its numbers are baked into a kernel as constants."""
    leaves = jax.tree_util.tree_leaves(model)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        raise ValueError("jaxvm.fused needs a concrete model (it is compiled into the kernel); "
                         "close over the model instead of passing it as a traced argument")
    return jax.tree_util.tree_map(np.asarray, model)


def _fields(model: Model):
    return 9 + 3 + model.n + model.nv  # R, p, q, v


def _split(model, xs):
    R = (tuple(xs[0:3]), tuple(xs[3:6]), tuple(xs[6:9]))
    return R, tuple(xs[9:12]), tuple(xs[12:12 + model.n]), tuple(xs[12 + model.n:])


def _join(R, p, q, v):
    return tuple(R[0]) + tuple(R[1]) + tuple(R[2]) + tuple(p) + tuple(q) + tuple(v)


def _kernel(model, dt, steps, nf, orthonormalize, unroll, *refs):
    ins, taus, outs = refs[:nf], refs[nf:nf + model.nv], refs[nf + model.nv:]
    with la.baked_constants():
        tau = tuple(r[...] for r in taus)
        x0 = tuple(r[...] for r in ins)

        def body(_, xs):
            R, p, q, v = _split(model, xs)
            out = _join(*rkmk4_step_scalars(model, R, p, q, v, tau, dt, orthonormalize))
            # structural constants (a base group's fixed directions) keep the carry's dtype and shape
            return tuple(o if not la.is_const(o) else jnp.full_like(x, o) for o, x in zip(out, xs, strict=True))

        xs = jax.lax.fori_loop(0, steps, body, x0, unroll=unroll)
    for r, x in zip(outs, xs, strict=True):
        r[...] = x.astype(r.dtype)


def _compiler_params(num_warps):
    from jax.experimental.pallas import triton as pl_triton

    return pl_triton.CompilerParams(num_warps=num_warps, num_stages=1)


@functools.lru_cache(maxsize=64)
def _pallas_rollout(model_key, batch, dtype, dt, steps, block, interpret, num_warps, orthonormalize, unroll):
    from jax.experimental import pallas as pl

    model = _MODELS[model_key]
    nf = _fields(model)
    spec = pl.BlockSpec((block,), lambda i: (i,))
    kwargs = dict(interpret=True) if interpret else dict(compiler_params=_compiler_params(num_warps))
    return pl.pallas_call(
        functools.partial(_kernel, model, dt, steps, nf, orthonormalize, unroll),
        out_shape=tuple(jax.ShapeDtypeStruct((batch,), dtype) for _ in range(nf)),
        grid=(batch // block,),
        in_specs=[spec] * (nf + model.nv),
        out_specs=tuple(spec for _ in range(nf)),
        **kwargs,
    )


_MODELS: dict = {}


def _model_key(model: Model):
    """A hashable key of a concrete model (its structure and every number)."""
    leaves, treedef = jax.tree_util.tree_flatten(model)
    key = (str(treedef), tuple((x.shape, str(x.dtype), x.tobytes()) for x in leaves))
    _MODELS.setdefault(key, model)
    return key


def _fused(model: Model, state: State, tau, dt, steps, block, interpret, num_warps, orthonormalize, unroll):
    B = state.q.shape[0]
    dtype = state.v.dtype
    padded = -(-B // block) * block

    def cols(x):
        x = x.reshape(B, -1)
        x = jnp.pad(x, ((0, padded - B), (0, 0)), mode="edge")
        return [x[:, i] for i in range(x.shape[1])]

    ins = cols(state.R) + cols(state.p) + cols(state.q) + cols(state.v)
    taus = cols(jnp.broadcast_to(tau, (B, model.nv)).astype(dtype))
    call = _pallas_rollout(_model_key(model), padded, jnp.dtype(dtype), float(dt), int(steps), block,
                           interpret, num_warps, orthonormalize, unroll)
    out = jnp.stack(call(*ins, *taus), -1)[:B]
    n = model.n
    return State(R=out[:, :9].reshape(B, 3, 3), p=out[:, 9:12], q=out[:, 12:12 + n], v=out[:, 12 + n:])


def _use_pallas():
    return jax.default_backend() == "gpu"


def rollout(model: Model, state: State, tau, dt, steps: int, *, block: int = 128, interpret: bool = False,
            num_warps: int = 4, backend: str = "auto", orthonormalize: bool = True, unroll: int = 1) -> State:
    """Final states after ``steps`` RKMK4 steps of a batch with generalised forces held constant.

    ``state``: a batched :class:`jaxvm.State` (leading axis B); ``tau``: (nv,) or (B, nv).
    ``backend``: ``"pallas"`` (one fused kernel; ``interpret=True`` runs it in the Pallas
    interpreter, any device), ``"xla"`` (``jit(vmap(jaxvm.rollout))``) or ``"auto"`` (pallas on a
    GPU, xla elsewhere). Matches ``jaxvm.rollout(jaxvm.System.make(model, orthonormalize=...), ...)``
    to rounding: with ``orthonormalize`` (the default, as ``jaxvm.System``) both project R back onto
    SO(3) after every step. ``block`` (environments per kernel instance), ``num_warps`` and
    ``unroll`` (steps per iteration of the kernel's step loop) tune the Triton kernel.
    """
    cmodel = constant_model(model)
    pallas = backend == "pallas" or (backend == "auto" and (interpret or _use_pallas()))
    if backend not in ("auto", "pallas", "xla"):
        raise ValueError(f"backend must be 'auto', 'pallas' or 'xla', got {backend!r}")
    tau = jnp.asarray(tau, state.v.dtype)
    if not isinstance(orthonormalize, bool):
        raise TypeError(f"orthonormalize must be a bool, got {orthonormalize!r}")
    if not isinstance(unroll, int) or unroll < 1:
        raise ValueError(f"unroll must be a positive int, got {unroll!r}")
    if not pallas:
        return _xla_rollout(cmodel, state, tau, dt, steps, orthonormalize)
    return _differentiable(cmodel, dt, steps, block, interpret, num_warps, orthonormalize, unroll)(state, tau)


def _xla_rollout(model, state, tau, dt, steps, orthonormalize=True):
    taus = jnp.broadcast_to(tau, (state.q.shape[0], model.nv))

    system = System.make(model, integrator="rkmk4", orthonormalize=orthonormalize)

    def one(s, u):
        return integrate.rollout(system, s, jnp.broadcast_to(u, (steps, model.nv)), dt)[0]

    return jax.vmap(one)(state, taus)


def _differentiable(model, dt, steps, block, interpret, num_warps, orthonormalize, unroll):
    @jax.custom_vjp
    def run(state, tau):
        return _fused(model, state, tau, dt, steps, block, interpret, num_warps, orthonormalize, unroll)

    def fwd(state, tau):
        return run(state, tau), (state, tau)

    def bwd(res, g):
        state, tau = res
        _, vjp = jax.vjp(lambda s, u: _xla_rollout(model, s, u, dt, steps, orthonormalize), state, tau)
        return vjp(g)

    run.defvjp(fwd, bwd)
    return run
