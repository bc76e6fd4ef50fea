"""``drillbench report``: PNG figures that decode, a markdown table that says what
metrics.json says, and the latency × quantisation heat map for a campaign folder."""

from __future__ import annotations

import json
import math
import re
import shutil

import numpy as np
import pytest

from bench.campaign.compare import COLUMNS
from bench.cli.main import main
from bench.review.report_figures import latency_tolerance
from bench.review.report_runs import ReportRun

PNG = b"\x89PNG\r\n\x1a\n"


def _png_ok(path) -> None:
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == PNG
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
    assert float(np.ptp(image[..., :3])) > 0.1  # not a blank canvas


def _table(markdown: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in markdown.splitlines() if ln.startswith("| ")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return cells[0], cells[1:]


def _matches(cell: str, key: str, fmt: str, value) -> bool:
    if value is None:  # a settling time that never came, or a metric without its window
        return cell == ("never" if key == "settling_time_s" else "–")
    if isinstance(value, float) and not math.isfinite(value):
        return cell == "–"
    shown = value / 1000.0 if key.endswith(("_nm", "_nm_s")) else value  # shown in kN·m
    if fmt.endswith("%}"):  # a fraction shown as a percentage
        shown, cell = 100.0 * shown, cell.rstrip("%")
    decimals = int(re.search(r"\.(\d)[f%]", fmt).group(1)) if "." in fmt else 0
    return abs(float(cell) - shown) <= 0.5 * 10.0**-decimals + 1e-9


def _campaign(tmp_path, logs):
    """A campaign folder as issue 8 writes it: summary.json, one log per case (some
    cases metrics-only)."""
    folder = tmp_path / "campaign"
    cases = []
    for name in ("ztorque", "mid"):
        for latency in (0, 20, 50):
            for lsb in (0, 100):
                cid = f"paper-a_{name}_{latency}_{lsb}"
                worse = 1 + latency / 10 + lsb / 100
                entry = {
                    "id": cid,
                    "case": {"scenario": "paper-a", "controller": name, "latency_ms": latency,
                             "torque_lsb_nm": lsb},
                    "verdict": "pass" if latency < 50 or name == "mid" else "fail",
                    "metrics": {"overshoot_pct": 2.0 * worse, "settling_time_s": 1.5 * worse,
                                "residual_osc_rpm": 0.5 * worse, "stick_slip_events": 0,
                                "peak_torque_nm": 9000.0 + 100 * worse, "rms_torque_nm": 3000.0,
                                "rmse_rpm": 1.0 * worse, "compute_us_median": 12.0},
                }  # fmt: skip
                if name == "ztorque" and latency == 0 and lsb == 0:
                    (folder / "cases" / cid).mkdir(parents=True)
                    shutil.copy(logs["bus"] / "run.mcap", folder / "cases" / cid / "run.mcap")
                    entry["log"] = f"cases/{cid}/run.mcap"
                cases.append(entry)
    folder.mkdir(exist_ok=True)
    (folder / "summary.json").write_text(json.dumps({"name": "latency", "cases": cases}))
    return folder


def test_report_of_runs_writes_figures_and_a_table_matching_the_json(logs, tmp_path, capsys):
    out = tmp_path / "report"
    runs = [str(logs[n]) for n in ("sim_mid", "sim_ztorque", "bus")]
    assert main(["report", *runs, "--out", str(out)]) == 0
    assert "3 run(s)" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == {
        "report.md", "metrics.json", "speeds_paper-a.png", "radar.png"}  # fmt: skip
    for png in out.glob("*.png"):
        _png_ok(png)
    md = (out / "report.md").read_text()
    assert "](speeds_paper-a.png)" in md and "](radar.png)" in md
    header, rows = _table(md)
    data = json.loads((out / "metrics.json").read_text())["runs"]
    assert len(rows) == len(data) == 3
    keys = [(k, f) for k, _h, f in COLUMNS]
    assert header[2 : 2 + len(keys)] == [h for _k, h, _f in COLUMNS]
    for cells, row in zip(rows, data, strict=True):
        assert cells[0] == row["scenario"] and cells[1] == row["label"]
        for cell, (key, fmt) in zip(cells[2:], keys, strict=False):
            assert _matches(cell, key, fmt, row["metrics"][key]), (row["label"], key, cell)
    # the JSON holds the metrics recorded in the logs
    from bench.recording.logread import open_log

    recorded = {open_log(logs[n]).metrics()["rmse_rpm"] for n in ("sim_mid", "sim_ztorque", "bus")}
    assert {r["metrics"]["rmse_rpm"] for r in data} == recorded


def test_two_runs_of_one_law_get_a_label_each(logs, tmp_path):
    """sim_ztorque and bus are both ztorque on paper-a: the table, the JSON and the speeds
    figure's legend tell them apart by their folders."""
    from bench.review.report_figures import nominal_runs
    from bench.review.report_runs import collect_runs

    out = tmp_path / "report"
    assert main(["report", str(logs["sim_ztorque"]), str(logs["bus"]), "--out", str(out)]) == 0
    labels = [r["label"] for r in json.loads((out / "metrics.json").read_text())["runs"]]
    assert sorted(labels) == ["ztorque (bus)", "ztorque (sim_ztorque)"]
    runs, _, _ = collect_runs([logs["sim_ztorque"], logs["bus"]])
    assert len(nominal_runs(runs)) == 2  # both in the figure, one legend entry each


def test_a_campaign_folder_gets_the_latency_quantisation_heat_map(logs, tmp_path):
    folder = _campaign(tmp_path, logs)
    out = tmp_path / "report"
    assert main(["report", str(folder), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"heatmap_paper-a.png", "radar.png", "speeds_paper-a.png", "report.md"} <= names
    for png in out.glob("*.png"):
        _png_ok(png)
    md = (out / "report.md").read_text()
    assert "](heatmap_paper-a.png)" in md
    assert "* paper-a, ztorque: 20 ms" in md and "* paper-a, mid: 50 ms" in md
    _header, rows = _table(md)
    data = json.loads((out / "metrics.json").read_text())["runs"]
    assert len(rows) == len(data) == 12
    assert [c[-2] for c in rows] == [r["verdict"] for r in data]
    failed = [r for r in data if r["verdict"] == "fail"]
    assert {(r["controller"], r["latency_ms"]) for r in failed} == {("ztorque", 50.0)}


def test_no_heat_map_without_a_latency_quantisation_grid(logs, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(logs["bus"]), str(logs["bus_impaired"]), "--out", str(out)]) == 0
    assert not list(out.glob("heatmap_*"))


@pytest.mark.parametrize(
    ("verdicts", "expect"),
    [(["pass", "pass", "pass"], 50.0), (["pass", "fail", "pass"], 10.0), (["fail"] * 3, None)],
)
def test_latency_tolerance_is_the_last_latency_before_the_first_failure(verdicts, expect):
    runs = [
        ReportRun("s", "c", {}, latency_ms=lat, torque_lsb_nm=0.0, verdict=v)
        for lat, v in zip((10.0, 20.0, 50.0), verdicts, strict=True)
    ]
    got = latency_tolerance(runs)[("s", "c")]
    assert (math.isnan(got) and expect is None) or got == expect


def test_a_campaign_summary_as_the_campaign_writes_it(logs, tmp_path):
    """bench.campaign.results' layout: params, scenario/controller at the top, verdicts
    xfail/xpass/null, the campaign's own heat maps (here two)."""
    folder = tmp_path / "out"
    cases = []
    for name in ("ztorque", "softtorque"):
        for latency in (0, 40):
            for lsb in (0, 50):
                record = {
                    "id": f"{name}-{latency}-{lsb}",
                    "params": {"latency_ms": latency, "torque_lsb_nm": lsb},
                    "scenario": "paper-b",
                    "controller": name,
                    "disturbance_rejection": name == "softtorque",
                    "status": "completed",
                    "verdict": "xfail" if latency and name == "ztorque" else "pass",
                    "metrics": {"rmse_rpm": 1.0 + latency / 10, "residual_osc_rpm": 0.1,
                                "settling_time_s": None},
                }  # fmt: skip
                cases.append(record)
    cases[-1].update(status="not_run", verdict=None, metrics=None)
    cases[0].update(verdict="xpass")
    summary = {
        "format": "drillbench.campaign/1",
        "campaign": {"name": "latency", "heatmaps": [
            {"x": "latency_ms", "y": "torque_lsb_nm", "metric": "rmse_rpm", "panel": "controller"},
            {"x": "latency_ms", "y": "controller", "metric": "rmse_rpm", "panel": None}]},
        "cases": cases,
    }  # fmt: skip
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "report"
    assert main(["report", str(folder), "--out", str(out)]) == 0
    pngs = sorted(p.name for p in out.glob("heatmap_*.png"))
    assert pngs == ["heatmap_paper-b.png", "heatmap_paper-b_rmse_rpm_latency_ms_controller.png"]
    for png in out.glob("*.png"):
        _png_ok(png)
    data = json.loads((out / "metrics.json").read_text())["runs"]
    assert {r["controller"] for r in data} == {"ztorque", "softtorque + DR"}
    assert [r["verdict"] for r in data][:2] == ["xpass", "pass"]
    assert data[-1]["verdict"] == "not_run"
    md = (out / "report.md").read_text()
    # the criteria decide: xpass met them, xfail did not (whatever was expected)
    assert "* paper-b, ztorque: 0 ms" in md and "* paper-b, softtorque + DR: 40 ms" in md
