"""Time-discretisation formulas as data, and what follows from the data alone.

A one-step-ahead multistep formula discretises ż = g(z, t) as

    z_{k+1} = Σ_{i=0}^{p-1} a_i z_{k-i} + b ι ż_k,

with ι the sampling gap (s). The paper's formula (11) solved for z_{k+1} gives algorithm (18)
(a = [−7/100, 33/50, 67/100, −13/50], b = 111/50); the conventional algorithm (19) uses
a = [−1/8, 3/4, 5/8, −1/4], b = 9/4; Euler (a = [1], b = 1) is there for teaching. From (a, b)
follow the order of accuracy, zero-stability and the stable range of h = λι for the linear error
model ė = −λ e (:class:`Formula`).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property
from math import factorial

import numpy as np

from fltve_lab.errors import UnknownChoice

__all__ = ["Formula", "PAPER", "CONVENTIONAL", "EULER", "FORMULAS", "EDGE_MARGIN", "gain_warning", "get_formula"]

EDGE_MARGIN = 0.05
"""Fraction below h_max where the lab and the CLI start warning (h > (1 − EDGE_MARGIN) h_max).

The stable range is that of the *linear* error model; near its edge the slowest error mode
decays by well under 1 % per step (spectral radius ≥ 0.996 for (18) within 5 %), so the
nonlinear terms and the start-up transient decide. Measured on the paper's run (ι = 0.01 s,
±15°, 80 s): FLTVE leaves its band from h ≈ 0.228 (0.95 h_max) on, by 1–3e-3 rad at
h = 0.236–0.238, and diverges at t = 62.8 s for h = 0.239, all inside (0, 0.2397)."""


@dataclass(frozen=True)
class Formula:
    """A multistep formula z_{k+1} = Σ a_i z_{k−i} + b ι ż_k, stored exactly.

    Args:
        name: Short identifier used on the command line and in the lab ("paper", ...).
        label: Human-readable name with the paper's equation number.
        past_coefficients: a_0 … a_{p−1}, the weights of z_k, z_{k−1}, …, exact fractions.
        rate_coefficient: b, the factor on ι ż_k.
    """

    name: str
    label: str
    past_coefficients: tuple[Fraction, ...]
    rate_coefficient: Fraction

    @property
    def steps(self) -> int:
        """Number of past samples p the formula reads (z_k … z_{k−p+1})."""
        return len(self.past_coefficients)

    @property
    def a(self) -> np.ndarray:
        """Past coefficients a_i as floats, shape (p,)."""
        return np.array([float(c) for c in self.past_coefficients])

    @property
    def b(self) -> float:
        """Rate coefficient b as a float."""
        return float(self.rate_coefficient)

    def taylor_residuals(self, up_to: int = 6) -> tuple[Fraction, ...]:
        """Exact Taylor conditions C_j = 1 − Σ_i a_i (−i)^j − b·[j = 1], j = 0 … up_to.

        C_j is the coefficient of ι^j x^{(j)}(t_k)/j! in x(t_{k+1}) − Σ a_i x(t_{k−i}) − b ι ẋ(t_k).
        """
        return tuple(
            Fraction(1) - sum((a * Fraction(-i) ** j for i, a in enumerate(self.past_coefficients)), Fraction(0))
            - (self.rate_coefficient if j == 1 else 0)
            for j in range(up_to + 1)
        )

    @cached_property
    def order(self) -> int:
        """Order of accuracy p, the largest with C_0 = … = C_p = 0: the local error is O(ι^{p+1})."""
        residuals = self.taylor_residuals(up_to=self.steps + 2)
        return next((j for j, c in enumerate(residuals) if c != 0), len(residuals)) - 1

    def error_constant(self) -> float:
        """Leading local truncation error constant C_{p+1}/(p+1)! (coefficient of ι^{p+1} x^{(p+1)})."""
        p = self.order
        return float(self.taylor_residuals(up_to=p + 1)[p + 1]) / factorial(p + 1)

    def characteristic_coefficients(self) -> np.ndarray:
        """Coefficients of ρ(ς) = ς^p − a_0 ς^{p−1} − … − a_{p−1}, highest power first."""
        return np.concatenate([[1.0], -self.a])

    def characteristic_roots(self) -> np.ndarray:
        """Roots of the first characteristic polynomial ρ(ς), sorted by decreasing modulus."""
        roots = np.roots(self.characteristic_coefficients())
        return roots[np.argsort(-np.abs(roots))]

    @cached_property
    def zero_stable(self) -> bool:
        """True when ρ's roots lie in the closed unit disc and those of modulus one are simple."""
        roots = self.characteristic_roots()
        moduli = np.abs(roots)
        if np.any(moduli > 1 + 1e-12):
            return False
        on_circle = roots[np.abs(moduli - 1) <= 1e-9]
        for i, r in enumerate(on_circle):
            if np.any(np.abs(np.delete(on_circle, i) - r) <= 1e-6):
                return False
        return True

    def spectral_radius(self, h: float) -> float:
        """Largest |root| of ρ(ς) + b h ς^{p−1}, i.e. of e_{k+1} = Σ a_i e_{k−i} − b h e_k (< 1: e decays)."""
        coefficients = self.characteristic_coefficients()
        coefficients[1] += self.b * h
        return float(np.max(np.abs(np.roots(coefficients))))

    @cached_property
    def stable_h_range(self) -> tuple[float, float]:
        """Open interval (0, h_max) of gains h = λι with :meth:`spectral_radius` < 1.

        Found by scanning h upward from 0 until the spectral radius reaches 1, then bisecting to
        1e-12. At h = 0 the principal root is exactly 1 (no feedback), so the interval is open at 0.
        """
        step = 1e-3
        h = step
        if self.spectral_radius(h) >= 1:
            return (0.0, 0.0)
        while self.spectral_radius(h + step) < 1:
            h += step
            if h > 10:
                return (0.0, float("inf"))
        low, high = h, h + step
        while high - low > 1e-12:
            mid = 0.5 * (low + high)
            if self.spectral_radius(mid) < 1:
                low = mid
            else:
                high = mid
        return (0.0, low)

    def is_stable_gain(self, h: float) -> bool:
        """Whether 0 < h < h_max for this formula's linear error model."""
        low, high = self.stable_h_range
        return low < h < high

    def near_edge(self, h: float, margin: float = EDGE_MARGIN) -> bool:
        """Whether h is stable but within ``margin`` (a fraction) of h_max."""
        low, high = self.stable_h_range
        return self.is_stable_gain(h) and h > (1 - margin) * high

    def describe(self) -> str:
        """One line: name, order, stable h range (for help text and the lab)."""
        low, high = self.stable_h_range
        return f"{self.label}: order {self.order}, stable for {low:g} < h < {high:.4f}"


