"""Sweeps: every cell equals an independent simulate() run; CSV and heatmaps are written."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.run.sweep import CSV_COLUMNS, run_sweep

METRICS = ("steady_error_median", "steady_error_max", "max_limit_violation", "max_posture_drift")


def assert_cell_matches_simulate(cell):
    reference = simulate(cell.config)
    assert cell.steps == reference.metrics.steps
    for name in METRICS:
        np.testing.assert_allclose(getattr(cell, name), getattr(reference.metrics, name), rtol=1e-10, atol=1e-12, err_msg=name)
    assert cell.failure == reference.failure


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    result = run_sweep(
        RunConfig(duration=6.0),
        gains=(0.05, 0.15),
        widths_deg=(5.0, 15.0),
        postures=(True, False),
        dts=(0.01, 0.02),
        out_dir=out,
    )
    return result, out


def test_every_compiled_cell_equals_an_independent_simulate_run(small_sweep):
    result, _ = small_sweep
    assert len(result.cells) == 2 * 2 * 2 * 2
    assert all(cell.engine == "compiled" for cell in result.cells)
    for cell in result.cells:
        assert_cell_matches_simulate(cell)


def test_grid_order_and_settings(small_sweep):
    result, _ = small_sweep
    first, last = result.cells[0].config, result.cells[-1].config
    assert (first.dt, first.posture, first.width_deg, first.gain) == (0.01, True, 5.0, 0.05)
    assert (last.dt, last.posture, last.width_deg, last.gain) == (0.02, False, 15.0, 0.15)
    assert result.configuration_steps == 8 * 600 + 8 * 300
    assert result.throughput == pytest.approx(result.configuration_steps / result.wall_s)


def test_csv_has_one_row_per_cell_with_the_metrics(small_sweep):
    result, out = small_sweep
    with (out / "sweep.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == len(result.cells)
    for row, cell in zip(rows, result.cells):
        assert float(row["gain"]) == cell.config.gain and float(row["dt"]) == cell.config.dt
        assert float(row["lam"]) == pytest.approx(cell.config.gain / cell.config.dt)
        for name in METRICS:
            assert float(row[name]) == getattr(cell, name)  # repr round-trips exactly


def test_heatmaps_are_pngs_one_per_dt_and_posture(small_sweep):
    result, out = small_sweep
    names = sorted(path.name for path in result.figures)
    assert names == sorted(
        f"heatmap_dt{dt:g}_posture-{p}.png" for dt in (0.01, 0.02) for p in ("on", "off")
    )
    for path in result.figures:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000


def test_paper_run_cell_equals_simulate_over_the_full_80_s():
    result = run_sweep(RunConfig(), gains=(0.1,), widths_deg=(15.0,), postures=(True,))
    (cell,) = result.cells
    assert cell.engine == "compiled" and cell.steps == 8000
    assert_cell_matches_simulate(cell)
    assert cell.steady_error_median < 1e-8  # the paper's claim, order 1e-9 at ι = 0.01 s


def test_circle_path_and_euler_start_up_are_compiled_and_match():
    result = run_sweep(RunConfig(duration=4.0, path="circle", startup="euler"), gains=(0.1,), widths_deg=(10.0,), postures=(True, False))
    for cell in result.cells:
        assert cell.engine == "compiled"
        assert_cell_matches_simulate(cell)


def test_a_diverging_cell_reports_what_simulate_reports():
    result = run_sweep(RunConfig(duration=5.0), gains=(0.1, 0.6), widths_deg=(15.0,), postures=(True,))
    stable, unstable = result.cells
    assert stable.failure is None
    assert unstable.failure is not None and "outside the stable range" in unstable.failure
    assert_cell_matches_simulate(unstable)


def test_settings_the_kernels_do_not_cover_run_through_simulate():
    result = run_sweep(RunConfig(duration=2.0, limits="shrinking"), gains=(0.1,), widths_deg=(15.0,), postures=(True,))
    (cell,) = result.cells
    assert cell.engine == "simulate"
    assert_cell_matches_simulate(cell)


def test_bad_grids_are_refused_with_the_reason():
    with pytest.raises(ConfigurationError, match=r"gains \(h\) must be one or more positive numbers, got \[\]"):
        run_sweep(gains=())
    with pytest.raises(ConfigurationError, match="widths must be one or more angles between 0 and 180 degrees"):
        run_sweep(widths_deg=(-1.0,))
    with pytest.raises(
        ConfigurationError, match=r"algorithms must be one or more of: fltve, conventional, qp; got \['lqr'\]"
    ):
        run_sweep(algorithms=("lqr",))


def test_the_algorithm_is_a_sweep_dimension(tmp_path):
    """One sweep compares all three controllers cell for cell on the same grid."""
    result = run_sweep(
        RunConfig(duration=4.0), gains=(0.1,), widths_deg=(15.0,), postures=(True,),
        algorithms=("fltve", "conventional", "qp"), out_dir=tmp_path,
    )
    assert [cell.config.algorithm for cell in result.cells] == ["fltve", "conventional", "qp"]
    for cell in result.cells:
        assert_cell_matches_simulate(cell)
    qp = result.cells[2]
    assert qp.engine == "simulate" and qp.max_limit_violation <= 1e-12 and qp.max_posture_drift <= 1e-12
    with (tmp_path / "sweep.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [row["algorithm"] for row in rows] == ["fltve", "conventional", "qp"]
    assert float(rows[2]["steady_error_median"]) == qp.steady_error_median
    assert sorted(p.name for p in result.figures) == [
        "heatmap_conventional_dt0.01_posture-on.png", "heatmap_dt0.01_posture-on.png", "heatmap_qp_dt0.01_posture-on.png",
    ]


def test_home_gains_apply_to_the_fltve_cells_and_the_others_run_once_at_zero(tmp_path):
    result = run_sweep(
        RunConfig(duration=2.0), gains=(0.1,), widths_deg=(15.0,), postures=(True,),
        algorithms=("fltve", "qp"), home_gains=(0.0, 0.1), out_dir=tmp_path,
    )
    assert [(c.config.algorithm, c.config.home_gain) for c in result.cells] == [("fltve", 0.0), ("fltve", 0.1), ("qp", 0.0)]
    for cell in result.cells:
        assert_cell_matches_simulate(cell)
    assert sorted(p.name for p in result.figures) == [
        "heatmap_dt0.01_posture-on_c0.1.png", "heatmap_dt0.01_posture-on_c0.png", "heatmap_qp_dt0.01_posture-on.png",
    ]
