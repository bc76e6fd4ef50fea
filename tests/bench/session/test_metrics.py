"""The run metrics against signals whose answers are known by construction."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from bench.cli.main import main
from bench.result import RunResult
from bench.session.metrics import REQUIRED_KEYS, compute_metrics, stick_slip_times
from controllers.reference import ReferenceSchedule, ReferenceStep

RAD = 2 * math.pi / 60  # rad/s per rpm


def result_for(
    t: np.ndarray, w_dh_rpm: np.ndarray, reference: ReferenceSchedule, tau: np.ndarray | None = None
) -> RunResult:
    n = len(t)
    ref = reference.values(t)
    zeros = np.zeros(n)
    return RunResult(
        "synthetic",
        "none",
        float(t[1] - t[0]),
        t,
        ref,
        ref,
        w_dh_rpm * RAD,
        zeros,
        zeros if tau is None else tau,  # applied
        zeros if tau is None else tau,  # commanded
        zeros,
        zeros,
        np.full(n, 1000, dtype=np.int64),
    )


def test_overshoot_settling_and_residual_oscillation_of_a_known_signal():
    reference = ReferenceSchedule([ReferenceStep(10, 100 * RAD, 5), ReferenceStep(60, 50 * RAD, 5)])
    t = np.arange(0, 100, 0.01)
    w = reference.values(t) / RAD
    # first window: a 12 rpm overshoot bump at t = 16 s, decaying out by t = 22 s,
    # then a 0.8 rpm p-p ripple over the window's last 10 s
    bump = 12 * np.exp(-(((t - 16) / 1.5) ** 2)) * (t < 22)
    ripple = 0.4 * np.sin(2 * math.pi * 0.5 * t) * ((t >= 50) & (t < 60))
    w = w + bump + ripple
    m = compute_metrics(result_for(t, w, reference), reference)
    first, second = m["windows"]
    assert first["overshoot_pct"] == pytest.approx(12.0, rel=1e-3)
    assert first["residual_osc_rpm"] == pytest.approx(0.8, rel=1e-3)
    # leaves the ±5 rpm band for good when the bump falls below 5 rpm after its peak
    t_out = 16 + 1.5 * math.sqrt(math.log(12 / 5))
    assert first["settling_time_s"] == pytest.approx(t_out - 15, abs=0.02)
    assert second["overshoot_pct"] == 0.0
    assert second["settling_time_s"] == 0.0
    assert m["overshoot_pct"] == pytest.approx(12.0, rel=1e-3)
    assert m["rmse_rpm"] > 0
    for key in REQUIRED_KEYS:
        assert key in m


def test_a_window_that_never_settles_is_reported_as_never():
    reference = ReferenceSchedule([ReferenceStep(0, 60 * RAD, 2)])
    t = np.arange(0, 30, 0.01)
    w = reference.values(t) / RAD + 10 * np.sin(2 * math.pi * t)
    m = compute_metrics(result_for(t, w, reference), reference)
    assert m["settling_time_s"] is None
    assert m["residual_osc_rpm"] == pytest.approx(20.0, rel=1e-3)


def test_stick_slip_events_count_falls_below_1_rpm_after_exceeding_5_rpm():
    t = np.arange(0, 10, 0.01)
    w = np.zeros_like(t)
    for start in (1, 3, 5, 7):  # four slips, each followed by a stick
        w[(t > start) & (t < start + 1)] = 80
    ref = np.full_like(t, 30.0)
    ref[t > 6.5] = 0.0  # the last stick happens with the reference off: not counted
    assert stick_slip_times(t, w, ref) == pytest.approx([2.0, 4.0, 6.0], abs=0.011)


def test_torque_figures():
    reference = ReferenceSchedule([ReferenceStep(0, 10 * RAD, 1)])
    t = np.arange(0, 10, 0.01)
    tau = 1000 * np.sin(2 * math.pi * t)
    tau[500] = -5000
    m = compute_metrics(result_for(t, reference.values(t) / RAD, reference, tau), reference)
    assert m["peak_torque_nm"] == 5000
    assert m["rms_torque_nm"] == pytest.approx(math.sqrt(np.mean(tau**2)))


def test_torque_effort_of_a_known_signal():
    """A 5 Hz, 1 kN·m sine on a 10 kN·m mean, and the last 2 s of 20 s at a 12 kN·m limit."""
    reference = ReferenceSchedule([ReferenceStep(0, 60 * RAD, 2)])
    dt, f = 0.01, 5.0
    t = np.arange(0, 20, dt)
    tau = 10e3 + 1e3 * np.sin(2 * math.pi * f * t)
    tau[t >= 18] = 12e3
    m = compute_metrics(
        result_for(t, reference.values(t) / RAD, reference, tau), reference, torque_limit_nm=12e3
    )
    assert m["torque_limit_fraction"] == pytest.approx(0.1, abs=1e-9)
    # step to step the sine moves by 2·A·sin(π f dt)·|cos(·)|: RMS A·2 sin(π f dt)/(dt √2)
    sine = np.diff(tau[t < 18]) / dt
    jumps = np.diff(tau[(t >= 17.99)]) / dt  # the step onto the limit, then nothing
    expected = math.sqrt((np.sum(sine**2) + np.sum(jumps**2)) / (len(t) - 1))
    assert m["torque_rate_rms_nm_s"] == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(
        1e3 * 2 * math.sin(math.pi * f * dt) / dt / math.sqrt(2), rel=0.05
    )
    # the plateau window's last 10 s (8-18 s sine, then the step): a 4th-order zero-phase
    # gain 1/(1 + (1/5)^4) on the sine, and the 2 kN·m step's high-passed overshoot on top
    window = m["windows"][0]
    assert window["torque_hf_pp_nm"] == m["torque_hf_pp_nm"]
    quiet = compute_metrics(
        result_for(t[t < 17], reference.values(t[t < 17]) / RAD, reference, tau[t < 17]),
        reference,
    )
    assert quiet["torque_hf_pp_nm"] == pytest.approx(2e3 / (1 + (1 / f) ** 4), rel=0.01)
    assert quiet["torque_limit_fraction"] is None  # no limit given


def test_a_constant_torque_has_no_effort():
    reference = ReferenceSchedule([ReferenceStep(0, 60 * RAD, 2)])
    t = np.arange(0, 30, 0.01)
    m = compute_metrics(
        result_for(t, reference.values(t) / RAD, reference, np.full(len(t), 5e3)),
        reference,
        torque_limit_nm=30e3,
    )
    assert m["torque_rate_rms_nm_s"] == 0.0
    assert m["torque_hf_pp_nm"] == pytest.approx(0.0, abs=1e-6)
    assert m["torque_limit_fraction"] == 0.0


def test_the_residual_of_a_run_cut_short_leaves_the_ramp_out():
    """A record that ends 5 s after a 10 s ramp: the residual is the plateau's 5 s; one that
    ends inside the ramp has no plateau to judge."""
    reference = ReferenceSchedule([ReferenceStep(20, 120 * RAD, 10)])
    t = np.arange(0, 35, 0.01)
    ripple = 0.5 * np.sin(2 * math.pi * 0.7 * t) * (t >= 30)
    m = compute_metrics(result_for(t, reference.values(t) / RAD + ripple, reference), reference)
    assert m["residual_osc_rpm"] == pytest.approx(1.0, rel=1e-3)
    cut = t < 27
    short = compute_metrics(
        result_for(t[cut], reference.values(t[cut]) / RAD, reference), reference
    )
    assert short["residual_osc_rpm"] is None
    assert short["windows"][0]["residual_osc_rpm"] is None


def test_simulate_cut_short_reports_the_plateau_not_the_ramp(tmp_path):
    """The user's path: ``drillbench simulate paper-a --controller stiff_pi --duration 35``
    (the 20-30 s ramp, then 5 s of plateau): the residual is the plateau's peak-to-peak
    read back from the CSV, not the ramp's 60 rpm."""
    metrics_path, csv_path = tmp_path / "m.json", tmp_path / "run.csv"
    argv = ["simulate", "paper-a", "--controller", "stiff_pi", "--duration", "35", "--quiet"]
    assert main([*argv, "--metrics", str(metrics_path), "--csv", str(csv_path)]) == 0
    metrics = json.loads(metrics_path.read_text())
    with csv_path.open() as fh:
        rows = [(float(r["t_s"]), float(r["omega_dh_rpm"])) for r in csv.DictReader(fh)]
    plateau = [w for t, w in rows if t >= 30.0 - 1e-9]
    assert metrics["residual_osc_rpm"] == pytest.approx(max(plateau) - min(plateau), rel=1e-9)
    assert metrics["residual_osc_rpm"] < 15.0
    assert metrics["torque_limit_fraction"] == 0.0


