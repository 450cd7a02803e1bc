"""Minimum-norm solutions of W(z) ż = ν, the paper's (8)–(10).

W has the block structure of (9), with the equality rows kept together (the paper orders the A
rows last; permuting rows of W and ν alike leaves W⁺ν unchanged):

    W = [ C    0    0  ]     C = [J; A] ((m + j) × n),
        [ I   2Λ    0  ]     Λ = diag(γ), Γ = diag(θ),
        [−I    0   2Γ  ]

:func:`min_norm_pinv` is the literal W⁺ν by SVD, the reference. :func:`min_norm_structured` (the
compiled kernel of every step, :mod:`fltve_lab.numerics.min_norm`) exploits the diagonal slack rows:
with y = (W Wᵀ)⁻¹ ν and the per-joint 2 × 2 blocks M_i = [[1 + 4γ_i², −1], [−1, 1 + 4θ_i²]]
eliminated, only the (m + j) × (m + j) Schur complement

    S = C diag(w) Cᵀ,   w_i = 4γ_i²θ_i² / (γ_i² + θ_i² + 4γ_i²θ_i²)

remains, and q̇ = w ∘ (Cᵀ y_C) + v with v_i = 4(θ_i² ν⁺_i − γ_i² ν⁻_i)/det M_i. No slack is ever
divided by, so slacks at zero are fine; w_i → 0 says joint i is pinned at a limit.

:func:`nearest_solution` is the repeatable variant (the home gain): ż = ż_b + W⁺(ν − W ż_b), the
solution nearest a preferred ż_b = [p; 0; 0]; it needs only ν − W ż_b = [ν_C − C p; ν⁺ − p; ν⁻ + p]
and p added back to q̇.

The structured solve falls back to the literal pseudo-inverse wherever the two could differ:

* a joint with both slacks zero (det M_i ≤ 1e-300);
* S not finite, or cond(S) > :data:`~fltve_lab.numerics.status.SCHUR_CONDITION_LIMIT` = 1e6 (a singular
  Jacobian, rank-deficient C; cond(S) = cond(C√w)², so 1e6 keeps the normal-equation solve to ~1e-10);
* W numerically rank deficient at its own scale, min(λ_min(S), min_i λ_min(M_i)) <
  :data:`~fltve_lab.numerics.status.W_EIGEN_FLOOR` ‖W‖_F² = 1e-12 ‖W‖_F² (cond(W)² ≳ 1e12, where the
  exact solve and pinv's cutoff 1e-15 σ_max part: with slacks near zero S may be tiny yet well
  conditioned while pinv already discards that direction). λ_min(WWᵀ) is at most both λ_min(S) and
  λ_min(M_i) (interlacing; S⁻¹ is a block of (WWᵀ)⁻¹), so this never keeps a W pinv would truncate.
"""

from __future__ import annotations

import numpy as np

from fltve_lab.numerics import status as S
from fltve_lab.numerics.min_norm import structured_min_norm
from fltve_lab.numerics.state import new_step_state

__all__ = [
    "assemble_w",
    "home_pull",
    "min_norm_pinv",
    "min_norm_structured",
    "nearest_solution",
]


def assemble_w(constraint_rows: np.ndarray, slack_upper: np.ndarray, slack_lower: np.ndarray) -> np.ndarray:
    """W(z) of (9), shape (r + 2n, 3n), from C = [J; A] (r × n, r = m + j, the rows first), γ and θ (n,)."""
    r, n = constraint_rows.shape
    w = np.zeros((r + 2 * n, 3 * n))
    w[:r, :n] = constraint_rows
    eye = np.eye(n)
    w[r : r + n, :n] = eye
    w[r : r + n, n : 2 * n] = 2 * np.diag(slack_upper)
    w[r + n :, :n] = -eye
    w[r + n :, 2 * n :] = 2 * np.diag(slack_lower)
    return w


