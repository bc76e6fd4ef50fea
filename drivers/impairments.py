"""Link impairment settings (what the link does to frames), as frozen data.

The behaviour that applies them wraps the bus or the codec (see the rest of
``drivers/``); nodes never apply impairments themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from bench.errors import ConfigError


@dataclass(frozen=True)
class PathImpairment:
    """Impairments on one direction of the link.

    Parameters
    ----------
    latency_s : float
        Fixed delay added to every frame, s.
    jitter_s : float
        Extra random delay, uniform in [0, jitter_s], s (seeded).
    drop_probability : float
        Probability that a frame is lost, in [0, 1).
    torque_lsb_nm : float
        Quantisation step of the torques carried on this path, N·m (0: none).
    speed_lsb_rad_s : float
        Quantisation step of the speeds carried on this path, rad/s (0: none).
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop_probability: float = 0.0
    torque_lsb_nm: float = 0.0
    speed_lsb_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "torque_lsb_nm", "speed_lsb_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a non-negative finite number, got {value!r}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ConfigError(f"drop_probability must be in [0, 1), got {self.drop_probability!r}")

    @property
    def is_ideal(self) -> bool:
        """True when this path changes nothing."""
        return self == PathImpairment()


@dataclass(frozen=True)
class LinkImpairments:
    """Both directions: ``command`` (controller → plant) and ``measurement`` (plant →
    controller), with the seed of every random draw."""

    command: PathImpairment = field(default_factory=PathImpairment)
    measurement: PathImpairment = field(default_factory=PathImpairment)
    seed: int = 0
