"""The compiled (numba) kernels of the step of (18) and (19), the only implementation, and the one run loop.

The leaf of the package's layers: it imports nothing of fltve_lab but itself (the controllers,
runs and the lab import it). Modules, bottom up:

* :mod:`~fltve_lab.numerics.status`: status codes and the thresholds of the fallback and divergence rules;
* :mod:`~fltve_lab.numerics.small_matrices`: extreme eigenvalues, condition, LU of small symmetric matrices;
* :mod:`~fltve_lab.numerics.state`: :class:`~fltve_lab.numerics.state.StepState`, the named state of one
  controller's step (history, path samples, band, task, scratch), a numba structref;
* :mod:`~fltve_lab.numerics.min_norm`: W⁺ν̃ by the Schur complement (18), J⁺ρ (19), the literal pinv;
* :mod:`~fltve_lab.numerics.multistep`: the multistep update, its divergence checks, the history, l̇_d;
* :mod:`~fltve_lab.numerics.planar`: the planar arm's f and J, the paths the loops sample;
* :mod:`~fltve_lab.numerics.step`: one step of (18) and of (19);
* :mod:`~fltve_lab.numerics.loop`: the one run loop (``run``, ``sweep``), the sweep's parallel batch,
  and ż of (10) for ``reproduce``.

Kernels are compiled on first use and cached on disk by numba (``cache=True``) in the user
cache folder or ``NUMBA_CACHE_DIR``, never inside the installed package (see
:mod:`fltve_lab.numerics._jit`). :func:`fltve_lab.run.compiled_runs.warmup` compiles or loads them all.
"""
