"""One node of ``drillbench run`` in its own process: the plant or the controller.

The orchestrator (:mod:`bench.session.orchestrator`) forks one child per node; each child
opens its own python-can bus from the run's config string, runs the node through the
drivers' node loop (:func:`bench.session.plant_node.plant_node`,
:func:`bench.session.controller_node.controller_node`) and reports on the side channel
(:mod:`bench.session.side_channel`) what the bus does not carry:

``("hello", node, pid, notice)``
    once, before the bus is opened (``notice``: the realtime priority obtained, or why not);
``("plant", rows, counters)``
    batches of :class:`~bench.session.rows.PlantRow` (exact floats, monotonic ns), with
    the running ``counters`` (overruns, watchdog trips, retries, link drops);
``("profile", profile)``
    the string profile at t_k (:class:`~bench.session.rows.Profile`), about
    ``profile_hz`` times per simulated second;
``("controller", names, rows)``
    batches of ``(ControllerRow, internals)``, the internals' values named by ``names``;
``("log", level, logger, text)``
    the node's log records (WARNING and above, INFO for its own lines);
``("done", summary)`` or ``("error", summary)``
    last: counters, realtime schedule statistics, or the error on one line.

Forked, the child inherits the scenario objects (no re-import, no pickling: under
emulation in CI, Python's start-up costs tens of seconds), ignores SIGINT (the
orchestrator stops it: a terminal's Ctrl-C reaches the whole process group) and asks the
kernel to kill it if the orchestrator dies (``PR_SET_PDEATHSIG``), so no node outlives it.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench.errors import BenchError, ConfigError
from bench.session.rows import controller_row, plant_row, profile_of
from bench.session.side_channel import SideChannelWriter
from bench.units import NS_PER_S, seconds_to_ns
from drivers.impairments import LinkImpairments
from drivers.runtime import describe_loop

if TYPE_CHECKING:
    from bench.config import Scenario

logger = logging.getLogger(__name__)

NODES = ("plant", "controller")
START_MODES = ("command", "peer", "now")

#: Test hook (and only that): ``NODE:STEP[:KIND]`` makes that node fail at that step, e.g.
#: ``controller:50`` (an exception) or ``all:50:stall`` (both nodes stop, alive and silent).
FAULT_ENV = "DRILLBENCH_INJECT_FAULT"

_PR_SET_PDEATHSIG = 1


class InjectedFaultError(RuntimeError):
    """The failure asked for by :data:`FAULT_ENV` (tests only)."""


@dataclass(frozen=True)
class NodeJob:
    """What one node child runs.

    Parameters
    ----------
    node : {"plant", "controller"}
        Which node.
    bus : str
        The bus config string every member opens (``str(BusSession.spec)``).
    scenario : bench.config.Scenario
        The resolved scenario (controller, period, duration).
    clock : {"lockstep", "realtime"}
        Which clock.
    link : LinkImpairments
        The link; the plant's port applies the command path, the controller's the
        measurement path.
    steps : int
        Control steps the plant runs.
    start : {"command", "peer", "now"}
        When the plant starts: BENCH_CTRL START, the controller's first heartbeat, at once.
    watchdog_s : float
        Realtime: the plant zeroes the torque after this long without a command, s.
    handshake_timeout_s : float
        Lockstep: give up on a step after this long, s.
    supervisor_timeout_s : float, optional
        Stop when the orchestrator's heartbeat stays away this long, s.
    profile_every : int
        Steps between two string profiles (0: none).
    batch_steps : int
        Steps per side-channel batch (fewer when ``batch_s`` of wall time passed).
    batch_s : float
        Longest wall time a step waits in a batch, s.
    realtime_priority : bool
        Ask for SCHED_FIFO (realtime clock only).
    node_offset : int
        Bench number (frame ids).
    fault : str, optional
        ``NODE:STEP`` of :data:`FAULT_ENV` (tests only).
    controller : Controller, optional
        The controller node's law, already built (by the orchestrator, which validates it
        before any bus exists); None: the child builds it from ``scenario``. The job is
        only handed to forked children, never pickled.
    """

    node: str
    bus: str
    scenario: Scenario
    clock: str = "lockstep"
    link: LinkImpairments = field(default_factory=LinkImpairments)
    steps: int = 1
    start: str = "command"
    watchdog_s: float = 0.1
    handshake_timeout_s: float = 10.0
    supervisor_timeout_s: float | None = 10.0
    profile_every: int = 10
    batch_steps: int = 10
    batch_s: float = 0.05
    realtime_priority: bool = True
    node_offset: int = 0
    fault: str | None = None
    controller: Any = None

    def __post_init__(self) -> None:
        if self.node not in NODES:
            raise ConfigError(f"node must be one of {', '.join(NODES)}, got {self.node!r}")
        if self.start not in START_MODES:
            raise ConfigError(f"start must be one of {', '.join(START_MODES)}, got {self.start!r}")


@dataclass(frozen=True)
class InjectedFault:
    """Where and how a node fails on purpose (:data:`FAULT_ENV`, tests only)."""

    step: int
    kind: str  # "raise": an exception; "stall": the node stops, alive, without a word

    def at(self, k: int, job: NodeJob) -> None:
        """Fail now if step ``k`` is due."""
        if k < self.step:
            return
        if self.kind == "stall":
            # silent on the bus; the line on stderr tells a test the stall has begun
            logger.warning("%s: injected stall at step %d", job.node, k)
            while True:  # as a node blocked in a send to a dead relay: only a kill ends it
                time.sleep(3600)
        raise InjectedFaultError(f"injected fault at step {k} ({FAULT_ENV}={job.fault})")


def _fault_step(job: NodeJob) -> InjectedFault | None:
    """This node's :data:`FAULT_ENV` fault, or None (``NODE:STEP[:KIND]``, NODE ``plant``,
    ``controller`` or ``all``, KIND ``raise`` (default) or ``stall``)."""
    if not job.fault:
        return None
    node, _, rest = job.fault.partition(":")
    step, _, kind = rest.partition(":")
    if node.strip() not in (job.node, "all"):
        return None
    try:
        fault = InjectedFault(int(step), kind or "raise")
    except ValueError:
        fault = None
    if fault is None or fault.kind not in ("raise", "stall"):
        raise ConfigError(
            f"{FAULT_ENV}={job.fault!r}: expected NODE:STEP[:raise|stall], e.g. controller:50"
        ) from None
    return fault


class _Batcher:
    """Collects rows and sends them in batches (by count, or by wall time)."""

    def __init__(self, writer: SideChannelWriter, job: NodeJob) -> None:
        self.writer = writer
        self.rows: list[tuple] = []
        self.every = max(1, job.batch_steps)
        self.max_wait_ns = seconds_to_ns(job.batch_s)
        self.first_ns = 0

    def add(self, row: tuple) -> bool:
        """Append a row; True when the batch is due."""
        if not self.rows:
            self.first_ns = time.monotonic_ns()
        self.rows.append(row)
        return (
            len(self.rows) >= self.every or time.monotonic_ns() - self.first_ns >= self.max_wait_ns
        )

    def take(self) -> list[tuple]:
        rows, self.rows = self.rows, []
        return rows


class _SideChannelLog(logging.Handler):
    """Forwards the child's log records to the orchestrator."""

    def __init__(self, writer: SideChannelWriter) -> None:
        super().__init__(logging.INFO)
        self.writer = writer

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.writer.send(("log", record.levelno, record.name, record.getMessage()))
        except Exception:  # the orchestrator is gone: nobody to tell
            self.handleError(record)


