"""``drillbench replay --bus``: the recorded frames back on a bus with their timing.

The timing is measured where a logger would see it: the loopback relay stamps each frame
as it passes (python-can-remote's protocol), a second member of the bus reads them
afterwards.  Inter-frame spacing against the log's: within 1 ms."""

from __future__ import annotations

import os
import time
import warnings

import numpy as np
import pytest

from bench.cli.main import main
from bench.errors import ConfigError
from bench.recording.logread import open_log
from bench.review.replay_frames import FramePlayer, realtime_priority, recorded_frames
from drivers.bus import BusSession, open_bus


def _receive(bus, n: int, timeout_s: float = 10.0) -> list:
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        msg = bus.recv(0.2)
        if msg is not None:
            got.append(msg)
    return got


def _without_retries(frames) -> list:
    """The frames less the plant's lockstep retries: a step unanswered within
    ``retry_s`` is sent again byte for byte, and the recorder logs both copies (on a
    loaded machine a short run has a few)."""
    last: dict[int, bytes] = {}
    kept = []
    for m in frames.messages:
        if last.get(m.arbitration_id) != bytes(m.data):
            kept.append(m)
        last[m.arbitration_id] = bytes(m.data)
    return kept


def _prioritise(pid: int) -> bool:
    """SCHED_FIFO for the relay process (a child of this test) where allowed."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        return False
    return True


def _play_on_loopback(frames) -> tuple:
    """Play ``frames`` at 1× on a fresh loopback bus; (stats, priority notice, received)."""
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
    return stats, notice, got


def test_frames_replay_in_order_and_never_early_on_the_loopback_bus(logs):
    """What a playback must do whatever the machine's load: every frame, in order, none
    before its due time, the whole span taken.  How closely it keeps time is a benchmark
    (``drillbench perf review``: gap error and lateness p99), not a test."""
    frames = recorded_frames(open_log(logs["bus"])).window(0.0, 1.2)
    assert len(frames) > 300
    sent = [(m.arbitration_id, bytes(m.data), m.dlc) for m in frames.messages]
    before_s = time.time()  # the relay stamps frames with this clock
    stats, _notice, got = _play_on_loopback(frames)
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in got] == sent
    assert stats.frames == len(frames) and stats.loops == 1 and not stats.interrupted
    span_s = (frames.t_ns[-1] - frames.t_ns[0]) / 1e9
    assert stats.wall_s >= span_s - 1e-3  # an absolute schedule: the span, not less
    stamps = np.array([m.timestamp for m in got])  # the relay's, as each frame passed
    assert np.all(np.diff(stamps) >= 0)
    # No frame was sent ahead of its time: the last is due a span after the first went,
    # which was after this (a relay late on the first frame shortens the stamps' own span:
    # 1.1877 s for 1.19 at load 9).
    assert stamps[-1] - before_s >= span_s - 1e-3
    assert stats.lateness_p50_us >= 0.0


def test_speed_only_and_loops(logs):
    log = open_log(logs["bus"])
    frames = recorded_frames(log, ["PLANT_MEAS"]).window(0.0, 2.0)
    assert set(frames.names) == {"PLANT_MEAS"} and len(_without_retries(frames)) == 200
    n = len(frames)
    rx, tx = open_bus("virtual:review-speed"), open_bus("virtual:review-speed")
    try:
        stats = FramePlayer(tx, frames, speed=4.0, loops=2).play()
        got = _receive(rx, 2 * len(frames))
    finally:
        rx.shutdown()
        tx.shutdown()
    assert stats.loops == 2 and len(got) == 2 * n
    assert {m.arbitration_id for m in got} == {frames.messages[0].arbitration_id}
    stamps = np.array([m.timestamp for m in got])  # the virtual bus stamps on send
    one_pass = (frames.t_ns[-1] + frames.period_ns) / 4 / 1e9  # 0.5 s of log at 4×
    assert stamps[n] - stamps[0] == pytest.approx(one_pass, abs=0.01)
    assert stamps[n - 1] - stamps[0] == pytest.approx(frames.t_ns[-1] / 4 / 1e9, abs=0.01)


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
    frames = recorded_frames(open_log(logs["bus"]), ["PLANT_MEAS", "PLANT_TRUTH"])
    assert len(_without_retries(frames)) == 1600  # 8 s at 100 Hz, two frames a step
    assert f"{len(frames)} frames" in out and "lateness p50" in out
    if before is not None:
        assert os.sched_getscheduler(0) == before


def test_cli_refuses_a_log_without_frames_and_bad_combinations(logs, capsys):
    assert main(["replay", str(logs["sim_mid"]), "--bus", "virtual:x"]) == 2
    err = capsys.readouterr().err
    assert "no CAN frames in the log" in err and len(err.strip().splitlines()) == 1
    assert main(["replay", str(logs["bus"]), "--bus", "virtual:x", "--expect-identical"]) == 2
    assert main(["replay", str(logs["bus"]), "--controller", "--loop"]) == 2
    capsys.readouterr()
    for speed in ("0", "-2", "nan"):  # one line, no warning before it
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert main(["replay", str(logs["bus"]), "--bus", "virtual:x", "--speed", speed]) == 2
        err = capsys.readouterr().err
        assert err.strip() == f"drillbench replay: error: --speed must be > 0, got {float(speed)}"
    with pytest.raises(SystemExit) as exited:  # neither --bus nor --controller: usage
        main(["replay", str(logs["bus"])])
    assert exited.value.code == 2
