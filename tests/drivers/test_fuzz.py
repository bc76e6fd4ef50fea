"""Decoder fuzzing: random frames raise only the declared faults, never anything else."""

from __future__ import annotations

import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codec import Codec, DecodedFrame
from drivers.faults import FAULT_KINDS, FrameFaultError
from drivers.port import Port

CODEC = Codec(node_offset=2)
OUR_IDS = sorted(CODEC.frame_ids())

ids = st.one_of(
    st.sampled_from(OUR_IDS),
    st.sampled_from(sorted(Codec(0).frame_ids())),  # another bench
    st.integers(0, 0x7FF),
)


@settings(max_examples=3000, deadline=None)
@given(frame_id=ids, data=st.binary(min_size=0, max_size=8), extended=st.booleans())
def test_random_frames_raise_only_declared_faults(frame_id, data, extended):
    try:
        frame = CODEC.decode(frame_id, data, is_extended_id=extended)
    except FrameFaultError as err:
        assert err.kind in FAULT_KINDS
        assert str(err)
        return
    assert isinstance(frame, DecodedFrame)
    assert frame.frame_id == frame_id and not extended
    spec = CODEC.spec(frame.name)
    for name, value in frame.values.items():
        sig = spec.signals[name]
        assert sig.minimum <= value <= sig.maximum


@settings(max_examples=500, deadline=None)
@given(frame_id=st.sampled_from(OUR_IDS), data=st.binary(min_size=8, max_size=8))
def test_random_payloads_on_our_ids_decode_or_fault(frame_id, data):
    name = CODEC.frame_name(frame_id)
    try:
        frame = CODEC.decode(frame_id, data[: CODEC.spec(name).length])
    except FrameFaultError as err:
        assert err.kind in {"crc", "range"}
        assert err.frame == name
    else:
        assert frame.name == name


def test_port_counts_random_frames_per_kind_and_never_delivers_a_bad_one():
    """Frames of every kind on a virtual bus: the port hands back only good ones."""
    channel = f"fuzz-{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    port = Port(rx, CODEC, node="plant")
    good = CODEC.encode("TORQUE_CMD", {"torque": 1.0, "seq_echo": 0, "mode": 1, "alive": 0})
    hb = {"state": 2, "alive": 1, "clock": 0, "faults": 0, "step": 4}
    heartbeat = CODEC.encode("HEARTBEAT_CONTROLLER", hb)
    bad_crc = heartbeat[:7] + bytes([heartbeat[7] ^ 0xFF])
    ours = CODEC.encode("HEARTBEAT_PLANT", hb)  # the plant's own id, from someone else
    frames = [
        can.Message(arbitration_id=0x112, data=good, is_extended_id=False),  # good
        can.Message(arbitration_id=0x112, data=good[:6], is_extended_id=False),  # dlc
        can.Message(arbitration_id=0x712, data=bad_crc, is_extended_id=False),  # crc
        can.Message(arbitration_id=0x702, data=ours, is_extended_id=False),  # impostor
        can.Message(arbitration_id=0x110, data=good, is_extended_id=False),  # foreign
        can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False),  # unknown id
        can.Message(arbitration_id=0x112, data=good, is_extended_id=True),  # extended
        can.Message(arbitration_id=0x112, is_remote_frame=True, is_extended_id=False),  # remote
    ]
    try:
        for msg in frames:
            tx.send(msg)
        got = []
        deadline = time.monotonic_ns() + 2_000_000_000
        while port.frames_rx < len(frames) and time.monotonic_ns() < deadline:
            frame = port.receive(deadline)
            if frame is not None:
                got.append(frame)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert [f.name for f in got] == ["TORQUE_CMD"]
    faults = {"dlc": 1, "crc": 1, "foreign": 1, "unknown_id": 3, "impostor": 1}
    assert port.faults.as_dict() == faults
    assert port.faults.total == 6  # another bench's frame is not a fault of ours
    # A frame with a step is checked by whoever knows the step: the port counts a mismatch.
    assert port.check_step(got[0], 0)
    assert not port.check_step(got[0], 16)
    assert port.faults["crc"] == 2


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_declared_kind_has_a_class(kind):
    classes = {c.kind for c in _subclasses(FrameFaultError)}
    assert kind in classes


def _subclasses(cls):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)
