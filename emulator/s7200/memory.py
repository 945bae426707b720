"""Memory areas and operand accessors of the S7-200.

Areas (CPU 226 sizes, the largest S7-200; a CPU 214 uses VB0–VB4095): process-image inputs
I (IB0–IB15), outputs Q (QB0–QB15), bit memory M (MB0–MB31), variable memory V (VB0–VB10239),
special memory SM (SMB0–SMB549), the analog inputs AIW0–AIW62 (read-only INT words, read from
the module when the instruction executes: the S7-200 has no process image for analog I/O), the
accumulators AC0–AC3 (32 bit), timers T0–T255, counters C0–C255. The physical inputs and outputs (what immediate instructions reach) are separate from
the process images. Words and double words are big-endian (VW100 = VB100 high, VB101 low);
INT/DINT values are signed, bytes unsigned.

An operand text compiles once into a getter/setter closure; a pointer is
``area_code << 24 | byte offset`` (``&VB100``) and ``*AC1`` / ``*VD8`` dereference it.
Every write that changes a value counts in ``cpu.dirty`` (used to skip provably idle work).
"""

from __future__ import annotations

import re

from shapegen.errors import UserError

AREA_SIZES = {"I": 16, "Q": 16, "M": 32, "V": 10240, "SM": 550}
#: Analog input words AIW0..AIW62 (32 channels, even byte addresses), kept apart from the
#: addressable areas: they have no bits, bytes, pointers or writes.
AI_BYTES = 64
AREA_CODES = {"I": 0x01, "Q": 0x02, "M": 0x03, "SM": 0x04, "V": 0x08}
CODE_AREAS = {v: k for k, v in AREA_CODES.items()}
SIZE_BYTES = {"B": 1, "W": 2, "D": 4}

_CONST_RE = re.compile(r"^(?:([+-]?\d+)|16#([0-9A-F]+)|2#([01]+))$", re.I)
_BIT_RE = re.compile(r"^(SM|I|Q|M|V)(\d+)\.([0-7])$", re.I)
_SIZED_RE = re.compile(r"^(SM|I|Q|M|V)([BWD])(\d+)$", re.I)
_ADDR_OF_RE = re.compile(r"^&(SM|I|Q|M|V)B(\d+)$", re.I)
_IND_RE = re.compile(r"^\*(AC[0-3]|VD\d+|MD\d+)$", re.I)
_AC_RE = re.compile(r"^AC([0-3])$", re.I)
_TC_RE = re.compile(r"^([TC])(\d+)$", re.I)
_AIW_RE = re.compile(r"^AIW(\d+)$", re.I)


class ListingError(UserError):
    """An error at one line of an STL listing: ``detail`` (``line N: reason``) and the listing's
    name ``source`` (None: unnamed), kept apart so a caller can name the listing its own way."""

    def __init__(self, source: str | None, detail: str):
        super().__init__(f"{source}: {detail}" if source else detail)
        self.source, self.detail = source, detail

    def located(self, where: str, param: str | None = None) -> UserError:
        """The same error with the listing named ``where`` (e.g. the firmware file)."""
        return UserError(f"{where}: {self.detail}", param=param)


def err(lineno: int, msg: str) -> UserError:
    return ListingError("listing", f"line {lineno}: {msg}")


def to_signed(v: int, size: str) -> int:
    bits = 8 * SIZE_BYTES[size]
    v &= (1 << bits) - 1
    if size != "B" and v >> (bits - 1):
        v -= 1 << bits
    return v


def parse_constant(text: str, size: str, lineno: int):
    m = _CONST_RE.match(text)
    if not m:
        return None
    if m.group(1) is not None:
        v = int(m.group(1))
        lo, hi = {"B": (0, 255), "W": (-32768, 32767), "D": (-2**31, 2**31 - 1)}[size]
    else:
        v = int(m.group(2) or m.group(3), 16 if m.group(2) else 2)
        lo, hi = 0, (1 << (8 * SIZE_BYTES[size])) - 1
    if not lo <= v <= hi:
        raise err(lineno, f"constant {text} out of range for a {size} operand ({lo}..{hi})")
    return to_signed(v, size)


def _area(c, name: str, lineno: int, offset: int, nbytes: int):
    name = name.upper()
    if offset + nbytes > AREA_SIZES[name]:
        raise err(lineno, f"address {name}{offset} beyond the {name} area "
                          f"(0..{AREA_SIZES[name] - 1})")
    return c.mem[name]


