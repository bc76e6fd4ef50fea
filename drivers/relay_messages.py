"""python-can-remote's messages, read strictly: what the loopback relay accepts; and the
WebSocket framing they travel in.

The relay (:mod:`drivers.remote_relay`) passes on no byte a client sent: every CAN frame
it relays is re-encoded from the fields checked here, so a member of the bus only ever
receives well-formed messages (python-can-remote's client has no defence against a
short binary message or bad UTF-8 in a text one).  Anything else raises
:class:`RelayInputError`, whose ``reason`` is the relay's counter for it.

The formats (python-can-remote 0.3): a binary message is a type byte (1), then
``>dIBB`` (timestamp, arbitration id, dlc, flags) and the data bytes; a text message is a
JSON object ``{"type": …, "payload": …}``.  A CAN frame's JSON payload has python-can's
:class:`can.Message` field names.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import math
import struct
from dataclasses import dataclass
from typing import Any

from bench.errors import FrameError

#: Type byte of a binary CAN message.
BINARY_MESSAGE = 1
#: Timestamp, arbitration id, dlc, flags.
MESSAGE_HEADER = struct.Struct(">dIBB")
#: Flag bits of a binary message, by python-can field name.
FLAGS = (
    ("is_extended_id", 0x1),
    ("is_remote_frame", 0x2),
    ("is_error_frame", 0x4),
    ("is_fd", 0x8),
    ("bitrate_switch", 0x10),
    ("error_state_indicator", 0x20),
)
_FLAG = dict(FLAGS)
_ALL_FLAGS = sum(_FLAG.values())
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
#: Data lengths a CAN FD frame may have.
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Fields a JSON CAN frame may carry (python-can's names); ``timestamp``, ``channel`` and
#: ``is_rx`` are accepted and ignored (the relay stamps every frame it passes on).
_JSON_FIELDS = frozenset({"arbitration_id", "dlc", "data", "timestamp", "channel", "is_rx", *_FLAG})

#: Why the relay rejected something (its counters; see :class:`RelayInputError`).
REASONS = (
    "bad_handshake",  # not a WebSocket upgrade, or an unusable key
    "bad_opcode",  # reserved bits, fragments, continuation or unknown opcodes, long controls
    "unmasked",  # a client frame without a mask
    "too_large",  # a message longer than the relay takes (the client is dropped)
    "bad_json",  # a text message that is not UTF-8 JSON
    "bad_event",  # JSON that is not an object with a string "type"
    "unknown_event",  # an event type the protocol does not have
    "not_joined",  # a frame before bus_request
    "not_owner",  # a frame with an id another client sends (one sender per id)
    "bad_binary",  # a binary message that is not a well-formed CAN frame
    "bad_message",  # a JSON "message" that is not a well-formed CAN frame
    "bad_periodic",  # a periodic_start/stop with bad fields
    "period_too_short",  # a periodic task faster than the relay's minimum period
    "too_many_tasks",  # more periodic tasks (or frames per second) than the relay runs
)


# --------------------------------------------------------------------------- WebSocket
_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def accept_key(key: str) -> str:
    """The ``Sec-WebSocket-Accept`` value for a client's ``Sec-WebSocket-Key``."""
    return base64.b64encode(hashlib.sha1(key.encode("ascii") + _GUID).digest()).decode()


def frame_bytes(opcode: int, payload: bytes | bytearray, mask: bytes | None = None) -> bytes:
    """One WebSocket frame: unmasked (server → client), or masked with the 4-byte
    ``mask`` (client → server)."""
    n = len(payload)
    masked = 0x80 if mask is not None else 0
    if n <= 125:
        head = bytes((0x80 | opcode, masked | n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, masked | 126)) + struct.pack(">H", n)
    else:
        head = bytes((0x80 | opcode, masked | 127)) + struct.pack(">Q", n)
    if mask is None:
        return head + bytes(payload)
    return head + mask + unmask(payload, mask)  # masking is the same XOR


