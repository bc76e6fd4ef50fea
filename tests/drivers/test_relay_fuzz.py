"""No input kills or stalls the relay: a seeded mutator over its protocol, and the issue's
abuse cases one by one.

Each fuzzed input is one thing a hostile local client can send: a well-formed or broken
binary or JSON frame, JSON that is not JSON, events of wrong shapes and types, huge
values, unknown events, periodic tasks with absurd periods, WebSocket frames the relay
must refuse (fragments, reserved bits, no mask, oversize), raw garbage, and connections
that never upgrade.  Between batches two python-can-remote clients (members of the bus as
the nodes are) must still exchange a frame, the serving thread must be alive, the relay
must have met no unexpected error, and its queues must stay within their bounds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import random
import socket
import struct
import threading
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.bus import close_bus
from drivers.relay_messages import (
    REASONS,
    CanFrame,
    RelayInputError,
    frame_from_binary,
    frame_from_json,
    periodic_start,
)
from drivers.remote_relay import RelayLimits, RelayServerThread
from tests.drivers.bus_abuse import RawClient, flood_blob, kill_events
from tests.timing import scaled

#: Inputs of the seeded run (the issue asks for at least 1000).
FUZZ_INPUTS = 5000
PROBE_EVERY = 100
LIMITS = RelayLimits(handshake_timeout_s=0.5, max_queue_bytes=64 * 1024)
#: The members' probe: a contract id (HEARTBEAT_BENCH), so one sender per id holds.
PROBE_ID = 0x720

_HUGE = [2**31, 2**32, 2**40, 2**63, 2**64, 2**200, -1, -(2**40)]
_ODD = [None, True, False, "x", "", [], {}, [1, 2], {"a": 1}, 1.5, float("nan"), 1e308]


def _value(rng: random.Random) -> object:
    pick = rng.random()
    if pick < 0.3:
        return rng.choice(_HUGE)
    if pick < 0.6:
        return rng.choice(_ODD)
    return rng.randrange(-5, 3000)


def _good_payload(rng: random.Random) -> dict:
    n = rng.randrange(9)
    return {
        "arbitration_id": rng.randrange(0x800),
        "is_extended_id": False,
        "is_remote_frame": False,
        "is_error_frame": False,
        "dlc": n,
        "data": [rng.randrange(256) for _ in range(n)],
    }


def _mutated_payload(rng: random.Random) -> object:
    if rng.random() < 0.15:
        return _value(rng)
    payload = _good_payload(rng)
    for _ in range(rng.randrange(1, 4)):
        key = rng.choice([*payload, "is_fd", "bitrate_switch", "timestamp", "surprise"])
        action = rng.random()
        if action < 0.2:
            payload.pop(key, None)
        elif action < 0.4 and key == "data":
            payload["data"] = [rng.choice([0, 255, 256, -1, "x", True, 1.5]) for _ in range(9)]
        elif action < 0.5 and key == "data":
            payload["data"] = list(range(rng.choice([9, 64, 65, 300]))) if rng.random() else []
        else:
            payload[key] = _value(rng)
    return payload


def _masked(opcode: int, payload: bytes, *, fin=True, rsv=0, mask=True, length=None) -> bytes:
    n = len(payload) if length is None else length
    first = (0x80 if fin else 0) | rsv | opcode
    m = 0x80 if mask else 0
    if n <= 125:
        head = bytes((first, m | n))
    elif n <= 0xFFFF:
        head = bytes((first, m | 126)) + struct.pack(">H", n)
    else:
        head = bytes((first, m | 127)) + struct.pack(">Q", n)
    if not mask:
        return head + payload
    key = os.urandom(4)
    body = bytes(b ^ key[i % 4] for i, b in enumerate(payload))
    return head + key + body


# --------------------------------------------------------------------------- inputs
def _binary_frame(rng, client):
    if rng.random() < 0.05:  # the member's id: one sender per id
        client.send_can(PROBE_ID, (2**63).to_bytes(8, "little"))
        return
    if rng.random() < 0.3:
        client.send_can(rng.randrange(0x800), bytes(rng.randrange(256) for _ in range(8)))
        return
    arb = rng.choice([rng.randrange(0x800), rng.randrange(2**32), 0x1FFFFFFF, 0x20000000])
    data = bytes(rng.randrange(256) for _ in range(rng.choice([0, 3, 8, 9, 12, 64, 65, 100])))
    head = struct.pack(">dIBB", rng.random(), arb, rng.randrange(256), rng.randrange(256))
    message = rng.choice([b"\x01" + head + data, b"\x01" + head[: rng.randrange(14)],
                          b"\x02" + head + data, b"", bytes([rng.randrange(256)])])  # fmt: skip
    client.send_frame(0x2, message)


def _json_message(rng, client):
    payload = _good_payload(rng) if rng.random() < 0.3 else _mutated_payload(rng)
    client.send_text(json.dumps({"type": "message", "payload": payload}))


def _not_json(rng, client):
    choice = rng.randrange(6)
    if choice == 0:
        text = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    elif choice == 1:
        text = b'{"type": "message", "payload": {"arbitration_id": 1'  # truncated
    elif choice == 2:
        text = b"\xff\xfe" + b'{"type": "bus_request"}'  # not UTF-8
    elif choice == 3:
        text = b"[" * 5000 + b"]" * 5000  # deeper than the JSON parser recurses
    elif choice == 4:
        text = b'{"type": "message", "payload": {"arbitration_id": ' + b"9" * 5000 + b"}}"
    else:
        text = b'{"type": "periodic_start", "payload": {"period": NaN}}'
    client.send_text(text)


def _wrong_shape(rng, client):
    event = rng.choice([[], 1, "x", None, {}, {"type": 7}, {"type": None}, {"payload": {}},
                        {"type": "message"}, {"type": "periodic_stop"}])  # fmt: skip
    client.send_text(json.dumps(event))


def _unknown_event(rng, client):
    kind = rng.choice(["nope", "MESSAGE", "bus_response", "error", "x" * 500, ""])
    client.send_event(kind, _value(rng))


def _periodic(rng, client):
    if rng.random() < 0.3:
        client.send_event("periodic_stop", rng.choice([_value(rng), rng.randrange(0x800)]))
        return
    period = rng.choice([1e-30, 0, -1, 1e-9, 1e-4, 1e308, 0.01, 0.05, "x", None, True,
                         float("inf"), float("nan")])  # fmt: skip
    duration = rng.choice([None, 0, -1, 0.05, 1e308, "x", float("nan")])
    msg = _good_payload(rng) if rng.random() < 0.7 else _mutated_payload(rng)
    payload = {"period": period, "duration": duration, "msg": msg}
    if rng.random() < 0.1:
        payload = rng.choice([_value(rng), {**payload, "extra": 1}, {"msg": msg}])
    client.send_event("periodic_start", payload)


def _bus_request(rng, client):
    client.send_event("bus_request", rng.choice([{"config": {}}, _value(rng), {"config": "x"}]))


def _websocket(rng, client):
    choice = rng.randrange(8)
    body = json.dumps({"type": "bus_request", "payload": {}}).encode()
    if choice == 0:
        client.send_raw(_masked(rng.choice([0x0, 0x3, 0x7, 0xB, 0xF]), body))
    elif choice == 1:
        client.send_raw(_masked(0x1, body, rsv=rng.choice([0x10, 0x20, 0x40])))
    elif choice == 2:
        client.send_raw(_masked(0x1, body[:5], fin=False) + _masked(0x0, body[5:]))
    elif choice == 3:
        client.send_raw(_masked(0x1, body, mask=False))
    elif choice == 4:
        client.send_frame(0x9, os.urandom(rng.randrange(126)))  # ping: a pong comes back
    elif choice == 5:
        client.send_raw(_masked(0x9, os.urandom(200)))  # a control frame too long
    elif choice == 6:
        client.send_frame(0xA, b"unsolicited pong")
    else:
        client.send_frame(0x1, b" " * (LIMITS.max_message_bytes - 100))  # long, but not too


_INPUTS = [
    (_binary_frame, 4),
    (_json_message, 4),
    (_not_json, 2),
    (_wrong_shape, 2),
    (_unknown_event, 1),
    (_periodic, 3),
    (_bus_request, 1),
    (_websocket, 3),
]
#: Inputs that end the attacker's connection (a new one follows).
_ENDINGS = ["close", "oversize", "garbage", "handshake"]


def _ending(rng, client, relay) -> None:
    kind = rng.choice(_ENDINGS)
    if kind == "close":
        client.send_frame(0x8, b"\x03\xe8")
    elif kind == "oversize":
        client.send_raw(_masked(0x2, b"", length=rng.choice([2**20, 2**40, 2**63])))
    elif kind == "garbage":
        client.send_raw(os.urandom(rng.randrange(1, 3000)))
    else:
        _bad_handshake(rng, relay)


def _bad_handshake(rng, relay) -> None:
    with socket.create_connection((relay.host, relay.port), timeout=5) as sock:
        request = rng.choice([
            b"GET / HTTP/1.1\r\nUpgrade: websocket\r\nSec-WebSocket-Key: \xe9\xe9\r\n\r\n",
            b"GET / HTTP/1.1\r\nUpgrade: websocket\r\nSec-WebSocket-Key: c2hvcnQ=\r\n\r\n",
            b"POST / HTTP/1.1\r\nUpgrade: websocket\r\n\r\n",
            b"GET / HTTP/1.1\r\n" + b"X: " + b"a" * 20000,
            os.urandom(500) + b"\r\n\r\n",
            b"GET / HTTP/1.1\r\nUpgrade: websocket\r\n",  # never finished (timed out)
        ])  # fmt: skip
        sock.sendall(request)


# --------------------------------------------------------------------------- probes
def _members(relay):
    a = can.Bus(interface="remote", channel=relay.url)
    b = can.Bus(interface="remote", channel=relay.url)
    return a, b


def _probe(a, b, n: int, timeout_s: float = 10.0) -> None:
    """A frame from one member reaches the other (through whatever the fuzzer left)."""
    data = n.to_bytes(8, "little")
    a.send(can.Message(arbitration_id=PROBE_ID, data=data, is_extended_id=False))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = b.recv(max(0.0, deadline - time.monotonic()))
        if msg is not None and msg.arbitration_id == PROBE_ID and bytes(msg.data) == data:
            return
    raise AssertionError(f"probe {n}: the relay did not pass a member's frame on")


def _sync(client, relay) -> None:
    """Every input sent so far has been handled (or the attacker was dropped)."""
    with contextlib.suppress(ConnectionError, OSError):
        client.sync()


def _check(relay, limits: RelayLimits) -> dict:
    stats = relay.stats()
    assert relay.alive, "the relay's thread died"
    assert stats["internal_errors"] == 0, stats
    assert stats["connected"] <= limits.max_clients
    n = stats["connected"]  # a queue per receiver and sender, and a 64 KiB outbox
    assert stats["queued_bytes"] <= n * ((n + 1) * limits.max_queue_bytes + 2 * 65536)
    assert stats["tasks"] <= limits.max_tasks_per_client * limits.max_clients
    return stats


def test_fuzzed_inputs_never_kill_stall_or_bloat_the_relay(caplog):
    caplog.set_level(logging.WARNING, logger="drivers.remote_relay")
    rng = random.Random(20261214)
    weighted = [f for f, w in _INPUTS for _ in range(w)]
    started = time.monotonic()
    with RelayServerThread(limits=LIMITS) as relay:
        a, b = _members(relay)
        _probe(a, b, 0)  # the member sends its id first: it owns it
        client = RawClient(relay.host, relay.port)
        sent = 0
        try:
            for i in range(FUZZ_INPUTS):
                try:
                    if rng.random() < 0.03:
                        _ending(rng, client, relay)
                        client.close()
                        client = RawClient(relay.host, relay.port, join=rng.random() < 0.9)
                    else:
                        rng.choice(weighted)(rng, client)
                except OSError:  # the relay dropped this attacker: it may
                    client.close()
                    client = RawClient(relay.host, relay.port)
                sent += 1
                if i % PROBE_EVERY == PROBE_EVERY - 1:
                    _sync(client, relay)
                    _probe(a, b, i)
                    _check(relay, LIMITS)
            _sync(client, relay)
            _probe(a, b, FUZZ_INPUTS)
            stats = _check(relay, LIMITS)
        finally:
            client.close()
            close_bus(a)
            close_bus(b)
    elapsed = time.monotonic() - started
    assert sent == FUZZ_INPUTS >= 1000
    # the inputs reached every check the relay has
    rejected = {r for r, n in stats["rejected"].items() if n}
    assert rejected >= set(REASONS) - {"too_many_tasks", "not_joined"}, stats["rejected"]
    assert not [r for r in caplog.records if r.exc_info], "a traceback in the relay's log"
    print(f"relay fuzz: {sent} inputs in {elapsed:.1f} s; {stats}")


@pytest.mark.parametrize("kind,payload", kill_events(), ids=lambda v: str(v)[:30])
def test_the_events_that_killed_the_old_relay_are_counted_and_dropped(kind, payload):
    with RelayServerThread() as relay:
        a, b = _members(relay)
        attacker = RawClient(relay.host, relay.port)
        try:
            attacker.send_event(kind, payload)
            opcode, reply = attacker.read_frame(5.0)  # the offender is told why
            assert opcode == 0x1 and json.loads(reply)["type"] == "error"
            _probe(a, b, 1)
            stats = relay.stats()
            assert stats["rejected_total"] == 1 and stats["internal_errors"] == 0
        finally:
            attacker.close()
            close_bus(a)
            close_bus(b)


def test_a_periodic_task_below_the_minimum_period_is_refused():
    msg = {"arbitration_id": 0x7F0, "dlc": 1, "data": [5]}
    with RelayServerThread() as relay:
        attacker = RawClient(relay.host, relay.port)
        try:
            attacker.send_event("periodic_start", {"period": 1e-30, "duration": None, "msg": msg})
            _, reply = attacker.read_frame(5.0)
            assert "below the relay's 0.001 s" in json.loads(reply)["payload"]
            assert relay.stats()["rejected"]["period_too_short"] == 1
            assert relay.stats()["tasks"] == 0
        finally:
            attacker.close()


def test_periodic_tasks_never_send_faster_than_their_period_nor_beyond_the_budget():
    limits = RelayLimits(max_periodic_rate_hz=1500.0)
    with RelayServerThread(limits=limits) as relay:
        a, b = _members(relay)
        attacker = RawClient(relay.host, relay.port)
        try:
            for arb in (0x7F0, 0x7F1):  # 2 x 1000 frames/s: the second is over the budget
                msg = {"arbitration_id": arb, "dlc": 1, "data": [5]}
                attacker.send_event("periodic_start", {"period": 1e-3, "duration": None,
                                                       "msg": msg})  # fmt: skip
            _, reply = attacker.read_frame(5.0)
            assert "1500 frames/s in all" in json.loads(reply)["payload"]
            t0 = time.monotonic()
            got = 0
            while time.monotonic() - t0 < 0.3:
                msg = b.recv(0.05)
                got += msg is not None and msg.arbitration_id == 0x7F0
            elapsed = time.monotonic() - t0
            # an upper bound only: a slow machine sends fewer, never more
            assert 0 < got <= elapsed / 1e-3 + 5
            assert relay.stats()["tasks"] == 1
        finally:
            attacker.close()
            close_bus(a)
            close_bus(b)


def test_a_client_that_does_not_read_gets_a_bounded_queue_and_the_others_are_served():
    limits = RelayLimits(max_queue_bytes=32 * 1024, max_frames_per_s=1e6, burst_frames=1e5)
    with RelayServerThread(limits=limits) as relay:
        a, b = _members(relay)
        sleeper = RawClient(relay.host, relay.port, rcvbuf=4096)  # joins, never reads
        flooder = RawClient(relay.host, relay.port)
        blob = flood_blob(0x123, bytes(8))
        try:
            for _ in range(2000):  # 128 000 frames, 2.7 MB
                flooder.send_raw(blob)
                while b.recv(0) is not None:
                    pass
            flooder.sync(30.0)
            stats = relay.stats()
            assert stats["dropped"] > 0  # frames the sleeper never had room for
            # the flooder's queue at the sleeper (and at b), and their outboxes at most
            assert stats["queued_bytes"] <= 2 * (limits.max_queue_bytes + 65536 + 64)
            _probe(a, b, 2, timeout_s=30.0)
        finally:
            sleeper.close()
            flooder.close()
            close_bus(a)
            close_bus(b)


def test_a_flooding_client_is_held_to_its_rate_and_the_members_frames_get_through():
    limits = RelayLimits(max_frames_per_s=5000.0, burst_frames=500.0)
    with RelayServerThread(limits=limits) as relay:
        a, b = _members(relay)
        stop = threading.Event()
        flooder = RawClient(relay.host, relay.port)
        blob = flood_blob(0x123, bytes(8))

        def flood() -> None:
            with contextlib.suppress(OSError):
                while not stop.is_set():
                    flooder.send_raw(blob)

        worker = threading.Thread(target=flood, daemon=True)
        t0 = time.monotonic()
        worker.start()
        try:
            # the flood past its burst (on a loaded machine the flooding thread may need a
            # while to send that much), then the members' frames while it is held back
            deadline = t0 + scaled(60)
            while relay.stats()["throttled"] == 0:
                assert time.monotonic() < deadline, "the flood was never throttled"
                time.sleep(0.01)
            for n in range(20):  # each probe queues behind at most the flood's share
                _probe(a, b, 100 + n)
            stats = relay.stats()
            elapsed = time.monotonic() - t0
        finally:
            stop.set()
            flooder.close()
            worker.join(10)
            close_bus(a)
            close_bus(b)
    assert stats["throttled"] > 0
    # an upper bound only: the flooder's frames relayed never beat its rate
    assert stats["frames"] <= elapsed * limits.max_frames_per_s + limits.burst_frames + 40


def test_a_flood_fills_its_own_queue_at_a_slow_receiver_not_the_others():
    """The relay writes each sender's frames to a receiver in turn: the member's frames
    reach a receiver that falls behind a flood, the flood's are the ones dropped."""
    limits = RelayLimits(max_queue_bytes=16 * 1024, max_frames_per_s=1e6, burst_frames=1e5)
    with RelayServerThread(limits=limits) as relay:
        a = can.Bus(interface="remote", channel=relay.url)
        slow = RawClient(relay.host, relay.port, rcvbuf=4096)  # reads only at the end
        flooder = RawClient(relay.host, relay.port)
        blob = flood_blob(0x7A0, bytes(8))
        try:
            for _ in range(3000):  # 192 000 frames, 4 MB: past every buffer on the way
                flooder.send_raw(blob)
            flooder.sync(30.0)
            for n in range(50):
                a.send(can.Message(arbitration_id=0x7EE, data=n.to_bytes(8, "little"),
                                   is_extended_id=False))  # fmt: skip
            for _ in range(100):
                flooder.send_raw(blob)
            flooder.sync(30.0)
            assert relay.stats()["dropped"] > 0
            got = []
            deadline = time.monotonic() + 30
            while len(got) < 50 and time.monotonic() < deadline:
                arb, data = slow.read_can(max(0.0, deadline - time.monotonic()))
                if arb == 0x7EE:
                    got.append(int.from_bytes(data, "little"))
            assert got == list(range(50))  # every one, in order
        finally:
            slow.close()
            flooder.close()
            close_bus(a)


