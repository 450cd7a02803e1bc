"""Live uPlot charts, every running controller on the same axes (FLTVE solid blue, the
conventional (19) dashed purple, QP IK dotted cyan): log₁₀ error, joints vs band q±(t), the
layer-4 quantity (Σq, or the locked joint, or the coupled difference); and, in a second tab,
the limit activity (:mod:`fltve_lab.lab.slack`).

All are drawn from the snapshot's decimated history (at most a few hundred points per
series), so one refresh costs the same whatever ι is. A snapshot with another robot (the
robot dropdown) changes the series and the joint selector; moving bands are drawn as they move.
"""

from __future__ import annotations

import threading

import numpy as np
import viser

from fltve_lab.lab.arms import ARM_LABELS
from fltve_lab.lab.charts import StripChart, axis
from fltve_lab.lab.arm_meshes import series_style
from fltve_lab.lab.slack import SlackPlots
from fltve_lab.lab.snapshot import LabSnapshot, TaskView

__all__ = ["LabPlots", "ALL_JOINTS", "ERROR_FLOOR", "log_error", "normalised_joints", "task_title", "joint_choices",
           "joint_index"]

ALL_JOINTS = "all joints (normalised)"
"""Joint-plot choice showing every joint as s = (2q − q⁺ − q⁻)/(q⁺ − q⁻): the band is [−1, 1]."""

ERROR_FLOOR = 1e-16
"""Errors are drawn no lower than this (a log axis cannot show 0; doubles stop near 1e-16 m)."""

_CLIP = 3.0  # normalised joints are clipped to ±3 so a diverged arm does not flatten the rest

SHORT = {"fltve": "FLTVE", "conventional": "conventional", "qp": "QP IK"}


def log_error(error: np.ndarray) -> np.ndarray:
    """log₁₀ e, floored at :data:`ERROR_FLOOR`.

    The chart plots log₁₀ e on a linear axis rather than e on uPlot's log axis: viser can only
    pass JSON options, and uPlot's default tick labels on a log axis print 1e-9 as "0".
    """
    return np.log10(np.maximum(error, ERROR_FLOOR))


