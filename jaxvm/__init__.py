"""jaxvm: JAX differentiable vehicle-manipulator dynamics for batched learning.

Singularity-free vehicle-manipulator dynamics (P. J. From, *Off-Shore Robotics*, ch. 2 and 5):
the base pose lives on SE(3) or a subgroup, its velocity is a body-frame twist, and the arm is a
tree of 1-DoF and ball joints (on SO(3)). Everything is a pure function of pytrees: it jits, vmaps
and differentiates.
"""

from jaxvm import control, forced, hydro, lie, prediction, properties, waves
from jaxvm.dynamics import (
    bias_forces,
    coriolis_matrix,
    forward_dynamics,
    gravity,
    inverse_dynamics,
    kinetic_energy,
    mass_matrix,
    mass_matrix_derivatives,
    potential_energy,
    spatial_momentum,
    system_momentum,
    total_energy,
)
from jaxvm.integrate import INTEGRATORS, rollout, step
from jaxvm.kinematics import (
    base_twist,
    body_jacobian,
    end_effector_pose,
    end_effector_twist,
    geometric_jacobians,
    link_jacobians,
    link_poses,
    link_twists,
    world_link_poses,
)
from jaxvm.mjcf import from_mjcf, to_mjcf
from jaxvm.model import (
    BASE_GROUPS,
    BaseBody,
    Link,
    Model,
    Site,
    State,
    build_model,
    check_state,
    selection_matrix,
    spatial_inertia,
)
from jaxvm.system import System

__all__ = [
    "BASE_GROUPS", "BaseBody", "INTEGRATORS", "Link", "Model", "Site", "State", "System",
    "base_twist", "bias_forces", "body_jacobian", "build_model", "check_state", "control", "coriolis_matrix",
    "end_effector_pose", "end_effector_twist", "forward_dynamics", "from_mjcf",
    "geometric_jacobians", "gravity", "hydro", "inverse_dynamics", "kinetic_energy", "lie",
    "link_jacobians", "link_poses", "link_twists", "mass_matrix", "mass_matrix_derivatives",
    "potential_energy", "prediction", "properties", "rollout", "selection_matrix", "spatial_inertia",
    "spatial_momentum", "step", "system_momentum", "to_mjcf", "total_energy",
    "waves", "world_link_poses", "forced",
]
__version__ = "0.1.0"
