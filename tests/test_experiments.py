"""reproduce(): files written, claims consistent with independent runs, the O(ι⁴) order,
robustness to noise (Fig. 5) and the formula orders (Fig. 6)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import fltve_lab.experiments as experiments
from fltve_lab.experiments import (
    FORMULA_DTS,
    FORMULA_NAMES,
    JOINT_NOISE_LEVELS,
    NU_NOISE_LEVELS,
    PAPER_DTS,
    fit_order,
    formula_key,
    noise_key,
    reproduce,
    run_key,
)
from fltve_lab.formulas import get_formula
from fltve_lab.model.robots import load_robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate

QUICK_S = 8.0
QUICK_NOISE_S = 4.0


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
        "fig1_arm.png", "fig2_joints.png", "fig3_joint_sum.png", "fig4_errors.png", "fig5_robustness.png",
        "fig6_formula_orders.png", "fig7_long_runs.png", "fig8_fltve_vs_qp.png", "report.md", "results.json",
    ]
    assert list(result.figures) == [f"fig{i}" for i in range(1, 9)]
    for path in result.figures.values():
        width, height = _png_size(path)
        assert width >= 1000 and height >= 400, (path.name, width, height)
    report = result.report.read_text(encoding="utf-8")
    assert "**Quick mode**" in report
    assert "| # | Claim of the paper | Where | Measured | Verdict |" in report
    assert report.count("\n| ") >= 1 + len(result.claims)
    for heading in (
        "## Errata in the printed text", "## Start-up (unstated in the paper)", "+7/100 ς³",
        "## Robustness to noise (the paper's stated future work)", "## Discretisation formula orders",
        "![fig5](fig5_robustness.png)", "![fig6](fig6_formula_orders.png)",
        "## Long runs: repeatability of the self-motion (beyond the paper)", "![fig7](fig7_long_runs.png)",
        "## FLTVE vs QP-based IK", "![fig8](fig8_fltve_vs_qp.png)",
    ):
        assert heading in report
    data = json.loads(result.results.read_text(encoding="utf-8"))
    assert data["quick"] is True
    assert [c["key"] for c in data["claims"]] == [c.key for c in result.claims]
    assert set(data["runs"]) == set(result.runs)
    assert set(data["diagnostics"]) >= {"robustness", "formula_orders", "fltve_vs_qp"}
    assert data["diagnostics"]["robustness"]["joint"]["levels"] == list(JOINT_NOISE_LEVELS)
    assert data["diagnostics"]["robustness"]["seed"] == 0
    for verdict in (c["verdict"] for c in data["claims"]):
        assert verdict in ("holds", "partly", "does not hold")


def test_progress_reports_every_task_to_completion(quick):
    _, calls = quick
    last = {}
    for description, done, total in calls:
        assert 0 <= done <= total
        last[description] = (done, total)
    expected = {f"{name}, ι = {dt:g} s" for dt in PAPER_DTS for name in ("FLTVE (18)", "conventional (19)")}
    expected |= {"figures", "robustness: joint noise σ_q", "robustness: ν noise σ_ν", "formula orders: steady error vs ι"}
    assert expected <= set(last)
    assert all(done == total for done, total in last.values())
    assert all(len(description) <= 40 for description in last), [d for d in last if len(d) > 40]
    assert last["FLTVE (18), ι = 0.001 s"] == (8000, 8000)
    assert last["figures"] == (8, 8)
    assert last["QP IK (pink), ι = 0.1, 0.01, 0.001 s"] == (1, 1)
    # A sweep is one task whose total is the steps of all its runs.
    sweep_steps = sum(RunConfig(dt=dt, duration=experiments.FORMULA_DURATION).steps for dt in FORMULA_DTS)
    assert last["formula orders: steady error vs ι"] == (3 * sweep_steps, 3 * sweep_steps)
    per_description = {}
    for description, done, _ in calls:
        assert done >= per_description.get(description, 0), description
        per_description[description] = done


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


# ------------------------------------------------------------------------- robustness (Fig. 5)


@pytest.mark.parametrize(
    ("algorithm", "kind", "level"),
    [("fltve", "joint", 1e-6), ("conventional", "joint", 1e-5), ("fltve", "nu", 1e-4), ("conventional", "nu", 1e-3)],
)
def test_robustness_numbers_are_those_of_independent_seeded_runs(quick, algorithm, kind, level):
    """Each entry of the robustness summary equals a fresh simulate() with the same seeded noise."""
    result, _ = quick
    field = "joint_noise_std" if kind == "joint" else "nu_noise_std"
    config = RunConfig(algorithm=algorithm, duration=QUICK_NOISE_S, seed=0, **{field: level})
    run = simulate(config, robot=load_robot("planar6"))
    summary = result.diagnostics["robustness"][kind]
    i = summary["levels"].index(level)
    np.testing.assert_allclose(summary[algorithm]["steady_error_median"][i], np.median(run.errors[len(run.errors) // 2 :]), rtol=1e-12)
    np.testing.assert_allclose(
        summary[algorithm]["max_limit_violation"][i], np.max(np.maximum(run.q - run.upper, run.lower - run.q)), rtol=1e-12
    )
    np.testing.assert_allclose(result.runs[noise_key(algorithm, kind, level)].errors, run.errors, rtol=1e-12)
    data = json.loads(result.results.read_text(encoding="utf-8"))
    np.testing.assert_allclose(
        data["diagnostics"]["robustness"][kind][algorithm]["steady_error_median"][i], run.metrics.steady_error_median, rtol=1e-12
    )


def test_noise_changes_the_run_and_the_seed_matters():
    """The noise is really applied (a different seed gives a different error), yet repeats for one seed."""
    robot = load_robot("planar6")
    config = RunConfig(duration=2.0, joint_noise_std=1e-6, seed=0)
    a, b = simulate(config, robot=robot), simulate(config, robot=robot)
    other = simulate(config.with_(seed=1), robot=robot)
    np.testing.assert_array_equal(a.errors, b.errors)
    assert not np.allclose(a.errors, other.errors, rtol=1e-3)


@pytest.mark.parametrize("kind", ["joint", "nu"])
@pytest.mark.parametrize("algorithm", ["fltve", "conventional"])
def test_steady_error_grows_in_proportion_to_the_noise(quick, algorithm, kind):
    """Where noise dominates (error > 10× the noise-free one) the error grows ×10 per decade of σ.

    Measured (4 s quick runs): ×9.98–10.05 per decade for every level from σ_q = 1e-7 rad and
    σ_ν = 1e-5 on, e ≈ 1.7–1.9 m/rad × σ_q (2.4–2.5 in the 16 s runs) and ≈ 0.05 s × σ_ν. An error ∝ √σ would give ×3.2, ∝ σ² ×100.
    """
    result, _ = quick
    item = result.diagnostics["robustness"][kind][algorithm]
    levels = JOINT_NOISE_LEVELS if kind == "joint" else NU_NOISE_LEVELS
    assert item["noise_dominated_levels"] == [v for v in levels if v > 0]
    ratios = np.array(item["ratio_per_decade"])
    assert ratios.size == len(levels) - 2
    assert np.all((ratios >= 5) & (ratios <= 20)), ratios
    assert 0.9 <= item["slope"] <= 1.1, item["slope"]


def test_measurement_noise_leaves_the_joint_sum_alone_but_nu_noise_does_not(quick):
    """The posture row A q̇ = 0 does not read q; ν noise adds to it directly."""
    result, _ = quick
    robustness = result.diagnostics["robustness"]
    assert max(robustness["joint"]["fltve"]["max_posture_drift"]) < 1e-11
    drift = np.array(robustness["nu"]["fltve"]["max_posture_drift"][1:])
    assert np.all(drift > 1e-7), drift
    np.testing.assert_allclose(drift[1:] / drift[:-1], 10.0, rtol=0.5)


# ---------------------------------------------------------------------- formula orders (Fig. 6)


@pytest.mark.parametrize("name", FORMULA_NAMES)
def test_fitted_formula_slopes_match_the_expected_orders(quick, name):
    """Steady error ∝ ι^{p+1} at fixed h: 4 for the paper's and the conventional formula, 2 for Euler.

    Measured (16 s runs, ι = 0.04 … 0.005 s): slopes 4.00, 4.01, 1.99; ratios per halving 15.2–16.6
    (paper, conventional) and 3.9–4.0 (Euler).
    """
    result, _ = quick
    item = result.diagnostics["formula_orders"][name]
    expected = {"paper": 4, "conventional": 4, "euler": 2}[name]
    assert item["expected_slope"] == get_formula(name).order + 1 == expected
    assert abs(item["slope"] - expected) <= 0.5, item["slope"]
    errors = np.array(item["steady_error_median"])
    np.testing.assert_allclose(fit_order(np.array(FORMULA_DTS), errors), item["slope"], rtol=1e-12)
    assert not item["failures"]
    assert max(item["settle_time"]) < experiments.FORMULA_DURATION / 2


def test_formula_runs_are_fltve_with_that_formula(quick):
    """A formula entry equals an independent FLTVE run with RunConfig(formula=...)."""
    result, _ = quick
    run = simulate(RunConfig(formula="euler", dt=0.02, duration=experiments.FORMULA_DURATION), robot=load_robot("planar6"))
    stored = result.runs[formula_key("euler", 0.02)]
    assert stored.config.algorithm == "fltve" and stored.config.formula_name == "euler"
    np.testing.assert_allclose(stored.errors, run.errors, rtol=1e-12)
    i = FORMULA_DTS.index(0.02)
    np.testing.assert_allclose(
        result.diagnostics["formula_orders"]["euler"]["steady_error_median"][i], run.metrics.steady_error_median, rtol=1e-12
    )


# ------------------------------------------------------------------------ overshoot, rendering


def test_consistent_slack_diagnostic_is_a_simulate_run_with_slack0(quick):
    """The ι = 0.1 s consistent-slack check: γ(t₀)² = θ(t₀)² = π/12 through RunConfig(slack0=...)."""
    result, _ = quick
    run = simulate(RunConfig(dt=0.1, duration=QUICK_S, slack0=float(np.sqrt(np.pi / 12))), robot=load_robot("planar6"))
    worst = result.diagnostics["overshoot_at_0.1"]["consistent_slack_worst"]
    np.testing.assert_allclose(worst["value"], np.max(np.maximum(run.q - run.upper, run.lower - run.q)), rtol=1e-12)
    np.testing.assert_allclose(result.runs["consistent_slack/fltve@0.1"].q, run.q, rtol=1e-12)
    np.testing.assert_allclose(run.slack_upper[0], np.sqrt(np.pi / 12), rtol=1e-12)


def _write(text: str):
    def job(path):
        path.write_text(text)
        return path

    return job


def _fail(path):
    raise RuntimeError(f"cannot draw {path.name}")


@pytest.mark.parametrize("parallel", [True, False])
def test_background_figures_write_their_files_or_fail_loudly(tmp_path, monkeypatch, parallel):
    """Forked or not, the jobs' files appear; a failing job raises in the caller, not silently in a child."""
    from fltve_lab.experiments import ForkedCall

    monkeypatch.setattr(experiments.figures, "PARALLEL_FIGURES", parallel)
    jobs = {"fig1": _write("one"), "fig2": _write("two")}
    fork = experiments.figures.can_fork()
    background = ForkedCall(lambda: experiments.figures.render_figures(jobs, tmp_path), parallel=fork)
    assert (background.process is not None) == fork
    figures = background.result()
    assert {k: p.read_text() for k, p in figures.items()} == {"fig1": "one", "fig2": "two"}
    failing = ForkedCall(lambda: experiments.figures.render_figures({"fig1": _fail}, tmp_path), parallel=fork)
    with pytest.raises(RuntimeError, match="cannot draw fig1_arm.png"):
        failing.result()
    failing.close()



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
    versus_qp = result.diagnostics["fltve_vs_qp"]
    assert 1.8 <= versus_qp["qp"]["slope"] <= 2.2  # QP IK is a one-step method: O(ι²) at fixed h
    assert max(versus_qp["qp"]["max_limit_violation"]) <= 1e-12  # the band is a hard constraint
    assert max(versus_qp["qp"]["max_posture_drift"]) <= 1e-12  # so is the posture
    robustness = result.diagnostics["robustness"]
    assert robustness["joint"]["fltve"]["leaves_band_at"] == 1e-4
    assert robustness["nu"]["fltve"]["leaves_band_at"] == 1e-3
    assert robustness["joint"]["conventional"]["leaves_band_at"] is None
    assert max(robustness["joint"]["fltve"]["max_limit_violation"][:-1]) < 0


