"""The process table and its listening sockets, read from /proc (no psutil): for the leak,
orphan and port checks."""

from __future__ import annotations

import os
import socket
from pathlib import Path


def live_parents() -> dict[int, int]:
    """pid → parent pid of every live (non-zombie) process."""
    parent_of: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces, so split after the last ')'
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z":
            parent_of[int(entry.name)] = int(fields[1])
    return parent_of


def children(pid: int) -> set[int]:
    """Live direct children of ``pid``."""
    return {p for p, parent in live_parents().items() if parent == pid}


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid``."""
    parent_of = live_parents()
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        below = {p for p, pp in parent_of.items() if pp in frontier and p not in found}
        found |= below
        frontier = below
    return found


def listening_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state that process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state != "0A" or inode not in inodes:  # 0A: TCP_LISTEN
                continue
            addr_hex, port_hex = local.split(":")
            raw = bytes.fromhex(addr_hex)
            # /proc prints the address as host-order 32-bit words
            words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            out.append((socket.inet_ntop(family, words), int(port_hex, 16)))
    return out
