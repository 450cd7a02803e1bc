"""Refuse unsafe or malformed URDF before any parser (pinocchio, yourdfpy, lxml) sees it.

A URDF from a user-supplied path is untrusted input. This module checks, with the standard
library and defusedxml, without expanding anything:

* the text is UTF-8 (no other declared encoding, :func:`declared_encoding_problem`), of bounded
  size, with no ``<!DOCTYPE`` or ``<!ENTITY`` declaration (entity bombs such as "billion laughs"
  and external entities need one), at most :data:`MAX_URDF_ELEMENTS` tags (counted before
  parsing, so a flood of tiny elements cannot make the parser allocate gigabytes) and
  :data:`MAX_URDF_JOINTS` joints;
* it is well-formed XML (parsed by defusedxml with DTDs, entities and external references
  forbidden, a second line of defence) with the structure the URDF parsers need (a ``<robot>``
  root, named links, joints of a known type with existing parent and child links, limits on
  revolute and prismatic joints), so errors get a one-line reason instead of a C++ trace;
* its numbers are plain finite decimals of sane magnitude, a movable joint's axis is not zero and
  its lower limit is not above its upper one: ``1e308`` in an origin would otherwise turn the
  kinematics into inf, and a zero axis make a silently frozen joint;
* every ``<mesh>``/``<texture>`` ``filename=`` resolves inside the robot's folder
  (:func:`resolve_resource`), and an existing COLLADA mesh is scanned as bytes, never parsed
  (:func:`check_collada_file`). No other file is opened.
"""

from __future__ import annotations

import math
import os
import re
import stat
import xml.etree.ElementTree as ET

import defusedxml
import defusedxml.ElementTree as SafeET
from pathlib import Path
from typing import Callable
from urllib.parse import unquote, urlparse

from fltve_lab.errors import RobotError

#: Largest URDF file accepted, in bytes. Real robot descriptions are far smaller.
MAX_URDF_BYTES = 20 * 1024 * 1024

#: Most tags (``<`` characters) accepted in a URDF; example-robot-data's largest has ~6,400.
MAX_URDF_ELEMENTS = 100_000

#: Most joints accepted (the planar arms go up to 500 links; real robots have far fewer).
MAX_URDF_JOINTS = 500

#: Largest magnitude of a length (m), angle (rad), axis component or scale factor.
MAX_GEOMETRY = 1e6

#: Largest magnitude of a joint limit, effort, velocity, mass or inertia. Some URDFs write
#: ±1e16 for "unlimited" (example-robot-data's iris), so the bound is generous; it is there to
#: refuse 1e308-style values whose sums and midpoints overflow to inf.
MAX_LIMIT = 1e18

_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
_MOVABLE_WITH_AXIS = ("revolute", "continuous", "prismatic", "planar")
_DECLARATION = re.compile(r"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)
_DECLARATION_BYTES = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)
# A plain decimal as urdfdom reads it; float() alone would also take "nan", "inf" and "1_0".
_DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)

