"""Fitted parameters as a file that loads back into a model and its hydrodynamics preset.

The file is JSON: ``{"preset": name, "bodies": {body: {quantity: 6x6 matrix}}}`` with the
quantities ``inertia`` (spatial inertia about the body origin, :attr:`jaxvm.Model.inertia`),
``added_mass``, ``drag_linear``, ``drag_quadratic`` (:class:`jaxvm.hydro.Hydro`), each for the
bodies that were identified; :func:`apply_file` puts them into the preset's arrays.
"""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np

from jaxvm.hydro import Hydro
from jaxvm.model import Model

QUANTITIES = ("inertia", "added_mass", "drag_linear", "drag_quadratic")


def collect(model: Model, hydro: Hydro | None, bodies: dict[str, tuple[str, ...]], preset: str = "") -> dict:
    """The JSON-ready dict of the quantities ``bodies[quantity]`` (body names) of (model, hydro)."""
    out: dict = {"preset": preset, "bodies": {}}
    for quantity, names in bodies.items():
        if quantity not in QUANTITIES:
            raise ValueError(f"collect: quantity must be one of {QUANTITIES}, got {quantity!r}")
        source = model.inertia if quantity == "inertia" else getattr(hydro, quantity)
        for name in names:
            out["bodies"].setdefault(name, {})[quantity] = np.asarray(source[model.body_id(name)], float).tolist()
    return out


def save(path, fitted: dict) -> None:
    with open(path, "w") as f:
        json.dump(fitted, f, indent=1)


def apply(model: Model, hydro: Hydro | None, fitted: dict, where: str = "fitted parameters") -> tuple[Model, Hydro]:
    """(model, hydro) with the fitted values of ``fitted`` (:func:`collect`'s dict) in place.

    ``ValueError`` names an unknown body or quantity, a matrix that is not 6 x 6 or not finite,
    and hydrodynamic values for a model without ``hydro``.
    """
    if not isinstance(fitted, dict) or not isinstance(fitted.get("bodies"), dict):
        raise ValueError(f"{where}: expected a dict with a 'bodies' mapping, got {type(fitted).__name__}")
    arrays = {"inertia": model.inertia}
    if hydro is not None:
        arrays.update({q: getattr(hydro, q) for q in QUANTITIES[1:]})
    for name, values in fitted["bodies"].items():
        if name not in model.body_names:
            raise ValueError(f"{where}: no body named {name!r}; bodies are {list(model.body_names)}")
        for quantity, value in values.items():
            if quantity not in QUANTITIES:
                raise ValueError(f"{where}: body {name!r}: quantity must be one of {QUANTITIES}, got {quantity!r}")
            if quantity not in arrays:
                raise ValueError(f"{where}: body {name!r}: {quantity} needs a hydro preset, the model has none")
            value = np.asarray(value, float)
            if value.shape != (6, 6) or not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: body {name!r}: {quantity} must be a finite 6x6 matrix, "
                                 f"got shape {value.shape}")
            arrays[quantity] = arrays[quantity].at[model.body_id(name)].set(jnp.asarray(value, model.inertia.dtype))
    model = dataclasses.replace(model, inertia=arrays.pop("inertia"))
    return model, (None if hydro is None else dataclasses.replace(hydro, **arrays))


def apply_file(path, model: Model, hydro: Hydro | None) -> tuple[Model, Hydro]:
    """:func:`apply` of the JSON file at ``path``."""
    with open(path) as f:
        return apply(model, hydro, json.load(f), where=f"fitted parameters {path}")
