"""``drillbench report``: figures and a markdown page for recorded runs and campaigns.

Inputs (:func:`collect_runs`), any mix of:

* a log (``run.mcap``) or a run folder (``logs/<run>/``);
* a folder of logs (every ``.mcap`` below it);
* a campaign output folder (issue 8, :mod:`bench.campaign.results`): ``summary.json``
  next to one log per case.  What this reader takes from it::

      {"campaign": {"heatmaps": [{"x": "latency_ms", "y": "torque_lsb_nm",
                                  "metric": "rmse_rpm", "panel": "controller"}]},  # optional
       "cases": [{"params": {"latency_ms": 20, "torque_lsb_nm": 10, …},  # the matrix point
                  "scenario": "paper-b", "controller": "mid",          # or in params
                  "disturbance_rejection": false,
                  "verdict": "pass" | "fail" | "xfail" | "xpass" | "error" | null,
                  "status": "completed" | "not_run" | …,
                  "metrics": {…run metrics…},
                  "log": "cases/<id>/run.mcap"}]}      # relative to the folder; optional

  (``case`` is accepted for ``params``.)  A case whose log is missing still counts, with
  the summary's metrics; a log in the folder that no case names is a plain run.  The
  campaign's ``heatmaps`` are drawn; without them, latency × quantisation.

For a run without a campaign, ``latency_ms`` and ``torque_lsb_nm`` are read off the link
recorded in the log (command path), so a folder of plain runs that vary them draws the
heat map too.

Outputs (matplotlib, headless Agg) in ``--out DIR``:

``speeds_<scenario>.png``
    Like the paper's Figures 6-8: per controller one row, downhole and top-drive speed
    with the reference, and the motor torque (:func:`bench.review.plots.plot_runs`); with
    several runs of one controller the nominal one (least latency, then quantisation).
``radar.png``
    The metrics (docs/reference/metrics.md) per controller, one polar panel per
    scenario, plus compute time and,
    where a campaign varied the latency, the latency tolerance.  Every axis is scaled to
    the worst run of the panel and oriented so that the centre is best.
``heatmap_<scenario>.png``
    When the runs vary ``latency_ms`` and ``torque_lsb_nm``: one panel per controller,
    colour a metric (``residual_osc_rpm`` by default), failures crossed out.
``report.md`` and ``metrics.json``
    The metrics table (one row per run, as ``drillbench compare`` formats it) linking
    the figures; the same numbers as JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import ConfigError
from bench.review.report_figures import (
    HeatmapSpec,
    heatmap_figures,
    latency_tolerance,
    radar_figure,
    speed_figures,
)
from bench.review.report_runs import ReportRun, collect_runs, known


# =========================================================================== the page
def metrics_rows(runs: Sequence[ReportRun]) -> list[dict[str, Any]]:
    """One JSON-ready row per run (what ``metrics.json`` holds and the table shows)."""
    tolerance = latency_tolerance(runs)
    rows = []
    for r in runs:
        rows.append(
            {
                "label": r.label,
                "scenario": r.scenario,
                "controller": r.controller,
                "latency_ms": r.latency_ms if known(r.latency_ms) else None,
                "torque_lsb_nm": r.torque_lsb_nm if known(r.torque_lsb_nm) else None,
                "verdict": r.verdict,
                "status": r.status,
                "case": r.case,
                "log": str(r.log_path) if r.log_path else None,
                "latency_tolerance_ms": _finite_or_none(tolerance.get((r.scenario, r.controller))),
                "metrics": {k: v for k, v in r.metrics.items() if k != "windows"},
            }
        )
    return rows


def _finite_or_none(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The metrics table: one line per run, the columns of
    :data:`bench.campaign.compare.COLUMNS`."""
    from bench.campaign.compare import COLUMNS, metric_cell

    header = ["scenario", "run", *[h for _k, h, _f in COLUMNS], "verdict", "log"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        m = row["metrics"]
        cells = [row["scenario"], row["label"]]
        cells += [metric_cell(k, f, m.get(k, math.nan)) for k, _h, f in COLUMNS]
        cells.append(row["verdict"] or row["status"])
        cells.append(Path(row["log"]).parent.name if row["log"] else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass
class Report:
    """What :func:`make_report` wrote."""

    markdown: Path
    metrics_json: Path
    figures: list[Path]
    runs: list[ReportRun]
    warnings: list[str]


def make_report(
    paths: Sequence[str | Path], out: Path, *, heatmap_metric: str = "residual_osc_rpm"
) -> Report:
    """Collect the runs of ``paths`` and write the figures, ``report.md`` and ``metrics.json``."""
    from bench.output import write_json

    out = Path(out)
    runs, warnings, specs = collect_runs(paths)
    speeds = speed_figures(runs, out)
    radar = radar_figure(runs, out)
    heat = heatmap_figures(runs, out, specs or [HeatmapSpec(metric=heatmap_metric)])
    # the figures read the messages of lazily opened logs: what they met comes now
    warnings += [w for r in runs for w in r.log_warnings() if w not in warnings]
    rows = metrics_rows(runs)
    metrics_path = out / "metrics.json"
    write_json(metrics_path, {"runs": rows})
    lines = ["# drillbench report", ""]
    scen = sorted({r.scenario for r in runs})
    lines.append(
        f"{len(runs)} run(s), scenario(s) {', '.join(scen)}; numbers in "
        f"[metrics.json](metrics.json); definitions in drillbench's docs/reference/metrics.md "
        f"(worst set-point window; `never`: did not settle)."
    )
    lines += ["", "## Metrics", "", markdown_table(rows), ""]
    tolerance = latency_tolerance(runs)
    if tolerance:
        lines += ["Latency tolerance (largest command latency up to which every case passes):", ""]
        for (scenario, name), value in sorted(tolerance.items()):
            shown = f"{value:g} ms" if math.isfinite(value) else "none (fails at the least)"
            lines.append(f"* {scenario}, {name}: {shown}")
        lines.append("")
    if speeds:
        lines += ["## Speeds and torques", ""]
        for scenario, path in speeds.items():
            lines += [f"### {scenario}", "", f"![{scenario}: speeds and torques]({path.name})", ""]
    if radar is not None:
        lines += [
            "## Metrics per controller",
            "",
            "Each axis is scaled to the worst run of its scenario; the centre is best.",
            "",
            f"![radar chart of the metrics]({radar.name})",
            "",
        ]
    if heat:
        lines += ["## Robustness maps", ""]
        for (scenario, spec), path in heat.items():
            title = f"{scenario}: {spec.metric} over {spec.x} × {spec.y}"
            lines += [f"### {title}", "", f"![{title}]({path.name})", ""]
    if warnings:
        lines += ["## Warnings", "", *[f"* {w}" for w in warnings], ""]
    md = out / "report.md"
    try:
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text("\n".join(lines))
    except OSError as err:
        raise ConfigError(f"{md}: cannot write: {err.strerror}") from err
    figures = [*speeds.values(), *([radar] if radar else []), *heat.values()]
    return Report(md, metrics_path, figures, runs, warnings)
