"""Gaps of fltve_lab.model.urdf_safety closed for issue 5's bad-URDF bullet (the older checks are in
tests/test_robots.py): non-finite or absurd numbers, zero axes, inverted limits, joint and tag
floods, entity declarations inside COLLADA meshes, and the scene reading meshes only from inside
the robot folder.

Every refusal is asserted by its exact message, and each case is shown to have loaded (or
been read from outside) before the check, where that can be shown cheaply.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

import fltve_lab.model.kinematics as kinematics_module
import fltve_lab.model.urdf_safety as urdf_safety
from fltve_lab.errors import RobotError
from fltve_lab.lab.arm_meshes import urdf_model
from fltve_lab.model.robots import example_robot_data_root, load_robot
from fltve_lab.model.urdf_safety import (
    MAX_URDF_ELEMENTS,
    MAX_URDF_JOINTS,
    check_collada_file,
    check_urdf_text,
    filename_handler,
)

ONE_JOINT = """<robot name="m">
  <link name="base"/>
  <link name="tip">{visual}</link>
  <joint name="j" type="{kind}"><parent link="base"/><child link="tip"/><origin xyz="{xyz}" rpy="{rpy}"/>
    <axis xyz="{axis}"/><limit lower="{lower}" upper="{upper}" effort="{effort}" velocity="1"/></joint>
