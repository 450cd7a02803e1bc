"""The web lab: the FLTVE controller and its baselines, live, in a viser page.

The only part of the package that imports viser; it only calls the numerical core. Its modules
and their layers are in README's code map and in pyproject's import-linter contract for lab/;
:func:`fltve_lab.lab.app.serve` starts it.
"""
