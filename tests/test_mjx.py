"""jaxvm.step against MJX's mjx.step (RK4, contacts and constraints off) on a small system.

The MJX model comes from ``mujoco.mjx.put_model`` of the MjModel of ``jaxvm.to_mjcf``; with
``jax_enable_x64`` (tests/conftest.py) MJX runs in float64. MJX's step loop is jitted once, with
the number of steps and the step size (``mx.opt.timestep`` is an array) as arguments.

jaxvm and the MuJoCo C library (``mj_step``, RK4) agree to round-off on the same model. MJX 4.1
does too. MJX up to 3.x (``mjx._src.forward.rungekutta4``) moved the free joint's quaternion by
the stage-averaged angular velocity through one exponential, 2nd-order accurate in attitude: its
distance to jaxvm's RKMK4 fell 4x when the step was halved. The test accepts either, and checks
the convergence order only where the distance is above round-off.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import jaxvm
from jaxvm import mjcf
from tests.helpers import random_model, random_state
from tests.test_mujoco import JIT_OPTIONS, report

STEPS = 20
DT = 2e-3


def _errors(model, qpos, qvel, ref):
    s = mjcf.from_mujoco_state(model, np.asarray(qpos), np.asarray(qvel), dtype=jnp.float64)
    return {k: float(np.abs(np.asarray(getattr(s, k)) - np.asarray(getattr(ref, k))).max())
            for k in ("q", "p", "R", "v")}


def test_step_matches_mjx_rk4():
    rng = np.random.default_rng(0)
    model = random_model(rng, parents=(None, 0), prismatic=(1,))  # free base + 2 joints
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model, geoms=False))
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = DT
    off = mujoco.mjtDisableBit
    for flag in (off.mjDSBL_CONTACT, off.mjDSBL_CONSTRAINT, off.mjDSBL_ACTUATION, off.mjDSBL_WARMSTART,
                 off.mjDSBL_SENSOR, off.mjDSBL_LIMIT, off.mjDSBL_EQUALITY, off.mjDSBL_FRICTIONLOSS):
        mj.opt.disableflags |= int(flag)
    mx = mjx.put_model(mj)

    state0 = random_state(rng, model, speed=1.0)
    qpos, qvel = mjcf.to_mujoco_state(model, state0)
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
    assert dx.qpos.dtype == jnp.float64 and mx.body_mass.dtype == jnp.float64

    def ours_run(model, state):
        return jaxvm.rollout(jaxvm.System.make(model, integrator="rk4"), state, jnp.zeros((STEPS, model.nv)), DT)[0]

    mjx_run = jax.jit(lambda m, d, n: jax.lax.fori_loop(0, n, lambda i, d: mjx.step(m, d), d),
                      compiler_options=JIT_OPTIONS)
    ours = jax.jit(ours_run, compiler_options=JIT_OPTIONS)(model, state0)
    out = mjx_run(mx, dx, STEPS)
    err = _errors(model, out.qpos, out.qvel, ours)
    # MJX at half the step, same 0.04 s: the distance to ours falls ~4x (2nd order in attitude)
    mx_half = mx.replace(opt=mx.opt.replace(timestep=mx.opt.timestep / 2))  # same type: no retrace
    out_half = mjx_run(mx_half, dx, 2 * STEPS)
    err_half = _errors(model, out_half.qpos, out_half.qvel, ours)
    # MuJoCo C on the same model and step
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = qpos, qvel
    for _ in range(STEPS):
        mujoco.mj_step(mj, d)
    err_c = _errors(model, d.qpos, d.qvel, ours)
    ratio = max(err.values()) / max(err_half.values())
    report("mjx", **err, mjx_half_step=max(err_half.values()), ratio=ratio, mujoco_c=max(err_c.values()))

    assert float(np.abs(np.asarray(ours.q - state0.q)).max()) > 1e-2  # it moved
    assert err["q"] < 1e-12 and err["p"] < 1e-10, err  # joints and position: round-off
    assert err["R"] < 1e-7 and err["v"] < 1e-7, err  # attitude: at most MJX 3.x's 2nd-order update
    if max(err["R"], err["v"]) > 1e-10:  # MJX 3.x: the distance is its 2nd-order attitude error
        assert 3.0 < ratio < 5.0, (err, err_half)
    else:  # MJX 4.1+: round-off at both steps, like the C library
        assert max(err_half.values()) < 1e-10, err_half
    assert max(err_c.values()) < 1e-11, err_c
