"""The bus-abuse modes of the integrity issue, against real roles: each one either leaves
the run bit-identical or is counted as a kind the session turns into ``disturbed``.

In one process over python-can's virtual bus (a plant, a controller, the bench's
supervisor and an attacker polled in turn: deterministic), and once over the relay with
two node processes.
"""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest

from drivers.codec import Codec
from drivers.controller_role import ControllerConfig, ControllerRole
from drivers.faults import DISTURBANCE_KINDS, disturbances
from drivers.handshake import PlantConfig, plant_role
from drivers.port import Port
from drivers.runtime import BenchCommand, NodeLoop, NodeState, run_in_process
from drivers.supervisor import Supervisor
from tests.drivers.bus_abuse import RawClient, StepTracker, kill_events
from tests.drivers.fake_nodes import LAWS, START_TIMEOUT_S, FakePlant, bench

PERIOD = 0.01
STEPS = 300


class Attacker:
    """A duck-typed node loop with its own bus: ``act(frames)`` between the others' polls."""

    class _Role:
        done = False

    def __init__(self, bus, codec: Codec) -> None:
        self.bus = bus
        self.codec = codec
        self.role = self._Role()
        self.polls = 0

    def begin(self) -> None:
        pass

    def end(self, failed: bool = False) -> None:
        pass

    def poll(self, until_ns=None) -> bool:
        self.polls += 1
        frames = []
        while (msg := self.bus.recv(0)) is not None:
            frames.append(msg)
        self.act(frames)
        return False

    def act(self, frames: list) -> None:
        raise NotImplementedError

    def send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))


class SecondCommander(Attacker):
    """Answers every PLANT_MEAS with 20 kN·m, step and CRC right for the run id it uses."""

    def act(self, frames):
        tracker = getattr(self, "tracker", None) or StepTracker(self.codec)
        self.tracker = tracker
        for msg in frames:
            k = tracker.see(msg.arbitration_id, bytes(msg.data))
            if k is None:
                continue
            values = {"torque": 20000.0, "seq_echo": k % 65536, "mode": 1, "alive": k % 16}
            self.send(self.codec.frame_id("TORQUE_CMD"),
                      self.codec.encode("TORQUE_CMD", values, step=k))  # fmt: skip


class Replayer(Attacker):
    """Sends every frame it sniffed again 16 measurements later (the old counters' wrap)."""

    def act(self, frames):
        history = getattr(self, "history", None)
        if history is None:
            history = self.history = [[]]
        meas = self.codec.frame_id("PLANT_MEAS")
        for msg in frames:
            if msg.arbitration_id == meas:
                history.append([])
                if len(history) > 17:
                    for frame_id, data in history.pop(0):
                        self.send(frame_id, data)
            history[-1].append((msg.arbitration_id, bytes(msg.data)))


class ForeignStop(Attacker):
    """One valid BENCH_CTRL STOP, the next counter, after ``at`` polls."""

    at = 40

    def act(self, frames):
        if self.polls == self.at:
            values = {"command": int(BenchCommand.STOP), "counter": 1}
            self.send(self.codec.frame_id("BENCH_CTRL"), self.codec.encode("BENCH_CTRL", values))


class Run:
    """Plant, controller and the bench's supervisor on one virtual channel, run id ``run_id``."""

    def __init__(self, run_id: int = 0) -> None:
        self.channel = f"abuse-{uuid.uuid4().hex[:8]}"
        self.buses = [can.Bus(interface="virtual", channel=self.channel) for _ in range(4)]
        codec = Codec(run_id=run_id)
        self.plant_port = Port(self.buses[0], codec, node="plant")
        self.ctrl_port = Port(self.buses[1], codec, node="controller")
        self.bench_port = Port(self.buses[2], codec, node="bench")
        self.records = []
        cfg = PlantConfig(period_s=PERIOD, steps=STEPS, start="command")
        self.plant = plant_role(self.plant_port, FakePlant(PERIOD), cfg, self.records.append)
        self.ctrl = ControllerRole(self.ctrl_port, LAWS["ramp"], ControllerConfig(period_s=PERIOD))
        self.supervisor = Supervisor(self.bench_port)

    def run(self, attacker_cls=None, attacker_run_id: int = 0) -> Run:
        loops: list = [NodeLoop(self.plant), NodeLoop(self.ctrl)]
        if attacker_cls is not None:
            loops.append(attacker_cls(self.buses[3], Codec(run_id=attacker_run_id)))
        for loop in loops:
            loop.begin()
        self.supervisor.start()
        try:
            run_in_process(loops)
        finally:
            self.supervisor.drain(time.monotonic_ns() + 50_000_000)
            for bus in self.buses:
                bus.shutdown()
        return self

    @property
    def torques(self) -> list[float]:
        return [r.torque_nm for r in self.records]

    def faults(self) -> dict[str, dict[str, int]]:
        return {
            "plant": self.plant_port.faults.as_dict(),
            "controller": self.ctrl_port.faults.as_dict(),
            "bench": self.bench_port.faults.as_dict(),
        }

    def disturbances(self) -> dict[str, int]:
        return disturbances(*self.faults().values())


