"""``drillbench perf run``: the HIL session's speed, and what recording costs it.

Lockstep ``paper-c`` at 100 Hz control over the ``remote`` bus (the bench's loopback
relay), three processes on the bus (plant, controller, orchestrator) plus the relay:

* recording off (the orchestrator still reads and decodes every frame and the side
  channels, and builds the per-step table), MCAP, and MCAP + Rerun save — interleaved,
  ``repeats`` times each, the fastest of each counting, so the overhead is measured side
  by side in one run on the same machine load.  ``overhead_pct`` is the run's wall time
  (START to the end) over recording off's; ``orchestrator_cpu_s`` what the orchestrator
  process spent (the recorder runs next to the lockstep ping-pong, so its CPU shows here
  more than in the wall time while a core is free); ``cpu_us_per_step`` what every process
  of the run spent (orchestrator, nodes, relay: the load-free part of the figure);
* recording off and MCAP over the ``udp`` bus (:mod:`drivers.udp_bus`: the members
  exchange datagrams on 127.0.0.1, no relay between them), interleaved with the above;
* recording off and MCAP over python-can-remote's own server, the peer, in the same rounds
  (the fastest of as many): ``vs_peer`` is the relay's (and the ``udp`` bus's) real-time
  factor over the server's in the same case;
* a realtime run at 100 Hz with MCAP: the plant's wake-up lateness (jitter)
  percentiles and overruns.

Targets (issue 5): lockstep with MCAP at least 10× faster than real time; MCAP + Rerun at
most 15 % slower than recording off.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.config import load_scenario
from bench.session.options import RunOptions
from bench.session.orchestrator import run_scenario

CASES = ("off", "MCAP", "MCAP + Rerun save")
#: The cases also run over the ``udp`` bus.
UDP_CASES = ("off", "MCAP")


def _lockstep(case: str, sim_s: float, folder: Path, bus: str) -> dict[str, Any]:
    scenario = load_scenario("paper-c")
    options = RunOptions(
        bus=bus,
        clock="lockstep",
        duration_s=sim_s,
        out_dir=folder,
        record=case != "off",
        rerun="save" if "Rerun" in case else "off",
    )
    cpu0 = time.process_time()
    children0 = _children_cpu_s()
    outcome = run_scenario(scenario, options)
    cpu = time.process_time() - cpu0
    others = _children_cpu_s() - children0
    steps = len(outcome.result)
    return {
        "orchestrator_cpu_s": cpu,
        "cpu_us_per_step": 1e6 * (cpu + others) / max(steps, 1),
        "wall_s": outcome.wall_s,
        "steps": steps,
        "frames": outcome.frames,
        "realtime_factor": steps * scenario.control_period_s / outcome.wall_s,
    }


def _children_cpu_s() -> float:
    """CPU time of this process's children reaped so far (the nodes, the relay), s."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _realtime(sim_s: float, folder: Path) -> dict[str, Any]:
    scenario = load_scenario("paper-c")
    options = RunOptions(bus="remote", clock="realtime", duration_s=sim_s, out_dir=folder)
    outcome = run_scenario(scenario, options)
    return outcome.metrics["realtime"]


def _lockstep_row(
    case: str, bus: str, sim_s: float, got: dict[str, Any], overhead_pct: float
) -> dict[str, Any]:
    """A table row of one :func:`_lockstep` result (no jitter: lockstep has no schedule)."""
    nan = float("nan")
    return {
        "case": case,
        "bus": bus,
        "sim_s": sim_s,
        "wall_s": got["wall_s"],
        "realtime_factor": got["realtime_factor"],
        "steps_per_s": got["steps"] / got["wall_s"],
        "overhead_pct": overhead_pct,
        "orchestrator_cpu_s": got["orchestrator_cpu_s"],
        "cpu_us_per_step": got["cpu_us_per_step"],
        "jitter_p50_us": nan,
        "jitter_p99_us": nan,
        "jitter_max_us": nan,
        "overruns": nan,
        "vs_peer": nan,
    }


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: each lockstep case with its real-time factor and overhead, then realtime."""
    from drivers.remote_server import RemoteServerProcess

    quick = getattr(args, "quick", False)
    sim_s = 20.0 if quick else 100.0
    repeats = 2 if quick else 3
    best: dict[tuple[str, str], dict[str, Any]] = {}
    rows: list[dict] = []
    runs = [("remote", case) for case in CASES] + [("udp", case) for case in UDP_CASES]
    # python-can-remote's own server takes its turn in every round like the others, so
    # each side's figure is the fastest of as many runs at the same moments.
    peer_runs = [("can-remote", case) for case in ("off", "MCAP")]
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-run-") as tmp:
        root = Path(tmp)
        _lockstep("MCAP", 2.0, root / "warmup", "remote")
        with RemoteServerProcess(impl="can-remote") as server:
            buses = {"remote": "remote", "udp": "udp", "can-remote": f"remote:{server.url}"}
            for i in range(repeats):
                for key in runs + peer_runs:
                    kind, case = key
                    got = _lockstep(case, sim_s, root / f"{i}-{kind}-{case[:4]}", buses[kind])
                    if key not in best or got["wall_s"] < best[key]["wall_s"]:
                        best[key] = got
        legacy = {case: best[kind, case] for kind, case in peer_runs}
        rt_s = 5.0 if quick else 20.0
        realtime = _realtime(rt_s, root / "realtime")
    nan = float("nan")
    labels = {"remote": "remote (relay)", "udp": "udp (no relay)"}
    for bus, case in runs:
        b = best[bus, case]
        name = f"lockstep, recording {case}" if case == "off" else f"lockstep, {case}"
        overhead = 100.0 * (b["wall_s"] / best[bus, "off"]["wall_s"] - 1.0)
        row = _lockstep_row(name, labels[bus], sim_s, b, overhead)
        if case in legacy:
            row["vs_peer"] = b["realtime_factor"] / legacy[case]["realtime_factor"]
        rows.append(row)
    for case, got in legacy.items():
        name = f"lockstep, recording {case}" if case == "off" else f"lockstep, {case}"
        # the server is not a child reaped during the run: its CPU is not in the figure
        peer = {**got, "cpu_us_per_step": nan}
        rows.append(_lockstep_row(name, "remote (python-can-remote server)", sim_s, peer, nan))
    rows.append(
        {
            "case": f"realtime 100 Hz, MCAP ({realtime['priority'] or 'normal priority'})",
            "bus": "remote (relay)",
            "sim_s": rt_s,
            "wall_s": rt_s,
            "realtime_factor": 1.0,
            "steps_per_s": realtime["ticks"] / rt_s,
            "overhead_pct": nan,
            "orchestrator_cpu_s": nan,
            "cpu_us_per_step": nan,
            "jitter_p50_us": realtime["jitter_p50_us"],
            "jitter_p99_us": realtime["jitter_p99_us"],
            "jitter_max_us": realtime["jitter_max_us"],
            "overruns": realtime["overruns"],
            "vs_peer": nan,
        }
    )
    return rows
