"""Node runtime and handshake in one process over python-can's virtual bus."""

from __future__ import annotations

import random
import uuid

import can
import pytest

from bench.errors import HandshakeTimeoutError
from drivers.clocks import Schedule
from drivers.codec import Codec
from drivers.controller_role import ControllerConfig, ControllerRole
from drivers.handshake import PlantConfig, plant_role, unwrap_step
from drivers.impairments import LinkImpairments, PathImpairment
from drivers.link import Link
from drivers.port import LATE_READS, Port
from drivers.runtime import (
    BenchCommand,
    NodeLoop,
    NodeState,
    run_in_process,
)
from tests.drivers.fake_nodes import LAWS, FakePlant

PERIOD = 0.01
CODEC = Codec()


class Lossy(can.BusABC):
    """A virtual bus that loses chosen received frames (a stricter transport)."""

    def __init__(self, channel, lose):
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._lose = lose
        super().__init__(channel)

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        msg = self._bus.recv(timeout)
        if msg is not None and self._lose(msg):
            return None, False
        return msg, False

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


class Late(can.BusABC):
    """A virtual bus that holds chosen received frames back until the same frame comes
    again: a loaded machine, where the controller reads step k only after the plant's
    retry of it."""

    def __init__(self, channel, hold):
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._hold = hold
        self._held = {}
        self._ready = []
        super().__init__(channel)

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        if self._ready:
            return self._ready.pop(0), False
        msg = self._bus.recv(timeout)
        if msg is None:
            return None, False
        key = (msg.arbitration_id, bytes(msg.data))
        if key in self._held:  # the retry: the first one now, the retry next
            self._ready.append(msg)
            return self._held.pop(key), False
        if self._hold(msg):
            self._held[key] = msg
            return None, False
        return msg, False

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


class Pair:
    """A plant and a controller node on one fresh virtual channel."""

    def __init__(self, *, steps=200, link=None, law="ramp", plant_bus=None, ctrl_bus=None,
                 plant_kw=None, ctrl_kw=None):  # fmt: skip
        self.channel = f"rt-{uuid.uuid4().hex[:8]}"
        self.buses = [
            plant_bus or can.Bus(interface="virtual", channel=self.channel),
            ctrl_bus or can.Bus(interface="virtual", channel=self.channel),
        ]
        self.records = []
        self.seen = []
        self.calls = 0

        def counted(m):
            self.calls += 1
            return LAWS[law](m)

        plink = Link(link, CODEC, paths=["command"]) if link else None
        clink = Link(link, CODEC, paths=["measurement"]) if link else None
        self.plant_port = Port(self.buses[0], CODEC, node="plant", link=plink)
        self.ctrl_port = Port(self.buses[1], CODEC, node="controller", link=clink)
        cfg = PlantConfig(period_s=PERIOD, steps=steps, start="now", **(plant_kw or {}))
        self.plant = plant_role(self.plant_port, FakePlant(PERIOD), cfg, self.records.append)
        self.ctrl = ControllerRole(
            self.ctrl_port,
            counted,
            ControllerConfig(period_s=PERIOD, **(ctrl_kw or {})),
            lambda m, u: self.seen.append((m, u)),
        )
        self.loops = [NodeLoop(self.plant), NodeLoop(self.ctrl)]

    def run(self):
        run_in_process(self.loops)
        return self

    def close(self):
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture
def pairs():
    made = []

    def make(**kw):
        pair = Pair(**kw)
        made.append(pair)
        return pair

    yield make
    for pair in made:
        pair.close()


