"""jaxvm.mjcf: loading (path, string, include, URDF, MjModel), export round trips, state
conversion, clear errors, sites through welded bodies and the joint ``ref`` attribute; every
geometric claim is checked against MuJoCo's own kinematics (xpos, site_xmat, mj_objectVelocity).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxvm
from jaxvm import mjcf
from tests.helpers import random_inertia, random_rotation
from tests.test_mujoco import B, maxabs, mj_forward, random_mj_state, random_mjcf, report

F64 = jnp.float64


def model_with_sites(rng, base, parents=(None, 0, 1, 0), prismatic=(1,)):
    """tests.helpers.random_model plus sites on the base and on two links."""
    links = []
    for k, par in enumerate(parents):
        mass = rng.uniform(0.5, 2.0)
        links.append(jaxvm.Link(
            name=f"link{k}", parent=None if par is None else f"link{par}",
            joint="prismatic" if k in prismatic else "revolute", axis=rng.normal(size=3), mass=mass,
            inertia=random_inertia(rng, mass), pos=rng.normal(size=3) * 0.3, rot=random_rotation(rng),
            anchor=rng.normal(size=3) * 0.1, com=rng.normal(size=3) * 0.1))
    base_body = jaxvm.BaseBody("vehicle", 8.0, random_inertia(rng, 8.0), com=rng.normal(size=3) * 0.1)
    base_name = "world" if base == "fixed" else "vehicle"
    sites = [jaxvm.Site("s_base", base_name, rng.normal(size=3) * 0.1, random_rotation(rng)),
             jaxvm.Site("s_tip", f"link{len(parents) - 2}", rng.normal(size=3) * 0.1, random_rotation(rng)),
             jaxvm.Site("s_side", f"link{len(parents) - 1}", rng.normal(size=3) * 0.1, random_rotation(rng))]
    if base == "fixed":
        base_body = jaxvm.BaseBody("world")
    return jaxvm.build_model(base, links, base_body=base_body, sites=sites, dtype=F64)


def random_subgroup_mj_state(rng, base, mj):
    """Random (qpos, qvel) of the to_mjcf model of a base group."""
    qpos, qvel = rng.normal(size=mj.nq), rng.normal(size=mj.nv)
    if base in ("SE3", "SO3"):
        i = 3 if base == "SE3" else 0
        q = rng.normal(size=4)
        qpos[i:i + 4] = q / np.linalg.norm(q)
    return qpos, qvel


def assert_poses_match_mujoco(model, state, mj, d, atol=1e-12):
    """World poses of every jaxvm body against MuJoCo's xpos/xmat (matched by name)."""
    R, p = jaxvm.world_link_poses(model, state)
    checked = 0
    for i, name in enumerate(model.body_names):
        b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0 or (i == 0 and model.base == "fixed"):
            continue
        np.testing.assert_allclose(np.asarray(p[i]), d.xpos[b], atol=atol, err_msg=name)
        np.testing.assert_allclose(np.asarray(R[i]).ravel(), d.xmat[b], atol=atol, err_msg=name)
        checked += 1
    assert checked >= model.n
    return max(maxabs(p[i], d.xpos[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, nm)])
               for i, nm in enumerate(model.body_names) if mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, nm) >= 0)


# -- loading -------------------------------------------------------------------------------------
ARM_BODY = """<mujoco>
  <body name="upper" pos="0.1 0.2 0.3" quat="0.9 0.1 -0.3 0.2">
    <joint name="shoulder" type="hinge" axis="0.3 -1 0.2" pos="0.01 0.02 -0.03"/>
    <inertial pos="0.05 0 0.1" mass="1.3" fullinertia="0.05 0.04 0.03 0.002 -0.001 0.003"/>
    <body name="lower" pos="0 0 0.4" euler="0.2 0.1 -0.4">
      <joint name="slider" type="slide" axis="1 1 0"/>
      <inertial pos="0 0.02 0.1" mass="0.7" diaginertia="0.01 0.02 0.015"/>
      <body name="hand" pos="0.1 0 0.2">
        <joint name="wrist" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.03" density="800"/>
        <site name="grip" pos="0 0 0.12"/>
      </body>
    </body>
  </body>
</mujoco>
"""


def robot_xml(arm):
    return f"""<mujoco model="vehicle">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="hull" pos="1 2 3">
      <freejoint/>
      <geom type="box" size="0.5 0.3 0.2"/>
      {arm}
    </body>
  </worldbody>
</mujoco>"""


