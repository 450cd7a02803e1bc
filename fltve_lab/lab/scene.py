"""The 3-D scene: the arms from the robot's URDF, the desired path, traces, target, limit marks.

The FLTVE arm is drawn in FLTVE's blue (a URDF's own orange links and red tip clashed with the
orange/red limit spheres); each baseline is the same URDF as a translucent ghost, purple for the
conventional (19), cyan for QP IK: one colour per algorithm, as in the charts (all start at q(t₀)
and track the same l_d(t), so the difference is what the eye should catch). Joints at a limit get
an orange sphere, joints beyond it a red one. Everything is drawn from a published
:class:`~fltve_lab.lab.snapshot.LabSnapshot`; the scene never asks the engine anything.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np
import viser

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.arm_meshes import COLORS, UrdfArm, arm_scale
from fltve_lab.lab.layout import (
    FOV_DEG, LAYOUTS, SIDE_BY_SIDE, band_region, camera_pose, drag_warning_text, reach_circle, region_usable,
    side_direction, side_spacing,
)
from fltve_lab.lab.settings import TARGET_PATH
from fltve_lab.lab.snapshot import ARM_LABELS, REACH_FRACTION, LabSnapshot
from fltve_lab.model.kinematics import parse_axes
from fltve_lab.model.limits import BandWorkspace
from fltve_lab.model.robots import Robot

__all__ = ["LabScene", "LEGEND"]

LEGEND = (
    "<small>**Scene**: solid blue arm = FLTVE; purple ghost = conventional (19); cyan ghost = QP IK "
    "(pink), as the **Baseline** control chooses, each standing beside FLTVE with its own copy of the path "
    "and target, or overlaid on it (**Baseline arms**; overlaid they coincide at t₀); "
    "green = desired path l_d(t) and target; blue / purple / cyan lines = end-effector traces (last 30 s); "
    "orange sphere = joint within 1° of a limit, red = beyond it. A dragged target stays within "
    f"{REACH_FRACTION:g} × the arm's reach of its base (faint green circle).</small>"
)

TRACE_SECONDS = 30.0
"""Only the last this many simulated seconds of the end-effector traces are drawn."""


def _set_initial_camera(server: viser.ViserServer, position, look_at, up) -> None:
    """The camera every new tab starts with."""
    camera = server.initial_camera
    camera.fov = math.radians(FOV_DEG)
    camera.look_at = tuple(look_at)
    camera.position = tuple(position)
    camera.up = tuple(up)


def _segments(points: np.ndarray) -> np.ndarray:
    """Consecutive pairs of a polyline (k × 3) as line segments ((k−1) × 2 × 3), float32."""
    if points.shape[0] < 2:
        points = np.vstack([points, points]) if points.shape[0] else np.zeros((2, 3))
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


class LabScene:
    """Builds the scene and redraws it from snapshots; a snapshot with another robot (the
    robot dropdown) or other arms (the baseline control) removes the arms and draws the URDF
    once per arm, with a new camera for a new robot.

    Side by side (:data:`~fltve_lab.lab.layout.LAYOUTS`), each baseline arm stands one
    :func:`~fltve_lab.lab.layout.side_spacing` further (beside or below) with its own copy of the
    desired path and target, and its trace and limit marks move with it; a label names each arm. The camera frames every arm for the
    tab's own canvas (its aspect as the tab reports it), and is framed again when the canvas
    changes shape while the user has not moved the camera.

    For the drag target on a planar arm the region FLTVE can reach inside its band (and its
    layer-4 task) is drawn as faint green dots (:func:`fltve_lab.model.limits.band_workspace`), and a
    target dragged outside it is named in :attr:`drag_warning` before the drag is released.

    Args:
        server: Where to draw: a tab's :class:`viser.ClientHandle` (its own scene and camera,
            the lab's sessions) or the :class:`viser.ViserServer` (every tab).
        snapshot: The first snapshot (its robot, camera and path; the scene never touches a
            robot's kinematics).
        on_target: Called with the gizmo's position (3 numbers, metres) when a user drags it;
            returns the target actually set in scene coordinates (clamped to the reach), or None.

    Attributes:
        arms, traces: The drawn arms (:class:`~fltve_lab.lab.arm_meshes.UrdfArm`) and their
            end-effector traces (line segments), in the order of ``snapshot.arms`` (FLTVE first).
        copies: Per baseline, the frame that stands its path and target beside FLTVE (side by side).
        desired, target: The desired path l_d(t) (line segments) and the desired point now.
        gizmo, reach: The draggable target and the reach circle (visible for the "target" path).
    """

    def __init__(self, server, snapshot: LabSnapshot, on_target: Callable[[np.ndarray], np.ndarray | None]):
        self._server = server
        self._on_target = on_target
        self._show_baseline = self._wanted_baseline = True
        self._wanted_layout = SIDE_BY_SIDE
        self._robot: Robot | None = None
        self._framed: tuple[np.ndarray, float | None] | None = None  # (position, aspect) last framed
        self._aspect: float | None = None
        self._placed: deque[np.ndarray] = deque(maxlen=4)  # camera positions the lab set last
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
            for handle in (*self.arms, self._grid, self.desired, *self.traces, self.target, self.gizmo, self.reach,
                           *self.copies, *self._labels, self._cloud):
                handle.remove()
        self._robot = view.robot
        self._names: tuple[str, ...] = tuple(arm.name for arm in snapshot.arms)
        self._planar = view.planar
        scale = arm_scale(view)
        self._grid = server.scene.add_grid("/grid", width=60 * scale, height=40 * scale, cell_size=0.5 * scale,
                                           section_size=scale, plane="xy", position=(0.0, 0.0, -0.06 * scale))
        self.arms = [UrdfArm(server, view, arm.name, ghost=i > 0) for i, arm in enumerate(snapshot.arms)]
        # l_d(t) is drawn wide and the traces thin on top: where tracking is exact (errors of
        # 1e-9 m) both traces lie inside the green band instead of hiding it.
        self.desired = server.scene.add_line_segments("/path/desired", _segments(snapshot.target_scene[None]),
                                                       COLORS["desired"], thickness=7.0, thickness_units="screen")
        # A planar arm is seen from +z: lift the traces a little towards the camera so they
        # are drawn over the coplanar desired path rather than fighting it for depth.
        self._lift = np.array([0.0, 0.0, 0.02 * scale]) if self._planar else np.zeros(3)
        self.traces = [
            server.scene.add_line_segments(f"/path/{arm.name}", _segments(snapshot.target_scene[None]), COLORS[arm.name],
                                           thickness=2.0, thickness_units="screen", position=tuple(self._lift))
            for arm in snapshot.arms
        ]
        self.target = server.scene.add_icosphere("/path/target", radius=0.06 * scale, color=COLORS["desired"],
                                                  position=snapshot.target_scene)
        # each baseline's own desired path and target, drawn beside FLTVE's when side by side
        # (removing a copy's frame removes its path and target: viser removes descendants)
        self.copies, self._copy_desired, self._copy_targets = [], [], []
        for arm in snapshot.arms[1:]:
            self.copies.append(server.scene.add_frame(f"/beside/{arm.name}", show_axes=False, visible=False))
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
        self.reach = server.scene.add_line_segments("/path/reach", _segments(reach_circle(view, snapshot.target_scene)),
                                                     (150, 200, 150), thickness=1.5, thickness_units="screen",
                                                     visible=False)
        self._cloud = server.scene.add_point_cloud("/path/band_region", np.zeros((1, 3), np.float32),
                                                   colors=(150, 210, 150), point_size=0.02 * scale, visible=False)
        self._region: BandWorkspace | None = None
        self._region_key: tuple | None = None
        tracked = parse_axes(view.robot.axes)
        self.gizmo = server.scene.add_transform_controls(
            "/target_gizmo",
            scale=0.8 * scale,
            disable_rotations=True,
            active_axes=tuple(i in tracked for i in range(3)),
            position=snapshot.target_scene,
            visible=False,
        )

        @self.gizmo.on_update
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
        self._layout: str | None = None  # placed at the next update
        self._epoch = -1  # redraw the path at the next update
        self._new_robot = new_robot

    @staticmethod
    def _label_text(name: str, snapshot: LabSnapshot) -> str:
        if name == "fltve":
            return "FLTVE (18)" if snapshot.settings.formula == "paper" else f"FLTVE ({snapshot.settings.formula})"
        return ARM_LABELS[name]

    def _offsets(self, layout: str | None) -> list[np.ndarray]:
        """Where each arm stands: FLTVE at the origin, baseline i at i × spacing along the
        direction :meth:`_side_direction` chose."""
        if layout != SIDE_BY_SIDE:
            return [np.zeros(3) for _ in self.arms]
        return [i * self._direction for i in range(len(self.arms))]

    def _side_direction(self) -> np.ndarray:
        """Beside or below FLTVE (:func:`~fltve_lab.lab.layout.side_direction`) for this arm and canvas."""
        return side_direction(self._reach_points, self._spacing, self._arm_reach, self._planar, len(self.arms),
                              self._aspect)

    def _place(self, layout: str) -> None:
        """Put every arm, its trace, its path copy and its label where ``layout`` wants them."""
        side = layout == SIDE_BY_SIDE
        offsets = self._offsets(layout)
        for i, (arm, trace, label, offset) in enumerate(zip(self.arms, self.traces, self._labels, offsets)):
            arm.place(offset)
            trace.position = tuple(float(v) for v in self._lift + offset)
            shown = i == 0 or self._show_baseline
            arm.root.visible = trace.visible = shown
            label.visible = side and shown
            top = offset.copy()
            if self._planar:  # above the work area's middle, on the screen's vertical
                top += [float(np.mean(self._reach_points[:, 0])), self._label_height, 0.0]
            else:
                top[2] += self._label_height
            label.position = tuple(float(v) for v in top)
        for copy, offset in zip(self.copies, offsets[1:]):
            copy.position = tuple(float(v) for v in offset)
            copy.visible = side and self._show_baseline
        self._layout = layout

    # ------------------------------------------------------------------ camera

    def _pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, look_at, up) that frames the work areas of every arm shown, where they stand."""
        offsets = self._offsets(self._layout) if self._show_baseline else self._offsets(None)[:1]
        points = np.vstack([self._reach_points + offset for offset in offsets])
        return camera_pose(points, self._planar, math.radians(FOV_DEG), self._aspect)

    def set_camera(self, move_clients: bool = False) -> None:
        """Frame every arm and its path for new tabs and for "reset view" (and, after a robot
        switch, for the tabs already open)."""
        position, look_at, up = self._pose()
        if isinstance(self._server, viser.ClientHandle):  # one tab's own scene: its camera only
            clients = [self._server]
            self._framed = (position, self._aspect)
            self._placed.append(position)
        else:
            _set_initial_camera(self._server, position, look_at, up)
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

    @property
    def framed(self) -> tuple[np.ndarray, float | None] | None:
        """(camera position, canvas aspect) this tab's camera was last framed for, or None."""
        return self._framed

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
        server = self._server._viser_server if isinstance(self._server, viser.ClientHandle) else self._server
        _set_initial_camera(server, *self._pose())

    # ------------------------------------------------------------------ page state

    def set_baseline_visible(self, visible: bool) -> None:
        """Show or hide the baseline ghosts, their traces and their limit marks (next update)."""
        self._wanted_baseline = bool(visible)  # a plain attribute write: the display thread applies it

    @property
    def wanted_baseline(self) -> bool:
        """Whether the baseline is to be shown from the next update (what the page asked for)."""
        return self._wanted_baseline

    def set_layout(self, layout: str) -> None:
        """"side by side" or "overlay" (:data:`~fltve_lab.lab.layout.LAYOUTS`), applied at the next update.

        Raises:
            ConfigurationError: Any other value (the choices are named).
        """
        if layout not in LAYOUTS:
            raise ConfigurationError(f"view must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        self._wanted_layout = layout

    def arm_offsets(self) -> list[np.ndarray]:
        """Where each arm of the last snapshot stands as drawn (m; FLTVE first, at the origin)."""
        return [arm.offset.copy() for arm in self.arms]

    @property
    def layout(self) -> str:
        """The layout asked for (drawn at the next update)."""
        return self._wanted_layout

    # ------------------------------------------------------------------ the drag target's region

    @property
    def region(self) -> BandWorkspace | None:
        """What FLTVE reaches inside its band for the drag target (the green dots), or None."""
        return self._region

    def _update_region(self, snapshot: LabSnapshot, target_mode: bool) -> None:
        """Draw the region FLTVE can reach inside its band for the drag target (planar arms)."""
        key = (snapshot.epoch, snapshot.task.name) if region_usable(snapshot, target_mode) else None
        if key == self._region_key:
            return
        self._region_key = key
        self._region = None
        self.drag_warning = None
        drawn = band_region(snapshot) if key is not None else None
        if drawn is None:
            self._cloud.visible = False
            return
        self._region, self._region_task, points = drawn
        self._cloud.points = points.astype(np.float32)
        self._cloud.colors = np.tile(np.array([[150, 210, 150]], np.uint8), (points.shape[0], 1))
        self._cloud.visible = True

    def _check_drag(self, position: np.ndarray) -> None:
        """Set :attr:`drag_warning` while the dragged target lies outside the band's region."""
        self.drag_warning = (None if self._region is None or self._robot is None
                             else drag_warning_text(self._region, self._region_task, self._robot.axes, position))

    # ------------------------------------------------------------------ frames

    def update(self, snapshot: LabSnapshot, traces: bool = True) -> None:
        """Redraw from ``snapshot`` (call inside ``server.atomic()``); a new robot is drawn anew.
        ``traces``: also redraw the end-effector traces and a dragged target's path (False: only
        the arms, limit marks and target; the traces follow at the charts' slower rate,
        :data:`~fltve_lab.lab.views.SLOW_PERIOD_S`)."""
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
            self.gizmo.visible = self.reach.visible = target_mode
            if target_mode:
                self.gizmo.position = tuple(snapshot.target_scene)
            if snapshot.path_curve is not None:
                self.desired.points = _segments(snapshot.path_curve)
                self._copy_path_points(self.desired.points)
        self._update_region(snapshot, target_mode)
        history = snapshot.history
        keep = history.time >= snapshot.time - TRACE_SECONDS if traces else None
        if traces and target_mode:
            self.desired.points = _segments(history.desired[keep])
            self._copy_path_points(self.desired.points)
        for i, (arm, view) in enumerate(zip(self.arms, snapshot.arms)):
            show = i == 0 or self._show_baseline
            arm.update(view.q, view.link_points[:-1], view.at_limit, view.beyond, show)
            if traces:
                self.traces[i].points = _segments(history.arms[i].ee[keep])
        self.target.position = tuple(snapshot.target_scene)
        if self._layout == SIDE_BY_SIDE:
            for target in self._copy_targets:
                target.position = tuple(snapshot.target_scene)

    def _copy_path_points(self, segments: np.ndarray) -> None:
        """The baselines' own copies of l_d(t) (drawn only side by side)."""
        if self._layout == SIDE_BY_SIDE:
            for path in self._copy_desired:
                path.points = segments
