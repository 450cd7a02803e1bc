"""The scene's geometry, free of viser: where the arms stand (overlaid, or side by side: beside or
below FLTVE, whichever shows them larger), where a tab's camera stands to show them whole on its
canvas, and the drag target's reachable regions (the reach circle, and where FLTVE reaches inside
its band)."""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.errors import FltveError
from fltve_lab.lab.snapshot import REACH_FRACTION, LabSnapshot, RobotView
from fltve_lab.model.kinematics import PlanarArm, parse_axes
from fltve_lab.model.limits import BandWorkspace, band_workspace

__all__ = ["SIDE_BY_SIDE", "OVERLAY", "LAYOUTS", "SIDE_GAP", "side_spacing", "side_direction", "FOV_DEG",
           "camera_pose", "REGION_SAMPLES", "band_region", "drag_warning_text", "reach_circle", "region_usable"]

SIDE_BY_SIDE = "side by side"
OVERLAY = "overlay"
LAYOUTS = (SIDE_BY_SIDE, OVERLAY)
"""How the baseline arms are placed: beside FLTVE (each with its own copy of the path, target,
trace and limit marks; at t₀ the arms coincide, so an overlay shows one arm) or on top of it.
Side by side is the default: from the back row of a lecture room two arms apart read at once,
where the overlay's ghost is hard to see until the controllers differ."""

SIDE_GAP = 0.25
"""Clear gap between two side-by-side work areas, as a fraction of the arm's reach."""

FOV_DEG = 50.0
"""The camera's vertical field of view (degrees)."""


