"""A campaign's output folder: per-case results, the summary JSON and CSV, JUnit XML, tables.

Layout (what ``drillbench report`` reads; ``format`` fields version it)::

    OUT/
      campaign.yaml            the campaign file as given
      summary.json             drillbench.campaign/1: the campaign (axes, criteria,
                               heat maps), the run (executor, workers, times,
                               interrupted), counts, exit code, and every case in
                               matrix order (its record below, paths relative to OUT)
      summary.csv              one row per case: axes, verdict, status, the metrics,
                               the violated criteria, wall time, the MCAP path
      junit.xml                one testcase per case
      cases/<case_id>/
        result.json            drillbench.campaign.case/1: id, name, params (the
                               matrix point), config hash, resolved overrides,
                               status, error, verdict, checks (metric, bound,
                               limit, value, ok), metrics, timing, log (run.mcap)
        run.mcap               the case's log (the same layout as drillbench run's)

Verdicts: ``pass``, ``fail``, ``xfail`` (failed as expected: meets its expectation),
``xpass`` (expected to fail but passed: counts as a failure), ``error`` (crash or
timeout); ``verdict`` is ``null`` and ``status`` ``not_run`` for a case an interrupt
kept from running.  ``log`` paths are relative to the folder holding the record.

A case folder is ``<slug>-<first 8 hex of the config hash>``; ``--resume`` reuses a
``result.json`` whose ``config_hash`` matches and whose status is ``completed`` (the
verdict is evaluated again against the campaign's current criteria).
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import os
import socket
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.campaign.case import COMPLETED, CaseOutcome, metric_value
from bench.campaign.expand import Case
from bench.campaign.spec import ERROR, FAIL, METRICS, PASS, XFAIL, XPASS, Campaign
from bench.campaign.verdict import Verdict
from bench.config import override_text
from bench.errors import ConfigError
from bench.output import write_json

SUMMARY_FORMAT = "drillbench.campaign/1"
CASE_FORMAT = "drillbench.campaign.case/1"
CASES_DIR = "cases"
RESULT_NAME = "result.json"
NOT_RUN = "not_run"
VERDICTS = (PASS, FAIL, XFAIL, XPASS, ERROR)


@dataclass(frozen=True)
class CaseResult:
    """A case, what running it gave, and its verdict."""

    case: Case
    outcome: CaseOutcome
    verdict: Verdict
    resumed: bool = False

    @property
    def metrics(self) -> Mapping[str, Any]:
        """The run's metrics (empty when it did not complete)."""
        return self.outcome.metrics or {}


def case_dir(out: Path, case: Case) -> Path:
    """``OUT/cases/<case_id>``."""
    return out / CASES_DIR / case.case_id


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return _jsonable(value.item())
    return value


def case_record(result: CaseResult, relative_to: Path | None = None) -> dict[str, Any]:
    """The JSON record of a case (``result.json``; in the summary with paths from OUT)."""
    case, outcome, verdict = result.case, result.outcome, result.verdict
    mcap = None
    if outcome.mcap_path:
        path = Path(outcome.mcap_path)
        mcap = path.name if relative_to is None else os.path.relpath(path, relative_to)
    return {
        "format": CASE_FORMAT,
        "index": case.index,
        "id": case.case_id,
        "name": case.name,
        "config_hash": case.config_hash,
        "params": {k: _jsonable(v) for k, v in case.params},
        "scenario": case.scenario,
        "controller": case.controller,
        "disturbance_rejection": case.disturbance_rejection,
        "overrides": [override_text(o) for o in case.overrides],
        "bus": case.spec.bus,
        "clock": case.spec.clock,
        "status": outcome.status,
        "error": outcome.error,
        "verdict": verdict.verdict,
        "met_expectation": verdict.met,
        "expected_failure": case.expected_failure,
        "message": verdict.message,
        "criteria": [{"metric": c.metric, "max": c.max, "min": c.min} for c in case.criteria],
        "checks": [
            {"metric": c.metric, "bound": c.bound, "limit": c.limit, "value": c.value, "ok": c.ok}
            for c in verdict.checks
        ],
        "metrics": _jsonable(outcome.metrics) if outcome.metrics is not None else None,
        "wall_s": outcome.wall_s,
        "steps": outcome.steps,
        "frames": outcome.frames,
        "log": mcap,
        "resumed": result.resumed,
        "traceback": outcome.traceback,
    }


