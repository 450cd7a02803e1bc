"""The 3-D scene: the arms from the robot's URDF, the desired path, traces, target, limit marks.

The FLTVE arm is drawn in FLTVE's blue (a URDF's own orange links and red tip clashed with the
orange/red limit spheres); each baseline is the same URDF as a translucent ghost overlaid on it,
purple for the conventional (19), cyan for QP IK: one colour per algorithm, as in the charts (all
start at q(t₀) and track the same l_d(t), so the difference is what the eye should catch). Joints at a limit get an orange sphere, joints beyond
it a red one. Everything is drawn from a published :class:`~fltve_lab.lab.snapshot.LabSnapshot`;
the scene never asks the engine anything.
"""

from __future__ import annotations

import io
import math
import threading
from collections.abc import Callable

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from fltve_lab.model.kinematics import JointPlacements, parse_axes
from fltve_lab.lab.settings import TARGET_PATH
from fltve_lab.lab.snapshot import REACH_FRACTION, LabSnapshot, RobotView, robot_view
from fltve_lab.model.robots import Robot
from fltve_lab.model.urdf_safety import filename_handler

__all__ = ["LabScene", "COLORS", "LEGEND", "urdf_model", "camera_pose", "is_planar"]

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

LEGEND = (
    "<small>**Scene**: solid blue arm = FLTVE; purple ghost = conventional (19); cyan ghost = QP IK "
    "(pink), as the **Baseline** control chooses (they coincide at t₀); "
    "green = desired path l_d(t) and target; blue / purple / cyan lines = end-effector traces (last 30 s); "
    "orange sphere = joint within 1° of a limit, red = beyond it. A dragged target stays within "
    f"{REACH_FRACTION:g} × the arm's reach of its base (faint green circle).</small>"
)
"""What the scene's colours mean (shown in the page)."""

GHOST_OPACITY = 0.4
TRACE_SECONDS = 30.0
"""Only the last this many simulated seconds of the end-effector traces are drawn."""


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
    handler = None
    if robot.urdf_dir is not None:
        # Not yourdfpy's magic handler: it also looks in the cwd and every parent folder, so a
        # mesh missing from the robot folder could be read from outside it.
        handler = filename_handler(robot.urdf_dir)
    return yourdfpy.URDF.load(
        io.BytesIO(robot.urdf_text.encode("utf-8")),  # lxml refuses str with an encoding line
        build_scene_graph=True,
        load_meshes=True,
        filename_handler=handler,
        mesh_dir=str(robot.urdf_dir or ""),
    )


