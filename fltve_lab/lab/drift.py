"""What the lab says when FLTVE loses its band after a long run: drift of the self-motion.

On a periodic path FLTVE's minimum-norm steps are not repeatable: the joints end elsewhere after
every period (:mod:`fltve_lab.run.cycles`), and on the paper's path the band that held for 80 s is lost
after about seven periods (6 minutes at speed 1). That is not the limit layers failing but the
self-motion wandering; the remedy is the home gain c (``FltveController.home_gain``). The engine
records when FLTVE first leaves its band (:class:`BandLoss`); :func:`band_loss_notice` says why.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["BandLoss", "band_loss_notice", "SUGGESTED_HOME_GAIN"]

SUGGESTED_HOME_GAIN = 0.1
"""c in 1/s the notice suggests: on the paper's settings it keeps the band over 20 periods."""


class BandLoss(NamedTuple):
    """When FLTVE first left its band.

    Attributes:
        time: Simulated time of the batch in which it happened, seconds.
        cycles: Completed periods of the path by then (None: the path has no period).
        cycle_change: ‖q(t_c) − q(t_c − P)‖_∞ of the last completed period, radians, or None.
        home_gain: c in 1/s in force at that time.
    """

    time: float
    cycles: int | None
    cycle_change: float | None
    home_gain: float


def band_loss_notice(loss: BandLoss | None) -> str | None:
    """The status line for a band lost after at least one full period, else None.

    A band lost within the first period (a start-up transient, a bad gain, a narrow band) is
    left to the margin readout; after whole periods with a joint change per period it is the
    self-motion's drift, and the notice points at the remedy.
    """
    if loss is None or not loss.cycles or loss.cycle_change is None:
        return None
    head = (f"FLTVE left its band at t = {loss.time:.0f} s, after {loss.cycles} periods of the path: this is drift of "
            f"the self-motion, not the limit layers failing. Its joints end {loss.cycle_change:.1e} rad elsewhere "
            "after each period")
    if loss.home_gain == 0:
        return (head + " (minimum-norm steps are not repeatable: a closed path in task space need not close in joint "
                f"space). Remedy: set **home gain c** > 0 (e.g. {SUGGESTED_HOME_GAIN:g}/s) to pull the self-motion toward "
                "q(t₀), then Reset.")
    return head + f" even with home gain c = {loss.home_gain:g}/s: try a larger c, then Reset."
