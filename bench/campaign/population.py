"""A seeded population of physically plausible wells, written as ordinary scenario files.

Each well is drawn from distributions a drilling engineer would recognise
(docs/background/population.md): a shape and its survey (bench/campaign/wellpath.py),
MD 1000-6000 m, a string of 2-4 sections from an API-size catalogue matched to a hole
size (drill pipe, optionally a tapered second pipe, heavy-weight, collars; the heavy-
weight and the collars of equal length in a quarter of the wells, so of equal transport
time: one steel per well), friction factors (μ_s > μ_k, a tenth of the wells without
velocity weakening), mud, damping, the top drive's inertia and torque limit, a lumped BHA
and a two-plateau reference on the paper's timing, stretched for a string whose first
torsional period is longer than the paper's plateau allows for (:func:`time_plan`).
The static break-away torque ``∫ r_o μ_s F_N dx`` (soft string, the plant's own normal
force) is kept below 90 % of the torque limit: friction
factors are scaled down to fit (not below :data:`MU_STATIC_MIN`), else the drive is the
next class up, else the well is drawn again.

:func:`write_population` writes ``well-NNN.yaml`` and ``well-NNN.csv`` (its survey) per
well and ``wells.csv``, the index of what was drawn and derived (the features the
figures are drawn over); any well is rerun by hand like any scenario.  The same seed
and size give the same files (:data:`GENERATOR_VERSION` changes when they would not).
"""

from __future__ import annotations

import csv
import io
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bench.campaign.wellpath import SHAPES, draw_plan, stations, survey_csv
from bench.errors import ConfigError
from controllers.transfer import first_torsional_frequency_rad_s, friction_torque_nm
from plant_emulator.params import FrictionParams, Section, StringParams
from plant_emulator.survey import soft_string_normal_force

#: Bumped whenever a seed would give other wells (2: the time plan follows the period).
GENERATOR_VERSION = 2

INCH_M = 0.0254

#: Hole classes: drill pipe, heavy-weight and collar sizes (OD, ID in inches) that fit
#: together, the lumped BHA's nominal inertia (bit, motor, MWD; kg·m²).
HOLE_CLASSES: dict[str, dict[str, Any]] = {
    "6in": {
        "pipe": [(3.5, 2.764), (4.0, 3.340)],
        "heavy": [(3.5, 2.0625), (4.0, 2.5625)],
        "collar": [(4.75, 2.25)],
        "bha_kgm2": 30.0,
    },
    "8.5in": {
        "pipe": [(5.0, 4.276), (5.5, 4.778)],
        "heavy": [(5.0, 3.0)],
        "collar": [(6.25, 2.8125), (6.75, 2.8125)],
        "bha_kgm2": 80.0,
    },
    "12.25in": {
        "pipe": [(5.5, 4.778), (5.875, 5.153), (6.625, 5.901)],
        "heavy": [(5.5, 3.375)],
        "collar": [(8.0, 2.8125), (9.5, 3.0)],
        "bha_kgm2": 150.0,
    },
}

#: MD range of each shape, m (the extended-reach wells are the long ones).
MD_RANGE_M = {
    "vertical": (1000.0, 4500.0),
    "J": (1000.0, 5000.0),
    "S": (1500.0, 5000.0),
    "horizontal": (2000.0, 6000.0),
    "extended_reach": (3000.0, 6000.0),
}

#: Friction factors are not scaled below this to fit the drive.
MU_STATIC_MIN = 0.15
#: The static break-away stays below this share of the torque limit.
BREAKAWAY_SHARE_MAX = 0.9
#: Range of the top drives' torque limits, N·m.
DRIVE_LIMITS_NM = (25e3, 100e3)

#: The paper's time plan (its reference (66)): the first change at 20 s, 40 s from each
#: change to the next (and from the last to the end), 10 s mollifier ramps.
PAPER_START_S, PAPER_PLATEAU_S, PAPER_RAMP_S = 20.0, 40.0, 10.0
#: First-mode periods a plateau holds: the paper's 40 s on its own string (scenario C,
#: T1 = 6.6 s with the top drive held) hold 6.
PLATEAU_PERIODS = 6.0


@dataclass(frozen=True)
class TimePlan:
    """When a well's reference changes, how long its ramps take, when its run ends (s)."""

    stretch: float
    changes_s: tuple[float, float]
    ramp_s: float
    duration_s: float


