"""CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") = 0x29B1).

Used for the toggle-table CRC (firmware headers, table upload) and the bench protocol frames.
"""

from __future__ import annotations

import struct

import numpy as np


def _make_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _make_table()


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def table_image(toggle_ticks) -> bytes:
    """The byte image a table CRC covers: count (uint16 LE) then each instant (uint32 LE)."""
    ticks = [int(t) for t in np.asarray(toggle_ticks).ravel()]
    return struct.pack("<H", len(ticks)) + b"".join(struct.pack("<I", t) for t in ticks)


def table_crc(toggle_ticks) -> int:
    return crc16_ccitt_false(table_image(toggle_ticks))
