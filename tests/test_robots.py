"""Tests of fltve_lab.model.robots and fltve_lab.model.urdf_safety."""

from __future__ import annotations

import dataclasses
import io
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

import fltve_lab.model.robots as robots
import fltve_lab.model.urdf_safety as urdf_safety
from fltve_lab.errors import FrameNotFound, RobotError
from fltve_lab.model.kinematics import PlanarArm, UrdfKinematics, planar_urdf
from fltve_lab.model.robots import ROBOT_CHOICES, default_q0, load_robot
from fltve_lab.model.urdf_safety import filename_handler, resolve_resource


def conditioning(jacobian: np.ndarray) -> float:
    sigma = np.linalg.svd(jacobian, compute_uv=False)
    return float(sigma[-1] / sigma[0])


def yourdfpy_model(robot: robots.Robot) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(io.BytesIO(robot.urdf_text.encode()), load_meshes=False)


# --- named robots ---------------------------------------------------------------------------


def test_planar6_is_the_papers_arm():
    robot = load_robot("planar6")
    assert isinstance(robot.kinematics, PlanarArm)
    np.testing.assert_allclose(robot.kinematics.link_lengths, np.ones(6))
    pi = math.pi
    np.testing.assert_allclose(robot.q0, [3 * pi / 4, -pi / 2, -pi / 4, pi / 6, pi / 3, -pi / 6])
    assert (robot.name, robot.axes, robot.ee_frame, robot.urdf_dir) == ("planar6", "xy", "ee", None)
    assert robot.urdf_text == planar_urdf(6)


@pytest.mark.parametrize("n", [2, 12, 50])
def test_planar_n_starts_in_a_gentle_curl(n):
    robot = load_robot(f"planar{n}")
    assert robot.kinematics.n_joints == n
    assert robot.q0[0] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(robot.q0[1:], -math.pi / (2 * (n - 1)))
    np.testing.assert_allclose(robot.q0.sum(), 0.0, atol=1e-12)  # last link horizontal
    assert conditioning(robot.kinematics.jacobian(robot.q0)) > 0.1


def test_planar_with_other_axes_uses_the_urdf_model():
    robot = load_robot("planar4", ee_frame="link3", axes="x")
    assert isinstance(robot.kinematics, UrdfKinematics) and robot.kinematics.task_dim == 1
    # link3's origin is the end of link 2
    np.testing.assert_allclose(robot.kinematics.position(robot.q0), PlanarArm([1, 1]).position(robot.q0[:2])[:1])


@pytest.mark.parametrize(("name", "n"), [("planar1", 1), ("planar501", 501)])
def test_planar_n_out_of_range(name, n):
    with pytest.raises(RobotError) as info:
        load_robot(name)
    assert str(info.value) == f"planar<N> needs 2 <= N <= 500, got planar{n}"


def test_arm7():
    robot = load_robot("arm7")
    kinematics = robot.kinematics
    assert isinstance(kinematics, UrdfKinematics)
    assert (robot.axes, robot.ee_frame, kinematics.n_joints, kinematics.task_dim) == ("xyz", "ee", 7, 3)
    assert robot.urdf_dir == robots.ASSETS
    assert np.all(robot.q0 > kinematics.lower_limits) and np.all(robot.q0 < kinematics.upper_limits)
    assert conditioning(kinematics.jacobian(robot.q0)) > 0.2
    assert "KUKA LBR iiwa 7 R800" in robot.urdf_text


def test_arm7_other_frame_keeps_its_start_pose():
    robot = load_robot("arm7", ee_frame="link5", axes="xz")
    assert robot.kinematics.joint_names == ("joint1", "joint2", "joint3", "joint4", "joint5")
    np.testing.assert_array_equal(robot.q0, robots.ARM7_Q0[:5])
    assert robot.kinematics.locked_joints == ("joint6", "joint7")


@pytest.mark.parametrize("name", ["planar6", "arm7"])
def test_yourdfpy_agrees_with_kinematics(name):
    """yourdfpy's own forward kinematics is an independent check of ours and of the URDF."""
    robot = load_robot(name)
    model = yourdfpy_model(robot)
    assert tuple(model.actuated_joint_names) == robot.kinematics.joint_names
    rng = np.random.default_rng(9)
    n = robot.kinematics.n_joints
    for q in [robot.q0, *rng.uniform(-1.5, 1.5, size=(5, n))]:
        model.update_cfg(dict(zip(robot.kinematics.joint_names, q)))
        tip = model.get_transform("ee", model.base_link)[:3, 3]
        axes = [0, 1] if robot.axes == "xy" else [0, 1, 2]
        np.testing.assert_allclose(robot.kinematics.position(q), tip[axes], rtol=0, atol=1e-9)


