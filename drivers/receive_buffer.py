"""A socket's receive queue made large: a member of a bus without flow control (SocketCAN,
the ``udp`` bus) that falls behind loses frames once its queue is full.

Why the size: ``docs/bus/integrity.md``.
"""

from __future__ import annotations

import contextlib
import socket

#: Receive buffer a bus member asks for, bytes: a member that falls behind (an
#: orchestrator recording under emulation) loses frames once its socket's queue is full,
#: and vcan has no flow control.  About 19 000 frames at the kernel's ~220 B per frame.
RCVBUF_BYTES = 4 << 20
#: Linux's SO_RCVBUFFORCE (asm-generic/socket.h; Python does not name it): beyond
#: net.core.rmem_max, with CAP_NET_ADMIN.
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


def large_receive_buffer(sock: socket.socket, size: int = RCVBUF_BYTES) -> int:
    """Ask for a receive buffer of ``size`` bytes on ``sock`` (``SO_RCVBUFFORCE`` where
    permitted, else ``SO_RCVBUF``, which the kernel caps at ``net.core.rmem_max``); returns
    what the kernel gave (it reports twice the size asked, its bookkeeping included)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, size)
    except OSError:  # not root (EPERM), or no such option
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
