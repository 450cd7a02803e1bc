"""Every value a client sends is checked against its control before viser applies it.

Viser 1.1 applies a client's ``GuiUpdateMessage`` by ``setattr`` on the control's internal
state for *every* key of ``updates`` (``GuiApi._handle_gui_updates``), then broadcasts it to all
tabs and runs the callbacks. So a client could send ``{"update_cb": []}`` (unhook λ for every
tab), ``{"removed": true}`` (kill Play), or a value no control offers (a dropdown string that
is a server path, a 40 MB string, λ = 1e308, NaN), and every other tab would show it.

:class:`ClientInputs` sits in front of viser's handler, where the message arrives and
before anything is applied (the narrowest place; viser offers no public validation hook), per
control and per client:

* only ``value`` may come from a client (viser's own client sends nothing else for inputs);
* the value must be what the control itself offers: a dropdown / button-group option, a
  number within the control's ``min``–``max`` on its ``step`` grid, a real bool, a text of
  bounded length, a button press;
* a refused value changes nothing on the server: the sender alone is told (a notification)
  and its control is set back to the value in force, so no tab keeps showing it;
* a log line quotes at most :data:`~fltve_lab.lab.text.LOG_EXCERPT` characters of what was sent.

Changes are never lost: viser sets a control's value and only later runs its callback in a
thread pool, where the display thread may already have written the engine's older value back,
and where two callbacks of one control may run in either order. So a callback never reads
``handle.value`` but the last value *accepted here*, in arrival order (:func:`on_client_update`),
and the display skips a control changed after it read the engine's settings (:func:`show_in_force`).

Internals used (viser 1.1.x, checked by :meth:`ClientInputs.install`, which fails loudly):
``server._websock_server._incoming_handlers[GuiUpdateMessage]`` holding exactly
``server.gui._handle_gui_updates``, ``server.gui._gui_input_handle_from_uuid`` and
``ClientHandle._websock_connection.queue_message``. Upstream, a per-input validation hook
(or viser itself applying only ``value`` and checking it against the props, as its client
does) would remove all three.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import viser
from viser import _messages

from fltve_lab.lab.security import HardeningError
from fltve_lab.lab.text import excerpt

__all__ = ["ClientInputs", "InputRefused", "assign", "check_value", "on_client_update", "show_in_force", "uuid_of",
           "MAX_TEXT_CHARS"]


def uuid_of(handle: Any) -> str:
    """The id viser's messages name a GUI control by (viser 1.1 keeps it in ``handle._impl``)."""
    return handle._impl.uuid


MAX_TEXT_CHARS = 1000
"""Longest string a client may send as a value (options are far shorter)."""

MAX_NOTIFICATIONS = 20
"""Refusal notifications per client; after that the last one is updated in place, so a client
flooding refusals cannot grow its own outgoing buffer without bound."""

_GRID_TOLERANCE = 1e-6  # of a step: the client's own float rounding, not a different value

IN_FLIGHT_S = 2.0
"""An accepted change counts as in flight for at most this long: a callback that never ran
(its client left between the check and viser's dispatch) must not freeze the control."""

SETTLE_S = 0.35
"""A slider's value is applied once it has not changed for this long (s): dragging sends a
value per pixel, and each one applied on its way (a λ of 60 at h = 0.6) can diverge."""

_log = logging.getLogger(__name__)


class InputRefused(ValueError):
    """A client's value for a control was refused; the message says why, in one line."""


