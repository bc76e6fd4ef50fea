"""Bus-load arithmetic: CAN frame lengths with bit stuffing."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.busload import (
    bus_load,
    crc15,
    frame_bits,
    msb_bits,
    nominal_bits,
    stuff_bits,
    stuffed_region,
    worst_case_bits,
)
from drivers.codec import Codec


def test_crc15_is_the_can_crc():
    bits = [b for byte in b"123456789" for b in msb_bits(byte, 8)]
    assert crc15(bits) == 0x059E  # CRC-15/CAN check value


def test_frame_lengths_match_the_textbook():
    assert nominal_bits(8) == 111 and worst_case_bits(8) == 135
    assert nominal_bits(0) == 47 and worst_case_bits(0) == 55


def test_stuffing_counts_runs_of_five_including_the_stuff_bit():
    assert stuff_bits([0] * 4) == 0
    assert stuff_bits([0] * 5) == 1
    assert stuff_bits([0] * 9) == 1  # 00000 (1) 0000: the stuff bit breaks the run
    assert stuff_bits([0] * 10) == 2
    assert stuff_bits([0] * 5 + [1] * 4) == 2  # 00000 (1) 1111: the stuff bit starts a run


@settings(max_examples=300, deadline=None)
@given(frame_id=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_every_frame_lies_between_the_nominal_and_the_worst_case(frame_id, data):
    bits = frame_bits(frame_id, data)
    assert nominal_bits(len(data)) <= bits <= worst_case_bits(len(data))
    assert len(stuffed_region(frame_id, data)) == 34 + 8 * len(data)


def test_bench_load_at_100_hz_and_1_khz():
    lengths = {n: s.length for n, s in Codec().frames.items()}
    load = bus_load(lengths, 100.0, 1_000_000)
    assert load.frames_per_s == pytest.approx(3 * 100 + 3 * 10)
    assert load.bits_per_s_worst == pytest.approx(330 * 135)
    fast = bus_load(lengths, 1000.0, 500_000)
    assert fast.load_worst == pytest.approx(3030 * 135 / 500_000)
