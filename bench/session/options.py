"""How a HIL run goes (:class:`RunOptions`) and what it leaves behind (:class:`SessionResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.config import external_controller
from bench.errors import ConfigError
from bench.result import RunResult
from bench.session.ecu import EcuCommand
from bench.session.node_child import NODES

CLOCKS = ("lockstep", "realtime")


@dataclass(frozen=True)
class RunOptions:
    """How a run goes (the scenario says what runs).

    Parameters
    ----------
    bus : str
        Bus config string (``auto``, ``remote``, ``socketcan:vcan0``, …).
    clock : {"lockstep", "realtime"}
        Which clock.
    nodes : tuple of str
        The nodes this run starts (both, or one against an external peer).
    duration_s : float, optional
        Simulated seconds (default: the scenario's).
    out_dir : path, optional
        Log folder (default ``logs/<UTC time>_<scenario>_<controller>/``).
    record : bool
        Record to MCAP (off only for the recording benchmark's baseline).
    rerun : {"off", "save", "spawn", "serve"}
        Rerun output.
    start : {"command", "peer", "now"}, optional
        When the plant starts; default BENCH_CTRL START with both nodes, the controller's
        first heartbeat with the plant alone.
    start_timeout_s : float
        How long the nodes may take to report READY, s (Python's start-up under
        emulation in CI takes tens of seconds).
    end_timeout_s : float
        After the plant's end (or a failure), how long the other nodes get to stop, s.
    watchdog_s : float
        Realtime: the plant's command watchdog, s.
    handshake_timeout_s : float
        Lockstep: how long a step may stay unanswered, s.
    supervisor_timeout_s : float
        Nodes stop when the orchestrator's heartbeat stays away this long, s.
    profile_hz : float
        String profiles per simulated second.
    stats_interval_s : float
        Wall time between two bus statistics records, s.
    progress_interval_s : float
        Wall time between two progress callbacks, s.
    realtime_priority : bool
        Realtime: the nodes ask for SCHED_FIFO.
    node_offset : int
        Bench number n (frame ids are the DBC's + n).
    command : tuple of str
        The command line (recorded).
    external : str, optional
        ``external`` or ``external:NAME``: the controller is outside the bench (an ECU),
        only with the plant node alone.  The run is credited to it, and the bench sends it
        the set-point (BENCH_SETPOINT), START once it is READY and STOP at the end
        (:mod:`bench.session.external`).
    ecu : EcuCommand, optional
        With ``external``: the bench starts the ECU itself once the bus is up, and ends it
        (:mod:`bench.session.ecu`).
    """

    bus: str = "auto"
    clock: str = "lockstep"
    nodes: tuple[str, ...] = NODES
    duration_s: float | None = None
    out_dir: Path | None = None
    record: bool = True
    rerun: str = "off"
    start: str | None = None
    start_timeout_s: float = 120.0
    end_timeout_s: float = 10.0
    watchdog_s: float = 0.1
    handshake_timeout_s: float = 10.0
    supervisor_timeout_s: float = 10.0
    profile_hz: float = 10.0
    stats_interval_s: float = 1.0
    progress_interval_s: float = 0.2
    realtime_priority: bool = True
    node_offset: int = 0
    command: tuple[str, ...] = ()
    external: str | None = None
    ecu: EcuCommand | None = None

    def __post_init__(self) -> None:
        if self.ecu is not None and self.external is None:
            raise ConfigError(
                "--ecu-command: the bench starts an ECU only as the run's controller: "
                "--node plant --controller external:NAME"
            )
        if self.external is not None:
            if external_controller(self.external) is None:
                raise ConfigError(f"external must be external[:NAME], got {self.external!r}")
            if "controller" in self.nodes:
                raise ConfigError(
                    f"--controller {self.external}: an external controller takes the "
                    f"controller's place; run the plant alone (--node plant)"
                )
        if self.clock not in CLOCKS:
            raise ConfigError(f"--clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if not self.nodes or any(n not in NODES for n in self.nodes):
            raise ConfigError(f"nodes must be some of {', '.join(NODES)}, got {self.nodes!r}")
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError(f"--duration must be > 0, got {self.duration_s}")


@dataclass
class SessionResult:
    """What a run leaves behind.

    Attributes
    ----------
    result : RunResult
        The per-step table (the CSV's rows; empty when no step ran).
    metrics : dict
        :func:`bench.session.metrics.compute_metrics` of it, plus ``bus`` and, in realtime,
        ``realtime`` (the plant's schedule statistics).
    status : str
        ``completed``, ``disturbed`` (see :mod:`bench.session.disturbance`), ``interrupted``
        or ``error``.
    out_dir, mcap_path, rrd_path : Path, optional
        The log.
    bus : str
        The bus actually used (``auto`` resolved, the server's address).
    bus_reason : str
        Why this bus.
    frames : int
        Frames the orchestrator saw on the bus (and sent).
    faults : dict
        Frame faults per node and kind.
    summaries : dict
        Each node's final report.
    notices : list of str
        One-line notices of the nodes (realtime priority).
    wall_s : float
        Wall time from START to the end, s.
    disturbances : dict
        What disturbed the run, by who saw it and kind (empty: nothing).
    """

    result: RunResult
    metrics: dict[str, Any]
    status: str
    out_dir: Path | None
    mcap_path: Path | None
    rrd_path: Path | None
    bus: str
    bus_reason: str
    frames: int
    faults: dict[str, dict[str, int]]
    summaries: dict[str, dict[str, Any]]
    notices: list[str]
    wall_s: float
    disturbances: dict[str, dict[str, int]] = field(default_factory=dict)
