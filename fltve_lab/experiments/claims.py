"""The paper's claims, each next to what was measured, with a verdict and why."""

from __future__ import annotations

import numpy as np

from fltve_lab.experiments.common import (
    Claim, FIGURE_DT, PAPER_DTS, PAPER_STEADY_ERRORS, SENSITIVITY_SCALE, fit_order, run_key,
)
from fltve_lab.experiments.runs import settling, worst_violation
from fltve_lab.run.results import RunResult


def _per_dt(runs: dict[str, RunResult], algorithm: str, metric: str) -> dict[str, float]:
    """A metric of the algorithm's run at each ι of Fig. 4, keyed "0.1", "0.01", "0.001"."""
    return {f"{dt:g}": getattr(runs[run_key(algorithm, dt)].metrics, metric) for dt in PAPER_DTS}


def _violations_text(values: dict[str, float]) -> str:
    return "max limit violation: " + ", ".join(f"{v:+.2e} rad (ι = {k} s)" for k, v in values.items()) + "."


def _claim_tracking(runs: dict[str, RunResult]) -> Claim:
    result = runs[run_key("fltve", FIGURE_DT)]
    s = settling(result)
    rate = float(np.linalg.norm(result.desired[1] - result.desired[0]) / FIGURE_DT)
    holds = s["settle_time"] < 10.0 and result.metrics.steady_error_median < 1e-6
    return Claim(
        "tracking",
        "FLTVE (18) tracks the desired path online quickly (ι = 0.01 s).",
        "Sec. V, Fig. 1",
        f"largest error {s['max_error']:.2e} m at t = {s['max_error_time']:.2f} s; below 10× the steady "
        f"median ({result.metrics.steady_error_median:.1e} m) for good after t = {s['settle_time']:.2f} s.",
        "holds" if holds else "does not hold",
        f"The arm starts on the path (c = f(q(t₀))); the early error of ~ι·|l̇_d(t₀)| = {rate * FIGURE_DT:.1e} m "
        "comes from the online derivative, which has no history at t₀ and starts from l̇_d = 0.",
        {**s, "steady_error_median": result.metrics.steady_error_median},
    )