def test_one_sender_per_id_of_the_contract_until_it_disconnects():
    with RelayServerThread() as relay:
        a, b = _members(relay)
        other = RawClient(relay.host, relay.port)
        try:
            _probe(a, b, 1)  # a owns PROBE_ID now
            other.send_can(PROBE_ID, b"\xff" * 8)  # what a second sender of it would send
            a.send(can.Message(arbitration_id=0x7F0, data=b"\x01", is_extended_id=False))
            other.send_can(0x7F0, b"\x02")  # not a contract id: anyone may send it
            other.sync()
            got = [b.recv(2.0) for _ in range(2)]
            # two senders on two connections: which comes first is not defined
            assert sorted((m.arbitration_id, bytes(m.data)) for m in got if m) == [
                (0x7F0, b"\x01"),
                (0x7F0, b"\x02"),
            ]
            assert relay.stats()["rejected"]["not_owner"] == 1
            close_bus(a)
            deadline = time.monotonic() + 10
            while relay.stats()["connected"] > 2:  # until the relay has seen a go
                assert time.monotonic() < deadline, "the relay never saw the member go"
                time.sleep(0.01)
            other.send_can(PROBE_ID, b"\x02" * 8)
            msg = b.recv(5.0)
            assert msg is not None and bytes(msg.data) == b"\x02" * 8
        finally:
            other.close()
            close_bus(a)
            close_bus(b)


