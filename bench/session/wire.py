"""What the CAN frames and the link do to a loop's values, without a bus."""

from __future__ import annotations

import math

from controllers.base import Measurement
from drivers.impairments import LinkImpairments
from plant_emulator.model import PlantOutput

_new = tuple.__new__
#: Measurement's default for the truth fields a surface-only law is not given.
_NAN = Measurement._field_defaults["omega_dh_rad_s"]


def measurement_from(output: PlantOutput, truth: bool) -> Measurement:
    """What a controller sees of a plant output; the truth fields only if ``truth``."""
    # tuple.__new__ on the five values makes the same named tuple as Measurement(...) does
    # (what its _make does), without the generated __new__'s Python frame: it runs every
    # control step (0.15-0.2 µs of ~0.33, docs/performance.md)
    if truth:
        return _new(
            Measurement,
            (
                output.omega_td_rad_s,
                output.tau_td_nm,
                output.tau_motor_nm,
                output.omega_dh_rad_s,
                output.disturbance_nm,
            ),
        )
    return _new(
        Measurement, (output.omega_td_rad_s, output.tau_td_nm, output.tau_motor_nm, _NAN, _NAN)
    )


class WireLoop:
    """What the CAN frames and the link do to the closed loop's values.

    A lockstep bus run differs from the ideal loop by the frames' encoding and by the
    link.  The encoding (``wire=True``): the plant clamps PLANT_MEAS and PLANT_TRUTH to
    their ranges and the wire rounds them (speed 0.001 rad/s, torques 0.1 N·m, ω_DH
    0.0001 rad/s, d 0.01 N·m); the controller node clamps its torque to TORQUE_CMD's range
    and the wire rounds it to 0.1 N·m (:meth:`drivers.codec.Codec.wire_values`).  The
    link (``link``): the receiving port's :meth:`drivers.link.Link.hold` on the decoded
    values, in simulated time, exactly as in a lockstep run.

    Parameters
    ----------
    truth : bool
        Whether the controller gets the PLANT_TRUTH frame (simulation-only laws).
    wire : bool
        Apply the frames' encoding.
    link : LinkImpairments, optional
        The link's impairments (both paths).
    """

    def __init__(
        self, truth: bool, *, wire: bool = True, link: LinkImpairments | None = None
    ) -> None:
        from drivers.codec import Codec
        from drivers.link import Link

        self.codec = Codec()
        self.truth = truth
        self.wire = wire
        self.link = Link(link, self.codec, clock="lockstep") if link is not None else None
        spec = self.codec.spec("TORQUE_CMD").signals["torque"]
        self._torque_range = (spec.minimum, spec.maximum)

    def _through(self, frame: str, values: dict, t_ns: int) -> dict:
        """Sender's encoding, then the receiver's link."""
        if self.wire:
            values, _ = self.codec.clamp(frame, values)
            values = self.codec.wire_values(frame, values)
        if self.link is not None:
            values = self.link.hold(frame, values, t_ns)
        return values

    def measure(self, out: PlantOutput, t_ns: int = 0) -> Measurement:
        """The measurement as the controller node gets it from the frames of a step."""
        m = self._through(
            "PLANT_MEAS",
            {"omega_td": out.omega_td_rad_s, "tau_td": out.tau_td_nm,
             "tau_motor": out.tau_motor_nm, "seq": 0, "running": 1, "watchdog_tripped": 0,
             "clamped": 0, "cmd_fault": 0},
            t_ns,
        )  # fmt: skip
        if not self.truth:
            return Measurement(m["omega_td"], m["tau_td"], m["tau_motor"])
        tv = self._through(
            "PLANT_TRUTH",
            {"omega_dh": out.omega_dh_rad_s, "disturbance": out.disturbance_nm,
             "stuck_fraction": out.stuck_fraction, "seq": 0},
            t_ns,
        )  # fmt: skip
        return Measurement(
            m["omega_td"], m["tau_td"], m["tau_motor"], tv["omega_dh"], tv["disturbance"]
        )

    def command(self, torque_nm: float, t_ns: int = 0) -> float:
        """The torque the plant applies for a command of ``torque_nm`` (N·m)."""
        if self.wire:
            lo, hi = self._torque_range
            if math.isfinite(torque_nm):
                torque_nm = min(max(torque_nm, lo), hi)
        values = {"torque": torque_nm, "seq_echo": 0, "mode": 1, "alive": 0}
        return float(self._through("TORQUE_CMD", values, t_ns)["torque"])
