"""Normal force along the string from a well survey: the soft-string torque-and-drag model.

Survey files are CSV with the columns ``md_m, inc_deg, azi_deg`` (header required, ``#``
comments allowed).  Between stations the well path follows the minimum-curvature arc
(a circular arc joining the two station tangents).

Soft-string model (Johancsik, Friesen & Dawson, 1984) for a rotating string with no axial
motion (bit off-bottom, so axial friction vanishes and all friction is torque).  From the
bit (tension ``T = 0``) up, for each element of length ``ds`` with buoyed weight
``W = w·ds``, mean inclination ``θ``, inclination change ``Δθ = θ_upper − θ_lower`` and
azimuth change ``Δφ``:

    F_N = sqrt((T·Δφ·sin θ)² + (T·Δθ + W·sin θ)²),    T_upper = T + W·cos θ .

In a build section (Δθ < 0) tension pulls the pipe to the high side, against its weight;
in a drop section it adds to it.  The normal force per length is ``F_N/ds``.  Buoyed
weight per length ``w = (rho_steel − rho_mud)·A·g``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from bench.errors import ConfigError
from plant_emulator.params import NormalForceProfile, Section

GRAVITY_M_S2 = 9.80665


def read_survey(path: Path) -> np.ndarray:
    """Read a survey CSV into an array of rows ``(md_m, inc_rad, azi_rad)``.

    Raises :class:`ConfigError` naming the file and line for anything malformed.
    """
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read survey: {err.strerror}") from err
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.reader(lines)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ConfigError(f"{path}: survey is empty") from None
    expected = ["md_m", "inc_deg", "azi_deg"]
    if header != expected:
        raise ConfigError(
            f"{path}: survey header must be {','.join(expected)}, got {','.join(header)}"
        )
    rows = []
    for number, row in enumerate(reader, start=2):
        try:
            md, inc, azi = (float(v) for v in row)
        except ValueError:
            raise ConfigError(
                f"{path}: survey row {number}: expected 3 numbers, got {row}"
            ) from None
        if not all(math.isfinite(v) for v in (md, inc, azi)):
            raise ConfigError(f"{path}: survey row {number}: non-finite value")
        if not 0.0 <= inc <= 180.0:
            raise ConfigError(f"{path}: survey row {number}: inc_deg={inc} outside [0, 180]")
        rows.append((md, math.radians(inc), math.radians(azi)))
    data = np.array(rows)
    if len(data) < 2:
        raise ConfigError(f"{path}: survey needs at least two stations")
    if np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"{path}: survey md_m must be strictly increasing")
    return data


def _tangent(inc: np.ndarray, azi: np.ndarray) -> np.ndarray:
    """Unit tangent (north, east, down) of the well path."""
    return np.stack([np.sin(inc) * np.cos(azi), np.sin(inc) * np.sin(azi), np.cos(inc)], axis=-1)


def interpolate_survey(stations: np.ndarray, md_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inclination and azimuth (rad) at the depths ``md_m`` along minimum-curvature arcs.

    Beyond the last station the path holds its last direction.
    """
    md_m = np.asarray(md_m, dtype=float)
    md_s = stations[:, 0]
    t_s = _tangent(stations[:, 1], stations[:, 2])
    k = np.clip(np.searchsorted(md_s, md_m, side="right") - 1, 0, len(md_s) - 2)
    frac = np.clip((md_m - md_s[k]) / (md_s[k + 1] - md_s[k]), 0.0, 1.0)
    t1, t2 = t_s[k], t_s[k + 1]
    dogleg = np.arccos(np.clip(np.sum(t1 * t2, axis=-1), -1.0, 1.0))
    small = dogleg < 1e-9
    safe = np.where(small, 1.0, dogleg)
    w1 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * safe) / np.sin(safe))
    w2 = np.where(small, frac, np.sin(frac * safe) / np.sin(safe))
    t = w1[:, None] * t1 + w2[:, None] * t2
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    inc = np.arccos(np.clip(t[:, 2], -1.0, 1.0))
    azi = np.arctan2(t[:, 1], t[:, 0])
    return inc, azi


def soft_string_normal_force(
    stations: np.ndarray,
    sections: tuple[Section, ...],
    mud_density_kg_m3: float,
    step_m: float = 5.0,
    source: str = "survey",
) -> NormalForceProfile:
    """Normal force per length (N/m) along a string of ``sections`` hanging in the well.

    Parameters
    ----------
    stations : ndarray
        Survey rows ``(md_m, inc_rad, azi_rad)`` from :func:`read_survey`.
    sections : tuple of Section
        The string, top to bottom; its length sets the bit depth.
    mud_density_kg_m3 : float
        Drilling-fluid density for buoyancy, kg/m³.
    step_m : float
        Element length of the integration, m.
    source : str
        Provenance written into the profile.
    """
    if not (math.isfinite(mud_density_kg_m3) and mud_density_kg_m3 >= 0):
        raise ConfigError(f"mud_density_kg_m3 must be >= 0, got {mud_density_kg_m3!r}")
    length = sum(s.length_m for s in sections)
    nodes = np.linspace(0.0, length, max(2, math.ceil(length / step_m) + 1))
    inc, azi = interpolate_survey(stations, nodes)
    mid = (nodes[:-1] + nodes[1:]) / 2
    bounds = np.cumsum([s.length_m for s in sections])
    which = np.minimum(np.searchsorted(bounds, mid, side="right"), len(sections) - 1)
    weight_per_m = np.array(
        [(s.density_kg_m3 - mud_density_kg_m3) * s.area_m2 * GRAVITY_M_S2 for s in sections]
    )[which]
    if np.any(weight_per_m < 0):
        raise ConfigError(f"mud_density_kg_m3={mud_density_kg_m3} exceeds the steel density")
    ds = np.diff(nodes)
    normal = np.empty_like(mid)
    tension = 0.0
    for j in range(len(mid) - 1, -1, -1):  # from the bit up
        theta = 0.5 * (inc[j] + inc[j + 1])
        d_theta = inc[j] - inc[j + 1]
        d_phi = math.remainder(azi[j] - azi[j + 1], 2 * math.pi)
        weight = weight_per_m[j] * ds[j]
        normal[j] = (
            math.hypot(
                tension * d_phi * math.sin(theta), tension * d_theta + weight * math.sin(theta)
            )
            / ds[j]
        )
        tension += weight * math.cos(theta)
    return NormalForceProfile(md_m=tuple(mid), n_per_m=tuple(normal), source=source)
