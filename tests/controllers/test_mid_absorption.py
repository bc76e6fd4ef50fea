"""MID's wave absorption: the reflection it realises, the plant it leaves MID below its
band, its limits, and the closed loop it is for (scenario C's first plateau)."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

import controllers
from bench.errors import ConfigError
from controllers.base import Measurement
from controllers.mid import MAX_ANGLE_LAG_RAD, MIDParams, WaveAbsorber
from tests.controllers.helpers import RPM, closed_loop, scenario_context, top_reflection_script

AMPLITUDE_RAD_S = 0.1


class ExactFuture:
    """The absorber alone (no law torque) with the incident wave's exact future.

    On the semi-infinite pipe of ``scripts/top_reflection.py`` the incident wave is the
    sinusoid it injects, so β(k + L) is known: this isolates the absorber's realisation
    (band, speed loop, hold) from the predictor, which is checked against the plant in
    ``test_wave_predictor.py``.
    """

    def __init__(self, context, gain: float, frequency_hz: float) -> None:
        params = MIDParams(wave_absorption=True, absorption_gain=gain)
        self.absorber = WaveAbsorber(context, params, switching=False)
        wave = self.absorber.wave
        lead_s = wave.lead_steps * context.period_s
        omega = 2 * math.pi * frequency_hz
        self._t_s = 0.0

        def exact(weight: float) -> float:
            if weight == 0:
                return 0.0
            now = AMPLITUDE_RAD_S * math.sin(omega * self._t_s)
            return AMPLITUDE_RAD_S * math.sin(omega * (self._t_s + lead_s)) - now

        wave.increment = exact

    def step(self, meas: Measurement, t_s: float) -> float:
        self._t_s = t_s
        return self.absorber.step(meas, t_s, 0.0, 0.0)


@pytest.fixture(scope="module")
def pipe():
    context = scenario_context("paper-a")  # frictionless: the absorber runs from the start
    string = context.string
    return context, string.sections[0].impedance_nms, string.top_drive_inertia_kgm2


def band_response(frequency_hz: float, lead_s: float, period_s: float) -> complex:
    """G(f) of the ideal absorber: the first-order high-pass at 0.7 Hz times the analog
    4th-order Butterworth at 6 Hz, advanced by the lead, delayed by half a period (hold)."""
    s = 2j * math.pi * frequency_hz
    poles = [cmath.exp(1j * math.pi * (2 * n + 5) / 8) for n in range(4)]  # unit Butterworth
    butterworth = 1.0 / math.prod(s / (2 * math.pi * 6.0) - p for p in poles)
    highpass = s / (s + 2 * math.pi * 0.7)
    return highpass * butterworth * cmath.exp(s * (lead_s - 0.5 * period_s))


@pytest.mark.parametrize("gain", [0.3, 1.0])
@pytest.mark.parametrize("frequency_hz", [1.0, 2.0, 3.0])
def test_in_its_band_the_drive_reflects_like_an_impedance(pipe, gain, frequency_hz):
    """R = 2·k/(1+k)·G − 1 with G the band's response: −(1−k)/(1+k) where G ≈ 1, the
    law ZTorque realises, from a drive that is otherwise the bare inertia (|R| = 1)."""
    context, zeta, inertia = pipe
    reflection = top_reflection_script().reflection
    probe = ExactFuture(context, gain, frequency_hz)
    lead_s = probe.absorber.wave.lead_steps * context.period_s
    r = reflection(lambda: ExactFuture(context, gain, frequency_hz), frequency_hz, zeta,
                   inertia, context.period_s, AMPLITUDE_RAD_S)  # fmt: skip
    expected = 2 * gain / (1 + gain) * band_response(frequency_hz, lead_s, context.period_s) - 1
    # what is left: the speed loop's lag (ω_bw = 50 rad/s) and ω_v's own response to β
    # through τ_TD (ζ/|jωI + ζ| = 0.03 at 1 Hz): 0.02-0.05 here
    assert abs(r - expected) < 0.06, (r, expected)
    assert abs(r) < 0.8  # far from the bare inertia's |R| = 1


def test_below_its_band_the_drive_is_the_bare_inertia(pipe):
    """At 0.05 Hz (the high-pass passes 7 %) R is the free inertia's (ζ − jωI)/(ζ + jωI):
    the plant MID's roots were placed for."""
    context, zeta, inertia = pipe
    reflection = top_reflection_script().reflection
    frequency_hz = 0.05
    r = reflection(lambda: ExactFuture(context, 1.0, frequency_hz), frequency_hz, zeta,
                   inertia, context.period_s, AMPLITUDE_RAD_S)  # fmt: skip
    jw_i = 1j * 2 * math.pi * frequency_hz * inertia
    free = (zeta - jw_i) / (zeta + jw_i)
    assert abs(r - free) < 0.1, (r, free)
    assert abs(r) > 0.9  # far from what k = 1 does in the band (R = 0)


