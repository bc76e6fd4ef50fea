"""``mid`` as an output-feedback law: ω_DH from the boundary-state observer only."""

from __future__ import annotations

import pytest

from bench.errors import ConfigError
from controllers.mid import MID, MIDParams
from controllers.observer import DownholeObserver
from tests.controllers.helpers import scenario_context, scenario_run

NOISE_RAD_S = 0.001  # seeded, ≈ 0.01 rpm on ω_TD


def run(*overrides: str):
    return scenario_run("paper-a", "controller.name=mid", *overrides)


@pytest.mark.parametrize("noise", [0.0, NOISE_RAD_S])
def test_output_feedback_mid_tracks_scenario_a(noise):
    _, m = run("controller.output_feedback=true", f"controller.noise_rad_s={noise}")
    for w in m["windows"]:
        # achieved: 0.05 % and 0.0 rpm without noise; 0.57 % and 0.67 rpm with it
        assert w["overshoot_pct"] < 2.0, w
        assert w["residual_osc_rpm"] < (0.5 if noise == 0 else 1.5), w
        assert w["settling_time_s"] is not None and w["settling_time_s"] <= 3.0, w


def test_output_feedback_mid_uses_the_observer_and_needs_no_truth():
    ctx = scenario_context("paper-a")
    law = MID(MIDParams(output_feedback=True, noise_rad_s=NOISE_RAD_S), ctx)
    assert isinstance(law._source, DownholeObserver)
    assert law._source._noise == NOISE_RAD_S
    assert "omega_dh" not in law.requires and "disturbance" not in law.requires
    with pytest.raises(ConfigError, match="noise_rad_s"):
        MIDParams(noise_rad_s=-0.1)


def test_output_feedback_mid_with_the_truth_disturbance_keeps_the_truth_speed():
    # the truth d̂ removes its viscous part with ω_DH, so that source needs it as well
    ctx = scenario_context("paper-b")
    params = MIDParams(output_feedback=True, disturbance_rejection=True, disturbance_source="truth")
    law = MID(params, ctx)
    assert {"omega_dh", "disturbance"} <= law.requires
    model = MID(MIDParams(output_feedback=True, disturbance_rejection=True), ctx)
    assert "omega_dh" not in model.requires
