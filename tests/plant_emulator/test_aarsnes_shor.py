"""The plant against the field-validated model: Aarsnes & Shor's code on their Well B.

The reference is a faithful port of their code (plant_emulator/reference/aarsnes_shor.py); our
side runs the shipped scenario files through :func:`simulate`, as ``drillbench simulate``
does.  docs/plant/aarsnes-shor.md has the tables, the mapping and their code's quirks.

Run lengths: both models' stick-slip limit cycles here are chaotic — cycle to cycle, the
motor-torque minimum scatters by 5-11 % (sd), with rare deep cycles — so a window of a few
cycles decides nothing at 5 %: over 30-100 s windows the same models differ by up to 9 %
in the mean minimum, over 300 s by at most 2.6 %.  Well B therefore runs 250 s and
measures the cycles after 20 s (14 at 20 rpm, 26 at 80 rpm: a standard error of 2-3 %
on the mean minimum); the four speeds of the reference run side by side (one batch).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.config import build_scenario, load_scenario, rpm_to_rad_s
from bench.session.build import build_plant
from bench.session.loop import simulate
from plant_emulator.reference.aarsnes_shor import (
    WELL_B,
    Parameters,
    basic_analytics,
    effective_damping_per_s,
    run_main,
    run_open_loop,
    sub_steps,
    torsional_wave_step,
)
from tests.plant_emulator.aarsnes_mapping import (
    WELL_B_ARGS,
    WELL_H,
    WELL_H_ARGS,
    scenario_document,
)
from tests.plant_emulator.stick_slip_cycles import break_off_torque_nm, cycle_figures
from tests.timing import scaled

WELL_B_RPM = (20, 40, 60, 80)
WELL_B_RUN_S, WELL_B_FROM_S = 250.0, 20.0
# Well H's limit cycles at these speeds are regular (sd below 1 %): 120 s suffice
WELL_H_RPM = (20, 30)
WELL_H_RUN_S, WELL_H_FROM_S = 120.0, 30.0
TOLERANCE = 0.05  # the issue's: period, torque extremes, bit peak
BREAK_OFF_TOLERANCE = 0.02  # the issue's
RAMP_S = 80.0  # slow enough: the torque rises 0.2-0.4 % of the break-off in a transit

# The reference runs (their numpy code, 250 s at 1000 cells, every speed at once) are a
# module fixture: 130 s of one core on a quiet machine, past 300 s at load 15.  Their
# budget is the fixture's, not a claim about speed.
pytestmark = pytest.mark.timeout(scaled(1500))
#: Run this file first (tests/conftest.py): its reference runs take minutes of one worker.
SCHEDULE_FIRST = "its reference runs take minutes of one worker"


def well_b() -> Parameters:
    return Parameters(*WELL_B_ARGS, WELL_B)


def well_h() -> Parameters:
    return Parameters(*WELL_H_ARGS, WELL_H)


@pytest.fixture(scope="module")
def well_b_reference():
    return run_main(well_b(), rpm_to_rad_s(np.array(WELL_B_RPM, float)), WELL_B_RUN_S)


@pytest.fixture(scope="module")
def well_h_reference():
    return run_main(well_h(), rpm_to_rad_s(np.array(WELL_H_RPM, float)), WELL_H_RUN_S)


def ours(scenario: str, rpm: float, run_s: float, ramp_s: float):
    sc = load_scenario(scenario, [f"reference=[{{at_s: 0, to_rpm: {rpm}, ramp_s: {ramp_s}}}]"])
    return simulate(sc, run_s)


def compare(result, reference: dict, column: int, from_s: float) -> dict[str, float]:
    theirs = cycle_figures(
        reference["t"],
        reference["omega_bit"][:, column],
        reference["tau_motor"][:, column],
        from_s,
    )
    mine = cycle_figures(result.t_s, result.omega_dh_rad_s, result.tau_motor_nm, from_s)
    return mine.relative_errors(theirs)


# ---------------------------------------------------------------------- the mapping
@pytest.mark.parametrize(
    ("scenario", "parameters", "well"),
    [("aarsnes-well-b", well_b, WELL_B), ("well-h", well_h, WELL_H)],
)
def test_the_scenario_files_are_their_wells_in_our_terms(scenario, parameters, well):
    """Each number of the shipped YAML against the mapping of their parameters
    (aarsnes_mapping), and the side force the cells get against their torque per metre."""
    p = parameters()
    shipped = load_scenario(scenario)
    mapped = build_scenario(scenario_document(p, well, scenario, 20), "mapped.yaml")
    for mine, theirs in zip(shipped.string.sections, mapped.string.sections, strict=True):
        for name in ("length_m", "area_m2", "polar_moment_m4", "shear_modulus_pa"):
            assert getattr(mine, name) == pytest.approx(getattr(theirs, name), rel=1e-9)
        assert mine.density_kg_m3 == pytest.approx(theirs.density_kg_m3, rel=1e-9)
        assert mine.outer_radius_m == pytest.approx(theirs.outer_radius_m, rel=1e-9)
        # the collar's waves travel at their c_t, with their impedance Jc·Gc/c_t
        assert mine.wave_speed_m_s == pytest.approx(p.c_t, rel=1e-9)
    collar = shipped.string.sections[1]
    assert collar.impedance_nms == pytest.approx(p.Jc * p.Gc / p.c_t, rel=1e-9)
    s = shipped.string
    assert s.top_drive_inertia_kgm2 == p.I_TD
    assert s.bha_inertia_kgm2 == pytest.approx(mapped.string.bha_inertia_kgm2, rel=1e-9)
    assert s.damping_per_s == pytest.approx(effective_damping_per_s(p), rel=1e-9)
    f = s.friction
    assert (f.mu_static, f.omega_c_rad_s) == (p.f_thres, p.o_thres)
    assert f.mu_kinetic == pytest.approx(p.f_thres * p.f_tRat, rel=1e-12)
    # static torque per metre at their points; ours is Gc/Gp times theirs in the collar
    # (their friction per unit of collar inertia, docs: Mapping)
    pipe = s.sections[0].outer_radius_m * f.mu_static * f.normal_force.at(p.xp[:-1])
    np.testing.assert_allclose(pipe, p.P_thresProfile[:-1], rtol=1e-3, atol=0.02)
    coll = collar.outer_radius_m * f.mu_static * f.normal_force.at(p.xc[1:])
    np.testing.assert_allclose(coll, p.C_thresProfile[1:] * p.Gc / p.Gp, rtol=1e-3)
    assert shipped.controller_name == "stiff_pi"
    assert dict(shipped.controller_params) == dict(mapped.controller_params)


# ---------------------------------------------------------------------- their quirks
def test_their_damping_is_two_kt_dt_per_second_so_it_depends_on_their_grid():
    """One step of a rigid rotation (interior cells, no friction): the speed falls by
    (1 − 2·kt·dt²) a sub-step, a rate of 2·kt·dt per second — doubled on half the cells."""
    for cells, factor in ((1000, 1.0), (500, 2.0)):
        p = Parameters(*WELL_B_ARGS, {**WELL_B, "Pt": cells})
        p.P_thresProfile = 0 * p.P_thresProfile
        p.C_thresProfile = 0 * p.C_thresProfile
        Pt = p.Pp + p.Pc
        x = np.zeros(2 * Pt + 1)
        x[Pt:] = 1.0  # every cell and the top drive at 1 rad/s, untwisted
        x = torsional_wave_step(p, x, 0.0)
        rate = -math.log(x[Pt + p.Pp // 2]) / p.dt
        n, dt = sub_steps(p)
        assert rate == pytest.approx(-n * math.log(1 - 2 * p.kt * dt * dt) / p.dt, rel=1e-9)
        assert rate == pytest.approx(2 * p.kt * dt, rel=2e-3)
        assert rate == pytest.approx(factor * 2 * 50 * 0.01 / 12, rel=0.05)


@pytest.fixture(scope="module")
def break_off_runs():
    """A slow motor-torque ramp on each well, in both models: (theirs, ours, analytic)."""
    runs = {}
    for scenario, p in (("aarsnes-well-b", well_b()), ("well-h", well_h())):
        tau_max, _ = basic_analytics(p)
        top = 1.4 * tau_max
        theirs = run_open_loop(p, lambda t, top=top: top * min(t / RAMP_S, 1.0), RAMP_S)
        # the plant of the scenario file, stepped by hand: the open_loop controller's
        # torque_profile cannot be given in YAML (bench.schema rejects its type)
        plant = build_plant(load_scenario(scenario))
        t = np.arange(0.0, RAMP_S, 0.01)
        mine_w, mine_u = np.empty(len(t)), top * np.minimum(t / RAMP_S, 1.0)
        for k, u in enumerate(mine_u):
            mine_w[k] = plant.output().omega_dh_rad_s
            plant.step(float(u), 0.01)
        pipe = np.trapezoid(p.P_thresProfile, p.xp)
        collar = np.trapezoid(p.C_thresProfile, p.xc)
        runs[scenario] = (
            break_off_torque_nm(theirs["t"], theirs["omega_bit"], theirs["tau_motor"]),
            break_off_torque_nm(t, mine_w, mine_u),
            (tau_max, pipe + p.Gc / p.Gp * collar),
        )
    return runs


@pytest.mark.parametrize("scenario", ["aarsnes-well-b", "well-h"])
def test_their_stuck_collar_holds_gc_over_gp_times_its_torque_profile(break_off_runs, scenario):
    """Their collar friction is divided by Jc·rho while its waves see Jc·rho·Gc/Gp: the
    break-off torque of their simulation is the pipe's integral plus Gc/Gp times the
    collar's (5.1 % above their own analytic tauMax of MAIN.m on Well B, 3.7 % on Well H).
    3 % allows for the ramp's dynamics: 2.5 % on Well H at 80 s (1.0 % at 160 s)."""
    theirs, _, (tau_max, with_quirk) = break_off_runs[scenario]
    assert theirs == pytest.approx(with_quirk, rel=0.03)
    assert abs(theirs - with_quirk) < abs(theirs - tau_max)
    assert theirs > tau_max * 1.03


