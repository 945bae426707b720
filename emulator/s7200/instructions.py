"""The S7-200 instruction subset, one small compile function per instruction.

Each function takes the CPU ``c``, the parsed statement and the block's label map and returns a
Python callable executed by :mod:`.cpu`. A callable returns ``None`` (next instruction), a
statement index (a jump) or :data:`RETURN` (leave the block). The logic stack is the integer
``c.s``: bit 0 is the top, nine levels (System Manual: the S7-200 logic stack is 9 bits deep).
Box instructions execute when the top of stack is 1 and leave ENO there (0 on an error such as
an overflow or a division by zero, which also set SM1.1 / SM1.3).

Supported (the documented subset; everything the shapegen templates emit and more):

- bit logic: LD LDN A AN O ON, immediate LDI LDNI AI ANI OI ONI, NOT, ALD OLD LPS LRD LPP LDS,
  EU ED, = =I S R SI RI (R on timers/counters), AENO, NOP;
- compare: LDB= AB= OB= (and <>, <, <=, >, >=) for bytes (unsigned), words (LDW.., INT) and
  double words (LDD.., DINT);
- move / convert: MOVB MOVW MOVD, ITD DTI BTI ITB, SWAP;
- integer math: +I -I *I /I +D -D *D /D, MUL DIV, INCB INCW INCD DECB DECW DECD, NEGI NEGD;
- word logic: ANDB ANDW ANDD ORB ORW ORD XORB XORW XORD INVB INVW INVD;
- timers and counters: TON TONR TOF, CTU CTD;
- program control: JMP LBL (forward and backward), CALL CRET RET END MEND; interrupts ATCH DTCH
  (timed interrupt events 10 and 11) ENI DISI RETI CRETI.

Size (≈ 800 lines): one small function per STL instruction (awlsim's layout), about a hundred of
them; each is a few lines and reads alone.
"""

from __future__ import annotations

from emulator.s7200.memory import (AREA_SIZES, bit_accessors, bit_address, err, to_signed, value_accessors)

RETURN = -1
STACK_MASK = 0x1FF
REGISTRY: dict = {}

#: Mnemonics of the S7-200 instruction set (System Manual, STL) that this interpreter does NOT
#: implement: a listing using one gets "unsupported instruction", not "syntax error".
KNOWN_UNSUPPORTED = {
    "LDR=", "LDR<>", "LDR<", "LDR<=", "LDR>", "LDR>=", "AR=", "AR<>", "AR<", "AR<=", "AR>", "AR>=",
    "OR=", "OR<>", "OR<", "OR<=", "OR>", "OR>=", "LDS=", "AS=", "OS=", "LDS<>", "AS<>", "OS<>",
    "+R", "-R", "*R", "/R", "SQRT", "LN", "EXP", "SIN", "COS", "TAN", "PID", "MOVR", "BMB", "BMW",
    "BMD", "BIR", "BIW", "SLB", "SRB", "SLW", "SRW", "SLD", "SRD", "RLB", "RRB", "RLW", "RRW", "RLD",
    "RRD", "SHRB", "ATT", "FIFO", "LIFO", "FND=", "FND<>", "FND<", "FND>", "FILL", "ATH", "HTA",
    "ITA", "DTA", "RTA", "DECO", "ENCO", "SEG", "BCDI", "IBCD", "DTR", "ROUND", "TRUNC", "HDEF",
    "HSC", "PLS", "XMT", "RCV", "NETR", "NETW", "GPA", "SPA", "TODR", "TODW", "STOP", "WDR", "LSCR",
    "SCRT", "SCRE", "CSCRE", "CEVNT", "BITIM", "CITIM", "TODRX", "TODWX", "SCAT", "STRLEN",
    "STRCPY", "SSCPY", "STRCAT", "STRFND", "CFND", "ITS", "DTS", "RTS", "STI", "STD", "STR", "CTUD",
    "FOR", "NEXT",
}


def op(*names):
    def deco(fn):
        for n in names:
            REGISTRY[n] = fn
        return fn
    return deco


def _nops(st, n):
    if len(st.operands) != n:
        raise err(st.line, f"{st.mnemonic} takes {n} operand(s), got {len(st.operands)}")


