"""jaxvm's Gymnasium environments: pure functional JAX tasks plus their Gymnasium and SB3 faces.

``import envs`` registers, in the namespace ``jaxvm``, every task whose module is present:
``jaxvm/SpaceArm-v0`` (envs.space_arm), ``jaxvm/ShipArm-v0`` (envs.ship_arm) and
``jaxvm/AUVArm-v0`` (envs.auv_arm), each with an ``entry_point`` (the single ``gymnasium.Env``
of envs.gym_env) and a ``vector_entry_point`` (the on-device ``VectorEnv`` of envs.vector_env)::

    import gymnasium as gym, envs
    env = gym.make("jaxvm/SpaceArm-v0", render_mode="rgb_array")
    vec = gym.make_vec("jaxvm/SpaceArm-v0", num_envs=1024, autoreset_mode="SameStep")

Keyword arguments other than the faces' own go to the task's constructor (e.g. ``dem=True``).
"""

from __future__ import annotations

import importlib
import importlib.util

import gymnasium

# task name -> (module, FunctionalEnv class)
TASKS = {
    "SpaceArm": ("envs.space_arm", "SpaceArmEnv"),
    "ShipArm": ("envs.ship_arm", "ShipArmEnv"),
    "AUVArm": ("envs.auv_arm", "AUVArmEnv"),
    # the task, its action a correction of the task's baseline controller (envs.residual)
    "ShipArmResidual": ("envs.residual", "ShipArmResidualEnv"),
    "SpaceArmResidual": ("envs.residual", "SpaceArmResidualEnv"),
    "AUVArmResidual": ("envs.residual", "AUVArmResidualEnv"),
}


def available_tasks() -> list[str]:
    """The tasks whose modules exist (and so are registered)."""
    return [name for name, (module, _) in TASKS.items() if importlib.util.find_spec(module) is not None]


def task_class(name: str):
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; known: {sorted(TASKS)}")
    module, cls = TASKS[name]
    return getattr(importlib.import_module(module), cls)


_TASK_CACHE: dict = {}


def _freeze(value):
    """A hashable stand-in for a kwarg value (dicts, lists and arrays by content)."""
    if isinstance(value, dict):
        return ("dict",) + tuple(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__,) + tuple(_freeze(v) for v in value)
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        import numpy as np

        a = np.asarray(value)
        return ("array", a.dtype.str, a.shape, a.tobytes())
    hash(value)  # TypeError for anything else unhashable (e.g. a Model): not cached
    return value


def make_functional(name: str, **kwargs):
    """The FunctionalEnv of task ``name`` built with ``kwargs``; the same object for equal kwargs,
    so every face built on it shares one set of compiled functions."""
    try:
        key = (name, _freeze(kwargs))
    except TypeError:
        return task_class(name)(**kwargs)
    if key not in _TASK_CACHE:
        _TASK_CACHE[key] = task_class(name)(**kwargs)
    return _TASK_CACHE[key]


def register_all() -> list[str]:
    """Register ``jaxvm/<Task>-v0`` for every available task (idempotent); returns the ids."""
    ids = []
    for name in available_tasks():
        env_id = f"jaxvm/{name}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="envs.gym_env:JaxvmEnv",
                               vector_entry_point="envs.vector_env:JaxvmVectorEnv", kwargs={"task": name})
        ids.append(env_id)
    return ids


ENV_IDS = register_all()
