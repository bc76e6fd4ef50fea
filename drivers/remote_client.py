"""The bench's client of the ``remote`` bus: python-can-remote's protocol, fewer system
calls and less Python per frame.

python-can-remote's :class:`~can_remote.client.RemoteBus` reads a frame with a
``select`` and two ``recv`` calls, and masks every byte it sends in a Python loop (with
four calls to :mod:`random`).  :class:`RemoteClientBus` is that bus with its WebSocket
replaced (``drillbench perf remote-client``: about half the CPU per frame sent and
received):

* reads fill a buffer with one ``recv`` of whatever waits, and frames come out of the
  buffer (no ``select`` while one is there); half a frame never blocks a wait beyond its
  timeout;
* a frame is framed and masked as the relay frames and unmasks them
  (:func:`drivers.relay_messages.frame_bytes`: one integer XOR; RFC 6455 asks a client to
  mask, and the key is still random);
* :meth:`RemoteClientBus.hold` keeps what is sent until the block ends and writes it in
  one ``sendall``: two frames of one step wake their reader once, not twice.

Everything else is python-can-remote's: the upgrade, the events, periodic tasks and the
``bus_request`` a client's keywords go into, so it talks to python-can-remote's own server
as to the bench's relay.  ``docs/performance.md`` has the figures.
"""

from __future__ import annotations

import contextlib
import random
import select
import socket
import time
from collections.abc import Iterator
from typing import Any

from can_remote.client import DEFAULT_SSL_CONTEXT, RemoteBus, RemoteClientProtocol
from can_remote.websocket import WebSocket, WebsocketClosed

from drivers.relay_messages import frame_bytes, frame_header

#: Bytes one ``recv`` asks for (what waits is usually a few frames of ~30 bytes).
READ_CHUNK = 1 << 16


class BufferedWebSocket(WebSocket):
    """python-can-remote's client WebSocket, reading through a buffer and masking fast."""

    def __init__(self, url: str, protocols: list[str], ssl_context: Any = None) -> None:
        self._inbox = bytearray()
        self._at = 0  # where the unread part of the buffer starts
        self._held: list[bytes] | None = None
        super().__init__(url, protocols, ssl_context=ssl_context)

    def _has_frame(self) -> bool:
        """Whether the buffer holds a whole frame."""
        header = frame_header(self._inbox, self._at)
        return header is not None and len(self._inbox) >= header[0] + header[1]

    def wait(self, timeout: float | None = None) -> bool:
        """Whether a whole frame is buffered within ``timeout`` s (None: no limit).

        What arrives is read into the buffer as it comes, so half a frame never blocks
        the caller beyond ``timeout`` (python-can-remote's client blocks in the read).
        A closed connection counts as ready: the read that follows raises.
        """
        if self._has_frame():
            return True
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([self.socket], [], [], left)[0]:
                return False
            chunk = self.socket.recv(READ_CHUNK)
            if not chunk:
                return True
            self._inbox += chunk
            if self._has_frame():
                return True
            if left == 0.0:
                return False

    def _read_exactly(self, n: int) -> bytearray:
        buf = self._inbox
        while len(buf) - self._at < n:
            chunk = self.socket.recv(READ_CHUNK)
            if not chunk:
                raise WebsocketClosed(1006, "Socket closed unexpectedly")
            buf += chunk
        at = self._at
        out = buf[at : at + n]
        at += n
        if at == len(buf):  # all read: start over (the usual case)
            buf.clear()
            at = 0
        elif at > READ_CHUNK:  # a backlog: drop what was read now and then, not per frame
            del buf[:at]
            at = 0
        self._at = at
        return out

    def send_frame(self, opcode: int, data: bytes | bytearray = b"") -> None:
        frame = frame_bytes(opcode, data, mask=random.getrandbits(32).to_bytes(4, "little"))
        with self._send_lock:
            if self.closed:
                return
            if self._held is not None:
                self._held.append(frame)
            else:
                self.socket.sendall(frame)

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """Keep the frames sent in the block; write them in one ``sendall`` at its end."""
        if self._held is not None:  # nested: the outer block writes
            yield
            return
        self._held = []
        try:
            yield
        finally:
            held, self._held = self._held, None
            if held and not self.closed:
                with self._send_lock:
                    self.socket.sendall(b"".join(held))

    def close(self, status: int | None = None, reason: str = "") -> None:
        self._held = None  # a close goes out now, after nothing it could overtake
        super().close(status, reason)


class RemoteClientBus(RemoteBus):
    """python-can-remote's :class:`~can_remote.client.RemoteBus` over
    :class:`BufferedWebSocket`.

    Parameters
    ----------
    channel : str
        Server address, ``host:port`` or ``ws://host:port/``.
    **config
        Sent to the server in the ``bus_request`` (as python-can-remote does).
    """

    def __init__(self, channel: str, ssl_context: Any = None, **config: Any) -> None:
        url = channel if "://" in channel else "ws://" + channel
        websocket = BufferedWebSocket(
            url, ["can.binary+json.v1", "can.json.v1"], ssl_context or DEFAULT_SSL_CONTEXT
        )
        # http.client leaves Nagle on: two frames sent back to back would wait for a
        # delayed ACK (up to 40 ms).
        with contextlib.suppress(OSError):
            websocket.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.remote_protocol = RemoteClientProtocol(config, websocket)
        self.socket = websocket.socket
        self.channel_info = self.remote_protocol.channel_info
        self.channel = channel
        super(RemoteBus, self).__init__(channel)

    def hold(self) -> contextlib.AbstractContextManager[None]:
        """Frames sent in the block go out together at its end (:meth:`BufferedWebSocket.hold`)."""
        return self.remote_protocol._ws.hold()
