"""The CLI contract of issue 9, through real subprocesses of `fltve-lab`.

* Bad input: exit 2, exactly one line on stderr naming the problem and the valid choices, no
  traceback, nothing on stdout, and no work done (a bad ``--out`` is refused before the run).
* ``--json``: once the arguments are accepted stdout is exactly one JSON object with the same
  keys whatever happens; a divergence sets ``failure`` (with step and time) and exits 1.
* Memory: a run whose traces would not fit is refused up front with the estimate, within a
  bounded RSS, under an address-space limit.
"""

from __future__ import annotations

import io
import json
import re
import os
import subprocess
import sys

import pytest

from fltve_lab.run.budget import check_fits, footprint
from fltve_lab.errors import ConfigurationError
from fltve_lab.cli import LineProgress, stage_reporter

CLI = [sys.executable, "-m", "fltve_lab.cli"]

# The keys of `run --json`, success or failure alike (cycles, cycle_change: issue 14).
SUMMARY_KEYS = {"settings", "robot", "steps", "steady_error_median", "steady_error_max", "max_limit_violation",
                "max_posture_drift", "wall_s", "step_us", "failure", "cycles", "cycle_change"}


# LineProgress's lines ("<label>: k/K steps (p %)"): a loaded machine may print one during a run.
PROGRESS_LINE = re.compile(r"^.*: \d+/\d+ steps \(\d+ %\)$")


def message_lines(stderr: str) -> list[str]:
    """stderr's lines less the progress lines, whose number depends on the wall clock."""
    return [line for line in stderr.splitlines() if not PROGRESS_LINE.match(line)]


def run_cli(*args: str, cwd=None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def assert_one_line_error(done: subprocess.CompletedProcess, *fragments: str) -> str:
    assert done.returncode == 2, done.stderr
    assert done.stdout == ""
    assert "Traceback" not in done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["run", "--duration", "1e12"], ["--duration 1e+12 s at --dt 0.01 s", "PiB", "choose a --duration of at most"]),
        (["run", "--dt", "1e-9"], ["--dt 1e-09 s keeps 8e+10 samples", "TiB", "or a larger --dt"]),
        (["run", "--out", "/nonexistent/dir/x.csv"], ["--out /nonexistent/dir/x.csv: folder /nonexistent/dir does not exist"]),
        (["run", "--out", "trace.txt"], ["--out must end in .csv or .npz, got 'trace.txt'"]),
        (["reproduce", "--out", "/etc/passwd"], ["--out /etc/passwd exists and is not a folder"]),
        (["sweep", "--out", "/etc/passwd/sub"], ["/etc/passwd is a file, so the folder cannot be created"]),
        (["run", "--robot", "/proc/self/mem"], ["URDF refused: /proc/self/mem is empty", "give a .urdf file"]),
        # On a host /proc/kmsg is a size-0 pseudo-file; a container masks it with /dev/null.
        (["run", "--robot", "/proc/kmsg"], ["URDF refused: /proc/kmsg is ", "give a .urdf file"]),
        (["run", "--robot", "/dev/null"], ["URDF refused: /dev/null is not a regular file; give a .urdf file"]),
        (["run", "--robot", "/tmp"], ["URDF refused: /tmp is not a regular file; give a .urdf file"]),
        (["run", "--robot", "robby"], ["unknown robot 'robby'; choose one of: planar6, planarN, arm7"]),
        (["run", "--lam", "-1"], ["--lam (λ, 1/s) must be a positive number, got -1", "0 < h < 0.2397"]),
        (["run", "--h", "-1"], ["gain --h must be a positive number, got -1"]),
        (["run", "--task", "couple:1,1"], ["couple:I,J holds q_I - q_J, which is 0 when I = J = 1",
                                           "choose two different joints"]),
        (["run", "--task", "lock:0"], ["joints are numbered from 1"]),
    ],
)
def test_bad_input_is_one_line_with_exit_2_before_any_work(args, fragments, tmp_path):
    done = run_cli(*args, cwd=tmp_path, timeout=120)
    assert_one_line_error(done, "error:", *fragments)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_fifo_as_robot_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "robot.urdf"
    os.mkfifo(fifo)
    done = run_cli("run", "--robot", str(fifo), timeout=120)  # would hang forever if opened for reading
    assert_one_line_error(done, f"URDF refused: {fifo} is not a regular file")