def _number(value: object, label: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputRefused(f"{label}: expected a number, got {excerpt(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise InputRefused(f"{label}: {number} is not a finite number")
    return number


def _on_grid(value: float, low: float | None, high: float | None, step: float | None, label: str) -> float:
    """``value`` if inside [low, high] and on the grid low + k·step; InputRefused else."""
    if (low is not None and value < low) or (high is not None and value > high):
        raise InputRefused(f"{label}: {value:g} is outside {_range(low, high)}")
    if step:
        origin = low if low is not None else 0.0
        k = round((value - origin) / step)
        snapped = origin + k * step
        if abs(snapped - value) > _GRID_TOLERANCE * step:
            raise InputRefused(f"{label}: {value:g} is not a multiple of its step {step:g} from {origin:g}")
    return value  # as sent: on the grid up to the client's own rounding


def _range(low: float | None, high: float | None) -> str:
    return f"[{'-∞' if low is None else f'{low:g}'}, {'∞' if high is None else f'{high:g}'}]"


def check_value(handle: Any, value: object) -> Any:
    """Check a client's ``updates["value"]`` against the control ``handle`` it names; returns the
    accepted value, of the control's own type (float / int / str / bool / tuple).

    Raises:
        InputRefused: The value is not one the control offers (message names the control
            and the valid choices or range). Controls of a kind not listed here refuse all.
    """
    label = f"{handle.label!r}" if getattr(handle, "label", None) else "control"
    current = handle.value
    if isinstance(value, str) and len(value) > MAX_TEXT_CHARS:
        raise InputRefused(f"{label}: a text of {len(value)} characters (at most {MAX_TEXT_CHARS})")
    if isinstance(handle, (viser.GuiDropdownHandle, viser.GuiButtonGroupHandle)):
        options = tuple(handle.options)
        if not isinstance(value, str) or value not in options:
            shown = ", ".join(options[:12]) + (", …" if len(options) > 12 else "")
            raise InputRefused(f"{label}: {excerpt(value)} is not one of its options ({shown})")
        return value
    if isinstance(handle, viser.GuiButtonHandle):
        if value is not True:
            raise InputRefused(f"{label}: a button press is true, got {excerpt(value)}")
        return True
    if isinstance(handle, viser.GuiCheckboxHandle):
        if not isinstance(value, bool):
            raise InputRefused(f"{label}: expected true or false, got {excerpt(value)}")
        return value
    if isinstance(handle, viser.GuiTextHandle):
        if not isinstance(value, str):
            raise InputRefused(f"{label}: expected a text, got {excerpt(value)}")
        return value
    if isinstance(handle, (viser.GuiSliderHandle, viser.GuiNumberHandle)):
        number = _on_grid(_number(value, label), handle.min, handle.max, handle.step, label)
        if isinstance(current, int) and not isinstance(current, bool):
            return int(round(number))
        return float(number)
    if isinstance(handle, (viser.GuiVector2Handle, viser.GuiVector3Handle, viser.GuiMultiSliderHandle)):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            raise InputRefused(f"{label}: expected {len(current)} numbers, got {excerpt(value)}")
        bounds = [getattr(handle, name, None) for name in ("min", "max", "step")]
        items = []
        for index, item in enumerate(value):
            low, high, step = (b[index] if isinstance(b, tuple) else b for b in bounds)
            items.append(type(current[index])(_on_grid(_number(item, label), low, high, step, label)))
        return tuple(items)
    if isinstance(handle, (viser.GuiRgbHandle, viser.GuiRgbaHandle)):
        if (not isinstance(value, (list, tuple)) or len(value) != len(current)
                or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value)):
            raise InputRefused(f"{label}: expected {len(current)} integers in 0–255, got {excerpt(value)}")
        return tuple(value)
    raise InputRefused(f"{label}: this lab accepts no client value for a {type(handle).__name__}")


class ClientInputs:
    """Validates client GUI updates for one viser server (see the module docstring); call
    :meth:`install` once, right after creating the server, before any client can matter.

    Attributes:
        refusals: How many messages were refused, by kind ("field", "value", "unknown",
            "not connected").
        clock: Monotonic clock (s) of :data:`IN_FLIGHT_S` and :data:`SETTLE_S` (replaceable in tests).
    """

    def __init__(self, server: viser.ViserServer, clock: Callable[[], float] = time.monotonic):
        self._server = server
        self.clock = clock
        self._original: Callable[..., Any] | None = None
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[int, float]] = {}  # uuid -> (count, when last accepted)
        self._watched: set[str] = set()
        self.refusals: Counter[str] = Counter()
        self._notices: dict[int, tuple[int, Any]] = {}  # client id -> (shown, last handle)
        self._sequence = 0  # accepted changes so far, in arrival order
        self._accepted: dict[str, tuple[int, Any]] = {}  # uuid -> (sequence, value) of its last change
        self._settling: dict[str, tuple[float, Callable[[], None]]] = {}  # uuid -> (since, apply)
        self._settle_wake = threading.Condition(self._lock)
        self._settler: threading.Thread | None = None

    def install(self) -> "ClientInputs":
        """Put the checks in front of viser's GuiUpdateMessage handler.

        Raises:
            HardeningError: viser keeps the handler or the controls somewhere else (a viser
                upgrade): the lab refuses to run with unchecked client input.
        """
        gui = self._server.gui
        websock = getattr(self._server, "_websock_server", None)
        handlers = getattr(websock, "_incoming_handlers", {}).get(_messages.GuiUpdateMessage)
        expected = getattr(gui, "_handle_gui_updates", None)
        if (handlers is None or len(handlers) != 1 or handlers[0] != expected
                or not isinstance(getattr(gui, "_gui_input_handle_from_uuid", None), dict)):
            raise HardeningError.viser_changed("no longer handles GuiUpdateMessage in GuiApi._handle_gui_updates",
                                               "check client input")
        self._original = expected
        websock.unregister_handler(_messages.GuiUpdateMessage, expected)
        websock.register_handler(_messages.GuiUpdateMessage, self.handle_gui_update)

        @self._server.on_client_disconnect
        def _(client: viser.ClientHandle) -> None:
            with self._lock:
                self._notices.pop(client.client_id, None)

        return self

    def watch(self, handle: Any) -> None:
        """Track ``handle``'s accepted changes until :meth:`settled` (see :meth:`in_flight`)."""
        self._watched.add(uuid_of(handle))

    def in_flight(self, handle: Any) -> bool:
        """Whether an accepted client change of ``handle`` has not reached its callback yet
        (the display must not overwrite it with the engine's older value)."""
        uuid = uuid_of(handle)
        with self._lock:
            count, since = self._pending.get(uuid, (0, 0.0))
            settling = uuid in self._settling
        return settling or (count > 0 and self.clock() - since < IN_FLIGHT_S)

    def accepted(self, handle: Any, default: Any = None) -> Any:
        """The last value a client sent for ``handle`` that passed the checks (arrival order),
        or ``default`` if none did. Callbacks use it, never ``handle.value``, which the display
        may have set back to the engine's older value in the meantime."""
        with self._lock:
            return self._accepted.get(uuid_of(handle), (0, default))[1]

    def mark(self) -> int:
        """A position in the stream of accepted changes; take it *before* reading the engine's
        settings, and pass it to :func:`show_in_force`."""
        with self._lock:
            return self._sequence

    def changed_since(self, handle: Any, mark: int) -> bool:
        """Whether a client changed ``handle`` after :meth:`mark` returned ``mark``."""
        with self._lock:
            return self._accepted.get(uuid_of(handle), (0, None))[0] > mark

    def settle(self, handle: Any, apply: Callable[[], None]) -> None:
        """Run ``apply`` once ``handle`` has had no new value for :data:`SETTLE_S`; a newer
        value replaces an older one still waiting. The control counts as in flight meanwhile."""
        with self._lock:
            self._settling[uuid_of(handle)] = (self.clock(), apply)
            if self._settler is None:
                self._settler = threading.Thread(target=self._settle_loop, name="fltve-lab-settle", daemon=True)
                self._settler.start()
            self._settle_wake.notify()

    def _settle_loop(self) -> None:
        while True:
            with self._lock:
                while not self._settling:
                    self._settle_wake.wait()
                now = self.clock()
                due = [(uuid, since, apply) for uuid, (since, apply) in self._settling.items() if now - since >= SETTLE_S]
                if not due:
                    self._settle_wake.wait(0.05)
            for uuid, since, apply in due:
                try:
                    apply()
                except Exception:  # a failing callback must not stop later ones
                    _log.exception("a settled control's callback failed")
                with self._lock:  # in flight until applied (unless a newer value is waiting)
                    if self._settling.get(uuid, (None, None))[0] == since:
                        del self._settling[uuid]

    def settled(self, handle: Any) -> None:
        """Called by ``handle``'s callback once it has submitted the change."""
        with self._lock:
            uuid = uuid_of(handle)
            count, since = self._pending.get(uuid, (0, 0.0))
            if count > 1:
                self._pending[uuid] = (count - 1, since)
            else:
                self._pending.pop(uuid, None)

    def install_client(self, client: viser.ClientHandle) -> None:
        """The same checks in front of a tab's own GUI (viser's per-client ``client.gui``, which
        a session's page is built with; its messages go to the client connection's handler).

        Raises:
            HardeningError: viser keeps that handler somewhere else (a viser upgrade).
        """
        gui = client.gui
        connection = client._websock_connection
        handlers = getattr(connection, "_incoming_handlers", {}).get(_messages.GuiUpdateMessage)
        expected = getattr(gui, "_handle_gui_updates", None)
        if (handlers is None or expected not in handlers
                or not isinstance(getattr(gui, "_gui_input_handle_from_uuid", None), dict)):
            raise HardeningError.viser_changed("no longer handles a tab's GuiUpdateMessage in its GuiApi",
                                               "check client input")

        async def checked(client_id: int, message: _messages.GuiUpdateMessage) -> None:
            await self._check(gui, expected, client_id, message)

        connection.unregister_handler(_messages.GuiUpdateMessage, expected)
        connection.register_handler(_messages.GuiUpdateMessage, checked)

    async def handle_gui_update(self, client_id: int, message: _messages.GuiUpdateMessage) -> None:
        """viser's handler of ``GuiUpdateMessage`` for the server-wide GUI, as installed: checks
        the client's value, then hands it to viser's own handler (runs on viser's event loop)."""
        assert self._original is not None
        await self._check(self._server.gui, self._original, client_id, message)

    async def _check(self, gui, original, client_id: int, message: _messages.GuiUpdateMessage) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.uuid)
        if handle is None or handle._impl.removed:
            self.refusals["unknown"] += 1
            return  # viser ignores these too
        if client_id not in self._server.get_clients():
            # viser counts a client as connected after its first camera message; before that
            # it would still apply and broadcast the value but run no callback, so every tab
            # would show a value the lab never received.
            self.refusals["not connected"] += 1
            return
        updates = message.updates
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            fields = sorted(map(str, updates)) if isinstance(updates, dict) else updates
            self._refuse(client_id, handle, "field", f"{getattr(handle, 'label', 'control')!r}: a client may "
                         f"only send its value, not {excerpt(fields)}")
            return
        try:
            value = check_value(handle, updates["value"])
        except InputRefused as refusal:
            self._refuse(client_id, handle, "value", str(refusal))
            return
        impl = handle._impl
        if impl.uuid in self._watched and (impl.is_button or value != impl.value) and impl.update_cb:
            with self._lock:
                self._pending[impl.uuid] = (self._pending.get(impl.uuid, (0, 0.0))[0] + 1, self.clock())
        with self._lock:
            self._sequence += 1
            self._accepted[impl.uuid] = (self._sequence, value)
        await original(client_id, _messages.GuiUpdateMessage(message.uuid, {"value": value}))

    def _refuse(self, client_id: int, handle: Any, kind: str, reason: str) -> None:
        self.refusals[kind] += 1
        first = self.refusals[kind] == 1
        _log.log(logging.WARNING if first else logging.DEBUG, "refused from client %s: %s", client_id, reason)
        client = self._server.get_clients().get(client_id)
        if client is None:
            return
        # The sender's control shows what it sent: set it back to the value in force, for
        # this client only (every other tab never saw the refused value).
        client._websock_connection.queue_message(
            _messages.GuiUpdateMessage(uuid_of(handle), {"value": handle._impl.value})
        )
        with self._lock:
            shown, last = self._notices.get(client_id, (0, None))
        if shown >= MAX_NOTIFICATIONS and last is not None:
            last.body = reason  # one message, replaced in viser's buffer
            return
        handle = client.add_notification("Input refused", reason, color="red", auto_close_seconds=10.0)
        with self._lock:
            self._notices[client_id] = (shown + 1, handle)


