"""Run metrics (docs/reference/metrics.md): speeds in rpm for people, SI inside.

For each set-point change j (start t_j, ramp r_j, target w_j, step Δ_j) the window runs
from t_j to the next change (or the end):

* ``overshoot_pct`` = 100·max(0, max((ω_DH − w_j)·sign Δ_j)) / |Δ_j|;
* ``settling_time_s``: time after t_j + r_j until |ω_DH − w_j| stays within
  max(0.05·|Δ_j|, 1 rpm) to the end of the window (``None`` if it never does, or is
  inside for less than the window's last second: a finite record cannot tell more);
* ``residual_osc_rpm``: peak-to-peak of ω_DH over the last 10 s of the window, after its
  ramp (``None`` when the record ends before the ramp does: there is no plateau to judge);
* ``plateau_offset_rpm``: |mean ω_DH − w_j| over the same stretch (a bit that stays stuck,
  or turns at the wrong speed, has no oscillation but is not drilling at the plan);
* ``torque_hf_pp_nm``: peak-to-peak of the motor torque above 1 Hz (a zero-phase
  high-pass of the whole record) over the same stretch, less the record's last second
  (where the zero-phase filter cannot see past the end): the drive's chatter on the plateau;
* ``stick_slip_events``: falls of ω_DH below 1 rpm after it first exceeded 5 rpm, while
  the reference is above 5 rpm.

The top level reports the worst window (a window that never settles is the worst), the
per-window list under ``windows``, and whole-run figures: peak and RMS motor torque,
the mechanical energy delivered by the motor, RMS tracking error, and the controller's
compute time per step.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.config import RPM_PER_RAD_S as _RPM
from bench.result import RunResult
from bench.session.zero_phase import highpass_zero_phase
from controllers.reference import ReferenceSchedule

RESIDUAL_WINDOW_S = 10.0
SETTLED_FOR_S = 1.0
STICK_BELOW_RPM = 1.0
STICK_ARMED_ABOVE_RPM = 5.0
REFERENCE_ACTIVE_RPM = 5.0
#: Corner of the high-pass behind ``torque_hf_pp_nm``, Hz.
TORQUE_HF_CORNER_HZ = 1.0
#: A step is at the limit when the torque is this close to it (relative).
AT_LIMIT_TOLERANCE = 1e-6

#: Keys every metrics JSON holds.
REQUIRED_KEYS = (
    "overshoot_pct",
    "settling_time_s",
    "residual_osc_rpm",
    "stick_slip_events",
    "peak_torque_nm",
    "rmse_rpm",
)


def stick_slip_times(
    t_s: np.ndarray, omega_dh_rpm: np.ndarray, omega_ref_rpm: np.ndarray
) -> list[float]:
    """Times at which the bit stuck again after having turned (see module docstring)."""
    events = []
    armed = False
    columns = (np.asarray(c, dtype=np.float64).tolist() for c in (t_s, omega_dh_rpm, omega_ref_rpm))
    for t, w, r in zip(*columns, strict=True):  # floats, not numpy scalars: ~5x faster
        if w > STICK_ARMED_ABOVE_RPM:
            armed = True
        elif armed and w < STICK_BELOW_RPM and r > REFERENCE_ACTIVE_RPM:
            events.append(float(t))
            armed = False
    return events


def torque_highpass_nm(tau_nm: np.ndarray, period_s: float) -> np.ndarray:
    """The motor torque above :data:`TORQUE_HF_CORNER_HZ`: a second-order Butterworth
    high-pass run forwards and backwards (zero phase), N·m; zeros for a short record.
    Within ``1/TORQUE_HF_CORNER_HZ`` of the record's ends it rings with the padding (the
    filter cannot see past them): :func:`compute_metrics` leaves the last second out."""
    nyquist_hz = 0.5 / period_s
    if len(tau_nm) < 16 or nyquist_hz <= TORQUE_HF_CORNER_HZ:
        return np.zeros_like(tau_nm)
    return highpass_zero_phase(tau_nm, TORQUE_HF_CORNER_HZ / nyquist_hz)


def _window(
    t: np.ndarray,
    w_dh: np.ndarray,
    tau_hf: np.ndarray,
    hf_until_s: float,
    start: float,
    end: float,
    ramp: float,
    target: float,
    delta: float,
    events: list[float],
) -> dict[str, Any]:
    inside = (t >= start) & (t < end)
    tw, ww, hw = t[inside], w_dh[inside], tau_hf[inside]
    if len(tw) == 0 or delta == 0:
        return {
            "start_s": start,
            "target_rpm": target,
            "step_rpm": delta,
            "overshoot_pct": 0.0,
            "settling_time_s": 0.0,
            "residual_osc_rpm": 0.0,
            "plateau_offset_rpm": 0.0,
            "torque_hf_pp_nm": 0.0,
            "stick_slip_events": 0,
        }
    overshoot = (
        100.0 * max(0.0, float(np.max((ww - target) * math.copysign(1.0, delta)))) / abs(delta)
    )
    band = max(0.05 * abs(delta), 1.0)
    outside = np.abs(ww - target) > band
    after_ramp = tw >= start + ramp
    late = np.nonzero(outside & after_ramp)[0]
    last_out = float(tw[late[-1]]) if len(late) else start + ramp
    if not after_ramp.any() or tw[-1] - last_out < SETTLED_FOR_S:
        settling = None  # still outside, or inside too briefly to call it settled
    else:
        settling = max(0.0, last_out - (start + ramp))
    # the plateau's last seconds; never the ramp, on a record that ends soon after it
    tail = (tw >= tw[-1] - RESIDUAL_WINDOW_S) & after_ramp
    residual = float(np.ptp(ww[tail])) if tail.any() else None
    offset = float(abs(np.mean(ww[tail]) - target)) if tail.any() else None
    tail_hf = tail & (tw < hf_until_s)
    torque_pp = float(np.ptp(hw[tail_hf])) if tail_hf.any() else None
    count = sum(1 for e in events if start <= e < end)
    return {
        "start_s": start,
        "target_rpm": target,
        "step_rpm": delta,
        "overshoot_pct": overshoot,
        "settling_time_s": settling,
        "residual_osc_rpm": residual,
        "plateau_offset_rpm": offset,
        "torque_hf_pp_nm": torque_pp,
        "stick_slip_events": count,
    }


def _worst(windows: list[dict[str, Any]], key: str) -> float | None:
    """The largest value of ``key`` over the windows (``None`` if a window has none)."""
    values = [w[key] for w in windows]
    if any(v is None for v in values):
        return None
    return max(values, default=0.0)


def compute_metrics(
    result: RunResult, reference: ReferenceSchedule, torque_limit_nm: float | None = None
) -> dict[str, Any]:
    """Metrics of a run against its reference (JSON-ready: ``None`` for "never").

    Parameters
    ----------
    result : RunResult
        The run's table.
    reference : ReferenceSchedule
        What the run was asked to track.
    torque_limit_nm : float, optional
        The actuator's limit, N·m: ``torque_limit_fraction`` is ``None`` without it.
    """
    t = result.t_s
    w_dh = result.omega_dh_rad_s * _RPM
    w_ref = result.omega_ref_rad_s * _RPM
    events = stick_slip_times(t, w_dh, w_ref)
    changes = reference.changes()
    end_time = float(t[-1]) + result.period_s if len(t) else 0.0
    tau = result.tau_motor_nm
    dt = result.period_s
    tau_hf = torque_highpass_nm(tau, dt)
    hf_until = end_time - 1.0 / TORQUE_HF_CORNER_HZ
    windows = []
    for j, (start, ramp, target, delta) in enumerate(changes):
        end = changes[j + 1][0] if j + 1 < len(changes) else end_time
        windows.append(
            _window(
                t, w_dh, tau_hf, hf_until, start, end, ramp, target * _RPM, delta * _RPM, events
            )
        )
    settle = [w["settling_time_s"] for w in windows]
    worst_settling = None if any(s is None for s in settle) else max(settle, default=0.0)
    compute_us = result.compute_ns / 1000.0
    at_limit = None
    if torque_limit_nm is not None and len(tau):
        at_limit = float(np.mean(np.abs(tau) >= torque_limit_nm * (1.0 - AT_LIMIT_TOLERANCE)))
    return {
        "scenario": result.scenario,
        "controller": result.controller,
        "completed": result.completed,
        "duration_s": float(len(t) * dt),
        "overshoot_pct": max((w["overshoot_pct"] for w in windows), default=0.0),
        "settling_time_s": worst_settling,
        "residual_osc_rpm": _worst(windows, "residual_osc_rpm"),
        "plateau_offset_rpm": _worst(windows, "plateau_offset_rpm"),
        "stick_slip_events": len(events),
        "stick_slip_times_s": events,
        "peak_torque_nm": float(np.max(np.abs(tau))) if len(tau) else 0.0,
        "rms_torque_nm": float(np.sqrt(np.mean(tau**2))) if len(tau) else 0.0,
        "energy_j": float(np.sum(tau * result.omega_td_rad_s) * dt),
        "torque_rate_rms_nm_s": (
            float(np.sqrt(np.mean((np.diff(tau) / dt) ** 2))) if len(tau) > 1 else 0.0
        ),
        "torque_limit_fraction": at_limit,
        "torque_hf_pp_nm": _worst(windows, "torque_hf_pp_nm"),
        "rmse_rpm": float(np.sqrt(np.mean((w_dh - w_ref) ** 2))) if len(t) else 0.0,
        "compute_us_median": float(np.median(compute_us)) if len(t) else 0.0,
        "compute_us_p99": float(np.percentile(compute_us, 99)) if len(t) else 0.0,
        "windows": windows,
    }