def frame_header(buf: bytes | bytearray, at: int = 0) -> tuple[int, int] | None:
    """Where the payload of the WebSocket frame at ``buf[at]`` starts (after its mask,
    if any) and how long it is; None while its length field has not all arrived."""
    avail = len(buf) - at
    if avail < 2:
        return None
    b2 = buf[at + 1]
    length = b2 & 0x7F
    start = at + 2
    if length == 126:
        if avail < 4:
            return None
        (length,) = struct.unpack_from(">H", buf, start)
        start += 2
    elif length == 127:
        if avail < 10:
            return None
        (length,) = struct.unpack_from(">Q", buf, start)
        start += 8
    return start + (4 if b2 & 0x80 else 0), length


def unmask(data: bytes | bytearray | memoryview, mask: bytes) -> bytes:
    """A client frame's payload, unmasked with its 4-byte ``mask`` (or masked: one XOR)."""
    n = len(data)
    if n == 0:
        return b""
    key = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "little") ^ int.from_bytes(key, "little")).to_bytes(n, "little")


def valid_key(key: str) -> bool:
    """Whether a ``Sec-WebSocket-Key`` is what RFC 6455 asks: 16 bytes in base64."""
    try:
        return len(base64.b64decode(key.encode("ascii"), validate=True)) == 16
    except (UnicodeEncodeError, binascii.Error):
        return False


# --------------------------------------------------------------------------- messages
class RelayInputError(FrameError):
    """A message the relay rejects.

    Parameters
    ----------
    reason : str
        One of :data:`REASONS`.
    message : str
        One line for people.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One CAN frame, checked.

    Attributes
    ----------
    arbitration_id : int
        11-bit (or 29-bit with ``is_extended_id``) id.
    data : bytes
        Up to 8 bytes (64 for CAN FD, of an FD length); none for a remote frame.
    flags : int
        The binary message's flag bits.
    dlc : int
        Data length code (the data's length; a remote frame's requested length).
    """

    arbitration_id: int
    data: bytes
    flags: int
    dlc: int

    @property
    def is_extended_id(self) -> bool:
        """A 29-bit id."""
        return bool(self.flags & 0x1)

    def binary(self, timestamp: float) -> bytes:
        """The binary message of this frame, stamped ``timestamp``."""
        head = MESSAGE_HEADER.pack(timestamp, self.arbitration_id, self.dlc, self.flags)
        return bytes((BINARY_MESSAGE,)) + head + self.data

    def json_event(self, timestamp: float) -> str:
        """The JSON ``message`` event of this frame, stamped ``timestamp``."""
        payload: dict[str, Any] = {
            "timestamp": timestamp,
            "arbitration_id": self.arbitration_id,
            "dlc": self.dlc,
            "data": list(self.data),
        }
        for name, bit in FLAGS:
            payload[name] = bool(self.flags & bit)
        return json.dumps({"type": "message", "payload": payload})


def _frame(arbitration_id: int, data: bytes, flags: int, dlc: int, why: str) -> CanFrame:
    """A checked frame, or :class:`RelayInputError` with reason ``why``."""
    if flags & ~_ALL_FLAGS:
        raise RelayInputError(why, f"unknown flag bits 0x{flags & ~_ALL_FLAGS:02X}")
    extended = flags & _FLAG["is_extended_id"]
    limit = MAX_EXTENDED_ID if extended else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= limit:
        raise RelayInputError(why, f"arbitration id {arbitration_id} outside 0..0x{limit:X}")
    fd = flags & _FLAG["is_fd"]
    if flags & _FLAG["is_remote_frame"]:
        if fd or data or not 0 <= dlc <= 8:
            raise RelayInputError(why, "a remote frame carries no data and asks for 0..8 bytes")
        return CanFrame(arbitration_id, data, flags, dlc)
    if not fd and flags & (_FLAG["bitrate_switch"] | _FLAG["error_state_indicator"]):
        raise RelayInputError(why, "bitrate_switch and error_state_indicator are CAN FD flags")
    if len(data) not in (FD_LENGTHS if fd else range(9)):
        raise RelayInputError(why, f"{len(data)} data bytes ({'FD' if fd else 'classical'})")
    if dlc != len(data):
        raise RelayInputError(why, f"dlc {dlc} for {len(data)} data bytes")
    return CanFrame(arbitration_id, data, flags, dlc)


