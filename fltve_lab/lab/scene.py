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
from collections import deque
from collections.abc import Callable

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from fltve_lab.errors import ConfigurationError, FltveError
from fltve_lab.lab.arms import ARM_LABELS
from fltve_lab.lab.settings import TARGET_PATH
from fltve_lab.lab.snapshot import REACH_FRACTION, LabSnapshot, RobotView, robot_view
from fltve_lab.model.kinematics import JointPlacements, PlanarArm, parse_axes
from fltve_lab.model.limits import BandWorkspace, band_workspace
from fltve_lab.model.robots import Robot
from fltve_lab.model.urdf_safety import filename_handler

__all__ = ["LabScene", "COLORS", "LEGEND", "LAYOUTS", "OVERLAY", "SIDE_BY_SIDE", "urdf_model", "camera_pose",
           "side_spacing", "is_planar"]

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
    "(pink), as the **Baseline** control chooses, each standing beside FLTVE with its own copy of the path "
    "and target, or overlaid on it (**Baseline arms**; overlaid they coincide at t₀); "
    "green = desired path l_d(t) and target; blue / purple / cyan lines = end-effector traces (last 30 s); "
    "orange sphere = joint within 1° of a limit, red = beyond it. A dragged target stays within "
    f"{REACH_FRACTION:g} × the arm's reach of its base (faint green circle).</small>"
)
"""What the scene's colours mean (shown in the page)."""

SIDE_BY_SIDE = "side by side"
OVERLAY = "overlay"
LAYOUTS = (SIDE_BY_SIDE, OVERLAY)
"""How the baseline arms are placed: beside FLTVE (each with its own copy of the path, target,
trace and limit marks; at t₀ the arms coincide, so an overlay shows one arm) or on top of it.
Side by side is the default: from the back row of a lecture room two arms apart read at once,
where the overlay's ghost is hard to see until the controllers differ."""

FOV_DEG = 50.0
"""The camera's vertical field of view (degrees)."""

SIDE_GAP = 0.25
"""Clear gap between two side-by-side work areas, as a fraction of the arm's reach."""

