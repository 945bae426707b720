"""The parsed STL listing translated to C and run natively: the interpreter's semantics at C speed.

A Python interpreter of STL tops out near 10 M instructions/s, which makes a Monte Carlo of
S7-200 runs the slowest part of the demo. This module translates each block of a *parsed and
compiled* listing (:mod:`.parser`, the CPU of :mod:`.cpu` has already validated every operand
and reported every error with its line) into one C function — statement by statement, through
the operand decoder of :mod:`.memory` — and links it with ``native_runtime.h``, a transcription
of the CPU model (scan cycle, timed interrupts preempting at instruction boundaries, timers,
process images). The library comes from the content-keyed build cache, so a listing is compiled
once per machine. The whole scan loop runs in C; Python draws the scan times from the same
seeded generator as the interpreter and passes them in batches, so results are bit-identical.

The interpreter stays the reference and the fallback: :func:`program` returns None with the
reason for an instruction the translator does not know (a listing with newer instructions), no
host compiler, or a build failure; a run-time error in the native code (a pointer outside
memory, subroutines nested too deep) makes the caller re-run the interpreter, which reports it.
What the native engine does not keep is the interpreter's skipping of provably idle block
executions: it executes them, which changes nothing observable.

Size (≈ 600 lines): one emitter per instruction family sits beside the one runner that loads
the library and drives the scan loop; split apart, each half would need the other's layout of
the memory image and the edge slots.
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emulator.s7200.memory import (AI_BYTES, AREA_CODES, AREA_SIZES, SIZE_BYTES, ac_register,
                                   address_of, analog_input, bit_address, indirect_source,
                                   parse_constant, sized_address, timer_counter)

RUNTIME = Path(__file__).with_name("native_runtime.h")
_AREA_C = {"I": "c->I", "Q": "c->Q", "M": "c->M", "V": "c->V", "SM": "c->SM"}
_KIND = {None: 0, "TON": 1, "TONR": 2, "TOF": 3}
_REL = {"=": "==", "<>": "!=", "<": "<", "<=": "<=", ">": ">", ">=": ">="}
_LIMITS = {"B": (0, 255), "W": (-32768, 32767), "D": (-2**31, 2**31 - 1)}
_SIGNED = {"B": "({} & 0xFF)", "W": "s7_sw({})", "D": "s7_sd({})"}
_MASK = {"B": "0xFFLL", "W": "0xFFFFLL", "D": "0xFFFFFFFFLL"}
_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)
#: state vector of s7_state(): t, scans, interrupts run/lost, error, its line, s, ENI, events, AC
_STATE_LEN = 21
_AREAS_OUT = ("I", "Q", "M", "V", "SM", "PI", "PQ", "AI")
#: area of an analog input event (mask 0) in the runtime's packed byte field
_ANALOG_AREAS = {"AI": 1, "V": 2}


class Unsupported(Exception):
    """The translator has no C for a statement: the listing runs on the interpreter."""


class NativeRuntimeError(Exception):
    """The native run stopped on a run-time error; the interpreter re-runs and reports it."""


# ---- operands ---------------------------------------------------------------------------------
def _lit(v: int) -> str:
    return f"({int(v)}LL)"


def _mem(area: str, line: int) -> str:
    """The C array of a memory area (an area added to the interpreter later is not translated)."""
    if area not in _AREA_C:
        raise Unsupported(f"line {line}: memory area {area}")
    return _AREA_C[area]


def _read(text: str, size: str, line: int) -> str:
    """C expression (int64_t) of a readable byte/word/double-word operand."""
    const = parse_constant(text, size, line)
    if const is not None:
        return _lit(const)
    decoded = address_of(text)
    if decoded is not None:
        area, off = decoded
        return _lit((AREA_CODES[area] << 24) | off)
    i = ac_register(text)
    if i is not None:
        return {"B": f"((int64_t)c->ac[{i}] & 0xFF)", "W": f"s7_sw(c->ac[{i}])",
                "D": f"((int64_t)c->ac[{i}])"}[size]
    inner = indirect_source(text)
    if inner is not None:
        return f"s7_rind(c, {_read(inner, 'D', line)}, {SIZE_BYTES[size]}, {line})"
    tc = timer_counter(text)
    if tc is not None:
        return f"s7_tvalue(c, {tc[1]})" if tc[0] == "T" else f"c->cnt[{tc[1]}].value"
    off = analog_input(text)
    if off is not None:             # read from the module as the instruction executes
        return f"(s7_sync_inputs(c), s7_rw(c->AI, {off}))"
    sized = sized_address(text)
    if sized is not None:
        area, _, a = sized
        return f"s7_r{size.lower()}({_mem(area, line)}, {a})"
    raise Unsupported(f"line {line}: operand {text!r}")


def _write(text: str, size: str, line: int, expr: str) -> str:
    """C statement storing ``expr`` into a writable operand."""
    i = ac_register(text)
    if i is not None:
        return f"s7_wac(c, {i}, {expr}, {_MASK[size]});"
    inner = indirect_source(text)
    if inner is not None:
        return f"s7_wind(c, {_read(inner, 'D', line)}, {SIZE_BYTES[size]}, {line}, {expr});"
    tc = timer_counter(text)
    if tc is not None:
        return f"s7_tset(c, {tc[1]}, {expr});" if tc[0] == "T" else f"c->cnt[{tc[1]}].value = {expr};"
    sized = sized_address(text)
    if sized is not None:
        area, _, a = sized
        return f"s7_w{size.lower()}({_mem(area, line)}, {a}, {expr});"
    raise Unsupported(f"line {line}: operand {text!r} as an output")


def _bit_read(text: str, line: int, immediate: bool = False) -> str:
    tc = timer_counter(text)
    if tc is not None and not immediate:
        return f"s7_tbit(c, {tc[1]})" if tc[0] == "T" else f"c->cnt[{tc[1]}].bit"
    decoded = bit_address(text)
    if decoded is None:
        raise Unsupported(f"line {line}: bit operand {text!r}")
    area, byte, bit = decoded
    if immediate and area == "I":
        return f"(s7_sync_inputs(c), (c->PI[{byte}] >> {bit}) & 1)"
    if area == "SM" and byte == 0 and bit in (4, 5):
        return f"s7_clock(c, {60_000_000_000 if bit == 4 else 1_000_000_000}LL)"
    return f"(({_mem(area, line)}[{byte}] >> {bit}) & 1)"


def _bit_target(text: str, line: int):
    decoded = bit_address(text)
    if decoded is None:
        raise Unsupported(f"line {line}: bit output {text!r}")
    area, byte, bit = decoded
    return _mem(area, line), byte, 1 << bit


# ---- statements -------------------------------------------------------------------------------
class _Block:
    """One block's C function: statements in order, each followed by its instruction time."""

    def __init__(self, fname: str, block, edge_slots: dict):
        self.fname, self.block, self.edge_slots = fname, block, edge_slots
        self.targets = {int(st.operands[0]) for st in block.statements
                        if st.mnemonic == "JMP" and st.operands and st.operands[0].isdigit()}

    def source(self) -> list[str]:
        out = [f"static inline void {self.fname}(s7_t *c, int P)", "{", "    (void)P;"]
        for st in self.block.statements:
            out += ["    " + ln for ln in self.statement(st)]
        return out + ["}"]

    def statement(self, st) -> list[str]:
        mn, ops, line = st.mnemonic, st.operands, st.line
        step = "S7_STEP(c, P);"
        if mn == "LBL":
            n = int(ops[0])
            return ([f"L{n}:"] if n in self.targets else []) + [step]
        if mn == "JMP":
            return [f"{{ int j_ = (int)(c->s & 1u); {step} if (j_) goto L{int(ops[0])}; }}"]
        if mn in ("CRET", "CRETI", "END"):
            return [f"{{ int j_ = (int)(c->s & 1u); {step} if (j_) return; }}"]
        if mn in ("RET", "RETI", "MEND"):
            return [step, "return;"]
        return self.body(st, mn, ops, line) + [step]

    def body(self, st, mn, ops, line) -> list[str]:
        top = "(c->s & 1u)"
        if mn in ("LD", "LDI", "LDN", "LDNI", "A", "AI", "AN", "ANI", "O", "OI", "ON", "ONI"):
            imm = mn in ("LDI", "LDNI", "AI", "ANI", "OI", "ONI")
            b = _bit_read(ops[0], line, imm)
            base = mn[:-1] if imm else mn
            return [{"LD": f"c->s = ((c->s << 1) | (uint32_t)({b})) & S7_STACK_MASK;",
                     "LDN": f"c->s = ((c->s << 1) | (uint32_t)!({b})) & S7_STACK_MASK;",
                     "A": f"if (!({b})) c->s &= ~1u;",
                     "AN": f"if ({b}) c->s &= ~1u;",
                     "O": f"if ({b}) c->s |= 1u;",
                     "ON": f"if (!({b})) c->s |= 1u;"}[base]]
        simple = {"NOT": "c->s ^= 1u;",
                  "ALD": "c->s = ((c->s >> 1) & ~1u) | ((c->s >> 1) & c->s & 1u);",
                  "OLD": "c->s = (c->s >> 1) | (c->s & 1u);",
                  "LPS": "c->s = ((c->s << 1) | (c->s & 1u)) & S7_STACK_MASK;",
                  "LRD": "c->s = (c->s & ~1u) | ((c->s >> 1) & 1u);",
                  "LPP": "c->s >>= 1;",
                  "AENO": "", "NOP": ""}
        if mn in simple:
            return [simple[mn]] if simple[mn] else []
        if mn == "LDS":
            n = int(ops[0])
            return [f"c->s = ((c->s << 1) | ((c->s >> {n - 1}) & 1u)) & S7_STACK_MASK;"]
        if mn in ("EU", "ED"):
            k = self.edge_slots[line]
            hit = "(top_ && !prev_)" if mn == "EU" else "(prev_ && !top_)"
            return [f"{{ uint32_t top_ = c->s & 1u, prev_ = c->edge_mem[{k}]; "
                    f"c->edge_mem[{k}] = (uint8_t)top_; c->s = (c->s & ~1u) | (uint32_t){hit}; }}"]
        if mn == "=":
            mem, byte, mask = _bit_target(ops[0], line)
            return [f"s7_bit({mem}, {byte}, {mask}, (int){top});"]
        if mn == "=I":
            mem, byte, mask = _bit_target(ops[0], line)
            return [f"{{ int v_ = (int){top}; s7_bit({mem}, {byte}, {mask}, v_); "
                    f"s7_write_q_immediate(c, {byte}, {mask}, v_); }}"]
        if mn in ("S", "R", "SI", "RI"):
            return self.set_reset(mn, ops, line)
        cmp = self.compare(mn, ops, line)
        if cmp is not None:
            return cmp
        box = self.box(mn, ops, line)
        if box is not None:
            return [f"if {top} {{"] + ["    " + ln for ln in box] + ["}"]
        if mn in ("TON", "TONR", "TOF"):
            n = timer_counter(ops[0])[1]
            return [f"{{ int en_ = (int){top}; int64_t pt_ = {_read(ops[1], 'W', line)}; "
                    f"s7_{mn.lower()}(c, {n}, en_, pt_); }}"]
        if mn in ("CTU", "CTD"):
            n = timer_counter(ops[0])[1]
            return [f"{{ int a_ = (int){top}, b_ = (int)((c->s >> 1) & 1u); "
                    f"int64_t pv_ = {_read(ops[1], 'W', line)}; s7_{mn.lower()}(c, {n}, b_, a_, pv_); "
                    f"c->s >>= 1; }}"]
        if mn == "CALL":
            return self.call(st, ops, line)
        if mn == "ATCH":
            n = int(ops[0].upper().replace("INT_", "").replace("INT", ""))
            return [f"if {top} s7_attach(c, {int(ops[1])}, {n});"]
        if mn == "DTCH":
            return [f"if {top} s7_pop_event(c, {int(ops[0])});"]
        if mn == "ENI":
            # queued interrupts run at the boundary after ENI: S7_STEP's with an instruction
            # time, here without one (the interpreter's rule, ENI in instructions.py)
            return [f"if {top} {{ c->int_enabled = 1; if (!c->cost && P && c->nev && "
                    f"s7_next_event(c)->next_ns <= c->t) s7_service_interrupts(c, c->t); }}"]
        if mn == "DISI":
            return [f"if {top} c->int_enabled = 0;"]
        raise Unsupported(f"line {line}: instruction {mn}")

    def set_reset(self, mn, ops, line):
        n = int(ops[1])
        tc = timer_counter(ops[0])
        if tc is not None and mn == "R":
            first, last = tc[1], min(tc[1] + n, 256)
            fn = "s7_treset" if tc[0] == "T" else "s7_creset"
            return [f"if (c->s & 1u) {{ int i_; for (i_ = {first}; i_ < {last}; i_++) {fn}(c, i_); }}"]
        decoded = bit_address(ops[0])
        if decoded is None:
            raise Unsupported(f"line {line}: {mn} {ops[0]}")
        area, byte, bit = decoded
        value = 1 if mn in ("S", "SI") else 0
        first = byte * 8 + bit
        q = (f" s7_write_q_immediate(c, i_ >> 3, 1 << (i_ & 7), {value});"
             if mn in ("SI", "RI") else "")
        return [f"if (c->s & 1u) {{ int i_; for (i_ = {first}; i_ < {first + n}; i_++) {{ "
                f"s7_bit({_mem(area, line)}, i_ >> 3, 1 << (i_ & 7), {value});{q} }} }}"]

    def compare(self, mn, ops, line):
        for kind in ("LD", "A", "O"):
            rest = mn[len(kind):]
            if mn.startswith(kind) and len(rest) >= 2 and rest[0] in "BWD" and rest[1:] in _REL:
                size, rel = rest[0], _REL[rest[1:]]
                a, b = _read(ops[0], size, line), _read(ops[1], size, line)
                vals = f"int64_t a_ = {a}; int64_t b_ = {b};"
                if kind == "LD":
                    return [f"{{ {vals} c->s = ((c->s << 1) | (uint32_t)(a_ {rel} b_)) & S7_STACK_MASK; }}"]
                if kind == "A":
                    return [f"if (c->s & 1u) {{ {vals} if (!(a_ {rel} b_)) c->s &= ~1u; }}"]
                return [f"if (!(c->s & 1u)) {{ {vals} if (a_ {rel} b_) c->s |= 1u; }}"]
        return None

    def box(self, mn, ops, line):
        """Body of a box instruction (executed when the top of stack is 1), or None."""
        if mn in ("MOVB", "MOVW", "MOVD"):
            size = mn[3]
            return [f"int64_t v_ = {_read(ops[0], size, line)};", _write(ops[1], size, line, "v_")]
        arith = {"+I": ("W", "+"), "-I": ("W", "-"), "*I": ("W", "*"), "/I": ("W", "/"),
                 "+D": ("D", "+"), "-D": ("D", "-"), "*D": ("D", "*"), "/D": ("D", "/")}
        if mn in arith:
            size, op = arith[mn]
            lo, hi = _LIMITS[size]
            body = [f"int64_t o_ = {_read(ops[1], size, line)};",
                    f"int64_t i_ = {_read(ops[0], size, line)};"]
            store = [f"int ovf_ = !({lo}LL <= r_ && r_ <= {hi}LL);",
                     f"r_ = {_SIGNED[size].format('r_')};",
                     _write(ops[1], size, line, "r_"),
                     "s7_sm1(c, r_, ovf_);", "if (ovf_) c->s &= ~1u;"]
            if op == "/":
                return body + ["if (i_ == 0) { c->SM[1] |= 0x08; c->s &= ~1u; } else {",
                               "    int64_t r_ = s7_div(o_, i_);"] + ["    " + s for s in store] + ["}"]
            return body + [f"int64_t r_ = o_ {op} i_;"] + store
        if mn == "MUL":
            return [f"int64_t o_ = {_read(ops[1], 'D', line)};", f"int64_t i_ = {_read(ops[0], 'W', line)};",
                    "int64_t r_ = s7_sw(o_) * i_;", _write(ops[1], "D", line, "r_"), "s7_sm1(c, r_, 0);"]
        if mn == "DIV":
            return [f"int64_t o_ = s7_sw({_read(ops[1], 'D', line)});",
                    f"int64_t i_ = {_read(ops[0], 'W', line)};",
                    "if (i_ == 0) { c->SM[1] |= 0x08; c->s &= ~1u; } else {",
                    "    int64_t q_ = s7_div(o_, i_), m_ = o_ - q_ * i_;",
                    "    int64_t r_ = s7_sd(((m_ & 0xFFFF) << 16) | (q_ & 0xFFFF));",
                    "    " + _write(ops[1], "D", line, "r_"), "}"]
        if mn[:3] in ("INC", "DEC") and len(mn) == 4 and mn[3] in "BWD":
            size = mn[3]
            lo, hi = _LIMITS[size]
            return [f"int64_t r_ = {_read(ops[0], size, line)} {'+' if mn[:3] == 'INC' else '-'} 1;",
                    f"int ovf_ = !({lo}LL <= r_ && r_ <= {hi}LL);",
                    f"r_ = {_SIGNED[size].format('r_')};", _write(ops[0], size, line, "r_"),
                    "s7_sm1(c, r_, ovf_);", "if (ovf_) c->s &= ~1u;"]
        if mn in ("NEGI", "NEGD"):
            size = "W" if mn == "NEGI" else "D"
            return [f"int64_t v_ = {_SIGNED[size].format('-' + _read(ops[0], size, line))};",
                    _write(ops[0], size, line, "v_")]
        for word, op in (("AND", "&"), ("OR", "|"), ("XOR", "^")):
            if mn[:-1] == word and mn[-1] in "BWD":
                size = mn[-1]
                return [f"int64_t o_ = {_read(ops[1], size, line)} & {_MASK[size]};",
                        f"int64_t i_ = {_read(ops[0], size, line)} & {_MASK[size]};",
                        f"int64_t r_ = o_ {op} i_;",
                        *(["r_ = " + _SIGNED[size].format("r_") + ";"] if size != "B" else []),
                        _write(ops[1], size, line, "r_"), "s7_sm1(c, r_, 0);"]
        if mn in ("INVB", "INVW", "INVD"):
            size = mn[3]
            return [f"int64_t v_ = ~{_read(ops[0], size, line)};",
                    f"v_ = {_SIGNED[size].format('v_')};", _write(ops[0], size, line, "v_")]
        conv = {"ITD": ("W", "D", False), "DTI": ("D", "W", True), "BTI": ("B", "W", False),
                "ITB": ("W", "B", True)}
        if mn in conv:
            si, so, check = conv[mn]
            lo, hi = _LIMITS[so]
            v = [f"int64_t v_ = {_read(ops[0], si, line)};"]
            if check:
                return v + [f"if (!({lo}LL <= v_ && v_ <= {hi}LL)) {{ c->SM[1] |= 0x02; c->s &= ~1u; }}",
                            f"else {{ {_write(ops[1], so, line, 'v_')} }}"]
            return v + [_write(ops[1], so, line, "v_")]
        if mn == "SWAP":
            return [f"int64_t v_ = {_read(ops[0], 'W', line)} & 0xFFFF;",
                    "v_ = s7_sw(((v_ & 0xFF) << 8) | (v_ >> 8));", _write(ops[0], "W", line, "v_")]
        return None

    def call(self, st, ops, line):
        name = ops[0].upper()
        if name == "MBUS_INIT":
            return self.mbus_init(ops, line)
        if name == "MBUS_SLAVE":
            # No Modbus traffic reaches a run_listing() CPU: the library answers nothing, Done = 0.
            mem, byte, mask = _bit_target(ops[1], line)
            return [f"if (c->s & 1u) s7_bit({mem}, {byte}, {mask}, 0);"]
        n = int(name.replace("SBR_", "").replace("SBR", ""))
        return ["if (c->s & 1u) {", "    uint32_t saved_ = c->s;", "    c->s = 1u;",
                f"    if (++c->call_depth > 8) s7_fail(c, S7_ERR_CALL_DEPTH, {line});",
                f"    blk_sbr{n}(c, !c->in_interrupt);", "    c->call_depth--;", "    c->s = saved_;", "}"]

    def mbus_init(self, ops, line):
        sizes = ("B", "B", "D", "B", "W", "W", "W", "W", "D")
        names = ("mode", "addr", "baud", "parity", "delay", "maxiq", "maxai", "maxhold", "hold")
        vals = [f"int64_t {n}_ = {_read(t, s, line)};" for n, t, s in zip(names, ops[1:10], sizes)]
        bauds = " && ".join(f"baud_ != {b}" for b in _BAUDS)
        mem, byte, mask = _bit_target(ops[10], line)
        return (["if (c->s & 1u) {"] + ["    " + v for v in vals] + [
            "    int64_t code_ = 0;",
            "    if ((mode_ != 0 && mode_ != 1) || delay_ < 0 || maxiq_ < 0 || maxiq_ > 128 "
            "|| maxai_ < 0 || maxai_ > 32 || maxhold_ < 0) code_ = 4;",
            f"    if (({bauds}) || parity_ < 0 || parity_ > 2) code_ = 2;",
            "    if (addr_ < 1 || addr_ > 247) code_ = 3;",
            f"    if (((hold_ >> 24) & 0xFF) != 0x08 || (hold_ & 0xFFFFFF) + 2 * maxhold_ > "
            f"{AREA_SIZES['V']}) code_ = 1;",
            f"    s7_bit({mem}, {byte}, {mask}, 1);",
            "    " + _write(ops[11], "B", line, "code_"), "}"])


