"""The lean ``remote`` relay speaks python-can-remote's protocol: ``interface='remote'``
clients send and receive through it as through python-can-remote's own server."""

from __future__ import annotations

import json
import socket
import threading
import time

import can
import pytest

from drivers.bus import close_bus
from drivers.relay_messages import accept_key
from drivers.remote_relay import RelayServerThread
from drivers.remote_server import RemoteServerProcess


def _bus(url: str) -> can.BusABC:
    return can.Bus(interface="remote", channel=url)


def _read_text(sock: socket.socket) -> dict:
    """One unmasked text frame from the relay, parsed."""
    buf = b""
    while True:
        buf += sock.recv(4096)
        if len(buf) < 2:
            continue
        n, at = buf[1] & 0x7F, 2
        if n == 126:
            n, at = int.from_bytes(buf[2:4], "big"), 4
        if len(buf) >= at + n:
            assert buf[0] == 0x81
            return json.loads(buf[at : at + n])


def _recv(bus: can.BusABC, timeout_s: float = 5.0) -> can.Message:
    msg = bus.recv(timeout_s)
    assert msg is not None, "no frame through the relay"
    return msg


@pytest.fixture
def relay():
    with RelayServerThread() as server:
        yield server


def test_every_other_client_gets_each_frame_never_the_sender(relay):
    a, b, c = (_bus(relay.url) for _ in range(3))
    try:
        for i in range(50):
            sent = can.Message(arbitration_id=0x120 + i % 3, data=bytes([i, 2, 3, 4, 5, 6, 7, 8]),
                               is_extended_id=False)  # fmt: skip
            before = time.time()
            a.send(sent)
            for receiver in (b, c):
                got = _recv(receiver)
                assert (got.arbitration_id, bytes(got.data), got.dlc) == (
                    sent.arbitration_id, bytes(sent.data), 8
                )  # fmt: skip
                assert not got.is_extended_id and not got.is_error_frame
                assert before - 1 <= got.timestamp <= time.time() + 1  # stamped by the relay
        assert a.recv(0.05) is None  # like the virtual bus: no own frames
        ext = can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True)
        b.send(ext)
        got = _recv(a)
        assert got.is_extended_id and got.arbitration_id == 0x1ABCDE and bytes(got.data) == b"\x01"
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_periodic_sends_run_in_the_relay(relay):
    a, b = _bus(relay.url), _bus(relay.url)
    try:
        task = a.send_periodic(can.Message(arbitration_id=0x7F0, data=b"\x05"), 0.01)
        got = [_recv(b) for _ in range(5)]
        task.stop()
        assert all(m.arbitration_id == 0x7F0 and bytes(m.data) == b"\x05" for m in got)
    finally:
        a.shutdown()
        b.shutdown()


def test_a_json_client_and_plain_http(relay):
    b = _bus(relay.url)
    sock = socket.create_connection((relay.host, relay.port), timeout=5)
    try:
        key = "dGhlIHNhbXBsZSBub25jZQ=="
        sock.sendall(
            f"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Protocol: can.json.v1\r\n\r\n".encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += sock.recv(4096)
        assert b"101 Switching Protocols" in head and accept_key(key).encode() in head
        assert b"Sec-WebSocket-Protocol: can.json.v1" in head

        def send_text(obj: dict) -> None:
            data = json.dumps(obj).encode()
            mask = b"\x01\x02\x03\x04"
            masked = bytes(x ^ mask[i % 4] for i, x in enumerate(data))
            sock.sendall(bytes((0x81, 0x80 | len(data))) + mask + masked)

        send_text({"type": "bus_request", "payload": {"config": {}}})
        assert _read_text(sock)["type"] == "bus_response"
        payload = {"arbitration_id": 0x110, "dlc": 2, "data": [7, 9], "is_extended_id": False}
        send_text({"type": "message", "payload": payload})
        got = _recv(b)
        assert got.arbitration_id == 0x110 and bytes(got.data) == b"\x07\x09"
        b.send(can.Message(arbitration_id=0x111, data=b"\x01", is_extended_id=False))
        event = _read_text(sock)
        assert event["type"] == "message" and event["payload"]["arbitration_id"] == 0x111
    finally:
        sock.close()
        b.shutdown()
    with socket.create_connection((relay.host, relay.port), timeout=5) as plain:
        plain.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        assert plain.recv(4096).startswith(b"HTTP/1.1 404")


def test_the_process_server_runs_the_relay_on_loopback_only():
    with RemoteServerProcess() as server:
        assert server.impl == "relay" and server.host == "127.0.0.1"
        a, b = _bus(server.url), _bus(server.url)
        try:
            a.send(can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False))
            assert bytes(_recv(b).data) == b"\x01\x02"
        finally:
            a.shutdown()
            b.shutdown()


