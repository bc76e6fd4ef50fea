"""Open loop: plays a motor-torque profile, ignoring every measurement."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from bench.errors import ConfigError
from controllers.base import ControlContext, Controller, ControllerParams, Measurement


@dataclass(frozen=True)
class OpenLoopParams(ControllerParams):
    """``torque_profile``: ``[t_s, N·m]`` points, linear in between, held after the last."""

    torque_profile: tuple[tuple[float, float], ...] = ((0.0, 0.0),)

    def __post_init__(self) -> None:
        times = [p[0] for p in self.torque_profile]
        if not times or any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError("torque_profile times must be strictly increasing and non-empty")


class OpenLoop(Controller):
    """Motor torque from a time table: for plant tests (breakaway ramps, pulses)."""

    name = "open_loop"
    Params = OpenLoopParams
    needs = frozenset()

    def __init__(self, params: OpenLoopParams, context: ControlContext) -> None:
        super().__init__(params, context)
        self._t = np.array([p[0] for p in params.torque_profile])
        self._u = np.array([p[1] for p in params.torque_profile])

    def _step(self, meas: Measurement, t_s: float) -> float:
        u = float(np.interp(t_s, self._t, self._u))
        self._record(feedforward_nm=u)
        return u
