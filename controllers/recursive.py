"""Recursive dynamics interconnection law with predictors (paper §V-VII, eqs 48-53).

Design (our derivation from the characteristics; notation of docs/background/observer.md)
-----------------------------------------------------------------------------------------
Each subsystem gets a *virtual input* that makes its output follow the virtual input of
the next one, from the bottom up:

* **BHA target (eq 48).**  ``I_BHA ω̇_DH = ζ_N(α^N(L) − ω_DH) − d``; with
  ``a = ζ_N/I_BHA`` the BHA follows ``ω_ref`` with ``ė = −(a + K_D)e`` if
  ``α^N(t, L) = V_{N+1}(t) = ω_ref + (ω̇_ref − K_D(ω_DH − ω_ref) + d/I_BHA)/a``.
  (The paper writes ``a·α^N`` as the virtual input; same law.)  The disturbance part
  ``d/I_BHA`` is eq 51.  *Departure:* the paper takes K_D > 0; we allow
  ``K_D > −a`` and default to a slower rate λ = a + K_D (see Tuning), since a = 22 1/s
  for the paper's collar asks for braking torques the 30 kN·m drive cannot give.
* **Sections (eq 49).**  The downgoing invariant launched into section i reaches its
  bottom ``t_i`` later and is transmitted with ``a1`` while the junction adds
  ``a2·β^{i+1}``, so the section's virtual input is
  ``V_i(t) = (V_{i+1}(t + t_i) − a2·β^{i+1}(t + t_i, x_i))/a1``, down to
  ``V_1(t)``: the ``α¹(t, 0)`` the top drive must launch.  (Eq 49 as printed indexes
  ``a2`` and β with the wrong section.)  It needs ω_DH at ``t + t_tot`` and the upgoing
  invariants at the junctions ``t + T_i`` ahead: the **predictors**
  (:class:`~controllers.observer.LinearPredictor`), run from the reconstructed
  boundary states.
* **Top drive (eq 50).**  ``α¹(t, 0) = 2ω_TD − β¹(t, 0)`` follows ``V_1`` when ω_TD
  follows ``ω* = (V_1 + β¹(t, 0))/2``; with the top-drive ODE
  ``I_TD ω̇_TD = u − τ_TD``, ``τ_TD = ζ₁(ω_TD − β¹(t,0))``, the law
  ``u = τ_TD + I_TD (ω̇* + K_0 (ω* − ω_TD))`` gives ``ė_TD = −K_0 e_TD``.  (Eq 50 as
  printed mixes ``ω_TD`` and ``V_1`` targets and the ``a_4^0`` terms; this is its
  derivation.)
* **The non-strictly-proper term ω̇*.**  It is not differentiated from measurements:
  ``β¹(·, 0)`` is known one pipe transport time ahead from the model, and V_1 one step
  ahead from the same predictors, so ``ω̇* = (ω*(t_{k+1}) − ω*(t_k))/h`` is computed from
  predictions.  The low-pass the paper asks for is a **zero-phase** binomial window over
  the predicted upgoing waves (cut-off :attr:`RecursiveParams.cutoff_hz`): it removes the
  band near the Nyquist frequency that the 10-ms model cannot represent (where the law
  would otherwise chatter at 28-39 Hz), without the lag of a causal filter — a lag turns
  the junction's cancellation of ``a2·β`` into an amplification (collar loop gain
  ``a2·|1 − F|`` > 1 near 7 Hz with a 5 Hz second-order filter; ``|1 − F| ≤ 1`` for a real
  window), and a lagging top drive reflects the upgoing waves the law relies on it to
  absorb (pipe loop gain 1.745·|R_top| > 1 above ≈4 Hz with a first-order filter of ω*).
  The measured-minus-model β at the top (state feedback) enters through a first-order
  low-pass at the same cut-off.
* **Disturbance (eqs 51-53).**  d enters linearly (BHA target and predictors), so the
  part of ``V_1`` due to d̂ is ``g_d·d̂`` at ``t_k`` and ``g_d'·d̂`` at ``t_{k+1}`` with
  constants from the predictor weights; :meth:`Recursive._disturbance_torque` returns it
  through the same top-drive law and the switching mode of
  :class:`~controllers.base.Controller` adds it in mode 2.  The string's viscous damping
  is a known part of d (eq 10 with the model's ``k_t``): ``k_t·I_string·ω_ref(t + t_tot)``,
  always included.  *Departure:* a slow integral correction of d from the BHA's
  tracking error (rate :attr:`RecursiveParams.integral_rate_per_s`), because with
  λ = a + K_D a d̂ error δd leaves ``e = −δd/(I_BHA λ)`` (2.2 rpm in paper-b from the
  1.6 % between the torque-and-drag d̂ and the plant's cells).
* **Release.**  At the break-away the string is neither stuck nor in the lumped-d sliding
  state the model describes: the lower string unwinds its static twist (25 kN·m against
  the kinetic 15.6 kN·m in paper-c).  Fed that state, the predictors foresee the surge and
  the law brakes at −30 kN·m within a step of the release; the back-swing that follows
  stopped the BHA again in paper-c (31.0 s).  The information about the release reaches
  the top drive one transport time later, so the law holds the motor torque at d̂ for
  ``t_tot`` after the release (:attr:`~controllers.base.ControllerParams.release_hold_s`,
  default :attr:`Recursive.default_release_hold_s`).  Measured (paper-c, speed break,
  state feedback): holds of 0.6-1.05 s still re-stick, 1.1-1.8 s do not (window-1
  residual 1.5-2.1 rpm; t_tot = 1.15 s: 1.3 rpm, only 4-9 % above the threshold), 0 s
  re-sticks; holding the top speed instead of the torque
  works from 1.0 s with more overshoot.  The d correction is frozen during the hold.

Measurements
------------
* state feedback (default): ω_DH from the truth frame; the top invariants from the
  surface measurements, ``α¹ = ω_TD + τ_TD/ζ₁``, ``β¹ = ω_TD − τ_TD/ζ₁``; the junction
  states reconstructed from both ends (:func:`~controllers.observer.reconstruct_from_bottom`).
* ``output_feedback: true``: ω_TD and the motor torque only, through
  :class:`~controllers.observer.BoundaryObserver` (delayed by ``t_tot`` plus two samples
  and its filter's delay, a whole number of steps d_f).  The observer's histories are
  taken as the truth d_f steps earlier, so the predictors reach over ≈ 2·t_tot and the
  last d_f + 1 top inputs are ``2·ω_TD − β¹_model(·, 0)``: the measured speed with the
  model's upgoing wave.  β¹(t, 0) at the top comes from the prediction.

Tuning (defaults; formula and source)
-------------------------------------
* ``k_d_per_s``: ``K_D = λ − a`` with λ = 1.5·ζ₁/(I_BHA + I_N)
  (:func:`default_bha_rate_per_s`; 2.45 1/s for the paper's strings): the rate at which
  the pipe's impedance moves the lower inertia, scaled from a sweep on paper-b/c.
* ``k_0_per_s``: the top drive follows ω* at rate K_0; default ``1/(5h)`` = 20 1/s for
  h = 10 ms (inside the discrete stability limit ``K_0·h < 1``; a 50 ms lag, small
  against the 10 s reference ramps).
* ``cutoff_hz``: the zero-phase smoothing, the larger of 5 Hz (a 29-tap window at
  h = 10 ms) and the BHA's corner ``a/2π`` (a = ζ_N/I_BHA, :func:`default_cutoff_hz`).
  5 Hz is above the string's first torsional modes (< 1 Hz), and low enough that a model
  error on the wave speed does not turn the law's absorption and junction compensation
  into amplification: with the pipe's G off by ±5 % (transport time ±12 ms) paper-a still
  tracks at 5 Hz, while at 7.5 or 10 Hz it rings (residual 7-11 rpm); ±10 % fails at any
  cut-off tried.  Its future half reaches a few samples past the collar's exact
  look-ahead (those use the held top input); at 2 Hz it reaches far past and the law
  goes unstable.  The paper ([59], §V-C) asks only that the filter be "well-tuned".
  *The BHA's corner:* the BHA follows the downgoing wave up to ``a`` and returns it as
  ``β_N = (a − s)/(a + s)·α_N`` (a free end below the corner); the law cancels that
  reflection at each junction (``a2·β``, then divides by ``a1``).  Smoothed below ``a``
  the cancellation misses the band where the BHA still reflects, and it comes back up the
  string amplified by ``1/a1``: on generated wells with a heavy collar on a light BHA
  (a = 40-80 1/s, 6-13 Hz, against the paper's 22 1/s) the law chattered limit to limit
  at 9 Hz with an exact model and passed with the cut-off at the corner
  (docs/background/population.md).  The paper's strings keep 5 Hz.
* ``observer_cutoff_hz`` (output feedback): the observer's low-pass on ω_TD and the
  pipe torque estimated from ω̇_TD (eq 58), 5 Hz.  The torque estimate amplifies the
  speed noise by ``I_TD/(ζ₁·h)`` ≈ 580 before filtering.
* ``integral_rate_per_s``: 0.5 1/s, five times slower than λ.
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
from controllers.filters import FirstOrderLowPass, binomial_weights
from controllers.history import History
from controllers.observer import (
    BoundaryHistories,
    BoundaryObserver,
    CharacteristicModel,
    LinearPredictor,
    PredictorOutput,
    reconstruct_from_bottom,
)
from plant_emulator.params import StringParams

#: The smoothing's cut-off for the pipe's sake, Hz (the module docstring, Tuning).
PIPE_CUTOFF_HZ = 5.0


@dataclass(frozen=True)
class RecursiveParams(ControllerParams):
    """Gains and options of the recursive law (defaults: see the module docstring).

    Parameters
    ----------
    k_d_per_s : float or None
        BHA feedback gain K_D, 1/s (> −ζ_N/I_BHA); ``None``: the BHA rate of
        :func:`default_bha_rate_per_s` minus ζ_N/I_BHA.
    k_0_per_s : float or None
        Top-drive gain K_0, 1/s; ``None``: 1/(5 h).
    cutoff_hz : float or None
        −3 dB point of the zero-phase smoothing of the predicted upgoing waves (and of
        the first-order low-pass on the measured-minus-model β at the top), Hz; ``None``:
        :func:`default_cutoff_hz` (the larger of 5 Hz and the BHA's corner).
    output_feedback : bool
        Use the boundary-state observer on ω_TD and the motor torque instead of the
        truth frame and the pipe torque.
    observer_cutoff_hz : float
        Cut-off of the observer's low-pass on ω_TD and the estimated pipe torque, Hz.
    noise_rad_s : float
        Standard deviation of Gaussian noise added to the measured ω_TD, rad/s (seeded
        from the context's seed).
    integral_rate_per_s : float
        Rate at which the d correction removes a steady BHA error, 1/s (0: off).
    """

    k_d_per_s: float | None = None
    k_0_per_s: float | None = None
    cutoff_hz: float | None = None
    output_feedback: bool = False
    observer_cutoff_hz: float = 5.0
    noise_rad_s: float = 0.0
    integral_rate_per_s: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("k_d_per_s", "k_0_per_s"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("cutoff_hz", "observer_cutoff_hz"):
            value = getattr(self, name)
            if value is None and name == "cutoff_hz":
                continue
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.integral_rate_per_s) and self.integral_rate_per_s >= 0):
            raise ConfigError(
                "integral_rate_per_s must be a finite number >= 0, "
                f"got {self.integral_rate_per_s!r}"
            )
        if not (math.isfinite(self.noise_rad_s) and self.noise_rad_s >= 0):
            raise ConfigError(f"noise_rad_s must be a finite number >= 0, got {self.noise_rad_s!r}")


def default_bha_rate_per_s(string: StringParams) -> float:
    """Default closed-loop BHA rate λ = a + K_D, 1/s: 1.5·ζ₁/(I_BHA + I_N).

    ``ζ₁/(I_BHA + I_N)`` (I_N: inertia of the bottom section) is the rate at which the
    top section's impedance can move the lower inertia; much faster targets only
    saturate the drive after a break-away.  The factor comes from a sweep of
    λ ∈ {1, 1.5, 2, 2.5, 3, 3.5, 4, 6} 1/s on paper-b and paper-c with disturbance
    rejection (both break modes): paper-b never re-sticks with the speed-limited break
    at any λ; paper-c's post-release transient is sensitive (window-1 residual 3-15 rpm
    across λ = 2.5-4) and λ ≈ 2.5 gave the lowest.  Paper-a is insensitive.
    """
    lower = string.sections[-1]
    inertia = string.bha_inertia_kgm2 + lower.inertia_per_length_kgm * lower.length_m
    return 1.5 * string.sections[0].impedance_nms / inertia


def default_cutoff_hz(string: StringParams, period_s: float) -> float:
    """Default cut-off of the zero-phase smoothing, Hz: the larger of
    :data:`PIPE_CUTOFF_HZ` and the BHA's corner ``ζ_N/(2π·I_BHA)``, at most a quarter of
    the sampling rate (the module docstring says why)."""
    corner = string.sections[-1].impedance_nms / (2.0 * math.pi * string.bha_inertia_kgm2)
    return min(max(PIPE_CUTOFF_HZ, corner), 0.25 / period_s)


class Recursive(Controller):
    """The recursive interconnection law of paper §V with the predictors of §VII."""

    name = "recursive"
    Params = RecursiveParams
    needs = SURFACE | frozenset({"omega_dh"})

    def __init__(self, params: RecursiveParams, context: ControlContext) -> None:
        super().__init__(params, context)
        h = context.period_s
        m = CharacteristicModel.of(context.string, h)
        self.model = m
        self.k_d_per_s = (
            default_bha_rate_per_s(context.string) - m.bha_rate_per_s
            if params.k_d_per_s is None
            else params.k_d_per_s
        )
        if not m.bha_rate_per_s + self.k_d_per_s > 0:
            raise ConfigError(
                f"k_d_per_s={self.k_d_per_s!r}: the BHA rate a + K_D must be > 0 "
                f"(a = ζ_N/I_BHA = {m.bha_rate_per_s:.4g} 1/s)"
            )
        self.k_0_per_s = 1.0 / (5.0 * h) if params.k_0_per_s is None else params.k_0_per_s
        if self.k_0_per_s * h >= 1.0:
            raise ConfigError(f"k_0_per_s={self.k_0_per_s!r}: K_0·h must stay below 1 (h = {h} s)")
        self._t_tot = m.total_transport_s
        n = m.sections
        tau = m.delay_steps
        capacity = 4 * math.ceil(m.total_delay_steps) + 16
        if params.output_feedback:
            self.observer: BoundaryObserver | None = BoundaryObserver(
                m, params.observer_cutoff_hz, capacity
            )
            self._hist = self.observer.hist
            # the observer's histories lag the truth by its filter's delay, d_f steps:
            # model step = history step − d_f; the last d_f + 1 top inputs come from the
            # measured ω_TD and the model's β¹(0) (LinearPredictor's speed block)
            d_f = round(self.observer.filter_delay_s / h)
            ahead = self.observer.state_lag_steps + d_f  # k − e (model)
            lead = self.observer.state_lag_steps - 1  # filtered top inputs after e
            speed_steps = d_f + 1
            self._speeds = History(capacity)
        else:
            self.observer = None
            self._hist = BoundaryHistories(m, capacity)
            ahead = 0
            lead = 0
            speed_steps = 0
        # predictor outputs, each at t_k and t_{k+1} (the target's motion gives ω̇*):
        # ω_DH at t + t_tot; β^{i+1} at the junction i→i+1 at t + T_i (up[i+1] read
        # t_{i+1} earlier) and β¹(·, 0) = up[0](· − t_1), each at M samples either side
        # for the zero-phase smoothing
        self.cutoff_hz = (
            default_cutoff_hz(context.string, h) if params.cutoff_hz is None else params.cutoff_hz
        )
        self._smooth = binomial_weights(self.cutoff_hz, h)
        half = len(self._smooth) // 2
        self._half = half
        outputs = [
            PredictorOutput("omega_dh", 0, ahead + m.total_delay_steps),
            PredictorOutput("omega_dh", 0, ahead + 1 + m.total_delay_steps),
        ]
        centres = [ahead + m.partial_delay_steps(i) - tau[i + 1] for i in range(n - 1)]
        centres.append(ahead - tau[0])
        for i, centre in enumerate(centres):
            section = (i + 1) % n  # junction i reads up[i+1]; the last block is the top
            for j in range(-half, half + 2):
                outputs.append(PredictorOutput("up", section, centre + j))
        self._rows_per_beta = 2 * half + 2
        self.predictor = LinearPredictor(m, outputs, lead, speed_steps)
        # measured-minus-model β at the top, low-passed, rad/s
        self._err_lp = FirstOrderLowPass(self.cutoff_hz, h)
        self._u_d = 0.0  # mode-2 disturbance torque of this step, N·m
        self._k = -1
        self._d_corr_nm = 0.0  # integral correction of d, N·m
        self._d_corr_max_nm = 0.2 * context.torque_limit_nm
        self._d_corr_gain = (
            params.integral_rate_per_s * m.bha_inertia_kgm2 * (m.bha_rate_per_s + self.k_d_per_s)
        )
        self._saturated = False
        self._rng = np.random.default_rng(context.seed)

    # ------------------------------------------------------------------ interface
    @property
    def requires(self) -> frozenset[str]:
        """Output feedback needs ω_TD and the motor torque only."""
        if not self.params.output_feedback:
            return super().requires
        need = {"omega_td", "tau_motor"}
        if self.params.disturbance_rejection and self.params.disturbance_source == "truth":
            need |= {"omega_dh", "disturbance"}
        return frozenset(need)

    @property
    def preview_s(self) -> float:
        """The BHA target is the reference ``t_tot`` (plus the filter's lag) ahead."""
        return self._t_tot

    @property
    def default_release_hold_s(self) -> float:
        """The total transport time t_tot, s: the release wave reaches the top drive then
        (module docstring, "Release")."""
        return self._t_tot

    def _downhole_speed_rad_s(self, meas: Measurement) -> float:
        if self.observer is not None:
            return self.observer.omega_dh_estimate()
        return meas.omega_dh_rad_s

    def _disturbance_torque(self, d_hat_nm: float, meas: Measurement, t_s: float) -> float:
        # eqs 51-53, computed in _step with the same d̂ (linear in d̂)
        return self._u_d

    # ------------------------------------------------------------------ the law
    def _integrate_d(self, meas: Measurement, t_s: float) -> None:
        """Slow integral correction of d from the BHA's steady error (see the docstring).

        With the BHA rate λ = a + K_D a mismatch δd of d leaves ``e = −δd/(I_BHA λ)``;
        ``δd̂' = −ρ·I_BHA·λ·e`` removes it at rate ρ.  It runs only while the bit turns
        (the lumped d is constant only then), in mode 2 or without the switching mode,
        frozen while the command saturates, bounded to 20 % of the torque limit.
        """
        if self._d_corr_gain == 0.0 or self.mode in (Mode.WAIT, Mode.BREAK) or self.holding:
            return
        if self.observer is None:
            omega, t_est = meas.omega_dh_rad_s, t_s
        else:
            omega, t_est = self.observer.omega_dh_estimate(), t_s - self.observer.latency_s
        if abs(omega) <= 1.0 or self._saturated:
            return
        e = omega - self.context.reference.value(t_est)
        corr = self._d_corr_nm - self._d_corr_gain * e * self.model.period_s
        self._d_corr_nm = min(max(corr, -self._d_corr_max_nm), self._d_corr_max_nm)

    def _law(
        self,
        pred: np.ndarray,
        refs: tuple[float, float, float, float],
        d_nm: float,
        w_td: float,
        meas: Measurement,
    ) -> tuple[float, dict[str, float]]:
        """The command for predictions ``pred`` and disturbance ``d_nm`` (pure)."""
        m = self.model
        h = m.period_s
        z1 = m.zeta_nms[0]
        w_ref, dw_ref, w_ref_next, dw_ref_next = refs
        # the upgoing waves, predicted around the times they are needed and smoothed
        # with zero phase: the law leaves alone the band the 10-ms model cannot
        # represent (the top drive reflects it there, as a stiff drive does) without
        # the lag that would turn the junction compensation into an amplification
        now = self._smoothed(pred, 0)
        nxt = self._smoothed(pred, 1)
        v1 = self._chain(float(pred[0]), now[:-1], w_ref, dw_ref, d_nm)
        v1_next = self._chain(float(pred[1]), nxt[:-1], w_ref_next, dw_ref_next, d_nm)
        beta_s, beta_s_next = now[-1], nxt[-1]
        if self.observer is None:
            tau_top = meas.tau_td_nm  # measured
        else:
            tau_top = z1 * (w_td - beta_s)  # no measured β: the model's
        # α¹(0) = 2ω_TD − β¹(0) follows V_1 when ω_TD follows x; ẋ (the V̇ term) from
        # the smoothed predictions one step ahead
        x = 0.5 * (v1 + beta_s + self._err_lp.next_value)
        dx = 0.5 * ((v1_next - v1) + (beta_s_next - beta_s)) / h
        i_td = m.top_drive_inertia_kgm2
        u = tau_top + i_td * (dx + self.k_0_per_s * (x - w_td))
        terms = {
            "v1_rad_s": v1,
            "beta_model_rad_s": beta_s,
            "target_omega_td_rad_s": x,
            "pipe_torque_nm": tau_top,
        }
        return u, terms

    def _smoothed(self, values: np.ndarray, lead_step: int) -> list[float]:
        """Smoothed β of every junction and the top (last) at t_k (0) or t_{k+1} (1)."""
        w = self._smooth
        n = self.model.sections
        if lead_step == 0:
            return [float(w @ values[self._beta_block(i)][:-1]) for i in range(n)]
        return [float(w @ values[self._beta_block(i)][1:]) for i in range(n)]

    def _beta_block(self, i: int) -> slice:
        """Rows of the predictor outputs for the smoothed β of junction i (N−1: the top)."""
        start = 2 + i * self._rows_per_beta
        return slice(start, start + self._rows_per_beta)

    def _chain(
        self,
        omega_pred: float,
        up_preds: np.ndarray,
        w_ref: float,
        dw_ref: float,
        d_nm: float,
    ) -> float:
        """V_1 from the BHA target up through the junctions (eqs 48-49); affine, pure."""
        m = self.model
        v = w_ref + (dw_ref - self.k_d_per_s * (omega_pred - w_ref) + d_nm / m.bha_inertia_kgm2) / (
            m.bha_rate_per_s
        )
        for i in range(m.sections - 2, -1, -1):
            a1, a2, _, _ = m.junctions[i]
            v = (v - a2 * up_preds[i]) / a1
        return v

    def _step(self, meas: Measurement, t_s: float) -> float:
        m = self.model
        p = self.params
        self._k += 1
        z1 = m.zeta_nms[0]
        h = m.period_s
        w_td = meas.omega_td_rad_s
        if p.noise_rad_s > 0:
            w_td += p.noise_rad_s * float(self._rng.standard_normal())
        if self.observer is None:
            reconstruct_from_bottom(m, self._hist, w_td + meas.tau_td_nm / z1, meas.omega_dh_rad_s)
            e = self._k
        else:
            self.observer.step(w_td, meas.tau_motor_nm)
            self._speeds.push(w_td)
            e = self.observer.newest_state_step  # history step of the newest state
        s = t_s + self._t_tot
        ref = self.context.reference
        w_ref, w_ref_next = ref.value(s), ref.value(s + h)
        dw_ref, dw_ref_next = ref.derivative(s, 1), ref.derivative(s + h, 1)
        self._integrate_d(meas, t_s)
        d_visc = m.viscous_nms * w_ref + self._d_corr_nm
        n = m.sections
        if e >= 0:
            speeds = None
            if self.observer is not None:
                speeds = self._speeds.window(self._k, self.predictor.speed_steps)
            pred = self.predictor.predict(self._hist, e, d_visc, speeds)
        else:
            pred = np.zeros(len(self.predictor.outputs))
        d_hat = self.disturbance_estimate_nm
        full = pred + self.predictor.d_weights * d_hat if d_hat != 0.0 else pred
        beta_raw = float(full[self._beta_block(n - 1)][self._half])
        if self.observer is None:
            beta_meas = w_td - meas.tau_td_nm / z1
            # the model's error on β at the top, measured, low-passed (first order)
            self._err_lp.step(beta_meas - beta_raw)
        refs = (w_ref, dw_ref, w_ref_next, dw_ref_next)
        u_full, terms = self._law(full, refs, d_visc + d_hat, w_td, meas)
        # eqs 51-53: the part due to d̂ (the law is affine in d), returned by the hook
        # so that mode 2 adds it; the law's own command is the rest
        u = self._law(pred, refs, d_visc, w_td, meas)[0] if d_hat != 0.0 else u_full
        self._u_d = u_full - u
        limit = self.context.torque_limit_nm
        total = u + (self._u_d if self.mode is Mode.CANCEL else 0.0)
        self._saturated = abs(total) >= limit
        self._record(
            d_correction_nm=self._d_corr_nm,
            reference_rad_s=w_ref,
            omega_dh_pred_rad_s=float(full[0]),
            beta_error_rad_s=self._err_lp.next_value,
            disturbance_torque_nm=self._u_d,
            **terms,
        )
        if self.observer is not None:
            self._record(omega_dh_est_rad_s=self.observer.omega_dh_estimate())
        return u
