"""Shared settings of the paper's experiment: constants, the claim and result records, keys."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple, TypeVar

import numpy as np

from fltve_lab.run.results import RunResult

T = TypeVar("T")

Progress = Callable[[str, int, int], None]
"""progress(description, done, total): one task per description, ``done`` out of ``total``."""

PAPER_DTS: tuple[float, ...] = (0.1, 0.01, 0.001)
"""Sampling gaps ι (s) of the paper's Fig. 4; Figs. 1–3 use ι = 0.01 s."""

FIGURE_DT = 0.01
QUICK_DURATION = 8.0
SENSITIVITY_SCALE = 1.1
SENSITIVITY_DURATION = 48.0
MAX_PLOT_POINTS = 4000
QP_ALGORITHMS: tuple[str, ...] = ("fltve", "conventional", "qp")
"""The algorithms of the section "FLTVE vs QP-based IK"."""
ALGORITHM_LABELS = {"fltve": "FLTVE (18)", "conventional": "conventional (19)", "qp": "QP IK (pink, daqp)"}
COLORS = {"fltve": "tab:blue", "conventional": "tab:orange", "qp": "tab:green"}

REFERENCE_TOLERANCE = 1e-10
"""rtol = atol of the continuous reference (10) here: its closest margin (~6e-6 rad) moves by 3e-12 rad
against 1e-12, at three quarters of the cost."""

ROBUSTNESS_DT = 0.01
ROBUSTNESS_DURATION = 16.0
"""Long enough to include FLTVE's closest approach to the band (joint 1, lower bound, t = 12.3 s)."""
QUICK_ROBUSTNESS_DURATION = 4.0
JOINT_NOISE_LEVELS: tuple[float, ...] = (0.0, 1e-7, 1e-6, 1e-5, 1e-4)
"""σ_q, standard deviation of the measurement noise on the joints (rad)."""
NU_NOISE_LEVELS: tuple[float, ...] = (0.0, 1e-5, 1e-4, 1e-3)
"""σ_ν, standard deviation of white noise on every row of ν (m/s or rad/s)."""
ROBUSTNESS_SEED = 0
NOISE_DOMINATES = 10.0
"""A noise level counts as noise-dominated when its steady error is this many times the noise-free one."""

FORMULA_NAMES: tuple[str, ...] = ("paper", "conventional", "euler")
FORMULA_DTS: tuple[float, ...] = (0.04, 0.02, 0.01, 0.005)
FORMULA_DURATION = 16.0
"""The slowest run (ι = 0.04 s, λ = 2.5/s) stays within 10× its steady median after ~6 s; the
steady window is the last 8 s."""
FIGURE_NAMES = {
    "fig1": "fig1_arm.png", "fig2": "fig2_joints.png", "fig3": "fig3_joint_sum.png", "fig4": "fig4_errors.png",
    "fig5": "fig5_robustness.png", "fig6": "fig6_formula_orders.png", "fig7": "fig7_long_runs.png",
    "fig8": "fig8_fltve_vs_qp.png",
}
FORMULA_COLORS = {"paper": "tab:blue", "conventional": "tab:orange", "euler": "tab:green"}

PAPER_STEADY_ERRORS = {0.1: 1e-5, 0.01: 1e-9, 0.001: 1e-13}
"""The paper's "around 1e-5, 1e-9 and 1e-13" steady tracking errors (m), Sec. V."""

ERRATA = (
    "Proof of Theorem 1 prints P₄(ς) with +17/100 ς³; from (18) it is +7/100 ς³.",
    "(1) prints the second row as θη(t) − η⁺(t) ≤ 0; it is η(t) − η⁺(t) ≤ 0. (6) prints '<'; it is '≤'.",
    "Section II names the posture vector b(t); it is d(t) of (1).",
    "θ is the lower slack in Sections III–IV and the joint vector in (19).",
    "The path repeats sin(πt/8) where two different terms were probably meant; it is run as printed.",
    "Start-up is unstated: (18)/(19) need z at t₋₁…t₋₃ and the backward difference needs three past samples.",
)


class Claim(NamedTuple):
    """One ``claim`` of the paper (where: ``source``) next to what was ``measured`` (in words; the numbers in
    ``values``), with a ``verdict`` ("holds", "partly" or "does not hold") and an ``explanation`` where it does
    not plainly hold (empty otherwise); ``key`` is a stable identifier for scripts."""

    key: str
    claim: str
    source: str
    measured: str
    verdict: str
    explanation: str
    values: dict


class ReproduceResult(NamedTuple):
    """What :func:`reproduce` wrote (``out_dir``; ``figures``, "fig1" … "fig8" to PNG path; the paths of
    ``report.md`` and ``results.json``) and measured (``claims``, the claims table; the rest below).

    Attributes:
        runs: Every simulated run, by :func:`run_key` (plus "sensitivity/…",
            "consistent_slack/…", :func:`noise_key`, :func:`formula_key` and "long/…" runs).
        diagnostics: The extra measurements (also in ``results.json``): "overshoot_at_0.1",
            "order_fit", "robustness" (Fig. 5), "formula_orders" (Fig. 6), "startup" (the start-up
            study), "long_runs" (Fig. 7, per-cycle joint change and worst margin) and "fltve_vs_qp"
            (Fig. 8).
        wall_s: Wall time of the whole reproduction, seconds.
    """

    out_dir: Path
    figures: dict[str, Path]
    report: Path
    results: Path
    claims: list[Claim]
    runs: dict[str, RunResult]
    diagnostics: dict
    wall_s: float


def forward(progress: Progress | None, description: str) -> Callable[[int, int], None] | None:
    """simulate()'s progress(done, total) reported as ``progress(description, done, total)``."""
    return None if progress is None else (lambda done, total: progress(description, done, total))


def consistent_slack0(width_deg: float) -> float:
    """γ(t₀) = θ(t₀) consistent with the band q(t₀) ± w: γ² = q⁺ − q(t₀) = w, θ² = q(t₀) − q⁻ = w, so √w (w in rad)."""
    return float(np.sqrt(np.deg2rad(width_deg)))


def one_task(progress: Progress | None, description: str, work: Callable[[], T]) -> T:
    """``work()`` reported as one task of one unit (0 of 1 before it, 1 of 1 after)."""
    if progress is not None:
        progress(description, 0, 1)
    value = work()
    if progress is not None:
        progress(description, 1, 1)
    return value


def run_key(algorithm: str, dt: float) -> str:
    """Key of a main run in :attr:`ReproduceResult.runs`, e.g. ``"fltve@0.01"``."""
    return f"{algorithm}@{dt:g}"


def fit_order(dts: np.ndarray, errors: np.ndarray) -> float:
    """Least-squares slope p of log10(error) = p log10(ι) + c (the paper claims p = 4)."""
    return float(np.polyfit(np.log10(np.asarray(dts, float)), np.log10(np.asarray(errors, float)), 1)[0])
