"""The upgoing wave at the top drive a few periods ahead, from the surface data alone.

Why (docs/background/scenario-c.md): what a top drive reflects is
``R = G − 1``, G the response of its realised speed to the incident wave β(t, 0).  Behind
a sample-and-hold G lags by about half a period, so a matching band that still acts at
10-25 Hz pushes |R| above 1 there and ZTorque's band stays at 1 Hz, where the release
waves of scenario C (1-8 Hz) are reflected almost whole.  If β is known L periods ahead,
a band filter with a steep roll-off can be used and its group delay and the hold's
half period paid for with the lead: G ≈ 1 in the band, G → 0 well above it.

The prediction (paper §VII, Lemma 1, on lossless sections; the notation and the
junction coefficients of docs/background/observer.md) uses what the top measures every
period, ``β(t,0) = ω_TD − τ_TD/ζ₁`` and the launched ``α(t,0) = 2ω_TD − β(t,0)``:

* the string is inverted sideways from the top: ``up[0](s) = β(s + t_0, 0)`` and, at
  each junction, ``up[i+1](s − t_{i+1}) = (up[i](s) − a3·down[i](s − t_i))/a4``,
  ``down[i+1](s) = a1·down[i](s − t_i) + a2·up[i+1](s − t_{i+1})``; this gives the BHA's
  states up to ``t − t_tot`` (ω_DH = (β^N + α^N)/2 at the bit);
* the BHA is integrated L periods further (exactly, for α^N linear between samples, with
  the lumped torque on it taken from its last reconstructed period: constant while the
  string slides, which is what disturbance rejection makes it);
* the BHA's emitted wave is carried up through the junctions to the top.

Everything above is linear in the recorded samples, so the predicted increment
``β(k + L) − β(k)`` is a fixed linear combination of a few of them: it is computed
once at construction, by running the formulas on unit vectors (as
:class:`controllers.observer.LinearPredictor` does), and costs two dot products over
the recorded window per step (~25 of its weights are non-zero).  Constant sources (the
side friction of a sliding string, the damping's mean) shift the reconstructed states by
constants that cancel in the increment.

Validity: while the whole string slides (or without friction), and once the history it
reads (about ``2·t_tot + L``) postdates any stuck phase.  Reads between samples are
linear interpolations, which limits the useful band to well below the Nyquist frequency
(measured in scenario C: increments match the plant's to a correlation of 0.9-0.998
between 0.5 and 20 Hz, not above 20 Hz), hence the steep band filter behind it.
"""

from __future__ import annotations

import math

import numpy as np

from bench.errors import ConfigError
from controllers.base import ControlContext, Measurement
from controllers.filters import ButterworthLowPass
from controllers.history import History
from controllers.observer import CharacteristicModel

#: Order of the Butterworth band behind the wave prediction.
PREDICTION_BAND_ORDER = 4
#: Time over which a law blends the predicted band in, s.
PREDICTION_BLEND_S = 1.0
#: With disturbance rejection the prediction starts this many t_tot after the release.
PREDICTION_START_T_TOT = 3.0


class TopWavePredictor:
    """Predicted increment of the upgoing invariant at the top, ``β(k + L) − β(k)``.

    Parameters
    ----------
    model : CharacteristicModel
        The sampled string (control period h, section delays, junctions, BHA).
    lead_steps : float
        L, in control periods (> 0); at most the bottom section's round trip
        ``2·t_N/h`` in whole periods (the BHA's input beyond it is not yet determined by
        the data).

    Raises
    ------
    ConfigError
        ``lead_steps`` out of range (the message gives the limit).
    """

    def __init__(self, model: CharacteristicModel, lead_steps: float) -> None:
        if not lead_steps > 0:
            raise ConfigError(f"wave predictor: lead must be > 0 periods, got {lead_steps!r}")
        self.model = model
        self.lead_steps = float(lead_steps)
        # the BHA is integrated in whole periods, on inputs that left the top before now
        self.limit_steps = float(math.floor(2.0 * model.delay_steps[-1] + 1e-9))
        if self.lead_steps > self.limit_steps:
            raise ConfigError(
                f"wave predictor: a lead of {self.lead_steps:.3g} periods is more than the "
                f"{self.limit_steps:.0f} whole periods of the bottom section's round trip "
                f"({2e3 * model.delay_steps[-1] * model.period_s:.3g} ms)"
            )
        #: Samples read back from the newest one (the window of the weights).
        self.window = math.ceil(2.0 * model.total_delay_steps + self.lead_steps) + 6
        weights = _symbolic_increment(model, self.lead_steps, self.window)
        weights[np.abs(weights) < 1e-15] = 0.0
        #: Weights of the α and β windows (oldest first), read-only.
        self.weights = weights.reshape(2, self.window)
        self.weights.setflags(write=False)
        self._alpha = History(self.window)
        self._beta = History(self.window)

    @property
    def taps(self) -> int:
        """Number of recorded samples the prediction combines."""
        return int(np.count_nonzero(self.weights))

    @property
    def ready(self) -> bool:
        """A whole window has been recorded."""
        return self._beta.newest >= self.window - 1

    def push(self, alpha_top: float, beta_top: float) -> None:
        """Record this period's launched and incident invariants at the top, rad/s."""
        self._alpha.push(alpha_top)
        self._beta.push(beta_top)

    def increment(self) -> float:
        """``β(k + L) − β(k)``, rad/s, for the newest recorded step k (0 until :attr:`ready`)."""
        if not self.ready:
            return 0.0
        k, n = self._beta.newest, self.window
        alpha, beta = self._alpha.window(k, n), self._beta.window(k, n)
        return float(self.weights[0] @ alpha + self.weights[1] @ beta)