REGION_SAMPLES = 40000
"""Joint draws for the drag target's reachable region: about a fifth survive the posture task on
planar6 (7500 points, 0.06 s); the distance to the region's edge then varies by < 0.03 m between seeds."""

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
                mark.position = joints[i] + self.offset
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

    Side by side (:data:`LAYOUTS`), each baseline arm stands :func:`side_spacing` further along
    +x with its own copy of the desired path and target, and its trace and limit marks move
    with it; a label over each arm names its controller. The camera frames every arm for the
    tab's own canvas (its aspect as the tab reports it), and is framed again when the canvas
    changes shape while the user has not moved the camera.

    For the drag target on a planar arm the region FLTVE can reach inside its band (and its
    layer-4 task) is drawn as faint green dots (:func:`fltve_lab.model.limits.band_workspace`), and a
    target dragged outside it is named in :attr:`drag_warning` before the drag is released.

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
        self._layout = self._wanted_layout = SIDE_BY_SIDE
        self._epoch = -1
        self._robot: Robot | None = None
        self._names: tuple[str, ...] = ()
        self._framed: tuple[np.ndarray, float | None] | None = None  # (position, aspect) last framed
        self._aspect: float | None = None
        self._placed: deque[np.ndarray] = deque(maxlen=4)  # camera positions the lab set last
        self._region: BandWorkspace | None = None
        self._region_key: tuple | None = None
        self.drag_warning: str | None = None
        """Why a dragged target cannot be reached inside the band (shown in the page), or None."""
        self._build_robot(snapshot)
        self.update(snapshot)
        if isinstance(server, viser.ClientHandle):  # after the build: the callback frames what is built
            server.camera.on_update(self._camera_reported)

    # ------------------------------------------------------------------ building

    def _build_robot(self, snapshot: LabSnapshot) -> None:
        """(Re)draw everything that depends on the robot and the arms: arms, grid, paths, traces,
        targets, labels, gizmo."""
        server, view = self._server, snapshot.robot
        new_robot = view.robot is not self._robot
        if self._robot is not None:
            for handle in (*self._arms, self._grid, self._desired, *self._traces, self._target, self._gizmo, self._reach,
                           *self._copies, *self._labels, self._cloud):
                handle.remove()
        self._robot = view.robot
        self._names = tuple(arm.name for arm in snapshot.arms)
        self._planar = view.planar
        scale = self._size = _scale(view)
        self._grid = server.scene.add_grid("/grid", width=60 * scale, height=40 * scale, cell_size=0.5 * scale,
                                           section_size=scale, plane="xy", position=(0.0, 0.0, -0.06 * scale))
        self._arms = [_Arm(server, view, arm.name, ghost=i > 0) for i, arm in enumerate(snapshot.arms)]
        # l_d(t) is drawn wide and the traces thin on top: where tracking is exact (errors of
        # 1e-9 m) both traces lie inside the green band instead of hiding it.
        self._desired = server.scene.add_line_segments("/path/desired", _segments(snapshot.target_scene[None]),
                                                       COLORS["desired"], thickness=7.0, thickness_units="screen")
        # A planar arm is seen from +z: lift the traces a little towards the camera so they
        # are drawn over the coplanar desired path rather than fighting it for depth.
        self._lift = np.array([0.0, 0.0, 0.02 * scale]) if self._planar else np.zeros(3)
        self._traces = [
            server.scene.add_line_segments(f"/path/{arm.name}", _segments(snapshot.target_scene[None]), COLORS[arm.name],
                                           thickness=2.0, thickness_units="screen", position=tuple(self._lift))
            for arm in snapshot.arms
        ]
        self._target = server.scene.add_icosphere("/path/target", radius=0.06 * scale, color=COLORS["desired"],
                                                  position=snapshot.target_scene)
        # each baseline's own desired path and target, drawn beside FLTVE's when side by side
        # (removing a copy's frame removes its path and target: viser removes descendants)
        self._copies, self._copy_desired, self._copy_targets = [], [], []
        for arm in snapshot.arms[1:]:
            self._copies.append(server.scene.add_frame(f"/beside/{arm.name}", show_axes=False, visible=False))
            self._copy_desired.append(server.scene.add_line_segments(
                f"/beside/{arm.name}/desired", _segments(snapshot.target_scene[None]), COLORS["desired"],
                thickness=7.0, thickness_units="screen"))
            self._copy_targets.append(server.scene.add_icosphere(f"/beside/{arm.name}/target", radius=0.06 * scale,
                                                                 color=COLORS["desired"]))
        self._labels = [
            server.scene.add_label(f"/labels/{arm.name}", self._label_text(arm.name, snapshot), anchor="bottom-center",
                                   font_screen_scale=1.6, visible=False)
            for arm in snapshot.arms
        ]
        self._reach = server.scene.add_line_segments("/path/reach", _segments(_reach_circle(view, snapshot.target_scene)),
                                                     (150, 200, 150), thickness=1.5, thickness_units="screen",
                                                     visible=False)
        self._cloud = server.scene.add_point_cloud("/path/band_region", np.zeros((1, 3), np.float32),
                                                   colors=(150, 210, 150), point_size=0.02 * scale, visible=False)
        self._region = None
        self._region_key = None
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
            position = np.asarray(event.target.position, dtype=float)
            placed = self._on_target(position)
            self._check_drag(placed if placed is not None else position)
            if getattr(event, "phase", "update") == "end" and placed is not None:
                # At release, snap the handle onto the clamped target if the drag went beyond reach.
                event.target.position = tuple(float(v) for v in placed)

        path_points = snapshot.path_curve if snapshot.path_curve is not None else snapshot.target_scene[None]
        self._reach_points = np.vstack([view.link_points0, path_points])
        self._spacing = side_spacing(self._reach_points, view.reach, self._planar)
        self._arm_reach = view.reach
        self._direction = self._side_direction()
        self._label_height = float(np.max(self._reach_points[:, 1 if self._planar else 2])) + 0.3 * scale
        self._layout = None  # placed at the next update
        self._epoch = -1  # redraw the path at the next update
        self._new_robot = new_robot

    @staticmethod
    def _label_text(name: str, snapshot: LabSnapshot) -> str:
        if name == "fltve":
            return "FLTVE (18)" if snapshot.settings.formula == "paper" else f"FLTVE ({snapshot.settings.formula})"
        return ARM_LABELS[name]

    def _offsets(self, layout: str | None, direction: np.ndarray | None = None) -> list[np.ndarray]:
        """Where each arm stands: FLTVE at the origin, baseline i at i × spacing along
        ``direction`` (default: the one :meth:`_side_direction` chose)."""
        if layout != SIDE_BY_SIDE:
            return [np.zeros(3) for _ in self._arms]
        direction = self._direction if direction is None else direction
        return [i * direction for i in range(len(self._arms))]

    def _side_direction(self) -> np.ndarray:
        """Beside (+x) or, in a tall narrow view, below (−y, planar arms): whichever lets the
        camera come closer, i.e. shows the arms larger. A 1024 × 768 window leaves a view of
        336 × 768 px between the panels, where two arms next to each other would be tiny."""
        across = np.array([self._spacing, 0.0, 0.0])
        if not self._planar or len(self._arms) < 2:
            return across
        height = float(np.ptp(np.vstack([self._reach_points, np.zeros(3)])[:, 1]))
        down = np.array([0.0, -(height + SIDE_GAP * self._arm_reach), 0.0])
        fov = math.radians(FOV_DEG)

        def distance(direction: np.ndarray) -> float:
            points = np.vstack([self._reach_points + i * direction for i in range(len(self._arms))])
            position, look_at, _ = camera_pose(points, self._planar, fov, self._aspect)
            return float(np.linalg.norm(position - look_at))

        return down if distance(down) < distance(across) else across

    def _place(self, layout: str) -> None:
        """Put every arm, its trace, its path copy and its label where ``layout`` wants them."""
        side = layout == SIDE_BY_SIDE
        offsets = self._offsets(layout)
        for i, (arm, trace, offset) in enumerate(zip(self._arms, self._traces, offsets)):
            arm.place(offset)
            trace.position = tuple(float(v) for v in self._lift + offset)
            shown = i == 0 or self._show_baseline
            arm.root.visible = shown
            trace.visible = shown
            label = self._labels[i]
            label.visible = side and shown
            top = offset.copy()
            if self._planar:  # above the work area's middle, on the screen's vertical
                top += [float(np.mean(self._reach_points[:, 0])), self._label_height, 0.0]
            else:
                top[2] += self._label_height
            label.position = tuple(float(v) for v in top)
        for copy, offset in zip(self._copies, offsets[1:]):
            copy.position = tuple(float(v) for v in offset)
            copy.visible = side and self._show_baseline
        self._layout = layout

    # ------------------------------------------------------------------ camera

    @property
    def gizmo(self) -> viser.TransformControlsHandle:
        """The draggable target (visible for the "target" path)."""
        return self._gizmo

    def _framed_points(self) -> np.ndarray:
        """The work areas of every arm shown, where they stand (the camera frames them all)."""
        offsets = self._offsets(self._layout) if self._show_baseline else self._offsets(None)[:1]
        return np.vstack([self._reach_points + offset for offset in offsets])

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
        """Frame every arm and its path for new tabs and for "reset view" (and, after a robot
        switch, for the tabs already open)."""
        fov = math.radians(FOV_DEG)
        position, look_at, up = camera_pose(self._framed_points(), self._planar, fov, self._aspect)
        if isinstance(self._server, viser.ClientHandle):  # one tab's own scene: its camera only
            clients = [self._server]
            self._framed = (position, self._aspect)
            self._placed.append(position)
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

    def _camera_reported(self, camera) -> None:
        """A tab's camera message: note a canvas that changed shape (the first report, a resized
        window, a collapsed panel) if the user has not moved the camera since the lab framed it;
        the display thread then places the arms and frames them again (:attr:`view_shape`).
        Runs in viser's thread pool and only writes attributes."""
        try:
            aspect = float(camera.aspect)
            position = np.asarray(camera.position, dtype=float)
        except (AssertionError, ZeroDivisionError, ValueError):  # no canvas size yet
            return
        if not math.isfinite(aspect) or aspect <= 0:
            return
        framed = self._framed
        if framed is not None and framed[1] is not None and abs(aspect / framed[1] - 1.0) < 0.03:
            return
        # A report may still carry a position the lab set a frame earlier (the canvas resized
        # while the new pose was on its way): only a position the lab never set is the user's.
        moved = framed is not None and framed[1] is not None and not any(
            np.linalg.norm(position - placed) <= 1e-3 * max(1.0, float(np.linalg.norm(placed)))
            for placed in list(self._placed))
        if not moved:
            self._aspect = aspect

    @property
    def view_shape(self) -> float | None:
        """The aspect of the tab's canvas the scene frames for (None: not reported yet)."""
        return self._aspect

    def poll_camera(self) -> float | None:
        """Read the tab's last camera report (display thread) and return :attr:`view_shape`.

        The report that a tab sends when it connects can arrive before this scene has
        registered its camera callback, and a tab reports again only when its camera moves,
        so waiting for a callback alone could leave a narrow tab framed for no canvas at all.
        """
        if isinstance(self._server, viser.ClientHandle):
            self._camera_reported(self._server.camera)
        return self._aspect

    def frame_initial_camera(self) -> None:
        """Frame this robot for every new tab (the server's initial camera)."""
        fov = math.radians(FOV_DEG)
        position, look_at, up = camera_pose(self._framed_points(), self._planar, fov, self._aspect)
        server = self._server._viser_server if isinstance(self._server, viser.ClientHandle) else self._server
        camera = server.initial_camera
        camera.fov = fov
        camera.look_at = tuple(look_at)
        camera.position = tuple(position)
        camera.up = tuple(up)

    # ------------------------------------------------------------------ page state

    def set_baseline_visible(self, visible: bool) -> None:
        """Show or hide the baseline ghosts, their traces and their limit marks (next update)."""
        self._wanted_baseline = bool(visible)  # a plain attribute write: the display thread applies it

    def set_layout(self, layout: str) -> None:
        """"side by side" or "overlay" (:data:`LAYOUTS`), applied at the next update.

        Raises:
            ConfigurationError: Any other value (the choices are named).
        """
        if layout not in LAYOUTS:
            raise ConfigurationError(f"view must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        self._wanted_layout = layout

    def arm_offsets(self) -> list[np.ndarray]:
        """Where each arm of the last snapshot stands as drawn (m; FLTVE first, at the origin)."""
        return [arm.offset.copy() for arm in self._arms]

    @property
    def layout(self) -> str:
        """The layout asked for (drawn at the next update)."""
        return self._wanted_layout

    # ------------------------------------------------------------------ the drag target's region

    def _update_region(self, snapshot: LabSnapshot, target_mode: bool) -> None:
        """Draw the region FLTVE can reach inside its band for the drag target (planar arms)."""
        view = snapshot.robot
        kinematics = view.robot.kinematics
        # Only analytic planar kinematics (pure numpy, no shared state) are evaluated here, in
        # the display thread; a pinocchio model belongs to the engine thread.
        usable = target_mode and isinstance(kinematics, PlanarArm)
        task = snapshot.task
        holonomic = task.A.shape[0] > 0 and not np.any(task.B) and not np.any(task.d)
        key = (snapshot.epoch, task.name) if usable else None
        if key == self._region_key:
            return
        self._region_key = key
        self._region = None
        self.drag_warning = None
        if key is None:
            self._cloud.visible = False
            return
        try:
            region = band_workspace(kinematics, snapshot.lower, snapshot.upper,
                                    task_rows=task.A if holonomic else None, anchor=snapshot.arms[0].q,
                                    samples=REGION_SAMPLES)
        except FltveError:
            self._cloud.visible = False
            return
        axes = parse_axes(view.robot.axes)
        points = np.tile(np.asarray(snapshot.target_scene, dtype=float), (region.points.shape[0], 1))
        points[:, axes] = region.points
        self._region = region
        self._region_task = task.quantity if holonomic else None
        self._cloud.points = points.astype(np.float32)
        self._cloud.colors = np.tile(np.array([[150, 210, 150]], np.uint8), (points.shape[0], 1))
        self._cloud.visible = True

    def _check_drag(self, position: np.ndarray) -> None:
        """Set :attr:`drag_warning` while the dragged target lies outside the band's region."""
        region = self._region
        if region is None or self._robot is None:
            self.drag_warning = None
            return
        axes = parse_axes(self._robot.axes)
        point = np.asarray(position, dtype=float)[axes]
        if region.reachable(point):
            self.drag_warning = None
            return
        held = f" with {self._region_task} held (layer 4)" if self._region_task else ""
        self.drag_warning = (
            f"**Target outside FLTVE's reach inside its band**: {region.distance(point):.2f} m beyond the green dots "
            f"(what the joints reach inside q⁻ ≤ q ≤ q⁺{held}). Released here, FLTVE cannot follow without "
            "leaving its band; widen the band or turn the task off to reach it.")

    # ------------------------------------------------------------------ frames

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
        reshaped = self._framed is not None and self._aspect != self._framed[1]
        if reshaped:  # the tab's canvas changed shape: beside or below, then frame again
            self._direction = self._side_direction()
        if self._wanted_baseline != self._show_baseline or self._wanted_layout != self._layout or reshaped:
            self._show_baseline = self._wanted_baseline
            moved = self._wanted_layout != self._layout or reshaped
            self._place(self._wanted_layout)
            for i, label in enumerate(self._labels):
                label.text = self._label_text(self._names[i], snapshot)
            if moved:
                self._epoch = -1  # the baselines' path copies are drawn afresh
            if moved or self._new_robot:
                self.set_camera(move_clients=self._new_robot)
                self._new_robot = False
        if snapshot.epoch != self._epoch:
            self._epoch = snapshot.epoch
            self._gizmo.visible = target_mode
            self._reach.visible = target_mode
            if target_mode:
                self._gizmo.position = tuple(snapshot.target_scene)
            if snapshot.path_curve is not None:
                self._desired.points = _segments(snapshot.path_curve)
                self._copy_path_points(self._desired.points)
        self._update_region(snapshot, target_mode)
        history = snapshot.history
        keep = history.time >= snapshot.time - TRACE_SECONDS if traces else None
        if traces and target_mode:
            self._desired.points = _segments(history.desired[keep])
            self._copy_path_points(self._desired.points)
        for i, (arm, view) in enumerate(zip(self._arms, snapshot.arms)):
            show = i == 0 or self._show_baseline
            arm.update(view.q, view.link_points[:-1], view.at_limit, view.beyond, show)
            if traces:
                self._traces[i].points = _segments(history.arms[i].ee[keep])
        self._target.position = tuple(snapshot.target_scene)
        if self._layout == SIDE_BY_SIDE:
            for target in self._copy_targets:
                target.position = tuple(snapshot.target_scene)

    def _copy_path_points(self, segments: np.ndarray) -> None:
        """The baselines' own copies of l_d(t) (drawn only side by side)."""
        if self._layout == SIDE_BY_SIDE:
            for path in self._copy_desired:
                path.points = segments
