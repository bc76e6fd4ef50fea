"""Plant benchmark: the plant alone, each figure beside its peer measured in the same run.

* Aarsnes & Shor's Well B at their 1000 cells, friction on, under their PI at 40 rpm: our
  plant against the numpy port of their code (:mod:`plant_emulator.reference.aarsnes_shor`)
  in the same loop (``vs_peer``: how many times faster ours is);
* ``paper-c`` (459 and 573 cells with friction, 459 without) against a method-of-lines
  ``solve_ivp`` implementation of the same frictionless string.

The cases are interleaved, ``repeats`` rounds, and each figure is the fastest round's, so
a ratio compares the two on the same machine load (docs/performance.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from bench.config import load_scenario
from bench.session.build import build_plant
from bench.units import rpm_to_rad_s
from plant_emulator.model import DrillStringPlant
from plant_emulator.params import StringParams
from plant_emulator.reference import aarsnes_shor

#: Well B as MAIN.m runs it: MD 2500 m, mu 0.3, fRat 0.65, oThres 1.5 rad/s, at 40 rpm.
WELL_B_ARGS = (2500.0, 0.3, 0.65, 1.5)
WELL_B_RPM = 40.0


def _plant_rtf(string: StringParams, cells: int, sim_s: float, torque_nm: float) -> float:
    plant = DrillStringPlant(string, 0.01, cells)
    steps = round(sim_s / 0.01)
    t0 = time.perf_counter()
    for k in range(steps):
        plant.step(torque_nm if k < steps // 2 else 0.5 * torque_nm, 0.01)
    return sim_s / (time.perf_counter() - t0)


def _their_pi_rtf(plant: DrillStringPlant, omega_stat: float, sim_s: float) -> float:
    """Our plant in MAIN.m's loop: their set-point filter and PI (``run_main``'s)."""
    dt = 0.01
    omega_sp = integral = 0.0
    t0 = time.perf_counter()
    otd = plant.output().omega_td_rad_s
    for _ in range(round(sim_s / dt) + 1):
        omega_sp = omega_sp + (omega_stat - omega_sp) / (1 / dt)
        u = (omega_sp - otd) * 38e3 + integral * 100e3
        integral = integral + dt * (omega_sp - otd)
        otd = plant.step(u, dt).omega_td_rad_s
    return sim_s / (time.perf_counter() - t0)


def _port_rtf(omega_stat: float, sim_s: float) -> float:
    p = aarsnes_shor.parameters_well_b(*WELL_B_ARGS)
    t0 = time.perf_counter()
    aarsnes_shor.run_main(p, omega_stat, sim_s)
    return sim_s / (time.perf_counter() - t0)


def method_of_lines_rhs(string: StringParams, cells: int):
    """Right-hand side of a second-order central-difference semi-discretisation in
    (omega, tau) of the frictionless string, with top-drive and BHA ODEs; the
    "straightforward" reference a newcomer would write with scipy."""
    sec = string.sections
    lengths = np.array([s.length_m for s in sec])
    n = np.maximum(1, np.round(cells * lengths / lengths.sum())).astype(int)
    dx = np.repeat(lengths / n, n)
    jrho = np.repeat([s.inertia_per_length_kgm for s in sec], n)
    jg = np.repeat([s.stiffness_nm2 for s in sec], n)
    i_td, i_bha = string.top_drive_inertia_kgm2, string.bha_inertia_kgm2
    m = n.sum()

    def rhs(t: float, y: np.ndarray, u: float) -> np.ndarray:
        # omega at m+1 nodes (node 0 = top drive, node m = BHA), tau at m cell centres
        omega, tau = y[: m + 1], y[m + 1 :]
        d_omega = np.empty(m + 1)
        d_tau = -jg * np.diff(omega) / dx
        inner = 0.5 * (jrho[:-1] * dx[:-1] + jrho[1:] * dx[1:])
        d_omega[1:-1] = -np.diff(tau) / inner
        d_omega[0] = (u - tau[0]) / (i_td + 0.5 * jrho[0] * dx[0])
        d_omega[-1] = tau[-1] / (i_bha + 0.5 * jrho[-1] * dx[-1])
        return np.concatenate([d_omega, d_tau])

    return rhs, 2 * m + 1


def _solve_ivp_rtf(string: StringParams, cells: int, sim_s: float, torque_nm: float) -> float:
    rhs, size = method_of_lines_rhs(string, cells)
    y = np.zeros(size)
    t0 = time.perf_counter()
    half = sim_s / 2
    for u, (a, b) in ((torque_nm, (0.0, half)), (0.5 * torque_nm, (half, sim_s))):
        sol = solve_ivp(rhs, (a, b), y, method="RK45", args=(u,), rtol=1e-6, atol=1e-9)
        y = sol.y[:, -1]
    return sim_s / (time.perf_counter() - t0)


def run(args: argparse.Namespace) -> list[dict]:
    """Rows: each case's real-time factor, its peer's, and the ratio."""
    quick = getattr(args, "quick", False)
    sim_s = 20.0 if quick else 100.0
    well_b_s = 5.0 if quick else 20.0
    ivp_s = 2.0 if quick else 5.0
    repeats = 2 if quick else 3
    scenario = load_scenario("paper-c")
    well_b = load_scenario("aarsnes-well-b")
    omega_stat = rpm_to_rad_s(WELL_B_RPM)
    frictionless = StringParams(
        scenario.string.sections,
        scenario.string.top_drive_inertia_kgm2,
        scenario.string.bha_inertia_kgm2,
        0.0,
        None,
    )
    torque = 20000.0
    # The grid rounds to whole cells per step: 500 asked gives 459 cells (dt = 2.5 ms);
    # the next finer grid (dt = 2 ms) has 573.  Both bracket the paper's 500.
    cases = {
        "plant Well B, friction on, their PI": lambda: _their_pi_rtf(
            build_plant(well_b), omega_stat, well_b_s
        ),
        "Aarsnes & Shor numpy port, Well B": lambda: _port_rtf(omega_stat, well_b_s),
        "plant paper-c, friction on": lambda: _plant_rtf(scenario.string, 500, sim_s, torque),
        "plant paper-c, friction on, finer": lambda: _plant_rtf(
            scenario.string, 573, sim_s, torque
        ),
        "plant paper-c, frictionless": lambda: _plant_rtf(frictionless, 500, sim_s, 5000.0),
        "solve_ivp RK45 method of lines, frictionless": lambda: _solve_ivp_rtf(
            frictionless, 500, ivp_s, 5000.0
        ),
    }
    cases["plant Well B, friction on, their PI"]()  # warm: the kernel's cache, the imports
    best = dict.fromkeys(cases, 0.0)
    for _ in range(repeats):
        for name, case in cases.items():
            best[name] = max(best[name], case())
    cells = {
        "plant Well B, friction on, their PI": build_plant(well_b).grid.total_cells,
        "Aarsnes & Shor numpy port, Well B": 1000,
        "plant paper-c, friction on": DrillStringPlant(scenario.string, 0.01, 500).grid.total_cells,
        "plant paper-c, friction on, finer": DrillStringPlant(
            scenario.string, 0.01, 573
        ).grid.total_cells,
        "plant paper-c, frictionless": DrillStringPlant(frictionless, 0.01, 500).grid.total_cells,
        "solve_ivp RK45 method of lines, frictionless": 500,
    }
    peers = {
        "plant Well B, friction on, their PI": "Aarsnes & Shor numpy port, Well B",
        "plant paper-c, friction on": "solve_ivp RK45 method of lines, frictionless",
        "plant paper-c, friction on, finer": "solve_ivp RK45 method of lines, frictionless",
        "plant paper-c, frictionless": "solve_ivp RK45 method of lines, frictionless",
    }
    durations = {
        "plant Well B, friction on, their PI": well_b_s,
        "Aarsnes & Shor numpy port, Well B": well_b_s,
        "solve_ivp RK45 method of lines, frictionless": ivp_s,
    }
    rows = []
    for name in cases:
        peer = peers.get(name)
        rows.append(
            {
                "case": name,
                "cells": cells[name],
                "sim_s": durations.get(name, sim_s),
                "realtime_factor": best[name],
                "peer": peer or "",
                "vs_peer": best[name] / best[peer] if peer else float("nan"),
            }
        )
    return rows
