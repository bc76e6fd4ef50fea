"""A lockstep run over the bus is the bus-free closed loop with the wire's rounding.

Each controller on paper-a over ``remote`` (plant, controller and orchestrator in three
processes, the relay in a fourth; the command-line case also over ``udp``, no relay)
against ``simulate(..., wire=True)``: the same rows to float precision, also with drive
dynamics (they are the plant's).  With 50 ms of command latency every applied torque is
the command of exactly five steps earlier.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import controllers
from bench.cli.main import main
from bench.config import load_scenario
from bench.recording.records import TOPICS
from bench.result import CSV_COLUMNS, EXTRA_COLUMNS
from bench.session.loop import simulate
from bench.session.options import RunOptions
from bench.session.orchestrator import run_scenario
from drivers.codec import Codec
from tests.bench.recording.helpers import read_log

DURATION_S = 25.0  # the ramp to 120 rpm starts at 20 s


@pytest.mark.parametrize("name", controllers.names())
def test_lockstep_run_gives_the_simulate_rows(name):
    scenario = load_scenario("paper-a", [f"controller={{name: {name}}}"])
    outcome = run_scenario(scenario, RunOptions(bus="remote", duration_s=DURATION_S, record=False))
    reference = simulate(scenario, DURATION_S, wire=True)
    got, want = np.array(outcome.result.rows()), np.array(reference.rows())
    assert outcome.status == "completed" and outcome.result.completed
    assert got.shape == want.shape == (round(DURATION_S / 0.01), len(CSV_COLUMNS + EXTRA_COLUMNS))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    for term, values in reference.internals.items():
        np.testing.assert_allclose(outcome.result.internals[term], values, rtol=1e-12, atol=1e-9)
    # The comparison can fail: the ideal loop is not the wire's (except open loop at rest).
    if name != "open_loop":
        ideal = simulate(scenario, DURATION_S)
        assert np.max(np.abs(ideal.omega_dh_rad_s - reference.omega_dh_rad_s)) > 1e-9
    assert outcome.faults["bench"] == {}
    bus = outcome.metrics["bus"]
    # a loaded machine may make the plant send a step again: the controller's answer to
    # the retry is expected, not a fault
    assert bus["faults_controller"] == 0 and bus["faults_plant"] == 0
    assert outcome.faults["plant"] == {} and outcome.faults["controller"] == {}


def test_a_lockstep_run_with_drive_dynamics_gives_the_simulate_rows():
    """The drive is inside the plant: over the bus the applied and the commanded torques
    are those of the bus-free loop, and the drive makes them differ."""
    scenario = load_scenario("paper-a", ["controller={name: ztorque}", "actuator.drive={}"])
    outcome = run_scenario(scenario, RunOptions(bus="remote", duration_s=DURATION_S, record=False))
    reference = simulate(scenario, DURATION_S, wire=True)
    assert outcome.status == "completed" and outcome.result.completed
    np.testing.assert_allclose(
        np.array(outcome.result.rows()), np.array(reference.rows()), rtol=1e-12, atol=1e-9
    )
    lag = np.abs(reference.tau_motor_nm - reference.tau_command_nm)
    assert lag.max() > 1.0  # the drive lags the command while the law drives


@pytest.mark.parametrize("bus", ["remote", "udp"])
def test_50_ms_latency_delays_every_command_by_exactly_five_steps(tmp_path, bus):
    out, csv = tmp_path / "log", tmp_path / "run.csv"
    code = main(
        ["run", "paper-a", "--bus", bus, "--duration", "25", "--latency-ms", "50",
         "--out", str(out), "--csv", str(csv), "--quiet"]
    )  # fmt: skip
    assert code == 0
    rows = np.genfromtxt(csv, delimiter=",", names=True)
    applied = rows["tau_motor_nm"]
    log = read_log(out / "run.mcap")
    assert log["metadata"]["drillbench.run"]["bus"].partition(":")[0] == bus
    # The commands as they went on the bus, by step (seq_echo is the step: 2500 < 2**16).
    # A busy machine makes the lockstep plant ask a step again, and the controller resends
    # that step's command: the same torque, once more on the bus.
    by_step: dict[int, list[float]] = {}
    sent = sorted(log["topics"][TOPICS["decoded"] + "TORQUE_CMD"], key=lambda e: e[0].log_time)
    for _, d in sent:
        by_step.setdefault(d.seq_echo, []).append(d.torque)
    assert sorted(by_step) == list(range(2500))
    assert all(len(set(torques)) == 1 for torques in by_step.values())
    commands = [by_step[k][0] for k in range(2500)]
    assert len(applied) == 2500
    assert np.all(applied[:5] == 0.0)
    np.testing.assert_array_equal(applied[5:], commands[:-5])
    assert max(abs(c) for c in commands) > 1000.0  # the controller was driving
    # The torques are on the wire's 0.1 N·m grid, as the plant decoded them.
    wire = Codec().spec("TORQUE_CMD").signals["torque"].resolution
    assert all(math.isclose(u / wire, round(u / wire), abs_tol=1e-6) for u in applied)