def translate(listing) -> str:
    """C source of a parsed (and by :class:`~emulator.s7200.cpu.CPU` validated) listing."""
    edge_slots = {}
    for b in listing.blocks:
        for st in b.statements:
            if st.mnemonic in ("EU", "ED"):
                edge_slots[st.line] = len(edge_slots)
    blocks = []
    for b in listing.blocks:
        fname = {"OB": "blk_ob", "SBR": "blk_sbr", "INT": "blk_int"}[b.kind] + str(b.number)
        blocks.append(_Block(fname, b, edge_slots))
    ints = [b.number for b in listing.blocks if b.kind == "INT"]
    out = [f"/* generated by emulator/s7200/native.py from a parsed STL listing */",
           f"#define S7_EDGE_SLOTS {len(edge_slots)}", '#include "native_runtime.h"', ""]
    blocks = [blk for blk in blocks if blk.block.kind != "OB" or blk.block.number == 1]
    out += [f"static inline void {blk.fname}(s7_t *c, int P);" for blk in blocks]
    for blk in blocks:
        out += [""] + blk.source()
    out += ["", "static inline void s7_ob1(s7_t *c) { blk_ob1(c, 1); }", "",
            "static inline void s7_int(s7_t *c, int n)", "{", "    switch (n) {"]
    out += [f"    case {n}: blk_int{n}(c, 0); break;" for n in ints]
    out += ["    default: (void)c; break;", "    }", "}", ""]
    return "\n".join(out)


