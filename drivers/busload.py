"""Bus load of the contract on a classical CAN bus: bits per frame, with bit stuffing.

A classical data frame with an 11-bit id and n data bytes is 47 + 8n bits on the wire
(SOF, id, RTR, IDE, r0, DLC, data, CRC-15, delimiters, ACK, EOF, and the 3-bit
intermission).  The transmitter stuffs a complementary bit after five equal bits from
SOF to the end of the CRC (34 + 8n bits): at most ⌊(34 + 8n − 1)/4⌋ stuff bits, 24 for
8 bytes, so an 8-byte frame takes 111 to 135 bit times.  :func:`frame_bits` counts them
exactly for given bytes; :func:`worst_case_bits` gives the bound used for capacity.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

_CRC15_POLY = 0x4599
#: Bits after the stuffed region: CRC delimiter, ACK slot and delimiter, EOF, intermission.
_TAIL_BITS = 1 + 2 + 7 + 3


def msb_bits(value: int, width: int) -> list[int]:
    """``value`` as ``width`` bits, most significant first (the order CAN sends them)."""
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits: Sequence[int]) -> int:
    """CAN's CRC-15 (polynomial 0x4599) over ``bits``, from start of frame to the data's end."""
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
    return crc


def stuffed_region(frame_id: int, data: bytes) -> list[int]:
    """Bits from SOF to the end of the CRC sequence, before stuffing (standard id)."""
    bits = [0]  # SOF (dominant)
    bits += msb_bits(frame_id, 11)
    bits += [0, 0, 0]  # RTR (data frame), IDE (standard), r0
    bits += msb_bits(len(data), 4)
    for byte in data:
        bits += msb_bits(byte, 8)
    return bits + msb_bits(crc15(bits), 15)


def stuff_bits(bits: Sequence[int]) -> int:
    """How many stuff bits a transmitter inserts into ``bits``."""
    count = 0
    run_bit, run = -1, 0
    for bit in bits:
        if bit == run_bit:
            run += 1
        else:
            run_bit, run = bit, 1
        if run == 5:
            count += 1
            # The stuff bit is the complement and starts the next run.
            run_bit, run = 1 - bit, 1
    return count


def frame_bits(frame_id: int, data: bytes) -> int:
    """Bit times of one classical data frame with these bytes, stuffing included."""
    region = stuffed_region(frame_id, data)
    return len(region) + stuff_bits(region) + _TAIL_BITS


def worst_case_bits(length: int) -> int:
    """Bit times of a classical data frame of ``length`` bytes with worst-case stuffing."""
    stuffable = 34 + 8 * length
    return stuffable + (stuffable - 1) // 4 + _TAIL_BITS


def nominal_bits(length: int) -> int:
    """Bit times without any stuff bit."""
    return 47 + 8 * length


@dataclass(frozen=True)
class BusLoad:
    """The bench's traffic on one bus at one control rate."""

    bitrate_bps: int
    control_hz: float
    frames_per_s: float
    bits_per_s_nominal: float
    bits_per_s_worst: float
    bits_per_s_typical: float | None

    @property
    def load_worst(self) -> float:
        """Fraction of the bus's capacity with worst-case stuffing."""
        return self.bits_per_s_worst / self.bitrate_bps


def bench_traffic(
    lengths: Mapping[str, int],
    control_hz: float,
    *,
    truth: bool = True,
    heartbeat_hz: float = 10.0,
) -> dict[str, float]:
    """Frames per second of each frame the bench sends at a control rate."""
    rates = {"PLANT_MEAS": control_hz, "TORQUE_CMD": control_hz}
    if truth:
        rates["PLANT_TRUTH"] = control_hz
    for name in ("HEARTBEAT_PLANT", "HEARTBEAT_CONTROLLER", "HEARTBEAT_BENCH"):
        rates[name] = heartbeat_hz
    return {name: rate for name, rate in rates.items() if name in lengths}


def bus_load(
    lengths: Mapping[str, int],
    control_hz: float,
    bitrate_bps: int,
    *,
    truth: bool = True,
    typical_bits: Mapping[str, float] | None = None,
) -> BusLoad:
    """Load of the bench on a classical CAN bus.

    Parameters
    ----------
    lengths : mapping
        Data length of each frame, bytes (from the DBC).
    control_hz : float
        Control rate, Hz.
    bitrate_bps : int
        Bus bit rate, bit/s.
    truth : bool
        Whether PLANT_TRUTH is sent.
    typical_bits : mapping, optional
        Measured mean bits per frame (exact stuffing of real traffic).
    """
    rates = bench_traffic(lengths, control_hz, truth=truth)
    frames = sum(rates.values())
    nominal = sum(r * nominal_bits(lengths[n]) for n, r in rates.items())
    worst = sum(r * worst_case_bits(lengths[n]) for n, r in rates.items())
    typical = None
    if typical_bits is not None:
        typical = sum(
            r * typical_bits.get(n, worst_case_bits(lengths[n])) for n, r in rates.items()
        )
    return BusLoad(bitrate_bps, control_hz, frames, nominal, worst, typical)


def mean_bits(frames: Iterable[tuple[int, bytes]]) -> float:
    """Mean bit times over ``(id, data)`` frames, exact stuffing."""
    total = n = 0
    for frame_id, data in frames:
        total += frame_bits(frame_id, data)
        n += 1
    return total / n if n else float("nan")
