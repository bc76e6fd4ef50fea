"""Campaign files: matrix expansion, resolution of every case, and one-line errors."""

from __future__ import annotations

import pytest
import yaml

from bench.campaign.expand import expand, select
from bench.campaign.spec import SCENARIO_KEYS, build_campaign, builtin_names, load_campaign
from bench.cli.main import main
from bench.config import load_scenario
from bench.errors import ConfigError
from tests.bench.campaign.helpers import write_campaign


def _campaign(tmp_path, **sections):
    return load_campaign(str(write_campaign(tmp_path, **sections)))


def test_the_cases_are_the_product_of_the_matrix_in_file_order(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={
            "scenario": ["paper-a", "paper-b"],
            "controller": ["stiff_pi", "ztorque", "mid"],
            "latency_ms": [0, 20],
        },
    )
    cases = expand(campaign)
    assert len(cases) == 2 * 3 * 2
    assert [c.index for c in cases] == list(range(12))
    assert [dict(c.params) for c in cases[:3]] == [
        {"scenario": "paper-a", "controller": "stiff_pi", "latency_ms": 0.0},
        {"scenario": "paper-a", "controller": "stiff_pi", "latency_ms": 20.0},
        {"scenario": "paper-a", "controller": "ztorque", "latency_ms": 0.0},
    ]
    assert len({c.case_id for c in cases}) == 12
    assert len({c.config_hash for c in cases}) == 12
    assert cases[1].name == "paper-a/stiff_pi latency_ms=20"
    assert cases[1].case_id.startswith("paper-a_stiff_pi_latency_ms=20-")


def test_each_case_resolves_its_scenario_link_and_defaults(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={
            "scenario": ["paper-a"],
            "controller": ["ztorque"],
            "latency_ms": [30],
            "jitter_ms": [2],
            "torque_lsb_nm": [50],
            "controller.impedance_gain": [0.5],
            "string.sections[1].length_m": [140],
        },
        defaults={"duration_s": 7, "control_period_ms": 5, "set": {"seed": 3}},
    )
    (case,) = expand(campaign)
    doc = case.spec.scenario_document
    assert doc["duration_s"] == 7.0
    assert doc["control_period_s"] == 0.005
    assert doc["seed"] == 3
    assert doc["controller"] == {"name": "ztorque", "impedance_gain": 0.5}
    assert doc["string"]["sections"][1]["length_m"] == 140
    cmd = doc["link"]["command"]
    assert cmd["latency_s"] == pytest.approx(0.03)
    assert cmd["jitter_s"] == pytest.approx(0.002)
    assert cmd["torque_lsb_nm"] == 50.0
    # the same as drillbench run/simulate with these --set overrides
    again = load_scenario("paper-a", case.overrides)
    assert dict(again.document) == dict(doc)


def test_disturbance_rejection_auto_follows_compare_and_no_scenario_gets_a_tuning(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={
            "scenario": ["paper-a", "paper-b", "paper-c"],
            "controller": ["mid", "stiff_pi"],
        },
        defaults={"disturbance_rejection": "auto"},
        overrides=[{"match": {"controller": "stiff_pi"}, "set": {"disturbance_rejection": "off"}}],
    )
    cases = {(c.param("scenario"), c.controller): c for c in expand(campaign)}
    ctrl = {k: dict(c.spec.scenario_document["controller"]) for k, c in cases.items()}
    assert ctrl[("paper-a", "mid")] == {"name": "mid"}  # no friction: no rejection
    assert ctrl[("paper-b", "mid")] == {"name": "mid", "disturbance_rejection": True}
    # C's only adjustment is paper-c.yaml's own controller block (MID's low-pass), kept
    # for its law; nothing is keyed by the scenario's name
    assert ctrl[("paper-c", "mid")] == {
        "name": "mid",
        "disturbance_rejection": True,
        "feedback_lowpass_hz": 0.5,
    }
    assert ctrl[("paper-c", "stiff_pi")] == {"name": "stiff_pi"}
    assert cases[("paper-b", "mid")].name == "paper-b/mid + DR"
    assert cases[("paper-b", "stiff_pi")].name == "paper-b/stiff_pi"