def _same_model(a, b, atol=0.0):
    assert (a.base, a.parent, a.joint_types, a.body_names, a.site_names, a.site_body) == \
        (b.base, b.parent, b.joint_types, b.body_names, b.site_names, b.site_body)
    for field in ("inertia", "joint_twist", "joint_axis", "joint_anchor", "offset_rot", "offset_pos",
                  "site_rot", "site_pos", "gravity"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=atol, err_msg=field)


def test_from_mjcf_path_string_include_and_mjmodel(tmp_path):
    (tmp_path / "arm.xml").write_text(ARM_BODY)
    (tmp_path / "robot.xml").write_text(robot_xml('<include file="arm.xml"/>'))
    inner = ARM_BODY.split("<mujoco>")[1].split("</mujoco>")[0]
    text = robot_xml(inner)
    from_path = jaxvm.from_mjcf(str(tmp_path / "robot.xml"), dtype=F64)
    from_pathlib = jaxvm.from_mjcf(tmp_path / "robot.xml", dtype=F64)
    from_text = jaxvm.from_mjcf(text, dtype=F64)
    from_mj = jaxvm.from_mjcf(mujoco.MjModel.from_xml_string(text), dtype=F64)
    assert from_text.base == "SE3" and from_text.n == 3
    assert from_text.body_names == ("hull", "upper", "lower", "hand")
    assert from_text.site_names == ("grip",)
    for other in (from_path, from_pathlib, from_mj):
        _same_model(from_text, other)
    assert jaxvm.from_mjcf(text).inertia.dtype == jnp.float64  # JAX's default float (x64 is on here)
    with pytest.raises(FileNotFoundError, match="nowhere.xml"):
        jaxvm.from_mjcf(str(tmp_path / "nowhere.xml"))
    # and it is the same system as MuJoCo's
    mj = mujoco.MjModel.from_xml_string(text)
    rng = np.random.default_rng(0)
    qpos, qvel = random_mj_state(rng, mj)
    d, M_mj = mj_forward(mj, qpos, qvel)
    M, bias = mjcf.to_mujoco_dynamics(from_text, mjcf.from_mujoco_state(from_text, qpos, qvel, dtype=F64))
    np.testing.assert_allclose(M, M_mj, atol=1e-12)
    np.testing.assert_allclose(bias, d.qfrc_bias, atol=1e-11)


def test_dtype_follows_jax_and_agrees_with_mujoco_to_1e12():
    """Issue 20.4: no dtype = JAX's default float; float32 asked for is kept; x64 models match
    MuJoCo's M (mj_fullM) to 1e-12 and its bias forces to 1e-12 of their largest entry."""
    text = robot_xml(ARM_BODY.split("<mujoco>")[1].split("</mujoco>")[0])
    model = jaxvm.from_mjcf(text)
    assert all(leaf.dtype == jnp.float64 for leaf in jax.tree_util.tree_leaves(model))
    assert jaxvm.from_mjcf(text, dtype=jnp.float32).inertia.dtype == jnp.float32
    with jax.enable_x64(False):
        assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(jaxvm.from_mjcf(text)))
    mj = mujoco.MjModel.from_xml_string(text)
    rng = np.random.default_rng(7)
    for _ in range(3):
        qpos, qvel = random_mj_state(rng, mj)
        d, M_mj = mj_forward(mj, qpos, qvel)
        M, bias = mjcf.to_mujoco_dynamics(model, mjcf.from_mujoco_state(model, qpos, qvel))
        report("from_mjcf default dtype vs MuJoCo", M=maxabs(M, M_mj), bias=maxabs(bias, d.qfrc_bias))
        np.testing.assert_allclose(M, M_mj, rtol=0, atol=1e-12)
        np.testing.assert_allclose(bias, d.qfrc_bias, rtol=0, atol=1e-12 * np.abs(d.qfrc_bias).max())


@pytest.mark.parametrize("dtype", [jnp.int32, np.int64, bool, jnp.complex64, jnp.float16, "no-such-dtype"])
def test_non_float_dtype_is_an_error(dtype):
    with pytest.raises(ValueError, match="from_mjcf: dtype must be float32 or float64"):
        jaxvm.from_mjcf(robot_xml(""), dtype=dtype)


