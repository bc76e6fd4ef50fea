"""What the DBC declares: each frame's signals, their ranges and where their bits lie.

Read once from the DBC (with cantools) into frozen specs; :class:`drivers.codec.Codec`
encodes and decodes with them and nothing else, so a frame on the bus costs a few integer
operations per signal instead of a pass through cantools' generic packer.

What a drillbench DBC may declare, checked here with the frame and signal named:
classical frames (≤ 8 bytes, standard ids that are multiples of 0x10), integer signals
(little- or big-endian, signed or not; no floats, no multiplexing), ranges that fit the
signal's bits, and a step signal (``E2EStepSignal``) that counts from 0 by 1 and wraps at a
power of two.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools

from bench.errors import ConfigError

#: The DBC file of the contract (shipped as package data).
DBC_PATH = Path(__file__).with_name("drillbench.dbc")

#: Signals that identify a frame in the protocol rather than carry a physical value:
#: the link never delays or quantises them.
PROTOCOL_SIGNALS = frozenset({"seq", "seq_echo", "alive", "crc", "counter"})

#: Name of the CRC signal (the last byte of protected frames).
CRC_SIGNAL = "crc"

#: DBC message attribute naming the signal that carries the low bits of the frame's step.
STEP_ATTRIBUTE = "E2EStepSignal"

#: What a unit string means for quantisation (see :mod:`drivers.link`).
QUANTITY_OF_UNIT = {"rad/s": "speed", "Nm": "torque"}

#: The DBC's ids are this far apart; a bench's node offset (0…15) is added to them.
ID_SPACING = 0x10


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
    shift, bits : int
        Where the signal lies: its raw value is ``(word >> shift) & (2**bits - 1)``, with
        ``word`` the frame's bytes read as a little-endian integer, or as a big-endian
        one when ``big_endian``.
    signed, big_endian : bool
        Two's complement; Motorola byte order.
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
    shift: int = 0
    bits: int = 8
    signed: bool = False
    big_endian: bool = False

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


@functools.lru_cache(maxsize=4)
def load_database(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """The DBC, loaded strictly (overlapping or oversize signals are errors); cached."""
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
        raise ConfigError(f"cannot load the CAN contract {path}: {err}") from err


def frame_specs(database: Any, node_offset: int) -> dict[str, FrameSpec]:
    """Every frame of ``database`` for the bench at ``node_offset``, by name.

    Raises
    ------
    ConfigError
        The DBC declares what a drillbench frame cannot be (see the module docstring),
        naming the frame and the signal.
    """
    frames: dict[str, FrameSpec] = {}
    for msg in database.messages:
        if msg.frame_id % ID_SPACING or msg.is_extended_frame or msg.length > 8:
            raise ConfigError(
                f"DBC frame {msg.name}: ids must be standard, multiples of 0x10, "
                f"and frames classical (<= 8 bytes)"
            )
        if msg.is_multiplexed():
            raise ConfigError(f"DBC frame {msg.name}: multiplexed frames are not supported")
        signals = {s.name: _signal_spec(msg, s) for s in msg.signals}
        frames[msg.name] = FrameSpec(
            name=msg.name,
            base_id=msg.frame_id,
            frame_id=msg.frame_id + node_offset,
            length=msg.length,
            signals=signals,
            protected=CRC_SIGNAL in signals,
            comment=msg.comment or "",
            step_signal=_step_signal(msg, signals),
            senders=frozenset(n.lower() for n in msg.senders or ()),
        )
    return frames


def _signal_spec(msg: Any, sig: Any) -> SignalSpec:
    if sig.is_float:
        raise ConfigError(
            f"DBC signal {msg.name}.{sig.name}: float signals are not supported "
            f"(every drillbench signal is an integer on the wire)"
        )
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
    big_endian = sig.byte_order == "big_endian"
    if big_endian:
        # the DBC's start bit is the most significant bit, counted 7…0 within byte 0, 15…8
        # within byte 1, …: from the big-endian word's least significant bit it is here
        msb = (msg.length - 1 - sig.start // 8) * 8 + sig.start % 8
        shift = msb - bits + 1
    else:
        shift = sig.start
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
        shift=shift,
        bits=bits,
        signed=bool(sig.is_signed),
        big_endian=big_endian,
    )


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