def test_json_is_one_object_with_failure_when_the_run_diverges(tmp_path):
    done = run_cli("run", "--json", "--task", "couple:1,2", "--duration", "80", "--out", str(tmp_path / "t.csv"))
    assert done.returncode == 1, done.stderr
    summary = json.loads(done.stdout)  # exactly one object: json.loads refuses trailing data
    assert done.stdout.count("\n") == 1
    assert set(summary) == SUMMARY_KEYS
    assert summary["robot"] == "planar6"
    assert summary["failure"].startswith("diverged at step 7398 (t = 73.98 s): ")
    assert summary["steps"] == 7398
    assert "Traceback" not in done.stderr
    lines = message_lines(done.stderr)
    assert lines == [f"fltve-lab run: error: run stopped: {summary['failure']}"]
    # The trace up to the last good state is kept: t₀ … t_7398.
    with open(tmp_path / "t.csv") as handle:
        assert sum(1 for _ in handle) == 1 + 1 + 7399


def test_json_of_an_unstable_gain_warns_then_reports_the_failure():
    done = run_cli("run", "--json", "--h", "0.3", "--duration", "5")
    assert done.returncode == 1
    summary = json.loads(done.stdout)
    assert set(summary) == SUMMARY_KEYS
    assert summary["failure"].startswith("diverged at step 67 (t = 0.67 s)")
    lines = message_lines(done.stderr)
    assert len(lines) == 2 and "Traceback" not in done.stderr
    assert lines[0].startswith("warning: h = 0.3 is outside the stable range 0 < h < 0.2397")
    assert lines[1] == f"fltve-lab run: error: run stopped: {summary['failure']}"


def test_json_of_a_good_run_has_the_same_keys_and_no_failure():
    done = run_cli("run", "--json", "--duration", "1")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert set(summary) == SUMMARY_KEYS
    assert summary["failure"] is None and summary["steps"] == 100
    # nothing but progress lines: none on a warm cache, one ("1/100 steps") when the kernels
    # compile first, as a line comes once 5 s have passed (LineProgress, tested on its clock)
    assert message_lines(done.stderr) == [], done.stderr


# Runs argv under an address-space limit and reports its peak RSS. Linux carries a process's peak
# RSS across fork and exec, so a child forked straight from this pytest process would report the
# pytest process's own resident size (438 MB once the suite had grown): a small launcher, itself
# started fresh, forks the CLI and reports that grandchild's peak.
_LAUNCHER = """
import os, resource, sys
limit, report = int(sys.argv[1]), sys.argv[2]
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
pid = os.fork()
if pid == 0:
    os.execv(sys.executable, [sys.executable, *sys.argv[3:]])
_, status, usage = os.wait4(pid, 0)
with open(report, "w") as handle:
    handle.write(str(usage.ru_maxrss))
sys.exit(os.waitstatus_to_exitcode(status))
"""


def _peak_rss_of(args: list[str], limit_bytes: int, tmp_path) -> tuple[subprocess.CompletedProcess, int]:
    report = tmp_path / "peak_rss_kib"
    done = subprocess.run([sys.executable, "-c", _LAUNCHER, str(limit_bytes), str(report), *CLI[1:], *args],
                          capture_output=True, text=True, timeout=600)
    return done, int(report.read_text()) * 1024


