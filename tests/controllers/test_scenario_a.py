"""Scenario A (free string): the model-based laws track without ringing; the stiff PI rings."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.transfer import first_torsional_frequency_rad_s
from tests.controllers.helpers import RPM, closed_loop, scenario_context

TRACKERS = ("ztorque_ff", "mid")


@pytest.mark.parametrize("name", TRACKERS)
def test_tracks_the_reference_within_two_percent_overshoot(name):
    _, metrics = closed_loop("paper-a", name)
    for window in metrics["windows"]:
        assert window["overshoot_pct"] <= 2.0, window
        assert window["stick_slip_events"] == 0
    assert metrics["peak_torque_nm"] <= 30000.0


def test_stiff_pi_rings_at_the_torsional_mode_five_times_more_than_the_others():
    _, stiff = closed_loop("paper-a", "stiff_pi")
    others = {n: closed_loop("paper-a", n)[1]["residual_osc_rpm"] for n in TRACKERS}
    assert stiff["residual_osc_rpm"] > 0.5  # a visible, lightly damped oscillation
    for name, residual in others.items():
        assert stiff["residual_osc_rpm"] >= 5.0 * residual, (name, residual, stiff)


def test_the_stiff_pi_oscillation_is_the_first_torsional_mode():
    result, _ = closed_loop("paper-a", "stiff_pi")
    plateau = (result.t_s >= 35.0) & (result.t_s < 60.0)
    x = result.omega_dh_rad_s[plateau] * RPM
    x = (x - x.mean()) * np.hanning(len(x))
    spectrum = np.abs(np.fft.rfft(x, 16 * len(x)))
    freq = np.fft.rfftfreq(16 * len(x), result.period_s)
    peak_rad_s = 2 * np.pi * freq[np.argmax(spectrum[1:]) + 1]
    expected = first_torsional_frequency_rad_s(scenario_context("paper-a").string)
    # the VFD PI is not a perfectly fixed top, so the mode sits a little off the fixed-top
    # frequency; 10 % tells it from the next mode (about 3x higher)
    assert peak_rad_s == pytest.approx(expected, rel=0.10)
