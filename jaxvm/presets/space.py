"""Spacecraft-manipulator presets (zero gravity, SE3 base).

Each takes ``dtype``: float32 or float64, ``None`` for JAX's default float (float64 under
``jax_enable_x64``, float32 otherwise).
"""

from __future__ import annotations

import numpy as np

from jaxvm.model import BaseBody, Link, Model, Site, build_model, composite_inertia


def rpy_matrix(r, p, y):
    """URDF's roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def sc_3dof(dtype=None) -> Model:
    """SPART's ``SC_3DoF``: a 100 kg spacecraft (I = 9.3 I3 kg m^2) with a 3-joint arm.

    Source: SPART, the SPAcecraft Robotics Toolkit (Virgili-Llop, Drew, Zappulla and Romano,
    Naval Postgraduate School), ``Utilities/URDF_Models/SC_3DoF.urdf``. Its fixed 5 kg
    ``Link_0`` mast is welded into the spacecraft body; the arm links are 5, 10 and 10 kg;
    joint 1 about z, joints 2 and 3 about x; the end effector sits 0.75 m along Link_3.
    """
    # the mast's frame is 0.375 m above the spacecraft's, its CoM 0.125 m above its frame
    base = composite_inertia([(100.0, (0, 0, 0), 9.3 * np.eye(3)), (5.0, (0, 0, 0.375 + 0.125), 0.05 * np.eye(3))])
    links = [
        Link("Link_1", None, "revolute", axis=(0, 0, 1), pos=(0, 0, 0.625), mass=5.0,
             com=(0, 0, 0.1), inertia=0.05 * np.eye(3)),
        Link("Link_2", "Link_1", "revolute", axis=(1, 0, 0), pos=(0, 0, 0.2), mass=10.0,
             com=(0, 0, 0.375), inertia=0.1 * np.eye(3)),
        Link("Link_3", "Link_2", "revolute", axis=(1, 0, 0), pos=(0, 0, 0.75), mass=10.0,
             com=(0, 0, 0.375), inertia=0.1 * np.eye(3)),
    ]
    return build_model("SE3", links, base_body=BaseBody("Spacecraft", *base[:1], com=base[1], inertia=base[2]),
                       sites=[Site("end_effector", "Link_3", pos=(0, 0, 0.75))], gravity=(0, 0, 0), dtype=dtype)


# KUKA LBR iiwa link inertias and joint placements from the lbr_iiwa URDF (R. Krug and
# T. Stoyanov, AASS Orebro University, BSD licence; as shipped with the Bullet Physics SDK and SPART).
_IIWA = [  # (name, origin xyz, origin rpy, mass, com, diag inertia)
    ("iiwa_link_1", (0, 0, 0.1575), (0, 0, 0), 4.0, (0, -0.03, 0.12), (0.1, 0.09, 0.02)),
    ("iiwa_link_2", (0, 0, 0.2025), (np.pi / 2, 0, np.pi), 4.0, (0.0003, 0.059, 0.042), (0.05, 0.018, 0.044)),
    ("iiwa_link_3", (0, 0.2045, 0), (np.pi / 2, 0, np.pi), 3.0, (0, 0.03, 0.13), (0.08, 0.075, 0.01)),
    ("iiwa_link_4", (0, 0, 0.2155), (np.pi / 2, 0, 0), 2.7, (0, 0.067, 0.034), (0.03, 0.01, 0.029)),
    ("iiwa_link_5", (0, 0.1845, 0), (-np.pi / 2, np.pi, 0), 1.7, (0.0001, 0.021, 0.076), (0.02, 0.018, 0.005)),
    ("iiwa_link_6", (0, 0, 0.2155), (np.pi / 2, 0, 0), 1.8, (0, 0.0006, 0.0004), (0.005, 0.0036, 0.0047)),
    ("iiwa_link_7", (0, 0.081, 0), (-np.pi / 2, np.pi, 0), 0.3, (0, 0, 0.02), (0.001, 0.001, 0.001)),
]


def satellite_iiwa7(dtype=None) -> Model:
    """A 7-DoF KUKA LBR iiwa arm (about 17.5 kg) on a 200 kg satellite.

    Arm: the lbr_iiwa URDF's link masses, centres of mass, inertias and joint placements (see
    ``_IIWA``); every joint about its local z axis. Satellite: a 1.2 m cube of 200 kg
    (I = 200 * 1.2^2 / 6 = 48 kg m^2 about each axis), our choice; the arm's base flange is at
    the centre of the top face. The end effector is 0.126 m beyond the flange of link 7.
    """
    links = []
    parent = None
    for k, (name, xyz, rpy, mass, com, diag) in enumerate(_IIWA):
        pos = np.array(xyz, float) + (np.array([0, 0, 0.6]) if k == 0 else 0.0)
        links.append(Link(name, parent, "revolute", axis=(0, 0, 1), pos=pos, rot=rpy_matrix(*rpy), mass=mass,
                          com=com, inertia=np.diag(diag)))
        parent = name
    base = BaseBody("satellite", 200.0, 48.0 * np.eye(3))
    return build_model("SE3", links, base_body=base, sites=[Site("end_effector", "iiwa_link_7", pos=(0, 0, 0.126))],
                       gravity=(0, 0, 0), dtype=dtype)
