"""Unit conversions shared by the bench (a light module: no controllers, no scipy)."""

from __future__ import annotations

import math

#: rev/min per rad/s.
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def rpm_to_rad_s(rpm: float) -> float:
    """Convert rev/min to rad/s."""
    return rpm / RPM_PER_RAD_S


def rad_s_to_rpm(rad_s: float) -> float:
    """Convert rad/s to rev/min."""
    return rad_s * RPM_PER_RAD_S