@pytest.mark.parametrize("xml, pattern", [
    ("<robot><foo/></robot>", "has no bodies"),
    ('<robot name="empty"/>', "has no bodies"),
    ("<mujoco/>", "has no bodies"),
    ('<mujoco><worldbody><geom type="plane" size="1 1 1"/></worldbody></mujoco>', "has no bodies"),
    ('<mujoco><worldbody><body name="pillar"><geom type="box" size="1 1 1"/></body></worldbody></mujoco>',
     "has no joints"),
])
def test_a_document_without_bodies_or_joints_is_an_error(xml, pattern):
    mujoco.MjModel.from_xml_string(xml)  # MuJoCo compiles it
    with pytest.raises(ValueError, match="the XML string " + pattern):
        jaxvm.from_mjcf(xml)


def test_welded_inertia_keeps_the_triangle_bound():
    """A body exactly on MuJoCo's bound A + B = C (a thin disk), far from its frame's origin and
    welded to another: MuJoCo accepts it, and so does from_mjcf (no cancellation of m c^ c^)."""
    disk = 'mass="50" diaginertia="1e-5 1e-5 2e-5"'
    xml = f"""<mujoco><worldbody><body name="hull"><freejoint/><inertial pos="0 0 0" mass="5" diaginertia="1 1 1"/>
      <body name="arm" pos="0.1 0 0"><joint type="hinge"/>
        <inertial pos="30 -20 10" quat="0.3 0.5 0.2 0.7" {disk}/>
        <body name="tool" pos="30 -20 10.001"><inertial pos="0 0 0" quat="0.6 0.1 0.7 0.2" {disk}/></body>
      </body></body></worldbody></mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    model = jaxvm.from_mjcf(mj)  # through the spatial inertia about the origin: A + B - C = -6e-8 (A + B + C)
    qpos, qvel = random_mj_state(np.random.default_rng(3), mj)
    _, M_mj = mj_forward(mj, qpos, qvel)
    M, _ = mjcf.to_mujoco_dynamics(model, mjcf.from_mujoco_state(model, qpos, qvel))
    np.testing.assert_allclose(M, M_mj, rtol=0, atol=1e-12 * np.abs(M_mj).max())


URDF = """<?xml version="1.0"?>
<robot name="arm">
  {mujoco_tag}
  <link name="base_link">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="3.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/><child link="upper"/>
    <origin xyz="0.1 0.0 0.2" rpy="0.3 -0.2 0.5"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-2" upper="2" effort="10" velocity="3"/>
  </joint>
  <link name="upper">
    <inertial><origin xyz="0.02 0.1 0.15" rpy="0.1 0.2 0.3"/><mass value="1.5"/>
      <inertia ixx="0.03" ixy="0.002" ixz="-0.001" iyy="0.025" iyz="0.003" izz="0.01"/></inertial>
  </link>
  <joint name="slider" type="prismatic">
    <parent link="upper"/><child link="forearm"/>
    <origin xyz="0 0.05 0.3" rpy="0 0.4 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="0.2" effort="10" velocity="1"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0.1 0 0.02" rpy="0 0 0"/><mass value="0.8"/>
      <inertia ixx="0.004" ixy="0.0005" ixz="0" iyy="0.006" iyz="0" izz="0.005"/></inertial>
  </link>
  <joint name="wrist" type="continuous">
    <parent link="forearm"/><child link="hand"/>
    <origin xyz="0.2 0 0" rpy="0 0 0.7"/><axis xyz="0 0 1"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0 0 0.03" rpy="0 0 0"/><mass value="0.4"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.0015"/></inertial>
  </link>
  <joint name="tool_mount" type="fixed">
    <parent link="hand"/><child link="tool"/>
    <origin xyz="0 0 0.08" rpy="0 0.5 0"/>
  </joint>
  <link name="tool">
    <inertial><origin xyz="0.01 0 0.02" rpy="0 0 0"/><mass value="0.3"/>
      <inertia ixx="0.0008" ixy="0.0001" ixz="0" iyy="0.0009" iyz="0" izz="0.0004"/></inertial>
  </link>
