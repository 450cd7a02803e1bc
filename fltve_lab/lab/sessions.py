"""Sessions: one lab per browser tab, resumed after a reload, closed when idle, capped.

A session is an engine (settings, both controllers, clock, history) and the views of the tabs
that show it. Which session a tab belongs to is carried by its **URL path**: a page request
for ``/`` is redirected to ``/s/<id>/``, viser's client then opens its websocket at
``ws://…/s/<id>`` (it builds that URL from the page's path, without the query string), and a
reload keeps the path, so it resumes the same session. A cookie would be shared by every tab
of the browser; the path is the tab's own, so two tabs are two labs.

Which page a request gets is :func:`route`'s answer, inside the hardened request hook
(:attr:`fltve_lab.lab.security.Guard.router`), after the Host, token and Origin checks, for page
loads and websocket handshakes alike:

* ``GET /`` (per-tab sessions): 303 to ``/s/<fresh id>/``, or a 503 page saying the lab is
  full when the cap is reached (a clear page, never a hang). In lecture mode ``/`` is the
  lecture lab itself.
* ``GET /s/<id>/``: viser's page (its client then opens ``ws://…/s/<id>``); a link whose id
  this process did not mint is sent back to ``/`` for a fresh one.
* websocket ``/s/<id>``: a forged or foreign id is refused (403) before viser sees it.

Session ids are unguessable (128 random bits) and validated: the id carries an HMAC of the
random part under a per-process secret, so a client cannot make up ids, and a link from an
earlier process (or another lab behind the same proxy) is refused instead of trusted.
"""

from __future__ import annotations

import base64
import ctypes
import dataclasses
import gc
import hashlib
import hmac
import html
import http
import math
import os
import re
import secrets
import threading
import time as _time
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qsl, urlencode

from websockets.http11 import Request, Response

from fltve_lab.errors import ConfigurationError, FltveError
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.policy import is_upgrade, own_websocket_param, redirect, response

__all__ = ["SessionIds", "LabSession", "SessionManager", "LabFull", "GRACE_S", "IDLE_S", "default_max_sessions",
           "SESSION_PREFIX", "full_message", "full_page", "idle_message", "release_memory", "route"]

GRACE_S = 600.0
"""A session whose tabs are all gone is kept this long (s): a reload within it resumes."""

IDLE_S = 1800.0
"""A session without any input from its tabs for this long (s) is closed (default)."""

SESSIONS_PER_CPU = 15
"""Default cap per CPU (measured: ``benchmarks/classroom.py``, README "Sessions")."""

SESSION_PREFIX = "/s/"
"""URL path prefix of a session page: ``/s/<id>/``."""

_RANDOM_CHARS = 22  # token_urlsafe(16): 128 bits
_MAC_CHARS = 16
_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{%d}\.[A-Za-z0-9_-]{%d}" % (_RANDOM_CHARS, _MAC_CHARS))


def default_max_sessions(cpus: int | None = None) -> int:
    """The default ``--max-sessions``: :data:`SESSIONS_PER_CPU` per CPU this process may use."""
    if cpus is None:
        try:
            cpus = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cpus = os.cpu_count() or 1
    return max(1, SESSIONS_PER_CPU * int(cpus))


def full_message(limit: int) -> str:
    """What a tab beyond the cap is told (the HTTP page and, if it got that far, the lab page)."""
    return (f"The lab is full: all {limit} sessions are in use. Please try again in a few minutes, "
            "or ask the lecturer to raise --max-sessions.")


def idle_message(idle_s: float) -> str:
    """What the tabs of a session closed for idleness are told."""
    return (f"This session was closed after {idle_s / 60.0:g} minutes without any input, and its memory freed. "
            "Reload the page to start a new one.")


class SessionIds:
    """Mints and validates session ids: ``<22 random chars>.<16 chars of HMAC-SHA256>``.

    Args:
        secret: The HMAC key (bytes); a fresh random one by default, so ids of another process
            are not valid here.
    """

    def __init__(self, secret: bytes | None = None):
        self._secret = secret if secret is not None else secrets.token_bytes(32)

    def _mac(self, random_part: str) -> str:
        digest = hmac.new(self._secret, random_part.encode("ascii"), hashlib.sha256).digest()
        return base64.urlsafe_b64encode(digest).decode("ascii")[:_MAC_CHARS]

    def mint(self) -> str:
        """A fresh, valid session id."""
        random_part = secrets.token_urlsafe(16)
        return f"{random_part}.{self._mac(random_part)}"

    def valid(self, session_id: str) -> bool:
        """Whether ``session_id`` is well formed and was minted with this secret."""
        if not isinstance(session_id, str) or not _ID_PATTERN.fullmatch(session_id):
            return False
        random_part, mac = session_id.split(".")
        return hmac.compare_digest(mac, self._mac(random_part))

    def from_path(self, path: str) -> str | None:
        """The session id of a page or websocket path ``/s/<id>`` or ``/s/<id>/`` (query
        ignored), or None if the path names no session. Raises nothing; validity is
        :meth:`valid`'s job."""
        bare = path.partition("?")[0]
        if not bare.startswith(SESSION_PREFIX):
            return None
        rest = bare[len(SESSION_PREFIX):].removesuffix("/")
        return rest if rest and "/" not in rest else None


