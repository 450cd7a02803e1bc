"""numba ``njit`` with an on-disk cache that survives read-only installs.

numba caches compiled kernels next to their source (``fast/__pycache__``) or, when that is not
writable (a system-wide or read-only install), in ``NUMBA_CACHE_DIR`` or the user cache
directory. When none of those is writable numba refuses ``cache=True`` at decoration time with
a RuntimeError; we then point ``numba.config.CACHE_DIR`` at a per-user temporary directory and,
failing that too, compile without a cache (correct, only slower to start).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable

import numba
from numba.core import config as _numba_config

__all__ = ["jit", "cache_dir", "CACHING"]

CACHING: bool = True
"""Whether kernels are cached on disk (False only if no directory at all was writable)."""


def cache_dir() -> str | None:
    """The directory numba was told to cache in (None: next to the source or the user cache)."""
    return _numba_config.CACHE_DIR or None


def _fallback_cache_dir() -> str:
    path = os.path.join(tempfile.gettempdir(), f"fltve-lab-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}")
    os.makedirs(path, exist_ok=True)
    return path


def jit(function: Callable | None = None, **options) -> Callable:
    """``numba.njit(cache=True, fastmath=False, **options)`` that degrades gracefully.

    fastmath stays off on purpose: the fast path must reproduce the numpy path's rounding
    (trajectories agree to 1e-10), so no reassociation or flush-to-zero.
    """
    global CACHING

    def decorate(func: Callable) -> Callable:
        global CACHING
        if CACHING:
            try:
                return numba.njit(cache=True, **options)(func)
            except RuntimeError:
                # "cannot cache function ...: no locator available" – nowhere writable yet.
                try:
                    _numba_config.CACHE_DIR = _fallback_cache_dir()
                    return numba.njit(cache=True, **options)(func)
                except (RuntimeError, OSError):
                    CACHING = False
        return numba.njit(cache=False, **options)(func)

    if function is not None:
        return decorate(function)
    return decorate