# ------------------------------------------------------------------------ long runs, start-up (issue 14)


def test_long_runs_section_reports_the_per_cycle_table_of_both_schemes(quick):
    """20 periods: the report's table equals per_cycle() of independent runs; the paper's scheme loses
    its band in cycle 8 (cycle 7 +7e-8 rad, cycle 8 +5.4e-3 rad), the home gain keeps it."""
    from fltve_lab.run.cycles import per_cycle

    result, _ = quick
    summary = result.diagnostics["long_runs"]
    assert summary["cycles"] == 20 and summary["period_s"] == 48.0
    robot = load_robot("planar6")
    report = result.report.read_text(encoding="utf-8")
    for key, home_gain in (("long/paper", 0.0), ("long/home_gain=0.1", 0.1)):
        run = simulate(RunConfig(duration=960.0, home_gain=home_gain), robot=robot)
        expected = per_cycle(run.q, run.lower, run.upper, 0.01, 48.0)
        item = summary["schemes"][key]
        np.testing.assert_allclose(item["joint_change"], expected.joint_change, rtol=1e-12)
        np.testing.assert_allclose(item["worst_margin"], expected.worst_margin, rtol=1e-12)
        assert result.runs[key].summary()["cycles"] == 20
    paper, home = summary["schemes"]["long/paper"], summary["schemes"]["long/home_gain=0.1"]
    assert paper["first_cycle_outside"] == 7 and home["first_cycle_outside"] is None
    np.testing.assert_allclose(paper["worst_margin"][7], 5.4e-3, rtol=0.02)
    assert home["joint_change"][-1] < 1e-6 < min(paper["joint_change"])
    assert "| 8 | 6.19e-03 | **+5.36e-03** |" in report
    data = json.loads(result.results.read_text(encoding="utf-8"))
    assert data["diagnostics"]["long_runs"]["schemes"]["long/paper"]["worst_margin"][7] == paper["worst_margin"][7]


