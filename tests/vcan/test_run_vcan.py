"""``drillbench run`` over a real SocketCAN vcan0 (issue 5): lockstep runs of paper-a with
two controllers, their logs checked, and the bus read live by can-utils' ``candump``
piped into ``python -m cantools decode drivers/drillbench.dbc`` while a run is on.

Short runs (200 steps): in the CI VM Python is about 20 times slower than on the host.
The runs are in-process (``bench.cli.main.main``): the nodes are forked from this process,
so nothing is imported twice.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from bench.cli.main import main
from bench.config import load_scenario
from bench.recording.records import TOPICS
from bench.session.loop import simulate
from drivers.codec import DBC_PATH, Codec
from tests.bench.recording.helpers import read_log
from tests.drivers.bus_abuse import foreign_stop
from tests.timing import scaled
from tests.vcan.gate import CHANNEL, REQUIRE_ENV

pytestmark = pytest.mark.vcan

DURATION = "2"
STEPS = 200
START_TIMEOUT_S = scaled(60.0)
# The stall watchdog's default (10 s) is a wait like the others: under emulation on a busy
# host one step has taken longer.
HANDSHAKE_TIMEOUT = f"{scaled(10.0):.3g}"


def _run(tmp_path: Path, controller: str) -> dict:
    out, csv = tmp_path / controller, tmp_path / f"{controller}.csv"
    code = main(
        ["run", "paper-a", "--controller", controller, "--bus", f"socketcan:{CHANNEL}",
         "--duration", DURATION, "--out", str(out), "--csv", str(csv), "--quiet",
         "--handshake-timeout", HANDSHAKE_TIMEOUT]
    )  # fmt: skip
    assert code == 0
    log = read_log(out / "run.mcap")
    topics = log["topics"]
    assert log["metadata"]["drillbench.run"]["bus"] == f"socketcan:{CHANNEL}"
    assert log["metadata"]["drillbench.result"]["status"] == "completed"
    assert [d.step for _, d in topics[TOPICS["plant"]]] == list(range(STEPS))
    assert len(topics[TOPICS["internals"]]) == STEPS
    for name in ("PLANT_MEAS", "PLANT_TRUTH", "TORQUE_CMD"):
        assert len(topics[f"{TOPICS['decoded']}{name}"]) >= STEPS, name
    raw = topics[TOPICS["raw"]]
    # Received frames carry the interface; the orchestrator's own (heartbeat, START) none.
    channels = [d.channel for _, d in raw]
    assert set(channels) <= {CHANNEL, ""} and channels.count(CHANNEL) >= 3 * STEPS
    scenario = load_scenario("paper-a", [f"controller={{name: {controller}}}"])
    want = np.array(simulate(scenario, float(DURATION), wire=True).rows())
    got = np.genfromtxt(csv, delimiter=",", skip_header=1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    return log


def test_lockstep_run_over_vcan0_with_stiff_pi(tmp_path):
    _run(tmp_path, "stiff_pi")


def test_candump_and_cantools_decode_a_live_run(tmp_path):
    candump = shutil.which("candump")
    if candump is None:
        why = "candump not found: install the Debian package can-utils"
        if os.environ.get(REQUIRE_ENV) == "1":
            pytest.fail(why)
        pytest.skip(why)
    # candump writes to a file while the run goes (a slow reader behind a pipe would make
    # it drop frames on a loaded machine: vcan has no flow control); cantools decodes the
    # capture afterwards, as an engineer decodes a field capture.
    capture, decoded = tmp_path / "capture.txt", tmp_path / "decoded.txt"
    with capture.open("wb") as sink:
        dump = subprocess.Popen([candump, "-r", str(1 << 22), CHANNEL], stdout=sink)
    try:
        # candump has no ready signal: repeat a probe frame (an id the DBC does not know)
        # until it is in the capture (bounded).
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            deadline = time.monotonic() + START_TIMEOUT_S
            while b" 7A0 " not in capture.read_bytes():
                assert time.monotonic() < deadline, "candump never showed the probe"
                bus.send(can.Message(arbitration_id=0x7A0, is_extended_id=False, data=b"PROBE"))
                time.sleep(0.2)
        log = _run(tmp_path, "softtorque")  # a second law; cheap to build under emulation
    finally:
        dump.terminate()
        dump.wait(20)
    with capture.open("rb") as source, decoded.open("wb") as sink:
        subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
            stdin=source,
            stdout=sink,
            check=True,
            timeout=START_TIMEOUT_S,
        )
    # cantools prints each frame's candump line, then the decoded message over several lines.
    frames = re.split(rf"\n(?=\s+{CHANNEL}\s)", decoded.read_text())
    meas = [f for f in frames if "PLANT_MEAS(" in f]
    cmds = [f for f in frames if "TORQUE_CMD(" in f]
    # Every frame of the run went through candump and the DBC: as many as the log holds.
    assert len(meas) == len(log["topics"][f"{TOPICS['decoded']}PLANT_MEAS"])
    assert len(cmds) == len(log["topics"][f"{TOPICS['decoded']}TORQUE_CMD"])
    assert all("omega_td:" in f and "rad/s" in f and "tau_motor:" in f for f in meas)
    assert all("torque:" in f and "Nm" in f for f in cmds)
    assert any("mode: TORQUE" in f for f in cmds)
    assert any("HEARTBEAT_PLANT(" in f and "state: RUNNING" in f for f in frames)


def _main_to(argv: list[str], stderr: Path) -> None:
    """``drillbench ARGV`` in a forked child, its stderr to a file, its exit status ours."""
    with stderr.open("w") as sink:
        os.dup2(sink.fileno(), 2)
    sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115 (fd 2 outlives this frame)
    code = main(argv)
    sys.stderr.flush()
    os._exit(code)


class _CanSender:
    """The hostile client's ``send_can`` on a SocketCAN bus (a second program on vcan0)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send_can(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))


