"""The layers of the package are a contract (pyproject.toml, [tool.importlinter]), checked here."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_layers_and_the_viser_free_core_hold():
    command = shutil.which("lint-imports")
    assert command, "lint-imports (import-linter, in the test extra) is not installed"
    completed = subprocess.run([command, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    assert "Contracts: 3 kept, 0 broken." in completed.stdout
