"""simulate()'s run loop, the compiled ż of (10) and the kernels' warm-up: the Python halves of
:mod:`fltve_lab.numerics.loop`."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from fltve_lab.control.controllers import ConventionalController, FltveController, MultistepController
from fltve_lab.control.step_engine import ConventionalEngine, FltveEngine, StepEngine
from fltve_lab.errors import DivergenceError
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import CirclePath, PaperPath
from fltve_lab.model.tasks import PostureTask
from fltve_lab.numerics import status as S
from fltve_lab.numerics.loop import continuous_rate_planar, run_steps
from fltve_lab.numerics.planar import PATH_CIRCLE, PATH_PAPER, PlanarPath
from fltve_lab.numerics.state import new_step_state, set_step_settings

RATE_STEP = 2e-3
"""Step δ (s) of the central difference for l̇_d(t) in (10): truncation δ⁴|l_d⁽⁵⁾|/30 and
round-off ε|l_d|/δ balance near a few ms on the paper's path (both ≲ 1e-12 m/s)."""

if TYPE_CHECKING:  # pragma: no cover
    from collections.abc import Callable

    from fltve_lab.model.paths import Path
    from fltve_lab.run.reference import ContinuousSystem

__all__ = ["CompiledLoop", "RATE_STEP", "compiled_engine", "continuous_rate_function", "planar_path",
           "run_simulate_loop", "warmup"]


class CompiledLoop(NamedTuple):
    """What :func:`run_simulate_loop` measured (the traces are written into the caller's arrays).

    Attributes:
        done: Steps committed (K unless the run diverged).
        failure: None, or the DivergenceError message of the step that failed (step ``done``).
        wall_s: Wall time of the stepping alone (compiled chunks plus any per-step fallbacks).
        step_times: Per-step cost for each committed step, seconds: a step of a compiled chunk is
            counted at its chunk's mean (chunk wall time / its steps), a step run through
            ``controller.step`` (a fallback) at its own wall time. Its median is ``step_us``.
    """

    done: int
    failure: str | None
    wall_s: float
    step_times: np.ndarray


def planar_path(path: "Path", m: int) -> PlanarPath | None:
    """The :class:`~fltve_lab.numerics.planar.PlanarPath` of a paper path or circle in m dimensions, else None."""
    if type(path) is PaperPath and path.dim == m:
        size, period, kind = float(path.scale), 0.0, PATH_PAPER
    elif type(path) is CirclePath and path.dim == m:
        size, period, kind = float(path.radius), float(path.period), PATH_CIRCLE
    else:
        return None
    offset = np.ascontiguousarray(path.offset, dtype=np.float64)
    basis = np.ascontiguousarray(path.basis, dtype=np.float64).ravel()
    return PlanarPath(kind, offset, basis, size, period)


def compiled_engine(controller: "MultistepController") -> "StepEngine | None":
    """The controller's engine if its whole run can go through :func:`~fltve_lab.numerics.loop.run_steps`, else None.

    Covered: a planar arm with the structured solver, no active disturbance, and for
    FLTVE a :class:`~fltve_lab.model.limits.ConstantBand` with no task or a
    :class:`~fltve_lab.model.tasks.PostureTask` (the settings the engine caches between steps, so one
    synchronisation before the loop holds for the whole run).
    """
    engine = controller.engine
    if not engine.planar or getattr(controller, "solver", None) == "pinv":  # pinv: every step literal
        return None
    disturbance = controller.disturbance
    if disturbance is not None and disturbance.active:
        return None
    if type(engine) is FltveEngine:
        if type(controller.limits) is not ConstantBand:
            return None
        if not (controller.task is None or type(controller.task) is PostureTask):
            return None
    elif type(engine) is not ConventionalEngine:
        return None
    return engine