def test_lockstep_in_one_process_applies_command_k_over_step_k(pairs):
    pair = pairs(steps=300).run()
    assert [r.step for r in pair.records] == list(range(300))
    assert [r.torque_nm for r in pair.records] == [10.0 * k for k in range(300)]
    assert pair.calls == 300  # the law ran once per step
    assert pair.plant_port.faults.as_dict() == {} and pair.ctrl_port.faults.as_dict() == {}
    assert pair.plant.state == NodeState.STOPPED and pair.ctrl.done
    # What the controller saw is what the plant measured, to the wire's resolution.
    half = {n: s.resolution / 2 + 1e-9 for n, s in CODEC.spec("PLANT_MEAS").signals.items()}
    for (m, _), r in zip(pair.seen, pair.records, strict=True):
        assert m.step == r.step and m.t_s == pytest.approx(r.step * PERIOD)
        assert m.omega_td_rad_s == pytest.approx(r.output.omega_td_rad_s, abs=half["omega_td"])
        assert m.tau_td_nm == pytest.approx(r.output.tau_td_nm, abs=half["tau_td"])
        assert m.tau_motor_nm == pytest.approx(r.output.tau_motor_nm, abs=half["tau_motor"])


def test_lockstep_is_deterministic_with_impairments(pairs):
    link = LinkImpairments(
        command=PathImpairment(latency_s=0.03, jitter_s=0.02, drop_probability=0.1),
        measurement=PathImpairment(latency_s=0.01, speed_lsb_rad_s=0.01),
        seed=4,
    )
    a = pairs(link=link).run()
    b = pairs(link=link).run()
    assert [r.torque_nm for r in a.records] == [r.torque_nm for r in b.records]
    assert [m.omega_td_rad_s for m, _ in a.seen] == [m.omega_td_rad_s for m, _ in b.seen]


def test_lost_measurements_are_retried_and_answered_from_the_cache(pairs):
    channel = f"lossy-{uuid.uuid4().hex[:8]}"
    lost = set()

    def lose(msg):  # the first PLANT_MEAS of every 7th step never reaches the controller
        if msg.arbitration_id != CODEC.frame_id("PLANT_MEAS"):
            return False
        key = (msg.data[6] & 0x0F, bytes(msg.data))
        if key not in lost and (msg.data[6] & 0x0F) % 7 == 0:
            lost.add(key)
            return True
        return False

    pair = pairs(
        steps=100,
        ctrl_bus=Lossy(channel, lose),
        plant_bus=can.Bus(interface="virtual", channel=channel),
        plant_kw={"retry_s": 0.005},
    ).run()
    assert [r.torque_nm for r in pair.records] == [10.0 * k for k in range(100)]
    assert pair.plant.retries >= len(lost) > 0
    assert pair.calls == 100


def test_lost_commands_are_retried_without_stepping_the_law_twice(pairs):
    channel = f"lossy-{uuid.uuid4().hex[:8]}"
    state = {"n": 0}

    def lose(msg):  # every 5th TORQUE_CMD is lost on its way to the plant
        if msg.arbitration_id != CODEC.frame_id("TORQUE_CMD"):
            return False
        state["n"] += 1
        return state["n"] % 5 == 0

    pair = pairs(
        steps=100,
        plant_bus=Lossy(channel, lose),
        ctrl_bus=can.Bus(interface="virtual", channel=channel),
        plant_kw={"retry_s": 0.005},
    ).run()
    assert [r.torque_nm for r in pair.records] == [10.0 * k for k in range(100)]
    assert pair.calls == 100
    assert pair.ctrl.retries_answered == pair.plant.retries > 0


def test_the_answer_to_a_retry_is_not_a_fault(pairs):
    """The controller reads step k late, after the plant's retry of it: it answers both
    (the second from its cache), and the plant takes the second answer as what it is."""
    channel = f"late-{uuid.uuid4().hex[:8]}"
    held = set()

    def hold(msg):  # the first PLANT_MEAS of every 7th step comes after its retry
        if msg.arbitration_id != CODEC.frame_id("PLANT_MEAS"):
            return False
        key = bytes(msg.data)
        if key not in held and (msg.data[6] & 0x0F) % 7 == 0:
            held.add(key)
            return True
        return False

    pair = pairs(
        steps=100,
        ctrl_bus=Late(channel, hold),
        plant_bus=can.Bus(interface="virtual", channel=channel),
        plant_kw={"retry_s": 0.005},
    ).run()
    assert [r.torque_nm for r in pair.records] == [10.0 * k for k in range(100)]
    assert pair.calls == 100
    assert pair.ctrl.retries_answered == pair.plant.retries >= len(held) > 0
    assert pair.plant_port.faults.as_dict() == {} and pair.ctrl_port.faults.as_dict() == {}


