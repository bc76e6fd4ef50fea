"""The process table, read from /proc (no psutil): for the leak and orphan checks."""

from __future__ import annotations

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
