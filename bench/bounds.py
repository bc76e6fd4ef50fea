"""The bounds of every number a scenario or campaign file may hold, in one table.

Each bound is physical (what a drill string, a rig or this bench can be) or a budget
(what one run may cost); together they keep every valid input's time and memory bounded:
the grid has at most :data:`MAX_GRID_CELLS` cells, a run at most :data:`MAX_CONTROL_STEPS`
control steps and :data:`MAX_PLANT_WORK` cell updates, a file at most
:data:`MAX_DOCUMENT_BYTES`.  docs/reference/scenario.md lists the keys.

A key is a dotted path with ``[]`` for any list index (``string.sections[].length_m``);
a ``*`` stands for one or more characters.  A new number in a scenario or campaign gets
its line here: :meth:`bench.config.DocumentReader.number` refuses a key it cannot find.
"""

from __future__ import annotations

import fnmatch
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    """``low <= value <= high`` (``<`` where open), in ``unit``; ``note`` says why."""

    low: float
    high: float
    unit: str = ""
    note: str = ""
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def text(self) -> str:
        """``≥ 1, ≤ 20000`` (``>``/``<`` where open): the bound as the reference shows it."""
        low = f"{'>' if self.low_open else '≥'} {_num(self.low)}"
        return f"{low}, {'<' if self.high_open else '≤'} {_num(self.high)}"

    def problem(self, value: float) -> str | None:
        """What is wrong with ``value`` (``None``: within bounds)."""
        unit = f" {self.unit}" if self.unit else ""
        span = f"bounds {_num(self.low)}…{_num(self.high)}{unit}"
        if self.note:
            span += f": {self.note}"
        if value < self.low or (self.low_open and value == self.low):
            op = ">" if self.low_open else ">="
            return f"must be {op} {_num(self.low)}{unit}, got {_num(value)} ({span})"
        if value > self.high or (self.high_open and value == self.high):
            op = "<" if self.high_open else "<="
            return f"must be {op} {_num(self.high)}{unit}, got {_num(value)} ({span})"
        return None


def _num(value: float) -> str:
    """``20000``, ``0.0001``, ``1e+08``, ``1.84e+19`` (any int, without overflow)."""
    if isinstance(value, int) and abs(value) >= 10**300:
        return f"~1e+{len(str(abs(value))) - 1}"
    value = float(value)
    if value.is_integer() and abs(value) < 1e6:
        return str(int(value))
    return f"{value:.6g}"


# --------------------------------------------------------------------------- budgets
#: Largest scenario, campaign or ``--set`` text read, bytes (the worst, a flow list of
#: 65 000 numbers, reads in ~1 s; the paper's files are 1.5-3 kB).
MAX_DOCUMENT_BYTES = 128 * 1024
#: Largest survey file, bytes (a station every metre of a 20 km well is ~500 kB).
MAX_SURVEY_BYTES = 1024 * 1024
#: Largest tally file, bytes (a line for every joint of a 20 km string is ~200 kB).
MAX_TALLY_BYTES = 512 * 1024
#: Most sections a tally makes after merging and lumping (each costs the plant a junction).
MAX_TALLY_SECTIONS = 200
#: Deepest nesting of lists and mappings in a document (the schema needs 5).
MAX_DEPTH = 32
#: Most values in a document once YAML aliases are expanded (an alias bomb is refused).
MAX_VALUES = 100_000
#: Longest number written in a document, characters (an integer of 10**5 digits costs
#: seconds to read).
MAX_NUMBER_CHARS = 64
#: Most grid cells along the whole string after the rounding of :func:`make_grid` (a
#: section has at least one cell per control period of wave travel).
MAX_GRID_CELLS = 20_000
#: Most control steps in a run (duration / period): the run's table is ~200 B a step.
MAX_CONTROL_STEPS = 1_000_000
#: Most cell updates in a run (grid cells x plant steps; the paper's runs: 3e7, and
#: 6e7 a second here: under half an hour).
MAX_PLANT_WORK = 1e11
#: Longest string, m (the longest wells are ~15 km).
MAX_STRING_LENGTH_M = 20_000.0
#: Most cases a campaign expands to (each is a run).
MAX_CASES = 5_000