def test_a_command_repeated_without_a_retry_is_still_counted():
    """The same TORQUE_CMD again for a step the plant never retried: ``repeated``."""
    channel = f"rep-{uuid.uuid4().hex[:8]}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    try:
        port = Port(plant_bus, CODEC, node="plant")
        cfg = PlantConfig(period_s=PERIOD, steps=10, start="now", retry_s=60.0)
        plant = plant_role(port, FakePlant(PERIOD), cfg)
        loop = NodeLoop(plant)
        loop.begin()
        values = {"torque": 1.0, "seq_echo": 0, "mode": 1, "alive": 1}
        data = CODEC.encode("TORQUE_CMD", values, step=0)
        for _ in range(2):
            other.send(can.Message(arbitration_id=CODEC.frame_id("TORQUE_CMD"), data=data,
                                   is_extended_id=False))  # fmt: skip
        for _ in range(20):
            loop.poll(0)  # only polls: the retry is a minute away
        assert plant.k == 1 and port.faults.as_dict() == {"repeated": 1}
    finally:
        plant_bus.shutdown()
        other.shutdown()


def test_missing_controller_stops_the_plant_naming_node_and_step():
    bus = can.Bus(interface="virtual", channel=f"alone-{uuid.uuid4().hex[:8]}")
    try:
        port = Port(bus, CODEC, node="plant")
        cfg = PlantConfig(period_s=PERIOD, steps=10, start="now", retry_s=0.02,
                          handshake_timeout_s=0.2)  # fmt: skip
        with pytest.raises(HandshakeTimeoutError, match=r"plant: no TORQUE_CMD for step 0") as e:
            NodeLoop(plant_role(port, FakePlant(PERIOD), cfg)).run()
        assert "retries" in str(e.value) and "no controller heartbeat" in str(e.value)
    finally:
        bus.shutdown()


def test_controller_that_stops_answering_names_the_step(pairs):
    def dead_after_7(m):
        if m.step >= 7:
            raise SystemExit  # never happens: the node is stopped before
        return 0.0

    channel = f"mute-{uuid.uuid4().hex[:8]}"
    pair = pairs(
        steps=20,
        plant_kw={"retry_s": 0.02, "handshake_timeout_s": 0.2},
        ctrl_bus=Lossy(channel, lambda m: m.arbitration_id == CODEC.frame_id("PLANT_MEAS")
                       and (m.data[6] & 0x0F) == 7),
        plant_bus=can.Bus(interface="virtual", channel=channel),
    )  # fmt: skip
    with pytest.raises(
        HandshakeTimeoutError, match=r"plant: no TORQUE_CMD for step 7 \(t=0.07 s\)"
    ):
        pair.run()
    assert pair.plant.state == NodeState.FAULT


