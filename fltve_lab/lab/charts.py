"""A strip chart on viser's uPlot element whose x window always covers its data.

Why: viser 1.1's uPlot component keeps the x window *relative* to the data's
extent across pushes (``xScaleState`` in ``UplotComponent.tsx``) and re-applies it in a React
effect. A chart in a hidden tab has width 0; the effect's ``setScale`` then commits a
degenerate window, which the next push carries over as a relative window: after a tab switch
every chart showed a 1-s window ([8.3, 9.3] while its data spanned [52, 112]), and after a
restart to t = 0 windows drifted to negative times. The effect does nothing for an x scale
with an explicit range (``auto`` false), so every chart here is given one: the data's extent
rounded outwards to a whole :func:`window_step`. The window therefore changes only when the
data crosses a step (every 5–10 simulated seconds, not every push); viser rebuilds the chart
then (a new ``scales`` prop), and its init hook pins the new window. Between two changes
uPlot redraws the new data inside the fixed window, and a user's drag-zoom lasts until the
next step (a double click returns to the window).

One chart, one job: ``push`` data, ``restyle`` series/axes/legend; nothing else is assigned
after creation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["StripChart", "window_step", "x_window", "axis", "TICK_FONT", "LABEL_FONT"]

TICK_FONT = "13px system-ui, sans-serif"
"""Tick labels (uPlot's default is 10–11 px, unreadable from the back of a room)."""

LABEL_FONT = "600 14px system-ui, sans-serif"
"""Axis titles."""


def axis(label: str, size: int, label_size: int = 20) -> dict:
    """A uPlot axis with readable fonts (``size``: its thickness in px)."""
    return {"label": label, "size": size, "labelSize": label_size, "font": TICK_FONT, "labelFont": LABEL_FONT}


def window_step(span: float) -> float:
    """Granularity (s) of the x window for data spanning ``span`` seconds: about a tenth."""
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0):
        if span <= 10.0 * step:
            return step
    return 10.0 ** math.ceil(math.log10(span / 10.0))


def x_window(first: float, last: float) -> tuple[float, float]:
    """[lo, hi] ⊇ [first, last]: both ends rounded outwards to a multiple of the step.

    >>> x_window(52.3, 112.3)
    (50.0, 120.0)
    >>> x_window(0.0, 0.0)
    (0.0, 1.0)
    """
    step = window_step(max(last - first, 0.0))
    lo = step * math.floor(first / step)
    hi = step * math.ceil(last / step)
    if hi <= lo:
        hi = lo + step
    return float(lo), float(hi)


class StripChart:
    """A viser uPlot element that is only ever given data, or a new look.

    Args:
        gui: Where to add it (a ``GuiApi``: server-wide or one client's).
        data: First data (x first, ascending).
        series: uPlot series options.
        **props: Any other ``add_uplot`` argument (title, axes, legend, height); ``scales``
            is owned here (an explicit x range, see the module docstring).
    """

    def __init__(self, gui: Any, data: tuple[np.ndarray, ...], series: tuple[dict, ...], **props):
        self._window = self._window_of(data)
        self.handle = gui.add_uplot(data, series, scales=self._scales(self._window), **props)

    @staticmethod
    def _window_of(data: tuple[np.ndarray, ...]) -> tuple[float, float]:
        x = np.asarray(data[0], dtype=float)
        if x.size == 0:
            return (0.0, 1.0)
        return x_window(float(x[0]), float(x[-1]))

    @staticmethod
    def _scales(window: tuple[float, float]) -> dict:
        return {"x": {"time": False, "range": [window[0], window[1]]}}

    def __getattr__(self, name: str) -> Any:
        """Read-only access to the uPlot handle's props (``series``, ``title``, ``data`` …)."""
        if name == "handle":
            raise AttributeError(name)
        return getattr(self.handle, name)

    @property
    def window(self) -> tuple[float, float]:
        """The x range the chart shows (s)."""
        return self._window

    def push(self, data: tuple[np.ndarray, ...]) -> None:
        """New data; the window moves (and viser rebuilds the chart) only when it must."""
        window = self._window_of(data)
        if window != self._window:
            self._window = window
            self.handle.scales = self._scales(window)
        self.handle.data = data

    def restyle(self, **props) -> None:
        """Assign series / axes / legend / title (each only if it differs)."""
        for name, value in props.items():
            if getattr(self.handle, name) != value:
                setattr(self.handle, name, value)
