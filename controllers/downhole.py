"""Where a state-feedback law gets the downhole speed: the truth frame, or an observer.

The hook between the laws that feed back ω_DH (``mid``, ``recursive``) and the
boundary-state observer of paper §VII (``controllers/observer.py``, written separately).
A source is updated once per control step with that step's measurements and returns
the downhole speed it knows, together with how old that value is: the truth frame is
current (``delay_s = 0``), the recursive observer's estimate is naturally a transport
time late, which suits MID (its law needs ω_DH one transport time back anyway).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from bench.errors import ConfigError
from controllers.base import ControlContext, Measurement


@runtime_checkable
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


def downhole_source(output_feedback: bool, context: ControlContext) -> DownholeSpeedSource:
    """The truth frame, or (output feedback) the observer of ``controllers/observer.py``.

    The observer module is expected to offer ``DownholeObserver(context)`` implementing
    :class:`DownholeSpeedSource` from surface measurements only.
    """
    if not output_feedback:
        return TruthDownholeSpeed()
    try:
        from controllers.observer import DownholeObserver  # type: ignore[attr-defined]
    except ImportError as err:
        raise ConfigError(
            "output_feedback needs controllers.observer.DownholeObserver, "
            f"which is not available ({err})"
        ) from err
    source = DownholeObserver(context)
    if not isinstance(source, DownholeSpeedSource):
        raise ConfigError("controllers.observer.DownholeObserver is not a DownholeSpeedSource")
    return source