</robot>
"""


def urdf(**fields: str) -> str:
    """A one-joint URDF with sane defaults; ``fields`` override parts of it."""
    values = dict(visual="", kind="revolute", xyz="1 0 0", rpy="0 0 0", axis="0 0 1", lower="-1", upper="1", effort="10")
    values.update(fields)
    return ONE_JOINT.format(**values)


def refusal(text: str) -> str:
    with pytest.raises(RobotError) as info:
        check_urdf_text(text)
    return str(info.value)


def test_the_default_urdf_is_accepted():
    root = check_urdf_text(urdf())
    assert [joint.get("name") for joint in root.findall("joint")] == ["j"]


def unchecked_kinematics(monkeypatch, text: str):
    """UrdfKinematics of ``text`` with the safety check switched off: what loaded before it."""
    monkeypatch.setattr(kinematics_module, "check_urdf_text", lambda text: None)
    return kinematics_module.UrdfKinematics(text, "tip", "xyz")


def test_huge_origin_loaded_into_inf_kinematics_before_the_check(monkeypatch):
    # What the check prevents: pinocchio builds the model and f(q) is 1e308, J(q) inf-prone.
    text = urdf(xyz="1e308 0 0")
    np.testing.assert_allclose(unchecked_kinematics(monkeypatch, text).position(np.zeros(1)), [1e308, 0, 0])
    monkeypatch.undo()
    with pytest.raises(RobotError) as info:
        kinematics_module.build_model(text)
    assert str(info.value) == "URDF joint 'j': <origin xyz=\"1e308 0 0\"> refused: '1e308' is beyond ±1e+06"


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"xyz": "nan 0 0"}, "URDF joint 'j': <origin xyz=\"nan 0 0\"> refused: 'nan' is not a finite number"),
        ({"xyz": "0 -inf 0"}, "URDF joint 'j': <origin xyz=\"0 -inf 0\"> refused: '-inf' is not a finite number"),
        ({"xyz": "0 0 1e999"}, "URDF joint 'j': <origin xyz=\"0 0 1e999\"> refused: '1e999' is not a finite number"),
        ({"xyz": "1_0 0 0"}, "URDF joint 'j': <origin xyz=\"1_0 0 0\"> refused: '1_0' is not a decimal number"),
        ({"xyz": "1 0"}, "URDF joint 'j': <origin xyz=\"1 0\"> refused: expected 3 numbers, got 2"),
        ({"rpy": "0 0 Infinity"}, "URDF joint 'j': <origin rpy=\"0 0 Infinity\"> refused: 'Infinity' is not a finite number"),
        ({"rpy": "0 0 -2e6"}, "URDF joint 'j': <origin rpy=\"0 0 -2e6\"> refused: '-2e6' is beyond ±1e+06"),
        ({"axis": "0 0 NaN"}, "URDF joint 'j': <axis xyz=\"0 0 NaN\"> refused: 'NaN' is not a finite number"),
        ({"lower": "-1e308"}, "URDF joint 'j': <limit lower=\"-1e308\"> refused: '-1e308' is beyond ±1e+18"),
        ({"upper": "nan"}, "URDF joint 'j': <limit upper=\"nan\"> refused: 'nan' is not a finite number"),
        ({"upper": "1 2"}, "URDF joint 'j': <limit upper=\"1 2\"> refused: expected 1 number, got 2"),
        ({"effort": "inf"}, "URDF joint 'j': <limit effort=\"inf\"> refused: 'inf' is not a finite number"),
    ],
)
def test_non_finite_or_absurd_joint_numbers_are_refused(fields, message):
    assert refusal(urdf(**fields)) == message


@pytest.mark.parametrize(
    ("visual", "message"),
    [
        ('<visual><origin xyz="0 0 nan"/><geometry><sphere radius="0.1"/></geometry></visual>',
         "URDF link 'tip': <origin xyz=\"0 0 nan\"> refused: 'nan' is not a finite number"),
        ('<visual><geometry><box size="1 1 1e300"/></geometry></visual>',
         "URDF link 'tip': <box size=\"1 1 1e300\"> refused: '1e300' is beyond ±1e+06"),
        ('<visual><geometry><cylinder radius="0.1" length="-inf"/></geometry></visual>',
         "URDF link 'tip': <cylinder length=\"-inf\"> refused: '-inf' is not a finite number"),
        ('<inertial><mass value="nan"/></inertial>',
         "URDF link 'tip': <mass value=\"nan\"> refused: 'nan' is not a finite number"),
        ('<inertial><inertia ixx="1" ixy="0" ixz="0" iyy="1e400" iyz="0" izz="1"/></inertial>',
         "URDF link 'tip': <inertia iyy=\"1e400\"> refused: '1e400' is not a finite number"),
    ],
)
def test_non_finite_or_absurd_link_numbers_are_refused(visual, message):
    assert refusal(urdf(visual=visual)) == message


def test_unlimited_convention_of_real_robots_is_accepted():
    # example-robot-data's iris writes ±1e16 for "no limit": generous bounds keep it loading.
    root = check_urdf_text(urdf(lower="-1e16", upper="1e16", effort="50000", rpy="0 0 4.71239"))
    assert root.find("joint/limit").get("upper") == "1e16"


def test_zero_axis_is_refused_and_was_a_frozen_joint_before(monkeypatch):
    # pinocchio accepts it and the joint never moves the end effector: a silently singular robot.
    jacobian = unchecked_kinematics(monkeypatch, urdf(axis="0 0 0")).jacobian(np.array([0.3]))
    np.testing.assert_allclose(jacobian, np.zeros((3, 1)), rtol=0, atol=0)
    monkeypatch.undo()
    assert refusal(urdf(axis="0 0 0")) == (
        "URDF joint 'j': <axis xyz=\"0 0 0\"> refused: the axis is zero (it has no direction)"
    )
    # A fixed joint's axis is never used: no refusal there.
    check_urdf_text(urdf(kind="fixed", axis="0 0 0"))


def test_inverted_limits_are_refused():
    assert refusal(urdf(lower="1", upper="-1")) == "URDF joint 'j': <limit> refused: lower 1 is above upper -1"
    check_urdf_text(urdf(lower="0", upper="0"))  # a locked joint is legal


def test_too_many_joints_are_refused_with_the_count():
    links = "".join(f'<link name="l{i}"/>' for i in range(MAX_URDF_JOINTS + 2))
    joints = "".join(
        f'<joint name="j{i}" type="continuous"><parent link="l{i}"/><child link="l{i + 1}"/></joint>'
        for i in range(MAX_URDF_JOINTS + 1)
    )
    assert refusal(f'<robot name="long">{links}{joints}</robot>') == (
        f"URDF refused: it has {MAX_URDF_JOINTS + 1} joints; at most {MAX_URDF_JOINTS} are supported"
    )
    # Exactly the cap is fine (the planar500 arm has 500 joints).
    assert len(check_urdf_text(f'<robot name="long">{links}{joints[: joints.rindex("<joint")]}</robot>').findall("joint")) == 500


def test_a_flood_of_tags_is_refused_before_parsing(monkeypatch):
    def no_parser(*args, **kwargs):
        raise AssertionError("the XML parser saw the tag flood")

    monkeypatch.setattr(urdf_safety.ET, "fromstring", no_parser)
    text = '<robot name="x">' + "<a/>" * MAX_URDF_ELEMENTS + "</robot>"
    assert refusal(text) == (
        f"URDF refused: it has {MAX_URDF_ELEMENTS + 2} tags; at most {MAX_URDF_ELEMENTS} are accepted"
    )


# --- COLLADA meshes ---------------------------------------------------------------------------

COLLADA_BOMB = (
    '<?xml version="1.0"?>\n<!DOCTYPE COLLADA [\n <!ENTITY a "aaaaaaaaaa">\n'
    + "".join(f' <!ENTITY a{i} "{("&a" + (str(i - 1) if i > 1 else "") + ";") * 10}">\n' for i in range(1, 9))
    + ']>\n<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
    "<asset><title>&a8;</title></asset></COLLADA>\n"
)
PLAIN_COLLADA = (
    '<?xml version="1.0" encoding="utf-8"?>\n'
    '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1"><asset/></COLLADA>\n'
)


@pytest.fixture
def dae_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "robot"
    (folder / "meshes").mkdir(parents=True)
    return folder


def write_robot(folder: Path, mesh: str) -> Path:
    path = folder / "robot.urdf"
    path.write_text(urdf(visual=f'<visual><geometry><mesh filename="{mesh}"/></geometry></visual>'))
    return path


def test_collada_entity_bomb_is_refused_before_any_parser(dae_folder, monkeypatch):
    (dae_folder / "meshes" / "bomb.dae").write_text(COLLADA_BOMB)
    path = write_robot(dae_folder, "meshes/bomb.dae")

    def no_parser(*args, **kwargs):
        raise AssertionError("a parser saw the COLLADA bomb")

    monkeypatch.setattr(yourdfpy.URDF, "load", no_parser)
    with pytest.raises(RobotError) as info:
        load_robot(str(path), ee_frame="tip")
    assert str(info.value) == (
        "URDF mesh 'meshes/bomb.dae' refused: the COLLADA file contains a <!DOCTYPE declaration "
        "(entity declarations are not allowed)"
    )


def test_collada_declaration_across_a_chunk_boundary_is_found(dae_folder, monkeypatch):
    monkeypatch.setattr(urdf_safety, "_COLLADA_CHUNK", 64)
    mesh = dae_folder / "meshes" / "late.dae"
    # A long comment pushes the declaration across the boundary of the second and third reads
    # (bytes 4 + 64 k): neither chunk alone holds "<!ENTITY".
    text = '<?xml version="1.0"?>\n<!--' + "x" * 98 + '-->\n<!ENTITY e "boom">\n<COLLADA/>\n'
    start = text.index("<!ENTITY")
    assert start < 4 + 2 * 64 < start + len("<!ENTITY")
    mesh.write_text(text)
    with pytest.raises(RobotError) as info:
        check_collada_file(mesh, "meshes/late.dae")
    assert str(info.value) == (
        "URDF mesh 'meshes/late.dae' refused: the COLLADA file contains a <!ENTITY declaration "
        "(entity declarations are not allowed)"
    )


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be", "utf-32"])
def test_collada_in_a_wide_encoding_is_refused(dae_folder, encoding):
    # A byte scan for "<!DOCTYPE" sees nothing in UTF-16, while lxml would decode and expand it.
    (dae_folder / "meshes" / "wide.DAE").write_bytes(COLLADA_BOMB.replace('"1.0"?', f'"1.0" encoding="{encoding}"?').encode(encoding))
    with pytest.raises(RobotError) as info:
        load_robot(str(write_robot(dae_folder, "meshes/wide.DAE")), ee_frame="tip")
    assert str(info.value) == (
        "URDF mesh 'meshes/wide.DAE' refused: the COLLADA file is not UTF-8 text "
        "(a declaration could hide in another encoding)"
    )


def test_plain_collada_and_a_missing_mesh_are_accepted(dae_folder):
    (dae_folder / "meshes" / "part.dae").write_text(PLAIN_COLLADA)
    robot = load_robot(str(write_robot(dae_folder, "meshes/part.dae")), ee_frame="tip")
    assert robot.kinematics.joint_names == ("j",)
    # A mesh that does not exist is nothing to scan (rendering then skips it).
    assert load_robot(str(write_robot(dae_folder, "meshes/absent.dae")), ee_frame="tip").urdf_dir == dae_folder.resolve()


def test_shipped_and_example_robot_data_meshes_still_load():
    # 286 .dae meshes in example-robot-data carry no declaration: the scan refuses none of them.
    if example_robot_data_root() is None:
        pytest.skip("example-robot-data is not installed")
    robot = load_robot("panda")
    assert any(name.endswith(".dae") for name in robot.urdf_text.split('"'))
    assert len(urdf_model(robot).scene.geometry) > 0


# --- the scene reads meshes only from inside the folder ----------------------------------------

DECOY_STL = "solid d\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid d\n"


def test_scene_never_reads_a_mesh_from_a_parent_folder(tmp_path):
    # package://pkg/meshes/decoy.stl resolves inside the folder (where it is missing); yourdfpy's
    # magic handler would then find tmp/meshes/decoy.stl one level up, outside the folder.
    folder = tmp_path / "robot"
    folder.mkdir()
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "decoy.stl").write_text(DECOY_STL)
    robot = load_robot(str(write_robot(folder, "package://pkg/meshes/decoy.stl")), ee_frame="tip")
    magic = yourdfpy.filename_handler_magic("package://pkg/meshes/decoy.stl", dir=str(folder))
    assert Path(magic).resolve() == (tmp_path / "meshes" / "decoy.stl").resolve(), "the hole the scene must avoid"
    assert list(urdf_model(robot).scene.geometry) == []


def test_filename_handler_takes_yourdfpys_keyword(dae_folder):
    (dae_folder / "meshes" / "part.stl").write_text(DECOY_STL)
    handler = filename_handler(dae_folder)
    assert handler(fname="meshes/part.stl") == str(dae_folder.resolve() / "meshes" / "part.stl")
    model = yourdfpy.URDF.load(
        io.BytesIO(urdf(visual='<visual><geometry><mesh filename="meshes/part.stl"/></geometry></visual>').encode()),
        build_scene_graph=True, load_meshes=True, filename_handler=handler,
    )
    assert len(model.scene.geometry) == 1


# --- encodings (issue 10) ----------------------------------------------------------------------


def utf7_hidden(document: str) -> str:
    """``document`` with every ``<`` and ``>`` in UTF-7 (``+ADw-``, ``+AD4-``), declared UTF-7."""
    return '<?xml version="1.0" encoding="UTF-7"?>\n' + document.replace("<", "+ADw-").replace(">", "+AD4-")


def test_lxml_expands_entities_a_utf7_declaration_hides_from_a_byte_scan():
    # The threat, shown: no "<!ENTITY" in the bytes, yet lxml decodes UTF-7 and expands it.
    import io

    from lxml import etree

    hidden = utf7_hidden('<!DOCTYPE robot [<!ENTITY a "AAAAAAAAAA">]><robot name="&a;"><link name="b"/></robot>')
    assert urdf_safety._DECLARATION.search(hidden) is None
    assert etree.parse(io.BytesIO(hidden.encode())).getroot().get("name") == "AAAAAAAAAA"


def test_a_urdf_declaring_another_encoding_is_refused():
    for name in ("UTF-7", "utf-16", "latin-1", "ebcdic-cp-us"):
        text = f'<?xml version="1.0" encoding="{name}"?>\n' + urdf()
        assert refusal(text) == (
            f"URDF refused: it declares encoding {name!r}; only UTF-8 (or ASCII) is accepted "
            "(another encoding could hide a declaration)"
        )
    for name in ("UTF-8", "utf8", "US-ASCII"):
        check_urdf_text(f"<?xml version='1.0' encoding='{name}'?>\n" + urdf())


def test_a_collada_mesh_declaring_utf7_is_refused_before_any_parser(dae_folder, monkeypatch):
    (dae_folder / "meshes" / "seven.dae").write_text(utf7_hidden(COLLADA_BOMB.split("?>", 1)[1]))
    assert b"<!ENTITY" not in (dae_folder / "meshes" / "seven.dae").read_bytes()

    def no_parser(*args, **kwargs):
        raise AssertionError("a parser saw the COLLADA bomb")

    monkeypatch.setattr(yourdfpy.URDF, "load", no_parser)
    with pytest.raises(RobotError) as info:
        load_robot(str(write_robot(dae_folder, "meshes/seven.dae")), ee_frame="tip")
    assert str(info.value) == (
        "URDF mesh 'meshes/seven.dae' refused: the COLLADA file: it declares encoding 'UTF-7'; only UTF-8 "
        "(or ASCII) is accepted (another encoding could hide a declaration)"
    )


def test_defusedxml_refuses_a_dtd_the_text_scan_missed(monkeypatch):
    # Second line of defence: with the scan disabled, the parser itself refuses the DTD.
    monkeypatch.setattr(urdf_safety, "_DECLARATION", re.compile(r"(?!x)x"))
    text = '<!DOCTYPE robot [<!ENTITY a "aaaa">]>' + urdf()
    assert refusal(text) == "URDF refused: DTDForbidden (entity declarations are not allowed in a URDF)"
