"""Live constraint activity: which joint limit is active, and when (tab "Limits & slack").

FLTVE's layers 2 and 3 turn the limits into equations with slacks γ, θ:
q − q⁺ + γ∘γ = 0 and θ∘θ − q + q⁻ = 0, so once they have converged γ² = q⁺ − q and
θ² = q − q⁻: the squared slack *is* the margin to that limit, and a slack near 0 marks the
active limit. The tab shows the margin to the nearer limit of every FLTVE joint over time, and
each baseline's worst joint (the conventional (19), QP IK), on one chart, and a per-joint table
of both margins next to θ², γ².
Everything is read from published snapshots; nothing here computes the controller.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import viser

from fltve_lab.lab.arm_meshes import series_style
from fltve_lab.lab.arms import ARM_LABELS
from fltve_lab.lab.charts import StripChart, axis
from fltve_lab.lab.snapshot import ArmView, LabSnapshot

__all__ = ["JointActivity", "limit_activity", "activity_table", "nearest_margin_deg", "SlackPlots"]

_MARKS = {"at_limit": "#e67e00", "beyond": "#c81e1e"}  # darker than the scene's marks: text on white


class JointActivity(NamedTuple):
    """One joint's distance to its limits at the snapshot's step.

    Attributes:
        joint: 1-based joint number.
        lower_margin: q − q⁻, radians (< 0: below the lower limit).
        upper_margin: q⁺ − q, radians (< 0: above the upper limit).
        theta_sq: θ², radians (FLTVE; → q − q⁻), or NaN for the conventional controller.
        gamma_sq: γ², radians (FLTVE; → q⁺ − q), or NaN.
        nearer: "q⁻" or "q⁺", the limit with the smaller margin.
        active: Whether that limit is within the marker tolerance (or beyond), as in the scene.
        beyond: Whether the joint is outside its band.
    """

    joint: int
    lower_margin: float
    upper_margin: float
    theta_sq: float
    gamma_sq: float
    nearer: str
    active: bool
    beyond: bool


def limit_activity(arm: ArmView) -> list[JointActivity]:
    """Per-joint margins, squared slacks and the active limit of one controller."""
    n = arm.q.size
    gamma = arm.slack_upper if arm.slack_upper is not None else np.full(n, np.nan)
    theta = arm.slack_lower if arm.slack_lower is not None else np.full(n, np.nan)
    return [
        JointActivity(
            joint=i + 1,
            lower_margin=float(arm.margin_lower[i]),
            upper_margin=float(arm.margin_upper[i]),
            theta_sq=float(theta[i] ** 2),
            gamma_sq=float(gamma[i] ** 2),
            nearer="q⁻" if arm.margin_lower[i] < arm.margin_upper[i] else "q⁺",
            active=bool(arm.at_limit[i]),
            beyond=bool(arm.beyond[i]),
        )
        for i in range(n)
    ]


def _deg(value: float) -> str:
    return f"{math.degrees(value):.2f}" if math.isfinite(value) else "–"


def _mark(text: str, row: JointActivity, which: str) -> str:
    """Bold for the nearer limit; orange when it is active, red when the joint is beyond it."""
    if row.nearer != which:
        return text
    if row.beyond:
        return f'<span style="color:{_MARKS["beyond"]}"><b>{text}</b></span>'
    if row.active:
        return f'<span style="color:{_MARKS["at_limit"]}"><b>{text}</b></span>'
    return f"**{text}**"


def activity_table(snapshot: LabSnapshot) -> str:
    """Markdown: FLTVE's per-joint margins (degrees) and squared slacks, the active limit
    highlighted, then each baseline's worst joint."""
    rows = limit_activity(snapshot.arms[0])
    lines = ["| joint | q − q⁻ (°) | θ² (°) | q⁺ − q (°) | γ² (°) |", "|:--|--:|--:|--:|--:|"]
    for row in rows:
        lines.append(
            f"| q{row.joint} | {_mark(_deg(row.lower_margin), row, 'q⁻')} | {_deg(row.theta_sq)} "
            f"| {_mark(_deg(row.upper_margin), row, 'q⁺')} | {_deg(row.gamma_sq)} |"
        )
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


def nearest_margin_deg(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """min(q⁺ − q, q − q⁻) in degrees, element-wise (k × n): < 0 means outside the band."""
    return np.degrees(np.minimum(upper - q, q - lower))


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
        zero = {"label": "0 (limit)", "stroke": "rgba(200, 30, 30, 0.8)", "width": 1.5, "dash": [3, 3]}
        return ({"label": "t (s)"}, zero, *fltve, *baselines)

    def _data(self, snapshot: LabSnapshot) -> tuple[np.ndarray, ...]:
        history = snapshot.history
        if history.time.size == 0:
            t = np.array([snapshot.time])
            margins = [nearest_margin_deg(view.q[None], snapshot.lower, snapshot.upper) for view in snapshot.arms]
        else:
            t = history.time
            margins = [nearest_margin_deg(arm.q, history.lower, history.upper) for arm in history.arms]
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
