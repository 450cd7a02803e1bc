"""Parameter sweeps: a grid over algorithm × home gain c × ι × posture × width × h, run as a batch.

One sweep compares FLTVE (18), the conventional controller (19) and QP-based IK cell for cell; the
home gain c of FLTVE's repeatable variant is FLTVE's alone (the others run once, at c = 0). Each cell
gets the metrics :func:`~fltve_lab.run.simulate.simulate` would report. The FLTVE cells simulate()
would run compiled, on the paper's path or a circle, run in parallel over the CPU cores
(:func:`fltve_lab.numerics.loop.sweep_planar_fltve`, the one run loop in parallel); the others, and a
cell that diverges (so that its metrics cover the steps it did take), run through :func:`simulate`.

Outputs: ``sweep.csv`` (one row per cell) and, per (algorithm, c, ι, posture), a heatmap PNG of the
steady error (log10 m) and of the worst limit margin (rad; > 0: a joint left its band) over h × width.
"""

from __future__ import annotations

import csv
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import numba
import numpy as np

from fltve_lab.control.controllers import check_home_gain
from fltve_lab.run.cycles import path_period
from fltve_lab.errors import ConfigurationError
from fltve_lab.formulas import FORMULAS, get_formula
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.numerics.loop import SUMMARY_FIELDS, sweep_planar_fltve
from fltve_lab.run.compiled_runs import compiled_engine, planar_path
from fltve_lab.run.config import ALGORITHMS, RunConfig, build_controller, build_path, initial_joints
from fltve_lab.run.simulate import simulate

__all__ = ["SweepCell", "SweepResult", "run_sweep", "CSV_COLUMNS", "DEFAULT_GAINS", "DEFAULT_WIDTHS_DEG"]

DEFAULT_GAINS: tuple[float, ...] = (0.02, 0.05, 0.1, 0.15, 0.2, 0.23)
"""h = λι of the default grid: up to just below (18)'s stable limit 0.2397."""

DEFAULT_WIDTHS_DEG: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0, 20.0, 30.0)
"""Band half widths (degrees) of the default grid, around the paper's 15°."""

CSV_COLUMNS = (
    "algorithm", "robot", "path", "dt", "gain", "lam", "width_deg", "posture", "home_gain", "duration", "steps",
    "steady_error_median", "steady_error_max", "max_limit_violation", "max_posture_drift",
    "fallback_steps", "cycles", "cycle_change", "engine", "failure",
)


@dataclass(frozen=True)
class SweepCell:
    """One grid cell: its ``config``, the run's :class:`~fltve_lab.run.results.RunMetrics` (steps: K unless it
    diverged) and :class:`~fltve_lab.run.cycles.CycleMetrics`, the ``fallback_steps`` whose W⁺ν took the pinv
    fallback (compiled engine only; −1 unknown), the ``engine`` ("compiled" or "simulate") and the ``failure``
    (None, or why the run stopped early)."""

    config: RunConfig
    steps: int
    steady_error_median: float
    steady_error_max: float
    max_limit_violation: float
    max_posture_drift: float
    fallback_steps: int
    engine: str
    failure: str | None
    cycles: int | None = None
    cycle_change: float | None = None

    def row(self, robot_name: str) -> dict:
        """The CSV row."""
        c = self.config
        return {
            "algorithm": c.algorithm, "robot": robot_name, "path": c.path, "dt": c.dt, "gain": c.gain, "lam": c.gain / c.dt,
            "width_deg": c.width_deg, "posture": int(c.posture), "home_gain": c.home_gain, "duration": c.duration,
            "steps": self.steps,
            "steady_error_median": self.steady_error_median, "steady_error_max": self.steady_error_max,
            "max_limit_violation": self.max_limit_violation, "max_posture_drift": self.max_posture_drift,
            "fallback_steps": self.fallback_steps,
            "cycles": "" if self.cycles is None else self.cycles,
            "cycle_change": "" if self.cycle_change is None else self.cycle_change,
            "engine": self.engine, "failure": self.failure or "",
        }


