"""The example ECU (``examples/external_ecu/ecu.py``) gated by a campaign, as a user runs it:
a YAML file with ``controller: external:example`` and ``ecus.example.command``, and
``drillbench campaign`` as a subprocess; then ``replay``, ``report`` and ``export`` on
its logs.  The ECU is a stiff PI with stiff_pi's gains, so its cases match stiff_pi's
over the same wire to the set-point's resolution (the tolerance of
tests/bench/session/test_external_ecu.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.cli.main import main
from bench.recording.logread import open_log
from bench.units import rad_s_to_rpm
from tests.bench.campaign.helpers import summary
from tests.bench.session.helpers import START_TIMEOUT_S, Cli, alive
from tests.paths import REPO
from tests.timing import scaled

ECU = REPO / "examples" / "external_ecu" / "ecu.py"

#: A slow set-point ramp early on: something to judge in a few seconds that the ECU's
#: linear extrapolation of the 100 ms set-point samples follows (a fast mollifier ramp
#: does not: the second derivative between two samples shows in the torque).
SLOW_REFERENCE = [{"at_s": 0.2, "to_rpm": 30, "ramp_s": 3}]


def _write(folder: Path, **sections) -> Path:
    doc = {
        "name": "ecu",
        "matrix": {"scenario": ["paper-a", "paper-b"],
                   "controller": ["external:example", "stiff_pi"]},
        "ecus": {"example": {"command": ["{python}", str(ECU), "--interface", "{interface}",
                                         "--channel", "{channel}"]}},
        "defaults": {"bus": "remote", "duration_s": 4, "timeout_s": 300, "profile_hz": 1,
                     "set": {"reference": SLOW_REFERENCE}},
        "criteria": {"peak_torque_nm": {"max": 30000}, "stick_slip_events": {"max": 0}},
    }  # fmt: skip
    doc.update(sections)
    path = folder / "ecu.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _ecu_pids(out: Path) -> set[int]:
    """The pids of the ECUs the campaign started, from their logs' events."""
    pids = set()
    for mcap in out.glob("cases/*/run.mcap"):
        for text in open_log(mcap).table("/events")["message"]:
            if "ECU started, pid " in text:
                pids.add(int(text.split("ECU started, pid ")[1].split(":")[0]))
    return pids


@pytest.fixture(scope="module")
def ecu_campaign(tmp_path_factory):
    """The campaign run once: its folder and the CLI's exit status and output."""
    tmp = tmp_path_factory.mktemp("ecu")
    out = tmp / "out"
    cli = Cli(["campaign", str(_write(tmp)), "--out", str(out), "--workers", "2"])
    rc = cli.finish(START_TIMEOUT_S + 300)
    return out, rc, cli.out_text + cli.err_text


def test_an_ecu_campaign_matches_stiff_pi_gets_start_and_stop_and_leaves_nothing(ecu_campaign):
    out, rc, text = ecu_campaign
    assert rc == 0, text
    cases = summary(out)["cases"]
    assert len(cases) == 4
    by = {(Path(c["params"]["scenario"]).stem, c["params"]["controller"]): c for c in cases}
    for scenario in ("paper-a", "paper-b"):
        ecu, own = by[scenario, "external:example"], by[scenario, "stiff_pi"]
        assert ecu["verdict"] == own["verdict"] == "pass", (ecu, own)
        assert ecu["bus"] == own["bus"] == "remote"
        assert ecu["metrics"]["controller"] == "external:example"
        for metric in ("peak_torque_nm", "rms_torque_nm"):
            assert ecu["metrics"][metric] == pytest.approx(own["metrics"][metric], rel=0.01)
        # |rmse(a) - rmse(b)| <= max |a - b|: the speed's tolerance below
        for metric in ("rmse_rpm", "residual_osc_rpm"):
            assert ecu["metrics"][metric] == pytest.approx(own["metrics"][metric], abs=0.1)
        assert ecu["metrics"]["stick_slip_events"] == own["metrics"]["stick_slip_events"]
        log = open_log(out / ecu["log"])
        assert log.controller_name == "external:example"
        assert json.loads(log.run_info["controller_origin"])["kind"] == "external"
        got, want = log.run_result(), open_log(out / own["log"]).run_result()
        assert len(got) == len(want) == 400
        np.testing.assert_allclose(
            rad_s_to_rpm(got.omega_td_rad_s), rad_s_to_rpm(want.omega_td_rad_s), atol=0.1
        )
        np.testing.assert_allclose(
            rad_s_to_rpm(got.omega_dh_rad_s), rad_s_to_rpm(want.omega_dh_rad_s), atol=0.2
        )
        # START and STOP reached it; it answered every step and exited on STOP
        said = (out / ecu["log"]).parent.joinpath("ecu-stderr.txt").read_text()
        assert "ecu: BENCH_CTRL START" in said
        assert "BENCH_CTRL STOP after step 399: 400 commands, 0 faults" in said, said
    pids = _ecu_pids(out)
    assert len(pids) == 2
    assert not alive(pids)


