"""python-can-remote's server, bound to loopback only, backed by python-can's virtual bus.

Where the kernel has no SocketCAN, the nodes of a run (separate processes) share a bus
through one :class:`can_remote.RemoteServer`: each client connects with
``interface='remote'`` and the server gives it its own python-can ``virtual`` bus on
one channel, so every frame one client sends reaches all the others.

``RemoteServer``'s default host is ``0.0.0.0`` (every interface): this module always
passes a loopback address and refuses anything else.  The port is chosen by the
kernel (port 0), so parallel runs never collide.

Run as a program (``python -m drivers.remote_server``, what :class:`RemoteServerProcess`
starts) it serves with the lean relay of :mod:`drivers.remote_relay` by default (the same
protocol in one thread, without the per-client virtual buses and thread hand-offs;
``--impl can-remote`` for python-can-remote's own server), prints one JSON line with the
address, serves until its stdin closes (so it dies with its parent, no orphan) or it
gets SIGTERM, and exits 0; a line ``stats`` on its stdin is answered with one JSON line
of the relay's counters.  Should the relay's thread ever end on its own, the process
exits 1 at once: its clients see the connection close instead of waiting on a dead bus.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import select
import subprocess
import sys
import tempfile
import time
import uuid
from typing import Any

from bench.errors import BusError, ConfigError
from drivers.loopback import LOOPBACK, LoopbackServer, ServedInThread, check_loopback

logger = logging.getLogger(__name__)

#: Server implementations behind ``remote``: the lean relay of :mod:`drivers.remote_relay`
#: (the default: a third of the per-frame cost) or python-can-remote's own server.
IMPLEMENTATIONS = ("relay", "can-remote")


def _make_server(host: str, port: int, channel: str) -> Any:
    from can_remote import RemoteServer

    # Server-side config overrides whatever a client asks for: always the virtual bus.
    server = RemoteServer(check_loopback(host), port, interface="virtual", channel=channel)
    logging.getLogger("can_remote.server").setLevel(logging.WARNING)
    return server


def _unique_channel() -> str:
    return f"drillbench-remote-{uuid.uuid4().hex[:8]}"


class RemoteServerThread(ServedInThread):
    """The loopback server in a thread of this process (single-process use, tests).

    Parameters
    ----------
    host : str
        Loopback address to bind.
    port : int
        TCP port; 0 lets the kernel choose a free one.
    channel : str, optional
        Name of the virtual channel behind the server (unique by default).
    """

    def __init__(self, host: str = LOOPBACK, port: int = 0, channel: str | None = None) -> None:
        self.channel = channel or _unique_channel()
        self._server = _make_server(host, port, self.channel)
        self._serve("can-remote-server")


class RemoteServerProcess(LoopbackServer):
    """The loopback server in a child process (the default: its own GIL).

    The child exits when this object is closed, when its stdin closes (the parent
    died) or on SIGTERM.

    Parameters
    ----------
    host : str
        Loopback address to bind.
    port : int
        TCP port; 0 lets the kernel choose a free one.
    start_timeout_s : float
        How long to wait for the child to report its address, s.
    impl : {"relay", "can-remote"}
        The server behind the address (see :data:`IMPLEMENTATIONS`).
    """

    def __init__(
        self,
        host: str = LOOPBACK,
        port: int = 0,
        *,
        start_timeout_s: float = 20.0,
        impl: str = "relay",
    ) -> None:
        check_loopback(host)
        if impl not in IMPLEMENTATIONS:
            raise ConfigError(f"remote server: impl must be one of {IMPLEMENTATIONS}, got {impl!r}")
        self.channel = _unique_channel()
        self.impl = impl
        cmd = [
            sys.executable,
            "-m",
            "drivers.remote_server",
            "--host",
            host,
            "--port",
            str(port),
            "--channel",
            self.channel,
            "--impl",
            impl,
        ]
        env = dict(os.environ)
        # The child must import drivers from the same tree as us.
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        # stderr goes to a file, not a pipe: tracebacks of clients that vanish (a killed
        # node) would otherwise fill a pipe nobody reads and block the server.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the server
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, env=env
        )
        try:
            info = self._read_address(start_timeout_s)
        except BaseException:
            self.close()
            raise
        self.host = info["host"]
        self.port = int(info["port"])
        self.pid = self._proc.pid
        self._last_stats: dict[str, Any] | None = None

    def _read_line(self, timeout_s: float) -> bytes:
        """One line of the child's stdout (partial, or empty, after ``timeout_s``)."""
        assert self._proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        line = b""
        while not line.endswith(b"\n"):
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._proc.poll() is not None:
                break
            ready, _, _ = select.select([self._proc.stdout], [], [], remaining)
            if ready:
                chunk = os.read(self._proc.stdout.fileno(), 1)  # one line, nothing past it
                if not chunk:
                    break
                line += chunk
        return line

    def _read_address(self, timeout_s: float) -> dict[str, Any]:
        line = self._read_line(timeout_s)
        if not line.endswith(b"\n"):
            self._stderr.seek(0)
            err = self._stderr.read()
            tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
            raise BusError(f"the remote CAN server did not start within {timeout_s} s: {tail[0]}")
        return json.loads(line)

    def alive(self) -> bool:
        """True while the server process runs."""
        return self._proc.poll() is None

    def stats(self, timeout_s: float = 2.0) -> dict[str, Any] | None:
        """The relay's counters (see :meth:`drivers.remote_relay.RelayServer.stats`),
        asked of the child; after :meth:`close`, the last ones; ``None`` for python-can-remote's
        server, or when the child does not answer within ``timeout_s``."""
        proc = self._proc
        if self.impl != "relay" or proc.stdin is None or proc.stdin.closed or not self.alive():
            return self._last_stats
        try:
            proc.stdin.write(b"stats\n")
            proc.stdin.flush()
        except OSError:
            return self._last_stats
        line = self._read_line(timeout_s)
        if line.endswith(b"\n"):
            with contextlib.suppress(ValueError):
                self._last_stats = json.loads(line)
        return self._last_stats

    def close(self) -> None:
        """Stop the server process (stdin closed, then SIGTERM, then SIGKILL); its last
        counters stay readable with :meth:`stats`."""
        proc = self._proc
        if hasattr(self, "pid"):  # started: keep its final counters
            self.stats(1.0)
        if proc.stdin is not None and not proc.stdin.closed:
            with contextlib.suppress(OSError):
                proc.stdin.close()
        for action in (None, proc.terminate, proc.kill):
            if action is not None:
                action()
            try:
                proc.wait(2.0)
                break
            except subprocess.TimeoutExpired:
                continue
        if proc.stdout is not None:
            proc.stdout.close()
        self._stderr.close()


