"""Bench link protocol v1 (1.2): framing, opcodes and payload layouts (docs/protocol.md is the spec).

A block, in the style of Klipper's MCU protocol::

    LEN | SEQ | PAYLOAD (0..59 bytes) | CRC16 (hi, lo) | SYNC

``LEN`` counts the whole block (5..64 bytes), ``SEQ`` is ``0x10 | (seq & 0x0F)``, the CRC is
CRC-16/CCITT-FALSE over ``LEN``, ``SEQ`` and ``PAYLOAD``, ``SYNC`` is ``0x7E``. The host
sends a ``SYNC`` before every block, so a receiver left mid-frame by garbage resynchronises
at the latest on the next (re)transmission. This module is the Python twin of the C parser
in ``firmware_templates/psoc5lp/bench_link.c`` (dispatch in bench_link.c, numbers in bench_internal.h); both are tested against the same vectors.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

from shapegen.crc import crc16_ccitt_false

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 2
SCHEDULE_MINOR = 2       # the first minor version with schedule upload (opcodes 0x40-0x46)

SYNC = 0x7E
SEQ_MARK = 0x10          # high nibble of SEQ: constant, a cheap extra check
SEQ_MASK = 0x0F
MIN_BLOCK = 5            # LEN + SEQ + CRC(2) + SYNC, empty payload
MAX_BLOCK = 64
MAX_PAYLOAD = MAX_BLOCK - MIN_BLOCK

RESPONSE_BIT = 0x80      # a response's first byte is opcode | 0x80
NAK_CODE = 0xFF          # a NAK's first byte


class Op(enum.IntEnum):
    """Command opcodes (host -> controller): first payload byte."""
    IDENTIFY = 0x01
    STATUS = 0x02
    UPLOAD_BEGIN = 0x10
    UPLOAD_CHUNK = 0x11
    COMMIT = 0x12
    TABLE_CRC = 0x13
    TABLE_READ = 0x14
    ARM = 0x20
    PRESS = 0x21
    RELEASE = 0x22
    ABORT = 0x23
    TRACE_INFO = 0x30
    TRACE_READ = 0x31
    SCHED_INFO = 0x40      # 1.2: hoist-length schedules
    SCHED_BEGIN = 0x41
    SCHED_TABLE = 0x43
    SCHED_CHUNK = 0x44
    SCHED_COMMIT = 0x45
    SCHED_READ = 0x46


class Result(enum.IntEnum):
    """Second byte of every response."""
    OK = 0
    UNKNOWN_OPCODE = 1
    BAD_LENGTH = 2
    BAD_ARGUMENT = 3
    TOO_LONG = 4           # upload larger than the table capacity
    BAD_OFFSET = 5         # chunk not at the next expected index
    INCOMPLETE = 6         # commit before every instant arrived
    CRC_MISMATCH = 7       # commit: the staged instants do not have the announced CRC
    INVALID_TABLE = 8      # commit: refused by the generator's rule (shapegen.firmware.table.table_refusal)
    NOT_IDLE = 9           # commit while a maneuver runs
    NOT_ARMED = 10         # press while disarmed
    JOYSTICK_ACTIVE = 11   # press while the physical joystick is deflected
    LOCKED_OUT = 12        # press while the core is locked out (E-stop / abort)
    STORE_FAILED = 13      # committed and active, but the EEPROM write failed
    BAD_BOUNDS = 14        # schedule: a gap or overlap between segments, or an empty one (1.2)
    TOO_MANY_TABLES = 15   # schedule: more tables than the controller holds
    NO_SCHEDULE = 16       # schedule command to firmware rendered without a schedule
    POOL_FULL = 17         # schedule: the tables together exceed the controller's schedule memory


RESULT_TEXT = {
    Result.OK: "ok",
    Result.UNKNOWN_OPCODE: "the controller does not know this command",
    Result.BAD_LENGTH: "the command's payload has the wrong length",
    Result.BAD_ARGUMENT: "an argument is out of range",
    Result.TOO_LONG: "the table is longer than the controller's capacity",
    Result.BAD_OFFSET: "a chunk arrived out of order",
    Result.INCOMPLETE: "commit before the whole table was uploaded",
    Result.CRC_MISMATCH: "the uploaded table does not match its CRC",
    Result.INVALID_TABLE: "the table is not a valid toggle table (odd count, t0 = 0, increasing, "
                          "last instant plus minimum safe hold below 2^31 ticks)",
    Result.NOT_IDLE: "refused while a maneuver runs (the controller must be idle)",
    Result.NOT_ARMED: "the controller is not armed (run `arm` first)",
    Result.JOYSTICK_ACTIVE: "the physical joystick is deflected",
    Result.LOCKED_OUT: "the controller is locked out (E-stop or abort): return the joystick to neutral",
    Result.STORE_FAILED: "the table is active but could not be stored in EEPROM",
    Result.BAD_BOUNDS: "the segment boundaries leave a gap or overlap (each segment must start "
                       "where the previous one ends, lo < hi, within the encoder's 24-bit mm)",
    Result.TOO_MANY_TABLES: "the schedule has more tables than the controller holds",
    Result.NO_SCHEDULE: "the controller's firmware has no hoist-length schedule (render and "
                        "flash a schedule first)",
    Result.POOL_FULL: "the schedule's tables together exceed the controller's schedule memory",
}


class NakReason(enum.IntEnum):
    FRAME = 1      # bad length, CRC, SEQ mark or missing SYNC
    SEQUENCE = 2   # a good frame with an unexpected sequence number
    REUSED = 3     # the last command's sequence number on a different command (1.1): not executed


class State(enum.IntEnum):
    """sg_state_t (shaper_core.h)."""
    IDLE = 0
    DEAD_TIME = 1
    PRESSED = 2
    RELEASING = 3
    LOCKOUT = 4


# Output and flag bits (status, trace entries).
OUT_RUN = 0x01
OUT_DIR_FWD = 0x02
OUT_DIR_REV = 0x04

FLAG_ARMED = 0x01
FLAG_BENCH_FWD = 0x02
FLAG_BENCH_REV = 0x04
FLAG_TABLE_STORED = 0x08       # the active table came from (or was written to) EEPROM
FLAG_STORE_CORRUPT = 0x10      # a stored image was found corrupt: compiled-in table in use
FLAG_TABLE_DEFAULT = 0x20      # the compiled-in table is active
FLAG_RX_OVERFLOW = 0x40        # the UART RX buffer overflowed since the last status

DIRECTIONS = {"fwd": 0, "rev": 1}

CHUNK_TICKS = 13               # instants per UPLOAD_CHUNK: 1 + 2 + 13 * 4 = 55 <= 59
TRACE_ENTRY = struct.Struct("<IB")
TRACE_CHUNK = 10               # entries per TRACE_READ reply: 2 + 2 + 1 + 2 + 10 * 5 = 57
TABLE_READ_CHUNK = 13


# --------------------------------------------------------------------------------------------
# Framing
# --------------------------------------------------------------------------------------------

def seq_byte(seq: int) -> int:
    return SEQ_MARK | (seq & SEQ_MASK)


def encode_block(seq: int, payload: bytes) -> bytes:
    """One block ``LEN SEQ PAYLOAD CRC_HI CRC_LO SYNC`` (without the host's leading SYNC)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = bytes([len(payload) + MIN_BLOCK, seq_byte(seq)]) + bytes(payload)
    crc = crc16_ccitt_false(head)
    return head + bytes([crc >> 8, crc & 0xFF, SYNC])


def encode_command(seq: int, op: int, args: bytes = b"") -> bytes:
    """What the host writes: a leading SYNC (flushes a half-received frame) and the block."""
    return bytes([SYNC]) + encode_block(seq, bytes([op]) + args)


@dataclass(frozen=True)
class Frame:
    seq: int            # 0..15
    payload: bytes

    @property
    def is_nak(self) -> bool:
        return len(self.payload) >= 1 and self.payload[0] == NAK_CODE

    @property
    def is_response(self) -> bool:
        return (len(self.payload) >= 2 and self.payload[0] != NAK_CODE
                and bool(self.payload[0] & RESPONSE_BIT))


@dataclass
class FrameDecoder:
    """Byte-stream to frames; the same state machine as the controller's parser.

    Idle: SYNC bytes are skipped, anything else is taken as ``LEN``. A ``LEN`` outside
    5..64 or a block with a bad CRC, SEQ mark or final byte is counted in ``errors`` and
    the decoder hunts for the next SYNC before taking a new ``LEN``.
    """
    errors: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _hunting: bool = False

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        for b in data:
            if self._hunting:
                if b == SYNC:
                    self._hunting = False
                continue
            if not self._buf:
                if b == SYNC:
                    continue
                if not MIN_BLOCK <= b <= MAX_BLOCK:
                    self._error()
                    continue
            self._buf.append(b)
            if len(self._buf) == self._buf[0]:
                frame = self._check(bytes(self._buf))
                self._buf.clear()
                if frame is None:
                    # The bad block ended on a SYNC already when its last byte is one.
                    self.errors += 1
                    self._hunting = b != SYNC
                else:
                    out.append(frame)
        return out

    def _error(self) -> None:
        self.errors += 1
        self._buf.clear()
        self._hunting = True

    @staticmethod
    def _check(block: bytes) -> Frame | None:
        n = len(block)
        if block[-1] != SYNC or (block[1] & 0xF0) != SEQ_MARK:
            return None
        crc = (block[n - 3] << 8) | block[n - 2]
        if crc16_ccitt_false(block[:n - 3]) != crc:
            return None
        return Frame(seq=block[1] & SEQ_MASK, payload=block[2:n - 3])

    def reset(self) -> None:
        self._buf.clear()
        self._hunting = False


# --------------------------------------------------------------------------------------------
# Payload layouts (little-endian, as the Cortex-M3 stores them)
# --------------------------------------------------------------------------------------------

IDENTIFY_REPLY = struct.Struct("<BBBBBIHHBBHH")
# proto major, minor, fw major, minor, patch, tick_us, table capacity, trace capacity,
# max block, flags, active count, active crc; then the firmware name (ASCII, rest of payload)

STATUS_REPLY = struct.Struct("<BBBIIHIIHH")
# state, outputs, flags, now, learned_hold, maneuvers_learned, last_hold, remaining,
# frame_errors, rx_overflows
STATUS_SCHED = struct.Struct("<BBIB")
# 1.2, after STATUS_REPLY: segment (0 fallback, 1..n, 0xFF none or suspended), tables (0: the
# firmware has no schedule), hoist mm (the last reading), hoist flags (bit 0 valid, bit 1 fresh)
SEGMENT_NONE = 0xFF
HOIST_VALID = 0x01
HOIST_FRESH = 0x02

SCHED_INFO_REPLY = struct.Struct("<BHBHHBBI")
# max tables (0: no schedule), pool (instants), tables in use, declared crc, crc computed now,
# source (0 compiled-in, 1 eeprom, 2 ram), suspended, reading max age (ticks)
SCHED_BEGIN_ARGS = struct.Struct("<BHH")     # tables (fallback included), schedule crc, instants
SCHED_BEGIN_REPLY = struct.Struct("<BH")     # max tables, pool
SCHED_TABLE_ARGS = struct.Struct("<BHHII")   # index, count, table crc, lo mm, hi mm
SCHED_COMMIT_REPLY = struct.Struct("<BBHH")  # refused table (0xFF: none), tables, crc, instants
SCHED_READ_ARGS = struct.Struct("<BH")       # table, index
SCHED_READ_HEAD = struct.Struct("<BIIHHHIHB")
# table, lo mm, hi mm, count, declared crc, crc computed now, min safe hold, index, k
SCHED_READ_CHUNK = 8
SCHED_NO_TABLE = 0xFF
SCHED_SOURCES = {0: "compiled-in", 1: "eeprom", 2: "ram (not stored)"}
HOIST_MM_MAX = 0xFFFFFF

UPLOAD_BEGIN_ARGS = struct.Struct("<HH")     # count, table crc
UPLOAD_CHUNK_HEAD = struct.Struct("<H")      # index of the first instant in this chunk
COMMIT_REPLY = struct.Struct("<HHI")         # active count, active crc, min safe hold (ticks)
TABLE_CRC_REPLY = struct.Struct("<HHHB")     # count, stored crc, crc computed now, flags
TRACE_INFO_REPLY = struct.Struct("<HHHIIB")
# generation, count, dropped, press tick, release tick, maneuver flags (bit0 pressed, bit1 released)
TRACE_READ_HEAD = struct.Struct("<HHB")      # generation, index, n entries
TABLE_READ_HEAD = struct.Struct("<HB")       # index, k instants

# What the host believes of a controller (shapegen.bench.client checks every reply field):
MAX_TICK_US = 10_000_000       # a 10 s tick is already no shaper's grid
MAX_TABLE_CAPACITY = 4096
MAX_TRACE_CAPACITY = 2 * MAX_TABLE_CAPACITY + 8
MAX_SPAN_TICKS = 2**31 - 1     # wrap-safe tick arithmetic (shapegen.firmware.table)


@dataclass(frozen=True)
class Identity:
    protocol: tuple[int, int]
    firmware: tuple[int, int, int]
    tick_us: int
    table_capacity: int
    trace_capacity: int
    max_block: int
    flags: int
    active_count: int
    active_crc: int
    name: str

    @classmethod
    def unpack(cls, data: bytes) -> "Identity":
        f = IDENTIFY_REPLY.unpack_from(data)
        # printable ASCII only: the name reaches a terminal, and escape sequences from a
        # hostile controller must not
        name = "".join(chr(b) if 0x20 <= b < 0x7F else "?" for b in data[IDENTIFY_REPLY.size:])
        return cls((f[0], f[1]), (f[2], f[3], f[4]), f[5], f[6], f[7], f[8], f[9], f[10], f[11], name)


@dataclass(frozen=True)
class Status:
    state: State
    outputs: int
    flags: int
    now_ticks: int
    learned_hold_ticks: int
    maneuvers_learned: int
    last_hold_ticks: int
    remaining_ticks: int
    frame_errors: int
    rx_overflows: int

    # 1.2 (None from an older controller): the schedule
    segment: int | None = None
    tables: int | None = None
    hoist_mm: int | None = None
    hoist_flags: int | None = None

    @classmethod
    def unpack(cls, data: bytes) -> "Status":
        f = STATUS_REPLY.unpack_from(data)
        more = STATUS_SCHED.unpack_from(data, STATUS_REPLY.size) \
            if len(data) >= STATUS_REPLY.size + STATUS_SCHED.size else (None,) * 4
        return cls(State(f[0]) if f[0] in State._value2member_map_ else f[0], *f[1:], *more)


def flag_names(flags: int) -> list[str]:
    names = {FLAG_ARMED: "armed", FLAG_BENCH_FWD: "bench_fwd", FLAG_BENCH_REV: "bench_rev",
             FLAG_TABLE_STORED: "table_stored", FLAG_STORE_CORRUPT: "stored_table_corrupt",
             FLAG_TABLE_DEFAULT: "table_compiled_in", FLAG_RX_OVERFLOW: "rx_overflow"}
    return [name for bit, name in names.items() if flags & bit]


def chunk_args(index: int, ticks) -> bytes:
    return UPLOAD_CHUNK_HEAD.pack(index) + b"".join(struct.pack("<I", int(t)) for t in ticks)


def schedule_crc(tables) -> int:
    """CRC-16/CCITT-FALSE of a whole schedule as the controller computes it: the number of
    tables (u8), then per table, fallback first, lo mm (u32), hi mm (u32; the fallback's are
    0, 0), count (u16) and the instants (u32), all little-endian.

    ``tables``: ``[(lo_mm, hi_mm, ticks), ...]``."""
    data = bytearray([len(tables)])
    for lo, hi, ticks in tables:
        data += struct.pack("<IIH", int(lo), int(hi), len(ticks))
        data += b"".join(struct.pack("<I", int(t)) for t in ticks)
    return crc16_ccitt_false(bytes(data))


def wire_seconds(n_bytes: int, baud: int, bits_per_byte: int = 10) -> float:
    """Time a UART needs for ``n_bytes`` (8N1: start + 8 data + stop = 10 bits)."""
    return n_bytes * bits_per_byte / float(baud)
