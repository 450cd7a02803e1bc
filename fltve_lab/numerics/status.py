"""Status codes of the step kernels and the thresholds they decide with (the one definition of each).

Status codes (the Python side, :class:`fltve_lab.numerics.engine.StepEngine`, raises the package
exceptions; nothing is committed unless the status is ``OK``):

* ``OK``: the step was committed (history shifted, path sample pushed, counter advanced);
* ``FALLBACK``: the Schur complement S is ill-conditioned or a joint has both slacks at zero
  (or the literal solver was asked for); C and ν̃ are left in the state for the literal
  pseudo-inverse of W (lstsq of J for (19));
* ``NONFINITE`` / ``EXPLODED`` / ``JUMPED``: the new state z_{k+1} is not finite, has an entry
  beyond :data:`EXPLOSION_LIMIT`, or moved an entry by more than :data:`MAX_STEP_CHANGE`;
* ``SINGULAR``: LU met an exactly zero pivot (numpy's ``solve`` would raise LinAlgError);
* ``BAD_TARGET``: the desired point l_d(t_k) is not finite.
"""

from __future__ import annotations

import math

OK = 0
FALLBACK = 1
NONFINITE = 2
EXPLODED = 3
SINGULAR = 4
BAD_TARGET = 5
JUMPED = 6

SCHUR_CONDITION_LIMIT = 1e6
"""cond(S) above which the structured solve falls back to the literal pinv (:mod:`fltve_lab.model.solvers` explains it)."""

W_EIGEN_FLOOR = 1e-12
"""W counts as rank deficient at its own scale below λ_min < 1e-12 ‖W‖_F² (:mod:`fltve_lab.model.solvers`)."""

EXPLOSION_LIMIT = 1e4
"""A state entry beyond this (radians or slack units) counts as divergence."""

MAX_STEP_CHANGE = math.pi
"""A state entry changing by more than half a turn in one sampling gap counts as divergence.

Legitimate motion moves a joint by ι·q̇ per step (≈0.1 rad at ι = 0.1 s on the paper's path);
an unstable gain grows an oscillation by the spectral radius every step and crosses this fast.
"""