def time_plan(first_period_s: float) -> TimePlan:
    """The paper's time plan, stretched so each plateau holds :data:`PLATEAU_PERIODS`
    periods of the string's first torsional mode (docs/background/population.md).

    A law damps the string's ringing a round trip at a time, so what it needs to settle is
    a number of periods, not seconds: the paper's 40 s give scenario C six, and a 6 km
    string's 11 s period would get 3.6.  Plateaus and ramps (a ramp's excitation of the
    mode goes with its length in periods) are stretched by
    ``max(1, PLATEAU_PERIODS·T1/PAPER_PLATEAU_S)``; a shorter string keeps the paper's
    timing (its break-away and wind-up do not shrink with the period), and the rest before
    the first change, where nothing moves, stays 20 s.

    Parameters
    ----------
    first_period_s : float
        The string's first torsional period ``2π/Ω₁``, s (top drive held).
    """
    stretch = round(max(1.0, PLATEAU_PERIODS * first_period_s / PAPER_PLATEAU_S), 3)
    plateau = round(PAPER_PLATEAU_S * stretch, 1)
    ramp = round(PAPER_RAMP_S * stretch, 1)
    second = PAPER_START_S + plateau
    return TimePlan(stretch, (PAPER_START_S, second), ramp, second + plateau)


@dataclass(frozen=True)
class PopulationSpec:
    """What a population is: its seed and its size."""

    seed: int
    wells: int

    def __post_init__(self) -> None:
        if self.seed < 0 or self.wells < 1:
            raise ConfigError(f"population: seed >= 0 and wells >= 1, got {self}")

    @property
    def names(self) -> tuple[str, ...]:
        """The wells' names, ``well-000`` …"""
        width = max(3, len(str(self.wells - 1)))
        return tuple(f"well-{i:0{width}d}" for i in range(self.wells))

    @property
    def folder_name(self) -> str:
        """The folder the population is written to (its seed, size and generator)."""
        return f"population-v{GENERATOR_VERSION}-seed{self.seed}-n{self.wells}"


@dataclass(frozen=True)
class Well:
    """One drawn well: its scenario document, its survey file and its index row."""

    name: str
    document: dict[str, Any]
    survey: str
    features: dict[str, Any]
    #: The reference timing's rule and numbers, for the file's header comment.
    timing: str = ""


def _tube(od_in: float, id_in: float) -> tuple[float, float, float]:
    """Area (m²), polar moment (m⁴) and outer radius (m) of a tube."""
    ro, ri = od_in * INCH_M / 2, id_in * INCH_M / 2
    return math.pi * (ro**2 - ri**2), math.pi / 2 * (ro**4 - ri**4), ro


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _sections(rng: np.random.Generator, md_m: float) -> tuple[list[dict[str, Any]], str, int]:
    """The string, top to bottom, as scenario section mappings; its hole class and kind."""
    hole = str(rng.choice(list(HOLE_CLASSES)))
    sizes = HOLE_CLASSES[hole]
    count = int(rng.choice([2, 3, 4], p=[0.3, 0.45, 0.25]))
    shear = float(rng.uniform(6.1e10, 8.0e10))  # pipe body and tool joints' compliance
    density = float(rng.uniform(7850.0, 8600.0))  # steel, tool joints' mass spread
    collar_len = float(round(rng.uniform(60.0, 250.0)))
    heavy_len = collar_len if rng.random() < 0.25 else float(round(rng.uniform(90.0, 300.0)))
    pipe = sizes["pipe"][int(rng.integers(len(sizes["pipe"])))]
    collar = sizes["collar"][int(rng.integers(len(sizes["collar"])))]
    heavy = sizes["heavy"][int(rng.integers(len(sizes["heavy"])))]
    parts: list[tuple[str, tuple[float, float], float]] = []
    bottom = collar_len + (heavy_len if count >= 3 else 0.0)
    pipe_len = md_m - bottom
    if count == 4:
        # a tapered string: the larger pipe above (the next class's, or a larger size)
        upper = max(
            (p for c in HOLE_CLASSES.values() for p in c["pipe"] if p[0] > pipe[0]),
            key=lambda p: -p[0],
            default=None,
        )
        if upper is None:  # the largest pipe already: taper down instead
            upper, pipe = pipe, sizes["pipe"][0]
        lower_len = float(round(rng.uniform(0.2, 0.5) * pipe_len))
        parts += [("pipe", upper, pipe_len - lower_len), ("pipe", pipe, lower_len)]
    else:
        parts.append(("pipe", pipe, pipe_len))
    if count >= 3:
        parts.append(("heavy", heavy, heavy_len))
    parts.append(("collar", collar, collar_len))
    out = []
    for _kind, (od, id_), length in parts:
        area, polar, radius = _tube(od, id_)
        out.append(
            {
                "length_m": float(length),
                "area_m2": float(f"{area:.6g}"),
                "polar_moment_m4": float(f"{polar:.6g}"),
                "shear_modulus_pa": float(f"{shear:.4g}"),
                "density_kg_m3": float(f"{density:.4g}"),
                "outer_radius_m": float(f"{radius:.5g}"),
            }
        )
    return out, hole, count


