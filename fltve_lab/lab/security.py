"""Close the gaps viser 1.1 leaves open before the lab lets a browser in.

Viser, as shipped (checked against viser 1.1.1 / websockets 16):

* binds ``0.0.0.0`` by default (the lab passes ``host="127.0.0.1"`` unless ``--host`` says
  otherwise; :func:`~fltve_lab.lab.policy.is_loopback` tells the two apart);
* accepts a websocket handshake from any ``Origin``, so any web page the user visits can
  script ``ws://localhost:8080`` and drive the lab (cross-site websocket hijacking);
* accepts any ``Host`` header, so a DNS-rebinding page (``evil.example`` resolving to
  127.0.0.1) is "same origin" with the lab;
* opens a public share tunnel (``share.viser.studio``) whenever any connected client sends
  ``ShareUrlRequest``, whatever the theme hides;
* has no access control at all;
* lets the page's query string choose where the client connects (``?websocket=ws://...``,
  ``?playbackPath=...``, read in the client's ``App.tsx``) and runs every script a server
  sends, so any web page could navigate a tab to the lab with an attacker's server in its
  URL and drive the lab from the lab's own origin;
* accepts websocket messages of up to 50 MB from any client.

:func:`harden` fixes all of these on a freshly created :class:`viser.ViserServer` by wrapping
the ``process_request`` hook of the websockets server that viser runs (every HTTP request,
page and websocket handshake alike, passes through it before viser sees it) with the policy of
:mod:`fltve_lab.lab.policy`, and by replacing the share-URL handlers; its ``process_response``
hook adds the security headers (a Content-Security-Policy whose ``connect-src`` names only the
lab's own origin) to every response, websockets' own refusals included. Finding that server
needs one piece of discovery no public API offers (:func:`find_websocket_server`). If it, or
any other hook, is not where viser 1.1 puts it, :class:`HardeningError` is raised: a viser
upgrade that moves them fails loudly instead of silently leaving the lab open.
"""

from __future__ import annotations

import asyncio
import gc
import http
import logging
import threading
import traceback
from collections import Counter
from collections.abc import Sequence
from typing import Any

import viser
from viser import _messages
from websockets.asyncio.server import Server as WebsocketServer
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from fltve_lab.errors import FltveError
from fltve_lab.lab.policy import (
    Refusal, RequestPolicy, holds_token, is_loopback, is_upgrade, query_tokens, strict_cookie, token_cookie_name,
)
from fltve_lab.lab.text import shorten

__all__ = ["HardeningError", "MAX_MESSAGE_BYTES", "LOG_LINE_CHARS", "Guard", "harden", "find_websocket_server",
           "TESTED_VISER", "live_connections", "request_path"]

TESTED_VISER = ("1.1.1",)
"""viser versions whose internals (and client DOM) the lab was written against."""

MAX_MESSAGE_BYTES = 256 * 1024
"""Largest websocket message a client may send (viser allows 50 MB). The lab's page sends GUI
values, camera poses and gizmo drags, each well under a kilobyte; the lab has no upload."""

SERVER_HEADER = "fltve-lab"
"""``Server:`` response header: no product versions for a scanner to match."""

# Sent with every HTTP response of a hardened server. Framing is refused because a framed lab
# page is same-origin (its websocket passes the Origin check) and could be clickjacked; the
# referrer is withheld because the page URL may carry the token. The Content-Security-Policy
# (built per request by RequestPolicy.content_security_policy) adds connect-src.
_SECURITY_HEADERS = {
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}

_log = logging.getLogger(__name__)

LOG_LINE_CHARS = 300
"""Longest line the lab lets websockets log (a client's message can be megabytes, and its
text ends up in exception messages: an unknown message type, a value that does not parse)."""


