"""The `fltve-lab` command: serve the lab, run one experiment, reproduce the paper, sweep.

Bad input gets one line naming the problem and the valid choices, and exit status 2, before any
work starts (output paths, memory of the traces, robot files included); a run that diverges says
when and why on stderr and exits 1, and with ``--json`` still prints its one JSON object. Heavy
modules (viser, matplotlib) are imported only by the subcommand that needs them (the experiments
for `reproduce`, the lab for `serve`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import fields
from pathlib import Path
from typing import TextIO

from fltve_lab import __version__
from fltve_lab.errors import ConfigurationError, FltveError
from fltve_lab.formulas import FORMULAS, gain_warning, get_formula
from fltve_lab.model.limits import LIMIT_CHOICES
from fltve_lab.model.paths import PATH_CHOICES
from fltve_lab.model.robots import ROBOT_CHOICES, load_robot
from fltve_lab.model.tasks import TASK_CHOICES
from fltve_lab.control.controllers import QP_BACKENDS, SOLVERS, STARTUPS
from fltve_lab.run.config import ALGORITHMS, RunConfig, build_controller, initial_joints
from fltve_lab.run.results import save_trace
from fltve_lab.run.simulate import check_memory, simulate
from fltve_lab.run.sweep import DEFAULT_GAINS, DEFAULT_WIDTHS_DEG, run_sweep

_DEFAULT = RunConfig()  # the paper's Section V: the defaults of every flag of `run`

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage dump) with exit status 2."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse hook
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _fail(prog: str, message: str, status: int = EXIT_BAD_INPUT) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return status


LINE_PERIOD_S = 5.0
"""Seconds between two progress lines when stderr is not a terminal."""


class LineProgress:
    """Writes ``"<label>: k/K steps (p %)"`` at most every ``period`` seconds (never the first call).

    A run in CI, under ``nohup`` or piped to a file has no terminal, where rich draws nothing; these
    lines on stderr keep a long run from being silent.

    Args:
        label: What is progressing, e.g. "fltve-lab run: fltve ι=0.01 s".
        clock: Monotonic clock in seconds (injected by tests).
    """

    def __init__(self, label: str, stream: TextIO, period: float = LINE_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic):
        self.label = label
        self.stream = stream
        self.period = period
        self.clock = clock
        self._last = clock()

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if now - self._last < self.period or done >= total:
            return
        self._last = now
        percent = 100.0 * done / total if total else 100.0
        self.stream.write(f"{self.label}: {done}/{total} steps ({percent:.0f} %)\n")
        self.stream.flush()


def _bars(stream: TextIO, description: str, *, stages: bool):
    """rich's progress bars on the terminal ``stream``: a run's bar shows the time remaining and goes
    when it is done; ``stages`` keep their bars and show the time elapsed."""
    # deferred: rich draws bars only on a terminal
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn(description), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeElapsedColumn() if stages else TimeRemainingColumn(), console=Console(file=stream),
                    transient=not stages)


def progress_reporter(label: str, stream: TextIO | None = None) -> tuple[AbstractContextManager, Callable[[int, int], None]]:
    """(context manager, callback(done, total)): rich's bar on a terminal, :class:`LineProgress` otherwise."""
    stream = sys.stderr if stream is None else stream
    if not stream.isatty():
        return nullcontext(), LineProgress(label, stream)
    progress = _bars(stream, "{task.description}", stages=False)
    task = progress.add_task(label, total=None)
    return progress, lambda done, total: progress.update(task, completed=done, total=total)


def stage_reporter(
    label: str, stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic
) -> tuple[AbstractContextManager, Callable[[str, int, int], None]]:
    """(context manager, callback(stage, done, total)) for work in named stages (`reproduce`):
    a bar per stage on a terminal, a :class:`LineProgress` per stage otherwise (``clock`` is theirs)."""
    stream = sys.stderr if stream is None else stream
    if not stream.isatty():
        lines: dict[str, LineProgress] = {}

        def report(stage: str, done: int, total: int) -> None:
            lines.setdefault(stage, LineProgress(f"{label}: {stage}", stream, clock=clock))(done, total)

        return nullcontext(), report
    progress = _bars(stream, "{task.description:<40}", stages=True)
    tasks: dict[str, int] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done, total=total)

    return progress, update


