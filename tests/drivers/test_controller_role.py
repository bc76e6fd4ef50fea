"""The controller role on the realtime clock (drivers/controller_role.py): each measurement
placed on its own step by the wall clock and the CRC over it, whatever the scheduler did."""

from __future__ import annotations

import random
import uuid

import can
import pytest

from drivers.codec import Codec
from drivers.controller_role import ControllerConfig, ControllerRole
from drivers.port import Port
from drivers.runtime import NodeLoop, NodeState
from tests.drivers.fake_nodes import LAWS

PERIOD = 0.01
CODEC = Codec()


def test_realtime_measurements_that_queued_behind_a_stall_keep_their_steps():
    """The controller was descheduled for 40 periods: the measurements of the 20 steps after
    its last one arrive when its wall-clock estimate has run 40 steps ahead.  Each is its
    own step (the CRC over it says which), none is a CRC fault; a frame of another run
    still is one."""
    bus = can.Bus(interface="virtual", channel=f"stall-{uuid.uuid4().hex[:8]}")
    try:
        port = Port(bus, CODEC, node="controller")
        role = ControllerRole(
            port, LAWS["ramp"], ControllerConfig(period_s=PERIOD, clock="realtime")
        )
        period_ns = int(PERIOD * 1e9)
        role.k, role._last_rx_ns = 100, 0
        values = {"omega_td": 0.0, "tau_td": 0.0, "tau_motor": 0.0, "running": 1,
                  "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0}  # fmt: skip
        seen = []
        for step in range(101, 121):
            data = CODEC.encode("PLANT_MEAS", {**values, "seq": step % 16}, step=step)
            frame = CODEC.decode(CODEC.frame_id("PLANT_MEAS"), data)
            seen.append(role._resolve(frame, 40 * period_ns))
            role.k = step
        assert seen == list(range(101, 121))
        assert port.faults.as_dict() == {}
        other = Codec(run_id=CODEC.run_id + 1)
        data = other.encode("PLANT_MEAS", {**values, "seq": 121 % 16}, step=121)
        frame = CODEC.decode(CODEC.frame_id("PLANT_MEAS"), data)
        assert role._resolve(frame, 41 * period_ns) is None
        assert port.faults.as_dict().get("crc") == 1
    finally:
        bus.shutdown()


MEAS_VALUES = {"omega_td": 0.0, "tau_td": 0.0, "tau_motor": 0.0, "running": 1,
               "watchdog_tripped": 0, "clamped": 0, "cmd_fault": 0}  # fmt: skip
PERIOD_NS = int(PERIOD * 1e9)


def _measurement(step, codec=CODEC, **values):
    """PLANT_MEAS of ``step`` as ``codec``'s plant sends it, decoded by this run's codec."""
    data = codec.encode("PLANT_MEAS", {**MEAS_VALUES, **values, "seq": step % 16}, step=step)
    return CODEC.decode(CODEC.frame_id("PLANT_MEAS"), data)


def _plant_heartbeat(step, alive=0, state=NodeState.RUNNING):
    values = {"state": int(state), "alive": alive, "clock": 1, "faults": 0,
              "step": step}  # fmt: skip
    return CODEC.decode(CODEC.frame_id("HEARTBEAT_PLANT"), CODEC.encode("HEARTBEAT_PLANT", values))


@pytest.fixture
def realtime_controller():
    """A realtime controller role and the steps it answered, driven frame by frame."""
    bus = can.Bus(interface="virtual", channel=f"rt-ctrl-{uuid.uuid4().hex[:8]}")
    answered = []
    port = Port(bus, CODEC, node="controller")
    role = ControllerRole(
        port,
        LAWS["ramp"],
        ControllerConfig(period_s=PERIOD, clock="realtime"),
        lambda m, u: answered.append(m.step),
    )
    yield role, answered
    bus.shutdown()


def test_realtime_measurements_after_a_plant_stall_keep_their_steps(realtime_controller):
    """Seen under load: the plant, descheduled at step 15 (its watchdog tripped), sent
    step 25 next, and the controller, itself behind, read both within a period.  By its
    wall clock step 25 (seq 9) was step 9, in the past: steps 25-29 were counted stale,
    31 a conflict with 15, and every one after a CRC fault (the run called disturbed).
    Frames come in the order the plant sent them: each is the step after the last one
    with its seq whose CRC matches.  Another run's frame still fails the CRC."""
    role, answered = realtime_controller
    for step in range(16):
        role.handle(_measurement(step), step * PERIOD_NS)
    late = [*range(25, 30), *range(31, 41)]  # 30 skipped too: a second, shorter stall
    for i, step in enumerate(late):
        role.handle(_measurement(step), 15 * PERIOD_NS + (i + 1) * PERIOD_NS // 10)
    assert answered == [*range(16), *late]
    assert role.port.faults.as_dict() == {}
    role.handle(_measurement(41, Codec(run_id=CODEC.run_id + 1)), 17 * PERIOD_NS)
    assert role.port.faults.as_dict() == {"crc": 1} and answered[-1] == 40


def test_realtime_first_measurement_is_never_taken_for_another_wrap(realtime_controller):
    """CRC-8 is affine in the step it covers: two steps whose difference it cannot see
    match for every payload (the first pair a wrap apart is 16368 and 16384).  The
    controller read the plant's heartbeat just before such a pair, was descheduled 12
    periods and read the measurements queued behind it (then each as it came): by its
    wall clock the first is the later step of the pair.  Taken for it, the frames after it
    were stale, a conflict and CRC faults.  A frame whose CRC matches two plausible steps
    stays unanswered (not a fault); each frame after that is its own step."""
    role, answered = realtime_controller
    j = next(j for j in range(1 << 16) if CODEC.step_matches(_measurement(j), j + 16))
    role.handle(_plant_heartbeat(j - 1), 0)
    sent = list(range(j, j + 400))
    for i, step in enumerate(sent):
        now = max(12 * PERIOD_NS + i * PERIOD_NS // 10, i * PERIOD_NS)
        role.handle(_measurement(step), now)
        if step % 10 == 0:  # the plant's heartbeat follows its measurement
            role.handle(_plant_heartbeat(step, alive=step // 10 % 16), now)
    assert answered and answered == sent[sent.index(answered[0]) :]
    assert role.port.faults.as_dict() == {}


def test_realtime_old_repeated_and_second_frames_are_still_told_apart(realtime_controller):
    """Frames that are no new step keep their kinds: the last one again is repeated, an
    older one of this run stale, another frame for the last step a conflict; a frame that
    is none of these (another run's, with an old step's seq) fails the CRC."""
    role, answered = realtime_controller
    for step in range(10):
        role.handle(_measurement(step), step * PERIOD_NS)
    now = 10 * PERIOD_NS
    role.handle(_measurement(9), now)
    role.handle(_measurement(7), now)
    role.handle(_measurement(9, omega_td=1.0), now)
    role.handle(_measurement(8, Codec(run_id=CODEC.run_id + 1)), now)
    assert answered == list(range(10))
    assert role.port.faults.as_dict() == {"repeated": 1, "stale": 1, "conflict": 1, "crc": 1}


def test_realtime_controller_joining_a_running_plant_waits_for_its_heartbeat(
    realtime_controller,
):
    """A controller started while the plant runs (a restarted one): the measurements
    before the plant's first heartbeat cannot be placed, and are neither answered nor
    counted (they were counted as CRC faults: a restart made the run disturbed); from the
    heartbeat on, each is its own step."""
    role, answered = realtime_controller
    for i, step in enumerate(range(540, 545)):
        role.handle(_measurement(step), i * PERIOD_NS)
    role.handle(_plant_heartbeat(544), 4 * PERIOD_NS)
    for i, step in enumerate(range(545, 560)):
        role.handle(_measurement(step), (5 + i) * PERIOD_NS)
    assert answered == list(range(545, 560))
    assert role.port.faults.as_dict() == {}
    role.handle(_measurement(560, Codec(run_id=CODEC.run_id + 1)), 20 * PERIOD_NS)
    assert role.port.faults.as_dict() == {"crc": 1}


def _queue(bus, name, step, **values):
    """Put ``name`` of ``step`` on ``bus`` as the plant sends it."""
    if name == "PLANT_MEAS":
        values = {**MEAS_VALUES, **values}
    data = CODEC.encode(name, {**values, "seq": step % 16}, step=step)
    bus.send(can.Message(arbitration_id=CODEC.frame_id(name), data=data, is_extended_id=False))


TRUTH_VALUES = {"omega_dh": 1.0, "disturbance": 0.0, "stuck_fraction": 0.0}


@pytest.mark.parametrize("truth", [False, True])
def test_realtime_controller_behind_answers_only_the_newest_measurement(truth):
    """A controller descheduled for 40 periods used to answer the 40 measurements that had
    queued, one by one, each command as late as the queue was long (at 1 kHz the plant
    then applied torques tens of ms old).  Behind, it answers the newest measurement, with
    its own PLANT_TRUTH (the frames in between are still read in order); the law still
    computes every step (its state), and the others count as superseded; no fault."""
    channel = f"rt-newest-{uuid.uuid4().hex[:8]}"
    rx, tx, tap = (can.Bus(interface="virtual", channel=channel) for _ in range(3))
    answered = []
    try:
        port = Port(rx, CODEC, node="controller")
        config = ControllerConfig(period_s=PERIOD, clock="realtime", needs_truth=truth)
        fed = []  # every step the law computed, answered or not

        def law(m):
            fed.append(m.step)
            return LAWS["ramp"](m)

        role = ControllerRole(port, law, config, lambda m, u: answered.append(m.step))
        loop = NodeLoop(role)
        loop.begin()
        tx.send(can.Message(arbitration_id=CODEC.frame_id("HEARTBEAT_PLANT"),
                            data=_plant_heartbeat(0).data, is_extended_id=False))  # fmt: skip
        assert loop.poll(loop.clock() + PERIOD_NS)

        def queue(steps):
            for step in steps:
                if truth:
                    _queue(tx, "PLANT_TRUTH", step, **TRUTH_VALUES)
                _queue(tx, "PLANT_MEAS", step)

        def until(step):
            deadline = loop.clock() + 50 * PERIOD_NS
            while role.k != step and loop.clock() < deadline:
                loop.poll(loop.clock() + PERIOD_NS)

        queue([0])
        until(0)
        assert answered == [0]
        role._last_rx_ns -= 40 * PERIOD_NS  # then descheduled for 40 periods
        queue(range(1, 41))
        until(40)
        assert answered[-1] == 40
        assert len(answered) <= 4, answered  # caught up in a few reads, not 40 answers
        assert fed == list(range(41))  # the law's state still moves one step a period
        assert role.superseded == 41 - len(answered)
        assert role.missing_truth == 0
        assert port.faults.as_dict() == {}
        commands = []
        while (msg := tap.recv(0)) is not None:
            if msg.arbitration_id == CODEC.frame_id("TORQUE_CMD"):
                commands.append(CODEC.decode(msg.arbitration_id, bytes(msg.data)))
        modulo = CODEC.spec("TORQUE_CMD").step_modulo
        assert [c.values["seq_echo"] for c in commands] == [k % modulo for k in answered]
    finally:
        for bus in (rx, tx, tap):
            bus.shutdown()


def test_realtime_plant_skip_past_the_wrap_seen_late_is_caught_up_by_the_heartbeat(
    realtime_controller,
):
    """Seen at 1 kHz under load: the plant skipped 40 steps (an overrun) while the frames
    queued; the last answered measurement, processed late, put the estimate 38 steps
    behind, the next measurement lay beyond the search (a CRC fault), and so did every one
    after it: the controller never answered again.  The plant's heartbeat carries the full
    step: with it the estimate catches up, and the measurements keep their steps."""
    role, answered = realtime_controller
    role.k, role._last_rx_ns = 100, 0
    assert role._resolve(_measurement(141), 2 * PERIOD_NS) is None  # from the measurement alone
    assert role.port.faults.as_dict() == {"crc": 1}
    role.handle(_plant_heartbeat(140, alive=1), PERIOD_NS)
    for step in range(141, 150):
        role.handle(_measurement(step), (2 + step - 141) * PERIOD_NS)
    assert answered == list(range(141, 150))
    assert role.port.faults.as_dict() == {"crc": 1}


def _plant_under_load(seed, steps=4000, skip_p=0.05, max_skip=80, max_delay_ms=100.0):
    """(arrival time, frame) of a 1 kHz plant under load, in the order it sent them: its
    overruns skip 1..max_skip steps, every frame waits in one in-order queue whose delay
    wanders up to max_delay_ms (now and then jumping: a stall); a heartbeat every 100 ms."""
    rng = random.Random(seed)
    period_ns = 1_000_000
    sent, k = [], 0
    while k < steps:
        sent.append((k * period_ns, "meas", k))
        k += 1 + (rng.randint(1, max_skip) if rng.random() < skip_p else 0)
    sent += [(h * period_ns + 50_000, "hb", h) for h in range(0, steps, 100)]
    out, delay, last = [], 0.0, 0
    for t, kind, step in sorted(sent):
        delay = min(max_delay_ms, max(0.0, delay + rng.gauss(0, 0.5)))
        if rng.random() < 0.002:
            delay = rng.uniform(0, max_delay_ms)
        last = max(last, t + int(delay * 1e6))
        heartbeat = _plant_heartbeat(step, alive=(step // 100) % 16)
        out.append((last, _measurement(step) if kind == "meas" else heartbeat, step))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_realtime_controller_keeps_track_of_a_plant_under_load(seed):
    """Overruns of up to 80 steps and queueing of up to 100 ms, at 1 kHz: every
    measurement is placed on its own step (no CRC fault, nothing answered twice), so
    the controller never falls more than one skip behind (with the estimate from the
    measurements alone it lost track for good in three of these four runs)."""
    bus = can.Bus(interface="virtual", channel=f"rt-load-{uuid.uuid4().hex[:8]}")
    answered = []
    try:
        port = Port(bus, CODEC, node="controller")
        config = ControllerConfig(period_s=0.001, clock="realtime")
        role = ControllerRole(port, LAWS["ramp"], config, lambda m, u: answered.append(m.step))
        meas = 0
        for now, frame, step in _plant_under_load(seed):
            role.handle(frame, now)
            if frame.name == "PLANT_MEAS":
                meas += 1
                assert role.k == step, (step, role.k, port.faults.as_dict())
        assert len(answered) == meas and answered == sorted(set(answered))
        assert port.faults.as_dict() == {}
    finally:
        bus.shutdown()


@pytest.mark.parametrize(("step", "stops"), [(150, True), (151, False), (149, False)])
def test_a_plants_end_is_its_first_heartbeat_seen_when_it_names_the_next_step(step, stops):
    """A controller that joined the bus after the plant's heartbeat before START, in a run
    shorter than a heartbeat period, sees the plant's STOPPED heartbeat first: it stops
    when that heartbeat names the step after the last one it answered, not otherwise."""
    bus = can.Bus(interface="virtual", channel=f"end-{uuid.uuid4().hex[:8]}")
    try:
        port = Port(bus, CODEC, node="controller")
        role = ControllerRole(
            port, LAWS["ramp"], ControllerConfig(period_s=PERIOD, clock="lockstep")
        )
        role.k = 149
        role.handle(_plant_heartbeat(step, alive=1, state=NodeState.STOPPED), 0)
        assert role.done is stops
        if not stops:  # a heartbeat that follows it still counts
            role.handle(_plant_heartbeat(150, alive=2, state=NodeState.STOPPED), 0)
            assert role.done
    finally:
        bus.shutdown()