#: Longest list of each key (entries).
LENGTHS: Mapping[str, int] = {
    "string.sections": 50,
    "reference": 1_000,
    "friction.normal_force_n_per_m": 10_000,
    "matrix.*": 1_000,
    "overrides": 1_000,
    "expect_fail": 1_000,
    "report.heatmaps": 100,
}

_HOURS = 10_000.0  # s: 2.8 h, the longest run (a campaign case's timeout aside)

# --------------------------------------------------------------------------- scenario
SCENARIO: Mapping[str, Bound] = {
    "string.sections[].length_m": Bound(1, 20_000, "m", "a section of 1 m to 20 km"),
    "string.sections[].area_m2": Bound(1e-5, 1.0, "m²", "steel cross-section"),
    "string.sections[].polar_moment_m4": Bound(1e-10, 0.1, "m⁴", "polar moment of a tube"),
    "string.sections[].shear_modulus_pa": Bound(1e8, 1e12, "Pa", "polymers to diamond"),
    "string.sections[].density_kg_m3": Bound(500, 20_000, "kg/m³", "wood to tungsten"),
    "string.sections[].outer_radius_m": Bound(1e-3, 2.0, "m"),
    "string.tally.min_section_m": Bound(0, 1_000, "m", "shorter components are lumped"),
    "string.top_drive_inertia_kgm2": Bound(1e-3, 1e6, "kg·m²"),
    "string.bha_inertia_kgm2": Bound(1e-3, 1e6, "kg·m²"),
    "string.damping_per_s": Bound(0, 100, "1/s"),
    "friction.mu_static": Bound(0, 2, "", "friction factor"),
    "friction.mu_kinetic": Bound(0, 2, "", "friction factor"),
    "friction.omega_c_rad_s": Bound(0, 100, "rad/s"),
    "friction.mud_density_kg_m3": Bound(0, 5_000, "kg/m³", "air to the heaviest mud"),
    "friction.mud_density_sg": Bound(0, 5, "", "specific gravity: air to the heaviest mud"),
    "friction.mud_density_ppg": Bound(0, 41.7, "ppg", "lb/US gal: air to the heaviest mud"),
    "friction.survey.tvd_tolerance_m": Bound(0.01, 1_000, "m", "TVD column vs minimum curvature"),
    # the [md_m, N/m] pairs
    "friction.normal_force_n_per_m[].md_m": Bound(0, MAX_STRING_LENGTH_M, "m", "measured depth"),
    "friction.normal_force_n_per_m[].n_per_m": Bound(0, 1e6, "N/m", "side force per length"),
    "grid.cells": Bound(10, MAX_GRID_CELLS, "cells", integer=True),
    "reference[].at_s": Bound(0, _HOURS, "s"),
    "reference[].to_rpm": Bound(-1_000, 1_000, "rpm", "a top drive turns at most ~300"),
    "reference[].ramp_s": Bound(0, _HOURS, "s"),
    "duration_s": Bound(0, _HOURS, "s", low_open=True),
    "control_period_s": Bound(1e-4, 1.0, "s", "0.1 ms to 1 s"),
    "seed": Bound(0, 2**63 - 1, integer=True),
    "actuator.torque_limit_nm": Bound(1, 1e6, "N·m"),
    "actuator.drive.time_constant_s": Bound(0, 1, "s", "a torque loop of 0 to 1 s"),
    "actuator.drive.slew_nm_per_s": Bound(0, 1e9, "N·m/s"),
    "actuator.drive.power_limit_w": Bound(0, 1e8, "W", "a top drive is 0.2-2 MW"),
    "link.*.latency_s": Bound(0, 10, "s"),
    "link.*.jitter_s": Bound(0, 10, "s"),
    "link.*.drop_probability": Bound(0, 1, "", high_open=True),
    "link.*.torque_lsb_nm": Bound(0, 1e5, "N·m"),
    "link.*.speed_lsb_rad_s": Bound(0, 100, "rad/s"),
    "link.seed": Bound(0, 2**63 - 1, integer=True),
}