def _string(sections: list[dict[str, Any]], td: float, bha: float) -> StringParams:
    return StringParams(tuple(Section(**s) for s in sections), td, bha)


def _breakaway_nm(
    rows: np.ndarray, sections: list[dict[str, Any]], mud: float, mu_s: float, mu_k: float
) -> tuple[float, float]:
    """Static and kinetic friction torque of the string in the well, N·m."""
    secs = tuple(Section(**s) for s in sections)
    stations_rad = np.column_stack([rows[:, 0], np.radians(rows[:, 1]), np.radians(rows[:, 2])])
    profile = soft_string_normal_force(stations_rad, secs, mud)
    friction = FrictionParams(mu_s, mu_k, 1.0, profile)
    string = StringParams(secs, 1.0, 1.0, 0.0, friction)
    return friction_torque_nm(string, static=True), friction_torque_nm(string, static=False)


def draw_well(rng: np.random.Generator, name: str, seed_note: str) -> Well:
    """One well (see the module docstring)."""
    for _attempt in range(50):
        well = _try_well(rng, name, seed_note)
        if well is not None:
            return well
    raise ConfigError(f"population: no well fitting its drive after 50 draws ({name})")


def _try_well(rng: np.random.Generator, name: str, seed_note: str) -> Well | None:
    shape = str(rng.choice(SHAPES))
    md = float(round(rng.uniform(*MD_RANGE_M[shape])))
    plan = draw_plan(rng, shape, md)
    rows = stations(plan, rng)
    sections, hole, count = _sections(rng, md)
    mud = float(round(rng.uniform(1050.0, 1800.0)))
    mu_s = float(rng.uniform(0.2, 0.5))
    ratio = 1.0 if rng.random() < 0.1 else float(rng.uniform(0.55, 0.95))
    omega_c = float(rng.uniform(0.5, 2.0))
    static, kinetic = _breakaway_nm(rows, sections, mud, mu_s, mu_s * ratio)
    # the drive is sized for the well: the break-away takes a drawn share of its limit
    # (within the range of top drives), so that share spreads over (0, 0.9]
    share = float(rng.uniform(0.05, BREAKAWAY_SHARE_MAX))
    limit = min(max(static / share, DRIVE_LIMITS_NM[0]), DRIVE_LIMITS_NM[1])
    if static > BREAKAWAY_SHARE_MAX * limit:  # the largest drive is not enough
        mu_s *= BREAKAWAY_SHARE_MAX * limit / static * float(rng.uniform(0.7, 1.0))
        if mu_s < MU_STATIC_MIN:
            return None
        static, kinetic = _breakaway_nm(rows, sections, mud, mu_s, mu_s * ratio)
    td = _log_uniform(rng, 1500.0, 5000.0)
    bha = _log_uniform(rng, 0.5, 2.0) * HOLE_CLASSES[hole]["bha_kgm2"]
    damping = _log_uniform(rng, 0.03, 0.15)
    first = float(round(rng.uniform(60.0, 180.0)))
    second = float(round(rng.uniform(40.0, 150.0)))
    if abs(second - first) < 20.0:
        second = first - 20.0 if first - 20.0 >= 40.0 else first + 20.0
    td, bha = float(f"{td:.5g}"), float(f"{bha:.4g}")  # as written
    string = _string(sections, td, bha)
    times = string.transport_times_s
    period = 2.0 * math.pi / first_torsional_frequency_rad_s(string)
    plan_t = time_plan(period)
    survey = survey_csv(plan, rows, name)
    mu_s, mu_k = float(f"{mu_s:.4g}"), float(f"{mu_s * ratio:.4g}")
    limit = float(round(limit, -2))
    # what the index says is what the files hold: the torques from the written (rounded)
    # survey and factors, as the scenario loader will compute them
    written = np.array([[float(v) for v in line.split(",")] for line in survey.splitlines()[2:]])
    static, kinetic = _breakaway_nm(written, sections, mud, mu_s, mu_k)
    description = (
        f"Generated {shape.replace('_', ' ')} well ({seed_note}): MD {md:.0f} m, "
        f"{count} sections in a {hole} hole, static break-away {static / 1e3:.1f} kN·m "
        f"(kinetic {kinetic / 1e3:.1f}) against a {limit / 1e3:.0f} kN·m drive."
    )
    timing = (
        f"Reference timing: the paper's (changes at 20 and 60 s, 10 s ramps, 100 s) "
        f"stretched by {plan_t.stretch:g} = max(1, {PLATEAU_PERIODS:g} x T1 / "
        f"{PAPER_PLATEAU_S:g} s), so that each plateau holds {PLATEAU_PERIODS:g} periods of "
        f"the first torsional mode (T1 = {period:.2f} s, top drive held) as the paper's "
        "does on its own string; a shorter period keeps the paper's timing."
    )
    document = {
        "name": name,
        "description": description,
        "string": {
            "sections": sections,
            "top_drive_inertia_kgm2": td,
            "bha_inertia_kgm2": bha,
            "damping_per_s": float(f"{damping:.3g}"),
        },
        "friction": {
            "mu_static": mu_s,
            "mu_kinetic": mu_k,
            "omega_c_rad_s": float(f"{omega_c:.3g}"),
            "survey": f"{name}.csv",
            "mud_density_kg_m3": mud,
        },
        "grid": {"cells": 500},
        "reference": [
            {"at_s": plan_t.changes_s[0], "to_rpm": first, "ramp_s": plan_t.ramp_s},
            {"at_s": plan_t.changes_s[1], "to_rpm": second, "ramp_s": plan_t.ramp_s},
        ],
        "duration_s": plan_t.duration_s,
        "control_period_s": 0.01,
        "actuator": {"torque_limit_nm": limit},
        "controller": {"name": "stiff_pi"},
    }
    zetas = [s.impedance_nms for s in string.sections]
    features = {
        "name": name,
        "shape": shape,
        "hole": hole,
        "md_m": md,
        "sections": count,
        "max_inclination_deg": round(plan.max_inclination_deg, 1),
        "t_tot_s": round(sum(times), 4),
        "t_bottom_s": round(times[-1], 4),
        "equal_times": int(any(abs(a - b) < 1e-9 for a, b in _pairs(times))),
        "zeta_top_nms": round(zetas[0], 1),
        "zeta_ratio": round(zetas[-1] / zetas[0], 2),
        "mu_static": mu_s,
        "mu_kinetic": mu_k,
        "static_nm": round(static),
        "kinetic_nm": round(kinetic),
        "torque_limit_nm": limit,
        "breakaway_ratio": round(static / limit, 3),
        "kinetic_ratio": round(kinetic / limit, 3),
        "top_drive_inertia_kgm2": round(td),
        "bha_inertia_kgm2": round(bha, 1),
        "damping_per_s": round(damping, 3),
        "first_rpm": first,
        "second_rpm": second,
    }
    features["first_period_s"] = round(period, 3)
    features["time_stretch"] = plan_t.stretch
    return Well(name, document, survey, features, timing)


