"""A hostile websocket client for the lab, and a well-behaved one that checks the damage.

Run against a lab (``fltve-lab serve --port 8123``)::

    python tests/hostile_client.py ws://127.0.0.1:8123/ --seconds 10

It speaks viser's protocol exactly as viser's own client does (``viser/client/src``:
``WebsocketInterface.tsx`` sends msgpack-encoded messages with the ``viser-v<version>``
subprotocol; the server answers with windows framed as in ``viser/infra/_infra.py``
``_message_producer``: 8-byte decompressed size, 8-byte compressed size, a zstd-compressed
msgpack ``{"messages": [...]}``, then binary buffers). For the given time it sends, in a loop,
every attack of issue 10: values no control offers (a server path in the robot dropdown,
ι = "1e-12", NaN, 1e308, λ = 1e4, width 180°, speed 100, an unknown "Joints shown"), internal
fields (``update_cb``, ``removed``, ``sync_cb``), 40 MB and 10 MB strings (over the message cap),
download clicks without reading, and malformed messages. Then a second, well-behaved client
checks that the lab advances and that every control still works (:func:`check_lab_works`).
Exit status 0 if the lab survived, 1 otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import msgspec
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed
from wire import SUBPROTOCOL, Control, decode_window  # the protocol as the session tests speak it

@dataclass
class WireClient:
    """One viser websocket client: sends client messages, keeps the GUI state it is sent."""

    ws: ClientConnection
    controls: dict[str, Control] = field(default_factory=dict)
    notifications: list[dict] = field(default_factory=list)
    received: list[dict] = field(default_factory=list)
    closed: bool = False

    @classmethod
    async def open(cls, url: str, origin: str | None = None) -> "WireClient":
        ws = await connect(url, origin=origin, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10,
                           close_timeout=1)
        client = cls(ws)
        # viser counts a client as connected once it reports its camera, as its client does
        # on connect (CameraControls.tsx); until then no callback runs for it.
        await client.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -3.0, 2.0],
                           "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 800, "image_width": 1200,
                           "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})
        return client

    async def send(self, message: dict) -> None:
        await self.ws.send(msgspec.msgpack.encode(message))

    async def update(self, uuid: str, **updates) -> None:
        """What viser's client sends when the user changes a control."""
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    async def pump(self, seconds: float) -> None:
        """Read and apply the server's messages for ``seconds``."""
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
                for message in decode_window(raw):
                    self.received.append(message)
                    self._apply(message)

    async def pump_until(self, predicate, timeout: float = 20.0) -> bool:
        """Read the server's messages until ``predicate()`` holds (or ``timeout`` s pass)."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline or self.closed:
                return False
            await self.pump(0.1)
        return True

    async def ready(self, timeout: float = 30.0) -> bool:
        """Read until the server has replayed the lab's current state (``ReplayDoneMessage``)."""
        # A session's page (per-tab GUI) is built after the replay, once the camera is in:
        # wait for its last control too ("Joints shown", the charts' selector).
        return await self.pump_until(lambda: any(m.get("type") == "ReplayDoneMessage" for m in self.received)
                                     and any(c.label == "Joints shown" for c in self.controls.values()), timeout)

    def notes(self) -> list[str]:
        """Bodies of the notifications this client was shown."""
        return [str(n["props"]["body"]) for n in self.notifications]

    def _apply(self, message: dict) -> None:
        kind = message.get("type", "")
        uuid = message.get("uuid")
        if kind.startswith("Gui") and kind.endswith("Message") and "props" in message and uuid:
            self.controls[uuid] = Control(uuid, kind, dict(message["props"]), message.get("value"))
        elif kind == "GuiUpdateMessage" and uuid in self.controls:
            control = self.controls[uuid]
            for name, value in message["updates"].items():
                if name == "value":
                    control.value = value
                else:
                    control.props[name] = value
        elif kind == "GuiRemoveMessage":
            self.controls.pop(uuid, None)
        elif kind == "NotificationShowMessage":
            self.notifications.append(message)

    def find(self, label: str) -> Control:
        matches = [c for c in self.controls.values() if c.label == label]
        if len(matches) != 1:
            raise LookupError(f"{len(matches)} controls labelled {label!r}; known: {sorted(c.label for c in self.controls.values())}")
        return matches[0]

    def markdown(self, pattern: str) -> str:
        """The content of the one markdown element matching ``pattern`` (a regex)."""
        for control in self.controls.values():
            if control.kind == "GuiMarkdownMessage" and re.search(pattern, control.content):
                return control.content
        raise LookupError(f"no markdown matches {pattern!r}")

    def sim_time(self) -> float:
        """t from the status line ("**t = 1.234 s** · step k = ...")."""
        match = re.search(r"t = ([0-9.]+) s", self.markdown(r"step k = "))
        assert match is not None
        return float(match.group(1))

    async def close(self) -> None:
        try:
            await self.ws.close()
        except Exception:  # noqa: BLE001 - the server may already have dropped us (it should)
            pass


