"""What one page shows of one lab: the scene, the control panel and the charts, pushed in frames.

A :class:`LabView` draws an engine's snapshots either for every tab (``target`` the
:class:`viser.ViserServer`: the lecture lab) or for one tab (a :class:`viser.ClientHandle`:
that tab's session, built with viser's per-client GUI and scene APIs, so nothing it shows is
seen by another tab). The display thread calls :meth:`LabView.push`; a view never steps
anything.

Each page also gets :data:`PAGE_SCRIPT`, for two gaps of viser 1.1.1's client (``Slider.tsx``,
``common.tsx``), which offers no label or aria hook: ``<label for=uuid>`` names dropdowns,
checkboxes and number inputs but not a slider (the ``id`` sits on Mantine's slider root, a
``<div>``; its thumb gets ``aria-label=""`` and the number box beside it no id), so a screen
reader announces "slider" with no name; and its Mantine tooltips close only when the pointer
leaves, so after a click the tooltip stays over the control (and over the dropdown the click
opened). The script goes through viser's own ``RunJavascriptMessage`` (how viser installs
plotly.js; same origin, so the page's Content-Security-Policy, which confines connections, is
untouched): it names every slider's thumb and number box from the visible label, hides tooltips
from a press until the pointer moves to another control, and darkens the control labels. It
depends on viser 1.1.1's DOM (label → slider root → thumb and number box in one row):
:func:`install_page_script` refuses another viser version loudly, and
``tests/browser/test_lecturer_view.py`` reads the names through Playwright's accessibility tree,
so a client that changes its DOM fails that test.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from collections import deque
from collections.abc import Callable

import viser
from viser import _messages

from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import LabGui
from fltve_lab.lab.plots import LabPlots
from fltve_lab.lab.scene import LabScene
from fltve_lab.lab.security import TESTED_VISER, HardeningError
from fltve_lab.lab.snapshot import LabSnapshot

__all__ = ["LabView", "PANEL_WIDTH", "PLOT_WIDTH", "SLOW_PERIOD_S", "SLOW_EVERY", "PAGE_SCRIPT", "install_page_script",
           "NUMBER_BOX_SUFFIX", "LABEL_COLOR"]

SLOW_PERIOD_S = 0.2
"""The slow layer of a page (charts, end-effector traces, readouts, alerts, the controls that
follow the engine) is redrawn at most every this many seconds (5 Hz); a display frame (the
arms, limit marks, target and the status line with t) every time. Measured per frame and
session (``benchmarks/frame_cost.py``, README "Capacity"): a slow refresh costs several
frames, a 60 s chart window moves by about a pixel in 200 ms, and numbers that change 25
times a second cannot be read anyway. A change the user made (a wish: the joint selector, the
baseline checkbox, a refused input), a restart and a paused snapshot redraw it at once."""

SLOW_EVERY = 3
"""... and at most every this many frames: when frames are fewer than 15 a second (a
saturated classroom), a slow refresh every frame would cost the frame rate most; this keeps
the slow layer's share of a frame bounded (it then refreshes at a third of the frame rate)."""

_SLOW_SLACK_S = 0.01  # a quarter of a 25-Hz frame: frames 40 ms apart make every fifth a slow one, not every sixth

PANEL_WIDTH = 320  # with the charts at 360: a 344-px 3-D view at 1024 × 768
PLOT_WIDTH = 360

NUMBER_BOX_SUFFIX = ", value"
"""A slider's number box is named "<label>, value" (the thumb: "<label>")."""

LABEL_COLOR = "#3b4147"
"""Control labels' colour (10.4:1 on white; viser's "dimmed" grey is 3.3:1)."""

