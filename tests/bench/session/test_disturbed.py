"""A run that saw frames of someone else says so: status ``disturbed`` in the metrics and
the log, an ``/events`` entry, one line and exit 3 from ``drillbench run`` (0 with
``--tolerate-disturbance``), an error verdict for a campaign case.

The hostile client is the one of the bus-integrity issue (:mod:`tests.drivers.bus_abuse`),
aimed at ``drillbench run`` as a user starts it, once the run is going.  On the bench's
own relay it is refused (one sender per id) and the relay's counters give it away; on a
bus that enforces nothing (python-can-remote's own server, as a CAN bus: any sender may
send any id) its frames reach the nodes, and the nodes' checks see it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import sys
import threading

import pytest

from bench.campaign.case import DISTURBED, run_case
from bench.campaign.expand import expand
from bench.campaign.spec import ERROR, load_campaign
from bench.campaign.verdict import evaluate
from bench.recording.foxglove_log import level_name
from bench.recording.logread import open_log
from bench.recording.records import TOPICS
from bench.session.disturbance import EXIT_DISTURBED, assess, describe
from drivers.codec import Codec
from drivers.remote_server import RemoteServerProcess
from tests.bench.campaign.helpers import write_campaign
from tests.bench.recording.helpers import read_log
from tests.drivers.bus_abuse import MODES, RawClient, aim
from tests.timing import scaled

DURATION_S = 10.0
STEPS = 1000
TIMEOUT_S = scaled(240.0)


def test_assess_keeps_the_disturbance_kinds_and_the_relay_refusals_only():
    faults = {
        "plant": {"stale": 4, "repeated": 2, "conflict": 3},
        "controller": {"foreign": 50, "unknown_id": 7},
        "bench": {"impostor": 1, "crc": 2},
    }
    relay = {"rejected": {"not_owner": 5, "bad_json": 0}, "rejected_total": 5, "throttled": 9}
    found = assess(faults, relay)
    assert found == {
        "plant": {"conflict": 3},
        "bench": {"crc": 2, "impostor": 1},
        "relay": {"not_owner": 5},
    }
    assert describe(found) == (
        "plant saw 3 conflict; bench saw 2 crc, 1 impostor; the relay refused 5 frames of "
        "another client (not_owner 5; none reached the nodes)"
    )
    # an impaired link (late, retried, other benches' frames) and a busy relay are not it
    assert assess({"plant": {"stale": 4}, "controller": {"foreign": 3}}, {"throttled": 2}) == {}
    assert describe({}) == ""
    # one node alone: the peer's own bench sends the bench's ids (its heartbeats refused
    # by the relay, seen by our bench); what the nodes saw still counts
    alone = assess(faults, relay, peer_bench=True)
    assert alone == {"plant": {"conflict": 3}, "bench": {"crc": 2}}
    assert assess({"bench": {"impostor": 9}}, {"rejected": {"not_owner": 4}}, peer_bench=True) == {}


def _run(tmp_path, mode, bus, *extra):
    out, metrics = tmp_path / "log", tmp_path / "metrics.json"
    command = [sys.executable, "-m", "bench", "run", "paper-a", "--bus", bus, "--duration",
               str(DURATION_S), "--out", str(out), "--metrics", str(metrics), *extra]  # fmt: skip
    report = aim(mode, command, after_s=0.2, timeout_s=TIMEOUT_S, after_frame="TORQUE_CMD")
    assert not report["killed_by_harness"] and report["tracebacks"] == 0, report
    return report, json.loads(metrics.read_text()), read_log(out / "run.mcap")


def _events(log, kind):
    return [e for _, e in log["topics"][TOPICS["events"]] if e.kind == kind]


@pytest.fixture
def open_bus():
    """python-can-remote's own server: no owner for any id, as on a CAN bus."""
    server = RemoteServerProcess(impl="can-remote")
    yield f"remote:127.0.0.1:{server.port}"
    server.close()


def test_a_foreign_stop_ends_the_run_disturbed_exit_3(tmp_path, open_bus):
    report, metrics, log = _run(tmp_path, "foreign-stop", open_bus)
    assert report["exit"] == EXIT_DISTURBED
    assert report["tail"][-1].startswith("drillbench run: disturbed: bench saw 1 impostor")
    # the nodes obeyed it (they cannot tell it from the bench's): the run ended early
    assert metrics["status"] == "disturbed" and metrics["completed"] is False
    assert metrics["disturbances"] == {"bench": {"impostor": 1}}
    assert len(log["topics"][TOPICS["plant"]]) < STEPS
    assert log["metadata"]["drillbench.result"]["status"] == "disturbed"
    assert not open_log(tmp_path / "log" / "run.mcap").run_result().completed
    assert json.loads(log["metadata"]["drillbench.metrics"]["metrics_json"])["status"] == (
        "disturbed"
    )
    (seen,) = _events(log, "impostor")
    assert seen.name == "bus" and seen.frame == "BENCH_CTRL" and level_name(seen.level) == "warning"
    (verdict,) = _events(log, "disturbed")
    assert level_name(verdict.level) == "error" and "bench saw 1 impostor" in verdict.message