def run_simulate_loop(
    controller: "MultistepController",
    engine: "StepEngine | None",
    path: "Path",
    planar: PlanarPath | None,
    states: np.ndarray,
    desired: np.ndarray,
    steps: int,
    progress: "Callable[[int, int], None] | None" = None,
    report_every: int = 1,
) -> CompiledLoop:
    """The one run loop of simulate(): through :func:`~fltve_lab.numerics.loop.run_steps` chunk by chunk, or per step.

    The chunks run on the controller's own :class:`~fltve_lab.numerics.state.StepState`, through the
    step kernels ``controller.step`` calls; a step that is not a plain committed one (a pinv/lstsq
    fallback, a divergence) goes through ``controller.step``, so the traces are the per-step loop's, bit for bit.

    Args:
        controller: The controller at t₀ (its ``step_index`` is kept in step).
        engine, planar: ``compiled_engine(controller)``, ``planar_path(path, m)``; either None: every step
            through ``controller.step``.
        path: The desired path (used for the steps run through ``controller.step``).
        states: (K+1, width) array, row 0 = z(t₀); rows 1 … done are filled.
        desired: (K+1, m) array, row 0 = l_d(t₀); rows 1 … done are filled.
        steps: K.
        progress, report_every: progress(k, K) is called whenever k reaches a multiple of ``report_every``,
            exactly like the per-step loop; the chunks end there. Without it the whole run is one compiled call.
    """
    compiled = engine is not None and planar is not None
    h, dt = float(controller.gain), float(controller.dt)
    if compiled:
        conventional = type(engine) is ConventionalEngine
        engine.sync(controller)  # as engine.step does; constant for the whole run (compiled_engine)
        state = engine.state
    step_times = np.empty(steps)
    clock = time.perf_counter
    failure = None
    k = 0
    loop_start = clock()
    while k < steps:
        count, status = 0, S.FALLBACK  # per step: every step through the controller
        if compiled:
            stop = min(steps, (k // report_every + 1) * report_every) if progress is not None else steps
            started = clock()
            count, status = run_steps(state, conventional, h, dt, planar, k, stop, states, desired, None, 0.0)
        if count:
            step_times[k : k + count] = (clock() - started) / count
        controller.step_index += count
        k += count
        if status != S.OK:
            # Per step, a fallback (pinv/lstsq) or a divergence: this one step through the controller,
            # which does the fallback or raises the DivergenceError with its message (nothing committed).
            started = clock()
            try:
                controller.step(desired[k])
            except DivergenceError as error:
                failure = str(error)
                break
            step_times[k] = clock() - started  # the controller step alone
            states[k + 1] = controller.state
            desired[k + 1] = path.position((k + 1) * dt)
            k += 1
        if progress is not None and k % report_every == 0:
            progress(k, steps)
    wall_s = clock() - loop_start
    return CompiledLoop(k, failure, wall_s, step_times[:k])


def continuous_rate_function(system: "ContinuousSystem") -> "Callable[[float, np.ndarray], np.ndarray] | None":
    """A compiled ``rate(t, z)`` for a :class:`~fltve_lab.run.reference.ContinuousSystem`, or None.

    Covered: what :func:`compiled_engine` covers, on a path :func:`planar_path` knows (paper, circle).
    It evaluates l_d and l̇_d with the operations of ``system.nu`` (``path.position``,
    :func:`fltve_lab.run.reference.path_rate`) and falls back to ``system.rate`` (the literal pinv) where
    the Schur complement does, so it equals ``system.rate`` to rounding (~1e-15).
    """
    controller = system.controller
    planar = planar_path(system.path, 2)
    if compiled_engine(controller) is None or planar is None:
        return None
    kinematics = controller.kinematics
    n = kinematics.n_joints
    j = 0 if controller.task is None else 1
    state = new_step_state(n, 2, j, 1, 3 * n, 0)
    arrays = state.arrays()
    arrays.link_lengths[:] = kinematics.link_lengths
    arrays.band[:n] = controller.limits.center
    arrays.band[n : 2 * n] = controller.limits.half_width
    arrays.task[: j * n] = 1.0  # posture: A = 1ᵀ, B = 0, d = 0
    arrays.home[:] = controller.home
    set_step_settings(state, float(controller.home_gain), 0, False, False, False)
    work = np.zeros(8)
    lam = float(controller.gain)

    def rate(t: float, z: np.ndarray) -> np.ndarray:
        out = np.empty(3 * n)
        status = continuous_rate_planar(
            state, np.ascontiguousarray(z, dtype=np.float64), float(t), planar, RATE_STEP, lam, out, work
        )
        if status != S.OK:
            return system.rate(t, z)
        return out

    return rate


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
    planar = planar_path(path, 2)
    for controller in (
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask()),
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=None),
        ConventionalController(arm, q0, dt=0.01, gain=0.1),
    ):
        # one step of simulate()'s loop per step (controller.step), one compiled (run_steps)
        for engine in (None, compiled_engine(controller)):
            states = np.empty((2, controller.state.size))
            desired = np.empty((2, 2))
            states[0], desired[0] = controller.state, path.position(0.0)
            run_simulate_loop(controller, engine, path, planar, states, desired, 1)
    _WARM = True
    return time.perf_counter() - started
