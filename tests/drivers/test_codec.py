"""The CAN contract: the DBC's frames and scaling, and the codec's strictness."""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ConfigError, FrameError
from drivers.codec import DBC_PATH, Codec
from drivers.crc import crc8, frame_crc
from drivers.faults import (
    CrcError,
    DlcError,
    ForeignFrameError,
    NonFiniteError,
    SignalRangeError,
    SignalSetError,
    UnknownFrameError,
)

CODEC = Codec()
RPM = 2 * math.pi / 60
FRAMES = sorted(CODEC.frames)


def signal_values(spec, name):
    """Hypothesis strategy of a value of signal ``name`` over its whole declared range."""
    sig = spec.signals[name]
    if sig.choices is not None:
        return st.sampled_from(sorted(sig.choices))
    if sig.integer:
        return st.integers(int(sig.minimum), int(sig.maximum))
    return st.floats(sig.minimum, sig.maximum, allow_nan=False, allow_infinity=False)


@st.composite
def frame_values(draw, name):
    spec = CODEC.spec(name)
    return {n: draw(signal_values(spec, n)) for n in spec.signals if n != "crc"}


def test_dbc_loads_strictly_and_every_frame_is_classical_can():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    names = {m.name for m in db.messages}
    assert {"PLANT_MEAS", "PLANT_TRUTH", "TORQUE_CMD", "BENCH_CTRL"} <= names
    assert {"HEARTBEAT_PLANT", "HEARTBEAT_CONTROLLER", "HEARTBEAT_BENCH"} <= names
    for msg in db.messages:
        assert msg.length <= 8 and not msg.is_extended_frame and not msg.is_fd, msg.name
        assert msg.frame_id < 0x800 and msg.frame_id % 0x10 == 0, msg.name
    # Priorities: stop beats command beats measurement beats truth beats the set-point
    # beats heartbeats.
    order = [
        "BENCH_CTRL", "TORQUE_CMD", "PLANT_MEAS", "PLANT_TRUTH", "BENCH_SETPOINT", "HEARTBEAT_PLANT"
    ]  # fmt: skip
    ids = [db.get_message_by_name(n).frame_id for n in order]
    assert ids == sorted(ids)
    contract = next(c for c in _comments(DBC_PATH) if c.startswith("drillbench CAN contract"))
    assert "0x1D" in contract and "J1850" in contract and "run id" in contract


def _comments(path):
    """The database-level CM_ strings of a DBC file."""
    import re

    return re.findall(r'^CM_ "(.*?)";', path.read_text(), flags=re.M | re.S)


def test_every_frame_carries_a_crc_in_its_last_byte_and_a_counter():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    counters = {"counter", "alive", "seq", "seq_echo"}
    for name in FRAMES:
        spec = CODEC.spec(name)
        assert spec.protected, name
        assert counters & set(spec.signals), name
        msg = db.get_message_by_name(name)
        crc = msg.get_signal_by_name("crc")
        assert (crc.start, crc.length, crc.is_signed) == (8 * (msg.length - 1), 8, False), name
    steps = {n: CODEC.spec(n).step_signal for n in FRAMES if CODEC.spec(n).step_signal}
    assert steps == {"TORQUE_CMD": "seq_echo", "PLANT_MEAS": "seq", "PLANT_TRUTH": "seq"}
    assert CODEC.spec("TORQUE_CMD").step_modulo == 65536
    assert CODEC.spec("PLANT_MEAS").step_modulo == 16
    assert CODEC.spec("BENCH_CTRL").signals["counter"].raw_max == 65535


#: The torque resolutions the contract promises (N·m): the command and the disturbance
#: at 0.1 or finer; the pipe torque at 0.4 (under one speed count, 0.001 rad/s, through the
#: pipe's impedance J·sqrt(G·rho) of about 500 N·m·s/rad); the applied motor torque,
#: which the controller knows to 0.1 from its own command, at 6.25.
TORQUE_LSB_NM = {
    ("TORQUE_CMD", "torque"): 0.1,
    ("PLANT_TRUTH", "disturbance"): 0.1,
    ("PLANT_MEAS", "tau_td"): 0.4,
    ("PLANT_MEAS", "tau_motor"): 6.25,
}


def test_scaling_holds_300_rpm_and_40_knm_at_the_promised_resolutions():
    for frame, name in [("PLANT_MEAS", "omega_td"), ("PLANT_TRUTH", "omega_dh")]:
        sig = CODEC.spec(frame).signals[name]
        assert sig.unit == "rad/s"
        assert sig.minimum <= -300 * RPM and sig.maximum >= 300 * RPM, name
        assert sig.resolution <= 0.01 * RPM, name
    for (frame, name), lsb in TORQUE_LSB_NM.items():
        sig = CODEC.spec(frame).signals[name]
        assert sig.unit == "Nm"
        assert sig.minimum <= -40_000 and sig.maximum >= 40_000, name
        assert sig.resolution <= lsb, name
    pipe_impedance = 2.28e-5 * math.sqrt(61e9 * 7850)  # paper Table 1 pipe, N·m·s/rad
    tau_td = CODEC.spec("PLANT_MEAS").signals["tau_td"].resolution
    omega = CODEC.spec("PLANT_MEAS").signals["omega_td"].resolution
    assert tau_td / pipe_impedance <= omega