@pytest.mark.parametrize("scenario", ["aarsnes-well-b", "well-h"])
def test_the_break_off_torque_matches_the_reference(break_off_runs, scenario):
    theirs, mine, _ = break_off_runs[scenario]
    assert mine == pytest.approx(theirs, rel=BREAK_OFF_TOLERANCE)


# ---------------------------------------------------------------------- stick-slip
@pytest.mark.slow
@pytest.mark.parametrize("rpm", WELL_B_RPM)
def test_well_b_stick_slip_matches_the_reference(well_b_reference, rpm):
    """Period, per-cycle motor-torque maximum and minimum and bit peak, as means over the
    cycles after 20 s, within 5 % of theirs under their PI (module docstring: why 250 s)."""
    result = ours("aarsnes-well-b", rpm, WELL_B_RUN_S, 3)
    errors = compare(result, well_b_reference, WELL_B_RPM.index(rpm), WELL_B_FROM_S)
    assert all(abs(e) < TOLERANCE for e in errors.values()), errors


@pytest.mark.slow
@pytest.mark.parametrize("rpm", WELL_H_RPM)
def test_the_second_well_matches_the_reference(well_h_reference, rpm):
    """Well H (ours: long 85 deg tangent, pipe-borne friction) in the same comparison.
    At 30 rpm the string has two limit cycles: their 1 s set-point lag and our 20 s ramp
    land on the same one, a 3 s ramp on the other (docs/plant/aarsnes-shor.md)."""
    result = ours("well-h", rpm, WELL_H_RUN_S, 20)
    errors = compare(result, well_h_reference, WELL_H_RPM.index(rpm), WELL_H_FROM_S)
    assert all(abs(e) < TOLERANCE for e in errors.values()), errors


def test_the_port_runs_side_by_side_exactly_as_alone():
    """The batched reference (one row per set-point) is the single run, bit for bit."""
    p = well_b()
    alone = run_main(p, rpm_to_rad_s(40.0), 2.0)
    batch = run_main(p, rpm_to_rad_s(np.array([20.0, 40.0])), 2.0)
    for name in ("tau_motor", "omega_td", "omega_bit", "tau_td"):
        np.testing.assert_array_equal(batch[name][:, 1], alone[name])
