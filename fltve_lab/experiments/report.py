"""``report.md`` and ``results.json`` of ``fltve-lab reproduce``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fltve_lab.experiments.common import (
    ALGORITHM_LABELS, Claim, ERRATA, FORMULA_NAMES, NOISE_DOMINATES, PAPER_STEADY_ERRORS,
    QUICK_DURATION,
)
from fltve_lab.experiments.runs import settling, worst_violation
from fltve_lab.experiments.qp import qp_section
from fltve_lab.experiments.long_runs import long_run_section
from fltve_lab.run.results import RunResult, jsonable
from fltve_lab.experiments.startup import startup_section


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
        *qp_section(diagnostics["fltve_vs_qp"]),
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
