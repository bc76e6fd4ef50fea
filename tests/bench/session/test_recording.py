"""What ``drillbench run`` leaves in its log folder: the MCAP (channels, one message per
step, metadata, attachments) and the .rrd (Rerun's own reader, the speed series)."""

from __future__ import annotations

import json
import math

import numpy as np

from bench.cli.main import main
from bench.recording.records import TOPICS
from tests.bench.recording.helpers import read_log

RPM = 60 / (2 * math.pi)
STEPS = 300


def test_run_log_holds_every_channel_step_and_attachment(tmp_path, capsys):
    out, csv, metrics = tmp_path / "log", tmp_path / "run.csv", tmp_path / "m.json"
    code = main(
        ["run", "paper-b", "--controller", "ztorque", "--bus", "remote", "--duration", "3",
         "--out", str(out), "--rerun", "save", "--csv", str(csv), "--metrics", str(metrics)]
    )  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "overshoot_pct" in printed
    # how to open it, as simulate says it (tests/bench/cli/test_messages.py)
    lines = [line.strip() for line in printed.splitlines()]
    at = lines.index(f"log: {out}")
    assert lines[at + 1].startswith(f"view it: drillbench review {out}")
    assert lines[at + 2] == f"Foxglove: open {out / 'run.mcap'}"
    assert lines[at + 3].startswith("the .rrd: ") and lines[at + 3].endswith(str(out / "run.rrd"))
    assert {p.name for p in out.iterdir()} == {"run.mcap", "run.rrd"}
    log = read_log(out / "run.mcap")
    topics, meta = log["topics"], log["metadata"]
    frames = [f"{TOPICS['decoded']}{n}" for n in (
        "PLANT_MEAS", "PLANT_TRUTH", "TORQUE_CMD", "HEARTBEAT_PLANT", "HEARTBEAT_CONTROLLER",
        "HEARTBEAT_BENCH", "BENCH_CTRL")]  # fmt: skip
    expected = {TOPICS[k] for k in ("raw", "plant", "profile", "internals", "bus", "events")}
    assert expected | set(frames) <= set(log["channels"])
    retries = json.loads(meta["drillbench.metrics"]["metrics_json"])["bus"]["retries"]
    # One message per step on the control-rate channels, in step order.
    origin = int(meta["drillbench.run"]["log_time_origin_ns"])
    for topic in (TOPICS["plant"], TOPICS["internals"]):
        steps = [d.step for _, d in topics[topic]]
        assert steps == list(range(STEPS)), topic
        assert [m.log_time - origin for m, _ in topics[topic]] == [
            k * 10_000_000 for k in range(STEPS)
        ]
    for name in ("PLANT_MEAS", "PLANT_TRUTH", "TORQUE_CMD"):
        got = topics[f"{TOPICS['decoded']}{name}"]
        assert len(got) == STEPS + retries, name
        assert sorted({m.log_time - origin for m, _ in got}) == [
            k * 10_000_000 for k in range(STEPS)
        ]
    raw = topics[TOPICS["raw"]]
    assert len(raw) == sum(len(topics[t]) for t in frames)
    assert len(topics[TOPICS["profile"]]) == STEPS // 10
    assert len(topics[TOPICS["bus"]]) >= 1
    # The CSV is the plant truth channel.
    rows = np.genfromtxt(csv, delimiter=",", names=True)
    truth = [d for _, d in topics[TOPICS["plant"]]]
    np.testing.assert_array_equal(rows["omega_dh_rpm"], [d.omega_dh_rad_s * RPM for d in truth])
    np.testing.assert_array_equal(rows["tau_motor_nm"], [d.tau_motor_nm for d in truth])
    # Metadata and attachments.
    run = meta["drillbench.run"]
    assert run["clock"] == "lockstep" and run["bus"].startswith("remote:ws://127.0.0.1:")
    assert json.loads(run["extra"])["nodes"] == ["plant", "controller"]
    assert meta["drillbench.result"]["status"] == "completed"
    assert (
        json.loads(meta["drillbench.scenario"]["scenario_json"])["controller"]["name"] == "ztorque"
    )
    assert (
        json.loads(metrics.read_text())["rmse_rpm"]
        == json.loads(meta["drillbench.metrics"]["metrics_json"])["rmse_rpm"]
    )
    assert {"paper-b.yaml", "scenario.resolved.yaml", "paper_s_well.csv", "drillbench.dbc"} <= set(
        log["attachments"]
    )
    texts = [d.message for _, d in topics[TOPICS["events"]]]
    assert any(t.startswith("run started: plant pid") for t in texts)
    # The .rrd, through Rerun's own reader: one speed row per step, equal to the CSV.
    from rerun.chunk import RrdReader

    store = RrdReader(out / "run.rrd").store()
    times, speeds = [], []
    for chunk in store.stream():
        if chunk.entity_path != "/speeds" or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times += batch.column("sim_time").cast("int64").to_pylist()
        speeds += batch.column("Scalars:scalars").to_pylist()
    order = np.argsort(times, kind="stable")
    assert np.asarray(times)[order].tolist() == [k * 10_000_000 for k in range(STEPS)]
    got = np.array(speeds)[order]
    np.testing.assert_allclose(got[:, 1], rows["omega_td_rpm"], rtol=1e-12)
    np.testing.assert_allclose(got[:, 2], rows["omega_dh_rpm"], rtol=1e-12)
