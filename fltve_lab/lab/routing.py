"""Which page a request gets: a session link for a new tab, the session's page, or "the lab is full".

Runs inside the hardened request hook (:attr:`fltve_lab.lab.security.Guard.router`), after
the Host, token and Origin checks, for page loads and websocket handshakes alike:

* ``GET /`` (per-tab sessions): 303 to ``/s/<fresh id>/``, or a 503 page saying the lab is
  full when the cap is reached (a clear page, never a hang). In lecture mode ``/`` is the
  lecture lab itself.
* ``GET /s/<id>/``: viser's page (its client then opens ``ws://…/s/<id>``); a link whose id
  this process did not mint is sent back to ``/`` for a fresh one.
* websocket ``/s/<id>``: a forged or foreign id is refused (403) before viser sees it.
"""

from __future__ import annotations

import dataclasses
import http
import html
from urllib.parse import parse_qsl, urlencode

from websockets.http11 import Request, Response

from fltve_lab.lab.policy import is_upgrade, own_websocket_param, redirect, response
from fltve_lab.lab.sessions import SESSION_PREFIX, SessionManager, full_message

__all__ = ["route", "full_page"]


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
