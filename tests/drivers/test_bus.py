"""Opening buses from config strings; the loopback python-can-remote server."""

from __future__ import annotations

import ipaddress
import os
import socket
import time

import can
import pytest

from bench.errors import BusError, ConfigError, UnknownNameError
from drivers import bus as bus_mod
from drivers.bus import (
    VCAN_SETUP,
    BusSession,
    BusSpec,
    choose_auto,
    open_bus,
    socketcan_status,
)
from drivers.loopback import check_loopback
from drivers.receive_buffer import RCVBUF_BYTES, large_receive_buffer
from drivers.remote_server import RemoteServerProcess, RemoteServerThread
from tests.proctable import listening_sockets


@pytest.mark.parametrize(
    ("text", "interface", "channel", "options"),
    [
        ("auto", "auto", None, ()),
        ("socketcan", "socketcan", "vcan0", ()),
        ("socketcan:can0", "socketcan", "can0", ()),
        ("virtual", "virtual", "drillbench", ()),
        ("virtual:sweep-7", "virtual", "sweep-7", ()),
        ("remote", "remote", None, ()),
        ("remote:127.0.0.1:5000", "remote", "ws://127.0.0.1:5000/", ()),
        ("remote:ws://127.0.0.1:5000", "remote", "ws://127.0.0.1:5000/", ()),
        (
            "pcan:PCAN_USBBUS1,bitrate=500000,fd=false",
            "pcan",
            "PCAN_USBBUS1",
            (("bitrate", 500000), ("fd", False)),
        ),
        ("kvaser:0,bitrate=1e6", "kvaser", "0", (("bitrate", 1e6),)),
    ],
)
def test_config_strings_parse_and_print_back(text, interface, channel, options):
    spec = BusSpec.parse(text)
    assert (spec.interface, spec.channel, spec.options) == (interface, channel, options)
    assert BusSpec.parse(str(spec)) == spec


def test_unknown_interface_lists_the_valid_ones():
    with pytest.raises(UnknownNameError) as info:
        BusSpec.parse("socketcam:vcan0")
    message = str(info.value)
    for name in ("auto", "socketcan", "virtual", "remote", "pcan", "kvaser"):
        assert name in message
    assert info.value.exit_code == 2


@pytest.mark.parametrize("text", ["", "auto:x", "virtual:x,flag", "remote:nowhere"])
def test_malformed_config_strings_are_config_errors(text):
    with pytest.raises(ConfigError):
        BusSpec.parse(text)


def test_keywords_are_passed_through_to_python_can():
    # virtual honours receive_own_messages: proof that the keyword reached python-can.
    bus = open_bus("virtual:passthrough-test,receive_own_messages=true")
    try:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        echoed = bus.recv(1.0)
    finally:
        bus.shutdown()
    assert echoed is not None and echoed.arbitration_id == 0x123


def test_a_bus_that_cannot_be_opened_says_why_and_how_to_fix_it():
    if socketcan_status("vcan9").usable:  # pragma: no cover - nobody has vcan9 up
        pytest.skip("vcan9 exists here")
    with pytest.raises(BusError) as info:
        open_bus("socketcan:vcan9")
    message = str(info.value)
    assert "vcan9" in message
    for command in VCAN_SETUP:
        assert command in message
    assert info.value.exit_code == 2


def test_remote_without_a_server_needs_a_session():
    with pytest.raises(BusError, match="needs a server"):
        open_bus("remote")


def test_remote_with_no_server_listening_is_a_bus_error():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(BusError, match="cannot connect"):
        open_bus(f"remote:127.0.0.1:{port}")


