"""Load (or compile, the first time) every compiled kernel before timing anything."""

from __future__ import annotations

import time

import numpy as np

from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.model.tasks import PostureTask
from fltve_lab.run import compiled_runs as runs

__all__ = ["warmup"]

_WARM = False


def warmup() -> float:
    """Compile (first time) or load from numba's cache every step kernel; returns seconds taken.

    Once per process (later calls return 0.0 at once). Loading from the cache takes ~0.9 s on an
    idle machine (as the README says), compiling from scratch ~10 s;
    :func:`fltve_lab.run.simulate.simulate` calls this before its timed loop so that ``wall_s`` and
    ``step_us`` measure steps, not compilation.
    """
    global _WARM
    if _WARM:
        return 0.0
    started = time.perf_counter()
    arm = PlanarArm([1.0, 1.0, 1.0])
    q0 = np.array([0.3, -0.4, 0.5])
    band = ConstantBand(q0, 0.2)
    path = PaperPath(arm.position(q0))
    planar = runs.planar_path(path, 2)
    for controller in (
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask()),
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=None),
        ConventionalController(arm, q0, dt=0.01, gain=0.1),
    ):
        # one step of simulate()'s loop per step (controller.step), one compiled (run_steps)
        for engine in (None, runs.compiled_engine(controller)):
            states = np.empty((2, controller.state.size))
            desired = np.empty((2, 2))
            states[0], desired[0] = controller.state, path.position(0.0)
            runs.run_simulate_loop(controller, engine, path, planar, states, desired, 1)
    _WARM = True
    return time.perf_counter() - started
