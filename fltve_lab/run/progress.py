"""Progress of long headless runs on stderr: a live bar on a terminal, plain lines otherwise.

A run in CI, under ``nohup`` or piped to a file has no terminal, where rich draws nothing;
then one line every :data:`LINE_PERIOD_S` seconds says how far it is, so a long run is never silent.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import TextIO

__all__ = ["LINE_PERIOD_S", "LineProgress", "progress_reporter", "stage_reporter"]

LINE_PERIOD_S = 5.0
"""Seconds between two progress lines when stderr is not a terminal."""


class LineProgress:
    """Writes ``"<label>: k/K steps (p %)"`` at most every ``period`` seconds (never the first call).

    Args:
        label: What is progressing, e.g. "fltve-lab run: fltve ι=0.01 s".
        stream: Where to write (stderr).
        period: Seconds between lines.
        clock: Monotonic clock in seconds (injected by tests).
    """

    def __init__(self, label: str, stream: TextIO, period: float = LINE_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic):
        self.label = label
        self.stream = stream
        self.period = period
        self.clock = clock
        self._last = clock()

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if now - self._last < self.period or done >= total:
            return
        self._last = now
        percent = 100.0 * done / total if total else 100.0
        self.stream.write(f"{self.label}: {done}/{total} steps ({percent:.0f} %)\n")
        self.stream.flush()


def progress_reporter(label: str, stream: TextIO | None = None) -> tuple[AbstractContextManager, Callable[[int, int], None]]:
    """(context manager, callback(done, total)): rich's bar on a terminal, :class:`LineProgress` otherwise."""
    stream = sys.stderr if stream is None else stream
    if not stream.isatty():
        return nullcontext(), LineProgress(label, stream)
    # deferred: rich draws bars only on a terminal
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    progress = Progress(
        TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(), console=Console(file=stream), transient=True,
    )
    task = progress.add_task(label, total=None)

    def update(done: int, total: int) -> None:
        progress.update(task, completed=done, total=total)

    return progress, update


def stage_reporter(
    label: str, stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic
) -> tuple[AbstractContextManager, Callable[[str, int, int], None]]:
    """(context manager, callback(stage, done, total)) for work in named stages (`reproduce`):
    a bar per stage on a terminal, a :class:`LineProgress` per stage otherwise (``clock`` is theirs)."""
    stream = sys.stderr if stream is None else stream
    if not stream.isatty():
        lines: dict[str, LineProgress] = {}

        def report(stage: str, done: int, total: int) -> None:
            lines.setdefault(stage, LineProgress(f"{label}: {stage}", stream, clock=clock))(done, total)

        return nullcontext(), report
    # deferred: rich draws bars only on a terminal
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("{task.description:<40}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                        TimeElapsedColumn(), console=Console(file=stream))
    tasks: dict[str, int] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done, total=total)

    return progress, update
