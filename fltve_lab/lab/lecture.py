"""Lecture mode (``fltve-lab serve --shared``): one lab for every tab, driven by the presenter.

Who presents: a tab of the server's own machine (its websocket comes from a loopback address
*and* names a loopback host, so a reverse proxy on the same machine does not make every
student a presenter), or a browser that opened the presenter URL ``/?presenter=TOKEN`` (an
``HttpOnly; SameSite=Strict`` cookie then carries it). Every other tab is a viewer:

* **refused server-side**: a viewer's GUI update or gizmo drag for the lecture lab is dropped
  before viser applies it (the gate sits in front of viser's own handlers), and counted;
* **visibly read-only**: each of its controls is disabled for that tab only (a per-client
  ``disabled`` update; the Run buttons, which viser cannot disable, are hidden), with a line
  saying it follows the presenter;
* it follows the presenter, since the lecture lab is drawn server-wide;
* **Take a copy** opens a session of its own with the lecturer's current settings (paused),
  behind a link in its panel, within the sessions' cap.

Internals used (viser 1.1.x, checked at install, failing loudly): the server's incoming
handler lists (``_websock_server._incoming_handlers``) and the GUI's input handles
(``gui._gui_input_handle_from_uuid``).
"""

from __future__ import annotations

import inspect
import logging
import threading
from collections import Counter
from collections.abc import Callable
from urllib.parse import parse_qs

import viser
from viser import _messages
from websockets.http11 import Response

from fltve_lab.errors import FltveError
from fltve_lab.lab.policy import cookie_values, holds_token, host_port, is_loopback, redirect, strict_cookie
from fltve_lab.lab.security import HardeningError
from fltve_lab.lab.sessions import SESSION_PREFIX, SessionManager

__all__ = ["Lecture", "ReadOnly", "ReadOnlyEngine", "VIEWER_NOTE", "PRESENTER_PARAM", "presenter_cookie_name",
           "disable_inputs"]

PRESENTER_PARAM = "presenter"  # the presenter URL's query parameter

PRESENTER_NOTE = "**Presenting**: every other tab follows this lab."

_FOLLOWING = "**Following the presenter** (read-only): the controls are the lecturer's."

VIEWER_NOTE = f"{_FOLLOWING} *Take a copy* opens a lab of your own with these settings."

_GATED = (_messages.GuiUpdateMessage, _messages.TransformControlsUpdateMessage,
          _messages.TransformControlsDragStartMessage, _messages.TransformControlsDragEndMessage)

_log = logging.getLogger(__name__)


class ReadOnly(FltveError):
    """A viewer tried to change the lecture lab (shown in its page; nothing changes)."""


class ReadOnlyEngine:
    """A viewer's handle on the lecture lab's engine: it reads everything, changes nothing.

    Every request a viewer's page would make (settings, Play, Step, Reset, the gizmo) is
    refused here, on the server, whatever the page sends; the download (a read) is allowed.
    """

    def __init__(self, engine, refused: Counter | None = None):
        self._engine = engine
        self._refused = refused if refused is not None else Counter()

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def _refuse(self, *args, **kwargs):
        self._refused["change"] += 1
        raise ReadOnly("read-only: the presenter drives this lab (take a copy to experiment)")

    update = play = pause = step = reset = _refuse

    def set_target(self, point):
        return None  # the gizmo is the presenter's


def presenter_cookie_name(port: int) -> str:
    """Name of the cookie that carries the presenter token for the lab on ``port``."""
    return f"fltve_lab_presenter_{port}"