def test_a_scenario_file_that_turns_the_rejection_on_is_overridden_by_the_case(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={"scenario": ["paper-c"], "controller": ["mid"], "disturbance_rejection": ["off"]},
    )
    (case,) = expand(campaign)
    block = dict(case.spec.scenario_document["controller"])
    assert block == {"name": "mid", "disturbance_rejection": False, "feedback_lowpass_hz": 0.5}


def test_overrides_merge_criteria_per_metric_and_drop_with_null(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={"scenario": ["paper-a", "paper-b"], "controller": ["stiff_pi"]},
        criteria={"residual_osc_rpm": {"max": 5}, "overshoot_pct": {"max": 5}},
        overrides=[
            {"match": {"scenario": "paper-b"}, "criteria": {"overshoot_pct": None}},
            {
                "match": {"scenario": ["paper-b"], "controller": "stiff_pi"},
                "criteria": {"residual_osc_rpm": {"max": 60, "min": 1}},
            },
        ],
        expect_fail=[{"scenario": "paper-b", "reason": "stick-slip"}],
    )
    a, b = expand(campaign)
    assert [(c.metric, c.max, c.min) for c in a.criteria] == [
        ("residual_osc_rpm", 5.0, None),
        ("overshoot_pct", 5.0, None),
    ]
    assert [(c.metric, c.max, c.min) for c in b.criteria] == [("residual_osc_rpm", 60.0, 1.0)]
    assert a.expected_failure is None
    assert b.expected_failure == "stick-slip"


