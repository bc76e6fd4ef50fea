"""The real plant and controllers through the node adapters, in one and in two processes."""

from __future__ import annotations

import math
import time
import uuid

import can
import numpy as np
import pytest

from bench.config import load_scenario
from bench.session.build import build_controller, build_plant
from bench.session.controller_node import controller_node, open_controller_port
from bench.session.loop import simulate
from bench.session.plant_node import (
    config_from_scenario,
    open_plant_port,
    plant_node,
)
from drivers.codec import Codec
from drivers.impairments import LinkImpairments, PathImpairment
from drivers.runtime import run_in_process
from tests.drivers.fake_nodes import START_TIMEOUT_S, bench


def _in_process(scenario, duration_s, link=None):
    channel = f"real-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    records, seen = [], []
    try:
        pport = open_plant_port(buses[0], clock="lockstep", link=link)
        cport = open_controller_port(buses[1], clock="lockstep", link=link)
        steps = round(duration_s / scenario.control_period_s)
        cfg = config_from_scenario(scenario, steps=steps, start="now")
        loops = [
            plant_node(pport, build_plant(scenario), cfg, on_step=records.append),
            controller_node(cport, build_controller(scenario), on_step=lambda m, u: seen.append(u)),
        ]
        run_in_process(loops)
    finally:
        for bus in buses:
            bus.shutdown()
    return records, seen


def test_lockstep_over_the_bus_follows_the_bus_free_simulation():
    scenario = load_scenario("paper-a")
    records, _ = _in_process(scenario, 20.0)
    reference = simulate(scenario, duration_s=20.0)
    omega = np.array([r.output.omega_dh_rad_s for r in records])
    torque = np.array([r.torque_nm for r in records])
    assert len(records) == len(reference)
    # Only the wire's resolution (0.001 rad/s, 0.1 N·m) separates the two closed loops.
    assert np.max(np.abs(omega - reference.omega_dh_rad_s)) < 0.01
    assert np.max(np.abs(torque - reference.tau_motor_nm)) < 0.01 * np.max(np.abs(torque)) + 20


def test_lockstep_with_latency_applies_each_command_exactly_five_steps_later():
    scenario = load_scenario("paper-a")
    link = LinkImpairments(command=PathImpairment(latency_s=0.05))
    records, sent = _in_process(scenario, 5.0, link)
    applied = [r.torque_nm for r in records]
    wire = Codec()
    on_wire = [wire.wire_values("TORQUE_CMD", {"torque": u, "seq_echo": 0, "mode": 1,
                                                "alive": 0})["torque"] for u in sent]  # fmt: skip
    assert applied[:5] == [0.0] * 5
    assert applied[5:] == on_wire[: len(applied) - 5]


# Over remote only: the vcan variant of the watchdog test (fake plant, test_two_process)
# runs in the CI VM, where starting the real plant and controller takes most of a minute.
@pytest.mark.parametrize("bus", ["remote"])
def test_watchdog_with_the_real_plant_and_controller(bus):
    watchdog, period = 0.1, 0.01
    plant_cfg = {"period_s": period, "steps": 400, "clock": "realtime", "watchdog_s": watchdog}
    ctrl_cfg = {"period_s": period, "clock": "realtime", "handshake_timeout_s": 20.0}
    with bench(bus, clock="realtime") as b:
        spin_up = ["reference=[{at_s: 0, to_rpm: 60, ramp_s: 0.5}]"]  # torque from the start
        plant = b.spawn("plant", role="plant", config=plant_cfg, scenario="paper-a")
        ctrl = b.spawn(
            "controller", role="controller", config=ctrl_cfg, scenario="paper-a", overrides=spin_up
        )
        b.supervisor.wait_ready(timeout_s=START_TIMEOUT_S)
        b.supervisor.start()
        b.wait_frames(lambda f: f.name == "TORQUE_CMD", count=100)
        ctrl.kill()
        killed_ns = time.monotonic_ns()
        p = plant.result(120.0)
    assert p["ok"], p.get("trace")
    records = p["records"]
    # From the last tick the stiff PI drove (under load its commands can lapse before the
    # kill too, and the watchdog then rightly trips there; the same checks hold).
    good = [i for i, r in enumerate(records) if r[3] < killed_ns and abs(r[1]) > 1.0 and not r[2]]
    assert good, "the stiff PI never drove the plant"
    after = records[good[-1] + 1 :]
    zero = next(i for i, r in enumerate(after) if r[1] == 0.0)
    _, _, tripped, _decided_ns, last_rx_ns, deadline_ns = after[zero]
    assert tripped
    # Zero at the first tick whose deadline is past the watchdog after the last valid
    # command, not before (the tick before was within it; a tick the loaded plant skipped
    # moves the trip, not the rule).  How late ticks run is `drillbench perf realtime`'s.
    prev_deadline_ns = (after[zero - 1] if zero else records[good[-1]])[5]
    assert deadline_ns - last_rx_ns > watchdog * 1e9
    assert prev_deadline_ns - last_rx_ns <= watchdog * 1e9
    assert all(r[1] == 0.0 and r[2] for r in after[zero:])  # and it stays tripped
    assert all(math.isfinite(r[1]) for r in records)
