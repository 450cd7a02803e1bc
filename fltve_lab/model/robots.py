"""Robots by name: kinematics, URDF for rendering, end-effector frame and initial joints.

``load_robot`` understands:

* ``"planar6"``: the paper's six-link planar arm (1 m links, Section V initial joints);
* ``"planar<N>"``, 2 ≤ N ≤ 500: the same arm with N links, starting in a gentle curl;
* ``"arm7"``: a 7-DOF spatial arm with KUKA LBR iiwa 7 R800 dimensions (shipped asset);
* arms of the optional ``example-robot-data`` package (``pip install "fltve-lab[robots]"``):
  ``"panda"``, ``"ur3"``, ``"ur5"``, ``"ur10"``, ``"kinova"``, ``"xarm7"``, ``"z1"``;
* a path to a ``.urdf`` file.

Every URDF file, shipped or not, is checked by :mod:`fltve_lab.model.urdf_safety` before any
parser sees it.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from fltve_lab.errors import RobotError
from fltve_lab.model.kinematics import Kinematics, PlanarArm, UrdfKinematics, build_model, planar_urdf
from fltve_lab.model.urdf_safety import read_urdf_file

ASSETS = Path(__file__).resolve().parent.parent / "assets"

#: The paper's initial joint angles (Section V), radians.
PAPER_Q0 = np.array([3 * math.pi / 4, -math.pi / 2, -math.pi / 4, math.pi / 6, math.pi / 3, -math.pi / 6])

#: Initial joints of arm7, radians: shoulder and elbow bent, wrist tilted (far from singular).
ARM7_Q0 = np.array([0.3, 0.6, -0.2, 1.2, 0.3, -0.9, 0.0])

MAX_PLANAR_LINKS = 500

# UR "up" pose (shoulder lifted, elbow and wrists at right angles), radians.
_UR_HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

# Kinova j2s6s200 start pose (radians), chosen by measurement; see _ERD_ARMS.
KINOVA_Q0 = (0.0, 3.4, 4.0, 0.0, 1.5, 0.0)

# example-robot-data arms: URDF path under ``robots/``, preferred end-effector frames, q0.
_ERD_ARMS: dict[str, tuple[str, tuple[str, ...], tuple[float, ...] | None]] = {
    "panda": (
        "panda_description/urdf/panda.urdf",
        ("panda_hand_tcp", "panda_hand"),
        (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4),
    ),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", ("tool0",), _UR_HOME),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", ("tool0",), _UR_HOME),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", ("tool0",), _UR_HOME),
    # Kinova Gen2 j2s6s200: URDF's default pose is folded (σ_min(J) = 0.065 m/rad) and FLTVE
    # diverges within seconds there; this elbow-out pose (σ_min 0.36, inside the URDF limits)
    # tracks the paper's path and the circle at ±15° and ±30° for 80 s (measured).
    "kinova": ("kinova_description/robots/kinova.urdf", ("j2s6s200_end_effector",), KINOVA_Q0),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", ("link_eef",), None),
    "z1": ("z1_description/urdf/z1.urdf", ("link06",), None),
}

ROBOT_CHOICES: tuple[str, ...] = ("planar6", "planarN", "arm7", *_ERD_ARMS, "PATH.urdf")


@dataclass(frozen=True, eq=False)
class Robot:
    """A robot ready for the controllers and the lab.

    Attributes:
        name: "planar6", "planar12", "arm7", "panda", ... or the URDF path as given.
        kinematics: f(q) and J(q); analytic :class:`PlanarArm` for planar arms.
        urdf_text: URDF for rendering (e.g. with yourdfpy), already safety-checked.
        urdf_dir: Folder that mesh paths resolve against (None for generated text).
        ee_frame: End-effector frame name in ``urdf_text``.
        q0: Default initial joints, radians (read-only array of length n).
        axes: Tracked world axes, "xy" for planar arms, "xyz" for spatial ones.
        description: One line for help text and the lab.
    """

    name: str
    kinematics: Kinematics
    urdf_text: str
    urdf_dir: Path | None
    ee_frame: str
    q0: np.ndarray
    axes: str
    description: str


def planar_q0(n: int) -> np.ndarray:
    """Initial joints of an n-link (n ≥ 2) planar arm, radians.

    The paper's Section V angles for n = 6; otherwise a gentle curl: the first link points
    up (π/2) and the arm bends right by π/2 in total, spread evenly over joints 2..n. The link
    directions all differ, so the 2×n Jacobian has full rank (the arm is not stretched).
    """
    if n == 6:
        return PAPER_Q0.copy()
    q0 = np.full(n, -math.pi / (2 * (n - 1)))
    q0[0] = math.pi / 2
    return q0


def load_robot(name: str, ee_frame: str | None = None, axes: str | None = None) -> Robot:
    """Load a robot by name or URDF path.

    Args:
        name: One of :data:`ROBOT_CHOICES` ("planar<N>" for any 2 ≤ N ≤ 500) or a path to a
            ``.urdf`` file.
        ee_frame: End-effector frame; default "ee" for planar arms and arm7, the usual tool
            frame for example-robot-data arms, the last frame of the model for a URDF path.
        axes: Tracked world axes (subset of "xyz" in order); default "xy" for planar arms,
            "xyz" otherwise. A planar arm with other axes or frame uses the URDF model.

    Raises:
        RobotError: Unknown name (the message lists the choices), missing optional package,
            unparsable or unsafe URDF.
        FrameNotFound: If ``ee_frame`` is not in the model (the message lists the frames).
        ConfigurationError: If ``axes`` is invalid.
    """
    match = re.fullmatch(r"planar(\d+)", name)
    if match:
        return _planar(int(match.group(1)), ee_frame, axes)
    if name == "arm7":
        return _from_file(name, ASSETS / "arm7.urdf", ee_frame or "ee", axes, ARM7_Q0, _ARM7_DESCRIPTION)
    if name in _ERD_ARMS:
        return _erd_robot(name, ee_frame, axes)
    if name.lower().endswith(".urdf") or _exists(name):
        # Any existing path, not only regular files: read_urdf_file refuses devices, FIFOs and
        # folders with a message that says so.
        return _from_file(name, Path(name), ee_frame, axes, None, f"URDF robot from {name}")
    raise RobotError(f"unknown robot {name!r}; choose one of: {', '.join(ROBOT_CHOICES)}")


def _exists(name: str) -> bool:
    try:
        return Path(name).exists()
    except (OSError, ValueError):  # a name too long for a path, or with a NUL byte
        return False


_ARM7_DESCRIPTION = "7-DOF spatial arm with KUKA LBR iiwa 7 R800 dimensions (0.34/0.4/0.4/0.126 m)"


def _planar(n: int, ee_frame: str | None, axes: str | None) -> Robot:
    if not 2 <= n <= MAX_PLANAR_LINKS:
        raise RobotError(f"planar<N> needs 2 <= N <= {MAX_PLANAR_LINKS}, got planar{n}")
    text = planar_urdf(n)
    frame, chosen_axes = ee_frame or "ee", axes or "xy"
    if frame == "ee" and chosen_axes == "xy":
        kinematics: Kinematics = PlanarArm([1.0] * n)
    else:
        kinematics = UrdfKinematics(text, frame, chosen_axes)
    origin = "the paper's Section V arm and initial joints" if n == 6 else "starting in a gentle curl"
    return Robot(
        name=f"planar{n}",
        kinematics=kinematics,
        urdf_text=text,
        urdf_dir=None,
        ee_frame=frame,
        q0=_frozen(planar_q0(n)[[int(name[5:]) - 1 for name in kinematics.joint_names]]),
        axes=chosen_axes,
        description=f"planar {n}-link arm, 1 m links, {origin}",
    )


def _from_file(
    name: str,
    path: Path,
    ee_frame: str | None,
    axes: str | None,
    q0: np.ndarray | tuple[float, ...] | None,
    description: str,
    folder: Path | None = None,
) -> Robot:
    """Robot from a URDF file, after every check of urdf_safety (meshes must stay in folder).

    ``q0`` lists values for the first movable joints in file order (joints locked by the choice
    of ``ee_frame`` dropped); without a value for every joint of the chain, :func:`default_q0`.
    """
    folder = (folder or path.parent).resolve()
    text = read_urdf_file(path, folder)
    full = build_model(text)
    frame = ee_frame or full.frames[len(full.frames) - 1].name
    chosen_axes = axes or "xyz"
    kinematics = UrdfKinematics(text, frame, chosen_axes)
    given = {} if q0 is None else dict(zip(list(full.names)[1:], np.asarray(q0, dtype=float)))
    if all(joint in given for joint in kinematics.joint_names):
        q0 = np.array([given[joint] for joint in kinematics.joint_names])
    else:
        q0 = default_q0(kinematics)
    return Robot(
        name=name,
        kinematics=kinematics,
        urdf_text=text,
        urdf_dir=folder,
        ee_frame=frame,
        q0=_frozen(np.asarray(q0, dtype=float)),
        axes=chosen_axes,
        description=description,
    )


def example_robot_data_root() -> Path | None:
    """Folder ``share/example-robot-data`` of the installed example-robot-data, or None."""
    candidates = []
    try:
        dist = metadata.distribution("example-robot-data")
        candidates.append(Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data"))))
    except metadata.PackageNotFoundError:
        pass
    candidates.append(Path(sys.prefix) / "share" / "example-robot-data")
    return next((c for c in candidates if (c / "robots").is_dir()), None)


def _erd_robot(name: str, ee_frame: str | None, axes: str | None) -> Robot:
    root = example_robot_data_root()
    if root is None:
        raise RobotError(
            f"robot {name!r} needs the optional example-robot-data package: pip install \"fltve-lab[robots]\""
        )
    subpath, frames, q0 = _ERD_ARMS[name]
    path = root / "robots" / subpath
    if not path.is_file():
        raise RobotError(f"robot {name!r}: {subpath} is not in the installed example-robot-data")
    if ee_frame is None:
        text = path.read_text(encoding="utf-8")
        ee_frame = next((f for f in frames if f'name="{f}"' in text), None)
    description = f"{name} from example-robot-data ({subpath})"
    return _from_file(name, path, ee_frame, axes, q0, description, folder=root)


def default_q0(kinematics: Kinematics, tries: int = 64) -> np.ndarray:
    """Joints at the midpoint of finite limits (0 where unlimited), nudged off singularity.

    If the Jacobian there is badly conditioned (σ_min < 0.05 σ_max, leaving out rows that
    vanish at 8 sampled configurations, such as z of a planar arm tracked in "xyz"),
    up to ``tries`` deterministic random nudges of up to ±0.5 rad (seeded RNG, kept inside the
    limits) are tried and the best conditioned one is returned. Limits are
    ``kinematics.lower_limits``/``upper_limits`` if present; radians (metres for prismatic joints).
    """
    n = kinematics.n_joints
    lower = np.asarray(getattr(kinematics, "lower_limits", np.full(n, -np.inf)), dtype=float)
    upper = np.asarray(getattr(kinematics, "upper_limits", np.full(n, np.inf)), dtype=float)
    finite = np.isfinite(lower) & np.isfinite(upper)
    q = np.where(finite, 0.5 * (np.where(finite, lower, 0.0) + np.where(finite, upper, 0.0)), 0.0)
    q = np.clip(q, lower, upper)
    rng = np.random.default_rng(0)
    span = np.where(finite, upper - lower, 2 * math.pi)
    inner_lo, inner_hi = lower + 0.05 * span, upper - 0.05 * span
    samples = np.clip(q + rng.uniform(-1, 1, (8, n)) * np.minimum(1.0, 0.5 * span), inner_lo, inner_hi)
    active = np.zeros(kinematics.task_dim, dtype=bool)
    for sample in samples:
        active |= np.linalg.norm(kinematics.jacobian(sample), axis=1) > 1e-12
    best, best_ratio = q, _conditioning(kinematics, q, active)
    for _ in range(tries):
        if best_ratio >= 0.05:
            break
        candidate = np.clip(q + rng.uniform(-0.5, 0.5, n) * np.minimum(1.0, 0.5 * span), inner_lo, inner_hi)
        ratio = _conditioning(kinematics, candidate, active)
        if ratio > best_ratio:
            best, best_ratio = candidate, ratio
    return best


def _conditioning(kinematics: Kinematics, q: np.ndarray, rows: np.ndarray) -> float:
    """σ_min / σ_max of the chosen rows of J(q); 0 if they are all zero."""
    jac = kinematics.jacobian(q)[rows]
    if jac.size == 0:
        return 0.0
    sigma = np.linalg.svd(jac, compute_uv=False)
    return float(sigma[-1] / sigma[0]) if sigma[0] > 0 else 0.0


def _frozen(q: np.ndarray) -> np.ndarray:
    q = np.array(q, dtype=float)
    q.setflags(write=False)
    return q


__all__ = ["ROBOT_CHOICES", "Robot", "default_q0", "example_robot_data_root", "load_robot", "planar_q0"]
