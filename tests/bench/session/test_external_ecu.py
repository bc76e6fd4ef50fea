"""The example ECU (``examples/external_ecu/ecu.py``) against ``--node plant``: a separate
process that knows nothing of drillbench but the DBC, driving the bench's plant.

It gets the set-point from BENCH_SETPOINT, START and STOP from BENCH_CTRL; the run is
credited to it, and its trajectory is the bench's own stiff PI's over the same wire (the
ECU is a stiff PI with the same gains) to the set-point's resolution.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from bench.config import load_scenario
from bench.session.loop import simulate
from bench.units import rad_s_to_rpm
from drivers.codec import Codec
from tests.bench.recording.helpers import read_log
from tests.bench.session.helpers import START_TIMEOUT_S, Cli, alive
from tests.paths import REPO

ECU = REPO / "examples" / "external_ecu" / "ecu.py"


def _ecu(channel: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ECU), "--interface", "remote", "--channel", channel],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_the_example_ecu_drives_the_plant_to_the_set_point_and_ends_on_stop(tmp_path):
    out = tmp_path / "log"
    csv, metrics_json = tmp_path / "run.csv", tmp_path / "metrics.json"
    args = ["run", "paper-a", "--node", "plant", "--bus", "remote",
            "--controller", "external:example", "--out", str(out),
            "--csv", str(csv), "--metrics", str(metrics_json)]  # fmt: skip
    plant = Cli(args)
    ecu = None
    try:
        line = plant.wait_line("drillbench run: bus remote:ws://127.0.0.1:")
        channel = re.search(r"ws://127\.0\.0\.1:\d+/", line).group(0)
        ecu = _ecu(channel)
        _, ecu_err = ecu.communicate(timeout=START_TIMEOUT_S + 300)
    finally:
        if ecu is not None and ecu.poll() is None:
            ecu.kill()
        rc = plant.finish(START_TIMEOUT_S + 300)
    assert rc == 0, plant.err_text
    # The ECU ended on the bench's STOP, having answered every step, and closed its bus
    # itself (no WebsocketClosed 1006, no traceback).
    assert ecu.returncode == 0, ecu_err
    assert "ecu: BENCH_CTRL START" in ecu_err
    assert re.search(r"BENCH_CTRL STOP after step 9999: 10000 commands, 0 faults", ecu_err), ecu_err
    assert "Traceback" not in ecu_err and "bus failed" not in ecu_err

    log = read_log(out / "run.mcap")
    run = log["metadata"]["drillbench.run"]
    assert run["controller"] == "external:example"
    assert json.loads(run["controller_origin"])["kind"] == "external"
    assert log["metadata"]["drillbench.result"]["status"] == "completed"
    metrics = json.loads(metrics_json.read_text())
    assert metrics["controller"] == "external:example"
    assert metrics["bus"]["faults_plant"] == 0
    # The bench sent the set-point ahead of the plant (every 100 ms of the 100 s) and
    # START and STOP once each; the ECU's last heartbeat says STOPPED.
    assert len(log["topics"]["/can/decoded/BENCH_SETPOINT"]) == 1000
    assert len(log["topics"]["/can/decoded/BENCH_CTRL"]) == 2

    scenario = load_scenario("paper-a")  # stiff_pi, the ECU's law and gains
    want = simulate(scenario, wire=True)
    got = np.genfromtxt(csv, delimiter=",", names=True)
    assert len(got) == len(want.t_s) == 10000
    # The set-point reaches the ECU to 0.001 rad/s (0.0095 rpm), extrapolated between samples.
    np.testing.assert_allclose(got["omega_td_rpm"], rad_s_to_rpm(want.omega_td_rad_s), atol=0.1)
    np.testing.assert_allclose(got["omega_dh_rpm"], rad_s_to_rpm(want.omega_dh_rad_s), atol=0.2)
    # And the trajectory reaches the final set-point, 60 rpm from 70 s on.
    last = got["t_s"] > 95.0
    assert np.all(got["omega_ref_rpm"][last] == pytest.approx(60.0))
    assert np.max(np.abs(got["omega_td_rpm"][last] - 60.0)) < 0.5
    assert np.max(np.abs(got["omega_dh_rpm"][last] - 60.0)) < 2.0


def test_external_needs_the_plant_alone_and_other_commands_refuse_it(tmp_path):
    both = Cli(["run", "paper-a", "--controller", "external:x", "--bus", "remote"])
    assert both.finish(START_TIMEOUT_S) == 2
    assert "--controller external:x" in both.err_text and "--node plant" in both.err_text
    sim = Cli(["simulate", "paper-a", "--controller", "external"])
    assert sim.finish(START_TIMEOUT_S) == 2
    assert "external controller runs only in drillbench run --node plant" in sim.err_text
    bad = Cli(["run", "paper-a", "--node", "plant", "--controller", "external:a b"])
    assert bad.finish(START_TIMEOUT_S) == 2
    assert "external:NAME takes a NAME" in bad.err_text


def test_a_setpoint_frame_carries_the_reference_and_its_slope():
    """BENCH_SETPOINT as the bench sends it, decoded by the DBC: the reference at the
    sample's step and its slope, against the scenario's own schedule."""
    from bench.session.external import SetpointFeed

    scenario = load_scenario("paper-a")
    feed = SetpointFeed(scenario, 10000)
    assert feed.every == 10
    assert list(feed.due(0, 0)) == [0, 10, 20, 30, 40, 50]
    assert list(feed.due(6, 25)) == [60, 70]
    assert list(feed.due(998, 9990))[-1] == 9990  # never past the last step
    codec = Codec()
    step = 2500  # t = 25 s, mid-ramp from 0 to 120 rpm
    omega, slope = feed.sample(step)
    assert omega == pytest.approx(scenario.reference.value(25.0))
    values = {"omega_ref": omega, "domega_ref": slope, "step": step, "counter": 0}
    data = codec.encode("BENCH_SETPOINT", values)
    got = codec.decode(codec.frame_id("BENCH_SETPOINT"), data).values
    assert got["omega_ref"] == pytest.approx(omega, abs=0.0005)
    assert got["domega_ref"] == pytest.approx(slope, abs=0.0005)
    # Extrapolated over the 10 steps to the next sample it stays within the set-point's
    # resolution of the schedule.
    ahead = got["omega_ref"] + got["domega_ref"] * 10 * scenario.control_period_s
    assert ahead == pytest.approx(scenario.reference.value(25.1), abs=0.003)


def test_run_starts_the_ecu_itself_with_ecu_command_and_fails_with_its_status(tmp_path):
    """``--ecu-command``: the ECU gets the bus from CAN_INTERFACE/CAN_CHANNEL (no
    --interface), START and STOP; an ECU that exits at once fails the run (exit 1) with its
    status and last stderr line; and the flag needs an external controller (exit 2)."""
    out = tmp_path / "log"
    ok = Cli(["run", "paper-a", "--node", "plant", "--bus", "remote", "--duration", "2",
              "--controller", "external:example", "--out", str(out),
              "--ecu-command", f"{{python}} {ECU}"])  # fmt: skip
    assert ok.finish(START_TIMEOUT_S + 120) == 0, ok.err_text
    said = (out / "ecu-stderr.txt").read_text()
    assert "BENCH_CTRL START" in said
    assert "BENCH_CTRL STOP after step 199: 200 commands, 0 faults" in said, said
    pid = int(ok.err_text.split("ECU started, pid ")[1].split(":")[0])
    assert not alive({pid})
    crash = "import sys; print('ecu: no CAN adapter', file=sys.stderr); sys.exit(5)"
    bad = Cli(["run", "paper-a", "--node", "plant", "--bus", "remote", "--duration", "2",
               "--controller", "external:crash", "--out", str(tmp_path / "bad"),
               "--ecu-command", f'{{python}} -c "{crash}"'])  # fmt: skip
    assert bad.finish(START_TIMEOUT_S + 120) == 1, bad.err_text
    assert re.search(
        r"error: external:crash: the ECU \(pid \d+\) exited with status 5 before the bench's "
        r"STOP; its stderr's last line: ecu: no CAN adapter",
        bad.err_text,
    ), bad.err_text
    assert (
        read_log(tmp_path / "bad" / "run.mcap")["metadata"]["drillbench.result"]["status"]
        == "error"
    )
    alone = Cli(["run", "paper-a", "--ecu-command", "ecu"])
    assert alone.finish(START_TIMEOUT_S) == 2
    assert "--ecu-command" in alone.err_text and "external:NAME" in alone.err_text