class LabFull(FltveError):
    """No session can be opened: the cap ``limit`` is reached (the message is for the page)."""

    def __init__(self, limit: int):
        self.limit = limit
        super().__init__(full_message(limit))


class LabSession:
    """One lab: its engine and the views of the tabs showing it.

    Attributes:
        session_id: The id in the tab's URL (None for the shared lecture lab).
        views: Client id → the view built for that tab.
        last_input: When a tab last sent input (manager clock), for the idle timeout.
        detached_at: When the last tab left (manager clock), or None while a tab shows it.
        closed: Why the session was closed, or None while open.
    """

    def __init__(self, session_id: str | None, engine: LabEngine, now: float):
        self.session_id = session_id
        self.engine = engine
        self.views: dict[int, Any] = {}
        self.last_input = now
        self.detached_at: float | None = now
        self.closed: str | None = None
        self.lock = threading.RLock()


class SessionManager:
    """The sessions of one lab process, at most ``max_sessions`` (≥ 1; the next tab is told the
    lab is full). A session whose tabs are gone is kept for ``grace_s`` seconds (a reload or a
    dropped Wi-Fi resumes it), one without any input for ``idle_s`` is closed with a message in
    its tabs; a closed session's engine is stopped and every reference dropped, so its memory
    is freed.

    Args:
        make_engine: Builds a new session's engine (not started).
        clock: Monotonic clock in seconds (injected in tests: no wall-clock sleeps).
        on_open: Called with a new session (e.g. to start its engine).
        on_close: Called with a session being closed, before its references are dropped
            (e.g. to tell its tabs why and stop its engine).
    """

    def __init__(
        self,
        make_engine: Callable[[], LabEngine],
        *,
        max_sessions: int,
        grace_s: float = GRACE_S,
        idle_s: float = IDLE_S,
        clock: Callable[[], float] = _time.monotonic,
        on_open: Callable[[LabSession], None] = lambda session: None,
        on_close: Callable[[LabSession], None] = lambda session: None,
    ):
        if not (isinstance(max_sessions, int) and max_sessions >= 1):
            raise ConfigurationError(f"--max-sessions must be an integer ≥ 1, got {max_sessions!r}")
        for name, value in (("grace period", grace_s), ("idle timeout", idle_s)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"session {name} must be a positive number of seconds, got {value!r}")
        self._make_engine = make_engine
        self.max_sessions = max_sessions
        self.grace_s = float(grace_s)
        self.idle_s = float(idle_s)
        self._clock = clock
        self._on_open = on_open
        self._on_close = on_close
        self._lock = threading.Lock()
        self._sessions: dict[str, LabSession] = {}
        self._opening = 0
        self.ids = SessionIds()

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    @property
    def full(self) -> bool:
        """Whether a new session would be refused now."""
        with self._lock:
            return len(self._sessions) + self._opening >= self.max_sessions

    def sessions(self) -> list[LabSession]:
        """The open sessions (a copy)."""
        with self._lock:
            return list(self._sessions.values())

    def get(self, session_id: str) -> LabSession | None:
        """The open session with this id, or None."""
        with self._lock:
            return self._sessions.get(session_id)

    def claim(self, session_id: str | None) -> LabSession:
        """The session a connecting tab belongs to: the open one with its id (a reload), or a
        new one (a new tab; ``session_id`` None mints an id).

        Raises:
            LabFull: A new session would exceed the cap.
            ConfigurationError: ``session_id`` was not minted by this process.
        """
        if session_id is not None and not self.ids.valid(session_id):
            raise ConfigurationError("this session link is not valid here (an old or altered link): open the lab's address again")
        with self._lock:
            if session_id is not None and session_id in self._sessions:
                return self._sessions[session_id]
            if len(self._sessions) + self._opening >= self.max_sessions:
                raise LabFull(self.max_sessions)
            self._opening += 1
        try:
            engine = self._make_engine()  # outside the lock: building controllers takes a while
            session = LabSession(session_id or self.ids.mint(), engine, self._clock())
            self._on_open(session)
        finally:
            with self._lock:
                self._opening -= 1
        with self._lock:
            winner = self._sessions.setdefault(session.session_id, session)
        if winner is not session:  # two tabs of one link raced: keep the first
            self._on_close(session)
        return winner

    def attached(self, session: LabSession, client_id: int, view: Any) -> None:
        """A tab now shows ``session``."""
        with session.lock:
            session.views[client_id] = view
            session.detached_at = None
            session.last_input = self._clock()

    def detached(self, session: LabSession, client_id: int) -> None:
        """A tab of ``session`` left (closed, reloading, or lost its connection)."""
        with session.lock:
            session.views.pop(client_id, None)
            if not session.views:
                session.detached_at = self._clock()

    def touch(self, session: LabSession) -> None:
        """A tab of ``session`` sent input: it is not idle."""
        session.last_input = self._clock()

    def reap(self) -> list[LabSession]:
        """Close every session past its grace period or its idle timeout; returns them."""
        now = self._clock()
        expired = []
        with self._lock:
            for session in list(self._sessions.values()):
                reason = None
                if session.detached_at is not None and now - session.detached_at >= self.grace_s:
                    reason = "no tab for the grace period"
                elif now - session.last_input >= self.idle_s:
                    reason = idle_message(self.idle_s)
                if reason is not None:
                    session.closed = reason
                    del self._sessions[session.session_id]
                    expired.append(session)
        for session in expired:
            self._close(session)
        return expired

    def close_all(self, reason: str = "the lab stopped") -> None:
        """Close every session (the server is stopping)."""
        with self._lock:
            sessions, self._sessions = list(self._sessions.values()), {}
        for session in sessions:
            session.closed = reason
            self._close(session)

    def _close(self, session: LabSession) -> None:
        try:
            self._on_close(session)
        finally:
            with session.lock:
                session.views.clear()


