"""A node's port on the bus: python-can bus + codec + link, with fault counting.

The port is the only thing a node talks to.  It sends frames by name and physical
values, and hands back decoded frames; bad frames are counted per kind
(:class:`~drivers.faults.FaultCounter`) and never reach the node.  A frame with an id
that this node is the DBC's sender of is an impostor's (a port never receives its own
frames): counted as ``impostor`` and dropped.  Link impairments
happen here (:class:`~drivers.link.Link`): in realtime the port holds frames back in
two small heaps, released while the node waits in :meth:`Port.receive`, so a node
needs no thread.

``tap``, when given, sees every frame the port receives from the bus (before the link)
and every frame it puts on the bus, raw and decoded: a hook for in-process recording.
Other processes record by opening their own bus on the same config string.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from bench.errors import BusError
from bench.units import NS_PER_S
from drivers.codec import Codec, DecodedFrame
from drivers.faults import (
    CrcError,
    DlcError,
    FaultCounter,
    FrameFaultError,
    ImpostorFrameError,
    UnknownFrameError,
)
from drivers.link import Link

logger = logging.getLogger(__name__)


class BusLostError(BusError):
    """The bus failed while a node was using it (the server went away, the link is down)."""

    exit_code = 1


@dataclass(frozen=True, slots=True)
class FrameEvent:
    """One frame seen by a port (for :attr:`Port.tap`).

    Attributes
    ----------
    direction : {"rx", "tx"}
        Received from the bus, or put on it.
    node : str
        The port's node name.
    message : can.Message
        The raw frame (python-can's timestamp: receive time for rx).
    frame : DecodedFrame, optional
        The frame decoded through the DBC, when it decodes.
    fault : FrameFaultError, optional
        Why the port rejected it: it does not decode, or it decodes but is an
        impostor's (then ``frame`` is set too).
    monotonic_ns : int
        When the port saw it (``time.monotonic_ns``).
    """

    direction: str
    node: str
    message: can.Message
    frame: DecodedFrame | None
    fault: FrameFaultError | None
    monotonic_ns: int


Tap = Callable[[FrameEvent], None]

#: Frames already waiting that are still read past a deadline before it counts (a flood
#: bound): by :meth:`Port.receive` within a call, by the node loop across calls
#: (:meth:`drivers.runtime.NodeLoop.poll`).
LATE_READS = 64


class Port:
    """Send and receive drillbench frames on one bus.

    Parameters
    ----------
    bus : can.BusABC
        An open python-can bus (the port does not own it unless ``own_bus``).
    codec : Codec
        The contract, with this bench's node offset.
    node : str
        Node name for logs and fault counts (``plant``, ``controller``).
    link : Link, optional
        Impairments this node's side applies.
    tap : callable, optional
        Called with a :class:`FrameEvent` for every frame in and out.
    own_bus : bool
        Shut the bus down in :meth:`close`.
    send_timeout_s : float
        How long a send may wait for room in the interface's queue, s.
    """

    def __init__(
        self,
        bus: Any,
        codec: Codec,
        *,
        node: str,
        link: Link | None = None,
        tap: Tap | None = None,
        own_bus: bool = False,
        send_timeout_s: float = 0.05,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.bus = bus
        self._hold = getattr(bus, "hold", None)  # looked up once: together() runs each step
        self.codec = codec
        self.node = node
        self.link = link
        self.tap = tap
        self.own_bus = own_bus
        self.send_timeout_s = send_timeout_s
        self.clock = clock
        self.faults = FaultCounter(node)
        #: Called with every fault counted (after counting), e.g. to latch a status bit.
        self.on_fault: Callable[[FrameFaultError], None] | None = None
        self.frames_rx = 0
        self.frames_tx = 0
        self._ids = {name: codec.frame_id(name) for name in codec.frames}
        #: Ids this node is the sender of: received, they are an impostor's.
        self.own_ids = frozenset(self._ids[n] for n in codec.frames_sent_by(node))
        self._seq = itertools.count()
        # realtime link: (release_ns, order, payload)
        self._outgoing: list[tuple[int, int, str, dict[str, Any], int | None]] = []
        self._incoming: list[tuple[int, int, DecodedFrame]] = []
        self._realtime = link is not None and link.clock == "realtime"
        self._closed = False

    # ------------------------------------------------------------------ faults
    def count_fault(self, fault: FrameFaultError) -> None:
        """Count (and log) a fault found by the node itself (stale, repeated…)."""
        self.faults.count(fault)
        if self.on_fault is not None:
            self.on_fault(fault)

    # ------------------------------------------------------------------ send
    def send(
        self,
        name: str,
        values: Mapping[str, Any],
        *,
        t_ns: int | None = None,
        step: int | None = None,
    ) -> Any:
        """Encode and send frame ``name``; returns the :class:`can.Message` sent, or
        ``None`` when the link dropped or holds it back.

        Parameters
        ----------
        name : str
            Frame name.
        values : mapping
            Physical value of every signal but the CRC.
        t_ns : int, optional
            Simulated time of the sample, ns (lockstep links need it).
        step : int, optional
            The full step of a frame with a step (its CRC covers it; see
            :meth:`drivers.codec.Codec.encode`).
        """
        link = self.link
        if link is not None and link.applies_to(name):
            if link.clock == "lockstep":
                if t_ns is None:
                    raise ValueError(f"{self.node}: a lockstep link needs t_ns to send {name}")
                values = link.hold(name, values, t_ns)
            else:
                now = self.clock()
                release = link.admit(name, now)
                if release is None:
                    return None
                if release > now:
                    heapq.heappush(
                        self._outgoing, (release, next(self._seq), name, dict(values), step)
                    )
                    return None
                values = link.quantise(name, values)
        return self._transmit(name, values, step)

    def together(self) -> contextlib.AbstractContextManager[Any]:
        """Frames sent in the block reach the bus together at its end, where the bus can
        (the ``remote`` client writes them in one go: :mod:`drivers.remote_client`);
        elsewhere each goes out as it is sent."""
        return self._hold() if self._hold is not None else contextlib.nullcontext()

    def _transmit(self, name: str, values: Mapping[str, Any], step: int | None = None) -> Any:
        data = self.codec.encode(name, values, step=step)
        msg = can.Message(
            arbitration_id=self._ids[name], data=data, is_extended_id=False, dlc=len(data)
        )
        self.resend(msg)
        return msg

    def resend(self, msg: Any) -> None:
        """Put an already encoded frame on the bus again (lockstep retries)."""
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except KeyboardInterrupt:  # a stop (Ctrl-C, a case's SIGTERM), not a lost bus
            raise
        except Exception as err:  # every backend has its own errors; all mean the same
            raise BusLostError(f"{self.node}: cannot send on {self._bus_name()}: {err}") from err
        self.frames_tx += 1
        if self.tap is not None:
            frame = self.codec.decode(msg.arbitration_id, msg.data)
            self.tap(FrameEvent("tx", self.node, msg, frame, None, self.clock()))

    def _release_outgoing(self, now: int) -> None:
        while self._outgoing and self._outgoing[0][0] <= now:
            _, _, name, values, step = heapq.heappop(self._outgoing)
            assert self.link is not None
            self._transmit(name, self.link.quantise(name, values), step)

    # ------------------------------------------------------------------ receive
    def receive(self, until_ns: int, *, spin_ns: int = 0) -> DecodedFrame | None:
        """The next good frame, or ``None`` once the monotonic clock reaches ``until_ns``.

        Blocks in the bus until ``until_ns - spin_ns``, then polls without blocking
        (``spin_ns`` > 0 buys wake-up precision near a deadline; it never spins longer).
        Frames held back by a realtime link are released on time while waiting.
        """
        clock = self.clock
        # Past the deadline, frames already waiting are still read (up to a bound, so a
        # flood cannot starve the caller): a consumer that read one frame per call would
        # fall behind a bus carrying garbage.
        drained = False
        late_reads = 0
        while True:
            now = clock()
            if self._realtime:
                self._release_outgoing(now)
                if self._incoming and self._incoming[0][0] <= now:
                    frame = heapq.heappop(self._incoming)[2]
                    assert self.link is not None
                    return _with_values(frame, self.link.quantise(frame.name, frame.values))
            if now >= until_ns:
                if drained or late_reads >= LATE_READS:
                    return None
                late_reads += 1
            wake = until_ns
            if self._outgoing:
                wake = min(wake, self._outgoing[0][0])
            if self._incoming:
                wake = min(wake, self._incoming[0][0])
            remaining = wake - now
            timeout = 0.0 if remaining <= spin_ns else (remaining - spin_ns) / NS_PER_S
            try:
                msg = self.bus.recv(timeout)
            except KeyboardInterrupt:  # a stop (Ctrl-C, a case's SIGTERM), not a lost bus
                raise
            except Exception as err:
                raise BusLostError(
                    f"{self.node}: cannot receive on {self._bus_name()}: {err}"
                ) from err
            drained = msg is None
            if drained:
                continue
            frame = self._decode(msg)
            if frame is None:
                continue
            link = self.link
            if self._realtime and link is not None and link.applies_to(frame.name):
                rx = clock()
                release = link.admit(frame.name, rx)
                if release is None:
                    continue
                if release > rx:
                    heapq.heappush(self._incoming, (release, next(self._seq), frame))
                    continue
                return _with_values(frame, link.quantise(frame.name, frame.values))
            return frame

    def admit(self, frame: DecodedFrame, t_ns: int) -> DecodedFrame:
        """A received frame as the link delivers it at simulated time ``t_ns`` (lockstep).

        Call it only for frames the node accepts (after its sequence checks), once
        per frame and step; in realtime (or without a link) the frame is returned as is.
        """
        link = self.link
        if link is None or link.clock != "lockstep" or not link.applies_to(frame.name):
            return frame
        return _with_values(frame, link.hold(frame.name, frame.values, t_ns))

    def _decode(self, msg: Any) -> DecodedFrame | None:
        self.frames_rx += 1
        fault: FrameFaultError | None = None
        frame = None
        try:
            if msg.is_error_frame or msg.is_remote_frame:
                kind = "error" if msg.is_error_frame else "remote"
                raise UnknownFrameError(
                    f"{kind} frame id 0x{msg.arbitration_id:03X}", frame_id=msg.arbitration_id
                )
            if msg.is_fd:
                raise DlcError(
                    f"CAN FD frame id 0x{msg.arbitration_id:03X}: the contract is classical CAN",
                    frame_id=msg.arbitration_id,
                )
            frame = self.codec.decode(
                msg.arbitration_id,
                msg.data,
                is_extended_id=msg.is_extended_id,
                timestamp=msg.timestamp,
            )
            # Our bus never gives us our own frames (the bench opens none with
            # receive_own_messages), so our id coming in is another sender's.  Not is_rx:
            # python-can's SocketCAN sets is_rx=False on every frame created on this host
            # (MSG_DONTROUTE), another process's too: on vcan0, on every frame.
            if frame.frame_id in self.own_ids:
                raise ImpostorFrameError(
                    f"{frame.name} (id 0x{frame.frame_id:03X}) from another sender: only "
                    f"the {self.node} sends it",
                    frame=frame.name,
                    frame_id=frame.frame_id,
                )
        except FrameFaultError as err:
            fault = err
        if self.tap is not None:
            self.tap(FrameEvent("rx", self.node, msg, frame, fault, self.clock()))
        if fault is not None:
            self.count_fault(fault)
            return None
        return frame

    def check_step(self, frame: DecodedFrame, step: int) -> bool:
        """Whether ``frame`` (one with a step) was sent for step ``step``; counts a ``crc``
        fault when not (see :meth:`drivers.codec.Codec.check_step`)."""
        try:
            self.codec.check_step(frame, step)
        except CrcError as err:
            self.count_fault(err)
            return False
        return True

    # ------------------------------------------------------------------ misc
    @property
    def pending(self) -> int:
        """Frames a realtime link still holds back."""
        return len(self._outgoing) + len(self._incoming)

    def _bus_name(self) -> str:
        return str(getattr(self.bus, "channel_info", type(self.bus).__name__))

    def close(self) -> None:
        """Shut the bus down if this port owns it."""
        if not self._closed and self.own_bus:
            from drivers.bus import close_bus

            close_bus(self.bus)
        self._closed = True

    def __enter__(self) -> Port:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _with_values(frame: DecodedFrame, values: dict[str, Any]) -> DecodedFrame:
    return DecodedFrame(frame.name, frame.frame_id, values, frame.timestamp, frame.data)


def open_port(
    node: str,
    bus: str | Any,
    *,
    clock: str,
    link: Any = None,
    paths: Any = ("command", "measurement"),
    node_offset: int = 0,
    tap: Tap | None = None,
    run_id: int = 0,
) -> Port:
    """A node's port: a bus from a config string (then owned by the port) or an open bus,
    the codec of bench ``node_offset`` and run ``run_id`` (every node of a run must share
    it: see ``docs/bus/integrity.md``), and the link's ``paths`` (a
    :class:`~drivers.impairments.LinkImpairments` or ``None``) on ``clock``."""
    from drivers.bus import open_bus

    codec = Codec(node_offset, run_id=run_id)
    owned = isinstance(bus, str)
    can_bus = open_bus(bus) if owned else bus
    impaired = Link(link, codec, paths=paths, clock=clock) if link is not None else None
    return Port(can_bus, codec, node=node, link=impaired, tap=tap, own_bus=owned)
