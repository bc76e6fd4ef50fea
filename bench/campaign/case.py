"""One campaign case: a resolved scenario run in lockstep on a bus of its own, recorded.

A case is a pure function of its :class:`CaseSpec` (the resolved scenario document, the
bus kind, the clock): :func:`run_case` runs it in the calling process and returns a
:class:`CaseOutcome` (metrics, status, the MCAP path); nothing else is read.  Three
transports, chosen by the spec's ``bus``:

``none`` — the bus-less loop
    :func:`bench.session.loop.run_loop` without a bus (what ``drillbench simulate`` runs),
    every measurement and command through the CAN frames' encoding, so the loop is the
    one ``virtual`` closes to float precision without the frames' cost (about a third of
    a case's time): for campaigns about the laws on the physics (the well population),
    not the bus.  No frames recorded.

``virtual`` (default) — in-process lockstep
    :func:`bench.session.loop.run_loop` on python-can's in-process bus: the plant and
    controller node roles polled in turn in one thread, on a channel no other case uses,
    every frame, the plant truth, the string profile and the law's internals and I/O into
    one MCAP.  Deterministic, and faster than the HIL path.
``remote``, ``socketcan:IFACE`` — the HIL path
    :func:`bench.session.orchestrator.run_scenario`: plant and controller as child
    processes, each case with its own loopback relay (``remote``), or on a shared SocketCAN
    interface with a node offset of its own (frame ids + offset; the local executor gives
    each worker slot its offset).

:mod:`bench.campaign.process` runs a case in a forked child, so that a crash or a hang
becomes an outcome.

Test hook (tests only): :data:`FAULT_ENV` ``=PATTERN:KIND`` makes the cases whose id
matches the glob ``PATTERN`` fail — ``raise`` (an exception at the first step), ``exit``
(``os._exit(3)``: the process dies without a word) or ``hang`` (sleeps until killed).
"""

from __future__ import annotations

import fnmatch
import math
import os
import time
import traceback
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.errors import BenchError, ConfigError

if TYPE_CHECKING:
    from bench.config import Scenario
    from bench.session.ecu import EcuCommand


#: Test hook (see the module docstring): ``PATTERN:KIND``, KIND one of :data:`FAULT_KINDS`.
FAULT_ENV = "DRILLBENCH_CAMPAIGN_FAULT"


FAULT_KINDS = ("raise", "exit", "hang")


#: Bus kinds a case may run on (``socketcan:IFACE`` as well).
IN_PROCESS_BUS = "virtual"


#: The bus-less loop (no frames; the frames' encoding kept).
NO_BUS = "none"


HIL_BUSES = ("remote", "udp")


#: Outcome statuses (``disturbed``: a HIL case that saw frames of someone else on its bus,
#: :mod:`bench.session.disturbance`; its verdict is ``error``).
COMPLETED, ERROR, TIMEOUT, INTERRUPTED = "completed", "error", "timeout", "interrupted"
DISTURBED = "disturbed"


MCAP_NAME = "run.mcap"


class InjectedCaseFaultError(RuntimeError):
    """The failure asked for by :data:`FAULT_ENV` (tests only)."""


class CaseTerminatedError(BenchError, KeyboardInterrupt):
    """SIGTERM reached a running case (its executor stops it: timeout or Ctrl-C)."""


@dataclass(frozen=True)
class CaseSpec:
    """Everything a case needs, and nothing else (picklable: it travels to dask workers).

    Parameters
    ----------
    case_id : str
        Folder-safe identifier, unique in the campaign (``<slug>-<hash>``).
    name : str
        What tables and JUnit call it (``paper-b/mid latency_ms=20``).
    config_hash : str
        Hash of the resolved configuration (scenario document, bus, clock): resume
        matches results by it.
    scenario_document : mapping
        The resolved scenario (every override applied), as :func:`bench.config.build_scenario`
        takes it.
    scenario_source : str
        Where the scenario file is (survey files are looked up next to it, then in the
        package data).
    bus : str
        ``virtual`` (in-process lockstep), ``remote`` or ``socketcan:IFACE`` (HIL).
    clock : {"lockstep", "realtime"}
        Which clock (realtime only on the HIL buses).
    timeout_s : float
        Wall time the case may take, s.
    record : bool
        Write the case's MCAP.
    profile_hz : float
        String profiles recorded per simulated second (0: none; the profile is most of
        a log's size).
    node_offset : int
        Bench number on a shared bus (frame ids + offset).
    external : str, optional
        ``external:NAME``: the case's controller is an ECU outside the bench (the plant
        node alone on a HIL bus, the run credited to it).
    ecu : bench.session.ecu.EcuCommand, optional
        With ``external``: how the bench starts that ECU (the campaign's ``ecus.NAME``).
    """

    case_id: str
    name: str
    config_hash: str
    scenario_document: Mapping[str, Any]
    scenario_source: str
    bus: str = IN_PROCESS_BUS
    clock: str = "lockstep"
    timeout_s: float = 600.0
    record: bool = True
    profile_hz: float = 10.0
    node_offset: int = 0
    external: str | None = None
    ecu: EcuCommand | None = None

    @property
    def in_process(self) -> bool:
        """Whether the case runs in this process (the virtual bus or none)."""
        return self.bus in (IN_PROCESS_BUS, NO_BUS)


