"""``drillbench run``: the HIL session — plant and controller as processes on a CAN bus.

The orchestration is :mod:`bench.session.orchestrator`; this module parses, prints the live progress
line, the metrics table and the log folder, and maps the outcome to the exit status:
0 done, 1 a node failed (its error on one line), 2 bad input or a bus that cannot be
opened (the reason and the fix), 3 the run was disturbed (frames of someone else on its
bus: one line says what; 0 with ``--tolerate-disturbance``), 130 Ctrl-C, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from bench.cli.args import add_link_arguments, add_scenario_arguments, scenario_from_args
from bench.cli.console import (
    TABLE_KEYS,
    ProgressBar,
    format_metrics_table,
    log_lines,
    progress_detail,
)
from bench.output import write_csv, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``drillbench run``."""
    add_scenario_arguments(parser)
    parser.add_argument(
        "--bus",
        default="auto",
        metavar="SPEC",
        help="auto (python-can's configuration: CAN_INTERFACE, ~/.canrc; else vcan0/can0 "
        "when up; else remote), socketcan:vcan0, remote, "
        "remote:127.0.0.1:PORT, udp (no relay: the members exchange datagrams on 127.0.0.1), "
        "udp:FOLDER (join one), virtual:NAME (one process only: not for run), "
        "NAME:CHANNEL,key=value (other python-can interfaces) (default: auto)",
    )
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    add_link_arguments(parser)
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="log folder (default: logs/<UTC time>_<scenario>_<controller>/): run.mcap, "
        "and run.rrd with --rerun save",
    )
    parser.add_argument(
        "--rerun",
        choices=("off", "save", "spawn", "serve"),
        default="off",
        help="Rerun: save writes run.rrd, spawn opens the viewer, serve a web viewer on "
        "127.0.0.1 (default: off)",
    )
    parser.add_argument(
        "--node",
        choices=("plant", "controller"),
        help="run this node alone (the other end is external: another machine, a PLC, a "
        "drive, a controller nobody here wrote); with plant, --controller external[:NAME] "
        "(the default) credits the run to the ECU and sends it BENCH_SETPOINT and "
        "BENCH_CTRL START/STOP, --controller LAW says the peer runs LAW",
    )
    parser.add_argument(
        "--ecu-command",
        metavar="CMD",
        help="with --node plant --controller external[:NAME]: the bench starts the ECU with "
        "CMD (split as a shell would, no shell runs) once the bus is up, {interface}, "
        "{channel}, {node_offset} and {python} filled in and CAN_INTERFACE/CAN_CHANNEL set, "
        "and ends it after STOP (its stderr in the log folder)",
    )
    parser.add_argument(
        "--start",
        choices=("command", "peer", "now"),
        help="when the plant starts: BENCH_CTRL START, the controller's first heartbeat, at "
        "once (default: command with both nodes and with an external controller, which is "
        "sent START once its heartbeat says READY; peer with --node plant --controller LAW)",
    )
    parser.add_argument(
        "--watchdog-ms",
        type=float,
        default=100.0,
        metavar="MS",
        help="realtime: torque to zero after MS without a command (default 100)",
    )
    parser.add_argument(
        "--node-offset",
        type=int,
        default=0,
        metavar="N",
        help="bench number 0..15: frame ids are the DBC's + N",
    )
    parser.add_argument(
        "--start-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="how long the nodes may take to report READY (default 120 s)",
    )
    parser.add_argument(
        "--handshake-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="lockstep: how long a step may stay unanswered before the run stops with the "
        "node and the step named (default 10 s)",
    )
    parser.add_argument(
        "--tolerate-disturbance",
        action="store_true",
        help="exit 0 for a disturbed run (frames of someone else on its bus; the log and "
        "the metrics still say 'disturbed'): default exit 3",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line, no table")


def run(args: argparse.Namespace) -> int:
    """Run the HIL session; print progress, metrics and the log folder."""
    from bench.config import EXTERNAL_CONTROLLER, external_controller
    from bench.errors import ConfigError, NodeCrashedError
    from bench.result import CSV_COLUMNS, EXTRA_COLUMNS
    from bench.session.options import RunOptions
    from bench.session.orchestrator import run_scenario
    from bench.session.signals import Terminated, sigterm_raises

    external = external_controller(args.controller) if args.controller else None
    if external is not None:
        if args.node != "plant":
            raise ConfigError(
                f"--controller {external}: the external controller takes the controller's "
                f"place: run the plant alone (--node plant)"
            )
        args = argparse.Namespace(**{**vars(args), "controller": None})
    elif args.node == "plant" and not args.controller:
        external = EXTERNAL_CONTROLLER  # no law runs here: the run is not the scenario's law's
    scenario = scenario_from_args(args)
    nodes = (args.node,) if args.node else ("plant", "controller")
    ecu = None
    if args.ecu_command is not None:
        import shlex

        from bench.session.ecu import EcuCommand, check_command

        try:
            words = shlex.split(args.ecu_command)
        except ValueError as err:
            raise ConfigError(f"--ecu-command: {err}") from err
        ecu = EcuCommand(check_command(words, "--ecu-command"))
    options = RunOptions(
        bus=args.bus,
        clock=args.clock,
        nodes=nodes,
        duration_s=args.duration,
        out_dir=args.out,
        rerun=args.rerun,
        start=args.start,
        start_timeout_s=args.start_timeout,
        handshake_timeout_s=args.handshake_timeout,
        watchdog_s=args.watchdog_ms / 1e3,
        node_offset=args.node_offset,
        command=tuple(sys.argv),
        external=external,
        ecu=ecu,
    )
    label = f"{scenario.name}/{external or scenario.controller_name}"
    bar = ProgressBar(label, enabled=False if args.quiet else None)

    def progress(p) -> None:
        bar.update(p.fraction, progress_detail(p, bus=True))

    def message(level: int, text: str) -> None:
        if level >= logging.WARNING or not args.quiet:
            bar.clear()
            print(f"drillbench run: {text}", file=sys.stderr)

    if not args.quiet:
        what = f"{label}, {' and '.join(nodes)} on {args.bus}, {args.clock} clock"
        print(f"drillbench run: {what}", file=sys.stderr)
    try:
        with sigterm_raises():
            outcome = run_scenario(scenario, options, on_progress=progress, on_message=message)
    except Terminated:
        bar.close()
        print("drillbench run: terminated (SIGTERM); log finalised", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        bar.close()
        print("drillbench run: interrupted; log finalised", file=sys.stderr)
        return 130
    except NodeCrashedError as err:
        bar.close()
        print(f"drillbench run: error: {err}", file=sys.stderr)
        return 1
    bar.close()
    result, metrics = outcome.result, outcome.metrics
    if args.csv:
        write_csv(args.csv, CSV_COLUMNS + EXTRA_COLUMNS, result.rows())
    if args.metrics:
        write_json(args.metrics, metrics)
    if not args.quiet:
        print(format_metrics_table([metrics], TABLE_KEYS))
        sim = len(result) * scenario.control_period_s
        rate = sim / outcome.wall_s if outcome.wall_s > 0 else math.inf
        faults = sum(sum(v.values()) for v in outcome.faults.values())
        print(
            f"{len(result)} steps, {sim:.1f} s simulated in {outcome.wall_s:.1f} s "
            f"({rate:.1f}x real time) over {outcome.bus}; {outcome.frames} frames, {faults} faults"
        )
        rt = metrics.get("realtime")
        if rt is not None:
            print(
                f"realtime {1 / rt['period_s']:.0f} Hz: jitter p50 {rt['jitter_p50_us']:.0f} µs, "
                f"p99 {rt['jitter_p99_us']:.0f} µs, max {rt['jitter_max_us']:.0f} µs; "
                f"{rt['overruns']} overruns, {rt['watchdog_trips']} watchdog trips "
                f"({rt['priority'] or 'normal priority'})"
            )
    if outcome.out_dir is not None:
        print("\n".join(log_lines(Path(outcome.out_dir))))
    return _disturbed_exit(outcome, args.tolerate_disturbance)


def _disturbed_exit(outcome, tolerate: bool) -> int:
    """0, or the exit status of a disturbed run after one line saying what was seen."""
    from bench.session.disturbance import DISTURBED, EXIT_DISTURBED, describe

    if outcome.status != DISTURBED:
        return 0
    what = f"drillbench run: disturbed: {describe(outcome.disturbances)}"
    if tolerate:
        print(f"{what} (tolerated: --tolerate-disturbance)", file=sys.stderr)
        return 0
    print(f"{what} (exit {EXIT_DISTURBED}: --tolerate-disturbance accepts it)", file=sys.stderr)
    return EXIT_DISTURBED