# ---- build and load ---------------------------------------------------------------------------
def _declare(lib):
    P, i64, i32 = ctypes.POINTER, ctypes.c_int64, ctypes.c_int32
    lib.s7_sizeof.restype = i64
    lib.s7_new.restype = ctypes.c_void_p
    lib.s7_new.argtypes = [i64, P(i32), P(i32), i32]
    lib.s7_free.argtypes = [ctypes.c_void_p]
    lib.s7_free.restype = None
    lib.s7_inputs.argtypes = [ctypes.c_void_p, i64, P(i64), P(i32), P(i32), P(i32)]
    lib.s7_inputs.restype = None
    lib.s7_watch.argtypes = [ctypes.c_void_p, i32, i32]
    lib.s7_watch.restype = None
    lib.s7_run.argtypes = [ctypes.c_void_p, P(i64), i64, i64]
    lib.s7_run.restype = i64
    for fn in ("s7_state", "s7_timers", "s7_counters"):
        getattr(lib, fn).argtypes = [ctypes.c_void_p, P(i64)]
        getattr(lib, fn).restype = None
    lib.s7_area.argtypes = [ctypes.c_void_p, i32]
    lib.s7_area.restype = ctypes.c_void_p
    lib.s7_edges.argtypes = [ctypes.c_void_p, P(i64)]
    lib.s7_edges.restype = ctypes.c_void_p
    return lib


