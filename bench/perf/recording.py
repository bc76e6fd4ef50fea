"""Recording benchmark: what MCAP (and MCAP + Rerun save) cost over recording off.

Two layouts, each recording case measured side by side with recording off in one run:

``in one process`` — the worst case, every recording µs on the critical path
    The paper-c closed loop at 100 Hz (plant and controller stepped in process), the
    frames a lockstep bus carries each step (PLANT_TRUTH, PLANT_MEAS, TORQUE_CMD, plus the
    three heartbeats every 10 steps) encoded and decoded through the DBC as the
    orchestrator's port does whether it records or not, and — when recording — every
    frame raw and decoded (the port's values handed over), plant truth and controller
    internals per step, the string profile at 10 Hz and bus statistics at 1 Hz.  Costs are
    the process's CPU time (every thread: Rerun's and zstd's too), which a shared
    machine's load inflates less than wall time.
``orchestrator process`` — the layout of ``drillbench run``
    The same closed loop runs in a child process and streams each step's encoded frames
    and its plant truth, internals and profile over a pipe (10 steps a message, as a side
    channel would); the parent — the orchestrator — builds the python-can messages,
    decodes them and records.  Costs are the run's wall time and the orchestrator's CPU.

The cases run interleaved, ``repeats`` times each, and the fastest run of each counts.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import can

from bench.config import load_scenario
from bench.recording.recorder import Recorder
from bench.recording.records import BusStats, PlantTruth
from bench.recording.runinfo import RunInfo
from bench.session.loop import LoopOptions, StepSample, run_loop, simulate
from bench.units import seconds_to_ns
from drivers.codec import Codec


class _Frames:
    """Builds the frames of one step as a bus would deliver them (python-can messages)."""

    def __init__(self, period_s: float) -> None:
        self.codec = Codec()
        self.period_ns = seconds_to_ns(period_s)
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
        if sample.step % stats_every == 0:
            recorder.bus_stats(sim_ns, BusStats(frames=seen, frames_per_s=math.nan))

    c0, t0 = time.process_time(), time.perf_counter()
    # the loop records every step into the recorder and finishes it
    result = run_loop(
        scenario, LoopOptions(duration_s=sim_s), recorder=recorder, observer=observe
    ).result
    if recorder is not None:
        recorder.close()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return cpu, wall, len(result), recorder.max_flush_s if recorder else 0.0


CASES = ("off", "MCAP", "MCAP + Rerun save")
_BATCH = 10  # steps per side-channel message


def _loop_child(conn, sim_s: float) -> None:
    """The closed loop of the orchestrator layout (runs in a child process)."""
    scenario = load_scenario("paper-c")
    reference = scenario.reference.value
    frames = _Frames(scenario.control_period_s)
    batch: list = []

    def observe(sample: StepSample) -> None:
        msgs = [(m.arbitration_id, bytes(m.data), m.timestamp) for m, _ in frames.step(sample)]
        r = sample.plant_row
        # a plain tuple on the pipe, as a side channel's: PlantTruth's fields (paper-c has no
        # drive dynamics: the torque applied is the command)
        truth = (
            r.step, r.t_s, reference(r.t_s), r.omega_td_rad_s, r.omega_dh_rad_s, r.tau_td_nm,
            r.torque_nm, r.disturbance_nm, r.stuck_fraction, r.torque_nm,
        )  # fmt: skip
        terms = dict(sample.internals)
        profile = None
        if sample.step % 10 == 0:
            p = sample.plant.profile()
            profile = (p.x_m, p.omega_rad_s, p.tau_nm, p.stuck)
        batch.append((msgs, truth, terms, sample.controller_row.compute_ns, profile))
        if len(batch) == _BATCH:
            conn.send(batch)
            batch.clear()

    conn.send("ready")
    conn.recv()  # "go": start-up is not measured
    c0 = time.process_time()
    simulate(scenario, sim_s, observer=observe)
    if batch:
        conn.send(batch)
    conn.send(("done", time.process_time() - c0))
    conn.close()


def _run_orchestrated(case: str, sim_s: float, folder: Path) -> tuple[float, float, float, int]:
    """One run of the orchestrator layout; returns (wall s, orchestrator CPU s, loop
    process CPU s, steps)."""
    import multiprocessing

    scenario = load_scenario("paper-c")
    codec = Codec()
    period_ns = seconds_to_ns(scenario.control_period_s)
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_loop_child, args=(child, sim_s), daemon=True)
    proc.start()
    child.close()
    recorder = None
    steps = 0
    child_cpu = math.nan
    try:
        if parent.recv() != "ready":
            raise RuntimeError("benchmark child did not start")
        if case != "off":
            recorder = Recorder(
                folder / ("o_" + case.replace(" ", "_").replace("+", "")),
                RunInfo.from_scenario(scenario, clock="lockstep", bus="pipe"),
                rerun="save" if "Rerun" in case else "off",
            )
        seen = 0
        c0, t0 = time.process_time(), time.perf_counter()
        parent.send("go")
        while True:
            item = parent.recv()
            if isinstance(item, tuple):  # ("done", child CPU)
                child_cpu = item[1]
                break
            for msgs, truth, terms, compute_ns, profile in item:
                k = truth[0]
                sim_ns = k * period_ns
                for frame_id, data, stamp in msgs:
                    msg = can.Message(
                        arbitration_id=frame_id,
                        data=data,
                        is_extended_id=False,
                        timestamp=stamp,
                        channel="bench",
                    )
                    decoded = codec.decode(frame_id, data).values  # the port's work
                    seen += 1
                    if recorder is not None:
                        recorder.frame(msg, sim_ns, decoded=decoded)
                if recorder is None:
                    continue
                recorder.plant(sim_ns, PlantTruth(*truth))
                recorder.internals(sim_ns, k, terms, compute_ns)
                if profile is not None:
                    recorder.profile(sim_ns, k, *profile)
                if k % 100 == 0:
                    recorder.bus_stats(sim_ns, BusStats(frames=seen))
                steps = k + 1
            if recorder is not None:
                recorder.poll()
        if recorder is not None:
            recorder.finish({})
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        if recorder is not None:
            recorder.close()
        parent.close()
        proc.join(timeout=30)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=10)
    return wall, cpu, child_cpu, steps or round(sim_s / scenario.control_period_s)


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: one per case and layout, with its overhead over recording off.

    ``overhead_pct`` compares CPU time (of the process; of both processes in the
    orchestrator layout), ``wall_overhead_pct`` wall time, which only an idle machine
    makes meaningful; ``recording_us_per_step`` is the recorder's CPU per control step.
    """
    quick = getattr(args, "quick", False)
    sim_s = 20.0 if quick else 100.0
    repeats = 1 if quick else 3
    best: dict[str, tuple[float, float, int, float]] = {}
    orch: dict[str, tuple[float, float, float, int]] = {}
    with tempfile.TemporaryDirectory(prefix="drillbench-perf-") as tmp:
        _run_case("MCAP", 2.0, Path(tmp) / "warmup")  # imports, caches
        for i in range(repeats):
            for case in CASES:
                got = _run_case(case, sim_s, Path(tmp) / f"r{i}")
                if case not in best or got[0] < best[case][0]:
                    best[case] = got
                o = _run_orchestrated(case, sim_s, Path(tmp) / f"r{i}")
                if case not in orch or o[1] + o[2] < orch[case][1] + orch[case][2]:
                    orch[case] = o
    rows = []
    base_cpu, base_wall = best["off"][:2]
    for case in CASES:
        cpu, wall, n, flush = best[case]
        rows.append(
            _row(
                "in one process",
                case,
                sim_s,
                n,
                wall,
                cpu,
                cpu - base_cpu,
                base_wall,
                base_cpu,
                max_chunk_close_ms=flush * 1e3,
            )
        )
    o_wall, o_parent, o_child, _ = orch["off"]
    for case in CASES:
        wall, parent, child, n = orch[case]
        rows.append(
            _row(
                "orchestrator process",
                case,
                sim_s,
                n,
                wall,
                parent + child,
                parent - o_parent,  # the recorder runs in the orchestrator only
                o_wall,
                o_parent + o_child,
            )
        )
    return rows


def _row(
    layout: str,
    case: str,
    sim_s: float,
    n: int,
    wall: float,
    cpu: float,
    recording_cpu: float,
    base_wall: float,
    base_cpu: float,
    *,
    max_chunk_close_ms: float = math.nan,
) -> dict:
    """One result row: a case's costs, per step and over recording off (``base_*``)."""
    return {
        "layout": layout,
        "case": f"recording {case}" if case == "off" else case,
        "sim_s": sim_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "cpu_us_per_step": cpu / n * 1e6,
        "recording_us_per_step": recording_cpu / n * 1e6,
        "overhead_pct": 100.0 * (cpu / base_cpu - 1.0),
        "wall_overhead_pct": 100.0 * (wall / base_wall - 1.0),
        "max_chunk_close_ms": max_chunk_close_ms,
    }