def _count(st, text):
    try:
        n = int(text)
    except ValueError:
        raise err(st.line, f"{st.mnemonic}: {text!r} is not a count") from None
    if not 1 <= n <= 255:
        raise err(st.line, f"{st.mnemonic}: count {n} outside 1..255")
    return n


# ---- bit logic -------------------------------------------------------------------------------
def _bit_get(c, st, immediate=False):
    _nops(st, 1)
    get, _ = bit_accessors(c, st.operands[0], st.line, immediate)
    return get


@op("LD", "LDI")
def _ld(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "LDI")

    def ld():
        c.s = ((c.s << 1) | g()) & STACK_MASK
    return ld


@op("LDN", "LDNI")
def _ldn(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "LDNI")

    def ldn():
        c.s = ((c.s << 1) | (not g())) & STACK_MASK
    return ldn


@op("A", "AI")
def _a(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "AI")

    def a():
        if not g():
            c.s &= ~1
    return a


@op("AN", "ANI")
def _an(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "ANI")

    def an():
        if g():
            c.s &= ~1
    return an


@op("O", "OI")
def _o(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "OI")

    def o():
        if g():
            c.s |= 1
    return o


@op("ON", "ONI")
def _on(c, st, labels):
    g = _bit_get(c, st, st.mnemonic == "ONI")

    def on():
        if not g():
            c.s |= 1
    return on


@op("NOT")
def _not(c, st, labels):
    _nops(st, 0)

    def not_():
        c.s ^= 1
    return not_


@op("ALD")
def _ald(c, st, labels):
    _nops(st, 0)

    def ald():
        s = c.s
        c.s = (s >> 1) & ~1 | ((s >> 1) & s & 1)
    return ald


@op("OLD")
def _old(c, st, labels):
    _nops(st, 0)

    def old():
        s = c.s
        c.s = (s >> 1) | (s & 1)
    return old


@op("LPS")
def _lps(c, st, labels):
    _nops(st, 0)

    def lps():
        c.s = ((c.s << 1) | (c.s & 1)) & STACK_MASK
    return lps


@op("LRD")
def _lrd(c, st, labels):
    _nops(st, 0)

    def lrd():
        c.s = (c.s & ~1) | ((c.s >> 1) & 1)
    return lrd


@op("LPP")
def _lpp(c, st, labels):
    _nops(st, 0)

    def lpp():
        c.s >>= 1
    return lpp


@op("LDS")
def _lds(c, st, labels):
    _nops(st, 1)
    n = int(st.operands[0])
    if not 1 <= n <= 8:
        raise err(st.line, "LDS: stack level 1..8")

    def lds():
        c.s = ((c.s << 1) | ((c.s >> (n - 1)) & 1)) & STACK_MASK
    return lds


def _edge(c, st, rising):
    _nops(st, 0)
    key = st.line
    c.edge_mem[key] = 0

    def edge():
        top = c.s & 1
        prev = c.edge_mem[key]
        if top != prev:
            c.edge_mem[key] = top
            c.dirty += 1
        hit = (top and not prev) if rising else (prev and not top)
        c.s = (c.s & ~1) | (1 if hit else 0)
    return edge


@op("EU")
def _eu(c, st, labels):
    return _edge(c, st, True)


@op("ED")
def _ed(c, st, labels):
    return _edge(c, st, False)


@op("AENO", "NOP")
def _noop(c, st, labels):
    # AENO has no operand; NOP N takes the repeat count N (0..255), which changes nothing
    if st.mnemonic == "AENO":
        _nops(st, 0)
    elif len(st.operands) > 1:
        raise err(st.line, f"NOP takes at most 1 operand, got {len(st.operands)}")

    def nop():
        return None
    return nop


@op("=", "=I")
def _assign(c, st, labels):
    _nops(st, 1)
    imm = st.mnemonic == "=I"
    if imm and not st.operands[0].upper().startswith("Q"):
        raise err(st.line, "=I writes a Q point")
    get, set_ = bit_accessors(c, st.operands[0], st.line, imm)
    if set_ is None:
        raise err(st.line, f"= : {st.operands[0]} cannot be written")
    if imm:
        _, img_set = bit_accessors(c, st.operands[0], st.line)

        def assign_i():
            v = c.s & 1
            img_set(v)
            set_(v)
        return assign_i

    def assign():
        set_(c.s & 1)
    return assign


