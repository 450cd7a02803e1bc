"""numba ``njit`` whose on-disk cache never lives inside the installed package.

numba's default is to cache compiled kernels next to their source (``numerics/__pycache__``). For
an installed package that folder is ``site-packages/fltve_lab/``: files pip did not install
there (not in its RECORD) survive ``pip uninstall`` and leave a stray ``fltve_lab`` folder that
hides a later editable install. So, in this one place and before any kernel is
decorated, the cache goes to

1. ``NUMBA_CACHE_DIR`` when the user set it (numba reads it itself), else
2. the user cache folder: ``$XDG_CACHE_HOME/fltve-lab/numba`` (default ``~/.cache/fltve-lab/numba``;
   ``%LOCALAPPDATA%\\fltve-lab\\numba`` on Windows, ``~/Library/Caches/fltve-lab/numba`` on macOS),
   else, when that is not writable,
3. a per-user folder in the system's temporary directory, else
4. nowhere: kernels compile without a cache (correct, only slower to start).

Each candidate is tried for writability here, because numba, finding ``CACHE_DIR`` not
writable, would silently fall back to the source folder again. Inside it the kernels go to a
subfolder named by a digest of the kernel sources (:func:`kernel_sources_digest`): numba checks
only a kernel's own file for changes, not the files of the kernels it calls and has compiled
in, so an edit to ``min_norm.py`` alone would leave ``step.py``'s cached step running the old
solve. A changed kernel source means a new subfolder, and every kernel compiles afresh.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numba
from numba.core import config as _numba_config

__all__ = ["jit", "specialisation", "cache_dir", "user_cache_dir", "kernel_sources_digest", "CACHING"]

CACHING: bool = True
"""Whether kernels are cached on disk (False only if no directory at all was writable)."""


def user_cache_dir() -> Path:
    """The per-user cache folder for fltve-lab's compiled kernels (platform convention)."""
    if sys.platform.startswith("win"):
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "fltve-lab" / "numba"


def _temporary_cache_dir() -> Path:
    user = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"fltve-lab-numba-{user}"


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def kernel_sources_digest(folder: Path = Path(__file__).parent) -> str:
    """16 hex digits of SHA-256 over the names and bytes of the kernel sources (``*.py`` of ``folder``)."""
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def _choose_cache_dir() -> str | None:
    """Point numba's CACHE_DIR into a writable folder outside the package; that folder, or None if there is none."""
    candidates = [Path(os.environ["NUMBA_CACHE_DIR"])] if os.environ.get("NUMBA_CACHE_DIR") else []
    candidates += [user_cache_dir(), _temporary_cache_dir()]
    for folder in candidates:
        if _writable(folder):
            _numba_config.CACHE_DIR = str(folder / f"kernels-{kernel_sources_digest()}")
            return str(folder)
    return None


_CHOSEN = _choose_cache_dir()
if _CHOSEN is None:
    CACHING = False


def cache_dir() -> str | None:
    """The folder the kernels are cached in, a subfolder per version of their sources (None: caching is off)."""
    return _CHOSEN


def jit(function: Callable | None = None, **options) -> Callable:
    """``numba.njit(cache=True, fastmath=False, error_model="numpy", **options)`` caching in :func:`cache_dir`.

    fastmath stays off on purpose: the kernels must keep the rounding of the literal reference
    (trajectories agree to 1e-10) and the same in every loop, so no reassociation or flush-to-zero.
    ``error_model="numpy"`` drops the ZeroDivisionError test numba's default puts on every
    division (each one an exit that also keeps numba's reference counts from being paired off):
    every divisor in the kernels is guarded or a validated positive setting (ι, δ, the circle's
    period); a division by zero would give inf/NaN, as in numpy, instead of raising.
    """

    def decorate(func: Callable) -> Callable:
        global CACHING
        if CACHING:
            try:
                return numba.njit(cache=True, error_model="numpy", **options)(func)
            except RuntimeError:  # "cannot cache function ...: no locator available"
                CACHING = False
        return numba.njit(cache=False, error_model="numpy", **options)(func)

    if function is not None:
        return decorate(function)
    return decorate


def specialisation(dispatcher: Callable, *arg_types) -> Callable:
    """The compiled entry point of ``dispatcher`` for these numba argument types (compiled or loaded from the cache).

    ``Dispatcher.compile(signature)`` returns the specialisation itself: calling it skips numba's
    per-call type dispatch, which for a structref argument (the
    :class:`~fltve_lab.numerics.state.StepState`) is a Python-level ``typeof`` costing ~0.4 µs,
    a third of a planar step. The caller must pass arguments of exactly these types (C-contiguous
    float64 arrays where the signature says so); nothing checks them.
    """
    return dispatcher.compile(tuple(arg_types))