class PredictedWave:
    """The upgoing wave at the top, predicted behind a steep band, and when a law may use it.

    Shared by ZTorque's ``wave_prediction`` and MID's ``wave_absorption``: a
    :class:`TopWavePredictor` with lead ``L = 1/2 + (D + d)/h`` (D the DC group delay of
    the analog prototype of the 4th-order Butterworth band at ``band_hz``,
    :attr:`~controllers.filters.ButterworthLowPass.prototype_delay_s`: the lag of the
    band's value and rate over a period behind the held input; d the loop's known extra
    delay; the hold's half period, the band's lag and the delay are paid for with the
    lead), the band itself, and the schedule: with disturbance
    rejection (``switching``) the prediction starts :data:`PREDICTION_START_T_TOT`·t_tot
    after the release (after t_tot the release has reached the top; the ~2·t_tot of
    history read then postdates it) and is blended in over :data:`PREDICTION_BLEND_S`;
    without it only a frictionless string is allowed, and the prediction is used at once.

    Parameters
    ----------
    context : ControlContext
        The law's string and control period.
    band_hz : float
        Corner of the band, Hz.
    switching : bool
        The law runs the switching-mode disturbance rejection.
    option : str
        The law's parameter that asked for it (named in the errors).
    loop_delay_s : float
        Known delay around the loop beyond the hold (measurement and command paths), s.

    Raises
    ------
    ConfigError
        A band whose lead does not fit the collar's round trip, or friction without the
        switching mode.
    """

    def __init__(
        self,
        context: ControlContext,
        band_hz: float,
        *,
        switching: bool,
        option: str,
        loop_delay_s: float = 0.0,
    ) -> None:
        period = context.period_s
        self.band = ButterworthLowPass(PREDICTION_BAND_ORDER, band_hz, period)
        #: L, in control periods.
        self.lead_steps = 0.5 + (self.band.prototype_delay_s + loop_delay_s) / period
        try:
            self.predictor = TopWavePredictor(
                CharacteristicModel.of(context.string, period), self.lead_steps
            )
        except ConfigError as err:
            delay = f", loop_delay_s={loop_delay_s!r}" if loop_delay_s else ""
            raise ConfigError(
                f"prediction_band_hz={band_hz!r}{delay}: {err}; "
                "a higher corner lags less and needs less lead"
            ) from err
        self._zeta = context.string.sections[0].impedance_nms
        self._t_tot_s = context.string.total_transport_time_s
        self.from_s = math.inf  # when the blend begins, s
        if not switching:
            if context.string.friction is not None:
                raise ConfigError(
                    f"{option} on a string with side friction needs "
                    "disturbance_rejection: true (the model holds while the whole string "
                    "slides, and only the switching mode says when the release is over)"
                )
            self.from_s = 0.0  # no release to wait for: a frictionless string

    def released(self, t_s: float) -> None:
        """The switching mode cancels from ``t_s`` on: schedule the prediction's start."""
        self.from_s = t_s + PREDICTION_START_T_TOT * self._t_tot_s

    def push(self, meas: Measurement) -> float:
        """Record this period's invariants at the top; return β(t, 0) = ω_TD − τ_TD/ζ, rad/s."""
        beta = meas.omega_td_rad_s - meas.tau_td_nm / self._zeta
        self.predictor.push(2.0 * meas.omega_td_rad_s - beta, beta)
        return beta

    def weight(self, t_s: float) -> float:
        """0 → 1: the share of the prediction a law uses now (0 until :meth:`released`
        schedules it, which the base class calls when a release hold ends)."""
        if not self.predictor.ready:
            return 0.0
        return min(max((t_s - self.from_s) / PREDICTION_BLEND_S, 0.0), 1.0)

    def increment(self, weight: float) -> float:
        """``β(k + L) − β(k)``, rad/s (0, uncomputed, while ``weight`` is 0)."""
        return self.predictor.increment() if weight > 0 else 0.0


