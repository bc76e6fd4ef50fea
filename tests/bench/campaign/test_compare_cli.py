"""``drillbench compare`` and ``drillbench perf controllers``: one command, table and figures."""

from __future__ import annotations

import argparse
import json

from bench.campaign.compare import Case, make_cases, markdown_table
from bench.cli.main import main
from bench.perf.controllers import run as perf_run


def test_compare_writes_a_table_json_and_one_figure_per_scenario(tmp_path, capsys):
    out = tmp_path / "cmp"
    code = main(
        [
            "compare",
            "--scenarios",
            "paper-a",
            "--controllers",
            "stiff_pi",
            "mid",
            "--duration",
            "35",
            "--jobs",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    table = (out / "metrics.md").read_text().splitlines()
    assert table[0].startswith("| scenario | controller | overshoot %")
    assert [line.split("|")[2].strip() for line in table[2:4]] == ["stiff_pi", "mid"]
    runs = json.loads((out / "metrics.json").read_text())["runs"]
    assert {r["controller"] for r in runs} == {"stiff_pi", "mid"}
    assert (out / "paper-a.png").stat().st_size > 10_000
    assert "| paper-a | mid |" in capsys.readouterr().out


def test_compare_set_changes_every_scenario_but_not_the_controller_block(tmp_path, capsys):
    """``--set 'actuator.drive={}'`` (the drive's dynamics) reaches every run: the applied
    torque of stiff_pi on paper-a is then the drive's lagged response, not the command, and
    the table says what was set; a ``controller`` key is refused up front, exit 2."""
    argv = ["compare", "--scenarios", "paper-a", "--controllers", "stiff_pi", "--jobs", "1",
            "--duration", "22", "--quiet"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "ideal")]) == 0
    assert main([*argv, "--set", "actuator.drive={}", "--out", str(tmp_path / "drive")]) == 0
    ideal, drive = (
        json.loads((tmp_path / d / "metrics.json").read_text())["runs"][0]
        for d in ("ideal", "drive")
    )
    simulated = tmp_path / "sim.json"
    sim = ["simulate", "paper-a", "--controller", "stiff_pi", "--duration", "22",
           "--set", "actuator.drive={}", "--quiet", "--metrics", str(simulated)]  # fmt: skip
    assert main(sim) == 0
    expected = json.loads(simulated.read_text())
    assert drive["torque_rate_rms_nm_s"] == expected["torque_rate_rms_nm_s"]
    assert drive["torque_rate_rms_nm_s"] != ideal["torque_rate_rms_nm_s"]
    table = (tmp_path / "drive" / "metrics.md").read_text()
    assert "* every run: `--set actuator.drive={}`" in table
    capsys.readouterr()
    code = main([*argv, "--set", "controller.kp_nms=1", "--out", str(tmp_path / "bad")])
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--set controller.kp_nms=1" in line and "--controllers" in line


def test_compare_unknown_controller_is_a_usage_error(tmp_path, capsys):
    code = main(["compare", "--controllers", "pid9000", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "pid9000" in err and "ztorque_ff" in err


def test_friction_scenarios_get_both_settings_and_only_the_files_own_block():
    cases = make_cases(["paper-a", "paper-c"], ["mid", "ztorque_ff"])
    assert [(c.scenario, c.controller, c.disturbance_rejection) for c in cases] == [
        ("paper-a", "mid", False),
        ("paper-a", "ztorque_ff", False),
        ("paper-c", "mid", False),
        ("paper-c", "mid", True),
        ("paper-c", "ztorque_ff", False),
        ("paper-c", "ztorque_ff", True),
    ]
    # paper-c.yaml's controller block is MID's: its low-pass, with DR as the case says
    assert dict(cases[3].params) == {"feedback_lowpass_hz": 0.5}
    assert cases[2].overrides == ["controller={name: mid, feedback_lowpass_hz: 0.5}"]
    assert cases[5].params == () and cases[5].overrides == [
        "controller={name: ztorque_ff, disturbance_rejection: true}"
    ]
    table = markdown_table([(cases[3], {"overshoot_pct": 1.0, "settling_time_s": None})])
    assert "never" in table and "* paper-c, mid: feedback_lowpass_hz=0.5" in table
    assert Case("paper-b", "mid", True).overrides == [
        "controller={name: mid, disturbance_rejection: true}"
    ]


def test_perf_controllers_rows_cover_every_controller_and_variant():
    rows = perf_run(argparse.Namespace(quick=True))
    import controllers

    assert {r["controller"] for r in rows} == set(controllers.names())
    variants = {(r["controller"], r["feedback"]) for r in rows}
    assert {("mid", "output"), ("recursive", "output"), ("ztorque_ff", "prediction"),
            ("mid", "absorption")} <= variants  # fmt: skip
    for row in rows:
        assert row["feedback"] in ("state", "output", "prediction", "absorption")
        if row["median_us"] is not None:
            assert 0 < row["median_us"] <= row["p99_us"]
