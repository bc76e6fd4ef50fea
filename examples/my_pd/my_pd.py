"""An example control law kept outside drillbench: a speed loop with pipe-torque feedthrough.

    u = g · τ_TD + k_p · (ω_ref − ω_TD)

With ``g = 1`` the measured pipe torque (the string's load on the top drive) is handed
straight to the motor, so the top drive sees ``I_TD · dω_TD/dt = k_p · e``: it follows the
reference with the time constant ``I_TD / k_p`` and no integrator, hence nothing to wind
up.  It needs only surface measurements.  How to write, test and run such a law:
docs/howto/controller.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.errors import ConfigError
from controllers.base import ControlContext, Controller, ControllerParams, Measurement


@dataclass(frozen=True)
class MyPDParams(ControllerParams):
    """Gains of the law.

    Parameters
    ----------
    kp_nms : float
        Speed gain k_p, N·m·s/rad (> 0).
    torque_feedthrough : float
        g, the share of the measured pipe torque fed through, 0…1.
    """

    kp_nms: float = 2000.0
    torque_feedthrough: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (math.isfinite(self.kp_nms) and self.kp_nms > 0):
            raise ConfigError(f"kp_nms must be a finite number > 0, got {self.kp_nms!r}")
        if not 0.0 <= self.torque_feedthrough <= 1.0:
            raise ConfigError(
                f"torque_feedthrough must be within [0, 1], got {self.torque_feedthrough!r}"
            )


class MyPD(Controller):
    """u = g·τ_TD + k_p·(ω_ref − ω_TD) (see the module docstring)."""

    name = "my_pd"
    Params = MyPDParams
    needs = frozenset({"omega_td", "tau_td"})

    def __init__(self, params: MyPDParams, context: ControlContext) -> None:
        super().__init__(params, context)
        self._kp_nms = params.kp_nms
        self._g = params.torque_feedthrough

    def _step(self, meas: Measurement, t_s: float) -> float:
        ref = self.context.reference.value(t_s)
        error = ref - meas.omega_td_rad_s
        feedthrough = self._g * meas.tau_td_nm
        self._record(reference_rad_s=ref, error_rad_s=error, feedthrough_nm=feedthrough)
        return feedthrough + self._kp_nms * error