def test_a_foreign_stop_on_vcan0_ends_the_run_disturbed(tmp_path):
    """On a CAN bus nothing refuses a frame: the nodes obey a STOP nobody in the run sent,
    the bench sees its own id from someone else, and the run says so (exit 3)."""
    out, metrics, stderr = tmp_path / "log", tmp_path / "metrics.json", tmp_path / "stderr"
    codec = Codec()
    # The run is this process forked (as a second program on vcan0, but without a fresh
    # interpreter's imports: half a minute under emulation).
    run = multiprocessing.get_context("fork").Process(
        target=_main_to,
        args=(["run", "paper-a", "--bus", f"socketcan:{CHANNEL}", "--duration", "20",
               "--out", str(out), "--metrics", str(metrics), "--quiet",
               "--handshake-timeout", HANDSHAKE_TIMEOUT], stderr),
    )  # fmt: skip
    run.start()
    try:
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            deadline = time.monotonic() + 2 * START_TIMEOUT_S
            while True:  # once the run is going
                msg = bus.recv(0.5)
                if msg is not None and msg.arbitration_id == codec.frame_id("TORQUE_CMD"):
                    break
                assert time.monotonic() < deadline and run.is_alive(), "no TORQUE_CMD"
            foreign_stop(_CanSender(bus), codec, threading.Event())
        run.join(2 * START_TIMEOUT_S)
    finally:
        if run.is_alive():
            run.kill()
            run.join()
    err = stderr.read_text()
    assert run.exitcode == 3, err[-2000:]
    assert "drillbench run: disturbed: bench saw 1 impostor" in err
    m = json.loads(metrics.read_text())
    assert m["status"] == "disturbed" and m["completed"] is False
    assert m["disturbances"] == {"bench": {"impostor": 1}}
    log = read_log(out / "run.mcap")
    assert log["metadata"]["drillbench.result"]["status"] == "disturbed"
    assert len(log["topics"][TOPICS["plant"]]) < 2000
