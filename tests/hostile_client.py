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
import sys
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import msgspec
from websockets.exceptions import ConnectionClosed
from wire import Tab  # the protocol as the session tests speak it


@dataclass
class WireClient(Tab):
    """A script, not a page: it opens the websocket URL it is given (no page load, no cookies,
    any Origin or none) and may send updates no page sends (any uuid, any field)."""

    url: str = ""

    @classmethod
    async def open(cls, url: str, origin: str | None = None) -> "WireClient":
        client = cls(base=f"http://{urlsplit(url).netloc}", path=urlsplit(url).path or "/", cookies={}, url=url)
        await client.connect(origin or False)
        return client

    def ws_url(self) -> str:
        return self.url  # as given, query (a token) included

    async def send_update(self, uuid: str, **updates: Any) -> None:
        """A ``GuiUpdateMessage`` as given (the page sends only a known control's value)."""
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    async def ready(self, timeout: float = 30.0) -> bool:
        """Read until the server has replayed the lab's current state (``ReplayDoneMessage``)."""
        # A session's page (per-tab GUI) is built after the replay, once the camera is in:
        # wait for its last control too ("Joints shown", the charts' selector).
        return await self.until(lambda: self.replayed and any(c.label == "Joints shown" for c in self.controls.values()),
                                timeout)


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
                    await client.send_update(uuid, value=value)
                    sent["bad values"] += 1
            for label in ("λ (1/s)", "Simulation", "Robot · restarts"):
                uuid = client.find(label).uuid
                for updates in INTERNAL_FIELDS:
                    await client.send_update(uuid, **updates)
                    sent["internal fields"] += 1
            await client.send({"type": "GuiUpdateMessage", "uuid": client.find("λ (1/s)").uuid, "updates": [1, 2]})
            await client.send({"type": "GuiUpdateMessage", "uuid": "no-such-control", "updates": {"value": 1}})
            sent["malformed"] += 2
            download = client.find("Download run (CSV)").uuid
            for _ in range(50):  # clicks from a client that never reads its downloads
                await client.send_update(download, value=True)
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

        async def until(predicate, what: str) -> bool:
            if await client.until(predicate, timeout):
                return True
            problems.append(f"not within {timeout:g} s: {what}")
            return False

        await client.update("Simulation", "Reset")
        await until(lambda: client.sim_time() == 0.0, "Reset brings t back to 0")
        await client.update("Simulation", "Play")
        if await until(lambda: client.sim_time() > 0.3, "Play advances t"):
            start = client.sim_time()
            await until(lambda: client.sim_time() > start + 0.3, "t keeps advancing")
        await client.update("Simulation", "Pause")
        await until(lambda: "paused" in client.markdown(r"step k = ").splitlines()[1], "Pause shows paused")
        paused_at = client.sim_time()
        await client.pump(0.5)
        if client.sim_time() != paused_at:
            problems.append("Pause does not stop t")
        await client.update("Simulation", "Step")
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
                await client.update(label, value)
            except LookupError as error:
                problems.append(str(error))
                continue
            # The server echoes an accepted value to the other clients, not to the sender: the
            # effect is checked where the page shows it, or by a second reading of the state.
            if shows is not None:
                await until(lambda shows=shows: any(shows in c.content for c in client.controls.values()),
                            f"{label} = {value!r} shows {shows!r}")
            if label == "Robot · restarts":  # the display thread then resets "Joints shown" to this arm's
                await until(lambda: len(client.find("Joints shown").props["options"]) == 1 + 3, "planar3's joints offered")
        await client.update("Simulation", "Reset")
        await client.update("Simulation", "Play")
        await until(lambda: client.sim_time() > 0.3, "Play advances t after every control changed")
        await client.update("Simulation", "Pause")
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
