"""Read-only views the engine publishes for the display thread, the tests and the download.

Everything here is built by the engine thread from copies, so a reader can hold a snapshot as
long as it likes while the engine keeps stepping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fltve_lab.lab.settings import LabSettings
from fltve_lab.simulate import RunConfig

__all__ = ["ArmView", "ArmHistory", "History", "RealTimeStats", "LabSnapshot", "ArmRecord", "RecordedRun"]


class ArmView(NamedTuple):
    """The state of one controller at the snapshot's step.

    Attributes:
        name: "fltve" or "conventional".
        label: Page label with the paper's equation number.
        state: z(t_k) (FLTVE: [q; γ; θ]) or q(t_k) (conventional), a copy.
        q: Joint angles q(t_k), radians.
        link_points: Joint origins then end effector, shape (n + 1, 3), metres.
        position: f(q(t_k)) on the tracked axes, metres.
        error: ‖f(q(t_k)) − l_d(t_k)‖, metres.
        margin: max_i max(q_i − q⁺_i, q⁻_i − q_i) now, radians; > 0 means outside the band.
        drift: |Σq(t_k) − Σq(t₀)| now, radians (the last link's angle drift of a planar arm).
        max_violation: The run's max of ``margin`` over every step so far (``compute_metrics``).
        max_drift: The run's max of ``drift`` over every step so far.
        at_limit: Per joint, within the marker tolerance of a limit or beyond, shape (n,).
        beyond: Per joint, outside the band, shape (n,).
        steps: Steps this controller has taken since t₀.
        failure: None, or why this controller is paused (it keeps its last good state).
    """

    name: str
    label: str
    state: np.ndarray
    q: np.ndarray
    link_points: np.ndarray
    position: np.ndarray
    error: float
    margin: float
    drift: float
    max_violation: float
    max_drift: float
    at_limit: np.ndarray
    beyond: np.ndarray
    steps: int
    failure: str | None


class ArmHistory(NamedTuple):
    """Recorded samples of one controller (decimated for display).

    Attributes:
        q: q(t), shape (k, n), radians.
        ee: End-effector position in the scene, shape (k, 3), metres.
        error: ‖f(q(t)) − l_d(t)‖, shape (k,), metres.
        joint_sum: Σq(t), shape (k,), radians.
    """

    q: np.ndarray
    ee: np.ndarray
    error: np.ndarray
    joint_sum: np.ndarray


class History(NamedTuple):
    """The recent past shared by the plots and the traces (same sample times for both arms).

    Attributes:
        time: Sample times t, shape (k,), seconds.
        desired: l_d(t) in the scene, shape (k, 3), metres.
        arms: (FLTVE, conventional) histories.
    """

    time: np.ndarray
    desired: np.ndarray
    arms: tuple[ArmHistory, ...]


class RealTimeStats(NamedTuple):
    """How well the engine keeps up with the wall clock.

    Attributes:
        ratio: Simulated seconds per (speed × wall second) over the last ~2 s; 1 = real time.
        behind: True when playing and ``ratio`` is below 0.95 (the page says so).
        steps_per_s: Controller steps (of the pair) per wall second over the same window.
        tick_median_ms: Median wall time of one engine tick's work (apply + steps + publish).
        tick_p95_ms: 95th percentile of the same.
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
        epoch: Increases with every restart from q(t₀) (Reset, new ι, width or path).
        settings: The settings in force.
        step: k, steps of the simulation clock since t₀.
        time: t_k = k ι, seconds.
        target: l_d(t_k) on the tracked axes, metres.
        target_scene: l_d(t_k) in the scene (3-D), metres.
        lower: q⁻, radians, shape (n,).
        upper: q⁺, radians, shape (n,).
        arms: (FLTVE, conventional) views.
        history: Recent samples, decimated to at most the engine's display point count.
        path_curve: The whole desired path in the scene for a fixed path, shape (k, 3); None
            for the draggable target (its history is in ``history.desired``).
        stats: Real-time figures.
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
    message: str | None = None

    @property
    def playing(self) -> bool:
        """Whether simulated time is advancing."""
        return self.settings.playing


class ArmRecord(NamedTuple):
    """Full-resolution recorded samples of one controller, for the download.

    Attributes:
        name: "fltve" or "conventional".
        q: q(t), shape (k, n).
        slack_upper: γ(t), shape (k, n), or None for the conventional controller.
        slack_lower: θ(t), shape (k, n), or None.
        actual: f(q(t)) on the tracked axes, shape (k, m).
        error: ‖f(q(t)) − l_d(t)‖, shape (k,).
        steps: Steps taken since t₀.
        max_violation: Run max of the limit violation over every step (radians).
        max_drift: Run max of |Σq − Σq(t₀)| over every step (radians).
        failure: Why the controller is paused, or None.
        config: The equivalent headless settings (h = λι, width, posture, ...).
    """

    name: str
    q: np.ndarray
    slack_upper: np.ndarray | None
    slack_lower: np.ndarray | None
    actual: np.ndarray
    error: np.ndarray
    steps: int
    max_violation: float
    max_drift: float
    failure: str | None
    config: RunConfig


class RecordedRun(NamedTuple):
    """What "Download run" writes: the recorded window of both controllers and the settings.

    Attributes:
        settings: The settings in force.
        steps: Steps of the simulation clock since t₀.
        stepping_s: Wall time spent stepping both controllers since t₀, seconds.
        robot_name: The robot's name.
        path_scale: Size of the path relative to the paper's.
        q0: q(t₀), radians.
        time: Sample times, shape (k,), seconds (every ``max(ι, 0.01 s)``).
        desired: l_d(t) on the tracked axes, shape (k, m).
        lower: q⁻, shape (n,).
        upper: q⁺, shape (n,).
        arms: (FLTVE, conventional) records.
    """

    settings: LabSettings
    steps: int
    stepping_s: float
    robot_name: str
    path_scale: float
    q0: np.ndarray
    time: np.ndarray
    desired: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    arms: tuple[ArmRecord, ...]
