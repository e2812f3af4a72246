"""Time integration on the group: :func:`step` and :func:`rollout`, the one way to step a
:class:`jaxvm.System` (DESIGN.md data flow; paper section 5.3's structure-preserving integration,
Munthe-Kaas 1998).

The state evolves as ``g_0b' = g_0b (H V~)^``, ``q' = qdot``, ``v' = forward_dynamics``. Integrators:

* ``"euler"``: semi-implicit Lie-Euler: v+ = v + h vdot, g+ = g exp(h H V~+), q+ = q + h qdot+.
* ``"rkmk4"`` (alias ``"rk4"``): Runge-Kutta-Munthe-Kaas 4 in exponential coordinates
  g = g_n exp(xi), xi' = dexp^-1_{-xi}(V) (right trivialisation; truncated after the ad^2 term,
  enough for order 4), classical RK4 on (xi, q, v).
* ``"cf4"``: the commutator-free 4th-order method of Celledoni, Marthinsen and Owren (2003),
  written in right-acting form: its stage and update exponentials multiply g from the right, in
  the reverse order of the left-acting original (g' = g V^ is h' = -V^ h for h = g^-1).

Observed global orders (tests/test_integrate.py): 1 for euler, 4 for rkmk4, cf4 and rk4_quaternion
(and 4 for rk4_euler_zyx on motions that stay away from pitch +-90 degrees).

Baselines on the same dynamics, for comparison (the body-frame velocity equations are identical;
only the attitude kinematics differ):

* ``"rk4_euler_zyx"``: classical RK4 on (eta, q, nu) with eta' = J(eta) nu (eqs. 2.39-2.42),
  singular at pitch +-90 degrees. The state keeps R, so the angles are re-extracted from R at the
  start of every step: only the steps that pass near the singularity lose accuracy (an O(1e-2)
  attitude error per crossing at h = 0.01 in the tests, against 1e-10 for RKMK4).
* ``"rk4_quaternion"``: classical RK4 on (p, quaternion, q, nu) with renormalisation.

Ball joints (:mod:`jaxvm.model`): their rotations ``State.ball_R`` live on SO(3) and advance
like the base rotation, ``Q' = Q w^`` with w the joint's child-frame angular velocity in v. The
configuration a scheme moves is the product group ``SE(3) x R^nq x SO(3)^nb``: ``"euler"`` and
``"cf4"`` multiply each Q by the same exponentials as g (``Q exp(h w)``), ``"rkmk4"`` and the RK4
baselines integrate exponential coordinates ``Q = Q_n exp(theta)`` with ``theta' =
dexp^-1_{-theta}(w)`` (:func:`jaxvm.lie.so3_dexp_inv`, the SO(3) part of the base's RKMK4; the
baselines change only the base's attitude kinematics). With ``orthonormalize`` the ball
rotations are projected back onto SO(3) after each step, as R is. Inside the schemes the joint
configuration is ``q`` for a model without ball joints (unchanged) and the pair ``(q, ball_R)``
with rates ``(qdot, w)`` for one with them.

``g_0b`` always stays on SE(3): every Lie-group update is a product with an exponential, and
the system's ``orthonormalize`` option (default on) projects R back onto SO(3) after each step
(:func:`jaxvm.lie.reorthonormalize`), against the rounding drift of long float32 rollouts.

Every integrator evaluates the system's vector field through :meth:`jaxvm.System.constrain`
and :meth:`jaxvm.System.acceleration`, so rigid, marine, forced-base and reduced systems (and
their combinations) share the same schemes. Time is carried in ``State.t`` when it is set (a
forced base needs it): each stage sees its own time, and a step advances ``t`` by ``dt``.
RKMK4 and the classical RK4 baselines share one RK4 tableau (:func:`rk4`), on arrays (the dense
and unrolled implementations, :data:`ARRAY_OPS`) and on batch-last arrays (the batched path,
:data:`BATCH_LAST_OPS`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxvm import checks, dynamics, kinematics, lie
from jaxvm.model import Model, State, check_ball_rotations, check_ball_shape, check_rotation
from jaxvm.system import INTEGRATORS, STAGES, System

__all__ = ["ARRAY_OPS", "BATCH_LAST_OPS", "INTEGRATORS", "STAGES", "euler_rate_matrix", "joint_rates",
           "resolve_stages", "rk4", "rkmk4", "rollout", "step", "uses_batched"]


# -- one RK4 tableau, one RKMK4 ------------------------------------------------------------------
def rk4(f, y0, dt, k1=None, loop=False):
    """Classical RK4 ``y+ = y + h/6 (k1 + 2 k2 + 2 k3 + k4)`` on a pytree y of arrays with ``f(y) -> y'``.

    ``k1``, when given, is ``f(y0)`` already evaluated. ``None`` leaves (e.g. an unset time) stay
    ``None``.

    ``loop=True`` (``k1`` not given) evaluates the four stages in one ``lax.scan``
    over the tableau's rows ``(c_i h, b_i / b_1)`` = (0, 1), (h/2, 2), (h/2, 2), (h, 1), from
    k_0 = 0 and a zero sum: ``f`` is traced once instead of four times (a quarter of the program
    to compile), with the same operations in the same order (``y0 + 0 * 0`` is y0, ``0 + 1 * k1``
    is k1), so the result is the same to the last bit."""
    def axpy(h, k, y):
        return jax.tree_util.tree_map(lambda a, b: a + h * b, y, k)

    if loop:
        if k1 is not None:
            raise ValueError("rk4: k1 is evaluated inside the loop; loop=True takes k1=None")

        def stage(carry, row):
            k, acc = carry
            c, w = row
            k = f(axpy(c, k, y0))
            return (k, jax.tree_util.tree_map(lambda a, b: a + w * b, acc, k)), None

        zero = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, y0))
        dtype = jax.tree_util.tree_leaves(zero)[0].dtype
        rows = (jnp.stack([0.0, 0.5 * dt, 0.5 * dt, dt]).astype(dtype), jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype))
        (_, acc), _ = jax.lax.scan(stage, (zero, zero), rows)
        return jax.tree_util.tree_map(lambda y, a: y + (dt / 6) * a, y0, acc)
    k1 = f(y0) if k1 is None else k1
    k2 = f(axpy(0.5 * dt, k1, y0))
    k3 = f(axpy(0.5 * dt, k2, y0))
    k4 = f(axpy(dt, k3, y0))
    return jax.tree_util.tree_map(
        lambda y, a, b, c, d: y + (dt / 6) * (((a + 2 * b) + 2 * c) + d), y0, k1, k2, k3, k4)


class GroupOps(NamedTuple):
    """The group operations RKMK4 needs, on arrays (:data:`ARRAY_OPS`) or on batch-last arrays
    (:data:`BATCH_LAST_OPS`)."""

    right_exp: object       # (R, p, xi) -> g exp(xi^)
    dexp_inv_right: object  # (xi, V) -> dexp^-1_{-xi}(V)


def _dexp_inv_right(xi, V):
    return lie.dexp_inv(-xi, V)


ARRAY_OPS = GroupOps(lie.right_exp, _dexp_inv_right)


def _lanes(x, rows):
    """A batch-last array (rows..., B) as unrolled scalars: a tuple (of tuples) of (B,) arrays."""
    if x.ndim == 2:
        return tuple(x[i] for i in range(rows))
    return tuple(tuple(x[i, j] for j in range(x.shape[1])) for i in range(rows))


def _stack(xs):
    """Unrolled scalars (a tuple, or a tuple of rows, of (B,) arrays) -> a batch-last array."""
    if isinstance(xs[0], (tuple, list)):
        return jnp.stack([_stack(r) for r in xs], 0)
    return jnp.stack(xs, 0)


def _right_exp_batch_last(R, p, xi):
    R1, p1 = lie.right_exp_scalars(_lanes(R, 3), _lanes(p, 3), _lanes(xi, 6))
    return _stack(R1), _stack(p1)


def _dexp_inv_right_batch_last(xi, V):
    return _stack(lie.dexp_inv_right_scalars(_lanes(xi, 6), _lanes(V, 6)))


BATCH_LAST_OPS = GroupOps(_right_exp_batch_last, _dexp_inv_right_batch_last)
"""RKMK4's group operations on batch-last arrays (vectors (k, B), R (3, 3, B)): the scalar
formulas :func:`jaxvm.lie.right_exp_scalars` and :func:`jaxvm.lie.dexp_inv_right_scalars`, each
scalar a batch vector, so that every kernel is elementwise over the contiguous batch axis."""


def rkmk4(field, R, p, y0, dt, ops: GroupOps = ARRAY_OPS, k1=None, loop=False):
    """One Runge-Kutta-Munthe-Kaas 4 step in exponential coordinates g = g_n exp(xi).

    ``g' = g V^`` gives ``xi' = dexp^-1_{-xi}(V)`` (right trivialisation): xi' = V + 1/2 [xi, V]
    + 1/12 [xi, [xi, V]] + O(xi^4); :func:`jaxvm.lie.dexp_inv` is the left-trivialised
    dexp^-1_xi (for g' = V^ g), hence the argument -xi (with +xi the method is only 2nd order).
    Classical RK4 (:func:`rk4`) on ``y = (xi, q, v, t)`` with ``xi_0 = 0``; ``field(R, p, q, v, t)
    -> (V, qdot, vdot, tdot)`` at a stage; ``loop`` as in :func:`rk4`. Returns ``(R, p, q, v, t)``.
    """
    def f(y):
        xi, q, v, t = y
        Rs, ps = ops.right_exp(R, p, xi)
        V, qd, vd, td = field(Rs, ps, q, v, t)
        return ops.dexp_inv_right(xi, V), qd, vd, td

    xi, q, v, t = rk4(f, y0, dt, k1, loop)
    R1, p1 = ops.right_exp(R, p, xi)
    return R1, p1, q, v, t


# -- the integrators, on a vector field field(R, p, c, v, t) -> (V, cdot, vdot, tdot) ---------------
# c is the joint configuration: q, or (q, ball_R) with the rates cdot = (qdot, w) for ball joints.
def _at(t, h):
    return None if t is None else t + h


def _config(model, s):
    """The joint configuration of a state: q, or (q, ball_R) for a model with ball joints."""
    return (s.q, s.ball_R) if model.nb else s.q


def joint_rates(model: Model, v):
    """The rates of the joint configuration from v: ``v[m:]``, or for a model with ball joints
    ``(qdot, w)``: the 1-DoF joints' rates (nq,) and the ball joints' child-frame angular
    velocities (nb, 3)."""
    vq = v[model.m:]
    if not model.nb:
        return vq
    is_ball = np.asarray([model.joint_types[k] == "ball" for k in model.dof_joint])
    return vq[np.flatnonzero(~is_ball)], vq[np.flatnonzero(is_ball).reshape(model.nb, 3)]


def _new_state(model, R, p, c, v):
    q, ball_R = c if model.nb else (c, None)
    return State(R=R, p=p, q=q, v=v, ball_R=ball_R)


def _ball_chart(model, s, field):
    """The vector field in exponential coordinates of the ball joints about the step's start,
    ``Q = Q_n exp(theta)``, ``theta' = dexp^-1_{-theta}(w)`` (the SO(3) part of RKMK4, see
    :func:`rkmk4`): ``(field', c_0, to_config)``; the identity for a model without ball joints."""
    if not model.nb:
        return field, s.q, lambda c: c

    def to_config(c):
        q, theta = c
        return q, lie.so3_right_exp(s.ball_R, theta)

    def chart_field(R, p, c, v, t):
        V, (qd, w), vd, td = field(R, p, to_config(c), v, t)
        return V, (qd, lie.so3_dexp_inv(-c[1], w)), vd, td

    return chart_field, (s.q, jnp.zeros((model.nb, 3), s.v.dtype)), to_config


def _step_euler(field, model, s, dt, loop):
    _, _, vdot, _ = field(s.R, s.p, _config(model, s), s.v, s.t)
    v = s.v + dt * vdot
    R, p = lie.right_exp(s.R, s.p, dt * kinematics.base_twist(model, v))
    if model.nb:
        qd, w = joint_rates(model, v)
        return State(R=R, p=p, q=s.q + dt * qd, v=v, ball_R=lie.so3_right_exp(s.ball_R, dt * w))
    return State(R=R, p=p, q=s.q + dt * v[model.m:], v=v)


def _step_rkmk4(field, model, s, dt, loop):
    # the first stage at xi = 0 (exp(0) = I, dexp^-1_0 = I) is evaluated at the state itself
    # (inside the loop, at exp(0), which is the same)
    field, c0, to_config = _ball_chart(model, s, field)
    k1 = None if loop else field(s.R, s.p, c0, s.v, s.t)
    y0 = (jnp.zeros(6, s.v.dtype), c0, s.v, s.t)
    R, p, c, v, _ = rkmk4(field, s.R, s.p, y0, dt, ARRAY_OPS, k1, loop)
    return _new_state(model, R, p, to_config(c), v)


def _step_cf4(field, model, s, dt, loop):
    # with ball joints the stages move (q, ball_R): q as below, each Q by the exponentials of g
    def parts(r):
        return r if model.nb else (r, None)

    def at(q, B):
        return (q, B) if model.nb else q

    V1, r1, a1, _ = field(s.R, s.p, _config(model, s), s.v, s.t)
    qd1, w1 = parts(r1)
    R2, p2 = lie.right_exp(s.R, s.p, 0.5 * dt * V1)
    B2 = lie.so3_right_exp(s.ball_R, 0.5 * dt * w1) if model.nb else None
    V2, r2, a2, _ = field(R2, p2, at(s.q + 0.5 * dt * qd1, B2), s.v + 0.5 * dt * a1, _at(s.t, 0.5 * dt))
    qd2, w2 = parts(r2)
    R3, p3 = lie.right_exp(s.R, s.p, 0.5 * dt * V2)
    B3 = lie.so3_right_exp(s.ball_R, 0.5 * dt * w2) if model.nb else None
    V3, r3, a3, _ = field(R3, p3, at(s.q + 0.5 * dt * qd2, B3), s.v + 0.5 * dt * a2, _at(s.t, 0.5 * dt))
    qd3, w3 = parts(r3)
    R4, p4 = lie.right_exp(R2, p2, dt * V3 - 0.5 * dt * V1)
    B4 = lie.so3_right_exp(B2, dt * w3 - 0.5 * dt * w1) if model.nb else None
    V4, r4, a4, _ = field(R4, p4, at(s.q + dt * qd3, B4), s.v + dt * a3, _at(s.t, dt))
    qd4, w4 = parts(r4)
    # Right-acting form of CF4: g+ = g exp(h/12 (3V1+2V2+2V3-V4)) exp(h/12 (-V1+2V2+2V3+3V4)).
    R, p = lie.right_exp(s.R, s.p, dt / 12 * (3 * V1 + 2 * V2 + 2 * V3 - V4))
    R, p = lie.right_exp(R, p, dt / 12 * (-V1 + 2 * V2 + 2 * V3 + 3 * V4))
    q = s.q + dt / 6 * (qd1 + 2 * qd2 + 2 * qd3 + qd4)
    v = s.v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    if model.nb:  # the same two exponentials for each ball rotation
        B = lie.so3_right_exp(s.ball_R, dt / 12 * (3 * w1 + 2 * w2 + 2 * w3 - w4))
        return State(R=R, p=p, q=q, v=v, ball_R=lie.so3_right_exp(B, dt / 12 * (-w1 + 2 * w2 + 2 * w3 + 3 * w4)))
    return State(R=R, p=p, q=q, v=v)


def euler_rate_matrix(theta):
    """T_Theta of eq. (2.42) (zyx): Theta' = T_Theta(Theta) w_b; undefined at pitch +-90 deg."""
    phi, th = theta[0], theta[1]
    sp, cp, tt, ct = jnp.sin(phi), jnp.cos(phi), jnp.tan(th), jnp.cos(th)
    return jnp.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])