def test_a_bit_that_never_turns_has_no_oscillation_but_the_whole_plateau_as_offset():
    """The verdict's hole a stuck bit fell through: no stick-slip event, no residual, but
    the plateau missed by its whole speed."""
    reference = ReferenceSchedule([ReferenceStep(10, 80 * RAD, 5), ReferenceStep(50, 120 * RAD, 5)])
    t = np.arange(0, 90, 0.01)
    stuck = compute_metrics(result_for(t, np.zeros_like(t), reference), reference)
    assert stuck["stick_slip_events"] == 0
    assert stuck["residual_osc_rpm"] == 0.0
    assert [w["plateau_offset_rpm"] for w in stuck["windows"]] == [80.0, 120.0]
    assert stuck["plateau_offset_rpm"] == 120.0


def test_the_plateau_offset_is_the_mean_error_over_the_judged_stretch():
    """A 3 rpm offset plus a ripple whose mean over the last 10 s is known."""
    reference = ReferenceSchedule([ReferenceStep(10, 100 * RAD, 5)])
    t = np.arange(0, 60, 0.01)
    ripple = 2.0 * np.sin(2 * math.pi * 0.5 * t)  # whole periods over the last 10 s: mean 0
    w = reference.values(t) / RAD - 3.0 + ripple
    m = compute_metrics(result_for(t, w, reference), reference)
    tail = t >= t[-1] - 10.0
    expected = abs(float(np.mean(w[tail])) - 100.0)  # the stretch's mean, computed here
    assert m["plateau_offset_rpm"] == pytest.approx(expected, rel=1e-12)
    assert m["plateau_offset_rpm"] == pytest.approx(3.0, abs=0.01)


def test_simulate_reports_the_plateau_offset_read_back_from_its_csv(tmp_path):
    """The user's path: ``drillbench simulate paper-a`` writes the offset its CSV gives."""
    metrics_path, csv_path = tmp_path / "m.json", tmp_path / "run.csv"
    argv = ["simulate", "paper-a", "--controller", "stiff_pi", "--duration", "45", "--quiet"]
    assert main([*argv, "--metrics", str(metrics_path), "--csv", str(csv_path)]) == 0
    metrics = json.loads(metrics_path.read_text())
    with csv_path.open() as fh:
        rows = [
            (float(r["t_s"]), float(r["omega_dh_rpm"]), float(r["omega_ref_rpm"]))
            for r in csv.DictReader(fh)
        ]
    end = rows[-1][0]
    tail = [(w, r) for t, w, r in rows if t >= end - 10.0 - 1e-9]
    mean = sum(w for w, _ in tail) / len(tail)
    assert metrics["plateau_offset_rpm"] == pytest.approx(abs(mean - tail[-1][1]), abs=1e-6)
