"""Live uPlot charts, every running controller on the same axes (FLTVE solid blue, the
conventional (19) dashed purple, QP IK dotted cyan): log₁₀ error, joints vs band q±(t), the
layer-4 quantity (Σq, or the locked joint, or the coupled difference); and, in a second tab
"Limits & slack", the limit activity (:class:`SlackPlots`); each a :class:`StripChart`, whose x
window always covers its data.

All are drawn from the snapshot's decimated history (at most a few hundred points per
series), so one refresh costs the same whatever ι is. A snapshot with another robot (the
robot dropdown) changes the series and the joint selector; moving bands are drawn as they move.

The limit activity: FLTVE's layers 2 and 3 turn the limits into equations with slacks γ, θ:
q − q⁺ + γ∘γ = 0 and θ∘θ − q + q⁻ = 0, so once they have converged γ² = q⁺ − q and
θ² = q − q⁻: the squared slack *is* the margin to that limit, and a slack near 0 marks the
active limit. The second tab shows the margin to the nearer limit of every FLTVE joint over
time, and each baseline's worst joint (the conventional (19), QP IK), on one chart, and a
per-joint table of both margins next to θ², γ². Everything is read from published snapshots;
nothing here computes a controller.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import viser

from fltve_lab.lab.arm_meshes import series_style
from fltve_lab.lab.snapshot import ARM_LABELS, ArmHistory, History, LabSnapshot, TaskView

__all__ = ["LabPlots", "SlackPlots", "StripChart", "window_step", "x_window", "axis", "TICK_FONT", "LABEL_FONT",
           "ALL_JOINTS", "ERROR_FLOOR", "log_error", "normalised_joints", "task_title", "joint_choices", "joint_index",
           "shown_history", "activity_table"]

TICK_FONT = "13px system-ui, sans-serif"
"""Tick labels (uPlot's default is 10–11 px, unreadable from the back of a room)."""

LABEL_FONT = "600 14px system-ui, sans-serif"  # axis titles


def axis(label: str, size: int, label_size: int = 20) -> dict:
    """A uPlot axis with readable fonts (``size``: its thickness in px)."""
    return {"label": label, "size": size, "labelSize": label_size, "font": TICK_FONT, "labelFont": LABEL_FONT}


def window_step(span: float) -> float:
    """Granularity (s) of the x window for data spanning ``span`` seconds: about a tenth."""
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0):
        if span <= 10.0 * step:
            return step
    return 10.0 ** math.ceil(math.log10(span / 10.0))


def x_window(first: float, last: float) -> tuple[float, float]:
    """[lo, hi] ⊇ [first, last]: both ends rounded outwards to a multiple of the step.

    >>> x_window(52.3, 112.3)
    (50.0, 120.0)
    >>> x_window(0.0, 0.0)
    (0.0, 1.0)
    """
    step = window_step(max(last - first, 0.0))
    lo = step * math.floor(first / step)
    hi = step * math.ceil(last / step)
    if hi <= lo:
        hi = lo + step
    return float(lo), float(hi)