def test_startup_section_reports_both_sampling_gaps_and_the_corrected_causes(quick):
    result, _ = quick
    study = result.diagnostics["startup"]
    assert {row["dt"] for row in study["table"]} == {0.1, 0.01}
    assert {row["start"] for row in study["table"]} == {"rest", "euler", "history of (10)"}
    rest = next(r for r in study["table"] if r["dt"] == 0.1 and r["start"] == "rest" and r["slack0"] == 1.0)
    np.testing.assert_allclose(rest["max_limit_violation"],
                               result.runs[run_key("fltve", 0.1)].metrics.max_limit_violation, rtol=1e-12)
    ratios = study["convergence"]
    np.testing.assert_allclose(ratios["rest with exact l̇_d"]["ratio_per_halving"], 2.0, rtol=0.05)
    assert all(6 < r < 10 for r in ratios["history of (10)"]["ratio_per_halving"])
    report = result.report.read_text(encoding="utf-8")
    assert "| 0.1 | paper (1) | history of (10) |" in report and "| 0.01 | consistent | euler |" in report
    assert "So the repeated history alone causes the first-order offset" in report
    assert "the discretisation error at this coarse ι" not in report
@pytest.mark.parametrize("dt", PAPER_DTS)
def test_qp_section_reports_independent_qp_runs(quick, dt):
    """The "FLTVE vs QP-based IK" numbers are those of a QP IK run made here, in this process."""
    result, _ = quick
    summary = result.diagnostics["fltve_vs_qp"]
    index = summary["dts"].index(dt)
    mine = simulate(RunConfig(algorithm="qp", dt=dt, duration=QUICK_S))
    assert summary["qp"]["steady_error_median"][index] == mine.metrics.steady_error_median
    assert summary["qp"]["max_limit_violation"][index] == mine.metrics.max_limit_violation
    assert summary["qp"]["max_posture_drift"][index] == mine.metrics.max_posture_drift
    fltve = result.runs[run_key("fltve", dt)].metrics
    assert summary["fltve"]["steady_error_median"][index] == fltve.steady_error_median
    errors = summary["qp"]["steady_error_median"]
    np.testing.assert_allclose(summary["qp"]["slope"], np.polyfit(np.log10(PAPER_DTS), np.log10(errors), 1)[0])
    report = result.report.read_text(encoding="utf-8")
    assert f"| QP IK (pink, daqp) | {dt:g} | {mine.metrics.steady_error_median:.2e} |" in report


def test_background_qp_runs_equal_serial_ones():
    from fltve_lab.experiments import ForkedCall
    from fltve_lab.experiments.runs import paper_runs

    robot = load_robot("planar6")
    forked = ForkedCall(lambda: paper_runs(("qp",), (0.1, 0.01), 4.0, robot, None), parallel=True).result()
    serial = ForkedCall(lambda: paper_runs(("qp",), (0.1, 0.01), 4.0, robot, None), parallel=False).result()
    assert list(forked) == list(serial) == ["qp@0.1", "qp@0.01"]
    for key in forked:
        np.testing.assert_array_equal(forked[key].q, serial[key].q)
