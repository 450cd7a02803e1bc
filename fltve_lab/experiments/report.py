"""``report.md`` and ``results.json`` of ``fltve-lab reproduce``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fltve_lab.experiments.common import (
    ALGORITHM_LABELS, Claim, ERRATA, FORMULA_NAMES, NOISE_DOMINATES, PAPER_STEADY_ERRORS,
    QP_ALGORITHMS, QUICK_DURATION,
)
from fltve_lab.experiments.runs import STARTS, settling, startup_row, worst_violation
from fltve_lab.run.results import RunResult, jsonable


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _claims_table(claims: list[Claim]) -> list[str]:
    lines = ["| # | Claim of the paper | Where | Measured | Verdict |", "|---|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        note = f" [{i}]" if c.explanation else ""
        lines.append(f"| {i} | {_cell(c.claim)} | {_cell(c.source)} | {_cell(c.measured)} | **{c.verdict}**{note} |")
    lines.append("")
    lines += [f"[{i}] {c.explanation}\n" for i, c in enumerate(claims, 1) if c.explanation]
    return lines


def _runs_table(runs: dict[str, RunResult]) -> list[str]:
    lines = [
        "| run | ι (s) | λ (1/s) | T (s) | steps | steady median (m) | steady max (m) | max limit violation (rad) | max posture drift (rad) | µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, r in runs.items():
        m = r.metrics
        lines.append(
            f"| {key} | {r.config.dt:g} | {r.config.gain / r.config.dt:g} | {r.config.duration:g} | {m.steps} | "
            f"{m.steady_error_median:.2e} | {m.steady_error_max:.2e} | {m.max_limit_violation:+.2e} | "
            f"{m.max_posture_drift:.2e} | {r.step_us:.0f} |"
        )
    return lines


def _levels_text(levels: list[float]) -> str:
    return ", ".join(f"{v:g}" for v in levels)


def _noise_reading(data: dict, symbol: str, unit: str, kind: str) -> list[str]:
    """Plain-words reading of one noise sweep's summary (:func:`_noise_summary`) of ``kind`` "joint" or "nu",
    whose level ``symbol`` (σ_q or σ_ν) is written with ``unit`` after a number ("rad", "m/s or rad/s")."""
    lines = []
    gain_unit = "m/rad" if kind == "joint" else "s"
    levels = data["levels"]
    for algorithm in ("fltve", "conventional"):
        item = data[algorithm]
        label = ALGORITHM_LABELS[algorithm]
        if item["ratio_per_decade"]:
            ratios = item["ratio_per_decade"]
            lines.append(
                f"- {label}: noise dominates the error from {symbol} = {item['noise_dominated_levels'][0]:g} {unit} on "
                f"(more than {NOISE_DOMINATES:g}× the noise-free {item['steady_error_median'][0]:.1e} m); there the steady "
                f"median grows ×{min(ratios):.2f}–{max(ratios):.2f} per decade (fitted slope {item['slope']:.3f}): in "
                f"proportion to {symbol}, e ≈ {np.mean(item['error_per_sigma']):.3g} {gain_unit} × {symbol}."
            )
        else:
            lines.append(f"- {label}: no level is noise-dominated; the error stays at the noise-free {item['steady_error_median'][0]:.1e} m.")
    fltve, conventional = data["fltve"], data["conventional"]
    violations = fltve["max_limit_violation"]
    if fltve["leaves_band_at"] is None:
        lines.append(
            f"- FLTVE keeps every joint inside the band at every level: worst margin {violations[0]:+.2e} rad noise-free, "
            f"{max(violations):+.2e} rad at worst."
        )
    else:
        first = fltve["leaves_band_at"]
        inside = [s for s, v in zip(levels, violations) if v <= 0 and s < first]
        lines.append(
            f"- FLTVE keeps the band up to {symbol} = {max(inside) if inside else 0:g} {unit} (worst margin there "
            f"{violations[levels.index(max(inside) if inside else 0)]:+.2e} rad; noise-free {violations[0]:+.2e} rad) and leaves it "
            f"at {symbol} = {first:g} {unit}, by {violations[levels.index(first)]:.1e} rad, once the noise-driven motion of "
            f"the joints is no longer small against the noise-free run's closest approach ({-violations[0]:.2e} rad)."
        )
    conv = np.array(conventional["max_limit_violation"])
    lines.append(
        f"- The conventional algorithm ignores the limits: its worst margin is {conv[0]:+.2e} rad noise-free and moves by "
        f"at most {np.max(np.abs(conv - conv[0])):.1e} rad with noise"
        + (f"; it is outside the band at {symbol} = {conventional['leaves_band_at']:g} {unit}." if conventional["leaves_band_at"] is not None else
           "; whether it leaves the band is decided by the path, not by the noise.")
    )
    drift = np.array(fltve["max_posture_drift"])
    if kind == "nu":
        lines.append(
            f"- ν noise enters the posture row A q̇ = d of (9) directly, so FLTVE's joint sum drifts: max |Σq − Σq(t₀)| = "
            + ", ".join(f"{d:.1e} rad ({symbol} = {s:g})" for s, d in zip(levels[1:], drift[1:]))
            + f" (noise-free {drift[0]:.1e} rad)."
        )
    else:
        lines.append(
            f"- Measurement noise does not disturb FLTVE's joint sum (max drift {np.max(drift):.1e} rad at every level): "
            "the posture row A q̇ = 0 does not read q."
        )
    return lines


def _noise_table(data: dict, symbol: str, unit: str) -> list[str]:
    lines = [
        f"| {symbol} ({unit}) | FLTVE steady median (m) | FLTVE worst margin (rad) | FLTVE posture drift (rad) "
        "| conventional steady median (m) | conventional worst margin (rad) |",
        "|---|---|---|---|---|---|",
    ]
    f, c = data["fltve"], data["conventional"]
    for i, level in enumerate(data["levels"]):
        lines.append(
            f"| {level:g} | {f['steady_error_median'][i]:.3e} | {f['max_limit_violation'][i]:+.3e} | {f['max_posture_drift'][i]:.1e} "
            f"| {c['steady_error_median'][i]:.3e} | {c['max_limit_violation'][i]:+.3e} |"
        )
    return lines


def _robustness_section(summary: dict, *, quick: bool) -> list[str]:
    lines = [
        "## Robustness to noise (the paper's stated future work)",
        "",
        f"Both algorithms at ι = {summary['dt']:g} s, h = 0.1, on the paper's path and band, {summary['duration']:g} s runs, "
        f"seed {summary['seed']} (so every number repeats). Measurement noise: the controller evaluates f, J and the limit "
        "rows at q̂_k = q_k + n_k, n_k ~ N(0, σ_q² I), while its multistep history keeps the commanded joints. ν noise: "
        "white noise N(0, σ_ν²) on every row of ν (m/s in the tracking rows, rad/s in the others), so ν̃ gains ι w_k. "
        "Errors are of the true joints; the worst margin is max over the run of max(q − q⁺, q⁻ − q) (> 0: outside). "
        "Each kind of noise is applied alone; '0' is the shared noise-free run. Fig. 5 draws both.",
        "",
    ]
    if quick:
        lines += [
            f"> Quick mode: {summary['duration']:g} s runs end before FLTVE's closest approach to the band (joint 1, "
            "t ≈ 12.3 s), so the margins here are not the full run's; the error's growth with σ is.",
            "",
        ]
    lines += ["Measurement noise on the joints:", "", *_noise_table(summary["joint"], "σ_q", "rad"), ""]
    lines += _noise_reading(summary["joint"], "σ_q", "rad", "joint") + [""]
    lines += ["White noise on ν:", "", *_noise_table(summary["nu"], "σ_ν", "m/s, rad/s"), ""]
    lines += _noise_reading(summary["nu"], "σ_ν", "m/s or rad/s", "nu") + [""]
    return lines


def _formula_section(summary: dict) -> list[str]:
    dts = summary["dts"]
    lines = [
        "## Discretisation formula orders (FLTVE with each formula)",
        "",
        f"FLTVE (18) on the paper's experiment with its multistep formula replaced (`RunConfig(formula=...)`), "
        f"h = {summary['gain']:g} fixed, ι = {_levels_text(dts)} s (λ = h/ι = "
        f"{_levels_text([summary['gain'] / d for d in dts])}/s), {summary['duration']:g} s runs, steady = last half. Fig. 6 draws them.",
        "",
        "| formula | order p | expected slope p + 1 | " + " | ".join(f"ι = {d:g} s (m)" for d in dts)
        + " | fitted slope | ratio per halving of ι | slowest settle (s) | worst margin (rad) |",
        "|---|---|---|" + "---|" * len(dts) + "---|---|---|---|",
    ]
    for name in FORMULA_NAMES:
        item = summary[name]
        lines.append(
            f"| {name} | {item['formula_order']} | {item['expected_slope']} | "
            + " | ".join(f"{e:.2e}" for e in item["steady_error_median"])
            + f" | **{item['slope']:.2f}** | {', '.join(f'{r:.1f}' for r in item['ratio_per_halving'])} "
            f"| {max(item['settle_time']):.1f} | {max(item['max_limit_violation']):+.1e} |"
        )
    paper, conventional = summary["paper"], summary["conventional"]
    measured_ratio = np.array(paper["steady_error_median"]) / np.array(conventional["steady_error_median"])
    lines += [
        "",
        "Why p + 1: with the formula's local truncation error τ_k = C ι^{p+1} z^{(p+1)} + …, the tracking error obeys "
        "e_{k+1} ≈ Σ a_i e_{k−i} − b h e_k + τ_k, whose steady state (Σ a_i = 1) is e ≈ τ/(b h). With h held fixed this is "
        "O(ι^{p+1}): O(ι⁴) for the paper's and the conventional formula (both third order), O(ι²) for Euler. (At fixed λ "
        "instead, h = λι shrinks with ι and the order would be p.) The online backward difference for l̇_d (third order) "
        "adds an O(ι⁴) term common to all three formulas, which Euler's O(ι²) swamps.",
        "",
        f"Measured: the fitted slopes are {paper['slope']:.2f} (paper), {conventional['slope']:.2f} (conventional), "
        f"{summary['euler']['slope']:.2f} (Euler) against 4, 4, 2. The leading constants C_{{p+1}}/b are "
        f"{paper['error_constant_over_b']:.3f} (paper) and {conventional['error_constant_over_b']:.3f} (conventional), a "
        f"ratio of {paper['error_constant_over_b'] / conventional['error_constant_over_b']:.3f}; the measured paper/conventional "
        f"error ratio is {measured_ratio.min():.3f}–{measured_ratio.max():.3f}: close to 1, so the leading constants alone do "
        "not set it (the common derivative term and the path's higher derivatives enter as well).",
        "",
    ]
    slowest = max(max(summary[name]["settle_time"]) for name in FORMULA_NAMES)
    window = summary["duration"] / 2
    lines[-2] += (
        f" The slowest run stays below 10× its steady median after t = {slowest:.1f} s, "
        + (f"before the steady window starts at {window:g} s." if slowest < window else
           f"after the steady window starts at {window:g} s: the slopes above are not yet steady-state ones.")
    )
    for name in FORMULA_NAMES:
        outside = [f"{d:g}" for d, v in zip(dts, summary[name]["max_limit_violation"]) if v > 0]
        if outside:
            lines += [
                f"With the {name} formula FLTVE leaves the band at ι = {', '.join(outside)} s (worst "
                f"{max(summary[name]['max_limit_violation']):+.1e} rad), where its steady tracking error is "
                f"{max(summary[name]['steady_error_median']):.1e} m; the inequality layers are discretised by the same "
                "formula, so a low-order formula blurs the band as it blurs the path.",
                "",
            ]
    return lines


def _cycle_table(summary: dict) -> list[str]:
    schemes = list(summary["schemes"].values())
    names = ["paper" if s["home_gain"] == 0 else f"c = {s['home_gain']:g}/s" for s in schemes]
    header = "| cycle | " + " | ".join(f"{name}: joint change (rad) | worst margin (rad)" for name in names) + " |"
    lines = [header, "|---|" + "---|---|" * len(schemes)]
    for k in range(len(schemes[0]["joint_change"])):
        cells = []
        for s in schemes:
            margin = s["worst_margin"][k]
            cells.append(f"{s['joint_change'][k]:.2e} | {'**' if margin > 0 else ''}{margin:+.2e}{'**' if margin > 0 else ''}")
        lines.append(f"| {k + 1} | " + " | ".join(cells) + " |")
    return lines


def long_run_section(summary: dict, figure_name: str) -> list[str]:
    """The report's "Long runs" section: the table per cycle, the figure and what it shows."""
    paper, home = list(summary["schemes"].values())[:2]
    first = paper["first_cycle_outside"]
    lost = (f"its band holds for {first - 1} cycles and is lost in cycle {first} (worst margin "
            f"{paper['worst_margin'][first - 1]:+.1e} rad), by up to {max(paper['worst_margin']):+.1e} rad later"
            if first else "its band holds in every cycle")
    home_first = home["first_cycle_outside"]
    home_text = ("the band holds in all cycles" if home_first is None else f"the band is lost in cycle {home_first}")
    return [
        "## Long runs: repeatability of the self-motion (beyond the paper)",
        "",
        f"The paper runs 80 s; its path repeats every {summary['period_s']:g} s. FLTVE on the paper's settings for "
        f"{summary['cycles']} periods ({summary['cycles'] * summary['period_s']:g} s), with the paper's minimum-norm step and "
        f"with the repeatable variant ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0], c = {summary['home_gain']:g}/s "
        "(`--home-gain`; among the solutions of W ż = ν the one nearest a pull toward the start posture: the "
        "repetitive-motion-planning criterion ½‖q̇ + c (q − q(t₀))‖² of Zhang, Guo, Cai and Chen, 2011, the "
        "literature's remedy for this joint-angle drift). Per cycle k: ‖q(kP) − q((k−1)P)‖_∞ and the worst "
        "margin max(q − q⁺, q⁻ − q) over the cycle (bold: outside).",
        "",
        *_cycle_table(summary),
        "",
        f"![fig7]({figure_name})",
        "",
        f"With the paper's step the joints end {min(paper['joint_change']):.1e} … {max(paper['joint_change']):.1e} rad "
        f"elsewhere after every period: minimum-norm redundancy resolution is not repeatable (a closed path in task "
        f"space does not give a closed path in joint space), and {lost}. The tracking error stays "
        f"{paper['steady_error_median']:.1e} m and the joint sum {paper['max_posture_drift']:.0e} rad: tracking and "
        "posture are solved, the self-motion wanders until the band is lost. This is not a bug of the "
        "implementation but a property of the scheme the paper's 80 s do not reach.",
        "",
        f"With c = {home['home_gain']:g}/s {home_text} (worst margin per cycle settles at {home['worst_margin'][-1]:+.2e} rad; "
        f"closest of the run {home['max_limit_violation']:+.2e} rad, in cycle 1), the change per cycle falls "
        f"geometrically to {home['joint_change'][-1]:.1e} rad (the end-of-cycle posture settles to a fixed point), the "
        f"steady tracking error is {home['steady_error_median']:.1e} m and the joint sum drifts "
        f"{home['max_posture_drift']:.0e} rad: the pull acts only within the solution set of W ż = ν.",
        "",
    ]