class StripChart:
    """A viser uPlot element that is only ever given data (``push``) or a new look (``restyle``),
    whose x window always covers its data.

    Why: viser 1.1's uPlot component keeps the x window *relative* to the data's extent across
    pushes (``xScaleState`` in ``UplotComponent.tsx``) and re-applies it in a React effect. A
    chart in a hidden tab has width 0; the effect's ``setScale`` then commits a degenerate
    window, which the next push carries over as a relative window: after a tab switch every
    chart showed a 1-s window ([8.3, 9.3] while its data spanned [52, 112]), and after a restart
    to t = 0 windows drifted to negative times. The effect does nothing for an x scale with an
    explicit range (``auto`` false), so every chart here is given one: the data's extent rounded
    outwards to a whole :func:`window_step`. The window therefore changes only when the data
    crosses a step (every 5–10 simulated seconds, not every push); viser rebuilds the chart then
    (a new ``scales`` prop), and its init hook pins the new window. Between two changes uPlot
    redraws the new data inside the fixed window, and a user's drag-zoom lasts until the next
    step (a double click returns to the window).

    Args:
        gui: Where to add it (a ``GuiApi``: server-wide or one client's).
        data: First data (x first, ascending).
        series: uPlot series options.
        **props: Any other ``add_uplot`` argument (title, axes, legend, height); ``scales``
            is owned here (an explicit x range).
    """

    def __init__(self, gui: Any, data: tuple[np.ndarray, ...], series: tuple[dict, ...], **props):
        self._window = self._window_of(data)
        self.handle = gui.add_uplot(data, series, scales=self._scales(self._window), **props)

    @staticmethod
    def _window_of(data: tuple[np.ndarray, ...]) -> tuple[float, float]:
        x = np.asarray(data[0], dtype=float)
        if x.size == 0:
            return (0.0, 1.0)
        return x_window(float(x[0]), float(x[-1]))

    @staticmethod
    def _scales(window: tuple[float, float]) -> dict:
        return {"x": {"time": False, "range": [window[0], window[1]]}}

    def __getattr__(self, name: str) -> Any:
        """Read-only access to the uPlot handle's props (``series``, ``title``, ``data`` …)."""
        if name == "handle":
            raise AttributeError(name)
        return getattr(self.handle, name)

    @property
    def window(self) -> tuple[float, float]:
        """The x range the chart shows (s)."""
        return self._window

    def push(self, data: tuple[np.ndarray, ...]) -> None:
        """New data; the window moves (and viser rebuilds the chart) only when it must."""
        window = self._window_of(data)
        if window != self._window:
            self._window = window
            self.handle.scales = self._scales(window)
        self.handle.data = data

    def restyle(self, **props) -> None:
        """Assign series / axes / legend / title (each only if it differs)."""
        for name, value in props.items():
            if getattr(self.handle, name) != value:
                setattr(self.handle, name, value)


ALL_JOINTS = "all joints (normalised)"
"""Joint-plot choice showing every joint as s = (2q − q⁺ − q⁻)/(q⁺ − q⁻): the band is [−1, 1]."""

ERROR_FLOOR = 1e-16
"""Errors are drawn no lower than this (a log axis cannot show 0; doubles stop near 1e-16 m)."""

_CLIP = 3.0  # normalised joints are clipped to ±3 so a diverged arm does not flatten the rest

_LIMIT_LINE = {"stroke": "rgba(200, 30, 30, 0.8)", "width": 1.5, "dash": [3, 3]}  # a limit's red dashes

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