def _steady_explanation(result: RunResult) -> str:
    """Why a steady error misses the claim: still settling at the end of the run, or not."""
    errors = result.errors
    quarter = max(1, errors.size // 4)
    third, last = np.median(errors[-2 * quarter : -quarter]), np.median(errors[-quarter:])
    if last < 0.5 * third:
        return (
            f"The run ends before the error settles (median {third:.1e} m in its third quarter, {last:.1e} m in the "
            f"last): λ = h/ι = {result.config.gain / result.config.dt:g}/s makes the start-up transient slow; "
            "a longer run is needed."
        )
    return "More than a decade away from the claim although the error has settled (see Fig. 4)."


def _claim_steady(runs: dict[str, RunResult], dt: float) -> Claim:
    measured = {alg: runs[run_key(alg, dt)].metrics.steady_error_median for alg in ("fltve", "conventional")}
    claimed = PAPER_STEADY_ERRORS[dt]
    off = float(np.log10(measured["fltve"] / claimed))  # decades from the claim
    verdict = "holds" if abs(off) <= 1 else "does not hold"
    return Claim(
        f"steady_error_{dt:g}",
        f"Steady tracking error around {claimed:.0e} m at ι = {dt:g} s.",
        "Sec. V, Fig. 4",
        f"median of the last half: FLTVE {measured['fltve']:.2e} m, conventional {measured['conventional']:.2e} m "
        f"({off:+.2f} decades from the claim).",
        verdict,
        "" if verdict == "holds" else _steady_explanation(runs[run_key("fltve", dt)]),
        {"claimed": claimed, **{f"{k}_median": v for k, v in measured.items()},
         **{f"{k}_max": runs[run_key(k, dt)].metrics.steady_error_max for k in measured}},
    )


def _claim_order(runs: dict[str, RunResult]) -> Claim:
    slopes = {algorithm: fit_order(np.array(PAPER_DTS), np.array(list(_per_dt(runs, algorithm, "steady_error_median").values())))
              for algorithm in ("fltve", "conventional")}
    verdict = "holds" if all(abs(s - 4) <= 0.5 for s in slopes.values()) else "does not hold"
    return Claim(
        "order",
        "Tracking error is O(ι⁴).",
        "Sec. V, Fig. 4; Theorem 1",
        f"least-squares slope of log10(steady median) against log10(ι) over ι = 0.1, 0.01, 0.001 s: "
        f"FLTVE {slopes['fltve']:.2f}, conventional {slopes['conventional']:.2f}.",
        verdict,
        "h = λι is held at 0.1, so λ grows as ι shrinks (1, 10, 100 /s)."
        + ("" if verdict == "holds" else " The slope is not within 4 ± 0.5: a run may not have reached steady state."),
        {f"{k}_slope": v for k, v in slopes.items()},
    )


def _claim_similar(runs: dict[str, RunResult]) -> Claim:
    fltve, conventional = (_per_dt(runs, algorithm, "steady_error_median") for algorithm in ("fltve", "conventional"))
    ratios = {k: conventional[k] / fltve[k] for k in fltve}
    holds = all(0.1 <= r <= 10 for r in ratios.values())
    return Claim(
        "similar_tracking",
        "The conventional algorithm's tracking error is similar to FLTVE's.",
        "Sec. V, Fig. 4",
        "conventional / FLTVE steady medians: " + ", ".join(f"{v:.2f} (ι = {k} s)" for k, v in ratios.items()) + ".",
        "holds" if holds else "does not hold",
        "",
        {"ratio_at_" + k: v for k, v in ratios.items()},
    )


def _claim_limits_fig2(runs: dict[str, RunResult]) -> Claim:
    worst = worst_violation(runs[run_key("fltve", FIGURE_DT)])
    holds = worst["value"] <= 0
    return Claim(
        "fltve_limits",
        "FLTVE (18) keeps every joint inside its limits during the whole run (ι = 0.01 s).",
        "Sec. V, Fig. 2",
        f"max over steps and joints of max(q − q⁺, q⁻ − q) = {worst['value']:+.2e} rad "
        f"(joint {worst['joint']}, {worst['bound']} bound, t = {worst['time']:.2f} s).",
        "holds" if holds else "does not hold",
        f"Negative is the closest margin: joint {worst['joint']} comes within {-worst['value']:.1e} rad of its "
        "bound and no joint crosses." if holds else "A joint left its band.",
        worst,
    )


def _overshoot_explanation(d: dict) -> str:
    """Plain words for the ι = 0.1 s overshoot, from :func:`_overshoot_diagnostics` and the start-up study."""
    w, ref, cons = d["discrete_worst"], d["reference_worst"], d["consistent_slack_worst"]
    text = (
        f"At ι = 0.1 s joint {w['joint']} passes its {w['bound']} bound by {w['value']:.1e} rad at t = {w['time']:.1f} s. "
        f"With γ(t₀) = θ(t₀) = 1 the slack residuals q − q⁺ + γ², q⁻ − q + θ² start at 1 − π/12 = 0.74 and decay "
        f"as exp(−λt) with λ = h/ι = {d['lam']:g}/s, so at that time the inequality layers only guarantee the band "
        f"widened by {d['slack_transient_at_worst']:.1e} rad. The exact solution (10) at the same λ "
    )
    if ref["value"] <= 0:
        text += (
            f"stays inside (margin {d['reference_margin_at_discrete_worst']:+.1e} rad at that instant; closest "
            f"{ref['value']:+.1e} rad, joint {ref['joint']}, t = {ref['time']:.1f} s), "
        )
    else:
        text += f"leaves the band too (by {ref['value']:.1e} rad, joint {ref['joint']}, t = {ref['time']:.1f} s), "
    text += f"and the discrete run is {d['discrete_minus_reference_at_worst']:.1e} rad from it at that instant. "
    starts = d.get("starts")
    if starts is None:
        return text
    paper, consistent = starts["paper_slacks"], starts["consistent_slacks"]
    others = [s for s in paper if s != "rest"]
    listed = ", ".join(f"{name} {paper[name]:+.1e} rad" for name in others)
    if all(paper[name] <= 0 for name in others):
        text += (
            "That gap is the start-up's, not the discretisation's: the rest start repeats z(t₀) as z(t₋₁…t₋₃) "
            "although the state is already moving, and estimates l̇_d in steps 1–2 by lower-order differences. "
            f"From the Euler start or a history from the continuous solution (10) the same run stays inside: {listed}. "
        )
    else:
        text += f"Other starts give {listed}. "
    text += (
        "Started with slacks consistent with the band (γ(t₀)² = q⁺ − q(t₀), θ(t₀)² = q(t₀) − q⁻), rest gives "
        f"{cons['value']:+.1e} rad (joint {cons['joint']}, t = {cons['time']:.1f} s)"
    )
    listed = ", ".join(f"{name} {consistent[name]:+.1e} rad" for name in others)
    if cons["value"] > 0 and all(consistent[name] <= 0 for name in others):
        return text + f", again the start-up's and not an O(ι⁴) effect: from the same slacks {listed}."
    return text + f"; from the same slacks {listed}."


def _claim_limits_other(runs: dict[str, RunResult], overshoot: dict) -> Claim:
    values = _per_dt(runs, "fltve", "max_limit_violation")
    inside = [k for k, v in values.items() if v <= 0]
    verdict = "holds" if len(inside) == len(values) else ("partly" if inside else "does not hold")
    explanation = _overshoot_explanation(overshoot) if values["0.1"] > 0 else ""
    return Claim(
        "fltve_limits_all_dt",
        "(Implied: 'the other settings are the same' for Fig. 4.) FLTVE keeps the limits at ι = 0.1 and 0.001 s too.",
        "Sec. V, Fig. 4 runs (joints not plotted in the paper)",
        _violations_text(values),
        verdict,
        explanation,
        {**{"violation_at_" + k: v for k, v in values.items()}, "overshoot": overshoot},
    )


def _claim_posture(runs: dict[str, RunResult]) -> Claim:
    drifts = _per_dt(runs, "fltve", "max_posture_drift")
    worst = max(drifts.values())
    return Claim(
        "fltve_posture",
        "FLTVE (18) keeps the joint sum (last link's angle) invariant.",
        "Sec. V, Fig. 3",
        f"max |Σq(t_k) − Σq(t₀)| = {worst:.1e} rad (worst over ι = 0.1, 0.01, 0.001 s).",
        "holds" if worst < 1e-8 else "does not hold",
        "",
        {"drift_at_" + k: v for k, v in drifts.items()},
    )


def _claim_conventional_posture(runs: dict[str, RunResult]) -> Claim:
    drifts = _per_dt(runs, "conventional", "max_posture_drift")
    least = min(drifts.values())
    return Claim(
        "conventional_posture",
        "The conventional algorithm (19) fails to keep the joint sum invariant.",
        "Sec. V, Fig. 3",
        f"max |Σq(t_k) − Σq(t₀)| = {least:.2f} rad or more (ι = 0.1, 0.01, 0.001 s).",
        "holds" if least > 1e-3 else "does not hold",
        "",
        {"drift_at_" + k: v for k, v in drifts.items()},
    )


def _sensitivity_text(fltve: RunResult, conventional: RunResult) -> str:
    """What the scaled path shows about the limits claim, in plain words."""
    head = f"On the path scaled by {SENSITIVITY_SCALE:g} ({conventional.config.duration:g} s at ι = {FIGURE_DT:g} s) "
    conv, flt = conventional.metrics.max_limit_violation, fltve.metrics.max_limit_violation
    if conv <= 0:
        return head + f"the conventional algorithm stays inside as well (closest {-conv:.1e} rad)."
    text = head + f"the conventional algorithm does leave the band (by {conv:.2e} rad); "
    if flt > 0:
        return text + (
            f"but FLTVE leaves it too (by {flt:.2e} rad, steady error max {fltve.metrics.steady_error_max:.1e} m): "
            "the printed path sits at the edge of what the ±15° band allows."
        )
    return text + f"FLTVE stays inside (closest {-flt:.1e} rad), as the paper describes."


def _claim_conventional_limits(runs: dict[str, RunResult]) -> Claim:
    values = _per_dt(runs, "conventional", "max_limit_violation")
    fltve_big = runs["sensitivity/fltve"]
    conv_big = runs["sensitivity/conventional"]
    left = [k for k, v in values.items() if v > 0]
    verdict = "holds" if len(left) == len(values) else ("partly" if left else "does not hold")
    explanation = (
        "On the path as printed (with its repeated sin(πt/8)) every joint of the conventional run stays inside the "
        f"band, the closest at {-max(values.values()):.1e} rad. The claim may hold for the path the authors meant "
        "(two different terms); it cannot be checked without it. " + _sensitivity_text(fltve_big, conv_big)
    )
    return Claim(
        "conventional_limits",
        "The conventional algorithm (19) sometimes leaves the joint limits.",
        "Sec. V, Fig. 2",
        _violations_text(values),
        verdict,
        explanation if verdict != "holds" else "",
        {
            **{"violation_at_" + k: v for k, v in values.items()},
            "scaled_path": {
                "scale": SENSITIVITY_SCALE,
                "conventional_violation": conv_big.metrics.max_limit_violation,
                "fltve_violation": fltve_big.metrics.max_limit_violation,
                "fltve_steady_error_max": fltve_big.metrics.steady_error_max,
            },
        },
    )


def build_claims(runs: dict[str, RunResult], overshoot: dict) -> list[Claim]:
    """The claims table from the runs (see :func:`reproduce`)."""
    return [
        _claim_tracking(runs),
        *(_claim_steady(runs, dt) for dt in PAPER_DTS),
        _claim_order(runs),
        _claim_similar(runs),
        _claim_limits_fig2(runs),
        _claim_limits_other(runs, overshoot),
        _claim_posture(runs),
        _claim_conventional_posture(runs),
        _claim_conventional_limits(runs),
    ]