def _qp_verdicts(summary: dict) -> list[str]:
    """Sentences stating what was measured against the expectation."""
    qp, fltve = summary["qp"], summary["fltve"]
    dts = summary["dts"]
    lines = [
        f"- **Order in ι.** Expected O(ι²) for QP IK and O(ι⁴) for FLTVE at fixed h. Measured slopes: QP IK "
        f"{qp['slope']:.2f} (between neighbours {', '.join(f'{s:.2f}' for s in qp['local_slopes'])}), FLTVE "
        f"{fltve['slope']:.2f} ({', '.join(f'{s:.2f}' for s in fltve['local_slopes'])}). "
        + ("QP IK's error does scale as ι². " if abs(qp["slope"] - 2) < 0.3 else "QP IK's error does not scale as ι². ")
        + f"At ι = {dts[-1]:g} s QP IK's steady error is {qp['steady_error_median'][-1] / fltve['steady_error_median'][-1]:.2g}× "
        "FLTVE's.",
    ]
    qp_outside = [f"{d:g}" for d, v in zip(dts, qp["max_limit_violation"]) if v > 1e-12]
    fltve_outside = [f"{d:g}" for d, v in zip(dts, fltve["max_limit_violation"]) if v > 0]
    lines.append(
        "- **Band.** "
        + (f"QP IK holds the band as a hard constraint at every ι (worst margin {max(qp['max_limit_violation']):+.2e} rad: "
           "a joint rides on its bound, the constraint is active)"
           if not qp_outside else f"QP IK leaves the band at ι = {', '.join(qp_outside)} s "
           f"(worst {max(qp['max_limit_violation']):+.2e} rad)")
        + "; FLTVE "
        + (f"leaves it at ι = {', '.join(fltve_outside)} s (worst {max(fltve['max_limit_violation']):+.2e} rad)."
           if fltve_outside else f"stays inside at every ι (worst margin {max(fltve['max_limit_violation']):+.2e} rad).")
    )
    lines.append(
        f"- **Posture.** Worst joint-sum drift: QP IK {max(qp['max_posture_drift']):.1e} rad (hard equality "
        f"A(q − q(t₀)) = 0), FLTVE {max(fltve['max_posture_drift']):.1e} rad, conventional "
        f"{max(summary['conventional']['max_posture_drift']):.1e} rad (no layer 4)."
    )
    ratio = np.array(qp["step_us"]) / np.array(fltve["step_us"])
    lines.append(
        f"- **Cost.** QP IK takes {min(qp['step_us']):.0f}–{max(qp['step_us']):.0f} µs per step against FLTVE's "
        f"{min(fltve['step_us']):.1f}–{max(fltve['step_us']):.1f} µs ({ratio.min():.0f}–{ratio.max():.0f}×): pink builds "
        "the QP in Python each step, FLTVE's step is one compiled call."
    )
    return lines


