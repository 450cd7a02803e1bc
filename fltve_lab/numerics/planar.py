"""The planar arm's f(q) and J(q), and the desired paths the compiled loops sample (numba kernels).

The only implementation of each: :class:`fltve_lab.model.kinematics.PlanarArm` and the
``position`` methods of :class:`~fltve_lab.model.paths.PaperPath` and
:class:`~fltve_lab.model.paths.CirclePath` call these, so a compiled run and a Python one sample
the same values.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fltve_lab.numerics._jit import jit

__all__ = [
    "PATH_PAPER", "PATH_CIRCLE", "PlanarPath", "planar_kinematics", "planar_positions", "paper_curve", "circle_curve",
    "path_point", "path_rate_point",
]

PATH_PAPER = 0
PATH_CIRCLE = 1


class PlanarPath(NamedTuple):
    """A path the compiled loops evaluate: l_d(t) = offset + size (u(t) b₀ + v(t) b₁).

    Attributes:
        kind: :data:`PATH_PAPER` (the paper's (u, v)) or :data:`PATH_CIRCLE` (cos φ − 1, sin φ).
        offset: Shape (m,), metres.
        basis: The two directions b₀, b₁ as a 2 × m flat array.
        size: The paper path's scale or the circle's radius (metres).
        period: The circle's period, seconds (unused for the paper's path).
    """

    kind: int
    offset: np.ndarray
    basis: np.ndarray
    size: float
    period: float


@jit(inline="always")
def planar_kinematics(lengths, q, pos, c):
    """f(q) into ``pos`` and J(q) into the first 2n entries of ``c`` (2 × n flat) for a planar arm.

    φ_i = Σ_{j≤i} q_j (a running sum, like ``np.cumsum``); J[0, j] = −Σ_{i≥j} l_i sin φ_i,
    J[1, j] = Σ_{i≥j} l_i cos φ_i (tail sums from the tip, like the reversed cumsum); f is the
    tail sum at the base. ``lengths`` in metres, ``q`` in radians.
    """
    n = q.shape[0]
    phi = 0.0
    for i in range(n):
        phi += q[i]
        c[n + i] = lengths[i] * math.cos(phi)
        c[i] = lengths[i] * math.sin(phi)
    sx = 0.0
    sy = 0.0
    for i in range(n - 1, -1, -1):
        sx += c[n + i]
        sy += c[i]
        c[n + i] = sx
        c[i] = -sy
    pos[0] = sx
    pos[1] = sy


@jit
def planar_positions(lengths, qs, out):
    """f(q) of every row of ``qs`` (shape (K, n), radians) into ``out`` (shape (K, 2), metres)."""
    c = np.empty(2 * qs.shape[1])
    for k in range(qs.shape[0]):
        planar_kinematics(lengths, qs[k], out[k], c)


@jit(inline="always")
def paper_curve(t):
    """The paper's Section V curve (u, v) at t seconds, as printed (sin(πt/8) twice, DESIGN.md)."""
    s8 = math.sin(math.pi * t / 8)
    u = (3 * s8 + 3 * s8) * math.cos(math.pi * t / 12) / 10
    v = 3 * (s8 / 3 + s8) * math.sin(math.pi * t / 12) / 10
    return u, v


@jit(inline="always")
def circle_curve(t, period):
    """A circle through its start, (cos φ − 1, sin φ) with φ = 2πt/P (t, P in seconds)."""
    phase = 2 * math.pi * t / period
    return math.cos(phase) - 1, math.sin(phase)


@jit(inline="always")
def path_point(path, t, out):
    """l_d(t) of a :class:`PlanarPath` into ``out`` (shape (m,)), t in seconds."""
    m = out.shape[0]
    if path.kind == PATH_PAPER:
        u, v = paper_curve(t)
    else:
        u, v = circle_curve(t, path.period)
    offset = path.offset
    basis = path.basis
    for d in range(m):
        out[d] = offset[d] + path.size * (u * basis[d] + v * basis[m + d])


@jit
def path_rate_point(path, t, step, out, work):
    """l̇_d(t) by :func:`fltve_lab.run.reference.path_rate`'s central difference, same operations.

    [8 (l(t+δ) − l(t−δ)) − (l(t+2δ) − l(t−2δ))] / (12 δ), δ = ``step`` seconds; ``work`` holds
    4 × m scratch.
    """
    m = out.shape[0]
    path_point(path, t + step, work[0:m])
    path_point(path, t - step, work[m : 2 * m])
    path_point(path, t + 2 * step, work[2 * m : 3 * m])
    path_point(path, t - 2 * step, work[3 * m : 4 * m])
    for d in range(m):
        near = work[d] - work[m + d]
        far = work[2 * m + d] - work[3 * m + d]
        out[d] = (8 * near - far) / (12 * step)
