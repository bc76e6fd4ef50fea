"""Where a state-feedback law gets the downhole speed: the truth frame, or an observer.

The hook between the laws that feed back ω_DH (``mid``, ``recursive``) and the
boundary-state observer of paper §VII (``controllers/observer.py``).
A source is updated once per control step with that step's measurements and returns
the downhole speed it knows, together with how old that value is: the truth frame is
current (``delay_s = 0``), the recursive observer's estimate is naturally a transport
time late, which suits MID (its law needs ω_DH one transport time back anyway).
"""

from __future__ import annotations

from typing import Any, Protocol

from controllers.base import ControlContext, Measurement
from controllers.observer import DownholeObserver


class DownholeSpeedSource(Protocol):
    """Supplies ω_DH to a law.

    Attributes
    ----------
    requires : frozenset of str
        Measurements the source needs (names of :data:`controllers.base.TRUTH`).
    delay_s : float
        The value returned at time t is the downhole speed at ``t − delay_s``, s.
    """

    requires: frozenset[str]
    delay_s: float

    def update(self, meas: Measurement, t_s: float) -> float:
        """Take this step's measurements; return ω_DH(t_s − delay_s), rad/s."""
        ...


class TruthDownholeSpeed:
    """The simulation's truth frame: exact and current (state feedback)."""

    requires = frozenset({"omega_dh"})
    delay_s = 0.0

    def update(self, meas: Measurement, t_s: float) -> float:
        """Return the measured downhole speed, rad/s."""
        return meas.omega_dh_rad_s


def downhole_source(
    output_feedback: bool, context: ControlContext, **observer_options: Any
) -> DownholeSpeedSource:
    """The truth frame, or (output feedback) the observer of ``controllers/observer.py``.

    Parameters
    ----------
    output_feedback : bool
        Estimate ω_DH from the surface measurements instead of reading the truth frame.
    context : ControlContext
        The string, the period and the seed.
    **observer_options
        Keyword arguments of :class:`~controllers.observer.DownholeObserver`
        (``cutoff_hz`` in Hz, ``noise_rad_s`` in rad/s, ``delay_s`` in s); output
        feedback only.
    """
    if not output_feedback:
        return TruthDownholeSpeed()
    return DownholeObserver(context, **observer_options)