def bit_accessors(c, text: str, lineno: int, immediate: bool = False):
    """(get, set) of a bit operand; ``immediate`` reaches the physical I/O point."""
    tc = timer_counter(text)
    if tc and not immediate:
        n = tc[1]
        if n > 255:
            raise err(lineno, f"{text}: no such {'timer' if tc[0] == 'T' else 'counter'}")
        if tc[0] == "T":
            tm = c.timers[n]
            return (lambda: tm.bit(c)), None
        cnt = c.counters[n]
        return (lambda: cnt.bit), None
    decoded = bit_address(text)
    if decoded is None:
        raise err(lineno, f"{text!r} is not a bit address")
    area, byte, bit = decoded
    mem = _area(c, area, lineno, byte, 1)
    mask = 1 << bit
    if immediate:
        if area == "I":
            phys = c.mem["PI"]
            sync = c.sync_inputs

            def get_i():
                sync()
                return (phys[byte] & mask) != 0
            return get_i, None
        if area == "Q":
            def set_q(v):
                c.write_q_immediate(byte, mask, v)
            return (lambda: (mem[byte] & mask) != 0), set_q
        raise err(lineno, f"{text}: immediate access is only for I and Q points")
    if area == "SM" and byte == 0 and bit in (4, 5):
        period = 60_000_000_000 if bit == 4 else 1_000_000_000  # SM0.4 1 min, SM0.5 1 s clock

        def get_clock():
            c.timevar = True
            return (c.t % period) >= period // 2
        return get_clock, None

    def get():
        return (mem[byte] & mask) != 0

    def set_(v):
        old = mem[byte]
        new = (old | mask) if v else (old & ~mask)
        if new != old:
            mem[byte] = new
            c.dirty += 1
    return get, set_


def bit_address(text: str, lineno: int = 0):
    """(area, byte, bit) of a plain bit address (for S/R ranges), or None.

    The one operand decoder for bits: the accessors below and the inlining code generator
    (:mod:`.codegen`) both read operands through these ``*_address`` functions."""
    m = _BIT_RE.match(text)
    if not m:
        return None
    return m.group(1).upper(), int(m.group(2)), int(m.group(3))


def sized_address(text: str):
    """(area, size, byte) of a plain sized operand (IB0, VW100, SMD22, ...), or None."""
    m = _SIZED_RE.match(text)
    if not m:
        return None
    return m.group(1).upper(), m.group(2).upper(), int(m.group(3))


def ac_register(text: str):
    """The accumulator number of ``AC0``..``AC3``, or None."""
    m = _AC_RE.match(text)
    return int(m.group(1)) if m else None


def address_of(text: str):
    """(area, byte offset) of an address constant ``&VB100``, or None."""
    m = _ADDR_OF_RE.match(text)
    return (m.group(1).upper(), int(m.group(2))) if m else None


def indirect_source(text: str):
    """The pointer operand of an indirect address ``*AC1`` / ``*VD8`` / ``*MD4`` (its text), or None."""
    m = _IND_RE.match(text)
    return m.group(1) if m else None


def analog_input(text: str):
    """The byte offset of an analog input word ``AIW4`` (in the AI area), or None."""
    m = _AIW_RE.match(text)
    return int(m.group(1)) if m else None


def timer_counter(text: str):
    """(``"T"`` or ``"C"``, number) of a timer/counter operand ``T37`` / ``C5``, or None."""
    m = _TC_RE.match(text)
    return (m.group(1).upper(), int(m.group(2))) if m else None


def _mem_get(mem, a: int, size: str):
    if size == "B":
        return lambda: mem[a]
    if size == "W":
        def gw():
            v = (mem[a] << 8) | mem[a + 1]
            return v - 0x10000 if v & 0x8000 else v
        return gw

    def gd():
        v = (mem[a] << 24) | (mem[a + 1] << 16) | (mem[a + 2] << 8) | mem[a + 3]
        return v - 0x100000000 if v & 0x80000000 else v
    return gd


