"""The switching-mode disturbance rejection of the base template, step by step."""

from __future__ import annotations

import pytest

import controllers
from bench.errors import ConfigError
from controllers.base import Measurement, Mode
from controllers.transfer import friction_torque_nm
from tests.controllers.helpers import RPM, scenario_context

CTX = scenario_context("paper-b")
PERIOD = CTX.period_s
STATIC = friction_torque_nm(CTX.string, static=True)
KINETIC = friction_torque_nm(CTX.string, static=False)


def meas(omega_dh=0.0, d=0.0, omega_td=0.0, tau=0.0):
    return Measurement(omega_td, tau, 0.0, omega_dh, d)


def test_model_friction_torques_are_the_t_and_d_integrals():
    # B: about 13 kN·m to break loose, μ_k/μ_s of it while sliding
    assert pytest.approx(13.2e3, rel=0.02) == STATIC
    assert pytest.approx(STATIC * 0.28 / 0.45, rel=1e-9) == KINETIC
    assert friction_torque_nm(scenario_context("paper-a").string, static=True) == 0.0


def test_wait_break_cancel_sequence_with_the_default_hook():
    ctrl = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "break_mode": "torque"}, CTX
    )
    release = 1.2 * CTX.string.friction.omega_c_rad_s
    t, k = 0.0, 0
    # wait: the reference is below the release speed (it is 0 until 20 s)
    while CTX.reference.value(t) <= release:
        ctrl.step(meas(), t)
        assert ctrl.mode is Mode.WAIT and ctrl.disturbance_estimate_nm == 0.0
        k += 1
        t = k * PERIOD
    # mode 1: the constant break torque, 1.2 x the static break-away, whatever the error
    for _ in range(50):
        u = ctrl.step(meas(omega_td=5.0, tau=9e3), t)
        assert ctrl.mode is Mode.BREAK
        assert u == pytest.approx(1.2 * STATIC)
        assert ctrl.internals()["dr_mode"] == float(Mode.BREAK)
        k += 1
        t = k * PERIOD
    # release: mode 2 adds d̂ = the kinetic friction torque to the PI's command
    u = ctrl.step(meas(omega_dh=release * 1.01, omega_td=release), t)
    assert ctrl.mode is Mode.CANCEL
    assert ctrl.disturbance_estimate_nm == pytest.approx(KINETIC)
    terms = ctrl.internals()
    assert terms["disturbance_estimate_nm"] == pytest.approx(KINETIC)
    assert u == pytest.approx(terms["feedback_nm"] + KINETIC)


def test_frictionless_string_goes_straight_to_cancel_with_zero_estimate():
    ctx = scenario_context("paper-a")
    ctrl = controllers.create("stiff_pi", {"disturbance_rejection": True}, ctx)
    for k in range(2500):
        ctrl.step(meas(), k * PERIOD)
    assert ctrl.mode is Mode.CANCEL
    assert ctrl.disturbance_estimate_nm == 0.0


def test_laws_with_a_preview_break_earlier_by_it():
    plain = controllers.create("stiff_pi", {"disturbance_rejection": True}, CTX)
    ahead = controllers.create("ztorque_ff", {"disturbance_rejection": True}, CTX)
    first = {}
    for k in range(3000):
        for ctrl in (plain, ahead):
            ctrl.step(meas(), k * PERIOD)
            if ctrl.mode is Mode.BREAK and ctrl.name not in first:
                first[ctrl.name] = k * PERIOD
    assert first["stiff_pi"] - first["ztorque_ff"] == pytest.approx(ahead.preview_s, abs=PERIOD)
    assert ahead.preview_s == pytest.approx(CTX.string.total_transport_time_s)


def test_truth_source_filters_the_friction_part_of_d():
    ctrl = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "disturbance_source": "truth"}, CTX
    )
    assert {"omega_dh", "disturbance"} <= ctrl.requires
    k = 0
    while ctrl.mode is not Mode.CANCEL:
        ctrl.step(meas(omega_dh=3.0, d=9000.0), k * PERIOD)
        k += 1
    for _ in range(1000):  # 10 s: the 0.5 s low-pass has settled
        ctrl.step(meas(omega_dh=120 / RPM, d=9000.0), k * PERIOD)
        k += 1
    viscous = CTX.string.damping_per_s * 522.0 * 120 / RPM  # k_t·I_string·ω, I_string ≈ 522
    assert ctrl.disturbance_estimate_nm == pytest.approx(9000.0 - viscous, rel=2e-3)