def qp_section(summary: dict, figure_name: str) -> list[str]:
    """Lines of report.md's section "FLTVE vs QP-based IK"."""
    dts = summary["dts"]
    lines = [
        "## FLTVE vs QP-based IK",
        "",
        "QP-based differential IK is what robotics software does today (pink on pinocchio, mink, Drake): each step "
        "solves min ½‖J Δq − r‖² + ½μ‖Δq‖² subject to the band on q + Δq and the posture A(q + Δq − q(t₀)) = 0, "
        "with the same tracking law r = ι l̇_d − h(f − l_d) as the FLTVE's first row, the same online l̇_d, h = 0.1, "
        "band and path (`--algorithm qp`, pink + daqp, μ = 1e-4). It is a one-step (Euler) method. One run per cell, "
        "this machine; µs/step is `step_us` (median).",
        "",
        "| algorithm | ι (s) | steady error (m) | slope (fit over ι) | worst limit margin (rad) | posture drift (rad) | µs/step |",
        "|---|---|---|---|---|---|---|",
    ]
    for algorithm in QP_ALGORITHMS:
        item = summary[algorithm]
        for i, dt in enumerate(dts):
            slope = f"**{item['slope']:.2f}** (expected {item['expected_slope']})" if i == 0 else ""
            failure = f" (stopped: {item['failure'][i]})" if item["failure"][i] else ""
            lines.append(
                f"| {item['label']} | {dt:g} | {item['steady_error_median'][i]:.2e}{failure} | {slope} | "
                f"{item['max_limit_violation'][i]:+.2e} | {item['max_posture_drift'][i]:.1e} | {item['step_us'][i]:.1f} |"
            )
    lines += ["", *_qp_verdicts(summary), "", f"![fig8]({figure_name})", ""]
    return lines


