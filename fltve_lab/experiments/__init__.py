"""The paper's Section V experiment, rerun headless: Figs. 1–8, a claims table, results.json.

:func:`reproduce` runs FLTVE (18) and the conventional algorithm (19) through
:func:`fltve_lab.run.simulate.simulate` on the six-link planar arm with the paper's settings (q(t₀) as
printed, γ(t₀) = θ(t₀) = 1, band q(t₀) ± π/12, h = 0.1, the path as printed, 80 s) at ι = 0.1, 0.01
and 0.001 s; then the diagnostics the claims depend on, and studies beyond the paper:

* sensitivity: both algorithms on the paper's path scaled by 1.1 (one period, 48 s at ι = 0.01 s),
  because on the path as printed the conventional algorithm never leaves the band;
* the ι = 0.1 s overshoot: the continuous solution (10) at the same λ = h/ι = 1/s
  (:mod:`fltve_lab.run.reference`), and FLTVE (18) started with slacks consistent with the band;
* start-up: "rest", "euler" and a history of (10);
* long runs (Fig. 7): 20 periods with the paper's step and
  with the repeatable variant (home gain c);
* robustness (Fig. 5), the paper's stated future work: both algorithms against seeded measurement
  noise on the joints (σ_q) and white noise on ν (σ_ν);
* formula orders (Fig. 6): FLTVE's steady error against ι at fixed h for the paper's, the
  conventional and Euler's formula, with the fitted slopes (O(ι^{p+1}) for a p-th order formula);
* FLTVE vs QP-based IK (Fig. 8), the method engineers use.

Everything measured goes to ``results.json``; ``report.md`` puts each claim of the paper next to
the measurement with a verdict (holds / partly / does not hold) and why.
"""

from __future__ import annotations

import multiprocessing
import sys
import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import Generic, TypeVar

from fltve_lab.experiments.claims import build_claims
from fltve_lab.experiments.common import (  # the public settings and records, re-exported
    FIGURE_NAMES, FORMULA_DTS, FORMULA_DURATION, FORMULA_NAMES, JOINT_NOISE_LEVELS, NU_NOISE_LEVELS, PAPER_DTS,
    QUICK_DURATION, REFERENCE_TOLERANCE, Claim, Progress, ReproduceResult, fit_order, one_task, run_key,
)
from fltve_lab.experiments.figures import (
    _paper_figure_jobs, can_fork, plot_formula_orders, plot_long_runs, plot_qp_comparison, plot_robustness,
    render_figures,
)
from fltve_lab.experiments.report import write_report, write_results
from fltve_lab.experiments.runs import (
    STARTS, _extra_runs, _formula_orders, _overshoot_diagnostics, _robustness, formula_key, long_run_study,
    noise_key, paper_runs, qp_summary, startup_row, startup_study,
)
from fltve_lab.model.robots import load_robot

T = TypeVar("T")


def _child(call: Callable[[], object], send) -> None:
    """Body of the child: send ("ok", value) or ("error", text)."""
    try:
        send.send(("ok", call()))
    except BaseException as error:  # noqa: BLE001 - reported to the parent, which runs the call again
        send.send(("error", f"{type(error).__name__}: {error}"))
    finally:
        send.close()


class ForkedCall(Generic[T]):
    """``call()`` in a forked child, started at once (reproduce's figures and QP runs).

    matplotlib and pink hold the GIL, so a thread would not overlap with the compiled simulations;
    a forked child shares everything already built without copying or pickling it and sends back
    only its (picklable) result. Where fork is not wanted or the child fails, :meth:`result` runs
    the call in the caller, so a failure raises there, never silently in a child.

    Args:
        call: What to run; its result must be picklable.
        parallel: Fork a child (the caller decides: Linux, fork available, 2+ CPUs) or run
            ``call`` in :meth:`result`.

    Attributes:
        process: The child, or None when not forked (or once joined).
    """

    def __init__(self, call: Callable[[], T], *, parallel: bool):
        self.call = call
        self.process = None
        if parallel:
            context = multiprocessing.get_context("fork")
            self.receive, send = context.Pipe(duplex=False)
            for stream in (sys.stdout, sys.stderr):  # nothing buffered may be written twice
                stream.flush()
            self.process = context.Process(target=_child, args=(call, send), daemon=True)
            self.process.start()
            send.close()

    def result(self, here: Callable[[], T] | None = None) -> T:
        """The child's value; else (no child, or it failed) ``here()`` or ``call()`` run here."""
        if self.process is not None:
            try:
                status, payload = self.receive.recv()
            except EOFError:
                status, payload = "crashed", None
            finally:
                self.close()
            if status == "ok":
                return payload
        return (here or self.call)()

    def close(self) -> None:
        """Join the child (terminating it if the caller is leaving early)."""
        if self.process is None:
            return
        process, self.process = self.process, None
        if process.is_alive() and not self.receive.poll():
            process.terminate()
        process.join()
        self.receive.close()