def _step_rk4_euler_zyx(field, model, s, dt, loop):
    field, c0, to_config = _ball_chart(model, s, field)

    def fun(y):
        p, theta, q, v, t = y
        R = lie.euler_zyx_to_rot(theta)
        V, qd, vd, td = field(R, p, q, v, t)
        return R @ V[:3], euler_rate_matrix(theta) @ V[3:], qd, vd, td

    p, theta, c, v, _ = rk4(fun, (s.p, lie.rot_to_euler_zyx(s.R), c0, s.v, s.t), dt, loop=loop)
    return _new_state(model, lie.euler_zyx_to_rot(theta), p, to_config(c), v)


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _step_rk4_quaternion(field, model, s, dt, loop):
    field, c0, to_config = _ball_chart(model, s, field)

    def fun(y):
        p, quat, q, v, t = y
        R = lie.quat_to_rot(quat)
        V, qd, vd, td = field(R, p, q, v, t)
        dquat = 0.5 * _quat_mul(quat, jnp.concatenate([jnp.zeros(1, v.dtype), V[3:]]))
        return R @ V[:3], dquat, qd, vd, td

    p, quat, c, v, _ = rk4(fun, (s.p, lie.rot_to_quat(s.R), c0, s.v, s.t), dt, loop=loop)
    return _new_state(model, lie.quat_to_rot(quat / jnp.linalg.norm(quat)), p, to_config(c), v)


