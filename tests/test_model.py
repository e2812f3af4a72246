"""Bad input to build_model and State.make: every error is a ValueError whose message names the
offending body (or the site / field), so a user can find the mistake in their model description."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvm

GOOD_INERTIA = np.diag([0.1, 0.2, 0.3])


def link(name="upper", parent=None, **kw):
    args = dict(name=name, parent=parent, joint="revolute", axis=(0.0, 0.0, 1.0), mass=1.0, inertia=GOOD_INERTIA)
    args.update(kw)
    return jaxvm.Link(**args)


def build(links=None, base="SE3", base_body=None, **kw):
    links = [link("upper"), link("fore", "upper")] if links is None else links
    return jaxvm.build_model(base, links, base_body=base_body, dtype=jnp.float64, **kw)


def with_fore(**kw):
    """The two-link arm with the second link ('fore') modified."""
    return [link("upper"), link("fore", **{"parent": "upper", **kw})]


def names(body):
    return re.escape(f"body {body!r}")


def test_a_good_model_builds():
    model = build()
    assert (model.n, model.m, model.body_names) == (2, 6, ("base", "upper", "fore"))
    assert jaxvm.build_model("SE3", [], dtype=jnp.float64).nv == 6


@pytest.mark.parametrize("mass", [0.0, -1.0])
def test_non_positive_mass(mass):
    with pytest.raises(ValueError, match=names("fore") + ".*mass must be positive"):
        build(with_fore(mass=mass))
    with pytest.raises(ValueError, match=names("hull") + ".*mass must be positive"):
        build(base_body=jaxvm.BaseBody("hull", mass=mass))


@pytest.mark.parametrize("inertia", [np.diag([0.1, 0.2, -0.3]), np.zeros((3, 3)),
                                     np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])])
def test_inertia_not_positive_definite(inertia):
    with pytest.raises(ValueError, match=names("fore") + ".*not positive definite"):
        build(with_fore(inertia=inertia))
    with pytest.raises(ValueError, match=names("hull") + ".*not positive definite"):
        build(base_body=jaxvm.BaseBody("hull", inertia=inertia))


def test_inertia_not_symmetric():
    J = GOOD_INERTIA.copy()
    J[0, 1] = 0.05
    with pytest.raises(ValueError, match=names("fore") + ".*not symmetric"):
        build(with_fore(inertia=J))
    with pytest.raises(ValueError, match=names("hull") + ".*not symmetric"):
        build(base_body=jaxvm.BaseBody("hull", inertia=J))


@pytest.mark.parametrize("axis", [(0.0, 0.0, 0.0), (1e-14, 0.0, 0.0)])
@pytest.mark.parametrize("joint", ["revolute", "prismatic"])
def test_zero_length_axis(axis, joint):
    with pytest.raises(ValueError, match=names("fore") + ".*joint axis has zero length"):
        build(with_fore(axis=axis, joint=joint))


@pytest.mark.parametrize("field, bad", [
    ("mass", np.nan), ("mass", np.inf),
    ("inertia", np.diag([0.1, np.nan, 0.3])), ("inertia", np.diag([0.1, np.inf, 0.3])),
    ("axis", (0.0, np.nan, 1.0)), ("pos", (np.inf, 0.0, 0.0)), ("com", (0.0, 0.0, np.nan)),
    ("anchor", (np.nan, 0.0, 0.0)), ("rot", np.full((3, 3), np.nan)),
])
def test_nan_or_inf_in_a_link_field(field, bad):
    with pytest.raises(ValueError, match=names("fore") + ".*(NaN or inf|not finite)"):
        build(with_fore(**{field: bad}))


@pytest.mark.parametrize("field, bad", [("mass", np.nan), ("inertia", np.diag([np.inf, 1.0, 1.0])),
                                        ("com", (0.0, np.nan, 0.0))])
def test_nan_or_inf_in_the_base_body(field, bad):
    body = dataclasses.replace(jaxvm.BaseBody("hull"), **{field: bad})
    with pytest.raises(ValueError, match=names("hull") + ".*(NaN or inf|not finite)"):
        build(base_body=body)


def test_nan_in_gravity():
    with pytest.raises(ValueError, match="gravity contains NaN or inf"):
        build(gravity=(0.0, np.nan, -9.81))


@pytest.mark.parametrize("field, bad, what", [
    ("axis", (0.0, 1.0), "joint axis"), ("pos", (0.0, 0.0, 0.0, 1.0), "offset position"),
    ("com", (0.0,), "centre of mass"), ("anchor", np.zeros((3, 1)), "joint anchor"),
    ("inertia", np.eye(4), "inertia tensor"), ("inertia", (0.1, 0.2, 0.3), "inertia tensor"),
    ("rot", np.eye(2), "offset rotation"),
])
def test_wrong_shapes(field, bad, what):
    with pytest.raises(ValueError, match=names("fore") + f": {what} must have shape"):
        build(with_fore(**{field: bad}))


def test_wrong_shapes_in_base_and_gravity():
    with pytest.raises(ValueError, match=names("hull") + ": inertia tensor must have shape"):
        build(base_body=jaxvm.BaseBody("hull", inertia=np.eye(2)))
    with pytest.raises(ValueError, match=names("hull") + ": centre of mass must have shape"):
        build(base_body=jaxvm.BaseBody("hull", com=(0.0, 0.0)))
    with pytest.raises(ValueError, match="gravity must have shape"):
        build(gravity=(0.0, -9.81))


def test_offset_rotation_must_be_a_rotation():
    with pytest.raises(ValueError, match=names("fore") + ".*not a rotation matrix"):
        build(with_fore(rot=2 * np.eye(3)))
    with pytest.raises(ValueError, match=names("fore") + ".*not a rotation matrix"):
        build(with_fore(rot=np.diag([1.0, 1.0, -1.0])))  # a reflection


def test_parent_must_be_an_earlier_body():
    with pytest.raises(ValueError, match=names("upper") + ".*parent 'fore' is not an earlier body"):
        build([link("upper", "fore"), link("fore", "upper")])  # listed child-first
    with pytest.raises(ValueError, match=names("fore") + ".*parent 'nobody' is not an earlier body"):
        build(with_fore(parent="nobody"))


def test_parent_is_the_body_itself():
    with pytest.raises(ValueError, match=names("fore") + ".*parent is the body itself"):
        build(with_fore(parent="fore"))


def test_duplicate_body_name():
    with pytest.raises(ValueError, match=names("upper") + ".*duplicate body name"):
        build([link("upper"), link("upper", "upper")])
    with pytest.raises(ValueError, match=names("base") + ".*duplicate body name"):
        build([link("base")])


@pytest.mark.parametrize("joint", ["spherical", "Revolute", ""])
def test_unknown_joint_type(joint):
    with pytest.raises(ValueError, match=names("fore") + f".*joint type must be one of .*got {joint!r}"):
        build(with_fore(joint=joint))


@pytest.mark.parametrize("base", ["SE(3)", "se3", "floating"])
def test_unknown_base_group(base):
    with pytest.raises(ValueError, match=f"unknown base group {re.escape(repr(base))}"):
        build(base=base)
    with pytest.raises(ValueError, match="unknown base group"):
        jaxvm.selection_matrix(base)


def test_site_on_unknown_body():
    with pytest.raises(ValueError, match="site 'tool': unknown body 'hand'"):
        build(sites=[jaxvm.Site("tool", "hand")])
    with pytest.raises(ValueError, match=names("fore") + ": site 'tool' position must have shape"):
        build(sites=[jaxvm.Site("tool", "fore", pos=(0.0, 0.0))])


def test_state_make_shape_errors():
    model = build()  # n = 2, nv = 8
    ok = jaxvm.State.make(model)
    assert ok.q.shape == (2,) and ok.v.shape == (8,) and ok.R.shape == (3, 3)
    with pytest.raises(ValueError, match=r"q must have 2 entries, got shape \(3,\)"):
        jaxvm.State.make(model, q=np.zeros(3))
    with pytest.raises(ValueError, match=r"q must have 2 entries, got shape \(\)"):
        jaxvm.State.make(model, q=0.0)
    with pytest.raises(ValueError, match=r"v must have m \+ n = 8 entries, got shape \(6,\)"):
        jaxvm.State.make(model, v=np.zeros(6))
    with pytest.raises(ValueError, match="R must be 3x3 and p a 3-vector"):
        jaxvm.State.make(model, R=np.eye(4))
    with pytest.raises(ValueError, match="R must be 3x3 and p a 3-vector"):
        jaxvm.State.make(model, p=np.zeros(2))
    # A batch of states is allowed (leading axes).
    assert jaxvm.State.make(model, q=np.zeros((5, 2)), v=np.zeros((5, 8))).q.shape == (5, 2)


# -- issue 21.6: bad models that used to pass the builder ---------------------------------------------------
@pytest.mark.parametrize("dtype", [jnp.int32, np.int64, bool, jnp.complex64, jnp.float16, jnp.bfloat16, "nonsense"])
def test_non_float_dtype_is_an_error(dtype):
    with pytest.raises(ValueError, match="build_model: dtype must be float32 or float64"):
        jaxvm.build_model("SE3", [link()], dtype=dtype)
    model = build()
    with pytest.raises(ValueError, match="Model.astype: dtype must be float32 or float64"):
        model.astype(dtype)
    with pytest.raises(ValueError, match="State.make: dtype must be float32 or float64"):
        jaxvm.State.make(model, dtype=dtype)


def test_default_dtype_follows_jax_x64():
    """Issue 20.4: no dtype = JAX's default float; an explicit float32 or float64 is kept."""
    leaves = lambda m: {leaf.dtype for leaf in jax.tree_util.tree_leaves(m)}
    assert leaves(jaxvm.build_model("SE3", [link()])) == {jnp.dtype(jnp.float64)}  # x64 is on in the tests
    assert leaves(jaxvm.build_model("SE3", [link()], dtype=jnp.float32)) == {jnp.dtype(jnp.float32)}
    assert jaxvm.State.make(jaxvm.build_model("SE3", [link()], dtype=jnp.float32)).R.dtype == jnp.float32
    with jax.enable_x64(False):
        assert leaves(jaxvm.build_model("SE3", [link()])) == {jnp.dtype(jnp.float32)}
        assert leaves(jaxvm.build_model("SE3", [link()], dtype=jnp.float32)) == {jnp.dtype(jnp.float32)}