def _fractions(*values: str) -> tuple[Fraction, ...]:
    return tuple(Fraction(v) for v in values)


PAPER = Formula(
    name="paper",
    label="paper's formula (11) / algorithm (18)",
    past_coefficients=_fractions("-7/100", "33/50", "67/100", "-13/50"),
    rate_coefficient=Fraction(111, 50),
)
"""The paper's third-order formula (11), solved for z_{k+1} as in algorithm (18)."""

CONVENTIONAL = Formula(
    name="conventional",
    label="conventional formula of algorithm (19)",
    past_coefficients=_fractions("-1/8", "3/4", "5/8", "-1/4"),
    rate_coefficient=Fraction(9, 4),
)
"""The formula used by the conventional algorithm (19) of the paper's reference [13]."""

EULER = Formula(
    name="euler",
    label="Euler forward",
    past_coefficients=_fractions("1"),
    rate_coefficient=Fraction(1),
)
"""First-order Euler forward z_{k+1} = z_k + ι ż_k, for teaching."""

FORMULAS: dict[str, Formula] = {f.name: f for f in (PAPER, CONVENTIONAL, EULER)}


def get_formula(name: str | Formula) -> Formula:
    """The formula named ``name`` (a :class:`Formula` is returned as is); UnknownChoice lists the names."""
    if isinstance(name, Formula):
        return name
    try:
        return FORMULAS[name]
    except KeyError:
        raise UnknownChoice("formula", name, FORMULAS) from None


def gain_warning(formula: Formula, h: float, margin: float = EDGE_MARGIN) -> str | None:
    """Why h = λι is risky for ``formula``, in one sentence, or None when it is not.

    Outside (0, h_max) the linear error model is unstable; within ``margin`` of h_max
    (:data:`EDGE_MARGIN`) it is stable but barely damped, and a long run may still leave the band
    or diverge late. One place for the rule and its wording (the CLI and the lab use it).
    """
    low, high = formula.stable_h_range
    if not low < h < high:
        return (f"h = {h:g} is outside the stable range {low:g} < h < {high:.4f} of the {formula.label}; "
                f"the run will likely diverge")
    if formula.near_edge(h, margin):
        return (f"h = {h:g} is within {margin:.0%} of the stable limit {high:.4f} of the {formula.label}: the linear "
                f"error model's spectral radius is {formula.spectral_radius(h):.4f}, so errors barely decay and the "
                f"nonlinear terms decide; expect the band to be lost or a late divergence "
                f"(keep h below {(1 - margin) * high:.4f})")
    return None
