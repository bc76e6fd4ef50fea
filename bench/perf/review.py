"""``drillbench perf review`` and ``perf replay``: what a recorded run costs afterwards.

``review``
    A lockstep ``paper-c`` run of 100 s at 100 Hz over the ``remote`` bus (20 s with
    ``--quick``), recorded, converted to an .rrd with the live blueprint by each method
    of :mod:`bench.review.viewer` — ``columns`` (Python reader, batched ``send_columns``) and
    ``mcap`` (Rerun's McapReader with lenses) — and, for scale, by ``rerun mcap convert``
    (Rust, no lenses: the struct components only, which plot nothing without a
    blueprint mapping).  The first conversion in the process (imports included) and the
    fastest of three.
``replay``
    10 s of that run's frames (3 s with ``--quick``) played on the loopback bus at 1×,
    with and without SCHED_FIFO, and at 10×: the player's CPU use (its process's CPU time
    over the wall time of the playback), its lateness (send time − due time) and, as a
    second member of the bus sees them (the relay's stamps), the error of each
    inter-frame gap against the log's.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import subprocess
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from bench.units import NS_PER_S


def _record(folder: Path, sim_s: float) -> Path:
    from bench.config import load_scenario
    from bench.session.options import RunOptions
    from bench.session.orchestrator import run_scenario

    options = RunOptions(bus="remote", clock="lockstep", duration_s=sim_s, out_dir=folder)
    outcome = run_scenario(load_scenario("paper-c").with_controller("ztorque"), options)
    assert outcome.mcap_path is not None
    return outcome.mcap_path


def _convert(method: str, mcap: Path, rrd: Path) -> float:
    t0 = time.perf_counter()
    if method == "rerun mcap convert":
        from bench.recording.rerun_sink import child_env, rerun_executable

        subprocess.run(
            [str(rerun_executable()), "mcap", "convert", str(mcap), "-o", str(rrd)],
            check=True,
            capture_output=True,
            env=child_env(),
        )
    else:
        import rerun as rr

        from bench.recording.rerun_sink import build_blueprint
        from bench.review.viewer import convert

        rec = rr.RecordingStream("drillbench", recording_id=uuid.uuid4())
        rec.save(str(rrd), default_blueprint=build_blueprint())
        convert([mcap], rec, method=method)
        rec.flush(timeout_sec=30.0)
        rec.disconnect()
    return time.perf_counter() - t0


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The conversion benchmark (see the module docstring)."""
    sim_s = 20.0 if args.quick else 100.0
    rows = []
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-review-") as tmp:
        mcap = _record(Path(tmp) / "run", sim_s)
        size_mb = mcap.stat().st_size / 1e6
        for method in ("columns", "mcap", "rerun mcap convert"):
            times = [_convert(method, mcap, Path(tmp) / f"{i}.rrd") for i in range(3)]
            rows.append(
                {
                    "case": f"{method}: {sim_s:g} s run ({size_mb:.1f} MB MCAP)",
                    "first_s": round(times[0], 3),
                    "best_s": round(min(times), 3),
                    "rrd_mb": round((Path(tmp) / "0.rrd").stat().st_size / 1e6, 1),
                    "series": "live entities" if method != "rerun mcap convert" else "none",
                }
            )
    return rows


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _timing(mcap: Path, span_s: float, fifo: bool, speed: float = 1.0) -> dict[str, Any]:
    from bench.recording.logread import open_log
    from bench.review.replay_frames import FramePlayer, realtime_priority, recorded_frames
    from drivers.bus import BusSession, close_bus

    frames = recorded_frames(open_log(mcap)).window(0.0, span_s)
    with BusSession("remote") as session:
        if fifo:
            # the relay too: it stamps the frames a logger would see
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(session.server.pid, os.SCHED_FIFO, os.sched_param(10))
        rx, tx = session.open(), session.open()
        try:
            with realtime_priority(fifo) as notice:
                cpu0, wall0 = _cpu_s(), time.monotonic()
                stats = FramePlayer(tx, frames, speed=speed).play()
                cpu_s, wall_s = _cpu_s() - cpu0, time.monotonic() - wall0
            got = []
            deadline = time.monotonic() + 10.0
            while len(got) < len(frames) and time.monotonic() < deadline:
                msg = rx.recv(0.2)
                if msg is not None:
                    got.append(msg)
        finally:
            close_bus(rx)
            close_bus(tx)
    stamps = np.array([m.timestamp for m in got])
    error_us = np.abs(np.diff(stamps) - np.diff(frames.t_ns[: len(got)]) / NS_PER_S / speed) * 1e6
    return {
        "case": f"{speed:g}× {span_s:g} s, {len(frames)} frames, {notice}",
        "cpu_pct": round(100 * cpu_s / wall_s, 1),  # the player's process: sleeping, not spinning
        "late_p50_us": round(stats.lateness_p50_us),
        "late_p99_us": round(stats.lateness_p99_us),
        "late_max_us": round(stats.lateness_max_us),
        "gap_err_p50_us": round(float(np.median(error_us))),
        "gap_err_p99_us": round(float(np.percentile(error_us, 99))),
        "gap_err_max_us": round(float(error_us.max())),
        "gaps_over_1ms": int((error_us > 1000).sum()),
    }


def replay_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The replay timing benchmark (see the module docstring)."""
    span = 3.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-replay-") as tmp:
        mcap = _record(Path(tmp) / "run", span + 1.0)
        cases = ((True, 1.0), (False, 1.0), (False, 10.0))
        return [_timing(mcap, span, fifo, speed) for fifo, speed in cases]
