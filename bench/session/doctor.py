"""What this machine offers the bench: the checks behind ``drillbench doctor``.

Each check is a function ``check(options) -> Check`` registered in :data:`CHECKS` by
name (imported lazily, like every registry here); ``bench/cli/doctor_cmd.py`` prints them.
``realtime`` measures whether this machine holds a control loop at 100 Hz and 1 kHz.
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
from bench.units import NS_PER_S, seconds_to_ns

#: name -> "module:function"; run in this order.
CHECKS: dict[str, str] = {
    "bus": "bench.session.doctor:check_bus",
    "realtime": "bench.session.doctor:check_realtime",
    "versions": "bench.session.doctor:check_versions",
}

#: Control rates the realtime check measures, Hz.
REALTIME_RATES_HZ = (100, 1000)
#: A rate is held when no deadline is missed and p99 lateness stays within this share of
#: the period.
REALTIME_P99_SHARE = 0.1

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
    """The outcome of one check: a title, lines for people, data for JSON.

    ``summary`` qualifies the verdict on the title line when the lines below would seem
    to contradict it (``ok at 100 Hz; 1000 Hz does NOT hold real time``).
    """

    name: str
    ok: bool
    lines: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    summary: str = ""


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
    from drivers.canconfig import configured_bus

    kernel_ok, _ = kernel_can_support()
    try:
        configured = configured_bus()
        choice = choose_auto()
    except BenchError as err:  # python-can's configuration names no bus it knows
        return Check("bus", False, [f"python-can's configuration: {err}"], {"error": str(err)})
    lines = [f"auto picks: {choice.spec}", f"  why: {choice.reason}"]
    if configured is None and not any(s.usable for s in choice.candidates):
        lines.append("  to create vcan0 (root, and a kernel with CAN support):")
        lines += [f"    {cmd}" for cmd in VCAN_SETUP]
        lines.append("  or --bus udp: no relay, SocketCAN's two hops a lockstep step (one machine)")
    data: dict[str, Any] = {
        "auto": str(choice.spec),
        "reason": choice.reason,
        "python_can_config": None
        if configured is None
        else {"interface": configured.interface, "channel": configured.channel,
              "options": dict(configured.options), "sources": dict(configured.sources)},
        "kernel_can": kernel_ok,
        "interfaces": {s.name: s.reason for s in choice.candidates},
        "vcan_setup": list(VCAN_SETUP),
    }  # fmt: skip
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

    from drivers.bus import close_bus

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
        close_bus(a)
        close_bus(b)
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


def measure_jitter(rate_hz: float, seconds: float, spin_s: float = 0.0002) -> dict[str, float]:
    """Run an empty loop on the nodes' schedule for ``seconds``; its lateness statistics.

    The loop is the realtime node's: absolute deadlines (:class:`drivers.clocks.Schedule`),
    the garbage collector frozen, a sleep until ``spin_s`` before each deadline and a poll
    of the clock for the rest.

    Returns
    -------
    dict
        ``ticks``, ``overruns`` and ``lateness_p50_us``/``_p99_us``/``_max_us`` (µs).
    """
    from drivers.clocks import Schedule, frozen_gc

    period_ns = round(NS_PER_S / rate_hz)
    spin_ns = seconds_to_ns(spin_s)
    schedule = Schedule(period_ns)
    ticks = max(1, round(seconds * rate_hz))
    clock = time.monotonic_ns
    with frozen_gc():
        schedule.start(clock())
        while schedule.index < ticks:
            deadline = schedule.next_deadline_ns
            remaining = deadline - clock()
            if remaining > spin_ns:
                time.sleep((remaining - spin_ns) / NS_PER_S)
            while clock() < deadline:
                pass
            schedule.tick(clock())
    return schedule.stats()


def check_realtime(options: Mapping[str, Any]) -> Check:
    """Whether this machine holds real time at 100 Hz and 1 kHz (loop jitter p50/p99/max).

    Options: ``realtime_s`` (seconds measured per rate, default 2), ``probe`` (False:
    report the scheduling policy only, measure nothing).  The check passes when 100 Hz
    (the default control rate) holds; 1 kHz is reported.
    """
    import os

    from drivers.clocks import try_realtime_priority

    notice = try_realtime_priority()
    fifo = notice.startswith("SCHED_FIFO priority")
    lines = [f"scheduling: {notice}"]
    data: dict[str, Any] = {"priority": notice, "rates": {}}
    ok = True
    try:
        if not options.get("probe", True):
            lines.append("not measured (--no-probe)")
            return Check("realtime", True, lines, data)
        seconds = float(options.get("realtime_s") or 2.0)
        for rate in REALTIME_RATES_HZ:
            stats = measure_jitter(rate, seconds)
            period_us = 1e6 / rate
            holds = stats["overruns"] == 0 and stats["lateness_p99_us"] <= (
                REALTIME_P99_SHARE * period_us
            )
            data["rates"][str(rate)] = {**stats, "holds": holds}
            lines.append(
                f"{rate:>5} Hz: jitter p50 {stats['lateness_p50_us']:.0f} µs, "
                f"p99 {stats['lateness_p99_us']:.0f} µs, max {stats['lateness_max_us']:.0f} µs, "
                f"{stats['overruns']:.0f} overruns in {seconds:g} s: "
                f"{'holds' if holds else 'does NOT hold'} real time"
            )
            if rate == REALTIME_RATES_HZ[0]:
                ok = holds
        if not fifo:
            lines.append(
                "  (nodes run at normal priority here: CAP_SYS_NICE or an rtprio limit "
                "lets them have SCHED_FIFO)"
            )
    finally:
        if fifo:  # back to normal for the rest of the doctor
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return Check("realtime", ok, lines, data, _realtime_summary(data["rates"]))


def _realtime_summary(rates: Mapping[str, Mapping[str, Any]]) -> str:
    """What holds and what does not, for the title line (the check is on the first rate)."""
    if not rates:
        return ""
    held = [r for r, s in rates.items() if s["holds"]]
    missed = [r for r, s in rates.items() if not s["holds"]]
    first = str(REALTIME_RATES_HZ[0])
    if not missed:
        return f"{' and '.join(held)} Hz hold real time"
    verdict = f"{first} Hz, the default control rate, " + (
        "holds" if first in held else "does NOT hold"
    )
    others = [r for r in missed if r != first]
    if others:
        verdict += f"; {' and '.join(others)} Hz does NOT hold real time"
    return verdict