def shown_history(snapshot: LabSnapshot) -> History:
    """The snapshot's history, or, just after a restart (nothing recorded yet), the state at t as
    its one sample: the charts then show where each arm is, not the last run's curves."""
    if snapshot.history.time.size:
        return snapshot.history
    arms = tuple(ArmHistory(q=view.q[None], ee=view.link_points[-1:], error=np.array([view.error]),
                            task_value=np.array([float(snapshot.task.weights @ view.q)]))
                 for view in snapshot.arms)
    return History(time=np.array([snapshot.time]), desired=snapshot.target_scene[None], lower=snapshot.lower[None],
                   upper=snapshot.upper[None], arms=arms)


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
        snapshot: The first snapshot (its robot's joints name the selector's choices).
        panel: The panel holding the current tab; if given, a second tab "Limits & slack"
            with :class:`SlackPlots` is added to it.
    """

    def __init__(self, server: viser.ViserServer, snapshot: LabSnapshot, panel=None):
        self._n = snapshot.robot.n
        self._robot = snapshot.robot.robot
        planar = snapshot.robot.planar
        self._title_key = (snapshot.task.name, planar)
        self._show_baseline = True
        self._names = tuple(view.name for view in snapshot.arms)
        self._choice = ALL_JOINTS
        self._lock = threading.Lock()
        self._wanted = (self._choice, self._show_baseline)
        self._choices = joint_choices(tuple(snapshot.robot.joint_names))
        empty = (np.array([snapshot.time]), *(np.ones(1) for _ in snapshot.arms))  # one series per arm
        self.error = StripChart(
            server.gui,
            empty,
            self._pair_series(),
            title="Tracking error, log₁₀ e (e in m)",
            axes=(axis("t (s)", 40), axis("log₁₀ ‖f(q) − l_d‖", 64)),
            height=175,
        )
        self.joint_selector = server.gui.add_dropdown("Joints shown", self._choices, initial_value=ALL_JOINTS,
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
        show = self._show_baseline
        if self._joint_index() is None:
            lines = [{"label": f"q{i + 1} {SHORT[name]}", **series_style(name, 1.5 if name == "fltve" else 1.2,
                                                                    0.9 if name == "fltve" else 0.8, show)}
                     for name in self._names for i in range(self._n)]
            limits = [{**_LIMIT_LINE, "label": "−1 (q⁻)"}, {**_LIMIT_LINE, "label": "+1 (q⁺)"}]
        else:
            i = self._joint_index() + 1
            lines = [{"label": f"q{i} {SHORT[name]} (rad)", **series_style(name, 2, show=show)} for name in self._names]
            limits = [{**_LIMIT_LINE, "label": f"q{i}⁻"}, {**_LIMIT_LINE, "label": f"q{i}⁺"}]
        return ({"label": "t (s)"}, *limits, *lines)

    def _joint_data(self, snapshot: LabSnapshot) -> tuple[np.ndarray, ...]:
        history = shown_history(snapshot)
        qs = [arm.q for arm in history.arms]
        joint = self._joint_index()
        if joint is None:
            ones = np.ones_like(history.time)
            lower, upper = -ones, ones
            columns = [np.clip(normalised_joints(q, history.lower, history.upper), -_CLIP, _CLIP) for q in qs]
            series = [c[:, i] for c in columns for i in range(self._n)]
        else:  # radians, between q⁻(t) and q⁺(t) as they move
            lower, upper = history.lower[:, joint], history.upper[:, joint]
            series = [q[:, joint] for q in qs]
        return (history.time, lower, upper, *series)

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
        self._robot, self._n = view.robot, view.n
        self._choices = joint_choices(view.joint_names)
        with self._lock:
            self._wanted = (ALL_JOINTS, self._wanted[1])
        self.joint_selector.options = self._choices
        self.joint_selector.value = ALL_JOINTS
        self._choice = ALL_JOINTS
        self._restyle()

    def update(self, snapshot: LabSnapshot) -> None:
        """Push the snapshot's history to the charts (call inside ``server.atomic()``)."""
        self._last = snapshot
        names, self._names = self._names, tuple(view.name for view in snapshot.arms)
        if snapshot.robot.robot is not self._robot:
            self._switch_robot(snapshot)
        elif self._names != names:  # another baseline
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
        history = shown_history(snapshot)
        self.error.push((history.time, *(log_error(arm.error) for arm in history.arms)))
        self.joints.push(self._joint_data(snapshot))
        self.joint_sum.push((history.time, *(arm.task_value for arm in history.arms)))


_MARKS = {"at_limit": "#e67e00", "beyond": "#c81e1e"}  # darker than the scene's marks: text on white


def _deg(value: float) -> str:
    return f"{math.degrees(value):.2f}" if math.isfinite(value) else "–"


