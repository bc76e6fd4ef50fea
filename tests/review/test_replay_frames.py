"""``drillbench replay --bus``: the recorded frames back on a bus with their timing.

The timing is measured where a logger would see it: the loopback relay stamps each frame
as it passes (python-can-remote's protocol), a second member of the bus reads them
afterwards.  Inter-frame spacing against the log's: within 1 ms."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from bench.cli import main
from bench.errors import ConfigError
from bench.logread import open_log
from bench.replay import FramePlayer, realtime_priority, recorded_frames
from drivers.bus import BusSession, open_bus


def _receive(bus, n: int, timeout_s: float = 10.0) -> list:
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        msg = bus.recv(0.2)
        if msg is not None:
            got.append(msg)
    return got


def _prioritise(pid: int) -> bool:
    """SCHED_FIFO for the relay process (a child of this test) where allowed."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        return False
    return True


def test_frames_keep_their_recorded_spacing_within_1_ms_on_the_loopback_bus(logs):
    frames = recorded_frames(open_log(logs["bus"])).window(0.0, 1.5)
    assert len(frames) > 400
    with BusSession("remote") as session:
        _prioritise(session.server.pid)
        rx, tx = session.open(), session.open()
        try:
            with realtime_priority() as notice:
                stats = FramePlayer(tx, frames).play()
            got = _receive(rx, len(frames))
        finally:
            rx.shutdown()
            tx.shutdown()
    sent = [(m.arbitration_id, bytes(m.data), m.dlc) for m in frames.messages]
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in got] == sent
    stamps = np.array([m.timestamp for m in got])  # the relay's, as the frame passed
    error_ms = np.abs(np.diff(stamps) - np.diff(frames.t_ns) / 1e9) * 1e3
    assert np.median(error_ms) <= 0.25, error_ms
    assert np.percentile(error_ms, 99) <= 1.0, np.sort(error_ms)[-10:]
    if notice.startswith("SCHED_FIFO priority"):
        assert stats.lateness_max_us <= 1000.0, stats
    assert stats.frames == len(frames) and stats.loops == 1 and not stats.interrupted


def test_speed_only_and_loops(logs):
    log = open_log(logs["bus"])
    frames = recorded_frames(log, ["PLANT_MEAS"]).window(0.0, 2.0)
    assert set(frames.names) == {"PLANT_MEAS"} and len(frames) == 200
    rx, tx = open_bus("virtual:review-speed"), open_bus("virtual:review-speed")
    try:
        stats = FramePlayer(tx, frames, speed=4.0, loops=2).play()
        got = _receive(rx, 2 * len(frames))
    finally:
        rx.shutdown()
        tx.shutdown()
    assert stats.loops == 2 and len(got) == 400
    assert {m.arbitration_id for m in got} == {frames.messages[0].arbitration_id}
    stamps = np.array([m.timestamp for m in got])  # the virtual bus stamps on send
    one_pass = (frames.t_ns[-1] + frames.period_ns) / 4 / 1e9  # 0.5 s of log at 4×
    assert stamps[200] - stamps[0] == pytest.approx(one_pass, abs=0.01)
    assert stamps[199] - stamps[0] == pytest.approx(frames.t_ns[-1] / 4 / 1e9, abs=0.01)


def test_ids_work_as_well_as_names_and_unknown_names_are_listed(logs):
    log = open_log(logs["bus"])
    by_name = recorded_frames(log, ["TORQUE_CMD"])
    by_id = recorded_frames(log, [hex(by_name.messages[0].arbitration_id)])
    assert len(by_name) == len(by_id) > 700
    with pytest.raises(ConfigError, match="PLANT_MEAS"):
        recorded_frames(log, ["NOPE"])


def test_cli_replays_on_a_virtual_bus_and_restores_the_priority(logs, capsys):
    before = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    code = main(["replay", str(logs["bus"]), "--bus", "virtual:review-cli", "--speed", "40",
                 "--only", "PLANT_MEAS,PLANT_TRUTH"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert "1600 frames" in out and "lateness p50" in out
    if before is not None:
        assert os.sched_getscheduler(0) == before


def test_cli_refuses_a_log_without_frames_and_bad_combinations(logs, capsys):
    assert main(["replay", str(logs["sim_mid"]), "--bus", "virtual:x"]) == 2
    err = capsys.readouterr().err
    assert "no CAN frames in the log" in err and len(err.strip().splitlines()) == 1
    assert main(["replay", str(logs["bus"]), "--bus", "virtual:x", "--expect-identical"]) == 2
    assert main(["replay", str(logs["bus"]), "--controller", "--loop"]) == 2
    with pytest.raises(SystemExit) as exited:  # neither --bus nor --controller: usage
        main(["replay", str(logs["bus"])])
    assert exited.value.code == 2