def test_a_client_sees_the_relay_close_cleanly_not_its_socket_drop():
    """A relay that closes sends its clients what is queued for them, then a WebSocket
    close (1001): python-can-remote's client raises WebsocketClosed with that code, not
    1006 (socket closed unexpectedly)."""
    from can_remote.websocket import WebsocketClosed

    server = RelayServerThread()
    a, b = _bus(server.url), _bus(server.url)
    try:
        a.send(can.Message(arbitration_id=0x110, data=b"\x05", is_extended_id=False))
        assert bytes(_recv(b).data) == b"\x05"
        a.send(can.Message(arbitration_id=0x110, data=b"\x06", is_extended_id=False))
        deadline = time.monotonic() + 5.0
        while server.stats()["frames"] < 2:  # relayed (queued for b) before the close
            assert time.monotonic() < deadline, server.stats()
            time.sleep(0.01)
        got: list = []

        def read_to_the_end() -> None:  # as a node does: reading while the relay closes
            try:
                while (event := b.remote_protocol.recv(5.0)) is not None:
                    got.append(event)
            except BaseException as err:  # the test looks at it
                got.append(err)

        reader = threading.Thread(target=read_to_the_end)
        reader.start()
        server.close()
        reader.join(10.0)
        assert not reader.is_alive()
        end = got[-1]
        assert isinstance(end, WebsocketClosed) and end.code == 1001, repr(end)
        assert [bytes(m.data) for m in got if isinstance(m, can.Message)] == [b"\x06"]
    finally:
        for bus in (a, b):
            close_bus(bus)


class _LoggedSocket:
    """A relay-side client socket that logs each write (who, what) in a shared list."""

    def __init__(self, sock: socket.socket, name: str, log: list) -> None:
        self._sock, self._name, self._log = sock, name, log

    def send(self, data) -> int:
        self._log.append((self._name, bytes(data)))
        return self._sock.send(data)

    def __getattr__(self, attr: str):
        return getattr(self._sock, attr)


def _logged_members(relay, names: tuple[str, ...]) -> tuple[list, list]:
    """Raw members joined in the order of ``names``, their relay-side sockets logged."""
    from tests.drivers.bus_abuse import RawClient

    host, port = relay._server.server_address
    members, log = [], []
    for _ in names:
        members.append(RawClient(host, port))
        members[-1].sync()
    served = relay._server._clients
    assert len(served) == len(names)
    for client, name in zip(list(served), names, strict=True):  # in the order they joined
        client.sock = _LoggedSocket(client.sock, name, log)
    return members, log


def test_the_frames_of_one_read_reach_each_reader_in_one_write():
    with RelayServerThread() as relay:
        (sender, reader), log = _logged_members(relay, ("sender", "reader"))
        try:
            frames = [(0x130, b"\x01" * 8), (0x120, b"\x02" * 8)]
            sock, written = sender.sock, bytearray()
            sender.sock = type("Collect", (), {"sendall": staticmethod(written.extend)})()
            for arb, data in frames:
                sender.send_can(arb, data)
            sender.sock = sock
            sock.sendall(bytes(written))  # both frames in one write: one read of the relay
            assert [reader.read_can(5.0) for _ in frames] == frames
            writes = [data for who, data in log if who == "reader"]
            assert len(writes) == 1 and writes[0].count(b"\x82") >= 2, writes
        finally:
            for m in (sender, reader):
                m.close()


def test_a_frame_goes_first_to_the_member_that_sent_last():
    """The member waiting for an answer (it sent last) is written to before a listener."""
    with RelayServerThread() as relay:
        (listener, plant, controller), log = _logged_members(
            relay, ("listener", "plant", "controller")
        )
        try:
            plant.send_can(0x120, b"\x01" * 8)
            assert controller.read_can(5.0)[0] == 0x120 and listener.read_can(5.0)[0] == 0x120
            log.clear()
            controller.send_can(0x110, b"\x02" * 8)
            assert plant.read_can(5.0)[0] == 0x110 and listener.read_can(5.0)[0] == 0x110
            assert [who for who, _ in log] == ["plant", "listener"]
        finally:
            for m in (listener, plant, controller):
                m.close()
