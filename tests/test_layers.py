"""The layers of the package are a contract (pyproject.toml, [tool.importlinter]), checked here."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_layers_and_the_viser_free_core_hold():
    # The script beside this interpreter (a venv need not be activated), else the one on PATH.
    beside = Path(sys.executable).with_name("lint-imports")
    command = str(beside) if beside.exists() else shutil.which("lint-imports")
    assert command, "lint-imports (import-linter, in the test extra) is not installed"
    completed = subprocess.run([command, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert len(contracts) >= 7  # the package's layers, one per layered subpackage, the viser-free core
    assert f"Contracts: {len(contracts)} kept, 0 broken." in completed.stdout