def normalised_joints(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """s = (2q − q⁺ − q⁻)/(q⁺ − q⁻), so −1 and +1 are the limits (k × n in, k × n out; the
    bounds may be (n,) or, for a moving band, one row per sample)."""
    return (2 * q - upper - lower) / (upper - lower)


def task_title(task: TaskView, planar: bool) -> str:
    """Title of the third chart: the quantity w·q layer 4 holds, named honestly.

    Σq is the last link's absolute angle only for a planar arm; for a spatial arm it is just
    the quantity the posture task keeps constant.
    """
    if task.name == "posture":
        return "Joint sum Σq (last link's angle)" if planar else "Σq (layer-4 quantity)"
    if task.name == "none":
        return "Joint sum Σq (last link's angle), no task" if planar else "Σq (no layer-4 task)"
    return f"{task.quantity} (layer-4 task {task.name}: held constant)"


def joint_choices(joint_names: tuple[str, ...]) -> tuple[str, ...]:
    """Options of the "Joints shown" selector: all (normalised), then each joint."""
    return (ALL_JOINTS, *[f"q{i + 1} ({name})" for i, name in enumerate(joint_names)])


def joint_index(choice: str, choices: tuple[str, ...]) -> int | None:
    """The joint (0-based) a "Joints shown" ``choice`` among ``choices`` names; None for all joints.

    A choice that is not (or no longer) an option shows all joints: the charts, status and
    readouts are pushed in one frame, so one bad value must never stop the frame.
    """
    if choice == ALL_JOINTS or choice not in choices:
        return None
    return choices.index(choice) - 1


class LabPlots:
    """The three charts and the joint selector; call :meth:`update` with each snapshot.

    Args:
        server: The viser server (charts are added to the current GUI container).
        joint_names: Joint labels for the selector, in the order of q (of the first snapshot).
        snapshot: The first snapshot.
        planar: Whether Σq is the last link's angle (a planar arm) or just the joint sum; later
            snapshots say it themselves (``snapshot.robot.planar``).
        panel: The panel holding the current tab; if given, a second tab "Limits & slack"
            with :class:`~fltve_lab.lab.slack.SlackPlots` is added to it.
    """

    def __init__(self, server: viser.ViserServer, joint_names: tuple[str, ...], snapshot: LabSnapshot,
                 planar: bool = True, panel=None):
        self._n = len(joint_names)
        self._robot = snapshot.robot.robot
        self._planar = planar
        self._title_key = (snapshot.task.name, planar)
        self._show_baseline = True
        self._names = tuple(view.name for view in snapshot.arms)
        self._choice = ALL_JOINTS
        self._lock = threading.Lock()
        self._wanted = (self._choice, self._show_baseline)
        choices = joint_choices(joint_names)
        self._choices = choices
        empty = (np.array([snapshot.time]), *(np.ones(1) for _ in snapshot.arms))  # one series per arm
        self.error = StripChart(
            server.gui,
            empty,
            self._pair_series(),
            title="Tracking error, log₁₀ e (e in m)",
            axes=(axis("t (s)", 40), axis("log₁₀ ‖f(q) − l_d‖", 64)),
            height=175,
        )
        self.joint_selector = server.gui.add_dropdown("Joints shown", choices, initial_value=ALL_JOINTS,
                                                      hint="All joints normalised to their band (±1 = limits), or one joint in radians")
        self.joints = StripChart(
            server.gui,
            self._joint_data(snapshot),
            self._joint_series(),
            title="Joints against their limits",
            axes=(axis("t (s)", 40), axis("s = (2q − q⁺ − q⁻)/(q⁺ − q⁻)", 64)),
            legend={"show": False},
            height=190,
        )
        self.joint_sum = StripChart(
            server.gui,
            empty,
            self._pair_series(),
            title=task_title(snapshot.task, planar),
            axes=(axis("t (s)", 40), axis(f"{snapshot.task.quantity} (rad)", 64)),
            height=165,
        )
        self.joint_caption = server.gui.add_markdown(self._caption())
        self.slack: SlackPlots | None = None
        if panel is not None:
            with panel.add_tab("Limits & slack", viser.Icon.RULER_MEASURE):
                self.slack = SlackPlots(server, snapshot)

        @self.joint_selector.on_update
        def _(_: viser.GuiEvent) -> None:
            # Only the display thread writes to the charts; a callback just leaves a wish.
            choice = self.joint_selector.value
            with self._lock:
                if choice in self._choices:  # else a stale or forged value: keep what is shown
                    self._wanted = (choice, self._wanted[1])

        self._last = snapshot
        self.update(snapshot)

    def _pair_series(self) -> tuple[dict, ...]:
        """t, then one series per running controller (FLTVE first)."""
        return ({"label": "t (s)"},
                *({"label": ARM_LABELS[name], **series_style(name, 2, show=self._show_baseline)} for name in self._names))

    def _joint_index(self) -> int | None:
        return joint_index(self._choice, self._choices)

    def _joint_series(self) -> tuple[dict, ...]:
        band = {"stroke": "rgba(200, 30, 30, 0.8)", "width": 1.5, "dash": [3, 3]}
        show = self._show_baseline
        if self._joint_index() is None:
            lines = [{"label": f"q{i + 1} {SHORT[name]}", **series_style(name, 1.5 if name == "fltve" else 1.2,
                                                                    0.9 if name == "fltve" else 0.8, show)}
                     for name in self._names for i in range(self._n)]
            limits = [{**band, "label": "−1 (q⁻)"}, {**band, "label": "+1 (q⁺)"}]
        else:
            i = self._joint_index() + 1
            lines = [{"label": f"q{i} {SHORT[name]} (rad)", **series_style(name, 2, show=show)} for name in self._names]
            limits = [{**band, "label": f"q{i}⁻"}, {**band, "label": f"q{i}⁺"}]
        return ({"label": "t (s)"}, *limits, *lines)

    def _joint_data(self, snapshot: LabSnapshot) -> tuple[np.ndarray, ...]:
        history = snapshot.history
        if history.time.size:
            t, band_lower, band_upper = history.time, history.lower, history.upper
            qs = [arm.q for arm in history.arms]
        else:
            t, band_lower, band_upper = np.array([snapshot.time]), snapshot.lower[None], snapshot.upper[None]
            qs = [view.q[None] for view in snapshot.arms]
        ones = np.ones_like(t)
        joint = self._joint_index()
        if joint is None:
            lower, upper = -ones, ones
            columns = [np.clip(normalised_joints(q, band_lower, band_upper), -_CLIP, _CLIP) for q in qs]
            series = [c[:, i] for c in columns for i in range(self._n)]
        else:  # radians, between q⁻(t) and q⁺(t) as they move
            lower, upper = band_lower[:, joint], band_upper[:, joint]
            series = [q[:, joint] for q in qs]
        return (t, lower, upper, *series)

    def _caption(self) -> str:
        if self._joint_index() is None:
            kinds = {"conventional": "dashed purple: conventional (19)", "qp": "dotted cyan: QP IK (pink)"}
            baselines = "; ".join(kinds[name] for name in self._names[1:])
            return (f"<small>Solid blue: FLTVE (18); {baselines}; "
                    "red dashes ±1: the limits q⁻, q⁺. A line outside ±1 is a joint outside its band.</small>")
        return "<small>Joint angle in radians between its limits q⁻(t), q⁺(t) (red dashes; they move for a shrinking or oscillating band).</small>"

    def _restyle(self) -> None:
        all_joints = self._joint_index() is None
        self.joints.restyle(series=self._joint_series(), legend={"show": not all_joints},
                            axes=(axis("t (s)", 40),
                                  axis("s = (2q − q⁺ − q⁻)/(q⁺ − q⁻)" if all_joints else "q (rad)", 64)))
        self.joints.push(self._joint_data(self._last))
        self.joint_caption.content = self._caption()
        self.error.restyle(series=self._pair_series())
        self.joint_sum.restyle(series=self._pair_series())

    def set_baseline_visible(self, visible: bool) -> None:
        """Show or hide the baseline series in every chart (applied at the next update)."""
        with self._lock:
            self._wanted = (self._wanted[0], bool(visible))

    @property
    def wanted(self) -> tuple[str, bool]:
        """(joint choice, baseline shown) as the page last asked, applied at the next update."""
        return self._wanted

    def _switch_robot(self, snapshot: LabSnapshot) -> None:
        """A new robot: new joint count, selector options and titles (display thread)."""
        view = snapshot.robot
        self._robot, self._n, self._planar = view.robot, view.n, view.planar
        self._choices = joint_choices(view.joint_names)
        with self._lock:
            self._wanted = (ALL_JOINTS, self._wanted[1])
        self.joint_selector.options = self._choices
        self.joint_selector.value = ALL_JOINTS
        self._choice = ALL_JOINTS
        self._last = snapshot
        self._restyle()

    def update(self, snapshot: LabSnapshot) -> None:
        """Push the snapshot's history to the charts (call inside ``server.atomic()``)."""
        self._last = snapshot
        if snapshot.robot.robot is not self._robot:
            self._names = tuple(view.name for view in snapshot.arms)
            self._switch_robot(snapshot)
        elif tuple(view.name for view in snapshot.arms) != self._names:  # another baseline
            self._names = tuple(view.name for view in snapshot.arms)
            self._restyle()
        with self._lock:
            wanted = self._wanted
        if wanted != (self._choice, self._show_baseline):
            self._choice, self._show_baseline = wanted
            self._restyle()
            if self.slack is not None:
                self.slack.set_baseline_visible(self._show_baseline)
        title_key = (snapshot.task.name, snapshot.robot.planar)
        if title_key != self._title_key:
            self._title_key = title_key
            self.joint_sum.restyle(title=task_title(snapshot.task, snapshot.robot.planar),
                                   axes=(axis("t (s)", 40), axis(f"{snapshot.task.quantity} (rad)", 64)))
        if self.slack is not None:
            self.slack.update(snapshot)
        history = snapshot.history
        if history.time.size == 0:  # just restarted: the state at t, not the last run's curves
            t = np.array([snapshot.time])
            errors = [np.array([view.error]) for view in snapshot.arms]
            values = [np.array([float(snapshot.task.weights @ view.q)]) for view in snapshot.arms]
            self.error.push((t, *(log_error(error) for error in errors)))
            self.joints.push(self._joint_data(snapshot))
            self.joint_sum.push((t, *values))
            return
        t = history.time
        self.error.push((t, *(log_error(arm.error) for arm in history.arms)))
        self.joints.push(self._joint_data(snapshot))
        self.joint_sum.push((t, *(arm.task_value for arm in history.arms)))
