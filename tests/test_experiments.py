"""reproduce(): files written, claims consistent with independent runs, the O(ι⁴) order."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from fltve_lab.experiments import PAPER_DTS, fit_order, reproduce, run_key
from fltve_lab.robots import load_robot
from fltve_lab.simulate import RunConfig, simulate

QUICK_S = 8.0


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    calls: list[tuple[str, int, int]] = []
    out = tmp_path_factory.mktemp("reproduce")
    result = reproduce(out, progress=lambda d, done, total: calls.append((d, done, total)), quick=True)
    return result, calls


@pytest.fixture(scope="module")
def independent():
    """The ι = 0.01 s pair, run again with the same settings outside reproduce()."""
    robot = load_robot("planar6")
    return {alg: simulate(RunConfig(algorithm=alg, duration=QUICK_S), robot=robot) for alg in ("fltve", "conventional")}


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_reproduce_writes_four_figures_a_report_and_results(quick):
    result, _ = quick
    assert sorted(p.name for p in result.out_dir.iterdir()) == [
        "fig1_arm.png", "fig2_joints.png", "fig3_joint_sum.png", "fig4_errors.png", "report.md", "results.json",
    ]
    for path in result.figures.values():
        width, height = _png_size(path)
        assert width >= 1000 and height >= 400, (path.name, width, height)
    report = result.report.read_text(encoding="utf-8")
    assert "**Quick mode**" in report
    assert "| # | Claim of the paper | Where | Measured | Verdict |" in report
    assert report.count("\n| ") >= 1 + len(result.claims)
    for heading in ("## Errata in the printed text", "## Start-up (unstated in the paper)", "+7/100 ς³"):
        assert heading in report
    data = json.loads(result.results.read_text(encoding="utf-8"))
    assert data["quick"] is True
    assert [c["key"] for c in data["claims"]] == [c.key for c in result.claims]
    assert set(data["runs"]) == set(result.runs)
    for verdict in (c["verdict"] for c in data["claims"]):
        assert verdict in ("holds", "partly", "does not hold")


def test_progress_reports_every_task_to_completion(quick):
    _, calls = quick
    last = {}
    for description, done, total in calls:
        assert 0 <= done <= total
        last[description] = (done, total)
    expected = {f"{name}, ι = {dt:g} s" for dt in PAPER_DTS for name in ("FLTVE (18)", "conventional (19)")}
    assert expected | {"figures"} <= set(last)
    assert all(done == total for done, total in last.values())
    assert last["FLTVE (18), ι = 0.001 s"] == (8000, 8000)


def test_claims_carry_numbers_of_independent_runs(quick, independent):
    """Recompute each ι = 0.01 s metric from the independent traces with plain numpy."""
    result, _ = quick
    claims = {c.key: c for c in result.claims}
    fltve, conventional = independent["fltve"], independent["conventional"]

    def steady_median(run):
        return np.median(run.errors[len(run.errors) // 2 :])

    def violation(run):
        return np.max(np.maximum(run.q - run.upper, run.lower - run.q))

    steady = claims["steady_error_0.01"].values
    np.testing.assert_allclose(steady["fltve_median"], steady_median(fltve), rtol=1e-12)
    np.testing.assert_allclose(steady["conventional_median"], steady_median(conventional), rtol=1e-12)
    np.testing.assert_allclose(claims["fltve_limits"].values["value"], violation(fltve), rtol=1e-12)
    assert claims["fltve_limits"].verdict == ("holds" if violation(fltve) <= 0 else "does not hold")
    np.testing.assert_allclose(claims["conventional_limits"].values["violation_at_0.01"], violation(conventional), rtol=1e-12)
    drift = np.max(np.abs(conventional.q.sum(axis=1) - conventional.q[0].sum()))
    np.testing.assert_allclose(claims["conventional_posture"].values["drift_at_0.01"], drift, rtol=1e-12)
    ratio = steady_median(conventional) / steady_median(fltve)
    np.testing.assert_allclose(claims["similar_tracking"].values["ratio_at_0.01"], ratio, rtol=1e-12)


def test_quick_mode_says_plainly_that_the_coarse_run_has_not_settled(quick):
    """8 s at ι = 0.1 s is 8/λ with λ = 1/s: the transient is not over, and the table must say so."""
    result, _ = quick
    claims = {c.key: c for c in result.claims}
    coarse = result.runs[run_key("fltve", 0.1)]
    assert coarse.metrics.steady_error_median > 10 * 1e-5
    assert claims["steady_error_0.1"].verdict == "does not hold"
    assert "ends before the error settles" in claims["steady_error_0.1"].explanation


def test_fit_order_recovers_an_exact_power_law():
    dts = np.array([0.1, 0.01, 0.001])
    np.testing.assert_allclose(fit_order(dts, 3.0 * dts**4), 4.0, rtol=1e-12)
    np.testing.assert_allclose(fit_order(dts, 0.5 * dts**2.5), 2.5, rtol=1e-12)


@pytest.mark.parametrize("algorithm", ["fltve", "conventional"])
def test_steady_error_falls_as_iota_to_the_fourth_on_short_runs(algorithm):
    """ι = 0.02, 0.01, 0.005 s at h = 0.1 (λ = 5, 10, 20/s), 8 s: settled by the last half.

    Measured ratios per halving: FLTVE 20.4, 16.0; conventional 15.7, 16.0 (2⁴ = 16); fitted slopes
    4.18 and 3.99. O(ι³) would give 8 per halving and O(ι⁵) 32, both outside the bounds.
    """
    robot = load_robot("planar6")
    dts = np.array([0.02, 0.01, 0.005])
    errors = np.array(
        [simulate(RunConfig(algorithm=algorithm, dt=dt, duration=QUICK_S), robot=robot).metrics.steady_error_median for dt in dts]
    )
    slope = fit_order(dts, errors)
    assert 3.5 <= slope <= 4.5, slope
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 11) & (ratios < 24)), ratios


@pytest.mark.slow
def test_full_reproduction_verdicts(tmp_path):
    """The paper's 80 s experiment: what holds and what does not (see the report for why)."""
    result = reproduce(tmp_path)
    claims = {c.key: c for c in result.claims}
    for dt, claimed in zip(PAPER_DTS, (1e-5, 1e-9, 1e-13)):
        median = claims[f"steady_error_{dt:g}"].values["fltve_median"]
        assert claimed / 10 < median < claimed * 10
    assert 3.5 <= claims["order"].values["fltve_slope"] <= 4.5
    assert 3.5 <= claims["order"].values["conventional_slope"] <= 4.5
    assert claims["fltve_limits"].verdict == "holds"
    assert result.runs[run_key("fltve", 0.1)].metrics.max_limit_violation > 0
    assert claims["fltve_limits_all_dt"].verdict == "partly"
    assert claims["fltve_posture"].verdict == "holds"
    assert claims["conventional_posture"].verdict == "holds"
    assert claims["conventional_limits"].verdict == "does not hold"
