"""Read-only views the engine publishes for the display thread, the tests and the download
(and the download's zip, :func:`export_zip`).

Everything here is built by the engine thread from copies, so a reader can hold a snapshot as
long as it likes while the engine keeps stepping.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fltve_lab.lab.settings import LabSettings
from fltve_lab.model.robots import Robot
from fltve_lab.model.tasks import LinearTask
from fltve_lab.run.config import reach
from fltve_lab.run.cycles import CycleMetrics
from fltve_lab.run.results import RunResult, save_trace

__all__ = ["ArmView", "ArmHistory", "History", "RealTimeStats", "RobotView", "TaskView", "LabSnapshot", "RecordedRun",
           "robot_view", "task_view", "REACH_FRACTION", "ARM_LABELS", "export_zip", "EXPORT_NAME"]

ARM_LABELS = {"fltve": "FLTVE (18)", "conventional": "conventional (19)", "qp": "QP IK (pink)"}
"""Page label of each controller (:attr:`ArmView.label`), with the paper's equation number."""

REACH_FRACTION = 0.98
"""A dragged target is kept within this fraction of the arm's reach from its base."""


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


class RobotView(NamedTuple):
    """What the page needs to know about the robot in force (built once per robot).

    Attributes:
        robot: The robot (its URDF text is rendered; its kinematics belong to the engine thread).
        n: Number of joints n.
        joint_names: Joint names in the order of q.
        planar: Whether it is a planar arm in the x–y plane tracking x, y (Σq is then the last
            link's angle).
        link_points0: Joint origins then end effector at q(t₀), shape (n + 1, 3), metres.
        base: The first joint's origin, shape (3,), metres.
        reach: Length of the chain at q(t₀) (sum of the link-point distances), metres.
    """

    robot: Robot
    name: str
    n: int
    joint_names: tuple[str, ...]
    planar: bool
    link_points0: np.ndarray
    base: np.ndarray
    reach: float


def robot_view(robot: Robot) -> RobotView:
    """The :class:`RobotView` of ``robot`` at its q(t₀) (call from the thread that owns it)."""
    q0 = np.asarray(robot.q0, dtype=float)
    points = robot.kinematics.link_points(q0)
    return RobotView(
        robot=robot,
        name=robot.name,
        n=robot.kinematics.n_joints,
        joint_names=tuple(robot.kinematics.joint_names),
        planar=robot.axes == "xy" and bool(np.allclose(points[:, 2], 0.0)),
        link_points0=_frozen(points),
        base=_frozen(points[0]),
        reach=reach(robot, q0),
    )