class Lecture:
    """The presenter/viewer rules of a lecture lab.

    Args:
        server: The viser server (the lecture lab is drawn on it, server-wide).
        sessions: The sessions a viewer's copy is opened in.
        presenter_token: The presenter URL's token, or None (only this machine's tabs present).
        connections: viser's client id → websockets connection map (peer address, headers).
        local_presenter: Whether a tab of this machine presents without the token.
        gate: Put the viewer gate in front of viser's server-wide handlers (the lecture lab
            drawn server-wide); a lab drawn per tab gives viewers a :class:`ReadOnlyEngine`.

    Attributes:
        refused: Viewer messages dropped, by message type name.
    """

    def __init__(self, server: viser.ViserServer, sessions: SessionManager, presenter_token: str | None,
                 connections: dict, local_presenter: bool = True, gate: bool = True):
        self._server = server
        self._sessions = sessions
        self._token = presenter_token
        self._connections = connections
        self._local = bool(local_presenter)
        self._lock = threading.Lock()
        self._roles: dict[int, bool] = {}
        self._told: set[int] = set()
        self.refused: Counter[str] = Counter()
        self._copy: Callable | None = None
        self._engine = None
        if gate:
            self._install()

    def _install(self) -> None:
        websock = getattr(self._server, "_websock_server", None)
        handlers = getattr(websock, "_incoming_handlers", None)
        if not isinstance(handlers, dict) or not isinstance(getattr(self._server.gui, "_gui_input_handle_from_uuid", None), dict):
            raise HardeningError.viser_changed("moved its message handlers", "make viewers read-only")
        for kind in _GATED:
            for handler in list(handlers.get(kind, ())):
                websock.unregister_handler(kind, handler)
                websock.register_handler(kind, self._gate(handler))

    def _gate(self, handler):
        async def gated(client_id: int, message) -> None:
            if not self.is_presenter(client_id):
                self._refuse(client_id, type(message).__name__)
                return
            result = handler(client_id, message)
            if inspect.isawaitable(result):
                await result

        return gated

    def bind(self, engine, copy: Callable) -> None:
        """The lecture lab's engine, and how to open a copy (``copy(settings)`` → a session)."""
        self._engine, self._copy = engine, copy

    def is_presenter(self, client_id: int) -> bool:
        """Whether ``client_id`` drives the lecture lab (decided once per connection)."""
        with self._lock:
            known = self._roles.get(client_id)
        if known is not None:
            return known
        connection = self._connections.get(client_id)
        presenter = connection is not None and self._judge(connection)
        with self._lock:
            self._roles[client_id] = presenter
        return presenter

    def _judge(self, connection) -> bool:
        request = getattr(connection, "request", None)
        headers = getattr(request, "headers", None)
        if headers is None:
            return False
        try:
            peer = connection.remote_address[0]
        except Exception:
            peer = ""
        try:
            host, _ = host_port(headers.get("Host", ""), "http")
        except ValueError:
            return False
        if self._local and is_loopback(str(peer)) and is_loopback(host):
            return True
        if self._token is None:
            return False
        # The access token's tolerant cookie reader: one malformed cookie of another local app
        # must not hide the presenter's.
        values = cookie_values(headers.get_all("Cookie"), presenter_cookie_name(self._server.get_port()))
        return holds_token(values, self._token)

    def presenter_response(self, query: str) -> Response | None:
        """For ``GET /?presenter=TOKEN``: a redirect to ``/`` that sets the presenter cookie
        (the websocket carries it, not the query); None if the query has no presenter token."""
        values = parse_qs(query).get(PRESENTER_PARAM)
        if not values:
            return None
        if self._token is None or not holds_token(values[:1], self._token):
            return redirect("/")
        return redirect("/", Set_Cookie=strict_cookie(presenter_cookie_name(self._server.get_port()), self._token))

    def _refuse(self, client_id: int, kind: str) -> None:
        self.refused[kind] += 1
        with self._lock:
            first = client_id not in self._told
            self._told.add(client_id)
        if first:
            _log.info("lecture mode: refused %s from viewer %s", kind, client_id)
            client = self._server.get_clients().get(client_id)
            if client is not None:
                client.add_notification("Read-only", "The presenter drives this lab; take a copy to experiment.",
                                        color="yellow", auto_close_seconds=6.0)

    def joined(self, client: viser.ClientHandle) -> None:
        """A tab opened the server-wide lecture lab: a viewer's controls are disabled for it
        alone (per-client updates of viser's shared controls)."""
        presenter = self.is_presenter(client.client_id)
        if not presenter:
            connection = client._websock_connection
            # Every control: on the server-wide page even a view toggle would change every tab's.
            for uuid, handle, update in _viewer_locks(self._server.gui):
                connection.queue_message(_messages.GuiUpdateMessage(uuid, update))
        self.role_lines(client.gui, presenter, copy=False)  # a copy's tab would show this shared page too

    def panel_lines(self, client: viser.ClientHandle):
        """For a tab's own view of the lecture lab: its role line (and a viewer's copy button)."""
        presenter = self.is_presenter(client.client_id)
        return lambda gui: self.role_lines(gui, presenter)

    def role_lines(self, gui, presenter: bool, copy: bool = True) -> None:
        """The tab's role line, and a viewer's *Take a copy* button (in the current GUI container)."""
        if presenter or not copy:
            gui.add_markdown(PRESENTER_NOTE if presenter else _FOLLOWING)
            return
        gui.add_markdown(VIEWER_NOTE)
        button = gui.add_button("Take a copy", icon=viser.Icon.COPY,
                                hint="A lab of your own, starting from the lecturer's current settings")
        link = gui.add_markdown("", visible=False)

        @button.on_click
        def _(event: viser.GuiEvent) -> None:
            if self._copy is None or self._engine is None:
                return
            try:
                session = self._copy(self._engine.settings)
            except FltveError as error:
                link.content = f"**No copy:** {error}"
            else:
                link.content = (f"**Your copy is ready:** [open your lab]({SESSION_PREFIX}{session.session_id}/) "
                                "(it starts paused with the lecturer's settings).")
            link.visible = True

    def left(self, client: viser.ClientHandle) -> None:
        """Forget a tab that left."""
        with self._lock:
            self._roles.pop(client.client_id, None)
            self._told.discard(client.client_id)


VIEW_ONLY_LABELS = ("Download run (CSV)", "Joints shown", "Baseline arms", "Show baseline(s)", "Take a copy")
"""A viewer's controls that change only its own page (or read), left enabled."""


def disable_inputs(gui) -> int:
    """Disable every input of a viewer's own page but the view-only ones (the Run buttons,
    which viser cannot disable, are hidden); returns how many."""
    locks = list(_viewer_locks(gui, keep=VIEW_ONLY_LABELS))
    for _, handle, update in locks:
        for name, value in update.items():
            setattr(handle, name, value)
    return len(locks)


def _viewer_locks(gui, keep: tuple[str, ...] = ()):
    """(uuid, handle, update) that makes each of ``gui``'s inputs read-only, but those labelled
    as in ``keep``: disabled, or hidden for a button group (viser cannot disable one)."""
    for uuid, handle in list(gui._gui_input_handle_from_uuid.items()):
        if getattr(handle, "label", None) not in keep:
            yield uuid, handle, {"visible": False} if isinstance(handle, viser.GuiButtonGroupHandle) else {"disabled": True}