_LIBS: dict = {}


def build(source: str) -> ctypes.CDLL:
    """The translated listing as a loaded library (build cache; one load per process)."""
    from shapegen.errors import UserError
    from shapegen.firmware.build import cache as buildcache
    from shapegen.firmware.build.host import HOST_CC, STRICT_FLAGS, run_host_cc
    digest = hashlib.sha256(source.encode()).hexdigest()
    if digest in _LIBS:
        return _LIBS[digest]
    # -O1: within 30 % of -O2's speed at half its compile time (a listing compiles once per
    # machine, but every fresh cache - CI, a new user - pays it). -Og halves the compile again
    # (0.3 s instead of 0.7 s for the Table 4 listing) but runs 1.4-2x slower, and with 1 us per
    # instruction that is 926x real time, below issue 11's 1000x (bench_s7200.py): the run is
    # what every Monte Carlo repeats, the compile is once per listing.
    flags = [*STRICT_FLAGS, "-O1", "-fPIC", "-shared"]

    def run_cc(work: Path, out: Path) -> None:
        proc = run_host_cc([*flags, "listing.c", "-o", str(out)], cwd=work)
        if proc.returncode != 0:
            first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip())
            raise UserError(f"the translated listing does not compile: {first.strip()}")

    inputs = {"listing.c": source.encode(), "native_runtime.h": RUNTIME.read_bytes()}
    so = buildcache.get_or_build("s7-native", inputs, flags, run_cc, tools=[HOST_CC], suffix=".s7.so")
    lib = _declare(ctypes.CDLL(str(so)))
    _LIBS[digest] = lib
    return lib