@pytest.mark.parametrize("rot", [2 * np.eye(3), np.diag([1.0, 1.0, -1.0]), -np.eye(3),
                                 np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])])
def test_site_rotation_must_be_a_rotation(rot):
    with pytest.raises(ValueError, match=names("fore") + ": site 'tool' rotation is not a rotation matrix"):
        build(sites=[jaxvm.Site("tool", "fore", rot=rot)])
    assert build(sites=[jaxvm.Site("tool", "fore", rot=np.eye(3)[[1, 2, 0]])]).site_names == ("tool",)


def test_duplicate_site_name():
    with pytest.raises(ValueError, match="site 'tool': duplicate site name .*'upper' and 'fore'"):
        build(sites=[jaxvm.Site("tool", "upper"), jaxvm.Site("tool", "fore")])
    with pytest.raises(ValueError, match="site 'tool': duplicate site name"):
        build(sites=[jaxvm.Site("tool", "fore"), jaxvm.Site("tool", "fore", pos=(0.1, 0.0, 0.0))])


def test_inertia_violating_the_triangle_inequality():
    for J in (np.diag([1.0, 1.0, 5.0]), np.diag([5.0, 1.0, 1.0]), np.diag([1.0, 1.0, 2.0000000001])):
        with pytest.raises(ValueError, match=names("fore") + ".*violates the triangle inequality A \\+ B >= C"):
            build(with_fore(inertia=J))
        with pytest.raises(ValueError, match=names("hull") + ".*violates the triangle inequality"):
            build(base_body=jaxvm.BaseBody("hull", inertia=J))
    # a thin disk is exactly on the bound, also rotated
    R = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    R = R * np.sign(np.linalg.det(R))
    for J in (np.diag([1.0, 1.0, 2.0]), R @ np.diag([1e-4, 1e-4, 2e-4]) @ R.T):
        assert build(with_fore(inertia=J)).n == 2


