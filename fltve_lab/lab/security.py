"""Close the gaps viser 1.1 leaves open before the lab lets a browser in.

Viser, as shipped (checked against viser 1.1.1 / websockets 16):

* binds ``0.0.0.0`` by default (the lab passes ``host="127.0.0.1"`` unless ``--host`` says
  otherwise; :func:`is_loopback` tells the two apart);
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
page and websocket handshake alike, passes through it before viser sees it) and by replacing
the share-URL handlers; its ``process_response`` hook adds the security headers (a
Content-Security-Policy whose ``connect-src`` names only the lab's own origin) to every
response, websockets' own refusals included. It needs one piece of discovery that no public API offers: finding the
``websockets.asyncio.server.Server`` instance viser created (it is a local of viser's event
loop coroutine). :func:`harden` raises :class:`HardeningError` if that, or any other hook, is
not where viser 1.1 puts it, so a viser upgrade that moves them fails loudly instead of
silently leaving the lab open.

Token flow: the printed URL carries ``?token=...``. The viser client builds its websocket URL
from the page URL *without* the query string, so the first page load that presents the right
token also sets an ``HttpOnly; SameSite=Strict`` cookie, which the browser then sends with the
websocket handshake (and with later reloads). Non-browser clients may instead put
``?token=...`` on the websocket URL or send the cookie themselves.
"""

from __future__ import annotations

import asyncio
import gc
import hmac
import http
import ipaddress
import logging
import re
import secrets
import threading
import traceback
from collections import Counter
from collections.abc import Sequence
from typing import Any, NamedTuple
from urllib.parse import parse_qs, urlsplit

import viser
from viser import _messages
from websockets.asyncio.server import Server as WebsocketServer
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from fltve_lab.errors import ConfigurationError, FltveError

__all__ = [
    "HardeningError",
    "ServePolicy",
    "serve_policy",
    "MAX_MESSAGE_BYTES",
    "FORBIDDEN_PAGE_PARAMS",
    "Refusal",
    "Guard",
    "harden",
    "make_token",
    "is_loopback",
    "normalize_origin",
    "page_url",
    "token_cookie_name",
    "TESTED_VISER",
]

#: viser versions whose internals this module was written against (checked by the tests).
TESTED_VISER = ("1.1.1",)

TOKEN_PARAM = "token"
"""Query parameter that carries the access token (page and websocket URLs)."""

_TOKEN_PATTERN = re.compile(r"[A-Za-z0-9._~-]{8,256}")

MAX_MESSAGE_BYTES = 256 * 1024
"""Largest websocket message a client may send (viser allows 50 MB). The lab's page sends GUI
values, camera poses and gizmo drags, each well under a kilobyte; the lab has no upload."""

FORBIDDEN_PAGE_PARAMS = ("websocket", "playbackPath")
"""Query parameters the viser client obeys to connect elsewhere (``App.tsx``); a page request
carrying one is refused (400) so a hostile link cannot point the lab's page at its server."""

SERVER_HEADER = "fltve-lab"
"""``Server:`` response header: no product versions for a scanner to match."""

# Sent with every HTTP response of a hardened server. Framing is refused because a framed lab
# page is same-origin (its websocket passes the Origin check) and could be clickjacked; the
# referrer is withheld because the page URL may carry the token. The Content-Security-Policy
# (built per request by _content_security_policy) adds connect-src.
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
            record.msg, record.args = _excerpt(message, LOG_LINE_CHARS), ()
        if record.exc_info and record.exc_info[1] is not None and not record.exc_text:
            text = "".join(traceback.format_exception(*record.exc_info))
            record.exc_text = "\n".join(_excerpt(line, LOG_LINE_CHARS) for line in text.rstrip("\n").splitlines())
        return True


_BOUNDED = _BoundedRecords()


class HardeningError(FltveError):
    """The viser server could not be hardened (its internals are not what this module expects).

    Never swallow this: a server that could not be hardened is open to every web page.
    """


class Refusal(NamedTuple):
    """Why a request was refused.

    Attributes:
        reason: Short machine-readable key ("host", "origin", "token", "query", "malformed").
        message: The body of the HTTP response, one line.
        status: The HTTP status (403 unless the request itself is bad: 400).
    """

    reason: str
    message: str
    status: http.HTTPStatus = http.HTTPStatus.FORBIDDEN


