"""End to end between two processes: plant and controller nodes on one bus.

Over python-can-remote (the bench starts the loopback server), over the ``udp`` bus (no
relay) and, marked ``vcan``,
over a real SocketCAN vcan0.  The fake nodes (``fake_nodes.py``) make every torque
name the step that produced it, so the plant's records show the latency, the drops and
the quantisation the link applied.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import pytest

from drivers.impairments import LinkImpairments, PathImpairment
from tests.drivers.fake_nodes import (
    START_TIMEOUT_S,
    bench,
    fake_omega,
)

BUSES = ["remote", "udp", pytest.param("socketcan:vcan0", marks=pytest.mark.vcan)]
PERIOD = 0.01
RESULT_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Pace:
    """Realtime settings per bus.  The vcan variants run in CI inside a software-emulated
    VM where Python is about 20 times slower: the same checks at a tenth of the rate."""

    period_s: float
    steps: int
    latency_s: float
    watchdog_s: float


PACE = {
    "remote": Pace(period_s=0.01, steps=300, latency_s=0.05, watchdog_s=0.1),
    "udp": Pace(period_s=0.01, steps=300, latency_s=0.05, watchdog_s=0.1),
    "socketcan:vcan0": Pace(period_s=0.1, steps=60, latency_s=0.3, watchdog_s=0.5),
}


def _run_lockstep(
    bus, link, steps, law="ramp", plant_paths=("command",), ctrl_paths=("measurement",)
):
    plant_cfg = {
        "period_s": PERIOD,
        "steps": steps,
        "clock": "lockstep",
        "handshake_timeout_s": 20.0,
    }
    ctrl_cfg = {"period_s": PERIOD, "clock": "lockstep", "handshake_timeout_s": 20.0}
    return _run_pair(
        bus,
        "lockstep",
        {"config": plant_cfg, "link": link, "paths": plant_paths},
        {"config": ctrl_cfg, "law": law, "link": link, "paths": ctrl_paths},
    )


def _run_pair(bus, clock, plant_job, ctrl_job):
    """Run a plant and a controller node (``spawn`` arguments) to the end; both results."""
    with bench(bus, clock=clock) as b:
        plant = b.spawn("plant", role="plant", **plant_job)
        ctrl = b.spawn("controller", role="controller", **ctrl_job)
        b.supervisor.wait_ready(timeout_s=START_TIMEOUT_S)
        b.supervisor.start()
        p = plant.result(RESULT_TIMEOUT_S)
        c = ctrl.result(RESULT_TIMEOUT_S)
    assert p["ok"], p.get("trace")
    assert c["ok"], c.get("trace")
    return p, c


@pytest.mark.parametrize("bus", BUSES)
def test_lockstep_latency_and_quantisation_are_exact(bus):
    # command: 50 ms at a 10 ms period is exactly 5 steps, torque on a 5 N·m grid;
    # measurement: 20 ms (2 steps), speeds on a 0.01 rad/s grid.
    link = LinkImpairments(
        command=PathImpairment(latency_s=0.05, torque_lsb_nm=5.0),
        measurement=PathImpairment(latency_s=0.02, speed_lsb_rad_s=0.01),
        seed=3,
    )
    steps = 400 if bus == "remote" else 150
    p, c = _run_lockstep(bus, link, steps, law="ramp_offset")
    records = p["records"]
    assert [r[0] for r in records] == list(range(steps))
    # A retry under load (no answer within retry_s) makes the controller answer twice:
    # the plant expects the second answer; no fault at all.
    assert p["faults"] == {} and c["faults"] == {}
    for step, torque, *_ in records:
        assert torque / 5.0 == round(torque / 5.0), f"step {step}: {torque} not on the 5 N·m grid"
        if step < 5:
            assert torque == 0.0  # nothing released yet: the command path holds zero
        else:
            origin = step - 5  # law: 10·k + 3.3, on the 5 N·m grid: 10·k + 5
            assert torque == pytest.approx(10.0 * origin + 5.0, abs=1e-9), step
    for step, omega, _, _ in c["seen"]:
        origin = max(step - 2, 0)  # before the first release the path holds sample 0
        expected = 0.01 * round(round(fake_omega(origin), 3) / 0.01)
        assert omega == pytest.approx(expected, abs=1e-9), step
        assert abs(omega / 0.01 - round(omega / 0.01)) < 1e-6


# The link runs in the nodes, whatever the transport: statistics need no vcan variant.
@pytest.mark.parametrize("bus", ["remote"])
def test_lockstep_drop_rate_within_statistical_bounds(bus):
    p_drop, steps = 0.2, 2000
    link = LinkImpairments(command=PathImpairment(drop_probability=p_drop), seed=11)
    p, _ = _run_lockstep(bus, link, steps)
    # A dropped command leaves the previous one held, so step k applies 10·k or less.
    held = [r for r in p["records"] if r[1] != pytest.approx(10.0 * r[0])]
    assert all(r[1] < 10.0 * r[0] for r in held)
    dropped = len(held)
    sigma = math.sqrt(steps * p_drop * (1 - p_drop))
    assert abs(dropped - steps * p_drop) < 4.5 * sigma, dropped
    assert dropped == p["link"]["TORQUE_CMD"]["dropped"]


@pytest.mark.parametrize("bus", BUSES)
def test_realtime_latency_is_the_configured_one_within_one_period(bus):
    pace = PACE[bus]
    period, latency, steps = pace.period_s, pace.latency_s, pace.steps
    link = LinkImpairments(command=PathImpairment(latency_s=latency))
    plant_cfg = {"period_s": period, "steps": steps, "clock": "realtime", "watchdog_s": 5 * latency}
    ctrl_cfg = {"period_s": period, "clock": "realtime", "handshake_timeout_s": 20.0}
    p, _ = _run_pair(
        bus,
        "realtime",
        {"config": plant_cfg, "link": link, "paths": ["command"]},
        {"config": ctrl_cfg, "law": "ramp"},
    )
    # The torque applied over step j came from the measurement of step torque/10.
    lags = [(r[0] - r[1] / 10.0) * period for r in p["records"] if r[1] > 0]
    assert len(lags) > steps // 2
    # The link holds every command its latency, never less, and adds nothing: the best
    # step is the latency to within the period the plant samples it at.  How late the
    # others come is the scheduler's (the median was 80 ms against 50 at load 9 with two
    # CPU burners): that is the realtime benchmark's (`drillbench perf`), not a test's.
    assert latency - 1e-9 <= min(lags) <= latency + period + 1e-9, min(lags)


@pytest.mark.parametrize("bus", BUSES)
def test_watchdog_zeroes_torque_when_the_controller_dies_and_recovers(bus):
    pace = PACE[bus]
    period, watchdog = pace.period_s, pace.watchdog_s
    # the plant runs until STOP: however long the second controller takes to start
    plant_cfg = {"period_s": period, "steps": None, "clock": "realtime", "watchdog_s": watchdog}
    ctrl_cfg = {"period_s": period, "clock": "realtime", "handshake_timeout_s": 20.0}

    def meas(tripped):
        return lambda f: f.name == "PLANT_MEAS" and f.values["watchdog_tripped"] == tripped

    with bench(bus, clock="realtime") as b:
        plant = b.spawn("plant", role="plant", config=plant_cfg)
        first = b.spawn("controller", role="controller", config=ctrl_cfg, law="constant")
        b.supervisor.wait_ready(timeout_s=START_TIMEOUT_S)
        b.supervisor.start()
        b.wait_frames(lambda f: f.name == "TORQUE_CMD", count=20, timeout_s=START_TIMEOUT_S)
        first.kill()
        killed_ns = time.monotonic_ns()
        b.wait_frames(meas(1), timeout_s=START_TIMEOUT_S)
        # A new controller: valid commands return, the watchdog clears.
        b.spawn("controller2", role="controller", config=ctrl_cfg, law="constant")
        b.wait_frames(meas(0), timeout_s=START_TIMEOUT_S)
        b.wait_frames(meas(0), count=10, timeout_s=START_TIMEOUT_S)
        b.supervisor.stop()
        p = plant.result(RESULT_TIMEOUT_S)
    assert p["ok"], p.get("trace")
    records = p["records"]
    # From the last tick the first controller drove (on a loaded machine its commands can
    # lapse before the kill too, and then the watchdog rightly trips there: the same checks
    # hold for that trip).
    good = [i for i, r in enumerate(records) if r[3] < killed_ns and r[1] == 1000.0 and not r[2]]
    assert good, "the first controller never drove the plant"
    after = records[good[-1] + 1 :]
    zero = next(i for i, r in enumerate(after) if r[1] == 0.0)
    _, _, tripped, _decided_ns, last_rx_ns, deadline_ns = after[zero]
    assert tripped
    # The torque went to zero at the first tick whose deadline was past the watchdog after
    # the last valid command, and not before: the tick before it was still within it.
    # (How late a tick ran is the realtime benchmark's, not this test's.)
    prev_deadline_ns = (after[zero - 1] if zero else records[good[-1]])[5]
    assert deadline_ns - last_rx_ns > watchdog * 1e9
    assert prev_deadline_ns - last_rx_ns <= watchdog * 1e9
    # Zero until valid commands return, then the torque again, watchdog cleared.  On an
    # overloaded machine the new controller can lapse too (a second trip, seen in the VM at
    # load 10): then the torque is zero again, for as long as the watchdog is tripped.
    tail = after[zero:]
    assert any(not r[2] for r in tail), "the watchdog never cleared"
    assert all(r[1] == (0.0 if r[2] else 1000.0) for r in tail)
    assert p["trips"] >= 1


@pytest.mark.parametrize("bus", ["remote"])
def test_realtime_paths_slower_than_sixteen_periods_keep_every_step_straight(bus):
    """20 periods each way: beyond PLANT_MEAS.seq's wrap.  The controller finds its first
    measurement's step by the CRC over it, the plant reads the step a command answers
    from its 16-bit echo; no frame is taken for another step."""
    period, latency, steps = 0.01, 0.2, 300
    link = LinkImpairments(
        command=PathImpairment(latency_s=latency), measurement=PathImpairment(latency_s=latency)
    )
    plant_cfg = {"period_s": period, "steps": steps, "clock": "realtime", "watchdog_s": 1.0}
    ctrl_cfg = {"period_s": period, "clock": "realtime", "handshake_timeout_s": 20.0}
    p, c = _run_pair(
        bus,
        "realtime",
        {"config": plant_cfg, "link": link, "paths": ["command"]},
        {"config": ctrl_cfg, "law": "ramp", "link": link, "paths": ["measurement"]},
    )
    # The fake plant's speed names its step (1.234 wire counts per step, so a wrong step
    # is more than half a count off).
    wrong = [(s, w) for s, w, _, _ in c["seen"] if abs(w - fake_omega(s)) > 0.0005 + 1e-9]
    assert c["seen"] and not wrong, wrong[:5]
    assert not {"crc", "stale", "repeated"} & set(c["faults"]), c["faults"]
    lags = [r[0] - r[1] / 10.0 for r in p["records"] if r[1] > 0]
    # Both paths' latency and nothing more, at best (the rest is the scheduler's: the
    # median was 44 steps against 40 at load 9)
    assert lags and 2 * latency / period - 1e-9 <= min(lags) <= 2 * latency / period + 2
    assert not {"crc", "stale"} & set(p["faults"]), p["faults"]
