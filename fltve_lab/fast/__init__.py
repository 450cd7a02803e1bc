"""Compiled (numba) fast paths of the controllers and of batched sweeps.

* :mod:`fltve_lab.fast.kernels`: the step kernels (planar kinematics, ν̃ of (18), the Schur
  complement solve of :func:`fltve_lab.solvers.min_norm_structured` with the same fallback rule,
  the multistep update and the backward difference), in place on preallocated buffers;
* :mod:`fltve_lab.fast.engine`: the Python half that :class:`~fltve_lab.controllers.FltveController`
  and :class:`~fltve_lab.controllers.ConventionalController` use with ``backend="fast"`` (default);
* :mod:`fltve_lab.fast.runs`: whole runs compiled end to end: :func:`fltve_lab.simulate.simulate`'s
  stepping loop (one call per progress chunk, the engine's own kernels), batches parallel over
  configurations (what :func:`fltve_lab.sweep.run_sweep` uses), and the right-hand side of the
  continuous solution (10) that ``fltve-lab reproduce`` integrates.

Kernels are compiled on first use and cached on disk by numba (``cache=True``) in the user
cache folder or ``NUMBA_CACHE_DIR``, never inside the installed package (see :mod:`fltve_lab.fast._jit`). :func:`warmup` compiles or loads them all.
"""

from __future__ import annotations

import time

__all__ = ["warmup"]

_WARM = False


def warmup() -> float:
    """Compile (first time) or load from numba's cache every step kernel; returns seconds taken.

    Once per process (later calls return 0.0 at once). Loading from the cache takes ~0.5 s here,
    compiling from scratch ~10 s; :func:`fltve_lab.simulate.simulate` calls this before its
    timed loop so that ``wall_s`` and ``step_us`` measure steps, not compilation.
    """
    global _WARM
    if _WARM:
        return 0.0
    import numpy as np

    from fltve_lab.controllers import ConventionalController, FltveController
    from fltve_lab.kinematics import PlanarArm
    from fltve_lab.limits import ConstantBand
    from fltve_lab.tasks import PostureTask

    started = time.perf_counter()
    arm = PlanarArm([1.0, 1.0, 1.0])
    q0 = np.array([0.3, -0.4, 0.5])
    band = ConstantBand(q0, 0.2)
    target = arm.position(q0)
    for task in (PostureTask(), None):
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=task).step(target)
    ConventionalController(arm, q0, dt=0.01, gain=0.1).step(target)
    _warm_compiled_loop(arm, q0, band, PostureTask())
    _WARM = True
    return time.perf_counter() - started


def _warm_compiled_loop(arm, q0, band, task) -> None:
    """One step of simulate()'s compiled loop for each algorithm (loads simulate_steps)."""
    import numpy as np

    from fltve_lab.controllers import ConventionalController, FltveController
    from fltve_lab.fast import runs
    from fltve_lab.paths import PaperPath

    path = PaperPath(arm.position(q0))
    spec = runs.path_spec(path, 2)
    for controller in (
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=task),
        ConventionalController(arm, q0, dt=0.01, gain=0.1),
    ):
        engine = runs.compiled_engine(controller)
        states = np.empty((2, controller.state.size))
        desired = np.empty((2, 2))
        states[0], desired[0] = controller.state, path.position(0.0)
        runs.run_simulate_loop(controller, engine, path, spec, states, desired, 1)
