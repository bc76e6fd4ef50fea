"""The one codec of the CAN contract: physical values ↔ frame bytes, through the DBC.

Everything that goes on the bus is encoded here, with cantools, from
``drivers/drillbench.dbc``; everything read from the bus is decoded here.  Nothing
else happens here: no timing, no impairments, no state.  Checks are strict and every
failure is a :class:`~drivers.faults.FrameFaultError` subclass naming the frame, the signal
and the value, so callers can count them per kind:

* wrong length → :class:`~drivers.faults.DlcError`;
* unknown id (or extended, remote, error frame) → :class:`~drivers.faults.UnknownFrameError`,
  a drillbench frame of another bench (node offset) → :class:`~drivers.faults.ForeignFrameError`;
* CRC-8 mismatch → :class:`~drivers.faults.CrcError` (for a frame with a step, only
  :meth:`Codec.check_step` can tell: its CRC covers the full step, which the receiver
  reconstructs from the counter's low bits);
* a value outside the declared range, or not one of the declared choices →
  :class:`~drivers.faults.SignalRangeError`; NaN or infinite →
  :class:`~drivers.faults.NonFiniteError` (only on encoding: every signal is an integer
  on the wire, so decoding is always finite).

Frame ids carry a node offset (0…15) added to the DBC's ids, so several benches can
share one bus.

End-to-end protection (after AUTOSAR E2E; the threat model is in ``docs/bus/integrity.md``):
the CRC of every frame covers a data ID (the frame id and a 32-bit run id), the frame's
full step — for the frames whose DBC attribute ``E2EStepSignal`` names a counter signal
carrying the step's low bits (TORQUE_CMD, PLANT_MEAS, PLANT_TRUTH), 0 for the others —
and the payload.  A frame replayed from another step, or sent by a node of another run,
fails it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools

from bench.errors import ConfigError
from drivers.crc import RUN_ID_MAX, crc8_register, data_id, step_crc
from drivers.faults import (
    CrcError,
    DlcError,
    ForeignFrameError,
    NonFiniteError,
    SignalRangeError,
    SignalSetError,
    UnknownFrameError,
)

#: The DBC file of the contract (shipped as package data).
DBC_PATH = Path(__file__).with_name("drillbench.dbc")

#: Node offsets 0…15: the DBC's ids are 0x10 apart, so offsets never collide.
MAX_NODE_OFFSET = 15
_ID_SPACING = 0x10

#: Signals that identify a frame in the protocol rather than carry a physical value:
#: the link never delays or quantises them.
PROTOCOL_SIGNALS = frozenset({"seq", "seq_echo", "alive", "crc", "counter"})

#: Name of the CRC signal (the last byte of protected frames).
CRC_SIGNAL = "crc"

#: DBC message attribute naming the signal that carries the low bits of the frame's step.
STEP_ATTRIBUTE = "E2EStepSignal"

#: What a unit string means for quantisation (see :mod:`drivers.link`).
QUANTITY_OF_UNIT = {"rad/s": "speed", "Nm": "torque"}


# --------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class SignalSpec:
    """One signal as the DBC declares it.

    Attributes
    ----------
    name, unit : str
        DBC name and unit (``"rad/s"``, ``"Nm"``, ``""``).
    scale, offset : float
        physical = raw · scale + offset.
    minimum, maximum : float
        Declared physical range (inclusive).
    raw_min, raw_max : int
        The same range in raw counts.
    choices : frozenset of int, optional
        Allowed raw values when the signal is an enumeration.
    quantity : str, optional
        ``"speed"`` or ``"torque"`` (from the unit): what the link quantises.
    """

    name: str
    unit: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int
    raw_max: int
    integer: bool
    choices: frozenset[int] | None
    choice_names: Mapping[int, str] = field(repr=False)
    quantity: str | None
    protocol: bool

    @property
    def resolution(self) -> float:
        """Physical value of one raw count (the LSB on the wire)."""
        return abs(self.scale)


@dataclass(frozen=True)
class FrameSpec:
    """One frame as the DBC declares it (ids already carry the node offset)."""

    name: str
    base_id: int
    frame_id: int
    length: int
    signals: Mapping[str, SignalSpec]
    protected: bool
    comment: str
    step_signal: str | None = None
    senders: frozenset[str] = frozenset()

    @property
    def step_modulo(self) -> int | None:
        """How many steps the step signal counts before it wraps (``None``: no step)."""
        if self.step_signal is None:
            return None
        return self.signals[self.step_signal].raw_max + 1

    def content_signals(self) -> tuple[str, ...]:
        """Signals carrying values (everything but sequence counters and the CRC)."""
        return tuple(n for n, s in self.signals.items() if not s.protocol)


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """A frame decoded through the DBC.

    Attributes
    ----------
    name : str
        Frame name (``PLANT_MEAS``).
    frame_id : int
        Arbitration id (with the node offset).
    values : dict
        Physical value per signal (float for scaled signals, int for counters,
        flags and enumerations); the CRC is left out (checked unless the frame has a
        step: see :meth:`Codec.check_step`).
    timestamp : float
        Receive timestamp given by the bus (python-can's, s), 0 when unknown.
    data : bytes
        The frame's bytes as received (what the step check and duplicate checks compare).
    """

    name: str
    frame_id: int
    values: dict[str, Any]
    timestamp: float = 0.0
    data: bytes = b""


@functools.lru_cache(maxsize=4)
def load_database(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """The DBC, loaded strictly (overlapping or oversize signals are errors); cached."""
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
        raise ConfigError(f"cannot load the CAN contract {path}: {err}") from err


def _signal_spec(sig: Any) -> SignalSpec:
    scale = sig.scale
    offset = sig.offset
    bits = sig.length
    lo_raw = -(1 << (bits - 1)) if sig.is_signed else 0
    hi_raw = (1 << (bits - 1)) - 1 if sig.is_signed else (1 << bits) - 1
    minimum = sig.minimum if sig.minimum is not None else lo_raw * scale + offset
    maximum = sig.maximum if sig.maximum is not None else hi_raw * scale + offset
    raw_min = round((minimum - offset) / scale)
    raw_max = round((maximum - offset) / scale)
    if not (lo_raw <= raw_min <= raw_max <= hi_raw):
        raise ConfigError(
            f"DBC signal {sig.name}: range [{minimum}, {maximum}] does not fit {bits} bits"
        )
    choices = None
    names: dict[int, str] = {}
    if sig.choices:
        names = {int(k): str(v) for k, v in sig.choices.items()}
        choices = frozenset(names)
    integer = float(scale).is_integer() and float(offset).is_integer()
    return SignalSpec(
        name=sig.name,
        unit=sig.unit or "",
        scale=scale,
        offset=offset,
        minimum=minimum,
        maximum=maximum,
        raw_min=raw_min,
        raw_max=raw_max,
        integer=integer,
        choices=choices,
        choice_names=names,
        quantity=QUANTITY_OF_UNIT.get(sig.unit or ""),
        protocol=sig.name in PROTOCOL_SIGNALS,
    )


# --------------------------------------------------------------------------- codec
class Codec:
    """Encode and decode drillbench frames for one bench (node offset).

    Parameters
    ----------
    node_offset : int
        Added to every DBC id (0…15), so several benches share one bus.
    dbc_path : path, optional
        Another DBC with the same frames (tests); the shipped one by default.
    run_id : int
        The second half of every frame's data ID (0…2**32-1): the nodes of one run share
        it, so a frame of another run fails the CRC.  0 unless the run hands out another.

    Examples
    --------
    >>> codec = Codec()
    >>> data = codec.encode("BENCH_CTRL", {"command": 1, "counter": 0})
    >>> codec.decode(codec.frame_id("BENCH_CTRL"), data).values
    {'command': 1, 'counter': 0}
    """

    def __init__(
        self, node_offset: int = 0, dbc_path: str | Path = DBC_PATH, *, run_id: int = 0
    ) -> None:
        if isinstance(node_offset, bool) or not isinstance(node_offset, int):
            raise ConfigError(f"node offset must be an integer 0..15, got {node_offset!r}")
        if not 0 <= node_offset <= MAX_NODE_OFFSET:
            raise ConfigError(f"node offset must be in 0..{MAX_NODE_OFFSET}, got {node_offset}")
        if isinstance(run_id, bool) or not isinstance(run_id, int) or not 0 <= run_id <= RUN_ID_MAX:
            raise ConfigError(f"run id must be an integer 0..{RUN_ID_MAX}, got {run_id!r}")
        self.node_offset = node_offset
        self.run_id = run_id
        self.dbc_path = Path(dbc_path)
        self.database = load_database(self.dbc_path)
        frames: dict[str, FrameSpec] = {}
        self._messages: dict[str, Any] = {}
        self._value_signals: dict[str, frozenset[str]] = {}  # what encode() takes, per frame
        self._by_id: dict[int, str] = {}
        self._bases: set[int] = set()
        self._crc_seed: dict[str, int] = {}  # CRC register after the data ID (and step 0)
        for msg in self.database.messages:
            if msg.frame_id % _ID_SPACING or msg.is_extended_frame or msg.length > 8:
                raise ConfigError(
                    f"DBC frame {msg.name}: ids must be standard, multiples of 0x10, "
                    f"and frames classical (<= 8 bytes)"
                )
            signals = {s.name: _signal_spec(s) for s in msg.signals}
            frame_id = msg.frame_id + node_offset
            step_signal = _step_signal(msg, signals)
            frames[msg.name] = FrameSpec(
                name=msg.name,
                base_id=msg.frame_id,
                frame_id=frame_id,
                length=msg.length,
                signals=signals,
                protected=CRC_SIGNAL in signals,
                comment=msg.comment or "",
                step_signal=step_signal,
                senders=frozenset(n.lower() for n in msg.senders or ()),
            )
            self._crc_seed[msg.name] = crc8_register(data_id(frame_id, run_id))
            self._messages[msg.name] = msg
            self._value_signals[msg.name] = frozenset(signals) - {CRC_SIGNAL}
            self._by_id[frame_id] = msg.name
            self._bases.add(msg.frame_id)
        self.frames: Mapping[str, FrameSpec] = frames

    # ------------------------------------------------------------------ lookup
    def frame_id(self, name: str) -> int:
        """Arbitration id of frame ``name`` for this bench."""
        return self._frame(name).frame_id

    def frame_ids(self) -> frozenset[int]:
        """Every id of this bench (for bus filters)."""
        return frozenset(self._by_id)

    def frame_name(self, frame_id: int) -> str:
        """Name of the frame with this id; raises for ids that are not this bench's."""
        name = self._by_id.get(frame_id)
        if name is not None:
            return name
        if (frame_id & ~(_ID_SPACING - 1)) in self._bases:
            raise ForeignFrameError(
                f"id 0x{frame_id:03X} belongs to bench {frame_id % _ID_SPACING}, "
                f"this is bench {self.node_offset}",
                frame_id=frame_id,
            )
        raise UnknownFrameError(f"unknown frame id 0x{frame_id:03X}", frame_id=frame_id)

    def spec(self, name: str) -> FrameSpec:
        """The declared layout of frame ``name``."""
        return self._frame(name)

    def frames_sent_by(self, node: str) -> frozenset[str]:
        """Frames the DBC declares ``node`` (``plant``, ``controller``, ``bench``) the sender of."""
        return frozenset(n for n, f in self.frames.items() if node.lower() in f.senders)

    def _frame(self, name: str) -> FrameSpec:
        try:
            return self.frames[name]
        except KeyError:
            raise SignalSetError(
                f"no frame {name!r} in the DBC; frames: {', '.join(self.frames)}", frame=name
            ) from None

    # ------------------------------------------------------------------ encode
    def encode(self, name: str, values: Mapping[str, Any], *, step: int | None = None) -> bytes:
        """Frame bytes for physical ``values`` (every signal except ``crc``, exactly).

        Parameters
        ----------
        name : str
            Frame name.
        values : mapping
            Physical value of every signal but the CRC.
        step : int, optional
            For a frame with a step (``spec(name).step_signal``): the full step k, whose
            low bits the step signal carries and which the CRC covers; by default the
            step signal's own value (a step below its modulo).  Ignored otherwise.

        Raises
        ------
        SignalSetError
            A signal is missing or unknown.
        NonFiniteError, SignalRangeError
            A value is NaN/infinite, outside its declared range, not an integer where
            the signal counts, or not one of its choices; or ``step`` does not end in
            the step signal's value.
        """
        spec = self._frame(name)
        expected = self._value_signals[name]
        given = set(values)
        if given != expected:
            missing = sorted(expected - given)
            unknown = sorted(given - expected)
            parts = []
            if missing:
                parts.append(f"missing {', '.join(missing)}")
            if unknown:
                parts.append(f"unknown {', '.join(unknown)}")
            raise SignalSetError(f"{name}: {'; '.join(parts)}", frame=name)
        raw: dict[str, int] = {}
        for sig_name in expected:
            raw[sig_name] = self._to_raw(spec, spec.signals[sig_name], values[sig_name])
        if spec.protected:
            raw[CRC_SIGNAL] = 0
        data = bytearray(
            self._messages[name].encode(raw, scaling=False, padding=False, strict=False)
        )
        if spec.protected:
            full = 0
            if spec.step_signal is not None:
                low = raw[spec.step_signal]
                full = low if step is None else step
                if full < 0 or full % (spec.signals[spec.step_signal].raw_max + 1) != low:
                    raise SignalRangeError(
                        f"{name}: step {full} does not end in {spec.step_signal}={low}",
                        frame=name,
                        signal=spec.step_signal,
                    )
            data[-1] = self._crc(name, data, full)
        return bytes(data)

    def _crc(self, name: str, data: bytes | bytearray, step: int) -> int:
        return step_crc(self._crc_seed[name], step, data)

    def _to_raw(self, frame: FrameSpec, sig: SignalSpec, value: Any) -> int:
        if isinstance(value, bool):
            value = int(value)
        if not isinstance(value, int | float):
            try:
                value = float(value)  # numpy scalars
            except (TypeError, ValueError):
                raise SignalRangeError(
                    f"{frame.name}.{sig.name}: expected a number, got {value!r}",
                    frame=frame.name,
                    signal=sig.name,
                ) from None
        if not math.isfinite(value):
            raise NonFiniteError(
                f"{frame.name}.{sig.name}: value must be finite, got {value!r}",
                frame=frame.name,
                signal=sig.name,
            )
        if not sig.minimum <= value <= sig.maximum:
            raise SignalRangeError(
                f"{frame.name}.{sig.name}={value!r}{_unit(sig)} is outside "
                f"[{sig.minimum}, {sig.maximum}]",
                frame=frame.name,
                signal=sig.name,
            )
        raw = (value - sig.offset) / sig.scale
        if sig.integer:
            if raw != int(raw):
                raise SignalRangeError(
                    f"{frame.name}.{sig.name}={value!r} must be an integer",
                    frame=frame.name,
                    signal=sig.name,
                )
            raw_int = int(raw)
        else:
            raw_int = round(raw)
        if sig.choices is not None and raw_int not in sig.choices:
            raise SignalRangeError(
                f"{frame.name}.{sig.name}={value!r} is not one of {_choices(sig)}",
                frame=frame.name,
                signal=sig.name,
            )
        return raw_int

    def clamp(self, name: str, values: Mapping[str, Any]) -> tuple[dict[str, Any], tuple[str, ...]]:
        """``values`` with every finite out-of-range value clipped to its declared range.

        Returns the clipped values and the names of the signals that were clipped
        (non-finite values are left for :meth:`encode` to reject).
        """
        spec = self._frame(name)
        out = dict(values)
        clipped = []
        for sig_name, value in values.items():
            sig = spec.signals.get(sig_name)
            if sig is None or not isinstance(value, int | float) or not math.isfinite(value):
                continue
            if value < sig.minimum:
                out[sig_name] = sig.minimum
                clipped.append(sig_name)
            elif value > sig.maximum:
                out[sig_name] = sig.maximum
                clipped.append(sig_name)
        return out, tuple(clipped)

    # ------------------------------------------------------------------ decode
    def decode(
        self,
        frame_id: int,
        data: bytes | bytearray,
        *,
        is_extended_id: bool = False,
        timestamp: float = 0.0,
    ) -> DecodedFrame:
        """Physical values of a received frame.

        Raises
        ------
        UnknownFrameError, ForeignFrameError, DlcError, CrcError, SignalRangeError
            See the module docstring; nothing else.
        """
        if is_extended_id:
            raise UnknownFrameError(
                f"extended id 0x{frame_id:08X}: drillbench uses standard ids only",
                frame_id=frame_id,
            )
        name = self.frame_name(frame_id)
        spec = self.frames[name]
        if len(data) != spec.length:
            raise DlcError(
                f"{name}: {len(data)} data bytes, the DBC declares {spec.length}",
                frame=name,
                frame_id=frame_id,
            )
        if spec.protected and spec.step_signal is None:
            expected = self._crc(name, data, 0)
            if data[-1] != expected:
                raise CrcError(
                    f"{name}: CRC 0x{data[-1]:02X}, expected 0x{expected:02X}",
                    frame=name,
                    signal=CRC_SIGNAL,
                    frame_id=frame_id,
                )
        raw = self._messages[name].decode(
            bytes(data), decode_choices=False, scaling=False, allow_excess=False
        )
        values: dict[str, Any] = {}
        for sig_name, sig in spec.signals.items():
            if sig_name == CRC_SIGNAL:
                continue
            r = int(raw[sig_name])
            if not sig.raw_min <= r <= sig.raw_max or (
                sig.choices is not None and r not in sig.choices
            ):
                shown = r * sig.scale + sig.offset
                expect = (
                    _choices(sig)
                    if sig.choices is not None
                    else (f"[{sig.minimum}, {sig.maximum}]")
                )
                raise SignalRangeError(
                    f"{name}.{sig_name}={shown!r}{_unit(sig)} (raw {r}) is outside {expect}",
                    frame=name,
                    signal=sig_name,
                    frame_id=frame_id,
                )
            if sig.integer:
                values[sig_name] = r * int(sig.scale) + int(sig.offset)
            else:
                values[sig_name] = r * sig.scale + sig.offset
        return DecodedFrame(name, frame_id, values, timestamp, bytes(data))

    # ------------------------------------------------------------------ steps
    def step_matches(self, frame: DecodedFrame, step: int) -> bool:
        """Whether ``frame`` (a frame with a step) was sent for step ``step``: its step
        signal ends in it and its CRC, computed over it, matches.  A frame without a step
        (of a contract before 2.0) has nothing more to check once decoded."""
        spec = self.frames[frame.name]
        sig = spec.step_signal
        if sig is None:
            return True
        if step < 0 or step % (spec.signals[sig].raw_max + 1) != frame.values[sig]:
            return False
        data = frame.data
        return len(data) == spec.length and data[-1] == self._crc(frame.name, data, step)

    def check_step(self, frame: DecodedFrame, step: int) -> None:
        """Raise :class:`~drivers.faults.CrcError` unless ``frame`` was sent for ``step``
        (see :meth:`step_matches`): corrupted, replayed from another step, or from
        another run."""
        if not self.step_matches(frame, step):
            raise CrcError(
                f"{frame.name}: CRC 0x{frame.data[-1]:02X} does not match step {step} "
                f"(corrupted, replayed from another step, or from another run)",
                frame=frame.name,
                signal=CRC_SIGNAL,
                frame_id=frame.frame_id,
            )

    def wire_values(self, name: str, values: Mapping[str, Any]) -> dict[str, Any]:
        """``values`` as a receiver sees them: encoded, then decoded (the wire's rounding).

        Lets a bus-free simulation see exactly what a node on the bus would.
        """
        return self.decode(self.frame_id(name), self.encode(name, values)).values

    # ------------------------------------------------------------------ export
    def dbc_text(self) -> str:
        """The DBC with this bench's ids (for ``cantools decode`` of bench n > 0)."""
        db = cantools.database.load_string(self.dbc_path.read_text(), database_format="dbc")
        for msg in db.messages:
            msg.frame_id += self.node_offset
        db.refresh()
        return db.as_dbc_string()


def _step_signal(msg: Any, signals: Mapping[str, SignalSpec]) -> str | None:
    attr = (msg.dbc.attributes if msg.dbc is not None else {}).get(STEP_ATTRIBUTE)
    name = str(attr.value) if attr is not None else ""
    if not name:
        return None
    if name not in signals or CRC_SIGNAL not in signals:
        raise ConfigError(
            f"DBC frame {msg.name}: {STEP_ATTRIBUTE} names {name!r}, which is not one of its "
            f"signals (or the frame has no {CRC_SIGNAL})"
        )
    sig = signals[name]
    if not sig.integer or sig.scale != 1 or sig.offset != 0 or sig.raw_min != 0:
        raise ConfigError(f"DBC frame {msg.name}: step signal {name} must count from 0 by 1")
    if (sig.raw_max + 1) & sig.raw_max:
        raise ConfigError(f"DBC frame {msg.name}: step signal {name} must wrap at a power of two")
    return name


def _unit(sig: SignalSpec) -> str:
    return f" {sig.unit}" if sig.unit else ""


def _choices(sig: SignalSpec) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(sig.choice_names.items()))
