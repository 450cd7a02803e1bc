"""Instructions per step under callgrind: a speed figure that repeats, where this VM's timings wander.

Usage: ``python benchmarks/instructions.py [--sizes 6 12] [--steps 1000]``

Prints the instructions (callgrind's Ir) per step of the compiled sweep (per configuration-step:
the 80 s paper run's cell λ = 10, ±15°, posture on), of ``simulate()``'s whole-run loop and of one
online ``controller.step`` (FLTVE (18), planarN, posture on, band ±15°, the paper's path, as
``bench_step.py``), and of the conventional step (19).

How: the script runs itself under ``valgrind --tool=callgrind --instr-atstart=no`` and counts only
between two client requests (CALLGRIND_START/STOP_INSTRUMENTATION, from a helper built here with
gcc against valgrind's ``callgrind.h``), for each workload at K and 3K steps; the difference over
2K steps is the cost of a step, free of start-up, loading and the first steps. Needs valgrind and
gcc (Debian: ``valgrind``, ``gcc``). Instructions are not time (an atomic increment or a cache miss
counts one), but they repeat to a few per step run after run whatever else the machine does,
where CPU seconds here move by ±5–10 % between runs and by up to 2× in a noisy minute.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

_HELPER_SOURCE = """#include <valgrind/callgrind.h>
void counting_start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_START_INSTRUMENTATION; }
void counting_stop(void) { CALLGRIND_STOP_INSTRUMENTATION; CALLGRIND_DUMP_STATS_AT("workload"); }
"""


def _workloads(sizes: list[int]):
    """(name, run(steps)) pairs; each run does ``steps`` steps of its workload."""
    import numpy as np

    from benchmarks.bench_step import controllers_for
    from fltve_lab.model.robots import load_robot
    from fltve_lab.run.config import RunConfig
    from fltve_lab.run.simulate import simulate
    from fltve_lab.run.sweep import run_sweep

    def sweep(steps: int) -> None:
        run_sweep(RunConfig(duration=steps * 0.01), gains=(0.1,), widths_deg=(15.0,), postures=(True,), figures=False)

    def loop(n: int):
        robot = load_robot(f"planar{n}")
        return lambda steps: simulate(RunConfig(robot=f"planar{n}", duration=steps * 0.01, path_scale=n / 6.0), robot=robot)

    def online(n: int, name: str):
        path, makers = controllers_for(n)

        def run(steps: int) -> None:
            controller = makers[name]()
            for target in np.array([path.position(k * 0.01) for k in range(steps)]):
                controller.step(target)

        return run

    yield "sweep, per configuration-step", sweep
    for n in sizes:
        yield f"simulate loop n = {n}", loop(n)
        yield f"online step n = {n}", online(n, "fltve_fast")
        yield f"conventional step n = {n}", online(n, "conventional_fast")


def _measure(helper: Path, sizes: list[int], steps: int, report: Path) -> None:
    """Inside valgrind: warm each workload, then count it at ``steps`` and 3 × ``steps``."""
    counting = ctypes.CDLL(str(helper))
    with report.open("w") as out:
        for name, run in _workloads(sizes):
            run(steps)  # load the kernels and build what a first call builds (a short run may take another path)
            for length in (steps, 3 * steps):
                counting.counting_start()
                run(length)
                counting.counting_stop()
                out.write(f"{name}\t{length}\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 12], help="planar arms for the loop and step figures")
    parser.add_argument("--steps", type=int, default=1000, help="K: each workload is counted at K and 3K steps")
    parser.add_argument("--inside", type=str, default=None, help=argparse.SUPPRESS)  # the run under valgrind
    args = parser.parse_args()
    if args.inside:
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
        folder = Path(args.inside)
        _measure(folder / "counting.so", args.sizes, args.steps, folder / "workloads.tsv")
        return 0
    # Checked here, before minutes under valgrind: the tools, K, and each arm (by load_robot's own rule).
    missing = [tool for tool in ("valgrind", "gcc") if shutil.which(tool) is None]
    if missing:
        parser.error(f"needs {' and '.join(missing)} on the PATH (Debian: apt-get install valgrind gcc)")
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    from fltve_lab.errors import FltveError
    from fltve_lab.model.robots import load_robot

    for n in args.sizes:
        try:
            load_robot(f"planar{n}")
        except FltveError as error:
            parser.error(f"--sizes: {error}")
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        (folder / "counting.c").write_text(_HELPER_SOURCE)
        subprocess.run(["gcc", "-O1", "-shared", "-fPIC", "-o", folder / "counting.so", folder / "counting.c"], check=True)
        command = [
            "valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={folder}/callgrind.out",
            sys.executable, __file__, "--inside", temporary, "--steps", str(args.steps), "--sizes", *map(str, args.sizes),
        ]
        environment = dict(os.environ, PYTHONHASHSEED="0", NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        completed = subprocess.run(command, check=False, env=environment, capture_output=True, text=True)
        if completed.returncode != 0:
            print("\n".join(completed.stderr.strip().splitlines()[-5:]), file=sys.stderr)
            return 1
        names = (folder / "workloads.tsv").read_text().splitlines()
        dumps = sorted(folder.glob("callgrind.out.*"), key=lambda path: int(path.name.rsplit(".", 1)[1]))
        totals = [int(next(line for line in dump.read_text().splitlines() if line.startswith("totals:")).split()[1]) for dump in dumps]
    print(f"instructions per step (callgrind Ir; each figure: (count at {3 * args.steps} steps − count at {args.steps}) / {2 * args.steps})")
    for index in range(0, len(names), 2):
        name = names[index].split("\t")[0]
        print(f"  {name:32s} {(totals[index + 1] - totals[index]) / (2 * args.steps):9.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
