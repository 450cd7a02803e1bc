"""The explicit state of one step of (18) or (19): :class:`StepState`, a numba structref the controller owns.

One object, named fields, passed to every kernel as one argument (numba's dispatcher unboxes a
structref as one pointer; a tuple of two dozen arrays would cost ~0.2 µs per array and call).
Matrices are flat row-major 1-D arrays (their shapes are in the field list below): slicing a 1-D
array is free in numba, a reshape costs ~25 ns, which matters at ~1 µs per step. Python reads the
same memory through :meth:`StepState.arrays` (numpy views, no copies).

Sizes: n joints, m tracked axes, j task rows (layer 4; 0 when off), r = m + j constraint rows
C = [J; A], p history rows (the formula's steps), width = 3n for FLTVE (z = [q; γ; θ]) or n for
the conventional step (z = q).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.core import types
from numba.experimental import structref

from fltve_lab.numerics._jit import jit

__all__ = ["StepState", "StepArrays", "new_step_state", "set_step_settings", "step_counters", "set_step_counters", "STATE_ARRAYS"]

STATE_ARRAYS = (
    # the state proper
    ("history", "p × width: z_k, z_{k−1}, … (row 0 = z_k = [q; γ slack_upper; θ slack_lower])"),
    ("samples", "3 × m: l_d(t_{k−1}), l_d(t_{k−2}), l_d(t_{k−3}) for the backward difference"),
    ("coefficients", "p + 1: b, a_0 … a_{p−1} of the formula z_{k+1} = b ι ż_k + Σ a_i z_{k−i}"),
    ("euler_coefficients", "2: (1, 1), Euler's step for the start-up"),
    ("band", "4 × n: (centre, half width) of a constant band, or (q⁻, q⁺, q̇⁻, q̇⁺)"),
    ("task", "j × (2n + 1): rows [A | B | d] of the layer-4 task A q̇ = −B q + d"),
    ("link_lengths", "n: the planar arm's links, metres"),
    ("home", "n: q(t₀), the posture the repeatable variant pulls toward"),
    ("measured", "n: q̂ = q + noise, where f, J and ν̃ are evaluated when measurement noise is on"),
    ("nu_disturbance", "r + 2n (FLTVE) or m: the disturbance w added as ι w to ν̃"),
    # what the kernels produce (read by the fallback and the tests)
    ("constraint_rows", "r × n: C = [J; A]"),
    ("nu", "r + 2n: ν̃ = [ν_C; ν⁺; ν⁻] (minus W ι ż_b when c > 0)"),
    ("increment", "width: ι ż_k"),
    ("candidate", "width: z_{k+1} before the divergence checks"),
    ("pull", "n: p = −c ι (q − q(t₀)), the joint block of ι ż_b (0 when c = 0)"),
    ("position", "m: f(q_k)"),
    ("target_rate", "m: l̇_d(t_k) by the backward difference"),
    ("target", "m: l_d(t_k) where a loop computes it"),
    # scratch of the solves
    ("weight", "n: w_i of the per-joint slack blocks"),
    ("v", "n: v_i of the per-joint slack blocks"),
    ("schur", "r × r: S = C diag(w) Cᵀ (J Jᵀ for (19)), LU in place"),
    ("eigen_work", "r × r: copy of S for the eigenvalues"),
    ("rhs", "r: right-hand side, then the solution y_C"),
    ("constraint_dual", "n: Cᵀ y_C"),
)
"""The array fields of :class:`StepState`, in order, with their flat shapes and meanings."""

_SIZES = ("n", "m", "j", "p", "width", "euler_steps")
_COUNTERS = ("step_count", "sample_count")
_FLAGS = ("band_mode", "noisy", "disturbed", "literal")


@structref.register
class StepStateType(types.StructRef):
    """numba type of :class:`StepState`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(kind)) for name, kind in fields)


