"""How the orchestrator reads the bus in a slice of its loop (``RunSession._pump``): in
lockstep what waits, in one go, without blocking in the bus; in realtime each frame as it
comes, blocking until the slice's end."""

from __future__ import annotations

import time

import pytest

from bench.config import load_scenario
from bench.session.options import RunOptions
from bench.session.orchestrator import RunSession


class _Supervisor:
    """Hands out ``waiting`` frames, one a poll; records each poll's deadline and when."""

    def __init__(self, waiting: int) -> None:
        self.waiting = waiting
        self.polls: list[tuple[int, int]] = []  # (until_ns, called at ns)

    def poll(self, until_ns: int):
        now = time.monotonic_ns()
        self.polls.append((until_ns, now))
        if self.waiting:
            self.waiting -= 1
            return object()
        if until_ns > now:  # a blocking read that nothing comes to
            time.sleep((until_ns - now) / 1e9)
        return None


def _session(clock: str, tmp_path) -> RunSession:
    options = RunOptions(bus="remote", clock=clock, duration_s=1.0, out_dir=tmp_path)
    return RunSession(load_scenario("paper-a"), options)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_every_waiting_frame_is_read_in_one_slice(clock, tmp_path):
    session = _session(clock, tmp_path)
    session.supervisor = sup = _Supervisor(waiting=7)
    session._pump(0.05)
    assert sup.waiting == 0
    assert len(sup.polls) == 8  # the seven frames, then the poll that finds none


def test_lockstep_never_blocks_in_the_bus_and_still_spends_its_slice(tmp_path):
    session = _session("lockstep", tmp_path)
    session.supervisor = sup = _Supervisor(waiting=3)
    start = time.monotonic_ns()
    session._pump(0.05)
    assert all(until <= called for until, called in sup.polls), sup.polls
    assert time.monotonic_ns() - start >= 0.05e9  # the rest of the slice: not a busy loop


def test_realtime_blocks_in_the_bus_until_the_slice_ends(tmp_path):
    session = _session("realtime", tmp_path)
    session.supervisor = sup = _Supervisor(waiting=3)
    start = time.monotonic_ns()
    session._pump(0.05)
    deadlines = {until for until, _ in sup.polls}
    assert len(deadlines) == 1 and deadlines.pop() >= start + 0.05e9