class _BoundedRecords(logging.Filter):
    """Cut every line of a websockets log record, traceback included, to :data:`LOG_LINE_CHARS`."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if len(message) > LOG_LINE_CHARS:
            record.msg, record.args = shorten(message, LOG_LINE_CHARS), ()
        if record.exc_info and record.exc_info[1] is not None and not record.exc_text:
            text = "".join(traceback.format_exception(*record.exc_info))
            record.exc_text = "\n".join(shorten(line, LOG_LINE_CHARS) for line in text.rstrip("\n").splitlines())
        return True


_BOUNDED = _BoundedRecords()


class HardeningError(FltveError):
    """The viser server could not be hardened (its internals are not what this module expects).

    Never swallow this: a server that could not be hardened is open to every web page.
    """

    @classmethod
    def viser_changed(cls, change: str, cannot: str) -> "HardeningError":
        """"viser <version> <change>; cannot <cannot> (tested with <versions>)": an upgrade moved
        an internal the lab relies on."""
        return cls(f"viser {viser.__version__} {change}; cannot {cannot} (tested with {', '.join(TESTED_VISER)})")


class Guard(RequestPolicy):
    """The :class:`~fltve_lab.lab.policy.RequestPolicy` of a hardened server, applied inside the
    websockets handshake by :meth:`process_request`; :func:`harden` builds and installs it.

    Attributes:
        allow_share: Whether clients may ask viser for a public share tunnel.
        refusals: How many requests were refused, by reason ("host", "origin", "token", "share").
    """

    def __init__(self, *, allow_share: bool = False, **policy: Any):
        super().__init__(**policy)  # port, loopback_bind, allowed_origins, token
        self.allow_share = bool(allow_share)
        self.refusals: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._original: Any = None
        self.router: Any = None
        """Optional ``router(request) -> Response | Request | None`` run on every request that
        passed the checks: a Response answers it (a redirect, a refusal), a Request is passed
        on to viser instead of the original (a rewritten path), None passes it on unchanged.
        The lab's sessions use it (:mod:`fltve_lab.lab.sessions`)."""

    async def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """websockets ``process_request`` hook: refuse with 403 or delegate to viser's.

        Viser's own hook serves the page (and returns None for websocket upgrades, which
        lets the handshake proceed).
        """
        try:
            refusal = self.check(request.path, request.headers)
        except Exception as error:  # never a 500: whatever the request holds, a clean 400
            refusal = Refusal("malformed", f"Bad request: {type(error).__name__}.", http.HTTPStatus.BAD_REQUEST)
        if refusal is not None:
            # The message quotes the request's Host header, which a client makes as long as it likes.
            self._count(refusal.reason, f"{shorten(refusal.message, 200)} [{_peer(connection)}]")
            return connection.respond(refusal.status, refusal.message + "\n")
        if is_upgrade(request.headers):
            # Bound what one client can make the server buffer and decode (viser: 50 MB).
            connection.protocol.max_message_size = MAX_MESSAGE_BYTES
        routed = self.router(request) if self.router is not None else None
        if isinstance(routed, Response):
            response = routed
        else:
            response = self._original(connection, routed if routed is not None else request)
        if hasattr(response, "__await__"):
            response = await response
        if response is not None:
            if self.token is not None:
                # Gated content must not be kept by shared caches or the browser's disk cache.
                response.headers["Cache-Control"] = "no-store"
                if holds_token(query_tokens(request.path), self.token):
                    # The client opens its websocket without the page's query string; the
                    # cookie carries the token there. Strict: never sent from another site.
                    response.headers["Set-Cookie"] = strict_cookie(token_cookie_name(self.port), self.token)
        return response

    def process_response(self, connection: ServerConnection, request: Request, response: Response) -> None:
        """websockets ``process_response`` hook: the security headers on every response.

        It sees all of them: the page and its files, this guard's refusals, and websockets'
        own (400 for a bad handshake, 426, 500, 503), which ``process_request`` never sees.
        """
        for name, value in {**_SECURITY_HEADERS, "Content-Security-Policy": self.content_security_policy(request)}.items():
            if name not in response.headers:  # a header viser or websockets set stays theirs
                response.headers[name] = value
        return None

    def _count(self, reason: str, message: str) -> None:
        with self._lock:
            self.refusals[reason] += 1
            first = self.refusals[reason] == 1
        # A hostile page can retry in a loop: warn once per reason, then only at debug level.
        _log.log(logging.WARNING if first else logging.DEBUG, "refused: %s", message)

    def refuse_share(self, client_id: int, message: object) -> None:
        """Handler for ``ShareUrlRequest`` when sharing is not allowed: count, log, do nothing."""
        self._count("share", f"client {client_id} asked for a public share URL; sharing is disabled (--allow-share)")


def _peer(connection: ServerConnection) -> str:
    try:
        address = connection.remote_address
    except Exception:  # the transport may already be gone; the log line is best effort
        return "unknown peer"
    return f"{address[0]}:{address[1]}" if address else "unknown peer"


def find_websocket_server(server: viser.ViserServer) -> WebsocketServer:
    """The websockets Server that viser runs for ``server``: viser keeps it only as a local of
    its event-loop coroutine, so it is the one live Server whose socket listens on its port."""
    port = server.get_port()
    matches = []
    for obj in gc.get_objects():
        if isinstance(obj, WebsocketServer):
            try:
                sockets = obj.sockets
            except Exception:  # a server that never started or was closed has no sockets
                continue
            if any(sock.getsockname()[1] == port for sock in sockets):
                matches.append(obj)
    if len(matches) != 1:
        raise HardeningError.viser_changed(f"serves port {port} from {len(matches)} websockets servers, not one",
                                           "find the one to harden")
    return matches[0]