def make_token(nbytes: int = 24) -> str:
    """A fresh random access token, URL- and cookie-safe.

    Args:
        nbytes: Bytes of randomness (24 gives 32 characters, 192 bits).

    Returns:
        The token (characters A–Z a–z 0–9 ``-`` ``_``).
    """
    return secrets.token_urlsafe(nbytes)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine's loopback interface only.

    Names are judged by their spelling, never resolved: "localhost" and "*.localhost"
    (RFC 6761; browsers pin them to loopback) count, any other name does not, because a
    name that resolves to 127.0.0.1 today is exactly what DNS rebinding exploits.

    Args:
        host: A bind address or a Host-header host, e.g. "127.0.0.1", "::1", "[::1]",
            "localhost", "0.0.0.0". The empty string (bind to all interfaces) is not loopback.

    Returns:
        True for 127.0.0.0/8, ::1 and localhost names; False otherwise.
    """
    host = host.strip().lower().rstrip(".")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _default_port(scheme: str) -> int:
    return 443 if scheme in ("https", "wss") else 80


def _host_port(netloc: str, scheme: str) -> tuple[str, int]:
    """Lower-cased host (IPv6 without brackets) and port of ``netloc``; ValueError if invalid."""
    parts = urlsplit(f"//{netloc}")
    host = parts.hostname
    if not host or parts.username is not None or parts.password is not None:
        raise ValueError(f"not a host[:port]: {netloc!r}")
    port = parts.port  # raises ValueError on a bad port
    return host.rstrip("."), port if port is not None else _default_port(scheme)


def _format_origin(scheme: str, host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"{scheme}://{shown}:{port}"


def normalize_origin(origin: str) -> str:
    """The canonical ``scheme://host:port`` form of a web origin, for exact comparison.

    Args:
        origin: E.g. "https://Lab.Example.org", "http://localhost:8080", "http://[::1]:8080".

    Returns:
        E.g. "https://lab.example.org:443" (scheme and host lower-cased, default port made
        explicit).

    Raises:
        ConfigurationError: If ``origin`` is not an http(s) origin (a path, query, wildcard or
            user name in it, or another scheme).
    """
    text = origin.strip()
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    problem = None
    if scheme not in ("http", "https"):
        problem = "the scheme must be http or https"
    elif parts.path not in ("", "/") or parts.query or parts.fragment:
        problem = "an origin has no path, query or fragment"
    elif "*" in text:
        problem = "wildcards are not allowed"
    if problem is None:
        try:
            host, port = _host_port(parts.netloc, scheme)
        except ValueError:
            problem = "it needs a host and an optional numeric port"
    if problem is not None:
        raise ConfigurationError(
            f"allowed origin {origin!r} is not of the form scheme://host[:port] ({problem}), "
            "e.g. https://lab.example.org"
        )
    return _format_origin(scheme, host, port)


def token_cookie_name(port: int) -> str:
    """Name of the cookie that carries the token for the lab on ``port``.

    Cookies are shared by every port of a host, so the port is in the name: two labs on one
    machine then keep separate cookies instead of overwriting each other's.
    """
    return f"fltve_lab_token_{port}"


def page_url(host: str, port: int, token: str | None = None) -> str:
    """The URL to print and open: ``http://host:port/`` plus ``?token=...`` when one is set.

    Args:
        host: The host the user should type (for a wildcard bind such as "0.0.0.0" pass the
            machine's address or name; this function does not guess it).
        port: The port actually bound (``server.get_port()``).
        token: The access token, or None.
    """
    shown = f"[{host}]" if ":" in host and not host.startswith("[") else host
    url = f"http://{shown}:{port}/"
    return url if token is None else f"{url}?{TOKEN_PARAM}={token}"


def _check_token(token: str | None) -> str | None:
    if token is None:
        return None
    if not isinstance(token, str) or not _TOKEN_PATTERN.fullmatch(token):
        length = len(token) if isinstance(token, str) else type(token).__name__
        raise ConfigurationError(
            "access token must be 8 to 256 characters from A-Z a-z 0-9 . _ ~ - "
            f"(got {length}); make_token() gives a good one"
        )
    return token


class Guard:
    """The request policy of a hardened server; :func:`harden` builds and installs it.

    The decision (:meth:`check`) is a pure function of the request, so it is tested without
    a network; :meth:`process_request` applies it inside the websockets handshake.

    Attributes:
        port: The server's port (names the token cookie).
        loopback_bind: True if the server listens on loopback only; then the Host header
            must name a loopback host (or an allowed origin's host), which stops DNS rebinding.
        allowed_origins: Extra origins (canonical form) whose pages may open the websocket,
            e.g. a reverse proxy's public origin.
        token: The access token, or None for none.
        allow_share: Whether clients may ask viser for a public share tunnel.
        refusals: How many requests were refused, by reason ("host", "origin", "token",
            "share").
    """

    def __init__(
        self,
        *,
        port: int,
        loopback_bind: bool,
        allowed_origins: Sequence[str] = (),
        token: str | None = None,
        allow_share: bool = False,
    ):
        if isinstance(allowed_origins, str):
            # A bare string would be iterated character by character.
            allowed_origins = (allowed_origins,)
        self.port = int(port)
        self.loopback_bind = bool(loopback_bind)
        self.allowed_origins = frozenset(normalize_origin(o) for o in allowed_origins)
        self.token = _check_token(token)
        self.allow_share = bool(allow_share)
        self.refusals: Counter[str] = Counter()
        self._lock = threading.Lock()
        # (host, port) of each allowed origin, for the Host check: a proxy forwards its public
        # host, with or without the port (then the scheme's default).
        self._allowed_host_ports = frozenset(_origin_host_port(o) for o in self.allowed_origins)
        self._original: Any = None
        self.router: Any = None
        """Optional ``router(request) -> Response | Request | None`` run on every request that
        passed the checks: a Response answers it (a redirect, a refusal), a Request is passed
        on to viser instead of the original (a rewritten path), None passes it on unchanged.
        The lab's sessions use it (:mod:`fltve_lab.lab.sessions`)."""

    # -- the decision -------------------------------------------------------------------

    def check(self, path: str, headers: Headers) -> Refusal | None:
        """Decide on one HTTP request or websocket handshake.

        Order: Host (DNS rebinding), then token, then — for websocket upgrades — Origin.

        Origin policy for the websocket: a handshake whose Origin is the page's own (http and
        the Host header's host and port) or in ``allowed_origins`` passes; ``Origin: null``
        and every other Origin get 403. A handshake *without* Origin passes: browsers always
        send one on websocket handshakes (RFC 6455 section 4.1), so a hostile web page cannot
        omit it, while a non-browser client (a script, the soak test) that reaches the port
        could forge any Origin anyway; the token, not the Origin, is what keeps those out.

        Args:
            path: The request target, e.g. "/?token=abc".
            headers: The request headers.

        Returns:
            None to let the request through, or the :class:`Refusal`.
        """
        hosts = headers.get_all("Host")
        if len(hosts) != 1:
            return Refusal("host", f"Forbidden: expected one Host header, got {len(hosts)}.")
        host_header = hosts[0]
        try:
            host, port = _host_port(host_header, "http")
        except ValueError:
            return Refusal("host", f"Forbidden: invalid Host header {host_header!r}.")
        proxied = not is_loopback(host) and self._is_allowed_host(host_header, host)
        if self.loopback_bind and not (is_loopback(host) or proxied):
            return Refusal(
                "host",
                f"Forbidden: this lab only answers to localhost, not to Host {host_header!r} "
                "(add the origin with --allow-origin if a reverse proxy forwards it).",
            )
        if self.token is not None and not self._has_token(path, headers):
            return Refusal(
                "token",
                "Forbidden: this lab needs its access token; open the URL that fltve-lab serve "
                f"printed (it ends in ?{TOKEN_PARAM}=...).",
            )
        if not _is_upgrade(headers):
            params = _query_keys(path)
            bad = [name for name in FORBIDDEN_PAGE_PARAMS if name in params
                   and not (name == "websocket" and own_websocket_param(urlsplit(path).query, urlsplit(path).path,
                                                                        host_header))]
            if bad:
                return Refusal(
                    "query",
                    f"Bad request: this lab does not accept ?{'= or ?'.join(bad)}= in its URL "
                    "(it would connect the page to another server); open the URL that fltve-lab serve printed.",
                    http.HTTPStatus.BAD_REQUEST,
                )
        if _is_upgrade(headers):
            origins = headers.get_all("Origin")
            if not origins:
                return None
            if len(origins) > 1:
                return Refusal("origin", "Forbidden: more than one Origin header.")
            origin = origins[0]
            # Reached through an allowed proxy host, only the allowed origins (exact scheme,
            # host and port) may connect; otherwise the page's own http origin too.
            own = None if proxied else _format_origin("http", host, port)
            try:
                canonical = normalize_origin(origin)
            except ConfigurationError:
                canonical = None  # "null", file:// and other non-http origins
            if canonical is None or (canonical != own and canonical not in self.allowed_origins):
                own = own or ", ".join(sorted(self.allowed_origins))
                return Refusal(
                    "origin",
                    f"Forbidden: websocket connections from {origin!r} are not allowed "
                    f"(this page's origin is {own}; use --allow-origin for a reverse proxy).",
                )
        return None

    def _is_allowed_host(self, host_header: str, host: str) -> bool:
        """Whether the Host header names an allowed origin's host and port: an explicit port
        must be the origin's, no port means the default port of the origin's scheme."""
        explicit = urlsplit(f"//{host_header}").port
        return any(
            allowed_host == host and (port == explicit if explicit is not None else port == default)
            for allowed_host, port, default in self._allowed_host_ports
        )

    def _has_token(self, path: str, headers: Headers) -> bool:
        assert self.token is not None
        expected = self.token.encode()
        for candidate in _query_tokens(path) + self._cookie_tokens(headers):
            # Constant-time: the comparison must not leak how many leading characters match.
            if hmac.compare_digest(_as_bytes(candidate), expected):
                return True
        return False

    def _cookie_tokens(self, headers: Headers) -> list[str]:
        return cookie_values(headers.get_all("Cookie"), token_cookie_name(self.port))

    # -- the hook -----------------------------------------------------------------------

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
            self._count(refusal.reason, f"{_excerpt(refusal.message)} [{_peer(connection)}]")
            return connection.respond(refusal.status, refusal.message + "\n")
        if _is_upgrade(request.headers):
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
                if any(hmac.compare_digest(_as_bytes(t), self.token.encode()) for t in _query_tokens(request.path)):
                    # The client opens its websocket without the page's query string; the
                    # cookie carries the token there. Strict: never sent from another site.
                    response.headers["Set-Cookie"] = (
                        f"{token_cookie_name(self.port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                    )
        return response

    def process_response(self, connection: ServerConnection, request: Request, response: Response) -> None:
        """websockets ``process_response`` hook: the security headers on every response.

        It sees all of them: the page and its files, this guard's refusals, and websockets'
        own (400 for a bad handshake, 426, 500, 503), which ``process_request`` never sees.
        """
        _add_security_headers(response, self._content_security_policy(request))
        return None

    def _content_security_policy(self, request: Request) -> str:
        """The page may connect to its own origin only (and the allowed proxy origins).

        ``connect-src`` governs WebSocket and fetch targets: even a page opened with
        ``?websocket=ws://elsewhere`` cannot reach another server. ``data:`` and ``blob:``
        stay allowed because viser's client fetches its own decoded assets that way.
        """
        sources = ["'self'"]
        hosts = request.headers.get_all("Host")
        try:
            host, port = _host_port(hosts[0], "http") if len(hosts) == 1 else (None, 0)
        except ValueError:
            host = None
        if host is not None:
            own = _format_origin("http", host, port).split("://", 1)[1]
            sources += [f"ws://{own}", f"wss://{own}"]
        for origin in sorted(self.allowed_origins):
            scheme, netloc = origin.split("://", 1)
            sources += [origin, f"{'wss' if scheme == 'https' else 'ws'}://{netloc}"]
        sources += ["data:", "blob:"]
        return (
            f"connect-src {' '.join(sources)}; frame-ancestors 'none'; base-uri 'self'; "
            "form-action 'self'; object-src 'none'"
        )

    def _count(self, reason: str, message: str) -> None:
        with self._lock:
            self.refusals[reason] += 1
            first = self.refusals[reason] == 1
        # A hostile page can retry in a loop: warn once per reason, then only at debug level.
        _log.log(logging.WARNING if first else logging.DEBUG, "refused: %s", message)

    def refuse_share(self, client_id: int, message: object) -> None:
        """Handler for ``ShareUrlRequest`` when sharing is not allowed: count, log, do nothing."""
        self._count("share", f"client {client_id} asked for a public share URL; sharing is disabled (--allow-share)")


def own_websocket_param(query: str, path: str, host: str) -> bool:
    """Whether the page's ``?websocket=`` (if any) names this very page's websocket.

    viser's client puts ``?websocket=ws://host/s/<id>`` in the address bar of every page not at
    ``/`` (its same-server test in ``SearchParamsUtils.ts`` strips only the first "/"), so a
    session tab's reload carries it. Pointing at the lab itself it is harmless (a hostile link
    would point elsewhere); it is stripped by a redirect.
    """
    values = parse_qs(query, keep_blank_values=True).get("websocket", [])
    own = path.rstrip("/")
    return bool(values) and all(v in (f"ws://{host}{own}", f"wss://{host}{own}") for v in values)



def _is_upgrade(headers: Headers) -> bool:
    return any(value.strip().lower() == "websocket" for value in headers.get_all("Upgrade"))


def _query_tokens(path: str) -> list[str]:
    return parse_qs(urlsplit(path).query, keep_blank_values=True).get(TOKEN_PARAM, [])


def _query_keys(path: str) -> set[str]:
    return set(parse_qs(urlsplit(path).query, keep_blank_values=True))


def _as_bytes(text: str) -> bytes:
    """``text`` as bytes for a constant-time comparison; websockets keeps a request's
    non-ASCII bytes as surrogates, which plain ``encode()`` would refuse (an HTTP 500)."""
    return text.encode("utf-8", "surrogateescape")


def _excerpt(text: str, limit: int = 200) -> str:
    """At most ``limit`` characters of ``text`` for a log line (a request can be huge)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def cookie_values(headers: Sequence[str], name: str) -> list[str]:
    """Values of the cookie ``name`` in ``Cookie`` header values, tolerant of the rest.

    ``http.cookies.SimpleCookie`` gives up on the whole header at the first cookie it
    cannot parse, so a malformed cookie set by another local app (cookies are shared by
    every port of a host) would lock the user out. Pairs are split on ``;`` as RFC 6265
    section 5.4 sends them; anything that is not ``name=value`` is skipped.
    """
    found = []
    for header in headers:
        for pair in header.split(";"):
            key, sep, value = pair.strip().partition("=")
            if sep and key.strip() == name:
                value = value.strip()
                if len(value) >= 2 and value[0] == value[-1] == '"':
                    value = value[1:-1]
                found.append(value)
    return found


def _origin_host_port(origin: str) -> tuple[str, int, int]:
    """(host, port, default port of the scheme) of a canonical origin."""
    parts = urlsplit(origin)
    scheme = parts.scheme
    return (parts.hostname or "").rstrip("."), parts.port or _default_port(scheme), _default_port(scheme)


def _add_security_headers(response: Response, policy: str) -> None:
    for name, value in _SECURITY_HEADERS.items():
        if name not in response.headers:
            response.headers[name] = value
    if "Content-Security-Policy" not in response.headers:
        response.headers["Content-Security-Policy"] = policy


def _peer(connection: ServerConnection) -> str:
    try:
        address = connection.remote_address
    except Exception:  # the transport may already be gone; the log line is best effort
        return "unknown peer"
    return f"{address[0]}:{address[1]}" if address else "unknown peer"


def _find_websocket_server(server: viser.ViserServer) -> WebsocketServer:
    """The websockets Server that viser runs for ``server`` (matched by its listening port).

    Viser keeps it only as a local of its event-loop coroutine, so it is found among live
    objects: the one websockets Server whose socket listens on ``server.get_port()``.
    """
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
        raise HardeningError(
            f"found {len(matches)} websockets servers listening on port {port}, expected exactly one; "
            f"viser {viser.__version__} may have changed how it serves (tested with {', '.join(TESTED_VISER)})"
        )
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
            e.g. the public origin of a reverse proxy. The page's own origin is always allowed.
        token: Access token required on every request (``?token=`` or the cookie set on the
            first page load), or None for none. See :func:`make_token`.
        allow_share: Let clients ask for viser's public share tunnel (off: the request is
            refused server-side and no tunnel is ever created).

    Returns:
        The installed :class:`Guard` (its ``refusals`` counter is useful in tests and logs).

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
    ws_server = _find_websocket_server(server)
    original = ws_server.process_request
    if isinstance(getattr(original, "__self__", None), Guard):
        raise HardeningError("this viser server is already hardened")
    if getattr(original, "__name__", None) != "viser_http_server":
        raise HardeningError(
            f"viser's HTTP hook is {original!r}, expected its viser_http_server; "
            f"viser {viser.__version__} changed (tested with {', '.join(TESTED_VISER)})"
        )
    if ws_server.process_response is not None or not hasattr(ws_server, "server_header"):
        raise HardeningError(
            f"viser {viser.__version__} now sets a process_response hook (or websockets moved it); "
            f"cannot add the security headers (tested with {', '.join(TESTED_VISER)})"
        )
    websock = getattr(server, "_websock_server", None)
    handlers = getattr(websock, "_incoming_handlers", None)
    if not allow_share and (not isinstance(handlers, dict) or _messages.ShareUrlRequest not in handlers):
        raise HardeningError(
            f"viser {viser.__version__} no longer registers a ShareUrlRequest handler where expected; "
            f"cannot disable sharing (tested with {', '.join(TESTED_VISER)})"
        )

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


class ServePolicy(NamedTuple):
    """The validated network settings of a lab, the same for the CLI and :func:`serve`.

    Attributes:
        host: Interface to bind.
        port: TCP port (0: the OS chooses).
        token: Access token in force (given, or generated because ``host`` is not loopback).
        token_generated: Whether ``token`` was generated here (then the user must be told).
        allowed_origins: Extra websocket origins, canonical ``scheme://host:port``.
    """

    host: str
    port: int
    token: str | None
    token_generated: bool
    allowed_origins: tuple[str, ...]


def serve_policy(
    host: str, port: int, token: str | None = None, allowed_origins: Sequence[str] = ()
) -> ServePolicy:
    """Check the lab's network settings before anything starts, and apply the lab's policy.

    One place for ``fltve-lab serve`` and the Python API (:func:`fltve_lab.lab.app.serve`,
    :class:`fltve_lab.lab.app.LabServer`): a port out of range or a short token is refused here,
    before a robot is compiled or viser binds and prints anything, and a lab bound beyond
    loopback always gets a token (generated when none is given).

    Args:
        host: Interface to bind (e.g. "127.0.0.1", "0.0.0.0").
        port: TCP port, 0–65535 (0: let the OS choose).
        token: Access token, or None (then one is generated when ``host`` is not loopback).
        allowed_origins: Extra websocket origins (``scheme://host[:port]``).

    Returns:
        The :class:`ServePolicy` to run with.

    Raises:
        ConfigurationError: A bad host, port, token or origin (one line, the valid range named).
    """
    if not isinstance(host, str) or not host.strip():
        raise ConfigurationError(f"host must be an address to bind, e.g. 127.0.0.1 or 0.0.0.0, got {host!r}")
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigurationError(f"port must be an integer in 0–65535 (0 lets the OS choose), got {port!r}")
    if isinstance(allowed_origins, str):
        allowed_origins = (allowed_origins,)
    origins = tuple(normalize_origin(origin) for origin in allowed_origins)
    token = _check_token(token)
    generated = token is None and not is_loopback(host)
    if generated:
        token = make_token()  # exposed on a network: nobody gets in without the printed URL
    return ServePolicy(host, port, token, generated, origins)
