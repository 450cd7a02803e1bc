"""One arm drawn from the robot's URDF: its meshes in its controller's colour, joint frames and limit spheres.

The controllers' colours (and their charts' dashes) live here, one palette for the scene, the
plots and the slack tab."""

from __future__ import annotations

import io
import threading

import numpy as np
import yourdfpy
from viser.extras import ViserUrdf

from fltve_lab.lab.security import HardeningError
from fltve_lab.lab.snapshot import RobotView
from fltve_lab.model.kinematics import JointPlacements
from fltve_lab.model.robots import Robot
from fltve_lab.model.urdf_safety import filename_handler

__all__ = ["COLORS", "DASHES", "series_style", "GHOST_OPACITY", "UrdfArm", "arm_scale", "shared_urdf_model",
           "urdf_model"]

COLORS = {
    "fltve": (31, 119, 180),
    "conventional": (148, 103, 189),
    "qp": (0, 170, 200),
    "desired": (44, 160, 44),
    "at_limit": (255, 150, 0),
    "beyond": (220, 20, 20),
}
"""RGB colours shared by the scene and the plots (FLTVE blue, conventional purple, QP IK cyan,
l_d green)."""

DASHES = {"fltve": None, "conventional": [6, 4], "qp": [2, 3]}
"""Line dash of each controller in the charts: a distinct colour and a distinct dash, so the
lines can be told apart where they overlap (exact tracking) and without colour vision."""


def series_style(name: str, width: float, alpha: float = 1.0, show: bool = True) -> dict:
    """uPlot series options of controller ``name``: its colour and dash; ``show`` hides a
    baseline's line (FLTVE's is always shown)."""
    r, g, b = COLORS[name]
    style = {"stroke": f"rgba({r}, {g}, {b}, {alpha})", "width": width}
    if DASHES[name] is not None:
        style["dash"] = DASHES[name]
        style["show"] = show
    return style

GHOST_OPACITY = 0.4

_MODELS: dict[int, tuple[Robot, yourdfpy.URDF]] = {}
_MODELS_LOCK = threading.Lock()
_MODELS_KEPT = 8


def shared_urdf_model(robot: Robot) -> yourdfpy.URDF:
    """The robot's yourdfpy model, loaded once and shared by every tab's scene.

    Safe to share because the scene never poses it (no ``update_cfg``): the joint frames are
    placed from :class:`~fltve_lab.model.kinematics.JointPlacements`, so the model is only read, at
    its zero configuration, when a tab's meshes are built.
    """
    with _MODELS_LOCK:
        kept = _MODELS.get(id(robot))
        if kept is not None and kept[0] is robot:
            return kept[1]
        model = urdf_model(robot)
        if len(_MODELS) >= _MODELS_KEPT:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[id(robot)] = (robot, model)
        return model


def urdf_model(robot: Robot) -> yourdfpy.URDF:
    """A yourdfpy model of the robot's (already safety-checked) URDF, meshes resolved."""
    # Not yourdfpy's magic handler: it also looks in the cwd and every parent folder, so a
    # mesh missing from the robot folder could be read from outside it.
    handler = filename_handler(robot.urdf_dir) if robot.urdf_dir is not None else None
    return yourdfpy.URDF.load(
        io.BytesIO(robot.urdf_text.encode("utf-8")),  # lxml refuses str with an encoding line
        build_scene_graph=True,
        load_meshes=True,
        filename_handler=handler,
        mesh_dir=str(robot.urdf_dir or ""),
    )


def arm_scale(view: RobotView) -> float:
    """Mean link length at q(t₀), metres: the size of markers, grid cells and the gizmo."""
    return float(np.mean(np.linalg.norm(np.diff(view.link_points0, axis=0), axis=1))) or 1.0


