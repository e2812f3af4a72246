"""Published vehicle-manipulator systems, each with its source in the docstring."""

from jaxvm.presets.space import satellite_iiwa7, sc_3dof

__all__ = ["satellite_iiwa7", "sc_3dof"]
