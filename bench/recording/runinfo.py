"""What a log says about its run: the scenario, the bus, the versions, the command line."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import platform
import subprocess
from collections.abc import Mapping, Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.errors import ConfigError
from bench.recording.records import CLOCKS, Clock

if TYPE_CHECKING:
    from bench.config import Scenario

_PACKAGES = (
    "drillbench",
    "numpy",
    "scipy",
    "python-can",
    "python-can-remote",
    "cantools",
    "mcap",
    "mcap-protobuf-support",
    "protobuf",
    "rerun-sdk",
    "pyyaml",
    "zstandard",
)


@dataclasses.dataclass(frozen=True)
class RunInfo:
    """What the log says about the run (metadata records and attachments).

    Parameters
    ----------
    scenario, controller : str
        Names.
    clock : {"lockstep", "realtime"}
        Which clock drives ``log_time`` (see the module docstring).
    control_period_s : float
        Control period, s.
    bus : str
        The bus configuration string (``socketcan:vcan0``, ``remote``…; ``none`` without
        a bus).
    node_offset : int
        Bench number n: frame ids are the DBC's + n.
    seeds : mapping
        Every seed of the run (scenario, link …).
    scenario_document : mapping
        The resolved scenario (after ``--set``), as recorded.
    controller_params : mapping
        The controller's validated parameters.
    controller_origin : mapping
        Where the law came from (:meth:`controllers.Origin.as_dict`: built-in, entry
        point or ``module:Class``, with the distribution and its version), so a replay
        finds the same law again.
    link : mapping
        The link impairments.
    scenario_file, survey_file, tally_file, dbc_file : path, optional
        Files attached to the log.
    command : sequence of str
        The command line.
    extra : mapping
        Anything else worth keeping (written to ``drillbench.run`` as JSON).
    """

    scenario: str
    controller: str
    clock: Clock
    control_period_s: float
    bus: str = "none"
    node_offset: int = 0
    seeds: Mapping[str, int] = dataclasses.field(default_factory=dict)
    scenario_document: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    controller_params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    controller_origin: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    link: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    scenario_file: Path | None = None
    survey_file: Path | None = None
    tally_file: Path | None = None
    dbc_file: Path | None = None
    command: Sequence[str] = ()
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario,
        *,
        clock: Clock = "lockstep",
        bus: str = "none",
        node_offset: int = 0,
        command: Sequence[str] = (),
        with_dbc: bool = True,
        extra: Mapping[str, Any] | None = None,
    ) -> RunInfo:
        """Everything a :class:`bench.config.Scenario` says about the run."""
        from drivers.codec import DBC_PATH

        source = Path(scenario.source) if scenario.source else None
        link = dataclasses.asdict(scenario.link)
        return cls(
            scenario=scenario.name,
            controller=scenario.controller_name,
            clock=clock,
            control_period_s=scenario.control_period_s,
            bus=bus,
            node_offset=node_offset,
            seeds={"scenario": scenario.seed, "link": scenario.link.seed},
            scenario_document=dict(scenario.document),
            controller_params=dict(scenario.controller_params),
            controller_origin=controller_origin(scenario.controller_name),
            link=link,
            scenario_file=source if source is not None and source.is_file() else None,
            survey_file=scenario.survey_path,
            tally_file=scenario.tally_path,
            dbc_file=DBC_PATH if with_dbc else None,
            command=tuple(command),
            extra=dict(extra or {}),
        )


def controller_origin(name: str) -> dict[str, Any]:
    """Where the law ``name`` comes from (:meth:`controllers.Origin.as_dict`); for an
    external controller (``external[:NAME]``), kind ``external`` and no target."""
    import controllers
    from bench.config import external_controller

    if external_controller(name) is not None:
        return {"name": name, "kind": "external", "target": None, "distribution": None,
                "version": None}  # fmt: skip
    return controllers.origin(name).as_dict()


def default_run_dir(
    scenario: str, controller: str, root: Path = Path("logs"), now: dt.datetime | None = None
) -> Path:
    """``logs/<UTC time>_<scenario>_<controller>/`` (not created)."""
    stamp = (now or dt.datetime.now(dt.UTC)).strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "-" for c in f"{scenario}_{controller}")
    return Path(root) / f"{stamp}_{safe}"


def metadata_json(value: Any) -> str:
    """``value`` as the JSON of a metadata record: NaN as null, numpy and paths as plain."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, np.generic):
            return clean(v.item())
        if isinstance(v, Mapping):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple | np.ndarray):
            return [clean(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return clean(dataclasses.asdict(v))
        return v

    return json.dumps(clean(value), sort_keys=True, allow_nan=False, default=str)


def git_commit(path: Path | None = None) -> tuple[str, bool] | None:
    """(commit, dirty) of the git checkout holding ``path`` (the package), or None."""
    where = path or Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return head, bool(status.strip())


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a log depends on."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out