@pytest.fixture(scope="module")
def clean():
    run = Run().run()
    assert run.disturbances() == {}, run.faults()
    assert len(run.records) == STEPS
    return run


def test_a_second_commander_is_detected_by_both_ends(clean):
    run = Run().run(SecondCommander)
    faults = run.faults()
    assert faults["controller"]["impostor"] > 0  # its own id, from someone else
    assert faults["plant"]["conflict"] > 0  # two different commands for one step
    assert set(run.disturbances()) >= {"impostor", "conflict"}


def test_a_controller_left_running_from_another_run_is_rejected_by_the_crc(clean):
    run = Run(run_id=0x5EED).run(SecondCommander, attacker_run_id=0)
    faults = run.faults()
    assert faults["controller"]["impostor"] > 0
    # Every one of its commands fails the E2E check, so nothing changed.  (A CRC-8 lets
    # about one frame in 256 through by chance; one would show here as a conflict.)
    # (the last one or two may come after the plant's end: not handled)
    assert set(faults["plant"]) == {"crc"} and faults["plant"]["crc"] >= STEPS - 2
    assert run.torques == clean.torques
    assert "crc" in run.disturbances()


def test_replayed_frames_are_rejected_and_their_sender_seen(clean):
    run = Run().run(Replayer)
    faults = run.faults()
    # the plant and the controller each see their own frames come back
    assert faults["plant"]["impostor"] > 0 and faults["controller"]["impostor"] > 0
    # the replayed commands and measurements answer steps long gone; the START again
    assert faults["plant"]["repeated"] > 0 and faults["controller"]["stale"] > 0
    assert run.torques == clean.torques
    assert "impostor" in run.disturbances()