class TaskView(NamedTuple):
    """The layer-4 task A(t) q̇ + B(t) q = d(t) in force, and the quantity it holds.

    Attributes:
        name: Preset, "posture", "lock:K", "couple:I,J" or "none".
        A, B, d: A(t) and B(t), shape (j, n) (j = 0 for "none"), and d(t), shape (j,).
        weights: w with w·q the plotted quantity: A's first row, or 1 (Σq) when there is none.
        quantity: Its name, "Σq", "q3", "q2 − q4".
        since: Simulated time (s) from which its drift is counted: 0 after a restart, the
            time of a live task change otherwise (the page says so).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    d: np.ndarray
    weights: np.ndarray
    quantity: str
    since: float = 0.0


def task_view(name: str, task: LinearTask | None, n: int, t: float = 0.0) -> TaskView:
    """The :class:`TaskView` of ``task`` (None: no layer 4) for n joints at time t."""
    if task is None:
        empty = np.zeros((0, n))
        return TaskView(name, empty, empty, np.zeros(0), _frozen(np.ones(n)), "Σq", float(t))
    a, b, d = (np.asarray(x, dtype=float) for x in task.matrices(t, n))
    kind, _, argument = name.partition(":")
    if kind == "lock":
        quantity = f"q{argument}"
    elif kind == "couple":
        first, second = argument.split(",")
        quantity = f"q{first} − q{second}"
    else:
        quantity = "Σq"
    return TaskView(name, _frozen(a), _frozen(b), _frozen(d), _frozen(a[0]), quantity, float(t))


class ArmView(NamedTuple):
    """The state of one controller at the snapshot's step.

    Attributes:
        name, label: "fltve", "conventional" or "qp", and its page label (:data:`ARM_LABELS`).
        state: z(t_k) (FLTVE: [q; γ; θ]) or q(t_k) (conventional), a copy.
        q: Joint angles q(t_k), radians.
        link_points: Joint origins then end effector, shape (n + 1, 3), metres.
        position: f(q(t_k)) on the tracked axes, metres.
        error: ‖f(q(t_k)) − l_d(t_k)‖, metres.
        margin: max_i max(q_i − q⁺_i, q⁻_i − q_i) now, radians; > 0 means outside the band.
        margin_upper, margin_lower: q⁺(t_k) − q(t_k) and q(t_k) − q⁻(t_k) per joint, radians
            (< 0: beyond that limit).
        slack_upper, slack_lower: FLTVE's γ(t_k) and θ(t_k) (γ² → q⁺ − q, θ² → q − q⁻), or None
            for a controller without slacks.
        drift: |w·q(t_k) − w·q_ref| now, radians, for the task's quantity w·q (Σq, q_k,
            q_i − q_j; see :class:`TaskView`); q_ref is q at t₀ or at the last task change.
        max_violation: The run's max of ``margin`` over every step so far (``compute_metrics``).
        max_drift: The max of ``drift`` over every step since t₀ or the last task change.
        at_limit, beyond: Per joint, shape (n,): within the marker tolerance of a limit or beyond
            it; outside the band.
        steps: Steps this controller has taken since t₀.
        failure: None, or why this controller is paused (it keeps its last good state).
        cycles: Completed periods of the path and ‖q(t_c) − q(t_c − P)‖_∞ over the last one
            (:class:`~fltve_lab.run.cycles.CycleMetrics`; None, None for the dragged target).
        notice: FLTVE only: why the band was lost after a long run, and the remedy
            (:func:`~fltve_lab.lab.advice.band_loss_notice`), or None.
    """

    name: str
    label: str
    state: np.ndarray
    q: np.ndarray
    link_points: np.ndarray
    position: np.ndarray
    error: float
    margin: float
    margin_upper: np.ndarray
    margin_lower: np.ndarray
    slack_upper: np.ndarray | None
    slack_lower: np.ndarray | None
    drift: float
    max_violation: float
    max_drift: float
    at_limit: np.ndarray
    beyond: np.ndarray
    steps: int
    failure: str | None
    cycles: CycleMetrics = CycleMetrics(None, None)
    notice: str | None = None


class ArmHistory(NamedTuple):
    """Recorded samples of one controller (decimated for display).

    Attributes:
        q: q(t), shape (k, n), radians.
        ee: End-effector position in the scene, shape (k, 3), metres.
        error: ‖f(q(t)) − l_d(t)‖, shape (k,), metres.
        task_value: w·q(t), the layer-4 quantity in force when each sample was taken
            (:attr:`TaskView.weights`), shape (k,), radians.
    """

    q: np.ndarray
    ee: np.ndarray
    error: np.ndarray
    task_value: np.ndarray


class History(NamedTuple):
    """The recent past shared by the plots and the traces (same sample times for both arms).

    Attributes:
        time: Sample times t, shape (k,), seconds.
        desired: l_d(t) in the scene, shape (k, 3), metres.
        lower, upper: q⁻(t), q⁺(t), shape (k, n), radians.
        arms: The controllers' histories, FLTVE first.
    """

    time: np.ndarray
    desired: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    arms: tuple[ArmHistory, ...]


class RealTimeStats(NamedTuple):
    """How well the engine keeps up with the wall clock.

    Attributes:
        ratio: Simulated seconds per (speed × wall second) over the last ~2 s; 1 = real time.
        behind: True when playing and ``ratio`` is below 0.95 (the page says so).
        steps_per_s: Controller steps (of the pair) per wall second over the same window.
        tick_median_ms, tick_p95_ms: Median and 95th percentile of the wall time of one engine
            tick's work (apply + steps + publish).
        dropped_s: Simulated time skipped since t₀ because the engine could not keep up, s.
    """

    ratio: float
    behind: bool
    steps_per_s: float
    tick_median_ms: float
    tick_p95_ms: float
    dropped_s: float


@dataclass(frozen=True)
class LabSnapshot:
    """Everything the page shows, at one instant, immutable.

    Attributes:
        version: Increases with every publish.
        epoch: Increases with every restart from q(t₀) (Reset or a restart field).
        step: k, steps of the simulation clock since t₀.
        time: t_k = k ι, seconds.
        target: l_d(t_k) on the tracked axes, metres.
        target_scene: l_d(t_k) in the scene (3-D), metres.
        lower, upper: q⁻(t_k), q⁺(t_k), radians, shape (n,).
        arms: The controllers' views, FLTVE first.
        history: Recent samples, decimated to at most the engine's display point count;
            while playing rebuilt at most every ``HISTORY_PERIOD_S`` (0.2 s), the snapshots
            in between carrying the same object (arms and clock are always current).
        path_curve: The whole desired path in the scene for a fixed path, shape (k, 3); None
            for the draggable target (its history is in ``history.desired``).
        task: FLTVE's layer-4 task in force.
        target_clamped: Whether the dragged target was pulled back to
            :data:`REACH_FRACTION` × reach from the base.
        message: An engine-level problem to show (e.g. an unexpected exception), or None.
    """

    version: int
    epoch: int
    settings: LabSettings
    step: int
    time: float
    target: np.ndarray
    target_scene: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    arms: tuple[ArmView, ...]
    history: History
    path_curve: np.ndarray | None
    stats: RealTimeStats
    robot: RobotView
    task: TaskView
    target_clamped: bool = False
    message: str | None = None

    @property
    def playing(self) -> bool:
        """Whether simulated time is advancing."""
        return self.settings.playing


class RecordedRun(NamedTuple):
    """What "Download run" writes: the recorded window of every controller and the settings.

    Attributes:
        steps: Steps of the simulation clock since t₀.
        path_scale: Size of the path relative to the paper's.
        q0: q(t₀), radians.
        arms: Each controller's recorded window (FLTVE first) as the headless
            :class:`~fltve_lab.run.results.RunResult` that ``save_trace`` writes (how it differs
            from a headless run's: :func:`export_zip`).
    """

    settings: LabSettings
    steps: int
    robot_name: str
    path_scale: float
    q0: np.ndarray
    arms: tuple[RunResult, ...]

    @property
    def empty(self) -> bool:
        """Whether nothing is recorded yet (no step since the last restart)."""
        return self.arms[0].time.size == 0


EXPORT_NAME = "fltve-lab-run.zip"

# The one statement of how a lab trace differs (the band at each row moves for a moving band).
_NOTES = (
    "Rows are recorded samples every max(dt, 0.01 s) over the last 60 s of simulated time. "
    "'error' is |f(q(t)) - l_d(t)| at each row (empty on the first row). "
    "max_limit_violation and max_posture_drift cover every step since t0; "
    "the steady errors cover the last half of the recorded samples. "
    "The settings line's duration is the simulated time the lab ran; step_us and wall_s are null "
    "(a lab step's wall time is shared by both controllers and the lab's bookkeeping)."
)


def export_zip(run: RecordedRun) -> bytes:
    """The zip "Download run" offers: ``fltve.csv`` and one CSV per baseline (``conventional.csv``,
    ``qp.csv``), each written by :func:`fltve_lab.run.results.save_trace` (its ``# settings: {json}``
    line, then one row per sample), so a lab run and a ``fltve-lab run`` trace read the same way;
    and ``lab.json``: the lab's own settings and, in its ``notes``, how the rows and metrics differ
    from a headless trace's (the recorded window, metrics over every step since t₀, no step timing)."""
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="fltve-lab-") as folder, zipfile.ZipFile(
        buffer, "w", compression=zipfile.ZIP_DEFLATED
    ) as archive:
        for result in run.arms:
            path = save_trace(result, Path(folder) / f"{result.config.algorithm}.csv")
            archive.write(path, arcname=path.name)
        lab = {
            "lab_settings": asdict(run.settings),
            "h": run.settings.gain,
            "robot": run.robot_name,
            "path_scale": run.path_scale,
            "q0": run.q0.tolist(),
            "time": run.steps * run.settings.dt,
            "notes": _NOTES,
        }
        archive.writestr("lab.json", json.dumps(lab, indent=2))
    return buffer.getvalue()
