"""MID root placement: the quadruple root, its dominance, and the multi-section variant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from bench.config import load_scenario
from controllers.mid_design import (
    closed_loop,
    count_roots_right_of,
    design_constrained,
    design_mid,
    design_quadruple,
    difference_abscissa,
    normalised,
    single_section_closed_form,
)
from controllers.transfer import QuasiPolynomial
from tests.controllers.helpers import single_section

SHORT = single_section(600.0)  # ρ = 3.71: inside Proposition 1's 2√3 < ρ < 4
LONG = single_section(1500.0)  # ρ = 4.80: outside it


def scaled_derivatives(q: QuasiPolynomial, s0: float, orders: int = 5) -> list[float]:
    """|L^(k)(s0)| relative to the largest term of L and its derivatives at s0 (so that
    'zero' has a scale)."""
    sizes = [
        sum(abs(QuasiPolynomial({sh: c})(s0, k)) for sh, c in q.terms.items())
        for k in range(orders)
    ]
    return [abs(q(s0, k)) / max(sizes) for k in range(orders)]


@pytest.mark.parametrize("string", [SHORT, LONG], ids=["600m", "1500m"])
def test_four_conditions_give_a_root_of_multiplicity_exactly_four(string):
    gains = design_quadruple(string)
    loop = closed_loop(string, gains)
    d = scaled_derivatives(loop, gains.s0_per_s)
    assert max(d[:4]) < 1e-9, d
    assert d[4] > 1e-3, d
    # argument principle on a small square around s0: four roots, all of them s0
    around = count_roots_right_of(loop, gains.s0_per_s - 0.05, gains.s0_per_s + 0.05, 0.05, 4000)
    assert around == 4


@pytest.mark.parametrize("string", [SHORT, LONG], ids=["600m", "1500m"])
def test_one_section_matches_proposition_1_and_the_normalised_form(string):
    gains = design_quadruple(string)
    z1, z2, rho = single_section_closed_form(string)
    delay = string.total_transport_time_s
    assert gains.s0_per_s == pytest.approx(z1 / delay, rel=1e-9)
    assert z2 < z1 < 0
    # L(s0 + z/(2t)) is a constant times L̃(z) of eq. 46, which eq. 47 writes as an integral
    loop = closed_loop(string, gains)
    ratios = []
    for z in (0.3, 1 + 1j, -2 + 3j, 4 - 0.5j):
        ratios.append(loop(gains.s0_per_s + z / (2 * delay)) / normalised(rho, z))

        def integrand(t, z=z, part=np.real):
            return part(t * (1 - t) * (t * (rho - 4) + 2) * np.exp(-t * z))

        integral = quad(integrand, 0, 1)[0] + 1j * quad(integrand, 0, 1, args=(z, np.imag))[0]
        assert z**4 / 2 * integral == pytest.approx(normalised(rho, z), rel=1e-8)
    assert np.allclose(ratios, ratios[0], rtol=1e-8)


def test_dominant_when_rho_is_inside_the_bound_and_not_outside():
    for string, dominant in ((SHORT, True), (LONG, False)):
        gains = design_quadruple(string)
        _, _, rho = single_section_closed_form(string)
        assert (2 * math.sqrt(3) < rho < 4) == dominant
        loop = closed_loop(string, gains)
        right = count_roots_right_of(loop, gains.s0_per_s + 0.02, 30.0, 600.0)
        assert (right == 0) == dominant, (rho, right)
        # outside the bound s0 is not dominant, but the loop is still stable
        assert count_roots_right_of(loop, 0.0, 30.0, 600.0) == 0


def test_difference_abscissa_matches_the_one_section_formula():
    gains = design_quadruple(LONG)
    delay = LONG.total_transport_time_s
    p = LONG.top_drive_inertia_kgm2 * LONG.bha_inertia_kgm2 / LONG.sections[0].impedance_nms
    # neutral part: (P/2) + (α2 − P/2)·e^{−2ts}  →  Re s = ln|(α2 − P/2)/(P/2)| / (2t)
    expected = math.log(abs(gains.alpha2_kgm2s - p / 2) / (p / 2)) / (2 * delay)
    assert difference_abscissa(LONG, gains.alpha2_kgm2s) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "paper-c"])
def test_quadruple_design_does_not_extend_to_pipe_and_collar(scenario):
    string = load_scenario(scenario).string
    gains = design_quadruple(string)
    assert max(scaled_derivatives(closed_loop(string, gains), gains.s0_per_s)[:4]) < 1e-8
    # the quadruple root exists, but α2 makes the neutral part unstable: root chains in
    # the right half-plane (the collar's 2·t_collar delay)
    assert difference_abscissa(string, gains.alpha2_kgm2s) > 0.5
    assert count_roots_right_of(closed_loop(string, gains), 0.0, 30.0, 400.0) > 0


@pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "paper-c"])
def test_constrained_design_is_stable_with_a_triple_root(scenario):
    string = load_scenario(scenario).string
    gains = design_mid(string)
    assert gains == design_constrained(string)  # what "auto" picks for these strings
    loop = closed_loop(string, gains)
    d = scaled_derivatives(loop, gains.s0_per_s, 4)
    assert max(d[:3]) < 1e-9 and d[3] > 1e-4, d
    neutral = difference_abscissa(string, gains.alpha2_kgm2s)
    assert neutral < -0.1
    # no root with Re s >= neutral/2 in a tall box: stable, with margin
    assert count_roots_right_of(loop, neutral / 2, 30.0, 600.0) == 0


def test_in_closed_loop_the_quadruple_design_saturates_and_the_constrained_one_tracks():
    from tests.controllers.helpers import closed_loop as run

    _, quadruple = run("paper-a", "mid", (("design", "quadruple"),))
    _, constrained = run("paper-a", "mid")
    assert quadruple["peak_torque_nm"] == pytest.approx(30000.0)  # bang-bang, growing
    assert quadruple["residual_osc_rpm"] > 5.0
    assert constrained["residual_osc_rpm"] < 0.05
    assert constrained["peak_torque_nm"] < 8000.0
