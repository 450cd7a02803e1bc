"""Memory budget of a headless run: refuse up front a run whose traces would not fit.

:func:`fltve_lab.run.simulate.simulate` keeps every sample t_k, k = 0 … K (K = round(T/ι)), so its
memory grows linearly with K. The peak is reached while the metrics are computed: the state
trace z (3n wide for FLTVE, n for the conventional algorithm), l_d and f(q) (m each), the band
q⁻, q⁺ (n each), the errors, times and per-step timings, and three n-wide temporaries of the
limit violation max(q − q⁺, q⁻ − q). Measured on planar6 FLTVE (18 + 5·6 + 3·2 + 3 = 57 numbers
= 456 B per step): 400 001 samples added 180 MB of peak RSS, i.e. 450 B per step. Writing the
trace (``--out``) stacks all 1 + 5n + 2m + 1 columns once more.

The budget is what this process may still allocate: the smallest of the machine's available
memory (``MemAvailable``), a container's cgroup limit (``memory.max`` − ``memory.current``) and
the address-space limit (``RLIMIT_AS``) minus what is already mapped, times
:data:`USABLE_FRACTION` (numpy, the display and the OS need the rest).
"""

from __future__ import annotations

import os
import resource
from typing import NamedTuple

from fltve_lab.errors import ConfigurationError

__all__ = ["USABLE_FRACTION", "RunFootprint", "available_bytes", "check_fits", "footprint", "format_bytes"]

USABLE_FRACTION = 0.8
"""Share of the available memory a run may plan to use."""

_FLOAT = 8  # bytes of one float64


class RunFootprint(NamedTuple):
    """Planned memory of one run: K + 1 ``samples`` of ``bytes_per_sample`` (the peak, see above), ``total`` bytes."""

    samples: int
    bytes_per_sample: int
    total: float


def footprint(steps: int, n_joints: int, task_dim: int, state_size: int, *, write_trace: bool) -> RunFootprint:
    """Peak memory of a run's traces.

    Args:
        steps: K = round(T/ι).
        n_joints: n.
        task_dim: m (2 for a planar arm, 3 for a spatial one).
        state_size: Length of z (3n for FLTVE, n for the conventional controller).
        write_trace: Whether the trace is also written to a file (``--out``).
    """
    floats = state_size + 5 * n_joints + 3 * task_dim + 3
    if write_trace:
        floats += 5 * n_joints + 2 * task_dim + 2
    samples = steps + 1
    return RunFootprint(samples, floats * _FLOAT, float(samples) * floats * _FLOAT)


def _proc_bytes(path: str, key: str) -> float | None:
    """The value of a "key: N kB" line of a /proc file, in bytes, or None."""
    try:
        with open(path) as handle:
            for line in handle:
                if line.startswith(key):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _meminfo_available() -> float | None:
    available = _proc_bytes("/proc/meminfo", "MemAvailable:")
    if available is not None:
        return available
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _cgroup_available() -> float | None:
    """memory.max − memory.current of this process's cgroup v2 (a container's limit), or None."""
    try:
        with open("/sys/fs/cgroup/memory.max") as handle:
            limit = handle.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current") as handle:
            return max(0.0, float(limit) - float(handle.read().strip()))
    except (OSError, ValueError):
        return None


def available_bytes() -> float | None:
    """Bytes this process may still allocate (None: unknown on this platform)."""
    limits = [value for value in (_meminfo_available(), _cgroup_available()) if value is not None]
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        limits.append(max(0.0, soft - (_proc_bytes("/proc/self/status", "VmSize:") or 0.0)))
    return min(limits) if limits else None


def format_bytes(value: float) -> str:
    """1536 → '1.5 KiB' (binary units, up to EiB)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(value) < 1024 or unit == "PiB":
            return f"{value:.3g} {unit}" if unit != "B" else f"{value:.0f} B"
        value /= 1024
    return f"{value:.3g} PiB"  # pragma: no cover - unreachable


def check_fits(plan: RunFootprint, *, duration: float, dt: float, available: float | None = None) -> None:
    """Refuse a run whose traces would not fit in memory, before anything is allocated.

    Args:
        plan: :func:`footprint` of the run.
        duration, dt: T and ι in seconds (for the message).
        available: Bytes available; default :func:`available_bytes`.

    Raises:
        ConfigurationError: The planned traces exceed :data:`USABLE_FRACTION` of what is available;
            the message gives the estimate and the largest duration that fits.
    """
    available = available_bytes() if available is None else available
    if available is None:
        return
    budget = USABLE_FRACTION * available
    if plan.total <= budget:
        return
    longest = max(0.0, (budget / plan.bytes_per_sample - 1) * dt)
    raise ConfigurationError(
        f"--duration {duration:g} s at --dt {dt:g} s keeps {plan.samples:.3g} samples of "
        f"{plan.bytes_per_sample} B: about {format_bytes(plan.total)}, more than the {format_bytes(budget)} "
        f"this run may use; choose a --duration of at most {longest:.3g} s at this --dt, or a larger --dt"
    )