class StepState(structref.StructRefProxy):
    """The state of one controller's step (see the module docstring and :data:`STATE_ARRAYS`).

    Integer fields: ``n, m, j, p, width`` (sizes), ``euler_steps`` (the first this many steps use
    Euler: p − 1 for start-up "euler", else 0), ``step_count`` k (steps committed) and
    ``sample_count`` (path samples stored, 0 … 3). The step's settings that change rarely, written
    by :func:`set_step_settings` only when they change (a write from Python costs a numba call):
    ``home_gain`` c (1/s, 0: the paper's step), ``band_mode`` (0: ``band`` holds a constant band's
    (centre, half width), q̇∓ = 0; 1: (q⁻, q⁺, q̇⁻, q̇⁺)), ``noisy`` (f, J and ν̃ at q̂ =
    ``measured``), ``disturbed`` (ν̃ += ι ``nu_disturbance``) and ``literal`` (FLTVE stops with
    FALLBACK after ν̃: the increment is the literal pinv of W every step). Built by
    :func:`new_step_state`.
    """

    def arrays(self) -> "StepArrays":
        """The array fields as numpy arrays sharing the state's memory (writes go into the state)."""
        return StepArrays(*_arrays(self))


structref.define_boxing(StepStateType, StepState)

_ARRAY = types.float64[::1]
STEP_STATE_TYPE = StepStateType(
    fields=[(name, types.int64) for name in _SIZES + _COUNTERS + _FLAGS] + [("home_gain", types.float64)]
    + [(name, _ARRAY) for name, _ in STATE_ARRAYS]
)


StepArrays = NamedTuple("StepArrays", [(name, np.ndarray) for name, _ in STATE_ARRAYS])
StepArrays.__doc__ = "numpy views of a :class:`StepState`'s arrays, fields as :data:`STATE_ARRAYS`."


@jit
def new_step_state(n, m, j, p, width, euler_steps):
    """A zeroed :class:`StepState` of these sizes (the module docstring's n, m, j, p, width; and
    ``euler_steps``, see :class:`StepState`), ``euler_coefficients`` already (1, 1)."""
    r = m + j
    state = structref.new(STEP_STATE_TYPE)
    state.n, state.m, state.j, state.p, state.width, state.euler_steps = n, m, j, p, width, euler_steps
    set_step_counters(state, 0, 0)
    set_step_settings(state, 0.0, 0, False, False, False)
    state.history = np.zeros(p * width)
    state.samples = np.zeros(3 * m)
    state.coefficients = np.zeros(p + 1)
    state.euler_coefficients = np.ones(2)
    state.band = np.zeros(4 * n)
    state.task = np.zeros(j * (2 * n + 1))
    state.link_lengths = np.zeros(n)
    state.home = np.zeros(n)
    state.measured = np.zeros(n)
    state.nu_disturbance = np.zeros(r + 2 * n if width == 3 * n else m)
    state.constraint_rows = np.zeros(r * n)
    state.nu = np.zeros(r + 2 * n)
    state.increment = np.zeros(width)
    state.candidate = np.zeros(width)
    state.pull = np.zeros(n)
    state.position = np.zeros(m)
    state.target_rate = np.zeros(m)
    state.target = np.zeros(m)
    state.weight = np.zeros(n)
    state.v = np.zeros(n)
    state.schur = np.zeros(r * r)
    state.eigen_work = np.zeros(r * r)
    state.rhs = np.zeros(r)
    state.constraint_dual = np.zeros(n)
    return state


@jit
def _arrays(state):
    return (
        state.history, state.samples, state.coefficients, state.euler_coefficients, state.band, state.task,
        state.link_lengths, state.home, state.measured, state.nu_disturbance, state.constraint_rows, state.nu,
        state.increment, state.candidate, state.pull, state.position, state.target_rate, state.target,
        state.weight, state.v, state.schur, state.eigen_work, state.rhs, state.constraint_dual,
    )


@jit
def set_step_settings(state, home_gain, band_mode, noisy, disturbed, literal):
    """Write the step's rarely changing settings (see :class:`StepState`)."""
    state.home_gain = home_gain
    state.band_mode = band_mode
    state.noisy = noisy
    state.disturbed = disturbed
    state.literal = literal


@jit
def step_counters(state):
    """(step_count k, sample_count) of a state."""
    return state.step_count, state.sample_count


@jit
def set_step_counters(state, step_count, sample_count):
    """Set k and the number of stored path samples (reset, priming, a rebuilt state)."""
    state.step_count = step_count
    state.sample_count = sample_count
