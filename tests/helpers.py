"""Random but physical test systems shared by the test modules."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import jaxvm


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return np.asarray(jaxvm.lie.quat_to_rot(jnp.asarray(q / np.linalg.norm(q))))


def random_inertia(rng, mass=1.0) -> np.ndarray:
    """Full (rotated) inertia tensor of a solid box: satisfies MuJoCo's triangle inequality."""
    x, y, z = rng.uniform(0.1, 1.0, size=3)
    d = mass * np.array([y * y + z * z, x * x + z * z, x * x + y * y]) / 12
    R = random_rotation(rng)
    return R @ np.diag(d) @ R.T


def random_model(rng, base="SE3", parents=(None, 0, 1, 2, 3, 4), prismatic=(2,), dtype=jnp.float64):
    """A tree of len(parents) bodies with random axes, offsets, CoM offsets and full inertias."""
    links = []
    for k, par in enumerate(parents):
        mass = rng.uniform(0.5, 2.0)
        links.append(jaxvm.Link(
            name=f"link{k}", parent=None if par is None else f"link{par}",
            joint="prismatic" if k in prismatic else "revolute", axis=rng.normal(size=3),
            mass=mass, inertia=random_inertia(rng, mass), pos=rng.normal(size=3) * 0.3,
            rot=random_rotation(rng), anchor=rng.normal(size=3) * 0.1, com=rng.normal(size=3) * 0.1))
    base_body = jaxvm.BaseBody("vehicle", 8.0, random_inertia(rng, 8.0), com=rng.normal(size=3) * 0.1)
    return jaxvm.build_model(base, links, base_body=base_body, dtype=dtype)


def random_state(rng, model, speed=1.0):
    return jaxvm.State.make(model, R=random_rotation(rng), p=rng.normal(size=3), q=rng.normal(size=model.n),
                            v=speed * rng.normal(size=model.nv), dtype=jnp.float64)


BALL_TREE = ((None, "revolute"), (0, "ball"), (1, "revolute"), (0, "ball"), (3, "prismatic"))
"""hinge - ball - hinge, and a second ball on the first body with a slide after it."""


def random_ball_model(rng, base="SE3", joints=BALL_TREE, dtype=jnp.float64):
    """A tree of ball and 1-DoF joints (``joints``: (parent, type) pairs) with random axes,
    offsets, ball centres away from the body origins, CoM offsets and full inertias."""
    links = []
    for k, (par, joint) in enumerate(joints):
        mass = rng.uniform(0.5, 2.0)
        links.append(jaxvm.Link(
            name=f"link{k}", parent=None if par is None else f"link{par}", joint=joint, axis=rng.normal(size=3),
            mass=mass, inertia=random_inertia(rng, mass), pos=rng.normal(size=3) * 0.3, rot=random_rotation(rng),
            anchor=rng.normal(size=3) * 0.15, com=rng.normal(size=3) * 0.1))
    base_body = jaxvm.BaseBody("vehicle", 6.0, random_inertia(rng, 6.0), com=rng.normal(size=3) * 0.1)
    return jaxvm.build_model(base, links, base_body=base_body, dtype=dtype)


def random_ball_state(rng, model, speed=1.0):
    """A random state of a model with ball joints (identity base pose for a fixed base)."""
    floating = model.base != "fixed"
    return jaxvm.State.make(model, R=random_rotation(rng) if floating else None,
                            p=rng.normal(size=3) if floating else None, q=rng.normal(size=model.nq),
                            v=speed * rng.normal(size=model.nv), dtype=jnp.float64,
                            ball_R=np.stack([random_rotation(rng) for _ in range(model.nb)]))


def mj_forward(mj, qpos, qvel):
    """MuJoCo C's ``mj_forward`` at (qpos, qvel): its data and the dense mass matrix (``mj_fullM``)."""
    import mujoco

    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(mj, d)
    M = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, M)
    return d, M


DEFAULT_COMPILE = {"xla_backend_optimization_level": 3, "xla_llvm_disable_expensive_passes": False,
                   "xla_cpu_use_fusion_emitters": True}
"""``jax.jit(..., compiler_options=DEFAULT_COMPILE)``: XLA's default optimisation and emitters, for a
test that measures float32 rounding over many steps (tests/conftest.py lowers the level and turns
the fusion emitters off for the suite)."""
