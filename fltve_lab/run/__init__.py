"""Whole runs: a run's config, loop and metrics (:mod:`fltve_lab.run.simulate`), the continuous
reference (10), sweeps, per-cycle metrics, memory budget, output checks, progress, kernel warm-up."""