def test_arm7_renders_with_coloured_primitives():
    model = yourdfpy_model(load_robot("arm7"))
    assert len(model.scene.geometry) == 13
    colours = {tuple(g.visual.face_colors[0]) for g in model.scene.geometry.values()}
    assert (255, 114, 12, 255) in colours  # KUKA-like orange, rgba 1.0 0.45 0.05


def test_robot_is_frozen():
    robot = load_robot("planar6")
    with pytest.raises(dataclasses.FrozenInstanceError):
        robot.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        robot.q0[0] = 0.0


def test_unknown_name_lists_choices():
    with pytest.raises(RobotError) as info:
        load_robot("robby")
    assert str(info.value) == (
        "unknown robot 'robby'; choose one of: planar6, planarN, arm7, panda, ur3, ur5, ur10, kinova, xarm7, z1, PATH.urdf"
    )
    assert ROBOT_CHOICES[:3] == ("planar6", "planarN", "arm7")


def test_example_robot_data_missing(monkeypatch):
    monkeypatch.setattr(robots, "example_robot_data_root", lambda: None)
    with pytest.raises(RobotError) as info:
        load_robot("panda")
    assert str(info.value) == (
        "robot 'panda' needs the optional example-robot-data package: pip install \"fltve-lab[robots]\""
    )


def test_example_robot_data_panda():
    robot = load_robot("panda")
    assert robot.ee_frame == "panda_hand_tcp"
    assert robot.kinematics.n_joints == 7
    assert robot.kinematics.locked_joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert conditioning(robot.kinematics.jacobian(robot.q0)) > 0.2


# --- URDF files from a path -----------------------------------------------------------------


def write(folder: Path, text: str, name: str = "robot.urdf") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def test_urdf_path_defaults(tmp_path):
    path = write(tmp_path, planar_urdf(3))
    robot = load_robot(str(path))
    assert (robot.name, robot.ee_frame, robot.axes, robot.urdf_dir) == (str(path), "ee", "xyz", tmp_path.resolve())
    # q = 0 (midpoint of ±2π) is stretched and singular; the default start is nudged off it
    jacobian = robot.kinematics.jacobian(robot.q0)
    np.testing.assert_array_equal(jacobian[2], 0.0)  # z is never moved by a planar arm
    assert conditioning(jacobian[:2]) >= 0.05
    assert conditioning(robot.kinematics.jacobian(np.zeros(3))[:2]) < 1e-12
    np.testing.assert_allclose(robot.kinematics.position(robot.q0), [*PlanarArm([1] * 3).position(robot.q0), 0.0], atol=1e-12)


def test_default_q0_is_midpoint_of_limits_when_well_conditioned():
    wide = 'lower="-6.28318530718" upper="6.28318530718"'
    text = planar_urdf(2).replace(wide, 'lower="0.5" upper="1.5"', 1).replace(wide, 'lower="1" upper="2"', 1)
    np.testing.assert_array_equal(default_q0(UrdfKinematics(text, "ee")), [1.0, 1.5])


def test_default_q0_nudge_is_deterministic_and_inside_limits():
    text = planar_urdf(4).replace('lower="-6.28318530718" upper="6.28318530718"', 'lower="-0.5" upper="0.5"')
    kinematics = UrdfKinematics(text, "ee")
    q0 = default_q0(kinematics)
    np.testing.assert_array_equal(q0, default_q0(kinematics))
    assert np.all(np.abs(q0) <= 0.45) and np.any(q0 != 0.0)
    def conditioning(q):  # σ_min / σ_max of J(q)
        sigma = np.linalg.svd(kinematics.jacobian(q), compute_uv=False)
        return sigma[-1] / sigma[0]

    assert conditioning(q0) > conditioning(np.zeros(4))


def test_bad_frame_lists_frames(tmp_path):
    path = write(tmp_path, planar_urdf(2))
    with pytest.raises(FrameNotFound) as info:
        load_robot(str(path), ee_frame="hand")
    assert str(info.value) == (
        "frame 'hand' not found; available frames: universe, base, joint1, link1, joint2, link2, ee_joint, ee"
    )


def test_missing_file():
    with pytest.raises(RobotError, match="URDF file not found: /no/such/robot.urdf"):
        load_robot("/no/such/robot.urdf")


def test_unparsable_urdf_file(tmp_path):
    path = write(tmp_path, "<robot name='x'>\n  <link name='a'>\n</robot>\n")
    with pytest.raises(RobotError) as info:
        load_robot(str(path))
    assert str(info.value) == "URDF is not well-formed XML: mismatched tag: line 3, column 2"