def test_a_drive_that_cannot_follow_winds_its_integral_up_to_the_bound_only(pipe):
    """A stalled drive (ω_TD = 0 while the law's torque spins the bare inertia up): the
    integral, the drive's angle behind ω_v, stops at MAX_ANGLE_LAG_RAD and the torque
    is then P and I on that error, nothing more."""
    context, _, inertia = pipe
    absorber = WaveAbsorber(context, MIDParams(wave_absorption=True), switching=False)
    absorber.wave.increment = lambda weight: 0.0  # no incident wave: B stays 0
    stalled = Measurement(0.0, 0.0, 0.0, 0.0, 0.0)
    law_nm, h = 10_000.0, context.period_s
    torques = [absorber.step(stalled, k * h, law_nm, 0.0) for k in range(3000)]
    assert absorber._integral_rad == MAX_ANGLE_LAG_RAD
    # ω_v has run on open-loop since the blend began: the torque is kp·Δω + ki·bound
    gap = absorber._omega_v_rad_s - law_nm * h / inertia  # ω_v before the last step
    kp, ki = inertia * 50.0, inertia * 50.0**2 / 10
    assert torques[-1] == pytest.approx(kp * gap + ki * MAX_ANGLE_LAG_RAD, rel=1e-9)


def test_it_refuses_what_it_cannot_do():
    context = scenario_context("paper-c")
    with pytest.raises(ConfigError, match=r"wave_absorption.*disturbance_rejection: true"):
        controllers.create("mid", {"wave_absorption": True}, context)
    with pytest.raises(ConfigError, match="prediction_band_hz=3"):
        controllers.create("mid", {"wave_absorption": True, "disturbance_rejection": True,
                                   "prediction_band_hz": 3}, context)  # fmt: skip
    with pytest.raises(ConfigError, match=r"absorption_highpass_hz=7.*prediction_band_hz=6"):
        controllers.create("mid", {"absorption_highpass_hz": 7}, context)
    with pytest.raises(ConfigError, match="absorption_gain must be > 0"):
        controllers.create("mid", {"absorption_gain": 0}, context)


def test_the_planned_waves_are_not_absorbed():
    """A (no friction, absorber from the start): the feedforward launches waves on purpose;
    absorbing them would bend the tracking (2.96 rpm off during the ramps when the
    absorber did not subtract the plan's β); MID's tracking stays what it was."""
    plain, plain_metrics = closed_loop("paper-a", "mid")
    run, metrics = closed_loop("paper-a", "mid", (("wave_absorption", True),))
    assert np.abs(run.internals["absorption_nm"]).max() > 0.0  # it did run
    gap_rpm = np.abs(run.omega_dh_rad_s - plain.omega_dh_rad_s).max() * RPM
    assert gap_rpm < 0.3, gap_rpm
    assert metrics["rmse_rpm"] < plain_metrics["rmse_rpm"] + 0.05, (metrics, plain_metrics)


def test_a_long_frictionless_run_stays_quiet():
    """300 s of A: a mode the absorber fed (|R| > 1 somewhere) would grow from rounding
    noise; the torque settles instead (0.012 / 0.004 / 0.0 N·m peak-to-peak over
    100-150 / 150-200 / 250-300 s)."""
    run, _ = closed_loop("paper-a", "mid", (("wave_absorption", True),), "duration_s=300")
    t, u = run.t_s, run.tau_motor_nm
    late = [np.ptp(u[(t >= a) & (t < a + 50)]) for a in (100, 150, 250)]
    assert late[2] <= late[1] <= late[0] + 1e-3 and late[2] < 0.01, late
