"""``drillbench replay``: a recorded run's frames back on a bus, or a law re-run on its inputs.

``drillbench replay LOG --bus BUS [--speed F] [--loop] [--only FRAME,…]`` plays the frames
like can-utils' ``canplayer`` (LOG: a drillbench log, or a CAN log another tool wrote:
candump ``.log``, Vector ``.asc`` or ``.blf``); ``drillbench replay LOG --controller [NAME]
[--set K=V] [--expect-identical]`` steps a law on the recorded measurements and compares
its commands with the recorded ones (exit 1 with ``--expect-identical`` when they differ).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from bench.cli.args import positive
from bench.cli.console import ProgressBar
from bench.errors import ConfigError
from bench.units import NS_PER_S

if TYPE_CHECKING:  # the reader pulls in cantools, protobuf and pyarrow: not at start-up
    from bench.recording.logread import RunLog


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``drillbench replay``."""
    parser.add_argument(
        "log",
        type=Path,
        help="run.mcap (or its run folder); with --bus also a CAN log: .log (candump), "
        ".asc, .blf (Vector)",
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--bus",
        metavar="BUS",
        help="put the recorded frames on this bus (socketcan:vcan0, remote:127.0.0.1:PORT, "
        "remote: start a loopback server, udp:FOLDER, udp: make a member folder, …)",
    )
    mode.add_argument(
        "--controller",
        nargs="?",
        const="",
        metavar="NAME",
        help="re-run this law open-loop on the recorded inputs (no NAME: the recorded law "
        "with its recorded parameters) and compare its commands",
    )
    frames = parser.add_argument_group("with --bus")
    frames.add_argument("--speed", type=float, default=1.0, metavar="F", help="time scale (2: 2×)")
    frames.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    frames.add_argument(
        "--only", metavar="FRAME,…", help="only these frames (DBC names or ids, comma-separated)"
    )
    law = parser.add_argument_group("with --controller")
    law.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a key of the recorded scenario (repeatable), e.g. controller.kp_nms=5000",
    )
    law.add_argument(
        "--expect-identical",
        action="store_true",
        help="exit 1 unless every command equals the recorded one",
    )
    law.add_argument(
        "--tolerance",
        type=float,
        default=0.0,
        metavar="NM",
        help="differences up to NM N·m count as identical (default 0: bit for bit)",
    )
    law.add_argument("--csv", type=Path, metavar="PATH", help="write t_s, recorded, replayed")
    law.add_argument("--json", type=Path, metavar="PATH", help="write the comparison as JSON")