def release_memory() -> None:
    """Collect closed sessions' cycles and hand free heap back to the OS (glibc keeps freed
    arenas otherwise, so RSS would not show that a closed session's memory was freed)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def full_page(limit: int) -> Response:
    """The HTML page a tab beyond the cap gets: a 503, to try again in a minute."""
    text = html.escape(full_message(limit))
    page = (f"<!doctype html><html lang=en><meta charset=utf-8><title>fltve-lab: the lab is full</title>"
            f"<body style='font-family:sans-serif;max-width:40em;margin:4em auto'>"
            f"<h1>The lab is full</h1><p>{text}</p></body></html>").encode()
    return response(http.HTTPStatus.SERVICE_UNAVAILABLE, page, "text/html; charset=utf-8", Retry_After="60")


def route(request: Request, sessions: SessionManager, *, shared: bool, lecture=None) -> Response | Request | None:
    """The answer to ``request`` (a Response), the request viser should serve instead, or None.

    Args:
        request: The HTTP request or websocket handshake (it passed the security checks).
        sessions: The lab's sessions (ids are minted and validated there).
        shared: Lecture mode (``/`` is the lecture lab, not a redirect).
        lecture: The lecture rules (``shared``): ``/?presenter=TOKEN`` sets the presenter cookie.
    """
    path, _, query = request.path.partition("?")
    ids = sessions.ids
    session_id = ids.from_path(path)
    if is_upgrade(request.headers):
        if session_id is not None and not ids.valid(session_id):
            return response(http.HTTPStatus.FORBIDDEN, b"Forbidden: not a session of this lab.\n", "text/plain")
        return None  # "/" (a script, or the lecture lab) or a valid session: viser's handshake
    if path in ("/", "/index.html"):
        if shared:
            return lecture.presenter_response(query) if lecture is not None else None
        if sessions.full:
            return full_page(sessions.max_sessions)
        # The query goes along (e.g. ?token=, for a client that keeps no cookie).
        return redirect(f"{SESSION_PREFIX}{ids.mint()}/" + (f"?{query}" if query else ""))
    if session_id is not None:
        if not ids.valid(session_id):
            return redirect("/")
        if own_websocket_param(query, path, request.headers.get("Host", "")):
            rest = [(k, v) for k, v in parse_qsl(query, keep_blank_values=True) if k != "websocket"]
            return redirect(path + (f"?{urlencode(rest)}" if rest else ""))
        if sessions.get(session_id) is None and sessions.full:
            return full_page(sessions.max_sessions)
        return dataclasses.replace(request, path="/")  # viser's page; its client keeps our path
    if path.startswith(SESSION_PREFIX):
        return redirect("/")
    return None
