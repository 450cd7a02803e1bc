"""The lab's network policy, as pure functions of a request: which hosts, origins, tokens
and query parameters get in.

Nothing here touches a server: :class:`RequestPolicy` decides on one HTTP request or websocket
handshake from its path and headers (so it is tested without a network), :func:`serve_policy`
checks a lab's host, port, token and origins before anything starts. The hooks that apply the
policy inside viser's websockets server are :mod:`fltve_lab.lab.security`.

Token flow: the printed URL carries ``?token=...``. The viser client builds its websocket URL
from the page URL *without* the query string, so the first page load that presents the right
token also sets an ``HttpOnly; SameSite=Strict`` cookie, which the browser then sends with the
websocket handshake (and with later reloads). Non-browser clients may instead put
``?token=...`` on the websocket URL or send the cookie themselves.
"""

from __future__ import annotations

import hmac
import http
import ipaddress
import re
import secrets
from collections.abc import Sequence
from typing import NamedTuple
from urllib.parse import parse_qs, urlsplit

from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from fltve_lab.errors import ConfigurationError

__all__ = ["RequestPolicy", "Refusal", "ServePolicy", "serve_policy", "FORBIDDEN_PAGE_PARAMS", "TOKEN_PARAM",
           "TOKEN_PATTERN", "make_token", "is_loopback", "host_port", "normalize_origin", "page_url",
           "token_cookie_name", "cookie_values", "strict_cookie", "response", "redirect", "own_websocket_param",
           "is_upgrade", "query_tokens", "holds_token"]

TOKEN_PARAM = "token"
"""Query parameter that carries the access token (page and websocket URLs)."""

TOKEN_PATTERN = re.compile(r"[A-Za-z0-9._~-]{8,256}")
"""What an access token may look like (:func:`make_token` gives one)."""

FORBIDDEN_PAGE_PARAMS = ("websocket", "playbackPath")
"""Query parameters the viser client obeys to connect elsewhere (``App.tsx``); a page request
carrying one is refused (400) so a hostile link cannot point the lab's page at its server."""


class Refusal(NamedTuple):
    """Why a request was refused: a key ("host", "origin", "token", "query", "malformed"), the
    one-line body of the HTTP response, and its status (403 unless the request itself is bad: 400)."""

    reason: str
    message: str
    status: http.HTTPStatus = http.HTTPStatus.FORBIDDEN


def make_token(nbytes: int = 24) -> str:
    """A fresh random access token of ``nbytes`` random bytes (24: 32 characters, 192 bits), made
    of A–Z a–z 0–9 ``-`` ``_``: URL- and cookie-safe."""
    return secrets.token_urlsafe(nbytes)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address or a Host-header host: "127.0.0.1", "[::1]", "localhost",
    "0.0.0.0") names this machine's loopback interface only: 127.0.0.0/8, ::1 and localhost names.
    The empty string (bind to all interfaces) is not loopback.

    Names are judged by their spelling, never resolved: "localhost" and "*.localhost"
    (RFC 6761; browsers pin them to loopback) count, any other name does not, because a
    name that resolves to 127.0.0.1 today is exactly what DNS rebinding exploits.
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


def host_port(netloc: str, scheme: str) -> tuple[str, int]:
    """Lower-cased host (IPv6 without brackets) and port of ``netloc``; ValueError if invalid."""
    parts = urlsplit(f"//{netloc}")
    host = parts.hostname
    if not host or parts.username is not None or parts.password is not None:
        raise ValueError(f"not a host[:port]: {netloc!r}")
    port = parts.port  # raises ValueError on a bad port
    return host.rstrip("."), port if port is not None else 443 if scheme in ("https", "wss") else 80


