"""The end-to-end CRC of the CAN contract: CRC-8 SAE J1850 over a data ID, a step and the
payload (after AUTOSAR E2E; the threat model is in ``docs/bus/integrity.md``).

The CRC sits in a frame's last byte and covers, in this order, the data ID (the frame id
as 2 bytes and the 32-bit run id as 4, low bytes first), the frame's step (4 bytes, low
first: the full step k whose low bits its counter carries, 0 for a frame without one)
and every data byte before the CRC.  Neither the run id nor the step's high bits go on
the wire: sender and receiver both know them.
"""

from __future__ import annotations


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
CRC8_TABLE = _crc8_table(CRC8_POLY)

#: Run ids are 32-bit (the data ID's second part); steps enter the CRC modulo 2**32.
RUN_ID_MAX = 0xFFFFFFFF


def crc8_register(data: bytes | bytearray, register: int = 0xFF) -> int:
    """The CRC register after ``data`` from ``register`` (no final XOR): a seed to go on
    from."""
    table = CRC8_TABLE
    for byte in data:
        register = table[register ^ byte]
    return register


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
    return crc8_register(data, init) ^ 0xFF


def data_id(frame_id: int, run_id: int) -> bytes:
    """The 6 bytes of a frame's data ID: its id (2 bytes) and the run id (4), low first."""
    return frame_id.to_bytes(2, "little") + run_id.to_bytes(4, "little")


def step_crc(seed: int, step: int, data: bytes | bytearray) -> int:
    """The CRC of a frame from the register ``seed`` after its data ID: over ``step``
    (modulo 2**32) and ``data`` but its last byte.  The hot path of every frame."""
    t = CRC8_TABLE
    r = t[seed ^ (step & 0xFF)]
    r = t[r ^ ((step >> 8) & 0xFF)]
    r = t[r ^ ((step >> 16) & 0xFF)]
    r = t[r ^ ((step >> 24) & 0xFF)]
    for byte in data[:-1]:
        r = t[r ^ byte]
    return r ^ 0xFF


def frame_crc(frame_id: int, data: bytes | bytearray, *, run_id: int = 0, step: int = 0) -> int:
    """The E2E CRC of a frame (it sits in the last byte), from its parts."""
    return step_crc(crc8_register(data_id(frame_id, run_id)), step, data)
