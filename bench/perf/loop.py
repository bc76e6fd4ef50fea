"""``drillbench perf loop``: what the bus-less closed loop costs a step beside its plant and law.

``paper-c`` under ``stiff_pi`` (the cheapest law, so the loop's own cost shows), run with
:func:`bench.session.loop.simulate` several times; the same torques are then replayed into
a fresh plant, interleaved with the runs, for the plant's share.  Per step:

* ``loop_us``: the whole loop's wall time per control step;
* ``plant_us``: the plant's step on the run's torques (the same work as in the loop);
* ``law_us``: the law's own compute time: the run's measurements replayed into a fresh
  law, by the same clock;
* ``overhead_us``: the rest, what the loop adds (the link, the measurement, the rows, the
  table), with ``overhead_vs_law`` its ratio to the law's time (the target: below 1).

Each figure is the minimum over the repeats (what the code costs, not the load), timed by
this process's CPU clock (on a shared machine the wall clock measures the neighbours too;
``loop_wall_us`` is the wall time beside it).  Also the whole ``drillbench simulate``
process (start-up included) as a subprocess, for the real-time factor a user sees.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import time

import numpy as np

from bench.config import load_scenario
from bench.session.build import build_controller, build_plant, needs_truth
from bench.session.loop import simulate
from controllers.base import ControllerParams, Measurement

SCENARIO, LAW = "paper-c", "stiff_pi"


def _scenario():
    # as ``--controller`` gives it: the keys every law shares kept (bench.cli.args)
    plain = load_scenario(SCENARIO)
    shared = {f.name for f in dataclasses.fields(ControllerParams)}
    params = {k: v for k, v in plain.controller_params.items() if k in shared}
    return plain.with_controller(LAW, params)


def _plant_s(scenario, torques: np.ndarray) -> float:
    plant = build_plant(scenario)
    period = scenario.control_period_s
    t0 = time.process_time()
    for u in torques.tolist():
        plant.step(u, period)
    return time.process_time() - t0


def _law_s(scenario, result) -> float:
    """The law's steps on the run's measurements (what it computed in the loop), s."""
    motor = np.concatenate([[0.0], result.tau_motor_nm[:-1]])  # applied over the last step
    columns = [result.omega_td_rad_s, result.tau_td_nm, motor]
    ctrl = build_controller(scenario)
    if needs_truth(ctrl):
        columns += [result.omega_dh_rad_s, result.disturbance_nm]
    inputs = [Measurement(*row) for row in zip(*(c.tolist() for c in columns), strict=True)]
    step = ctrl.step
    t0 = time.process_time()
    for meas, t in zip(inputs, result.t_s.tolist(), strict=True):
        step(meas, t)
    return time.process_time() - t0


def process_s(duration_s: float) -> float:
    """Wall time of a whole ``drillbench simulate paper-c --controller stiff_pi`` process, s."""
    cmd = [sys.executable, "-m", "bench.cli", "simulate", SCENARIO, "--controller", LAW]
    cmd += ["--duration", str(duration_s), "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: the loop's per-step cost split into plant, law and overhead; the process."""
    quick = getattr(args, "quick", False)
    sim_s = 20.0 if quick else 60.0
    repeats = 3 if quick else 5
    scenario = _scenario()
    simulate(scenario, 1.0)  # warm: imports, the kernel's cache
    loop_s = plant_s = law_s = wall_s = np.inf
    steps = 0
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = simulate(scenario, sim_s)
        loop_s = min(loop_s, time.process_time() - c0)
        wall_s = min(wall_s, time.perf_counter() - t0)
        steps = len(result)
        law_s = min(law_s, _law_s(scenario, result))
        plant_s = min(plant_s, _plant_s(scenario, result.tau_command_nm))
    per = 1e6 / steps
    loop_us, plant_us, law_us = loop_s * per, plant_s * per, law_s * per
    overhead_us = loop_us - plant_us - law_us
    process_sim_s = 50.0 if quick else 200.0
    whole = min(process_s(process_sim_s) for _ in range(2 if quick else 3))
    return [
        {
            "case": f"simulate {SCENARIO} --controller {LAW}, in process",
            "sim_s": sim_s,
            "loop_us": loop_us,
            "loop_wall_us": wall_s * per,
            "plant_us": plant_us,
            "law_us": law_us,
            "overhead_us": overhead_us,
            "overhead_vs_law": overhead_us / law_us,
            "realtime_factor": steps * scenario.control_period_s / wall_s,
        },
        {
            "case": f"drillbench simulate {SCENARIO} --controller {LAW}, whole process",
            "sim_s": process_sim_s,
            "loop_us": float("nan"),
            "loop_wall_us": whole * 1e6 / round(process_sim_s / scenario.control_period_s),
            "plant_us": float("nan"),
            "law_us": float("nan"),
            "overhead_us": float("nan"),
            "overhead_vs_law": float("nan"),
            "realtime_factor": process_sim_s / whole,
        },
    ]