def test_not_utf8(tmp_path):
    path = tmp_path / "latin.urdf"
    path.write_bytes("<robot name='é'/>".encode("latin-1"))
    with pytest.raises(RobotError, match="is not UTF-8 text: invalid continuation byte at byte 13"):
        load_robot(str(path))


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE robot [
  <!ENTITY lol "lol">
""" + "".join(
    f'  <!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10 if i > 1 else "&lol;" * 10}">\n' for i in range(1, 10)
) + """]>
<robot name="&lol9;"><link name="base"/></robot>
"""


def test_entity_bomb_refused_without_expansion(tmp_path, monkeypatch):
    def no_parser(*args, **kwargs):
        raise AssertionError("a parser saw the entity bomb")

    monkeypatch.setattr(urdf_safety.ET, "fromstring", no_parser)
    monkeypatch.setattr(robots, "UrdfKinematics", no_parser)
    path = write(tmp_path, BILLION_LAUGHS)
    start = time.perf_counter()
    with pytest.raises(RobotError) as info:
        load_robot(str(path))
    assert time.perf_counter() - start < 1.0
    assert str(info.value) == (
        "URDF refused: it contains a <!DOCTYPE declaration (entity declarations are not allowed in a URDF)"
    )


def test_entity_without_doctype_refused():
    with pytest.raises(RobotError, match="contains a <!ENTITY declaration"):
        urdf_safety.check_urdf_text('<robot name="x"><!ENTITY a "b"><link name="a"/></robot>')


MESH_URDF = """<robot name="m">
  <link name="base"><visual><geometry><mesh filename="{filename}"/></geometry></visual></link>
  <link name="tip"/>
  <joint name="j" type="revolute"><parent link="base"/><child link="tip"/><origin xyz="1 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


@pytest.fixture
def robot_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "robot"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "base.stl").write_text("solid base\nendsolid base\n")
    (tmp_path / "secret.stl").write_text("outside\n")
    os.symlink(tmp_path / "secret.stl", folder / "meshes" / "link.stl")
    return folder


@pytest.mark.parametrize(
    "filename",
    [
        "../secret.stl",
        "meshes/../../secret.stl",
        "{outside}/secret.stl",
        "file://{outside}/secret.stl",
        "package://robot/../../secret.stl",
        "package://robot/../secret.stl",
        "meshes/link.stl",  # symlink leading out of the folder
    ],
)
def test_mesh_path_escaping_folder_refused(robot_folder, filename):
    filename = filename.format(outside=robot_folder.parent)
    path = write(robot_folder, MESH_URDF.format(filename=filename))
    with pytest.raises(RobotError) as info:
        load_robot(str(path), ee_frame="tip")
    assert str(info.value) == (
        f"URDF mesh path {filename!r} refused: it resolves outside the robot folder {robot_folder.resolve()}"
    )


@pytest.mark.parametrize(
    ("filename", "reason"),
    [
        ("http://example.com/base.stl", "URL scheme 'http' is not supported"),
        ("file://host/base.stl", "file URL with a host"),
    ],
)
def test_remote_mesh_refused(robot_folder, filename, reason):
    path = write(robot_folder, MESH_URDF.format(filename=filename))
    with pytest.raises(RobotError) as info:
        load_robot(str(path), ee_frame="tip")
    assert str(info.value) == f"URDF mesh path {filename!r} refused: {reason}"


@pytest.mark.parametrize(
    "filename",
    ["meshes/base.stl", "./meshes/base.stl", "package://robot/meshes/base.stl", "file://{folder}/meshes/base.stl"],
)
def test_mesh_path_inside_folder_accepted(robot_folder, filename):
    filename = filename.format(folder=robot_folder.resolve())
    path = write(robot_folder, MESH_URDF.format(filename=filename))
    robot = load_robot(str(path), ee_frame="tip")
    assert robot.urdf_dir == robot_folder.resolve()
    assert resolve_resource(filename, robot_folder) == robot_folder.resolve() / "meshes" / "base.stl"
    assert filename_handler(robot_folder)(filename) == str(robot_folder.resolve() / "meshes" / "base.stl")


def test_filename_handler_refuses_escape(robot_folder):
    with pytest.raises(RobotError, match="resolves outside the robot folder"):
        filename_handler(robot_folder)("../secret.stl")


def test_text_without_folder_refuses_meshes():
    root = urdf_safety.check_urdf_text(MESH_URDF.format(filename="meshes/base.stl"))
    with pytest.raises(RobotError, match="refused: the URDF text has no folder to resolve it in"):
        urdf_safety.check_resources(root, None)


def test_gazebo_plugin_filenames_are_not_meshes(robot_folder):
    text = MESH_URDF.format(filename="meshes/base.stl").replace(
        "</robot>", '<gazebo><plugin name="c" filename="/opt/ros/lib/libcontrol.so"/></gazebo></robot>'
    )
    robot = load_robot(str(write(robot_folder, text)), ee_frame="tip")
    assert robot.kinematics.joint_names == ("j",)


def test_frame_without_movable_joints(tmp_path):
    path = write(tmp_path, planar_urdf(2))
    with pytest.raises(RobotError) as info:
        load_robot(str(path), ee_frame="base")
    assert str(info.value) == "no movable joint moves frame 'base'; choose a frame further along the arm"
