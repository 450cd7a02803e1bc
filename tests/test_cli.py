"""The command-line contract: `fltve-lab run` flags, JSON output, one-line errors with exit 2."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from fltve_lab.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fltve_lab.cli", *args], capture_output=True, text=True, timeout=300)


def test_run_json_is_exactly_one_object_with_the_contracted_keys():
    done = run_cli("run", "--json", "--duration", "4")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    for key in ("settings", "steps", "steady_error_median", "steady_error_max", "max_limit_violation",
                "max_posture_drift", "wall_s", "step_us"):
        assert key in summary
    assert summary["steps"] == 400
    settings = summary["settings"]
    assert (settings["algorithm"], settings["dt"], settings["gain"], settings["width_deg"]) == ("fltve", 0.01, 0.1, 15.0)
    assert settings["posture"] is True and settings["path"] == "paper" and settings["robot"] == "planar6"


def test_flags_reach_the_run(capsys, tmp_path):
    q0 = ["2.0", "-1.0", "-0.5", "0.5", "1.0", "-0.5"]
    status = main(["run", "--json", "--algorithm", "conventional", "--dt", "0.02", "--lam", "4", "--no-posture",
                   "--width-deg", "30", "--path", "circle", "--duration", "2", "--q0", *q0,
                   "--out", str(tmp_path / "t.npz")])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    settings = summary["settings"]
    np.testing.assert_allclose(settings["gain"], 0.08)  # h = λι
    assert settings["algorithm"] == "conventional" and settings["path"] == "circle" and settings["posture"] is False
    assert summary["steps"] == 100
    data = np.load(tmp_path / "t.npz")
    np.testing.assert_allclose(data["q1"][0], 2.0)
    np.testing.assert_allclose(data["upper2"][0] - data["lower2"][0], np.deg2rad(60))


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--dt", "0"], "sampling gap --dt (s) must be a positive number"),
        (["--duration", "-3"], "--duration (s) must be a positive number"),
        (["--robot", "nonesuch"], "unknown robot 'nonesuch'; choose one of:"),
        (["--q0", "1", "2"], "--q0 needs 6 joint angles for robot planar6, got 2"),
        (["--robot", "/nonexistent/robot.urdf"], "robot.urdf"),
        (["--path", "spiral"], "invalid choice: 'spiral'"),
        (["--h", "0.1", "--lam", "3"], "not allowed with argument"),
        # numpy's seeding refused a negative seed with a traceback before DisturbanceSettings checked it
        (["--seed", "-1"], "noise seed must be an integer in [0, 2³²), got -1"),
        (["--joint-noise=-1e-3"], "joint_noise_std must be a finite number >= 0, got -0.001"),
    ],
)
def test_bad_input_gets_one_line_and_exit_2(args, fragment):
    done = run_cli("run", "--duration", "1", *args) if "--duration" not in args else run_cli("run", *args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert fragment in lines[0] and "Traceback" not in done.stderr


def test_unstable_gain_warns_and_divergence_exits_1():
    done = run_cli("run", "--h", "0.3", "--duration", "20")
    assert "warning: h = 0.3 is outside the stable range 0 < h < 0.2397" in done.stderr
    assert done.returncode == 1
    assert "run stopped: diverged at step" in done.stderr and done.stdout == ""


def test_formulas_lists_orders_and_ranges(capsys):
    assert main(["formulas"]) == 0
    out = capsys.readouterr().out
    assert "order 3, stable for 0 < h < 0.2397" in out and "order 1, stable for 0 < h < 2.0000" in out


def test_sweep_writes_a_row_per_configuration(tmp_path, capsys):
    status = main(["sweep", "--out", str(tmp_path), "--h", "0.05", "0.1", "--width-deg", "15", "--posture", "on",
                   "--duration", "4", "--no-figures", "--json"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 2 and summary["configuration_steps"] == 2 * 400
    with open(summary["csv"]) as handle:
        rows = list(csv.DictReader(handle))
    assert sorted(float(r["gain"]) for r in rows) == [0.05, 0.1]
    # The h = 0.1 cell is the paper's run cut to 4 s: the same metrics as `run` (the sweep's batch
    # kernel sums in another order, so they agree to rounding of positions of order 1 m).
    paper = next(r for r in rows if float(r["gain"]) == 0.1)
    direct = json.loads(run_cli("run", "--json", "--duration", "4").stdout)
    for key in ("steady_error_median", "max_limit_violation", "max_posture_drift"):
        np.testing.assert_allclose(float(paper[key]), direct[key], rtol=0, atol=1e-13)


def test_serve_refuses_a_busy_port_with_one_line():
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = run_cli("serve", "--port", str(port))
    assert done.returncode == 2
    assert f"port {port} on 127.0.0.1 is already in use" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("h", ["0.236", "0.238", "0.239"])
def test_gain_near_the_edge_warns_with_the_margin_and_why(h):
    """Inside (0, 0.2397) but within 5 % of it: these runs leave the band or diverge (measured)."""
    done = run_cli("run", "--h", h, "--json")
    assert f"warning: h = {h} is within 5% of the stable limit 0.2397" in done.stderr
    assert "spectral radius is 0.99" in done.stderr and "keep h below 0.2277" in done.stderr
    if done.returncode == 0:
        assert json.loads(done.stdout)["max_limit_violation"] > 1e-3  # left the band by 1–3e-3 rad


def test_paper_gain_does_not_warn():
    done = run_cli("run", "--duration", "2")
    assert done.returncode == 0 and "warning" not in done.stderr


def test_home_gain_flag_reaches_run_and_bad_values_get_one_line():
    done = run_cli("run", "--json", "--duration", "2", "--home-gain", "0.25")
    assert json.loads(done.stdout)["settings"]["home_gain"] == 0.25
    bad = run_cli("run", "--duration", "2", "--home-gain", "-1")
    assert bad.returncode == 2
    assert bad.stderr.strip() == (
        "fltve-lab run: error: home gain c must be a finite number >= 0 in 1/s (0 = the paper's step), got -1.0"
    )
