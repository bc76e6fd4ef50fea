"""Frame faults: one :class:`~bench.errors.FrameError` subclass per kind, and their counter.

A node never crashes on a bad frame: it counts the fault by :attr:`FrameFaultError.kind`,
logs it (the first few of each kind at WARNING, then at powers of ten, every one at
DEBUG) and ignores the frame.  The kinds are a closed set, :data:`FAULT_KINDS`, so
tests can assert that nothing else is ever raised.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping
from typing import ClassVar

from bench.errors import FrameError

logger = logging.getLogger(__name__)


class FrameFaultError(FrameError):
    """A frame that cannot be encoded or accepted; names the frame, the signal, the value.

    Parameters
    ----------
    message : str
        One line for people.
    frame : str, optional
        Frame name (``TORQUE_CMD``) when known.
    signal : str, optional
        Signal name when the fault concerns one signal.
    frame_id : int, optional
        Arbitration id of the frame.
    """

    kind: ClassVar[str] = "frame"

    def __init__(
        self,
        message: str,
        *,
        frame: str | None = None,
        signal: str | None = None,
        frame_id: int | None = None,
    ) -> None:
        super().__init__(message)
        self.frame = frame
        self.signal = signal
        self.frame_id = frame_id


class DlcError(FrameFaultError):
    """The frame's length is not the one the DBC declares."""

    kind = "dlc"


class UnknownFrameError(FrameFaultError):
    """No frame of the DBC has this id (or the frame is extended, remote, an error frame)."""

    kind = "unknown_id"


class ForeignFrameError(UnknownFrameError):
    """A drillbench frame of another bench (another node offset) on the same bus."""

    kind = "foreign"


class CrcError(FrameFaultError):
    """The CRC-8 of a protected frame does not match its content."""

    kind = "crc"


class SignalRangeError(FrameFaultError):
    """A signal value lies outside its declared range (or is not one of its choices)."""

    kind = "range"


class NonFiniteError(SignalRangeError):
    """A signal value is NaN or infinite."""

    kind = "non_finite"


class SignalSetError(FrameFaultError):
    """Encoding was given a missing or unknown signal name (a programming error)."""

    kind = "signals"


class StaleFrameError(FrameFaultError):
    """The frame answers an older step than the one being handled (or arrived out of order)."""

    kind = "stale"


class RepeatedFrameError(FrameFaultError):
    """The frame repeats one already accepted (same sequence or alive counter)."""

    kind = "repeated"


class ImpostorFrameError(FrameFaultError):
    """A frame with an id only this node sends arrived from someone else.

    CAN frames carry no sender address; the one sign of a second sender of our frames is
    our own id coming back to us (a port never receives its own frames).
    """

    kind = "impostor"


class ConflictFrameError(FrameFaultError):
    """A second frame for a step that already has one, with other content: two senders
    (a second commander answering the same measurement, a second plant)."""

    kind = "conflict"


#: Every kind a node may count; nothing else is raised by decoding or checking a frame.
FAULT_KINDS: tuple[str, ...] = tuple(
    cls.kind
    for cls in (
        DlcError,
        UnknownFrameError,
        ForeignFrameError,
        CrcError,
        SignalRangeError,
        NonFiniteError,
        SignalSetError,
        StaleFrameError,
        RepeatedFrameError,
        ImpostorFrameError,
        ConflictFrameError,
    )
)

#: Kinds that are not faults of this bench: another bench's frames on a shared bus.
IGNORED_KINDS = frozenset({"foreign"})

#: Kinds an undisturbed run never counts, however its link is impaired: a frame that
#: claims to be of this bench's run but fails its checks (CRC over data ID, step and
#: payload; length; range), or a second sender (our own id from someone else; two
#: different frames for one step).  A run whose nodes (or the bench) counted any of
#: them was disturbed: see :func:`disturbances`.  ``stale`` and ``repeated`` are not
#: among them (a late or retried frame of a jittery link is one), nor are ``foreign``
#: and ``unknown_id`` (other traffic on a shared bus, which changes nothing in the run).
DISTURBANCE_KINDS = frozenset({"crc", "dlc", "range", "non_finite", "impostor", "conflict"})


class FaultCounter:
    """Counts frame faults per kind and logs them without flooding the log.

    Parameters
    ----------
    node : str
        Name used in log lines (``plant``, ``controller``).
    warn_first : int
        How many faults of each kind are logged at WARNING before switching to
        one line at every power of ten.
    """

    def __init__(self, node: str, warn_first: int = 5) -> None:
        self.node = node
        self.warn_first = warn_first
        self._counts: Counter[str] = Counter()

    def count(self, fault: FrameFaultError) -> None:
        """Record one fault."""
        kind = fault.kind
        self._counts[kind] += 1
        n = self._counts[kind]
        if kind in IGNORED_KINDS:
            logger.debug("%s: ignored %s frame: %s", self.node, kind, fault)
        elif n <= self.warn_first or _is_power_of_ten(n):
            logger.warning("%s: %s fault #%d, frame ignored: %s", self.node, kind, n, fault)
        else:
            logger.debug("%s: %s fault #%d: %s", self.node, kind, n, fault)

    @property
    def total(self) -> int:
        """Faults of this bench counted so far (every kind except :data:`IGNORED_KINDS`)."""
        return sum(n for kind, n in self._counts.items() if kind not in IGNORED_KINDS)

    def as_dict(self) -> dict[str, int]:
        """Counts per kind (kinds never seen are absent)."""
        return dict(self._counts)

    def __getitem__(self, kind: str) -> int:
        return self._counts[kind]

    def reset(self) -> None:
        """Forget every count."""
        self._counts.clear()

    def __repr__(self) -> str:
        return f"FaultCounter({self.node!r}, {dict(self._counts)!r})"


def _is_power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


def disturbances(*counts: Mapping[str, int]) -> dict[str, int]:
    """The :data:`DISTURBANCE_KINDS` counted in ``counts`` (per-kind counts of any nodes,
    e.g. ``FaultCounter.as_dict()`` of each), summed; empty for an undisturbed run.

    Examples
    --------
    >>> disturbances({"stale": 3, "crc": 1}, {"impostor": 2, "foreign": 9})
    {'crc': 1, 'impostor': 2}
    """
    total = merge_counts(*counts)
    return {k: n for k, n in sorted(total.items()) if k in DISTURBANCE_KINDS and n > 0}


def merge_counts(*counts: Mapping[str, int]) -> dict[str, int]:
    """Sum several per-kind counts."""
    total: Counter[str] = Counter()
    for c in counts:
        total.update(c)
    return dict(total)