def test_the_relay_reads_the_contract_ids_as_the_codec_does():
    from drivers.codec import MAX_NODE_OFFSET, Codec
    from drivers.relay_clients import contract_ids

    offsets = range(MAX_NODE_OFFSET + 1)
    assert contract_ids() == frozenset().union(*(Codec(n).frame_ids() for n in offsets))


def test_clients_beyond_the_limit_are_refused_and_counted():
    limits = RelayLimits(max_clients=3)
    with RelayServerThread(limits=limits) as relay:
        held = [RawClient(relay.host, relay.port) for _ in range(3)]
        try:
            with pytest.raises((ConnectionError, OSError)):
                RawClient(relay.host, relay.port)
            assert relay.stats()["refused"] == 1
        finally:
            for c in held:
                c.close()


# --------------------------------------------------------------------------- validators
_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
_frame_like = st.fixed_dictionaries(
    {},
    optional={
        "arbitration_id": st.integers(-5, 2**33) | _json,
        "dlc": st.integers(-1, 70) | _json,
        "data": st.lists(st.integers(-2, 300), max_size=70) | _json,
        "is_extended_id": st.booleans() | _json,
        "is_remote_frame": st.booleans(),
        "is_fd": st.booleans(),
        "bitrate_switch": st.booleans(),
    },
)


