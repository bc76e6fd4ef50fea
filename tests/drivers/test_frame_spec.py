"""Where the DBC puts each signal's bits, checked against cantools' own packer.

The codec packs and unpacks frames with the layout of :mod:`drivers.frame_spec`, not with
cantools; cantools (``Message.encode``/``decode`` on raw values) is the independent
reference here, on the shipped DBC and on one that has what it does not: Motorola
(big-endian) signals, signed and unsigned, across byte boundaries, mixed with Intel ones
in one frame, and a frame without a CRC.
"""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ConfigError
from drivers.codec import DBC_PATH, Codec
from drivers.crc import frame_crc
from drivers.faults import SignalRangeError

MIXED_DBC = """VERSION ""
NS_ :
BS_:
BU_: PLANT CONTROLLER
BO_ 256 MOTO: 8 PLANT
 SG_ a : 7|12@0- (0.5,0) [-1000|1000] "Nm" CONTROLLER
 SG_ b : 11|5@0+ (1,0) [0|31] "" CONTROLLER
 SG_ c : 22|20@0- (0.001,-3) [-500|500] "rad/s" CONTROLLER
 SG_ d : 40|9@1+ (1,0) [0|400] "" CONTROLLER
 SG_ e : 49|3@1- (1,0) [-4|3] "" CONTROLLER
 SG_ crc : 63|8@0+ (1,0) [0|255] "" CONTROLLER
BO_ 272 PLAIN: 5 CONTROLLER
 SG_ x : 31|16@0+ (0.01,0) [0|600] "" PLANT
 SG_ y : 0|17@1- (2,100) [-100000|100000] "" PLANT
 SG_ z : 17|7@1+ (1,0) [0|127] "" PLANT
"""


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    path = tmp_path_factory.mktemp("dbc") / "mixed.dbc"
    path.write_text(MIXED_DBC)
    return Codec(dbc_path=path, run_id=0xC0FFEE)


SHIPPED = Codec(run_id=12345)


def _raw_strategy(sig):
    if sig.choices is not None:
        return st.sampled_from(sorted(sig.choices))
    return st.integers(sig.raw_min, sig.raw_max)


def _reference_bytes(codec, name, raw, step):
    """cantools' packing of the raw values, the CRC (if any) put in the last byte."""
    spec = codec.spec(name)
    msg = codec.database.get_message_by_name(name)
    full = dict(raw)
    if spec.protected:
        full["crc"] = 0
    data = bytearray(msg.encode(full, scaling=False, padding=False, strict=False))
    if spec.protected:
        data[-1] = frame_crc(spec.frame_id, data, run_id=codec.run_id, step=step)
    return bytes(data)


def _physical(sig, r):
    return r * int(sig.scale) + int(sig.offset) if sig.integer else r * sig.scale + sig.offset


def _check_against_cantools(codec, name, data):
    spec = codec.spec(name)
    raw = {n: data.draw(_raw_strategy(s), label=n) for n, s in spec.signals.items() if n != "crc"}
    step = raw.get(spec.step_signal, 0) if spec.step_signal else 0
    if spec.step_signal:
        step += data.draw(st.integers(0, 1000), label="wraps") * spec.step_modulo
    values = {n: _physical(spec.signals[n], r) for n, r in raw.items()}
    encoded = codec.encode(name, values, step=step if spec.step_signal else None)
    assert encoded == _reference_bytes(codec, name, raw, step)
    decoded = codec.decode(spec.frame_id, encoded).values
    reference = codec.database.get_message_by_name(name).decode(
        encoded, decode_choices=False, scaling=False
    )
    assert decoded == {n: _physical(spec.signals[n], int(reference[n])) for n in values}


@settings(max_examples=60, deadline=None)
@given(data=st.data(), name=st.sampled_from(sorted(SHIPPED.frames)))
def test_the_shipped_frames_pack_as_cantools_packs_them(name, data):
    _check_against_cantools(SHIPPED, name, data)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), name=st.sampled_from(["MOTO", "PLAIN"]))
def test_motorola_and_mixed_frames_pack_as_cantools_packs_them(mixed, name, data):
    _check_against_cantools(mixed, name, data)


@settings(max_examples=100, deadline=None)
@given(payload=st.binary(min_size=5, max_size=5))
def test_any_payload_of_a_frame_without_crc_decodes_as_cantools_reads_it(mixed, payload):
    """Every bit pattern: in range it is cantools' value, out of range an error."""
    spec = mixed.spec("PLAIN")
    reference = mixed.database.get_message_by_name("PLAIN").decode(
        payload, decode_choices=False, scaling=False
    )
    in_range = all(s.raw_min <= reference[n] <= s.raw_max for n, s in spec.signals.items())
    if in_range:
        values = mixed.decode(spec.frame_id, payload).values
        assert values == {n: _physical(s, int(reference[n])) for n, s in spec.signals.items()}
    else:
        with pytest.raises(SignalRangeError, match=r"PLAIN\.[xyz]="):
            mixed.decode(spec.frame_id, payload)


def test_the_layout_is_where_the_dbc_says(mixed):
    """Hand-read positions: an Intel signal's shift is its start bit; a Motorola
    signal's start bit is its most significant bit in the DBC's numbering."""
    meas = SHIPPED.spec("PLANT_MEAS").signals
    assert (meas["tau_td"].shift, meas["tau_td"].bits, meas["tau_td"].signed) == (16, 18, True)
    assert not meas["tau_td"].big_endian
    moto = mixed.spec("MOTO").signals
    # a: bits 7…0 of byte 0 and 7…4 of byte 1, so the word's bits 63…52
    assert (moto["a"].shift, moto["a"].bits, moto["a"].big_endian) == (52, 12, True)
    assert moto["b"].shift == 47  # byte 1 bits 3…0, byte 2 bit 7: word bits 51…47


@pytest.mark.parametrize(
    "line, message",
    [
        (' SG_ f : 0|32@1- (1,0) [0|0] "" CONTROLLER', "float signals are not supported"),
        (' SG_ m M : 0|8@1+ (1,0) [0|3] "" CONTROLLER', "multiplexed frames are not supported"),
    ],
)
def test_what_a_drillbench_frame_cannot_be_is_refused_naming_it(tmp_path, line, message):
    text = f'VERSION ""\nNS_ :\nBS_:\nBU_: PLANT CONTROLLER\nBO_ 256 ODD: 8 PLANT\n{line}\n'
    if "M :" in line:
        text += ' SG_ v m0 : 8|8@1+ (1,0) [0|255] "" CONTROLLER\n'
    else:
        text += "SIG_VALTYPE_ 256 f : 1;\n"
    path = tmp_path / "odd.dbc"
    path.write_text(text)
    with pytest.raises(ConfigError, match=f"ODD.*{message}"):
        Codec(dbc_path=path)


def test_the_shipped_dbc_loads_with_cantools_as_the_codec_reads_it():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    for msg in db.messages:
        spec = SHIPPED.spec(msg.name)
        assert [s.name for s in msg.signals] == list(spec.signals)
        assert all(s.length == spec.signals[s.name].bits for s in msg.signals)