# ---------------------------------------------------------------- the attacks

BAD_VALUES: dict[str, list[Any]] = {
    "Robot · restarts": ["/proc/kmsg", "/proc/self/mem", "/etc/passwd", "planar6/../../etc/shadow", 7, None],
    "ι (sampling gap, s)": ["1e-12", "0.0001", 0.01, ""],
    "λ (1/s)": [1e4, float("nan"), 1e308, float("inf"), -1.0, "10", 10.25, True],
    "Limit width ± (°)": [180.0, 0.0, float("nan"), 1e308],
    "Speed (sim s / wall s)": [100.0, 0.0, -4.0, 0.051],
    "Joints shown": ["joint 99", "", 3],
    "Path l_d(t)": ["/etc/passwd", "paper"],
    "Posture task Σq̇ = 0 (layer 4)": ["yes", 1, None],
    "Layer-4 task · at once": ["lock:99", "couple:1,1"],
    "Noise seed": [2**40, -1, 1.5],
    "σ_q joints (rad)": [1.0, float("nan"), -0.1, 1e-7],
    "Simulation": ["Explode", "play"],
}
"""Values no control offers, by control label (each must be refused)."""

INTERNAL_FIELDS: list[dict] = [{"update_cb": []}, {"removed": True}, {"sync_cb": None}, {"value": 20.0, "update_cb": []},
                               {"props": {}}, {"gui_api": None}, {}]
"""Internal fields of a control a client may not set (viser would setattr them)."""


async def attack(url: str, seconds: float, origin: str | None = None) -> dict[str, int]:
    """Send every attack in a loop for ``seconds``; returns how many of each were sent."""
    sent = {"bad values": 0, "internal fields": 0, "downloads": 0, "malformed": 0, "huge": 0, "connections": 0}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        client = await WireClient.open(url, origin)
        sent["connections"] += 1
        try:
            await client.ready()
            for label, values in BAD_VALUES.items():
                uuid = client.find(label).uuid
                for value in values:
                    await client.update(uuid, value=value)
                    sent["bad values"] += 1
            for label in ("λ (1/s)", "Simulation", "Robot · restarts"):
                uuid = client.find(label).uuid
                for updates in INTERNAL_FIELDS:
                    await client.update(uuid, **updates)
                    sent["internal fields"] += 1
            await client.send({"type": "GuiUpdateMessage", "uuid": client.find("λ (1/s)").uuid, "updates": [1, 2]})
            await client.send({"type": "GuiUpdateMessage", "uuid": "no-such-control", "updates": {"value": 1}})
            sent["malformed"] += 2
            download = client.find("Download run (CSV)").uuid
            for _ in range(50):  # clicks from a client that never reads its downloads
                await client.update(download, value=True)
                sent["downloads"] += 1
            await asyncio.sleep(0.3)  # not reading: the server's buffer for us is all it has
        except ConnectionClosed:
            pass
        finally:
            await client.close()
        # Each of these ends its own connection (viser drops a client whose message it cannot
        # decode; websockets closes one over the size cap with 1009): nothing may outlive it.
        for raw in (msgspec.msgpack.encode({"type": "NoSuchMessage" + "x" * 100_000}), b"\xc1 not msgpack",
                    msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "x", "updates": {"value": "x" * (10 << 20)}}),
                    msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "x", "updates": {"value": "y" * (40 << 20)}})):
            hostile = await WireClient.open(url, origin)
            sent["connections"] += 1
            try:
                await hostile.ws.send(raw)
                await hostile.pump(0.3)
            except ConnectionClosed:
                pass
            finally:
                await hostile.close()
            sent["huge" if len(raw) > 1 << 20 else "malformed"] += 1
    return sent