PAGE_SCRIPT = r"""
(() => {
  if (window.__fltveLabPage) return;
  window.__fltveLabPage = { named: 0, unnamed: [] };
  const state = window.__fltveLabPage;
  // Name each slider (its thumb) and the number box beside it after the visible label.
  const nameControls = () => {
    let named = 0;
    const unnamed = [];
    for (const label of document.querySelectorAll("label[for]")) {
      const root = document.getElementById(label.htmlFor);
      if (!root) continue;
      const text = label.textContent.trim();
      const thumb = root.querySelector('[role="slider"]');
      if (!thumb) continue;  // a dropdown, checkbox or number input: <label for> names it
      if (thumb.getAttribute("aria-label") !== text) thumb.setAttribute("aria-label", text);
      const box = root.parentElement && root.parentElement.querySelector("input:not([type=hidden])");
      if (box) {
        const boxName = text + "__SUFFIX__";
        if (box.getAttribute("aria-label") !== boxName) box.setAttribute("aria-label", boxName);
      } else {
        unnamed.push(text);
      }
      named += 1;
    }
    state.named = named;
    if (unnamed.length && String(unnamed) !== String(state.unnamed)) {
      console.error("fltve-lab: the viser client's slider layout changed; no number box beside", unnamed);
    }
    state.unnamed = unnamed;
  };
  let queued = false;
  new MutationObserver(() => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => { queued = false; nameControls(); });
  }).observe(document.body, { childList: true, subtree: true });
  nameControls();

  // Tooltips: hidden from a press until the pointer enters another control.
  const style = document.createElement("style");
  // Control labels: viser draws them in Mantine's "dimmed" grey (#868e96, 3.3:1 on white, below
  // the 4.5:1 of WCAG AA for text this size); LABEL_COLOR reads from the back of a room.
  style.textContent = "html.fltve-pressed .mantine-Tooltip-tooltip { display: none !important; }\n"
    + "label[for] { color: __LABEL_COLOR__; }";
  document.head.appendChild(style);
  let pressed = null;
  const controlOf = (element) => {
    let node = element;
    for (let i = 0; node && i < 8; i += 1, node = node.parentElement) {
      if (node.querySelector && node.querySelector("label")) return node;
    }
    return element && element.parentElement ? element.parentElement.parentElement || element : element;
  };
  document.addEventListener("pointerdown", (event) => {
    pressed = controlOf(event.target);
    document.documentElement.classList.add("fltve-pressed");
  }, true);
  document.addEventListener("pointerover", (event) => {
    if (pressed && !pressed.contains(event.target) && !event.target.closest(".mantine-Tooltip-tooltip")) {
      pressed = null;
      document.documentElement.classList.remove("fltve-pressed");
    }
  }, true);
})();
""".replace("__SUFFIX__", NUMBER_BOX_SUFFIX).replace("__LABEL_COLOR__", LABEL_COLOR)
"""Runs once per page (a second copy returns at once); ``window.__fltveLabPage.named`` counts
the sliders it named (read by the browser test)."""


def install_page_script(target) -> None:
    """Send :data:`PAGE_SCRIPT` to one tab (a :class:`viser.ClientHandle`) or every tab (the
    :class:`viser.ViserServer`, whose message buffer hands it to tabs that connect later).

    Raises:
        HardeningError: A viser version the script was not written against, or one without
            ``RunJavascriptMessage(source)``: the names would silently be missing.
    """
    message = getattr(_messages, "RunJavascriptMessage", None)
    fields = [field.name for field in dataclasses.fields(message)] if message is not None else []
    interface = getattr(target.gui, "_websock_interface", None)
    if viser.__version__ not in TESTED_VISER or fields != ["source"] or not hasattr(interface, "queue_message"):
        raise HardeningError.viser_changed(
            "has another client DOM, RunJavascriptMessage(source) or GUI _websock_interface than the page script "
            "was written for", "name sliders and close tooltips (check fltve_lab/lab/views.py)")
    interface.queue_message(message(source=PAGE_SCRIPT))


