"""A plugin law end to end through the command line: simulate, run, replay, campaign, and
the contract suite, as a user outside drillbench runs them (docs/howto/controller.md).

The ``module:Class`` path puts ``examples/my_pd`` on ``PYTHONPATH``; the entry-point path
writes a dist-info for the example into a site folder on ``PYTHONPATH`` (what ``pip install
examples/my_pd`` would leave), so the test venv itself is left as it is.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from bench.recording.logread import open_log
from tests.bench.session.helpers import run_cli
from tests.controllers.plugin_site import DIST, EXAMPLE, VERSION, install_example
from tests.paths import REPO

pytestmark = pytest.mark.slow

WITH_EXAMPLE = {"PYTHONPATH": str(EXAMPLE)}
#: No plugin anywhere (the test process's PYTHONPATH could hold one).
WITHOUT = {"PYTHONPATH": ""}


def _origin(path):
    return json.loads(open_log(path).run_info["controller_origin"])


def test_module_class_law_simulates_runs_and_replays_identically(tmp_path):
    sim = run_cli(
        ["simulate", "paper-a", "--controller", "my_pd:MyPD", "--duration", "2", "--quiet",
         "--out", str(tmp_path / "sim")],
        env=WITH_EXAMPLE,
    )  # fmt: skip
    assert sim.proc.returncode == 0, sim.err_text
    assert _origin(tmp_path / "sim") == {
        "name": "my_pd:MyPD", "kind": "module", "target": "my_pd:MyPD",
        "distribution": None, "version": None,
    }  # fmt: skip

    run = run_cli(
        ["run", "paper-a", "--controller", "my_pd:MyPD", "--duration", "2", "--bus", "remote",
         "--quiet", "--out", str(tmp_path / "run")],
        env=WITH_EXAMPLE,
    )  # fmt: skip
    assert run.proc.returncode == 0, run.err_text
    assert open_log(tmp_path / "run").controller_name == "my_pd:MyPD"

    for log in ("sim", "run"):
        replay = run_cli(
            ["replay", str(tmp_path / log), "--controller", "--expect-identical"],
            env=WITH_EXAMPLE,
        )
        assert replay.proc.returncode == 0, replay.err_text
        assert "commands identical (bit for bit)" in replay.out_text

    missing = run_cli(["replay", str(tmp_path / "run"), "--controller"], env=WITHOUT)
    assert missing.proc.returncode == 2
    (line,) = missing.err_text.strip().splitlines()
    assert "recorded controller 'my_pd:MyPD'" in line
    assert "put the module my_pd on PYTHONPATH" in line


def test_entry_point_law_records_its_distribution_and_replays_from_it(tmp_path):
    site = install_example(tmp_path / "site")
    sim = run_cli(
        ["simulate", "paper-a", "--controller", "my_pd", "--duration", "2", "--quiet",
         "--out", str(tmp_path / "sim")],
        env={"PYTHONPATH": str(site)},
    )  # fmt: skip
    assert sim.proc.returncode == 0, sim.err_text
    origin = _origin(tmp_path / "sim")
    assert (origin["kind"], origin["target"]) == ("entry_point", "my_pd:MyPD")
    assert (origin["distribution"], origin["version"]) == (DIST, VERSION)

    installed = run_cli(
        ["replay", str(tmp_path / "sim"), "--controller", "--expect-identical"],
        env={"PYTHONPATH": str(site)},
    )
    assert installed.proc.returncode == 0, installed.err_text

    # the entry point gone but its module importable: found again by its recorded module:Class
    by_target = run_cli(
        ["replay", str(tmp_path / "sim"), "--controller", "--expect-identical"], env=WITH_EXAMPLE
    )
    assert by_target.proc.returncode == 0, by_target.err_text
    assert "replayed as its recorded my_pd:MyPD" in by_target.err_text

    gone = run_cli(["replay", str(tmp_path / "sim"), "--controller"], env=WITHOUT)
    assert gone.proc.returncode == 2
    assert f"pip install '{DIST}=={VERSION}'" in gone.err_text
    assert "entry point my_pd" in gone.err_text


def test_plugin_law_runs_in_a_campaign(tmp_path):
    doc = yaml.safe_load((EXAMPLE / "campaign.yaml").read_text())
    doc["defaults"].update(
        duration_s=3, set={"reference": [{"at_s": 0.5, "to_rpm": 30, "ramp_s": 0.5}]}
    )
    doc["criteria"] = {"peak_torque_nm": {"max": 30000}, "stick_slip_events": {"max": 0}}
    path = tmp_path / "my_pd.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    cli = run_cli(["campaign", str(path), "--out", str(out), "--workers", "2"], env=WITH_EXAMPLE)
    assert cli.proc.returncode == 0, cli.out_text + cli.err_text
    cases = {
        c["params"]["controller"]: c
        for c in json.loads((out / "summary.json").read_text())["cases"]
    }
    assert cases["my_pd:MyPD"]["verdict"] == "pass"
    assert cases["my_pd:MyPD"]["metrics"]["peak_torque_nm"] > 0


def test_the_contract_suite_runs_on_a_plugin_law():
    env = {**os.environ, **WITH_EXAMPLE, "DRILLBENCH_CONTRACT_LAWS": "my_pd:MyPD"}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "tests/controllers/test_contract.py", "-q", "-k",
         "my_pd", "-p", "no:cacheprovider"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:]
    summary = proc.stdout.strip().splitlines()[-1]
    assert " passed" in summary and "failed" not in summary
    assert int(summary.split()[0]) >= 8  # every contract test, with and without DR