def test_speed_break_mode_caps_the_top_drive_speed():
    ctrl = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "break_mode": "speed"}, CTX
    )
    k = 0
    while ctrl.mode is not Mode.BREAK:
        ctrl.step(meas(), k * PERIOD)
        k += 1
    t = k * PERIOD
    target = CTX.reference.value(t)
    slow = ctrl.step(meas(omega_td=target - 1.0, tau=5000.0), t)
    fast = ctrl.step(meas(omega_td=target + 5.0, tau=5000.0), t + PERIOD)
    assert slow == pytest.approx(min(1.2 * STATIC, 5000.0 + 2900 * 5.0 * 1.0), rel=1e-3)
    assert fast < 5000.0  # above the planned speed: less than the pipe torque


@pytest.mark.parametrize(
    ("params", "key"),
    [
        ({"disturbance_source": "oracle"}, "disturbance_source"),
        ({"break_mode": "hammer"}, "break_mode"),
        ({"break_torque_nm": -5.0}, "break_torque_nm"),
        ({"release_speed_rad_s": 0.0}, "release_speed_rad_s"),
        ({"release_hold_s": -0.1}, "release_hold_s"),
        ({"release_hold_s": float("nan")}, "release_hold_s"),
    ],
)
@pytest.mark.parametrize("name", ["stiff_pi", "ztorque_ff", "mid", "open_loop"])
def test_bad_switching_parameters_are_config_errors(name, params, key):
    with pytest.raises(ConfigError, match=key):
        controllers.create(name, {"disturbance_rejection": True, **params}, CTX)


def test_ztorque_keeps_d_hat_inside_and_mid_adds_it():
    for name, added in (("ztorque_ff", False), ("mid", True)):
        ctrl = controllers.create(name, {"disturbance_rejection": True}, CTX)
        assert (ctrl._disturbance_torque(1234.0, meas(), 0.0) == 1234.0) == added


def _break_then_release(ctrl):
    """Step ``ctrl`` through wait and mode 1; return the step index of the release."""
    k = 0
    while ctrl.mode is not Mode.BREAK:
        ctrl.step(meas(), k * PERIOD)
        k += 1
    for _ in range(20):
        ctrl.step(meas(omega_td=5.0, tau=9e3), k * PERIOD)
        k += 1
    return k


@pytest.mark.parametrize("hold_s", [0.25, 1.0])
def test_release_hold_keeps_the_kinetic_torque_for_its_duration_then_the_law(hold_s):
    ctrl = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "release_hold_s": hold_s}, CTX
    )
    k = _break_then_release(ctrl)
    released = k * PERIOD
    held = []
    while True:
        t = k * PERIOD
        # off the set-point: the PI alone would command something else
        u = ctrl.step(meas(omega_dh=10.0, omega_td=CTX.reference.value(t) - 0.5, tau=2e3), t)
        assert ctrl.mode is Mode.CANCEL
        if not ctrl.holding:
            break
        assert u == KINETIC
        assert ctrl.internals()["release_hold"] == 1.0
        held.append(t)
        k += 1
    # held from the release step for hold_s (to the step), then the PI with d̂ added,
    # its integral restarted at the end of the hold
    assert held[0] == released
    assert held[-1] - released == pytest.approx(hold_s - PERIOD, abs=PERIOD / 2)
    terms = ctrl.internals()
    assert terms["release_hold"] == 0.0
    expected = 10000.0 * 0.5 + 3000.0 * 0.5 * PERIOD + KINETIC
    assert u == pytest.approx(expected)


def test_release_hold_defaults_to_the_transport_time_for_the_recursive_law_only():
    recursive = controllers.create("recursive", {"disturbance_rejection": True}, CTX)
    assert recursive.release_hold_s == pytest.approx(CTX.string.total_transport_time_s)
    for name in ("stiff_pi", "softtorque", "ztorque", "ztorque_ff", "mid"):
        ctrl = controllers.create(name, {"disturbance_rejection": True}, CTX)
        assert ctrl.release_hold_s == 0.0, name
    off = controllers.create(
        "recursive", {"disturbance_rejection": True, "release_hold_s": 0.0}, CTX
    )
    assert off.release_hold_s == 0.0


def test_no_release_hold_on_a_frictionless_string():
    ctx = scenario_context("paper-a")
    ctrl = controllers.create(
        "stiff_pi", {"disturbance_rejection": True, "release_hold_s": 5.0}, ctx
    )
    for k in range(2500):
        ctrl.step(meas(), k * PERIOD)
        assert not ctrl.holding
    assert ctrl.mode is Mode.CANCEL
