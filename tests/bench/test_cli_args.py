"""Defects a user met on the command line, tested through a YAML file and ``drillbench``."""

from __future__ import annotations

import csv

import pytest
import yaml

from bench.cli.main import main
from bench.config import load_scenario
from bench.recording.logread import open_log
from tests.bench.session.helpers import run_cli


def _scenario_file(tmp_path, controller: dict) -> str:
    doc = dict(load_scenario("paper-a").document)
    doc["controller"] = controller
    doc["name"] = "tuned-a"
    path = tmp_path / "tuned-a.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _torques(path) -> list[float]:
    with open(path) as fh:
        return [float(row["tau_motor_nm"]) for row in csv.DictReader(fh)]


def _simulate(path: str, out, *extra: str) -> list[float]:
    args = ["simulate", path, "--duration", "25", "--quiet", "--csv", str(out), *extra]
    assert main(args) == 0
    return _torques(out)


def test_controller_flag_with_the_scenarios_own_law_keeps_its_gains(tmp_path):
    path = _scenario_file(tmp_path, {"name": "stiff_pi", "kp_nms": 37000})
    as_given = _simulate(path, tmp_path / "given.csv")
    flagged = _simulate(path, tmp_path / "flag.csv", "--controller", "stiff_pi")
    defaults = _simulate(path, tmp_path / "default.csv", "--set", "controller.kp_nms=10000")
    assert flagged == as_given
    assert flagged != defaults  # the file's 37000, not the default 10000


def test_controller_flag_with_another_law_keeps_the_switching_mode_and_says_what_it_drops(
    tmp_path, capsys
):
    path = _scenario_file(
        tmp_path, {"name": "stiff_pi", "kp_nms": 37000, "disturbance_rejection": True}
    )
    flagged = _simulate(path, tmp_path / "flag.csv", "--controller", "softtorque")
    err = capsys.readouterr().err
    assert "--controller softtorque" in err and "kp_nms=37000" in err
    explicit = _simulate(
        path,
        tmp_path / "explicit.csv",
        "--set",
        "controller={name: softtorque, disturbance_rejection: true}",
    )
    assert flagged == explicit


@pytest.mark.slow
def test_run_with_the_controller_flag_keeps_the_files_gains(tmp_path):
    """``drillbench run`` (plant and law as processes on the bus) takes ``--controller`` the
    way ``simulate`` does: the file's kp_nms is what the law ran with and the log records,
    and the commands match ``simulate``'s on the same file (lockstep: the same loop)."""
    path = _scenario_file(tmp_path, {"name": "stiff_pi", "kp_nms": 37000})
    out, csv_path = tmp_path / "run", tmp_path / "run.csv"
    run = run_cli(
        ["run", path, "--controller", "stiff_pi", "--duration", "2", "--bus", "remote",
         "--clock", "lockstep", "--quiet", "--out", str(out), "--csv", str(csv_path)]
    )  # fmt: skip
    assert run.proc.returncode == 0, run.err_text
    assert open_log(out).controller_params()["kp_nms"] == 37000
    simulated = tmp_path / "sim.csv"
    argv = ["simulate", path, "--duration", "2", "--quiet", "--csv", str(simulated)]
    assert main([*argv, "--controller", "stiff_pi"]) == 0
    assert _torques(csv_path) == pytest.approx(_torques(simulated), rel=1e-9, abs=1e-6)


def test_run_refuses_a_torque_step_finer_than_the_wire_before_any_node(capsys):
    code = main(["run", "paper-a", "--torque-lsb-nm", "0.01", "--bus", "remote", "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "torque_lsb_nm=0.01" in err and "finer than the wire resolution" in err
    assert "plant node failed" not in err
