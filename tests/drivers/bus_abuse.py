"""A hostile third client on the loopback relay, and a harness that aims it at a real run.

The abuse modes of the bus-integrity issue, each a function of a :class:`RawClient` (a
WebSocket client written on a plain socket, so it can send what python-can-remote never
would).  The tests use the functions; the harness runs ``drillbench run`` as a user does,
reads the bus address from its output, lets it run for a while, aims one mode at it and
reports what the run said::

    python -m tests.drivers.bus_abuse MODE [--after-s S] [--after-frame FRAME] [--timeout-s S] \
        -- drillbench run …

``MODE`` is one of :data:`MODES`.  It prints one JSON line: the exit code, the wall time,
whether the harness had to kill the run, and the run's last lines of output.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from drivers.codec import Codec
from drivers.runtime import BenchCommand

_MSG = struct.Struct(">dIBB")


class RawClient:
    """A WebSocket client of the relay that sends whatever it is told to (masked frames).

    Parameters
    ----------
    host, port : str, int
        The relay's address.
    join : bool
        Send ``bus_request`` and wait for the response (a member of the bus).
    protocol : str
        The subprotocol offered.
    rcvbuf : int, optional
        Receive buffer size, bytes (a small one: a client that falls behind at once).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        join: bool = True,
        protocol: str = "can.binary+json.v1",
        rcvbuf: int | None = None,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(5)
        self.sock.connect((host, port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET / HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n".encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("relay closed during the upgrade")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"relay refused the upgrade: {head[:80]!r}")
        self.buf = bytearray(head.partition(b"\r\n\r\n")[2])
        if join:
            self.send_event("bus_request", {"config": {}})
            while True:
                opcode, payload = self.read_frame(5.0)
                if opcode == 0x1 and json.loads(payload)["type"] == "bus_response":
                    break

    # ------------------------------------------------------------------ sending
    def send_frame(self, opcode: int, payload: bytes, *, fin: bool = True) -> None:
        """One masked frame with ``opcode`` and ``payload``."""
        n = len(payload)
        first = (0x80 if fin else 0) | opcode
        if n <= 125:
            head = bytes((first, 0x80 | n))
        elif n <= 0xFFFF:
            head = bytes((first, 0x80 | 126)) + struct.pack(">H", n)
        else:
            head = bytes((first, 0x80 | 127)) + struct.pack(">Q", n)
        mask = os.urandom(4)
        key = (mask * (n // 4 + 1))[:n]
        body = (int.from_bytes(payload, "little") ^ int.from_bytes(key, "little")).to_bytes(
            n, "little"
        ) if n else b""  # fmt: skip
        self.sock.sendall(head + mask + body)

    def send_raw(self, data: bytes) -> None:
        """Bytes as they are (not even framed)."""
        self.sock.sendall(data)

    def sync(self, timeout_s: float = 10.0) -> None:
        """Wait until the relay has handled everything sent so far (a ping's pong)."""
        token = os.urandom(8)
        self.send_frame(0x9, token)
        deadline = time.monotonic() + timeout_s
        while True:
            opcode, payload = self.read_frame(max(0.0, deadline - time.monotonic()))
            if opcode == 0xA and payload == token:
                return

    def send_text(self, text: str | bytes) -> None:
        self.send_frame(0x1, text.encode() if isinstance(text, str) else text)

    def send_event(self, kind: str, payload: Any) -> None:
        self.send_text(json.dumps({"type": kind, "payload": payload}))

    def send_can(self, arbitration_id: int, data: bytes, *, dlc: int | None = None,
                 flags: int = 0) -> None:  # fmt: skip
        """A binary ``message`` as python-can-remote's clients send it."""
        n = len(data) if dlc is None else dlc
        self.send_frame(0x2, b"\x01" + _MSG.pack(time.time(), arbitration_id, n, flags) + data)

    # ------------------------------------------------------------------ receiving
    def read_frame(self, timeout_s: float) -> tuple[int, bytes]:
        """The next (unmasked) frame from the relay: ``(opcode, payload)``."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = _parse(self.buf)
            if got is not None:
                return got
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError("no frame from the relay")
            self.sock.settimeout(remaining)
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("relay closed the connection")
            self.buf += chunk

    def read_can(self, timeout_s: float) -> tuple[int, bytes]:
        """The next CAN frame (binary message): ``(arbitration_id, data)``."""
        deadline = time.monotonic() + timeout_s
        while True:
            opcode, payload = self.read_frame(max(0.0, deadline - time.monotonic()))
            if opcode == 0x2 and payload[:1] == b"\x01":
                _, arb, _, _ = _MSG.unpack_from(payload, 1)
                return arb, bytes(payload[15:])

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


def serve_upgrade(conn: socket.socket) -> None:
    """The server side of a client's start, as a fake server gives it: the WebSocket
    upgrade (``can.binary+json.v1``), then a ``bus_response`` to its ``bus_request``."""
    from drivers.relay_messages import accept_key, frame_bytes

    head = b""
    while b"\r\n\r\n" not in head:
        head += conn.recv(4096)
    key = next(
        line.split(b":", 1)[1].strip().decode()
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"sec-websocket-key")
    )
    conn.sendall(
        b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
        b"Connection: Upgrade\r\nSec-WebSocket-Accept: " + accept_key(key).encode()
        + b"\r\nSec-WebSocket-Protocol: can.binary+json.v1\r\n\r\n"
    )  # fmt: skip
    conn.recv(4096)  # the bus_request
    reply = {"type": "bus_response", "payload": {"channel_info": "fake"}}
    conn.sendall(frame_bytes(0x1, json.dumps(reply).encode()))


def _parse(buf: bytearray) -> tuple[int, bytes] | None:
    if len(buf) < 2:
        return None
    n, at = buf[1] & 0x7F, 2
    if n == 126:
        if len(buf) < 4:
            return None
        n, at = int.from_bytes(buf[2:4], "big"), 4
    elif n == 127:
        if len(buf) < 10:
            return None
        n, at = int.from_bytes(buf[2:10], "big"), 10
    if len(buf) < at + n:
        return None
    opcode, payload = buf[0] & 0x0F, bytes(buf[at : at + n])
    del buf[: at + n]
    return opcode, payload


# --------------------------------------------------------------------------- abuse modes
def kill_events() -> list[tuple[str, Any]]:
    """The four events that killed the old relay's thread (the issue's list)."""
    big_id = {"arbitration_id": 2**40, "dlc": 1, "data": [1]}
    big_dlc = {"arbitration_id": 0x120, "dlc": 300, "data": [1]}
    return [
        ("message", big_id),
        ("message", big_dlc),
        ("message", [1, 2, 3]),
        ("periodic_stop", "x"),
    ]


def malformed(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """Every event that used to kill the relay's thread, once."""
    for kind, payload in kill_events():
        client.send_event(kind, payload)


def periodic_spin(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """A periodic task with period 1e-30 s that nobody reads."""
    msg = {"arbitration_id": 0x7F0, "dlc": 8, "data": [0] * 8, "is_extended_id": False}
    client.send_event("periodic_start", {"period": 1e-30, "duration": None, "msg": msg})


def _frames_of(
    client: RawClient, stop: threading.Event, want: Callable[[int, bytes], None]
) -> None:
    while not stop.is_set():
        try:
            arb, data = client.read_can(0.2)
        except TimeoutError:
            continue
        except (ConnectionError, OSError):
            return
        want(arb, data)


def foreign_stop(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """One BENCH_CTRL STOP, correctly encoded (as the bench encodes it)."""
    ctrl = codec.spec("BENCH_CTRL")
    values: dict[str, Any] = {"command": int(BenchCommand.STOP)}
    for name in ctrl.signals:
        if name not in values and name != "crc":
            values[name] = 1
    client.send_can(ctrl.frame_id, codec.encode("BENCH_CTRL", values))


def _encode(codec: Codec, name: str, values: dict[str, Any], step: int) -> bytes:
    try:
        return codec.encode(name, values, step=step)
    except TypeError:  # a codec without step-protected frames
        return codec.encode(name, values)


class StepTracker:
    """The plant's step k as a sniffer learns it: HEARTBEAT_PLANT's 24-bit step, then
    every PLANT_MEAS's seq unwrapped (what a careful impostor knows)."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.k: int | None = None
        db = codec.database
        self._meas = db.get_message_by_name("PLANT_MEAS")
        self._hb = db.get_message_by_name("HEARTBEAT_PLANT")

    def see(self, arb: int, data: bytes) -> int | None:
        """The step of a PLANT_MEAS (``None`` for other frames)."""
        codec = self.codec
        if arb == codec.frame_id("HEARTBEAT_PLANT") and self.k is None:
            self.k = int(self._hb.decode(data, decode_choices=False)["step"]) - 1
            return None
        if arb != codec.frame_id("PLANT_MEAS"):
            return None
        seq = int(self._meas.decode(data, decode_choices=False)["seq"])
        ref = 0 if self.k is None else self.k + 1
        k = ref - ((ref - seq) % 16)
        if ref - k > 8:
            k += 16
        self.k = max(k, 0)
        return self.k


def second_commander(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """Answer every PLANT_MEAS with our own TORQUE_CMD of 20 kN·m, as fast as we can,
    with the right step and CRC."""
    cmd_id = codec.frame_id("TORQUE_CMD")
    echo_modulo = codec.spec("TORQUE_CMD").step_modulo or 16
    tracker = StepTracker(codec)
    alive = [0]

    def answer(arb: int, data: bytes) -> None:
        k = tracker.see(arb, data)
        if k is None:
            return
        values = {"torque": 20000.0, "seq_echo": k % echo_modulo, "mode": 1, "alive": alive[0]}
        alive[0] = (alive[0] + 1) % 16
        client.send_can(cmd_id, _encode(codec, "TORQUE_CMD", values, k))

    _frames_of(client, stop, answer)


def replay(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """Sniff every frame, and send each one again 16 steps later (the old counters'
    wrap): the frames of step k come back at step k + 16."""
    meas_id = codec.frame_id("PLANT_MEAS")
    history: list[list[tuple[int, bytes]]] = [[]]

    def sniff(arb: int, data: bytes) -> None:
        if arb == meas_id:
            history.append([])
            if len(history) > 17:
                old = history.pop(0)
                for frame in old:
                    client.send_can(*frame)
        if arb != codec.frame_id("BENCH_CTRL"):
            history[-1].append((arb, data))

    _frames_of(client, stop, sniff)


def flood_blob(frame_id: int, data: bytes, frames: int = 64) -> bytes:
    """``frames`` binary messages of one frame, framed and masked (a zero mask), in one
    buffer: what a flooding client writes in one go."""
    payload = b"\x01" + _MSG.pack(0.0, frame_id, len(data), 0) + data
    return (bytes((0x82, 0x80 | len(payload))) + b"\x00\x00\x00\x00" + payload) * frames


def flood(client: RawClient, codec: Codec, stop: threading.Event) -> None:
    """Frames with the project's ids (valid heartbeats of nobody's run), as fast as TCP
    takes them."""
    blob = flood_blob(codec.frame_id("HEARTBEAT_CONTROLLER"), sniffed_heartbeat(codec))
    client.sock.setblocking(True)
    while not stop.is_set():
        try:
            client.send_raw(blob)
        except OSError:
            return


def sniffed_heartbeat(codec: Codec) -> bytes:
    """A RUNNING controller heartbeat, encoded as the codec encodes one."""
    values = {"state": 2, "alive": 3, "clock": 0, "faults": 0, "step": 5}
    return codec.encode("HEARTBEAT_CONTROLLER", values)


#: Abuse mode -> what the third client does once the run is going.
MODES: dict[str, Callable[[RawClient, Codec, threading.Event], None]] = {
    "malformed": malformed,
    "periodic-spin": periodic_spin,
    "foreign-stop": foreign_stop,
    "second-commander": second_commander,
    "replay": replay,
    "flood": flood,
}


# --------------------------------------------------------------------------- harness
_URL = re.compile(rb"ws://(127\.0\.0\.1):(\d+)/")


def _after(
    frame: str | None, mode: str, fired: threading.Event | None = None
) -> Callable[[RawClient, Codec, threading.Event], None]:
    """``mode``, once the client has seen ``frame`` go by (the run is going: every id of
    its nodes has been sent); at once without one.  ``fired`` is set as the mode starts."""
    act = MODES[mode]

    def now(client: RawClient, codec: Codec, stop: threading.Event) -> None:
        if fired is not None:
            fired.set()
        act(client, codec, stop)

    if frame is None:
        return now

    def later(client: RawClient, codec: Codec, stop: threading.Event) -> None:
        want = codec.frame_id(frame)
        while not stop.is_set():
            try:
                arb, _ = client.read_can(0.2)
            except TimeoutError:
                continue
            except (ConnectionError, OSError):
                return
            if arb == want:
                now(client, codec, stop)
                return

    return later


def aim(mode: str, command: list[str], *, after_s: float, timeout_s: float,
        term_after_s: float | None = None,
        after_frame: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Run ``command``, aim ``mode`` at its relay ``after_s`` after the bus is up (and, with
    ``after_frame``, once that frame has gone by); with ``term_after_s``, SIGTERM that long
    after the mode began."""
    started = time.monotonic()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert proc.stdout is not None
    out = b""
    stop = threading.Event()
    worker: threading.Thread | None = None
    killed = False
    termed = False
    fd = proc.stdout.fileno()
    client: RawClient | None = None
    aimed_at: float | None = None
    fired = threading.Event()  # the mode has begun
    fired_at: float | None = None
    try:
        while True:
            elapsed = time.monotonic() - started
            if elapsed > timeout_s:
                killed = True
                proc.kill()
                break
            ready, _, _ = select.select([fd], [], [], 0.05)
            if ready:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                out += chunk
            if client is None:
                m = _URL.search(out)
                if m is not None and aimed_at is None:
                    aimed_at = time.monotonic() + after_s
                if m is not None and time.monotonic() >= (aimed_at or 0):
                    client = RawClient(m.group(1).decode(), int(m.group(2)))
                    codec = Codec()
                    worker = threading.Thread(
                        target=_after(after_frame, mode, fired),
                        args=(client, codec, stop),
                        daemon=True,
                    )
                    worker.start()
                    aimed_at = time.monotonic()
            if fired.is_set() and fired_at is None:
                fired_at = time.monotonic()
            # SIGTERM ``term_after_s`` after the mode began (not after the client joined:
            # on a busy machine the run may not have started by then)
            if (term_after_s is not None and not termed and fired_at is not None
                    and time.monotonic() - fired_at > term_after_s):  # fmt: skip
                termed = True
                proc.send_signal(signal.SIGTERM)
        proc.wait()
    finally:
        stop.set()
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.decode(errors="replace")
    return {
        "mode": mode,
        "exit": proc.returncode,
        "wall_s": round(time.monotonic() - started, 2),
        "killed_by_harness": killed,
        "sigterm_sent": termed,
        "mode_fired": fired.is_set(),
        "tracebacks": text.count("Traceback"),
        "tail": text.strip().splitlines()[-6:],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.drivers.bus_abuse")
    parser.add_argument("mode", choices=sorted(MODES))
    parser.add_argument("--after-s", type=float, default=1.0, help="wait after the bus is up")
    parser.add_argument("--timeout-s", type=float, default=120.0, help="kill the run after")
    parser.add_argument("--term-after-s", type=float, default=None,
                        help="SIGTERM the run this long after aiming")  # fmt: skip
    parser.add_argument("--after-frame", default=None, metavar="FRAME",
                        help="aim once FRAME went by (TORQUE_CMD: the run is going)")  # fmt: skip
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        parser.error("give the run's command after --")
    cut = argv.index("--")
    args = parser.parse_args(argv[:cut])
    command = argv[cut + 1 :]
    report = aim(mode=args.mode, command=command, after_s=args.after_s,
                 timeout_s=args.timeout_s, term_after_s=args.term_after_s,
                 after_frame=args.after_frame)  # fmt: skip
    sys.stdout.write(json.dumps(report) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