def on_client_update(
    inputs: ClientInputs | None,
    handle: Any,
    callback: Callable[[viser.GuiEvent, Any], object],
    settle: bool = False,
) -> None:
    """Register ``callback(event, value)`` for ``handle`` (``on_click`` for buttons), telling
    ``inputs`` when a client's change has been handled (:meth:`ClientInputs.in_flight`).

    ``value`` is the client's accepted value (:meth:`ClientInputs.accepted`), or the handle's
    own for a change made on the server. With ``settle``, the callback runs once the control has
    been still for :data:`SETTLE_S`, with the last value (a slider's drag applies on release).
    """
    if inputs is not None:
        inputs.watch(handle)

    def run(event: viser.GuiEvent) -> None:
        from_client = inputs is not None and event.client is not None
        try:
            value = inputs.accepted(handle, handle.value) if from_client else handle.value
            if settle and from_client:
                inputs.settle(handle, lambda: callback(event, inputs.accepted(handle, value)))
            else:
                callback(event, value)
        finally:
            if from_client:
                inputs.settled(handle)

    register = handle.on_click if hasattr(handle, "on_click") else handle.on_update
    register(run)


def show_in_force(inputs: ClientInputs | None, handle: Any, value: object, mark: int | None = None) -> None:
    """Set ``handle`` to the value in force (every tab), unless a client's accepted change of
    it is still on its way to the engine, or arrived after ``mark`` (:meth:`ClientInputs.mark`,
    taken before the engine's settings were read): either would be overwritten by an older value."""
    if inputs is not None and (inputs.in_flight(handle) or (mark is not None and inputs.changed_since(handle, mark))):
        return
    assign(handle, "value", value)


def assign(handle: Any, name: str, value: object) -> None:
    """Set a GUI property only when it changes: each assignment is a websocket message to every
    tab that shows it (and a value costs viser a cast)."""
    if getattr(handle, name) != value:
        setattr(handle, name, value)