def _mujoco_accepts(mass, inertia):
    """Does MuJoCo's compiler accept this body (mass, full inertia about the CoM) on a hinge?"""
    import mujoco

    J = np.asarray(inertia, float)
    full = " ".join(f"{x:.17g}" for x in (J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]))
    xml = (f'<mujoco><worldbody><body><joint type="hinge"/><inertial pos="0 0 0" mass="{mass:.17g}" '
           f'fullinertia="{full}"/></body></worldbody></mujoco>')
    try:
        mujoco.MjModel.from_xml_string(xml)
    except ValueError:
        return False
    return True


_Q = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]


@pytest.mark.parametrize("mass, inertia", [
    (1.0, np.diag([1.0, 1.0, 5.0])), (1.0, np.diag([1.0, 1.0, 2.0])), (1.0, np.diag([1.0, 1.0, 2.0000001])),
    (1.0, _Q @ np.diag([1.0, 1.0, 2.1]) @ _Q.T), (1.0, _Q @ np.diag([1.0, 1.5, 2.0]) @ _Q.T),
    (1.0, np.array([[1.0, 0.9, 0.0], [0.9, 1.0, 0.0], [0.0, 0.0, 1.0]])),  # moments 0.1, 1, 1.9
    (1.0, np.diag([1e-15, 1.0, 1.0])), (1.0, np.diag([1e-14, 1.0, 1.0])), (1.0, np.diag([0.0, 1.0, 1.0])),
    (1e-16, np.eye(3)), (1e-15, np.eye(3)), (0.0, np.eye(3)), (-1.0, np.eye(3)),
])
def test_the_builder_rejects_what_mujoco_rejects(mass, inertia):
    """MuJoCo's rule for a moving body with a full inertia (user_objects.cc): principal moments
    A + B >= C and >= mjEPS = 1e-14, mass >= mjMINVAL = 1e-15. Same verdict from both."""
    try:
        build(with_fore(mass=mass, inertia=inertia))
        ours = True
    except ValueError as err:
        assert re.search(names("fore") + ".*(mass must be positive|not positive definite|triangle)", str(err))
        ours = False
    assert ours == _mujoco_accepts(mass, inertia)


