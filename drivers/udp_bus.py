"""The ``udp`` bus: CAN frames as datagrams between the members on 127.0.0.1, no relay.

A member is a UDP socket bound to ``127.0.0.1`` and a free port.  The bus's channel is a
folder, the *member folder*: each member puts a file named by its port there, and sends
every frame it sends to every other member's port, one datagram each.  So a frame goes
from its sender to its readers in one hop, as on SocketCAN, where ``--bus remote`` takes
two (the sender to the relay, the relay to each reader): in a lockstep run that halves the
wake-ups of a step (``docs/performance.md``).

Contract, the one SocketCAN's vcan gives:

* every member receives every frame the others send, each sender's frames in the order it
  sent them; a member does not receive its own;
* no flow control: a member whose receive queue is full loses what arrives (its queue is
  made large, :func:`drivers.receive_buffer.large_receive_buffer`);
* frames of two senders may reach two readers in different orders (vcan has one order).

Membership: a new member writes its file and lists the folder; a member lists it again
before a send when the folder changed since (one ``stat``), so it sends to whoever joined.
Creating before listing means two members joining at once still see each other.  A
member also sends a one-byte *join* datagram to each member it finds (read with the
frames: a member that only listens learns of a new one from it).  A member that closes
sends *leave* and removes its file; a member that crashed leaves its file behind, and the
others keep sending into its port: harmless on loopback.

Open it with ``--bus udp`` (a run makes the folder and removes it after) or
``--bus udp:FOLDER`` to join one; other programs (an external ECU) open it through
python-can, which finds this class by its ``can.interface`` entry point:
``can.Bus(interface="udp", channel=FOLDER)``.  Nothing is sent beyond 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import struct
import time
from pathlib import Path
from typing import Any

import can
from can.interfaces.socketcan.constants import SO_TIMESTAMPNS

from bench.errors import BusError
from drivers.loopback import LOOPBACK
from drivers.receive_buffer import large_receive_buffer

#: The id with python-can's flags in its top bits, the DLC, the FD flags; then the data.
#: A frame's time is when the kernel queued it for this member, as on SocketCAN.
_HEADER = struct.Struct("<IBB")
#: Each datagram's arrival time (python-can's SocketCAN constant: Python does not name
#: it), seconds and nanoseconds of the wall clock.
_STAMP = struct.Struct("@qq")
_ANCILLARY = socket.CMSG_SPACE(_STAMP.size)
_EXTENDED, _REMOTE, _ERROR = 1 << 31, 1 << 30, 1 << 29
_ID_MASK = (1 << 29) - 1
_FD, _BRS, _ESI = 1, 2, 4
_JOIN, _LEAVE = b"J", b"L"
#: Largest datagram a member reads: a CAN FD frame is 6 + 64 bytes.
_MAX_DATAGRAM = 128
#: A folder's time stamp ticks coarsely (a jiffy, 1-10 ms): a member that joins in the tick
#: of a listing leaves the stamp as it was, so a listing made within this of the stamp is
#: made again this much later, ns.
_STAMP_TICK_NS = 20_000_000


class UdpBus(can.BusABC):
    """A member of a ``udp`` bus (module docstring: the contract).

    Parameters
    ----------
    channel : str
        The member folder (it must exist).
    receive_own_messages : bool
        Refused when true: a port takes its own ids coming in as an impostor's.
    **kwargs
        python-can's (``can_filters``…).

    Raises
    ------
    BusError
        The folder does not exist or is not writable.
    """

    def __init__(self, channel: Any, receive_own_messages: bool = False, **kwargs: Any) -> None:
        if receive_own_messages:
            raise BusError(f"udp:{channel}: receive_own_messages is not supported")
        folder = Path(str(channel))
        if not folder.is_dir():
            raise BusError(
                f"udp:{channel}: no such member folder (a run makes one with --bus udp; "
                f"udp:FOLDER joins an existing one)"
            )
        self._folder = folder
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((LOOPBACK, 0))
            self._sock.setblocking(False)
            self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            large_receive_buffer(self._sock)
            self.port = self._sock.getsockname()[1]
            self._file = folder / str(self.port)
            self._file.write_text(f"{os.getpid()}\n")
            stamp_ns = os.stat(folder).st_mtime_ns
        except OSError as err:
            self._sock.close()
            raise BusError(f"udp:{channel}: cannot join: {err}") from err
        self._peers: tuple[tuple[str, int], ...] = ()
        self._stamp_ns = -1
        self._rescan_at = 0.0
        self._rescan(stamp_ns)
        for peer in self._peers:
            self._control(_JOIN, peer)
        self.channel_info = f"udp:{folder} (127.0.0.1:{self.port})"
        self._channel = str(channel)
        super().__init__(channel=str(channel), **kwargs)

    # ------------------------------------------------------------------ members
    @property
    def peers(self) -> tuple[int, ...]:
        """The ports of the other members this one sends to."""
        return tuple(port for _, port in self._peers)

    def _refresh(self) -> None:
        """List the folder again if it changed since the last listing."""
        try:
            stamp = os.stat(self._folder).st_mtime_ns
        except OSError:  # the run removed it: the members it listed stay
            return
        if stamp != self._stamp_ns or time.monotonic() >= self._rescan_at:
            self._rescan(stamp)

    def _rescan(self, stamp_ns: int) -> None:
        """List the folder, whose time stamp (``os.stat``) was ``stamp_ns``."""
        self._stamp_ns = stamp_ns
        ports = []
        with contextlib.suppress(OSError):
            for entry in os.scandir(self._folder):
                if entry.name.isdigit() and int(entry.name) != self.port:
                    ports.append(int(entry.name))
        self._peers = tuple((LOOPBACK, port) for port in sorted(ports))
        recent = time.time_ns() - self._stamp_ns < _STAMP_TICK_NS
        self._rescan_at = time.monotonic() + (_STAMP_TICK_NS / 1e9 if recent else float("inf"))

    def _control(self, what: bytes, peer: tuple[str, int]) -> None:
        with contextlib.suppress(OSError):
            self._sock.sendto(what, peer)

    def _on_control(self, what: bytes, peer: tuple[str, int]) -> None:
        if what == _JOIN and peer not in self._peers:
            self._peers = (*self._peers, peer)
        elif what == _LEAVE:
            self._peers = tuple(p for p in self._peers if p != peer)

    # ------------------------------------------------------------------ frames
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every other member (one datagram each)."""
        can_id = msg.arbitration_id & _ID_MASK
        if msg.is_extended_id:
            can_id |= _EXTENDED
        if msg.is_remote_frame:
            can_id |= _REMOTE
        if msg.is_error_frame:
            can_id |= _ERROR
        flags = (_FD if msg.is_fd else 0) | (_BRS if msg.bitrate_switch else 0)
        flags |= _ESI if msg.error_state_indicator else 0
        data = _HEADER.pack(can_id, msg.dlc, flags) + bytes(msg.data)
        self._refresh()
        sock = self._sock
        for peer in self._peers:
            try:
                sock.sendto(data, peer)
            except BlockingIOError as err:
                raise can.CanOperationError(
                    f"{self.channel_info}: send buffer full, frame 0x{msg.arbitration_id:X} "
                    f"not sent to 127.0.0.1:{peer[1]}"
                ) from err

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self._sock
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                data, ancillary, _, peer = sock.recvmsg(_MAX_DATAGRAM, _ANCILLARY)
            except BlockingIOError:
                wait = None if deadline is None else deadline - time.monotonic()
                if wait is not None and wait <= 0:
                    return None, False
                if not select.select([sock], [], [], wait)[0]:
                    return None, False
                continue
            if len(data) == 1:
                self._on_control(data, peer)
                continue
            if len(data) < _HEADER.size:
                continue  # not a member's frame: nothing on 127.0.0.1 sends us these
            can_id, dlc, flags = _HEADER.unpack_from(data)
            stamp = None
            for level, kind, value in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    seconds, nanoseconds = _STAMP.unpack_from(value)
                    stamp = seconds + nanoseconds * 1e-9
            msg = can.Message(
                timestamp=time.time() if stamp is None else stamp,
                arbitration_id=can_id & _ID_MASK,
                is_extended_id=bool(can_id & _EXTENDED),
                is_remote_frame=bool(can_id & _REMOTE),
                is_error_frame=bool(can_id & _ERROR),
                dlc=dlc,
                data=data[_HEADER.size :],
                is_fd=bool(flags & _FD),
                bitrate_switch=bool(flags & _BRS),
                error_state_indicator=bool(flags & _ESI),
                channel=self._channel,
                is_rx=True,
            )
            return msg, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Leave the bus: tell the members, remove this member's file, close."""
        if self._is_shutdown:
            return
        for peer in self._peers:
            self._control(_LEAVE, peer)
        with contextlib.suppress(OSError):
            self._file.unlink()
        self._sock.close()
        super().shutdown()
