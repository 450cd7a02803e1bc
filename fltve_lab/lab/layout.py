"""Where the arms stand: overlaid, or side by side (beside or below FLTVE, whichever shows them larger)."""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.lab.camera import FOV_DEG, camera_pose

__all__ = ["SIDE_BY_SIDE", "OVERLAY", "LAYOUTS", "SIDE_GAP", "side_spacing", "side_direction"]

SIDE_BY_SIDE = "side by side"
OVERLAY = "overlay"
LAYOUTS = (SIDE_BY_SIDE, OVERLAY)
"""How the baseline arms are placed: beside FLTVE (each with its own copy of the path, target,
trace and limit marks; at t₀ the arms coincide, so an overlay shows one arm) or on top of it.
Side by side is the default: from the back row of a lecture room two arms apart read at once,
where the overlay's ghost is hard to see until the controllers differ."""

SIDE_GAP = 0.25
"""Clear gap between two side-by-side work areas, as a fraction of the arm's reach."""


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
    """Beside (+x) or, in a tall narrow view, below (−y, planar arms): whichever lets the
    camera come closer, i.e. shows the arms larger. A 1024 × 768 window leaves a view of
    336 × 768 px between the panels, where two arms next to each other would be tiny.

    Args:
        reach_points: One arm's work area (k × 3, m): the arm at q(t₀) and its path.
        spacing: The sideways distance between two arms (m, :func:`side_spacing`).
        arm_reach: The arm's reach (m).
        planar: Whether the arm lies in the x–y plane.
        arm_count: How many arms are shown.
        aspect: The tab's canvas width/height (None: not known yet).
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