def _mem_set(c, mem, a: int, size: str):
    n = SIZE_BYTES[size]
    if n == 1:
        def sb(v):
            v &= 0xFF
            if mem[a] != v:
                mem[a] = v
                c.dirty += 1
        return sb
    if n == 2:
        def sw(v):
            hi, lo = (v >> 8) & 0xFF, v & 0xFF
            if mem[a] != hi or mem[a + 1] != lo:
                mem[a] = hi
                mem[a + 1] = lo
                c.dirty += 1
        return sw

    def sd(v):
        b = (v & 0xFFFFFFFF).to_bytes(4, "big")
        if mem[a:a + 4] != b:
            mem[a:a + 4] = b
            c.dirty += 1
    return sd


def value_accessors(c, text: str, size: str, lineno: int, write: bool = False):
    """(get, set) of a byte/word/double-word operand; set is None for read-only operands."""
    t = text.strip()
    const = parse_constant(t, size, lineno)
    if const is not None:
        if write:
            raise err(lineno, f"{t}: a constant cannot be an output")
        return (lambda: const), None
    decoded = address_of(t)
    if decoded:
        if size != "D":
            raise err(lineno, f"{t}: an address (&) is a double word")
        area, off = decoded
        _area(c, area, lineno, off, 1)
        ptr = (AREA_CODES[area] << 24) | off
        if write:
            raise err(lineno, f"{t}: an address cannot be an output")
        return (lambda: ptr), None
    i = ac_register(t)
    if i is not None:
        ac = c.ac
        bits = 8 * SIZE_BYTES[size]
        mask = (1 << bits) - 1

        def get_ac():
            return to_signed(ac[i], size) if size != "D" else ac[i]

        def set_ac(v):
            # Writing a byte/word to an AC changes only its low byte/word (System Manual).
            new = to_signed((ac[i] & ~mask) | (v & mask), "D")
            if new != ac[i]:
                ac[i] = new
                c.dirty += 1
        return get_ac, set_ac
    inner = indirect_source(t)
    if inner:
        src, _ = value_accessors(c, inner, "D", lineno)
        n = SIZE_BYTES[size]

        def resolve():
            p = src()
            area = CODE_AREAS.get((p >> 24) & 0xFF)
            off = p & 0xFFFFFF
            if area is None or off + n > AREA_SIZES[area]:
                raise err(lineno, f"{t}: pointer {p & 0xFFFFFFFF:#010x} points outside memory")
            return c.mem[area], off

        def get_ind():
            mem, off = resolve()
            return _mem_get(mem, off, size)()

        def set_ind(v):
            mem, off = resolve()
            _mem_set(c, mem, off, size)(v)
        return get_ind, set_ind
    off = analog_input(t)
    if off is not None:
        if size != "W":
            raise err(lineno, f"{t} is an analog input word, this operand must be a "
                              f"{dict(B='byte', W='word', D='double word')[size]}")
        if off % 2 or off + 2 > AI_BYTES:
            raise err(lineno, f"{t}: analog inputs are AIW0, AIW2, ... AIW{AI_BYTES - 2}")
        if write:
            raise err(lineno, f"{t}: an analog input cannot be an output")
        ai = c.mem["AI"]
        sync = c.sync_inputs
        get_w = _mem_get(ai, off, "W")

        def get_ai():
            sync()                      # read from the module now, as the instruction executes
            return get_w()
        return get_ai, None
    tc = timer_counter(t)
    if tc:
        n = tc[1]
        if size != "W" or n > 255:
            raise err(lineno, f"{t}: a timer/counter current value is a word (T0..T255, C0..C255)")
        if tc[0] == "T":
            tm = c.timers[n]
            return (lambda: tm.value(c)), (lambda v: tm.set_value(c, v))
        cnt = c.counters[n]

        def set_cnt(v):
            cnt.set_value(c, v)
        return (lambda: cnt.value), set_cnt
    m = _SIZED_RE.match(t)
    if m:
        area, sz, off = m.group(1).upper(), m.group(2).upper(), int(m.group(3))
        if sz != size:
            raise err(lineno, f"{t} is a {dict(B='byte', W='word', D='double word')[sz]}, this "
                              f"operand must be a {dict(B='byte', W='word', D='double word')[size]}")
        mem = _area(c, area, lineno, off, SIZE_BYTES[size])
        return _mem_get(mem, off, size), (_mem_set(c, mem, off, size) if write else None)
    raise err(lineno, f"{t!r} is not a valid {dict(B='byte', W='word', D='double word')[size]} operand")