def _pairs(values: tuple[float, ...]) -> list[tuple[float, float]]:
    return [(a, b) for i, a in enumerate(values) for b in values[i + 1 :]]


def draw_population(spec: PopulationSpec) -> list[Well]:
    """Every well of ``spec``, in order (each from its own stream: well k does not change
    when the population grows)."""
    note = f"population seed {spec.seed}, generator v{GENERATOR_VERSION}"
    return [
        draw_well(np.random.default_rng([spec.seed, k]), name, note)
        for k, name in enumerate(spec.names)
    ]


def write_population(spec: PopulationSpec, root: Path) -> Path:
    """Write the population under ``root/<spec.folder_name>``; that folder.

    Written once: an existing folder with the same index is reused as it is.
    """
    folder = Path(root) / spec.folder_name
    wells = draw_population(spec)
    index = _index_csv(wells)
    target = folder / "wells.csv"
    if target.is_file() and target.read_text() == index:
        return folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for well in wells:
            (folder / f"{well.name}.csv").write_text(well.survey)
            text = yaml.safe_dump(well.document, sort_keys=False, width=100, allow_unicode=True)
            lines = [well.document["description"], *textwrap.wrap(well.timing, 88)]
            header = "".join(f"# {line}\n" for line in lines)
            (folder / f"{well.name}.yaml").write_text(header + text)
        partial = folder / "wells.csv.part"
        partial.write_text(index)
        partial.replace(target)  # last, so that a half-written folder is never reused
    except OSError as err:
        raise ConfigError(f"{folder}: cannot write the population: {err.strerror}") from err
    return folder


def _index_csv(wells: list[Well]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(wells[0].features), lineterminator="\n")
    writer.writeheader()
    for well in wells:
        writer.writerow(well.features)
    return buffer.getvalue()


def read_index(folder: Path) -> list[dict[str, str]]:
    """The rows of a written population's ``wells.csv``."""
    with (Path(folder) / "wells.csv").open() as fh:
        return list(csv.DictReader(fh))