def test_auto_picks_socketcan_when_vcan0_is_up_else_remote(monkeypatch, tmp_path):
    for name, kind, flags in [("vcan0", 280, "0x1"), ("can0", 280, "0x0")]:
        d = tmp_path / name
        d.mkdir()
        (d / "type").write_text(f"{kind}\n")
        (d / "flags").write_text(f"{flags}\n")
    real_status = bus_mod.socketcan_status
    monkeypatch.setattr(bus_mod, "socketcan_status", lambda n: real_status(n, tmp_path))
    choice = choose_auto()
    assert str(choice.spec) == "socketcan:vcan0" and "up" in choice.reason
    (tmp_path / "vcan0" / "flags").write_text("0x0\n")
    choice = choose_auto()
    assert choice.spec.interface == "remote"
    assert "vcan0 is down" in choice.reason and "can0 is down" in choice.reason


def test_auto_on_this_machine_explains_itself():
    choice = choose_auto()
    assert choice.spec.interface in ("socketcan", "remote")
    assert choice.reason


def test_remote_server_refuses_non_loopback_hosts():
    for host in ("0.0.0.0", "192.168.1.10", "::", "example.com"):
        with pytest.raises(ConfigError):
            check_loopback(host)
    assert check_loopback("127.0.0.1") == "127.0.0.1"


def test_remote_server_process_listens_on_loopback_only():
    with RemoteServerProcess() as server:
        sockets = listening_sockets(server.pid)
        assert sockets, "the server listens on nothing?"
        assert (server.host, server.port) in sockets
        for ip, _ in sockets:
            assert ipaddress.ip_address(ip).is_loopback, sockets


def test_remote_server_thread_listens_on_loopback_only():
    before = set(listening_sockets(os.getpid()))
    with RemoteServerThread() as server:
        new = set(listening_sockets(os.getpid())) - before
        assert new == {("127.0.0.1", server.port)}


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_remote_session_carries_frames_between_clients(mode):
    with BusSession("remote", server=mode) as session:
        assert str(session.spec).startswith("remote:ws://127.0.0.1:")
        a, b, c = session.open(), session.open(), session.open()
        try:
            msg = can.Message(arbitration_id=0x120, data=b"12345678", is_extended_id=False)
            a.send(msg)
            for other in (b, c):
                got = other.recv(5.0)
                assert got is not None and bytes(got.data) == b"12345678"
            assert a.recv(0.05) is None  # no echo of one's own frames
        finally:
            for bus in (a, b, c):
                bus.shutdown()


def test_remote_client_turns_nagle_off():
    with BusSession("remote", server="thread") as session:
        bus = session.open()
        try:
            assert bus.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        finally:
            bus.shutdown()


def test_session_resolves_auto_and_says_why():
    with BusSession("auto", server="thread") as session:
        assert session.spec.interface in ("socketcan", "remote")
        assert session.spec.channel is not None
        assert session.reason
        assert session.spec.crosses_processes


def test_virtual_does_not_cross_processes():
    assert not BusSpec.parse("virtual:x").crosses_processes


def test_remote_server_process_dies_with_its_stdin():
    server = RemoteServerProcess()
    try:
        proc = server._proc
        assert proc.stdin is not None
        proc.stdin.close()  # what happens when the parent dies
        deadline = time.monotonic() + 10
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() == 0
    finally:
        server.close()


@pytest.mark.vcan
def test_socketcan_vcan0_carries_frames():
    a, b = open_bus("socketcan:vcan0"), open_bus("socketcan:vcan0")
    try:
        # a member that falls behind has room for thousands of frames (the VM runs as root:
        # SO_RCVBUFFORCE; the kernel reports twice the size asked)
        assert b.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= _rcvbuf_expected()
        a.send(can.Message(arbitration_id=0x120, data=b"abcdefgh", is_extended_id=False))
        got = b.recv(2.0)
    finally:
        a.shutdown()
        b.shutdown()
    assert got is not None and bytes(got.data) == b"abcdefgh"


def _rcvbuf_expected() -> int:
    """What a socket's SO_RCVBUF is at least after :func:`large_receive_buffer`: the size
    asked for as root, else as much as net.core.rmem_max lets anyone have."""
    if os.geteuid() == 0:
        return RCVBUF_BYTES
    with open("/proc/sys/net/core/rmem_max") as f:
        return min(RCVBUF_BYTES, int(f.read()))