def _set_reset(c, st, value, immediate):
    _nops(st, 2)
    n = _count(st, st.operands[1])
    target = st.operands[0].upper()
    if target[0] in "TC" and target[1:].isdigit() and not immediate:
        if value:
            raise err(st.line, "S on a timer/counter is not an S7-200 instruction")
        first = int(target[1:])
        objs = (c.timers if target[0] == "T" else c.counters)[first:first + n]

        def reset_tc():
            if c.s & 1:
                for o in objs:
                    o.reset(c)
        return reset_tc
    addr = bit_address(st.operands[0], st.line)
    if addr is None:
        raise err(st.line, f"{st.mnemonic}: {st.operands[0]!r} is not a bit address")
    area, byte, bit = addr
    if immediate and area != "Q":
        raise err(st.line, f"{st.mnemonic} writes Q points")
    if (byte * 8 + bit + n) > AREA_SIZES[area] * 8:
        raise err(st.line, f"{st.mnemonic}: range beyond the {area} area")
    bits = [(i // 8, 1 << (i % 8)) for i in range(byte * 8 + bit, byte * 8 + bit + n)]
    mem = c.mem[area]

    def sr():
        if c.s & 1:
            for b, mask in bits:
                old = mem[b]
                new = (old | mask) if value else (old & ~mask)
                if new != old:
                    mem[b] = new
                    c.dirty += 1
                if immediate:
                    c.write_q_immediate(b, mask, value)
    return sr


@op("S")
def _s(c, st, labels):
    return _set_reset(c, st, True, False)


@op("R")
def _r(c, st, labels):
    return _set_reset(c, st, False, False)


@op("SI")
def _si(c, st, labels):
    return _set_reset(c, st, True, True)


@op("RI")
def _ri(c, st, labels):
    return _set_reset(c, st, False, True)


# ---- compare ---------------------------------------------------------------------------------
_RELATIONS = {"=": lambda a, b: a == b, "<>": lambda a, b: a != b, "<": lambda a, b: a < b,
              "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, ">=": lambda a, b: a >= b}


def _make_compare(kind, size, rel):
    def compile_cmp(c, st, labels):
        _nops(st, 2)
        g1, _ = value_accessors(c, st.operands[0], size, st.line)
        g2, _ = value_accessors(c, st.operands[1], size, st.line)
        f = _RELATIONS[rel]
        if kind == "LD":
            def cmp_ld():
                c.s = ((c.s << 1) | f(g1(), g2())) & STACK_MASK
            return cmp_ld
        if kind == "A":
            def cmp_a():
                if c.s & 1 and not f(g1(), g2()):
                    c.s &= ~1
            return cmp_a

        def cmp_o():
            if not c.s & 1 and f(g1(), g2()):
                c.s |= 1
        return cmp_o
    return compile_cmp


for _kind in ("LD", "A", "O"):
    for _size in "BWD":
        for _rel in _RELATIONS:
            REGISTRY[f"{_kind}{_size}{_rel}"] = _make_compare(_kind, _size, _rel)


# ---- box instructions ------------------------------------------------------------------------
def _sm1(c, result, size, overflow=False):
    """SM1.0 zero, SM1.1 overflow, SM1.2 negative."""
    sm = c.mem["SM"]
    v = (sm[1] & ~0x07) | (0x01 if result == 0 else 0) | (0x02 if overflow else 0) | \
        (0x04 if result < 0 else 0)
    if v != sm[1]:
        sm[1] = v
        c.dirty += 1


def _box_in_out(c, st, size_in, size_out):
    _nops(st, 2)
    g, _ = value_accessors(c, st.operands[0], size_in, st.line)
    g_out, s_out = value_accessors(c, st.operands[1], size_out, st.line, write=True)
    if s_out is None:
        raise err(st.line, f"{st.mnemonic}: {st.operands[1]} cannot be written")
    return g, g_out, s_out


def _make_move(size):
    def compile_mov(c, st, labels):
        g, _, s = _box_in_out(c, st, size, size)

        def mov():
            if c.s & 1:
                s(g())
        return mov
    return compile_mov


for _size in "BWD":
    REGISTRY[f"MOV{_size}"] = _make_move(_size)

_LIMITS = {"B": (0, 255), "W": (-32768, 32767), "D": (-2**31, 2**31 - 1)}


def _make_arith(size_in, size_out, fn, name):
    """IN1 op OUT -> OUT (STL form: ``+I IN1, OUT``)."""
    lo, hi = _LIMITS[size_out]

    def compile_arith(c, st, labels):
        g_in, g_out, s_out = _box_in_out(c, st, size_in, size_out)

        def arith():
            if c.s & 1:
                r = fn(g_out(), g_in())
                if r is None:                    # division by zero: SM1.3, ENO = 0
                    c.mem["SM"][1] |= 0x08
                    c.s &= ~1
                    return
                ovf = not lo <= r <= hi
                r = to_signed(r, size_out) if size_out != "B" else r & 0xFF
                s_out(r)
                _sm1(c, r, size_out, ovf)
                if ovf:
                    c.s &= ~1
        arith.__name__ = name
        return arith
    return compile_arith


def _div(a, b):
    if b == 0:
        return None
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b >= 0) else -q


def _div_rem(a, b):
    """DIV: 16/16 -> 32 with the remainder in the high word, the quotient in the low word."""
    if b == 0:
        return None
    q = _div(a, b)
    r = a - q * b
    return to_signed(((r & 0xFFFF) << 16) | (q & 0xFFFF), "D")


for _sym, _fn in (("+", lambda o, i: o + i), ("-", lambda o, i: o - i), ("*", lambda o, i: o * i),
                  ("/", _div)):
    REGISTRY[f"{_sym}I"] = _make_arith("W", "W", _fn, f"{_sym}I")
    REGISTRY[f"{_sym}D"] = _make_arith("D", "D", _fn, f"{_sym}D")


@op("MUL")
def _mul(c, st, labels):
    # MUL IN1, OUT: 16 x 16 -> 32 (OUT's low word holds the second factor)
    g_in, g_out, s_out = _box_in_out(c, st, "W", "D")

    def mul():
        if c.s & 1:
            r = to_signed(g_out(), "W") * g_in()
            s_out(r)
            _sm1(c, r, "D")
    return mul


@op("DIV")
def _divop(c, st, labels):
    g_in, g_out, s_out = _box_in_out(c, st, "W", "D")

    def div():
        if c.s & 1:
            r = _div_rem(to_signed(g_out(), "W"), g_in())
            if r is None:
                c.mem["SM"][1] |= 0x08
                c.s &= ~1
                return
            s_out(r)
    return div


def _make_incdec(size, delta):
    lo, hi = _LIMITS[size]

    def compile_incdec(c, st, labels):
        _nops(st, 1)
        g, s = value_accessors(c, st.operands[0], size, st.line, write=True)
        if s is None:
            raise err(st.line, f"{st.mnemonic}: {st.operands[0]} cannot be written")

        def incdec():
            if c.s & 1:
                r = g() + delta
                ovf = not lo <= r <= hi
                r = (r & 0xFF) if size == "B" else to_signed(r, size)
                s(r)
                _sm1(c, r, size, ovf)
                if ovf:
                    c.s &= ~1
        return incdec
    return compile_incdec


for _size in "BWD":
    REGISTRY[f"INC{_size}"] = _make_incdec(_size, +1)
    REGISTRY[f"DEC{_size}"] = _make_incdec(_size, -1)


def _make_neg(size):
    def compile_neg(c, st, labels):
        _nops(st, 1)
        g, s = value_accessors(c, st.operands[0], size, st.line, write=True)

        def neg():
            if c.s & 1:
                s(to_signed(-g(), size))
        return neg
    return compile_neg


REGISTRY["NEGI"] = _make_neg("W")
REGISTRY["NEGD"] = _make_neg("D")


def _make_logic(size, fn):
    mask = (1 << (8 * {"B": 1, "W": 2, "D": 4}[size])) - 1

    def compile_logic(c, st, labels):
        g_in, g_out, s_out = _box_in_out(c, st, size, size)

        def logic():
            if c.s & 1:
                r = fn(g_out() & mask, g_in() & mask)
                r = r if size == "B" else to_signed(r, size)
                s_out(r)
                _sm1(c, r, size)
        return logic
    return compile_logic


for _size, _suffix in (("B", "B"), ("W", "W"), ("D", "D")):
    REGISTRY[f"AND{_suffix}"] = _make_logic(_size, lambda a, b: a & b)
    REGISTRY[f"OR{_suffix}"] = _make_logic(_size, lambda a, b: a | b)
    REGISTRY[f"XOR{_suffix}"] = _make_logic(_size, lambda a, b: a ^ b)


def _make_inv(size):
    def compile_inv(c, st, labels):
        _nops(st, 1)
        g, s = value_accessors(c, st.operands[0], size, st.line, write=True)

        def inv():
            if c.s & 1:
                r = ~g()
                s(r & 0xFF if size == "B" else to_signed(r, size))
        return inv
    return compile_inv


for _size in "BWD":
    REGISTRY[f"INV{_size}"] = _make_inv(_size)


def _make_convert(size_in, size_out, check):
    lo, hi = _LIMITS[size_out]

    def compile_conv(c, st, labels):
        g, _, s = _box_in_out(c, st, size_in, size_out)

        def conv():
            if c.s & 1:
                v = g()
                if check and not lo <= v <= hi:
                    c.mem["SM"][1] |= 0x02
                    c.s &= ~1
                    return
                s(v)
        return conv
    return compile_conv


REGISTRY["ITD"] = _make_convert("W", "D", False)
REGISTRY["DTI"] = _make_convert("D", "W", True)
REGISTRY["BTI"] = _make_convert("B", "W", False)
REGISTRY["ITB"] = _make_convert("W", "B", True)


@op("SWAP")
def _swap(c, st, labels):
    _nops(st, 1)
    g, s = value_accessors(c, st.operands[0], "W", st.line, write=True)

    def swap():
        if c.s & 1:
            v = g() & 0xFFFF
            s(to_signed(((v & 0xFF) << 8) | (v >> 8), "W"))
    return swap


# ---- timers and counters ---------------------------------------------------------------------
def _make_timer(kind):
    def compile_timer(c, st, labels):
        _nops(st, 2)
        t = st.operands[0].upper()
        if not (t[0] == "T" and t[1:].isdigit() and int(t[1:]) <= 255):
            raise err(st.line, f"{kind}: {st.operands[0]!r} is not a timer")
        n = int(t[1:])
        tm = c.timers[n]
        if (kind == "TONR") != tm.retentive:
            raise err(st.line, f"{kind}: T{n} is a{' TONR' if tm.retentive else ' TON/TOF'} timer "
                               f"number (TONR: T0-T31, T64-T95; TON/TOF: T32-T63, T96-T255)")
        if tm.kind not in (None, kind):
            raise err(st.line, f"{kind}: T{n} is already used as {tm.kind}")
        tm.kind = kind
        c.timer_kinds_used.add(n)
        g_pt, _ = value_accessors(c, st.operands[1], "W", st.line)
        method = {"TON": tm.exec_ton, "TONR": tm.exec_tonr, "TOF": tm.exec_tof}[kind]

        def timer():
            method(c, bool(c.s & 1), g_pt())
        return timer
    return compile_timer


for _k in ("TON", "TONR", "TOF"):
    REGISTRY[_k] = _make_timer(_k)


def _counter(c, st, kind):
    _nops(st, 2)
    t = st.operands[0].upper()
    if not (t[0] == "C" and t[1:].isdigit() and int(t[1:]) <= 255):
        raise err(st.line, f"{kind}: {st.operands[0]!r} is not a counter")
    cnt = c.counters[int(t[1:])]
    g_pv, _ = value_accessors(c, st.operands[1], "W", st.line)
    return cnt, g_pv


@op("CTU")
def _ctu(c, st, labels):
    # stack: level 1 = CU, top = R
    cnt, g_pv = _counter(c, st, "CTU")

    def ctu():
        r, cu = c.s & 1, (c.s >> 1) & 1
        cnt.count_up(c, cu, r, g_pv())
        c.s >>= 1
    return ctu


@op("CTD")
def _ctd(c, st, labels):
    # stack: level 1 = CD, top = LD (load PV)
    cnt, g_pv = _counter(c, st, "CTD")

    def ctd():
        ld, cd = c.s & 1, (c.s >> 1) & 1
        cnt.count_down(c, cd, ld, g_pv())
        c.s >>= 1
    return ctd


# ---- program control -------------------------------------------------------------------------
@op("LBL")
def _lbl(c, st, labels):
    def lbl():
        return None
    return lbl


@op("JMP")
def _jmp(c, st, labels):
    _nops(st, 1)
    try:
        target = labels[int(st.operands[0])]
    except (ValueError, KeyError):
        raise err(st.line, f"JMP {st.operands[0]}: no LBL {st.operands[0]} in this block") from None

    def jmp():
        if c.s & 1:
            return target
        return None
    jmp.target = target
    return jmp


@op("CRET", "CRETI")
def _cret(c, st, labels):
    _nops(st, 0)

    def cret():
        if c.s & 1:
            return RETURN
        return None
    return cret


@op("RET", "RETI", "END", "MEND")
def _ret(c, st, labels):
    _nops(st, 0)
    conditional = st.mnemonic == "END"

    def ret():
        if not conditional or c.s & 1:
            return RETURN
        return None
    return ret


def _block_ref(st, text, prefix):
    t = text.upper()
    if t.startswith(prefix + "_") and t[len(prefix) + 1:].isdigit():
        return int(t[len(prefix) + 1:])
    if t.startswith(prefix) and t[len(prefix):].isdigit():
        return int(t[len(prefix):])
    raise err(st.line, f"{st.mnemonic}: {text!r} is not a {prefix}_n")


@op("CALL")
def _call(c, st, labels):
    if not st.operands:
        raise err(st.line, "CALL needs a subroutine")
    if st.operands[0].upper() in ("MBUS_INIT", "MBUS_SLAVE"):
        from emulator.s7200.modbus_lib import compile_call   # Micro/WIN's Modbus Slave library
        return compile_call(c, st)
    n = _block_ref(st, st.operands[0], "SBR")
    c.pending_calls.append((st.line, n))

    def call():
        if c.s & 1:
            saved = c.s
            c.s = 1         # the subroutine starts with the top of stack 1, the rest 0
            c.call_depth += 1
            if c.call_depth > 8:
                raise err(st.line, "CALL: subroutines nest at most 8 deep")
            c.run_block(c.sbr_code[n])
            c.call_depth -= 1
            c.s = saved
    return call


@op("ATCH")
def _atch(c, st, labels):
    _nops(st, 2)
    n = _block_ref(st, st.operands[0], "INT")
    try:
        event = int(st.operands[1])
    except ValueError:
        raise err(st.line, f"ATCH: {st.operands[1]!r} is not an event number") from None
    if event not in c.SUPPORTED_EVENTS:
        raise err(st.line, f"ATCH: event {event} is not supported (timed interrupts 10, 11)")
    c.pending_ints.append((st.line, n))

    def atch():
        if c.s & 1:
            c.attach(event, n)
    return atch


@op("DTCH")
def _dtch(c, st, labels):
    _nops(st, 1)
    event = int(st.operands[0])

    def dtch():
        if c.s & 1:
            c.detach(event)
    return dtch


@op("ENI")
def _eni(c, st, labels):
    _nops(st, 0)

    def eni():
        if c.s & 1:
            c.enable_interrupts(True)
            if c.instruction_ns == 0 and not c.in_interrupt:
                # the interrupts queued while disabled run now, as at the instruction boundary
                # after ENI (where the clock stands at this instant without an instruction
                # time; the compiled engine's straight-line code has no boundaries)
                c.service_interrupts(c.t)
    return eni


@op("DISI")
def _disi(c, st, labels):
    _nops(st, 0)

    def disi():
        if c.s & 1:
            c.enable_interrupts(False)
    return disi
