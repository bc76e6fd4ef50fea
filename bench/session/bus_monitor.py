"""What the orchestrator of a HIL run sees on the bus: frames, faults, heartbeats, the step.

Every frame the orchestrator's port sees passes :meth:`BusMonitor.tap`: it is counted,
given the control step it belongs to (read off its sequence counter, or the latest step
seen), recorded raw and decoded, and its fault, if any, counted by kind (the first few
of each kind also go to ``/events``, source ``bus``, kind the fault's).  A frame the
codec refuses (length, range, CRC) is recorded raw only, never on ``/can/decoded/``.
The nodes' heartbeats give their states and their own fault counts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from bench.units import NS_PER_S
from drivers.faults import DISTURBANCE_KINDS, IGNORED_KINDS
from drivers.handshake import unwrap_step
from drivers.runtime import NodeState

#: Fault events recorded per kind before only counting.
EVENTS_PER_KIND = 20
#: The frames whose sequence counter is the plant's step.
_STEP_FRAMES = ("PLANT_MEAS", "PLANT_TRUTH")


class BusMonitor:
    """The bus as one run's orchestrator sees it.

    Parameters
    ----------
    period_ns : int
        Control period, ns.
    realtime : bool
        Realtime clock: a frame's step is estimated from the wall time since the start.
    on_event : callable
        ``(text, level=, source=, kind=, sim_ns=)``: a state change worth a ``/events`` entry.
    """

    def __init__(self, period_ns: int, realtime: bool, on_event: Callable[..., None]) -> None:
        self.period_ns = period_ns
        self.realtime = realtime
        self.on_event = on_event
        self.recorder: Any = None
        self.frames = 0
        self.fault_counts: dict[str, int] = {}
        self.states: dict[str, NodeState] = {}
        #: Each node's own fault count, from its latest heartbeat.
        self.node_faults: dict[str, int] = {}
        self.k = 0  # the latest step seen on the bus
        self.command_step: int | None = None  # the latest step a TORQUE_CMD answered
        self._started_ns: int | None = None
        self._fault_events: dict[str, int] = {}
        self._last_stats = (0, 0)

    def start(self, now_ns: int) -> None:
        """The run starts now (the realtime step estimate counts from here)."""
        self._started_ns = now_ns

    @property
    def sim_ns(self) -> int:
        """Simulation time of the latest step seen, ns."""
        return self.k * self.period_ns

    def step_of(self, frame: Any, now_ns: int) -> int:
        """The control step a frame belongs to (and the latest step seen moves on)."""
        if frame is None:
            return self.k
        name = frame.name
        if self.realtime and self._started_ns is not None:
            estimate = (now_ns - self._started_ns) / self.period_ns
        else:
            estimate = self.k + 1 if name in _STEP_FRAMES else self.k
        if name in _STEP_FRAMES:
            k = max(0, unwrap_step(frame.values["seq"], estimate))
            if k > self.k or name == "PLANT_MEAS":
                self.k = max(self.k, k)
            return k
        if name == "TORQUE_CMD":
            k = max(0, unwrap_step(frame.values["seq_echo"], estimate))
            self.command_step = max(k, self.command_step or 0)
            return k
        return self.k

    def tap(self, ev: Any) -> None:
        """One frame the port saw (a :class:`drivers.port.TapEvent`)."""
        frame = ev.frame
        fault = ev.fault
        self.frames += 1
        sim_ns = self.step_of(frame, ev.monotonic_ns) * self.period_ns
        rec = self.recorder
        if rec is not None:
            rec.frame(
                ev.message,
                sim_ns,
                recv_ns=ev.monotonic_ns,
                decoded=frame.values if frame is not None else None,
                # refused by the codec (length, range, CRC): not a frame of the contract
                rejected=frame is None and fault is not None and fault.kind in DISTURBANCE_KINDS,
            )
        if frame is not None and frame.name in ("HEARTBEAT_PLANT", "HEARTBEAT_CONTROLLER"):
            self._heartbeat(frame, sim_ns)
        if fault is not None and fault.kind not in IGNORED_KINDS:
            kind = fault.kind
            self.fault_counts[kind] = self.fault_counts.get(kind, 0) + 1
            seen = self._fault_events.get(kind, 0)
            if rec is not None and seen < EVENTS_PER_KIND:
                self._fault_events[kind] = seen + 1
                rec.event(
                    sim_ns,
                    str(fault),
                    level="warning",
                    source="bus",
                    kind=kind,
                    frame=fault.frame or "",
                    recv_ns=ev.monotonic_ns,
                )

    def _heartbeat(self, frame: Any, sim_ns: int) -> None:
        node = "plant" if frame.name == "HEARTBEAT_PLANT" else "controller"
        state = NodeState(frame.values["state"])
        if self.states.get(node) != state:
            self.states[node] = state
            self.on_event(
                f"{node} {state.name}",
                level="warning" if state == NodeState.FAULT else "info",
                source=node,
                kind="state",
                sim_ns=sim_ns,
            )
        self.node_faults[node] = frame.values["faults"]

    def faults_total(self) -> int:
        """Faults so far: the nodes' own (heartbeats) and those of the orchestrator's port."""
        return sum(self.node_faults.values()) + sum(self.fault_counts.values())

    def record_stats(self, now_ns: int, counters: Mapping[str, int]) -> None:
        """Record a bus statistics snapshot (``counters``: the plant's side-channel counts)."""
        rec = self.recorder
        if rec is None or rec.finished:
            return
        from bench.recording.records import BusStats

        last_ns, last_frames = self._last_stats
        span_s = (now_ns - last_ns) / NS_PER_S
        rate = (self.frames - last_frames) / span_s if last_ns else math.nan
        self._last_stats = (now_ns, self.frames)
        rec.bus_stats(
            self.sim_ns,
            BusStats(
                frames=self.frames,
                frames_per_s=rate,
                bus_load_pct=math.nan,
                faults_plant=self.node_faults.get("plant", 0),
                faults_controller=self.node_faults.get("controller", 0),
                dropped=counters.get("dropped", 0),
                overruns=counters.get("overruns", 0),
                watchdog_trips=counters.get("watchdog_trips", 0),
            ),
            recv_ns=now_ns,
        )
