"""Memory of the lab under the hostile trial's resource attacks (issue 10), as it measured it.

Starts a lab in this process, records 60 simulated seconds, then one raw websocket client
(viser's protocol, ``tests/hostile_client.py``) that never reads sends 200 "Download run"
clicks and 40 MB dropdown strings; RSS is read before, while the client is connected, and
after it left. ``--no-gate`` disables the one-download-per-client gate to show what it
prevents (the message-size cap stays: without it the 40 MB strings alone would be kept).

    python benchmarks/hostile_rss.py [--no-gate]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _proc import rss_mb  # noqa: E402
from hostile_client import WireClient  # noqa: E402

from fltve_lab.lab.app import serve  # noqa: E402
from fltve_lab.lab.settings import LabSettings  # noqa: E402


async def flood(url: str, clicks: int, strings: int) -> float:
    """Click Download ``clicks`` times and send ``strings`` 40 MB values without reading;
    returns the RSS (MB) while the client is still connected."""
    client = await WireClient.open(url)
    await client.pump(1.0)
    download = client.find("Download run (CSV)").uuid
    robot = client.find("Robot · restarts").uuid
    for _ in range(clicks):
        await client.send_update(download, value=True)
    await asyncio.sleep(5.0)  # let the server build and queue whatever it will
    during = rss_mb()
    for _ in range(strings):
        try:
            await client.send_update(robot, value="x" * (40 << 20))
        except Exception:  # noqa: BLE001 - the server closes us at the size cap (1009)
            break
    await client.close()
    return during


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-gate", action="store_true", help="allow any number of downloads in flight per client")
    parser.add_argument("--clicks", type=int, default=200)
    args = parser.parse_args()
    lab = serve("planar6", port=0, block=False, settings=LabSettings(speed=4.0, playing=True), shared=True, draw="server")
    try:
        if args.no_gate:
            lab.gui._downloads.begin = lambda client: True
        lab.engine.wait_for(lambda s: s.time >= 60.0, timeout=120)
        lab.engine.pause()
        time.sleep(1.0)
        before = rss_mb()
        url = f"ws://127.0.0.1:{lab.port}/"
        during = asyncio.run(flood(url, args.clicks, strings=3))
        time.sleep(5.0)
        after = rss_mb()
        print(f"RSS before {before:.0f} MB, with a non-reading client after {args.clicks} download clicks "
              f"{during:.0f} MB (+{during - before:.0f}), after it left {after:.0f} MB (+{after - before:.0f}); "
              f"gate {'off' if args.no_gate else 'on'}; engine alive: {lab.engine.running}")
    finally:
        lab.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
