"""The figures of ``fltve-lab reproduce`` (Figs. 1–8); Figs. 1–4 render in a forked child where :func:`can_fork`."""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from fltve_lab.experiments.common import (
    ALGORITHM_LABELS, COLORS, FIGURE_DT, FIGURE_NAMES, FORMULA_COLORS, FORMULA_NAMES,
    MAX_PLOT_POINTS, PAPER_DTS, PAPER_STEADY_ERRORS, QP_ALGORITHMS, run_key,
)
from fltve_lab.model.robots import Robot
from fltve_lab.run.results import RunResult

# Subplots are placed by fixed margins (figure.subplots_adjust) rather than a layout engine:
# constrained layout measured every text extent on each pass, about 40 % of the render time, and
# these figures have a fixed structure (titles, labels, a legend under the grid).

PARALLEL_FIGURES = True
"""Render Figs. 1–4 in a forked process while the later runs go on (Linux, 2+ CPUs); False: serially."""


def _stride(n: int, max_points: int = MAX_PLOT_POINTS) -> slice:
    """Every s-th sample so that at most ``max_points`` remain (for smooth signals)."""
    return slice(None, None, max(1, int(np.ceil(n / max_points))))


def _envelope(time: np.ndarray, values: np.ndarray, max_points: int = MAX_PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Bin maxima of ``values`` (at most ``max_points`` bins), so spikes survive downsampling."""
    size = max(1, int(np.ceil(values.size / max_points)))
    bins = values.size // size
    head = values[: bins * size].reshape(bins, size).max(axis=1)
    times = time[: bins * size : size]
    if bins * size < values.size:
        head = np.append(head, values[bins * size :].max())
        times = np.append(times, time[bins * size])
    return times, head


def _save(figure: Figure, destination: Path) -> Path:
    figure.savefig(destination, dpi=120)
    return destination


def plot_arm(result: RunResult, robot: Robot, destination: Path, snapshots: int = 40) -> Path:
    """Fig. 1: (a) the arm at ``snapshots`` instants; (b) end-effector trajectory against l_d."""
    figure = Figure(figsize=(11, 5))
    ax_arm, ax_ee = figure.subplots(1, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.1, top=0.89, wspace=0.2)
    picks = np.linspace(0, len(result.time) - 1, snapshots).round().astype(int)
    segments = [robot.kinematics.link_points(result.q[k])[:, :2] for k in picks]
    arms = LineCollection(segments, cmap="viridis", linewidths=0.9, alpha=0.8)
    arms.set_array(result.time[picks])
    ax_arm.add_collection(arms)
    ax_arm.plot(*result.actual[_stride(len(result.time))].T, color="crimson", lw=1.2, label="end effector")
    ax_arm.plot(0, 0, "ks", ms=6, label="base")
    ax_arm.autoscale()
    figure.colorbar(arms, ax=ax_arm, label="t (s)")
    ax_arm.set(title="(a) arm trajectory, FLTVE (18)", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax_arm.legend(loc="best", fontsize=8)
    every = _stride(len(result.time))
    ax_ee.plot(*result.desired[every].T, color="black", lw=3, alpha=0.35, label=r"desired path $\mathbf{l}_d(t)$")
    ax_ee.plot(*result.actual[every].T, color=COLORS["fltve"], lw=1, label=r"actual $\mathbf{l}_a(t) = \mathbf{f}(\eta(t))$")
    ax_ee.plot(*result.actual[0], "o", color="crimson", label="start")
    ax_ee.set(title="(b) end-effector trajectory", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax_ee.legend(loc="best", fontsize=8)
    figure.suptitle(f"Fig. 1: six-link arm, ι = {result.config.dt:g} s, h = {result.config.gain:g}, paper's path")
    return _save(figure, destination)


def plot_joints(fltve: RunResult, conventional: RunResult, destination: Path) -> Path:
    """Fig. 2: joint angles η_i(t) of both algorithms against the band η(t₀) ± π/12."""
    n = fltve.q.shape[1]
    columns = 3
    rows = int(np.ceil(n / columns))
    figure = Figure(figsize=(12, 3.2 * rows))
    axes = np.atleast_1d(figure.subplots(rows, columns, sharex=True)).ravel()
    inch = 1 / (3.2 * rows)  # one inch as a fraction of the height
    figure.subplots_adjust(left=0.055, right=0.99, bottom=0.85 * inch, top=1 - 0.62 * inch, wspace=0.24, hspace=0.5 * inch * rows)
    every = _stride(len(fltve.time))
    for i, ax in enumerate(axes[:n]):
        for result, algorithm in ((fltve, "fltve"), (conventional, "conventional")):
            ax.plot(result.time[every], result.q[every, i], color=COLORS[algorithm], lw=1, label=ALGORITHM_LABELS[algorithm])
        ax.plot(fltve.time[every], fltve.upper[every, i], "k--", lw=0.9, label=r"limits $\eta^\pm$")
        ax.plot(fltve.time[every], fltve.lower[every, i], "k--", lw=0.9)
        ax.set(title=f"joint {i + 1}", ylabel=rf"$\eta_{{{i + 1}}}$ (rad)")
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(0, n - columns) : n]:
        ax.set_xlabel("t (s)")
    figure.suptitle(f"Fig. 2: joint angles and limits η(t₀) ± π/12, ι = {fltve.config.dt:g} s")
    figure.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncols=3)
    return _save(figure, destination)


def plot_joint_sum(fltve: RunResult, conventional: RunResult, destination: Path) -> Path:
    """Fig. 3: (a) Σ η_i(t) of both algorithms; (b) its drift |Σ η(t) − Σ η(t₀)|, log scale."""
    figure = Figure(figsize=(11, 4.2))
    ax_sum, ax_drift = figure.subplots(1, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.12, top=0.87, wspace=0.22)
    for result, algorithm in ((fltve, "fltve"), (conventional, "conventional")):
        every = _stride(len(result.time))
        total = result.q.sum(axis=1)
        ax_sum.plot(result.time[every], total[every], color=COLORS[algorithm], label=ALGORITHM_LABELS[algorithm])
        times, drift = _envelope(result.time, np.maximum(np.abs(total - total[0]), 1e-17))
        ax_drift.semilogy(times, drift, color=COLORS[algorithm], lw=1, label=ALGORITHM_LABELS[algorithm])
    ax_sum.set(title="(a) sum of joint angles", xlabel="t (s)", ylabel=r"$\sum_i \eta_i$ (rad)")
    ax_drift.set(title="(b) drift (exact zeros drawn at 1e-17)", xlabel="t (s)", ylabel=r"$|\sum_i \eta_i(t) - \sum_i \eta_i(t_0)|$ (rad)")
    ax_sum.legend(loc="best", fontsize=8)
    ax_drift.legend(loc="best", fontsize=8)
    figure.suptitle(f"Fig. 3: posture of the last link, ι = {fltve.config.dt:g} s")
    return _save(figure, destination)


def plot_errors(runs: dict[str, RunResult], destination: Path) -> Path:
    """Fig. 4: tracking error e(t_{k+1}) = ‖l_a − l_d‖ for ι = 0.1, 0.01, 0.001 s, both, log scale."""
    figure = Figure(figsize=(11, 8.5))
    axes = figure.subplots(len(PAPER_DTS), 1, sharex=True)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.06, top=0.915, hspace=0.19)
    for ax, dt, letter in zip(axes, PAPER_DTS, "abc"):
        for algorithm in ("fltve", "conventional"):
            result = runs[run_key(algorithm, dt)]
            times, errors = _envelope(result.time[1:], result.errors)
            ax.semilogy(times, errors, color=COLORS[algorithm], lw=0.9, label=ALGORITHM_LABELS[algorithm])
        ax.axhline(PAPER_STEADY_ERRORS[dt], color="gray", ls=":", lw=1.2, label=f"paper: around {PAPER_STEADY_ERRORS[dt]:.0e} m")
        ax.set(title=f"({letter}) ι = {dt:g} s (λ = {runs[run_key('fltve', dt)].config.gain / dt:g}/s)", ylabel=r"$e(t_{k+1})$ (m)")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    figure.suptitle(r"Fig. 4: tracking error $e(t_{k+1}) = \|\mathbf{l}_a(t_{k+1}) - \mathbf{l}_d(t_{k+1})\|$, h = 0.1 (bin maxima shown)")
    return _save(figure, destination)


def _zero_position(levels: np.ndarray) -> float:
    """Where σ = 0 is drawn on a log axis: one decade below the smallest positive level."""
    return float(levels[levels > 0].min() / 10)


def _noise_axis(ax, levels: np.ndarray, symbol: str, unit: str) -> None:
    """Log x axis with σ = 0 drawn one decade left of the rest and labelled "0"."""
    zero = _zero_position(levels)
    ax.set_xscale("log")
    ticks = [zero, *levels[levels > 0]]
    ax.set_xticks(ticks, ["0", *[f"$10^{{{int(round(np.log10(v)))}}}$" for v in levels[levels > 0]]])
    ax.minorticks_off()
    ax.axvspan(zero * 10**-0.3, zero * 10**0.5, color="0.93", zorder=0)
    ax.set_xlim(zero * 10**-0.3, levels.max() * 10**0.3)
    ax.set_xlabel(f"noise level {symbol} ({unit}); '0' = noise-free" if unit else f"noise level {symbol}; '0' = noise-free")


def plot_robustness(summary: dict, destination: Path) -> Path:
    """Fig. 5: steady error median and worst limit margin against the noise level, both algorithms.

    Rows: measurement noise on the joints (σ_q, rad) and white noise on ν (σ_ν). Left: steady
    error median (log-log) with a slope-1 guide (error ∝ σ). Right: max over the run of
    max(q − q⁺, q⁻ − q) on a symmetric-log scale; above 0 a joint left its band.
    """
    figure = Figure(figsize=(12, 8.4))
    axes = figure.subplots(2, 2)
    figure.subplots_adjust(left=0.065, right=0.99, bottom=0.115, top=0.925, wspace=0.22, hspace=0.27)
    rows = (("joint", r"$\sigma_q$", "rad", "measurement noise on the joints"), ("nu", r"$\sigma_\nu$", "m/s, rad/s", "white noise on ν"))
    for (ax_error, ax_margin), (kind, symbol, unit, title), letter in zip(axes, rows, ("ab", "cd")):
        data = summary[kind]
        levels = np.array(data["levels"], float)
        positive = levels > 0
        zero = _zero_position(levels)
        for algorithm in ("fltve", "conventional"):
            item = data[algorithm]
            color, label = COLORS[algorithm], ALGORITHM_LABELS[algorithm]
            style = dict(marker="o", ls="-", ms=8) if algorithm == "fltve" else dict(marker="s", ls="--", ms=5, mfc="white")
            for ax, values in ((ax_error, np.array(item["steady_error_median"])), (ax_margin, np.array(item["max_limit_violation"]))):
                ax.plot(levels[positive], values[positive], color=color, label=label, **style)
                # σ = 0 sits apart on the log axis, not joined to the rest.
                ax.plot(np.full((~positive).sum(), zero), values[~positive], color=color, **{**style, "ls": "none"})
        ax_error.set_yscale("log")
        fltve = data["fltve"]
        if fltve["noise_dominated_levels"]:
            anchor_s = fltve["noise_dominated_levels"][0]
            anchor_e = fltve["steady_error_median"][data["levels"].index(anchor_s)]
            guide = levels[levels >= anchor_s]
            ax_error.loglog(guide, anchor_e * guide / anchor_s / 3, "k:", lw=1.2, label=r"guide: slope 1 ($e \propto \sigma$), shifted down")
        ax_error.set(title=f"({letter[0]}) steady error, {title}", ylabel=r"steady median of $e_k$ (m)")
        _noise_axis(ax_error, levels, symbol, unit)
        ax_margin.set_yscale("symlog", linthresh=1e-6)
        ax_margin.axhline(0.0, color="crimson", lw=1.0, ls="--", label="band edge (above: outside)")
        ax_margin.axhspan(0.0, 1.0, color="crimson", alpha=0.06, zorder=0)
        low = min(min(data[a]["max_limit_violation"]) for a in ("fltve", "conventional"))
        high = max(max(data[a]["max_limit_violation"]) for a in ("fltve", "conventional"))
        ax_margin.set_ylim(low * 3, max(high, 1e-6) * 30)
        ax_margin.set(
            title=f"({letter[1]}) worst limit margin, {title}",
            ylabel=r"$\max_{k,i}\,\max(q - q^+,\ q^- - q)$ (rad)",
        )
        _noise_axis(ax_margin, levels, symbol, unit)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    edge_handles, edge_labels = axes[0, 1].get_legend_handles_labels()
    figure.legend(handles + edge_handles[-1:], labels + edge_labels[-1:], loc="lower center", ncols=4)
    figure.suptitle(
        f"Fig. 5: robustness, ι = {summary['dt']:g} s, h = 0.1, {summary['duration']:g} s runs, seed {summary['seed']} "
        "(steady = last half)"
    )
    return _save(figure, destination)


def plot_formula_orders(summary: dict, destination: Path) -> Path:
    """Fig. 6: FLTVE's steady error against ι for each formula (h fixed), with ι^{p+1} guides."""
    figure = Figure(figsize=(8.5, 6))
    ax = figure.subplots()
    figure.subplots_adjust(left=0.095, right=0.99, bottom=0.085, top=0.88)
    dts = np.array(summary["dts"], float)
    guides_drawn = set()
    for name in FORMULA_NAMES:
        item = summary[name]
        errors = np.array(item["steady_error_median"])
        style = {"paper": dict(marker="o", ls="-", ms=8), "conventional": dict(marker="s", ls="--", ms=5, mfc="white")}.get(
            name, dict(marker="^", ls="-", ms=7)
        )
        ax.loglog(dts, errors, color=FORMULA_COLORS[name], lw=1.5, **style,
                  label=f"{item['label']} (order p = {item['formula_order']}): fitted slope {item['slope']:.2f}")
        order = item["expected_slope"]
        if order not in guides_drawn:
            guides_drawn.add(order)
            ax.loglog(dts, errors[-1] * (dts / dts[-1]) ** order * 0.4, color="0.4", ls=(0, (2, 2)), lw=1,
                      label=rf"guide $\propto \iota^{{{order}}}$ = $\iota^{{p+1}}$ (shifted down)")
    ax.set(
        xlabel=r"sampling gap $\iota$ (s)",
        ylabel=r"steady median of $e_k$ (m)",
        title=rf"h = λι = {summary['gain']:g} fixed (λ = {summary['gain'] / dts.max():g} … {summary['gain'] / dts.min():g}/s), "
        f"{summary['duration']:g} s runs, steady = last half",
    )
    ax.set_xticks(dts, [f"{d:g}" for d in dts])
    ax.minorticks_off()
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(True, which="major", alpha=0.3)
    figure.suptitle("Fig. 6: FLTVE (18) with each discretisation formula: steady error against ι")
    return _save(figure, destination)


def plot_long_runs(summary: dict, destination: Path) -> Path:
    """Fig. 7: joint change and worst margin per cycle, paper's step against the home gain."""
    figure = Figure(figsize=(11, 4.6))
    left, right = figure.subplots(1, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.13, top=0.84, wspace=0.25)
    styles = {0.0: dict(color="tab:blue", marker="o", label="paper's minimum-norm step (c = 0)")}
    for key, item in summary["schemes"].items():
        style = styles.get(item["home_gain"], dict(color="tab:green", marker="s",
                                                   label=f"repeatable variant, c = {item['home_gain']:g}/s"))
        cycles = np.arange(1, len(item["joint_change"]) + 1)
        left.semilogy(cycles, item["joint_change"], lw=1.5, ms=5, **style)
        right.plot(cycles, np.array(item["worst_margin"]), lw=1.5, ms=5, **style)
    left.set(xlabel="cycle k (48 s each)", ylabel=r"$\|q(kP) - q((k-1)P)\|_\infty$ (rad)",
             title="joint change over each period")
    right.axhline(0.0, color="k", lw=0.8)
    right.set_yscale("symlog", linthresh=1e-8)
    right.set(xlabel="cycle k (48 s each)", ylabel=r"max over the cycle of max$(q - q^+, q^- - q)$ (rad)",
              title="worst margin per cycle (> 0: a joint left its band)")
    for axis in (left, right):
        axis.grid(True, alpha=0.3)
        axis.set_xticks(range(1, summary["cycles"] + 1, 2))
    right.legend(loc="center right", fontsize=8)
    figure.suptitle(
        f"Fig. 7: {summary['cycles']} periods of the paper's path (ι = {summary['dt']:g} s, h = {summary['gain']:g}, "
        "±15°, posture on)"
    )
    destination.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(destination, dpi=110)
    return destination


def plot_qp_comparison(runs: dict[str, RunResult], summary: dict, destination: Path, dt: float = 0.01) -> Path:
    """Fig. 8: (a) e_k at ι = ``dt``; (b) steady error against ι; (c) worst margin over time; (d) posture drift."""
    figure = Figure(figsize=(12, 8.5))
    (ax_error, ax_order), (ax_margin, ax_drift) = figure.subplots(2, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.07, top=0.91, wspace=0.22, hspace=0.32)
    for algorithm in QP_ALGORITHMS:
        result = runs[run_key(algorithm, dt)]
        color, label = COLORS[algorithm], ALGORITHM_LABELS[algorithm]
        every = slice(None, None, max(1, result.time.size // 4000))
        ax_error.semilogy(result.time[1:][every], np.maximum(result.errors[every], 1e-17), color=color, lw=0.9, label=label)
        margin = np.max(np.maximum(result.q - result.upper, result.lower - result.q), axis=1)
        ax_margin.plot(result.time[every], margin[every], color=color, lw=0.9, label=label)
        drift = np.abs(result.q.sum(axis=1) - result.q[0].sum())
        ax_drift.semilogy(result.time[every], np.maximum(drift[every], 1e-17), color=color, lw=0.9, label=label)
        item = summary[algorithm]
        ax_order.loglog(summary["dts"], item["steady_error_median"], "o-", color=color,
                        label=f"{label}: fitted slope {item['slope']:.2f}")
    dts = np.array(summary["dts"])
    for order, anchor in ((2, "qp"), (4, "fltve")):
        base = summary[anchor]["steady_error_median"][1]
        ax_order.loglog(dts, base * (dts / dts[1]) ** order * 0.3, color="0.4", ls=(0, (2, 2)), lw=1,
                        label=rf"guide $\propto \iota^{order}$")
    ax_margin.axhline(0.0, color="k", lw=0.8)
    ax_error.set(title=f"(a) tracking error, ι = {dt:g} s", xlabel="t (s)", ylabel=r"$e(t_{k+1})$ (m)")
    ax_order.set(title="(b) steady error against ι (h = 0.1 fixed)", xlabel=r"$\iota$ (s)", ylabel="steady median (m)")
    ax_order.set_xticks(dts, [f"{d:g}" for d in dts])
    ax_order.minorticks_off()
    ax_margin.set(title=f"(c) worst limit margin max(q − q⁺, q⁻ − q), ι = {dt:g} s (> 0: outside)",
                  xlabel="t (s)", ylabel="rad")
    ax_drift.set(title=f"(d) posture drift |Σq(t) − Σq(t₀)| (zeros at 1e-17), ι = {dt:g} s", xlabel="t (s)", ylabel="rad")
    for ax in (ax_error, ax_order, ax_margin, ax_drift):
        ax.legend(loc="best", fontsize=7)
        ax.grid(True, alpha=0.3)
    figure.suptitle("Fig. 8: FLTVE (18), conventional (19) and QP-based IK on the paper's experiment")
    return _save(figure, destination)


FigureJob = Callable[[Path], Path]


def _paper_figure_jobs(runs: dict[str, RunResult], robot: Robot) -> dict[str, FigureJob]:
    """Figs. 1–4 (they need only the paper's runs)."""
    fltve = runs[run_key("fltve", FIGURE_DT)]
    conventional = runs[run_key("conventional", FIGURE_DT)]
    return {
        "fig1": lambda path: plot_arm(fltve, robot, path),
        "fig2": lambda path: plot_joints(fltve, conventional, path),
        "fig3": lambda path: plot_joint_sum(fltve, conventional, path),
        "fig4": lambda path: plot_errors(runs, path),
    }


def render_figures(jobs: dict[str, FigureJob], out_dir: Path, on_done: Callable[[], None] | None = None) -> dict[str, Path]:
    """Each job's figure into ``out_dir`` under its :data:`FIGURE_NAMES` file, ``on_done()`` after each."""
    figures = {}
    for key, job in jobs.items():
        figures[key] = job(out_dir / FIGURE_NAMES[key])
        if on_done is not None:
            on_done()
    return figures


def can_fork() -> bool:
    """Whether figures may render in a forked process: Linux, fork available, more than one CPU."""
    return (
        PARALLEL_FIGURES
        and sys.platform.startswith("linux")
        and "fork" in multiprocessing.get_all_start_methods()
        and (os.cpu_count() or 1) > 1
    )
