"""The controller node: a control law on the bus, through the drivers' controller role.

A thin adapter: it turns the measurement frames the role hands over into the
:class:`~controllers.base.Measurement` the law declares it needs (the truth fields only
for laws that need PLANT_TRUTH), and the law's torque into the command.  The bus I/O,
the handshake and the timeouts are :mod:`drivers.controller_role`.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from bench.session.build import needs_truth
from controllers.base import Controller, Measurement
from drivers.controller_role import ControlLaw, ControllerConfig, ControllerRole, MeasurementFrame
from drivers.impairments import LinkImpairments
from drivers.port import Port, Tap, open_port
from drivers.runtime import NodeLoop, node_parser, run_node_process

if TYPE_CHECKING:
    from bench.config import Scenario

logger = logging.getLogger(__name__)

#: The link paths the controller's port applies by default: the bus shows what the
#: plant measured; the controller sees it after the measurement path.
DEFAULT_PATHS = ("measurement",)


def control_law(controller: Controller) -> ControlLaw:
    """``MeasurementFrame -> torque`` for ``controller`` (calls :meth:`Controller.step`)."""
    truth = needs_truth(controller)

    def law(frame: MeasurementFrame) -> float:
        meas = Measurement(
            frame.omega_td_rad_s,
            frame.tau_td_nm,
            frame.tau_motor_nm,
            frame.omega_dh_rad_s if truth else math.nan,
            frame.disturbance_nm if truth else math.nan,
        )
        return controller.step(meas, frame.t_s)

    return law


class TimedLaw:
    """``law`` timed: each call's compute time, ns, is :attr:`last_ns` after it.

    Examples
    --------
    >>> law = TimedLaw(lambda frame: 0.0)
    >>> law(None), law.last_ns >= 0
    (0.0, True)
    """

    __slots__ = ("last_ns", "law")

    def __init__(self, law: ControlLaw) -> None:
        self.law = law
        self.last_ns = 0

    def __call__(self, frame: MeasurementFrame) -> float:
        law = self.law
        t0 = time.perf_counter_ns()
        u = law(frame)
        self.last_ns = time.perf_counter_ns() - t0
        return u


def controller_node(
    port: Port,
    controller: Controller,
    *,
    clock: str = "lockstep",
    handshake_timeout_s: float | None = 2.0,
    on_step: Callable[[MeasurementFrame, float], None] | None = None,
    heartbeat_s: float = 0.1,
    supervisor_timeout_s: float | None = None,
    law: Callable[[MeasurementFrame], float] | None = None,
) -> NodeLoop:
    """The node loop of ``controller`` (its period is its context's).

    ``law``: what maps a measurement frame to a torque; default
    :func:`control_law` of ``controller`` (pass a wrapper of it, e.g. to time it).
    """
    config = ControllerConfig(
        period_s=controller.context.period_s,
        clock=clock,
        needs_truth=needs_truth(controller),
        handshake_timeout_s=handshake_timeout_s,
    )
    return NodeLoop(
        ControllerRole(port, law or control_law(controller), config, on_step),
        heartbeat_s=heartbeat_s,
        supervisor_timeout_s=supervisor_timeout_s,
    )


def open_controller_port(
    bus: str | Any,
    *,
    clock: str,
    link: LinkImpairments | None = None,
    paths: Sequence[str] = DEFAULT_PATHS,
    node_offset: int = 0,
    tap: Tap | None = None,
) -> Port:
    """A port for the controller: a bus from a config string (owned) or an open bus."""
    return open_port(
        "controller", bus, clock=clock, link=link, paths=paths, node_offset=node_offset, tap=tap
    )


def run_controller_node(
    bus: str,
    scenario: Scenario,
    *,
    clock: str = "lockstep",
    link: LinkImpairments | None = None,
    paths: Sequence[str] = DEFAULT_PATHS,
    node_offset: int = 0,
    on_step: Callable[[MeasurementFrame, float], None] | None = None,
    tap: Tap | None = None,
    handshake_timeout_s: float | None = 2.0,
) -> ControllerRole:
    """Open the bus, run the scenario's controller until the plant stops, close the bus."""
    from bench.session.build import build_controller

    controller = build_controller(scenario)
    port = open_controller_port(
        bus,
        clock=clock,
        link=scenario.link if link is None else link,
        paths=paths,
        node_offset=node_offset,
        tap=tap,
    )
    with port:
        loop = controller_node(
            port,
            controller,
            clock=clock,
            handshake_timeout_s=handshake_timeout_s,
            on_step=on_step,
        )
        role = loop.run()
    assert isinstance(role, ControllerRole)
    return role


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m bench.session.controller_node SCENARIO --bus SPEC [--controller NAME]``."""
    from bench.config import load_scenario

    parser = node_parser("bench.session.controller_node", __doc__)
    parser.add_argument("--controller", help="controller name (default: the scenario's)")
    args = parser.parse_args(argv)

    def run() -> None:
        scenario = load_scenario(args.scenario)
        if args.controller:
            scenario = scenario.with_controller(args.controller)
        run_controller_node(args.bus, scenario, clock=args.clock, node_offset=args.node_offset)

    return run_node_process("controller", run)


if __name__ == "__main__":
    sys.exit(main())
