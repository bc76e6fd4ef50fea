"""Well trajectories of the generated population: a shape's survey stations.

Five shapes, as directional drilling names them (docs/background/population.md has the
distributions): **vertical** (a few degrees of drift), **J** (kick-off, build, tangent),
**S** (build, tangent, drop, tangent), **horizontal** (build to ~90°, a lateral), and
**extended reach** (a shallow kick-off, a long tangent at 60-85°).  The build and drop
rates are the usual 1-4 °/30 m of a steerable assembly; every 30 m station gets a little
tortuosity (the hole is never the plan), which is what loads a vertical or tangent
section with some side force.  The survey runs past the bit by one station; the soft-
string model (plant_emulator/survey.py) reads it on minimum-curvature arcs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The shapes, in the order the generator draws them from.
SHAPES = ("vertical", "J", "S", "horizontal", "extended_reach")

#: Station spacing of a generated survey, m.
STATION_M = 30.0


@dataclass(frozen=True)
class Plan:
    """A planned trajectory: inclination targets along measured depth.

    Parameters
    ----------
    shape : str
        One of :data:`SHAPES`.
    md_m : float
        Measured depth of the bit, m.
    legs : tuple of (float, float)
        ``(md_m, inc_deg)`` breakpoints of the planned inclination, linear in between
        (a build or drop at a constant rate), held after the last.
    azimuth_deg : float
        Azimuth at the kick-off, deg.
    turn_deg : float
        Azimuth change spread over the build, deg (0: a 2D well).
    tortuosity_deg : float
        Standard deviation of the random inclination and azimuth error per station, deg.
    """

    shape: str
    md_m: float
    legs: tuple[tuple[float, float], ...]
    azimuth_deg: float
    turn_deg: float
    tortuosity_deg: float

    @property
    def kickoff_m(self) -> float:
        """Depth where the inclination first rises above 0, m."""
        return self.legs[0][0]

    @property
    def max_inclination_deg(self) -> float:
        """The plan's largest inclination, deg."""
        return max(inc for _, inc in self.legs)


def _rate_leg(start_md: float, start_inc: float, end_inc: float, rate_deg_30m: float) -> float:
    """End depth of a build or drop from ``start_inc`` to ``end_inc`` at ``rate`` °/30 m."""
    return start_md + abs(end_inc - start_inc) / rate_deg_30m * STATION_M


def draw_plan(rng: np.random.Generator, shape: str, md_m: float) -> Plan:
    """A trajectory of ``shape`` reaching ``md_m`` (the kick-off and rates drawn).

    Depths are fractions of the MD where a fixed depth would not fit a shallow well.
    """
    azimuth = float(rng.uniform(0.0, 360.0))
    tortuosity = float(rng.uniform(0.1, 0.5))
    build = float(rng.uniform(1.5, 4.0))  # °/30 m
    if shape == "vertical":
        legs = ((0.0, 0.0), (md_m, float(rng.uniform(0.5, 3.0))))
        return Plan(shape, md_m, legs, azimuth, 0.0, tortuosity)
    if shape == "extended_reach":
        kickoff = float(rng.uniform(0.05, 0.12)) * md_m
        hold = float(rng.uniform(60.0, 85.0))
    elif shape == "horizontal":
        kickoff = float(rng.uniform(0.25, 0.55)) * md_m
        hold = float(rng.uniform(86.0, 92.0))
    else:  # J and S
        kickoff = float(rng.uniform(0.1, 0.35)) * md_m
        hold = float(rng.uniform(20.0, 60.0))
    end_build = _rate_leg(kickoff, 0.0, hold, build)
    legs = [(kickoff, 0.0), (end_build, hold)]
    if shape == "S":
        # the drop starts part-way between the end of the build and the bit
        drop_at = end_build + float(rng.uniform(0.2, 0.5)) * max(md_m - end_build, 0.0)
        final = float(rng.uniform(0.0, 0.5)) * hold
        drop = float(rng.uniform(1.0, 2.5))
        legs += [(drop_at, hold), (_rate_leg(drop_at, hold, final, drop), final)]
    turn = float(rng.uniform(-30.0, 30.0)) if rng.random() < 0.5 else 0.0
    return Plan(shape, md_m, tuple(legs), azimuth, turn, tortuosity)


def stations(plan: Plan, rng: np.random.Generator) -> np.ndarray:
    """Survey rows ``(md_m, inc_deg, azi_deg)`` every :data:`STATION_M` to one past the bit."""
    md = np.arange(0.0, plan.md_m + 2 * STATION_M, STATION_M)
    knots_md = np.array([m for m, _ in plan.legs])
    knots_inc = np.array([i for _, i in plan.legs])
    inc = np.interp(md, knots_md, knots_inc)
    # the turn follows the build (the azimuth is meaningless while vertical)
    build_end = plan.legs[1][0] if len(plan.legs) > 1 else plan.md_m
    share = np.clip((md - plan.kickoff_m) / max(build_end - plan.kickoff_m, 1.0), 0.0, 1.0)
    azi = plan.azimuth_deg + plan.turn_deg * share
    noise = rng.normal(0.0, plan.tortuosity_deg, size=(2, len(md)))
    noise[:, 0] = 0.0  # the surface station is the rig: vertical
    inc = np.clip(inc + noise[0], 0.0, 180.0)
    azi = np.mod(azi + noise[1], 360.0)
    return np.column_stack([md, inc, azi])


def survey_csv(plan: Plan, rows: np.ndarray, name: str) -> str:
    """The survey file (plant_emulator/survey.py's format) with a header naming the plan."""
    legs = ", ".join(f"{m:.0f} m {i:.1f} deg" for m, i in plan.legs)
    header = (
        f"# {name}: generated {plan.shape} well, MD {plan.md_m:.0f} m; planned inclination "
        f"{legs}; azimuth {plan.azimuth_deg:.0f} deg, turn {plan.turn_deg:+.0f} deg over the "
        f"build; tortuosity {plan.tortuosity_deg:.2f} deg per {STATION_M:.0f} m station"
    )
    lines = [header, "md_m,inc_deg,azi_deg"]
    lines += [f"{m:.1f},{i:.3f},{a:.3f}" for m, i, a in rows]
    return "\n".join(lines) + "\n"