def frame_from_binary(message: bytes) -> CanFrame:
    """The frame of a binary message (type byte 1, header, data)."""
    if len(message) < 1 + MESSAGE_HEADER.size or message[0] != BINARY_MESSAGE:
        raise RelayInputError("bad_binary", f"a {len(message)}-byte binary message")
    _, arb_id, dlc, flags = MESSAGE_HEADER.unpack_from(message, 1)
    return _frame(arb_id, bytes(message[1 + MESSAGE_HEADER.size :]), flags, dlc, "bad_binary")


def _integer(value: Any, what: str, why: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise RelayInputError(why, f"{what} must be an integer, got {type(value).__name__}")
    return value


def frame_from_json(payload: Any, why: str = "bad_message") -> CanFrame:
    """The frame of a JSON CAN frame (python-can's field names)."""
    if not isinstance(payload, dict):
        raise RelayInputError(why, f"a frame must be an object, got {type(payload).__name__}")
    unknown = set(payload) - _JSON_FIELDS
    if unknown:
        raise RelayInputError(why, f"unknown fields {sorted(map(str, unknown))[:3]}")
    if "arbitration_id" not in payload:
        raise RelayInputError(why, "no arbitration_id")
    arb_id = _integer(payload["arbitration_id"], "arbitration_id", why)
    flags = 0
    for name, bit in FLAGS:
        value = payload.get(name, False)
        if value not in (True, False) or not isinstance(value, bool | int):
            raise RelayInputError(why, f"{name} must be true or false")
        if value:
            flags |= bit
    raw = payload.get("data", [])
    if not isinstance(raw, list) or len(raw) > 64:
        raise RelayInputError(why, "data must be a list of at most 64 bytes")
    if not all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b <= 255 for b in raw):
        raise RelayInputError(why, "data bytes must be integers 0..255")
    data = bytes(raw)
    dlc = _integer(payload.get("dlc", len(data)), "dlc", why)
    return _frame(arb_id, data, flags, dlc, why)


def parse_event(text: bytes) -> tuple[str, Any]:
    """``(type, payload)`` of a text message."""
    try:
        event = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise RelayInputError("bad_json", f"not UTF-8 JSON: {type(err).__name__}") from None
    if not isinstance(event, dict) or not isinstance(event.get("type"), str):
        raise RelayInputError("bad_event", "an event is a JSON object with a string 'type'")
    return event["type"], event.get("payload")


@dataclass(frozen=True, slots=True)
class PeriodicStart:
    """A checked ``periodic_start``: send ``frame`` every ``period_s`` for ``duration_s``
    (``None``: until stopped)."""

    frame: CanFrame
    period_s: float
    duration_s: float | None


def _seconds(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RelayInputError("bad_periodic", f"{what} must be a number")
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise RelayInputError("bad_periodic", f"{what} must be finite and >= 0, got {value!r}")
    return value


def periodic_start(payload: Any, min_period_s: float) -> PeriodicStart:
    """A ``periodic_start`` payload (``{"msg", "period", "duration"}``), checked."""
    if not isinstance(payload, dict) or set(payload) - {"msg", "period", "duration"}:
        raise RelayInputError("bad_periodic", "periodic_start takes {msg, period, duration}")
    frame = frame_from_json(payload.get("msg"), "bad_periodic")
    period = _seconds(payload.get("period"), "period")
    if period < min_period_s:
        raise RelayInputError(
            "period_too_short", f"period {period!r} s is below the relay's {min_period_s} s"
        )
    duration = payload.get("duration")
    # python-can sends None for "until stopped"; 0 has always meant the same here.
    seconds = None if duration is None else _seconds(duration, "duration")
    return PeriodicStart(frame, period, seconds or None)


def periodic_stop(payload: Any) -> int:
    """The arbitration id of a ``periodic_stop``."""
    return _integer(payload, "periodic_stop's arbitration id", "bad_periodic")