def _warn(log: RunLog) -> None:
    for line in log.warnings:
        print(f"drillbench replay: warning: {line}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Replay frames or a law, print what happened."""
    from bench.recording.logread import open_log
    from bench.review.replay_frames import CAN_LOG_SUFFIXES

    if args.log.suffix.lower() in CAN_LOG_SUFFIXES:
        if args.bus is None:
            raise ConfigError(
                f"{args.log}: a CAN log holds frames only: replay it with --bus; "
                "--controller needs a drillbench log (run.mcap)"
            )
        return _frames(args, None)
    log = open_log(args.log)
    _warn(log)
    if args.bus is not None:
        return _frames(args, log)
    return _law(args, log)


def _frames(args: argparse.Namespace, log: RunLog | None) -> int:
    """Play the frames of ``log`` (``None``: of the CAN log file ``args.log``)."""
    from bench.review.replay_frames import (
        FramePlayer,
        can_log_frames,
        realtime_priority,
        recorded_frames,
    )
    from drivers.bus import BusSession, close_bus

    if args.overrides or args.expect_identical or args.csv or args.json:
        raise ConfigError("--set, --expect-identical, --csv and --json go with --controller")
    positive(args.speed, "--speed")  # before the span is divided by it
    only = [s for s in (args.only or "").split(",") if s.strip()]
    frames = recorded_frames(log, only) if log is not None else can_log_frames(args.log, only)
    if not len(frames):
        raise ConfigError(f"--only {args.only}: no such frame in {args.log}")
    span = frames.t_ns[-1] / NS_PER_S / args.speed
    bar = ProgressBar("replay")
    total = None if args.loop else len(frames)

    def progress(sent: int) -> None:
        done = sent / total if total else (sent % len(frames)) / len(frames)
        bar.update(min(done, 1.0), f"{sent} frames")

    with BusSession(args.bus) as session:
        bus = session.open()
        try:
            player = FramePlayer(bus, frames, speed=args.speed, loops=None if args.loop else 1)
            # after the bus session: a loopback server it starts must not inherit SCHED_FIFO
            with realtime_priority() as notice:
                print(
                    f"replaying {len(frames)} frames ({span:.1f} s at {args.speed:g}×"
                    f"{', looping' if args.loop else ''}) on {session.spec}; {notice}",
                    file=sys.stderr,
                )
                stats = player.play(on_progress=progress if bar.enabled else None)
        finally:
            bar.close()
            close_bus(bus)
    print(
        f"{stats.frames} frames in {stats.wall_s:.2f} s ({stats.loops} pass"
        f"{'es' if stats.loops != 1 else ''}); lateness p50 {stats.lateness_p50_us:.0f} µs, "
        f"p99 {stats.lateness_p99_us:.0f} µs, max {stats.lateness_max_us:.0f} µs"
    )
    return 130 if stats.interrupted else 0


def _law(args: argparse.Namespace, log: RunLog) -> int:
    from bench.output import write_csv, write_json
    from bench.review.replay_law import replay_controller

    if args.loop or args.only or args.speed != 1.0:
        raise ConfigError("--speed, --loop and --only go with --bus")
    name = args.controller or None
    c = replay_controller(log, name, args.overrides, tolerance_nm=args.tolerance)
    for note in c.notes:
        print(f"drillbench replay: note: {note}", file=sys.stderr)
    same = c.controller == c.recorded_controller and not args.overrides
    what = "recorded law" if same else f"{c.controller} {_params(c.params)}"
    print(
        f"{c.steps} steps of {log.scenario_name} ({c.recorded_controller} recorded, inputs "
        f"from {c.source}), replayed with the {what}"
    )
    if c.identical:
        exact = "bit for bit" if c.tolerance_nm == 0 else f"within {c.tolerance_nm:g} N·m"
        print(f"commands identical ({exact}); max |Δ| {c.max_abs_diff_nm:.3g} N·m")
    else:
        print(
            f"commands differ: max |Δ| {_nm(c.max_abs_diff_nm)}, RMS {_nm(c.rms_diff_nm)}; first "
            f"at step {c.first_diff_step} (t = {c.first_diff_t_s:.3f} s): recorded "
            f"{c.first_recorded_nm!r} N·m, replayed {c.first_replayed_nm!r} N·m"
        )
        changed = {k: v for k, v in c.internals_max_diff.items() if v != 0}
        if changed:
            shown = ", ".join(f"{k} {v:.3g}" for k, v in changed.items())
            print(f"internal terms that differ (max |Δ|): {shown}")
    print(f"compute {c.compute_us_median:.1f} µs/step (median)")
    if args.csv:
        write_csv(
            args.csv,
            ("t_s", "recorded_nm", "replayed_nm"),
            zip(c.t_s, c.recorded_nm, c.replayed_nm, strict=True),
        )
    if args.json:
        write_json(args.json, c.summary())
    if args.expect_identical and not c.identical:
        return 1
    return 0


def _nm(value: float) -> str:
    return f"{value:.4g} N·m" if math.isfinite(value) else "∞ (NaN against a number)"


def _params(params: dict) -> str:
    return "(" + ", ".join(f"{k}={v}" for k, v in params.items()) + ")" if params else "(defaults)"
