"""The control panel: grouped controls with the paper's symbols and units, and the readouts.

Callbacks never touch a controller: each one submits new settings to the engine
(:meth:`~fltve_lab.lab.engine.LabEngine.update`), which applies them between steps. The
readouts are rewritten by the display thread from published snapshots (:meth:`LabGui.update`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable

import viser
from viser.infra._async_message_buffer import AsyncMessageBuffer

from fltve_lab.errors import FltveError
from fltve_lab.formulas import CONVENTIONAL, EDGE_MARGIN, EULER, FORMULAS
from fltve_lab.lab.advice import PRESETS, band_exit_advice, keep_h_lam
from fltve_lab.lab.beyond import FORMULA_LABELS, BeyondControls
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.inputs import ClientInputs, assign, on_client_update, show_in_force
from fltve_lab.lab.layout import LAYOUTS, SIDE_BY_SIDE
from fltve_lab.lab.scene import LEGEND
from fltve_lab.lab.security import HardeningError
from fltve_lab.lab.settings import DT_CHOICES, HOME_GAIN_MAX, TARGET_PATH, LabSettings
from fltve_lab.lab.snapshot import ARM_LABELS, EXPORT_NAME, REACH_FRACTION, LabSnapshot, export_zip

__all__ = ["LabGui", "PATH_LABELS", "BASELINE_LABELS", "LAM_RANGE", "WIDTH_RANGE_DEG", "SPEED_RANGE", "HOME_GAIN_RANGE",
           "h_status", "arm_state"]

PATH_LABELS = {"paper": "paper's path (as printed)", "circle": "circle (r = 0.5 m)",
               "curve3d": "3-D curve (spatial arms)", TARGET_PATH: "drag target (gizmo)"}

BASELINE_LABELS = {"conventional": "conventional (19)", "qp": "QP IK (pink)", "both": "both: (19) and QP IK"}
"""Page labels of :data:`fltve_lab.lab.settings.BASELINES` (same keys, tested)."""

LAM_RANGE = (0.5, 300.0, 0.5)
"""λ slider (min, max, step) in 1/s; h = λι is what the formulas see."""

WIDTH_RANGE_DEG = (1.0, 90.0, 1.0)
"""Limit half-width slider (min, max, step) in degrees: band q(t₀) ± width."""

SPEED_RANGE = (0.05, 4.0, 0.05)
"""Playback speed slider (min, max, step): simulated seconds per wall second."""

HOME_GAIN_RANGE = (0.0, HOME_GAIN_MAX, 0.01)
"""FLTVE's home gain slider (min, max, step) in 1/s: 0 is the paper's minimum-norm step."""

RUN_BUTTONS = ("Play", "Pause", "Step", "Reset")

HELP = (
    "**What a change does.** λ and the posture task apply at the next step "
    "(`controller.gain = λι`, `controller.task`); so do playback speed and the view. "
    "A new **ι**, **limit width**, **path** or **baseline** restarts every controller from q(t₀). "
    "**Baseline**: the paper's conventional (19) (purple ghost), QP-based IK on pink (cyan ghost: "
    "tracking as a cost, the band and the posture as hard constraints, one QP per step), or both. "
    "**Home gain c** (FLTVE, beyond the paper) pulls the self-motion toward q(t₀): on a periodic path "
    "the paper's step ends each period elsewhere (**cycle drift**) and loses its band after a few minutes. "
    "**Step** pauses and advances one sampling gap ι. A controller whose step fails "
    "(e.g. h beyond its stable range) pauses with the reason shown here; **Reset** recovers. "
    f"A dragged target is held within {REACH_FRACTION:g} × the arm's reach of its base. "
    "**Beyond the paper** (closed at first): other robots, layer-4 tasks, moving limits, "
    "FLTVE's formula, disturbances; the tab **Limits & slack** shows which limit is active."
)


def _dt_label(dt: float) -> str:
    return f"{dt:g}"


def h_status(settings: LabSettings) -> tuple[str, bool]:
    """A line about h = λι against the stable h range of the formula each controller runs
    (FLTVE: ``settings.formula``; the conventional controller: its own (19); QP IK: Euler's,
    a one-step method), and whether it warns."""
    h = settings.gain
    own = {"conventional": ("conventional (19)", CONVENTIONAL), "qp": ("QP IK (Euler step)", EULER)}
    runs = ((f"FLTVE with the {FORMULA_LABELS[settings.formula]} formula", FORMULAS[settings.formula]),
            *(own[name] for name in settings.algorithms[1:]))
    unstable = [f"{name} (h < {formula.stable_h_range[1]:.4f})" for name, formula in runs if not formula.is_stable_gain(h)]
    line = f"**h = λι = {settings.lam:g} × {settings.dt:g} = {h:.4g}**"
    if unstable:
        return f"{line}  \n{_red('outside the stable range')} of {' and '.join(unstable)}: expect divergence.", True
    edge = [(name, formula) for name, formula in runs if formula.near_edge(h)]
    if edge:
        name, formula = edge[0]
        high = formula.stable_h_range[1]
        return (f"{line}  \n{_red(f'within {EDGE_MARGIN:.0%} of the stable limit')} h < {high:.4f} of {name}: the "
                f"slowest error mode decays by only {1 - formula.spectral_radius(h):.1%} per step, so a long run may "
                f"leave the band or diverge late; keep h below {(1 - EDGE_MARGIN) * high:.4f}."), True
    fltve = FORMULAS[settings.formula]
    tag = "(18)" if settings.formula == "paper" else f"(FLTVE, {fltve.name})"
    tags = {"conventional": f"h < {CONVENTIONAL.stable_h_range[1]:.4f} (19)", "qp": f"h < {EULER.stable_h_range[1]:.0f} (QP IK)"}
    others = "".join(f", {tags[name]}" for name in settings.algorithms[1:])
    every = "both" if len(settings.algorithms) == 2 else "all"
    return f"{line}  \nstable for {every}: h < {fltve.stable_h_range[1]:.4f} {tag}{others}.", False


ALERT_LINES = 4
"""Height of the alert box in lines of small text. Fixed, whatever it says: an alert that
appeared above a control would push it from under the pointer (a λ drag moved ~200 px)."""

NO_PRESET = "(choose a preset)"


def alert_box(alerts: list[str]) -> str:
    """The alert area: always :data:`ALERT_LINES` lines tall, scrolling if it says more."""
    body = "<br>".join(_red("!") + " " + text for text in alerts) if alerts else "&nbsp;"
    tint = "background:#fff4f4;" if alerts else ""
    return (f'<div style="height:{ALERT_LINES * 1.3:.1f}em;overflow-y:auto;font-size:0.86em;line-height:1.3em;'
            f'{tint}">\n\n{body}\n\n</div>')


def fltve_label(settings: LabSettings) -> str:
    """FLTVE named by the formula it runs: (18), or the formula it was switched to."""
    return "FLTVE (18)" if settings.formula == "paper" else f"FLTVE, {FORMULA_LABELS[settings.formula]} formula"


def pace_line(playing: bool, speed: float, ratio: float) -> str:
    """"playing at ×4 real time (achieved ×3.98)": the asked speed and the sim/wall time kept."""
    if not playing:
        return "paused"
    if not math.isfinite(ratio):
        return f"playing at ×{speed:g} real time"
    return f"playing at ×{speed:g} real time (achieved ×{ratio * speed:.2f})"


def _header(snapshot: LabSnapshot) -> str:
    return f"**FLTVE lab** · {snapshot.robot.name}: {snapshot.robot.robot.description}"


def _red(text: str) -> str:
    return f'<span style="color:#c81e1e"><b>{text}</b></span>'


def _ms(value: float) -> str:
    return f"{value:.2f}" if math.isfinite(value) else "–"


def _margin(value: float) -> str:
    """max(q − q⁺, q⁻ − q) in degrees: negative inside the band, positive (red) outside."""
    degrees = math.degrees(value)
    # a band lost by 1e-7 rad must not read "+0.00° out": small values keep their digits
    text = f"{degrees:+.2f}°" if abs(degrees) >= 0.01 or degrees == 0 else f"{degrees:+.1e}°"
    return _red(text + " out") if value > 0 else text


def _cycle_drift(arm) -> str:
    """‖q(t_c) − q(t_c − P)‖_∞ of the last completed period, with the number of periods."""
    cycles, change = arm.cycles
    if cycles is None:
        return "– (no period)"
    if change is None:
        return "– (first period)"
    return f"{change:.1e} rad ({cycles} per.)"


def arm_state(arm, playing: bool) -> str:
    """A controller's state as the readout says it: "failed" in red after a failed step
    (it stays paused when the clock plays), else "paused" whenever the lab's clock is stopped
    (Pause, Step, a fresh start) and "running" only while it plays."""
    if arm.failure:
        return _red("failed")  # one short word: a wrapped cell would move every control below
    return "running" if playing else "paused"


def _arm_rows(snapshot: LabSnapshot) -> str:
    arms = snapshot.arms
    since = snapshot.task.since
    drift_name = f"{snapshot.task.quantity} drift since t = {since:.2f} s" if since > 0 else f"{snapshot.task.quantity} drift, run"
    rows = [
        ("error e", [f"{a.error:.2e} m" for a in arms]),
        ("margin now", [_margin(a.margin) for a in arms]),
        ("margin, run", [_margin(a.max_violation) for a in arms]),
        (drift_name, [f"{a.max_drift:.2e} rad" for a in arms]),
        ("cycle drift", [_cycle_drift(a) for a in arms]),
        ("state", [arm_state(a, snapshot.playing) for a in arms]),
    ]
    lines = ["| | " + " | ".join(fltve_label(snapshot.settings) if a.name == "fltve" else ARM_LABELS[a.name] for a in arms) + " |", "|:--|" + "--:|" * len(arms)]
    lines += [f"| {name} | " + " | ".join(values) + " |" for name, values in rows]
    return "\n".join(lines)


class LabGui:
    """Builds the control panel (on ``server``: the viser server or one tab) and keeps its
    readouts current.

    Args:
        on_baseline: Called with the "show baseline" checkbox's value.
        display_rate: Returns the measured display refresh rate (Hz) for the status line.
        inputs: The client-input checks (as :class:`~fltve_lab.lab.views.LabView`'s).
        on_layout: Called with the "Baseline arms" choice (:data:`~fltve_lab.lab.layout.LAYOUTS`).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        engine: LabEngine,
        on_baseline: Callable[[bool], None],
        display_rate: Callable[[], float],
        inputs: ClientInputs | None = None,
        on_layout: Callable[[str], None] | None = None,
    ):
        self._engine = engine
        self._inputs = inputs
        self._downloads = _OneDownloadPerClient()
        self._display_rate = display_rate
        self.refusal: str | None = None
        """Why the last change was refused (shown in the alert line), or None once one is accepted."""
        self.alerts: tuple[str, ...] = ()
        self._sync = threading.local()  # set while update() writes controls: their callbacks stay quiet
        settings = engine.settings
        snapshot = engine.latest
        gui = server.gui
        self.header = gui.add_markdown(_header(snapshot))
        with gui.add_folder("Run"):
            self.run_buttons = gui.add_button_group("Simulation", RUN_BUTTONS, hint="Play / Pause the clock, Step one ι, Reset to q(t₀)")
            self.speed = gui.add_slider("Speed (sim s / wall s)", *SPEED_RANGE[:2], SPEED_RANGE[2], settings.speed,
                                        hint="Playback speed: simulated seconds per wall-clock second")
            self.status = gui.add_markdown("")
            self.alert = gui.add_markdown(alert_box([]))
            self.readouts = gui.add_markdown("")
        with gui.add_folder("Controller · applies at once"):
            self.lam = gui.add_slider("λ (1/s)", *LAM_RANGE[:2], LAM_RANGE[2], settings.lam,
                                      hint="ZND gain λ; the discrete algorithms use h = λι")
            self.h_line = gui.add_markdown(h_status(settings)[0])
            self.home_gain = gui.add_slider("Home gain c (1/s)", *HOME_GAIN_RANGE[:2], HOME_GAIN_RANGE[2], settings.home_gain,
                                            hint="FLTVE only, beyond the paper: the solution of W ż = ν nearest a pull "
                                                 "ż_b = −c (q − q(t₀)) toward the start posture; 0 = the paper's "
                                                 "minimum-norm step, which drifts from period to period")
            self.posture = gui.add_checkbox("Posture task Σq̇ = 0 (layer 4)", settings.task_name == "posture",
                                            hint="Layer 4 of FLTVE (and QP IK's equality): A = [1 … 1], B = 0, d = 0 keeps the joint sum (last link's angle)")
        with gui.add_folder("Restarts from q(t₀)"):
            self.preset = gui.add_dropdown("Preset", (NO_PRESET, *PRESETS), initial_value=NO_PRESET,
                                           hint="Path, band and posture measured to keep FLTVE inside its band (planar arms)")
            self.dt = gui.add_dropdown("ι (sampling gap, s)", tuple(_dt_label(v) for v in DT_CHOICES),
                                       initial_value=_dt_label(settings.dt), hint="The paper uses 0.1, 0.01 and 0.001 s")
            self.keep_h = gui.add_checkbox("Keep h = λι when ι changes", True,
                                           hint="The paper varies ι at a fixed h = 0.1: λ follows as h/ι")
            self.width = gui.add_slider("Limit width ± (°)", *WIDTH_RANGE_DEG[:2], WIDTH_RANGE_DEG[2], settings.width_deg,
                                        hint="Joint band q(t₀) ± width; the paper uses 15° (π/12)")
            self.path = gui.add_dropdown("Path l_d(t)", tuple(PATH_LABELS.values()), initial_value=PATH_LABELS[settings.path],
                                         hint="Drag target: move the gizmo in the scene; its position is l_d(t)")
            self.baseline_choice = gui.add_dropdown(
                "Baseline", tuple(BASELINE_LABELS.values()), initial_value=BASELINE_LABELS[settings.baseline],
                hint="Next to FLTVE: the paper's conventional (19), QP-based IK on pink (band and posture as hard "
                     "constraints), or both; each its own ghost colour, plot lines and readouts")
        self.beyond = BeyondControls(server, settings, snapshot, self.submit, self._set_width, inputs)
        with gui.add_folder("View & data"):
            self.baseline = gui.add_checkbox("Show baseline(s)", True, hint="The baseline controllers' ghosts, traces and plot lines")
            self.layout = gui.add_dropdown("Baseline arms", LAYOUTS, initial_value=SIDE_BY_SIDE,
                                           hint="Side by side: each baseline stands beside FLTVE with its own path "
                                                "and target; overlay: the baselines' ghosts on top of FLTVE")
            gui.add_markdown(LEGEND)
            self.download = gui.add_button("Download run (CSV)", icon=viser.Icon.DOWNLOAD,
                                           hint="Zip of fltve.csv and one CSV per baseline (save_trace format) with the settings")
        gui.add_markdown(HELP)
        self._connect(on_baseline)
        if on_layout is not None:
            # an option the dropdown does not offer is refused by ClientInputs before this runs
            on_client_update(self._inputs, self.layout, lambda e, v: on_layout(str(v)))

    def submit(self, client: viser.ClientHandle | None = None, /, **changes) -> bool:
        """Send changes to the engine; False (and the reason in the page) if refused.

        A refusal is shown in the alert line and, to the client that sent it, as a
        notification; the display then puts every tab's control back to the value in force.
        """
        if getattr(self._sync, "active", False):
            return False  # update() is only bringing a control in line with the engine
        try:
            self._engine.update(**changes)
            self.refusal = None
            return True
        except FltveError as error:  # out-of-range input: say so in the page, change nothing
            self.refusal = str(error)
            if client is not None:
                client.add_notification("Not applied", str(error), color="red", auto_close_seconds=10.0)
            return False

    def _act(self, action: Callable[[], None]) -> None:
        """Run a Run button's engine command; a refusal (e.g. a lecture viewer's) is shown."""
        try:
            action()
        except FltveError as error:
            self.refusal = str(error)

    def _set_dt(self, client: viser.ClientHandle | None, dt: float) -> None:
        """A new ι; with "keep h", λ = h/ι so the formulas see the same h (the paper's way)."""
        keep = self._inputs.accepted(self.keep_h, self.keep_h.value) if self._inputs else self.keep_h.value
        if not keep:
            self.submit(client, dt=dt)
            return
        settings = self._engine.settings
        lam, clamped = keep_h_lam(settings.gain, dt, LAM_RANGE)
        if self.submit(client, dt=dt, lam=lam) and clamped and client is not None:
            client.add_notification("h not kept exactly", f"λ = h/ι = {settings.gain / dt:g} is off the λ slider "
                                    f"({LAM_RANGE[0]:g}–{LAM_RANGE[1]:g} in steps of {LAM_RANGE[2]:g}); λ = {lam:g} instead",
                                    color="yellow", auto_close_seconds=8.0)

    def _apply_preset(self, client: viser.ClientHandle | None, label: str) -> None:
        preset = PRESETS.get(label)
        if preset is not None:
            self.submit(client, **preset.changes())

    def _set_width(self, width_deg: float) -> None:
        self.width.value = width_deg  # its callback submits the same width: no second restart

    def _connect(self, on_baseline: Callable[[bool], None]) -> None:
        engine = self._engine
        actions = {"Play": engine.play, "Pause": engine.pause, "Step": engine.step, "Reset": engine.reset}
        labels = {label: key for key, label in PATH_LABELS.items()}
        baselines = {label: key for key, label in BASELINE_LABELS.items()}
        # Values reaching these callbacks from a client were checked against the control's
        # own options and range by ClientInputs; the engine's LabSettings checks them again.
        # Each callback gets the value the client sent (never the handle's, which the display
        # may have reset meanwhile); sliders apply once still (a drag applies on release).
        on_client_update(self._inputs, self.run_buttons, lambda e, v: self._act(actions[v]))
        on_client_update(self._inputs, self.speed, lambda e, v: self.submit(e.client, speed=float(v)), settle=True)
        on_client_update(self._inputs, self.lam, lambda e, v: self.submit(e.client, lam=float(v)), settle=True)
        on_client_update(self._inputs, self.home_gain, lambda e, v: self.submit(e.client, home_gain=float(v)), settle=True)
        on_client_update(self._inputs, self.posture, lambda e, v: self.submit(e.client, posture=bool(v), task=None))
        on_client_update(self._inputs, self.dt, lambda e, v: self._set_dt(e.client, float(v)))
        on_client_update(self._inputs, self.width, lambda e, v: self.submit(e.client, width_deg=float(v)), settle=True)
        on_client_update(self._inputs, self.path, lambda e, v: self.submit(e.client, path=labels[v]))
        on_client_update(self._inputs, self.preset, lambda e, v: self._apply_preset(e.client, v))
        on_client_update(self._inputs, self.keep_h, lambda e, v: None)
        # .get: a label that is no option (only possible without ClientInputs) reaches LabSettings
        # as itself and is refused there with the valid choices
        on_client_update(self._inputs, self.baseline_choice,
                         lambda e, v: self.submit(e.client, baseline=baselines.get(v, v)))
        on_client_update(self._inputs, self.baseline, lambda e, v: on_baseline(bool(v)))

        @self.download.on_click
        def _(event: viser.GuiEvent) -> None:
            client = event.client
            if client is None:
                return
            if not self._downloads.begin(client):
                client.add_notification("Download", "the previous download is still on its way to this tab",
                                        color="yellow", auto_close_seconds=5.0)
                return
            try:
                run = engine.request_export().result(timeout=10.0)
                if run.empty:  # nothing recorded yet (no step since the last restart)
                    client.add_notification("Download", "nothing recorded yet: press Play or Step first",
                                            color="yellow", auto_close_seconds=5.0)
                    return
                client.send_file_download(EXPORT_NAME, export_zip(run), save_immediately=True)
            finally:
                self._downloads.sent(client)

    def update(self, snapshot: LabSnapshot, full: bool = True, notes: tuple[str | None, ...] = ()) -> None:
        """Rewrite status, alerts and readouts from ``snapshot`` (display thread only).

        Args:
            full: False: the status line only (a display frame between two refreshes of the
                panel, see :data:`~fltve_lab.lab.views.SLOW_PERIOD_S`); True: also alerts,
                readouts, h line and the controls following the engine.
            notes: The page's own alerts (a dragged target outside the band's region); None
                entries are skipped.
        """
        stats = snapshot.stats
        state = pace_line(snapshot.playing, snapshot.settings.speed, stats.ratio)
        assign(self.header, "content", _header(snapshot))  # the header follows a robot switch
        clamp = f" · target held at {REACH_FRACTION:g} × reach" if snapshot.target_clamped else ""
        # One short line per item, always four lines: a status that rewraps as its numbers
        # change would shift every control below it 25 times a second.
        self.status.content = (
            f"**t = {snapshot.time:.3f} s** · step k = {snapshot.step}  \n"
            f"{state}{clamp}  \n"
            f"<small>engine tick {_ms(stats.tick_median_ms)} ms (p95 {_ms(stats.tick_p95_ms)} ms)</small>  \n"
            f"<small>{stats.steps_per_s:.0f} steps/s · display {self._display_rate():.0f} Hz</small>"
        )
        if not full:
            return
        alerts = [arm.failure for arm in snapshot.arms if arm.failure]
        alerts += [arm.notice for arm in snapshot.arms if arm.notice]
        if stats.behind:
            alerts.append(f"**Behind real time**: ×{stats.ratio:.2f} of the requested speed "
                          f"({stats.steps_per_s:.0f} steps/s); {stats.dropped_s:.2f} s of simulated time skipped.")
        if snapshot.message:
            alerts.append(snapshot.message)
        if self.refusal:
            alerts.append(self.refusal)
        alerts += [note for note in notes if note]
        advice = band_exit_advice(snapshot, snapshot.settings)
        if advice:
            alerts.append(advice)
        self.alerts = tuple(alerts)  # what the alert box says (tests, embedding)
        assign(self.alert, "content", alert_box(alerts))
        assign(self.readouts, "content", _arm_rows(snapshot))
        mark = self._inputs.mark() if self._inputs is not None else None  # before reading the settings
        requested = self._engine.settings
        assign(self.h_line, "content", h_status(requested)[0])
        self._sync.active = True
        try:  # controls follow what the engine runs (a refused change, a task set elsewhere)
            for control, value in ((self.posture, requested.task_name == "posture"), (self.width, requested.width_deg),
                                   (self.lam, requested.lam), (self.speed, requested.speed),
                                   (self.dt, _dt_label(requested.dt)), (self.path, PATH_LABELS[requested.path]),
                                   (self.home_gain, requested.home_gain),
                                   (self.baseline_choice, BASELINE_LABELS[requested.baseline])):
                show_in_force(self._inputs, control, value, mark)
            self.beyond.update(snapshot, requested, mark)
        finally:
            self._sync.active = False