@dataclass(frozen=True)
class CaseOutcome:
    """What running a case gave.

    Attributes
    ----------
    case_id : str
        The case.
    status : {"completed", "disturbed", "error", "timeout", "interrupted"}
        ``completed``: the run reached its end and ``metrics`` hold; otherwise
        ``error`` says why (``disturbed``: what was seen on the bus; the metrics hold).
    metrics : dict, optional
        :func:`bench.session.metrics.compute_metrics` of the run (``completed`` and
        ``disturbed`` only).
    error : str, optional
        One line: the exception's type and message, or how the process ended.
    traceback : str, optional
        The traceback of a crash.
    wall_s : float
        Wall time of the case, s.
    steps : int
        Control steps run.
    frames : int
        CAN frames recorded.
    mcap_path : str, optional
        The case's log, where it was written.
    mcap_bytes : bytes, optional
        The log itself, when the case ran where the caller cannot read files (dask).
    """

    case_id: str
    status: str
    metrics: dict[str, Any] | None = None
    error: str | None = None
    traceback: str | None = None
    wall_s: float = 0.0
    steps: int = 0
    frames: int = 0
    mcap_path: str | None = None
    mcap_bytes: bytes | None = field(default=None, repr=False)


# --------------------------------------------------------------------------- running
def check_bus(bus: str, clock: str) -> None:
    """Raise :class:`ConfigError` unless a case can run on ``bus`` with ``clock``."""
    if bus in (IN_PROCESS_BUS, NO_BUS):
        if clock != "lockstep":
            raise ConfigError(
                f"bus {bus}: the in-process bus runs lockstep only; use bus: remote for "
                f"clock {clock}"
            )
        return
    if bus in HIL_BUSES or bus.startswith("socketcan:"):
        return
    raise ConfigError(
        f"bus {bus!r}: a campaign case runs on 'virtual' (in-process, the default), 'none' "
        f"(no bus), 'remote' or 'udp' (HIL, a bus per case) or 'socketcan:IFACE' (HIL on a "
        f"shared interface, one node offset per worker)"
    )


def shared_bus(bus: str) -> bool:
    """Whether cases on ``bus`` share one medium (and need distinct node offsets)."""
    return bus.startswith("socketcan:")