def activity_table(snapshot: LabSnapshot) -> str:
    """Markdown: FLTVE's per-joint margins q − q⁻, q⁺ − q (degrees) beside θ², γ² (→ those margins;
    "–" for a controller without slacks), the nearer limit bold: orange when it is active (within
    the scene's marker tolerance), red when the joint is beyond it; then each baseline's worst joint."""
    fltve = snapshot.arms[0]
    n = fltve.q.size
    gamma = fltve.slack_upper if fltve.slack_upper is not None else np.full(n, np.nan)
    theta = fltve.slack_lower if fltve.slack_lower is not None else np.full(n, np.nan)
    lines = ["| joint | q − q⁻ (°) | θ² (°) | q⁺ − q (°) | γ² (°) |", "|:--|--:|--:|--:|--:|"]
    for i in range(n):
        margins = [_deg(float(fltve.margin_lower[i])), _deg(float(fltve.margin_upper[i]))]
        nearer = 0 if fltve.margin_lower[i] < fltve.margin_upper[i] else 1
        colour = _MARKS["beyond"] if fltve.beyond[i] else _MARKS["at_limit"] if fltve.at_limit[i] else None
        text = margins[nearer]
        margins[nearer] = f'<span style="color:{colour}"><b>{text}</b></span>' if colour else f"**{text}**"
        lines.append(f"| q{i + 1} | {margins[0]} | {_deg(float(theta[i] ** 2))} | {margins[1]} "
                     f"| {_deg(float(gamma[i] ** 2))} |")
    baselines = []
    for arm in snapshot.arms[1:]:
        worst = int(np.argmax(-np.minimum(arm.margin_lower, arm.margin_upper)))
        nearest = min(arm.margin_lower[worst], arm.margin_upper[worst])
        state = "outside its band" if nearest < 0 else "inside"
        baselines.append(f" {ARM_LABELS[arm.name]}: nearest q{worst + 1}, {_deg(nearest)}° ({state}).")
    lines.append("")
    lines.append(f"<small>FLTVE (18); bold: the nearer limit, orange: active (within the scene's tolerance), "
                 f"red: beyond.{''.join(baselines)}</small>")
    return "\n".join(lines)


class SlackPlots:
    """The margin chart and the per-joint table; :meth:`update` with each snapshot.

    Args:
        server: The viser server (added to the current GUI container).
        snapshot: The first snapshot.
    """

    def __init__(self, server: viser.ViserServer, snapshot: LabSnapshot):
        self._n = snapshot.robot.n
        self._names = tuple(arm.name for arm in snapshot.arms)
        self._show_baseline = True
        self.chart = StripChart(
            server.gui,
            self._data(snapshot),
            self._series(),
            title="Margin to the nearer limit, min(q⁺ − q, q − q⁻) (°)",
            axes=(axis("t (s)", 40), axis("margin (°)", 64)),
            legend={"show": False},
            height=230,
        )
        self.caption = server.gui.add_markdown(
            "<small>Solid blue: each FLTVE joint; dashed purple / dotted cyan: the worst joint of the "
            "conventional (19) / QP IK baseline; "
            "red dashes: 0 = at a limit (below: outside the band). Once layers 2–3 have converged "
            "γ² = q⁺ − q and θ² = q − q⁻: a vanishing slack is an active limit.</small>"
        )
        self.table = server.gui.add_markdown(activity_table(snapshot))

    def _series(self) -> tuple[dict, ...]:
        fltve = [{"label": f"q{i + 1} FLTVE", **series_style("fltve", 1.5, 0.9)} for i in range(self._n)]
        baselines = [{"label": f"worst {ARM_LABELS[name]}", **series_style(name, 2, 0.9, self._show_baseline)}
                     for name in self._names[1:]]
        return ({"label": "t (s)"}, {"label": "0 (limit)", **_LIMIT_LINE}, *fltve, *baselines)

    def _data(self, snapshot: LabSnapshot) -> tuple[np.ndarray, ...]:
        history = shown_history(snapshot)
        t = history.time
        # min(q⁺ − q, q − q⁻) in degrees (k × n): < 0 means outside the band
        margins = [np.degrees(np.minimum(history.upper - arm.q, arm.q - history.lower)) for arm in history.arms]
        return (t, np.zeros_like(t), *[margins[0][:, i] for i in range(self._n)], *[m.min(axis=1) for m in margins[1:]])

    def set_baseline_visible(self, visible: bool) -> None:
        """Show or hide the baseline series (display thread only)."""
        self._show_baseline = bool(visible)
        self.chart.restyle(series=self._series())

    def update(self, snapshot: LabSnapshot) -> None:
        """Push the snapshot (call inside ``server.atomic()``); a new robot changes the series."""
        names = tuple(arm.name for arm in snapshot.arms)
        if snapshot.robot.n != self._n or names != self._names:
            self._n, self._names = snapshot.robot.n, names
            self.chart.restyle(series=self._series())
        self.chart.push(self._data(snapshot))
        self.table.content = activity_table(snapshot)