def main(argv: list[str] | None = None) -> int:
    """Serve until stdin closes; print ``{"host", "port", "pid"}`` once listening."""
    parser = argparse.ArgumentParser(prog="python -m drivers.remote_server")
    parser.add_argument("--host", default=LOOPBACK)
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--channel", default="drillbench-remote")
    parser.add_argument(
        "--impl",
        choices=IMPLEMENTATIONS,
        default="relay",
        help="relay: drivers.remote_relay (one thread, same protocol); can-remote: "
        "python-can-remote's own server",
    )
    args = parser.parse_args(argv)
    if args.impl == "relay":
        from drivers.remote_relay import RelayServerThread

        server: Any = RelayServerThread(args.host, args.port, args.channel)
    else:
        server = RemoteServerThread(args.host, args.port, args.channel)
    _say(json.dumps({"host": server.host, "port": server.port, "pid": os.getpid()}))
    try:
        return serve_until_stdin_closes(server, sys.stdin.buffer.fileno())
    except KeyboardInterrupt:
        return 0
    finally:
        server.close()


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def serve_until_stdin_closes(server: Any, stdin: int) -> int:
    """Serve until ``stdin`` (a file descriptor) closes: 0; or until the server's thread
    ends on its own (``server.alive`` false): 1.  Answers each line ``stats`` with one
    JSON line on stdout."""
    pending = b""
    while True:
        ready, _, _ = select.select([stdin], [], [], 1.0)
        if not getattr(server, "alive", True):
            sys.stderr.write("drillbench remote server: the relay thread ended; exiting\n")
            return 1
        if not ready:
            continue
        chunk = os.read(stdin, 4096)
        if not chunk:
            return 0
        pending += chunk
        *lines, pending = pending.split(b"\n")
        for line in lines:
            if line.strip() == b"stats":
                _say(json.dumps(server.stats()))
        pending = pending[-64:]


if __name__ == "__main__":
    sys.exit(main())
