"""``--node plant`` and ``--node controller``: each node alone, the other end external.

Two orchestrators, as on two machines: one runs the bench's plant on a ``remote`` bus it
starts (its address printed), the other joins that bus with a controller.  The plant
starts on the controller's first heartbeat; the result is the lockstep loop of a run
with both nodes, and each side records what it has.
"""

from __future__ import annotations

import re

import numpy as np

from bench.config import load_scenario
from bench.session.loop import simulate
from drivers.codec import Codec
from tests.bench.recording.helpers import read_log
from tests.bench.session.helpers import Cli


def test_plant_and_controller_run_alone_against_each_other(tmp_path):
    common = ["paper-a", "--controller", "ztorque_ff", "--duration", "25"]
    plant_out = ["--out", str(tmp_path / "plant"), "--csv", str(tmp_path / "plant.csv")]
    plant = Cli(["run", *common, "--node", "plant", "--bus", "remote", *plant_out])
    try:
        line = plant.wait_line("drillbench run: bus remote:ws://127.0.0.1:")
        address = re.search(r"ws://127\.0\.0\.1:(\d+)/", line).group(1)
        bus = f"remote:127.0.0.1:{address}"
        ctrl_out = ["--out", str(tmp_path / "ctrl"), "--csv", str(tmp_path / "ctrl.csv")]
        controller = Cli(["run", *common, "--node", "controller", "--bus", bus, *ctrl_out])
        assert controller.finish(120) == 0, controller.err_text
    finally:
        assert plant.finish(120) == 0, plant.err_text
    scenario = load_scenario("paper-a", ["controller={name: ztorque_ff}"])
    want = np.array(simulate(scenario, 25.0, wire=True).rows())
    got = np.genfromtxt(tmp_path / "plant.csv", delimiter=",", skip_header=1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    # The controller's side: what it measured (the wire's values), one step short (the
    # applied torque of a step is read from the next measurement).
    seen = np.genfromtxt(tmp_path / "ctrl.csv", delimiter=",", names=True)
    assert len(seen) == len(want) - 1
    np.testing.assert_allclose(seen["omega_td_rpm"], want[:-1, 2], atol=0.001 * 60 / 2 / np.pi)
    lsb = Codec().spec("PLANT_MEAS").signals["tau_motor"].resolution
    np.testing.assert_allclose(seen["tau_motor_nm"], want[:-1, 5], atol=lsb / 2 + 1e-6)
    plant_log, ctrl_log = (
        read_log(tmp_path / "plant" / "run.mcap"),
        read_log(tmp_path / "ctrl" / "run.mcap"),
    )
    assert len(plant_log["topics"]["/plant/truth"]) == 2500
    assert "/controller/internals" not in plant_log["topics"]
    assert len(ctrl_log["topics"]["/controller/internals"]) == 2500
    assert "/plant/truth" not in ctrl_log["topics"]
    for log in (plant_log, ctrl_log):
        assert log["metadata"]["drillbench.result"]["status"] == "completed"
        assert len(log["topics"]["/can/decoded/TORQUE_CMD"]) >= 2500