def test_crc8_is_sae_j1850():
    assert crc8(b"123456789") == 0x4B  # the catalogue check value of CRC-8/SAE-J1850
    assert crc8(b"") == 0x00


@pytest.mark.parametrize("name", FRAMES)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip_within_half_an_lsb_over_the_declared_range(name, data):
    values = data.draw(frame_values(name))
    frame = CODEC.decode(CODEC.frame_id(name), CODEC.encode(name, values))
    assert frame.name == name
    assert set(frame.values) == set(values)
    for sig_name, value in values.items():
        sig = CODEC.spec(name).signals[sig_name]
        got = frame.values[sig_name]
        if sig.integer:
            assert got == value, sig_name
        else:
            assert abs(got - value) <= sig.resolution / 2 * (1 + 1e-9) + 1e-12 * abs(value)


@pytest.mark.parametrize("name", FRAMES)
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_out_of_range_values_are_rejected_naming_the_signal(name, data):
    spec = CODEC.spec(name)
    values = data.draw(frame_values(name))
    sig_name = data.draw(st.sampled_from(sorted(set(spec.signals) - {"crc"})))
    sig = spec.signals[sig_name]
    span = max(sig.maximum - sig.minimum, 1.0)
    above = data.draw(st.booleans())
    excess = data.draw(st.floats(sig.resolution, 10 * span))
    values[sig_name] = sig.maximum + excess if above else sig.minimum - excess
    with pytest.raises(SignalRangeError) as info:
        CODEC.encode(name, values)
    assert f"{name}.{sig_name}" in str(info.value)
    assert info.value.signal == sig_name and info.value.frame == name


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_rejected(bad):
    values = {"torque": bad, "seq_echo": 0, "mode": 1, "alive": 0}
    with pytest.raises(NonFiniteError, match=r"TORQUE_CMD\.torque"):
        CODEC.encode("TORQUE_CMD", values)


def test_undeclared_choice_and_fractional_counter_are_rejected():
    with pytest.raises(SignalRangeError, match=r"mode"):
        CODEC.decode(0x110, _with_crc(0x110, bytes([0, 0, 0, 0, 0x70, 0, 0, 0])))
    with pytest.raises(SignalRangeError, match=r"seq_echo.*integer"):
        CODEC.encode("TORQUE_CMD", {"torque": 0.0, "seq_echo": 1.5, "mode": 1, "alive": 0})


def test_missing_or_unknown_signals_are_programming_errors():
    with pytest.raises(SignalSetError, match="missing alive"):
        CODEC.encode("TORQUE_CMD", {"torque": 0.0, "seq_echo": 0, "mode": 1})
    with pytest.raises(SignalSetError, match="unknown speed"):
        CODEC.encode(
            "TORQUE_CMD", {"torque": 0.0, "seq_echo": 0, "mode": 1, "alive": 0, "speed": 1}
        )
    with pytest.raises(SignalSetError, match="missing alive; unknown speed"):
        CODEC.encode("TORQUE_CMD", {"torque": 0.0, "seq_echo": 0, "mode": 1, "speed": 1})
    with pytest.raises(SignalSetError, match="no frame 'NOPE'"):
        CODEC.frame_id("NOPE")
    with pytest.raises(SignalSetError, match="no frame 'NOPE'"):
        CODEC.encode("NOPE", {})


def _with_crc(frame_id, data):
    data = bytearray(data)
    data[7] = frame_crc(frame_id, data)
    return bytes(data)


def test_frame_crc_is_over_the_data_id_the_step_and_the_payload():
    """The DBC's definition, computed here from its words with crc8 alone."""
    values = {"torque": 12.5, "seq_echo": 3, "mode": 1, "alive": 9}
    for run_id, step in [(0, 3), (0, 65539), (0xDEADBEEF, 3)]:
        data = Codec(run_id=run_id).encode("TORQUE_CMD", values, step=step)
        head = (0x110).to_bytes(2, "little") + run_id.to_bytes(4, "little")
        assert data[7] == crc8(head + step.to_bytes(4, "little") + data[:7])
        assert data[7] == frame_crc(0x110, data, run_id=run_id, step=step)
    hb = {"state": 1, "alive": 2, "clock": 0, "faults": 0, "step": 7}
    data = CODEC.encode("HEARTBEAT_PLANT", hb)
    assert data[7] == crc8((0x700).to_bytes(2, "little") + bytes(8) + data[:7])


