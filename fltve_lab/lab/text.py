"""Bounded text: what the lab quotes of an error, a client's value or a log line.

Any of them can be megabytes (a client sends them, an exception carries them), so the page, a
notification and the log quote at most a bound. Free of viser, so the engine uses it too.
"""

from __future__ import annotations

__all__ = ["shorten", "excerpt", "LOG_EXCERPT"]

LOG_EXCERPT = 80
"""Characters of a client's refused value quoted in the log and the notification."""


def shorten(text: str, limit: int) -> str:
    """``text`` if it has at most ``limit`` characters, else its first ``limit`` and "…"."""
    return text if len(text) <= limit else f"{text[:limit]}…"


def excerpt(value: object, limit: int = LOG_EXCERPT) -> str:
    """``repr(value)`` shortened to ``limit`` characters (the repr of a huge string is never built)."""
    if isinstance(value, (str, bytes)) and len(value) > 4 * limit:
        value = value[: 4 * limit]
    return shorten(repr(value), limit)
