"""The closed loop in one process: the plant and the law stepped in turn, no child process.

One loop, two transports, chosen by :attr:`LoopOptions.bus`:

``None`` — no bus (``drillbench simulate``, ``compare``)
    The law steps on the plant's output and the plant on the law's torque, through the
    link's impairments in simulated time; with ``wire`` also through the CAN frames'
    encoding (:class:`~bench.session.wire.WireLoop`), so it closes the loop a lockstep bus
    run closes, to float precision.
``"virtual"`` — the node roles over python-can's in-process bus (a campaign's case)
    The plant and controller nodes (the roles ``drillbench run`` forks) polled in turn in
    this thread over a ``virtual`` channel no one else uses; every frame is recorded.

Either way each step's rows go to one :class:`~bench.session.table.StepTable` (the
table, the recorder), and the outcome holds the :class:`~bench.result.RunResult` and its
metrics with the one ``metrics["bus"]`` schema.  The HIL run (:mod:`.orchestrator`) feeds
the same table from its node children.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from bench.config import Scenario
from bench.errors import ConfigError
from bench.result import RunResult
from bench.session.build import build_controller, build_plant, needs_truth, steps_of
from bench.session.progress import Progress
from bench.session.rows import ControllerRow, PlantRow, controller_row, plant_row, profile_of
from bench.session.table import StepTable, bus_summary
from bench.session.wire import WireLoop, measurement_from
from controllers.base import Measurement
from plant_emulator.model import DrillStringPlant, PlantOutput

BUSES = (None, "virtual")


@dataclass(frozen=True)
class LoopOptions:
    """How the loop runs (the scenario says what runs).

    Parameters
    ----------
    duration_s : float, optional
        Simulated seconds (default: the scenario's).
    bus : {None, "virtual"}
        No bus, or the node roles over python-can's in-process bus.
    wire : bool
        Without a bus: pass every value through the CAN frames' encoding.
    profile_hz : float
        String profiles recorded per simulated second (0: none; only with a recorder).
    node_offset : int
        Bench number on the bus (frame ids are the DBC's + n).
    channel : str, optional
        The in-process bus's channel (default: a new one, which no other run uses).
    progress_every : int
        Steps between two progress callbacks.
    """

    duration_s: float | None = None
    bus: str | None = None
    wire: bool = False
    profile_hz: float = 10.0
    node_offset: int = 0
    channel: str | None = None
    progress_every: int = 50

    def __post_init__(self) -> None:
        if self.bus not in BUSES:
            raise ConfigError(f"loop bus must be none or 'virtual', got {self.bus!r}")


@dataclass(frozen=True, slots=True)
class StepSample:
    """What an observer of the bus-less loop sees of control step k.

    Attributes
    ----------
    plant_row : PlantRow
        The plant at t_k and the torque commanded over [t_k, t_k+1).
    controller_row : ControllerRow
        What the law measured and answered (before the wire's encoding with ``wire``).
    internals : Mapping[str, float]
        The law's terms of this step.
    output : PlantOutput
        The plant's outputs at t_k.
    measurement : Measurement
        What the law was given.
    plant : DrillStringPlant
        The plant, still at t_k (read-only use: e.g. ``plant.profile()``).
    """

    plant_row: PlantRow
    controller_row: ControllerRow
    internals: Mapping[str, float]
    output: PlantOutput
    measurement: Measurement
    plant: DrillStringPlant

    @property
    def step(self) -> int:
        """k."""
        return self.plant_row.step

    @property
    def t_s(self) -> float:
        """t_k, s."""
        return self.plant_row.t_s

    @property
    def tau_motor_nm(self) -> float:
        """The torque commanded over [t_k, t_k+1) (after the link), N·m."""
        return self.plant_row.torque_nm


#: Called once per control step, before the plant steps (bus-less loop only).
Observer = Callable[[StepSample], None]


@dataclass
class LoopOutcome:
    """What a loop leaves behind.

    Attributes
    ----------
    result : RunResult
        The per-step table.
    metrics : dict
        :func:`bench.session.metrics.compute_metrics` of it with ``bus``; empty when no
        step ran.
    frames : int
        Frames seen on the bus (0 without one).
    interrupted : BaseException, optional
        The ``KeyboardInterrupt`` (or SIGTERM's subclass of it) that stopped the loop; the
        log is finalised with status ``interrupted`` and the caller decides what follows.
    """

    result: RunResult
    metrics: dict[str, Any]
    frames: int = 0
    interrupted: BaseException | None = field(default=None, repr=False)


def run_loop(
    scenario: Scenario,
    options: LoopOptions = LoopOptions(),
    *,
    recorder: Any = None,
    progress: Callable[[Progress], None] | None = None,
    observer: Observer | None = None,
    step_hook: Callable[[int], None] | None = None,
) -> LoopOutcome:
    """Run the scenario's closed loop in this process (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        What runs.
    options : LoopOptions
        Bus or not, duration, recording of profiles.
    recorder : bench.recording.recorder.Recorder, optional
        Where every step goes as it runs; finished here (metrics, status, any error).
    progress : callable, optional
        Called with a :class:`Progress` every ``options.progress_every`` steps and at the end.
    observer : callable, optional
        Bus-less loop: called with each step's :class:`StepSample`.
    step_hook : callable, optional
        Called with k before the plant runs step k (a test hook may raise there).

    Raises
    ------
    ConfigError
        A law that cannot be built for this scenario's string; ``observer`` with a bus.
    """
    if observer is not None and options.bus is not None:
        raise ConfigError("an observer of each step needs the loop without a bus")
    from bench.session.metrics import compute_metrics

    steps = steps_of(scenario, options.duration_s)
    table = StepTable(scenario, steps, recorder)
    every = 0
    if recorder is not None and options.profile_hz > 0:
        every = max(1, round(1.0 / (options.profile_hz * scenario.control_period_s)))
    transport = _Direct(scenario, options, table, every) if options.bus is None else None
    start = time.monotonic()
    interrupted: BaseException | None = None
    bus_metrics: dict[str, Any] = bus_summary(bus="none", clock="lockstep")
    frames = 0
    try:
        if transport is not None:
            transport.run(steps, progress, start, observer, step_hook)
        else:
            virtual = _Virtual(scenario, options, table, every)
            try:
                virtual.run(steps, progress, start, step_hook)
            finally:
                bus_metrics, frames = virtual.summary(), virtual.frames
    except KeyboardInterrupt as err:
        interrupted = err
    except BaseException as err:
        if recorder is not None and not recorder.finished:
            try:
                table.flush()
                recorder.finish(status="error", error=err)
            except Exception:  # the run's own error is the one to report
                logging.getLogger(__name__).exception("could not finalise the log")
        raise
    completed = interrupted is None and table.done >= steps
    table.flush()
    result = table.result(completed)
    metrics: dict[str, Any] = {}
    if len(result):
        metrics = compute_metrics(result, scenario.reference, scenario.torque_limit_nm)
        metrics["bus"] = bus_metrics
    if progress is not None:
        p = table.progress(time.monotonic() - start, frames)
        if p is not None:
            progress(p)
    if recorder is not None and not recorder.finished:
        if interrupted is not None:
            recorder.finish(metrics or None, status="interrupted", error=interrupted)
        else:
            recorder.finish(metrics, status="completed" if completed else "incomplete")
    return LoopOutcome(result, metrics, frames, interrupted)


def simulate(
    scenario: Scenario,
    duration_s: float | None = None,
    *,
    wire: bool = False,
    progress: Callable[[Progress], None] | None = None,
    observer: Observer | None = None,
) -> RunResult:
    """The bus-less loop's table (:func:`run_loop`; Ctrl-C returns the steps so far).

    ``wire=True`` passes every measurement and command through the CAN frames' encoding,
    so the loop is the one a lockstep bus run closes, to float precision.  The
    scenario's link impairments apply either way, in simulated time.
    """
    options = LoopOptions(duration_s=duration_s, wire=wire)
    return run_loop(scenario, options, progress=progress, observer=observer).result


class _Direct:
    """The bus-less transport: plant and law stepped in turn."""

    def __init__(self, scenario: Scenario, options: LoopOptions, table: StepTable, every: int):
        self.scenario = scenario
        self.table = table
        self.every = every
        self.progress_every = max(1, options.progress_every)
        self.plant = build_plant(scenario)
        self.controller = build_controller(scenario)
        self.truth = needs_truth(self.controller)
        impaired = not (scenario.link.command.is_ideal and scenario.link.measurement.is_ideal)
        self.wire = (
            WireLoop(self.truth, wire=options.wire, link=scenario.link)
            if options.wire or impaired
            else None
        )

    def run(
        self,
        steps: int,
        progress: Callable[[Progress], None] | None,
        start: float,
        observer: Observer | None,
        step_hook: Callable[[int], None] | None,
    ) -> None:
        plant, ctrl, table, wire, truth = (
            self.plant, self.controller, self.table, self.wire, self.truth,
        )  # fmt: skip
        period = self.scenario.control_period_s
        period_ns = table.period_ns
        every, progress_every = self.every, self.progress_every
        # the rows are made only for whom takes them: an observer, the recorder; the table
        # alone takes the step's numbers (StepTable.step)
        recorded = table.recorder is not None
        rows = recorded or observer is not None
        law, internals, advance, feed = ctrl.step, ctrl.internals, plant.step, table.step
        out = plant.output()
        k_out = 0  # `out` is the plant at t_{k_out}
        clock = time.perf_counter_ns
        try:
            for k in range(steps):
                if step_hook is not None:
                    step_hook(k)
                t = k * period
                if wire is None:
                    meas = measurement_from(out, truth)
                    t0 = clock()
                    u = command = law(meas, t)
                    compute_ns = clock() - t0
                else:
                    meas = wire.measure(out, k * period_ns)
                    t0 = clock()
                    command = law(meas, t)
                    compute_ns = clock() - t0
                    u = wire.command(command, k * period_ns)
                terms = internals()
                if rows:
                    crow = ControllerRow(
                        k, t, meas.omega_td_rad_s, meas.tau_td_nm, meas.tau_motor_nm,
                        meas.omega_dh_rad_s, meas.disturbance_nm, command, compute_ns,
                    )  # fmt: skip
                    prow = PlantRow(
                        k, t, out.omega_td_rad_s, out.tau_td_nm, out.omega_dh_rad_s,
                        out.tau_motor_nm, out.disturbance_nm, out.stuck_fraction, u,
                    )  # fmt: skip
                    if observer is not None:
                        observer(StepSample(prow, crow, terms, out, meas, plant))
                if recorded:
                    table.plant(prow, profile_of(plant, k) if every and k % every == 0 else None)
                    table.controller(crow, terms)
                else:
                    feed(k, t, out, u, compute_ns, terms)
                out = advance(u, period)
                k_out = k + 1
                if progress is not None and k % progress_every == 0:
                    p = table.progress(time.monotonic() - start)
                    if p is not None:
                        progress(p)
        finally:
            # its last output: the torque it applied over its last step completes that row
            table.plant_end(k_out, out.tau_motor_nm)


class LogEvents(logging.Handler):
    """The nodes' log records during an in-process run, into the log's ``/events``.

    As ``drillbench run`` records its nodes' log lines; nothing is printed (a campaign's
    terminal shows the verdicts, the log keeps the details).
    """

    def __init__(self, recorder: Any, sim_ns: Callable[[], int]) -> None:
        super().__init__(logging.INFO)
        self.recorder = recorder
        self.sim_ns = sim_ns
        self.warnings = 0

    def emit(self, record: logging.LogRecord) -> None:
        source = record.name.split(".")[0]
        if source in ("can", "can_remote"):
            return
        if record.levelno >= logging.WARNING:
            self.warnings += 1
        rec = self.recorder
        if rec is None or rec.finished:
            return
        try:
            rec.event(
                self.sim_ns(),
                record.getMessage(),
                level=record.levelname.lower(),
                source=source,
                kind="log",
            )
        except Exception:  # a log line must never break the run
            self.handleError(record)


class _Virtual:
    """The in-process bus transport: the plant and controller node roles, polled in turn."""

    def __init__(self, scenario: Scenario, options: LoopOptions, table: StepTable, every: int):
        self.scenario = scenario
        self.options = options
        self.table = table
        self.every = every
        self.channel = options.channel or f"loop-{uuid.uuid4().hex[:12]}"  # no other run's bus
        self.frames = 0
        self.k_bus = 0  # the step the frames on the bus belong to now
        self.ports: list[Any] = []
        self.loops: list[Any] = []
        self.events: LogEvents | None = None

    @property
    def bus(self) -> str:
        return f"virtual:{self.channel}"

    def _on_frame(self, ev: Any) -> None:
        self.frames += 1
        rec = self.table.recorder
        if rec is not None:
            frame = ev.frame
            rec.frame(
                ev.message,
                self.k_bus * self.table.period_ns,
                decoded=frame.values if frame is not None else None,
            )

    def run(
        self,
        steps: int,
        progress: Callable[[Progress], None] | None,
        start: float,
        step_hook: Callable[[int], None] | None,
    ) -> None:
        import can

        from bench.session.controller_node import (
            TimedLaw,
            control_law,
            controller_node,
            open_controller_port,
        )
        from bench.session.plant_node import config_from_scenario, open_plant_port, plant_node
        from drivers.runtime import run_in_process

        sc, table, every = self.scenario, self.table, self.every
        offset = self.options.node_offset
        progress_every = max(1, self.options.progress_every)
        self.events = LogEvents(table.recorder, lambda: self.k_bus * table.period_ns)
        root = logging.getLogger()
        root.addHandler(self.events)
        buses: list[Any] = []
        try:
            for _ in range(2):
                buses.append(can.Bus(interface="virtual", channel=self.channel))
            plant = build_plant(sc)
            controller = build_controller(sc)
            law = TimedLaw(control_law(controller))
            pport = open_plant_port(
                buses[0], clock="lockstep", link=sc.link, node_offset=offset, tap=self._on_frame
            )
            cport = open_controller_port(
                buses[1], clock="lockstep", link=sc.link, node_offset=offset
            )
            self.ports = [pport, cport]

            def on_plant(r: Any) -> None:
                k = r.step
                if step_hook is not None:
                    step_hook(k)
                table.plant(
                    plant_row(r), profile_of(plant, k) if every and k % every == 0 else None
                )
                self.k_bus = k + 1  # the frames sent next are step k+1's
                if progress is not None and k % progress_every == 0:
                    p = table.progress(time.monotonic() - start, self.frames)
                    if p is not None:
                        progress(p)

            def on_controller(m: Any, torque: float) -> None:
                if 0 <= m.step < steps:
                    table.controller(controller_row(m, torque, law.last_ns), controller.internals())

            cfg = config_from_scenario(sc, steps=steps, start="now")
            self.loops = [
                plant_node(pport, plant, cfg, on_step=on_plant),
                controller_node(
                    cport, controller, clock="lockstep", on_step=on_controller, law=law
                ),
            ]
            run_in_process(self.loops)
        finally:
            role = self.loops[0].role if self.loops else None
            if role is not None and role.output is not None:
                # its last output: the torque it applied over its last step
                table.plant_end(role.k, role.output.tau_motor_nm)
            root.removeHandler(self.events)
            for bus in buses:
                bus.shutdown()

    def summary(self) -> dict[str, Any]:
        """``metrics["bus"]`` of the run so far."""
        faults = {}
        if self.ports:
            faults = {
                "plant": self.ports[0].faults.as_dict(),
                "controller": self.ports[1].faults.as_dict(),
            }
        return bus_summary(
            bus=self.bus,
            clock="lockstep",
            frames=self.frames,
            faults=faults,
            retries=self.loops[0].role.retries if self.loops else 0,
            log_warnings=self.events.warnings if self.events is not None else 0,
        )
