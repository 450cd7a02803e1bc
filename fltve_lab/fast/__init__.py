"""The compiled (numba) step of the controllers, the only one, and the whole-run loops.

* :mod:`fltve_lab.fast.kernels`: the step kernels (planar kinematics, ν̃ of (18), the Schur
  complement solve of W⁺ν̃ with its fallback rule, the multistep update and the backward
  difference), in place on preallocated buffers;
* :mod:`fltve_lab.fast.engine`: the explicit state of a step (:class:`~fltve_lab.fast.engine.StepEngine`)
  that :class:`~fltve_lab.control.controllers.FltveController` and
  :class:`~fltve_lab.control.controllers.ConventionalController` own, and its Python half;
* :mod:`fltve_lab.fast.runs`: whole runs compiled end to end: :func:`fltve_lab.run.simulate.simulate`'s
  stepping loop (one call per progress chunk, the engine's own kernels), batches parallel over
  configurations (what :func:`fltve_lab.run.sweep.run_sweep` uses), and the right-hand side of the
  continuous solution (10) that ``fltve-lab reproduce`` integrates.

Kernels are compiled on first use and cached on disk by numba (``cache=True``) in the user
cache folder or ``NUMBA_CACHE_DIR``, never inside the installed package (see
:mod:`fltve_lab.fast._jit`). :func:`fltve_lab.run.warmup.warmup` compiles or loads them all.
"""

