"""The web lab: the FLTVE controller and the conventional baseline, live, in a viser page.

* :mod:`~fltve_lab.lab.settings`: what the user can change, as immutable snapshots;
* :mod:`~fltve_lab.lab.engine`: the one thread that owns the controllers and the clock;
* :mod:`~fltve_lab.lab.scene`, :mod:`~fltve_lab.lab.plots`, :mod:`~fltve_lab.lab.gui`: the page;
* :mod:`~fltve_lab.lab.app`: :func:`~fltve_lab.lab.app.serve`, which puts them together.

The numerical core never imports this package; this package only calls the core.
"""

from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.settings import LabSettings

__all__ = ["LabEngine", "LabSettings"]