def test_a_run_too_large_for_memory_is_refused_up_front_within_bounded_rss(tmp_path):
    # Under a 3 GiB address-space limit, ι = 1e-5 s for 80 s (8e6 samples, 3.4 GiB of traces) is
    # refused with its estimate before anything is allocated: the child stays near its import
    # footprint. Without the check it died with a MemoryError traceback after allocating.
    limit = 3 << 30
    done, rss = _peak_rss_of(["run", "--dt", "1e-5", "--json"], limit, tmp_path)
    line = assert_one_line_error(done, "--duration 80 s at --dt 1e-05 s keeps 8e+06 samples of 456 B: about 3.4 GiB")
    assert "choose a --duration of at most" in line
    assert rss < 400 << 20, rss


def test_a_run_that_fits_stays_within_its_estimate(tmp_path):
    # 2e5 steps (planar6 FLTVE: 456 B a sample, 91 MB) must peak within the estimate plus the
    # process's own footprint (~220 MB measured for a 1 s run).
    plan = footprint(200_000, 6, 2, 18, write_trace=False)
    done, rss = _peak_rss_of(["run", "--dt", "1e-4", "--duration", "20", "--json"], 3 << 30, tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["steps"] == 200_000
    assert rss < 300e6 + 1.2 * plan.total, (rss, plan.total)


def test_progress_lines_when_stderr_is_not_a_terminal():
    now = [0.0]
    stream = io.StringIO()
    report = LineProgress("fltve-lab run: fltve ι=1e-05 s", stream, period=5.0, clock=lambda: now[0])
    report(1000, 8000)  # t = 0: too early
    now[0] = 4.9
    report(2000, 8000)  # 4.9 s after the start: still quiet
    now[0] = 5.0
    report(3000, 8000)
    now[0] = 7.0
    report(4000, 8000)  # 2 s after the last line
    now[0] = 10.5
    report(6000, 8000)
    now[0] = 20.0
    report(8000, 8000)  # done: the caller prints the result
    assert stream.getvalue().splitlines() == [
        "fltve-lab run: fltve ι=1e-05 s: 3000/8000 steps (38 %)",
        "fltve-lab run: fltve ι=1e-05 s: 6000/8000 steps (75 %)",
    ]


def test_reproduce_progress_is_one_line_series_per_stage_when_stderr_is_not_a_terminal():
    now = [0.0]
    stream = io.StringIO()
    context, report = stage_reporter("fltve-lab reproduce", stream, clock=lambda: now[0])
    with context:
        report("FLTVE (18), ι = 0.01 s", 0, 8000)  # each stage's clock starts at its first report
        now[0] = 3.0
        report("figures", 0, 8)
        now[0] = 6.0
        report("FLTVE (18), ι = 0.01 s", 4000, 8000)  # 6 s into this stage
        report("figures", 2, 8)  # 3 s into this one: quiet
        now[0] = 8.0
        report("figures", 4, 8)
    assert stream.getvalue().splitlines() == [
        "fltve-lab reproduce: FLTVE (18), ι = 0.01 s: 4000/8000 steps (50 %)",
        "fltve-lab reproduce: figures: 4/8 steps (50 %)",
    ]


def test_the_memory_budget_refuses_exactly_what_exceeds_80_percent_of_what_is_available():
    plan = footprint(8_000_000, 6, 2, 18, write_trace=False)
    assert (plan.samples, plan.bytes_per_sample) == (8_000_001, 8 * (18 + 5 * 6 + 3 * 2 + 3))
    with_trace = footprint(8_000_000, 6, 2, 18, write_trace=True)
    assert with_trace.bytes_per_sample == plan.bytes_per_sample + 8 * (5 * 6 + 2 * 2 + 2)
    check_fits(plan, duration=80.0, dt=1e-5, available=plan.total / 0.8)  # exactly at the budget: accepted
    with pytest.raises(ConfigurationError) as info:
        check_fits(plan, duration=80.0, dt=1e-5, available=2**30)
    assert str(info.value) == (
        "--duration 80 s at --dt 1e-05 s keeps 8e+06 samples of 456 B: about 3.4 GiB, more than the "
        "819 MiB this run may use; choose a --duration of at most 18.8 s at this --dt, or a larger --dt"
    )