# ---------------------------------------------------------------- the check


async def check_lab_works(url: str, origin: str | None = None, timeout: float = 30.0) -> list[str]:
    """A well-behaved client: the lab advances and every control acts. Returns the problems."""
    problems: list[str] = []
    client = await WireClient.open(url, origin)
    try:
        await client.ready()
        run = client.find("Simulation").uuid

        async def until(predicate, what: str) -> bool:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                await client.pump(0.2)
                try:
                    if predicate():
                        return True
                except LookupError:
                    pass
            problems.append(f"not within {timeout:g} s: {what}")
            return False

        await client.update(run, value="Reset")
        await until(lambda: client.sim_time() == 0.0, "Reset brings t back to 0")
        await client.update(run, value="Play")
        if await until(lambda: client.sim_time() > 0.3, "Play advances t"):
            start = client.sim_time()
            await until(lambda: client.sim_time() > start + 0.3, "t keeps advancing")
        await client.update(run, value="Pause")
        await until(lambda: "paused" in client.markdown(r"step k = ").splitlines()[1], "Pause shows paused")
        paused_at = client.sim_time()
        await client.pump(0.5)
        if client.sim_time() != paused_at:
            problems.append("Pause does not stop t")
        await client.update(run, value="Step")
        await until(lambda: client.sim_time() > paused_at, "Step advances t by ι")

        changes = [("λ (1/s)", 12.5, "h = λι = 12.5 × 0.01"), ("Speed (sim s / wall s)", 2.0, None),
                   ("Limit width ± (°)", 20.0, None), ("ι (sampling gap, s)", "0.02", "h = λι = 6.5 × 0.02"),
                   ("Path l_d(t)", "circle (r = 0.5 m)", None), ("Posture task Σq̇ = 0 (layer 4)", False, None),
                   ("Robot · restarts", "planar3", None), ("Layer-4 task · at once", "none", None),
                   ("Limits q±(t) · restarts", "shrinking ±w → ±w/2 (τ = 10 s)", None),
                   ("FLTVE formula · restarts", "Euler forward", "Euler forward: order 1"),
                   ("σ_q joints (rad)", 1e-4, None), ("Joints shown", "q2 (joint2)", None),
                   ("Baseline", "both: (19) and QP IK", "QP IK (pink)"), ("Show baseline(s)", False, None)]
        for label, value, shows in changes:
            try:
                control = client.find(label)
            except LookupError as error:
                problems.append(str(error))
                continue
            await client.update(control.uuid, value=value)
            # The server echoes an accepted value to the other clients, not to the sender: the
            # effect is checked where the page shows it, or by a second reading of the state.
            if shows is not None:
                await until(lambda shows=shows: any(shows in c.content for c in client.controls.values()),
                            f"{label} = {value!r} shows {shows!r}")
        await client.update(run, value="Reset")
        await client.update(run, value="Play")
        await until(lambda: client.sim_time() > 0.3, "Play advances t after every control changed")
        await client.update(run, value="Pause")
    finally:
        await client.close()
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url", help="the lab's websocket URL, e.g. ws://127.0.0.1:8123/ (add ?token=... if set)")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to attack (default: %(default)s)")
    parser.add_argument("--origin", default=None, help="Origin header to send (default: none, as a script)")
    args = parser.parse_args(argv)
    sent = asyncio.run(attack(args.url, args.seconds, args.origin))
    print("sent: " + ", ".join(f"{count} {kind}" for kind, count in sent.items()), flush=True)
    problems = asyncio.run(check_lab_works(args.url, args.origin))
    for problem in problems:
        print(f"PROBLEM: {problem}", flush=True)
    print("the lab survived" if not problems else "the lab did NOT survive", flush=True)
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