def min_norm_pinv(w: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Literal W⁺ν by SVD pseudo-inverse (the reference, any rank)."""
    return np.linalg.pinv(w) @ nu


def min_norm_structured(
    constraint_rows: np.ndarray,
    slack_upper: np.ndarray,
    slack_lower: np.ndarray,
    nu: np.ndarray,
) -> np.ndarray:
    """W⁺ν by the compiled Schur-complement kernel of every step, :func:`min_norm_pinv` where it falls back.

    Args:
        constraint_rows: C = [J; A], shape (r, n).
        slack_upper: γ, shape (n,).
        slack_lower: θ, shape (n,).
        nu: ν = [ν_C; ν⁺; ν⁻], shape (r + 2n,), in the row order of :func:`assemble_w`.

    Returns:
        ż = [q̇; γ̇; θ̇], shape (3n,), equal to :func:`min_norm_pinv` of the same system.

    Raises:
        numpy.linalg.LinAlgError: S has an exactly zero LU pivot.
    """
    rows = np.ascontiguousarray(constraint_rows, dtype=float)
    r, n = rows.shape
    gamma = np.ascontiguousarray(slack_upper, dtype=float)
    theta = np.ascontiguousarray(slack_lower, dtype=float)
    nu = np.ascontiguousarray(nu, dtype=float)
    state = new_step_state(n, r, 0, 1, 3 * n, 0)  # a state sized for r constraint rows C
    arrays = state.arrays()
    arrays.constraint_rows[:] = rows.ravel()
    arrays.nu[:] = nu
    out = np.empty(3 * n)
    status = structured_min_norm(state, gamma, theta, out)
    if status == S.FALLBACK:
        return min_norm_pinv(assemble_w(rows, gamma, theta), nu)
    if status == S.SINGULAR:
        raise np.linalg.LinAlgError("Singular matrix")
    return out


def home_pull(q: np.ndarray, home: np.ndarray, rate: float) -> np.ndarray:
    """The joint block p of the preferred step ż_b = [p; 0; 0]: p = −rate (q − q_home), q_home = ``home``.

    ``rate`` is c ι for the discrete step ι ż (c in 1/s, ι in s), p then in rad per step, or c for
    ż of (10), p in rad/s; q and q_home (usually q(t₀)) in radians.
    """
    return -rate * (q - home)


def nearest_solution(
    constraint_rows: np.ndarray,
    slack_upper: np.ndarray,
    slack_lower: np.ndarray,
    nu: np.ndarray,
    pull: np.ndarray | None = None,
    *,
    solver: str = "structured",
) -> np.ndarray:
    """ż = ż_b + W⁺(ν − W ż_b) with ż_b = [pull; 0; 0]: the solution of W ż = ν nearest ż_b.

    ``pull`` None (or the home gain c = 0) is exactly the minimum-norm W⁺ν of (10). Since
    W W⁺ = I on the range of W (full row rank), W ż = ν holds for any pull: the pull acts only
    on the self-motion.

    Args:
        constraint_rows, slack_upper, slack_lower: C, γ, θ as for :func:`min_norm_structured`.
        nu: ν (or ν̃ = ιν), in the row order of :func:`assemble_w`.
        pull: p of ż_b (or ι ż_b with ν̃), shape (n,), e.g. :func:`home_pull`; None: no pull.
        solver: "structured" (:func:`min_norm_structured`) or "pinv" (literal SVD pseudo-inverse).

    Returns:
        ż (or ι ż), shape (3n,).
    """
    if pull is not None:
        r, n = constraint_rows.shape
        nu = np.concatenate([nu[:r] - constraint_rows @ pull, nu[r : r + n] - pull, nu[r + n :] + pull])
    if solver == "pinv":
        solution = min_norm_pinv(assemble_w(constraint_rows, slack_upper, slack_lower), nu)
    else:
        solution = min_norm_structured(constraint_rows, slack_upper, slack_lower, nu)
    if pull is not None:
        solution[: pull.size] += pull
    return solution