def harden(
    server: viser.ViserServer,
    *,
    allowed_origins: Sequence[str] = (),
    token: str | None = None,
    allow_share: bool = False,
) -> Guard:
    """Refuse foreign origins, rebinding hosts and requests without the token; disable sharing.

    Call it right after creating the server, before printing its URL. Viser starts listening
    inside its constructor, so any websocket that connected in between is closed here; a real
    browser tab simply reconnects through the new checks.

    Args:
        server: A running viser server.
        allowed_origins: Extra origins (``scheme://host[:port]``) allowed to open the websocket,
            e.g. a reverse proxy's. The page's own origin is always allowed.
        token: Access token required on every request (``?token=`` or the cookie set on the
            first page load), or None.
        allow_share: Let clients ask for viser's public share tunnel (off: refused server-side,
            no tunnel is ever created).

    Returns:
        The installed :class:`Guard`.

    Raises:
        ConfigurationError: A bad origin or token.
        HardeningError: The server is already hardened, or viser's internals are not where
            viser 1.1 keeps them (nothing is left half-installed in the second case: the
            checks all run before anything is changed).
    """
    guard = Guard(
        port=server.get_port(),
        loopback_bind=is_loopback(server.get_host()),
        allowed_origins=allowed_origins,
        token=token,
        allow_share=allow_share,
    )
    ws_server = find_websocket_server(server)
    original = ws_server.process_request
    if isinstance(getattr(original, "__self__", None), Guard):
        raise HardeningError("this viser server is already hardened")
    if getattr(original, "__name__", None) != "viser_http_server":
        raise HardeningError.viser_changed(f"has the HTTP hook {original!r}, not its viser_http_server",
                                           "wrap it")
    if ws_server.process_response is not None or not hasattr(ws_server, "server_header"):
        raise HardeningError.viser_changed("now sets a process_response hook (or websockets moved it)",
                                           "add the security headers")
    websock = getattr(server, "_websock_server", None)
    handlers = getattr(websock, "_incoming_handlers", None)
    if not allow_share and (not isinstance(handlers, dict) or _messages.ShareUrlRequest not in handlers):
        raise HardeningError.viser_changed("no longer registers a ShareUrlRequest handler where expected",
                                           "disable sharing")

    guard._original = original
    ws_server.process_request = guard.process_request
    ws_server.process_response = guard.process_response
    ws_server.server_header = SERVER_HEADER
    server_logger = logging.getLogger("websockets.server")
    if _BOUNDED not in server_logger.filters:
        server_logger.addFilter(_BOUNDED)
    if not allow_share:
        websock.unregister_handler(_messages.ShareUrlRequest)
        websock.register_handler(_messages.ShareUrlRequest, guard.refuse_share)

        def refuse_share_url(verbose: bool = True) -> None:
            """Sharing is disabled by fltve_lab.lab.security.harden (start with --allow-share)."""
            guard._count("share", "request_share_url() called; sharing is disabled (--allow-share)")
            return None

        # Second layer: anything that still reaches viser's method (a handler registered
        # later, server code) finds an instance attribute that opens no tunnel.
        server.request_share_url = refuse_share_url  # type: ignore[method-assign]

    # Connections accepted before the hook was in place never passed the checks.
    stale = list(ws_server.connections)
    for connection in stale:
        ws_server.loop.call_soon_threadsafe(_close_soon, connection)
    return guard


def _close_soon(connection: ServerConnection) -> None:
    """Close one connection from inside the server's event loop (policy violation, 1008)."""
    asyncio.ensure_future(connection.close(1008, "the lab's security settings changed; reconnect"))


def live_connections(server: viser.ViserServer) -> dict:
    """viser's map of client id → websockets connection (viser 1.1.x), checked loudly: it is
    how a tab's URL path (its session id) reaches the lab."""
    connections = getattr(getattr(server, "_websock_server", None), "_live_connections", None)
    if not isinstance(connections, dict):
        raise HardeningError.viser_changed("no longer keeps _websock_server._live_connections",
                                           "tell which session a tab belongs to")
    return connections


def request_path(connections: dict, client_id: int) -> str:
    """The URL path a tab connected with (``/`` if unknown): its session id, if any."""
    connection = connections.get(client_id)
    request = getattr(connection, "request", None)
    return getattr(request, "path", "/") or "/"
