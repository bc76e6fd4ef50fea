"""The ``udp`` bus (drivers/udp_bus.py): its contract, membership, and the config string.

The independent reference for a frame is the ``can.Message`` that was sent: what a
member receives must equal it field by field (python-can's own ``Message.equals``).
"""

from __future__ import annotations

import os
import threading
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import BusError, ConfigError
from drivers.bus import BusSession, BusSpec, open_bus
from drivers.udp_bus import UdpBus

WAIT_S = 5.0


@pytest.fixture
def folder(tmp_path):
    path = tmp_path / "members"
    path.mkdir()
    return path


@pytest.fixture
def three(folder):
    buses = [UdpBus(str(folder)) for _ in range(3)]
    yield buses
    for bus in buses:
        bus.shutdown()


def _frame(i: int, **kw) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, data=bytes([i % 256, 1, 2]),
                       is_extended_id=False, **kw)  # fmt: skip


def test_every_member_gets_the_others_frames_in_order_and_not_its_own(three):
    a, b, c = three
    for i in range(50):
        a.send(_frame(i))
    b.send(_frame(200))
    for reader in (b, c):
        got = [reader.recv(WAIT_S) for _ in range(50)]
        assert [m.arbitration_id for m in got] == [0x100 + i for i in range(50)]
    assert c.recv(WAIT_S).arbitration_id == 0x100 + 200
    assert a.recv(WAIT_S).arbitration_id == 0x100 + 200
    assert a.recv(0.05) is None and b.recv(0.05) is None  # no own frames


def test_a_member_that_joins_later_is_sent_to_and_one_that_leaves_is_not(folder):
    a = UdpBus(str(folder))
    try:
        a.send(_frame(1))  # nobody else: goes nowhere, no error
        b = UdpBus(str(folder))
        try:
            a.send(_frame(2))  # a lists the folder again: it changed
            assert b.recv(WAIT_S).arbitration_id == 0x102
            assert b.peers == (a.port,) and a.peers == (b.port,)
        finally:
            b.shutdown()
        assert sorted(os.listdir(folder)) == [str(a.port)]
        assert a.recv(0.05) is None  # the leave datagram is not a frame
        assert a.peers == ()
    finally:
        a.shutdown()
    assert os.listdir(folder) == []


def test_members_joining_at_once_all_see_each_other(folder):
    buses: list[UdpBus] = []
    lock = threading.Lock()

    def join():
        bus = UdpBus(str(folder))
        with lock:
            buses.append(bus)

    threads = [threading.Thread(target=join) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        for sender in buses:
            sender.send(_frame(buses.index(sender)))
        for reader in buses:
            got = {reader.recv(WAIT_S).arbitration_id for _ in range(5)}
            assert got == {0x100 + buses.index(b) for b in buses if b is not reader}
    finally:
        for bus in buses:
            bus.shutdown()


frames = st.builds(
    dict,
    arbitration_id=st.integers(0, (1 << 29) - 1),
    is_extended_id=st.booleans(),
    is_remote_frame=st.booleans(),
    is_fd=st.booleans(),
    bitrate_switch=st.booleans(),
    error_state_indicator=st.booleans(),
    data=st.binary(max_size=64),
)


@settings(max_examples=150, deadline=None)
@given(fields=frames)
def test_a_frame_arrives_as_it_was_sent(fields):
    if not fields["is_extended_id"]:
        fields["arbitration_id"] &= 0x7FF
    if fields["is_remote_frame"]:
        fields.update(data=b"", is_fd=False, bitrate_switch=False, error_state_indicator=False)
    if not fields["is_fd"]:
        fields.update(data=fields["data"][:8], bitrate_switch=False, error_state_indicator=False)
    else:  # an FD frame's length is one of its DLC's
        size = can.util.dlc2len(can.util.len2dlc(len(fields["data"])))
        fields["data"] = fields["data"].ljust(size, b"\0")
    sent = can.Message(**fields, check=True)
    with _Pair() as (a, b):
        a.send(sent)
        got = b.recv(WAIT_S)
    assert got is not None
    assert got.equals(sent, timestamp_delta=None, check_channel=False, check_direction=False)
    assert got.is_rx


class _Pair:
    """Two members on a folder of their own."""

    def __enter__(self):
        import tempfile

        self._dir = tempfile.TemporaryDirectory()
        self.a, self.b = UdpBus(self._dir.name), UdpBus(self._dir.name)
        return self.a, self.b

    def __exit__(self, *exc):
        self.a.shutdown()
        self.b.shutdown()
        self._dir.cleanup()


def test_a_frames_time_is_its_arrival_not_its_read(three):
    """As on SocketCAN: the kernel's time stamp when the datagram was queued, so a reader
    that comes late still logs when each frame arrived."""
    a, b, _ = three
    before = time.time()
    a.send(_frame(1))
    after = time.time()
    got = b.recv(WAIT_S)
    assert before <= got.timestamp <= after


def test_python_can_opens_it_by_its_entry_point(folder):
    with can.Bus(interface="udp", channel=str(folder)) as a, open_bus(f"udp:{folder}") as b:
        assert isinstance(a, UdpBus) and isinstance(b, UdpBus)
        a.send(_frame(7))
        assert b.recv(WAIT_S).arbitration_id == 0x107


def test_a_missing_folder_and_own_messages_are_refused_in_one_line(tmp_path):
    with pytest.raises(BusError, match=r"udp:.*nowhere: no such member folder"):
        open_bus(f"udp:{tmp_path / 'nowhere'}")
    with pytest.raises(BusError, match="receive_own_messages"):
        UdpBus(str(tmp_path), receive_own_messages=True)
    with pytest.raises(ConfigError, match="'udp' takes a member folder and no options"):
        BusSpec.parse(f"udp:{tmp_path},bitrate=500000")
    with pytest.raises(BusError, match="needs its member folder"):
        open_bus("udp")


def test_a_session_makes_the_folder_and_removes_it():
    with BusSession("udp") as session:
        folder = session.spec.channel
        assert str(session.spec) == f"udp:{folder}" and os.path.isdir(folder)
        with session.open() as a, open_bus(str(session.spec)) as b:
            a.send(_frame(3))
            assert b.recv(WAIT_S).arbitration_id == 0x103
        assert session.relay_stats() is None
    assert not os.path.exists(folder)
    assert str(BusSpec.parse("udp")) == "udp"
