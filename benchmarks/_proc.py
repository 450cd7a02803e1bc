"""Readings of this process from Linux's /proc, shared by the benchmark scripts."""

from __future__ import annotations

import math


def rss_mb() -> float:
    """Resident memory of this process in MB, from ``/proc/self/status`` (NaN if unreadable)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan
