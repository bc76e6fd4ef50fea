"""Side-force friction: break-away and sliding torques, and the inclusion's invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from plant_emulator.kernel import friction_projection
from plant_emulator.model import DrillStringPlant, junction_coefficients
from plant_emulator.params import NormalForceProfile
from tests.plant_emulator.strings import two_sections, with_friction

# side force: none in the vertical top, ramping up, heavy on the collar
PROFILE = NormalForceProfile((0.0, 800.0, 1400.0, 1570.0, 1700.0), (0.0, 0.0, 300.0, 400.0, 1500.0))


def friction_torque_nm(string, mu: float, lengths=None) -> float:
    """∫ r_o μ F_N dx along the string (section lengths ``lengths``, default nominal),
    integrated with adaptive quadrature, independently of the plant's cells."""
    total, top = 0.0, 0.0
    for sec, length in zip(
        string.sections, lengths or [s.length_m for s in string.sections], strict=True
    ):
        total += quad(
            lambda x, r=sec.outer_radius_m: r * mu * float(PROFILE.at(x)),
            top,
            top + length,
            points=PROFILE.md_m,
            limit=200,
        )[0]
        top += length
    return total


def test_a_slow_torque_ramp_breaks_the_string_loose_at_the_static_torque():
    string = with_friction(two_sections(), PROFILE)
    plant = DrillStringPlant(string, 0.01, 500)
    # the lengths actually simulated (rounded to whole cells)
    static = friction_torque_nm(string, 0.45, plant.grid.effective_lengths_m)
    ramp_nm_per_s = static / 60.0  # reaches the static torque after a minute
    t = 0.0
    out = plant.output()
    while out.omega_dh_rad_s < 0.01:  # the bit turns
        t += 0.01
        out = plant.step(ramp_nm_per_s * t, 0.01)
        assert t < 120, "the bit never broke loose"
    assert out.tau_td_nm == pytest.approx(static, rel=0.02)


def test_steady_rotation_needs_the_kinetic_torque_plus_damping():
    damping = 0.05
    string = with_friction(two_sections(), PROFILE, damping=damping)
    omega = 120 / 60 * 2 * math.pi  # 120 rpm: well above the static band, no stick-slip
    plant = DrillStringPlant(string, 0.01, 500)
    lengths = plant.grid.effective_lengths_m
    kinetic = friction_torque_nm(string, 0.28, lengths)
    viscous = (
        damping
        * omega
        * sum(s.inertia_per_length_kgm * n for s, n in zip(string.sections, lengths, strict=True))
    )
    # a stiff speed PI brings the top drive to speed over 10 s (breaking the string loose)
    # and holds it; the torque is averaged over the last 30 s
    torques, integral = [], 0.0
    for k in range(8000):
        error = omega * min(1.0, k / 1000) - plant.state.omega_td_rad_s
        integral += error * 0.01
        plant.step(1e4 * error + 3e3 * integral, 0.01)
        if k >= 5000:
            torques.append(plant.output().tau_td_nm)
    assert np.mean(torques) == pytest.approx(kinetic + viscous, rel=0.02)
    assert plant.output().omega_dh_rad_s == pytest.approx(omega, rel=0.01)
    assert plant.output().disturbance_nm == pytest.approx(kinetic + viscous, rel=0.02)


def test_a_string_at_rest_below_the_static_torque_stays_exactly_still():
    string = with_friction(two_sections(), PROFILE)
    static = friction_torque_nm(string, 0.45)
    plant = DrillStringPlant(string, 0.01, 500)
    moved = 0.0
    for _ in range(3000):
        out = plant.step(0.4 * static, 0.01)  # rings up to ~0.8 static: still held
        moved = max(moved, abs(out.omega_dh_rad_s))
    assert out.omega_td_rad_s != 0.0  # the top winds up and rings …
    assert moved == 0.0  # … but the bit never moves: no creep
    prof = plant.profile()
    assert prof.omega_rad_s[-1] == 0.0
    assert prof.tau_nm[-1] == 0.0  # no torque ever reached the bit


@settings(max_examples=300, deadline=None)
@given(
    z=st.floats(0.01, 100.0),
    alpha=st.floats(-50, 50),
    beta=st.floats(-50, 50),
    zeta=st.floats(10.0, 1e4),
)
def test_junctions_keep_speed_and_torque_continuous_and_conserve_power(z, alpha, beta, zeta):
    a1, a2, a3, a4 = junction_coefficients(z)
    alpha_below = a1 * alpha + a2 * beta
    beta_above = a3 * alpha + a4 * beta
    zeta_below = z * zeta
    w_above, w_below = (alpha + beta_above) / 2, (alpha_below + beta) / 2
    t_above, t_below = zeta * (alpha - beta_above) / 2, zeta_below * (alpha_below - beta) / 2
    scale = 1 + abs(alpha) + abs(beta)
    assert w_above == pytest.approx(w_below, abs=1e-9 * scale)
    assert t_above == pytest.approx(t_below, abs=1e-9 * scale * zeta * (1 + z))
    # power in = power out: zeta(α² − β²) on both sides
    p_above = zeta * (alpha**2 - beta_above**2)
    p_below = zeta_below * (alpha_below**2 - beta**2)
    assert p_above == pytest.approx(p_below, abs=1e-7 * zeta * (1 + z) * scale**2)


speeds = st.floats(-20, 20, allow_nan=False)
limits = st.floats(0.0, 2.0, allow_nan=False)


@settings(max_examples=500, deadline=None)
@given(st.lists(st.tuples(speeds, limits, limits), min_size=1, max_size=30), st.floats(0.0, 3.0))
def test_friction_never_accelerates_and_holds_what_it_can(cells, omega_c):
    w_star = np.array([c[0] for c in cells])
    s = np.array([max(c[1], c[2]) for c in cells])  # static >= kinetic
    k = np.array([min(c[1], c[2]) for c in cells])
    change = friction_projection(w_star, s, k, omega_c)
    w_new = w_star - change
    assert np.all(np.abs(w_new) <= np.abs(w_star))
    assert np.all(np.sign(w_new) * np.sign(w_star) >= 0)  # never reverses
    in_band = np.abs(w_star) <= omega_c
    # a cell that was still (ω* is then the step's torque imbalance × dt / inertia)
    # moves only if that imbalance beats the static limit
    held = in_band & (np.abs(w_star) <= s)
    assert np.all(w_new[held] == 0.0)
    assert np.all(w_new[in_band & ~held] != 0.0)
    assert np.all(np.abs(change[~in_band]) <= k[~in_band] + 1e-15)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.1, 0.9))
def test_stuck_cells_of_the_plant_move_only_when_the_imbalance_exceeds_the_static_limit(
    seed, torque_fraction
):
    """Plant-level check of the inclusion: from a random twisted, partly stuck state, a
    cell at rest that the transport step would accelerate by no more than its static
    limit stays at rest; one pushed beyond it moves."""
    string = with_friction(two_sections(), PROFILE)
    plant = DrillStringPlant(string, 0.01, 200)
    rng = np.random.default_rng(seed)
    plant.step(torque_fraction * friction_torque_nm(string, 0.45), 0.5)
    state = plant.state
    state.alpha += rng.normal(0, 0.2, state.alpha.shape) * (rng.random(state.alpha.shape) < 0.2)
    before = plant.profile().omega_rad_s
    # what transport (with the explicit half of the last source) gives each inner cell
    a = state.alpha - state.half_source
    b = state.beta - state.half_source
    w_star = np.full(len(a), np.nan)
    w_star[1:-1] = 0.5 * (a[:-2] + b[2:])
    # largest speed change static friction makes in a step: torque capacity / impedance;
    # the implicit half of the trapezoidal step may use half of it
    half_static_dw = 0.5 * plant.static_torque_cells_nm / plant.zeta_cells
    plant.step(0.0, plant.dt_s)
    after = plant.profile().omega_rad_s
    boundary = np.zeros(len(a), bool)
    edges = np.cumsum(plant.grid.cells)
    boundary[[0, -1, *edges[:-1], *(edges[:-1] - 1)]] = True  # cells the boundaries write
    at_rest = ~boundary & (before == 0.0) & (plant.static_torque_cells_nm > 0)
    stay = at_rest & (np.abs(w_star) <= half_static_dw)
    move = at_rest & (np.abs(w_star) > half_static_dw)
    assert stay.any()
    assert np.all(after[stay] == 0.0)
    assert np.all(after[move] != 0.0)