class UrdfArm:
    """One rendered arm: its URDF meshes, joint frames and limit spheres.

    The meshes come from viser's :class:`ViserUrdf`; their joint frames are placed from the
    core's kinematics (:class:`~fltve_lab.model.kinematics.JointPlacements`, pinocchio) rather
    than by ``ViserUrdf.update_cfg``, whose yourdfpy forward kinematics cost ~2.5 ms per arm
    and frame. Only frames of moving joints are sent, and only their orientation for a
    revolute joint (its origin does not move in the parent link).

    Attributes:
        name: The controller it shows ("fltve", "conventional", "qp").
        ghost_rgba: Its translucent colour (r, g, b, opacity in 0..1), or None for FLTVE (opaque, its blue).
        frames: viser's joint frames of the URDF, one per joint (fixed ones included), as last placed.
    """

    def __init__(self, target, view: RobotView, name: str, ghost: bool):
        robot = view.robot
        self.name = name
        self.root = target.scene.add_frame(f"/{name}", show_axes=False)
        colour = tuple(c / 255 for c in COLORS[name])
        override = (*colour, GHOST_OPACITY) if ghost else colour
        self.ghost_rgba = override if ghost else None
        model = shared_urdf_model(robot)
        self.urdf = ViserUrdf(target, model, root_node_name=f"/{name}", mesh_color_override=override)
        joints = list(model.joint_map.values())
        frames = getattr(self.urdf, "_joint_frames", None)
        if not isinstance(frames, list) or len(frames) != len(joints):  # an upgrade moved them: fail loudly
            raise HardeningError.viser_changed("no longer keeps one ViserUrdf._joint_frames per URDF joint",
                                               "place the arm's joint frames")
        self.frames = frames
        self._moving = [i for i, joint in enumerate(joints) if joint.type != "fixed"]
        self._prismatic = {i for i in self._moving if joints[i].type == "prismatic"}
        self._placements = JointPlacements(robot.urdf_text, [(j.name, j.parent, j.child) for j in joints],
                                           view.joint_names)
        size = 0.09 * arm_scale(view)
        self.marks = [
            target.scene.add_icosphere(f"/marks/{name}/{i}", radius=size, color=COLORS["at_limit"], visible=False)
            for i in range(view.n)
        ]
        self._state: list[tuple[bool, bool]] = [(False, False)] * len(self.marks)
        self._sent_q: np.ndarray | None = None
        self.offset = np.zeros(3)

    def place(self, offset: np.ndarray) -> None:
        """Move the whole arm (meshes and limit marks) by ``offset`` (m): side by side."""
        offset = np.asarray(offset, dtype=float)
        if np.array_equal(offset, self.offset):
            return
        self.offset = offset.copy()
        self.root.position = tuple(float(v) for v in offset)  # the marks follow at the next update

    def remove(self) -> None:
        """Take the arm out of the scene (before another robot is drawn).

        Removing the root frame removes the whole URDF under it (viser removes descendants);
        ``ViserUrdf.remove`` would remove some nodes twice and warn.
        """
        self.root.remove()
        for mark in self.marks:
            mark.remove()

    def update(self, q: np.ndarray, joints: np.ndarray, at_limit: np.ndarray, beyond: np.ndarray, show: bool) -> None:
        if self._sent_q is None or not np.array_equal(q, self._sent_q):
            wxyz, xyz = self._placements.local(q)
            first = self._sent_q is None  # first frame: place every joint frame, fixed ones included
            for i in range(len(self.frames)) if first else self._moving:
                self.frames[i].wxyz = wxyz[i]
                if first or i in self._prismatic:
                    self.frames[i].position = xyz[i]
            self._sent_q = q.copy()
        for i, mark in enumerate(self.marks):
            state = (bool(at_limit[i]) and show, bool(beyond[i]))
            if state[0]:
                mark.position = joints[i] + self.offset
            if state != self._state[i]:
                mark.visible = state[0]
                mark.color = COLORS["beyond"] if state[1] else COLORS["at_limit"]
                self._state[i] = state
