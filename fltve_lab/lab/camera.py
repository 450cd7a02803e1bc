"""The camera's framing: where a tab's camera stands to show given points whole on its canvas."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FOV_DEG", "camera_pose"]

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