class _OneDownloadPerClient:
    """At most one download per client between its click and the client having read it.

    A client that clicks again (or a script that sends 200 clicks and never reads) is told
    to wait instead of queueing another zip in its outgoing buffer. "Read" is viser's own
    consumption cursor of that client's buffer (``generator_cursors``, viser 1.1): it passes
    the download's last message only once the bytes went to the socket.
    """

    def __init__(self):
        needed = {"generator_cursors", "message_counter"}
        if not needed <= {f.name for f in dataclasses.fields(AsyncMessageBuffer)}:
            raise HardeningError.viser_changed(f"changed its message buffer (no {sorted(needed)})",
                                               "bound downloads per client")
        self._lock = threading.Lock()
        self._last_message: dict[int, int] = {}  # client id -> id of its download's last message
        self._building: set[int] = set()

    @staticmethod
    def _buffer(client: viser.ClientHandle):
        return client._websock_connection.get_message_buffer()

    def begin(self, client: viser.ClientHandle) -> bool:
        """Whether ``client`` may start a download now (then it is in flight)."""
        client_id = client.client_id
        with self._lock:
            if client_id in self._building:
                return False
            last = self._last_message.get(client_id)
            if last is not None:
                # A client that has gone has no cursor: its buffer is released, start afresh.
                cursor = self._buffer(client).generator_cursors.get(client_id, last)
                if cursor < last:
                    return False
                del self._last_message[client_id]
            self._building.add(client_id)
            return True

    def sent(self, client: viser.ClientHandle) -> None:
        """The download's messages are queued: in flight until the client has read them."""
        with self._lock:
            self._building.discard(client.client_id)
            self._last_message[client.client_id] = self._buffer(client).message_counter - 1