@dataclass
class SweepResult:
    """The ``cells`` of a sweep, one :class:`SweepCell` per configuration in grid order (algorithm, home gain,
    ι, posture, width, h); the CSV and heatmaps written; the wall time ``wall_s`` (s) of the runs and the
    ``configuration_steps`` they took (Σ over cells)."""

    cells: list[SweepCell]
    robot_name: str
    wall_s: float
    configuration_steps: int
    csv_path: FilePath | None = None
    figures: list[FilePath] = field(default_factory=list)

    @property
    def throughput(self) -> float:
        """Configuration-steps per second."""
        return self.configuration_steps / self.wall_s if self.wall_s > 0 else float("nan")


def _positive_values(name: str, values: Sequence[float]) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise ConfigurationError(f"{name} must be one or more positive numbers, got {list(values)}")
    return values


def _compiled_cells(configs: Sequence[RunConfig], robot: Robot, q0: np.ndarray) -> list[int]:
    """The indices of the FLTVE cells that simulate() would run compiled, by its one rule
    (:func:`~fltve_lab.run.compiled_runs.compiled_engine`) and a formula the kernel can look up.

    The rule reads the arm, the algorithm, the task, the band's kind, the solver and the
    disturbance, never ι, h, the band's width or c; of what a grid varies, only the algorithm and
    the posture (the task) reach it. So it is asked of one controller per (algorithm, task), not of
    each cell's: building a controller costs ~0.7 ms, ~10 % of a cell's compiled run.
    """
    verdicts: dict[tuple[str, str, str], bool] = {}
    compiled = []
    for index, config in enumerate(configs):
        key = (config.algorithm, config.task_name, config.formula_name)
        if key not in verdicts:
            verdicts[key] = (
                config.algorithm == "fltve"
                and config.formula_name in FORMULAS
                and compiled_engine(build_controller(config, robot, q0)) is not None
            )
        if verdicts[key]:
            compiled.append(index)
    return compiled


def _simulate_cell(config: RunConfig, robot: Robot) -> SweepCell:
    result = simulate(config, robot=robot)
    metrics = result.metrics
    return SweepCell(
        config, metrics.steps, metrics.steady_error_median, metrics.steady_error_max,
        metrics.max_limit_violation, metrics.max_posture_drift, -1, "simulate", result.failure,
        result.cycles.cycles, result.cycles.cycle_change,
    )