_STEPPERS = {
    "euler": _step_euler,
    "rk4": _step_rkmk4,
    "rkmk4": _step_rkmk4,
    "cf4": _step_cf4,
    "rk4_euler_zyx": _step_rk4_euler_zyx,
    "rk4_quaternion": _step_rk4_quaternion,
}


def resolve_stages(stages: str) -> str:
    """Check a System's ``stages`` option and resolve ``"auto"``: ``"scan"`` (the four RK4 stages in
    one ``lax.scan``, the vector field traced once per step instead of four times) on the CPU,
    ``"inline"`` (four traced copies, which XLA may fuse across) on other backends. Raises
    ``ValueError`` naming ``stages`` otherwise."""
    if not isinstance(stages, str) or stages not in STAGES:
        raise ValueError(f"stages must be one of {STAGES}, got {stages!r}")
    if stages == "auto":
        return "scan" if jax.default_backend() == "cpu" else "inline"
    return stages


# -- the public entry points -----------------------------------------------------------------------
def _check_system(system, where):
    if isinstance(system, Model):
        raise TypeError(f"{where}: the first argument is a jaxvm.System, got a bare Model; "
                        f"build one with jaxvm.System.make(model) (options: hydro, current, base_motion, "
                        f"f_ext, reduced, integrator, impl)")
    if not isinstance(system, System):
        raise TypeError(f"{where}: system must be a jaxvm.System (jaxvm.System.make), got {type(system).__name__}")


