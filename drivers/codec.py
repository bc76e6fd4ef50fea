"""The one codec of the CAN contract: physical values ↔ frame bytes, through the DBC.

Everything that goes on the bus is encoded here, from the frames
``drivers/drillbench.dbc`` declares (:mod:`drivers.frame_spec`: read once with cantools;
each signal then costs a few integer operations); everything read from the bus is decoded
here.  Nothing else happens here: no timing, no impairments, no state.  Checks are strict and every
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

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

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
from drivers.frame_spec import (
    CRC_SIGNAL,
    DBC_PATH,
    ID_SPACING,
    PROTOCOL_SIGNALS,
    QUANTITY_OF_UNIT,
    STEP_ATTRIBUTE,
    FrameSpec,
    SignalSpec,
    frame_specs,
    load_database,
)

__all__ = [
    "CRC_SIGNAL", "DBC_PATH", "MAX_NODE_OFFSET", "PROTOCOL_SIGNALS", "QUANTITY_OF_UNIT",
    "STEP_ATTRIBUTE", "Codec", "DecodedFrame", "FrameSpec", "SignalSpec", "load_database",
]  # fmt: skip

#: Node offsets 0…15: the DBC's ids are 0x10 apart, so offsets never collide.
MAX_NODE_OFFSET = ID_SPACING - 1

# How encode and decode take a signal (from its spec, once): a counter (scale 1, offset
# 0) takes an int as its raw value, a scaled signal a number rounded to its resolution;
# anything else (choices, other integer scalings, other types) goes the long way.
_COUNTER, _SCALED, _OTHER = 0, 1, 2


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


def _kind(sig: SignalSpec) -> int:
    if sig.choices is not None:
        return _OTHER
    if sig.integer:
        return _COUNTER if sig.scale == 1 and sig.offset == 0 else _OTHER
    return _SCALED


def _plan(spec: FrameSpec) -> tuple[tuple[Any, ...], ...]:
    """Per signal but the CRC, in the DBC's order: what encode and decode need of it."""
    return tuple(
        (n, s, _kind(s), (1 << s.bits) - 1, s.shift, s.big_endian,
         (1 << (s.bits - 1)) if s.signed else 0)
        for n, s in spec.signals.items()
        if n != CRC_SIGNAL
    )  # fmt: skip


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
        self.frames: Mapping[str, FrameSpec] = frame_specs(self.database, node_offset)
        self._by_id = {f.frame_id: n for n, f in self.frames.items()}
        self._bases = {f.base_id for f in self.frames.values()}
        # the CRC register after the data ID; each frame's signals as encode/decode take them
        self._crc_seed = {
            n: crc8_register(data_id(f.frame_id, run_id)) for n, f in self.frames.items()
        }
        self._plans = {n: _plan(f) for n, f in self.frames.items()}
        # frames with a Motorola signal: only they need the bytes read big-endian too
        self._motorola = {
            n: any(g.big_endian for g in f.signals.values()) for n, f in self.frames.items()
        }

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
        if (frame_id & ~(ID_SPACING - 1)) in self._bases:
            raise ForeignFrameError(
                f"id 0x{frame_id:03X} belongs to bench {frame_id % ID_SPACING}, "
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
        plan = self._plans.get(name)
        if plan is None or len(values) != len(plan):
            self._signal_set_error(name, values)
        spec = self.frames[name]
        step_name = spec.step_signal
        low = 0
        word = big = 0
        for sig_name, sig, kind, mask, shift, big_endian, _ in plan:
            try:
                value = values[sig_name]
            except KeyError:
                self._signal_set_error(name, values)
            t = type(value)
            # the two common cases inline, the same arithmetic as _to_raw's
            if (
                kind == _SCALED
                and (t is float or t is int or isinstance(value, float))
                and (sig.minimum <= value <= sig.maximum)
            ):
                raw = round((value - sig.offset) / sig.scale)
            elif kind == _COUNTER and t is int and sig.raw_min <= value <= sig.raw_max:
                raw = value
            else:
                raw = self._to_raw(spec, sig, value)
            if sig_name == step_name:
                low = raw
            if big_endian:
                big |= (raw & mask) << shift
            else:
                word |= (raw & mask) << shift
        if big:
            word |= int.from_bytes(big.to_bytes(spec.length, "big"), "little")
        data = bytearray(word.to_bytes(spec.length, "little"))
        if spec.protected:
            full = 0
            if step_name is not None:
                full = low if step is None else step
                if full < 0 or full % (spec.signals[step_name].raw_max + 1) != low:
                    raise SignalRangeError(
                        f"{name}: step {full} does not end in {step_name}={low}",
                        frame=name,
                        signal=step_name,
                    )
            data[-1] = self._crc(name, data, full)
        return bytes(data)

    def _signal_set_error(self, name: str, values: Mapping[str, Any]) -> NoReturn:
        expected = {n for n, *_ in self._plans[self._frame(name).name]}
        given = set(values)
        missing = sorted(expected - given)
        unknown = sorted(map(str, given - expected))
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if unknown:
            parts.append(f"unknown {', '.join(unknown)}")
        raise SignalSetError(f"{name}: {'; '.join(parts)}", frame=name)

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

    def _from_raw(self, frame: FrameSpec, sig: SignalSpec, r: int) -> int | float:
        if not sig.raw_min <= r <= sig.raw_max or (
            sig.choices is not None and r not in sig.choices
        ):
            shown = r * sig.scale + sig.offset
            expect = _choices(sig) if sig.choices is not None else f"[{sig.minimum}, {sig.maximum}]"
            raise SignalRangeError(
                f"{frame.name}.{sig.name}={shown!r}{_unit(sig)} (raw {r}) is outside {expect}",
                frame=frame.name,
                signal=sig.name,
                frame_id=frame.frame_id,
            )
        if sig.integer:
            return r * int(sig.scale) + int(sig.offset)
        return r * sig.scale + sig.offset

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
        plan = self._plans[name]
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
        data = bytes(data)
        word = int.from_bytes(data, "little")
        big = int.from_bytes(data, "big") if self._motorola[name] else 0
        values: dict[str, Any] = {}
        for sig_name, sig, kind, mask, shift, big_endian, sign in plan:
            r = ((big if big_endian else word) >> shift) & mask
            if r & sign:
                r -= sign << 1
            if kind == _SCALED and sig.raw_min <= r <= sig.raw_max:
                values[sig_name] = r * sig.scale + sig.offset
            elif kind == _COUNTER and sig.raw_min <= r <= sig.raw_max:
                values[sig_name] = r
            else:
                values[sig_name] = self._from_raw(spec, sig, r)
        return DecodedFrame(name, frame_id, values, timestamp, data)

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
        import cantools

        db = cantools.database.load_string(self.dbc_path.read_text(), database_format="dbc")
        for msg in db.messages:
            msg.frame_id += self.node_offset
        db.refresh()
        return db.as_dbc_string()


def _unit(sig: SignalSpec) -> str:
    return f" {sig.unit}" if sig.unit else ""


def _choices(sig: SignalSpec) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(sig.choice_names.items()))
