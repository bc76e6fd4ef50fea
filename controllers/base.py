"""The controller interface shared by every control law.

A controller is a plain steppable object: it declares which measurements it needs,
takes them with the time, and returns the motor torque.  The public :meth:`Controller.step`
checks the inputs and does the bookkeeping (time, saturation, finiteness); subclasses
write :meth:`Controller._step` only.  Nothing here knows a bus, a clock or a file.
"""

from __future__ import annotations

import math
import types
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

from bench.errors import InputError, SimulationError
from controllers.reference import ReferenceSchedule
from plant_emulator.params import StringParams

#: Surface measurements: available on any rig.
SURFACE = frozenset({"omega_td", "tau_td", "tau_motor"})
#: Simulation-only truth (downhole speed and lumped disturbance), from the truth frame.
TRUTH = SURFACE | frozenset({"omega_dh", "disturbance"})


@dataclass(frozen=True, slots=True)
class Measurement:
    """What a controller may see at one control step (SI units).

    Parameters
    ----------
    omega_td_rad_s : float
        Top-drive speed, rad/s.
    tau_td_nm : float
        Pipe torque at the top of the string, N·m.
    tau_motor_nm : float
        Motor torque the plant applied over the previous step, N·m.
    omega_dh_rad_s : float
        Downhole (BHA) speed, rad/s; NaN unless the truth frame is available.
    disturbance_nm : float
        Lumped disturbance d(t) (friction + damping torque along the string), N·m;
        NaN unless the truth frame is available.
    """

    omega_td_rad_s: float
    tau_td_nm: float
    tau_motor_nm: float
    omega_dh_rad_s: float = math.nan
    disturbance_nm: float = math.nan

    _FIELDS: ClassVar[dict[str, str]] = {
        "omega_td": "omega_td_rad_s",
        "tau_td": "tau_td_nm",
        "tau_motor": "tau_motor_nm",
        "omega_dh": "omega_dh_rad_s",
        "disturbance": "disturbance_nm",
    }

    def require(self, names: frozenset[str]) -> None:
        """Raise :class:`InputError` if a required measurement is missing or non-finite."""
        for short in sorted(names):
            value = getattr(self, self._FIELDS[short])
            if not math.isfinite(value):
                raise InputError(
                    f"measurement {self._FIELDS[short]} is {value!r}; "
                    f"the controller needs a finite value"
                )


@dataclass(frozen=True)
class ControlContext:
    """What a controller is designed with: the string model and the task.

    Parameters
    ----------
    string : StringParams
        The nominal drillstring model (the scenario's description).
    reference : ReferenceSchedule
        The planned downhole speed reference (its future is known).
    torque_limit_nm : float
        Actuator torque limit, N·m (symmetric).
    period_s : float
        Control period, s.
    seed : int
        Seed for anything random a controller does (measurement noise).
    """

    string: StringParams
    reference: ReferenceSchedule
    torque_limit_nm: float
    period_s: float
    seed: int = 0


@dataclass(frozen=True)
class ControllerParams:
    """Parameters every controller accepts."""

    disturbance_rejection: bool = False


class Controller(ABC):
    """Base of every control law.

    Subclasses set ``name`` and ``Params`` and implement :meth:`_step`; they may
    override :attr:`requires` when it depends on the parameters (output feedback).
    """

    name: ClassVar[str]
    Params: ClassVar[type[ControllerParams]] = ControllerParams
    #: Measurements the law needs (a subset of :data:`TRUTH`).
    needs: ClassVar[frozenset[str]] = SURFACE

    def __init__(self, params: ControllerParams, context: ControlContext) -> None:
        self.params = params
        self.context = context
        self._t_last: float | None = None
        self._terms: dict[str, float] = {}

    @property
    def requires(self) -> frozenset[str]:
        """Measurements this instance needs at every step."""
        return self.needs

    def step(self, meas: Measurement, t_s: float) -> float:
        """Compute the motor torque command for time ``t_s``.

        Parameters
        ----------
        meas : Measurement
            The measurements of this control step.
        t_s : float
            Simulation time of the step, s; strictly increasing from call to call.

        Returns
        -------
        float
            Motor torque command, N·m, within ± the torque limit.
        """
        if not math.isfinite(t_s):
            raise InputError(f"{self.name}: time must be finite, got {t_s!r}")
        if self._t_last is not None and not t_s > self._t_last:
            raise InputError(
                f"{self.name}: time must increase (dt > 0): {t_s!r} after {self._t_last!r}"
            )
        meas.require(self.requires)
        self._terms = {}
        raw = float(self._step(meas, t_s))
        if not math.isfinite(raw):
            raise SimulationError(f"{self.name}: control law returned {raw!r} at t={t_s:.6f}s")
        limit = self.context.torque_limit_nm
        command = min(max(raw, -limit), limit)
        self._terms["command_raw_nm"] = raw
        self._terms["saturated"] = float(command != raw)
        self._t_last = t_s
        return command

    @abstractmethod
    def _step(self, meas: Measurement, t_s: float) -> float:
        """The control law: torque command (before saturation), N·m."""

    def _record(self, **terms: float) -> None:
        """Store internal terms of this step for logging (called from :meth:`_step`)."""
        self._terms.update(terms)

    def internals(self) -> Mapping[str, float]:
        """Internal terms of the last step (reference, feedback, feedforward, mode…)."""
        return types.MappingProxyType(self._terms)
