"""Nothing lost, nothing left behind: Ctrl-C, SIGTERM, a crashing node, a killed
orchestrator, a bus that cannot be opened.  Each run is the CLI in its own process; the
process tree below it is read from /proc before the fault and must be empty after."""

from __future__ import annotations

import json
import signal
import sys

import pytest

from tests.bench.recording.helpers import read_log
from tests.bench.session.helpers import Cli, descendants, run_cli, wait_gone
from tests.timing import scaled

LONG = ["run", "paper-a", "--bus", "remote", "--duration", "100"]


def _running(cli: Cli) -> set[int]:
    """Wait until both nodes run; every process of the run (relay, plant, controller)."""
    cli.wait_line("running: plant pid")
    tree = descendants(cli.proc.pid)
    assert len(tree) >= 3, tree  # the relay and the two nodes
    return tree


@pytest.mark.parametrize(
    ("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["sigint", "sigterm"]
)
def test_a_signal_stops_the_nodes_and_finalises_the_log(tmp_path, sig, code):
    cli = Cli([*LONG, "--out", str(tmp_path / "log")])
    tree = _running(cli)
    cli.wait_line("running: plant pid")  # (already seen) and the loop is going
    cli.signal(sig)
    assert cli.finish(60) == code, cli.err_text
    assert not wait_gone(tree), f"left running: {wait_gone(tree)}"
    assert "Traceback" not in cli.err_text
    log = read_log(tmp_path / "log" / "run.mcap")  # readable: the summary and footer are there
    result = log["metadata"]["drillbench.result"]
    assert result["status"] == "interrupted"
    assert int(result["steps"]) >= 0


@pytest.mark.parametrize("node", ["controller", "plant"])
def test_a_crashing_node_stops_the_other_and_fails_the_run(tmp_path, node):
    cli = run_cli(
        [*LONG, "--out", str(tmp_path / "log")], env={"DRILLBENCH_INJECT_FAULT": f"{node}:50"}
    )
    assert cli.proc.returncode == 1, cli.err_text
    errors = [line for line in cli.err_text.splitlines() if "error:" in line]
    assert len(errors) == 1, cli.err_text
    assert f"{node} node failed at step" in errors[0]
    assert "InjectedFaultError: injected fault at step 50" in errors[0]
    assert "Traceback" not in cli.err_text
    log = read_log(tmp_path / "log" / "run.mcap")
    result = log["metadata"]["drillbench.result"]
    assert result["status"] == "error"
    assert "injected fault at step 50" in result["error"]
    assert int(result["steps"]) >= 50 if node == "controller" else int(result["steps"]) == 50
    pids = json.loads(log["metadata"]["drillbench.run"]["extra"])["pids"]
    assert not wait_gone(set(pids.values()))


def test_nodes_that_stall_alive_and_silent_end_the_run_within_the_handshake_timeout(tmp_path):
    """Both nodes stop at step 50, alive, as nodes blocked on a bus that no longer reads:
    neither can time out, so the orchestrator must, naming what was waited for."""
    cli = run_cli(
        [*LONG, "--handshake-timeout", "2", "--out", str(tmp_path / "log")],
        env={"DRILLBENCH_INJECT_FAULT": "all:50:stall"},
    )
    assert cli.proc.returncode == 1, cli.err_text
    errors = [line for line in cli.err_text.splitlines() if "error:" in line]
    assert len(errors) == 1, cli.err_text
    assert "no control step for" in errors[0] and "handshake timeout 2 s" in errors[0]
    # both stalled in step 50's hook: the bus shows the plant's step and the answer to it
    assert (
        "the plant sent step 50 and the controller's TORQUE_CMD for it is on the bus" in errors[0]
    )
    assert "Traceback" not in cli.err_text
    log = read_log(tmp_path / "log" / "run.mcap")
    result = log["metadata"]["drillbench.result"]
    # what the plant had batched up before it stalled (its last batch never leaves it)
    assert result["status"] == "error" and 30 <= int(result["steps"]) <= 50
    pids = json.loads(log["metadata"]["drillbench.run"]["extra"])["pids"]
    assert not wait_gone(set(pids.values()))


@pytest.mark.parametrize(
    ("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["sigint", "sigterm"]
)
def test_a_signal_ends_a_run_whose_bus_hung(tmp_path, sig, code):
    """The hung bus of the reliability issue: both nodes stopped at step 50, alive and
    silent, the handshake timeout ten minutes away.  A signal still ends the run (the
    orchestrator's wait has no part that does not look at signals), the log finalised,
    no process left."""
    cli = Cli(
        [*LONG, "--handshake-timeout", "600", "--out", str(tmp_path / "log")],
        env={"DRILLBENCH_INJECT_FAULT": "all:50:stall"},
    )
    tree = _running(cli)
    cli.wait_line("plant: injected stall at step 50")
    cli.wait_line("controller: injected stall at step 50")
    cli.signal(sig)
    assert cli.finish(scaled(30)) == code, cli.err_text
    assert not wait_gone(tree), f"left running: {wait_gone(tree)}"
    assert "Traceback" not in cli.err_text
    result = read_log(tmp_path / "log" / "run.mcap")["metadata"]["drillbench.result"]
    assert result["status"] == "interrupted"
    assert int(result["steps"]) <= 50


def test_sigterm_ends_a_run_under_a_flood_of_its_own_ids(tmp_path):
    """A third client floods the relay with a sniffed heartbeat of the run's own ids: the
    run goes on, and SIGTERM a second later ends it (the drain and the bus close have
    deadlines): exit 143, no traceback, the log readable."""
    from tests.drivers.bus_abuse import aim

    out = tmp_path / "log"
    report = aim(
        "flood",
        [sys.executable, "-m", "bench.cli", *LONG, "--out", str(out)],
        after_s=0.0,
        after_frame="TORQUE_CMD",
        term_after_s=1.0,
        timeout_s=scaled(90),
    )
    # the flood began once a command went by (the run was going), SIGTERM a second later
    assert report["mode_fired"] and report["sigterm_sent"], report
    assert not report["killed_by_harness"] and report["exit"] == 143, report
    assert report["tracebacks"] == 0, report
    log = read_log(out / "run.mcap")
    assert log["metadata"]["drillbench.result"]["status"] == "interrupted"
    pids = json.loads(log["metadata"]["drillbench.run"]["extra"])["pids"]
    assert not wait_gone(set(pids.values()))


def test_a_killed_orchestrator_takes_its_nodes_with_it(tmp_path):
    cli = Cli([*LONG, "--out", str(tmp_path / "log")])
    tree = _running(cli)
    cli.signal(signal.SIGKILL)
    cli.finish(30)
    # The nodes die with their parent (PR_SET_PDEATHSIG), the relay when its stdin closes.
    assert not wait_gone(tree, 20.0), f"orphans: {wait_gone(tree)}"


def test_a_bus_that_cannot_be_opened_is_exit_2_with_the_fix(tmp_path):
    cli = run_cli(["run", "paper-a", "--bus", "socketcan:vcan9", "--out", str(tmp_path / "log")])
    assert cli.proc.returncode == 2, cli.err_text
    errors = [line for line in cli.err_text.splitlines() if "error:" in line]
    assert len(errors) == 1, cli.err_text
    assert "cannot open socketcan:vcan9" in errors[0]
    assert "sudo ip link add dev vcan0 type vcan" in errors[0]
    assert "Traceback" not in cli.err_text
    assert not (tmp_path / "log").exists()


def test_bad_input_is_exit_2_on_one_line(tmp_path):
    cli = run_cli(["run", "paper-a", "--controller", "nonsense", "--out", str(tmp_path / "x")])
    assert cli.proc.returncode == 2
    assert "unknown controller 'nonsense'" in cli.err_text
    assert "Traceback" not in cli.err_text


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_a_law_that_cannot_be_built_for_the_string_is_exit_2_before_any_node(tmp_path, command):
    """Valid parameters alone, not for C's string (friction without the rejection, which
    paper-c.yaml's own mid block turns on)."""
    out = ["--out", str(tmp_path / "log")] if command == "run" else []
    cli = run_cli([command, "paper-c", "--controller", "mid",
                   "--set", "controller.wave_absorption=true",
                   "--set", "controller.disturbance_rejection=false", *out])  # fmt: skip
    assert cli.proc.returncode == 2, cli.err_text
    errors = [line for line in cli.err_text.splitlines() if "error:" in line]
    assert len(errors) == 1, cli.err_text
    assert "paper-c.yaml: controller (mid): wave_absorption" in errors[0]
    assert "disturbance_rejection: true" in errors[0]
    assert "node failed" not in cli.err_text and "Traceback" not in cli.err_text
    assert not (tmp_path / "log").exists()  # nothing was started


def test_the_in_process_virtual_bus_is_refused(tmp_path):
    cli = run_cli(["run", "paper-a", "--bus", "virtual:x", "--out", str(tmp_path / "x")])
    assert cli.proc.returncode == 2
    assert "use --bus remote" in cli.err_text and "Traceback" not in cli.err_text