def startup_section(study: dict) -> list[str]:
    """The report's start-up section: the table at both ι, the verdict at each, the convergence."""
    lines = [
        "## Start-up (unstated in the paper)",
        "",
        "The multistep formulas need z(t₋₁), z(t₋₂), z(t₋₃) and the backward difference needs three past samples of "
        "l_d. Every other run here uses the **rest** start-up: the missing z samples repeat z(t₀), and l̇_d(t_k) is 0 "
        "at k = 0, then the first- and second-order backward differences until four samples exist. Compared with "
        "**euler** (Euler steps until the history is full) and **history of (10)** (z and l_d at t₋₁…t₋₃ from the "
        "continuous solution (10) integrated backward, the four-point difference from the first step), on the "
        f"paper's {study['duration']:g} s run, with γ(t₀) = θ(t₀) = 1 (paper) and with slacks consistent with the band "
        f"(γ(t₀) = θ(t₀) = {study['consistent_slack0']:.3f}):",
        "",
        "| ι (s) | slacks | start | max limit violation (rad) | steady median (m) | posture drift (rad) |",
        "|---|---|---|---|---|---|",
    ]
    for row in study["table"]:
        slacks = "paper (1)" if row["slack0"] == 1.0 else "consistent"
        lines.append(
            f"| {row['dt']:g} | {slacks} | {row['start']} | {row['max_limit_violation']:+.2e} | "
            f"{row['steady_error_median']:.2e} | {row['max_posture_drift']:.1e} |"
        )
    fine = [startup_row(study, 0.01, s)["max_limit_violation"] for s in STARTS]
    coarse_rest = startup_row(study, 0.1, "rest")["max_limit_violation"]
    coarse_others = [startup_row(study, 0.1, s)["max_limit_violation"] for s in STARTS[1:]]
    consistent_rest = startup_row(study, 0.1, "rest", True)["max_limit_violation"]
    conv = study["convergence"]
    ratios = {k: ", ".join(f"{r:.2f}" for r in v["ratio_per_halving"]) for k, v in conv.items()}
    spread = max(fine) - min(fine)
    fine_same = all(v <= 0 for v in fine) or all(v > 0 for v in fine)
    flips = coarse_rest > 0 and all(v <= 0 for v in coarse_others)
    lines += [
        "",
        f"- **ι = 0.01 s**: margins {', '.join(f'{v:+.2e}' for v in fine)} rad (spread {spread:.0e} rad between starts); "
        + ("the start-up does not matter and the claim that results do not depend on it **holds** here."
           if fine_same else "the start-up decides whether the band holds: the claim **does not hold** here."),
        f"- **ι = 0.1 s**: rest {'leaves' if coarse_rest > 0 else 'keeps'} the band ({coarse_rest:+.1e} rad; "
        f"{consistent_rest:+.1e} with consistent slacks), euler and the history of (10) give "
        f"{', '.join(f'{v:+.1e}' for v in coarse_others)} rad. "
        + ("The verdict flips: the steady error is the same, but whether the band holds depends on the start, so the "
           "claim **does not hold** for the limits at ι = 0.1 s; the overshoot is the start-up's, not the "
           "discretisation's." if flips else "The start-up does not decide the band here."),
        "",
        f"The start-up also leaves a trace in the joints. At λ = {study['convergence_lam']:g}/s the distance "
        f"‖q_ι(2 s) − q(2 s)‖ to (10) shrinks per halving of ι (ι = {', '.join(f'{d:g}' for d in study['convergence_dts'])} s) "
        f"by {ratios['rest']} with the rest start (first order), by {ratios['rest with exact l̇_d']} when l̇_d is exact "
        f"from the first step but z(t₀) is still repeated (still first order), and by {ratios['history of (10)']} from the "
        "history of (10) (third order, as formula (11) promises). So the repeated history alone causes the "
        "first-order offset, not the unknown l̇_d(t₀): repeating z(t₀) while ż(t₀) ≠ 0 puts an O(ι) error into the "
        "first steps, and its part along the arm's self-motion (which no layer corrects) stays. The tracking error "
        "is unaffected.",
        "",
    ]
    return lines


