"""Aarsnes & Shor's parameters in drillbench's terms: the scenario their code simulates.

The mapping (docs/plant/aarsnes-shor.md, "Mapping"): the pipe is their pipe; the collar is
a section of their ``Jc`` (their π included), ``Gc`` and density ``rho·Gc/Gp``, so its
waves travel at their ``c_t`` with their impedance ``Jc·Gc/c_t``; the last of their
collar cells is our lumped BHA; the side force is ``g·sin(θ)·density·A`` (their weight
in air) with their radii, which gives their friction as a speed change per step; their
damping ``kt`` is ``2·kt·dt`` per second; their PI is ``stiff_pi`` with
``kp = 38e3 − 100e3·dt`` (ours integrates the current error too).
"""

from __future__ import annotations

import math

import numpy as np

from plant_emulator.reference.aarsnes_shor import WELL_B, Parameters, effective_damping_per_s

#: MAIN.m's (MD m, mu, fRat, oThres rad/s) for Well B.
WELL_B_ARGS = (2500.0, 0.3, 0.65, 1.5)
#: drillbench's own second well, in their code's terms (docs/plant/aarsnes-shor.md):
#: 3000 m, 5" pipe, 150 m of 6-1/2" collar, vertical to 800 m, 85 deg from 1800 m.
WELL_H = {
    **WELL_B,
    "LcV": (150.0,),
    "ODV": (0.1651,),
    "IDV": (0.0714,),
    "Lc": 150.0,
    "pipe_OD": 0.127,
    "pipe_ID": 0.1086,
    "MD_prof": (0, 800, 1800, 6000),
    "inc_prof": (0, 0, 85, 85),
    "kt": 100.0,
}
WELL_H_ARGS = (3000.0, 0.25, 0.7, 1.0)
#: Their PI (MAIN.m) and the control period.
KP_NMS, KI_NM, PERIOD_S = 38e3, 100e3, 0.01
#: Side-force sampling in a curved stretch, m: sin(θ) linear in between is within 3e-4.
SAMPLE_M = 50.0


def collar_density_kg_m3(p: Parameters) -> float:
    """Density of the collar their code simulates: waves at c_t, torque Jc·Gc·strain."""
    return p.rho * p.Gc / p.Gp


def bha_length_m(p: Parameters) -> float:
    """Length of their last collar cell, which becomes the lumped BHA, m."""
    return p.Lc / p.Pc


def inclination_rad(p: Parameters, md_m: np.ndarray, well: dict) -> np.ndarray:
    """Their inclination profile (linear in MD between its points), rad."""
    return np.interp(md_m, well["MD_prof"], well["inc_prof"]) * math.pi / 180


def normal_force_points(p: Parameters, well: dict) -> list[list[float]]:
    """``[md_m, N/m]`` pairs of the side force, the pipe's down to Lp, the collar's below."""
    g = 9.81
    rho_c = collar_density_kg_m3(p)
    md_total = p.Lp + p.Lc
    breaks = np.asarray(well["MD_prof"], dtype=float)

    def stretch(top: float, bottom: float) -> np.ndarray:
        inner = breaks[(breaks > top) & (breaks < bottom)]
        return np.unique(np.concatenate(([top, bottom], inner, np.arange(top, bottom, SAMPLE_M))))

    pipe = stretch(0.0, p.Lp)
    collar = stretch(p.Lp + 1e-3, md_total)
    points = [
        [float(x), float(g * math.sin(th) * p.rho * p.Ap)]
        for x, th in zip(pipe, inclination_rad(p, pipe, well), strict=True)
    ]
    points += [
        [float(x), float(g * math.sin(th) * rho_c * p.Ac)]
        for x, th in zip(collar, inclination_rad(p, collar, well), strict=True)
    ]
    return points


def scenario_document(p: Parameters, well: dict, name: str, rpm: float) -> dict:
    """The drillbench scenario document of their well under their PI at ``rpm``."""
    rho_c = collar_density_kg_m3(p)
    bha_m = bha_length_m(p)
    return {
        "name": name,
        "string": {
            "sections": [
                {
                    "length_m": p.Lp,
                    "area_m2": p.Ap,
                    "polar_moment_m4": p.Jp,
                    "shear_modulus_pa": p.Gp,
                    "density_kg_m3": p.rho,
                    "outer_radius_m": p.Pro,
                },
                {
                    "length_m": p.Lc - bha_m,
                    "area_m2": float(p.Ac),
                    "polar_moment_m4": float(p.Jc),
                    "shear_modulus_pa": p.Gc,
                    "density_kg_m3": rho_c,
                    "outer_radius_m": float(p.Cro),
                },
            ],
            "top_drive_inertia_kgm2": p.I_TD,
            "bha_inertia_kgm2": float(p.Jc * rho_c * bha_m),
            "damping_per_s": effective_damping_per_s(p),
        },
        "friction": {
            "mu_static": p.f_thres,
            "mu_kinetic": p.f_thres * p.f_tRat,
            "omega_c_rad_s": p.o_thres,
            "normal_force_n_per_m": normal_force_points(p, well),
        },
        "grid": {"cells": p.Pp + p.Pc},
        "reference": [{"at_s": 0, "to_rpm": rpm, "ramp_s": 3}],
        "duration_s": 60,
        "control_period_s": PERIOD_S,
        "actuator": {"torque_limit_nm": 100000},
        "controller": {"name": "stiff_pi", "kp_nms": KP_NMS - KI_NM * PERIOD_S, "ki_nm": KI_NM},
    }