def test_replay_report_and_export_work_on_an_ecu_cases_log(ecu_campaign, tmp_path, capsys):
    out, rc, text = ecu_campaign
    assert rc == 0, text
    record = next(c for c in summary(out)["cases"] if c["params"]["controller"] != "stiff_pi")
    mcap = out / record["log"]
    # the frames back on a bus (a loopback relay of its own)
    frames = Cli(["replay", str(mcap), "--bus", "remote", "--speed", "20"])
    assert frames.finish(START_TIMEOUT_S) == 0, frames.err_text
    sent = int(frames.out_text.split(" frames in ")[0].split()[-1])
    assert sent == len(open_log(mcap).table("/can/raw")["sim_time_ns"])
    # no law of the ECU's to re-run: exit 2, and how to compare one of the bench's
    assert main(["replay", str(mcap), "--controller"]) == 2
    err = capsys.readouterr().err
    assert "external:example (outside the bench): there is no law of it to replay" in err
    assert "--controller NAME" in err
    # one of the bench's laws on the inputs the ECU was given: stiff_pi, its gains, on
    # the exact reference where the ECU extrapolates 100 ms samples (on the mollifier
    # ramp's bend: ~0.01 rad/s, 100 N·m at kp 10000 N·m·s)
    compared = tmp_path / "replay.json"
    assert main(["replay", str(mcap), "--controller", "stiff_pi", "--json", str(compared)]) == 0
    shown = capsys.readouterr().out
    assert "external:example recorded, inputs from bus frames" in shown
    c = json.loads(compared.read_text())
    assert c["steps"] == 400
    assert c["max_abs_diff_nm"] < 200 and c["rms_diff_nm"] < 50, shown
    csv = tmp_path / "run.csv"
    assert main(["export", str(mcap), "--csv", str(csv)]) == 0
    rows = np.genfromtxt(csv, delimiter=",", names=True)
    assert len(rows) == 400
    assert main(["report", str(mcap), "--out", str(tmp_path / "report")]) == 0
    assert "external:example" in (tmp_path / "report" / "report.md").read_text()


def test_a_failing_and_a_deaf_ecu_are_case_errors_and_are_ended(tmp_path):
    """One ECU exits 4 at once (its status and last stderr line are the case's error); one
    never says READY (the case's timeout stops it; no process is left)."""
    crash = "import sys; print('ecu: cannot open can0', file=sys.stderr); sys.exit(4)"
    deaf = "import time; print('listening', flush=True); time.sleep(600)"
    path = _write(
        tmp_path,
        matrix={"scenario": ["paper-a"], "controller": ["external:crash", "external:deaf"]},
        ecus={"crash": {"command": ["{python}", "-c", crash]},
              "deaf": {"command": ["{python}", "-c", deaf]}},
        # the deaf one waits out its timeout; the crashing one must fail well inside it
        defaults={"bus": "remote", "duration_s": 1, "timeout_s": scaled(15), "profile_hz": 0},
    )  # fmt: skip
    out = tmp_path / "out"
    cli = Cli(["campaign", str(path), "--out", str(out), "--workers", "2"])
    assert cli.finish(START_TIMEOUT_S + 120) == 1, cli.err_text
    by = {c["params"]["controller"]: c for c in summary(out)["cases"]}
    assert by["external:crash"]["verdict"] == "error"
    assert by["external:crash"]["error"].startswith("EcuFailedError: external:crash: the ECU")
    assert "exited with status 4 before the bench's STOP" in by["external:crash"]["error"]
    assert by["external:crash"]["error"].endswith("its stderr's last line: ecu: cannot open can0")
    assert by["external:deaf"]["status"] == "timeout"
    deaf_dir = (out / by["external:deaf"]["log"]).parent
    assert (deaf_dir / "ecu-stdout.txt").read_text() == "listening\n"
    pids = _ecu_pids(out)
    assert len(pids) == 2
    assert not alive(pids)


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"defaults": {"bus": "virtual"}},
         "ecu.yaml: defaults.bus: virtual: external:example (matrix.controller[0]) is a process"),
        ({"defaults": {"bus": "none"}}, "ecu.yaml: defaults.bus: none: external:example"),
        ({"ecus": {}}, "ecu.yaml: matrix.controller[0]: external:example: no ecus.example"),
        ({"ecus": {"example": {"command": "python ecu.py"}}},
         "ecu.yaml: ecus.example.command: expected the command as a non-empty list"),
        ({"ecus": {"example": {"command": ["ecu", "{port}"]}}},
         "ecu.yaml: ecus.example.command[1]: unknown placeholder {port}; valid: {python}"),
        ({"ecus": {"example": {"command": ["ecu"], "timeout": 3}}},
         "ecu.yaml: ecus.example.timeout: unknown key; valid here: "),
        ({"ecus": {"example": {"command": ["ecu"], "exit_timeout_s": 0}}},
         "ecu.yaml: ecus.example.exit_timeout_s: "),
        ({"matrix": {"scenario": ["paper-a"], "controller": ["external"]}},
         "ecu.yaml: matrix.controller[0]: external needs a NAME in a campaign"),
    ],
)  # fmt: skip
def test_a_bad_ecu_campaign_is_exit_2_naming_the_file_and_key(tmp_path, capsys, change, expected):
    defaults = {"bus": "remote", "duration_s": 1}
    path = _write(tmp_path, **{"defaults": defaults, **change})
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err
    assert len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_the_example_campaign_loads_and_starts_the_ecu_next_to_it():
    from bench.campaign.expand import expand
    from bench.campaign.spec import load_campaign

    path = REPO / "examples" / "external_ecu" / "campaign.yaml"
    campaign = load_campaign(str(path))
    cases = [c for c in expand(campaign) if c.controller.startswith("external:")]
    assert cases and all(c.spec.ecu is not None for c in cases)
    ecu = cases[0].spec.ecu
    assert ecu.cwd == str(path.parent)
    argv = ecu.filled("remote", "ws://127.0.0.1:1/", 0)
    assert argv[0] == sys.executable and (path.parent / argv[1]).resolve() == ECU
