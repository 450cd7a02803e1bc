"""A websocket client that speaks viser's protocol as its browser client does (no rendering).

viser's client (``viser/client/src``) opens ``ws://host:port<page path>`` with the subprotocol
``viser-v<version>``, reports its camera (the server counts it as connected from then on),
and sends msgpack-encoded messages; the server answers with windows framed as in
``viser/infra/_infra.py`` ``_message_producer``: 8-byte decompressed size, 8-byte compressed
size, zstd-compressed msgpack ``{"messages": [...]}``. :func:`open_tab` first does what a
browser tab does with the lab's address: ``GET /`` and follow the redirect to its session's
page, keeping cookies (a reverse proxy's stickiness cookie among them).

Used by the session tests and ``benchmarks/classroom.py``.
"""

from __future__ import annotations

import asyncio
import http.client
import re
import time
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import msgspec
import viser
import zstandard
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

SUBPROTOCOL = f"viser-v{viser.__version__}"
_DECOMPRESS = zstandard.ZstdDecompressor()
_STATUS = re.compile(r"\*\*t = ([0-9.]+) s\*\*")


def decode_window(raw: bytes) -> list[dict]:
    """The messages of one server window."""
    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = _DECOMPRESS.decompress(raw[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


@dataclass
class Control:
    """A GUI element as the page knows it."""

    uuid: str
    kind: str
    props: dict
    value: Any = None

    @property
    def label(self) -> str:
        return str(self.props.get("label", ""))

    @property
    def content(self) -> str:
        return str(self.props.get("_markdown", ""))


@dataclass
class Tab:
    """One tab: its session path, cookies, and the GUI state it has been sent.

    Attributes:
        path: The page path (``/s/<id>/`` for a session, ``/`` for the lecture lab).
        cookies: Cookies the tab's browser holds (name → value).
        frames: Wall times at which the status line changed (one per display frame).
        sim_times: The simulated time t of each such frame.
        received: Every message the server sent, in order.
    """

    base: str
    path: str
    cookies: dict[str, str]
    ws: ClientConnection | None = None
    controls: dict[str, Control] = field(default_factory=dict)
    notifications: list[dict] = field(default_factory=list)
    frames: list[float] = field(default_factory=list)
    sim_times: list[float] = field(default_factory=list)
    received: list[dict] = field(default_factory=list)
    replayed: bool = False
    closed: bool = False

    @property
    def session_id(self) -> str | None:
        match = re.fullmatch(r"/s/([^/]+)/?", self.path.partition("?")[0])
        return match.group(1) if match else None

    def ws_url(self) -> str:
        """The websocket the page's script opens: the page path without its query."""
        return f"ws://{urlsplit(self.base).netloc}{self.path.partition('?')[0].rstrip('/')}"

    async def connect(self, origin: bool | str = True) -> None:
        """Open the websocket the page's script opens, and report a camera (viser counts a
        client as connected from then on, as its client does on connect: CameraControls.tsx).

        Args:
            origin: True sends the page's own Origin, a string that Origin, False none (a script).
        """
        headers = {"Cookie": "; ".join(f"{k}={v}" for k, v in self.cookies.items())} if self.cookies else None
        if origin is True:
            origin = f"http://{urlsplit(self.base).netloc}"
        self.ws = await connect(self.ws_url(), origin=origin or None, subprotocols=[SUBPROTOCOL],
                                additional_headers=headers, max_size=None, open_timeout=20, close_timeout=1)
        self.controls, self.replayed, self.closed = {}, False, False
        await self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -3.0, 2.0],
                         "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 800, "image_width": 1200,
                         "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})

    async def send(self, message: dict) -> None:
        assert self.ws is not None
        await self.ws.send(msgspec.msgpack.encode(message))

    async def update(self, label: str, value: Any) -> None:
        """What the page sends when the user sets the control ``label`` to ``value``."""
        await self.send({"type": "GuiUpdateMessage", "uuid": self.find(label).uuid, "updates": {"value": value}})

    async def pump(self, seconds: float) -> None:
        """Read and apply the server's messages for ``seconds``."""
        assert self.ws is not None
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except (asyncio.TimeoutError, TimeoutError):
                return
            except ConnectionClosed:
                self.closed = True
                return
            if isinstance(raw, bytes):
                now = time.monotonic()
                for message in decode_window(raw):
                    self.received.append(message)
                    self.apply(message, now)

    async def until(self, predicate, timeout: float = 30.0) -> bool:
        """Read until ``predicate()`` holds (LookupError counts as not yet); False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.closed:
            try:
                if predicate():
                    return True
            except LookupError:
                pass
            await self.pump(0.05)
        try:
            return bool(predicate())
        except LookupError:
            return False

    def apply(self, message: dict, now: float) -> None:
        """Bring the tab's GUI state up to date with one server message (received at ``now``)."""
        kind = message.get("type", "")
        uuid = message.get("uuid")
        if kind == "ReplayDoneMessage":
            self.replayed = True
        elif kind.startswith("Gui") and kind.endswith("Message") and "props" in message and uuid:
            self.controls[uuid] = Control(uuid, kind, dict(message["props"]), message.get("value"))
        elif kind == "GuiUpdateMessage" and uuid in self.controls:
            control = self.controls[uuid]
            for name, value in message["updates"].items():
                if name == "value":
                    control.value = value
                else:
                    control.props[name] = value
                    if name == "_markdown":
                        match = _STATUS.match(str(value))
                        if match:
                            self.frames.append(now)
                            self.sim_times.append(float(match.group(1)))
        elif kind == "GuiRemoveMessage":
            self.controls.pop(uuid, None)
        elif kind == "NotificationShowMessage":
            self.notifications.append(message)
        elif kind == "ResetGuiMessage":
            self.controls.clear()

    def find(self, label: str) -> Control:
        """The one control labelled ``label`` (LookupError if none or several)."""
        matches = [c for c in self.controls.values() if c.label == label]
        if len(matches) != 1:
            raise LookupError(f"{len(matches)} controls labelled {label!r}")
        return matches[0]

    def markdown(self, pattern: str) -> str:
        """The content of a markdown element matching ``pattern`` (a regex)."""
        for control in self.controls.values():
            if control.kind == "GuiMarkdownMessage" and re.search(pattern, control.content):
                return control.content
        raise LookupError(f"no markdown matches {pattern!r}")

    def notes(self) -> list[str]:
        """Bodies of the notifications this tab was shown."""
        return [str(n["props"]["body"]) for n in self.notifications]

    def sim_time(self) -> float:
        """t from the status line."""
        match = _STATUS.match(self.markdown(r"^\*\*t = "))
        if match is None:
            raise LookupError("no status line")
        return float(match.group(1))

    async def close(self) -> None:
        if self.ws is not None:
            try:
                await self.ws.close()
            except Exception:  # noqa: BLE001 - the server may have dropped us already
                pass


def http_get(base: str, path: str, cookies: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes, dict[str, str]]:
    """One GET: (status, headers, body, cookies set)."""
    split = urlsplit(base)
    connection = http.client.HTTPConnection(split.hostname, split.port, timeout=20)
    headers = {"Cookie": "; ".join(f"{k}={v}" for k, v in cookies.items())} if cookies else {}
    connection.request("GET", path, headers=headers)
    response = connection.getresponse()
    body = response.read()
    set_cookies = {}
    for value in response.headers.get_all("Set-Cookie") or []:
        name, _, rest = value.partition("=")
        set_cookies[name.strip()] = rest.split(";")[0]
    result = (response.status, {k.lower(): v for k, v in response.getheaders()}, body, set_cookies)
    connection.close()
    return result


def open_tab(base: str, path: str = "/", cookies: dict[str, str] | None = None) -> Tab:
    """What a browser does with the lab's address: GET it, follow redirects (keeping cookies).

    Raises:
        RuntimeError: The page was not served (the status and body are in the message).
    """
    cookies = dict(cookies or {})
    for _ in range(5):
        status, headers, body, set_cookies = http_get(base, path, cookies)
        cookies.update(set_cookies)
        if status in (301, 302, 303, 307, 308):
            path = headers["location"]
            continue
        if status != 200:
            raise RuntimeError(f"GET {path}: HTTP {status}: {body[:300].decode(errors='replace')}")
        return Tab(base, path, cookies)
    raise RuntimeError("too many redirects")