def reproduce(out_dir: str | Path, *, progress: Progress | None = None, quick: bool = False) -> ReproduceResult:
    """Rerun the paper's Section V and the studies above; write Figs. 1–8, ``report.md`` and ``results.json``.

    Args:
        out_dir: Output folder (created if missing).
        progress: Called as progress(description, done, total) while it runs; each description
            names one task ("FLTVE (18), ι = 0.01 s", "robustness: joint noise σ_q", "figures", ...)
            whose ``done`` grows to ``total``.
        quick: Shorten the paper's runs to 8 s and the robustness runs to 4 s (for tests and smoke
            checks; not the paper's experiment). The formula-order runs are the same in both modes.
    """
    started = _time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = load_robot("planar6")
    duration = QUICK_DURATION if quick else 80.0
    # QP IK's step is Python (pink), ~100× the FLTVE's, so its ι = 0.001 s run is reproduce's longest: on
    # 2+ cores a forked child runs them beside the compiled runs (here where fork is unavailable or it fails).
    background_qp = ForkedCall(lambda: paper_runs(("qp",), PAPER_DTS, duration, robot, None), parallel=can_fork())
    try:
        runs = paper_runs(("fltve", "conventional"), PAPER_DTS, duration, robot, progress)
    except BaseException:
        background_qp.close()
        raise
    total_figures = len(FIGURE_NAMES)
    finished = []

    def figure_done() -> None:
        finished.append(None)
        if progress is not None:
            progress("figures", len(finished), total_figures)

    if progress is not None:
        progress("figures", 0, total_figures)
    paper_jobs = _paper_figure_jobs(dict(runs), robot)  # Figs. 1–4 in a child while the runs go on
    background = ForkedCall(lambda: render_figures(paper_jobs, out_dir), parallel=can_fork())
    try:
        runs.update(_extra_runs(quick, robot, progress))
        overshoot, consistent = _overshoot_diagnostics(runs[run_key("fltve", 0.1)], robot, progress)
        runs["consistent_slack/fltve@0.1"] = consistent
        startup = startup_study(robot, duration, progress)
        overshoot["starts"] = {
            slacks: {start: startup_row(startup, 0.1, start, consistent)["max_limit_violation"] for start in STARTS}
            for slacks, consistent in (("paper_slacks", False), ("consistent_slacks", True))
        }
        noise_runs, robustness = _robustness(quick, robot, progress)
        formula_runs, orders = _formula_orders(robot, progress)
        long_runs, long_summary = long_run_study(robot, progress)
        runs.update({**noise_runs, **formula_runs, **long_runs})
        waiting = f"QP IK (pink), ι = {', '.join(f'{dt:g}' for dt in PAPER_DTS)} s"
        runs.update(one_task(progress, waiting, background_qp.result))
        versus_qp = qp_summary(runs, PAPER_DTS)
        claims = build_claims(runs, overshoot)
        studies = {
            "fig5": lambda path: plot_robustness(robustness, path),
            "fig6": lambda path: plot_formula_orders(orders, path),
            "fig7": lambda path: plot_long_runs(long_summary, path),
            "fig8": lambda path: plot_qp_comparison(runs, versus_qp, path),
        }
        figures = render_figures(studies, out_dir, figure_done)
        figures = {**background.result(lambda: render_figures(paper_jobs, out_dir, figure_done)), **figures}
        if progress is not None:
            progress("figures", total_figures, total_figures)  # a child's figures are reported here
    finally:
        background.close()
        background_qp.close()
    figures = {key: figures[key] for key in FIGURE_NAMES}
    by_key = {c.key: c for c in claims}
    diagnostics = {
        "overshoot_at_0.1": overshoot,
        "order_fit": by_key["order"].values,
        "robustness": robustness,
        "formula_orders": orders,
        "startup": startup,
        "long_runs": long_summary,
        "fltve_vs_qp": versus_qp,
    }
    wall_s = _time.perf_counter() - started
    results = write_results(out_dir / "results.json", claims, runs, diagnostics, quick=quick, wall_s=wall_s)
    report = write_report(out_dir / "report.md", claims, runs, figures, diagnostics, quick=quick, wall_s=wall_s)
    return ReproduceResult(out_dir, figures, report, results, claims, runs, diagnostics, wall_s)
