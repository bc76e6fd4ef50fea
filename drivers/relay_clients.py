"""What the loopback relay keeps per client, what it grants them, and who owns which id.

A client's frames to be written wait in one queue per sender, and are written in turn
(:meth:`RelayClient.fill_outbox`): a sender that floods fills its own queue only.  A
client's own sending is held to a rate by a credit (:meth:`RelayClient.charge`): the
relay stops reading a client in debt until :meth:`RelayClient.back_within`.
"""

from __future__ import annotations

import re
import select
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The contract's ids are 0x10 apart: bench n adds n (0..15) to each (drivers.codec's
#: MAX_NODE_OFFSET; the relay reads the DBC without cantools, to start fast).
_NODE_OFFSETS = range(16)
_DBC = Path(__file__).with_name("drillbench.dbc")


def contract_ids(path: Path = _DBC) -> frozenset[int]:
    """Every standard id of the DBC's frames, at every node offset."""
    bases = {int(m) for m in re.findall(r"^BO_ (\d+) ", path.read_text(), flags=re.M)}
    return frozenset(base + n for base in bases for n in _NODE_OFFSETS if base < 0x800)


@dataclass(frozen=True)
class RelayLimits:
    """What the relay grants its clients.

    Parameters
    ----------
    max_clients : int
        Connections served at once; more are refused (counted).
    max_message_bytes : int
        Longest WebSocket message taken; a longer one drops its client.
    max_queue_bytes : int
        Bytes queued for one client from one sender; frames beyond are dropped for it
        (counted).  The relay writes the senders' frames to a client in turn, so a
        sender that floods fills its own queue only: the others' frames keep their share.
    max_header_bytes : int
        Longest HTTP upgrade request.
    handshake_timeout_s : float
        A connection that has not upgraded by then is closed, s.
    min_period_s : float
        Shortest period of a periodic task, s.
    max_tasks_per_client : int
        Periodic tasks one client may run.
    max_periodic_rate_hz : float
        Frames per second all periodic tasks together may send (more than a 1 Mbit/s
        CAN bus carries, about 8000 frames/s).
    max_frames_per_s : float
        Frames per second one client may send, on average over ``burst_frames``: a
        client sending faster is not read until it is back within (TCP holds the rest
        back, as arbitration holds back a CAN node that wants more than the bus carries),
        so a flooding client cannot crowd the others' frames out.  Below what a member
        reads (a python-can-remote client decoding through a port: about 6500 frames/s
        on a loaded 2-core machine), so a flood does not bury the others' frames in its
        socket; above what a lockstep plant sends (two frames a step: 2500 steps/s).
    burst_frames : float
        How far ahead of its rate a client may get.
    owned_ids : frozenset of int, optional
        Standard ids under the one-sender rule (see :mod:`drivers.remote_relay`): by
        default the contract's (every frame of ``drivers/drillbench.dbc`` at every node
        offset); other ids pass as on a bus (a probe echoed on its own id).  ``None``:
        every id.
    max_owned_ids : int
        Ids one client may own; its frames of further ids are relayed without a claim.
    """

    max_clients: int = 32
    max_message_bytes: int = 64 * 1024
    max_queue_bytes: int = 1 << 20
    max_header_bytes: int = 16 * 1024
    handshake_timeout_s: float = 10.0
    min_period_s: float = 1e-3
    max_tasks_per_client: int = 16
    max_periodic_rate_hz: float = 10_000.0
    max_frames_per_s: float = 5_000.0
    burst_frames: float = 1_000.0
    owned_ids: frozenset[int] | None = field(default_factory=contract_ids)
    max_owned_ids: int = 2048


