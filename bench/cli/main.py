"""The ``drillbench`` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; :data:`SUBCOMMANDS` maps names to modules and is imported lazily,
so ``drillbench --help`` stays fast.  Exit codes: 0 success, 1 a run or
case failed, 2 bad usage or bad input (one line, no traceback), 130/143 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from bench import __version__
from bench.errors import BenchError

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("bench.cli.simulate_cmd", "closed loop in one process, no bus"),
    "run": (
        "bench.cli.run_cmd",
        "HIL session: plant and controller processes on the bus, recorded",
    ),
    "perf": ("bench.cli.perf_cmd", "benchmarks (real-time factors, compute times, bus load)"),
    "compare": (
        "bench.cli.compare_cmd",
        "every controller on every scenario: metrics table, figures",
    ),
    "doctor": (
        "bench.cli.doctor_cmd",
        "which CAN bus auto picks and why, vcan set-up, realtime jitter, versions",
    ),
    "replay": (
        "bench.cli.replay_cmd",
        "a recorded run's frames back on a bus, or a law on its inputs",
    ),
    "campaign": (
        "bench.cli.campaign_cmd",
        "pass/fail test matrix: verdicts, JUnit, parallel workers",
    ),
    "review": ("bench.cli.review_cmd", "recorded runs in the Rerun viewer, several overlaid"),
    "export": (
        "bench.cli.export_cmd",
        "a recorded run's per-step table as CSV or Parquet, its frames as a CAN log",
    ),
    "report": (
        "bench.cli.report_cmd",
        "figures and a markdown page for recorded runs and campaigns",
    ),
}


#: What ``drillbench --help`` says first and last (plain text: it is not a docstring).
DESCRIPTION = "drillbench: a hardware-in-the-loop test bench for stick-slip controllers on CAN."
EPILOG = """\
'drillbench COMMAND --help' tells more about each command.  A controller is a built-in
name, an installed plugin, or a class of yours: --controller package.module:Class.
Exit status: 0 success, 1 a run or a case failed, 2 bad usage or input, 3 a run
disturbed by frames of someone else on its bus (run), 130 Ctrl-C, 143 SIGTERM."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every bad input
        self.exit(2, f"drillbench: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(
        prog="drillbench",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"drillbench {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``drillbench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except BenchError as err:
        print(f"drillbench {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"drillbench {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `drillbench … | head` is not an error
        return 0


if __name__ == "__main__":
    sys.exit(main())
