"""The drag target's reachable regions: the reach circle, and where FLTVE reaches inside its band."""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.errors import FltveError
from fltve_lab.lab.snapshot import REACH_FRACTION, LabSnapshot, RobotView
from fltve_lab.model.kinematics import PlanarArm, parse_axes
from fltve_lab.model.limits import BandWorkspace, band_workspace

__all__ = ["REGION_SAMPLES", "band_region", "drag_warning_text", "reach_circle", "region_usable"]

REGION_SAMPLES = 40000
"""Joint draws for the drag target's reachable region: about a fifth survive the posture task on
planar6 (7500 points, 0.06 s); the distance to the region's edge then varies by < 0.03 m between seeds."""


def reach_circle(view: RobotView, center: np.ndarray) -> np.ndarray:
    """The circle of radius REACH_FRACTION × reach around the base, through the target's
    height for a spatial arm (in the x–y plane for a planar one), as a closed polyline."""
    angles = np.linspace(0.0, 2 * math.pi, 97)
    radius = REACH_FRACTION * view.reach
    z = view.base[2] if view.planar else center[2]
    height = z - view.base[2]
    radius = math.sqrt(max(radius**2 - height**2, 0.0))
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
    kinematics = view.robot.kinematics
    task = snapshot.task
    holonomic = task.A.shape[0] > 0 and not np.any(task.B) and not np.any(task.d)
    try:
        region = band_workspace(kinematics, snapshot.lower, snapshot.upper,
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