def write_case(out: Path, result: CaseResult) -> Path:
    """Write ``cases/<id>/result.json`` (the executor has already put the MCAP there)."""
    folder = case_dir(out, result.case)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / RESULT_NAME
    tmp = path.with_suffix(".json.tmp")
    write_json(tmp, case_record(result))
    os.replace(tmp, path)  # a result.json is whole or absent: resume trusts it
    return path


def load_previous(out: Path, cases: Sequence[Case]) -> dict[str, CaseOutcome]:
    """Outcomes already in ``out`` for these cases (by config hash; completed ones only)."""
    wanted = {c.config_hash: c for c in cases}
    found: dict[str, CaseOutcome] = {}
    folder = out / CASES_DIR
    if not folder.is_dir():
        return found
    for path in sorted(folder.glob(f"*/{RESULT_NAME}")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # a damaged record: the case runs again
        digest = record.get("config_hash")
        case = wanted.get(digest)
        if case is None or record.get("status") != COMPLETED or record.get("metrics") is None:
            continue
        mcap = path.parent / record["log"] if record.get("log") else None
        found[digest] = CaseOutcome(
            case_id=case.case_id,
            status=COMPLETED,
            metrics=record["metrics"],
            wall_s=float(record.get("wall_s") or 0.0),
            steps=int(record.get("steps") or 0),
            frames=int(record.get("frames") or 0),
            mcap_path=str(mcap) if mcap is not None and mcap.exists() else None,
        )
    return found


def counts(results: Sequence[CaseResult], total: int) -> dict[str, int]:
    """How many cases got each verdict (``not_run``: interrupted before they finished)."""
    out = dict.fromkeys(VERDICTS, 0)
    for r in results:
        out[r.verdict.verdict] += 1
    out["total"] = total
    out[NOT_RUN] = total - len(results)
    out["met_expectation"] = sum(1 for r in results if r.verdict.met)
    return out


def exit_code(results: Sequence[CaseResult], total: int, interrupted: bool) -> int:
    """0 when every case ran and met its expectation, 130 when interrupted, else 1."""
    if interrupted:
        return 130
    if len(results) < total or not all(r.verdict.met for r in results):
        return 1
    return 0


def _utc(ts: float | None) -> str | None:
    if ts is None:
        return None
    return dt.datetime.fromtimestamp(ts, dt.UTC).isoformat(timespec="seconds")


def write_summary(
    out: Path,
    campaign: Campaign,
    cases: Sequence[Case],
    results: Sequence[CaseResult],
    run: Mapping[str, Any],
    code: int,
) -> tuple[Path, Path]:
    """Write ``summary.json`` and ``summary.csv``; their paths."""
    by_id = {r.case.case_id: r for r in results}
    records = []
    for case in cases:
        r = by_id.get(case.case_id)
        if r is None:
            records.append(
                {
                    "index": case.index,
                    "id": case.case_id,
                    "name": case.name,
                    "config_hash": case.config_hash,
                    "params": {k: _jsonable(v) for k, v in case.params},
                    "status": NOT_RUN,
                    "verdict": None,
                    "expected_failure": case.expected_failure,
                }
            )
            continue
        record = case_record(r, relative_to=out)
        record.pop("traceback")
        record["folder"] = os.path.relpath(case_dir(out, case), out)
        records.append(record)
    summary = {
        "format": SUMMARY_FORMAT,
        "campaign": {
            "name": campaign.name,
            "description": campaign.description,
            "source": campaign.source,
            "axes": {a.key: [_jsonable(v) for v in a.values] for a in campaign.matrix},
            "defaults": {
                "clock": campaign.defaults.clock,
                "bus": campaign.defaults.bus,
                "control_period_ms": campaign.defaults.control_period_ms,
                "duration_s": campaign.defaults.duration_s,
                "timeout_s": campaign.defaults.timeout_s,
                "profile_hz": campaign.defaults.profile_hz,
                "disturbance_rejection": campaign.defaults.disturbance_rejection,
            },
            "criteria": [
                {"metric": c.metric, "max": c.max, "min": c.min} for c in campaign.criteria
            ],
            "heatmaps": [
                {"x": h.x, "y": h.y, "metric": h.metric, "panel": h.panel}
                for h in campaign.heatmaps
            ],
        },
        "run": dict(run),
        "counts": counts(results, len(cases)),
        "exit_code": code,
        "cases": records,
    }
    json_path = out / "summary.json"
    write_json(json_path, _jsonable(summary))
    csv_path = out / "summary.csv"
    axes = [a.key for a in campaign.matrix]
    header = ["index", "id", "name", *axes, "disturbance_rejection", "verdict", "status",
              "expected_failure", *METRICS, "violated", "error", "wall_s", "log"]  # fmt: skip
    try:
        with csv_path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            for case, record in zip(cases, records, strict=True):
                metrics = record.get("metrics") or {}
                violated = [
                    f"{c['metric']} {c['bound']} {c['limit']:g}"
                    for c in record.get("checks", [])
                    if not c["ok"]
                ]
                writer.writerow(
                    [case.index, case.case_id, case.name, *[_cell(case.param(k)) for k in axes],
                     case.disturbance_rejection, record.get("verdict") or "",
                     record["status"], case.expected_failure or "",
                     *[_cell(metrics.get(m)) for m in METRICS], "; ".join(violated),
                     record.get("error") or "", _cell(record.get("wall_s")),
                     record.get("log") or ""]
                )  # fmt: skip
    except OSError as err:
        raise ConfigError(f"{csv_path}: cannot write: {err.strerror}") from err
    return json_path, csv_path


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


# --------------------------------------------------------------------------- JUnit
def junit_xml(
    campaign: Campaign, cases: Sequence[Case], results: Sequence[CaseResult], wall_s: float
) -> ET.ElementTree:
    """JUnit XML: one testsuite, one testcase per case.

    ``failure`` for a failed case (every violated criterion with its value and limit)
    and for an unexpected pass; ``error`` for a crash or a timeout; ``skipped`` for an
    expected failure and for a case an interrupt kept from running.
    """
    by_id = {r.case.case_id: r for r in results}
    c = counts(results, len(cases))
    suite = ET.Element(
        "testsuite",
        {
            "name": f"drillbench.campaign.{campaign.name}",
            "tests": str(len(cases)),
            "failures": str(c[FAIL] + c[XPASS]),
            "errors": str(c[ERROR]),
            "skipped": str(c[XFAIL] + c[NOT_RUN]),
            "time": f"{wall_s:.3f}",
            "timestamp": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "hostname": socket.gethostname(),
        },
    )
    props = ET.SubElement(suite, "properties")
    for name, value in (("campaign", campaign.name), ("source", campaign.source)):
        ET.SubElement(props, "property", {"name": name, "value": value})
    for case in cases:
        r = by_id.get(case.case_id)
        tc = ET.SubElement(
            suite,
            "testcase",
            {
                "classname": f"drillbench.campaign.{campaign.name}.{Path(case.scenario).stem}",
                "name": case.name,
                "time": f"{r.outcome.wall_s:.3f}" if r is not None else "0",
            },
        )
        tprops = ET.SubElement(tc, "properties")
        for name, value in (("case_id", case.case_id), ("config_hash", case.config_hash)):
            ET.SubElement(tprops, "property", {"name": name, "value": value})
        if r is None:
            ET.SubElement(tc, "skipped", {"message": "not run (the campaign was interrupted)"})
            continue
        v = r.verdict
        violated = "\n".join(ch.describe() for ch in v.violated)
        if v.verdict == FAIL:
            n = len(v.violated)
            node = ET.SubElement(
                tc,
                "failure",
                {
                    "type": "CriteriaNotMet",
                    "message": f"{n} criteri{'on' if n == 1 else 'a'} violated: {v.message}",
                },
            )
            node.text = violated
        elif v.verdict == XPASS:
            node = ET.SubElement(tc, "failure", {"type": "UnexpectedPass", "message": v.message})
            node.text = "\n".join(ch.describe() for ch in v.checks)
        elif v.verdict == XFAIL:
            ET.SubElement(tc, "skipped", {"message": v.message})
        elif v.verdict == ERROR:
            kind = {"timeout": "Timeout", "disturbed": "Disturbed"}.get(
                r.outcome.status, "CaseError"
            )
            node = ET.SubElement(
                tc, "error", {"type": kind, "message": r.outcome.error or r.outcome.status}
            )
            node.text = r.outcome.traceback or r.outcome.error or ""
        if r.outcome.mcap_path:
            out = ET.SubElement(tc, "system-out")
            out.text = f"log: {r.outcome.mcap_path}"
    ET.indent(suite)
    return ET.ElementTree(suite)


def write_junit(tree: ET.ElementTree, path: Path) -> None:
    """Write the JUnit XML file."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tree.write(path, encoding="utf-8", xml_declaration=True)
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err.strerror}") from err


# --------------------------------------------------------------------------- tables
def _short(value: float | None) -> str:
    if value is None:
        return "never"
    if not math.isfinite(value):
        return "–"
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    if abs(value) >= 1000:
        return f"{value:.0f}"
    if abs(value) >= 100:
        return f"{value:.1f}"
    return f"{value:.2f}"


def _judged_metrics(cases: Sequence[Case]) -> list[str]:
    """The metrics any case has a criterion on, in first-seen order (the table columns)."""
    return list(dict.fromkeys(c.metric for case in cases for c in case.criteria))


def final_table(campaign: Campaign, cases: Sequence[Case], results: Sequence[CaseResult]) -> str:
    """One line per case: verdict, each criterion's value (``*`` where violated), why.

    Columns are the metrics any case is judged on; ``·`` where a case has no such criterion.
    """
    by_id = {r.case.case_id: r for r in results}
    metrics = _judged_metrics(cases)
    header = ["case", "verdict", *metrics, "wall s", "note"]
    rows = [header]
    for case in cases:
        r = by_id.get(case.case_id)
        if r is None:
            rows.append([case.name, NOT_RUN, *["" for _ in metrics], "", "interrupted"])
            continue
        judged = {c.metric for c in case.criteria}
        bad = {ch.metric for ch in r.verdict.violated}
        cells = []
        for m in metrics:
            if r.outcome.metrics is None:
                cells.append("")
            elif m not in judged:
                cells.append("·")
            else:
                shown = _short(metric_value(r.metrics, m))
                cells.append(shown + ("*" if m in bad else ""))
        note = r.outcome.error if r.verdict.verdict == ERROR else (case.expected_failure or "")
        if r.verdict.verdict == XPASS:
            note = "unexpected pass: " + (case.expected_failure or "expected to fail")
        if r.resumed:
            note = ("(resumed) " + note).strip()
        rows.append([case.name, r.verdict.verdict, *cells, f"{r.outcome.wall_s:.1f}", note or ""])
    widths = [max(len(row[i]) for row in rows) for i in range(len(header) - 1)]
    lines = []
    for i, row in enumerate(rows):
        fixed = "  ".join(
            cell.ljust(w) if j < 2 else cell.rjust(w)
            for j, (cell, w) in enumerate(zip(row[:-1], widths, strict=True))
        )
        lines.append(f"{fixed}  {row[-1]}".rstrip())
        if i == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)