def test_replayed_measurements_fail_the_crc_over_the_step_they_claim():
    """A measurement of step k sent again when the controller waits for k + 16: the same
    low bits, not the same step."""
    run = Run()
    codec = run.plant_port.codec
    values = {"omega_td": 1.0, "tau_td": 2.0, "tau_motor": 3.0, "seq": 5, "running": 1,
              "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0}  # fmt: skip
    old = codec.decode(codec.frame_id("PLANT_MEAS"), codec.encode("PLANT_MEAS", values, step=5))
    assert not run.ctrl_port.check_step(old, 21)
    assert run.ctrl_port.faults.as_dict() == {"crc": 1}
    for bus in run.buses:
        bus.shutdown()


def test_a_stop_nobody_in_the_run_sent_is_seen_by_the_bench(clean):
    run = Run().run(ForeignStop)
    assert run.faults()["bench"] == {"impostor": 1}
    assert len(run.records) < STEPS  # the nodes obeyed it: CAN cannot tell who sent it
    assert run.disturbances() == {"impostor": 1}


def test_a_bench_command_replayed_or_repeated_is_ignored():
    channel = f"ctrl-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    try:
        plant_port = Port(buses[0], Codec(), node="plant")
        bench_port = Port(buses[1], Codec(), node="bench")
        plant = plant_role(plant_port, FakePlant(PERIOD), PlantConfig(period_s=PERIOD))
        loop = NodeLoop(plant)
        loop.begin()
        for command, counter in [(BenchCommand.RESET, 7), (BenchCommand.STOP, 7),
                                 (BenchCommand.STOP, 3)]:  # fmt: skip
            bench_port.send("BENCH_CTRL", {"command": int(command), "counter": counter})
        for _ in range(20):
            loop.poll(0)
        assert not plant.done  # the STOPs came with a counter already used, or older
        assert plant_port.faults.as_dict() == {"repeated": 1, "stale": 1}
        bench_port.send("BENCH_CTRL", {"command": int(BenchCommand.STOP), "counter": 8})
        for _ in range(20):
            loop.poll(0)
        assert plant.done and plant.state != NodeState.FAULT
    finally:
        for bus in buses:
            bus.shutdown()


def test_disturbance_kinds_are_what_an_undisturbed_impaired_run_never_counts():
    assert {"stale", "repeated", "foreign", "unknown_id"}.isdisjoint(DISTURBANCE_KINDS)
    assert {"crc", "impostor", "conflict"} <= DISTURBANCE_KINDS


# --------------------------------------------------------------------------- over the relay
def _hammer(url: str, stop: threading.Event, sent: list[int]) -> None:
    """Everything at once: the events that killed the old relay, broken messages, a
    foreign STOP, a second commander with the right step and CRC, and a replay of every
    frame it sees."""
    host, port = url.removeprefix("ws://").rstrip("/").split(":")
    client = RawClient(host, int(port))
    codec = Codec()
    tracker = StepTracker(codec)
    stop_frame = codec.encode("BENCH_CTRL", {"command": int(BenchCommand.STOP), "counter": 1})
    client.send_can(codec.frame_id("BENCH_CTRL"), stop_frame)
    try:
        while not stop.is_set():
            for kind, payload in kill_events():
                client.send_event(kind, payload)
            client.send_frame(0x2, b"\x01\x00")  # a short binary message
            client.send_text(b"\xff not json")
            sent[0] += 7
            try:
                arb, data = client.read_can(0.01)
            except TimeoutError:
                continue
            client.send_can(arb, data)  # the replay
            k = tracker.see(arb, data)
            if k is not None:
                cmd = {"torque": 20000.0, "seq_echo": k % 65536, "mode": 1, "alive": k % 16}
                client.send_can(codec.frame_id("TORQUE_CMD"),
                                codec.encode("TORQUE_CMD", cmd, step=k))  # fmt: skip
    finally:
        client.close()


def _lockstep(b, steps):
    cfg = {"period_s": PERIOD, "steps": steps, "clock": "lockstep", "handshake_timeout_s": 20.0}
    plant = b.spawn("plant", role="plant", config=cfg)
    ctrl_cfg = {"period_s": PERIOD, "clock": "lockstep", "handshake_timeout_s": 20.0}
    ctrl = b.spawn("controller", role="controller", law="ramp", config=ctrl_cfg)
    b.supervisor.wait_ready(timeout_s=START_TIMEOUT_S)
    return plant, ctrl


def test_abuse_on_the_relay_leaves_a_lockstep_run_bit_identical():
    """Malformed messages, a foreign STOP, a second commander and replays, all through a
    two-process run once its nodes have sent their first frames: the relay drops them
    all (one sender per id), the nodes see none."""
    steps = 1500
    results = []
    for attack in (False, True):
        with bench("remote") as b:
            plant, ctrl = _lockstep(b, steps)
            stop = threading.Event()
            sent = [0]
            worker = None
            if attack:
                worker = threading.Thread(
                    target=_hammer, args=(b.session.spec.channel, stop, sent), daemon=True
                )
            b.supervisor.start()
            if worker is not None:  # once every node owns its ids
                b.wait_frames(lambda f: f.name == "TORQUE_CMD", timeout_s=START_TIMEOUT_S)
                worker.start()
            p, c = plant.result(120), ctrl.result(120)
            stop.set()
            if worker is not None:
                worker.join(10)
            stats = b.session.relay_stats()
        assert p["ok"] and c["ok"], (p.get("trace"), c.get("trace"))
        results.append((p, c, stats, sent[0]))
    (clean_p, clean_c, _, _), (p, c, stats, sent) = results
    assert [r[:2] for r in p["records"]] == [r[:2] for r in clean_p["records"]]
    assert c["seen"] == clean_c["seen"]
    assert p["faults"] == {} and c["faults"] == {}  # nothing reached the nodes
    assert stats["internal_errors"] == 0 and stats["rejected_total"] >= min(sent, 7)
    assert stats["rejected"]["not_owner"] > 0  # the STOP, the commands, the replays


def test_our_id_from_a_local_process_is_an_impostor_whatever_is_rx_says():
    """python-can's SocketCAN marks every frame created on this host is_rx=False (on vcan0:
    every frame), so is_rx cannot tell our own echo from another process's frame; a
    port never gets its own frames back, so our id coming in is someone else's."""
    codec = Codec()
    data = codec.encode("BENCH_CTRL", {"command": int(BenchCommand.STOP), "counter": 7})
    local = can.Message(arbitration_id=codec.frame_id("BENCH_CTRL"), data=data,
                        is_extended_id=False, is_rx=False)  # fmt: skip

    class Local(can.BusABC):  # what SocketCAN gives for another process's frame
        def __init__(self) -> None:
            self.queue = [local]
            super().__init__(channel="local")

        def send(self, msg, timeout=None) -> None:
            pass

        def _recv_internal(self, timeout):
            return (self.queue.pop(0) if self.queue else None), False

    bus = Local()
    try:
        port = Port(bus, codec, node="bench")
        assert port.receive(time.monotonic_ns()) is None
        assert port.faults.as_dict() == {"impostor": 1}
    finally:
        bus.shutdown()


def test_receive_own_messages_is_refused_on_socketcan():
    from bench.errors import ConfigError
    from drivers.bus import open_bus

    with pytest.raises(ConfigError, match="receive_own_messages is not for the bench"):
        open_bus("socketcan:vcan0,receive_own_messages=True")