</robot>
"""


def test_urdf_is_a_fixed_base_arm(tmp_path):
    """MuJoCo's URDF import has no free joint: the root link is welded to the world (and, with
    URDF's default fusestatic, fused into it); the fixed joint's tool is fused into the hand."""
    path = tmp_path / "arm.urdf"
    path.write_text(URDF.format(mujoco_tag=""))
    model = jaxvm.from_mjcf(str(path), dtype=F64)
    mj = mujoco.MjModel.from_xml_path(str(path))
    assert mj.njnt == 3 and all(int(t) != int(mujoco.mjtJoint.mjJNT_FREE) for t in mj.jnt_type)
    assert model.base == "fixed" and model.nv == 3
    assert model.joint_types == ("revolute", "prismatic", "revolute")
    assert model.body_names[1:] == ("upper", "forearm", "hand")
    np.testing.assert_allclose(np.asarray(model.body_mass[1:]).sum(), 1.5 + 0.8 + 0.4 + 0.3, atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(3):
        qpos, qvel = rng.normal(size=3), rng.normal(size=3)
        d, M_mj = mj_forward(mj, qpos, qvel)
        state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=F64)
        M = np.asarray(jaxvm.mass_matrix(model, state.q))
        np.testing.assert_allclose(M, M_mj, rtol=0, atol=1e-12)
        np.testing.assert_allclose(jaxvm.bias_forces(model, state), d.qfrc_bias, rtol=0, atol=1e-12)
        assert_poses_match_mujoco(model, state, mj, d)
    report("URDF fixed", M=maxabs(M, M_mj), bias=maxabs(jaxvm.bias_forces(model, state), d.qfrc_bias))


def test_urdf_on_a_floating_base_through_mjspec(tmp_path):
    """A vehicle from a URDF: keep the root link (fusestatic off) and give it a free joint."""
    path = tmp_path / "arm.urdf"
    path.write_text(URDF.format(mujoco_tag='<mujoco><compiler fusestatic="false"/></mujoco>'))
    spec = mujoco.MjSpec.from_file(str(path))
    spec.body("base_link").add_freejoint()
    mj = spec.compile()
    model = jaxvm.from_mjcf(mj, dtype=F64)
    assert model.base == "SE3" and model.n == 3 and model.body_names[0] == "base_link"
    np.testing.assert_allclose(np.asarray(model.body_mass).sum(), 6.0, atol=1e-12)
    rng = np.random.default_rng(2)
    qpos, qvel = random_mj_state(rng, mj)
    d, M_mj = mj_forward(mj, qpos, qvel)
    M, bias = mjcf.to_mujoco_dynamics(model, mjcf.from_mujoco_state(model, qpos, qvel, dtype=F64))
    np.testing.assert_allclose(M, M_mj, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bias, d.qfrc_bias, rtol=0, atol=1e-11)
    report("URDF floating", M=maxabs(M, M_mj), bias=maxabs(bias, d.qfrc_bias))


# -- export and round trips ------------------------------------------------------------------------
BASES = ("SE3", "fixed", "SO3", "T3", "SE2", "Schoenflies", "T2", "T1", "SO2")


@pytest.mark.parametrize("base", BASES)
def test_to_mjcf_from_mjcf_round_trip(base):
    rng = np.random.default_rng(BASES.index(base))
    model = model_with_sites(rng, base)
    xml = jaxvm.to_mjcf(model)
    explicit = base if base in ("T1", "SO2") else None  # a single root joint reads as an arm joint
    back = jaxvm.from_mjcf(xml, base=explicit, dtype=F64)
    _same_model(model, back, atol=1e-12)
    q = jnp.asarray(rng.normal(size=model.n))
    np.testing.assert_allclose(jaxvm.mass_matrix(back, q), jaxvm.mass_matrix(model, q), rtol=0, atol=1e-12)
    if base == "T1":  # without base=, the lone root slide is an arm joint on a fixed base
        assert jaxvm.from_mjcf(xml, dtype=F64).base == "fixed"


@pytest.mark.parametrize("system", ["tree3", "branching", "fixed"])
def test_from_mjcf_to_mjcf_is_the_same_mujoco_system(system):
    """MJCF with welded bodies -> jaxvm -> to_mjcf -> MuJoCo: the same M and qfrc_bias as the
    original MJCF at the same qpos, qvel (the welded bodies are merged, q maps one to one)."""
    from tests.test_mujoco import load

    _, mj, model = load(system)
    mj2 = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model))
    assert mj2.nv == mj.nv and mj2.nbody < mj.nbody
    rng = np.random.default_rng(9)
    qpos, qvel = random_mj_state(rng, mj)
    d, M = mj_forward(mj, qpos, qvel)
    d2, M2 = mj_forward(mj2, qpos, qvel)
    np.testing.assert_allclose(M2, M, rtol=0, atol=1e-11)
    np.testing.assert_allclose(d2.qfrc_bias, d.qfrc_bias, rtol=0, atol=1e-10)
    report(f"re-export {system}", M=maxabs(M2, M), bias=maxabs(d2.qfrc_bias, d.qfrc_bias))


@pytest.mark.parametrize("base", BASES)
def test_state_conversion_round_trip_and_geometry(base):
    rng = np.random.default_rng(20 + BASES.index(base))
    model = model_with_sites(rng, base)
    mj = mujoco.MjModel.from_xml_string(jaxvm.to_mjcf(model, geoms=False))
    qpos, qvel = random_subgroup_mj_state(rng, base, mj)
    state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=F64)
    qpos2, qvel2 = mjcf.to_mujoco_state(model, state)
    if base in ("SE3", "SO3"):  # quaternions: compare rotations (q and -q are the same)
        i = 3 if base == "SE3" else 0
        np.testing.assert_allclose(abs(np.dot(qpos2[i:i + 4], qpos[i:i + 4])), 1.0, atol=1e-14)
        qpos2[i:i + 4] = qpos[i:i + 4]
    np.testing.assert_allclose(qpos2, qpos, atol=1e-14)
    np.testing.assert_allclose(qvel2, qvel, atol=1e-14)
    state2 = mjcf.from_mujoco_state(model, qpos2, qvel2, dtype=F64)
    for k in ("R", "p", "q", "v"):
        np.testing.assert_allclose(getattr(state2, k), getattr(state, k), atol=1e-14)
    # the converted state is MuJoCo's configuration and motion: body poses and body twists
    d, _ = mj_forward(mj, qpos, qvel)
    assert_poses_match_mujoco(model, state, mj, d)
    Vb = np.asarray(jaxvm.link_twists(model, state.q, state.v))
    for i, name in enumerate(model.body_names):
        b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0:
            continue
        res = np.zeros(6)
        # mjOBJ_XBODY: the body frame (mjOBJ_BODY would be the inertial frame); 1: local axes
        mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 1)
        np.testing.assert_allclose(Vb[i], np.r_[res[3:], res[:3]], atol=1e-12, err_msg=name)


def test_state_conversion_rejects_poses_outside_the_subgroup():
    rng = np.random.default_rng(3)
    model = model_with_sites(rng, "SE2")
    bad = jaxvm.State.make(model, R=random_rotation(rng), dtype=F64)
    with pytest.raises(ValueError, match="SE2 subgroup"):
        mjcf.to_mujoco_state(model, bad)
    lifted = jaxvm.State.make(model, p=[0.0, 0.0, 1.0], dtype=F64)
    with pytest.raises(ValueError, match="SE2 subgroup"):
        mjcf.to_mujoco_state(model, lifted)
    nh = model_with_sites(rng, "SE2_nonholonomic")
    with pytest.raises(ValueError, match="SE2_nonholonomic"):
        mjcf.velocity_transform(nh, jaxvm.State.make(nh, dtype=F64))


def test_from_mujoco_state_normalises_the_quaternion_as_mujoco_does():
    """MuJoCo's kinematics normalise a qpos quaternion; a zero one is an error (it used to give R = 0)."""
    _, mj, model = _free_arm()
    rng = np.random.default_rng(4)
    qpos, qvel = random_mj_state(rng, mj)
    qpos[3:7] *= 2.5
    d, _ = mj_forward(mj, qpos, qvel)
    state = mjcf.from_mujoco_state(model, qpos, qvel)
    np.testing.assert_allclose(np.asarray(state.R).ravel(), d.xmat[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY,
                                                                                     "hull")], atol=1e-15)
    qpos[3:7] = 0.0
    with pytest.raises(ValueError, match="free joint's quaternion in qpos has no direction"):
        mjcf.from_mujoco_state(model, qpos, qvel)
    ball = jaxvm.build_model("SO3", [], dtype=F64)
    with pytest.raises(ValueError, match="ball joint's quaternion in qpos has no direction"):
        mjcf.from_mujoco_state(ball, np.zeros(4), np.zeros(3))
    np.testing.assert_allclose(mjcf.from_mujoco_state(ball, [2.0, 0.0, 0.0, 0.0], np.zeros(3)).R, np.eye(3), atol=0)