@dataclass(eq=False)
class RelayClient:
    """One connection of the relay: its socket, what it sent that is not handled yet,
    what waits to be written to it (per sender, in turn), its rate credit, its tasks."""

    sock: socket.socket
    address: str
    connected: float
    inbox: bytearray = field(default_factory=bytearray)
    outbox: bytearray = field(default_factory=bytearray)  # whole frames being written
    # frames waiting behind the outbox, per sender (None: the relay's own replies)
    queues: dict[Any, deque[bytes]] = field(default_factory=dict)
    queued: dict[Any, int] = field(default_factory=dict)  # their bytes, per sender
    upgraded: bool = False
    joined: bool = False  # bus_request answered
    binary: bool = True
    closing: bool = False
    dropped: int = 0  # frames not queued for it: its queue was full
    tasks: dict[int, int] = field(default_factory=dict)  # arbitration id -> task id
    owned: set[tuple[int, bool]] = field(default_factory=set)  # ids only it may send
    credit: float = 0.0  # frames it may still send (its rate budget; negative: in debt)
    credited: float = 0.0  # when the credit was last brought up to date
    paused_until: float | None = None  # not read before (over its rate)

    @property
    def pending(self) -> bool:
        """Whether anything waits to be written to it."""
        return bool(self.outbox or self.queues)

    def queued_bytes(self) -> int:
        """Bytes waiting to be written to it (safe from another thread: ``list()`` of a
        dict's int values is one step under the GIL)."""
        return len(self.outbox) + sum(list(self.queued.values()))

    def enqueue(self, data: bytes, source: Any, limit: int) -> bool:
        """Queue ``data`` from ``source`` behind what waits; False (and dropped) when that
        sender's queue is full."""
        size = self.queued.get(source, 0)
        if size + len(data) > limit:
            self.dropped += 1
            return False
        queue = self.queues.get(source)
        if queue is None:
            queue = self.queues[source] = deque()
        queue.append(data)
        self.queued[source] = size + len(data)
        return True

    def goodbye(self, close_frame: bytes, timeout_s: float = 0.2) -> bool:
        """Write what is queued for this client, then ``close_frame`` (a WebSocket close),
        blocking at most ``timeout_s``; whether it all went out."""
        self.fill_outbox(max_bytes=1 << 20)
        self.outbox += close_frame
        try:
            self.sock.settimeout(timeout_s)  # bounded: a client that reads nothing
            self.sock.sendall(self.outbox)
        except OSError:
            return False
        finally:
            self.outbox.clear()
        return True

    def fill_outbox(self, max_bytes: int = 1 << 16) -> None:
        """Move queued frames to the outbox, one per sender in turn."""
        out, queues, queued = self.outbox, self.queues, self.queued
        while queues and len(out) < max_bytes:
            for source in list(queues):
                queue = queues[source]
                data = queue.popleft()
                out += data
                queued[source] -= len(data)
                if not queue:
                    del queues[source], queued[source]

    def refill(self, limits: RelayLimits) -> None:
        """Bring its credit up to date: it grows at ``max_frames_per_s``."""
        now = time.monotonic()
        earned = (now - self.credited) * limits.max_frames_per_s
        self.credit = min(limits.burst_frames, self.credit + earned)
        self.credited = now

    def charge(self, limits: RelayLimits) -> None:
        """One frame it sent off its credit."""
        self.refill(limits)
        self.credit -= 1.0

    def back_within(self, limits: RelayLimits) -> float:
        """When (monotonic s) its credit is back to zero."""
        return self.credited - self.credit / limits.max_frames_per_s


class IdOwners:
    """One sender per id: the first client to send an id under the rule owns it until it
    disconnects (see :mod:`drivers.remote_relay`)."""

    def __init__(self, limits: RelayLimits) -> None:
        self.limits = limits
        self._owner: dict[tuple[int, bool], RelayClient] = {}  # (id, extended) -> sender

    def claim(self, sender: RelayClient, arbitration_id: int, extended: bool) -> RelayClient:
        """Who may send this id: ``sender`` (now its owner, or an id under no rule), or
        the client that owns it."""
        owned = self.limits.owned_ids
        if owned is not None and (extended or arbitration_id not in owned):
            return sender
        key = (arbitration_id, extended)
        owner = self._owner.get(key)
        if owner is None and len(sender.owned) < self.limits.max_owned_ids:
            self._owner[key] = owner = sender
            sender.owned.add(key)
        return owner or sender

    def release(self, client: RelayClient) -> None:
        """Every id ``client`` owned is free again."""
        for key in client.owned:
            if self._owner.get(key) is client:
                del self._owner[key]
        client.owned.clear()


def await_close_replies(clients: list[RelayClient], timeout_s: float = 0.5) -> None:
    """Until each client has answered a close and shut its side (EOF), bounded: a socket
    closed under a client's close reply would fail that reply (ENOTCONN)."""
    waiting = {c.sock: c for c in clients}
    deadline = time.monotonic() + timeout_s
    while waiting and (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select(list(waiting), [], [], left)
        for sock in ready:
            try:
                if not sock.recv(4096):
                    del waiting[sock]
            except OSError:
                del waiting[sock]