class LabView:
    """The page of one lab for one tab (or for all tabs).

    Args:
        target: A tab (:class:`viser.ClientHandle`) or the server (every tab).
        display_hz: The display rate the status line compares with.
        extra: Called inside the panel after the controls are built (e.g. the lecture-mode
            lines), with the target's GUI API.
        inputs: The client-input checks (:class:`~fltve_lab.lab.inputs.ClientInputs`), installed
            for ``target`` by the caller; the display leaves a control alone while its
            accepted change is in flight.
        clock: Monotonic wall clock in seconds (the slow layer's period; injectable for tests).

    Attributes:
        version: Version of the last snapshot pushed (-1: none yet).
        frames: Wall times of the last pushed frames (the status line's "display Hz").
        errors: Frames that raised while being pushed (the display carries on).
    """

    def __init__(self, target, engine: LabEngine, display_hz: float, extra=None, inputs=None,
                 clock: Callable[[], float] = _time.monotonic):
        self.target = target
        self.engine = engine
        self._clock = clock
        self.frames: deque[float] = deque(maxlen=int(2 * display_hz))
        self.version = -1
        self.slow_frames = 0
        """Frames that also redrew the slow layer (charts, traces, readouts)."""
        self._pushed_wishes = None
        self._charted = -math.inf
        self._epoch = -1
        self._charted_history = None
        self._since_slow = 0  # frames pushed since the last slow one
        self.errors = 0
        self.last_error: str | None = None
        snapshot = engine.latest
        gui = target.gui
        install_page_script(target)  # accessible slider names, tooltips that close on a press
        self.scene = LabScene(target, snapshot, on_target=engine.set_target)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(PANEL_WIDTH)
        self.gui = LabGui(target, engine, on_baseline=self._set_baseline, display_rate=self.display_rate,
                          inputs=inputs, on_layout=self.scene.set_layout)
        if extra is not None:
            extra(gui)
        self._plot_panel = gui.add_panel()
        with self._plot_panel.add_tab("Live plots", viser.Icon.CHART_LINE):
            self.plots = LabPlots(target, snapshot, panel=self._plot_panel)
        self._plot_panel.dock_right()
        self._plot_panel.set_width(PLOT_WIDTH)

    def _set_baseline(self, visible: bool) -> None:
        self.scene.set_baseline_visible(visible)
        self.plots.set_baseline_visible(visible)

    def display_rate(self) -> float:
        """Measured refresh rate of this page (Hz) over the last ~2 s; 0 when idle."""
        frames = list(self.frames)
        if len(frames) < 2 or self._clock() - frames[-1] > 1.0:
            return 0.0
        return (len(frames) - 1) / (frames[-1] - frames[0])

    def wishes(self) -> tuple:
        """Page-only state a frame must redraw for even without a new snapshot (a refused
        input, the baseline checkbox, the arms' layout, the shape of the tab's canvas (read from its
        camera here), a drag outside the band, the joint selector)."""
        return (self.scene.wanted_baseline, self.scene.layout, self.scene.poll_camera(), self.scene.drag_warning,
                self.plots.wanted, self.gui.refusal)

    def due(self, snapshot: LabSnapshot) -> bool:
        """Whether ``snapshot`` (or a wish) has not been drawn yet."""
        return snapshot.version != self.version or self.wishes() != self._pushed_wishes

    def push(self, snapshot: LabSnapshot) -> bool:
        """Draw ``snapshot`` in one atomic group of messages (one websocket window); False if
        the frame raised (it is counted and redone next time: the display must never freeze
        for good).

        Every frame sends the arms' joint frames, the limit marks, the target and the status
        line (t, k: what a frame is, also for ``benchmarks/classroom.py``); with a new history,
        at most every :data:`SLOW_PERIOD_S` and every :data:`SLOW_EVERY` frames, it also sends
        the slow layer."""
        wishes = self.wishes()
        now = self._clock()
        # The engine rebuilds the history at the same 5 Hz (HISTORY_PERIOD_S): a slow frame
        # waits for a new one rather than re-sending the charts it already shows.
        new_history = snapshot.history is not self._charted_history
        slow = ((new_history and now - self._charted >= SLOW_PERIOD_S - _SLOW_SLACK_S and self._since_slow >= SLOW_EVERY - 1)
                or wishes != self._pushed_wishes or not snapshot.playing or snapshot.epoch != self._epoch)
        try:
            with self.target.atomic():
                self.scene.update(snapshot, traces=slow)
                if slow:
                    self.plots.update(snapshot)
                self.gui.update(snapshot, full=slow, notes=(self.scene.drag_warning,))
        except Exception as error:
            # viser's message buffer sets an asyncio Event from this thread, which now and then
            # races its event loop ("deque mutated during iteration"; the soak met it after 380 s).
            self.errors += 1
            self.last_error = f"{type(error).__name__}: {error}"
            return False
        if slow:
            self._charted, self._epoch, self._charted_history = now, snapshot.epoch, snapshot.history
            self.slow_frames += 1
            self._since_slow = 0
        else:
            self._since_slow += 1
        self.version, self._pushed_wishes = snapshot.version, wishes
        self.frames.append(self._clock())
        return True