def predicts_release_waves(
    context: ControlContext, switching: bool, band_hz: float, loop_delay_s: float = 0.0
) -> bool:
    """The rule of the laws' ``auto`` wave prediction (ZTorque) and absorption (MID): on
    where a release leaves waves to absorb and the prediction can be built.

    Why: the release of a stuck string leaves its 1-8 Hz modes ringing (the twist stored
    at the static level unwinds to the kinetic one), which the string's light damping
    keeps for tens of seconds and a drive reacting to the measured torque behind a hold
    cannot absorb (module docstring); predicting the upgoing wave is what lets it.  So:
    on with the switching mode on a string with friction — the prediction needs the
    whole string sliding, which only the switching mode says — and off on a frictionless
    string, which has no release (the plan's own waves are the feedforward's).  The band's
    lead must fit the bottom section's round trip in whole periods: where it does not
    (a short collar), the law runs without, as the ``false`` it would otherwise refuse.
    """
    if not switching or context.string.friction is None:
        return False
    try:
        PredictedWave(context, band_hz, switching=True, option="auto", loop_delay_s=loop_delay_s)
    except ConfigError:
        return False
    return True


def _symbolic_increment(model: CharacteristicModel, lead: float, n: int) -> np.ndarray:
    """Weights over ``[α window, β window]`` (oldest first, newest = step 0) of the increment."""
    eye = np.eye(2 * n)
    tau = model.delay_steps
    sections = model.sections

    def read(offset: int, pos: float) -> np.ndarray:
        near = round(pos)
        if abs(pos - near) < 1e-9:
            pos = near
        j = math.floor(pos)
        f = pos - j
        hi = j + 1 if f else j
        if hi > 0 or j < -(n - 1):
            raise ConfigError(
                f"wave predictor: reads step {pos:+.3f} outside its window (-{n - 1}..0)"
            )
        v = eye[offset + n - 1 + j]
        return v if f == 0 else (1.0 - f) * v + f * eye[offset + n - 1 + j + 1]

    def down(i: int, s: float) -> np.ndarray:
        if i == 0:
            return read(0, s)
        a1, a2, _, _ = model.junctions[i - 1]
        return a1 * down(i - 1, s - tau[i - 1]) + a2 * up(i, s - tau[i])

    def up(i: int, s: float) -> np.ndarray:
        if i == 0:
            return read(n, s + tau[0])
        _, _, a3, a4 = model.junctions[i - 1]
        return (up(i - 1, s + tau[i]) - a3 * down(i - 1, s + tau[i] - tau[i - 1])) / a4

    def alpha_bottom(r: float) -> np.ndarray:
        return down(sections - 1, r - tau[-1])

    def omega_bha(r: float) -> np.ndarray:
        return 0.5 * (up(sections - 1, r) + alpha_bottom(r))

    # the BHA, I·ω̇ = ζ_N(α^N − ω) − load, solved exactly over a period with α^N linear in
    # between (its time constant I/ζ_N, ~14 ms in Table 1, is not short against h)
    h = model.period_s
    decay = math.exp(-model.bha_rate_per_s * h)
    ramp = 1.0 - (1.0 - decay) / (model.bha_rate_per_s * h)
    r0 = -model.total_delay_steps  # newest reconstructed BHA step
    w0, w1 = omega_bha(r0), omega_bha(r0 - 1)
    a0, a1 = alpha_bottom(r0), alpha_bottom(r0 - 1)
    # the lumped torque on the BHA over its last reconstructed period (per ζ_N), held:
    # constant while the string slides
    load_per_zeta = a1 + ((a0 - a1) * ramp - w0 + decay * w1) / (1.0 - decay)
    whole = math.ceil(lead)
    speeds = [w0]
    for j in range(whole):
        a_prev, a_next = alpha_bottom(r0 + j), alpha_bottom(r0 + j + 1)
        speeds.append(
            decay * speeds[-1] + (1.0 - decay) * (a_prev - load_per_zeta) + (a_next - a_prev) * ramp
        )

    def speed_at(offset: float) -> np.ndarray:
        j = min(math.floor(offset), whole - 1)
        f = offset - j
        return (1 - f) * speeds[j] + f * speeds[j + 1]

    def up_predicted(i: int, s: float) -> np.ndarray:
        if i == sections - 1:
            ahead = s - r0
            if ahead <= 1e-9:
                return up(i, s)
            return 2.0 * speed_at(ahead) - alpha_bottom(s)
        _, _, a3, a4 = model.junctions[i]
        return a3 * down(i, s - tau[i]) + a4 * up_predicted(i + 1, s - tau[i + 1])

    return up_predicted(0, lead - tau[0]) - up_predicted(0, -tau[0])
