"""``drillbench perf``: benchmarks, measured side by side in one run, reported as ratios.

Each benchmark is a module function ``run(args) -> list[dict]`` registered in
:data:`BENCHMARKS` (imported lazily); its rows are printed as a table and, with
``--json``, written out.  Speed targets live here, never as timed assertions in tests.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from bench.cli.console import format_metrics_table
from bench.errors import UnknownNameError
from bench.output import write_json

#: name -> "module:function"
BENCHMARKS: dict[str, str] = {
    "plant": "bench.perf.plant:run",
    "loop": "bench.perf.loop:run",
    "controllers": "bench.perf.controllers:run",
    "can-lockstep": "bench.perf.can:lockstep_rows",
    "can-load": "bench.perf.can:bus_load_rows",
    "remote-client": "bench.perf.can:client_rows",
    "codec": "bench.perf.can:codec_rows",
    "recording": "bench.perf.recording:run",
    "run": "bench.perf.run:run",
    "realtime": "bench.perf.realtime:run",
    "review": "bench.perf.review:run",
    "replay": "bench.perf.review:replay_rows",
    "campaign": "bench.perf.campaign:run",
    "memory": "bench.perf.memory:run",
}
#: Run only when named (minutes long).
ON_REQUEST = ("memory", "realtime")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``drillbench perf``."""
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"benchmarks to run (default: all of "
        f"{', '.join(n for n in BENCHMARKS if n not in ON_REQUEST)}; on request: "
        f"{', '.join(ON_REQUEST)})",
    )
    parser.add_argument("--quick", action="store_true", help="shorter runs (noisier figures)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write every row as JSON")


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmarks and print their tables."""
    chosen = args.names or [n for n in BENCHMARKS if n not in ON_REQUEST]
    for name in chosen:
        if name not in BENCHMARKS:
            raise UnknownNameError("benchmark", name, list(BENCHMARKS))
    report = {}
    for k, name in enumerate(chosen, 1):
        # a benchmark takes from seconds to minutes: say which one runs, on or off a terminal
        print(f"drillbench perf: [{k}/{len(chosen)}] {name} …", file=sys.stderr, flush=True)
        start = time.monotonic()
        module, func = BENCHMARKS[name].split(":")
        rows = getattr(importlib.import_module(module), func)(args)
        print(
            f"drillbench perf: {name} done in {time.monotonic() - start:.1f} s",
            file=sys.stderr,
            flush=True,
        )
        report[name] = rows
        print(f"\n== {name} ==")
        keys = list(rows[0]) if rows else []
        print(format_metrics_table(rows, keys))
    if args.json:
        write_json(args.json, report)
    return 0
