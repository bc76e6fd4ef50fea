"""A lean loopback relay that speaks python-can-remote's protocol (the ``remote`` bus).

python-can-remote's own server gives every client a ``virtual`` bus and two threads (two
thread hand-offs per receiver: most of a lockstep step with three members).  This relay
does the same job in one thread with one ``selectors`` loop: a frame from one client is
checked, re-encoded once (stamped now, as the virtual bus stamps a frame on send) and
queued for every other client.  Clients see python-can-remote's protocol unchanged: the
WebSocket upgrade (``can.binary+json.v1`` preferred, ``can.json.v1`` too),
``bus_request``/``bus_response``, binary and JSON ``message`` events (converted per
receiver), ``periodic_start``/``periodic_stop``, ping/pong and close; a plain HTTP GET
gets a 404.  Like the virtual bus, a client never receives its own frames.

Any local process can connect, so no input may kill or stall it: every message is
checked (:mod:`drivers.relay_messages`), a bad one dropped and counted by reason
(:meth:`RelayServer.stats`); periodic tasks have a minimum period and a rate budget; a
client's sending is held to a rate, and what waits for it is queued per sender, bounded,
written in turn (:mod:`drivers.relay_clients`); an unexpected error drops the one client
that caused it (``internal_errors``), never the serving thread.  One sender per id of
the contract (CAN requires it, and the relay, unlike the bus, knows who sends what): the
first client to send one owns it until it disconnects; another's frames with it are
dropped (``not_owner``).  Why and what for: ``docs/bus/integrity.md``.

Standard library only; bound to loopback only (:func:`drivers.loopback.check_loopback`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import selectors
import socket
import struct
import time
from collections import Counter
from typing import Any

from drivers.loopback import LOOPBACK, ServedInThread, check_loopback
from drivers.relay_clients import IdOwners, RelayClient, RelayLimits, await_close_replies
from drivers.relay_messages import (
    REASONS,
    CanFrame,
    RelayInputError,
    accept_key,
    frame_bytes,
    frame_from_binary,
    frame_from_json,
    frame_header,
    parse_event,
    periodic_start,
    periodic_stop,
    unmask,
    valid_key,
)
from drivers.relay_periodic import PeriodicTasks

logger = logging.getLogger(__name__)

_COUNTS = ("dropped", "clients", "refused", "internal_errors", "throttled")
_CONT, _TEXT, _BINARY, _CLOSE, _PING, _PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA


class RelayServer:
    """The relay: a listening socket and a ``selectors`` loop (:meth:`serve_forever`).

    Parameters
    ----------
    host : str
        Loopback address to bind (checked).
    port : int
        TCP port; 0 lets the kernel choose.
    channel : str
        Name reported to clients as the bus's ``channel_info``.
    limits : RelayLimits, optional
        What clients are granted (the defaults otherwise).

    Attributes
    ----------
    server_address : tuple
        ``(host, port)`` actually bound.
    frames : int
        Frames relayed (counted once per sender).
    """

    def __init__(
        self,
        host: str,
        port: int = 0,
        channel: str = "drillbench-relay",
        limits: RelayLimits | None = None,
    ) -> None:
        check_loopback(host)
        self.channel = channel
        self.limits = limits or RelayLimits()
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((host, port))
        self._listen.listen(16)
        self._listen.setblocking(False)
        self.server_address = self._listen.getsockname()[:2]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listen, selectors.EVENT_READ, None)
        self._clients: list[RelayClient] = []
        self._tasks = PeriodicTasks(self.limits)
        self._stop = False
        self._next_sweep = 0.0
        self._paused: list[RelayClient] = []
        self._owners = IdOwners(self.limits)
        self.frames = 0
        # While a read is handled: what is written to each client at its end.
        self._gathered: dict[RelayClient, list[Any]] | None = None
        # Every counter exists from the start: stats() may read them from another thread.
        self._rejected: Counter[str] = Counter(dict.fromkeys(REASONS, 0))
        self._counts = Counter(dict.fromkeys(_COUNTS, 0))

    # ------------------------------------------------------------------ loop
    def serve_forever(self, poll_interval: float = 0.5) -> None:
        """Serve until :meth:`shutdown` (checked every ``poll_interval`` s at most)."""
        while not self._stop:
            try:
                self.serve_once(poll_interval)
            except Exception:  # the thread must outlive any input; count and go on
                self._internal_error(None)
                time.sleep(0.01)

    def serve_once(self, timeout: float) -> None:
        """Handle what is ready within ``timeout`` s (and the periodic sends that are due)."""
        now = time.monotonic()
        due = self._tasks.next_due()
        if due is not None:
            timeout = max(0.0, min(timeout, due - now))
        for client in self._paused:
            timeout = max(0.0, min(timeout, (client.paused_until or now) - now))
        for key, events in self._sel.select(timeout):
            client = key.data
            if client is None:
                self._accept()
                continue
            try:
                if events & selectors.EVENT_READ:
                    self._read(client)
                if events & selectors.EVENT_WRITE and client in self._clients:
                    self._flush(client)
            except Exception:  # a bug that some input reaches: lose that client only
                self._internal_error(client)
        self._run_timers()
        self._resume()
        self._sweep()

    def shutdown(self) -> None:
        """Make :meth:`serve_forever` return (from another thread or a signal handler)."""
        self._stop = True

    def close(self) -> None:
        """Close every connection and the listening socket.

        An upgraded client is sent what is queued for it and a WebSocket close (1001, going
        away) first, so it sees the relay end cleanly rather than its socket drop (1006).
        """
        close = frame_bytes(_CLOSE, struct.pack(">H", 1001) + b"relay closing")
        await_close_replies([c for c in self._clients if c.upgraded and c.goodbye(close)])
        for client in list(self._clients):
            self._drop(client)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(self._listen)
        self._listen.close()
        self._sel.close()

    def stats(self) -> dict[str, Any]:
        """What the relay did so far.

        Returns
        -------
        dict
            ``frames`` relayed, ``dropped`` (not queued for a client: its queue was
            full), ``throttled`` (a client over its rate paused), ``clients`` accepted,
            ``refused`` (beyond ``max_clients``), ``internal_errors`` (always a bug),
            ``rejected`` by reason (:data:`~drivers.relay_messages.REASONS`) and
            ``rejected_total``; now: ``connected``, ``tasks``, ``queued_bytes``.
        """
        rejected = {reason: self._rejected[reason] for reason in REASONS}
        clients = list(self._clients)  # one step under the GIL: safe from another thread
        return {
            "frames": self.frames,
            **{k: self._counts[k] for k in _COUNTS},
            "rejected": rejected,
            "rejected_total": sum(rejected.values()),
            "connected": len(clients),
            "tasks": len(self._tasks),
            "queued_bytes": sum(c.queued_bytes() for c in clients),
        }

    def _reject(self, client: RelayClient, err: RelayInputError) -> None:
        self._rejected[err.reason] += 1
        logger.debug("relay: %s from %s: %s", err.reason, client.address, err)

    def _internal_error(self, client: RelayClient | None) -> None:
        self._counts["internal_errors"] += 1
        who = client.address if client is not None else "the loop"
        logger.warning("relay: unexpected error serving %s (dropped)", who, exc_info=True)
        if client is not None:
            self._drop(client)

    # ------------------------------------------------------------------ connections
    def _accept(self) -> None:
        try:
            sock, addr = self._listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # out of descriptors: try again on the next event
            return
        if len(self._clients) >= self.limits.max_clients:
            self._counts["refused"] += 1
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        now = time.monotonic()
        client = RelayClient(sock, f"{addr[0]}:{addr[1]}", now, credit=self.limits.burst_frames,
                             credited=now)  # fmt: skip
        self._clients.append(client)
        self._counts["clients"] += 1
        self._sel.register(sock, selectors.EVENT_READ, client)

    def _drop(self, client: RelayClient) -> None:
        if client in self._clients:
            self._clients.remove(client)
        if client in self._paused:
            self._paused.remove(client)
        self._tasks.drop(client)
        self._owners.release(client)  # a node that reconnects sends its ids again
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._sel.unregister(client.sock)
        with contextlib.suppress(OSError):
            client.sock.close()

    def _sweep(self) -> None:
        """Close connections that never upgraded (once a second)."""
        now = time.monotonic()
        if now < self._next_sweep:
            return
        self._next_sweep = now + 1.0
        limit = self.limits.handshake_timeout_s
        for client in list(self._clients):
            if not client.upgraded and now - client.connected > limit:
                self._rejected["bad_handshake"] += 1
                self._drop(client)

    def _send(self, client: RelayClient, data: bytes, source: Any = None) -> None:
        """Write ``data`` (one whole frame) to ``client`` now, or queue it behind what
        waits, in the queue of its ``source`` (the sending client; None: the relay).

        While a read is handled (:meth:`_read`), what goes to a client that has nothing
        queued is gathered and written at the read's end in one go: the frames one read
        brought (a plant's two of a step) wake each reader once.
        """
        gathered = self._gathered
        if gathered is not None and not client.pending:
            parts = gathered.get(client)
            if parts is None:
                gathered[client] = parts = [source]
            parts.append(data)
            return
        self._write(client, data, source)

    def _send_now(self, client: RelayClient, data: bytes) -> None:
        """Write ``data`` to ``client`` now, after what was gathered for it (a reply the
        caller drops the client after, when nothing of it is left queued)."""
        gathered = self._gathered.pop(client, None) if self._gathered is not None else None
        if gathered is not None:
            source, *parts = gathered
            self._write(client, b"".join(parts), source)
        self._write(client, data)

    def _write(self, client: RelayClient, data: bytes, source: Any = None) -> None:
        if not client.pending:
            try:
                n = client.sock.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self._drop(client)
                return
            if n < len(data):
                client.outbox += data[n:]
                self._update_events(client)
            return
        if not client.enqueue(data, source, self.limits.max_queue_bytes):
            self._counts["dropped"] += 1

    def _flush(self, client: RelayClient) -> None:
        while True:
            if not client.outbox:
                client.fill_outbox()
                if not client.outbox:
                    break
            try:
                n = client.sock.send(client.outbox)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop(client)
                return
            del client.outbox[:n]
            if client.outbox:
                return  # the socket is full: the rest when it is writable again
        if client.closing:
            self._drop(client)
            return
        self._update_events(client)

    def _update_events(self, client: RelayClient) -> None:
        """Register what the client's socket is waited on for: read unless paused, write
        while anything waits."""
        events = 0
        if client.paused_until is None:
            events |= selectors.EVENT_READ
        if client.pending:
            events |= selectors.EVENT_WRITE
        try:
            key = self._sel.get_key(client.sock)
        except KeyError:
            key = None
        except ValueError:  # closed
            return
        if not events:
            if key is not None:
                self._sel.unregister(client.sock)
        elif key is None:
            self._sel.register(client.sock, events, client)
        elif key.events != events:
            self._sel.modify(client.sock, events, client)

    def _read(self, client: RelayClient) -> None:
        self._gathered = {}
        try:
            self._read_frames(client)
        finally:
            gathered, self._gathered = self._gathered, None
            for target, (source, *parts) in gathered.items():
                if target in self._clients:
                    self._write(target, b"".join(parts), source)

    def _read_frames(self, client: RelayClient) -> None:
        try:
            chunk = client.sock.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(client)
            return
        if client.closing:
            return  # what a closing client still sends is of no use
        client.inbox += chunk
        if not client.upgraded:
            self._handshake(client)
        if client.upgraded:
            self._frames(client)
            if client.credit < 0 and client in self._clients:
                self._pause(client)

    def _pause(self, client: RelayClient) -> None:
        """Stop reading a client over its rate until its credit is back to zero."""
        client.paused_until = client.back_within(self.limits)
        self._counts["throttled"] += 1
        self._paused.append(client)
        self._update_events(client)

    def _resume(self) -> None:
        now = time.monotonic()
        for client in [c for c in self._paused if (c.paused_until or 0) <= now]:
            self._paused.remove(client)
            client.paused_until = None
            self._update_events(client)
            client.refill(self.limits)
            if client.inbox:  # frames read before the pause
                self._frames(client)
                if client.credit < 0 and client in self._clients:
                    self._pause(client)

    def _handshake(self, client: RelayClient) -> None:
        head, sep, rest = bytes(client.inbox).partition(b"\r\n\r\n")
        if not sep:
            if len(client.inbox) > self.limits.max_header_bytes:
                self._rejected["bad_handshake"] += 1
                self._drop(client)
            return
        lines = head.decode("latin-1").split("\r\n")
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        key = headers.get("sec-websocket-key", "")
        upgrade = headers.get("upgrade", "").lower() == "websocket"
        if not (upgrade and lines[0].startswith("GET ") and valid_key(key)):
            if upgrade:
                self._rejected["bad_handshake"] += 1
            body = b"drillbench CAN relay: WebSocket clients only (python-can-remote)\n"
            client.closing = True
            client.inbox.clear()
            self._send_now(
                client,
                b"HTTP/1.1 404 Not Found\r\nContent-Type: text/plain\r\n"
                + f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n".encode()
                + body,
            )
            if not client.pending and client in self._clients:
                self._drop(client)
            return
        offered = [p.strip() for p in headers.get("sec-websocket-protocol", "").split(",")]
        client.binary = "can.binary+json.v1" in offered or not any(offered)
        protocol = "can.binary+json.v1" if client.binary else "can.json.v1"
        self._send(
            client,
            (
                "HTTP/1.1 101 Switching Protocols\r\nUpgrade: WebSocket\r\n"
                "Connection: Upgrade\r\n"
                f"Sec-WebSocket-Accept: {accept_key(key)}\r\n"
                f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n"
            ).encode(),
        )
        client.upgraded = True
        client.inbox = bytearray(rest)

    def _frames(self, client: RelayClient) -> None:
        buf = client.inbox
        pos = 0
        while client in self._clients and not client.closing and client.credit >= 0:
            header = frame_header(buf, pos)
            if header is None:
                break
            at, length = header
            if length > self.limits.max_message_bytes:
                self._rejected["too_large"] += 1
                self._drop(client)
                return
            b1, masked = buf[pos], buf[pos + 1] & 0x80
            mask = bytes(buf[at - 4 : at]) if masked else b""
            end = at + length
            if end > len(buf):
                break
            pos = end
            opcode = b1 & 0x0F
            if not masked:
                self._rejected["unmasked"] += 1
            elif b1 & 0x70 or not b1 & 0x80 or opcode not in (_TEXT, _BINARY, _CLOSE, _PING, _PONG):
                self._rejected["bad_opcode"] += 1  # no extensions, no fragments
            elif opcode >= _CLOSE and length > 125:
                self._rejected["bad_opcode"] += 1
            else:
                self._on_frame(client, opcode, unmask(buf[at:end], mask))
        if client in self._clients:
            del buf[:pos]

    # ------------------------------------------------------------------ protocol
    def _on_frame(self, client: RelayClient, opcode: int, payload: bytes) -> None:
        try:
            if opcode == _BINARY:
                self._relay(client, frame_from_binary(payload))
            elif opcode == _TEXT:
                self._on_event(client, *parse_event(payload))
            elif opcode == _PING:
                self._send(client, frame_bytes(_PONG, payload))
            elif opcode == _CLOSE:
                client.closing = True
                self._send_now(client, frame_bytes(_CLOSE, payload[:2]))
                with contextlib.suppress(OSError):
                    client.sock.shutdown(socket.SHUT_WR)
                if not client.pending:
                    self._drop(client)
        except RelayInputError as err:
            self._reject(client, err)
            if opcode == _TEXT and client in self._clients:
                self._send_event(client, "error", str(err))

    def _on_event(self, client: RelayClient, kind: str, payload: Any) -> None:
        if kind == "bus_request":
            client.joined = True
            info = f"drillbench relay channel {self.channel!r}"
            self._send_event(client, "bus_response", {"channel_info": info})
        elif kind == "message":
            self._relay(client, frame_from_json(payload))
        elif kind == "periodic_start":
            start = periodic_start(payload, self.limits.min_period_s)
            self._tasks.start(client, start, time.monotonic())
        elif kind == "periodic_stop":
            self._tasks.stop(client, periodic_stop(payload))
        else:
            raise RelayInputError("unknown_event", f"unknown event type {kind[:40]!r}")

    def _send_event(self, client: RelayClient, kind: str, payload: Any) -> None:
        reply = json.dumps({"type": kind, "payload": payload})
        self._send(client, frame_bytes(_TEXT, reply.encode()))

    def _relay(self, sender: RelayClient, frame: CanFrame) -> None:
        """Send ``frame`` to every other joined client, stamped now (one frame off the
        sender's credit)."""
        if not sender.joined:
            raise RelayInputError("not_joined", "a frame before bus_request")
        sender.charge(self.limits)
        owner = self._owners.claim(sender, frame.arbitration_id, frame.is_extended_id)
        if owner is not sender:
            raise RelayInputError(
                "not_owner",
                f"id 0x{frame.arbitration_id:X} is sent by {owner.address}: one sender per id",
            )
        self.frames += 1
        now = time.time()
        binary = None
        text = None
        clients = self._clients
        if clients[0] is not sender:
            # The latest sender first: in a lockstep ping-pong it is the one waiting for
            # this frame, and a recorder that only listens is woken after it.  (Rebound,
            # not changed in place: stats() copies the list from another thread.)
            self._clients = clients = [sender, *(c for c in clients if c is not sender)]
        for client in tuple(clients):
            if client is sender or not client.joined or client.closing:
                continue
            if client.binary:
                if binary is None:
                    binary = frame_bytes(_BINARY, frame.binary(now))
                self._send(client, binary, sender)
            else:
                if text is None:
                    text = frame_bytes(_TEXT, frame.json_event(now).encode())
                self._send(client, text, sender)

    def _run_timers(self) -> None:
        for task in self._tasks.due(time.monotonic(), self._clients):
            if task.client not in self._clients:  # dropped by a send before it
                continue
            task.client.refill(self.limits)
            if task.client.credit < 0:  # its tasks count against its rate too: skip one
                self._counts["throttled"] += 1
                continue
            try:
                self._relay(task.client, task.frame)
            except RelayInputError as err:  # started before bus_request
                self._reject(task.client, err)


class RelayServerThread(ServedInThread):
    """The relay in a thread of this process (as ``RemoteServerThread``).

    Parameters
    ----------
    host : str
        Loopback address to bind.
    port : int
        TCP port; 0 lets the kernel choose a free one.
    channel : str, optional
        Name reported to clients.
    limits : RelayLimits, optional
        What clients are granted.
    """

    def __init__(
        self,
        host: str = LOOPBACK,
        port: int = 0,
        channel: str | None = None,
        limits: RelayLimits | None = None,
    ) -> None:
        self.channel = channel or "drillbench-relay"
        self._server = RelayServer(host, port, self.channel, limits)
        self._serve("can-relay")

    @property
    def alive(self) -> bool:
        """Whether the serving thread runs."""
        return self._thread.is_alive()

    def stats(self) -> dict[str, Any]:
        """The relay's counters (:meth:`RelayServer.stats`)."""
        return self._server.stats()

    def _close_server(self) -> None:
        self._server.close()  # and every client connection