def _check_state(system, state, where):
    if not isinstance(state, State):
        raise TypeError(f"{where}: state must be a jaxvm.State, got {type(state).__name__}")
    model = system.model
    checks.shape("state.R", state.R, (3, 3), where)
    checks.shape("state.p", state.p, (3,), where)
    checks.shape("state.q", state.q, (model.nq,), where)
    checks.shape("state.v", state.v, (model.nv,), where)
    check_ball_shape(model, state.ball_R, f"{where}: state")
    if model.nb:
        checks.shape("state.ball_R", state.ball_R, (model.nb, 3, 3), where)
        check_ball_rotations(model, state.ball_R, what=f"{where}: state.ball_R")
    if system.base_motion is None:  # a prescribed base's pose comes from base_motion, not from state.R
        check_rotation(state.R, what=f"{where}: state.R")
    if state.t is not None:
        checks.shape("state.t", state.t, (), where)
    elif system.base_motion is not None:
        raise ValueError(f"{where}: state.t is None, but a system with a prescribed base_motion needs the time "
                         f"(jaxvm.forced.state(base_motion, t, q, qdot) or State(..., t=t))")


def _torque(system, tau, state, where):
    """tau at a stage: the array itself, or a callable ``tau(state)`` evaluated at the stage's
    (constrained) state, checked for its shape."""
    if not callable(tau):
        return tau
    u = jnp.asarray(tau(state), state.v.dtype)
    checks.shape("tau(state)", u, (system.nu,), where)
    return u


