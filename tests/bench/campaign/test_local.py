"""``drillbench campaign`` end to end with the local executor: verdicts, exit codes, JUnit,
summary, one log per case, resume, crashing and hanging cases, the transports."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from bench.campaign.case import FAULT_ENV
from bench.cli.main import main
from bench.config import load_scenario
from bench.errors import ConfigError
from bench.recording.logread import open_log
from bench.session.loop import simulate
from bench.session.metrics import compute_metrics
from tests.bench.campaign.helpers import (
    EARLY_REFERENCE,
    by_controller,
    comparable,
    summary,
    write_campaign,
)

#: ztorque misses two criteria on purpose; stiff_pi meets them.
STRICT_FOR_ZTORQUE = [
    {
        "match": {"controller": "ztorque"},
        "criteria": {"peak_torque_nm": {"max": 1}, "rmse_rpm": {"max": 0.001}},
    }
]


def _run(path, out, *extra):
    return main(["campaign", str(path), "--out", str(out), "--workers", "2", *extra])


def _junit(path):
    root = ET.parse(path).getroot()
    assert root.tag == "testsuite"
    return root, {tc.get("name"): tc for tc in root.iter("testcase")}


def test_a_failed_case_gives_exit_1_junit_failures_summary_and_a_log_per_case(tmp_path, capsys):
    path = write_campaign(tmp_path, overrides=STRICT_FOR_ZTORQUE)
    out = tmp_path / "out"
    assert _run(path, out, "--junit", str(tmp_path / "junit.xml")) == 1
    text = capsys.readouterr().out
    assert "paper-a/ztorque" in text
    assert "FAILED: 1/2 cases met their expectation (1 pass, 1 fail)" in text

    root, tcs = _junit(tmp_path / "junit.xml")
    assert (root.get("tests"), root.get("failures"), root.get("errors")) == ("2", "1", "0")
    passed = tcs["paper-a/stiff_pi"]
    assert [child.tag for child in passed] == ["properties", "system-out"]
    failure = tcs["paper-a/ztorque"].find("failure")
    assert failure.get("type") == "CriteriaNotMet"
    assert failure.get("message").startswith("2 criteria violated")
    lines = failure.text.splitlines()
    rec = by_controller(out)
    peak = rec["ztorque"]["metrics"]["peak_torque_nm"]
    name, _, rest = lines[0].partition(" = ")
    value, _, limit = rest.partition(" > ")
    assert (name, limit) == ("peak_torque_nm", "max 1")
    assert float(value) == pytest.approx(peak, rel=1e-3)
    assert lines[1].startswith("rmse_rpm = ") and lines[1].endswith(" > max 0.001")
    assert (out / "junit.xml").read_bytes() == (tmp_path / "junit.xml").read_bytes()

    s = summary(out)
    assert s["format"] == "drillbench.campaign/1"
    assert s["exit_code"] == 1
    assert s["counts"]["pass"] == 1 and s["counts"]["fail"] == 1
    assert s["campaign"]["axes"] == {"scenario": ["paper-a"], "controller": ["stiff_pi", "ztorque"]}
    assert [c["verdict"] for c in s["cases"]] == ["pass", "fail"]
    with (out / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["verdict"] for r in rows] == ["pass", "fail"]
    assert rows[1]["violated"] == "peak_torque_nm max 1; rmse_rpm max 0.001"
    assert float(rows[1]["peak_torque_nm"]) == peak

    for record in s["cases"]:
        log = open_log(out / record["log"])
        assert log.status == "completed"
        assert log.metrics()["peak_torque_nm"] == record["metrics"]["peak_torque_nm"]
        assert len(log.table("/plant/truth")) == 300  # 3 s at 10 ms
        assert len(log.table("/can/raw")) >= 3 * 300
        assert (
            json.loads((out / record["folder"] / "result.json").read_text())["verdict"]
            == (record["verdict"])
        )


def test_exit_0_with_an_expected_failure_and_1_with_an_unexpected_pass(tmp_path):
    path = write_campaign(
        tmp_path,
        overrides=STRICT_FOR_ZTORQUE,
        expect_fail=[{"controller": "ztorque", "reason": "too strict on purpose"}],
    )
    assert _run(path, tmp_path / "a") == 0
    root, tcs = _junit(tmp_path / "a" / "junit.xml")
    assert (root.get("failures"), root.get("skipped")) == ("0", "1")
    skipped = tcs["paper-a/ztorque"].find("skipped").get("message")
    assert "too strict on purpose" in skipped and "rmse_rpm" in skipped

    path = write_campaign(tmp_path, expect_fail=[{"controller": "ztorque"}])
    assert _run(path, tmp_path / "b") == 1
    _, tcs = _junit(tmp_path / "b" / "junit.xml")
    assert tcs["paper-a/ztorque"].find("failure").get("type") == "UnexpectedPass"
    assert by_controller(tmp_path / "b")["ztorque"]["verdict"] == "xpass"


def test_an_in_process_case_is_the_wire_loop_and_its_latency_is_exact(tmp_path):
    path = write_campaign(
        tmp_path,
        matrix={"scenario": ["paper-a"], "controller": ["stiff_pi"], "latency_ms": [0, 50]},
    )
    out = tmp_path / "out"
    assert _run(path, out) == 0
    cases = summary(out)["cases"]
    scenario = load_scenario(
        "paper-a", [f"reference={json.dumps(EARLY_REFERENCE)}", "duration_s=3"]
    )
    reference = simulate(scenario, wire=True)
    expected = compute_metrics(reference, scenario.reference, scenario.torque_limit_nm)
    assert comparable(cases[0]["metrics"]) == comparable(json.loads(json.dumps(expected)))
    # 50 ms at a 10 ms period: the plant applies each command exactly 5 steps later
    log = open_log(out / cases[1]["log"])
    applied = log.table("/plant/truth")["tau_motor_nm"]
    sent = log.table("/controller/io")["torque_nm"]
    assert np.all(applied[:5] == 0.0)
    assert np.allclose(applied[5:], sent[:-5], atol=0.05)  # the frame's 0.1 N·m


def test_a_bus_less_case_gives_the_virtual_bus_metrics_without_frames(tmp_path):
    """``bus: none`` (the bus-less loop, the frames' encoding kept): the same metrics as the
    virtual bus, bit for bit, with a law that reads the measured torques (ztorque) and one
    with a link delay; no frame, and the log says there was no bus."""
    matrix = {"scenario": ["paper-a"], "controller": ["ztorque"], "latency_ms": [0, 30]}
    virtual = write_campaign(tmp_path, name="virtual", matrix=matrix)
    bus_less = write_campaign(
        tmp_path,
        name="bus-less",
        matrix=matrix,
        defaults={
            "duration_s": 3,
            "bus": "none",
            "profile_hz": 1,
            "set": {"reference": EARLY_REFERENCE},
        },
    )
    assert _run(virtual, tmp_path / "v") == 0
    assert _run(bus_less, tmp_path / "n") == 0
    on_bus, off_bus = summary(tmp_path / "v")["cases"], summary(tmp_path / "n")["cases"]
    assert len(on_bus) == len(off_bus) == 2
    for a, b in zip(on_bus, off_bus, strict=True):
        assert a["params"] == b["params"]
        assert comparable(a["metrics"]) == comparable(b["metrics"])
        assert a["frames"] > 0 and b["frames"] == 0 and b["bus"] == "none"
        assert open_log(tmp_path / "n" / b["log"]).bus == "none"


def test_resume_skips_finished_cases_and_reruns_changed_ones(tmp_path, capsys):
    path = write_campaign(tmp_path)
    out = tmp_path / "out"
    assert _run(path, out) == 0
    first = by_controller(out)
    logs = {k: (out / r["log"]).stat().st_mtime_ns for k, r in first.items()}
    # tighter criteria and a changed ztorque case: only ztorque runs again
    write_campaign(
        tmp_path,
        matrix={"scenario": ["paper-a"], "controller": ["stiff_pi", "ztorque"]},
        overrides=[
            {"match": {"controller": "ztorque"}, "set": {"controller.impedance_gain": 0.5}},
            {"match": {"controller": "stiff_pi"}, "criteria": {"peak_torque_nm": {"max": 1}}},
        ],
    )
    capsys.readouterr()
    assert _run(path, out, "--resume") == 1  # stiff_pi now fails its new criterion
    text = capsys.readouterr().out
    assert "(1 resumed)" in text
    second = by_controller(out)
    assert second["stiff_pi"]["resumed"] and second["stiff_pi"]["verdict"] == "fail"
    assert second["stiff_pi"]["metrics"] == first["stiff_pi"]["metrics"]
    assert (out / second["stiff_pi"]["log"]).stat().st_mtime_ns == logs["stiff_pi"]
    assert not second["ztorque"]["resumed"]
    assert second["ztorque"]["config_hash"] != first["ztorque"]["config_hash"]
    assert summary(out)["run"]["resumed"] == 1


@pytest.mark.parametrize(
    ("kind", "status", "error"),
    [
        ("raise", "error", "InjectedCaseFaultError: injected fault in case paper-a_ztorque"),
        ("exit", "error", "case process exited with status 3 without a result"),
        ("hang", "timeout", "exceeded its timeout of 10 s"),
    ],
)
def test_a_crashing_or_hanging_case_is_an_error_and_the_campaign_goes_on(
    tmp_path, monkeypatch, kind, status, error
):
    monkeypatch.setenv(FAULT_ENV, f"*ztorque*:{kind}")
    path = write_campaign(
        tmp_path,
        matrix={"scenario": ["paper-a"], "controller": ["ztorque", "stiff_pi", "softtorque"]},
        defaults={
            "duration_s": 2,
            # the hung case waits its whole timeout; the others must finish inside it on
            # a loaded machine (1.5 s was overrun at load 14)
            "timeout_s": 10 if kind == "hang" else 60,
            "profile_hz": 0,
            "set": {"reference": EARLY_REFERENCE},
        },
    )
    out = tmp_path / "out"
    # one worker: the other cases run after the broken one
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1"]) == 1
    rec = by_controller(out)
    assert rec["ztorque"]["verdict"] == "error"
    assert rec["ztorque"]["status"] == status
    assert rec["ztorque"]["error"].startswith(error)
    seen = {k: (v["verdict"], v.get("status"), v.get("error")) for k, v in rec.items()}
    assert rec["stiff_pi"]["verdict"] == rec["softtorque"]["verdict"] == "pass", seen
    root, tcs = _junit(out / "junit.xml")
    assert root.get("errors") == "1"
    node = tcs["paper-a/ztorque"].find("error")
    assert node.get("type") == ("Timeout" if kind == "hang" else "CaseError")
    assert node.get("message").startswith(error)
    if kind == "raise":
        assert "Traceback" in node.text and "InjectedCaseFaultError" in node.text
        assert open_log(out / rec["ztorque"]["log"]).status == "error"  # finalised


def test_the_result_does_not_depend_on_the_workers_or_the_transport(tmp_path):
    path = write_campaign(tmp_path)
    assert main(["campaign", str(path), "--out", str(tmp_path / "one"), "--workers", "1"]) == 0
    assert main(["campaign", str(path), "--out", str(tmp_path / "two"), "--workers", "2"]) == 0
    one, two = by_controller(tmp_path / "one"), by_controller(tmp_path / "two")
    for name in ("stiff_pi", "ztorque"):
        assert comparable(one[name]["metrics"]) == comparable(two[name]["metrics"])
    # the HIL paths: node processes and a loopback relay of the case's own, or a udp bus
    for kind in ("remote", "udp"):
        hil = write_campaign(
            tmp_path,
            name=f"hil-{kind}",
            matrix={"scenario": ["paper-a"], "controller": ["ztorque"]},
            defaults={
                "duration_s": 3,
                "bus": kind,
                "profile_hz": 1,
                "set": {"reference": EARLY_REFERENCE},
            },
        )
        assert main(["campaign", str(hil), "--out", str(tmp_path / kind)]) == 0
        case = by_controller(tmp_path / kind)["ztorque"]
        assert case["bus"] == kind
        assert comparable(one["ztorque"]["metrics"]) == comparable(case["metrics"])
        bus = open_log(tmp_path / kind / case["log"]).bus
        assert bus.startswith(f"{kind}:")
        assert "127.0.0.1" in bus if kind == "remote" else "drillbench-udp-" in bus


def test_on_a_shared_bus_each_worker_slot_has_its_own_node_offset(tmp_path, monkeypatch):
    """No two cases that run at once on one SocketCAN bus share frame ids."""
    from bench.campaign import executors as campaign_exec
    from bench.campaign.case import CaseOutcome
    from bench.campaign.expand import expand
    from bench.campaign.spec import load_campaign

    running: dict[int, str] = {}
    seen: list[tuple[str, int, tuple[int, ...]]] = []

    class FakeProcess:
        def __init__(self, spec, out_dir):
            self.spec, self.polls = spec, 0
            self.readable, self.elapsed_s = False, 0.0

        def start(self):
            offset = self.spec.node_offset
            assert offset not in running, f"offset {offset} in use by {running[offset]}"
            running[offset] = self.spec.case_id
            seen.append((self.spec.case_id, offset, tuple(sorted(running))))
            return self

        def poll(self):
            self.polls += 1
            if self.polls < 1 + len(seen) % 3:  # finish at different times
                return None
            running.pop(self.spec.node_offset)
            return CaseOutcome(self.spec.case_id, "completed", metrics={})

        def check_timeout(self):
            pass

    monkeypatch.setattr(campaign_exec, "CaseProcess", FakeProcess)
    path = write_campaign(
        tmp_path,
        matrix={
            "scenario": ["paper-a"],
            "controller": ["stiff_pi", "ztorque"],
            "latency_ms": [0, 10, 20, 30],
        },
        defaults={"bus": "socketcan:vcan0", "duration_s": 1},
    )
    cases = expand(load_campaign(str(path)))
    jobs = [campaign_exec.Job(c, tmp_path / c.case_id) for c in cases]
    done = []
    campaign_exec.LocalExecutor(3).run(jobs, lambda case, outcome: done.append(case.case_id))
    assert sorted(done) == sorted(c.case_id for c in cases)
    assert {offset for _, offset, _ in seen} == {0, 1, 2}
    assert max(len(at_once) for _, _, at_once in seen) == 3
    with pytest.raises(ConfigError, match="holds 16 node offsets"):
        campaign_exec.make_executor("local", 17, bus="socketcan:vcan0")
