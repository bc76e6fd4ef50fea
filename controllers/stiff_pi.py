"""The VFD's default stiff speed PI on the top-drive speed.

Tuning (paper §IX, "typical values"): k_p = 10000 N·m·s/rad, k_i = 3000 N·m/rad.  The
set-point is the downhole reference itself: a stiff drive simply holds the surface speed.
Anti-windup by conditional integration: the integrator freezes while the command is
saturated and the error would push it further into the limit.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.base import ControlContext, Controller, ControllerParams, Measurement


@dataclass(frozen=True)
class StiffPIParams(ControllerParams):
    """Gains of the speed PI."""

    kp_nms: float = 10000.0
    ki_nm: float = 3000.0


class StiffPI(Controller):
    """u = k_p·e + k_i·∫e, e = omega_ref − omega_TD, with anti-windup at the torque limit."""

    name = "stiff_pi"
    Params = StiffPIParams
    needs = frozenset({"omega_td"})

    def __init__(self, params: StiffPIParams, context: ControlContext) -> None:
        super().__init__(params, context)
        self._kp_nms = params.kp_nms
        self._ki_nm = params.ki_nm
        self._integral = 0.0  # ∫e dt, rad

    def _enter_cancel(self, t_s: float) -> None:
        # the integral ran against the break torque of mode 1; d̂ now holds the load
        self._integral = 0.0

    def _step(self, meas: Measurement, t_s: float) -> float:
        kp, ki = self._kp_nms, self._ki_nm
        ref = self.context.reference.value(t_s)
        error = ref - meas.omega_td_rad_s
        dt = self.context.period_s
        limit = self.context.torque_limit_nm
        candidate = self._integral + error * dt
        u = kp * error + ki * candidate
        if abs(u) > limit and (u > 0) == (error > 0):
            u = kp * error + ki * self._integral  # freeze: anti-windup
        else:
            self._integral = candidate
        self._record(
            reference_rad_s=ref, error_rad_s=error, feedback_nm=u, integral_rad=self._integral
        )
        return u
