"""Underwater vehicles and vehicle-manipulator systems with published parameters.

Every preset returns ``(model, hydro)``: a :class:`jaxvm.Model` on an SE(3) base (or ``base=``
another group) and its :class:`jaxvm.hydro.Hydro`. Frames: the inertial frame has z up (gravity
``(0, 0, -g)``), vehicle frames are x forward, y left, z up (ROS/UUV Simulator convention). The
Fossen/von Benzon parameters are published in NED/FRD axes (x forward, y starboard, z down): they
are converted with ``S = diag(1, -1, -1)`` on positions and ``diag(S, S)`` on 6x6 matrices, which
leaves diagonal coefficients unchanged. Only numbers are taken from the sources, never code.
``dtype``: float32 or float64, ``None`` for JAX's default float (float64 under
``jax_enable_x64``, float32 otherwise), for the model and its hydrodynamics alike.
"""

from __future__ import annotations

import numpy as np

from jaxvm import hydro
from jaxvm.model import BaseBody, Link, Site, build_model, spatial_inertia
from jaxvm.presets.space import rpy_matrix

_S3 = np.diag([1.0, -1.0, -1.0])
_S6 = np.diag([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def _frd(x):
    """NED/FRD (Fossen) vector or 6x6 matrix -> FLU."""
    x = np.asarray(x, float)
    return _S6 @ x @ _S6 if x.shape == (6, 6) else _S3 @ x


def _rz(a):
    return rpy_matrix(0.0, 0.0, a)


# -- REMUS 100 --------------------------------------------------------------------------------------
REMUS_RHO = 1026.0


def lamb_k_factors(a, b):
    """Lamb's k-factors of a prolate spheroid with semi-axes a > b (Lamb 1932, Art. 373; Fossen
    2021 sec. 8.4.2; MSS ``GNC/imlay61.m``): with ``e = sqrt(1 - (b/a)^2)``::

        alpha_0 = 2 (1 - e^2) / e^3 (1/2 ln((1 + e)/(1 - e)) - e)
        beta_0  = 1/e^2 - (1 - e^2) / (2 e^3) ln((1 + e)/(1 - e))
        k1 = alpha_0 / (2 - alpha_0),  k2 = beta_0 / (2 - beta_0),
        k' = e^4 (beta_0 - alpha_0) / ((2 - e^2) (2 e^2 - (2 - e^2)(beta_0 - alpha_0)))

    Returns ``(k1, k2, k')``: surge, sway/heave and pitch/yaw added-mass ratios.
    """
    e = np.sqrt(1 - (b / a) ** 2)
    log = np.log((1 + e) / (1 - e))
    alpha0 = 2 * (1 - e * e) / e ** 3 * (0.5 * log - e)
    beta0 = 1 / e ** 2 - (1 - e * e) / (2 * e ** 3) * log
    k1, k2 = alpha0 / (2 - alpha0), beta0 / (2 - beta0)
    kp = e ** 4 * (beta0 - alpha0) / ((2 - e * e) * (2 * e * e - (2 - e * e) * (beta0 - alpha0)))
    return k1, k2, kp


def remus100_parameters():
    """The numbers of Fossen's REMUS 100 model as the MSS toolbox has them (``VESSELS/remus100.m``
    with ``GNC/imlay61.m``; Fossen 2021, Handbook of Marine Craft Hydrodynamics and Motion
    Control, 2nd ed., sec. 8.4.2), in Fossen's FRD axes. Each number and its formula:

    * hull: a prolate spheroid, L = 1.6 m, diameter 0.19 m (a = L/2, b = 0.095 m), sea water
      rho = 1026 kg/m^3; mass ``m = 4/3 pi rho a b^2`` (31.03 kg), ``Ix = 2/5 m b^2``,
      ``Iy = Iz = 1/5 m (a^2 + b^2)`` about the CG; CG 0.02 m below the CO, CB at the CO, W = B
      with g = 9.81 (MSS takes g at Trondheim's latitude, 9.82);
    * added mass: ``diag(m k1, m k2, m k2, 0.3 Ix, k' Iy, k' Iy)`` with Lamb's k-factors
      (:func:`lamb_k_factors`: k1 = 0.0270, k2 = 0.949, k' = 0.851) and Fossen's r44 = 0.3;
    * linear damping from time constants and damping ratios: ``M_ii / T`` with T = 20 s in surge,
      sway and heave and ``T6 = 1 s`` in yaw (MSS; the Python Vehicle Simulator has 5 s),
      ``2 zeta omega M_ii`` with zeta = 0.3 in roll, 0.8 in pitch and ``omega = sqrt(W z_g /
      M_ii)``; MSS and the Python simulator scale the surge, sway (and there yaw) terms by
      ``exp(-3 U_r)``, which is not modelled (constant damping);
    * quadratic surge drag ``1/2 rho Cd pi b^2``, Cd = 0.42 (Allen et al. 2000);
    * thrust: the zero-speed thrust at 1525 rpm, ``rho D^4 K_T0 n^2`` (D = 0.14 m, K_T0 = 0.4566):
      116 N, without the thrust deduction (1 - t) = 0.9 of both sources (104.6 N).

    Not from Fossen's Python Vehicle Simulator ``vehicles/remus100.py``, which differs in
    ``beta_0`` (it divides by the logarithm, ``(1 - e^2) / (2 e^3 ln(...))``, giving k2 = 1.026,
    k' = 0.922) and in T_yaw = 5 s. Cross-flow drag, lift and the fins of both are not modelled.
    """
    rho, L, diam = REMUS_RHO, 1.6, 0.19
    a, b = L / 2, diam / 2
    m = 4 / 3 * np.pi * rho * a * b * b
    Ix, Iy = 2 / 5 * m * b * b, 1 / 5 * m * (a * a + b * b)
    r_bg = np.array([0.0, 0.0, 0.02])
    k1, k2, kp = lamb_k_factors(a, b)
    MA = np.diag([m * k1, m * k2, m * k2, 0.3 * Ix, kp * Iy, kp * Iy])
    MRB = np.asarray(spatial_inertia(m, r_bg, np.diag([Ix, Iy, Iy])), float)
    M = MRB + MA
    W = m * 9.81
    w_roll = np.sqrt(W * r_bg[2] / M[3, 3])
    w_pitch = np.sqrt(W * r_bg[2] / M[4, 4])
    D_lin = np.array([M[0, 0] / 20, M[1, 1] / 20, M[2, 2] / 20, M[3, 3] * 2 * 0.3 * w_roll,
                      M[4, 4] * 2 * 0.8 * w_pitch, M[5, 5] / 1.0])
    D_quad = np.zeros(6)
    D_quad[0] = 0.5 * rho * 0.42 * np.pi * b * b
    # propeller thrust at n = +-1525 rpm and zero speed: rho D^4 K_T0 |n| n (D = 0.14 m, K_T0 = 0.4566)
    thrust = rho * 0.14 ** 4 * 0.4566 * (1525 / 60) ** 2
    return dict(m=m, Ix=Ix, Iy=Iy, Iz=Iy, r_bg=r_bg, r_bb=np.zeros(3), MA=MA, D_lin=D_lin, D_quad=D_quad,
                volume=m / rho, rho=rho, thrust=thrust, L=L, diam=diam, w_roll=w_roll, w_pitch=w_pitch,
                k=(k1, k2, kp))


def remus100(dtype=None, base: str = "SE3", munk: bool = True):
    """REMUS 100 AUV with the numbers of Fossen's MSS model (:func:`remus100_parameters`):
    neutrally buoyant, CG below CB, one propeller along x limited to the zero-speed thrust at
    1525 rpm (about +-116 N). Fins, lift and cross-flow drag are not modelled (only the linear
    and surge-quadratic damping).

    ``munk``: keep the Munk moments of the added mass (``True``, Kirchhoff's full C_A, eq. 2.57)
    or remove those in pitch and yaw as MSS ``remus100.m`` and the Python Vehicle Simulator do
    (``False``; :class:`jaxvm.hydro.BodyHydro` ``munk_removed``). A hull with Munk moments and
    no fins or body lift to oppose them is far more unstable in pitch and yaw: at u = 1.5 m/s
    with w = 0.1 m/s the pitch moment ``(m k2 - m k1) u w`` is 4.29 N m with them, 0 N m with
    MSS's zeroing and 0.13 N m (``m k1 u w``) with the Python simulator's, which zeroes one side
    of the pair only.
    """
    p = remus100_parameters()
    body = BaseBody("remus100", p["m"], np.diag([p["Ix"], p["Iy"], p["Iz"]]), com=_frd(p["r_bg"]))
    model = build_model(base, [], base_body=body, gravity=(0, 0, -9.81), dtype=dtype)
    th = hydro.Thrusters(np.array([[1.0], [0], [0], [0], [0], [0]]), [-p["thrust"]], [p["thrust"]])
    bh = hydro.BodyHydro(added_mass=_frd(p["MA"]), volume=p["volume"], cob=_frd(p["r_bb"]),
                         drag_linear=p["D_lin"], drag_quadratic=p["D_quad"],
                         munk_removed=(0.0, 0.0, 0.0) if munk else (0.0, 1.0, 1.0))
    return model, hydro.build(model, {"remus100": bh}, density=p["rho"], thrusters=th, dtype=model.inertia.dtype)


PRESTERO_RHO, PRESTERO_G = 1030.0, 9.81

PRESTERO_COEFFICIENTS = {
    # Prestero (2001), Table A.4: CG wrt the origin at the CB (m); inertia about the CB (kg m^2)
    "xg": 0.0, "yg": 0.0, "zg": 1.96e-2, "Ixx": 1.77e-1, "Iyy": 3.45, "Izz": 3.45,
    # measured weight and buoyancy (N)
    "W": 2.99e2, "B": 3.08e2,
    # axial drag (kg/m)
    "Xuu": -1.62,
    # Table C.2: cross-flow drag
    "Yvv": -1.31e3, "Yrr": 6.32e-1, "Zww": -1.31e2, "Zqq": -6.32e-1, "Mww": 3.18, "Mqq": -1.88e2,
    "Nvv": -3.18, "Nrr": -9.40e1,
    # Table C.3: rolling resistance
    "Kpp": -1.30e-1,
    # Table C.5: added mass
    "Xudot": -9.30e-1, "Yvdot": -3.55e1, "Yrdot": 1.93, "Zwdot": -3.55e1, "Zqdot": -1.93, "Kpdot": -7.04e-2,
    "Mwdot": -1.93, "Mqdot": -4.88, "Nvdot": 1.93, "Nrdot": -4.88,
    # Table C.6 and C.8: added-mass cross terms (they follow from Table C.5, Kirchhoff)
    "Xwq": -3.55e1, "Xqq": -1.93, "Xvr": 3.55e1, "Xrr": -1.93, "Yura": -9.30e-1, "Ywp": 3.55e1, "Ypq": 1.93,
    "Zuqa": 9.30e-1, "Zvp": -3.55e1, "Zrp": 1.93, "Muqa": 1.93, "Muwa": 3.46e1, "Mvp": -1.93, "Mrp": 4.86,
    "Nuva": -3.46e1, "Nura": 1.93, "Nwp": -1.93, "Npq": -4.86,
    # Table C.9: propeller thrust and torque at the 1.5 m/s trim (N, N m)
    "Xprop": 3.86, "Kprop": -5.43e-1,
}
"""Prestero, T. (2001), *Verification of a six-degree of freedom simulation model for the REMUS
autonomous underwater vehicle*, MSc thesis, MIT/WHOI: the published coefficients (Tables A.4,
C.2, C.3, C.5, C.6, C.8, C.9 and the axial drag), Fossen's sign convention and FRD body axes
with the origin at the centre of buoyancy. ``Yvv`` is printed as -1.31e3 while ``Zww`` of the
axisymmetric hull is -1.31e2; the preset uses the numbers as printed."""


def remus100_prestero(dtype=None, base: str = "SE3"):
    """REMUS 100 with Prestero's (2001) published coefficients (:data:`PRESTERO_COEFFICIENTS`).

    Mass ``W / g`` (30.48 kg) with the CG at (0, 0, 0.0196) m below the CB (Table A.4) and the
    measured buoyancy B = 308 N (9 N positive) at the body origin (the CB); inertia diag(Ixx,
    Iyy, Izz) about the CB; the full 6x6 added mass of Table C.5 (with its Yrdot = Nvdot and
    Zqdot = Mwdot couplings), whose Kirchhoff Coriolis terms are Tables C.6 and C.8 (the test
    checks them); quadratic damping ``-X_uu, -Y_vv, ...`` on ``|V| V`` with the cross terms
    Y_rr, Z_qq, M_ww, N_vv of Table C.2 and K_pp of Table C.3; one propeller along x with the
    roll torque ratio Kprop / Xprop of Table C.9, limited to the trim thrust +-3.86 N. Not
    modelled: body lift (Table C.4), the fins (Table C.10) and the lift parts of the combined
    coefficients (Table B.1), so the Munk moment of the added mass acts unopposed.
    """
    c = PRESTERO_COEFFICIENTS
    m = c["W"] / PRESTERO_G
    body = BaseBody("remus100", m, np.diag([c["Ixx"], c["Iyy"], c["Izz"]]),
                    com=_frd([c["xg"], c["yg"], c["zg"]]))
    model = build_model(base, [], base_body=body, gravity=(0, 0, -PRESTERO_G), dtype=dtype)
    MA = -np.array([[c["Xudot"], 0, 0, 0, 0, 0],
                    [0, c["Yvdot"], 0, 0, 0, c["Yrdot"]],
                    [0, 0, c["Zwdot"], 0, c["Zqdot"], 0],
                    [0, 0, 0, c["Kpdot"], 0, 0],
                    [0, 0, c["Mwdot"], 0, c["Mqdot"], 0],
                    [0, c["Nvdot"], 0, 0, 0, c["Nrdot"]]])
    Dq = -np.array([[c["Xuu"], 0, 0, 0, 0, 0],
                    [0, c["Yvv"], 0, 0, 0, c["Yrr"]],
                    [0, 0, c["Zww"], 0, c["Zqq"], 0],
                    [0, 0, 0, c["Kpp"], 0, 0],
                    [0, 0, c["Mww"], 0, c["Mqq"], 0],
                    [0, c["Nvv"], 0, 0, 0, c["Nrr"]]])
    th = hydro.Thrusters((_S6 @ np.array([1.0, 0, 0, c["Kprop"] / c["Xprop"], 0, 0]))[:, None],
                         [-c["Xprop"]], [c["Xprop"]])
    bh = hydro.BodyHydro(added_mass=_frd(MA), volume=c["B"] / (PRESTERO_RHO * PRESTERO_G),
                         drag_quadratic=_frd(Dq))
    return model, hydro.build(model, {"remus100": bh}, density=PRESTERO_RHO, thrusters=th,
                              dtype=model.inertia.dtype)


# -- BlueROV2 Heavy ---------------------------------------------------------------------------------
def _bluerov2_vehicle():
    """von Benzon, Sorensen, Uth, Ouerdane, Boneh, Eriksen (2022), "An Open-Source Benchmark
    Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10(12), 1898, Table A1:
    m = 13.5 kg, V = 0.0134 m^3 (fresh water rho = 1000, g = 9.82), I = diag(0.26, 0.23, 0.37),
    CG at the CO, CB 0.01 m above it; added mass diag(6.36, 7.12, 18.68, 0.189, 0.135, 0.222);
    linear damping diag(13.7, 0, 33.0, 0, 0.8, 0); quadratic diag(141, 217, 190, 1.19, 0.47, 1.5).
    Thrusters (heavy frame, their eq. 14 geometry): horizontal T1-T4 at Rz(a)(0.156, 0.111, 0.085),
    a = 0, 5.05, 1.91, pi, thrust along Rz(b)(1, -1, 0)/sqrt2, b = 0, pi/2, 3pi/2, pi; vertical T5-T8
    at Rz(c)(0.120, 0.218, 0), c = 0, 4.15, 1.01, pi, thrust along -z (NED, i.e. up). Limits:
    Blue Robotics T200 at 16 V, 5.25 kgf forward, 4.1 kgf reverse.
    """
    s2 = 1 / np.sqrt(2)
    pos = [_rz(a) @ np.array([0.156, 0.111, 0.085]) for a in (0.0, 5.05, 1.91, np.pi)]
    dirs = [_rz(b) @ np.array([s2, -s2, 0.0]) for b in (0.0, np.pi / 2, 3 * np.pi / 2, np.pi)]
    pos += [_rz(c) @ np.array([0.120, 0.218, 0.0]) for c in (0.0, 4.15, 1.01, np.pi)]
    dirs += [np.array([0.0, 0.0, -1.0])] * 4
    th = hydro.Thrusters.from_geometry([_frd(r) for r in pos], [_frd(d) for d in dirs],
                                       -4.1 * 9.80665, 5.25 * 9.80665)
    body = BaseBody("bluerov2", 13.5, np.diag([0.26, 0.23, 0.37]))
    bh = hydro.BodyHydro(added_mass=[6.36, 7.12, 18.68, 0.189, 0.135, 0.222], volume=0.0134,
                         cob=_frd([0.0, 0.0, -0.01]), drag_linear=[13.7, 0.0, 33.0, 0.0, 0.8, 0.0],
                         drag_quadratic=[141.0, 217.0, 190.0, 1.19, 0.47, 1.5])
    return body, bh, th


BLUEROV2_RHO, BLUEROV2_G = 1000.0, 9.82


def bluerov2_heavy(dtype=None, base: str = "SE3"):
    """BlueROV2 Heavy (von Benzon et al. 2022, see :func:`_bluerov2_vehicle`), 8 thrusters."""
    body, bh, th = _bluerov2_vehicle()
    model = build_model(base, [], base_body=body, gravity=(0, 0, -BLUEROV2_G), dtype=dtype)
    return model, hydro.build(model, {body.name: bh}, density=BLUEROV2_RHO, thrusters=th, dtype=model.inertia.dtype)


# -- RexROV -----------------------------------------------------------------------------------------
REXROV_ADDED_MASS = np.array([
    [779.79, -6.8773, -103.32, 8.5426, -165.54, -7.8033],
    [-6.8773, 1222, 51.29, 409.44, -5.8488, 62.726],
    [-103.32, 51.29, 3659.9, 6.1112, -386.42, 10.774],
    [8.5426, 409.44, 6.1112, 534.9, -10.027, 21.019],
    [-165.54, -5.8488, -386.42, -10.027, 842.69, -1.1162],
    [-7.8033, 62.726, 10.775, 21.019, -1.1162, 224.32]])
"""UUV Simulator ``rexrov.gazebo.xacro`` (from Berg 2012, p. 28); its (3,6)/(6,3) entries differ
in the last digit (10.774 / 10.775); the presets use its symmetric part."""


def _rexrov_vehicle():
    """UUV Simulator's RexROV (uuv_descriptions ``rexrov_base.xacro``, ``rexrov.gazebo.xacro``,
    ``rexrov_actuators.xacro``; based on the SF 30k ROV of Berg 2012 and Dukan 2014): mass
    1862.87 kg, inertia (ixx 525.39, ixy 1.44, ixz 33.41, iyy 794.20, iyz 2.6, izz 691.23) at the
    origin, volume 1.83826 m^3, CB (0, 0, 0.3), the full 6x6 added mass above, linear damping
    (74.82, 69.48, 728.4, 268.8, 309.77, 105), quadratic (748.22, 992.53, 1821.01, 672, 774.44,
    523.27) (the xacro's negative Fossen coefficients, here as positive magnitudes), sea water
    1028 kg/m^3 (UUV Simulator default); 8 thrusters along the x axes of the xacro's thruster
    frames, +-2000 N (``max_thrust`` of its thruster manager).
    """
    J = np.array([[525.39, 1.44, 33.41], [1.44, 794.20, 2.6], [33.41, 2.6, 691.23]])
    body = BaseBody("rexrov", 1862.87, J)
    d2r = np.pi / 180
    frames = [((-0.890895, 0.334385, 0.528822), (0, -74.53, -53.21)),
              ((-0.890895, -0.334385, 0.528822), (0, -74.53, 53.21)),
              ((0.890895, 0.334385, 0.528822), (0, -105.47, 53.21)),
              ((0.890895, -0.334385, 0.528822), (0, -105.47, -53.21)),
              ((-0.412125, 0.505415, 0.129), (0, 0, 45)),
              ((-0.412125, -0.505415, 0.129), (0, 0, -45)),
              ((0.412125, 0.505415, 0.129), (0, 0, 135)),
              ((0.412125, -0.505415, 0.129), (0, 0, -135))]
    pos = [p for p, _ in frames]
    dirs = [rpy_matrix(*(d2r * np.asarray(rpy)))[:, 0] for _, rpy in frames]
    th = hydro.Thrusters.from_geometry(pos, dirs, -2000.0, 2000.0)
    A = 0.5 * (REXROV_ADDED_MASS + REXROV_ADDED_MASS.T)
    bh = hydro.BodyHydro(added_mass=A, volume=1.83826, cob=(0.0, 0.0, 0.3),
                         drag_linear=[74.82, 69.48, 728.4, 268.8, 309.77, 105.0],
                         drag_quadratic=[748.22, 992.53, 1821.01, 672.0, 774.44, 523.27])
    return body, bh, th


REXROV_RHO = 1028.0


def rexrov(dtype=None, base: str = "SE3"):
    """RexROV work-class ROV of the UUV Simulator (see :func:`_rexrov_vehicle`)."""
    body, bh, th = _rexrov_vehicle()
    model = build_model(base, [], base_body=body, gravity=(0, 0, -9.81), dtype=dtype)
    return model, hydro.build(model, {body.name: bh}, density=REXROV_RHO, thrusters=th, dtype=model.inertia.dtype)


# -- arms -----------------------------------------------------------------------------------------
def _cylinder_links(specs, mount, radius, rho, prefix):
    """Serial links, each a solid cylinder along its own x axis from its joint: specs are
    (joint axis, length, mass); link k+1's joint sits at the end of link k."""
    links, hyd = [], {}
    parent, pos = None, tuple(mount)
    for k, (axis, length, mass) in enumerate(specs):
        name = f"{prefix}{k + 1}"
        Jc = np.diag([mass * radius ** 2 / 2, mass * (3 * radius ** 2 + length ** 2) / 12,
                      mass * (3 * radius ** 2 + length ** 2) / 12])
        links.append(Link(name, parent, "revolute", axis=axis, pos=pos, mass=mass, inertia=Jc,
                          com=(length / 2, 0.0, 0.0)))
        hyd[name] = hydro.cylinder(radius, length, axis=0, center=(length / 2, 0.0, 0.0), density=rho)
        parent, pos = name, (length, 0.0, 0.0)
    site = Site("end_effector", parent, pos=pos)
    return links, hyd, site


def bluerov2_alpha5(dtype=None):
    """BlueROV2 Heavy (von Benzon et al. 2022) with a light 4-DoF arm like the Reach Alpha 5.

    The arm follows the Reach Robotics Alpha 5 datasheet in its gross numbers (4 rotary joints
    + jaw: base yaw, shoulder and elbow pitch, wrist roll; about 1.2 kg in air, 0.4 m reach,
    40 mm body diameter); the split of mass and length between the links is ours (an
    assumption, not published data). It is mounted under the bow, (0.2, 0, -0.12) m. Each link
    is a 20 mm radius cylinder with strip-theory added mass, buoyancy and cross-flow drag
    (:func:`jaxvm.hydro.cylinder`); joint torques are limited to +-10 N m (assumed).
    """
    body, bh, th = _bluerov2_vehicle()
    specs = [((0, 0, 1), 0.05, 0.25), ((0, 1, 0), 0.15, 0.35), ((0, 1, 0), 0.14, 0.35), ((1, 0, 0), 0.06, 0.25)]
    links, hyd, site = _cylinder_links(specs, (0.2, 0.0, -0.12), 0.02, BLUEROV2_RHO, "alpha_link")
    model = build_model("SE3", links, base_body=body, sites=[site], gravity=(0, 0, -BLUEROV2_G), dtype=dtype)
    hyd[body.name] = bh
    return model, hydro.build(model, hyd, density=BLUEROV2_RHO, thrusters=th, joint_limit=10.0,
                              dtype=model.inertia.dtype)


def rexrov_arm6(dtype=None):
    """RexROV (UUV Simulator) with a 6-DoF hydraulic work-class arm like the Schilling TITAN 4.

    Gross numbers from the TITAN 4 datasheet (6 DoF + gripper, about 100 kg in air, 1.9 m
    reach); the link split is ours (base yaw, shoulder, elbow and wrist pitch, wrist yaw, wrist
    roll; masses 20, 25, 20, 12, 10, 8 kg; lengths 0.2, 0.7, 0.6, 0.15, 0.1, 0.15 m; 60 mm radius
    cylinders). Mounted at the front under the frame, (1.3, 0, -0.5) m; joint torques +-1000 N m
    (assumed).
    """
    body, bh, th = _rexrov_vehicle()
    specs = [((0, 0, 1), 0.2, 20.0), ((0, 1, 0), 0.7, 25.0), ((0, 1, 0), 0.6, 20.0),
             ((0, 1, 0), 0.15, 12.0), ((0, 0, 1), 0.1, 10.0), ((1, 0, 0), 0.15, 8.0)]
    links, hyd, site = _cylinder_links(specs, (1.3, 0.0, -0.5), 0.06, REXROV_RHO, "arm_link")
    model = build_model("SE3", links, base_body=body, sites=[site], gravity=(0, 0, -9.81), dtype=dtype)
    hyd[body.name] = bh
    return model, hydro.build(model, hyd, density=REXROV_RHO, thrusters=th, joint_limit=1000.0,
                              dtype=model.inertia.dtype)