def _free_arm():
    text = robot_xml(ARM_BODY.split("<mujoco>")[1].split("</mujoco>")[0])
    return text, mujoco.MjModel.from_xml_string(text), jaxvm.from_mjcf(text, dtype=F64)


# -- clear errors for what jaxvm cannot represent ----------------------------------------------------
def _arm(extra_body="", extra_joint="", after=""):
    return f"""<mujoco>
  <worldbody>
    <body name="hull"><freejoint/><inertial pos="0 0 0" mass="5" diaginertia="1 1 1"/>
      <body name="upper" pos="0 0 0.2"><joint name="j1" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>
        <body name="lower" pos="0 0 0.3"><joint name="j2" type="hinge" axis="0 1 0"/>{extra_joint}
          <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>{extra_body}
        </body>
      </body>
    </body>
  </worldbody>{after}
</mujoco>"""


@pytest.mark.parametrize("xml, pattern", [
    (_arm(after='<tendon><fixed name="coupling"><joint joint="j1" coef="1"/><joint joint="j2" coef="-1"/>'
                '</fixed></tendon>'), "tendon 'coupling'"),
    (_arm(after='<equality><joint name="mimic" joint1="j1" joint2="j2"/></equality>'),
     "equality constraint 'mimic'"),
    (_arm(extra_joint='<joint name="j2b" type="slide" axis="1 0 0"/>'), "body 'lower' has 2 joints"),
])
def test_unsupported_elements_raise_naming_them(xml, pattern):
    mujoco.MjModel.from_xml_string(xml)  # valid MJCF
    with pytest.raises(ValueError, match=pattern):
        jaxvm.from_mjcf(xml)


