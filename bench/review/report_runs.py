"""The runs a report is made of: logs, folders of logs and campaign folders, one record each."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import ConfigError, LogFormatError
from bench.recording.logread import MCAP_FILE, RunLog, find_logs, open_log

CAMPAIGN_SUMMARY = "summary.json"


#: Verdicts of a case that met its criteria (an expected failure did not: for the
#: robustness map and the latency tolerance a case counts by what the law did).
PASSING = ("pass", "passed", "xpass")


@dataclass
class ReportRun:
    """One run (or campaign case) of a report.

    Attributes
    ----------
    scenario, controller : str
        Names (``controller`` is the label: ``+ DR`` with disturbance rejection).
    metrics : dict
        run metrics (recorded in the log, from the summary, or recomputed).
    latency_ms, torque_lsb_nm : float
        The command path's latency and torque quantisation (NaN when unknown).
    verdict : str, optional
        The campaign's verdict for the case.
    case : dict
        The matrix point (empty for a plain run).
    log_path : Path, optional
        The log, when there is one.
    status : str
        The log's status (``completed``, ``truncated``, ``damaged`` …).
    """

    scenario: str
    controller: str
    metrics: dict[str, Any]
    latency_ms: float = math.nan
    torque_lsb_nm: float = math.nan
    verdict: str | None = None
    case: dict[str, Any] = field(default_factory=dict)
    log_path: Path | None = None
    status: str = "completed"
    #: Told apart from runs with the same label (the log's folder, ``#n`` else).
    suffix: str = ""
    _log: RunLog | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        """``controller``, with the link when it is impaired (``mid @ 20 ms, 10 N·m``)."""
        parts = []
        if known(self.latency_ms) and self.latency_ms:
            parts.append(f"{self.latency_ms:g} ms")
        if known(self.torque_lsb_nm) and self.torque_lsb_nm:
            parts.append(f"{self.torque_lsb_nm:g} N·m")
        base = self.controller + (f" @ {', '.join(parts)}" if parts else "")
        return base + self.suffix

    def log_warnings(self) -> list[str]:
        """The warnings of the run's log so far (a lazily opened log adds those of its
        messages once they are read); the run's status becomes ``damaged`` when the log
        lost data."""
        if self._log is None:
            return []
        if self._log.lost_data and self.status == "completed":
            self.status = "damaged"
        return list(self._log.warnings)

    def log(self) -> RunLog:
        """The run's log (cached; a lazily opened one reads its messages on first use)."""
        if self.log_path is None:
            raise LogFormatError(f"{self.scenario}/{self.label}: no log for this case")
        if self._log is None:
            self._log = open_log(self.log_path, lazy=True)
        return self._log


def known(x: Any) -> bool:
    """Whether ``x`` is a finite number (not None, not NaN)."""
    return isinstance(x, int | float) and math.isfinite(x)


def controller_label(log: RunLog) -> str:
    """The controller's name, ``+ DR`` when its disturbance rejection is on."""
    dr = bool(log.controller_params().get("disturbance_rejection"))
    return log.controller_name + (" + DR" if dr else "")


def run_metrics(log: RunLog) -> dict[str, Any]:
    """The run's metrics: as recorded, or recomputed from its table (a truncated log)."""
    recorded = log.metrics()
    if recorded is not None:
        return recorded
    from bench.session.metrics import compute_metrics

    scenario = log.scenario()
    return compute_metrics(log.run_result(), scenario.reference, scenario.torque_limit_nm)


def _link_of(log: RunLog) -> tuple[float, float]:
    cmd = log.link().get("command", {}) or {}
    latency = cmd.get("latency_s")
    lsb = cmd.get("torque_lsb_nm")
    return (
        float(latency) * 1e3 if latency is not None else math.nan,
        float(lsb) if lsb is not None else math.nan,
    )


def _from_log(path: Path, warnings: list[str]) -> ReportRun:
    log = open_log(path, lazy=True)
    warnings.extend(log.warnings)
    # simulate has no link whatever the scenario says: its runs are the ideal loop
    latency, lsb = _link_of(log) if log.on_bus else (0.0, 0.0)
    return ReportRun(
        log.scenario_name,
        controller_label(log),
        run_metrics(log),
        latency,
        lsb,
        log_path=log.path,
        status=log.status if not log.truncated else "truncated",
        _log=log,
    )


