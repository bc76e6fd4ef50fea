"""SoftTorque's tuning: Ω_s from the scenario (transfer matrix) checked by a lumped model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh

import controllers
from bench.config import load_scenario
from controllers.transfer import first_torsional_frequency_rad_s
from tests.controllers.helpers import scenario_context


def lumped_fixed_top_frequency(string, lumps_per_section: int = 400) -> float:
    """First natural frequency of a lumped-mass/spring chain, top fixed, BHA at the end."""
    masses, springs = [], []
    for sec in string.sections:
        dx = sec.length_m / lumps_per_section
        for _ in range(lumps_per_section):
            springs.append(sec.stiffness_nm2 / dx)
            masses.append(sec.inertia_per_length_kgm * dx)
    # node j sits below spring j; half a lump on either side of each node
    n = len(springs)
    m = np.zeros(n)
    for j in range(n):
        m[j] = 0.5 * masses[j] + (0.5 * masses[j + 1] if j + 1 < n else 0.0)
    m[-1] += string.bha_inertia_kgm2
    k = np.zeros((n, n))
    for j, kj in enumerate(springs):
        k[j, j] += kj
        if j > 0:
            k[j - 1, j - 1] += kj
            k[j - 1, j] -= kj
            k[j, j - 1] -= kj
    w2 = eigh(k, np.diag(m), eigvals_only=True, subset_by_index=[0, 0])[0]
    return float(np.sqrt(w2))


@pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "paper-c"])
def test_first_torsional_frequency_matches_a_lumped_model(scenario):
    string = load_scenario(scenario).string
    assert first_torsional_frequency_rad_s(string) == pytest.approx(
        lumped_fixed_top_frequency(string), rel=2e-3
    )


def test_gains_follow_kyllingstad_and_nessjoen():
    ctx = scenario_context("paper-a")
    ctrl = controllers.create("softtorque", {}, ctx)
    omega_s = first_torsional_frequency_rad_s(ctx.string)
    assert ctrl._ki_nm == pytest.approx(omega_s**2 * 2900.0)
    assert ctrl._kp_nms == pytest.approx(ctx.string.sections[0].impedance_nms)
    # at Ω_s the drive's impedance is real and equal to ζ: no reflection there
    z = ctrl._kp_nms + 1j * (2900.0 * omega_s - ctrl._ki_nm / omega_s)
    assert abs(z - ctx.string.sections[0].impedance_nms) < 1e-6
    explicit = controllers.create("softtorque", {"kp_nms": 800.0, "ki_nm": 5000.0}, ctx)
    assert (explicit._kp_nms, explicit._ki_nm) == (800.0, 5000.0)


def test_stiff_pi_keeps_its_anti_windup():
    ctx = scenario_context("paper-a")
    ctrl = controllers.create("stiff_pi", {}, ctx)
    from controllers.base import Measurement

    for k in range(500):  # held far below a positive reference: saturated at +30 kN·m
        u = ctrl.step(Measurement(-10.0, 0.0, 0.0), 30.0 + k * ctx.period_s)
        assert u == 30000.0
    frozen = ctrl.internals()["integral_rad"]
    assert frozen == pytest.approx(0.0, abs=1e-9)  # never integrated while saturated