def _well_formed(frame: CanFrame) -> None:
    flags = frame.flags
    assert frame.arbitration_id <= (0x1FFFFFFF if flags & 1 else 0x7FF)
    assert len(frame.data) <= (64 if flags & 8 else 8)
    assert frame.dlc == len(frame.data) or flags & 2
    # python-can-remote's client reads it back without trouble
    back = frame_from_binary(frame.binary(1.0))
    assert back == frame


@settings(max_examples=1500, deadline=None)
@given(payload=_frame_like | _json)
def test_json_frames_are_well_formed_or_rejected_with_a_reason(payload):
    try:
        frame = frame_from_json(payload)
    except RelayInputError as err:
        assert err.reason in REASONS
        return
    _well_formed(frame)


@settings(max_examples=1500, deadline=None)
@given(
    message=st.binary(max_size=90),
    head=st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 255), st.integers(0, 255)),
)
def test_binary_frames_are_well_formed_or_rejected_with_a_reason(message, head):
    for candidate in (message, b"\x01" + struct.pack(">dIBB", 0.0, *head) + message[:64]):
        try:
            frame = frame_from_binary(candidate)
        except RelayInputError as err:
            assert err.reason == "bad_binary"
            continue
        _well_formed(frame)


@settings(max_examples=500, deadline=None)
@given(payload=_json | st.fixed_dictionaries({"period": _json, "duration": _json,
                                               "msg": _frame_like}))  # fmt: skip
def test_periodic_starts_are_checked(payload):
    try:
        start = periodic_start(payload, 1e-3)
    except RelayInputError as err:
        assert err.reason in {"bad_periodic", "period_too_short"}
        return
    assert start.period_s >= 1e-3 and start.period_s < float("inf")
    assert start.duration_s is None or start.duration_s > 0
