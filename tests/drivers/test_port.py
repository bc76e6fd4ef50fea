"""A port's bus errors: a failing bus is a lost bus (one error naming the node), a stop
that arrives while the port waits in the bus stays a stop."""

from __future__ import annotations

import time

import can
import pytest

from bench.errors import BenchError
from drivers.codec import Codec
from drivers.port import BusLostError, Port


class _StopError(BenchError, KeyboardInterrupt):
    """As a campaign case's SIGTERM: a bench error that is also an interrupt."""


class _Bus:
    """A bus whose recv and send raise ``error``."""

    channel_info = "fake bus"

    def __init__(self, error: BaseException) -> None:
        self.error = error

    def recv(self, timeout=None):
        raise self.error

    def send(self, msg, timeout=None):
        raise self.error


def _port(error: BaseException) -> Port:
    return Port(_Bus(error), Codec(0), node="controller")


def _heartbeat() -> can.Message:
    return can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=False)


@pytest.mark.parametrize("stop", [KeyboardInterrupt("Ctrl-C"), _StopError("case stopped")])
def test_a_stop_while_waiting_in_the_bus_is_not_a_lost_bus(stop):
    port = _port(stop)
    with pytest.raises(KeyboardInterrupt) as got:
        port.receive(time.monotonic_ns() + 10**9)
    assert got.value is stop
    with pytest.raises(KeyboardInterrupt) as got:
        port.resend(_heartbeat())
    assert got.value is stop


def test_a_failing_bus_is_a_lost_bus_naming_the_node():
    port = _port(OSError(107, "Transport endpoint is not connected"))
    with pytest.raises(BusLostError, match="controller: cannot receive on"):
        port.receive(time.monotonic_ns() + 10**9)
    with pytest.raises(BusLostError, match="controller: cannot send on"):
        port.resend(_heartbeat())
