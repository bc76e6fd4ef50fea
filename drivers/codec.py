"""The one codec of the CAN contract: physical values ↔ frame bytes, through the DBC.

Everything that goes on the bus is encoded here, with cantools, from
``drivers/drillbench.dbc``; everything read from the bus is decoded here.  Nothing
else happens here: no timing, no impairments, no state.  Checks are strict and every
failure is a :class:`~drivers.faults.FrameFaultError` subclass naming the frame, the signal
and the value, so callers can count them per kind:

* wrong length → :class:`~drivers.faults.DlcError`;
* unknown id (or extended, remote, error frame) → :class:`~drivers.faults.UnknownFrameError`,
  a drillbench frame of another bench (node offset) → :class:`~drivers.faults.ForeignFrameError`;
* CRC-8 mismatch → :class:`~drivers.faults.CrcError`;
* a value outside the declared range, or not one of the declared choices →
  :class:`~drivers.faults.SignalRangeError`; NaN or infinite →
  :class:`~drivers.faults.NonFiniteError` (only on encoding: every signal is an integer
  on the wire, so decoding is always finite).

Frame ids carry a node offset (0…15) added to the DBC's ids, so several benches can
share one bus.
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

#: What a unit string means for quantisation (see :mod:`drivers.link`).
QUANTITY_OF_UNIT = {"rad/s": "speed", "Nm": "torque"}


# --------------------------------------------------------------------------- CRC-8
def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8 SAE J1850 (the AUTOSAR CRC8): polynomial 0x1D, init 0xFF, xorout 0xFF.
CRC8_POLY = 0x1D
_CRC8_TABLE = _crc8_table(CRC8_POLY)


def crc8(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (check value 0x4B for ``b"123456789"``).

    Parameters
    ----------
    data : bytes
        The protected bytes.
    init : int
        Initial register value (0xFF for SAE J1850).

    Returns
    -------
    int
        The CRC, after the final XOR with 0xFF.
    """
    crc = init
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(frame_id: int, data: bytes | bytearray) -> int:
    """The CRC of a protected frame (it sits in the last byte): over the id (2 bytes, low
    first) and every data byte before the last."""
    return crc8(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[:-1]))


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
        flags and enumerations); the CRC is checked and left out.
    timestamp : float
        Receive timestamp given by the bus (python-can's, s), 0 when unknown.
    """

    name: str
    frame_id: int
    values: dict[str, Any]
    timestamp: float = 0.0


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

    Examples
    --------
    >>> codec = Codec()
    >>> data = codec.encode("BENCH_CTRL", {"command": 1, "counter": 0})
    >>> codec.decode(codec.frame_id("BENCH_CTRL"), data).values
    {'command': 1, 'counter': 0}
    """

    def __init__(self, node_offset: int = 0, dbc_path: str | Path = DBC_PATH) -> None:
        if isinstance(node_offset, bool) or not isinstance(node_offset, int):
            raise ConfigError(f"node offset must be an integer 0..15, got {node_offset!r}")
        if not 0 <= node_offset <= MAX_NODE_OFFSET:
            raise ConfigError(f"node offset must be in 0..{MAX_NODE_OFFSET}, got {node_offset}")
        self.node_offset = node_offset
        self.dbc_path = Path(dbc_path)
        self.database = load_database(self.dbc_path)
        frames: dict[str, FrameSpec] = {}
        self._messages: dict[str, Any] = {}
        self._value_signals: dict[str, frozenset[str]] = {}  # what encode() takes, per frame
        self._by_id: dict[int, str] = {}
        self._bases: set[int] = set()
        for msg in self.database.messages:
            if msg.frame_id % _ID_SPACING or msg.is_extended_frame or msg.length > 8:
                raise ConfigError(
                    f"DBC frame {msg.name}: ids must be standard, multiples of 0x10, "
                    f"and frames classical (<= 8 bytes)"
                )
            signals = {s.name: _signal_spec(s) for s in msg.signals}
            frame_id = msg.frame_id + node_offset
            frames[msg.name] = FrameSpec(
                name=msg.name,
                base_id=msg.frame_id,
                frame_id=frame_id,
                length=msg.length,
                signals=signals,
                protected=CRC_SIGNAL in signals,
                comment=msg.comment or "",
            )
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

    def _frame(self, name: str) -> FrameSpec:
        try:
            return self.frames[name]
        except KeyError:
            raise SignalSetError(
                f"no frame {name!r} in the DBC; frames: {', '.join(self.frames)}", frame=name
            ) from None

    # ------------------------------------------------------------------ encode
    def encode(self, name: str, values: Mapping[str, Any]) -> bytes:
        """Frame bytes for physical ``values`` (every signal except ``crc``, exactly).

        Raises
        ------
        SignalSetError
            A signal is missing or unknown.
        NonFiniteError, SignalRangeError
            A value is NaN/infinite, outside its declared range, not an integer where
            the signal counts, or not one of its choices.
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
            data[-1] = frame_crc(spec.frame_id, data)
        return bytes(data)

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
        if spec.protected:
            expected = frame_crc(frame_id, data)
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
        return DecodedFrame(name, frame_id, values, timestamp)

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


def _unit(sig: SignalSpec) -> str:
    return f" {sig.unit}" if sig.unit else ""


def _choices(sig: SignalSpec) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(sig.choice_names.items()))
