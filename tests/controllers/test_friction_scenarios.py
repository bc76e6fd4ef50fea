"""Scenarios B and C (side-force friction): the switching-mode disturbance rejection.

With it, ``ztorque_ff`` and ``mid`` reach both plateaus with no stick-slip event after the
initial release (the recursive law: ``tests/controllers/test_recursive.py``); without it,
or with the stiff PI, the metrics are measurably worse.  Every law runs with its defaults
(the scenario-dependent choices are rules on the string and the friction, beside each
law) and MID in C with paper-c.yaml's own controller block (the paper low-pass filters
the control input in C); ztorque_ff and mid then predict the upgoing waves and absorb
them at the top (test_wave_predictor.py, test_mid_absorption.py).
"""

from __future__ import annotations

import pytest

from bench.config import load_scenario
from tests.controllers.helpers import closed_loop

TRACKERS = ("ztorque_ff", "mid")


def dr_params(scenario: str, name: str) -> tuple:
    """DR on, plus the scenario file's own block where it is this law's."""
    plain = load_scenario(scenario)
    own = dict(plain.controller_params) if plain.controller_name == name else {}
    return tuple(sorted({**own, "disturbance_rejection": True}.items()))


def summary(metrics) -> str:
    windows = [round(w["residual_osc_rpm"], 2) for w in metrics["windows"]]
    return (
        f"events={metrics['stick_slip_events']} residual/window={windows} "
        f"rmse={metrics['rmse_rpm']:.1f} rpm peak={metrics['peak_torque_nm']:.0f} N·m"
    )


@pytest.mark.parametrize("scenario", ["paper-b", "paper-c"])
@pytest.mark.parametrize("name", TRACKERS)
def test_no_stick_slip_after_the_initial_release(scenario, name):
    _, metrics = closed_loop(scenario, name, dr_params(scenario, name))
    assert metrics["stick_slip_events"] == 0, summary(metrics)
    assert metrics["peak_torque_nm"] <= 30000.0


@pytest.mark.parametrize("name", TRACKERS)
def test_b_residual_below_5_rpm_on_both_plateaus(name):
    _, metrics = closed_loop("paper-b", name, dr_params("paper-b", name))
    for window in metrics["windows"]:
        assert window["residual_osc_rpm"] < 5.0, summary(metrics)


@pytest.mark.parametrize("name", TRACKERS)
def test_c_residual_below_5_rpm(name):
    _, metrics = closed_loop("paper-c", name, dr_params("paper-c", name))
    for window in metrics["windows"]:
        assert window["residual_osc_rpm"] < 5.0, summary(metrics)


@pytest.mark.parametrize(
    ("name", "option"), [("ztorque_ff", "wave_prediction"), ("mid", "wave_absorption")]
)
def test_the_predicted_wave_at_least_halves_c_first_plateau_ring(name, option):
    """C: the rule turns the option on (a release on a string with friction; for MID, with
    its feedback low-passed by the file); forced off, the first plateau rings at least twice
    as much (test_wave_predictor.py, test_mid_absorption.py).  Since the cell coupling the
    plain ztorque_ff rings at 4.5 rpm there, inside C's 5 rpm, and 1.0 with the prediction."""
    from bench.session.build import build_controller

    params = dr_params("paper-c", name)
    inner = ", ".join(f"{k}: {str(v).lower()}" for k, v in (("name", name), *params))
    law = build_controller(load_scenario("paper-c", [f"controller={{{inner}}}"]))
    assert (law.predicting if name == "ztorque_ff" else law.absorbing) is True
    without = (*params, (option, False))
    _, with_it = closed_loop("paper-c", name, params)
    _, plain = closed_loop("paper-c", name, without)
    first = [m["windows"][0]["residual_osc_rpm"] for m in (with_it, plain)]
    assert first[0] < 5.0 and 2.0 * first[0] <= first[1], (summary(with_it), summary(plain))
    assert with_it["stick_slip_events"] == 0


@pytest.mark.parametrize("name", TRACKERS)
def test_a_known_loop_delay_in_the_lead_holds_c_at_20_ms(name):
    """C with 20 ms of command latency, behind an 8 Hz band (so that the lead still fits
    the collar's round trip with the delay in it): the prediction that does not know the
    delay rings on both plateaus; told ``loop_delay_s`` it holds."""
    latency = "link.command.latency_s=0.02"
    tuned = tuple({**dict(dr_params("paper-c", name)), "prediction_band_hz": 8}.items())
    blind = closed_loop("paper-c", name, tuned, latency)[1]
    told = closed_loop("paper-c", name, (*tuned, ("loop_delay_s", 0.02)), latency)[1]
    blind_rpm = max(w["residual_osc_rpm"] for w in blind["windows"])
    told_rpm = max(w["residual_osc_rpm"] for w in told["windows"])
    assert told_rpm < 5.0 <= blind_rpm, (summary(told), summary(blind))
    assert told["stick_slip_events"] == 0


def worse(candidate, reference) -> bool:
    """More stick-slip, or twice the worst residual, or 1.5x the tracking error."""
    return (
        candidate["stick_slip_events"] > reference["stick_slip_events"]
        or candidate["residual_osc_rpm"] >= 2.0 * reference["residual_osc_rpm"]
        or candidate["rmse_rpm"] >= 1.5 * reference["rmse_rpm"]
    )


@pytest.mark.parametrize("scenario", ["paper-b", "paper-c"])
@pytest.mark.parametrize("name", TRACKERS)
def test_without_rejection_or_with_the_stiff_pi_it_is_worse(scenario, name):
    _, with_dr = closed_loop(scenario, name, dr_params(scenario, name))
    rivals = {
        f"{name} without DR": closed_loop(scenario, name)[1],
        "stiff_pi": closed_loop(scenario, "stiff_pi")[1],
        "stiff_pi + DR": closed_loop(scenario, "stiff_pi", dr_params(scenario, "stiff_pi"))[1],
    }
    for label, metrics in rivals.items():
        assert worse(metrics, with_dr), f"{label}: {summary(metrics)} vs {summary(with_dr)}"