def test_controller_without_plant_times_out_naming_the_next_step():
    bus_p = can.Bus(interface="virtual", channel="ctl-alone")
    bus_c = can.Bus(interface="virtual", channel="ctl-alone")
    try:
        ctrl_port = Port(bus_c, CODEC, node="controller")
        config = ControllerConfig(period_s=PERIOD, handshake_timeout_s=0.1)
        role = ControllerRole(ctrl_port, LAWS["ramp"], config)
        loop = NodeLoop(role)
        # One measurement of step 0, then silence.
        Port(bus_p, CODEC, node="plant").send(
            "PLANT_MEAS",
            {"omega_td": 0.0, "tau_td": 0.0, "tau_motor": 0.0, "seq": 0, "running": 1,
             "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0},
        )  # fmt: skip
        with pytest.raises(HandshakeTimeoutError, match=r"controller: no PLANT_MEAS for step 1"):
            loop.run()
    finally:
        bus_p.shutdown()
        bus_c.shutdown()


class Fuzzer:
    """A duck-typed node loop that puts garbage and replays on the bus between polls."""

    class _Role:
        done = False

    def __init__(self, bus, seed=1):
        self.bus = bus
        self.rng = random.Random(seed)
        self.role = self._Role()
        self.replay = []

    def begin(self):
        pass

    def end(self, failed=False):
        pass

    def poll(self, until_ns=None):
        rng = self.rng
        ids = [*sorted(CODEC.frame_ids()), 0x7FF, 0x123]
        n = rng.randrange(8)
        data = bytes(rng.randrange(256) for _ in range(rng.choice([n, 8])))
        self.bus.send(can.Message(arbitration_id=rng.choice(ids), data=data, is_extended_id=False))
        return False


def test_garbage_on_the_bus_is_counted_per_kind_and_changes_nothing(pairs):
    clean = pairs(steps=300).run()
    noisy = pairs(steps=300)
    fuzz_bus = can.Bus(interface="virtual", channel=noisy.channel)
    noisy.buses.append(fuzz_bus)
    run_in_process([*noisy.loops, Fuzzer(fuzz_bus)])
    assert [r.torque_nm for r in noisy.records] == [r.torque_nm for r in clean.records]
    plant_faults = noisy.plant_port.faults.as_dict()
    ctrl_faults = noisy.ctrl_port.faults.as_dict()
    assert plant_faults.get("crc", 0) > 0 and plant_faults.get("dlc", 0) > 0
    assert plant_faults.get("unknown_id", 0) > 0 and plant_faults.get("foreign", 0) > 0
    assert ctrl_faults.get("dlc", 0) > 0
    kinds = {"dlc", "crc", "unknown_id", "foreign", "range", "stale", "repeated", "impostor",
             "conflict"}  # fmt: skip
    assert set(plant_faults) | set(ctrl_faults) <= kinds
    # The plant latched cmd_fault in its measurements after the first bad command.
    assert noisy.plant.cmd_fault
    assert any(m.cmd_fault for m, _ in noisy.seen) and not any(m.cmd_fault for m, _ in clean.seen)


def test_replayed_commands_are_stale_or_repeated(pairs):
    pair = pairs(steps=50)
    captured = []
    pair.ctrl_port.tap = lambda ev: captured.append(ev.message) if ev.direction == "tx" else None
    replay_bus = can.Bus(interface="virtual", channel=pair.channel)
    pair.buses.append(replay_bus)

    class Replayer(Fuzzer):
        def poll(self, until_ns=None):
            cmds = [m for m in captured if m.arbitration_id == CODEC.frame_id("TORQUE_CMD")]
            if len(cmds) > 2 and len(cmds) % 3 == 0:
                self.bus.send(cmds[-2])  # a valid frame, one step old
            return False

    run_in_process([*pair.loops, Replayer(replay_bus)])
    assert [r.torque_nm for r in pair.records] == [10.0 * k for k in range(50)]
    faults = pair.plant_port.faults.as_dict()
    assert faults.get("repeated", 0) + faults.get("stale", 0) > 0
    assert set(faults) <= {"repeated", "stale"}


def test_bench_control_starts_resets_and_stops_a_node():
    channel = f"ctrl-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    try:
        plant_port = Port(buses[0], CODEC, node="plant")
        ctrl_port = Port(buses[1], CODEC, node="controller")
        bench = Port(buses[2], CODEC, node="bench")
        plant = plant_role(plant_port, FakePlant(PERIOD), PlantConfig(period_s=PERIOD))
        ctrl = ControllerRole(ctrl_port, LAWS["ramp"], ControllerConfig(period_s=PERIOD))
        loops = [NodeLoop(plant), NodeLoop(ctrl)]
        for loop in loops:
            loop.begin()
        assert plant.state == NodeState.READY and not plant.started
        bench.send("BENCH_CTRL", {"command": int(BenchCommand.START), "counter": 0})
        for _ in range(200):
            for loop in loops:
                loop.poll(0)
        assert plant.started and plant.k > 10
        plant.cmd_fault = True
        bench.send("BENCH_CTRL", {"command": int(BenchCommand.RESET), "counter": 1})
        bench.send("BENCH_CTRL", {"command": int(BenchCommand.STOP), "counter": 2})
        for _ in range(50):
            for loop in loops:
                if not loop.role.done:
                    loop.poll(0)
        assert plant.done and not plant.cmd_fault
        for loop in loops:
            loop.end()
        # Heartbeats went out: READY, RUNNING, then STOPPED at the end.
        states = []
        while (f := bench.receive(0)) is not None:
            if f.name == "HEARTBEAT_PLANT":
                states.append(NodeState(f.values["state"]))
        assert states[0] == NodeState.READY and states[-1] == NodeState.STOPPED
    finally:
        for bus in buses:
            bus.shutdown()


def test_tap_sees_every_frame_both_ways(pairs):
    pair = pairs(steps=20)
    events = []
    pair.plant_port.tap = events.append
    pair.run()
    tx = [e.frame.name for e in events if e.direction == "tx"]
    rx = [e.frame.name for e in events if e.direction == "rx"]
    assert tx.count("PLANT_MEAS") == 20 and tx.count("PLANT_TRUTH") == 20
    assert rx.count("TORQUE_CMD") == 20
    assert all(e.message.arbitration_id == e.frame.frame_id for e in events)


def test_schedule_is_absolute_and_counts_overruns():
    s = Schedule(10_000_000)
    s.start(1_000_000_000)
    assert s.next_deadline_ns == 1_010_000_000
    assert s.tick(1_010_000_300) == 1
    assert s.next_deadline_ns == 1_020_000_000  # no drift from the late wake-up
    assert s.tick(1_045_000_000) == 3  # deadlines 2 and 3 were missed
    assert s.overruns == 2 and s.next_deadline_ns == 1_050_000_000
    stats = s.stats()
    assert stats["ticks"] == 2 and stats["lateness_max_us"] == pytest.approx(5000.0)


@pytest.mark.parametrize(
    ("seq", "estimate", "expected"),
    [(3, 3.0, 3), (3, 17.9, 19), (0, 31.0, 32), (15, 0.2, -1), (5, 100.0, 101)],
)
def test_unwrap_step_picks_the_nearest(seq, estimate, expected):
    assert unwrap_step(seq, estimate) == expected


def test_realtime_link_holds_frames_back_on_the_monotonic_clock():
    """Send side and receive side: a frame is released no earlier than its latency."""
    import time

    channel = f"rt-link-{uuid.uuid4().hex[:8]}"
    a, b = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    try:
        imp = LinkImpairments(command=PathImpairment(latency_s=0.03, torque_lsb_nm=5.0))
        sender = Port(a, CODEC, node="controller", link=Link(imp, CODEC, clock="realtime"))
        receiver = Port(b, CODEC, node="plant")
        values = {"torque": 12.3, "seq_echo": 0, "mode": 1, "alive": 0}
        t0 = time.monotonic_ns()
        assert sender.send("TORQUE_CMD", values) is None  # held back
        assert receiver.receive(time.monotonic_ns()) is None
        while sender.pending:  # the sender releases it while it waits in receive()
            sender.receive(t0 + 200_000_000)
        frame = receiver.receive(time.monotonic_ns() + 1_000_000_000)
        assert frame is not None and time.monotonic_ns() - t0 >= 30_000_000
        assert frame.values["torque"] == 10.0  # quantised on release

        # Receive side: the plant's port holds an incoming command back.
        plant = Port(b, CODEC, node="plant", link=Link(imp, CODEC, clock="realtime"))
        plain = Port(a, CODEC, node="controller")
        t0 = time.monotonic_ns()
        plain.send("TORQUE_CMD", values)
        frame = plant.receive(t0 + 1_000_000_000)
        assert frame is not None and time.monotonic_ns() - t0 >= 30_000_000
        assert frame.values["torque"] == 10.0
    finally:
        a.shutdown()
        b.shutdown()


MEAS = {"omega_td": 0.0, "tau_td": 0.0, "tau_motor": 0.0, "running": 1,
        "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0}  # fmt: skip
HEARTBEAT = {"state": int(NodeState.RUNNING), "alive": 0, "clock": 0, "faults": 0, "step": 0}


class FakeClock:
    """A monotonic clock the test moves by hand, ns."""

    def __init__(self) -> None:
        self.now_ns = 0

    def __call__(self) -> int:
        return self.now_ns


def _stalled_controller(channel: str, timeout_s: float = 2.0):
    """A lockstep controller loop on a fake clock that has answered step 0 at t = 0, and a
    plant port on the same bus."""
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    plant_bus = can.Bus(interface="virtual", channel=channel)
    plant = Port(plant_bus, CODEC, node="plant")
    role = ControllerRole(
        Port(ctrl_bus, CODEC, node="controller"),
        LAWS["ramp"],
        ControllerConfig(period_s=PERIOD, handshake_timeout_s=timeout_s),
    )
    clock = FakeClock()
    loop = NodeLoop(role, heartbeat_s=3600.0, clock=clock)
    loop.begin()
    plant.send("PLANT_MEAS", {**MEAS, "seq": 0}, step=0)
    assert loop.poll(clock()) and role.k == 0
    return loop, role, plant, clock, (ctrl_bus, plant_bus)


def test_a_stall_of_this_process_does_not_look_like_a_silent_bus():
    """The thread was away for 3 s (a loaded machine; in-process, polling the plant): the
    measurement it waits for is already queued behind a plant heartbeat.  The loop reads
    it before the 2 s deadline fires, and answers it."""
    loop, role, plant, clock, buses = _stalled_controller(f"stall-{uuid.uuid4().hex[:8]}")
    try:
        plant.send("HEARTBEAT_PLANT", HEARTBEAT)
        plant.send("PLANT_MEAS", {**MEAS, "seq": 1}, step=1)
        clock.now_ns = 3_000_000_000
        assert loop.poll(clock())
        assert role.k == 1 and role.commands_sent == 2
        # a deadline with nothing waiting still fires, heartbeats or not
        plant.send("HEARTBEAT_PLANT", HEARTBEAT)
        clock.now_ns = 6_000_000_000
        with pytest.raises(HandshakeTimeoutError, match="no PLANT_MEAS for step 2"):
            loop.poll(clock())
    finally:
        for bus in buses:
            bus.shutdown()


def test_a_flood_past_the_deadline_cannot_hold_the_deadline_off():
    """500 frames that are not the measurement wait past the deadline: the loop reads a
    bounded number of them and the deadline fires in the same poll."""
    loop, _, plant, clock, buses = _stalled_controller(f"flood-{uuid.uuid4().hex[:8]}")
    try:
        for _ in range(500):
            plant.send("HEARTBEAT_PLANT", HEARTBEAT)
        clock.now_ns = 3_000_000_000
        with pytest.raises(HandshakeTimeoutError):
            loop.poll(clock())
        left = 0
        while loop.port.receive(0) is not None:
            left += 1
        assert left >= 500 - 1 - LATE_READS
    finally:
        for bus in buses:
            bus.shutdown()