def test_filter_selects_by_axis_glob_number_and_name(tmp_path):
    campaign = _campaign(
        tmp_path,
        matrix={
            "scenario": ["paper-a", "paper-b"],
            "controller": ["stiff_pi", "ztorque", "ztorque_ff"],
            "latency_ms": [0, 20],
        },
    )
    cases = expand(campaign)

    def names(expr):
        return [c.name for c in select(cases, expr, campaign.axes)]

    assert names("scenario=paper-b controller=ztorque_ff latency_ms=20.0") == [
        "paper-b/ztorque_ff latency_ms=20"
    ]
    assert len(names("controller=z*")) == 8
    assert len(names("controller!=z* latency_ms=0")) == 2
    assert names("paper-a/stiff_pi") == [
        "paper-a/stiff_pi latency_ms=0",
        "paper-a/stiff_pi latency_ms=20",
    ]
    with pytest.raises(ConfigError, match="'speed' is not a matrix key"):
        select(cases, "speed=3", campaign.axes)
    with pytest.raises(ConfigError, match="no case matches"):
        select(cases, "controller=mid", campaign.axes)


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"colour": "red"}, r"tiny\.yaml: colour: unknown key"),
        (
            {"matrix": {"scenario": ["paper-a"], "controllers": ["mid"]}},
            r"tiny\.yaml: matrix\.controllers: unknown key",
        ),
        (
            {"matrix": {"controller": ["mid"]}},
            r"tiny\.yaml: matrix\.scenario: missing required key",
        ),
        (
            {"matrix": {"scenario": "paper-a"}},
            r"tiny\.yaml: matrix\.scenario: expected a non-empty list",
        ),
        (
            {"matrix": {"scenario": ["paper-a"], "latency_ms": [-5]}},
            r"matrix\.latency_ms\[0\]: must be >= 0",
        ),
        (
            {"criteria": {"overshoot": {"max": 5}}},
            r"tiny\.yaml: criteria\.overshoot: unknown metric",
        ),
        (
            {"criteria": {"overshoot_pct": {"maximum": 5}}},
            r"criteria\.overshoot_pct\.maximum: unknown key",
        ),
        (
            {"criteria": {"overshoot_pct": {"max": 1, "min": 2}}},
            r"criteria\.overshoot_pct: min=2 exceeds max=1",
        ),
        ({"defaults": {"duration": 3}}, r"tiny\.yaml: defaults\.duration: unknown key"),
        ({"defaults": {"bus": "can0"}}, r"tiny\.yaml: defaults\.bus: bus 'can0'"),
        (
            {"defaults": {"clock": "realtime"}},
            r"defaults\.bus: bus virtual: the in-process bus runs lockstep only",
        ),
        (
            {"overrides": [{"match": {"latency_ms": 0}, "criteria": {}}]},
            r"overrides\[0\]\.match\.latency_ms: not a matrix key",
        ),
        (
            {"overrides": [{"match": {"controller": "mdi"}, "criteria": {"rmse_rpm": {"max": 1}}}]},
            r"overrides\[0\]\.match\.controller: 'mdi' is not in matrix\.controller",
        ),
        (
            {"overrides": [{"match": {"controller": "ztorque"}, "when": 1}]},
            r"overrides\[0\]\.when: unknown key",
        ),
        (
            {"expect_fail": [{"controller": "mid"}]},
            r"expect_fail\[0\]\.controller: 'mid' is not in matrix\.controller",
        ),
        (
            {
                "report": {
                    "heatmaps": [{"x": "latency_ms", "y": "controller", "metric": "rmse_rpm"}]
                }
            },
            r"report\.heatmaps\[0\]\.x: 'latency_ms' is not a matrix key",
        ),
        (
            {"criteria": {"residual_osc_rpm": {"max": -1}}},
            r"criteria\.residual_osc_rpm\.max: max=-1 can never be met: residual_osc_rpm is >= 0",
        ),
        (
            {
                "overrides": [
                    {
                        "match": {"scenario": "paper-a"},
                        "criteria": {"stick_slip_events": {"max": -0.5}},
                    }
                ]
            },
            r"overrides\[0\]\.criteria\.stick_slip_events\.max: max=-0\.5 can never be met",
        ),
        (
            {
                "matrix": {
                    "scenario": ["paper-a"],
                    "latency_ms": list(range(1000)),
                    "jitter_ms": list(range(10)),
                }
            },
            r"matrix\.jitter_ms: the matrix has 10000 cases so far; at most 5000",
        ),
        (
            {"matrix": {"scenario": ["paper-a"], "latency_ms": list(range(1001))}},
            r"matrix\.latency_ms: 1001 entries; at most 1000",
        ),
        (
            {"matrix": {"scenario": ["paper-a"], "latency_ms": [1e6]}},
            r"matrix\.latency_ms\[0\]: must be <= 10000 ms, got 1e\+06",
        ),
        ({"defaults": {"timeout_s": 0}}, r"defaults\.timeout_s: must be > 0 s, got 0"),
        (
            {"defaults": {"control_period_ms": 1e-9}},
            r"defaults\.control_period_ms: must be >= 0\.1 ms",
        ),
        ({"defaults": {"profile_hz": 1e9}}, r"defaults\.profile_hz: must be <= 1000 Hz"),
    ],
)
def test_a_bad_campaign_file_is_one_line_naming_file_and_key(tmp_path, change, expected):
    with pytest.raises(ConfigError, match=expected) as info:
        _campaign(tmp_path, **change)
    assert "\n" not in str(info.value) and len(str(info.value)) <= 300, str(info.value)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("name: x\nname: y\nmatrix: {scenario: [paper-a]}\n", "line 2: duplicate key 'name'"),
        (b"name: \xff\nmatrix: {scenario: [paper-a]}\n", "line 1: not UTF-8 text (byte 0xff"),
        (
            "name: x\nmatrix: " + "{a: " * 200 + "1" + "}" * 200 + "\n",
            "line 2: nested deeper than 32",
        ),
        ("- a\n- b\n", "a campaign must be a YAML mapping"),
    ],
)
def test_a_campaign_file_beyond_the_limits_is_one_line(tmp_path, capsys, text, expected):
    path = tmp_path / "raw.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"raw.yaml: {expected}" in err and len(err.splitlines()) == 1, err


