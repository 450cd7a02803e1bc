"""fltve-lab: the four-layered time-variant equation (FLTVE) manipulator controller, live and headless.

The numerical core (everything outside :mod:`fltve_lab.lab`) never imports viser.
"""

__version__ = "0.1.0"