def _campaign(
    folder: Path, warnings: list[str]
) -> tuple[list[ReportRun], set[Path], list[HeatmapSpec]]:
    path = folder / CAMPAIGN_SUMMARY
    try:
        summary = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the campaign summary: {err}") from err
    cases = summary.get("cases") if isinstance(summary, Mapping) else None
    if not isinstance(cases, list):
        raise ConfigError(f"{path}: expected a mapping with a 'cases' list")
    runs, used = [], set()
    for i, entry in enumerate(cases):
        if not isinstance(entry, Mapping):
            raise ConfigError(f"{path}: cases[{i}] is not a mapping")
        point = dict(entry.get("case") or entry.get("params") or {})
        rel = entry.get("log")
        log_path = (folder / rel) if isinstance(rel, str) else None
        if log_path is not None and log_path.is_dir():
            log_path = log_path / MCAP_FILE
        if log_path is not None and log_path.is_file():
            run = _from_log(log_path, warnings)
            used.add(log_path.resolve())
        else:
            if log_path is not None:
                warnings.append(f"{path}: cases[{i}]: log {rel} not found; metrics only")
            metrics = dict(entry.get("metrics") or {})
            name = entry.get("controller", point.get("controller", metrics.get("controller", "?")))
            dr = entry.get("disturbance_rejection", point.get("disturbance_rejection"))
            run = ReportRun(
                str(entry.get("scenario", point.get("scenario", metrics.get("scenario", "?")))),
                str(name) + (" + DR" if dr else ""),
                metrics,
            )
            run.status = str(entry.get("status") or "no log")
        if entry.get("metrics") and not run.metrics:
            run.metrics = dict(entry["metrics"])
        for key in ("latency_ms", "torque_lsb_nm"):  # ReportRun's attributes of that name
            if known(point.get(key)):
                setattr(run, key, float(point[key]))
        run.case = point
        verdict = entry.get("verdict") or entry.get("status")  # not run: no verdict
        run.verdict = str(verdict) if verdict is not None else None
        runs.append(run)
    campaign = summary.get("campaign") if isinstance(summary.get("campaign"), Mapping) else {}
    specs = []
    for i, h in enumerate(campaign.get("heatmaps") or []):
        try:
            specs.append(HeatmapSpec(str(h["x"]), str(h["y"]), str(h["metric"]), h.get("panel")))
        except (KeyError, TypeError) as err:
            raise ConfigError(f"{path}: campaign.heatmaps[{i}]: needs x, y and metric") from err
    return runs, used, specs


def file_slug(text: str) -> str:
    """``text`` as a safe part of a file name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


@dataclass(frozen=True)
class HeatmapSpec:
    """A heat map: ``metric`` over ``x`` × ``y`` (case keys), one panel per ``panel`` value.

    The keys are those of a campaign's matrix (``latency_ms``, ``torque_lsb_nm``, any
    dotted scenario path) or ``scenario``/``controller``; a campaign's ``report.heatmaps``
    become these, and without one the latency × quantisation map is drawn.
    """

    x: str = "latency_ms"
    y: str = "torque_lsb_nm"
    metric: str = "residual_osc_rpm"
    panel: str | None = "controller"

    @property
    def is_default(self) -> bool:
        """The latency × quantisation map (``heatmap_<scenario>.png``)."""
        return (self.x, self.y, self.panel) == ("latency_ms", "torque_lsb_nm", "controller")

    def file_name(self, scenario: str) -> str:
        """``heatmap_<scenario>.png``, or with the axes and metric for other maps."""
        if self.is_default:
            return f"heatmap_{file_slug(scenario)}.png"
        parts = (scenario, self.metric, self.x, self.y)
        return "heatmap_" + "_".join(file_slug(p or "") for p in parts) + ".png"


def collect_runs(
    paths: Sequence[str | Path],
) -> tuple[list[ReportRun], list[str], list[HeatmapSpec]]:
    """Every run named by ``paths`` (see the module docstring), the warnings met, and the
    heat maps the campaigns among them declare."""
    warnings: list[str] = []
    runs: list[ReportRun] = []
    specs: list[HeatmapSpec] = []
    for item in paths:
        p = Path(item)
        if p.is_dir() and (p / CAMPAIGN_SUMMARY).is_file():
            found, used, declared = _campaign(p, warnings)
            specs += [s for s in declared if s not in specs]
            runs += found
            rest = [q for q in sorted(p.rglob("*.mcap")) if q.resolve() not in used]
            runs += [_from_log(q, warnings) for q in rest]
        else:
            runs += [_from_log(q, warnings) for q in find_logs([p])]
    if not runs:
        raise ConfigError("report: no runs found")
    _tell_apart(runs)
    return runs, warnings, specs


def _tell_apart(runs: list[ReportRun]) -> None:
    """Give runs of one scenario that share a label a suffix each: their log folder's name
    where those differ, ``#2``, ``#3`` … else (a figure's legend needs one entry each)."""
    groups: dict[tuple[str, str], list[ReportRun]] = {}
    for r in runs:
        groups.setdefault((r.scenario, r.label), []).append(r)
    for same in groups.values():
        if len(same) < 2:
            continue
        folders = [r.log_path.parent.name if r.log_path is not None else "" for r in same]
        distinct = all(folders) and len(set(folders)) == len(folders)
        for i, r in enumerate(same):
            r.suffix = f" ({folders[i]})" if distinct else (f" #{i + 1}" if i else "")