def test_a_case_whose_scenario_does_not_validate_names_the_campaign_and_the_case(tmp_path):
    campaign = _campaign(
        tmp_path, matrix={"scenario": ["paper-a"], "controller": ["stiff_pi", "nosuchlaw"]}
    )
    with pytest.raises(ConfigError, match=r"tiny\.yaml: case 1 \(paper-a_nosuchlaw\): .*nosuchlaw"):
        expand(campaign)


def test_the_cli_exits_2_with_one_line_for_a_bad_campaign(tmp_path, capsys):
    path = write_campaign(tmp_path, criteria={"peak_torque": {"max": 1}})
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drillbench campaign: error: ")
    assert "tiny.yaml: criteria.peak_torque: unknown metric" in err
    assert "\n" not in err
    assert not (tmp_path / "out").exists()  # nothing ran
    assert main(["campaign", str(tmp_path / "missing.yaml")]) == 2
    assert main(["campaign", "no-such-builtin"]) == 2


def test_the_builtin_campaigns_load_and_expand():
    assert {"paper", "latency"} <= set(builtin_names())
    paper = expand(load_campaign("paper"))
    assert len(paper) == 3 * 6
    assert {c.controller for c in paper} == {
        "stiff_pi", "softtorque", "ztorque", "ztorque_ff", "mid", "recursive",
    }  # fmt: skip
    expected = {c.name for c in paper if c.expected_failure is not None}
    # the paper's baselines everywhere, our own laws only where
    # docs/background/results.md says they miss
    assert {n for n in expected if n.startswith("paper-a")} == {
        "paper-a/stiff_pi", "paper-a/softtorque", "paper-a/ztorque",
    }  # fmt: skip
    assert "paper-b/ztorque_ff + DR" not in expected
    assert "paper-c/ztorque_ff + DR" not in expected
    assert "paper-c/mid + DR" not in expected
    # every proposed law meets the criteria: only the baselines are expected to fail
    assert {c.controller for c in paper if c.expected_failure is not None} == {
        "stiff_pi", "softtorque", "ztorque",
    }  # fmt: skip
    latency = load_campaign("latency")
    assert {"latency_ms", "torque_lsb_nm", "controller"} <= set(latency.axes)
    assert latency.heatmaps and latency.heatmaps[0].x == "latency_ms"


def test_scenario_paths_may_start_with_every_top_level_scenario_key():
    doc = load_scenario("paper-c").document
    assert set(doc) <= set(SCENARIO_KEYS)
    with pytest.raises(ConfigError, match=r"defaults\.set\.foo: unknown key"):
        build_campaign(
            yaml.safe_load("name: x\nmatrix: {scenario: [paper-a]}\ndefaults: {set: {foo: 1}}"),
            "x.yaml",
            "x.yaml",
        )


def test_a_scenario_file_is_found_next_to_the_campaign(tmp_path, monkeypatch):
    source = load_scenario("paper-a")
    doc = dict(source.document)
    doc["name"] = "short-a"
    (tmp_path / "short-a.yaml").write_text(yaml.safe_dump(doc))
    campaign = _campaign(tmp_path, matrix={"scenario": ["short-a.yaml"], "controller": ["mid"]})
    monkeypatch.chdir("/")  # not found from the working directory: beside the campaign
    (case,) = expand(campaign)
    assert case.spec.scenario_document["name"] == "short-a"
    assert case.name == "short-a/mid"


def test_a_folder_named_like_a_built_in_does_not_hide_it(tmp_path, monkeypatch, capsys):
    """`drillbench campaign paper` run where an earlier run left a folder ./paper, and a
    scenario likewise; a path that names the folder is still refused as no file."""
    (tmp_path / "paper").mkdir()
    (tmp_path / "paper-a").mkdir()
    monkeypatch.chdir(tmp_path)
    assert main(["campaign", "paper", "--list"]) == 0
    assert "18 of 18 cases" in capsys.readouterr().out
    assert load_scenario("paper-a").name == "paper-a"
    assert main(["campaign", "./paper", "--list"]) == 2
    assert "./paper: no such campaign file" in capsys.readouterr().err