def test_decode_errors_name_the_frame():
    good = CODEC.encode("HEARTBEAT_PLANT", {"state": 1, "alive": 2, "clock": 0, "faults": 3,
                                            "step": 99})  # fmt: skip
    with pytest.raises(DlcError, match="HEARTBEAT_PLANT: 7 data bytes, the DBC declares 8"):
        CODEC.decode(0x700, good[:7])
    with pytest.raises(CrcError, match="HEARTBEAT_PLANT: CRC"):
        CODEC.decode(0x700, good[:3] + bytes([good[3] ^ 0x10]) + good[4:])
    with pytest.raises(UnknownFrameError, match="0x7FF"):
        CODEC.decode(0x7FF, good)
    with pytest.raises(UnknownFrameError, match="extended"):
        CODEC.decode(0x700, good, is_extended_id=True)
    # Every fault is a FrameError (the bench's root) and a ValueError.
    with pytest.raises(ValueError):
        CODEC.decode(0x700, good[:2])
    assert issubclass(DlcError, FrameError)


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(FRAMES),
    data=st.data(),
    step=st.integers(0, 2**32 - 1),
    bit=st.integers(0, 63),
)
def test_crc_catches_every_single_bit_error(name, data, step, bit):
    spec = CODEC.spec(name)
    values = data.draw(frame_values(name))
    if spec.step_signal is not None:
        step -= step % spec.step_modulo - values[spec.step_signal]
    else:
        step = None
    wire = bytearray(CODEC.encode(name, values, step=step))
    wire[(bit // 8) % spec.length] ^= 1 << (bit % 8)
    try:
        frame = CODEC.decode(spec.frame_id, bytes(wire))
    except (CrcError, SignalRangeError):
        return  # a flipped bit that lands outside a range is caught before the CRC
    assert spec.step_signal is not None, "a frame without a step is checked when decoded"
    assert not CODEC.step_matches(frame, step)
    with pytest.raises(CrcError, match=f"{name}: CRC .* does not match step"):
        CODEC.check_step(frame, step)


@settings(max_examples=100, deadline=None)
@given(data=st.data(), name=st.sampled_from(["TORQUE_CMD", "PLANT_MEAS", "PLANT_TRUTH"]),
       k=st.integers(0, 10**7), wraps=st.integers(1, 2**16))  # fmt: skip
def test_a_frame_of_step_k_fails_the_check_at_every_other_step_with_its_counter(
    data, name, k, wraps
):
    """A replay: the counter's low bits match (it wrapped), the CRC over the full step does not
    (a CRC-8 lets one wrong step in 256 through; these steps are all within one CRC period)."""
    spec = CODEC.spec(name)
    values = data.draw(frame_values(name))
    values[spec.step_signal] = k % spec.step_modulo
    frame = CODEC.decode(spec.frame_id, CODEC.encode(name, values, step=k))
    assert CODEC.step_matches(frame, k)
    later = [k + n * spec.step_modulo for n in range(1, 256)]
    passed = [s for s in later if CODEC.step_matches(frame, s)]
    assert len(passed) <= 2, passed  # CRC-8: ~1 in 256 by chance
    assert not CODEC.step_matches(frame, k + 1)  # the low bits differ


def test_a_frame_of_another_run_fails_the_crc():
    ours, theirs = Codec(run_id=1), Codec(run_id=2)
    hb = {"state": 2, "alive": 1, "clock": 0, "faults": 0, "step": 10}
    with pytest.raises(CrcError):
        ours.decode(0x700, theirs.encode("HEARTBEAT_PLANT", hb))
    cmd = {"torque": 100.0, "seq_echo": 10, "mode": 1, "alive": 1}
    frame = ours.decode(0x110, theirs.encode("TORQUE_CMD", cmd, step=10))
    assert not ours.step_matches(frame, 10) and theirs.step_matches(frame, 10)
    with pytest.raises(ConfigError, match="run id"):
        Codec(run_id=2**32)


def test_a_step_that_does_not_end_in_the_counter_is_a_programming_error():
    cmd = {"torque": 0.0, "seq_echo": 3, "mode": 1, "alive": 0}
    with pytest.raises(SignalRangeError, match="step 4 does not end in seq_echo=3"):
        CODEC.encode("TORQUE_CMD", cmd, step=4)
    # no step given: the counter's own value
    frame = CODEC.decode(0x110, CODEC.encode("TORQUE_CMD", cmd))
    assert CODEC.step_matches(frame, 3)


def test_each_node_sends_the_frames_the_dbc_says():
    assert CODEC.frames_sent_by("plant") == {"PLANT_MEAS", "PLANT_TRUTH", "HEARTBEAT_PLANT"}
    assert CODEC.frames_sent_by("controller") == {"TORQUE_CMD", "HEARTBEAT_CONTROLLER"}
    assert CODEC.frames_sent_by("bench") == {"BENCH_CTRL", "BENCH_SETPOINT", "HEARTBEAT_BENCH"}
    assert CODEC.frames_sent_by("recorder") == frozenset()


def test_a_bad_step_attribute_is_refused_naming_the_frame(tmp_path):
    text = DBC_PATH.read_text().replace(
        'BA_ "E2EStepSignal" BO_ 288 "seq";', 'BA_ "E2EStepSignal" BO_ 288 "tau_td";'
    )
    bad = tmp_path / "bad.dbc"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="PLANT_MEAS: step signal tau_td"):
        Codec(dbc_path=bad)


def test_node_offset_shifts_every_id_and_keeps_benches_apart():
    bench3 = Codec(3)
    for name in CODEC.frames:
        assert bench3.frame_id(name) == CODEC.frame_id(name) + 3
    assert not (bench3.frame_ids() & CODEC.frame_ids())
    data = CODEC.encode("TORQUE_CMD", {"torque": 1.0, "seq_echo": 0, "mode": 1, "alive": 0})
    with pytest.raises(ForeignFrameError, match="belongs to bench 0, this is bench 3"):
        bench3.decode(0x110, data)
    # The CRC covers the id: bench 0's bytes under bench 3's id do not pass.
    assert not bench3.step_matches(bench3.decode(0x113, data), 0)
    hb = CODEC.encode("HEARTBEAT_BENCH", {"state": 1, "alive": 0, "clock": 0, "faults": 0,
                                           "step": 0})  # fmt: skip
    with pytest.raises(CrcError):
        bench3.decode(0x723, hb)
    with pytest.raises(ConfigError):
        Codec(16)


def test_dbc_for_another_bench_decodes_its_frames_with_cantools():
    bench5 = Codec(5)
    db = cantools.database.load_string(bench5.dbc_text(), database_format="dbc")
    data = bench5.encode("TORQUE_CMD", {"torque": -250.5, "seq_echo": 2, "mode": 1, "alive": 4})
    decoded = db.decode_message(0x115, data, decode_choices=False)
    assert decoded["torque"] == pytest.approx(-250.5)


def test_dbc_text_exports_the_dbc_the_codec_was_made_from(tmp_path):
    from drivers.codec import DBC_PATH

    own = tmp_path / "own.dbc"
    own.write_text(DBC_PATH.read_text() + '\nCM_ "a copy of the bench DBC";\n')
    assert "a copy of the bench DBC" in Codec(0, dbc_path=own).dbc_text()
    assert "a copy of the bench DBC" not in Codec(0).dbc_text()


def test_clamp_reports_what_it_clipped():
    values, clipped = CODEC.clamp(
        "PLANT_MEAS", {"omega_td": 99.0, "tau_td": -1e6, "tau_motor": 1.0, "seq": 0}
    )
    assert values["tau_motor"] == 1.0
    assert clipped == ("omega_td", "tau_td")
    assert values["omega_td"] == CODEC.spec("PLANT_MEAS").signals["omega_td"].maximum


def test_cantools_decode_reads_candump_output():
    """``candump vcan0 | python -m cantools decode drivers/drillbench.dbc``.

    The command docs/background/can.md gives.
    """
    import subprocess
    import sys

    values = {"torque": 1234.5, "seq_echo": 3, "mode": 1, "alive": 7}
    data = CODEC.encode("TORQUE_CMD", values)
    line = f"  vcan0  110   [8]  {' '.join(f'{b:02X}' for b in data)}\n"
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
        input=line,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "TORQUE_CMD(" in out and "torque: 1234.5 Nm" in out and "mode: TORQUE" in out


def test_a_contract_1_dbc_still_loads_and_its_frames_have_no_step_to_check(tmp_path):
    """Logs carry the DBC they were recorded with (replay rounds through it): 1.0's
    PLANT_MEAS had no CRC, no step attribute."""
    import re

    text = re.sub(r'^BA_ "E2EStepSignal".*\n', "", DBC_PATH.read_text(), flags=re.M)
    old = tmp_path / "v1-like.dbc"
    old.write_text(text)
    codec = Codec(dbc_path=old)
    assert all(codec.spec(n).step_signal is None for n in FRAMES)
    values = {"torque": 10.0, "seq_echo": 70000 % 65536, "mode": 1, "alive": 0}
    frame = codec.decode(0x110, codec.encode("TORQUE_CMD", values))
    assert codec.step_matches(frame, 12345)  # nothing to check beyond the decode's CRC