def _step(system: System, state: State, tau, dt) -> State:
    model = system.model
    if not callable(tau):
        tau = jnp.asarray(tau, state.v.dtype)
    if state.t is not None:
        state = State(R=state.R, p=state.p, q=state.q, v=state.v, t=jnp.asarray(state.t, state.v.dtype),
                      ball_R=state.ball_R)
    momentum = system.momentum(state)

    def field(R, p, c, v, t):
        q, ball_R = c if model.nb else (c, None)
        sc = system.constrain(State(R=R, p=p, q=q, v=v, t=t, ball_R=ball_R), momentum)
        td = None if t is None else jnp.ones_like(t)
        u = _torque(system, tau, sc, "jaxvm.step")
        return kinematics.base_twist(model, sc.v), joint_rates(model, sc.v), system.acceleration(sc, u), td

    new = _STEPPERS[system.integrator](field, model, state, dt, resolve_stages(system.stages) == "scan")
    t = _at(state.t, dt)
    new = system.constrain(State(R=new.R, p=new.p, q=new.q, v=new.v, t=t, ball_R=new.ball_R), momentum)
    if system.orthonormalize and system.base_motion is None:
        ball_R = None if new.ball_R is None else lie.reorthonormalize(new.ball_R)
        new = State(R=lie.reorthonormalize(new.R), p=new.p, q=new.q, v=new.v, t=new.t, ball_R=ball_R)
    return new