@dataclass
class Program:
    """A listing translated and loaded: start runs on it with :meth:`start`."""

    lib: ctypes.CDLL
    timer_kinds: np.ndarray        # int32[256]
    timers_10ms: np.ndarray        # int32[k]

    def start(self, instruction_ns: int, input_events, watch_outputs) -> "NativeCPU":
        return NativeCPU(self, instruction_ns, input_events, watch_outputs)


_PROGRAMS: dict = {}


def program(listing_text: str):
    """(Program or None, reason, parsed listing) for ``listing_text``, cached per process.

    Syntax and semantic errors of the listing are raised (UserError) as by the interpreter;
    None means the listing is fine but must run on the interpreter, for the reason given."""
    from shapegen.errors import UserError
    from emulator.s7200.cpu import CPU
    from emulator.s7200.parser import parse
    key = hashlib.sha256(listing_text.encode()).hexdigest()
    hit = _PROGRAMS.get(key)
    if hit is not None:
        return hit
    listing = parse(listing_text)
    cpu = CPU(listing)                      # every error of the listing, with its line
    result = (None, "", listing)
    try:
        source = translate(listing)
    except Unsupported as exc:
        result = (None, f"the translator does not support {exc}", listing)
    except Exception as exc:         # noqa: BLE001 - a translator bug must not cost the run
        result = (None, f"the translator failed ({type(exc).__name__}: {exc})", listing)
    else:
        if shutil.which(_host_cc()) is None:
            result = (None, f"no host compiler ({_host_cc()})", listing)
        else:
            try:
                lib = build(source)
            except UserError as exc:
                result = (None, str(exc), listing)
            else:
                kinds = np.array([_KIND[tm.kind] for tm in cpu.timers], dtype=np.int32)
                t10 = np.array([tm.number for tm in cpu._timers_10ms], dtype=np.int32)
                result = (Program(lib, kinds, t10), "", listing)
    _PROGRAMS[key] = result
    return result