def _plant_loop(job: NodeJob, writer: SideChannelWriter, fault_at: InjectedFault | None) -> Any:
    from bench.session.build import build_plant
    from bench.session.plant_node import config_from_scenario, open_plant_port
    from bench.session.plant_node import plant_node as make_plant_node

    scenario = job.scenario
    plant = build_plant(scenario)
    cfg = config_from_scenario(
        scenario,
        job.clock,
        steps=job.steps,
        start=job.start,
        watchdog_s=job.watchdog_s,
        handshake_timeout_s=job.handshake_timeout_s,
    )
    port = open_plant_port(job.bus, clock=job.clock, link=job.link, node_offset=job.node_offset)
    batch = _Batcher(writer, job)
    every = job.profile_every
    holder: dict[str, Any] = {}

    def counters() -> dict[str, int]:
        role = holder["loop"].role
        schedule = getattr(role, "schedule", None)
        link = port.link.stats() if port.link is not None else {}
        return {
            "overruns": schedule.overruns if schedule is not None else 0,
            "watchdog_trips": getattr(role, "watchdog_trips", 0),
            "retries": getattr(role, "retries", 0),
            "dropped": sum(s["dropped"] for s in link.values()),
            "faults_total": port.faults.total,
        }

    def on_step(r: Any) -> None:
        k = r.step
        if fault_at is not None:
            fault_at.at(k, job)
        if every and k % every == 0:
            # still at t_k: the role steps the plant after this call
            writer.send(("profile", profile_of(plant, k)))
        if batch.add(plant_row(r)):
            writer.send(("plant", batch.take(), counters()))

    loop = make_plant_node(
        port, plant, cfg, on_step=on_step, supervisor_timeout_s=job.supervisor_timeout_s
    )
    started_ns = time.monotonic_ns()
    holder["loop"] = loop
    with port:
        try:
            role = loop.run()
        finally:
            if batch.rows:
                writer.send(("plant", batch.take(), counters()))
            last = loop.role
            if last.output is not None:
                # its last output: the torque it applied over its last step
                writer.send(("plant_end", last.k, last.output.tau_motor_nm))
    schedule = getattr(role, "schedule", None)
    summary = {
        **describe_loop(loop),
        "steps": role.k,
        "commands_accepted": role.commands_accepted,
        "link": port.link.stats() if port.link is not None else {},
        **counters(),
    }
    if schedule is not None:
        summary["schedule"] = schedule.stats()
        summary["period_s"] = cfg.period_s
    # CPU against wall time shows the realtime loop sleeps (no busy-wait on a shared core).
    summary["cpu_s"] = time.process_time()
    summary["wall_s"] = (time.monotonic_ns() - started_ns) / NS_PER_S
    return summary