def camera_pose(points: np.ndarray, planar: bool, fov: float,
                aspect: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, look_at, up) that frames ``points`` (k × 3, metres) and the base in a view
    of vertical field of view ``fov`` (rad) and width/height ``aspect``.

    A planar arm lies in the x–y plane: look down on it from +z, tilted 20° towards −y so the
    page reads like a table seen from the front. A spatial arm is seen from the front-right.
    The distance is the least at which every point projects inside the view with a 10 % margin
    on each side, for the tab's own canvas (``aspect`` from its camera: a 1024 × 768 window
    leaves a 336 × 768 view between the panels, where a fit to the height cut the arm off);
    None assumes a view 0.6 times as wide as high (a tab whose canvas is not known yet).
    """
    points = np.vstack([points, np.zeros(3)])
    if planar:
        tilt = math.radians(20.0)
        direction = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    else:
        direction = np.array([1.0, -0.8, 0.6]) / np.linalg.norm([1.0, -0.8, 0.6])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(up, direction)
    right /= np.linalg.norm(right)
    screen_up = np.cross(direction, right)
    x, y = points @ right, points @ screen_up
    # centre the box the points span on the screen, then back off until it fits
    center = 0.5 * (x.min() + x.max()) * right + 0.5 * (y.min() + y.max()) * screen_up
    center += float(np.mean(points @ direction)) * direction
    relative = points - center
    depth = relative @ direction  # towards the camera
    tan_v = math.tan(0.5 * fov) / 1.1
    tan_h = tan_v * (0.6 if aspect is None or not math.isfinite(aspect) or aspect <= 0 else aspect)
    needed = np.maximum(np.abs(relative @ right) / tan_h, np.abs(relative @ screen_up) / tan_v) + depth
    distance = max(float(needed.max()), 1.0)
    return center + distance * direction, center, up


def side_spacing(points: np.ndarray, reach: float, planar: bool) -> float:
    """Sideways distance (m, along +x) between the arms shown side by side.

    The width of the work area (the arm at q(t₀), its path and its base: ``points``) plus a
    clear gap of :data:`SIDE_GAP` × reach, so the two arms, their paths and traces never
    overlap while each stays near its start (a controller that swings far, e.g. to a dragged
    target, may still cross into the neighbour's area).
    """
    points = np.vstack([points, np.zeros(3)])
    width = float(np.ptp(points[:, 0]))
    if not planar:  # seen from the front-right, depth along y also takes screen width
        width = max(width, float(np.ptp(points[:, 1])))
    return width + SIDE_GAP * reach


def side_direction(reach_points: np.ndarray, spacing: float, arm_reach: float, planar: bool, arm_count: int,
                   aspect: float | None) -> np.ndarray:
    """Beside (+x) or, in a tall narrow view (where two arms next to each other would be tiny),
    below (−y, planar arms): whichever lets the camera come closer, i.e. shows the arms larger.

    Args:
        reach_points: One arm's work area (k × 3, m): the arm at q(t₀) and its path.
        spacing: The sideways distance between two arms (m, :func:`side_spacing`).
        arm_reach: The arm's reach (m).
        planar, arm_count, aspect: Whether the arm lies in the x–y plane, how many arms are
            shown, the tab's canvas width/height (None: not known yet).
    """
    across = np.array([spacing, 0.0, 0.0])
    if not planar or arm_count < 2:
        return across
    height = float(np.ptp(np.vstack([reach_points, np.zeros(3)])[:, 1]))
    down = np.array([0.0, -(height + SIDE_GAP * arm_reach), 0.0])
    fov = math.radians(FOV_DEG)

    def distance(direction: np.ndarray) -> float:
        points = np.vstack([reach_points + i * direction for i in range(arm_count)])
        position, look_at, _ = camera_pose(points, planar, fov, aspect)
        return float(np.linalg.norm(position - look_at))

    return down if distance(down) < distance(across) else across


REGION_SAMPLES = 40000
"""Joint draws for the drag target's reachable region: about a fifth survive the posture task on
planar6 (7500 points, 0.06 s); the distance to the region's edge then varies by < 0.03 m between seeds."""


def reach_circle(view: RobotView, center: np.ndarray) -> np.ndarray:
    """The circle of radius REACH_FRACTION × reach around the base, through the target's
    height for a spatial arm (in the x–y plane for a planar one), as a closed polyline."""
    angles = np.linspace(0.0, 2 * math.pi, 97)
    z = view.base[2] if view.planar else center[2]
    radius = math.sqrt(max((REACH_FRACTION * view.reach) ** 2 - (z - view.base[2]) ** 2, 0.0))
    return np.column_stack([view.base[0] + radius * np.cos(angles), view.base[1] + radius * np.sin(angles),
                            np.full(angles.size, z)])


def region_usable(snapshot: LabSnapshot, target_mode: bool) -> bool:
    """Whether the region is drawn: the drag target on analytic planar kinematics.

    Only analytic planar kinematics (pure numpy, no shared state) are evaluated by the scene, in
    the display thread; a pinocchio model belongs to the engine thread.
    """
    return target_mode and isinstance(snapshot.robot.robot.kinematics, PlanarArm)


def band_region(snapshot: LabSnapshot) -> tuple[BandWorkspace, str | None, np.ndarray] | None:
    """The region FLTVE can reach inside the snapshot's band (and its holonomic task), or None
    where it cannot be computed (:class:`~fltve_lab.errors.FltveError`).

    Returns:
        (region, held_task, points): the reachable set in the tracked axes
        (:func:`fltve_lab.model.limits.band_workspace`), the layer-4 task's quantity held while
        reaching it (or None), and the region in scene coordinates (k × 3, m; the untracked axes
        at the target's).
    """
    view = snapshot.robot
    task = snapshot.task
    holonomic = task.A.shape[0] > 0 and not np.any(task.B) and not np.any(task.d)
    try:
        region = band_workspace(view.robot.kinematics, snapshot.lower, snapshot.upper,
                                task_rows=task.A if holonomic else None, anchor=snapshot.arms[0].q,
                                samples=REGION_SAMPLES)
    except FltveError:
        return None
    axes = parse_axes(view.robot.axes)
    points = np.tile(np.asarray(snapshot.target_scene, dtype=float), (region.points.shape[0], 1))
    points[:, axes] = region.points
    return region, task.quantity if holonomic else None, points


def drag_warning_text(region: BandWorkspace, held_task: str | None, axes: str, position: np.ndarray) -> str | None:
    """Why a target dragged to ``position`` (scene coordinates, m) cannot be reached inside the
    band ``region`` (with the layer-4 task ``held_task`` held), or None when it can.
    ``axes``: the robot's tracked axes (e.g. "xy")."""
    point = np.asarray(position, dtype=float)[parse_axes(axes)]
    if region.reachable(point):
        return None
    held = f" with {held_task} held (layer 4)" if held_task else ""
    return (
        f"**Target outside FLTVE's reach inside its band**: {region.distance(point):.2f} m beyond the green dots "
        f"(what the joints reach inside q⁻ ≤ q ≤ q⁺{held}). Released here, FLTVE cannot follow without "
        "leaving its band; widen the band or turn the task off to reach it.")
