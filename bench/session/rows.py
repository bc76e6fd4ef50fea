"""What one control step leaves behind, as named records (SI units).

The plant side and the controller side of a step each give one row, wherever they ran:
in the loop of :mod:`bench.session.loop` (one process, no bus or the in-process bus) or in
a node child of ``drillbench run`` (sent to the orchestrator on the side channel).
:class:`bench.session.table.StepTable` turns them into the run's table and its log.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    from drivers.controller_role import MeasurementFrame
    from drivers.handshake import StepRecord


class PlantRow(NamedTuple):
    """Control step k as the plant ran it.

    Attributes
    ----------
    step : int
        k.
    t_s : float
        t_k = k · period, s.
    omega_td_rad_s, tau_td_nm, omega_dh_rad_s : float
        Top-drive speed, rad/s; pipe torque at the top, N·m; downhole speed, rad/s, at t_k.
    tau_motor_meas_nm : float
        The motor torque PLANT_MEAS(k) reports: the one applied over the previous step
        (its mean), N·m.
    disturbance_nm : float
        Lumped friction and damping torque at t_k, N·m.
    stuck_fraction : float
        Fraction of the cells held by static friction at t_k.
    torque_nm : float
        Motor torque commanded over [t_k, t_k+1) (after the link), N·m: the plant applies
        it as it is, or through its drive's dynamics (then the next row's
        ``tau_motor_meas_nm`` is what it applied).
    decided_ns : int, optional
        Monotonic time the torque was chosen (``None`` in a loop without a clock).
    deadline_ns : int, optional
        Realtime: the scheduled deadline at which it was chosen.
    """

    step: int
    t_s: float
    omega_td_rad_s: float
    tau_td_nm: float
    omega_dh_rad_s: float
    tau_motor_meas_nm: float
    disturbance_nm: float
    stuck_fraction: float
    torque_nm: float
    decided_ns: int | None = None
    deadline_ns: int | None = None


class ControllerRow(NamedTuple):
    """Control step k as the control law saw it, and its answer.

    The first eight fields are :class:`bench.recording.records.ControllerIO`'s, in its order.

    Attributes
    ----------
    step : int
        k.
    t_s : float
        The time the law was stepped with, s.
    omega_td_rad_s, tau_td_nm, tau_motor_nm : float
        The measurement after the link's measurement path.
    omega_dh_rad_s, disturbance_nm : float
        The truth fields as received (NaN for a surface-only law on a bus).
    torque_nm : float
        The command the law answered, N·m (before the command path).
    compute_ns : int
        The law's compute time, ns.
    received_ns : int, optional
        Monotonic time the measurement arrived (``None`` in a loop without a bus).
    """

    step: int
    t_s: float
    omega_td_rad_s: float
    tau_td_nm: float
    tau_motor_nm: float
    omega_dh_rad_s: float
    disturbance_nm: float
    torque_nm: float
    compute_ns: int
    received_ns: int | None = None


class Profile(NamedTuple):
    """The string's state along its length at step k (what ``/plant/profile`` records)."""

    step: int
    x_m: object
    omega_rad_s: object
    tau_nm: object
    stuck: object


def plant_row(record: StepRecord) -> PlantRow:
    """The row of a step the plant role ran (:class:`drivers.handshake.StepRecord`)."""
    y = record.output
    return PlantRow(
        record.step, record.t_s, y.omega_td_rad_s, y.tau_td_nm, y.omega_dh_rad_s,
        y.tau_motor_nm, y.disturbance_nm, y.stuck_fraction, record.torque_nm,
        record.decided_ns, record.deadline_ns,
    )  # fmt: skip


def controller_row(frame: MeasurementFrame, torque_nm: float, compute_ns: int) -> ControllerRow:
    """The row of a step the controller role ran on ``frame`` (its measurement)."""
    return ControllerRow(
        frame.step, frame.t_s, frame.omega_td_rad_s, frame.tau_td_nm, frame.tau_motor_nm,
        frame.omega_dh_rad_s, frame.disturbance_nm, torque_nm, compute_ns, frame.received_ns,
    )  # fmt: skip


def profile_of(plant: Any, step: int) -> Profile:
    """The plant's string profile now, as step ``step``'s (``plant.profile()``)."""
    p = plant.profile()
    return Profile(step, p.x_m, p.omega_rad_s, p.tau_nm, p.stuck)