def _check_output_file(path: Path) -> None:
    """`run --out`: a .csv or .npz file in an existing writable folder, not a folder itself."""
    if path.suffix not in (".csv", ".npz"):
        raise ConfigurationError(f"--out must end in .csv or .npz, got {path.name!r}")
    if path.is_dir():
        raise ConfigurationError(f"--out {path} is a folder; give a file name ending in .csv or .npz")
    if not path.parent.is_dir():
        raise ConfigurationError(f"--out {path}: folder {path.parent} does not exist; create it or choose an existing folder")
    if not os.access(path.parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigurationError(f"--out {path} is not writable; choose a file in a folder you can write to")


def _check_output_folder(path: Path) -> None:
    """`reproduce`/`sweep --out`: a writable folder, or one that can be created (its nearest existing parent is writable)."""
    if path.exists() and not path.is_dir():
        raise ConfigurationError(f"--out {path} exists and is not a folder; give a new or existing folder")
    existing = next((candidate for candidate in (path, *path.parents) if candidate.exists()), Path("."))
    if not existing.is_dir():
        raise ConfigurationError(f"--out {path}: {existing} is a file, so the folder cannot be created; give another folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigurationError(f"--out {path}: {existing} is not writable; give a folder you can write to")


def _add_base_arguments(parser: argparse.ArgumentParser) -> None:
    """The settings `run` and `sweep` share (a sweep's grid varies the others)."""
    parser.add_argument("--path", choices=PATH_CHOICES, default=_DEFAULT.path,
                        help="desired path; 'paper' is Section V's exactly as printed; curve3d needs a spatial arm; "
                             "target holds the start point (the lab's draggable target) (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=_DEFAULT.duration, metavar="SECONDS",
                        help="run length in seconds (default: %(default)s)")
    parser.add_argument("--q0", type=float, nargs="+", default=None, metavar="Q",
                        help="initial joints q(t₀) in radians, space separated; limits and path offset follow it")
    parser.add_argument("--robot", default=_DEFAULT.robot, metavar="ROBOT",
                        help=f"robot: {' | '.join(ROBOT_CHOICES)} (default: %(default)s)")
    parser.add_argument("--ee-frame", default=None, metavar="NAME", help="end-effector frame of a URDF robot")
    parser.add_argument("--formula", choices=tuple(FORMULAS), default=None,
                        help="discretisation formula (default: the algorithm's own)")
    parser.add_argument("--startup", choices=STARTUPS, default=_DEFAULT.startup,
                        help="multistep start-up: arm at rest before t₀, or Euler steps (default: %(default)s)")
    parser.add_argument("--qp-backend", choices=QP_BACKENDS, default=_DEFAULT.qp_backend,
                        help="QP solver of --algorithm qp (qpsolvers backend) (default: %(default)s)")


def _add_experiment_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `run` (and mirrored by the lab's controls)."""
    parser.add_argument("--algorithm", choices=ALGORITHMS, default=_DEFAULT.algorithm,
                        help="fltve = algorithm (18), conventional = algorithm (19), qp = QP-based differential IK "
                             "on pink (band and layer 4 as hard constraints) (default: %(default)s)")
    parser.add_argument("--dt", type=float, default=_DEFAULT.dt, metavar="SECONDS",
                        help="sampling gap ι in seconds (default: %(default)s)")
    gains = parser.add_mutually_exclusive_group()
    gains.add_argument("--h", type=float, default=None, metavar="H",
                       help=f"gain h = λι, dimensionless (default: {_DEFAULT.gain:g}, the paper's)")
    gains.add_argument("--lam", type=float, default=None, metavar="LAMBDA",
                       help="λ in 1/s; sets h = λι instead of --h")
    parser.add_argument("--width-deg", type=float, default=_DEFAULT.width_deg, metavar="DEG",
                        help="joint band q(t₀) ± width in degrees (default: %(default)s = π/12)")
    parser.add_argument("--posture", action=argparse.BooleanOptionalAction, default=_DEFAULT.posture,
                        help="layer 4: keep the joint sum (last link's angle) constant (default: on; FLTVE and qp)")
    _add_base_arguments(parser)
    parser.add_argument("--solver", choices=SOLVERS, default=_DEFAULT.solver,
                        help="FLTVE's W⁺ν: structured (fast) or literal pinv (default: %(default)s)")
    parser.add_argument("--path-scale", type=float, default=_DEFAULT.path_scale, metavar="S",
                        help="path size relative to the paper's (spatial arms are also scaled to reach) (default: %(default)s)")
    parser.add_argument("--axes", default=None, metavar="AXES",
                        help="tracked axes of a URDF robot, e.g. xy or xyz (default: the robot's)")
    beyond = parser.add_argument_group("beyond the paper")
    beyond.add_argument("--task", default=None, metavar="TASK",
                        help=f"layer-4 preset: {' | '.join(TASK_CHOICES)} (1-based joints); overrides --posture")
    beyond.add_argument("--limits", choices=LIMIT_CHOICES, default=_DEFAULT.limits,
                        help="band shape: constant q(t₀)±w; shrinking to ±w/2 (τ = 10 s); "
                             "oscillating centre ±w/3, 20 s period (default: %(default)s)")
    beyond.add_argument("--joint-noise", dest="joint_noise_std", type=float, default=_DEFAULT.joint_noise_std, metavar="RAD",
                        help="σ of Gaussian noise on the measured joints, radians")
    beyond.add_argument("--nu-noise", dest="nu_noise_std", type=float, default=_DEFAULT.nu_noise_std, metavar="SIGMA",
                        help="σ of Gaussian noise added to every row of ν")
    beyond.add_argument("--nu-constant", type=float, default=_DEFAULT.nu_constant, metavar="C",
                        help="constant disturbance added to every row of ν")
    beyond.add_argument("--nu-periodic", type=float, nargs=2,
                        default=(_DEFAULT.nu_periodic_amplitude, _DEFAULT.nu_periodic_period), metavar=("AMPLITUDE", "PERIOD"),
                        help="sinusoidal disturbance on ν: amplitude and period in seconds")
    beyond.add_argument("--seed", type=int, default=_DEFAULT.seed, help="seed of the noise (default: %(default)s)")
    beyond.add_argument("--home-gain", type=float, default=_DEFAULT.home_gain, metavar="C",
                        help="FLTVE's repeatable variant: pull the self-motion toward q(t₀) with gain c in 1/s, "
                             "ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0]; 0 = the paper's "
                             "minimum-norm step (default: %(default)s)")


def _config_from(args: argparse.Namespace):
    if args.lam is not None:
        if not (math.isfinite(args.lam) and args.lam > 0):
            raise ConfigurationError(
                f"--lam (λ, 1/s) must be a positive number, got {args.lam:g}; h = λι must lie in 0 < h < 0.2397 "
                f"for algorithm (18) (e.g. --lam 10 at --dt 0.01)"
            )
        gain = args.lam * args.dt
    else:
        gain = _DEFAULT.gain if args.h is None else args.h
    amplitude, period = args.nu_periodic
    return RunConfig(**_settings(args), gain=gain, nu_periodic_amplitude=amplitude, nu_periodic_period=period)


def _settings(args: argparse.Namespace, grid: tuple[str, ...] = ()) -> dict:
    """The flags stored under their RunConfig field's name (every one but --h/--lam, --nu-periodic), less ``grid``."""
    return {f.name: getattr(args, f.name) for f in fields(RunConfig) if f.name in vars(args) and f.name not in grid}


def _cmd_run(args: argparse.Namespace) -> int:
    config = _config_from(args)
    if args.out is not None:
        _check_output_file(args.out)
    robot = load_robot(config.robot, config.ee_frame, config.axes)
    check_memory(config, robot, write_trace=args.out is not None)
    build_controller(config, robot, initial_joints(config, robot))  # robot-specific settings (task rows, q0)
    warning = gain_warning(get_formula(config.formula_name), config.gain)
    if warning is not None:
        print(f"warning: {warning}", file=sys.stderr)
    progress, update = progress_reporter(f"{args.prog}: {config.algorithm} ι={config.dt:g} s")
    with progress:
        result = simulate(config, robot=robot, progress=update)
    if args.out is not None:
        save_trace(result, args.out)  # a diverged run's trace up to its last good state too
    if args.json:
        print(json.dumps(result.summary()), flush=True)
    if result.failure is not None:
        return _fail(args.prog, f"run stopped: {result.failure}", EXIT_DIVERGED)
    if args.json:
        return 0
    metrics = result.metrics
    lines = [
        f"robot {result.robot_name}, {config.algorithm}, ι = {config.dt:g} s, h = {config.gain:g} "
        f"(λ = {config.gain / config.dt:g}/s), {config.limits} band ±{config.width_deg:g}°, task {config.task_name}, "
        f"path {config.path}, {config.duration:g} s",
        f"  steps                {metrics.steps}",
        f"  steady error median  {metrics.steady_error_median:.3e} m",
        f"  steady error max     {metrics.steady_error_max:.3e} m",
        f"  max limit violation  {metrics.max_limit_violation:+.3e} rad ({'left its band' if metrics.max_limit_violation > 0 else 'inside; worst margin'})",
        f"  max posture drift    {metrics.max_posture_drift:.3e} rad",
        _cycle_line(result),
        f"  stepping loop        {result.wall_s:.3f} s, {result.step_us:.1f} µs/step (median)",
    ]
    if args.out is not None:
        lines.append(f"  trace written to     {args.out}")
    print("\n".join(lines))
    return 0


def _cycle_line(result) -> str:
    """The text output's line about repeatability on a periodic path."""
    cycles, change = result.cycles
    if cycles is None:
        return "  cycle change         – (the path has no period)"
    if change is None:
        return f"  cycle change         – (no period completed yet; {cycles} cycles)"
    return f"  cycle change         {change:.3e} rad over the last of {cycles} cycles (joint ∞-norm)"


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from fltve_lab.experiments import reproduce  # deferred: matplotlib and the figures cost ~2 s to import

    _check_output_folder(args.out)
    progress, update = stage_reporter(args.prog)
    with progress:
        reproduce(Path(args.out), progress=update, quick=args.quick)
    print(f"wrote {args.out}/report.md, results.json and figures")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    _check_output_folder(args.out)

    # the grid's own flags take lists; the cells get their values from run_sweep
    base = RunConfig(**_settings(args, grid=("algorithm", "dt", "posture", "width_deg", "home_gain")), dt=args.dt[0])
    postures = tuple(value == "on" for value in args.posture)
    progress, update = progress_reporter(f"{args.prog}")
    with progress:
        result = run_sweep(
            base, gains=args.h, widths_deg=args.width_deg, postures=postures, dts=args.dt,
            home_gains=args.home_gain, algorithms=args.algorithm, out_dir=args.out, figures=not args.no_figures, progress=update,
        )
    summary = {
        "cells": len(result.cells),
        "configuration_steps": result.configuration_steps,
        "wall_s": result.wall_s,
        "throughput": result.throughput,
        "csv": str(result.csv_path),
        "figures": [str(path) for path in result.figures],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{summary['cells']} configurations, {summary['configuration_steps']:.3g} configuration-steps in "
            f"{result.wall_s:.2f} s ({result.throughput:.3g} configuration-steps/s); wrote {result.csv_path}"
            + (f" and {len(result.figures)} heatmaps" if result.figures else "")
        )
    return 0


def _positive(cast: type, expected: str):
    """An argparse type: ``cast(text)`` if it is finite and > 0 (a whole number ≥ 1 for int), else the usage error."""
    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


def _cmd_serve(args: argparse.Namespace) -> int:
    from fltve_lab.lab.app import serve  # deferred: viser and its client only for `serve`

    # serve() validates host, port, token and origins (serve_policy) before anything starts,
    # and generates a token when the lab is bound beyond loopback: one policy for both.
    serve(
        robot=args.robot, host=args.host, port=args.port, ee_frame=args.ee_frame, token=args.token,
        allowed_origins=tuple(args.allow_origin), allow_share=args.allow_share,
        shared=args.shared, presenter_token=args.presenter_token, max_sessions=args.max_sessions,
        idle_s=60.0 * args.idle_minutes,
    )
    return 0


def _cmd_formulas(args: argparse.Namespace) -> int:
    for formula in FORMULAS.values():
        roots = ", ".join(f"{abs(r):.4f}" for r in formula.characteristic_roots())
        print(f"{formula.name:<13} {formula.describe()}; |roots of ρ| = {roots}; zero-stable: {formula.zero_stable}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The full command-line parser (exposed for tests and docs)."""
    parser = _Parser(prog="fltve-lab", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"fltve-lab {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    serve = commands.add_parser("serve", help="open the live lab in the browser (viser)")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind; 0.0.0.0 exposes the lab on the network (default: %(default)s)")
    serve.add_argument("--port", type=int, default=8080, help="TCP port (default: %(default)s); refused if in use")
    serve.add_argument("--robot", default="planar6", help="robot to load (as in `run`)")
    serve.add_argument("--ee-frame", default=None, metavar="NAME", help="end-effector frame of a URDF robot")
    serve.add_argument("--token", default=None, help="access token every request must carry (default: none on "
                       "loopback; generated and printed in the URL when --host is not loopback)")
    serve.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                       help="extra websocket Origin to accept, e.g. a reverse proxy's https://lab.example.org (repeatable)")
    serve.add_argument("--allow-share", action="store_true",
                       help="let clients open viser's public share tunnel (refused server-side by default)")
    serve.add_argument("--max-sessions", type=_positive(int, "a whole number ≥ 1"), default=None, metavar="N",
                       help="at most N labs at once, one per tab; the next tab is told the lab is full "
                            "(default: 15 per CPU)")
    serve.add_argument("--idle-minutes", type=_positive(float, "a positive number"), default=30.0, metavar="MINUTES",
                       help="close a session after this long without input, freeing its memory (default: %(default)s)")
    serve.add_argument("--shared", action="store_true",
                       help="lecture mode: one lab for every tab; tabs of this machine (or holders of "
                            "--presenter-token) drive it, the others follow read-only")
    serve.add_argument("--presenter-token", default=None, metavar="TOKEN",
                       help="with --shared: whoever opens the printed presenter URL (?presenter=TOKEN) drives too")
    serve.set_defaults(handler=_cmd_serve)

    run = commands.add_parser("run", help="run one experiment headless (defaults: the paper's Section V)")
    _add_experiment_arguments(run)
    run.add_argument("--out", type=Path, default=None, metavar="FILE", help="write the trace (.csv or .npz)")
    run.add_argument("--json", action="store_true", help="print exactly one JSON object (settings and metrics)")
    run.set_defaults(handler=_cmd_run)

    reproduce = commands.add_parser("reproduce", help="rerun Section V: Figs. 1–4, robustness (Fig. 5) and formula orders (Fig. 6), report.md, results.json")
    reproduce.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    reproduce.add_argument("--quick", action="store_true", help="short runs (for a smoke test), not the paper's 80 s")
    reproduce.set_defaults(handler=_cmd_reproduce)

    sweep = commands.add_parser("sweep", help="grid over algorithm × h × width × posture (× ι × home gain): CSV of metrics and heatmaps")
    sweep.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    sweep.add_argument("--h", type=float, nargs="+", default=list(DEFAULT_GAINS), metavar="H",
                       help="gains h = λι (default: %(default)s)")
    sweep.add_argument("--width-deg", type=float, nargs="+", default=list(DEFAULT_WIDTHS_DEG), metavar="DEG",
                       help="band half widths in degrees (default: %(default)s)")
    sweep.add_argument("--posture", nargs="+", choices=("on", "off"), default=["on", "off"],
                       help="layer 4 settings to sweep (default: on off)")
    sweep.add_argument("--dt", type=float, nargs="+", default=[_DEFAULT.dt], metavar="SECONDS",
                       help="sampling gaps ι (default: %(default)s)")
    sweep.add_argument("--home-gain", type=float, nargs="+", default=[_DEFAULT.home_gain], metavar="C",
                       help="home gains c in 1/s of FLTVE's repeatable variant, 0 = the paper's step (default: %(default)s)")
    sweep.add_argument("--algorithm", nargs="+", choices=ALGORITHMS, default=["fltve"],
                       help="controllers to sweep, one grid each, e.g. --algorithm fltve conventional qp "
                            "(default: fltve; the grid's compiled fast path is FLTVE's)")
    _add_base_arguments(sweep)
    sweep.add_argument("--limits", choices=LIMIT_CHOICES, default="constant", help="band shape (as in `run`)")
    sweep.add_argument("--no-figures", action="store_true", help="write the CSV only")
    sweep.add_argument("--json", action="store_true", help="print one JSON object: cells, throughput, files")
    sweep.set_defaults(handler=_cmd_sweep)

    formulas = commands.add_parser("formulas", help="list the discretisation formulas: order, zero-stability, stable h")
    formulas.set_defaults(handler=_cmd_formulas)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `fltve-lab` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.prog = f"fltve-lab {args.command}"
    try:
        return args.handler(args)
    except FltveError as error:
        return _fail(args.prog, str(error))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
