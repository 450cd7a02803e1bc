"""Where one display frame of one session goes, server side (issue 12's capacity goal).

    python benchmarks/frame_cost.py [--frames 750] [--json] [--robot planar6] [--baseline conventional]

One session exactly as the lab draws it (a :class:`~fltve_lab.lab.views.LabView`: scene,
panel, charts) on a viser server with no tab connected, fed by a real engine on an injected
clock: each frame the clock moves 40 ms (the display's 25 Hz), the engine ticks (4 steps at
ι = 0.01 s, each recorded), and the display pushes what it would push. Deterministic: the same
snapshots every run, whatever the machine's load. CPU time of this thread (``time.thread_time``,
so other processes' load does not inflate it) is split into:

* ``engine``: the engine's tick per frame (steps, recording, snapshot);
* ``scene``, ``charts``, ``panel``: :meth:`LabScene.update`, :meth:`LabPlots.update` and
  :meth:`LabGui.update` inside the view's ``atomic()`` (viser's property setters included);
* ``serialise``: what viser's producer does with the frame's messages on its event loop
  (``as_serializable_dict``, msgpack, zstd level 1), repeated here on the captured messages;
* ``client_decode``: what ``tests/wire.py`` (the classroom benchmark's tabs) spends decoding
  the frame (zstd + msgpack of the window's metadata), and the frame's size on the wire.

Prints per-frame medians (ms) and means over the frames (charts are not pushed every frame, so
the mean is what a frame costs on average). The websocket write itself is not included (a
few µs per window in the classroom profile).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
import viser  # noqa: E402
import zstandard  # noqa: E402

from fltve_lab.lab.engine import LabEngine  # noqa: E402
from fltve_lab.lab.settings import LabSettings  # noqa: E402
from fltve_lab.lab.views import LabView  # noqa: E402
from fltve_lab.model.robots import load_robot  # noqa: E402
from tests.wire import decode_window  # noqa: E402

FRAME_S = 0.04
PARTS = ("engine", "scene", "charts", "panel", "serialise", "client_decode")


class _Clock:
    """The engine's wall clock, moved by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _timed(costs: dict[str, list[float]], part: str, method):
    def wrapper(*args, **kwargs):
        started = time.thread_time()
        try:
            return method(*args, **kwargs)
        finally:
            costs[part][-1] += time.thread_time() - started
    return wrapper


def _window(messages: list, zstd: zstandard.ZstdCompressor) -> bytes:
    """The bytes viser's producer sends for ``messages`` (viser/infra/_infra.py _message_producer)."""
    binary: list[memoryview] = []
    serialised = tuple(message.as_serializable_dict(binary) for message in messages)
    inner = msgspec.msgpack.encode({"messages": serialised, "timestampSec": time.perf_counter(),
                                    "binaryBufferLengths": tuple(b.nbytes for b in binary)})
    compressed = zstd.compress(inner)
    return b"".join([len(inner).to_bytes(8, "little"), len(compressed).to_bytes(8, "little"), compressed,
                     *(bytes(b) for b in binary)])


def measure(frames: int, robot_name: str, baseline: str) -> dict:
    robot = load_robot(robot_name)
    clock = _Clock()
    engine = LabEngine(robot, LabSettings(dt=0.01, lam=10.0, baseline=baseline), clock=clock)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    captured: list = []
    # A recording filter that keeps nothing: it sees every queued message, costs nothing.
    server._websock_server.get_message_serializer(lambda message: captured.append(message) and False)
    try:
        view = LabView(server, engine, 25.0, clock=clock)  # 40 ms a frame for its slow layer too
        costs: dict[str, list[float]] = {part: [] for part in PARTS}
        view.scene.update = _timed(costs, "scene", view.scene.update)
        view.plots.update = _timed(costs, "charts", view.plots.update)
        view.gui.update = _timed(costs, "panel", view.gui.update)
        engine.play()
        engine.tick()
        zstd = zstandard.ZstdCompressor(level=1)
        counts, sizes = [], []
        for _ in range(frames + 50):
            for part in PARTS:
                costs[part].append(0.0)
            started = time.thread_time()
            for _ in range(2):  # the engine thread ticks every 20 ms
                clock.now += FRAME_S / 2 + 1e-9
                engine.tick()
            costs["engine"][-1] = time.thread_time() - started
            captured.clear()
            snapshot = engine.take()
            if not view.due(snapshot):
                raise RuntimeError("the engine published no new snapshot for a frame")
            view.push(snapshot)
            started = time.thread_time()
            raw = _window(captured, zstd)
            costs["serialise"][-1] = time.thread_time() - started
            started = time.thread_time()
            decode_window(raw)
            costs["client_decode"][-1] = time.thread_time() - started
            counts.append(len(captured))
            sizes.append(len(raw))
        snapshot = engine.latest
    finally:
        server.stop()
    warm = slice(50, None)  # the first frames build the page and compile
    result = {"frames": frames, "robot": robot_name, "baseline": baseline, "simulated_s": snapshot.time,
              "slow_frames": view.slow_frames, "ms_median": {}, "ms_mean": {}}
    for part in PARTS:
        values = [1e3 * v for v in costs[part][warm]]
        result["ms_median"][part] = statistics.median(values)
        result["ms_mean"][part] = statistics.fmean(values)
    display = ("scene", "charts", "panel", "serialise")
    result["ms_mean"]["display_total"] = sum(result["ms_mean"][p] for p in display)
    result["messages_per_frame_mean"] = statistics.fmean(counts[warm])
    result["bytes_per_frame_mean"] = statistics.fmean(sizes[warm])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=750, help="display frames (40 ms of simulated time each)")
    parser.add_argument("--robot", default="planar6")
    parser.add_argument("--baseline", default="conventional", help="conventional, qp or both (three arms)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = measure(args.frames, args.robot, args.baseline)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.frames} frames of one session ({args.robot}, baseline {args.baseline}), "
          f"{result['simulated_s']:.1f} s simulated, {result['slow_frames']} with the slow layer (charts, traces, readouts)")
    print(f"{'part':14s} {'median ms':>10s} {'mean ms':>10s}")
    for part in PARTS:
        print(f"{part:14s} {result['ms_median'][part]:10.3f} {result['ms_mean'][part]:10.3f}")
    print(f"display total (scene + charts + panel + serialise), mean: {result['ms_mean']['display_total']:.3f} ms")
    print(f"messages per frame {result['messages_per_frame_mean']:.1f}, bytes per frame {result['bytes_per_frame_mean']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
