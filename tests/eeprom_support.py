"""The bench link's EEPROM image (bench_store.c) written and judged in Python,
independently of the C: what a test plants in the EEPROM file and what start-up must then
activate."""

from __future__ import annotations

import struct

from shapegen.crc import crc16_ccitt_false, table_crc
from shapegen.firmware.table import table_refusal

EEPROM_SIZE = 2048
ROW = 16
CAPACITY = 128
IMAGE_HEAD = 12
SLOT_ROWS = -(-(IMAGE_HEAD + 4 * CAPACITY + 2) // ROW)     # 33
MAGIC = b"SGT2"


def slot_base(slot: int) -> int:
    return slot * SLOT_ROWS * ROW


def image(ticks, seq: int, table_crc_value: int | None = None, count: int | None = None) -> bytes:
    """One slot's image: "SGT2", seq, count, table crc, instants, image crc (all LE)."""
    ticks = [int(t) & 0xFFFFFFFF for t in ticks]
    n = len(ticks) if count is None else count
    crc = table_crc(ticks) if table_crc_value is None else table_crc_value
    body = MAGIC + struct.pack("<IHH", seq & 0xFFFFFFFF, n & 0xFFFF, crc & 0xFFFF)
    body += b"".join(struct.pack("<I", t) for t in ticks)
    return body + struct.pack("<H", crc16_ccitt_false(body))


def eeprom(slot_a: bytes = b"", slot_b: bytes = b"") -> bytes:
    mem = bytearray(EEPROM_SIZE)
    mem[slot_base(0):slot_base(0) + len(slot_a)] = slot_a[:SLOT_ROWS * ROW]
    mem[slot_base(1):slot_base(1) + len(slot_b)] = slot_b[:SLOT_ROWS * ROW]
    return bytes(mem)


def _slot(mem: bytes, slot: int):
    """(ticks, seq) if the slot holds an image the generator's rule accepts, else None;
    and whether its header is blank."""
    b = slot_base(slot)
    head = mem[b:b + IMAGE_HEAD]
    blank = head in (bytes(IMAGE_HEAD), b"\xff" * IMAGE_HEAD)
    if blank or head[:4] != MAGIC:
        return None, blank
    seq, count, tcrc = struct.unpack_from("<IHH", head, 4)
    if not 1 <= count <= CAPACITY:
        return None, blank
    end = b + IMAGE_HEAD + 4 * count
    (icrc,) = struct.unpack_from("<H", mem, end)
    if crc16_ccitt_false(mem[b:end]) != icrc:
        return None, blank
    ticks = list(struct.unpack_from(f"<{count}I", mem, b + IMAGE_HEAD))
    if table_crc(ticks) != tcrc or table_refusal(ticks, CAPACITY) is not None:
        return None, blank
    return (ticks, seq), blank


def boot_choice(mem: bytes):
    """What start-up must activate: ``(ticks or None, corrupt_flag)``. The valid slot with
    the newer sequence number (1 <= a - b < 2^31, mod 2^32) wins, A on a tie; no valid slot
    means the compiled-in table, flagged corrupt unless both headers are blank."""
    (a, blank_a), (b, blank_b) = _slot(mem, 0), _slot(mem, 1)
    if a is None and b is None:
        return None, not (blank_a and blank_b)
    if a is None:
        return b[0], False
    if b is None:
        return a[0], False
    newer_b = 1 <= ((b[1] - a[1]) & 0xFFFFFFFF) < 2**31
    return (b if newer_b else a)[0], False


def commit_rows(count: int) -> int:
    """Row writes of one commit of ``count`` instants: the header row zeroed, every row of
    the image, the header row again."""
    return 1 + -(-(IMAGE_HEAD + 4 * count + 2) // ROW)


# ---- scheduled firmware: a slot of 64 rows, a table or a schedule image ---------------------

SCHED_SLOT_ROWS = 64
SCHED_EXT_ROW0 = 2 * SLOT_ROWS                    # the extension rows after both table slots
SCHED_MAX_TABLES = 16
SCHED_POOL = (SCHED_SLOT_ROWS * ROW - 14 - 12 * SCHED_MAX_TABLES) // 4     # 204
SCHED_MAGIC = b"SGS1"


def sched_address(slot: int, i: int) -> int:
    """Byte i of slot `slot` in a scheduled firmware's EEPROM: the first 33 rows where a table
    slot always was, the rest in the extension rows."""
    r, k = divmod(i, ROW)
    row = slot * SLOT_ROWS + r if r < SLOT_ROWS else \
        SCHED_EXT_ROW0 + slot * (SCHED_SLOT_ROWS - SLOT_ROWS) + (r - SLOT_ROWS)
    return row * ROW + k


def schedule_image(tables, seq: int, sched_crc: int | None = None, n: int | None = None,
                   table_crcs=None) -> bytes:
    """A schedule image: "SGS1", seq, tables, 0, schedule crc, per table lo, hi, count, table
    crc, then the instants, image crc (LE). ``tables``: [(lo_mm, hi_mm, ticks)], fallback first."""
    from shapegen.bench.protocol import schedule_crc
    crcs = table_crcs or [table_crc([int(t) & 0xFFFFFFFF for t in ticks]) for _l, _h, ticks in tables]
    body = SCHED_MAGIC + struct.pack("<IBBH", seq & 0xFFFFFFFF, (len(tables) if n is None else n) & 0xFF, 0,
                                     (schedule_crc(tables) if sched_crc is None else sched_crc) & 0xFFFF)
    for (lo, hi, ticks), c in zip(tables, crcs):
        body += struct.pack("<IIHH", lo & 0xFFFFFFFF, hi & 0xFFFFFFFF, len(ticks) & 0xFFFF, c & 0xFFFF)
    for _l, _h, ticks in tables:
        body += b"".join(struct.pack("<I", int(t) & 0xFFFFFFFF) for t in ticks)
    return body + struct.pack("<H", crc16_ccitt_false(body))


def sched_eeprom(slot_a: bytes = b"", slot_b: bytes = b"") -> bytes:
    mem = bytearray(EEPROM_SIZE)
    for slot, img in ((0, slot_a), (1, slot_b)):
        for i, b in enumerate(img[:SCHED_SLOT_ROWS * ROW]):
            mem[sched_address(slot, i)] = b
    return bytes(mem)


def sched_slot(mem: bytes, slot: int):
    """(kind, content, seq) of a scheduled firmware's slot if it holds an image the upload
    rules accept — ("table", ticks) or ("schedule", [(lo, hi, ticks)]) — else None."""
    from shapegen.bench.protocol import schedule_crc
    img = bytes(mem[sched_address(slot, i)] for i in range(SCHED_SLOT_ROWS * ROW))
    if img[:4] == MAGIC:
        got, _blank = _slot(img + bytes(EEPROM_SIZE - len(img)), 0)
        return None if got is None else ("table", got[0], got[1])
    if img[:4] != SCHED_MAGIC:
        return None
    seq, n, _pad, scrc = struct.unpack_from("<IBBH", img, 4)
    if not 2 <= n <= SCHED_MAX_TABLES:
        return None
    recs = [struct.unpack_from("<IIHH", img, 12 + 12 * i) for i in range(n)]
    if any(c == 0 for _l, _h, c, _t in recs) or sum(c for _l, _h, c, _t in recs) > SCHED_POOL:
        return None
    end = 12 + 12 * n + 4 * sum(c for _l, _h, c, _t in recs)
    if crc16_ccitt_false(img[:end]) != struct.unpack_from("<H", img, end)[0]:
        return None
    tables, off = [], 12 + 12 * n
    for i, (lo, hi, c, tcrc) in enumerate(recs):
        ticks = list(struct.unpack_from(f"<{c}I", img, off))
        off += 4 * c
        if table_crc(ticks) != tcrc or table_refusal(ticks, CAPACITY) is not None:
            return None
        ok = (lo, hi) == (0, 0) if i == 0 else \
            (lo < hi <= 0xFFFFFF and (i == 1 or lo == tables[-1][1]))
        if not ok:
            return None
        tables.append((lo, hi, ticks))
    if schedule_crc(tables) != scrc:
        return None
    return "schedule", tables, seq
