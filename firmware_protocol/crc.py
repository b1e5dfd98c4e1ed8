"""CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

Chosen because every microcontroller SDK ships it (and AVR libc's `_crc_ccitt_update` variants make it
a one-liner on the device); check value for b"123456789" is 0x29B1.

`crc16_ccitt_false` is what the codec uses: `binascii.crc_hqx` computes this very CRC in C. The table
version below is the spec's reference (what firmware ports copy); a test holds the two equal.
"""

from __future__ import annotations

import binascii

POLY = 0x1021
INIT = 0xFFFF


def crc16_ccitt_false(data: bytes, crc: int = INIT) -> int:
    return binascii.crc_hqx(data, crc)


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _make_table()


def crc16_reference(data: bytes, crc: int = INIT) -> int:
    """The table-driven CRC, one byte at a time, as SPEC.md describes it."""
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc
