"""ZTorque (impedance matching on the measured pipe torque) and ZTorque + flatness feedforward.

ZTorque (paper §III, Fig. 3)
----------------------------
The top drive is made to behave, seen from the string, like a continuation of the pipe:
its speed obeys ``ω_TD = ω_sp − k·HP(τ_TD − τ_exp)/ζ`` with ``ζ = J·sqrt(G·rho)`` of the top
section, ``k`` the impedance gain, ``τ_exp`` the pipe torque the plan expects.  Writing
``τ/ζ = ω − β`` (β the upgoing invariant, docs/background/observer.md) the same
condition reads

    ω* = ω_sp + k/(1+k)·(β_e − ω_sp),    β_e = ω_TD − HP(τ_TD − τ_exp)/ζ,

and the wave the top drive sends down is ``α(t,0) = 2ω − β = 2ω_sp/(1+k) − (1−k)/(1+k)·β``:
the upgoing wave is reflected with ``R = −(1−k)/(1+k)`` (``k = 1`` absorbs it and
``α(t,0)`` follows the set-point; ``k = 0`` is a stiff drive, ``R = −1``).  The invariant
form has no algebraic loop (β arrives from below, whatever the drive does now), which is
what lets the speed loop use ``dω*/dt``.

The "stiff speed loop" that realises ω*: measured pipe-torque compensation (ZTorque has
the torque measurement anyway), inertia feedforward ``I_TD·dω*/dt`` and a PI,

    u = τ_TD + I_TD·dω*/dt + I_TD·ω_bw·(ω* − ω_TD) + k_i·∫(ω* − ω_TD) dt .

Why not the VFD's own PI (k_p = 10000): fed ``ω_sp − k·τ/ζ`` it presents the impedance
``(I_TD s + C(s))/(1 + k·C(s)/ζ)``, which keeps a residual inertia ``I_TD·ζ/(k·k_p)``
(~145 kg·m² here) that reflects 20-40 % of a 1-2 s torsional pulse at k = 1; with the
torque compensation the loop follows ω* exactly in continuous time, so the realised
impedance is ``ζ/k`` up to the sampling.  ``ω_bw`` (default 50 rad/s, ω_bw·T = 0.5 at
10 ms) sets how fast realisation errors decay; ``k_i = I_TD·ω_bw²/10`` removes bias.

Absorption band (why the default is not broadband).  Hiding a 2900 kg·m² top drive
behind a 10 ms sample-and-hold is not passive at high frequency: measured from the plant,
the broadband realisation (``absorption_hz = 0``) reflects 12-40 Hz waves with |R| up to
2, and in scenario A (damping 0.05/s, about 2.7 % amplitude per round trip) a ~20 Hz
mode grows from rounding noise to the torque limit within a minute.  With a first-order
low-pass of corner f_a on the β deviation the drive matches ``ζ/k`` below f_a, turns
into the plain top-drive inertia (R → −1) above it, and is passive in continuous time
(``Z = ζ(1 + 2s/ω_a)`` at k = 1); the sampling then costs an excess |R| − 1 growing
roughly like 4 %/Hz of f_a.  In A, f_a = 1 Hz decays, 2 Hz grows ×3 per 50 s, 3 Hz
saturates in 400 s, 5 Hz in 150 s; default 1 Hz, so the first torsional modes (0.15-0.26
Hz in A-C) are absorbed with |R| ≈ f/f_a (0.15-0.26), and high modes are reflected
with |R| ≲ 1.04, which the string's damping outweighs over a round trip.  With
``absorption_hz = 0`` the reflection coefficient measured from the plant is within 0.02
of ``−(1−k)/(1+k)`` for a 1.5 s pulse (tests/controllers/test_ztorque_reflection.py).

The slow first-order high-pass ``HP`` (cut-off a tenth of the first torsional frequency,
computed from the scenario) keeps a steady torque error — friction the plan does not
know — from lowering the speed for good: at DC the drive is stiff, at the torsional
frequencies it is matched (Kyllingstad 2017, ZTorque; the industrial form is
``ω_sp − k·HP(τ_pipe)/ζ``).

Wave prediction (an extension; on where a release leaves waves to absorb)
---------------------------------------------
``wave_prediction: true`` feeds the band with the β deviation *predicted* L periods ahead
from the surface data (:class:`~controllers.wave_predictor.TopWavePredictor`: the
string model inverted sideways from the top, the BHA integrated forward) and swaps the
first-order band for a 4th-order Butterworth at ``prediction_band_hz`` (default 6 Hz),
with ``L = 1/2 + (its prototype's DC group delay + loop_delay_s)/h``: the hold's half
period, the filter's lag and a known delay of the measurement and command paths are
paid for with the lead, so the drive matches well into the 1-8 Hz that the release of
scenario C leaves ringing, and the steep roll-off keeps the law passive where the
interpolated prediction is poor (above ~20 Hz).  The prediction holds while the whole
string slides: without disturbance rejection it is used from the start (a frictionless
string; with friction it needs the rejection), with it from 3·t_tot after the law takes
over (the release has reached the top after t_tot; the history read, ~2·t_tot, then
postdates it), blended in over 1 s.

ZTorque + feedforward (paper §III-B, eqs 33-39)
-----------------------------------------------
The set-point and a feedforward torque come from the planned downhole reference ω_ref
through the string's transfer (flatness, y = ω_DH): ``ω_sp = D(s)·ω_ref``, pipe torque
``τ_ff``, motor torque ``u_ff = A(s)·ω_ref = I_TD·dω_sp/dt + τ_ff``, for N sections
(:class:`~controllers.transfer.StringTransfer`); the products of ``e^{±t_i s}`` become
sums of shifted reference values and derivatives, with future values up to the total
transport time ahead (:class:`~controllers.transfer.ShiftedSum`).  For one lossless
section (transport time T, ``y = ω_ref``) it is the closed form
``ω_sp(t) = [y(t+T) + y(t−T)]/2 + I_BHA/(2ζ)·[ẏ(t+T) − ẏ(t−T)]``,
``τ_ff(t) = ζ/2·[y(t+T) − y(t−T)] + I_BHA/2·[ẏ(t+T) + ẏ(t−T)]``,
``u_ff = I_TD·ω̇_sp + τ_ff`` (tests/controllers/test_flatness.py).  The string's viscous
damping is lumped at the BHA (``k_t·I_string·ω_DH``, as eq. 10 lumps it) unless
``lumped_damping`` is off.
The ZTorque loop then acts on the deviations from this plan (``τ_exp = τ_ff + d̂``).
The torque is held over a control period, so the feedforward is the value at the middle
of the period (``u_ff + (T/2)·du_ff/dt``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.errors import ConfigError
from controllers.base import ControlContext, Controller, ControllerParams, Measurement, Mode
from controllers.filters import FirstOrderLowPass
from controllers.transfer import (
    ShiftedSum,
    StringTransfer,
    first_torsional_frequency_rad_s,
    friction_torque_nm,
)
from controllers.wave_predictor import PredictedWave, predicts_release_waves
from plant_emulator.params import StringParams


@dataclass(frozen=True)
class ZTorqueParams(ControllerParams):
    """Tuning of ZTorque (see the module docstring for the formulas).

    Parameters
    ----------
    impedance_gain : float or None
        k: 1 matches the pipe impedance (absorbs), 0 is a stiff drive; ``None``: the
        torque budget's rule (:func:`default_impedance_gain`).
    speed_bandwidth_rad_s : float
        ω_bw of the speed loop, rad/s (its P-gain is ``I_TD·ω_bw``).
    speed_ki_nm : float or None
        Integral gain of the speed loop, N·m/rad; ``None``: ``I_TD·ω_bw²/10``.
    torque_compensation : bool
        Feed the measured pipe torque forward in the speed loop (else the planned one).
    highpass_hz : float or None
        Cut-off of the high-pass on the torque deviation, Hz; ``None``: a tenth of the
        first torsional frequency; 0: no high-pass.
    absorption_hz : float
        Corner of the absorption band (low-pass on the β deviation), Hz; 0: broadband
        (exact matching, but not passive at high frequency: see the module docstring).
    wave_prediction : bool or None
        Predict the upgoing wave from the string model and match it behind a steep band
        (see the module docstring); ``None``: on where a release leaves waves to absorb
        (:func:`controllers.wave_predictor.predicts_release_waves`).
    prediction_band_hz : float
        Corner of the 4th-order Butterworth band used with ``wave_prediction``, Hz.
    loop_delay_s : float
        Known delay around the loop beyond the hold (measurement and command paths), s:
        the prediction looks that much further ahead.
    """

    impedance_gain: float | None = None
    speed_bandwidth_rad_s: float = 50.0
    speed_ki_nm: float | None = None
    torque_compensation: bool = True
    highpass_hz: float | None = None
    absorption_hz: float = 1.0
    wave_prediction: bool | None = None
    prediction_band_hz: float = 6.0
    loop_delay_s: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.speed_bandwidth_rad_s >= 0:
            raise ConfigError(
                f"speed_bandwidth_rad_s must be >= 0, got {self.speed_bandwidth_rad_s!r}"
            )
        if not self.absorption_hz >= 0:
            raise ConfigError(f"absorption_hz must be >= 0, got {self.absorption_hz!r}")
        if not (self.prediction_band_hz > 0 and math.isfinite(self.prediction_band_hz)):
            raise ConfigError(f"prediction_band_hz must be > 0, got {self.prediction_band_hz!r}")
        if not (self.loop_delay_s >= 0 and math.isfinite(self.loop_delay_s)):
            raise ConfigError(f"loop_delay_s must be >= 0, got {self.loop_delay_s!r}")
        for name in ("impedance_gain", "speed_ki_nm", "highpass_hz"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ConfigError(f"{name} must be >= 0, got {value!r}")


def default_impedance_gain(string: StringParams, torque_limit_nm: float) -> float:
    """k when the parameter leaves it open: the most the drive's torque can absorb, at most 1.

    Why: a matched drive absorbs an upgoing wave by moving with it, and its own inertia
    costs torque.  When a stuck string lets go, the twist stored above the kinetic level
    comes up as a wave of speed ``ΔΩ ≈ (T_s − T_k)/ζ₁`` at about the first torsional
    frequency Ω₁ (T_s, T_k: static and kinetic friction torques); following
    ``k/(1+k)`` of it asks ``I_TD·Ω₁·k/(1+k)·ΔΩ`` on top of the kinetic load, and the
    motor has ``T_lim − T_k``.  So ``k/(1+k) = r = ζ₁(T_lim − T_k)/(Ω₁·I_TD·(T_s − T_k))``,
    k = 1 from r = ½.  A drive asked for more saturates mid-absorption, reflects the wave
    late, and the back-swing restuck the bit in C at k = 1 (the rule gives k = 0.39 there;
    measured 0.3: 1.9 rpm, 0.5: 0.3, 0.58: a stick-slip event; B: r = 0.60, k = 1).
    Without friction, or without velocity weakening (T_s = T_k: no surge), k = 1.
    """
    static = friction_torque_nm(string, static=True)
    kinetic = friction_torque_nm(string, static=False)
    surge = static - kinetic
    if surge <= 0.0:
        return 1.0
    omega1 = first_torsional_frequency_rad_s(string)
    zeta = string.sections[0].impedance_nms
    share = (
        zeta
        * max(torque_limit_nm - kinetic, 0.0)
        / (omega1 * string.top_drive_inertia_kgm2 * surge)
    )
    return 1.0 if share >= 0.5 else float(share / (1.0 - share))


@dataclass(frozen=True)
class ZTorqueFFParams(ZTorqueParams):
    """ZTorque's tuning plus the feedforward's model choice.

    Parameters
    ----------
    lumped_damping : bool
        Include the string's viscous damping, lumped at the BHA, in the plan.
    """

    lumped_damping: bool = True


@dataclass(frozen=True, slots=True)
class Plan:
    """The planned top-drive trajectory at one step (SI units).

    ``omega_rad_s``, ``domega_rad_s2``: set-point and its rate; ``tau_nm``: expected pipe
    torque; ``torque_mid_nm``: feedforward motor torque for the coming hold period.
    """

    omega_rad_s: float
    domega_rad_s2: float
    tau_nm: float
    torque_mid_nm: float


class ZTorque(Controller):
    """Impedance matching with measured pipe torque; set-point = the downhole reference."""

    name = "ztorque"
    Params = ZTorqueParams
    needs = frozenset({"omega_td", "tau_td"})

    def __init__(self, params: ZTorqueParams, context: ControlContext) -> None:
        super().__init__(params, context)
        string = context.string
        self._zeta = string.sections[0].impedance_nms
        self._inertia = string.top_drive_inertia_kgm2
        self.first_mode_rad_s = first_torsional_frequency_rad_s(string)
        hp_hz = (
            self.first_mode_rad_s / (2 * math.pi) / 10
            if params.highpass_hz is None
            else params.highpass_hz
        )
        self.highpass_hz = hp_hz
        # first-order high-pass as x − LP(x); LP discretised exactly for a held input
        self._lp_gain = (
            1.0 - math.exp(-2 * math.pi * hp_hz * context.period_s) if hp_hz > 0 else 0.0
        )
        self._kp_nms = self._inertia * params.speed_bandwidth_rad_s
        self._ki_nm = (
            self._inertia * params.speed_bandwidth_rad_s**2 / 10
            if params.speed_ki_nm is None
            else params.speed_ki_nm
        )
        self._k = (
            default_impedance_gain(string, context.torque_limit_nm)
            if params.impedance_gain is None
            else params.impedance_gain
        )
        # the absorption band on the β deviation (None: broadband)
        self._band = (
            FirstOrderLowPass(params.absorption_hz, context.period_s)
            if params.absorption_hz > 0
            else None
        )
        switching = self.mode is not Mode.OFF
        predict = params.wave_prediction
        if predict is None:
            predict = predicts_release_waves(
                context, switching, params.prediction_band_hz, params.loop_delay_s
            )
        self._wave: PredictedWave | None = None
        if predict:
            self._wave = PredictedWave(
                context,
                params.prediction_band_hz,
                switching=switching,
                option="wave_prediction",
                loop_delay_s=params.loop_delay_s,
            )
        # explicit state
        self._lp_nm = 0.0  # low-passed torque deviation, N·m
        self._dbeta_prev: float | None = None  # previous deviation β_e − ω_sp, rad/s
        self._integral_rad = 0.0  # ∫(ω* − ω_TD) dt, rad
        self._band_restart = False  # start the band from this step's deviation

    @property
    def impedance_gain(self) -> float:
        """k in use: the parameter, or :func:`default_impedance_gain`."""
        return self._k

    @property
    def predicting(self) -> bool:
        """Whether the wave prediction is on (the parameter, or the rule for ``None``)."""
        return self._wave is not None

    @property
    def prediction_lead_steps(self) -> float:
        """L of the wave prediction, control periods (needs ``wave_prediction``)."""
        if self._wave is None:
            raise AttributeError("prediction_lead_steps: wave_prediction is off")
        return self._wave.lead_steps

    def _plan(self, t_s: float) -> Plan:
        """Plain ZTorque: the reference itself as set-point, TD inertia feedforward only."""
        ref = self.context.reference
        half = 0.5 * self.context.period_s
        return Plan(
            omega_rad_s=ref.value(t_s),
            domega_rad_s2=ref.derivative(t_s, 1),
            tau_nm=0.0,
            torque_mid_nm=self._inertia * ref.derivative(t_s + half, 1),
        )

    def _disturbance_torque(self, d_hat_nm: float, meas: Measurement, t_s: float) -> float:
        # d̂ is already in the expected torque (impedance term and torque feedforward)
        return 0.0

    def _enter_cancel(self, t_s: float) -> None:
        self._integral_rad = 0.0
        self._lp_nm = 0.0
        # the band ran on mode 1's deviations (a pipe winding up against d̂ = 0): start it
        # from this step's, or the target jumps by k/(1+k)·(wind-up torque)/ζ₁ at the
        # handover (the drive slammed to −58 kN·m at a 58 kN·m well's release)
        self._band_restart = True
        if self._wave is not None:
            self._wave.released(t_s)

    def _step(self, meas: Measurement, t_s: float) -> float:
        p = self.params
        dt = self.context.period_s
        plan = self._plan(t_s)
        tau_exp = plan.tau_nm + self.disturbance_estimate_nm
        deviation = meas.tau_td_nm - tau_exp
        self._lp_nm += self._lp_gain * (deviation - self._lp_nm)
        hp = deviation - self._lp_nm
        dbeta = meas.omega_td_rad_s - hp / self._zeta - plan.omega_rad_s
        ratio = self._k / (1.0 + self._k)
        if self._band_restart:
            if self._band is not None:
                self._band.reset(dbeta)
            self._dbeta_prev, self._band_restart = dbeta, False
        if self._band is not None:
            band, dbeta_rate = self._band.step(dbeta)
        else:
            band = dbeta
            dbeta_rate = 0.0 if self._dbeta_prev is None else (dbeta - self._dbeta_prev) / dt
        self._dbeta_prev = dbeta
        if self._wave is not None:
            band, dbeta_rate = self._predicted_band(meas, dbeta, band, dbeta_rate, t_s)
        target = plan.omega_rad_s + ratio * band
        error = target - meas.omega_td_rad_s
        load = meas.tau_td_nm - tau_exp if p.torque_compensation else 0.0
        base = plan.torque_mid_nm + self.disturbance_estimate_nm + load
        inertia_ff = self._inertia * ratio * dbeta_rate
        candidate = self._integral_rad + error * dt
        u = base + inertia_ff + self._kp_nms * error + self._ki_nm * candidate
        limit = self.context.torque_limit_nm
        if abs(u) > limit and (u > 0) == (error > 0):
            u = base + inertia_ff + self._kp_nms * error + self._ki_nm * self._integral_rad
        else:
            self._integral_rad = candidate
        self._record(
            setpoint_rad_s=plan.omega_rad_s,
            target_rad_s=target,
            tau_expected_nm=tau_exp,
            torque_highpass_nm=hp,
            feedforward_nm=plan.torque_mid_nm,
            feedback_nm=u - plan.torque_mid_nm,
        )
        return u

    def _predicted_band(
        self, meas: Measurement, dbeta: float, band: float, rate: float, t_s: float
    ) -> tuple[float, float]:
        """The band (and its rate) blended towards the steep band of the predicted β."""
        wave = self._wave
        wave.push(meas)
        weight = wave.weight(t_s)
        increment = wave.increment(weight)
        steep, steep_rate = wave.band.step(dbeta + increment)
        self._record(wave_increment_rad_s=increment, prediction_weight=weight)
        return band + weight * (steep - band), rate + weight * (steep_rate - rate)


class ZTorqueFF(ZTorque):
    """ZTorque plus the N-section flatness feedforward (set-point and torque)."""

    name = "ztorque_ff"
    Params = ZTorqueFFParams

    def __init__(self, params: ZTorqueFFParams, context: ControlContext) -> None:
        super().__init__(params, context)
        transfer = StringTransfer.of(context.string, lumped_damping=params.lumped_damping)
        self._plan_sum = ShiftedSum(
            (
                transfer.omega_td,
                transfer.omega_td.times_s(),
                transfer.tau_td,
                transfer.torque,
                transfer.torque.times_s(),
            )
        )

    @property
    def preview_s(self) -> float:
        """The plan looks this far into the reference's future, s."""
        return self._plan_sum.max_advance_s

    def _plan(self, t_s: float) -> Plan:
        omega, domega, tau, torque, dtorque = self._plan_sum(self.context.reference, t_s)
        return Plan(omega, domega, tau, torque + 0.5 * self.context.period_s * dtorque)
