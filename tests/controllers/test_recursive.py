"""The recursive interconnection law (controllers/recursive.py) in closed loop.

Criteria of issue 3 on the plant of plant_emulator/model.py, the run metrics of
bench.session.metrics.compute_metrics.  Each closed-loop run is simulated once per session.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import controllers
from bench.config import load_scenario
from bench.errors import ConfigError, InputError
from bench.session.build import build_context
from controllers.base import Measurement, Mode
from controllers.recursive import Recursive, RecursiveParams, default_bha_rate_per_s
from tests.controllers.helpers import scenario_run

RPM = 60.0 / (2.0 * math.pi)
LIMIT_NM = 30000.0
# the seeded ω_TD noise of the output-feedback runs: 0.001 rad/s ≈ 0.01 rpm (a good
# drive encoder); the observer's torque estimate multiplies it by I_TD/(ζ₁·h) ≈ 580
NOISE_RAD_S = 0.001


def run(scenario: str, *overrides: str):
    """Closed loop of ``recursive`` on a built-in scenario (cached per session); the
    file's controller block (paper-c.yaml tunes mid) is not recursive's."""
    return scenario_run(scenario, "controller={name: recursive}", *overrides)


def release_time_s(result) -> float:
    """First step of mode 2 (the BHA released), s."""
    mode = result.internals["dr_mode"]
    return float(result.t_s[np.argmax(mode >= float(Mode.CANCEL))])


# ---------------------------------------------------------------- scenario A
def test_a_state_feedback_tracks_without_overshoot_or_residual_oscillation():
    _result, m = run("paper-a")
    assert m["completed"]
    for w in m["windows"]:
        assert w["overshoot_pct"] < 2.0, w
        assert w["residual_osc_rpm"] < 0.5, w
        assert w["settling_time_s"] is not None and w["settling_time_s"] <= 3.0, w
    assert m["rmse_rpm"] < 0.5  # achieved: 0.03 rpm
    assert m["stick_slip_events"] == 0


@pytest.mark.parametrize("noise", [0.0, NOISE_RAD_S])
def test_a_output_feedback_tracks_from_surface_measurements(noise):
    _result, m = run(
        "paper-a", "controller.output_feedback=true", f"controller.noise_rad_s={noise}"
    )
    for w in m["windows"]:
        assert w["overshoot_pct"] < 2.0, w
        # achieved: 0.0 rpm without noise, 0.73 rpm with 0.001 rad/s of noise
        assert w["residual_osc_rpm"] < (0.5 if noise == 0 else 1.5), w
        assert w["settling_time_s"] is not None and w["settling_time_s"] <= 3.0, w


def test_output_feedback_needs_only_the_top_drive_speed_and_motor_torque():
    ctx = build_context(load_scenario("paper-a"))
    of = Recursive(RecursiveParams(output_feedback=True), ctx)
    sf = Recursive(RecursiveParams(), ctx)
    assert of.requires == frozenset({"omega_td", "tau_motor"})
    assert "omega_dh" in sf.requires
    dr_truth = RecursiveParams(
        output_feedback=True, disturbance_rejection=True, disturbance_source="truth"
    )
    assert {"omega_dh", "disturbance"} <= Recursive(dr_truth, ctx).requires
    # a measurement without the truth frame is enough
    u = of.step(Measurement(0.0, 0.0, 0.0), 0.0)
    assert math.isfinite(u)


# ---------------------------------------------------------------- scenarios B, C
DR = ("controller.disturbance_rejection=true", "controller.break_mode=speed")


@pytest.mark.parametrize("scenario", ["paper-b", "paper-c"])
def test_with_disturbance_rejection_each_plateau_is_reached_without_residual_oscillation(
    scenario,
):
    result, m = run(scenario, *DR)
    for w in m["windows"]:
        # achieved: paper-b 1.04 / 0.34 rpm, paper-c 1.32 / 0.30 rpm (release hold)
        assert w["residual_osc_rpm"] < 5.0, w
        assert w["settling_time_s"] is not None, w
    for start, end, target in ((50.0, 60.0, 120.0), (90.0, 100.0, 60.0)):
        sel = (result.t_s >= start) & (result.t_s < end)
        assert abs(np.mean(result.omega_dh_rad_s[sel]) * RPM - target) < 1.0


@pytest.mark.parametrize(
    ("scenario", "break_mode"),
    [("paper-b", "speed"), ("paper-b", "torque"), ("paper-c", "speed")],
)
def test_with_disturbance_rejection_no_stick_slip_after_the_initial_release(scenario, break_mode):
    result, m = run(
        scenario, "controller.disturbance_rejection=true", f"controller.break_mode={break_mode}"
    )
    released = release_time_s(result)
    after = [t for t in m["stick_slip_times_s"] if t > released]
    assert after == [], f"released at {released:.2f} s, re-stuck at {after}"


def test_without_the_release_hold_c_re_sticks_in_the_first_swing():
    # the hold is what removes the re-stick: with the law in charge from the release it
    # brakes at the limit on the predicted surge and the back-swing stops the BHA
    result, m = run("paper-c", *DR, "controller.release_hold_s=0")
    released = release_time_s(result)
    assert [t for t in m["stick_slip_times_s"] if t > released], m["stick_slip_times_s"]


@pytest.mark.parametrize("scenario", ["paper-b", "paper-c"])
def test_without_disturbance_rejection_the_law_is_measurably_worse(scenario):
    _, with_dr = run(scenario, *DR)
    result, without = run(scenario)
    # without d the lumped model never asks for the break-away torque: the bit stays
    # stuck (paper-b: rmse 82.5 rpm against 18 rpm with the rejection)
    assert without["rmse_rpm"] > 3.0 * with_dr["rmse_rpm"]
    sel = (result.t_s >= 50.0) & (result.t_s < 60.0)
    assert np.mean(result.omega_dh_rad_s[sel]) * RPM < 60.0


# ---------------------------------------------------------------- safety
ALL_RUNS = [
    ("paper-a",),
    ("paper-a", "controller.output_feedback=true", "controller.noise_rad_s=0.0"),
    ("paper-a", "controller.output_feedback=true", f"controller.noise_rad_s={NOISE_RAD_S}"),
    ("paper-b", *DR),
    ("paper-c", *DR),
    ("paper-b",),
]


@pytest.mark.parametrize("key", ALL_RUNS, ids="|".join)
def test_torque_limit_is_respected_and_every_command_is_finite(key):
    result, _m = run(*key)
    assert np.all(np.isfinite(result.tau_motor_nm))
    assert np.max(np.abs(result.tau_motor_nm)) <= LIMIT_NM
    raw = result.internals["command_raw_nm"]
    assert np.all(np.isfinite(raw))


measurements = st.tuples(
    st.floats(-50.0, 50.0), st.floats(-4e4, 4e4), st.floats(-3e4, 3e4), st.floats(-50.0, 50.0)
)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(measurements, min_size=1, max_size=120),
    st.booleans(),
    st.booleans(),
)
def test_any_finite_measurements_give_finite_commands_within_the_limit(samples, of, dr):
    ctx = build_context(load_scenario("paper-b"))
    law = Recursive(RecursiveParams(output_feedback=of, disturbance_rejection=dr), ctx)
    for k, (w_td, tau_td, tau_m, w_dh) in enumerate(samples):
        u = law.step(Measurement(w_td, tau_td, tau_m, w_dh, 0.0), 18.0 + 0.01 * k)
        assert math.isfinite(u) and abs(u) <= ctx.torque_limit_nm


def test_a_non_finite_measurement_is_a_clear_input_error():
    ctx = build_context(load_scenario("paper-a"))
    law = Recursive(RecursiveParams(), ctx)
    with pytest.raises(InputError, match="omega_dh"):
        law.step(Measurement(0.0, 0.0, 0.0, math.nan), 0.0)
    of = Recursive(RecursiveParams(output_feedback=True), ctx)
    with pytest.raises(InputError, match="omega_td"):
        of.step(Measurement(math.inf, 0.0, 0.0), 0.0)


# ---------------------------------------------------------------- parameters
def test_registered_and_parameters_validated():
    ctx = build_context(load_scenario("paper-a"))
    law = controllers.create("recursive", {"k_0_per_s": 10.0}, ctx)
    assert isinstance(law, Recursive) and law.k_0_per_s == 10.0
    with pytest.raises(ConfigError, match="k_d_gain"):
        controllers.create("recursive", {"k_d_gain": 1.0}, ctx)
    with pytest.raises(ConfigError, match="noise_rad_s"):
        RecursiveParams(noise_rad_s=-1.0)
    with pytest.raises(ConfigError, match="cutoff_hz"):
        RecursiveParams(cutoff_hz=0.0)
    with pytest.raises(ConfigError, match="BHA rate"):
        Recursive(RecursiveParams(k_d_per_s=-30.0), ctx)  # a + K_D <= 0
    with pytest.raises(ConfigError, match="K_0"):
        Recursive(RecursiveParams(k_0_per_s=100.0), ctx)  # K_0·h = 1


def test_default_gains_follow_the_written_formulas():
    ctx = build_context(load_scenario("paper-b"))
    law = Recursive(RecursiveParams(), ctx)
    string = ctx.string
    collar = string.sections[-1]
    lower = string.bha_inertia_kgm2 + collar.inertia_per_length_kgm * collar.length_m
    rate = 1.5 * string.sections[0].impedance_nms / lower
    assert default_bha_rate_per_s(string) == pytest.approx(rate)
    a = collar.impedance_nms / string.bha_inertia_kgm2
    assert law.k_d_per_s == pytest.approx(rate - a)
    assert law.k_0_per_s == pytest.approx(1.0 / (5.0 * ctx.period_s))


def test_noise_is_seeded_from_the_context():
    base = load_scenario("paper-a", ["controller.name=recursive"])
    ctx = build_context(base)
    p = RecursiveParams(output_feedback=True, noise_rad_s=0.01)

    def commands(law):
        return [law.step(Measurement(1.0, 500.0, 600.0), 0.01 * k) for k in range(80)]

    first, second = commands(Recursive(p, ctx)), commands(Recursive(p, ctx))
    assert first == second
    other = type(ctx)(ctx.string, ctx.reference, ctx.torque_limit_nm, ctx.period_s, seed=7)
    assert commands(Recursive(p, other)) != first


# ---------------------------------------------------------------- model error
@pytest.mark.parametrize("scale", [0.95, 1.05])
def test_a_tracks_with_the_pipe_shear_modulus_off_by_5_percent(scale):
    """The law's model has the pipe's G off by ±5 % (wave speed and impedance ±2.5 %,
    transport time ±12 ms); the plant is nominal.  (±10 % is not tolerated.)"""
    import dataclasses

    from bench.session.build import build_plant
    from bench.session.wire import measurement_from
    from controllers.base import ControlContext

    sc = load_scenario("paper-a")
    sections = list(sc.string.sections)
    sections[0] = dataclasses.replace(
        sections[0], shear_modulus_pa=sections[0].shear_modulus_pa * scale
    )
    model = dataclasses.replace(sc.string, sections=tuple(sections))
    ctx = ControlContext(model, sc.reference, sc.torque_limit_nm, sc.control_period_s, 0)
    law = Recursive(RecursiveParams(), ctx)
    plant = build_plant(sc)
    out = plant.output()
    h = sc.control_period_s
    t = np.arange(round(sc.duration_s / h)) * h
    omega = np.empty(len(t))
    for k, tk in enumerate(t):
        omega[k] = out.omega_dh_rad_s
        out = plant.step(law.step(measurement_from(out, True), tk), h)
    for start, end, target in ((20.0, 60.0, 120.0), (60.0, 100.0, 60.0)):
        tail = (t >= end - 10.0) & (t < end)
        assert np.ptp(omega[tail]) * RPM < 0.5
        assert abs(np.mean(omega[tail]) * RPM - target) < 1.0
        window = (t >= start) & (t < end)
        step = target - (0.0 if start == 20.0 else 120.0)
        overshoot = np.max((omega[window] * RPM - target) * np.sign(step)) / abs(step)
        assert overshoot < 0.02


# plateau means achieved: paper-b within 0.01 rpm; paper-c 121.1 rpm on the first, the
# observer's d correction still settling after the harder release
@pytest.mark.parametrize(("scenario", "mean_tolerance_rpm"), [("paper-b", 1.0), ("paper-c", 1.5)])
def test_output_feedback_with_disturbance_rejection_reaches_the_plateaus(
    scenario, mean_tolerance_rpm
):
    # surface measurements only: release detected on the observer's (delayed) estimate
    result, m = run(scenario, "controller.output_feedback=true", *DR)
    released = release_time_s(result)
    assert [t for t in m["stick_slip_times_s"] if t > released] == []
    for w in m["windows"]:
        # achieved: paper-b 0.83 / 0.33 rpm, paper-c 4.16 / 0.34 rpm
        assert w["residual_osc_rpm"] < 5.0, w
    for start, end, target in ((50.0, 60.0, 120.0), (90.0, 100.0, 60.0)):
        sel = (result.t_s >= start) & (result.t_s < end)
        assert abs(np.mean(result.omega_dh_rad_s[sel]) * RPM - target) < mean_tolerance_rpm
