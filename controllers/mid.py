"""MID: the neutral time-delay law with a multiple dominant root (paper §IV), plus feedforward.

Law (43) on the downhole speed error ``e = ω_DH − ω_ref``, added to the flatness
feedforward ``u_ff = A(s)·ω_ref`` (the same N-section plan as ``ztorque_ff``):

    u(t) = u_ff(t) − [α0·e + α1·ė + α2·ë](t − t_tot) .

Gains: :func:`controllers.mid_design.design_mid` unless given — the quadruple root of
Proposition 1 for one section; for pipe + collar, where the four conditions give an
unstable neutral part, α2 chosen for the most stable neutral part and a triple root at s0
(see that module for the derivation, the closed form and the root checks).

Realisation.  The law needs ω_DH one transport time back, so the derivatives can be
taken with a **centred** (zero-phase) local cubic least-squares fit (Savitzky-Golay)
over ``±derivative_window_s`` around ``t + T/2 − t_tot``: the samples after that instant
are already in the buffer, so the filtering costs no phase; ``+T/2`` accounts for the
torque being held over the period.  The fit is exact for cubics, so the dominant
dynamics (|s0|·W ≪ 1) are untouched while the derivatives of the sampled signal stay
bounded.  ω_DH comes from a :class:`~controllers.downhole.DownholeSpeedSource`: the truth
frame (state feedback, ``needs`` TRUTH) or, with ``output_feedback``, the observer of
``controllers/observer.py``; an observer's own delay is taken off the buffer look-back.
``feedback_lowpass_hz`` (default off) low-passes the feedback torque: the paper does so in
scenario C, where the release surge drives the derivative terms into the torque limit.
The law has no integral action, so a wrong d̂ leaves a speed offset ``Δd/α0``: in state
feedback d̂ defaults to the truth frame's (see :attr:`MID.default_source`).

Wave absorption (an extension; on by default with a low-passed feedback where a release
leaves waves to absorb: :func:`~controllers.wave_predictor.predicts_release_waves`).  With
its feedback low-passed, MID leaves the top drive a bare 2900 kg·m² inertia above ~1 Hz,
which reflects the 1-8 Hz waves that scenario C's release leaves ringing
(docs/background/results.md, C).
``wave_absorption: true`` adds :class:`WaveAbsorber`: the drive follows
``ω_v + k/(1+k)·B``, ω_v the speed the bare inertia would have under MID's torque
(``I_TD·ω̇_v = u_MID − τ_TD``, so below the band the plant is the one MID's roots were
placed for) and B the upgoing wave β(t, 0)
predicted L periods ahead behind a band — the high-pass at ``absorption_highpass_hz`` of
ZTorque's 4th-order Butterworth at ``prediction_band_hz``
(:class:`~controllers.wave_predictor.PredictedWave`, same lead and schedule).  In the
band the drive launches ``α = 2ω − β = 2ω_v − (1−k)/(1+k)·β``: the upgoing wave is
reflected with ``−(1−k)/(1+k)``, as by ZTorque (up to ω_v's own response to β through
τ_TD, ``ζ/|jωI_TD + ζ|``: 0.03 at 1 Hz).  The realisation is ZTorque's speed loop
on the measured ω_TD (inertia feedforward ``I_TD·k/(1+k)·Ḃ`` plus a PI at
``absorption_bandwidth_rad_s``): the same torque fed forward open-loop
(``k/(1+k)·(I_TD·Ḃ + ζ·B)``) was unstable in C within seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.errors import ConfigError
from controllers.base import (
    SURFACE,
    ControlContext,
    Controller,
    ControllerParams,
    Measurement,
    Mode,
)
from controllers.downhole import downhole_source
from controllers.filters import FirstOrderLowPass
from controllers.mid_design import MIDGains, design_mid
from controllers.transfer import ShiftedSum, StringTransfer
from controllers.wave_predictor import PredictedWave, predicts_release_waves


@dataclass(frozen=True)
class MIDParams(ControllerParams):
    """Tuning of the MID law.

    Parameters
    ----------
    output_feedback : bool
        Take ω_DH from the observer (surface measurements only) instead of the truth frame.
    derivative_window_s : float
        Half-width of the centred cubic fit that gives ω_DH's derivatives, s.
    alpha0_nms, alpha1_kgm2, alpha2_kgm2s : float or None
        Gains of law (43), N·m·s/rad, N·m·s²/rad, N·m·s³/rad; ``None``: the MID design.
    feedforward : bool
        Add the flatness feedforward of the planned reference.
    lumped_damping : bool
        Lump the string's viscous damping at the BHA in the feedforward.
    observer_cutoff_hz : float
        Output feedback: cut-off of the observer's low-pass on ω_TD and the torque
        estimated from ω̇_TD (controllers/observer.py), Hz.
    noise_rad_s : float
        Output feedback: standard deviation of seeded Gaussian noise on ω_TD, rad/s.
    feedback_lowpass_hz : float
        Corner of a first-order low-pass on the feedback torque, Hz (0: none).
    design : str
        ``"auto"``, ``"quadruple"`` or ``"constrained"``
        (:func:`controllers.mid_design.design_mid`).
    wave_absorption : bool or None
        Make the top drive absorb the predicted upgoing wave in a band (module
        docstring); ``None``: on with a low-passed feedback where a release leaves waves
        to absorb (:func:`controllers.wave_predictor.predicts_release_waves`).
    absorption_gain : float
        k of the absorption: the band's waves are reflected with ``−(1−k)/(1+k)``.
    absorption_highpass_hz : float
        Lower edge of the absorption band (first-order high-pass), Hz: above the
        low-passed feedback, so MID keeps the plant it was designed for below it.
    prediction_band_hz : float
        Upper edge: corner of the 4th-order Butterworth behind the prediction, Hz.
    absorption_bandwidth_rad_s : float
        Bandwidth of the speed loop that realises the absorption, rad/s.
    loop_delay_s : float
        Known delay around the loop beyond the hold (measurement and command paths), s:
        the prediction looks that much further ahead (the plan's β is read as far ahead,
        which is exact for a command delay and ``d_meas`` early for a measurement delay).
    """

    output_feedback: bool = False
    derivative_window_s: float = 0.05
    alpha0_nms: float | None = None
    alpha1_kgm2: float | None = None
    alpha2_kgm2s: float | None = None
    feedforward: bool = True
    lumped_damping: bool = True
    feedback_lowpass_hz: float = 0.0
    observer_cutoff_hz: float = 5.0
    noise_rad_s: float = 0.0
    design: str = "auto"
    wave_absorption: bool | None = None
    absorption_gain: float = 0.3
    absorption_highpass_hz: float = 0.7
    prediction_band_hz: float = 6.0
    absorption_bandwidth_rad_s: float = 50.0
    loop_delay_s: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in (
            "absorption_gain",
            "absorption_highpass_hz",
            "prediction_band_hz",
            "absorption_bandwidth_rad_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0, got {value!r}")
        if not (math.isfinite(self.loop_delay_s) and self.loop_delay_s >= 0):
            raise ConfigError(f"loop_delay_s must be >= 0, got {self.loop_delay_s!r}")
        if not self.absorption_highpass_hz < self.prediction_band_hz:
            raise ConfigError(
                f"absorption_highpass_hz={self.absorption_highpass_hz!r} must be below "
                f"prediction_band_hz={self.prediction_band_hz!r}"
            )
        if self.design not in ("auto", "quadruple", "constrained"):
            raise ConfigError(f"design={self.design!r}; valid: auto, quadruple, constrained")
        if not (math.isfinite(self.noise_rad_s) and self.noise_rad_s >= 0):
            raise ConfigError(f"noise_rad_s must be >= 0, got {self.noise_rad_s!r}")
        if not (math.isfinite(self.observer_cutoff_hz) and self.observer_cutoff_hz > 0):
            raise ConfigError(f"observer_cutoff_hz must be > 0, got {self.observer_cutoff_hz!r}")
        if not self.feedback_lowpass_hz >= 0:
            raise ConfigError(f"feedback_lowpass_hz must be >= 0, got {self.feedback_lowpass_hz!r}")
        if not self.derivative_window_s > 0:
            raise ConfigError(f"derivative_window_s must be > 0, got {self.derivative_window_s!r}")


def centred_fit_weights(offsets_s: np.ndarray, degree: int = 3) -> np.ndarray:
    """Rows: weights giving value, 1st and 2nd derivative at offset 0 of a least-squares
    polynomial fit through samples at ``offsets_s`` (s)."""
    vander = np.vander(offsets_s, degree + 1, increasing=True)
    pinv = np.linalg.pinv(vander)
    return np.array([pinv[0], pinv[1], 2.0 * pinv[2]])


#: Bound of the absorber's integral, the drive's angle behind the bare inertia's, rad.
MAX_ANGLE_LAG_RAD = 2.0


class WaveAbsorber:
    """The top drive's extra torque that absorbs the predicted upgoing wave in a band.

    Parameters
    ----------
    context : ControlContext
        The law's string, control period and torque limit.
    params : MIDParams
        ``absorption_*``, ``prediction_band_hz`` and ``loop_delay_s``.
    switching : bool
        The law runs the switching-mode disturbance rejection (see
        :class:`~controllers.wave_predictor.PredictedWave`).
    """

    def __init__(self, context: ControlContext, params: MIDParams, *, switching: bool) -> None:
        self.wave = PredictedWave(
            context,
            params.prediction_band_hz,
            switching=switching,
            option="wave_absorption",
            loop_delay_s=params.loop_delay_s,
        )
        period = context.period_s
        self._period_s = period
        self._inertia = context.string.top_drive_inertia_kgm2
        self._limit_nm = context.torque_limit_nm
        self._ratio = params.absorption_gain / (1.0 + params.absorption_gain)
        # the high-pass as x − LP(x)
        self._highpass_lp = FirstOrderLowPass(params.absorption_highpass_hz, period)
        bandwidth = params.absorption_bandwidth_rad_s
        self._kp_nms = self._inertia * bandwidth
        self._ki_nm = self._inertia * bandwidth**2 / 10  # as ZTorque's speed loop
        # explicit state
        self._omega_v_rad_s = 0.0  # the bare inertia's speed under the law's torque, rad/s
        self._integral_rad = 0.0  # ∫(target − ω_TD) dt, rad (bounded)

    def step(
        self,
        meas: Measurement,
        t_s: float,
        law_nm: float,
        planned_beta_rad_s: float,
    ) -> float:
        """The torque to add to the law's command for this period.

        Parameters
        ----------
        meas : Measurement
            This period's measurements (ω_TD, rad/s; τ_TD, N·m).
        t_s : float
            Simulation time, s.
        law_nm : float
            The law's command, d̂ included, N·m: what drives ω_v.  During a release hold
            and in mode 1 the base class commands something else, but the weight is 0
            until the hold has ended and ω_v is reset to ω_TD at every such step.
        planned_beta_rad_s : float
            The upgoing wave the feedforward's plan expects at the top L periods ahead,
            rad/s: the waves it launches on purpose are not absorbed.

        Returns
        -------
        float
            The absorption torque, N·m.
        """
        wave = self.wave
        beta = wave.push(meas)
        weight = wave.weight(t_s)
        y, y_rate = wave.band.step(beta + wave.increment(weight) - planned_beta_rad_s)
        low, low_rate = self._highpass_lp.step(y)
        band, band_rate = y - low, y_rate - low_rate
        if weight == 0.0:
            self._omega_v_rad_s = meas.omega_td_rad_s
            self._integral_rad = 0.0
            torque = 0.0
        else:
            shift = self._ratio * weight
            error = self._omega_v_rad_s + shift * band - meas.omega_td_rad_s
            # The integral is the drive's angle behind the bare inertia's.  No conditional
            # anti-windup: after the motor saturates (29 % of 28-40 s in C) it is what
            # brings the drive back onto the angle, hence the twist, that MID's design
            # assumes (C: 3.15 rpm; ZTorque's conditional integration 3.54, k = 1 5.30).
            # It peaks at 0.29 rad in C (1.49 rad at k = 1), against the pipe's 35 rad of
            # twist on the plateau; the bound only stops a runaway.
            bound = MAX_ANGLE_LAG_RAD
            lag = self._integral_rad + error * self._period_s
            self._integral_rad = min(max(lag, -bound), bound)
            torque = (
                self._inertia * shift * band_rate
                + self._kp_nms * error
                + self._ki_nm * self._integral_rad
            )
        applied = min(max(law_nm, -self._limit_nm), self._limit_nm)
        self._omega_v_rad_s += self._period_s * (applied - meas.tau_td_nm) / self._inertia
        return torque


class MID(Controller):
    """Delayed downhole-state feedback with the MID gains, plus the flatness feedforward."""

    name = "mid"
    Params = MIDParams
    needs = SURFACE | frozenset({"omega_dh"})

    def __init__(self, params: MIDParams, context: ControlContext) -> None:
        super().__init__(params, context)
        string = context.string
        designed = design_mid(string, params.design)
        self.gains = MIDGains(
            designed.alpha0_nms if params.alpha0_nms is None else params.alpha0_nms,
            designed.alpha1_kgm2 if params.alpha1_kgm2 is None else params.alpha1_kgm2,
            designed.alpha2_kgm2s if params.alpha2_kgm2s is None else params.alpha2_kgm2s,
            designed.s0_per_s,
            designed.delay_s,
        )
        self._source = downhole_source(
            params.output_feedback,
            context,
            cutoff_hz=params.observer_cutoff_hz,
            noise_rad_s=params.noise_rad_s,
        )
        period = context.period_s
        # look-back from the newest sample to the instant the law evaluates
        lookback = self.gains.delay_s - 0.5 * period - self._source.delay_s
        window = params.derivative_window_s
        newest = max(0, math.ceil((lookback - window) / period - 1e-9))
        oldest = max(newest, math.floor((lookback + window) / period + 1e-9))
        if oldest - newest < 3:
            raise ConfigError(
                f"derivative_window_s={window} holds fewer than 4 samples of {period} s"
            )
        lags = np.arange(newest, oldest + 1)
        offsets = lookback - lags * period  # sample time minus evaluation time, s
        weights = centred_fit_weights(offsets)
        self._lags = lags
        self._combined = (
            self.gains.alpha0_nms * weights[0]
            + self.gains.alpha1_kgm2 * weights[1]
            + self.gains.alpha2_kgm2s * weights[2]
        )
        self._weights = weights
        self._buffer = np.zeros(int(oldest) + 1)  # error samples, newest at _head
        self._head = -1
        self._k_last: int | None = None
        self._last_omega_dh = 0.0
        transfer = StringTransfer.of(string, lumped_damping=params.lumped_damping)
        self._plan = ShiftedSum((transfer.torque, transfer.torque.times_s()))
        f_lp = params.feedback_lowpass_hz
        self._lp_gain = 1.0 - math.exp(-2 * math.pi * f_lp * period) if f_lp > 0 else 1.0
        self._feedback_lp_nm = 0.0
        self._absorber: WaveAbsorber | None = None
        switching = self.mode is not Mode.OFF
        absorb = params.wave_absorption
        if absorb is None:
            # Why: MID's own derivative feedback acts on the release's 1-8 Hz waves; with
            # the feedback low-passed (C: the paper's 0.5 Hz) nothing does above the corner,
            # and the bare inertia reflects them whole (module docstring).  Unfiltered, the
            # absorber's band doubles what the feedback does there (measured over the first
            # 12 generated wells: worse on 5, better on 2).
            absorb = params.feedback_lowpass_hz > 0 and predicts_release_waves(
                context, switching, params.prediction_band_hz, params.loop_delay_s
            )
        if absorb:
            self._absorber = WaveAbsorber(context, params, switching=switching)
            # the plan's β = ω − τ/ζ at the top, L periods ahead (not in _plan: its
            # advance is the feedforward's, which times the switching mode's break)
            planned_beta = transfer.omega_td - transfer.tau_td.scaled(
                1.0 / string.sections[0].impedance_nms
            )
            lead_s = self._absorber.wave.lead_steps * period
            self._planned_beta = ShiftedSum((planned_beta.shifted(lead_s),))

    @property
    def absorbing(self) -> bool:
        """Whether the wave absorption is on (the parameter, or the rule for ``None``)."""
        return self._absorber is not None

    @property
    def requires(self) -> frozenset[str]:
        """Surface measurements plus what the downhole-speed source needs."""
        base = super().requires
        if self.params.output_feedback and self.disturbance_source != "truth":
            # the truth d̂ takes its viscous part off with ω_DH; else the observer's estimate
            base = base - {"omega_dh"}
        return SURFACE | base | self._source.requires

    @property
    def preview_s(self) -> float:
        """The feedforward looks this far into the reference's future, s."""
        # not the absorber's plan read, L periods further: the reference is analytic, and
        # the switching mode times its break on this (a longer one broke C 74 ms earlier)
        return self._plan.max_advance_s if self.params.feedforward else 0.0

    @property
    def default_source(self) -> str:  # type: ignore[override]
        """The truth frame's d in state feedback (the law has no integral action, so d̂
        must be exact: the model's T&D torque is 1.6 % off the emulated plant's, which
        leaves a 6 rpm offset in B); the model's estimate in output feedback."""
        return "model" if self.params.output_feedback else "truth"

    def _enter_cancel(self, t_s: float) -> None:
        if self._absorber is not None:
            self._absorber.wave.released(t_s)

    def _downhole_speed_rad_s(self, meas: Measurement) -> float:
        return self._last_omega_dh if self.params.output_feedback else meas.omega_dh_rad_s

    def _push(self, error: float, t_s: float) -> None:
        k = round(t_s / self.context.period_s)
        steps = 1 if self._k_last is None else max(1, k - self._k_last)
        n = len(self._buffer)
        for _ in range(min(steps, n)):  # a skipped step holds the last sample
            self._head = (self._head + 1) % n
            self._buffer[self._head] = error
        self._k_last = k

    def _step(self, meas: Measurement, t_s: float) -> float:
        period = self.context.period_s
        ref = self.context.reference
        omega_dh = self._source.update(meas, t_s)
        self._last_omega_dh = omega_dh
        self._push(omega_dh - ref.value(t_s - self._source.delay_s), t_s)
        idx = (self._head - self._lags) % len(self._buffer)
        samples = self._buffer[idx]
        raw_feedback = -float(self._combined @ samples)
        self._feedback_lp_nm += self._lp_gain * (raw_feedback - self._feedback_lp_nm)
        feedback = self._feedback_lp_nm
        if self.params.feedforward:
            torque, rate = self._plan(ref, t_s)
            feedforward = torque + 0.5 * period * rate
        else:
            feedforward = 0.0
        law = feedforward + feedback
        self._record(
            feedforward_nm=feedforward,
            feedback_nm=feedback,
            error_delayed_rad_s=float(self._weights[0] @ samples),
        )
        if self._absorber is not None:
            # what the bare drive would get: the base class adds d̂ to the law in mode 2
            commanded = law + self.disturbance_estimate_nm
            planned_beta = self._planned_beta(ref, t_s)[0] if self.params.feedforward else 0.0
            absorption = self._absorber.step(meas, t_s, commanded, planned_beta)
            self._record(absorption_nm=absorption)
            law += absorption
        return law