def test_a_large_receive_buffer_is_asked_for_and_granted():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        before = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        got = large_receive_buffer(sock)
        assert got == sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert got >= _rcvbuf_expected() and got > before


class _PeerGoneBus(can.BusABC):
    """A bus whose connection the peer has already closed: shutting it down raises
    ENOTCONN before the bus marks itself shut, as python-can-remote's client does."""

    def __init__(self) -> None:
        super().__init__(channel="peer-gone")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("peer gone")

    def _recv_internal(self, timeout: float | None):
        return None, False

    def shutdown(self) -> None:
        raise OSError(107, "Transport endpoint is not connected")


def test_closing_a_port_whose_peer_hung_up_first_is_clean(caplog):
    from drivers.codec import Codec
    from drivers.port import Port

    bus = _PeerGoneBus()
    port = Port(bus, Codec(0), node="controller", own_bus=True)
    with caplog.at_level("DEBUG", logger="drivers.bus"):
        port.close()
        port.close()  # idempotent
    assert bus._is_shutdown  # python-can's finaliser will not try (and warn) again
    assert "peer closed" in caplog.text


class _FakeRelay:
    """A WebSocket server that lets one python-can-remote client join, then misbehaves:
    ``mute`` (alive, never answers the close: the relay whose thread died), ``garbage``
    (bytes that are no WebSocket frames, bad UTF-8 in a text frame), ``flood`` (frames
    without end) or ``vanish`` (closes the connection)."""

    def __init__(self, mode: str) -> None:
        import threading

        self.mode = mode
        self.listen = socket.create_server(("127.0.0.1", 0))
        self.url = f"ws://127.0.0.1:{self.listen.getsockname()[1]}/"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:

        from drivers.relay_messages import frame_bytes
        from tests.drivers.bus_abuse import flood_blob, serve_upgrade

        conn, _ = self.listen.accept()
        with conn:
            serve_upgrade(conn)
            self.joined = True
            if self.mode == "vanish":
                return
            if self.mode == "garbage":
                conn.sendall(frame_bytes(0x1, b"\xff\xfe not utf-8") + os.urandom(3000))
            while not self.stop.is_set():
                if self.mode == "flood":
                    try:
                        conn.sendall(frame_bytes(0x2, flood_blob(0x700, bytes(8), 1)[6:]))
                    except OSError:
                        return
                else:
                    time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.listen.close()


@pytest.mark.parametrize("mode", ["mute", "garbage", "flood", "vanish"])
def test_closing_a_remote_bus_is_bounded_and_quiet_whatever_the_relay_does(mode):
    import threading

    from drivers.bus import close_bus

    relay = _FakeRelay(mode)
    bus = can.Bus(interface="remote", channel=relay.url)
    errors: list[BaseException] = []

    def close() -> None:
        try:
            close_bus(bus, timeout_s=0.5)
        except BaseException as err:
            errors.append(err)

    try:
        if mode == "garbage":
            with pytest.raises(UnicodeDecodeError):  # python-can-remote reads it so
                bus.recv(2.0)
        closer = threading.Thread(target=close, daemon=True)
        closer.start()
        closer.join(10)  # python-can-remote's shutdown() waits for ever on a mute relay
        assert not closer.is_alive(), "close_bus hung"
        assert errors == []
        assert bus._is_shutdown
    finally:
        relay.close()


