"""An external controller (``--controller external[:NAME]``): what the bench owes it.

The bench's own controller node reads the reference off the scenario; a controller outside
the bench (an ECU, a PLC, a drive) gets it on the bus, as ``BENCH_SETPOINT`` samples the
orchestrator sends ahead of the plant, and gets a clean start and end: ``BENCH_CTRL``
START once it has said READY, STOP when the plant has run its steps (and a moment to leave
the bus before the bench closes it).  The contract, and an example ECU:
docs/howto/external-ecu.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from drivers.runtime import NodeState

if TYPE_CHECKING:
    from bench.config import Scenario

#: Simulated time between two set-point samples, s (every step at longer periods).
SETPOINT_INTERVAL_S = 0.1

#: How many samples the bench sends ahead of the plant's step: a lockstep plant does not
#: wait for the orchestrator, so the samples lead it by this much simulated time.
SETPOINT_LEAD_SAMPLES = 5


@dataclass(frozen=True)
class SetpointFeed:
    """The samples of the reference the bench sends an external controller.

    Parameters
    ----------
    scenario : bench.config.Scenario
        Its reference schedule and control period.
    steps : int
        Steps of the run (the last sample is at or before the last step).
    """

    scenario: Scenario
    steps: int

    @property
    def every(self) -> int:
        """Steps between two samples."""
        return max(1, round(SETPOINT_INTERVAL_S / self.scenario.control_period_s))

    def sample(self, step: int) -> tuple[float, float]:
        """The reference at ``step`` (rad/s) and its slope there (rad/s²)."""
        t_s = step * self.scenario.control_period_s
        ref = self.scenario.reference
        return ref.value(t_s), ref.derivative(t_s, 1)

    def due(self, sent: int, plant_step: int) -> range:
        """The sample steps to send now, given ``sent`` samples so far and the plant at
        ``plant_step``: every one up to ``SETPOINT_LEAD_SAMPLES`` samples ahead."""
        last = min(plant_step // self.every + SETPOINT_LEAD_SAMPLES, (self.steps - 1) // self.every)
        return range(sent * self.every, last * self.every + 1, self.every)


class ExternalPeer:
    """The orchestrator's dealings with an external controller.

    Parameters
    ----------
    scenario : bench.config.Scenario
        The run's scenario (already credited to the external controller).
    steps : int
        Steps of the run.
    """

    def __init__(self, scenario: Scenario, steps: int) -> None:
        self.label = scenario.controller_name
        self.feed = SetpointFeed(scenario, steps)
        self.sent = 0

    def send_setpoints(self, supervisor: Any, plant_step: int) -> int:
        """Send the samples now due (:meth:`SetpointFeed.due`); how many were sent."""
        due = self.feed.due(self.sent, plant_step)
        for step in due:
            supervisor.setpoint(step, *self.feed.sample(step))
        self.sent += len(due)
        return len(due)

    @staticmethod
    def ready(states: dict[str, NodeState]) -> bool:
        """Whether the external controller has said READY (or RUNNING) on the bus."""
        return states.get("controller") in (NodeState.READY, NodeState.RUNNING)

    @staticmethod
    def gone(states: dict[str, NodeState], bus_session: Any) -> bool:
        """Whether the controller has ended after STOP: its heartbeat says STOPPED (or
        FAULT, or it never sent one) and, on a relay this run started, its connection is
        closed (only the orchestrator's own is left)."""
        state = states.get("controller")
        if state not in (None, NodeState.STOPPED, NodeState.FAULT):
            return False
        stats = bus_session.relay_stats() if bus_session is not None else None
        return stats is None or stats.get("connected", 0) <= 1
