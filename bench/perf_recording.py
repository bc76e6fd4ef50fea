"""Recording benchmark: what MCAP (and MCAP + Rerun save) cost over recording off.

The workload is the orchestrator's, in one process so the three cases compare side by
side: the paper-c closed loop at 100 Hz (plant and controller stepped in process), the
frames the bus would carry each step (PLANT_TRUTH, PLANT_MEAS, TORQUE_CMD, encoded
through the DBC, plus the three heartbeats every 100 ms), and — when recording — every
frame raw and decoded, plant truth and controller internals per step, the string profile
at 10 Hz and bus statistics at 1 Hz.  The cases run interleaved, ``repeats`` times each,
and the fastest run of each counts.  Costs are CPU time of the process (every thread:
Rerun's and zstd's too), which a shared machine's load does not inflate the way it does
wall time; wall time is reported alongside.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import can

from bench.config import load_scenario
from bench.recording import BusStats, Recorder, RunInfo, simulation_observer
from bench.simulate import StepSample, simulate
from drivers.codec import Codec


class _Frames:
    """Builds the frames of one step as a bus would deliver them (python-can messages)."""

    def __init__(self, period_s: float) -> None:
        self.codec = Codec()
        self.period_ns = round(period_s * 1e9)
        self.heartbeat_every = max(1, round(0.1 / period_s))
        self.ids = {n: self.codec.frame_id(n) for n in self.codec.frames}

    def _msg(self, name: str, values: dict, t_s: float) -> tuple[can.Message, dict]:
        values, _ = self.codec.clamp(name, values)
        data = self.codec.encode(name, values)
        msg = can.Message(
            arbitration_id=self.ids[name],
            data=data,
            is_extended_id=False,
            timestamp=t_s,
            channel="bench",
        )
        return msg, self.codec.decode(msg.arbitration_id, data).values

    def step(self, s: StepSample) -> list[tuple[can.Message, dict]]:
        out, k, t = s.output, s.step, s.t_s
        seq = k % 16
        frames = [
            self._msg(
                "PLANT_TRUTH",
                {
                    "omega_dh": out.omega_dh_rad_s,
                    "disturbance": out.disturbance_nm,
                    "stuck_fraction": round(out.stuck_fraction, 3),
                    "seq": seq,
                },
                t,
            ),
            self._msg(
                "PLANT_MEAS",
                {
                    "omega_td": out.omega_td_rad_s,
                    "tau_td": out.tau_td_nm,
                    "tau_motor": out.tau_motor_nm,
                    "seq": seq,
                    "running": 1,
                    "watchdog_tripped": 0,
                    "clamped": 0,
                    "cmd_fault": 0,
                },
                t,
            ),
            self._msg(
                "TORQUE_CMD",
                {"torque": s.tau_motor_nm, "seq_echo": seq, "mode": 1, "alive": seq},
                t,
            ),
        ]
        if k % self.heartbeat_every == 0:
            for name in ("HEARTBEAT_PLANT", "HEARTBEAT_CONTROLLER", "HEARTBEAT_BENCH"):
                frames.append(
                    self._msg(
                        name,
                        {"state": 2, "alive": (k // 10) % 16, "clock": 0, "faults": 0, "step": k},
                        t,
                    )
                )
        return frames


def _run_case(case: str, sim_s: float, folder: Path) -> tuple[float, float, int, float]:
    """One run; returns (CPU s, wall s, steps, longest MCAP chunk close s)."""
    scenario = load_scenario("paper-c")
    frames = _Frames(scenario.control_period_s)
    recorder = None
    if case != "off":
        recorder = Recorder(
            folder / case.replace(" ", "_").replace("+", ""),
            RunInfo.from_scenario(scenario, clock="lockstep", bus="in-process"),
            rerun="save" if "Rerun" in case else "off",
        )
    stats_every = round(1.0 / scenario.control_period_s)
    record = simulation_observer(recorder, scenario.control_period_s) if recorder else None
    seen = 0

    def observe(sample: StepSample) -> None:
        nonlocal seen
        msgs = frames.step(sample)
        seen += len(msgs)
        if recorder is None:
            return
        sim_ns = sample.step * frames.period_ns
        for msg, decoded in msgs:
            recorder.frame(msg, sim_ns, decoded=decoded)
        record(sample)
        if sample.step % stats_every == 0:
            recorder.bus_stats(sim_ns, BusStats(frames=seen, frames_per_s=math.nan))

    c0, t0 = time.process_time(), time.perf_counter()
    result = simulate(scenario, sim_s, observer=observe)
    if recorder is not None:
        recorder.finish({})
        recorder.close()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return cpu, wall, len(result), recorder.max_flush_s if recorder else 0.0


CASES = ("off", "MCAP", "MCAP + Rerun save")


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: one per case, with its overhead over recording off."""
    quick = getattr(args, "quick", False)
    sim_s = 20.0 if quick else 100.0
    repeats = 1 if quick else 3
    best: dict[str, tuple[float, float, int, float]] = {}
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-") as tmp:
        _run_case("MCAP", 2.0, Path(tmp) / "warmup")  # imports, caches
        for i in range(repeats):
            for case in CASES:
                got = _run_case(case, sim_s, Path(tmp) / f"r{i}")
                if case not in best or got[0] < best[case][0]:
                    best[case] = got
    base_cpu, base_wall = best["off"][:2]
    rows = []
    for case in CASES:
        cpu, wall, n, flush = best[case]
        rows.append(
            {
                "case": f"recording {case}" if case == "off" else case,
                "sim_s": sim_s,
                "cpu_s": cpu,
                "cpu_us_per_step": cpu / n * 1e6,
                "recording_us_per_step": (cpu - base_cpu) / n * 1e6,
                "overhead_pct": 100.0 * (cpu / base_cpu - 1.0),
                "wall_s": wall,
                "wall_overhead_pct": 100.0 * (wall / base_wall - 1.0),
                "max_chunk_close_ms": flush * 1e3,
            }
        )
    return rows