def test_other_clear_errors_and_warnings():
    inertial = '<inertial pos="0 0 0" mass="1" diaginertia="0.1 0.1 0.1"/>'
    offset_ball = f'<mujoco><worldbody><body name="pod"><joint name="gimbal" type="ball" pos="0 0 0.1"/>' \
                  f'{inertial}</body></worldbody></mujoco>'
    with pytest.raises(ValueError, match="'gimbal'.*'pod'"):
        jaxvm.from_mjcf(offset_ball)
    two = f'<mujoco><worldbody><body name="a"><freejoint/>{inertial}</body>' \
          f'<body name="b"><freejoint/>{inertial}</body></worldbody></mujoco>'
    with pytest.raises(ValueError, match="several moving root bodies"):
        jaxvm.from_mjcf(two)
    fixed = f'<mujoco><worldbody><body name="a"><joint type="hinge"/>{inertial}</body></worldbody></mujoco>'
    assert jaxvm.from_mjcf(fixed).base == "fixed"
    with pytest.raises(ValueError, match="base='SE3' needs a free joint"):
        jaxvm.from_mjcf(fixed, base="SE3")
    free = f'<mujoco><worldbody><body name="a"><freejoint/>{inertial}</body></worldbody></mujoco>'
    assert jaxvm.from_mjcf(free, base="SO3").base == "SO3"  # a subgroup of the free motion
    damped = f'<mujoco><worldbody><body name="a"><joint name="hinge1" damping="0.3"/>{inertial}</body>' \
             f'</worldbody></mujoco>'
    with pytest.warns(UserWarning, match="'hinge1': damping=0.3"):
        jaxvm.from_mjcf(damped)
    no_gravity = f'<mujoco><option><flag gravity="disable"/></option><worldbody><body name="a">' \
                 f'<joint/>{inertial}</body></worldbody></mujoco>'
    np.testing.assert_array_equal(jaxvm.from_mjcf(no_gravity).gravity, 0.0)


