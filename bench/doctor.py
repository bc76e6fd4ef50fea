"""What this machine offers the bench: the checks behind ``drillbench doctor``.

Each check is a function ``check(options) -> Check`` registered in :data:`CHECKS` by
name (imported lazily, like every registry here); ``bench/doctor_cmd.py`` prints them.
A new check (realtime jitter at 100 Hz and 1 kHz, issue 5) is one more entry.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import platform
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bench.errors import BenchError

#: name -> "module:function"; run in this order.
CHECKS: dict[str, str] = {
    "bus": "bench.doctor:check_bus",
    "versions": "bench.doctor:check_versions",
}

#: Distributions whose versions matter to a run (reported by ``versions``).
DISTRIBUTIONS = (
    "drillbench",
    "python-can",
    "python-can-remote",
    "cantools",
    "numpy",
    "scipy",
    "mcap",
    "mcap-protobuf-support",
    "rerun-sdk",
)


@dataclass
class Check:
    """The outcome of one check: a title, lines for people, data for JSON."""

    name: str
    ok: bool
    lines: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)


def run_check(name: str, options: Mapping[str, Any]) -> Check:
    """Run the check registered as ``name``."""
    module, func = CHECKS[name].split(":")
    return getattr(importlib.import_module(module), func)(options)


def check_bus(options: Mapping[str, Any]) -> Check:
    """Which bus ``auto`` picks and why; how to create vcan0; a round trip on the bus.

    Options: ``bus`` (config string to try instead of ``auto``), ``probe`` (bool: open
    two members and time a frame round trip).
    """
    from drivers.bus import VCAN_SETUP, BusSession, choose_auto, kernel_can_support

    choice = choose_auto()
    kernel_ok, _ = kernel_can_support()
    lines = [f"auto picks: {choice.spec}", f"  why: {choice.reason}"]
    if not any(s.usable for s in choice.candidates):
        lines.append("  to create vcan0 (root, and a kernel with CAN support):")
        lines += [f"    {cmd}" for cmd in VCAN_SETUP]
    data: dict[str, Any] = {
        "auto": str(choice.spec),
        "reason": choice.reason,
        "kernel_can": kernel_ok,
        "interfaces": {s.name: s.reason for s in choice.candidates},
        "vcan_setup": list(VCAN_SETUP),
    }
    ok = True
    if options.get("probe", True):
        spec = options.get("bus") or "auto"
        try:
            with BusSession(spec) as session:
                rtt_ms = _round_trip_ms(session)
            lines.append(f"probe {spec} -> {session.spec}: frame round trip {rtt_ms:.2f} ms")
            data["probe"] = {"bus": str(session.spec), "round_trip_ms": rtt_ms}
        except BenchError as err:
            ok = False
            lines.append(f"probe {spec}: FAILED: {err}")
            data["probe"] = {"bus": spec, "error": str(err)}
    return Check("bus", ok, lines, data)


def _round_trip_ms(session: Any, count: int = 50) -> float:
    """Median time for a frame to go from one member to another and back, ms."""
    import can

    a, b = session.open(), session.open()
    try:
        samples = []
        msg = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
        for _ in range(count):
            t0 = time.perf_counter()
            a.send(msg)
            if b.recv(2.0) is None:
                raise BenchError(f"no frame came through {session.spec} within 2 s")
            b.send(msg)
            if a.recv(2.0) is None:
                raise BenchError(f"no frame came back through {session.spec} within 2 s")
            samples.append(time.perf_counter() - t0)
    finally:
        a.shutdown()
        b.shutdown()
    samples.sort()
    return samples[len(samples) // 2] * 1e3


def check_versions(options: Mapping[str, Any]) -> Check:
    """Installed versions of Python and of the distributions a run depends on."""
    versions = {"python": platform.python_version()}
    for dist in DISTRIBUTIONS:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    lines = [f"{name} {version}" for name, version in versions.items()]
    lines.append(f"platform {platform.platform()}")
    return Check("versions", True, lines, {"versions": versions, "platform": platform.platform()})