def run_case(spec: CaseSpec, out_dir: Path | None) -> CaseOutcome:
    """Run one case in this process; never raises for a failure of the case itself.

    Parameters
    ----------
    spec : CaseSpec
        The case.
    out_dir : path, optional
        Its folder (``run.mcap`` goes there); ``None`` with ``spec.record`` off.

    Returns
    -------
    CaseOutcome
        ``completed`` with the metrics, or ``error`` with the reason (a
        :class:`KeyboardInterrupt` is re-raised after the log is finalised).
    """
    from bench.config import build_scenario

    start = time.monotonic()
    try:
        _maybe_fault(spec, "start")
        scenario = build_scenario(
            spec.scenario_document, spec.scenario_source, label=f"case {spec.name}"
        )
        if spec.in_process:
            metrics, steps, frames, mcap = _run_virtual(spec, scenario, out_dir)
        else:
            metrics, steps, frames, mcap = _run_hil(spec, scenario, out_dir)
    except KeyboardInterrupt:  # CaseTerminatedError too (a BenchError: Exception would take it)
        raise
    except Exception as err:
        return CaseOutcome(
            spec.case_id,
            ERROR,
            error=f"{type(err).__name__}: {first_line(err)}",
            traceback=traceback.format_exc(),
            wall_s=time.monotonic() - start,
            mcap_path=str(out_dir / MCAP_NAME)
            if out_dir is not None and (out_dir / MCAP_NAME).exists()
            else None,
        )
    status, error = COMPLETED, None
    if metrics.get("status") == DISTURBED:
        from bench.session.disturbance import describe

        status, error = DISTURBED, f"disturbed: {describe(metrics.get('disturbances') or {})}"
    elif not metrics.get("completed", True):
        status, error = ERROR, "the run ended before its last step"
    return CaseOutcome(
        spec.case_id,
        status,
        metrics=metrics,
        error=error,
        wall_s=time.monotonic() - start,
        steps=steps,
        frames=frames,
        mcap_path=str(mcap) if mcap is not None else None,
    )


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (its type's name when it has none)."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _maybe_fault(spec: CaseSpec, where: str) -> None:
    """The test hook of :data:`FAULT_ENV` (tests only)."""
    hook = os.environ.get(FAULT_ENV)
    if not hook:
        return
    pattern, _, kind = hook.rpartition(":")
    if kind not in FAULT_KINDS:
        raise ConfigError(f"{FAULT_ENV}={hook!r}: expected PATTERN:KIND, KIND one of {FAULT_KINDS}")
    if not fnmatch.fnmatchcase(spec.case_id, pattern or "*"):
        return
    if kind == "raise" and where == "step":
        raise InjectedCaseFaultError(f"injected fault in case {spec.case_id} ({FAULT_ENV})")
    if kind == "exit" and where == "start":
        os._exit(3)
    if kind == "hang" and where == "start":
        while True:  # until the executor's timeout kills it
            time.sleep(3600)


def _run_virtual(
    spec: CaseSpec, scenario: Scenario, out_dir: Path | None
) -> tuple[dict[str, Any], int, int, Path | None]:
    """The in-process lockstep transports: :func:`bench.session.loop.run_loop` on the
    in-process bus, or without one (see the module docstring)."""
    from bench.session.build import steps_of
    from bench.session.loop import LoopOptions, run_loop

    steps = steps_of(scenario)
    bus_less = spec.bus == NO_BUS
    channel = f"campaign-{spec.case_id}-{uuid.uuid4().hex[:8]}"  # no other case's bus
    recorder = None
    if spec.record and out_dir is not None:
        from bench.recording.recorder import Recorder
        from bench.recording.runinfo import RunInfo

        info = RunInfo.from_scenario(
            scenario,
            clock="lockstep",
            bus=NO_BUS if bus_less else f"virtual:{channel}",
            node_offset=spec.node_offset,
            command=("drillbench", "campaign", spec.name),
            extra={"campaign_case": spec.case_id, "config_hash": spec.config_hash,
                   "transport": "bus-less loop" if bus_less else "in-process lockstep",
                   "steps": steps},
        )  # fmt: skip
        recorder = Recorder(out_dir, info)

    def step_hook(k: int) -> None:
        if k == 0:
            _maybe_fault(spec, "step")

    if bus_less:
        options = LoopOptions(wire=True, profile_hz=spec.profile_hz)
    else:
        options = LoopOptions(
            bus="virtual", channel=channel, profile_hz=spec.profile_hz,
            node_offset=spec.node_offset,
        )  # fmt: skip
    try:
        outcome = run_loop(scenario, options, recorder=recorder, step_hook=step_hook)
    finally:
        if recorder is not None:
            recorder.close()
    if outcome.interrupted is not None:
        raise outcome.interrupted
    result = outcome.result
    return outcome.metrics, len(result), outcome.frames, recorder.mcap_path if recorder else None


def _run_hil(
    spec: CaseSpec, scenario: Scenario, out_dir: Path | None
) -> tuple[dict[str, Any], int, int, Path | None]:
    """The HIL transport: :func:`bench.session.orchestrator.run_scenario` on the case's own bus."""
    from bench.session.options import RunOptions
    from bench.session.orchestrator import run_scenario

    options = RunOptions(
        bus=spec.bus,
        clock=spec.clock,
        out_dir=out_dir,
        record=spec.record and out_dir is not None,
        rerun="off",
        profile_hz=spec.profile_hz,
        node_offset=spec.node_offset,
        command=("drillbench", "campaign", spec.name),
        realtime_priority=False,
        # an ECU's case: the plant alone, the bench starts the ECU on the case's bus
        nodes=("plant",) if spec.external else ("plant", "controller"),
        external=spec.external,
        ecu=spec.ecu,
    )
    _maybe_fault(spec, "step")
    outcome = run_scenario(scenario, options)
    metrics = dict(outcome.metrics)
    metrics.setdefault("completed", outcome.result.completed)
    return metrics, len(outcome.result), outcome.frames, outcome.mcap_path


def metric_value(metrics: Mapping[str, Any], key: str) -> float | None:
    """A metric as a float (``None`` for "never"; NaN when absent or not a number)."""
    value = metrics.get(key, math.nan)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)
