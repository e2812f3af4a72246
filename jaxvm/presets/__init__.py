"""Published vehicle-manipulator systems, each with its source in the docstring."""

from jaxvm.presets.marine import bluerov2_alpha5, bluerov2_heavy, remus100, remus100_prestero, rexrov, rexrov_arm6
from jaxvm.presets.ship import SHIP4DOF_Q0, SHIP4DOF_Q1, ship_4dof
from jaxvm.presets.space import satellite_iiwa7, sc_3dof

__all__ = ["SHIP4DOF_Q0", "SHIP4DOF_Q1", "bluerov2_alpha5", "bluerov2_heavy", "remus100", "remus100_prestero", "rexrov",
           "rexrov_arm6", "satellite_iiwa7", "sc_3dof", "ship_4dof"]