def uses_batched(system: System, tau=None) -> bool:
    """Whether :func:`step` and :func:`rollout` run a batch of states on the batch-innermost
    implementation (:class:`jaxvm.kinematics.BatchedOps`): ``impl="batched"``, or ``impl="auto"``
    on the CPU for the systems it serves (rigid, 1-DoF joints, RKMK4, tau an array); otherwise a
    batch is stepped as ``jax.vmap`` of the one-state step."""
    supported = (system.hydro is None and system.base_motion is None and not system.reduced
                 and system.model.nb == 0 and system.integrator in ("rk4", "rkmk4") and not callable(tau))
    if system.impl == "batched":
        return True
    return supported and system.impl == "auto" and jax.default_backend() == "cpu"


BATCH_CHUNK = 256
"""Largest batch the batch-innermost path runs as one set of kernels; larger batches run in
chunks of this size (``lax.map``), so that each chunk's intermediate arrays stay in the CPU's
cache (a forward dynamics evaluation touches about 22 kB per state)."""


def _map_chunks(fn, arrays):
    """``fn`` applied to the batch-last ``arrays`` (a pytree, batch axis last) in chunks of at most
    :data:`BATCH_CHUNK` lanes (``lax.map`` over them; the batch padded with copies of the last state to
    a multiple of the chunk and the padding dropped); the result has the batch last again.

    Chunk j holds the lanes j, j + nc, j + 2 nc, ... (nc chunks): interleaved, not contiguous, so
    that a batch sharded over devices along its axis (``jax.sharding``, e.g. the cores of a CPU as
    host devices) keeps every chunk split over all of them and the chunks need no communication."""
    chunk = BATCH_CHUNK
    B = jax.tree_util.tree_leaves(arrays)[0].shape[-1]
    if B <= chunk:
        return fn(arrays)
    nc = -(-B // chunk)
    pad = nc * chunk - B

    def split(x):
        if pad:
            x = jnp.concatenate([x, jnp.broadcast_to(x[..., -1:], x.shape[:-1] + (pad,))], -1)
        return jnp.moveaxis(x.reshape(x.shape[:-1] + (chunk, nc)), -1, 0)

    def join(y):
        y = jnp.moveaxis(y, 0, -1)
        return y.reshape(y.shape[:-2] + (nc * chunk,))[..., :B]

    out = jax.lax.map(fn, jax.tree_util.tree_map(split, arrays))
    return jax.tree_util.tree_map(join, out)


def _step_batch_last(system: System, R, p, q, v, tau, dt):
    """:func:`_step_chunk` on batches of any size (:func:`_map_chunks`)."""
    return _map_chunks(lambda a: _step_chunk(system, *a, dt), (R, p, q, v, tau))


def _step_chunk(system: System, R, p, q, v, tau, dt):
    """One RKMK4 step (:func:`rkmk4`) of a batch on batch-last arrays R (3, 3, B), p (3, B),
    q (n, B), v (nv, B), tau (nv, B), the forward dynamics by :func:`jaxvm.dynamics.aba` on
    :class:`jaxvm.kinematics.BatchedOps`; returns (R, p, q, v)."""
    model = system.model
    ops = kinematics.batched_ops(model, v.shape[-1], "jaxvm.step")

    def field(Rs, ps, qs, vs, t):
        return (ops.base_twist(model, vs), vs[model.m:], dynamics.aba(ops, model, Rs, qs, vs, tau, system.f_ext),
                None)

    loop = resolve_stages(system.stages) == "scan"
    k1 = None if loop else field(R, p, q, v, None)
    y0 = (jnp.zeros((6,) + v.shape[1:], v.dtype), q, v, None)
    R1, p1, q1, v1, _ = rkmk4(field, R, p, y0, dt, BATCH_LAST_OPS, k1, loop)
    if system.orthonormalize:
        R1 = _stack(lie.reorthonormalize_scalars(_lanes(R1, 3)))
    return R1, p1, q1, v1


def _check_batched(system: System, state: State, where: str) -> int:
    """The batch size of a batched state, its shapes and rotations checked (errors name the field);
    ``ValueError`` where ``impl="batched"`` cannot serve the system."""
    B = kinematics.check_batched_state(system.model, state, where)
    if system.base_motion is None:
        check_rotation(state.R, what=f"{where}: state.R")
    check_ball_rotations(system.model, state.ball_R, what=f"{where}: state.ball_R")
    return B


def _batched_tau_check(system, tau, B, where):
    if callable(tau):
        if system.impl == "batched":
            raise ValueError(f'{where}: impl="batched" takes tau as an array (B, {system.nu}); a callable tau '
                             f'steps with impl="auto", "dense" or "unrolled" (jax.vmap of the one-state step)')
        return
    checks.shape("tau", tau, (B, system.nu), where)


def step(system: System, state: State, tau, dt) -> State:
    """Advance ``system`` (a :class:`jaxvm.System`) one step of length dt under the generalised
    forces ``tau`` (``system.nu``,), held constant over the step; or, with a callable
    ``tau(state) -> (system.nu,)`` (a feedback law, or a feed-forward profile of ``state.t``),
    evaluated at every stage of the integrator.

    A batch of states (every field of ``state`` with a leading batch axis B: R (B, 3, 3), ...)
    steps at once under tau (B, ``system.nu``) (or a callable, as above, per state): on the
    batch-innermost implementation where :func:`uses_batched` says so (the CPU default for rigid
    systems), as ``jax.vmap`` of the one-state step otherwise; the same numbers either way.

    Raises ``TypeError`` for a bare Model (use ``jaxvm.System.make(model)``) and ``ValueError``
    naming the argument for a ``tau`` or a ``state`` whose shapes do not match the model.
    """
    where = "jaxvm.step"
    _check_system(system, where)
    if isinstance(state, State) and jnp.ndim(state.R) == 3:
        B = _check_batched(system, state, where)
        _batched_tau_check(system, tau, B, where)
        if not uses_batched(system, tau):
            return jax.vmap(lambda s, u: _step(system, s, u, dt), in_axes=(0, None if callable(tau) else 0))(
                state, tau)
        bl = kinematics.batch_last
        R, p, q, v = _step_batch_last(system, bl(state.R), bl(state.p), bl(state.q), bl(state.v),
                                      bl(jnp.asarray(tau, state.v.dtype)), dt)
        bf = kinematics.batch_first
        t = None if state.t is None else jnp.asarray(state.t, state.v.dtype) + dt
        return State(R=bf(R), p=bf(p), q=bf(q), v=bf(v), t=t)
    if system.impl == "batched":
        raise ValueError(f'{where}: impl="batched" steps a batch of states (state.R (B, 3, 3), state.v '
                         f'(B, {system.model.nv}), ...); got state.R of shape {tuple(jnp.shape(state.R))}')
    _check_state(system, state, where)
    if not callable(tau):
        checks.shape("tau", tau, (system.nu,), where)
    return _step(system, state, tau, dt)


def rollout(system: System, state: State, taus, dt):
    """Integrate over a sequence of generalised forces ``taus`` (T, ``system.nu``) with ``lax.scan``.

    Returns the final state and the stacked trajectory (each leaf with a leading T axis) of the
    states *after* each step.

    A batch of states (leading batch axis B, as in :func:`step`) takes ``taus`` (B, T,
    ``system.nu``) and returns the final states and the trajectories with leading axes (B, T),
    as ``jax.vmap`` of the one-state rollout does. On the batch-innermost implementation
    (:func:`uses_batched`) the state is laid out batch-last once, the scan carries that layout,
    and the trajectory is laid out batch-first once at the end.
    """
    where = "jaxvm.rollout"
    _check_system(system, where)
    if isinstance(state, State) and jnp.ndim(state.R) == 3:
        B = _check_batched(system, state, where)
        shape = tuple(jnp.shape(taus))
        if len(shape) != 3 or shape[0] != B or shape[2] != system.nu:
            raise ValueError(f"{where}: taus of a batch of {B} states must have shape (B, T, nu) = "
                             f"({B}, T, {system.nu}), got {shape}")
        taus = jnp.asarray(taus, state.v.dtype)
        if not uses_batched(system, taus):
            return jax.vmap(lambda s, u: _rollout(system, s, u, dt))(state, taus)
        return _rollout_batch_last(system, state, taus, dt)
    if system.impl == "batched":
        raise ValueError(f'{where}: impl="batched" rolls out a batch of states (state.R (B, 3, 3), ...); got '
                         f'state.R of shape {tuple(jnp.shape(state.R))}')
    _check_state(system, state, where)
    checks.trailing("taus", taus, (system.nu,), where)
    return _rollout(system, state, taus, dt)


def _rollout(system: System, state: State, taus, dt):
    if state.t is not None:
        state = State(R=state.R, p=state.p, q=state.q, v=state.v, t=jnp.asarray(state.t, state.v.dtype),
                      ball_R=state.ball_R)

    def body(s, tau):
        s2 = _step(system, s, tau, dt)
        return s2, s2

    return jax.lax.scan(body, state, jnp.asarray(taus, state.v.dtype))


def _rollout_batch_last(system: System, state: State, taus, dt):
    """:func:`rollout` of a batch on the batch-innermost path: the state laid out batch-last once,
    each chunk of :data:`BATCH_CHUNK` states scanned over the whole horizon (:func:`_map_chunks`),
    the trajectory laid out (B, T, ...) once at the end."""
    bl = kinematics.batch_last
    t0 = None if state.t is None else jnp.asarray(state.t, state.v.dtype)

    def chunk(a):
        (R, p, q, v), t, us = a

        def body(carry, u):
            x, t = carry
            new = _step_chunk(system, *x, u, dt)
            t = None if t is None else t + dt
            return (new, t), (new, t)

        return jax.lax.scan(body, ((R, p, q, v), t), us)

    ((R, p, q, v), t), (traj, tt) = _map_chunks(
        chunk, ((bl(state.R), bl(state.p), bl(state.q), bl(state.v)), t0, jnp.moveaxis(taus, 0, -1)))
    bf = kinematics.batch_first
    final = State(R=bf(R), p=bf(p), q=bf(q), v=bf(v), t=t)
    tb = [bf(x) for x in traj]  # (T, ..., B) -> (B, T, ...)
    return final, State(R=tb[0], p=tb[1], q=tb[2], v=tb[3], t=None if tt is None else bf(tt))