def camera_pose(points: np.ndarray, planar: bool, fov: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, look_at, up) that frames ``points`` (k × 3, metres) and the base.

    A planar arm lies in the x–y plane: look down on it from +z, tilted 20° towards −y so the
    page reads like a table seen from the front; its extent is mostly vertical on the screen.
    A spatial arm is seen from the front-right; it must fit the narrow width left between the
    two side panels (about 0.6 of the height), so it is framed by that width.
    """
    points = np.vstack([points, np.zeros(3)])
    low, high = points.min(axis=0), points.max(axis=0)
    center = 0.5 * (low + high)
    radius = max(0.5 * float(np.linalg.norm(high - low)), 0.5)
    if planar:
        tilt = math.radians(20.0)
        direction = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
        distance = 1.05 * radius / math.tan(0.5 * fov)  # the work area fills the view
    else:
        direction = np.array([1.0, -0.8, 0.6]) / np.linalg.norm([1.0, -0.8, 0.6])
        distance = 1.1 * radius / (0.6 * math.tan(0.5 * fov))
    return center + distance * direction, center, np.array([0.0, 0.0, 1.0])


def is_planar(robot: Robot) -> bool:
    """Whether the arm tracks x, y and lies in the x–y plane (the paper's kind of arm)."""
    return robot_view(robot).planar


def _segments(points: np.ndarray) -> np.ndarray:
    """Consecutive pairs of a polyline (k × 3) as line segments ((k−1) × 2 × 3), float32."""
    if points.shape[0] < 2:
        points = np.vstack([points, points]) if points.shape[0] else np.zeros((2, 3))
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


def _clip_zero(lower: float | None, upper: float | None) -> float:
    """0 clipped into [lower, upper] (either may be missing)."""
    value = 0.0 if lower is None else max(0.0, lower)
    return value if upper is None else min(value, upper)


def _scale(view: RobotView) -> float:
    """Mean link length at q(t₀), metres: the size of markers, grid cells and the gizmo."""
    return float(np.mean(np.linalg.norm(np.diff(view.link_points0, axis=0), axis=1))) or 1.0


class _Arm:
    """One rendered arm: its URDF meshes, joint frames and limit spheres.

    The meshes come from viser's :class:`ViserUrdf`; their joint frames are placed from the
    core's kinematics (:class:`~fltve_lab.model.kinematics.JointPlacements`, pinocchio) rather
    than by ``ViserUrdf.update_cfg``, whose yourdfpy forward kinematics cost ~2.5 ms per arm
    and frame. Only frames of moving joints are sent, and only their orientation for a
    revolute joint (its origin does not move in the parent link).

    Attributes:
        name: The controller it shows ("fltve", "conventional", "qp").
        ghost_rgba: Its translucent colour (r, g, b, opacity in 0..1), or None for FLTVE (opaque, its blue).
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
        if not isinstance(frames, list) or len(frames) != len(joints):
            raise RuntimeError(  # viser moved ViserUrdf's frames (an upgrade): fail loudly
                f"viser {viser.__version__}: ViserUrdf no longer keeps one joint frame per URDF joint "
                "in _joint_frames (tested with viser 1.1.1)")
        moving = [i for i, joint in enumerate(joints) if joint.type != "fixed"]
        self._all_frames = frames
        self._all_placements = JointPlacements(robot.urdf_text, [(j.name, j.parent, j.child) for j in joints],
                                               view.joint_names)
        self._frames = [frames[i] for i in moving]
        self._prismatic = np.array([joints[i].type == "prismatic" for i in moving])
        self._placements = JointPlacements(robot.urdf_text, [(joints[i].name, joints[i].parent, joints[i].child)
                                                              for i in moving], view.joint_names)
        size = 0.09 * _scale(view)
        self.marks = [
            target.scene.add_icosphere(f"/marks/{name}/{i}", radius=size, color=COLORS["at_limit"], visible=False)
            for i in range(view.n)
        ]
        self._state: list[tuple[bool, bool]] = [(False, False)] * len(self.marks)
        self._sent_q: np.ndarray | None = None

    def remove(self) -> None:
        """Take the arm out of the scene (before another robot is drawn).

        Removing the root frame removes the whole URDF under it (viser removes descendants);
        ``ViserUrdf.remove`` would remove some nodes twice and warn.
        """
        self.root.remove()
        for mark in self.marks:
            mark.remove()

    def update(self, q: np.ndarray, joints: np.ndarray, at_limit: np.ndarray, beyond: np.ndarray, show: bool) -> None:
        if self._sent_q is None:  # first frame: place every joint frame, fixed ones included
            wxyz, xyz = self._all_placements.local(q)
            for frame, rotation, position in zip(self._all_frames, wxyz, xyz):
                frame.wxyz = rotation
                frame.position = position
            self._sent_q = q.copy()
        elif not np.array_equal(q, self._sent_q):
            wxyz, xyz = self._placements.local(q)
            for frame, rotation, position, prismatic in zip(self._frames, wxyz, xyz, self._prismatic):
                frame.wxyz = rotation
                if prismatic:
                    frame.position = position
            self._sent_q = q.copy()
        for i, mark in enumerate(self.marks):
            state = (bool(at_limit[i]) and show, bool(beyond[i]))
            if state[0]:
                mark.position = joints[i]
            if state != self._state[i]:
                mark.visible = state[0]
                mark.color = COLORS["beyond"] if state[1] else COLORS["at_limit"]
                self._state[i] = state


def _reach_circle(view: RobotView, center: np.ndarray) -> np.ndarray:
    """The circle of radius REACH_FRACTION × reach around the base, through the target's
    height for a spatial arm (in the x–y plane for a planar one), as a closed polyline."""
    angles = np.linspace(0.0, 2 * math.pi, 97)
    radius = REACH_FRACTION * view.reach
    z = view.base[2] if view.planar else center[2]
    height = z - view.base[2]
    radius = math.sqrt(max(radius**2 - height**2, 0.0))
    return np.column_stack([view.base[0] + radius * np.cos(angles), view.base[1] + radius * np.sin(angles),
                            np.full(angles.size, z)])


class LabScene:
    """Builds the scene and redraws it from snapshots; a snapshot with another robot (the
    robot dropdown) or other arms (the baseline control) removes the arms and draws the URDF
    once per arm, with a new camera for a new robot.

    Args:
        server: Where to draw: a tab's :class:`viser.ClientHandle` (its own scene and camera,
            the lab's sessions) or the :class:`viser.ViserServer` (every tab).
        robot: The initial robot (the snapshot's; kept for the signature, the scene draws
            ``snapshot.robot`` and never touches a robot's kinematics).
        snapshot: The first snapshot (sets the camera and the path).
        on_target: Called with the gizmo's position (3 numbers, metres) when a user drags it;
            returns the target actually set in scene coordinates (clamped to the reach), or None.
    """

    def __init__(
        self,
        server,
        robot: Robot,
        snapshot: LabSnapshot,
        on_target: Callable[[np.ndarray], np.ndarray | None],
    ):
        self._server = server
        self._on_target = on_target
        self._show_baseline = self._wanted_baseline = True
        self._epoch = -1
        self._robot: Robot | None = None
        self._names: tuple[str, ...] = ()
        self._build_robot(snapshot)
        self.update(snapshot)

    def _build_robot(self, snapshot: LabSnapshot) -> None:
        """(Re)draw everything that depends on the robot and the arms: arms, grid, traces, target, gizmo."""
        server, view = self._server, snapshot.robot
        new_robot = view.robot is not self._robot
        if self._robot is not None:
            for handle in (*self._arms, self._grid, self._desired, *self._traces, self._target, self._gizmo, self._reach):
                handle.remove()
        self._robot = view.robot
        self._names = tuple(arm.name for arm in snapshot.arms)
        self._planar = view.planar
        scale = _scale(view)
        self._grid = server.scene.add_grid("/grid", width=40 * scale, height=40 * scale, cell_size=0.5 * scale,
                                           section_size=scale, plane="xy", position=(0.0, 0.0, -0.06 * scale))
        self._arms = [_Arm(server, view, arm.name, ghost=i > 0) for i, arm in enumerate(snapshot.arms)]
        for arm in self._arms[1:]:
            arm.root.visible = self._show_baseline
        # l_d(t) is drawn wide and the traces thin on top: where tracking is exact (errors of
        # 1e-9 m) both traces lie inside the green band instead of hiding it.
        self._desired = server.scene.add_line_segments("/path/desired", _segments(snapshot.target_scene[None]),
                                                       COLORS["desired"], thickness=7.0, thickness_units="screen")
        # A planar arm is seen from +z: lift the traces a little towards the camera so they
        # are drawn over the coplanar desired path rather than fighting it for depth.
        lift = (0.0, 0.0, 0.02 * scale) if self._planar else (0.0, 0.0, 0.0)
        self._traces = [
            server.scene.add_line_segments(f"/path/{arm.name}", _segments(snapshot.target_scene[None]), COLORS[arm.name],
                                           thickness=2.0, thickness_units="screen", position=lift)
            for arm in snapshot.arms
        ]
        for trace in self._traces[1:]:
            trace.visible = self._show_baseline
        self._target = server.scene.add_icosphere("/path/target", radius=0.06 * scale, color=COLORS["desired"],
                                                  position=snapshot.target_scene)
        self._reach = server.scene.add_line_segments("/path/reach", _segments(_reach_circle(view, snapshot.target_scene)),
                                                     (150, 200, 150), thickness=1.5, thickness_units="screen",
                                                     visible=False)
        tracked = parse_axes(view.robot.axes)
        self._gizmo = server.scene.add_transform_controls(
            "/target_gizmo",
            scale=0.8 * scale,
            disable_rotations=True,
            active_axes=tuple(i in tracked for i in range(3)),
            position=snapshot.target_scene,
            visible=False,
        )

        @self._gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            placed = self._on_target(np.asarray(event.target.position, dtype=float))
            if getattr(event, "phase", "update") == "end" and placed is not None:
                # At release, snap the handle onto the clamped target if the drag went beyond reach.
                event.target.position = tuple(float(v) for v in placed)

        path_points = snapshot.path_curve if snapshot.path_curve is not None else snapshot.target_scene[None]
        self._reach_points = np.vstack([view.link_points0, path_points])
        self._epoch = -1  # redraw the path at the next update
        self.set_camera(move_clients=new_robot)

    @property
    def gizmo(self) -> viser.TransformControlsHandle:
        """The draggable target (visible for the "target" path)."""
        return self._gizmo

    @property
    def arms(self) -> tuple:
        """The drawn arms, in the order of ``snapshot.arms`` (FLTVE first)."""
        return tuple(self._arms)

    @property
    def traces(self) -> tuple:
        """Each arm's end-effector trace (line segments), in the order of :attr:`arms`."""
        return tuple(self._traces)

    @property
    def desired(self) -> viser.LineSegmentsHandle:
        """The desired path l_d(t) (line segments)."""
        return self._desired

    @property
    def target(self) -> viser.IcosphereHandle:
        """The desired point l_d(t) now."""
        return self._target

    @property
    def reach(self) -> viser.LineSegmentsHandle:
        """The reach circle (visible for the "target" path)."""
        return self._reach

    def set_camera(self, move_clients: bool = False) -> None:
        """Frame the arm and its path for new tabs and for "reset view" (and, after a robot
        switch, for the tabs already open)."""
        fov = math.radians(50.0)
        position, look_at, up = camera_pose(self._reach_points, self._planar, fov)
        if isinstance(self._server, viser.ClientHandle):  # one tab's own scene: its camera only
            clients = [self._server]
        else:
            camera = self._server.initial_camera
            camera.fov = fov
            camera.look_at = tuple(look_at)
            camera.position = tuple(position)
            camera.up = tuple(up)
            clients = list(self._server.get_clients().values()) if move_clients else []
        for client in clients:
            with client.atomic():
                client.camera.up_direction = tuple(up)
                # position first: viser moves look_at along with a new position, so look_at
                # then position (as before) framed the old robot's point shifted by the move
                # and left the switching tab looking at empty grid.
                client.camera.position = tuple(position)
                client.camera.look_at = tuple(look_at)

    def frame_initial_camera(self) -> None:
        """Frame this robot for every new tab (the server's initial camera)."""
        fov = math.radians(50.0)
        position, look_at, up = camera_pose(self._reach_points, self._planar, fov)
        server = self._server._viser_server if isinstance(self._server, viser.ClientHandle) else self._server
        camera = server.initial_camera
        camera.fov = fov
        camera.look_at = tuple(look_at)
        camera.position = tuple(position)
        camera.up = tuple(up)

    def set_baseline_visible(self, visible: bool) -> None:
        """Show or hide the baseline ghosts, their traces and their limit marks (next update)."""
        self._wanted_baseline = bool(visible)  # a plain attribute write: the display thread applies it

    def update(self, snapshot: LabSnapshot, traces: bool = True) -> None:
        """Redraw from ``snapshot`` (call inside ``server.atomic()``); a new robot is drawn anew.

        Args:
            snapshot: What to draw.
            traces: Also redraw the end-effector traces and a dragged target's path (False:
                only the arms, limit marks and target; the traces then follow at the slower
                rate of the charts, :data:`~fltve_lab.lab.views.SLOW_PERIOD_S`).
        """
        if snapshot.robot.robot is not self._robot or tuple(arm.name for arm in snapshot.arms) != self._names:
            self._build_robot(snapshot)
        target_mode = snapshot.settings.path == TARGET_PATH
        if self._wanted_baseline != self._show_baseline:
            self._show_baseline = self._wanted_baseline
            for arm, trace in zip(self._arms[1:], self._traces[1:]):
                arm.root.visible = self._show_baseline
                trace.visible = self._show_baseline
        if snapshot.epoch != self._epoch:
            self._epoch = snapshot.epoch
            self._gizmo.visible = target_mode
            self._reach.visible = target_mode
            if target_mode:
                self._gizmo.position = tuple(snapshot.target_scene)
            if snapshot.path_curve is not None:
                self._desired.points = _segments(snapshot.path_curve)
        history = snapshot.history
        keep = history.time >= snapshot.time - TRACE_SECONDS if traces else None
        if traces and target_mode:
            self._desired.points = _segments(history.desired[keep])
        for i, (arm, view) in enumerate(zip(self._arms, snapshot.arms)):
            show = i == 0 or self._show_baseline
            arm.update(view.q, view.link_points[:-1], view.at_limit, view.beyond, show)
            if traces:
                self._traces[i].points = _segments(history.arms[i].ee[keep])
        self._target.position = tuple(snapshot.target_scene)