def test_tiny_masses_below_mujocos_minval():
    with pytest.raises(ValueError, match=names("fore") + ".*mass must be positive \\(>= 1e-15"):
        build(with_fore(mass=1e-16))
    with pytest.raises(ValueError, match=names("hull") + ".*mass must be positive"):
        build(base_body=jaxvm.BaseBody("hull", mass=1e-20))


# -- issue 21.6: a State's base rotation --------------------------------------------------------------------
@pytest.mark.parametrize("R", [2 * np.eye(3), np.diag([1.0, 1.0, -1.0]), -np.eye(3), np.eye(3) + 1e-3])
def test_state_rotation_must_be_a_rotation(R):
    model = build()
    with pytest.raises(ValueError, match="State.R is not a rotation matrix"):
        jaxvm.State.make(model, R=R)
    bad = jaxvm.State(R=jnp.asarray(R), p=jnp.zeros(3), q=jnp.zeros(2), v=jnp.zeros(8))
    with pytest.raises(ValueError, match="State.R is not a rotation matrix"):
        jaxvm.check_state(model, bad)
    with pytest.raises(ValueError, match="State.R is not a rotation matrix"):
        bad.check(model)
    batch = np.stack([np.eye(3), R, np.eye(3)])
    with pytest.raises(ValueError, match=r"State.R at batch index \(1,\) is not a rotation matrix"):
        jaxvm.State.make(model, R=batch, q=np.zeros((3, 2)), v=np.zeros((3, 8)))


def test_state_check_accepts_rotations_and_skips_tracers():
    model = build()
    R = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))[0]
    R = R * np.sign(np.linalg.det(R))
    good = jaxvm.State.make(model, R=R, q=[0.1, 0.2])
    assert jaxvm.check_state(model, good) is good and good.check(model) is good
    # float32 rounding of a rotation is within the float32 tolerance, not within float64's
    R32 = jnp.asarray(R + 2e-6, jnp.float32)
    jaxvm.State.make(model, R=R32, dtype=jnp.float32)
    with pytest.raises(ValueError, match="allowed 1e-06"):
        jaxvm.State.make(model, R=R + 2e-6)
    loose = dataclasses.replace(good, R=jnp.asarray(R + 2e-6))
    assert loose.check(model, atol=1e-5) is loose
    # under jit the values are not known: shapes are checked, values are not (documented)
    assert float(jax.jit(lambda R: jaxvm.State.make(model, R=R).R[0, 0])(2 * jnp.eye(3))) == 2.0
    with pytest.raises(ValueError, match="q must have 2 entries"):
        jax.jit(lambda q: jaxvm.State.make(model, q=q).q)(jnp.zeros(3))


def test_state_check_other_fields():
    model = build()
    ok = jaxvm.State.make(model)
    with pytest.raises(ValueError, match="State.v contains NaN or inf"):
        jaxvm.check_state(model, dataclasses.replace(ok, v=ok.v.at[3].set(jnp.nan)))
    with pytest.raises(ValueError, match="State.q must be floating point, got dtype int"):
        jaxvm.check_state(model, dataclasses.replace(ok, q=jnp.zeros(2, jnp.int32)))
    with pytest.raises(ValueError, match=r"v must have m \+ n = 8 entries, got shape \(7,\)"):
        jaxvm.check_state(model, dataclasses.replace(ok, v=jnp.zeros(7)))
