"""Whole runs: a run's config, loop and metrics (:mod:`fltve_lab.run.simulate`), the continuous
reference (10), sweeps, per-cycle metrics, memory budget, trace files, kernel warm-up."""
