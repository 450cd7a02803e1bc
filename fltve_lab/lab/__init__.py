"""The web lab: the FLTVE controller and the conventional baseline, live, in a viser page.

* :mod:`~fltve_lab.lab.settings`: what the user can change, as immutable snapshots;
* :mod:`~fltve_lab.lab.engine`: the one thread that owns a lab's controllers and clock, stepping a
  :mod:`~fltve_lab.lab.runtime` (controllers, path, band, :mod:`~fltve_lab.lab.recorder`) at the
  pace of :mod:`~fltve_lab.lab.pacing`;
* :mod:`~fltve_lab.lab.scene` (with :mod:`~fltve_lab.lab.arm_meshes`, :mod:`~fltve_lab.lab.camera`,
  :mod:`~fltve_lab.lab.layout`, :mod:`~fltve_lab.lab.region`), :mod:`~fltve_lab.lab.plots`,
  :mod:`~fltve_lab.lab.gui`: the page;
* :mod:`~fltve_lab.lab.policy`, :mod:`~fltve_lab.lab.security`: who gets in, and the hooks into viser;
* :mod:`~fltve_lab.lab.server`: :class:`~fltve_lab.lab.server.LabServer` (sessions, pages, display);
  :mod:`~fltve_lab.lab.app`: :func:`~fltve_lab.lab.app.serve`, which starts it.

The numerical core never imports this package; this package only calls the core.
"""

from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.settings import LabSettings

__all__ = ["LabEngine", "LabSettings"]
