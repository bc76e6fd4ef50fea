"""The controller interface shared by every control law.

A controller is a plain steppable object: it declares which measurements it needs,
takes them with the time, and returns the motor torque.  The public :meth:`Controller.step`
checks the inputs and does the bookkeeping (time, saturation, finiteness); subclasses
write :meth:`Controller._step` only.  Nothing here knows a bus, a clock or a file.
The contract in full (measurements, context, requires, internals, the switching modes):
docs/background/controllers.md.
"""

from __future__ import annotations

import math
import types
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, NamedTuple

from bench.errors import ConfigError, InputError, SimulationError
from controllers.filters import FirstOrderLowPass
from controllers.reference import ReferenceSchedule
from controllers.transfer import friction_torque_nm, string_inertia_kgm2
from plant_emulator.params import StringParams

#: Surface measurements: available on any rig.
SURFACE = frozenset({"omega_td", "tau_td", "tau_motor"})
#: Simulation-only truth (downhole speed and lumped disturbance), from the truth frame.
TRUTH = SURFACE | frozenset({"omega_dh", "disturbance"})


class Measurement(NamedTuple):
    """What a controller may see at one control step (SI units).

    A named tuple, not a dataclass: one is made every control step, and a frozen
    dataclass costs three times as much to make (docs/performance.md).

    Attributes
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

    #: The short names of :meth:`require` and the fields they stand for.
    _FIELDS = {  # noqa: RUF012 - a class constant, never changed (not a field: no annotation)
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


#: Values of ``disturbance_source``.
DISTURBANCE_SOURCES = ("model", "truth")
#: Values of ``break_mode`` (``auto``: :meth:`Controller._resolve_break_mode`'s rule).
BREAK_MODES = ("auto", "torque", "speed")
#: Bandwidth of the speed-limited break loop, rad/s (I_TD·5 N·m·s/rad: stiff next to ζ).
BREAK_SPEED_BANDWIDTH_RAD_S = 5.0


@dataclass(frozen=True)
class ControllerParams:
    """Parameters every controller accepts: the switching-mode disturbance rejection.

    Parameters
    ----------
    disturbance_rejection : bool
        Break the string loose with a large constant torque, then cancel the constant
        lumped disturbance (docs/background/controllers.md).
    break_torque_nm : float or None
        Mode-1 torque, N·m; ``None``: 1.2 × the model's static break-away torque
        ``∫ r_o μ_s F_N dx``, at most the torque limit.
    release_speed_rad_s : float or None
        Downhole speed that declares the BHA released, rad/s; ``None``: 1.2 × ω_c of
        the friction model (1 rad/s without friction).
    disturbance_source : str or None
        ``"model"``: the kinetic friction torque ``∫ r_o μ_k F_N dx`` of the scenario's
        friction model (torque-and-drag, available on a rig); ``"truth"``: the truth
        frame's ``disturbance_nm`` minus the lumped viscous part, low-pass filtered
        (simulation only); ``None``: the law's choice (:attr:`Controller.default_source`).
    break_mode : str
        ``"torque"``: mode 1 is the constant break torque (the paper); ``"speed"``: the
        top drive winds the string up at the planned speed with the break torque as the
        cap (less top-drive overspeed at release, hence a smaller slip surge); ``"auto"``
        (default): speed where the break torque would race the top drive past the plan
        (:meth:`Controller._resolve_break_mode`), else torque.
    release_hold_s : float or None
        After the release, hold the motor torque at d̂ for this long before the law takes
        over, s; ``None``: the law's :attr:`Controller.default_release_hold_s` (the
        recursive law: the string's transport time; the others: 0, no hold).
    """

    disturbance_rejection: bool = False
    break_torque_nm: float | None = None
    release_speed_rad_s: float | None = None
    disturbance_source: str | None = None
    break_mode: str = "auto"
    release_hold_s: float | None = None

    def __post_init__(self) -> None:
        check_switching_params(self)


def check_switching_params(params: ControllerParams) -> None:
    """Validate the base fields (also called by :class:`Controller`, in case a subclass's
    ``__post_init__`` does not chain up)."""
    if params.disturbance_source not in (None, *DISTURBANCE_SOURCES):
        raise ConfigError(
            f"disturbance_source={params.disturbance_source!r}; "
            f"valid: {', '.join(DISTURBANCE_SOURCES)}"
        )
    if params.break_mode not in BREAK_MODES:
        raise ConfigError(f"break_mode={params.break_mode!r}; valid: {', '.join(BREAK_MODES)}")
    for name in ("break_torque_nm", "release_speed_rad_s"):
        value = getattr(params, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
    hold = params.release_hold_s
    if hold is not None and not (math.isfinite(hold) and hold >= 0):
        raise ConfigError(f"release_hold_s must be a finite number >= 0, got {hold!r}")


class Mode(IntEnum):
    """Switching mode of the disturbance rejection (logged as ``dr_mode``)."""

    #: No disturbance rejection: the law alone.
    OFF = 0
    #: Waiting for the reference to ask for rotation: the law alone.
    WAIT = 1
    #: Mode 1: a large constant torque until the BHA is released.
    BREAK = 2
    #: Mode 2: the law plus the cancellation of the (now constant) disturbance (after
    #: the release hold, if any: the motor torque held at d̂).
    CANCEL = 3


class Controller(ABC):
    """Base of every control law.

    Subclasses set ``name`` and ``Params`` and implement :meth:`_step`; they may
    override :attr:`requires` when it depends on the parameters (output feedback), and
    the hooks :attr:`preview_s`, :attr:`default_release_hold_s`,
    :meth:`_disturbance_torque`, :meth:`_enter_cancel` and :meth:`_downhole_speed_rad_s`.
    :meth:`step` checks the inputs, runs the switching-mode disturbance rejection when
    ``disturbance_rejection`` is on (paper §III-C and §VI: wait for the reference, mode 1
    break the string loose, an optional release hold at d̂, mode 2 the law plus the
    cancellation of d̂), calls :meth:`_step` in every mode and saturates the command.
    The contract and the modes in full: docs/background/controllers.md.
    """

    name: ClassVar[str]
    Params: ClassVar[type[ControllerParams]] = ControllerParams
    #: Measurements the law needs (a subset of :data:`TRUTH`).
    needs: ClassVar[frozenset[str]] = SURFACE
    #: d̂ source when the parameter leaves it open.
    default_source: ClassVar[str] = "model"
    #: Time constant of the low-pass on the truth disturbance, s.
    TRUTH_DISTURBANCE_FILTER_S: ClassVar[float] = 0.5

    def __init__(self, params: ControllerParams, context: ControlContext) -> None:
        check_switching_params(params)
        self.params = params
        self.context = context
        self._t_last: float | None = None
        self._terms: dict[str, float] = {}
        self._mode = Mode.WAIT if params.disturbance_rejection else Mode.OFF
        self._d_hat_nm = 0.0
        self._truth_lp: FirstOrderLowPass | None = None  # starts on its first input
        self._hold_until_s: float | None = None  # end of the release hold, s
        self._setup_disturbance_rejection()

    # ------------------------------------------------------------------ properties
    @property
    def requires(self) -> frozenset[str]:
        """Measurements this instance needs at every step."""
        extra: set[str] = set()
        if self.params.disturbance_rejection:
            extra.add("omega_dh")
            if self.disturbance_source == "truth":
                extra.update({"omega_dh", "disturbance"})
        return self.needs | extra

    @property
    def disturbance_source(self) -> str:
        """Where d̂ comes from: the parameter, else :attr:`default_source`."""
        return self.params.disturbance_source or self.default_source

    @property
    def preview_s(self) -> float:
        """How far ahead the law plays the planned reference, s (its feedforward's advance)."""
        return 0.0

    @property
    def default_release_hold_s(self) -> float:
        """Release hold when the parameter leaves it open, s (0: the law takes over at once)."""
        return 0.0

    @property
    def release_hold_s(self) -> float:
        """How long the motor torque is held at d̂ after the release, s."""
        hold = self.params.release_hold_s
        return self.default_release_hold_s if hold is None else hold

    @property
    def holding(self) -> bool:
        """True during the release hold (mode 2 has begun, the law not yet in charge)."""
        return self._hold_until_s is not None

    @property
    def break_mode(self) -> str:
        """``"torque"`` or ``"speed"``: the parameter, or the rule's choice for ``auto``."""
        return self._break_mode

    @property
    def mode(self) -> Mode:
        """Current switching mode."""
        return self._mode

    @property
    def disturbance_estimate_nm(self) -> float:
        """d̂, N·m: what mode 2 cancels (0 outside mode 2)."""
        return self._d_hat_nm if self._mode is Mode.CANCEL else 0.0

    # ------------------------------------------------------------------ the template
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
        if self._mode is not Mode.OFF:
            self._switch(meas, t_s)
        raw = float(self._step(meas, t_s))
        if self._mode is Mode.CANCEL and self.holding:
            # d̂ alone: the top decelerates by (T_s − T_k)/I_TD while the release comes up,
            # and the wave that launches meets the surge at the bit (recursive, C: holding
            # T_s instead restuck the bit on three of six generated wells it held)
            raw = self._d_hat_nm
        elif self._mode is Mode.CANCEL:
            raw += float(self._disturbance_torque(self._d_hat_nm, meas, t_s))
        elif self._mode is Mode.BREAK:
            raw = self._break_command_nm(meas, t_s)
        if not math.isfinite(raw):
            raise SimulationError(f"{self.name}: control law returned {raw!r} at t={t_s:.6f}s")
        limit = self.context.torque_limit_nm
        command = min(max(raw, -limit), limit)
        self._terms["command_raw_nm"] = raw
        self._terms["saturated"] = float(command != raw)
        if self._mode is not Mode.OFF:
            self._terms["dr_mode"] = float(self._mode)
            self._terms["release_hold"] = float(self.holding)
            self._terms["disturbance_estimate_nm"] = self.disturbance_estimate_nm
        self._t_last = t_s
        return command

    @abstractmethod
    def _step(self, meas: Measurement, t_s: float) -> float:
        """The control law: torque command (before saturation), N·m."""

    # ------------------------------------------------------------------ hooks
    def _disturbance_torque(self, d_hat_nm: float, meas: Measurement, t_s: float) -> float:
        """Mode-2 compensation added to the law's command, N·m (default: d̂ itself)."""
        return d_hat_nm

    def _enter_cancel(self, t_s: float) -> None:  # noqa: B027 - an optional hook
        """Mode 2 begins at ``t_s`` (reset integrators that ran during mode 1)."""

    def _downhole_speed_rad_s(self, meas: Measurement) -> float:
        """Downhole speed used to detect release, rad/s (the truth frame by default)."""
        return meas.omega_dh_rad_s

    def _record(self, **terms: float) -> None:
        """Store internal terms of this step for logging (called from :meth:`_step`)."""
        self._terms.update(terms)

    def internals(self) -> Mapping[str, float]:
        """Internal terms of the last step (reference, feedback, feedforward, mode…)."""
        return types.MappingProxyType(self._terms)

    # ------------------------------------------------------------------ switching
    def _setup_disturbance_rejection(self) -> None:
        p, string = self.params, self.context.string
        static = friction_torque_nm(string, static=True)
        if p.break_torque_nm is not None:
            self._break_torque_nm = min(p.break_torque_nm, self.context.torque_limit_nm)
        else:
            self._break_torque_nm = min(1.2 * static, self.context.torque_limit_nm)
        if p.release_speed_rad_s is not None:
            self._release_rad_s = p.release_speed_rad_s
        elif string.friction is not None:
            self._release_rad_s = 1.2 * max(string.friction.omega_c_rad_s, 1e-3)
        else:
            self._release_rad_s = 1.0
        self._kinetic_nm = friction_torque_nm(string, static=False)
        self._break_mode = self._resolve_break_mode()
        self._viscous_nm_per_rad_s = string.damping_per_s * string_inertia_kgm2(string)
        self._truth_cutoff_hz = 1.0 / (2.0 * math.pi * self.TRUTH_DISTURBANCE_FILTER_S)

    def _resolve_break_mode(self) -> str:
        """The break mode for ``auto``: ``speed`` when ``T_b/ζ₁`` exceeds the plan's speed.

        Why: while the BHA is stuck the string winds up from the top, and the only load
        the drive feels until the twist's wave comes back is the top pipe's impedance,
        so a constant break torque T_b drives the top drive towards ``T_b/ζ₁``.  Above
        the speed the plan asks for first, that is a top-drive overspeed at the release
        (C: 30 kN·m/499 N·m·s/rad ≈ 60 rad/s, the top drive at ~200 rpm for a 120 rpm
        plan), whose energy goes into the slip surge; winding up at the planned speed
        with T_b as the cap stores the same twist without it.  Where ``T_b/ζ₁`` stays below
        the plan (a stiff pipe, a weak break) the constant torque cannot overspeed: the
        paper's mode 1.
        """
        mode = self.params.break_mode
        if mode != "auto":
            return mode
        plan = next(
            (abs(target) for _, _, target, _ in self.context.reference.changes()
             if abs(target) > self._release_rad_s),
            0.0,
        )  # fmt: skip
        zeta = self.context.string.sections[0].impedance_nms
        return "speed" if plan > 0 and self._break_torque_nm / zeta > plan else "torque"

    def _switch(self, meas: Measurement, t_s: float) -> None:
        ahead = self.context.reference.value(t_s + self.preview_s)
        if self._mode is Mode.WAIT and abs(ahead) > self._release_rad_s:
            if self._break_torque_nm > 0:
                self._mode = Mode.BREAK
            else:  # nothing to break on a frictionless string: straight to mode 2
                self._release(t_s, hold_s=0.0)
        if self._mode is Mode.BREAK and abs(self._downhole_speed_rad_s(meas)) > self._release_rad_s:
            self._release(t_s, self.release_hold_s)
        if self._hold_until_s is not None and t_s >= self._hold_until_s:
            self._hold_until_s = None
            self._enter_cancel(t_s)
        if self._mode is Mode.CANCEL and self.disturbance_source == "truth":
            friction = meas.disturbance_nm - self._viscous_nm_per_rad_s * meas.omega_dh_rad_s
            if self._truth_lp is None:
                self._truth_lp = FirstOrderLowPass(self._truth_cutoff_hz, self.context.period_s)
                self._truth_lp.reset(friction)
            else:
                self._truth_lp.step(friction)
            self._d_hat_nm = self._truth_lp.next_value

    def _break_command_nm(self, meas: Measurement, t_s: float) -> float:
        if self._break_mode == "torque":
            return self._break_torque_nm
        # "speed": wind the string up at the planned speed (pipe-torque compensation and
        # a stiff P loop), the break torque as the cap, so the top drive does not race
        # ahead while the BHA is still stuck
        target = max(self.context.reference.value(t_s + self.preview_s), self._release_rad_s)
        inertia = self.context.string.top_drive_inertia_kgm2
        u = meas.tau_td_nm + inertia * BREAK_SPEED_BANDWIDTH_RAD_S * (target - meas.omega_td_rad_s)
        return min(u, self._break_torque_nm)

    def _release(self, t_s: float, hold_s: float) -> None:
        """Mode 2 begins at ``t_s`` with d̂ = the kinetic torque; the law takes over (and
        :meth:`_enter_cancel` is called) ``hold_s`` later, at once for 0.

        d̂ is T_k from the release on, although the top pipe still holds the wind-up twist
        (T_s) until the release front reaches it a transport time later: feeding that
        excess forward as well (tried: T_s − T_k for one transport time, fading over two
        more) lost six generated wells ZTorque + feedforward passes without it and
        none it failed, and turned SoftTorque's one stick-slip event in C into ten
        (docs/background/population.md, "Tried and not kept")."""
        self._mode = Mode.CANCEL
        self._d_hat_nm = self._kinetic_nm
        self._hold_until_s = t_s + hold_s