def write_report(
    destination: Path,
    claims: list[Claim],
    runs: dict[str, RunResult],
    figures: dict[str, Path],
    diagnostics: dict,
    *,
    quick: bool,
    wall_s: float,
) -> Path:
    """Write ``report.md``: claims, figures (linked by file name), the studies of ``diagnostics``
    (:attr:`ReproduceResult.diagnostics`), all runs, start-up, errata; ``wall_s`` in seconds."""
    lines = ["# Reproduction of Section V: claims against measurements", ""]
    if quick:
        lines += [
            f"> **Quick mode**: every run is shortened to {QUICK_DURATION:g} s. These are not the paper's 80 s runs; "
            "at ι = 0.1 s (λ = 1/s) the start-up transient has not died out, so steady errors and the fitted "
            "order are not the paper's quantities. Run without `--quick` for the real comparison.",
            "",
        ]
    lines += [
        "Settings (the paper's Section V): six-link planar arm, 1 m links; η(t₀) = [3π/4, −π/2, −π/4, π/6, π/3, −π/6] rad; "
        "γ(t₀) = θ(t₀) = 1; constant limits η(t₀) ± π/12; h = 0.1; posture task A = [1 … 1], B = 0, d = 0; "
        "the path exactly as printed with c = f(η(t₀)); l̇_d by the paper's backward difference; "
        "ι = 0.1, 0.01, 0.001 s. Errors e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖; steady = the last half of the run. "
        "(η in the paper is q in the code.)",
        "",
        "## Claims",
        "",
        *_claims_table(claims),
        "## Figures",
        "",
        *[f"![{key}]({path.name})\n" for key, path in figures.items()],
        *_robustness_section(diagnostics["robustness"], quick=quick),
        *_formula_section(diagnostics["formula_orders"]),
        *long_run_section(diagnostics["long_runs"], figures["fig7"].name),
        *qp_section(diagnostics["fltve_vs_qp"], figures["fig8"].name),
        "## All runs",
        "",
        *_runs_table(runs),
        "",
        *startup_section(diagnostics["startup"]),
        "## Errata in the printed text",
        "",
        *[f"- {item}" for item in ERRATA],
        "",
        f"Generated by `fltve-lab reproduce{' --quick' if quick else ''}` in {wall_s:.1f} s.",
        "",
    ]
    destination.write_text("\n".join(lines), encoding="utf-8")
    return destination


def write_results(
    destination: Path, claims: list[Claim], runs: dict[str, RunResult], diagnostics: dict, *, quick: bool, wall_s: float
) -> Path:
    """Write ``results.json``: every run's settings and metrics, the diagnostics, the claims."""
    data = {
        "quick": quick,
        "wall_s": wall_s,
        "paper_steady_errors": {f"{k:g}": v for k, v in PAPER_STEADY_ERRORS.items()},
        "runs": {key: {**r.summary(), "worst_violation": worst_violation(r), **settling(r)} for key, r in runs.items()},
        "diagnostics": diagnostics,
        "claims": [c._asdict() for c in claims],
        "startup": "rest: z(t₋₁..t₋₃) = z(t₀); l̇_d = 0 at k = 0, then 1st/2nd-order backward differences",
        "errata": list(ERRATA),
    }
    destination.write_text(json.dumps(jsonable(data), indent=2, ensure_ascii=False), encoding="utf-8")
    return destination
