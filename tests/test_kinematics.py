"""Tests of fltve_lab.model.kinematics: closed forms, URDF vs analytic, finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError, FrameNotFound, RobotError
from fltve_lab.model.kinematics import Kinematics, PlanarArm, UrdfKinematics, parse_axes, planar_urdf
from fltve_lab.model.robots import ASSETS

ARM7 = ASSETS / "arm7.urdf"


def central_difference(fun, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """∂fun/∂q by central differences, column by column."""
    columns = []
    for j in range(q.size):
        dq = np.zeros_like(q)
        dq[j] = step
        columns.append((fun(q + dq) - fun(q - dq)) / (2 * step))
    return np.stack(columns, axis=1)


# --- PlanarArm against hand-computed closed forms -------------------------------------------


def test_planar_zero_configuration_is_stretched_along_x():
    arm = PlanarArm([1.0, 2.0, 3.0])
    position, jacobian = arm.position_and_jacobian(np.zeros(3))
    np.testing.assert_allclose(position, [6.0, 0.0])
    np.testing.assert_allclose(jacobian, [[0.0, 0.0, 0.0], [6.0, 5.0, 3.0]])
    np.testing.assert_allclose(arm.link_points(np.zeros(3)), [[0, 0, 0], [1, 0, 0], [3, 0, 0], [6, 0, 0]])


def test_planar_l_shape():
    arm = PlanarArm([1.0, 1.0])
    q = np.array([math.pi / 2, -math.pi / 2])  # up one metre, then right one metre
    np.testing.assert_allclose(arm.position(q), [1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(arm.jacobian(q), [[-1.0, 0.0], [1.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(arm.link_points(q), [[0, 0, 0], [0, 1, 0], [1, 1, 0]], atol=1e-15)


def test_planar_three_quarter_turns():
    arm = PlanarArm([1.0, 1.0, 1.0])
    q = np.full(3, math.pi / 2)  # link angles π/2, π, 3π/2: up, left, down
    np.testing.assert_allclose(arm.position(q), [-1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(arm.jacobian(q), [[0.0, 1.0, 1.0], [-1.0, -1.0, 0.0]], atol=1e-15)


def test_planar_attributes():
    arm = PlanarArm([0.5, 0.25])
    assert arm.n_joints == 2 and arm.task_dim == 2
    assert arm.joint_names == ("joint1", "joint2")
    np.testing.assert_allclose(arm.link_lengths, [0.5, 0.25])
    assert isinstance(arm, Kinematics)


@pytest.mark.parametrize(
    ("lengths", "fragment"),
    [
        ([1.0], "a planar arm needs at least 2 links, got 1"),
        ([1.0, 0.0], "link lengths must be positive and finite, got [1.0, 0.0]"),
        ([1.0, -2.0, 1.0], "link lengths must be positive and finite"),
        ([1.0, math.inf], "link lengths must be positive and finite"),
    ],
)
def test_planar_rejects_bad_lengths(lengths, fragment):
    with pytest.raises(ConfigurationError) as info:
        PlanarArm(lengths)
    assert fragment in str(info.value)


def test_wrong_joint_vector_shape():
    with pytest.raises(ConfigurationError, match=r"joint vector q must have shape \(3,\), got \(2,\)"):
        PlanarArm([1, 1, 1]).position(np.zeros(2))
    with pytest.raises(ConfigurationError, match=r"must have shape \(6,\), got \(5,\)"):
        UrdfKinematics(planar_urdf(6), "ee").jacobian(np.zeros(5))


# --- URDF model against the analytic arm -----------------------------------------------------


@pytest.mark.parametrize("n", [2, 6, 12])
def test_urdf_planar_matches_analytic(n):
    rng = np.random.default_rng(100 + n)
    analytic = PlanarArm([1.0] * n)
    model = UrdfKinematics(planar_urdf(n), "ee", "xy")
    assert model.n_joints == n and model.task_dim == 2
    assert model.joint_names == analytic.joint_names
    for q in rng.uniform(-math.pi, math.pi, size=(20, n)):
        position, jacobian = model.position_and_jacobian(q)
        np.testing.assert_allclose(position, analytic.position(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(jacobian, analytic.jacobian(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(model.position(q), analytic.position(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(model.link_points(q), analytic.link_points(q), rtol=0, atol=1e-12)


def test_urdf_planar_link_length():
    rng = np.random.default_rng(7)
    analytic = PlanarArm([0.4] * 5)
    model = UrdfKinematics(planar_urdf(5, link_length=0.4), "ee")
    for q in rng.uniform(-3, 3, size=(5, 5)):
        np.testing.assert_allclose(model.position(q), analytic.position(q), rtol=0, atol=1e-12)


def test_position_and_jacobian_has_no_stale_state():
    """The one-pass call must use the q it is given, whatever was computed before."""
    rng = np.random.default_rng(3)
    model = UrdfKinematics(ARM7, "ee", "xyz")
    q1, q2 = rng.uniform(-2, 2, size=(2, 7))
    model.position_and_jacobian(q1)
    model.link_points(q1)
    position, jacobian = model.position_and_jacobian(q2)
    np.testing.assert_allclose(position, model.position(q2), rtol=0, atol=1e-14)
    np.testing.assert_allclose(jacobian, model.jacobian(q2), rtol=0, atol=1e-14)
    position1 = model.position(q1)
    assert not np.allclose(position1, position)


# --- Finite differences ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: PlanarArm([1.0, 0.7, 1.3, 0.5]),
        lambda: UrdfKinematics(planar_urdf(6), "ee", "xy"),
        lambda: UrdfKinematics(ARM7, "ee", "xyz"),
        lambda: UrdfKinematics(ARM7, "link5", "xz"),
    ],
    ids=["planar-analytic", "planar-urdf", "arm7-xyz", "arm7-link5-xz"],
)
def test_jacobian_matches_finite_differences(make):
    kinematics = make()
    rng = np.random.default_rng(42)
    for q in rng.uniform(-2.0, 2.0, size=(10, kinematics.n_joints)):
        expected = central_difference(kinematics.position, q)
        np.testing.assert_allclose(kinematics.jacobian(q), expected, rtol=0, atol=1e-7)


# --- arm7 geometry from the published dimensions ---------------------------------------------


def test_arm7_poses_from_published_dimensions():
    """0.34 m to the shoulder, 0.4 m to the elbow, 0.4 m to the wrist, 0.126 m to the flange."""
    arm = UrdfKinematics(ARM7, "ee", "xyz")
    q = np.zeros(7)
    np.testing.assert_allclose(arm.position(q), [0, 0, 1.266], atol=1e-12)
    q[1] = math.pi / 2  # shoulder pitch about +y lays the arm along +x
    np.testing.assert_allclose(arm.position(q), [0.926, 0, 0.34], atol=1e-12)
    q[0] = math.pi / 2  # then the base roll turns it to +y
    np.testing.assert_allclose(arm.position(q), [0, 0.926, 0.34], atol=1e-12)
    q = np.zeros(7)
    q[3] = math.pi / 2  # elbow about −y tips the forearm towards −x
    np.testing.assert_allclose(arm.position(q), [-0.526, 0, 0.74], atol=1e-12)
    np.testing.assert_allclose(arm.link_points(np.zeros(7))[[1, 3, 5, 7], 2], [0.34, 0.74, 1.14, 1.266])


def test_arm7_limits_are_kuka_axis_ranges():
    arm = UrdfKinematics(ARM7, "ee", "xyz")
    degrees = np.array([170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(arm.upper_limits, np.deg2rad(degrees), rtol=1e-10)
    np.testing.assert_allclose(arm.lower_limits, -np.deg2rad(degrees), rtol=1e-10)


def test_axes_select_rows():
    rng = np.random.default_rng(5)
    full = UrdfKinematics(ARM7, "ee", "xyz")
    xz = UrdfKinematics(ARM7, "ee", "xz")
    q = rng.uniform(-1, 1, 7)
    np.testing.assert_allclose(xz.position(q), full.position(q)[[0, 2]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(xz.jacobian(q), full.jacobian(q)[[0, 2]], rtol=0, atol=1e-15)
    assert xz.task_dim == 2 and full.task_dim == 3


@pytest.mark.parametrize("axes", ["", "yx", "xx", "xw", "XYZ"])
def test_bad_axes(axes):
    with pytest.raises(ConfigurationError) as info:
        parse_axes(axes)
    assert str(info.value) == f"axes must be a non-empty subset of 'xyz' in order (e.g. 'xy', 'xyz'), got {axes!r}"


def test_single_joint_jacobian_is_two_dimensional():
    text = planar_urdf(2).replace('name="joint2" type="revolute"', 'name="joint2" type="fixed"')
    model = UrdfKinematics(text, "ee", "xyz")
    q = np.array([0.3])
    assert model.joint_names == ("joint1",)
    np.testing.assert_allclose(model.jacobian(q), [[-2 * math.sin(0.3)], [2 * math.cos(0.3)], [0.0]], atol=1e-15)


# --- URDF features: continuous joints, branches, limits, errors ------------------------------

BRANCHED = """<robot name="branched">
  <link name="base"/><link name="a"/><link name="b"/><link name="finger"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="a"/><child link="b"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="grip" type="prismatic"><parent link="a"/><child link="finger"/><axis xyz="0 1 0"/>
    <limit lower="0.01" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="fix" type="fixed"><parent link="b"/><child link="tip"/><origin xyz="1 0 0"/></joint>