def run_sweep(
    base: RunConfig | None = None,
    *,
    gains: Sequence[float] = DEFAULT_GAINS,
    widths_deg: Sequence[float] = DEFAULT_WIDTHS_DEG,
    postures: Sequence[bool] = (True, False),
    dts: Sequence[float] | None = None,
    home_gains: Sequence[float] | None = None,
    algorithms: Sequence[str] | None = None,
    out_dir: str | FilePath | None = None,
    figures: bool = True,
    progress: Callable[[int, int], None] | None = None,
    robot: Robot | None = None,
    batch_steps: int = 2_000_000,
) -> SweepResult:
    """Run the grid algorithms × dts × postures × widths_deg × gains around ``base``; write CSV and heatmaps.

    Args:
        base: Settings shared by every cell (robot, path, duration, q0, formula, start-up, ...);
            the paper's Section V experiment by default. Its ``algorithm``, ``dt``, ``gain``,
            ``width_deg`` and ``posture`` are replaced by the grid's. Its ``formula`` applies to
            the FLTVE cells; the other algorithms keep their own.
        gains: Values of h = λι.
        widths_deg: Half widths of the band q(t₀) ± w, degrees.
        postures: Layer 4 on (True) and/or off (False).
        dts: Sampling gaps ι in seconds; default ``(base.dt,)``.
        home_gains: Home gains c (1/s) of FLTVE's repeatable variant (0 = the paper's step);
            default ``(base.home_gain,)``. Heatmaps are drawn per value.
        algorithms: Any of :data:`fltve_lab.run.config.ALGORITHMS`; default ``(base.algorithm,)``.
        out_dir: Where to write ``sweep.csv`` and ``heatmap_*.png`` (created); None writes nothing.
        figures: Whether to draw the heatmaps (needs ``out_dir``).
        progress: Called as progress(done_cells, total_cells) after each batch.
        robot: A loaded robot (default ``load_robot(base.robot, base.ee_frame, base.axes)``).
        batch_steps: Configuration-steps per compiled batch (between progress reports).

    Raises:
        ConfigurationError: An empty or non-positive grid axis, an unknown algorithm, or any
            setting RunConfig rejects (the message names it).
    """
    base = base or RunConfig()
    algorithms = _algorithms(algorithms if algorithms is not None else (base.algorithm,))
    gains = _positive_values("gains (h)", gains)
    widths = tuple(float(w) for w in widths_deg)
    if not widths or not all(np.isfinite(w) and 0 <= w <= 180 for w in widths):
        raise ConfigurationError(f"widths must be one or more angles between 0 and 180 degrees, got {list(widths)}")
    postures = tuple(bool(p) for p in postures)
    if not postures:
        raise ConfigurationError("postures must list True and/or False")
    dts = _positive_values("dts (ι, s)", dts if dts is not None else (base.dt,))
    home_gains = tuple(home_gains) if home_gains is not None else (base.home_gain,)
    if not home_gains:
        raise ConfigurationError("home gains must list one or more values c >= 0 (1/s)")
    home_gains = tuple(check_home_gain(c) for c in home_gains)
    configs = [
        base.with_(
            algorithm=algorithm, formula=base.formula if algorithm == "fltve" else None,
            dt=dt, posture=posture, width_deg=width, gain=gain, home_gain=home_gain,
        )
        for algorithm in algorithms
        for home_gain, dt, posture, width, gain in itertools.product(
            _home_gains_of(algorithm, home_gains), dts, postures, widths, gains
        )
    ]
    if robot is None:
        robot = load_robot(base.robot, base.ee_frame, base.axes)
    q0 = initial_joints(base, robot)

    cells: list[SweepCell | None] = [None] * len(configs)
    compiled = _compiled_cells(configs, robot, q0)
    planar = planar_path(build_path(base, robot, q0), 2) if compiled else None
    period = path_period(build_path(base, robot, q0)) if compiled else None
    if planar is None:
        compiled = []
    started = time.perf_counter()
    done_cells = 0
    if compiled:
        f = get_formula(configs[compiled[0]].formula_name)
        coef = np.concatenate([[f.b], f.a])
        euler_steps = f.steps - 1 if base.startup == "euler" else 0
        lengths = np.array(robot.kinematics.link_lengths, dtype=float)
        table = np.array([[c.dt, c.gain, np.deg2rad(c.width_deg), float(c.posture), c.home_gain]
                          for c in (configs[i] for i in compiled)])
        steps = np.array([configs[i].steps for i in compiled], dtype=np.int64)
        out = np.zeros((len(compiled), len(SUMMARY_FIELDS)))
        # batches of similar cost, so progress moves and the cores stay balanced
        start = 0
        while start < len(compiled):
            stop, budget = start, 0
            while stop < len(compiled) and (stop == start or budget + steps[stop] <= batch_steps):
                budget += steps[stop]
                stop += 1
            # Chunks of one configuration handed out dynamically: cells differ in cost (posture
            # on/off, ι, early divergence) and the grid order groups them, so numba's default
            # static halves leave one core idle; on a shared machine a descheduled thread would
            # also hold up its whole half.
            with numba.parallel_chunksize(1):
                sweep_planar_fltve(
                    lengths, q0, float(base.slack0), table[start:stop], steps[start:stop], planar, period,
                    coef, euler_steps, out[start:stop],
                )
            done_cells += stop - start
            if progress is not None:
                progress(done_cells, len(configs))
            start = stop
        for row, index in zip(out, compiled):
            config = configs[index]
            if int(row[5]) != 0:
                cells[index] = _simulate_cell(config, robot)  # exact metrics of the partial run
                continue
            cells[index] = SweepCell(
                config, int(row[4]), float(row[0]), float(row[1]), float(row[2]), float(row[3]), int(row[7]),
                "compiled", None, int(row[8]), None if math.isnan(row[9]) else float(row[9]),
            )
    for index, config in enumerate(configs):
        if cells[index] is None:
            cells[index] = _simulate_cell(config, robot)
            done_cells += 1
            if progress is not None:
                progress(done_cells, len(configs))
    wall_s = time.perf_counter() - started
    result = SweepResult(
        cells=list(cells), robot_name=robot.name, wall_s=wall_s,
        configuration_steps=int(sum(cell.steps for cell in cells)),
    )
    if out_dir is not None:
        out_dir = FilePath(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        result.csv_path = _write_csv(result, out_dir / "sweep.csv")
        if figures:
            result.figures = _heatmaps(result, out_dir, gains, widths, postures, dts, home_gains, algorithms)
    return result


def _write_csv(result: SweepResult, destination: FilePath) -> FilePath:
    with destination.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for cell in result.cells:
            row = cell.row(result.robot_name)
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return destination


def _algorithms(values: Sequence[str]) -> tuple[str, ...]:
    values = tuple(dict.fromkeys(values))  # keep order, drop repeats
    unknown = [v for v in values if v not in ALGORITHMS]
    if not values or unknown:
        raise ConfigurationError(f"algorithms must be one or more of: {', '.join(ALGORITHMS)}; got {list(values)}")
    return values


def _home_gains_of(algorithm: str, home_gains: tuple[float, ...]) -> tuple[float, ...]:
    """The home gains a grid runs for ``algorithm``: FLTVE's own, c = 0 for the others (they have none)."""
    return home_gains if algorithm == "fltve" else (0.0,)


_TITLES = {"fltve": "FLTVE", "conventional": "conventional (19)", "qp": "QP IK"}


def _heatmaps(result, out_dir, gains, widths, postures, dts, home_gains, algorithms=("fltve",)) -> list[FilePath]:
    import matplotlib  # deferred: only a sweep that writes figures pays for matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    lookup = {
        (c.config.algorithm, c.config.home_gain, c.config.dt, c.config.posture, c.config.width_deg, c.config.gain): c
        for c in result.cells
    }
    figures = [
        (algorithm, home_gain, dt, posture)
        for algorithm in algorithms
        for home_gain, dt, posture in itertools.product(_home_gains_of(algorithm, home_gains), dts, postures)
    ]
    for algorithm, home_gain, dt, posture in figures:  # one figure per (algorithm, c, ι, posture)
        grid = [[lookup[(algorithm, home_gain, dt, posture, width, gain)] for gain in gains] for width in widths]
        error = np.array([[np.log10(max(cell.steady_error_median, 1e-300)) for cell in row] for row in grid])
        margin = np.array([[cell.max_limit_violation for cell in row] for row in grid])
        failed = np.array([[cell.failure is not None for cell in row] for row in grid])
        figure, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
        panels = (
            (axes[0], error, "viridis", "log₁₀ steady error median (m)"),
            (axes[1], margin, "coolwarm", "worst limit margin max(q − q⁺, q⁻ − q) (rad)"),
        )
        for axis, values, cmap, title in panels:
            kwargs = {}
            if values is margin:
                bound = np.nanmax(np.abs(values)) or 1.0
                kwargs = dict(vmin=-bound, vmax=bound)
            image = axis.imshow(values, origin="lower", aspect="auto", cmap=cmap, **kwargs)
            axis.set_xticks(range(len(gains)), [f"{g:g}" for g in gains])
            axis.set_yticks(range(len(widths)), [f"{w:g}" for w in widths])
            axis.set_xlabel("h = λι")
            axis.set_ylabel("band half width (deg)")
            axis.set_title(title, fontsize=10)
            for a, b in zip(*np.nonzero(failed)):
                axis.text(b, a, "✕", ha="center", va="center", color="k")
            for a in range(values.shape[0]):
                for b in range(values.shape[1]):
                    if np.isfinite(values[a, b]) and not failed[a, b]:
                        axis.text(b, a, f"{values[a, b]:.2g}", ha="center", va="center", fontsize=7, color="w" if values is error else "k")
            figure.colorbar(image, ax=axis)
        home = f", home gain c = {home_gain:g}/s" if home_gain else ""
        figure.suptitle(
            f"{_TITLES[algorithm]} sweep, {result.robot_name}, ι = {dt:g} s, posture {'on' if posture else 'off'}{home} "
            "(✕: diverged)"
        )
        # FLTVE at the paper's step keeps the old file names; other algorithms are prefixed, and a
        # home gain adds its own suffix
        prefix = "" if algorithm == "fltve" else f"{algorithm}_"
        suffix = f"_c{home_gain:g}" if algorithm == "fltve" and (len(home_gains) > 1 or home_gain) else ""
        name = out_dir / f"heatmap_{prefix}dt{dt:g}_posture-{'on' if posture else 'off'}{suffix}.png"
        figure.savefig(name, dpi=110)
        plt.close(figure)
        written.append(name)
    return written
