"""Formulas as data: the paper's coefficients, its erratum, orders, zero-stability, stable h."""

from fractions import Fraction

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError
from fltve_lab.formulas import CONVENTIONAL, EULER, PAPER, Formula, get_formula


def test_paper_coefficients_are_formula_11_solved_for_the_next_sample():
    # (11): ẋ_k = (50 x_{k+1} + 7/2 x_k − 33 x_{k−1} − 67/2 x_{k−2} + 13 x_{k−3}) / (111 ι);
    # solving for x_{k+1} gives (18)'s coefficients, computed here independently from (11).
    p1 = Fraction(50, 111)
    rest = [Fraction(7, 222), Fraction(-11, 37), Fraction(-67, 222), Fraction(13, 111)]
    assert PAPER.past_coefficients == tuple(-c / p1 for c in rest)
    assert PAPER.rate_coefficient == 1 / p1 == Fraction(111, 50)


def test_taylor_multipliers_of_the_paper_give_formula_11():
    # The paper: (12)×100 + (13)×(−66) + (14)×(−67) + (15)×26. With x(t_k + sι) expanded, the
    # combination's ι^j coefficient is Σ w_s s^j / j!: ẍ and x⃛ cancel, leaving
    # 100 x_{k+1} − 66 x_{k−1} − 67 x_{k−2} + 26 x_{k−3} = −7 x_k + 222 ι ẋ_k + O(ι⁴), i.e. (11).
    weights = {1: 100, -1: -66, -2: -67, -3: 26}
    moments = [sum(w * Fraction(s) ** j for s, w in weights.items()) for j in range(4)]
    assert moments == [-7, 222, 0, 0]
    derivative = {1: Fraction(100, 222), 0: Fraction(7, 222)}
    derivative.update({s: Fraction(w, 222) for s, w in weights.items() if s < 0})
    assert derivative == {
        1: Fraction(50, 111), 0: Fraction(7, 222), -1: Fraction(-11, 37), -2: Fraction(-67, 222), -3: Fraction(13, 111)
    }


def test_first_characteristic_polynomial_has_the_erratum_coefficient():
    # The proof of Theorem 1 prints +17/100 ς³; from (18) it is +7/100 ς³.
    coefficients = PAPER.characteristic_coefficients()
    np.testing.assert_allclose(coefficients, [1, 7 / 100, -33 / 50, -67 / 100, 13 / 50], rtol=0, atol=1e-15)
    assert coefficients[1] != pytest.approx(17 / 100)


@pytest.mark.parametrize("formula, order", [(PAPER, 3), (CONVENTIONAL, 3), (EULER, 1)])
def test_order_of_accuracy(formula: Formula, order: int):
    assert formula.order == order
    residuals = formula.taylor_residuals(order + 1)
    assert all(c == 0 for c in residuals[: order + 1])
    assert residuals[order + 1] != 0


def test_order_shows_in_a_smooth_signal():
    # Applying the formula to x(t) = sin t: the one-step defect scales as ι^{p+1}.
    def defect(formula: Formula, dt: float) -> float:
        t = 1.0
        past = sum(a * np.sin(t - i * dt) for i, a in enumerate(formula.a))
        return abs(np.sin(t + dt) - past - formula.b * dt * np.cos(t))

    for formula in (PAPER, CONVENTIONAL, EULER):
        slope = np.log(defect(formula, 0.02) / defect(formula, 0.01)) / np.log(2)
        np.testing.assert_allclose(slope, formula.order + 1, atol=0.1)


def test_zero_stability_roots():
    for formula, moduli in ((PAPER, [1, 0.9155, 0.9155, 0.3102]), (CONVENTIONAL, [1, 0.9025, 0.9025, 0.3069])):
        roots = formula.characteristic_roots()
        np.testing.assert_allclose(np.abs(roots), moduli, atol=1e-4)
        np.testing.assert_allclose(np.polyval(formula.characteristic_coefficients(), roots), 0, atol=1e-12)
        assert formula.zero_stable
    unstable = Formula("bad", "two roots at one", (Fraction(2), Fraction(-1)), Fraction(1))
    assert not unstable.zero_stable


def test_stable_gain_ranges():
    # DESIGN.md: (0, ≈0.24) for (18), (0, ≈0.28) for (19); Euler: e_{k+1} = (1 − h) e_k, so (0, 2) exactly.
    np.testing.assert_allclose(PAPER.stable_h_range[1], 0.2397, atol=5e-4)
    np.testing.assert_allclose(CONVENTIONAL.stable_h_range[1], 0.2808, atol=5e-4)
    np.testing.assert_allclose(EULER.stable_h_range[1], 2.0, atol=1e-9)
    for formula in (PAPER, CONVENTIONAL):
        high = formula.stable_h_range[1]
        assert formula.spectral_radius(high * 0.999) < 1 < formula.spectral_radius(high * 1.001)
        assert formula.is_stable_gain(0.1) and not formula.is_stable_gain(high + 0.01)


def test_unknown_formula_names_the_choices():
    with pytest.raises(ConfigurationError, match="unknown formula 'rk4'; choose one of: paper, conventional, euler"):
        get_formula("rk4")


def test_edge_warning_starts_within_the_margin_of_the_stable_limit():
    from fltve_lab.formulas import EDGE_MARGIN, gain_warning

    high = PAPER.stable_h_range[1]
    assert EDGE_MARGIN == 0.05
    assert gain_warning(PAPER, 0.1) is None
    assert gain_warning(PAPER, 0.99 * (1 - EDGE_MARGIN) * high) is None
    near = gain_warning(PAPER, 1.001 * (1 - EDGE_MARGIN) * high)
    assert near is not None and "within 5% of the stable limit 0.2397" in near
    assert PAPER.near_edge(0.239) and not PAPER.near_edge(0.24) and not PAPER.near_edge(0.2)
    assert "outside the stable range" in gain_warning(PAPER, 0.24)
    # the reason given: near the edge the slowest error mode barely decays
    assert PAPER.spectral_radius((1 - EDGE_MARGIN) * high) > 0.995