# (tag, attribute) -> (how many numbers, largest magnitude), for elements inside <link>/<joint>.
_NUMERIC_ATTRIBUTES: dict[tuple[str, str], tuple[int, float]] = {
    ("origin", "xyz"): (3, MAX_GEOMETRY),
    ("origin", "rpy"): (3, MAX_GEOMETRY),
    ("axis", "xyz"): (3, MAX_GEOMETRY),
    ("limit", "lower"): (1, MAX_LIMIT),
    ("limit", "upper"): (1, MAX_LIMIT),
    ("limit", "effort"): (1, MAX_LIMIT),
    ("limit", "velocity"): (1, MAX_LIMIT),
    ("mesh", "scale"): (3, MAX_GEOMETRY),
    ("box", "size"): (3, MAX_GEOMETRY),
    ("cylinder", "radius"): (1, MAX_GEOMETRY),
    ("cylinder", "length"): (1, MAX_GEOMETRY),
    ("sphere", "radius"): (1, MAX_GEOMETRY),
    ("mass", "value"): (1, MAX_LIMIT),
    **{("inertia", name): (1, MAX_LIMIT) for name in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")},
}
_COLLADA_CHUNK = 1 << 20
# The XML declaration at the very start of a document, and the encoding it names.
_XML_DECLARATION = re.compile(rb"^(?:\xef\xbb\xbf)?\s*<\?xml\b(?P<body>[^>]{0,500}?)\?>")
_ENCODING = re.compile(rb"""\bencoding\s*=\s*(?P<quote>["'])(?P<name>[A-Za-z0-9._-]{1,40})(?P=quote)""")
_ACCEPTED_ENCODINGS = ("utf-8", "utf8", "us-ascii", "ascii")


def declared_encoding_problem(head: bytes) -> str | None:
    """Why the encoding declared in ``head`` (a document's first bytes) is refused, or None.

    A parser decodes the document as its declaration says, so in UTF-7 ``+ADw-!DOCTYPE``
    *is* ``<!DOCTYPE``: a byte or text scan for declarations sees nothing while lxml (the
    scene's and pycollada's parser) then expands the entities. Only UTF-8 and its ASCII
    subset are accepted (or no declaration), so what the checks read is what every parser reads.
    """
    declaration = _XML_DECLARATION.match(head)
    if declaration is None:
        return None  # no declaration: XML defaults to UTF-8
    body = declaration.group("body")
    if b"encoding" not in body:
        return None
    encoding = _ENCODING.search(body)
    if encoding is None:
        return "its XML declaration names an encoding this check cannot read"
    name = encoding.group("name").decode("ascii")
    if name.lower() not in _ACCEPTED_ENCODINGS:
        return f"it declares encoding {name!r}; only UTF-8 (or ASCII) is accepted (another encoding could hide a declaration)"
    return None


def check_urdf_text(text: str) -> ET.Element:
    """The parsed ``<robot>`` root of URDF text that passes the checks of the module docstring.

    Raises:
        RobotError: With a one-line reason if the text is too large, declares a DOCTYPE or
            ENTITY, is not well-formed XML, or is not a usable URDF.
    """
    if len(text) > MAX_URDF_BYTES:
        raise RobotError(f"URDF refused: larger than {MAX_URDF_BYTES} bytes")
    problem = declared_encoding_problem(text[:600].encode("utf-8", "replace"))
    if problem is not None:
        raise RobotError(f"URDF refused: {problem}")
    match = _DECLARATION.search(text)
    if match:
        raise RobotError(
            f"URDF refused: it contains a <!{match.group(1).upper()} declaration "
            "(entity declarations are not allowed in a URDF)"
        )
    tags = text.count("<")
    if tags > MAX_URDF_ELEMENTS:
        raise RobotError(f"URDF refused: it has {tags} tags; at most {MAX_URDF_ELEMENTS} are accepted")
    try:
        # defusedxml refuses any DTD, entity or external reference the text scan above might
        # still have missed (a second line of defence against XML bombs).
        root = SafeET.fromstring(text, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except ET.ParseError as err:
        raise RobotError(f"URDF is not well-formed XML: {err}") from None
    except defusedxml.DefusedXmlException as err:
        raise RobotError(f"URDF refused: {type(err).__name__} (entity declarations are not allowed in a URDF)") from None
    _check_structure(root)
    return root


def _check_structure(root: ET.Element) -> None:
    """Raise RobotError naming the first structural problem of a parsed URDF."""
    if root.tag != "robot":
        raise RobotError(f"URDF root element must be <robot>, not <{root.tag}>")
    links = [link.get("name") for link in root.findall("link")]
    if not links:
        raise RobotError("URDF has no <link> elements")
    if None in links or "" in links:
        raise RobotError("URDF has a <link> without a name")
    joints = root.findall("joint")
    if len(joints) > MAX_URDF_JOINTS:
        raise RobotError(f"URDF refused: it has {len(joints)} joints; at most {MAX_URDF_JOINTS} are supported")
    for joint in joints:
        name = joint.get("name")
        kind = joint.get("type")
        if not name:
            raise RobotError("URDF has a <joint> without a name")
        if kind not in _JOINT_TYPES:
            raise RobotError(
                f"URDF joint {name!r} has type {kind!r}; valid types: {', '.join(_JOINT_TYPES)}"
            )
        for role in ("parent", "child"):
            element = joint.find(role)
            link = None if element is None else element.get("link")
            if link not in links:
                raise RobotError(f"URDF joint {name!r} names {role} link {link!r}, which is not defined")
        if kind in ("revolute", "prismatic") and joint.find("limit") is None:
            raise RobotError(f"URDF joint {name!r} is {kind} but has no <limit> element")
    for owner in root:
        if owner.tag in ("link", "joint"):
            _check_numbers(owner)


def _numbers(owner: str, element: ET.Element, attribute: str, count: int, bound: float) -> list[float] | None:
    """The values of a numeric attribute, or None if absent; RobotError if not sane numbers."""
    value = element.get(attribute)
    if value is None:
        return None
    where = f'URDF {owner}: <{element.tag} {attribute}="{value}"> refused'
    tokens = value.split()
    if len(tokens) != count:
        raise RobotError(f"{where}: expected {count} number{'s' if count > 1 else ''}, got {len(tokens)}")
    numbers = []
    for token in tokens:
        if _NON_FINITE.fullmatch(token):
            raise RobotError(f"{where}: {token!r} is not a finite number")
        if not _DECIMAL.fullmatch(token):
            raise RobotError(f"{where}: {token!r} is not a decimal number")
        number = float(token)
        if not math.isfinite(number):  # e.g. 1e999 overflows to inf
            raise RobotError(f"{where}: {token!r} is not a finite number")
        if abs(number) > bound:
            raise RobotError(f"{where}: {token!r} is beyond ±{bound:g}")
        numbers.append(number)
    return numbers


def _check_numbers(owner: ET.Element) -> None:
    """Check every numeric attribute inside one ``<link>`` or ``<joint>``."""
    label = f"{owner.tag} {owner.get('name')!r}"
    for element in owner.iter():
        for (tag, attribute), (count, bound) in _NUMERIC_ATTRIBUTES.items():
            if element.tag == tag:
                _numbers(label, element, attribute, count, bound)
    if owner.tag != "joint" or owner.get("type") not in _MOVABLE_WITH_AXIS:
        return
    axis = owner.find("axis")
    xyz = None if axis is None else _numbers(label, axis, "xyz", 3, MAX_GEOMETRY)
    if xyz is not None and not any(xyz):
        # pinocchio accepts it and builds a joint that never moves the arm (J column = 0).
        raise RobotError(f'URDF {label}: <axis xyz="{axis.get("xyz")}"> refused: the axis is zero (it has no direction)')
    limit = owner.find("limit")
    if limit is not None and owner.get("type") in ("revolute", "prismatic"):
        lower = _numbers(label, limit, "lower", 1, MAX_LIMIT)
        upper = _numbers(label, limit, "upper", 1, MAX_LIMIT)
        if lower is not None and upper is not None and lower[0] > upper[0]:
            raise RobotError(
                f"URDF {label}: <limit> refused: lower {limit.get('lower')} is above upper {limit.get('upper')}"
            )


def resolve_resource(filename: str, folder: Path) -> Path:
    """Resolve a URDF ``filename=`` (path, ``file://`` or ``package://`` URL) to a path inside ``folder``.

    ``package://NAME/REST`` is tried as ``folder/REST`` and ``folder/NAME/REST`` (both must stay
    inside); absolute paths or ``file://`` URLs elsewhere, ``..`` escapes, symlinks leading out and
    remote URLs are refused.

    Returns:
        The resolved path (symlinks followed): the first candidate that exists, else the
        first candidate; it need not exist.

    Raises:
        RobotError: If the path would leave ``folder`` or uses an unsupported URL scheme.
    """
    root = folder.resolve()
    parsed = urlparse(filename)
    scheme = parsed.scheme.lower()
    if scheme == "package":
        rest = unquote(parsed.path).lstrip("/")
        candidates = [root / rest, root / parsed.netloc / rest]
    elif scheme == "file":
        if parsed.netloc not in ("", "localhost"):
            raise RobotError(f"URDF mesh path {filename!r} refused: file URL with a host")
        candidates = [Path(unquote(parsed.path))]
    elif scheme and len(scheme) > 1:  # one letter is a Windows drive, i.e. a plain path
        raise RobotError(f"URDF mesh path {filename!r} refused: URL scheme {scheme!r} is not supported")
    else:
        candidates = [root / filename]  # an absolute filename replaces root here
    resolved = [candidate.resolve() for candidate in candidates]
    for path in resolved:
        if not path.is_relative_to(root):
            raise RobotError(f"URDF mesh path {filename!r} refused: it resolves outside the robot folder {root}")
    return next((path for path in resolved if path.exists()), resolved[0])


def filename_handler(folder: Path) -> Callable[[str], str]:
    """A yourdfpy ``filename_handler`` that only returns paths inside ``folder`` (:func:`resolve_resource`,
    RobotError otherwise): yourdfpy's default searches parent folders for ``package://`` paths."""

    return lambda fname: str(resolve_resource(fname, folder))  # yourdfpy passes the keyword ``fname``


def check_resources(root: ET.Element, folder: Path | None) -> None:
    """Check that every ``<mesh>``/``<texture>`` ``filename=`` stays inside ``folder``.

    Other ``filename=`` attributes (e.g. Gazebo ``<plugin>`` libraries) are never read by the
    parsers used here. With ``folder`` None (URDF text) any file reference is refused, since
    nothing could anchor it.

    Raises:
        RobotError: On the first file reference that is refused.
    """
    for element in root.iter():
        if element.tag not in ("mesh", "texture"):
            continue
        filename = element.get("filename")
        if filename is None:
            continue
        if folder is None:
            raise RobotError(f"URDF mesh path {filename!r} refused: the URDF text has no folder to resolve it in")
        path = resolve_resource(filename, folder)
        if element.tag == "mesh" and path.suffix.lower() == ".dae" and path.is_file():
            check_collada_file(path, filename)


def check_collada_file(path: Path, filename: str) -> None:
    """Refuse a COLLADA mesh that declares a DOCTYPE or ENTITY, without parsing it.

    trimesh loads ``.dae`` through pycollada and lxml, whose default parser expands internal
    entities, so an entity bomb in a mesh is as dangerous as one in the URDF. The file is
    streamed in 1 MiB chunks (overlapping, so a declaration across a boundary is seen).

    Raises:
        RobotError: The file (``path``, ``filename`` in the URDF) has a declaration, starts like
            UTF-16/UTF-32 text, or declares any encoding but UTF-8/ASCII (in all of which a byte
            scan for ``<!DOCTYPE`` would see nothing, while the XML parser would).
    """
    with path.open("rb") as stream:
        head = stream.read(4)
        if head.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\x00" in head:
            raise RobotError(
                f"URDF mesh {filename!r} refused: the COLLADA file is not UTF-8 text "
                "(a declaration could hide in another encoding)"
            )
        head += stream.read(600)
        problem = declared_encoding_problem(head)
        if problem is not None:
            raise RobotError(f"URDF mesh {filename!r} refused: the COLLADA file: {problem}")
        window = head
        while True:
            match = _DECLARATION_BYTES.search(window)
            if match:
                raise RobotError(
                    f"URDF mesh {filename!r} refused: the COLLADA file contains a "
                    f"<!{match.group(1).decode().upper()} declaration (entity declarations are not allowed)"
                )
            chunk = stream.read(_COLLADA_CHUNK)
            if not chunk:
                return
            window = window[-64:] + chunk


def read_urdf_file(path: str | Path, folder: Path | None = None) -> str:
    """The text of a ``.urdf`` file, safe for pinocchio or yourdfpy: every check, mesh paths included.

    Args:
        path: Path of the ``.urdf`` file.
        folder: The robot's folder that mesh paths must stay in; default the file's folder.

    Raises:
        RobotError: If the file is missing, too large, not UTF-8, or fails any check above.
    """
    path = Path(path)
    try:
        info = path.stat()
    except OSError:
        raise RobotError(f"URDF file not found: {path}") from None
    # Only a regular file with content: a FIFO or device would block or stream forever, and
    # /proc, /sys pseudo-files (/proc/kmsg, /proc/self/mem) report size 0 yet hang or fail on read.
    if not stat.S_ISREG(info.st_mode):
        raise RobotError(f"URDF refused: {path} is not a regular file; give a .urdf file")
    if info.st_size == 0:
        raise RobotError(f"URDF refused: {path} is empty (size 0, or a /proc-style pseudo-file); give a .urdf file")
    try:
        # O_NONBLOCK: if the file was swapped for a FIFO since stat, open and read do not hang.
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(descriptor, "rb") as handle:
            if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
                raise RobotError(f"URDF refused: {path} is not a regular file; give a .urdf file")
            data = handle.read(MAX_URDF_BYTES + 1)  # one byte more than allowed: what st_size says is not trusted
    except OSError as error:
        raise RobotError(f"URDF {path} cannot be read: {error.strerror}") from None
    if len(data) > MAX_URDF_BYTES:
        raise RobotError(f"URDF refused: {path} is larger than {MAX_URDF_BYTES} bytes")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise RobotError(f"URDF {path} is not UTF-8 text: {err.reason} at byte {err.start}") from None
    root = check_urdf_text(text)
    check_resources(root, path.parent if folder is None else folder)
    return text
