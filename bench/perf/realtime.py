"""``drillbench perf realtime``: the HIL loop on the realtime clock at 1 kHz and at 100 Hz.

``paper-c`` over the ``remote`` bus (the bench's loopback relay) and, at 1 kHz with
recording off, over the ``udp`` bus (no relay); plant, controller and orchestrator as in
``drillbench run --clock realtime``; a minute each (``--quick``: 5 s).
Per case, from the plant's schedule (:class:`drivers.clocks.Schedule`):

* ``lateness_p50_us`` / ``p99`` / ``max``: how late the plant woke up for its deadlines;
* ``overruns``: deadlines it skipped (woken up more than a period late: the lateness
  after one is taken from the latest deadline, so it stays under a period), and
  ``overruns_per_min``; ``late_over_1ms``: whether any wake-up was more than 1 ms late
  (at 1 kHz, any overrun);
* ``watchdog_trips``: commands that stayed away for the watchdog's time (100 ms);
* ``superseded``: measurements the controller, behind, did not answer (a newer one waited);
* ``faults``: frame faults the nodes counted (late or unmatched measurements), and the
  run's ``status`` (``disturbed`` when they count against the run; ``failed: …`` with
  the error when a node gave up, e.g. a lockstep-style handshake timeout, and no figures);
* ``plant_cpu_us_per_tick``: the plant process's CPU time per wake-up.

Targets (issue 17, on a quiet machine): at 1 kHz, lateness p99 ≤ 100 µs and no wake-up
more than 1 ms late over 60 s.  docs/performance.md says what bounds them.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

from bench.config import load_scenario
from bench.errors import BenchError
from bench.session.options import RunOptions
from bench.session.orchestrator import run_scenario

#: (case, control period in ms, recording, bus).
CASES = (
    ("1 kHz, recording off", 1.0, False, "remote"),
    ("1 kHz, MCAP", 1.0, True, "remote"),
    ("100 Hz, MCAP", 10.0, True, "remote"),
    ("1 kHz, recording off, udp", 1.0, False, "udp"),
)


def realtime_row(
    case: str, period_ms: float, record: bool, sim_s: float, folder: Path, bus: str = "remote"
) -> dict:
    """One realtime run of ``paper-c`` at ``period_ms`` for ``sim_s`` s, as a table row."""
    scenario = load_scenario("paper-c", [("control_period_s", period_ms / 1e3)])
    options = RunOptions(bus=bus, clock="realtime", duration_s=sim_s, out_dir=folder, record=record)
    try:
        outcome = run_scenario(scenario, options)
    except BenchError as err:  # a run that fails is a figure of this benchmark too
        return _row(case, period_ms, sim_s, {}, {}, f"failed: {err}")
    metrics = outcome.metrics
    return _row(case, period_ms, sim_s, metrics.get("realtime", {}), metrics.get("bus", {}),
                outcome.status)  # fmt: skip


def _row(
    case: str, period_ms: float, sim_s: float, rt: dict[str, Any], bus: dict[str, Any], status: str
) -> dict:
    ticks = int(rt.get("ticks", 0))
    wall_s = float(rt.get("plant_wall_s", math.nan))
    overruns = int(rt.get("overruns", 0))
    lateness_max = float(rt.get("jitter_max_us", math.nan))
    return {
        "case": case,
        "sim_s": sim_s,
        "ticks": ticks,
        "lateness_p50_us": float(rt.get("jitter_p50_us", math.nan)),
        "lateness_p99_us": float(rt.get("jitter_p99_us", math.nan)),
        "lateness_max_us": lateness_max,
        "late_over_1ms": bool(lateness_max > 1000.0 or (overruns > 0 and period_ms <= 1.0)),
        "overruns": overruns,
        "overruns_per_min": 60.0 * overruns / wall_s if wall_s > 0 else math.nan,
        "watchdog_trips": int(rt.get("watchdog_trips", 0)),
        "superseded": int(rt.get("measurements_superseded", 0)),
        "faults": int(bus.get("faults_plant", 0)) + int(bus.get("faults_controller", 0)),
        "status": status,
        "plant_cpu_us_per_tick": 1e6 * float(rt.get("plant_cpu_s", math.nan)) / max(ticks, 1),
        "priority": rt.get("priority") or "normal",
    }


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: each of :data:`CASES` for a minute (5 s with ``--quick``)."""
    sim_s = 5.0 if getattr(args, "quick", False) else 60.0
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-realtime-") as tmp:
        return [
            realtime_row(case, period_ms, record, sim_s, Path(tmp) / f"case-{i}", bus)
            for i, (case, period_ms, record, bus) in enumerate(CASES)
        ]
