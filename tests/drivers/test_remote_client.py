"""The bench's ``remote`` client (:mod:`drivers.remote_client`) against the relay, against
python-can-remote's own server, and against a server that writes frames in pieces."""

from __future__ import annotations

import socket
import threading

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.bus import close_bus, open_bus
from drivers.relay_messages import frame_bytes
from drivers.remote_client import RemoteClientBus
from drivers.remote_relay import RelayServerThread
from drivers.remote_server import RemoteServerThread
from tests.drivers.bus_abuse import serve_upgrade


@pytest.fixture(scope="module")
def relay():
    with RelayServerThread() as server:
        yield server


@pytest.fixture
def pair(relay):
    a, b = open_bus(f"remote:{relay.url}"), open_bus(f"remote:{relay.url}")
    yield a, b
    close_bus(a)
    close_bus(b)


def _message(arb_id: int, data: bytes, extended: bool) -> can.Message:
    return can.Message(arbitration_id=arb_id, data=data, is_extended_id=extended)


def test_the_remote_bus_is_the_bench_client(pair):
    a, _ = pair
    assert isinstance(a, RemoteClientBus)


frames = st.lists(
    st.tuples(st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8)),
    min_size=1,
    max_size=20,
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(frames)
def test_frames_arrive_whole_and_in_order_through_the_relay(pair, sent):
    a, b = pair
    messages = [_message(i if ext else i & 0x7FF, d, ext) for ext, i, d in sent]
    for m in messages:
        a.send(m)
    for m in messages:
        got = b.recv(5.0)
        assert got is not None
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == (
            m.arbitration_id, m.is_extended_id, bytes(m.data))  # fmt: skip
    assert b.recv(0.0) is None


class _CountingSocket:
    """The client's socket, counting what is written."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.writes: list[bytes] = []

    def sendall(self, data: bytes) -> None:
        self.writes.append(bytes(data))
        self._sock.sendall(data)

    def __getattr__(self, name: str):
        return getattr(self._sock, name)


def test_frames_sent_while_held_go_out_in_one_write_and_in_order(pair):
    a, b = pair
    ws = a.remote_protocol._ws
    counting = _CountingSocket(ws.socket)
    ws.socket = counting
    try:
        with a.hold():
            a.send(_message(0x130, b"\x01" * 8, False))
            with a.hold():  # nested: still the outer block's write
                a.send(_message(0x120, b"\x02" * 8, False))
            assert counting.writes == []
        assert len(counting.writes) == 1
        a.send(_message(0x110, b"\x03" * 4, False))
        assert len(counting.writes) == 2
    finally:
        ws.socket = counting._sock
    assert [b.recv(5.0).arbitration_id for _ in range(3)] == [0x130, 0x120, 0x110]


def _unmask_reference(frame: bytes) -> tuple[int, bytes]:
    """Opcode and payload of one masked client frame, byte by byte (RFC 6455 5.3)."""
    n = frame[1] & 0x7F
    at = 2
    if n == 126:
        n, at = int.from_bytes(frame[2:4], "big"), 4
    mask = frame[at : at + 4]
    body = frame[at + 4 : at + 4 + n]
    return frame[0] & 0x0F, bytes(b ^ mask[i % 4] for i, b in enumerate(body))


@given(st.binary(max_size=300))
def test_a_sent_frame_is_masked_as_rfc_6455_says(payload):
    from drivers.remote_client import BufferedWebSocket

    ws = BufferedWebSocket.__new__(BufferedWebSocket)  # no connection: only the framing
    ws.closed, ws._held, ws._send_lock = False, [], threading.Lock()
    ws.send_frame(0x2, payload)
    (frame,) = ws._held
    assert frame[0] == 0x82 and frame[1] & 0x80  # FIN + binary, masked
    assert _unmask_reference(frame) == (0x2, payload)


def test_it_talks_to_python_can_remotes_own_server_too():
    with RemoteServerThread() as server:
        a, b = open_bus(f"remote:{server.url}"), open_bus(f"remote:{server.url}")
        try:
            sent = [_message(0x100 + i, bytes([i] * (i % 9)), False) for i in range(30)]
            with a.hold():
                for m in sent:
                    a.send(m)
            got = [b.recv(5.0) for _ in sent]
            assert [(g.arbitration_id, bytes(g.data)) for g in got] == [
                (m.arbitration_id, bytes(m.data)) for m in sent
            ]
        finally:
            close_bus(a)
            close_bus(b)


def _binary_frame(arb_id: int, data: bytes) -> bytes:
    import struct

    return frame_bytes(0x2, b"\x01" + struct.pack(">dIBB", 0.0, arb_id, len(data), 0) + data)


def test_frames_written_together_or_in_pieces_are_read_whole():
    """One write of three frames and a fourth in two writes: four messages, in order."""
    listen = socket.create_server(("127.0.0.1", 0))
    chunks = [
        b"".join(_binary_frame(0x10 + i, bytes([i] * 8)) for i in range(3)),
    ]
    fourth = _binary_frame(0x13, b"\x07\x08")
    chunks += [fourth[:5], fourth[5:]]
    done = threading.Event()
    go_on = threading.Semaphore(0)  # one release: one chunk written

    def serve() -> None:
        conn, _ = listen.accept()
        with conn:
            serve_upgrade(conn)
            for chunk in chunks:
                if not go_on.acquire(timeout=30.0):
                    return
                conn.sendall(chunk)
            done.wait(30.0)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    bus = RemoteClientBus(f"127.0.0.1:{listen.getsockname()[1]}")
    try:
        go_on.release()  # three frames in one write
        got = [bus.recv(5.0) for _ in range(3)]
        go_on.release()  # the first five bytes of the fourth
        assert bus.recv(0.1) is None  # half a frame: the wait ends on time, nothing read
        go_on.release()  # the rest
        got.append(bus.recv(5.0))
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
            (0x10, bytes([0] * 8)), (0x11, bytes([1] * 8)), (0x12, bytes([2] * 8)),
            (0x13, b"\x07\x08"),
        ]  # fmt: skip
    finally:
        done.set()
        close_bus(bus, timeout_s=0.2)
        server.join(5.0)
        listen.close()