def test_a_second_commander_is_seen_by_both_ends_and_tolerated_on_request(tmp_path, open_bus):
    report, metrics, log = _run(tmp_path, "second-commander", open_bus, "--tolerate-disturbance")
    assert report["exit"] == 0
    assert "(tolerated: --tolerate-disturbance)" in report["tail"][-1]
    found = metrics["disturbances"]
    assert metrics["status"] == "disturbed" == log["metadata"]["drillbench.result"]["status"]
    # the controller sees its own id from someone else; the plant two commands for a step
    # when the second one comes before it steps on (after, it is stale: a race the faster
    # plant now often wins, so it is not asked)
    assert found["controller"]["impostor"] > 0
    assert set(found) <= {"plant", "controller"}
    assert set(found.get("plant", {})) <= {"conflict"}


def test_on_the_relay_a_foreign_stop_is_refused_and_still_reported(tmp_path):
    report, metrics, log = _run(tmp_path, "foreign-stop", "remote")
    assert report["exit"] == EXIT_DISTURBED
    assert "the relay refused 1 frame of another client (not_owner 1" in report["tail"][-1]
    # refused: the run went to its end undisturbed, and says someone else was on its bus
    assert metrics["completed"] is True and metrics["status"] == "disturbed"
    assert metrics["disturbances"] == {"relay": {"not_owner": 1}}
    assert [d.step for _, d in log["topics"][TOPICS["plant"]]] == list(range(STEPS))
    assert open_log(tmp_path / "log" / "run.mcap").run_result().completed  # read back
    assert metrics["bus"]["faults"] == {"plant": {}, "controller": {}, "bench": {}}
    assert _events(log, "disturbed")


class _AimAtCase(logging.Handler):
    """Aims a foreign STOP at a campaign case's relay once the case is running (the
    orchestrator logs the relay's address, then ``running: …``)."""

    def __init__(self) -> None:
        super().__init__()
        self.url: tuple[str, int] | None = None
        self.stop = threading.Event()
        self.client: RawClient | None = None

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        m = re.search(r"ws://(127\.0\.0\.1):(\d+)/", text)
        if m is not None and self.url is None:
            self.url = (m.group(1), int(m.group(2)))
        if text.startswith("running:") and self.url is not None and self.client is None:
            self.client = RawClient(*self.url)
            threading.Thread(target=self._attack, daemon=True).start()

    def _attack(self) -> None:
        codec, client = Codec(), self.client
        assert client is not None
        while not self.stop.is_set():
            try:
                arb, _ = client.read_can(0.2)
            except TimeoutError:
                continue
            if arb == codec.frame_id("TORQUE_CMD"):
                MODES["foreign-stop"](client, codec, self.stop)
                return


def test_a_disturbed_campaign_case_gets_an_error_verdict(tmp_path, caplog):
    path = write_campaign(tmp_path, criteria={"stick_slip_events": {"max": 1000}})
    case = expand(load_campaign(str(path)))[0]
    spec = dataclasses.replace(case.spec, bus="remote", record=False)
    aimer = _AimAtCase()
    logger = logging.getLogger("bench.session.orchestrator")
    logger.addHandler(aimer)
    caplog.set_level(logging.INFO, logger="bench.session.orchestrator")
    try:
        outcome = run_case(spec, None)
    finally:
        aimer.stop.set()
        logger.removeHandler(aimer)
        if aimer.client is not None:
            aimer.client.close()
    assert aimer.client is not None, "the case's relay was never aimed at"
    assert outcome.status == DISTURBED and outcome.metrics is not None
    assert outcome.error.startswith("disturbed: the relay refused 1 frame of another client")
    verdict = evaluate(case, outcome.status, outcome.metrics, outcome.error)
    assert verdict.verdict == ERROR and not verdict.met and verdict.message == outcome.error
    # the same case undisturbed meets its criterion
    assert evaluate(case, "completed", outcome.metrics).verdict != ERROR
