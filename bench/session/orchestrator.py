"""``drillbench run``: the HIL session — the nodes in their own processes on the bus, recorded.

The orchestrator (:class:`RunSession`) brings the bus up (:class:`drivers.bus.BusSession`:
``auto`` resolved, the loopback server started for ``remote``), opens its own member of
the bus, forks one child per node (:mod:`bench.session.node_child`: the plant emulator and the
controller, each opening its own python-can bus from the same config string), and then

* records every frame its port sees (raw and decoded; its own heartbeats and bench
  control too) and what the children send on their side channels (plant truth at the
  control rate, the string profile at ~10 Hz, the controller's internals, log records)
  into one :class:`~bench.recording.recorder.Recorder` (MCAP, optionally Rerun) — the MCAP writer
  lives here, never in a node's control loop;
* supervises: waits until every node is READY, sends BENCH_CTRL START, watches the
  heartbeats and the children, and tears everything down whatever happens: the plant's
  end, a child that fails (the others stopped, the error recorded, :class:`NodeCrashedError`),
  Ctrl-C or SIGTERM (:class:`Terminated`) — the MCAP file is always finalised and no
  child outlives the session (each also dies with the orchestrator, ``PR_SET_PDEATHSIG``).

The per-step table (:class:`~bench.result.RunResult`, the CSV and the metrics) is built
from the plant's exact floats, so a lockstep run over a bus reproduces
``simulate(scenario, wire=True)`` to float precision.  With one node only
(``nodes=("plant",)`` or ``("controller",)``) the other end is external: another machine,
a PLC, a drive, a controller nobody here wrote.

Lockstep time in the log is the simulation time; a frame's step is read off its
sequence counter (PLANT_MEAS, PLANT_TRUTH, TORQUE_CMD) or is the latest step seen.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import shlex
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from bench.errors import BenchError, ConfigError, NodeCrashedError, RunStalledError
from bench.forking import signals_held
from bench.result import RunResult
from bench.session.bus_monitor import BusMonitor
from bench.session.children import NodeChild, bus_fileno, fork_node
from bench.session.disturbance import DISTURBED, assess, describe
from bench.session.ecu import EcuProcess
from bench.session.external import ExternalPeer
from bench.session.node_child import FAULT_ENV, NODES, NodeJob
from bench.session.options import RunOptions, SessionResult
from bench.session.progress import Progress
from bench.session.table import StepTable, bus_summary
from bench.units import NS_PER_S, seconds_to_ns
from drivers.port import BusLostError
from drivers.runtime import NodeState

if TYPE_CHECKING:
    from bench.config import Scenario


logger = logging.getLogger(__name__)

#: How long the bus must stay quiet for the end-of-run drain to call it read, ns.
_QUIET_NS = 20_000_000


class RunSession:
    """One HIL run: the orchestrator, steppable (:meth:`start`, :meth:`poll`, :meth:`close`).

    Parameters
    ----------
    scenario : bench.config.Scenario
        The resolved scenario (controller, period, link impairments).
    options : RunOptions
        Bus, clock, nodes, recording.
    on_progress : callable, optional
        Called with a :class:`Progress` every ``progress_interval_s``.
    on_message : callable, optional
        Called with ``(level, text)`` for the nodes' warnings and notices.

    Examples
    --------
    >>> scenario = load_scenario("paper-a")
    >>> with RunSession(scenario, RunOptions(bus="remote")) as run:  # doctest: +SKIP
    ...     outcome = run.run()
    """

    def __init__(
        self,
        scenario: Scenario,
        options: RunOptions,
        *,
        on_progress: Callable[[Progress], None] | None = None,
        on_message: Callable[[int, str], None] | None = None,
    ) -> None:
        if options.external is not None:
            scenario = scenario.with_external(options.external)  # credited to it, no law here
        self.scenario = scenario
        self.options = options
        self.on_progress = on_progress
        self.on_message = on_message
        self.period_s = scenario.control_period_s
        self.period_ns = round(self.period_s * NS_PER_S)
        duration = scenario.duration_s if options.duration_s is None else options.duration_s
        self.steps = max(1, round(duration / self.period_s))
        self.realtime = options.clock == "realtime"
        self.children: dict[str, NodeChild] = {}
        self.recorder: Any = None
        self.supervisor: Any = None
        self.port: Any = None
        self.bus_session: Any = None
        self.status = "running"
        self.error: str | None = None
        self.table = StepTable(scenario, self.steps)
        self.log_warnings = 0
        self.monitor = BusMonitor(self.period_ns, self.realtime, self._event)
        self._started_ns: int | None = None
        self._ended_ns: int | None = None
        self._counters: dict[str, int] = {}  # the plant's side-channel counts
        self._rows_seen = 0  # rows received, and when they last grew (the stall check)
        self._rows_at_ns = 0
        self._next_stats = 0
        self._next_progress = 0
        self._closed = False
        self._stop_sent = False
        self._controller: Any = None  # built in start(), handed to the forked controller
        self._bus_lost = False
        self._profile_every = (
            max(1, round(1.0 / (options.profile_hz * self.period_s))) if options.profile_hz else 0
        )
        self.external = ExternalPeer(scenario, self.steps) if options.external else None
        self.ecu: EcuProcess | None = None  # the ECU the bench starts (options.ecu)

    # ------------------------------------------------------------------ set-up
    def start(self) -> None:
        """Bring the bus up, start the nodes, open the recording, wait for READY, START.

        Raises
        ------
        BusError
            The bus cannot be opened (exit 2; the message says why and how to fix it).
        NodeCrashedError
            A node failed while starting.
        HandshakeTimeoutError
            A node did not report READY within ``start_timeout_s``.
        """
        from drivers.bus import BusSession
        from drivers.codec import Codec
        from drivers.port import Port
        from drivers.supervisor import Supervisor

        opts = self.options
        if "controller" in opts.nodes:
            # a law that cannot be built for this string is bad input (exit 2), found
            # before any bus or child exists rather than as a crashed node
            from bench.session.build import build_controller

            self._controller = build_controller(self.scenario)
        # so is a link the nodes' ports would refuse (a quantisation finer than the wire)
        from drivers.link import Link

        Link(self.scenario.link, Codec(opts.node_offset))
        self.bus_session = BusSession(opts.bus)
        if not self.bus_session.spec.crosses_processes:
            chosen = "" if opts.bus != "auto" else f" ({self.bus_session.reason}: virtual)"
            raise ConfigError(
                f"--bus {opts.bus}{chosen}: python-can's virtual bus lives inside one process "
                f"and the run's nodes are processes; use --bus remote (or socketcan:vcan0)"
            )
        spec = str(self.bus_session.spec)
        self._message(logging.INFO, f"bus {spec} ({self.bus_session.reason})")
        # The orchestrator's member first: a bus that cannot be opened fails here, before
        # any child exists.
        bus = self.bus_session.open()
        self.port = Port(
            bus, Codec(opts.node_offset), node="bench", own_bus=True, tap=self.monitor.tap
        )
        self._fork_nodes(spec, bus_fileno(bus))
        if opts.record:
            self._open_recorder(spec)
        if opts.ecu is not None:
            self._start_ecu()
        self.supervisor = Supervisor(self.port, clock=opts.clock, on_frame=None)
        self._wait(
            lambda: all(
                self.monitor.states.get(n) in (NodeState.READY, NodeState.RUNNING)
                for n in self.children
            ),
            opts.start_timeout_s,
            f"no READY heartbeat from {' and '.join(self.children)}",
        )
        if self.external is not None:
            if self._plant_start() == "command":
                self._message(logging.INFO, f"waiting for {self.external.label} on {spec}")
                self._wait(
                    lambda: self.external.ready(self.monitor.states),
                    opts.start_timeout_s,
                    f"no READY heartbeat from the external controller ({self.external.label})",
                )
            self.external.send_setpoints(self.supervisor, 0)
        self._started_ns = time.monotonic_ns()
        self.monitor.start(self._started_ns)
        if self._plant_start() == "command":
            self.supervisor.start()
        pids = ", ".join(f"{n} pid {c.pid}" for n, c in self.children.items())
        self._event(f"run started: {pids} on {spec}, {opts.clock} clock")
        self._message(logging.INFO, f"running: {pids}")

    def _start_ecu(self) -> None:
        """Start the ECU on the bus now up (its output beside the log)."""
        assert self.options.ecu is not None and self.external is not None
        bus = self.bus_session.spec
        folder = self.recorder.out_dir if self.recorder is not None else None
        self.ecu = EcuProcess(self.options.ecu, self.external.label, bus.interface,
                              bus.channel or "", self.options.node_offset, folder)  # fmt: skip
        what = (
            f"{self.external.label}: ECU started, pid {self.ecu.pid}: {shlex.join(self.ecu.argv)}"
        )
        self._message(logging.INFO, what)
        self._event(what, source="ecu", kind="ecu")

    def _plant_start(self) -> str:
        if self.options.start is not None:
            return self.options.start
        both = set(self.options.nodes) == set(NODES)
        return "command" if both or self.options.external else "peer"

    def _fork_nodes(self, spec: str, bus_fd: int | None) -> None:
        import importlib

        # Imported once here, before the fork: the children start with them (under
        # emulation in CI each import costs seconds); the controller's own module came
        # with the controller built in start().
        for module in (
            "bench.session.plant_node",
            "bench.session.controller_node",
            "drivers.handshake",
            "drivers.controller_role",
        ):
            importlib.import_module(module)
        opts = self.options
        fault = os.environ.get(FAULT_ENV) or None
        inherited = [fd for fd in (bus_fd,) if fd is not None]
        for node in opts.nodes:
            job = NodeJob(
                node=node,
                bus=spec,
                scenario=self.scenario,
                clock=opts.clock,
                link=self.scenario.link,
                steps=self.steps,
                start=self._plant_start(),
                watchdog_s=opts.watchdog_s,
                handshake_timeout_s=opts.handshake_timeout_s,
                supervisor_timeout_s=opts.supervisor_timeout_s,
                profile_every=self._profile_every if opts.record else 0,
                realtime_priority=opts.realtime_priority,
                node_offset=opts.node_offset,
                fault=fault,
                controller=self._controller if node == "controller" else None,
            )
            child = fork_node(job, tuple(inherited))
            inherited.append(child.channel.fileno())
            self.children[node] = child

    def _open_recorder(self, spec: str) -> None:
        from bench.recording.recorder import Recorder
        from bench.recording.runinfo import RunInfo, default_run_dir

        opts = self.options
        sc = self.scenario
        out = opts.out_dir or default_run_dir(sc.name, sc.controller_name)
        info = RunInfo.from_scenario(
            sc,
            clock=opts.clock,  # type: ignore[arg-type]
            bus=spec,
            node_offset=opts.node_offset,
            command=opts.command,
            extra={
                "nodes": list(opts.nodes),
                "requested_bus": opts.bus,
                "bus_reason": self.bus_session.reason,
                "steps": self.steps,
                "pids": {n: c.pid for n, c in self.children.items()},
                "plant_start": self._plant_start(),
            },
        )
        self.recorder = Recorder(out, info, rerun=opts.rerun)  # type: ignore[arg-type]
        self.table.recorder = self.monitor.recorder = self.recorder
        url = getattr(self.recorder.rerun, "viewer_url", None)
        if url:
            self._message(logging.INFO, f"Rerun web viewer (127.0.0.1 only): {url}")

    # ------------------------------------------------------------------ the loop
    def run(self) -> SessionResult:
        """Start (unless started), run to the end, finish the log; the outcome.

        Raises
        ------
        NodeCrashedError
            A node failed (after the others were stopped and the log finalised).
        KeyboardInterrupt, Terminated
            Ctrl-C or SIGTERM (after the same clean-up).
        """
        try:
            if self.supervisor is None:
                self.start()
            while self.poll():
                pass
            return self.finish()
        except BaseException as err:
            self._abort(err)
            raise

    def poll(self, slice_s: float = 0.005) -> bool:
        """Handle what came in during at most ``slice_s`` of wall time; False at the end."""
        self._pump(slice_s)
        if self.external is not None and not self._stop_sent and not self._bus_lost:
            self.external.send_setpoints(self.supervisor, self.monitor.k)
        now = time.monotonic_ns()
        plant = self.children.get("plant")
        if plant is not None and not plant.alive and plant.done is not None:
            # The plant finished its steps: the others get end_timeout_s to follow.
            if self._ended_ns is None:
                self._ended_ns = now
            elif now - self._ended_ns > self.options.end_timeout_s * NS_PER_S:
                self._stop_children("the plant ended but the controller did not stop")
        failed = [c for c in self.children.values() if c.failure() is not None]
        if failed:
            first = failed[0]
            self.error = first.failure()
            self._event(self.error or "", level="error", source=first.node, kind="crash")
            self._stop_children(self.error or "")
            raise NodeCrashedError(self._crash_message(first))
        if self.ecu is not None and not self._stop_sent:
            self.ecu.check_alive()
        self._check_stall(now)
        if now >= self._next_progress:
            self._next_progress = now + round(self.options.progress_interval_s * NS_PER_S)
            self._progress(now)
        if now >= self._next_stats:
            self._next_stats = now + round(self.options.stats_interval_s * NS_PER_S)
            self._bus_stats(now)
        return any(c.alive or not c.channel.eof for c in self.children.values())

    def _check_stall(self, now_ns: int) -> None:
        """End a run whose plant is alive but has not stepped for the handshake timeout.

        The nodes' own timeouts catch a peer that stops answering; this catches nodes that
        cannot even notice (blocked in a send to a bus that no longer reads).
        """
        plant = self.children.get("plant")
        if plant is None or not plant.alive or plant.done is not None or self._started_ns is None:
            return
        if self._plant_start() != "command" and not self.table.plant_rows:
            return  # the plant waits for an external peer: no step is due yet
        rows = self.table.plant_rows + self.table.controller_rows
        if rows != self._rows_seen:
            self._rows_seen, self._rows_at_ns = rows, now_ns
            return
        quiet_s = (now_ns - max(self._rows_at_ns, self._started_ns)) / NS_PER_S
        if quiet_s <= self.options.handshake_timeout_s:
            return
        k, answered = self.monitor.k, self.monitor.command_step
        if answered is not None and answered >= k:
            waited = (
                f"the plant sent step {k} and the controller's TORQUE_CMD for it is on the "
                f"bus, but the plant does not step on"
            )
        else:
            waited = f"the plant sent step {k} and waits for the controller's TORQUE_CMD"
        why = (
            f"bench: no control step for {quiet_s:.1f} s (handshake timeout "
            f"{self.options.handshake_timeout_s:g} s) with every node alive: {waited}; "
            f"last heartbeats: {self._heartbeats()}"
        )
        self.error = why
        self._event(why, level="error", kind="stall")
        self._stop_children(why)
        raise RunStalledError(why)

    def _heartbeats(self) -> str:
        return ", ".join(f"{n} {s.name}" for n, s in sorted(self.monitor.states.items())) or "none"

    def _crash_message(self, child: NodeChild) -> str:
        step = self._last_step(child.node)
        where = f" at step {step}" if step is not None else ""
        if child.error is not None:
            e = child.error
            return f"{child.node} node failed{where}: {e['type']}: {e['message']}"
        return (child.failure() or f"{child.node} node failed") + where

    def _last_step(self, node: str) -> int | None:
        done = self.table.done
        if done:
            return done
        return self.monitor.k if self._started_ns is not None else None

    def _pump(self, slice_s: float) -> None:
        """Bus frames for up to ``slice_s``, then every side channel, then the children."""
        deadline = time.monotonic_ns() + round(slice_s * NS_PER_S)
        sup = self.supervisor
        # Lockstep: the frames that wait are read in one go per slice, and the slice's rest
        # is spent waiting on the side channels, not the bus: a frame then wakes no one,
        # and the ping-pong of the nodes does not pay for waking the recorder at each hop
        # (docs/performance.md).  Realtime reads each frame as it comes: its receive time
        # is the log's time.
        batched = self.options.clock == "lockstep"
        readers = [c.channel for c in self.children.values() if not c.channel.eof]
        if sup is not None and not self._bus_lost:
            try:
                until = time.monotonic_ns() if batched else deadline
                while sup.poll(until) is not None:
                    if time.monotonic_ns() >= deadline:
                        break
            except BusLostError:
                # With every node of ours finished, a bus that goes away is the end of an
                # external peer's session (its relay closed): nothing is lost.
                if not all(c.done is not None for c in self.children.values()):
                    raise
                self._bus_lost = True
        else:
            batched = True
        if batched:
            left_s = max(0.0, (deadline - time.monotonic_ns()) / NS_PER_S)
            if readers:
                select.select(readers, [], [], left_s)
            else:
                time.sleep(left_s)
        if readers:
            ready, _, _ = select.select(readers, [], [], 0)
            for child in self.children.values():
                if child.channel in ready:
                    for message in child.channel.read():
                        self._on_side(child, message)
        for child in self.children.values():
            if child.alive and child.reap():
                # Whatever it wrote before exiting is still in the pipe.
                for message in child.channel.read():
                    self._on_side(child, message)
        if self.recorder is not None:
            self.recorder.poll()

    def _wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        from bench.errors import HandshakeTimeoutError

        deadline = time.monotonic() + timeout_s
        while not predicate():
            failed = [c for c in self.children.values() if c.failure() is not None]
            if failed:
                raise NodeCrashedError(self._crash_message(failed[0]))
            if self.ecu is not None:
                self.ecu.check_alive()
            if time.monotonic() >= deadline:
                seen = ", ".join(f"{n} {s.name}" for n, s in sorted(self.monitor.states.items()))
                raise HandshakeTimeoutError(
                    f"bench: {what} within {timeout_s:g} s (heartbeats seen: {seen or 'none'})"
                )
            self._pump(0.01)

    # ------------------------------------------------------------------ side channel
    def _on_side(self, child: NodeChild, message: tuple) -> None:
        kind = message[0]
        if kind == "plant":
            rows, counters = message[1], message[2]
            for row in rows:
                self.table.plant(row)
            self._counters.update(counters)
        elif kind == "plant_end":
            self.table.plant_end(message[1], message[2])
        elif kind == "controller":
            names, rows = message[1], message[2]
            for row, values in rows:
                self.table.controller(row, dict(zip(names, values, strict=True)))
        elif kind == "profile":
            self.table.profile(message[1])
        elif kind == "log":
            _, level, name, text = message
            self._on_log(child, level, name, text)
        elif kind == "hello":
            child.hello = True
            child.notice = message[3]
            if child.notice:
                self._message(logging.INFO, f"{child.node} node: {child.notice}")
                self._event(f"{child.node}: {child.notice}", source=child.node, kind="priority")
        elif kind == "done":
            child.done = message[1]
        elif kind == "error":
            child.error = message[1]

    def _on_log(self, child: NodeChild, level: int, name: str, text: str) -> None:
        if level >= logging.WARNING:
            self.log_warnings += 1
            self._message(level, f"{child.node} node: {text}")
        if self.recorder is not None and level >= logging.INFO:
            self._event(
                text,
                level=logging.getLevelName(level).lower(),
                source=child.node,
                kind="log",
            )

    # ------------------------------------------------------------------ reporting
    def _message(self, level: int, text: str) -> None:
        if self.on_message is not None:
            self.on_message(level, text)
        else:
            logger.log(level, "%s", text)

    def _event(
        self,
        text: str,
        *,
        level: str = "info",
        source: str = "bench",
        kind: str = "",
        sim_ns: int | None = None,
    ) -> None:
        rec = self.recorder
        if rec is None or rec.finished:
            return
        rec.event(self.monitor.sim_ns if sim_ns is None else sim_ns, text, level=level,
                  source=source, kind=kind)  # fmt: skip

    def _progress(self, now_ns: int) -> None:
        if self.on_progress is None or self._started_ns is None:
            return
        wall = (now_ns - self._started_ns) / NS_PER_S
        p = self.table.progress(wall, self.monitor.frames, self.monitor.faults_total())
        if p is not None:
            self.on_progress(p)

    def _bus_stats(self, now_ns: int) -> None:
        self.monitor.record_stats(now_ns, self._counters)

    # ------------------------------------------------------------------ the end
    def result(self) -> RunResult:
        """The per-step table so far (from the plant's rows; the controller's without them)."""
        completed = self.status == "completed" and all(
            c.done is not None for c in self.children.values()
        )
        if "plant" in self.children:  # a plant told to STOP early is done, not complete
            completed = completed and self.table.plant_rows >= self.steps
        return self.table.result(completed)

    def _metrics(self, result: RunResult) -> dict[str, Any]:
        from bench.session.metrics import compute_metrics

        metrics = compute_metrics(result, self.scenario.reference, self.scenario.torque_limit_nm)
        c = self._counters
        faults: dict[str, dict[str, int]] = {"bench": dict(self.monitor.fault_counts)}
        for node, child in self.children.items():
            if child.done is not None:
                faults[node] = dict(child.done.get("faults", {}))
        metrics["bus"] = bus_summary(
            bus=str(self.bus_session.spec) if self.bus_session else self.options.bus,
            clock=self.options.clock,
            frames=self.monitor.frames,
            faults=faults,
            fault_totals=self.monitor.node_faults,
            dropped=c.get("dropped", 0),
            retries=c.get("retries", 0),
            log_warnings=self.log_warnings,
        )
        relay = self.bus_session.relay_stats() if self.bus_session is not None else None
        peer_bench = set(self.options.nodes) != set(NODES)  # the peer's own bench, maybe
        metrics["disturbances"] = assess(faults, relay, peer_bench=peer_bench)
        plant = self.children.get("plant")
        if self.realtime and plant is not None and plant.done and "schedule" in plant.done:
            s = plant.done["schedule"]
            metrics["realtime"] = {
                "period_s": plant.done.get("period_s", self.period_s),
                "ticks": int(s["ticks"]),
                "overruns": int(s["overruns"]),
                "jitter_p50_us": s["lateness_p50_us"],
                "jitter_p99_us": s["lateness_p99_us"],
                "jitter_max_us": s["lateness_max_us"],
                "watchdog_trips": plant.done.get("watchdog_trips", 0),
                "plant_cpu_s": plant.done.get("cpu_s", math.nan),
                "plant_wall_s": plant.done.get("wall_s", math.nan),
                "priority": plant.notice,
            }
            controller = self.children.get("controller")
            if controller is not None and controller.done:
                # behind the plant, the controller answers only its newest measurement
                metrics["realtime"]["commands_sent"] = controller.done.get("commands_sent", 0)
                metrics["realtime"]["measurements_superseded"] = controller.done.get(
                    "measurements_superseded", 0
                )
        return metrics

    def finish(self) -> SessionResult:
        """After the loop: collect, write the metrics into the log, finalise it, clean up."""
        self.status = "completed"
        self._pump(0.0)
        self._end_external()
        if self.ecu is not None:
            self.ecu.finish()  # raises if it failed: the run is an error (the log says why)
            self._event(f"{self.external.label}: ECU exited with status 0", source="ecu",
                        kind="ecu")  # fmt: skip
        self._drain_bus()
        self.table.flush()
        result = self.result()
        metrics = self._metrics(result)
        if self.recorder is not None:
            rt = metrics.get("realtime")
            if rt is not None:
                shown = [
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rt.items()
                ]
                self._event(
                    "realtime schedule: " + ", ".join(shown),
                    source="plant",
                    kind="realtime",
                )
        found = metrics["disturbances"]
        if found:  # whether or not the run reached its end (a foreign STOP ends it early)
            self.status = DISTURBED
            self._event(f"run disturbed: {describe(found)}", level="error", kind=DISTURBED)
        metrics["status"] = self.status if found or result.completed else "incomplete"
        if self.recorder is not None:
            self._bus_stats(time.monotonic_ns())
            self.recorder.finish(metrics, status=metrics["status"])
        outcome = self._outcome(result, metrics)
        self.close()
        return outcome

    def _outcome(self, result: RunResult, metrics: dict[str, Any]) -> SessionResult:
        rec = self.recorder
        wall = (time.monotonic_ns() - (self._started_ns or time.monotonic_ns())) / NS_PER_S
        faults: dict[str, dict[str, int]] = {"bench": dict(self.monitor.fault_counts)}
        for node, child in self.children.items():
            if child.done is not None:
                faults[node] = dict(child.done.get("faults", {}))
        return SessionResult(
            result=result,
            metrics=metrics,
            status=self.status,
            out_dir=rec.out_dir if rec is not None else None,
            mcap_path=rec.mcap_path if rec is not None else None,
            rrd_path=rec.rrd_path if rec is not None else None,
            bus=str(self.bus_session.spec) if self.bus_session else self.options.bus,
            bus_reason=self.bus_session.reason if self.bus_session else "",
            frames=self.monitor.frames,
            faults=faults,
            summaries={n: c.done or c.error or {} for n, c in self.children.items()},
            notices=[f"{n}: {c.notice}" for n, c in self.children.items() if c.notice],
            wall_s=wall,
            disturbances=metrics.get("disturbances", {}),
        )

    def _end_external(self) -> None:
        """BENCH_CTRL STOP to an external controller, and until ``end_timeout_s`` for it to
        stop and leave the bus (so a relay's client sees a clean close, not 1006)."""
        if self.external is None or self._stop_sent or self._bus_lost or self.supervisor is None:
            return
        self._stop_sent = True
        with contextlib.suppress(BenchError):
            self.supervisor.stop()
        deadline = time.monotonic() + self.options.end_timeout_s
        while not self.external.gone(self.monitor.states, self.bus_session):
            if time.monotonic() >= deadline:
                self._event(f"{self.external.label} did not leave the bus after STOP",
                            level="warning", source="bench", kind="end")  # fmt: skip
                break
            try:
                self._pump(0.02)
            except BenchError:
                break

    def _drain_bus(self) -> None:
        """Read what is still queued on the orchestrator's bus, to the last frame: the
        nodes' last heartbeats, and what the bench has not read yet of a run that ended
        early (a foreign STOP behind a backlog under load is a disturbance still to see)."""
        if self.supervisor is None or self._bus_lost:
            return
        # Until the bus has been quiet for a moment; bounded by time and count, since a bus
        # flooded by someone else never runs dry (a backlog under emulation: ~1 ms a frame).
        deadline = time.monotonic_ns() + seconds_to_ns(min(self.options.end_timeout_s, 5.0))
        with contextlib.suppress(BenchError):
            self.supervisor.drain(deadline, max_frames=200_000, quiet_ns=_QUIET_NS)

    def _stop_children(self, why: str) -> None:
        """BENCH_CTRL STOP, then SIGTERM, then SIGKILL, each after a bounded wait."""
        alive = [c for c in self.children.values() if c.alive]
        if not alive:
            return
        if not self._stop_sent and self.supervisor is not None:
            self._stop_sent = True
            logger.info("bench: stopping the nodes: %s", why)
            with contextlib.suppress(BenchError):
                self.supervisor.stop()
        deadline = time.monotonic() + min(self.options.end_timeout_s, 5.0)
        while any(c.alive for c in alive) and time.monotonic() < deadline:
            try:
                self._pump(0.01)
            except BenchError:
                time.sleep(0.01)
        for sig, wait_s in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 5.0)):
            left = [c for c in alive if not c.reap()]
            if not left:
                break
            for c in left:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(c.pid, sig)
            for c in left:
                c.wait(wait_s)
        for child in alive:
            with contextlib.suppress(Exception):
                for message in child.channel.read():
                    self._on_side(child, message)

    def _abort(self, err: BaseException) -> None:
        """Stop everything after ``err``; finalise the log with it recorded."""
        self.status = "interrupted" if isinstance(err, KeyboardInterrupt) else "error"
        with signals_held():
            try:
                self._stop_children(f"{type(err).__name__}: {err}")
                if self.external is not None and not self._stop_sent and self.supervisor:
                    self._stop_sent = True  # the external controller ends too
                    with contextlib.suppress(BenchError):
                        self.supervisor.stop()
                if self.ecu is not None:  # a moment for it to take the STOP, then killed
                    self.ecu.stop(min(self.options.end_timeout_s, 2.0))
                    self._event(f"{self.external.label}: ECU ended: {self.ecu.failure('')}",
                                level="warning", source="ecu", kind="ecu")  # fmt: skip
            finally:
                try:
                    rec = self.recorder
                    if rec is not None and not rec.finished:
                        self.table.flush()
                        result = self.result()
                        metrics = self._metrics(result) if len(result) else None
                        if metrics is not None:
                            metrics["status"] = self.status
                        rec.finish(metrics, status=self.status, error=err)
                finally:
                    self.close()

    def close(self) -> None:
        """Release everything: children (killed if still alive), the log, the bus."""
        if self._closed:
            return
        self._closed = True
        with signals_held():
            for child in self.children.values():
                if not child.reap():
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(child.pid, signal.SIGKILL)
                    child.reap(block=True)
                child.channel.close()
            if self.ecu is not None:
                self.ecu.close()
            try:
                if self.recorder is not None:
                    self.recorder.close()
            finally:
                try:
                    if self.port is not None:
                        self.port.close()
                finally:
                    if self.bus_session is not None:
                        self.bus_session.close()

    def __enter__(self) -> RunSession:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is not None and not self._closed:
            self._abort(exc)
        self.close()


def run_scenario(
    scenario: Scenario,
    options: RunOptions,
    *,
    on_progress: Callable[[Progress], None] | None = None,
    on_message: Callable[[int, str], None] | None = None,
) -> SessionResult:
    """Run ``scenario`` as a HIL session (see :class:`RunSession`); the outcome."""
    with RunSession(scenario, options, on_progress=on_progress, on_message=on_message) as session:
        return session.run()