# -- sites through welded bodies ----------------------------------------------------------------------
def test_sites_resolved_through_welded_bodies():
    rng = np.random.default_rng(4)
    xml = random_mjcf(rng, [
        B("a0", "hinge", B("w0", None, B("w1", None, site="deep"), B("a1", "slide", B("a2", "hinge",
                                                                          B("tool", None, site="ee")))),
          site="on_link"),
        B("mount", None, site="on_welded_base"),
    ])
    mj = mujoco.MjModel.from_xml_string(xml)
    model = jaxvm.from_mjcf(xml, dtype=F64)
    assert model.n == 3 and set(model.site_names) == {"imu", "deep", "on_link", "ee", "on_welded_base"}
    assert model.site_body[model.site_id("deep")] == model.body_id("a0")
    assert model.site_body[model.site_id("on_welded_base")] == 0
    errs = []
    for _ in range(3):
        qpos, qvel = random_mj_state(rng, mj)
        d, _ = mj_forward(mj, qpos, qvel)
        state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=F64)
        for name in model.site_names:
            s = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, name)
            R, p = jaxvm.end_effector_pose(model, state, name)
            np.testing.assert_allclose(p, d.site_xpos[s], atol=1e-12, err_msg=name)
            np.testing.assert_allclose(np.asarray(R).ravel(), d.site_xmat[s], atol=1e-12, err_msg=name)
            world, local = np.zeros(6), np.zeros(6)
            # MuJoCo: (angular, linear) at the site's origin; flg_local=0 -> world axes, 1 -> site axes
            mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_SITE, s, world, 0)
            mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_SITE, s, local, 1)
            tw_world = jaxvm.end_effector_twist(model, state, name, frame="world")
            tw_body = jaxvm.end_effector_twist(model, state, name, frame="body")
            np.testing.assert_allclose(tw_world, np.r_[world[3:], world[:3]], atol=1e-12, err_msg=name)
            np.testing.assert_allclose(tw_body, np.r_[local[3:], local[:3]], atol=1e-12, err_msg=name)
            errs += [maxabs(p, d.site_xpos[s]), maxabs(tw_world, np.r_[world[3:], world[:3]])]
    report("sites", max_err=max(errs))


# -- the joint ref attribute --------------------------------------------------------------------------
def test_joint_ref_maps_qpos_one_to_one():
    """MuJoCo moves a joint by ``qpos - ref`` (qpos0 = ref is the configuration as written);
    jaxvm's q is MuJoCo's qpos one to one."""
    xml = """<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="hull" pos="0.3 -0.2 1" quat="0.8 0.2 -0.3 0.4"><freejoint/>
      <inertial pos="0.1 0 0" mass="6" fullinertia="1 1.2 0.8 0.05 -0.02 0.03"/>
      <body name="upper" pos="0.2 0.1 0.3" euler="0.3 -0.5 0.2">
        <joint name="shoulder" type="hinge" axis="0.2 1 -0.3" pos="0.05 -0.02 0.01" ref="0.7"/>
        <inertial pos="0 0.05 0.2" mass="1.2" fullinertia="0.04 0.05 0.02 0.001 0.002 -0.003"/>
        <body name="plate" pos="0 0 0.3" euler="0.1 0.2 0.3">
          <inertial pos="0.02 0 0" mass="0.4" diaginertia="0.003 0.002 0.004"/>
          <body name="lower" pos="0.1 0 0.1" quat="0.9 -0.2 0.1 0.3">
            <joint name="slider" type="slide" axis="1 0.5 0.2" ref="-0.25"/>
            <inertial pos="0.1 0 0" mass="0.8" fullinertia="0.01 0.02 0.015 0.001 0 0.002"/>
            <body name="hand" pos="0.3 0 0">
              <joint name="wrist" type="hinge" axis="0 0 1" pos="0.01 0.02 0" ref="-1.1"/>
              <inertial pos="0 0 0.05" mass="0.3" diaginertia="0.001 0.002 0.0015"/>
              <site name="tip" pos="0 0 0.1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    np.testing.assert_allclose(mj.qpos0[7:], [0.7, -0.25, -1.1])
    model = jaxvm.from_mjcf(xml, dtype=F64)
    rng = np.random.default_rng(5)
    states = [(mj.qpos0.copy(), np.zeros(mj.nv))] + [random_mj_state(rng, mj) for _ in range(3)]
    for qpos, qvel in states:
        d, M_mj = mj_forward(mj, qpos, qvel)
        state = mjcf.from_mujoco_state(model, qpos, qvel, dtype=F64)
        np.testing.assert_array_equal(state.q, qpos[7:])
        pos_err = assert_poses_match_mujoco(model, state, mj, d)
        M, bias = mjcf.to_mujoco_dynamics(model, state)
        np.testing.assert_allclose(M, M_mj, rtol=0, atol=1e-12)
        np.testing.assert_allclose(bias, d.qfrc_bias, rtol=0, atol=1e-11)
        R, p = jaxvm.end_effector_pose(model, state, "tip")
        np.testing.assert_allclose(p, d.site_xpos[0], atol=1e-12)
    report("joint ref", M=maxabs(M, M_mj), bias=maxabs(bias, d.qfrc_bias), xpos=pos_err)