</robot>"""


def test_continuous_joint_and_locked_branch():
    model = UrdfKinematics(BRANCHED, "tip", "xy")
    assert model.joint_names == ("j1", "j2")
    assert model.locked_joints == ("grip",)
    np.testing.assert_allclose(model.lower_limits, [-1.0, -np.inf])
    np.testing.assert_allclose(model.upper_limits, [1.5, np.inf])
    analytic = PlanarArm([1.0, 1.0])
    rng = np.random.default_rng(11)
    for q in rng.uniform(-4, 4, size=(10, 2)):  # continuous joint beyond ±π too
        position, jacobian = model.position_and_jacobian(q)
        np.testing.assert_allclose(position, analytic.position(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(jacobian, analytic.jacobian(q), rtol=0, atol=1e-12)


def test_frame_not_found_lists_frames():
    with pytest.raises(FrameNotFound) as info:
        UrdfKinematics(planar_urdf(2), "tool0", "xy")
    assert info.value.frame == "tool0"
    assert "ee" in info.value.frames and "joint2" in info.value.frames
    assert str(info.value).startswith("frame 'tool0' not found; available frames: universe, base, joint1, link1,")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<robot name='x'><link name='a'>", "URDF is not well-formed XML: no element found: line 1, column 31"),
        ("<model/>", "URDF root element must be <robot>, not <model>"),
        ("<robot name='x'/>", "URDF has no <link> elements"),
        (
            "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/><child link='b'/></joint></robot>",
            "URDF joint 'j' is revolute but has no <limit> element",
        ),
        (
            "<robot name='x'><link name='a'/><joint name='j' type='hinge'><parent link='a'/>"
            "<child link='a'/></joint></robot>",
            "URDF joint 'j' has type 'hinge'; valid types: revolute, continuous, prismatic, fixed, floating, planar",
        ),
        (
            "<robot name='x'><link name='a'/><joint name='j' type='fixed'><parent link='a'/>"
            "<child link='c'/></joint></robot>",
            "URDF joint 'j' names child link 'c', which is not defined",
        ),
    ],
)
def test_unusable_urdf_text(text, message):
    with pytest.raises(RobotError) as info:
        UrdfKinematics(text, "a")
    assert str(info.value) == message


def test_unsupported_joint_type():
    text = planar_urdf(2).replace('name="joint2" type="revolute"', 'name="joint2" type="floating"')
    with pytest.raises(RobotError, match="joint 'joint2' is of type JointModelFreeFlyer; only revolute"):
        UrdfKinematics(text, "ee")


# --- planar_urdf ------------------------------------------------------------------------------


def test_shipped_planar6_is_generated_text():
    assert (ASSETS / "planar6.urdf").read_text(encoding="utf-8") == planar_urdf(6)


def test_planar_urdf_structure():
    text = planar_urdf(3)
    assert text.count('type="revolute"') == 3
    assert 'lower="-6.28318530718" upper="6.28318530718"' in text
    assert '<joint name="ee_joint" type="fixed">' in text and '<link name="ee">' in text


@pytest.mark.parametrize("n", [1, 0, 2.5, True])
def test_planar_urdf_rejects_bad_n(n):
    with pytest.raises(ConfigurationError, match="a planar arm needs an integer n >= 2 links"):
        planar_urdf(n)
