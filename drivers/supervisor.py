"""The orchestrator's side of the bus: watch the nodes' heartbeats, start and stop them.

``drillbench run`` opens its own bus next to the nodes' (every member of a bus sees
every frame, so this is also where recording taps in), waits until every node reports
READY, sends BENCH_CTRL START, and watches the heartbeats until the plant reports
STOPPED.  It sends HEARTBEAT_BENCH itself while it polls, so nodes started with a
``supervisor_timeout_s`` stop when it disappears.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from bench.errors import HandshakeTimeoutError
from bench.units import seconds_to_ns
from drivers.codec import DecodedFrame
from drivers.port import Port
from drivers.runtime import CLOCK_CODES, BenchCommand, NodeState

#: Heartbeat frame of each node.
HEARTBEATS = {
    "HEARTBEAT_PLANT": "plant",
    "HEARTBEAT_CONTROLLER": "controller",
    "HEARTBEAT_BENCH": "bench",
}


@dataclass
class NodeStatus:
    """The last heartbeat of one node."""

    state: NodeState
    step: int
    faults: int
    clock: str
    seen_ns: int


class Supervisor:
    """Heartbeat tracking and bench control on a port of the orchestrator.

    Parameters
    ----------
    port : Port
        A port without link impairments (the orchestrator's own bus).
    heartbeat_s : float
        Period of HEARTBEAT_BENCH, s.
    clock : str
        The run's clock (carried in HEARTBEAT_BENCH).
    on_frame : callable, optional
        Called with every good frame :meth:`poll` receives (recording).
    """

    def __init__(
        self,
        port: Port,
        *,
        heartbeat_s: float = 0.1,
        clock: str = "lockstep",
        on_frame: Callable[[DecodedFrame], None] | None = None,
    ) -> None:
        self.port = port
        self.clock = clock
        self.on_frame = on_frame
        self.nodes: dict[str, NodeStatus] = {}
        self.state = NodeState.READY
        self._hb_ns = seconds_to_ns(heartbeat_s)
        self._next_hb = 0
        self._alive = 0
        self._counter = 0
        self._counter_modulo = port.codec.spec("BENCH_CTRL").signals["counter"].raw_max + 1
        self._setpoint_counter = 0

    def poll(self, until_ns: int) -> DecodedFrame | None:
        """Receive one frame (or nothing by ``until_ns``), tracking heartbeats."""
        now = time.monotonic_ns()
        if now >= self._next_hb:
            self._heartbeat(now)
        frame = self.port.receive(min(until_ns, self._next_hb))
        if frame is None:
            return None
        node = HEARTBEATS.get(frame.name)
        if node is not None:
            v = frame.values
            self.nodes[node] = NodeStatus(
                NodeState(v["state"]),
                v["step"],
                v["faults"],
                "realtime" if v["clock"] == CLOCK_CODES["realtime"] else "lockstep",
                time.monotonic_ns(),
            )
        if self.on_frame is not None:
            self.on_frame(frame)
        return frame

    def drain(self, until_ns: int, max_frames: int = 1000, quiet_ns: int | None = None) -> int:
        """Read what is queued on the bus, until ``until_ns`` or ``max_frames`` frames,
        whichever comes first; returns the frames read.

        The bounded form of ``while poll(until) is not None``, which never ends while
        frames keep arriving (another sender flooding the bus): use it wherever the bus is
        emptied before the end of a run.  With ``quiet_ns`` it also ends once no frame has
        come for that long: a backlog is read to its last frame however slowly
        :attr:`on_frame` consumes it, without waiting for ``until_ns`` on a quiet bus.
        """
        n = 0
        while n < max_frames:
            now = time.monotonic_ns()
            if now >= until_ns:
                break
            wait = until_ns if quiet_ns is None else min(until_ns, now + quiet_ns)
            if self.poll(wait) is None:
                break
            n += 1
        return n

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Poll until ``predicate()`` holds; :class:`HandshakeTimeoutError` after ``timeout_s``."""
        deadline = time.monotonic_ns() + seconds_to_ns(timeout_s)
        while not predicate():
            now = time.monotonic_ns()
            if now >= deadline:
                seen = ", ".join(f"{n} {s.state.name}" for n, s in sorted(self.nodes.items()))
                raise HandshakeTimeoutError(
                    f"bench: {what} within {timeout_s:g} s (heartbeats seen: {seen or 'none'})"
                )
            self.poll(deadline)

    def wait_ready(
        self, nodes: Iterable[str] = ("plant", "controller"), timeout_s: float = 30.0
    ) -> None:
        """Wait until every node in ``nodes`` has sent a READY (or RUNNING) heartbeat."""
        names = tuple(nodes)
        ok = (NodeState.READY, NodeState.RUNNING)

        def ready() -> bool:
            return all(n in self.nodes and self.nodes[n].state in ok for n in names)

        self.wait_for(ready, timeout_s, f"no READY heartbeat from {' and '.join(names)}")

    def wait_stopped(self, node: str = "plant", timeout_s: float = 60.0) -> NodeStatus:
        """Wait until ``node`` reports STOPPED or FAULT; returns its last status."""
        done = (NodeState.STOPPED, NodeState.FAULT)
        self.wait_for(
            lambda: node in self.nodes and self.nodes[node].state in done,
            timeout_s,
            f"{node} did not stop",
        )
        return self.nodes[node]

    def command(self, command: BenchCommand) -> None:
        """Send one BENCH_CTRL frame."""
        self.port.send("BENCH_CTRL", {"command": int(command), "counter": self._counter})
        self._counter = (self._counter + 1) % self._counter_modulo

    def setpoint(self, step: int, omega_rad_s: float, slope_rad_s2: float) -> None:
        """One BENCH_SETPOINT: the reference speed at ``step`` and its slope.

        Parameters
        ----------
        step : int
            The control step the sample holds from (sent modulo the signal's range).
        omega_rad_s : float
            Reference speed at that step, rad/s.
        slope_rad_s2 : float
            Its time derivative, rad/s² (clamped to the signal's range: a controller only
            extrapolates with it to the next sample).
        """
        spec = self.port.codec.spec("BENCH_SETPOINT")
        slope = spec.signals["domega_ref"]
        counter = spec.signals["counter"].raw_max + 1
        values = {
            "omega_ref": omega_rad_s,
            "domega_ref": min(max(slope_rad_s2, slope.minimum), slope.maximum),
            "step": step % (spec.signals["step"].raw_max + 1),
            "counter": self._setpoint_counter,
        }
        self.port.send("BENCH_SETPOINT", values)
        self._setpoint_counter = (self._setpoint_counter + 1) % counter

    def start(self) -> None:
        """BENCH_CTRL START."""
        self.state = NodeState.RUNNING
        self.command(BenchCommand.START)

    def stop(self) -> None:
        """BENCH_CTRL STOP."""
        self.command(BenchCommand.STOP)
        self.state = NodeState.STOPPED
        self._heartbeat(time.monotonic_ns())

    def reset(self) -> None:
        """BENCH_CTRL RESET."""
        self.command(BenchCommand.RESET)

    def _heartbeat(self, now: int) -> None:
        self.port.send(
            "HEARTBEAT_BENCH",
            {
                "state": int(self.state),
                "alive": self._alive,
                "clock": CLOCK_CODES[self.clock],
                "faults": min(self.port.faults.total, 0xFFFF),
                "step": 0,
            },
        )
        self._alive = (self._alive + 1) % 16
        self._next_hb = now + self._hb_ns
