"""numba's cache never lands in the package folder (issue 9: stray site-packages/fltve_lab).

A cache file pip did not install survives ``pip uninstall`` and hides a later editable
install; so a run must write nothing under ``fltve_lab/`` and numba must cache in the user
cache folder, or in ``NUMBA_CACHE_DIR`` when it is set.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

import fltve_lab

PACKAGE = Path(fltve_lab.__file__).resolve().parent

_CACHE_PATHS = """
import json, numba
from fltve_lab.numerics import _jit, loop, min_norm, small_matrices, state, step
paths = sorted({v.stats.cache_path for module in (small_matrices, state, min_norm, step, loop) for v in vars(module).values()
                if isinstance(v, numba.core.registry.CPUDispatcher)})
print(json.dumps({"chosen": _jit.cache_dir(), "paths": paths}))
"""


def _environment(**changes: str | None) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)
    for key, value in changes.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def _cache_paths(env: dict) -> dict:
    done = subprocess.run([sys.executable, "-c", _CACHE_PATHS], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _package_files() -> dict[str, int]:
    return {str(p.relative_to(PACKAGE)): p.stat().st_mtime_ns for p in PACKAGE.rglob("*") if p.is_file()}


def test_kernels_cache_in_the_user_cache_folder_not_beside_their_source(tmp_path):
    found = _cache_paths(_environment(XDG_CACHE_HOME=str(tmp_path)))
    assert found["chosen"] == str(tmp_path / "fltve-lab" / "numba")
    assert len(found["paths"]) >= 1
    for path in found["paths"]:
        assert Path(path).is_relative_to(tmp_path), path
        assert not Path(path).resolve().is_relative_to(PACKAGE), path


def test_numba_cache_dir_is_respected_when_set(tmp_path):
    found = _cache_paths(_environment(NUMBA_CACHE_DIR=str(tmp_path / "mine")))
    assert found["chosen"] == str(tmp_path / "mine")
    assert all(Path(path).is_relative_to(tmp_path / "mine") for path in found["paths"])


def test_an_unwritable_user_cache_falls_back_outside_the_package(tmp_path):
    blocked = tmp_path / "file-not-folder"
    blocked.write_text("")  # a file where the cache folder would go: not creatable
    found = _cache_paths(_environment(XDG_CACHE_HOME=str(blocked)))
    assert found["chosen"] is not None
    assert not Path(found["chosen"]).resolve().is_relative_to(PACKAGE)
    assert all(not Path(path).resolve().is_relative_to(PACKAGE) for path in found["paths"])


def test_a_run_writes_no_file_under_the_package_folder():
    before = _package_files()
    # Default environment (no NUMBA_CACHE_DIR): the user cache; no bytecode, which pip compiles at install.
    done = subprocess.run(
        [sys.executable, "-m", "fltve_lab.cli", "run", "--duration", "0.2", "--json"],
        capture_output=True, text=True, timeout=600, env=_environment(PYTHONDONTWRITEBYTECODE="1"), cwd=PACKAGE.parent,
    )
    assert done.returncode == 0, done.stderr
    after = _package_files()
    assert sorted(set(after) - set(before)) == []
    assert sorted(name for name in after if after[name] != before[name]) == []


_HOME_PULL = """
import json, numpy as np
from fltve_lab.numerics.state import new_step_state
from fltve_lab.numerics.step import home_pull_rhs
state = new_step_state(2, 1, 0, 1, 6, 0)
arrays = state.arrays()
arrays.constraint_rows[:] = [1.0, 2.0]
arrays.nu[:] = [10.0, 0.0, 0.0, 0.0, 0.0]
home_pull_rhs(state, np.array([1.0, 1.0]), 1.0)
print(json.dumps(list(arrays.nu)))
"""


def test_an_edit_to_a_called_kernel_is_not_hidden_by_the_cache(tmp_path):
    """numba re-checks only a kernel's own file: ``home_pull_rhs`` (step.py) has min_norm.py's
    ``subtract_rows_product`` compiled in, so an edit there must still reach it from a warm cache."""
    copy = tmp_path / "copy"
    shutil.copytree(PACKAGE, copy / "fltve_lab", ignore=shutil.ignore_patterns("__pycache__", "assets"))
    env = _environment(NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(copy))

    def nu_after_the_pull() -> list[float]:
        done = subprocess.run([sys.executable, "-c", _HOME_PULL], capture_output=True, text=True, env=env,
                              timeout=300, cwd=copy)  # cwd: not the checkout, whose fltve_lab ``-c`` would import
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    # p = −(q − q(t₀)) = (−1, −1) with q(t₀) = 0; ν_C − C p = 10 − (1·(−1) + 2·(−1)) = 13.
    np.testing.assert_allclose(nu_after_the_pull(), [13.0, 1.0, 1.0, -1.0, -1.0])
    source = copy / "fltve_lab" / "numerics" / "min_norm.py"
    text = source.read_text()
    assert "        out[a] = minuend[a] - acc\n" in text
    source.write_text(text.replace("        out[a] = minuend[a] - acc\n", "        out[a] = minuend[a] - 2.0 * acc\n"))
    np.testing.assert_allclose(nu_after_the_pull(), [16.0, 1.0, 1.0, -1.0, -1.0])