def _controller_loop(
    job: NodeJob, writer: SideChannelWriter, fault_at: InjectedFault | None
) -> Any:
    from bench.session.build import build_controller
    from bench.session.controller_node import (
        TimedLaw,
        control_law,
        controller_node,
        open_controller_port,
    )

    controller = job.controller if job.controller is not None else build_controller(job.scenario)
    port = open_controller_port(
        job.bus, clock=job.clock, link=job.link, node_offset=job.node_offset
    )
    batch = _Batcher(writer, job)
    names: tuple[str, ...] | None = None
    law = TimedLaw(control_law(controller))

    def on_step(m: Any, torque: float) -> None:
        nonlocal names
        k = m.step
        if fault_at is not None:
            fault_at.at(k, job)
        terms = controller.internals()
        if names is None:
            names = tuple(terms)
        values = tuple(float(terms.get(n, math.nan)) for n in names)
        if batch.add((controller_row(m, torque, law.last_ns), values)):
            writer.send(("controller", names, batch.take()))

    loop = controller_node(
        port,
        controller,
        clock=job.clock,
        handshake_timeout_s=job.handshake_timeout_s,
        on_step=on_step,
        supervisor_timeout_s=job.supervisor_timeout_s,
        law=law,
    )
    with port:
        try:
            role = loop.run()
        finally:
            if batch.rows:
                writer.send(("controller", names or (), batch.take()))
    return {
        **describe_loop(loop),
        "steps": role.k if role.k is not None else 0,
        "commands_sent": role.commands_sent,
        "retries_answered": role.retries_answered,
        "missing_truth": role.missing_truth,
        "measurements_superseded": role.superseded,
        "link": port.link.stats() if port.link is not None else {},
    }


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def run_node(job: NodeJob, writer: SideChannelWriter) -> int:
    """Run one node to its end, reporting on ``writer``; returns the exit status.

    Never raises: an error is reported as ``("error", summary)`` with the exit status of
    its kind (2 for a bus that cannot be opened or bad input, 1 for anything else).
    """
    from drivers.clocks import try_realtime_priority

    notice = ""
    if job.clock == "realtime" and job.realtime_priority:
        notice = try_realtime_priority()
    writer.send(("hello", job.node, os.getpid(), notice))
    try:
        fault_at = _fault_step(job)
        body: Callable[..., Any] = _plant_loop if job.node == "plant" else _controller_loop
        summary = body(job, writer, fault_at)
    except BaseException as err:
        code = err.exit_code if isinstance(err, BenchError) else 1
        if isinstance(err, KeyboardInterrupt):
            code = 130
        report = {
            "node": job.node,
            "type": type(err).__name__,
            "message": str(err).splitlines()[0] if str(err) else type(err).__name__,
            "exit_code": code,
            "traceback": traceback.format_exc(),
        }
        with contextlib.suppress(Exception):
            writer.send(("error", report))
        return code
    writer.send(("done", summary))
    return 0


def child_main(job: NodeJob, write_fd: int, parent_pid: int, close_fds: tuple[int, ...]) -> int:
    """Entry point of a forked node child (see the module docstring); returns its status."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the orchestrator died before the line above
        return 1
    for fd in close_fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    writer = SideChannelWriter(write_fd)
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    root.addHandler(_SideChannelLog(writer))
    root.setLevel(logging.INFO)
    # The drivers log every frame fault at WARNING for the first few, INFO for the run's
    # milestones; python-can and can_remote chatter is left out.
    for noisy in ("can", "can_remote"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        return run_node(job, writer)
    finally:
        with contextlib.suppress(Exception):
            writer.close()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