def _format_origin(scheme: str, host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"{scheme}://{shown}:{port}"


def normalize_origin(origin: str) -> str:
    """The canonical ``scheme://host:port`` form of a web origin, for exact comparison: scheme and
    host lower-cased, the default port made explicit ("https://Lab.Example.org" →
    "https://lab.example.org:443").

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
            host, port = host_port(parts.netloc, scheme)
        except ValueError:
            problem = "it needs a host and an optional numeric port"
    if problem is not None:
        raise ConfigurationError(
            f"allowed origin {origin!r} is not of the form scheme://host[:port] ({problem}), "
            "e.g. https://lab.example.org"
        )
    return _format_origin(scheme, host, port)


def token_cookie_name(port: int) -> str:
    """The token cookie's name for the lab on ``port``. Cookies are shared by every port of a host,
    so the port is in the name: two labs on one machine keep separate cookies."""
    return f"fltve_lab_token_{port}"


def page_url(host: str, port: int, token: str | None = None) -> str:
    """The URL to print and open: ``http://host:port/`` plus ``?token=...`` when one is set.

    ``host`` is what the user should type (for a wildcard bind such as "0.0.0.0" pass the
    machine's address or name: this function does not guess it); ``port`` the one bound.
    """
    shown = f"[{host}]" if ":" in host and not host.startswith("[") else host
    url = f"http://{shown}:{port}/"
    return url if token is None else f"{url}?{TOKEN_PARAM}={token}"


def _check_token(token: str | None) -> str | None:
    if token is None:
        return None
    if not isinstance(token, str) or not TOKEN_PATTERN.fullmatch(token):
        length = len(token) if isinstance(token, str) else type(token).__name__
        raise ConfigurationError(
            "access token must be 8 to 256 characters from A-Z a-z 0-9 . _ ~ - "
            f"(got {length}); make_token() gives a good one"
        )
    return token


class RequestPolicy:
    """The request policy of a lab: the decision on every request, as a pure function of it
    (:class:`fltve_lab.lab.security.Guard` applies it inside the websockets handshake).

    Attributes:
        port: The server's port (names the token cookie).
        loopback_bind: True if the server listens on loopback only; then the Host header
            must name a loopback host (or an allowed origin's host), which stops DNS rebinding.
        allowed_origins: Extra origins (canonical form) whose pages may open the websocket,
            e.g. a reverse proxy's public origin.
        token: The access token, or None.
    """

    def __init__(
        self,
        *,
        port: int,
        loopback_bind: bool,
        allowed_origins: Sequence[str] = (),
        token: str | None = None,
    ):
        if isinstance(allowed_origins, str):
            # A bare string would be iterated character by character.
            allowed_origins = (allowed_origins,)
        self.port = int(port)
        self.loopback_bind = bool(loopback_bind)
        self.allowed_origins = frozenset(normalize_origin(o) for o in allowed_origins)
        self.token = _check_token(token)
        # (scheme, host, port) of each allowed origin, for the Host check: a proxy forwards its
        # public host, with or without the port (then the scheme's default).
        self._allowed_hosts = frozenset((parts.scheme, *host_port(parts.netloc, parts.scheme))
                                        for parts in map(urlsplit, self.allowed_origins))

    def check(self, path: str, headers: Headers) -> Refusal | None:
        """Decide on one HTTP request or websocket handshake (``path``: its target, e.g.
        "/?token=abc"): None lets it through, else the :class:`Refusal`.

        Order: Host (DNS rebinding), then token, then — for websocket upgrades — Origin.

        Origin policy for the websocket: a handshake whose Origin is the page's own (http and
        the Host header's host and port) or in ``allowed_origins`` passes; ``Origin: null``
        and every other Origin get 403. A handshake *without* Origin passes: browsers always
        send one on websocket handshakes (RFC 6455 section 4.1), so a hostile web page cannot
        omit it, while a non-browser client (a script, the soak test) that reaches the port
        could forge any Origin anyway; the token, not the Origin, is what keeps those out.
        """
        hosts = headers.get_all("Host")
        if len(hosts) != 1:
            return Refusal("host", f"Forbidden: expected one Host header, got {len(hosts)}.")
        host_header = hosts[0]
        try:
            host, port = host_port(host_header, "http")
        except ValueError:
            return Refusal("host", f"Forbidden: invalid Host header {host_header!r}.")
        proxied = not is_loopback(host) and self._is_allowed_host(host_header)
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
        if not is_upgrade(headers):
            parts = urlsplit(path)
            params = parse_qs(parts.query, keep_blank_values=True)
            bad = [name for name in FORBIDDEN_PAGE_PARAMS if name in params
                   and not (name == "websocket" and own_websocket_param(parts.query, parts.path, host_header))]
            if bad:
                return Refusal(
                    "query",
                    f"Bad request: this lab does not accept ?{'= or ?'.join(bad)}= in its URL "
                    "(it would connect the page to another server); open the URL that fltve-lab serve printed.",
                    http.HTTPStatus.BAD_REQUEST,
                )
            return None
        origins = headers.get_all("Origin")
        if not origins:
            return None
        if len(origins) > 1:
            return Refusal("origin", "Forbidden: more than one Origin header.")
        origin = origins[0]
        # Reached through an allowed proxy host, only the allowed origins (exact scheme, host and
        # port) may connect; otherwise the page's own http origin too.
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

    def _is_allowed_host(self, host_header: str) -> bool:
        """Whether the (valid) Host header names an allowed origin's host and port: an explicit
        port must be the origin's, no port means the default port of the origin's scheme."""
        return any(host_port(host_header, scheme) == (host, port) for scheme, host, port in self._allowed_hosts)

    def _has_token(self, path: str, headers: Headers) -> bool:
        assert self.token is not None
        cookies = cookie_values(headers.get_all("Cookie"), token_cookie_name(self.port))
        return holds_token(query_tokens(path) + cookies, self.token)

    def content_security_policy(self, request: Request) -> str:
        """The page may connect to its own origin only (and the allowed proxy origins).

        ``connect-src`` governs WebSocket and fetch targets: even a page opened with
        ``?websocket=ws://elsewhere`` cannot reach another server. ``data:`` and ``blob:``
        stay allowed because viser's client fetches its own decoded assets that way.
        """
        sources = ["'self'"]
        hosts = request.headers.get_all("Host")
        try:
            host, port = host_port(hosts[0], "http") if len(hosts) == 1 else (None, 0)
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


def is_upgrade(headers: Headers) -> bool:
    return any(value.strip().lower() == "websocket" for value in headers.get_all("Upgrade"))


def query_tokens(path: str) -> list[str]:
    return parse_qs(urlsplit(path).query, keep_blank_values=True).get(TOKEN_PARAM, [])


def holds_token(candidates: Sequence[str], token: str) -> bool:
    """Whether one of ``candidates`` (from a request) is ``token``, compared in constant time: the
    comparison must not leak how many leading characters match. websockets keeps a request's
    non-ASCII bytes as surrogates, which plain ``encode()`` would refuse (an HTTP 500)."""
    expected = token.encode()
    return any(hmac.compare_digest(value.encode("utf-8", "surrogateescape"), expected) for value in candidates)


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


def strict_cookie(name: str, value: str) -> str:
    """A ``Set-Cookie`` value the browser keeps from scripts (HttpOnly) and never sends from
    another site (SameSite=Strict), for the whole lab (Path=/)."""
    return f"{name}={value}; Path=/; HttpOnly; SameSite=Strict"


def response(status: http.HTTPStatus, body: bytes, content_type: str, **headers: str) -> Response:
    """An answer the lab gives itself, never cached; ``Retry_After="60"`` names the header
    ``Retry-After``."""
    fields = Headers()
    fields["Content-Type"] = content_type
    fields["Content-Length"] = str(len(body))
    fields["Cache-Control"] = "no-store"
    for name, value in headers.items():
        fields[name.replace("_", "-")] = value
    return Response(status.value, status.phrase, fields, body)


def redirect(location: str, **headers: str) -> Response:
    """A 303 to ``location`` (the browser follows it with a GET), with extra ``headers``."""
    return response(http.HTTPStatus.SEE_OTHER, b"", "text/plain", Location=location, **headers)


class ServePolicy(NamedTuple):
    """The validated network settings of a lab, the same for the CLI and :func:`serve`.

    Attributes:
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
    :class:`fltve_lab.lab.server.LabServer`): a port out of range or a short token is refused here,
    before a robot is compiled or viser binds and prints anything, and a lab bound beyond
    loopback always gets a token (generated when none is given). ``port``: 0–65535 (0: the OS
    chooses); ``allowed_origins``: extra websocket origins, ``scheme://host[:port]``.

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