def test_a_quiet_drain_reads_a_backlog_to_its_last_frame_however_slowly_it_is_consumed():
    """The end of a run: 300 frames queued, the last a foreign STOP, read by a bench that
    records each frame slowly (as under emulation).  A drain bounded by a short window
    stops in the backlog; one that waits for a quiet bus reads the STOP (an impostor)."""
    from drivers.codec import Codec
    from drivers.port import Port
    from drivers.runtime import BenchCommand
    from drivers.supervisor import Supervisor

    codec = Codec()
    hb = codec.encode("HEARTBEAT_PLANT", {"state": 2, "alive": 1, "clock": 0, "faults": 0,
                                          "step": 1})  # fmt: skip
    ctrl = codec.spec("BENCH_CTRL")
    stop = {name: 1 for name in ctrl.signals if name != "crc"}
    stop["command"] = int(BenchCommand.STOP)

    def backlog(quiet_ns: int | None) -> dict[str, int]:
        channel = f"backlog-{time.monotonic_ns()}"
        with can.Bus(interface="virtual", channel=channel) as rx, \
                can.Bus(interface="virtual", channel=channel) as tx:  # fmt: skip
            port = Port(rx, codec, node="bench")
            slow = lambda frame: time.sleep(0.001)  # noqa: E731 (a recorder under TCG)
            supervisor = Supervisor(port, on_frame=slow)
            for _ in range(299):
                tx.send(can.Message(arbitration_id=0x700, data=hb, is_extended_id=False))
            data = codec.encode("BENCH_CTRL", stop)
            tx.send(can.Message(arbitration_id=ctrl.frame_id, data=data, is_extended_id=False))
            far = time.monotonic_ns() + 60 * 10**9
            if quiet_ns is None:  # the old end-of-run drain: a 20 ms window
                supervisor.drain(time.monotonic_ns() + 20_000_000, max_frames=10_000)
            else:
                supervisor.drain(far, max_frames=10_000, quiet_ns=quiet_ns)
            return port.faults.as_dict()

    assert backlog(quiet_ns=20_000_000).get("impostor") == 1
    assert "impostor" not in backlog(quiet_ns=None)  # what the bounded window missed


def test_draining_the_bus_ends_under_a_flood():
    import threading

    from drivers.codec import Codec
    from drivers.port import Port
    from drivers.supervisor import Supervisor

    channel = f"flood-{time.monotonic_ns()}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    codec = Codec()
    hb = codec.encode("HEARTBEAT_PLANT", {"state": 2, "alive": 1, "clock": 0, "faults": 0,
                                          "step": 1})  # fmt: skip
    stop = threading.Event()

    def flood() -> None:
        msg = can.Message(arbitration_id=0x700, data=hb, is_extended_id=False)
        while not stop.is_set():
            for _ in range(100):
                tx.send(msg)
            time.sleep(0)

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        supervisor = Supervisor(Port(rx, codec, node="bench"))
        while supervisor.poll(time.monotonic_ns() + 10**9) is None:
            pass  # the flood is on
        far = time.monotonic_ns() + 3600 * 10**9
        assert supervisor.drain(far, max_frames=500) == 500  # the count bounds it
        assert supervisor.drain(time.monotonic_ns() + 20_000_000) <= 1000  # and the time
    finally:
        stop.set()
        flooder.join(5)
        rx.shutdown()
        tx.shutdown()


def test_the_relay_process_reports_its_counters_and_keeps_the_last():
    from tests.drivers.bus_abuse import RawClient

    with BusSession("remote") as session:
        server = session.server
        attacker = RawClient(server.host, server.port)
        try:
            attacker.send_event("message", [1, 2, 3])
            attacker.read_frame(5.0)  # the error reply: handled
            stats = session.relay_stats()
            assert stats["rejected"]["bad_message"] == 1 and stats["rejected_total"] == 1
            assert stats["internal_errors"] == 0 and stats["connected"] == 1
        finally:
            attacker.close()
    assert session.relay_stats()["rejected_total"] == 1  # after close: the last counters


def test_the_relay_process_exits_when_its_serving_thread_ends():
    from drivers.remote_server import serve_until_stdin_closes

    class Dead:
        alive = False

    class Alive:
        alive = True

        def stats(self):
            return {"frames": 3}

    read, write = os.pipe()
    try:
        assert serve_until_stdin_closes(Dead(), read) == 1
        os.close(write)
        write = -1
        assert serve_until_stdin_closes(Alive(), read) == 0  # stdin closed: a clean end
    finally:
        os.close(read)
        if write >= 0:
            os.close(write)
