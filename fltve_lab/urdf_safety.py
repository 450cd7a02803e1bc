"""Refuse unsafe or malformed URDF before any parser (pinocchio, yourdfpy, lxml) sees it.

A URDF from a user-supplied path is untrusted input. This module checks, with the standard
library only and without expanding anything:

* the text is UTF-8, of bounded size, and contains no ``<!DOCTYPE`` or ``<!ENTITY``
  declaration (entity bombs such as "billion laughs" and external entities need one, so no
  entity is ever expanded);
* it is well-formed XML whose root is ``<robot>``, with the structure the URDF parsers need
  (named links, joints of a known type with existing parent and child links, limits on
  revolute and prismatic joints), so errors get a one-line reason instead of a C++ trace;
* every ``filename=`` of a ``<mesh>`` or ``<texture>`` resolves inside the robot's folder:
  absolute paths elsewhere, ``..`` escapes, symlinks leading out, ``file://`` URLs outside the
  folder and remote URLs are refused. ``package://NAME/REST`` is resolved against the folder
  (as ``folder/REST`` and ``folder/NAME/REST``; both must stay inside).

No file other than the URDF itself is opened here.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable
from urllib.parse import unquote, urlparse

from fltve_lab.errors import RobotError

#: Largest URDF file accepted, in bytes. Real robot descriptions are far smaller.
MAX_URDF_BYTES = 20 * 1024 * 1024

_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
_DECLARATION = re.compile(r"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def check_urdf_text(text: str) -> ET.Element:
    """Check URDF text for declarations, well-formedness and basic URDF structure.

    Args:
        text: The URDF document.

    Returns:
        The parsed root ``<robot>`` element.

    Raises:
        RobotError: With a one-line reason if the text is too large, declares a DOCTYPE or
            ENTITY, is not well-formed XML, or is not a usable URDF.
    """
    if len(text) > MAX_URDF_BYTES:
        raise RobotError(f"URDF refused: larger than {MAX_URDF_BYTES} bytes")
    match = _DECLARATION.search(text)
    if match:
        raise RobotError(
            f"URDF refused: it contains a <!{match.group(1).upper()} declaration "
            "(entity declarations are not allowed in a URDF)"
        )
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise RobotError(f"URDF is not well-formed XML: {err}") from None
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
    for joint in root.findall("joint"):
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


def resolve_resource(filename: str, folder: Path) -> Path:
    """Resolve a URDF ``filename=`` attribute to a path inside ``folder``.

    Args:
        filename: The attribute value: a relative or absolute path, ``file://`` or
            ``package://`` URL.
        folder: The robot's folder (normally the folder holding the URDF file).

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
    """A yourdfpy ``filename_handler`` that only ever returns paths inside ``folder``.

    Use it when rendering a checked URDF, e.g.
    ``yourdfpy.URDF.load(io.BytesIO(text.encode()), mesh_dir=str(folder),
    filename_handler=filename_handler(folder))``; yourdfpy's default handler searches
    parent folders for ``package://`` paths.

    Args:
        folder: The robot's folder.

    Returns:
        A function mapping a URDF filename to a path string; it raises RobotError for a
        filename that would leave the folder.
    """

    def handle(filename: str) -> str:
        return str(resolve_resource(filename, folder))

    return handle


def check_resources(root: ET.Element, folder: Path | None) -> None:
    """Check that every ``<mesh>``/``<texture>`` ``filename=`` stays inside ``folder``.

    Other ``filename=`` attributes (e.g. Gazebo ``<plugin>`` libraries) are never read by
    the parsers used here and are left alone.

    Args:
        root: Parsed URDF root element (from :func:`check_urdf_text`).
        folder: The robot's folder, or None for URDF text without one (then any file
            reference is refused, since nothing could anchor it).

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
        resolve_resource(filename, folder)


def read_urdf_file(path: str | Path, folder: Path | None = None) -> str:
    """Read and fully check a URDF file, including its mesh paths.

    Args:
        path: Path of the ``.urdf`` file.
        folder: The robot's folder that mesh paths must stay in; default the file's folder.

    Returns:
        The URDF text, safe to hand to pinocchio or yourdfpy.

    Raises:
        RobotError: If the file is missing, too large, not UTF-8, or fails any check above.
    """
    path = Path(path)
    if not path.is_file():
        raise RobotError(f"URDF file not found: {path}")
    size = path.stat().st_size
    if size > MAX_URDF_BYTES:
        raise RobotError(f"URDF refused: {path} is larger than {MAX_URDF_BYTES} bytes")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise RobotError(f"URDF {path} is not UTF-8 text: {err.reason} at byte {err.start}") from None
    root = check_urdf_text(text)
    check_resources(root, path.parent if folder is None else folder)
    return text
