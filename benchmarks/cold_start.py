"""Cold start of `fltve-lab serve`: time to the page's first byte and to "controllers ready".

Features:

* each trial starts ``fltve-lab serve --port 0`` as a subprocess with an **empty** numba cache
  (a fresh ``NUMBA_CACHE_DIR``), or with a warm one (``--warm``: the cache of the first trial);
* it polls the printed URL and records when the page's first byte arrives, and when the server
  prints ``controllers ready`` (the page then shows Play);
* prints per-trial times and the medians.

Run: ``python benchmarks/cold_start.py [--trials 3] [--warm]``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

URL = re.compile(r"the lab is at (http://\S+)")
READY = re.compile(r"controllers ready in")


def trial(cache_dir: str, timeout_s: float = 180.0) -> tuple[float, float]:
    """(seconds to the page's first byte, seconds to "controllers ready") of one start."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    started = time.perf_counter()
    process = subprocess.Popen(
        [sys.executable, "-m", "fltve_lab.cli", "serve", "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )
    url: list[str] = []
    ready_at: list[float] = []
    found_url = threading.Event()

    def read() -> None:
        for line in process.stdout:
            if not url and (match := URL.search(line)):
                url.append(match.group(1))
                found_url.set()
            if READY.search(line):
                ready_at.append(time.perf_counter() - started)
                return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not found_url.wait(timeout_s):
            raise RuntimeError("no URL printed")
        while True:
            try:
                with urllib.request.urlopen(url[0], timeout=5) as response:
                    response.read(1)
                first_byte = time.perf_counter() - started
                break
            except OSError:
                time.sleep(0.02)
        reader.join(timeout_s)
        if not ready_at:
            raise RuntimeError("the controllers never became ready")
        return first_byte, ready_at[0]
    finally:
        process.terminate()
        process.wait(10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--warm", action="store_true", help="reuse one cache (first trial fills it)")
    args = parser.parse_args()
    firsts, readies = [], []
    with tempfile.TemporaryDirectory() as shared:
        for index in range(args.trials):
            with tempfile.TemporaryDirectory() as fresh:
                first, ready = trial(shared if args.warm else fresh)
            firsts.append(first)
            readies.append(ready)
            print(f"trial {index + 1}: first byte {first:.2f} s, controllers ready {ready:.2f} s", flush=True)
    kind = "warm" if args.warm else "empty"
    print(f"{kind} numba cache, median of {args.trials}: page first byte {statistics.median(firsts):.2f} s, "
          f"controllers ready {statistics.median(readies):.2f} s")


if __name__ == "__main__":
    main()