def _host_cc() -> str:
    from shapegen.firmware.build.host import HOST_CC
    return HOST_CC


class NativeCPU:
    """One run's CPU state in C (the counterpart of :class:`~emulator.s7200.cpu.CPU`)."""

    def __init__(self, prog: Program, instruction_ns: int, input_events, watch_outputs):
        lib = self.lib = prog.lib
        P32 = ctypes.POINTER(ctypes.c_int32)
        t10 = prog.timers_10ms if prog.timers_10ms.size else np.zeros(1, np.int32)
        self._c = lib.s7_new(int(instruction_ns), prog.timer_kinds.ctypes.data_as(P32),
                             t10.ctypes.data_as(P32), int(prog.timers_10ms.size))
        if not self._c:
            raise MemoryError("s7_new")
        # the interpreter's events: (t_ns, byte, mask, level), or (t_ns, (area, offset), 0, value)
        # for an analog word
        ev = [(t_, (_ANALOG_AREAS[b[0]] << 16) | int(b[1]), 0, v) if m == 0 else (t_, b, m, v)
              for t_, b, m, v in input_events]
        t = np.array([e[0] for e in ev], dtype=np.int64)
        cols = [np.array([int(e[k]) for e in ev], dtype=np.int32) for k in (1, 2, 3)]
        lib.s7_inputs(self._c, len(ev), t.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
                      *(col.ctypes.data_as(P32) for col in cols))
        for byte, mask in watch_outputs:
            lib.s7_watch(self._c, int(byte), int(mask))
        self._state = np.zeros(_STATE_LEN, dtype=np.int64)

    def __del__(self):
        c, self._c = getattr(self, "_c", None), None
        if c:
            self.lib.s7_free(c)

    def run(self, draws, t_end_ns: int) -> int:
        """Scans with the drawn times (ns) until ``t_end_ns``; the number of draws used."""
        d = np.ascontiguousarray(draws, dtype=np.int64)
        used = self.lib.s7_run(self._c, d.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), d.size,
                               int(t_end_ns))
        if used < 0:
            st = self.state()
            raise NativeRuntimeError(f"run-time error {st[4]} at line {st[5]}")
        return int(used)

    def state(self) -> np.ndarray:
        self.lib.s7_state(self._c, self._state.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)))
        return self._state

    @property
    def t(self) -> int:
        return int(self.state()[0])

    def counts(self) -> tuple[int, int, int]:
        """(scans, interrupts run, interrupts lost)."""
        st = self.state()
        return int(st[1]), int(st[2]), int(st[3])

    @property
    def ac(self) -> list:
        return [int(v) for v in self.state()[9:13]]

    def memory(self) -> dict:
        """The memory areas as bytes (I Q M V SM, physical PI PQ, analog AI)."""
        out = {}
        for i, name in enumerate(_AREAS_OUT):
            size = AI_BYTES if name == "AI" else AREA_SIZES.get(name, 16)
            out[name] = ctypes.string_at(self.lib.s7_area(self._c, i), size)
        return out

    def timers(self) -> np.ndarray:
        """int64[256, 8]: running, val, pt, start_idx, bit, prev_en, last_ns, kind."""
        a = np.zeros((256, 8), dtype=np.int64)
        self.lib.s7_timers(self._c, a.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)))
        return a

    def counters(self) -> np.ndarray:
        """int64[256, 4]: value, bit, prev_up, prev_down."""
        a = np.zeros((256, 4), dtype=np.int64)
        self.lib.s7_counters(self._c, a.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)))
        return a

    def edges(self) -> list:
        """[(t_ns, byte, mask, level)] of the watched physical outputs, in time order."""
        n = ctypes.c_int64(0)
        ptr = self.lib.s7_edges(self._c, ctypes.byref(n))
        if not n.value:
            return []
        rec = np.dtype([("t", np.int64), ("byte", np.int32), ("mask", np.int32), ("level", np.int32),
                        ("pad", np.int32)])
        raw = np.frombuffer(ctypes.string_at(ptr, n.value * rec.itemsize), dtype=rec)
        return [(int(r["t"]), int(r["byte"]), int(r["mask"]), bool(r["level"])) for r in raw]
