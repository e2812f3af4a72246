"""Ship-manipulator presets (thesis section 3.5.4, Fig. 3.1): an arm on a deck whose motion is
prescribed (:mod:`jaxvm.forced`). ``dtype``: float32 or float64, ``None`` for JAX's default float."""

from __future__ import annotations

import numpy as np

from jaxvm.model import BaseBody, Link, Model, Site, build_model

# The 4-DoF example of section 3.5.4 starts at q0 and ends at q1 (joint 1 in metres).
SHIP4DOF_Q0 = (-2.5, 0.0, 0.0, 0.0)
SHIP4DOF_Q1 = (2.5, np.pi / 2, np.pi / 2, np.pi / 2)


def _box(mass, x, y, z):
    """Inertia of a solid box about its centre of mass."""
    return mass / 12 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])


def ship_4dof(dtype=None, arm_scale: float = 1.0, boom_zero: str = "up") -> Model:
    """The 4-DoF ship manipulator of section 3.5.4: a carriage on a deck rail (prismatic), then a
    slewing turret and a two-link boom (three revolute joints).

    Frames (deck frame Psi_b): x forward (the roll axis of eq. 3.28), y athwartships, z up.
    The seed does not state its masses; ours are those of a small deck handling manipulator
    (360 kg in all), chosen so that its torques are of the magnitude the seed's costs imply
    (about 1.4 kN along the rail at the example's 23 degrees of roll):

    ==========  =========  ==========================================  ============================
    joint       type       body (mass, size)                           placement
    ==========  =========  ==========================================  ============================
    1 rail      prismatic  carriage, 200 kg, 1.0 x 1.0 x 0.4 m box      along y, 0.2 m above deck
    2 slew      revolute   turret, 80 kg, 0.6 x 0.6 x 0.5 m box        about z, on the carriage
    3 shoulder  revolute   upper boom, 50 kg, 0.15 x 0.15 x 1.2 m      about x, 0.5 m above slew
    4 elbow     revolute   forearm + tool, 30 kg, 0.12 x 0.12 x 1.0 m  about x, at the boom's tip
    ==========  =========  ==========================================  ============================

    At q = 0 the boom points straight up; at the goal ``SHIP4DOF_Q1`` joints 3 and 4 hold the
    boom out horizontally with the forearm hanging down. The base body is a nominal ship
    (its inertia never enters the forced-base dynamics, eq. 3.16); the base group is SE3 so that
    any 6-DoF ship motion can be prescribed. ``arm_scale`` multiplies the turret, boom and
    forearm masses and inertias (the carriage stays 200 kg): the sensitivity sweep of
    ``python -m training.plan --sensitivity``. ``boom_zero="horizontal"`` is the DH-style reading
    of the seed's joint angles: at q = 0 the boom and the forearm lie along +y (athwartships, in
    the roll plane), so the goal lifts the boom upright and folds the forearm back over it; it is
    the ``"up"`` arm with joint 3 offset by -pi/2.

    The seed's ordering of section 3.5.4 (windows optimised for a static base *worse* than the
    full-duration baseline on the rolling deck, 21 vs 19) does not hold for this arm, and the
    masses are not tuned towards it: at 23 degrees of roll the inertial forces are mostly a
    tilted gravity, so the static plan's main saving (delaying the boom lift, which shortens the
    time the links are held out against gravity) saves almost as much on the rolling deck, and
    the rail force (total mass x g sin phi), which dominates the cost, is the same for both plans
    because both keep the rail's window near the full duration. ``python -m training.plan
    --sensitivity`` gives the ordering against the arm's masses and layout (README).
    """
    if boom_zero not in ("up", "horizontal"):
        raise ValueError(f"boom_zero must be 'up' or 'horizontal', got {boom_zero!r}")
    m = arm_scale
    u = np.array((0.0, 0.0, 1.0) if boom_zero == "up" else (0.0, 1.0, 0.0))  # boom and forearm axis at q = 0
    boom_box, fore_box = np.where(u > 0, 1.2, 0.15), np.where(u > 0, 1.0, 0.12)  # box sizes, long along u
    links = [
        Link("carriage", None, "prismatic", axis=(0, 1, 0), pos=(0, 0, 0.2), mass=200.0,
             com=(0, 0, 0.2), inertia=_box(200.0, 1.0, 1.0, 0.4)),
        Link("turret", "carriage", "revolute", axis=(0, 0, 1), pos=(0, 0, 0.4), mass=80.0 * m,
             com=(0, 0, 0.25), inertia=_box(80.0 * m, 0.6, 0.6, 0.5)),
        Link("boom", "turret", "revolute", axis=(1, 0, 0), pos=(0, 0, 0.5), mass=50.0 * m,
             com=tuple(0.6 * u), inertia=_box(50.0 * m, *boom_box)),
        Link("forearm", "boom", "revolute", axis=(1, 0, 0), pos=tuple(1.2 * u), mass=30.0 * m,
             com=tuple(0.5 * u), inertia=_box(30.0 * m, *fore_box)),
    ]
    ship = BaseBody("ship", 96.0e3, _box(96.0e3, 20.4, 6.0, 3.0))  # the seed's "Erik Bye": 20.4 m, 96 t
    return build_model("SE3", links, base_body=ship, sites=[Site("end_effector", "forearm", pos=tuple(1.0 * u))],
                       dtype=dtype)