# --------------------------------------------------------------------------- campaign
#: A criterion's limit (the metric's own range is :data:`METRIC_RANGES`).
_CRITERION = Bound(-1e12, 1e12)
CAMPAIGN: Mapping[str, Bound] = {
    "defaults.control_period_ms": Bound(0.1, 1_000, "ms", "0.1 ms to 1 s"),
    "defaults.duration_s": SCENARIO["duration_s"],
    "defaults.timeout_s": Bound(0, 86_400, "s", "a day per case", low_open=True),
    "defaults.profile_hz": Bound(0, 1_000, "Hz", "string profiles per simulated second"),
    "ecus.*.exit_timeout_s": Bound(0, 3_600, "s", "an hour to exit after STOP", low_open=True),
    # a generated well population as the matrix's scenarios (bench/campaign/population.py)
    "matrix.scenario.population.seed": Bound(0, 2**32 - 1, integer=True),
    "matrix.scenario.population.wells": Bound(1, 1_000, "", "wells", integer=True),
    "*criteria.*.max": _CRITERION,
    "*criteria.*.min": _CRITERION,
    # the link keys of a matrix, set or match, in ms as drillbench run's flags
    "latency_ms": Bound(0, 10_000, "ms"),
    "jitter_ms": Bound(0, 10_000, "ms"),
    "torque_lsb_nm": SCENARIO["link.*.torque_lsb_nm"],
}

#: What each metric can be (a criterion outside it can never be met).
METRIC_RANGES: Mapping[str, tuple[float, float]] = {
    "overshoot_pct": (0.0, math.inf),
    "settling_time_s": (0.0, math.inf),
    "residual_osc_rpm": (0.0, math.inf),
    "plateau_offset_rpm": (0.0, math.inf),
    "stick_slip_events": (0.0, math.inf),
    "peak_torque_nm": (0.0, math.inf),
    "rms_torque_nm": (0.0, math.inf),
    "energy_j": (-math.inf, math.inf),
    "torque_rate_rms_nm_s": (0.0, math.inf),
    "torque_limit_fraction": (0.0, 1.0),
    "torque_hf_pp_nm": (0.0, math.inf),
    "rmse_rpm": (0.0, math.inf),
    "compute_us_median": (0.0, math.inf),
    "compute_us_p99": (0.0, math.inf),
}

#: A number in a controller's parameters (each law checks its own meaning).
PARAMETER = Bound(-1e12, 1e12, "", "any controller parameter")

_INDEX = re.compile(r"\[\d+\]")


def pattern_of(key: str) -> str:
    """A dotted key with its list indices as ``[]`` (``sections[1].x`` → ``sections[].x``)."""
    return _INDEX.sub("[]", key)


def lookup(table: Mapping[str, Bound], key: str) -> Bound | None:
    """The bound of ``key`` in ``table``: the exact pattern, else the first glob matching."""
    pattern = pattern_of(key)
    found = table.get(pattern)
    if found is not None:
        return found
    for glob, bound in table.items():
        if "*" in glob and fnmatch.fnmatchcase(pattern, glob.replace("[]", "[[]]")):
            return bound
    return None


def longest(key: str) -> int | None:
    """The most entries the list at ``key`` may hold (``None``: no list bound)."""
    pattern = pattern_of(key)
    if pattern in LENGTHS:
        return LENGTHS[pattern]
    for glob, n in LENGTHS.items():
        if "*" in glob and fnmatch.fnmatchcase(pattern, glob.replace("[]", "[[]]")):
            return n
    return None
