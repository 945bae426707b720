"""The S7-200 CPU: compiled blocks, the scan cycle and timed interrupts.

Scan cycle (S7-200 System Manual, "How the S7-200 executes your control logic"): read the
inputs into the process image → execute the program (OB1 and what it calls) → process
communication requests → self-diagnostics → write the process-image outputs. The duration of a
scan is ``max(drawn scan time, program execution time)`` plus the time spent in interrupt
routines during it; the drawn part stands for communications and diagnostics.

Timed interrupts (events 10/11, periods SMB34/SMB35 = 1–255 ms captured at ATCH) fire on the
CPU's 1 ms time base and preempt OB1 at the next instruction boundary, or run in the
communications/diagnostics part of the scan; they are not nested, and a routine still
running when the next event is due delays it (a queue of 8 per event; further events are
lost and counted, as SM4.2 would flag). On entry the logic stack and AC0–AC3 are saved and
restored on exit.

Times are integer nanoseconds. Each executed instruction costs ``instruction_ns`` (0 = the
ideal CPU: with it the emulation reproduces the tick grid exactly).

Idle work is skipped only when provably unobservable: a block execution that changed nothing
(``dirty`` unchanged) and read nothing time-dependent (running timers, clock bits) is a fixed
point, so the next execution with the same memory and inputs is skipped — its time is still
charged.
"""

from __future__ import annotations

from emulator.s7200 import codegen
from emulator.s7200.instructions import REGISTRY, KNOWN_UNSUPPORTED, RETURN
from emulator.s7200.memory import AI_BYTES, AREA_SIZES, err
from emulator.s7200.timers import Counter, Timer

MS_NS = 1_000_000
INT_QUEUE_DEPTH = 8


class _Event:
    __slots__ = ("event", "int_no", "period_ns", "next_ns", "quiet_key", "quiet_count")

    def __init__(self, event, int_no, period_ns, next_ns):
        self.event, self.int_no, self.period_ns, self.next_ns = event, int_no, period_ns, next_ns
        self.quiet_key = None
        self.quiet_count = 0


class _Code(list):
    """A compiled block: the instruction callables, plus ``fast`` (see :func:`_straight_line`)."""
    fast = None


_FLOW = {"JMP", "CRET", "CRETI", "RET", "RETI", "END", "MEND"}


def _straight_line(code, statements, inline_env):
    """Generate one Python function per block: its basic blocks (split at every LBL) become
    branches of a dispatch loop, so that between jumps the instruction callables are called
    back to back without an interpreter loop. Same semantics as :meth:`CPU._exec`."""
    starts = sorted({0} | {i for i, st in enumerate(statements) if st.mnemonic == "LBL"})
    bb_of = {i: k for k, i in enumerate(starts)}
    lines = ["def run():", "    bb = 0", "    while True:"]
    for k, i0 in enumerate(starts):
        i1 = starts[k + 1] if k + 1 < len(starts) else len(code)
        lines.append(f"        {'if' if k == 0 else 'elif'} bb == {k}:")
        body = []
        for i in range(i0, i1):
            if statements[i].mnemonic == "LBL":
                continue
            if statements[i].mnemonic == "JMP" and statements[i].operands[0].isdigit():
                target = code[i].target if hasattr(code[i], "target") else None
                if target is not None:
                    body += ["if c.s & 1:", f"    bb = {bb_of[target]}", "    continue"]
                    continue
            src = codegen.inline(statements[i])
            if src is not None:
                body += src
            elif statements[i].mnemonic in _FLOW:
                body += [f"r = f{i}()", "if r is not None:",
                         f"    if r < 0:", "        return",
                         f"    bb = B[r]", "    continue"]
            else:
                body.append(f"f{i}()")
        if k + 1 < len(starts):
            body += [f"bb = {k + 1}", "continue"]
        else:
            body.append("return")
        lines += ["            " + b for b in body]
    if not code:
        lines = ["def run():", "    return"]
    env = dict(inline_env)
    env.update({f"f{i}": f for i, f in enumerate(code)})
    env["B"] = {i: bb_of[i] for i in starts}
    exec("\n".join(lines), env)          # noqa: S102 - our own generated code, no user text
    return env["run"]


class CPU:
    SUPPORTED_EVENTS = {10: 34, 11: 35}      # event -> SMB holding its period in ms

    def __init__(self, listing, instruction_ns: int = 0, input_events=(), watch_outputs=(),
                 engine: str = "compiled"):
        self.mem = {a: bytearray(n) for a, n in AREA_SIZES.items()}
        self.mem["AI"] = bytearray(AI_BYTES)
        self.mem["PI"] = bytearray(AREA_SIZES["I"])
        self.mem["PQ"] = bytearray(AREA_SIZES["Q"])
        self.ac = [0, 0, 0, 0]
        self.timers = [Timer(n) for n in range(256)]
        self.counters = [Counter() for _ in range(256)]
        self.s = 0
        self.t = 0
        self.dirty = 0
        self.timevar = False
        self.edge_mem = {}
        self.timer_kinds_used = set()
        self.pending_calls, self.pending_ints = [], []
        self.call_depth = 0
        self.scan_no = 0
        self.prev_scan_start = 0
        self.instruction_ns = int(instruction_ns)
        # "compiled": generated straight-line functions with inlined instructions (ideal CPU);
        # "reference": the instruction callables one by one (always used with an instruction time)
        self.compiled = engine == "compiled"
        self.executed = 0
        self.events: dict[int, _Event] = {}
        self.int_enabled = False
        self.int_changes = 0                # attach, detach, ENI/DISI: see _exec
        self.in_interrupt = False
        self.interrupts_run = 0
        self.interrupts_lost = 0
        self.scans = 0
        self.ob1_quiet_key = None
        self.ob1_quiet_count = 0
        # input events: sorted (t_ns, byte, mask, level); mask 0 = an analog word written
        # from outside the program: byte = ("AI" | "V", byte offset), level = its INT value
        self._ev = sorted(input_events, key=lambda e: e[0])   # stable: same-time order kept
        self._ev_i = 0
        self._ev_next = self._ev[0][0] if self._ev else None
        self.input_version = 0
        self.edges = []                     # (t_ns, byte, mask, level) of the physical outputs
        self._watch = {(b, m) for b, m in watch_outputs}
        self._compile(listing)
        self._timers_10ms = [self.timers[n] for n in sorted(self.timer_kinds_used)
                             if self.timers[n].res_ms == 10]

    # -- compilation -----------------------------------------------------------------------
    def _compile_block(self, block):
        labels = {}
        for i, st in enumerate(block.statements):
            if st.mnemonic == "LBL":
                if len(st.operands) != 1 or not st.operands[0].isdigit():
                    raise err(st.line, "LBL needs a label number 0..255")
                n = int(st.operands[0])
                if n in labels:
                    raise err(st.line, f"LBL {n} defined twice in {block.name}")
                labels[n] = i
        code = []
        for st in block.statements:
            fn = REGISTRY.get(st.mnemonic)
            if fn is None:
                if st.mnemonic in KNOWN_UNSUPPORTED:
                    raise err(st.line, f"unsupported instruction {st.mnemonic!r} (an S7-200 "
                                       f"instruction outside the emulator's subset)")
                raise err(st.line, f"unsupported instruction {st.mnemonic!r} (not an S7-200 "
                                   f"STL instruction)")
            if block.kind != "INT" and st.mnemonic in ("RETI", "CRETI"):
                raise err(st.line, f"{st.mnemonic} only in an interrupt routine")
            code.append(fn(self, st, labels))
        code = _Code(code)
        code.fast = _straight_line(code, block.statements, codegen.environment(self))
        return code

    def _compile(self, listing):
        self.ob1_code = self._compile_block(listing.block("OB", 1))
        self.sbr_code = {b.number: self._compile_block(b) for b in listing.blocks if b.kind == "SBR"}
        self.int_code = {b.number: self._compile_block(b) for b in listing.blocks if b.kind == "INT"}
        for line, n in self.pending_calls:
            if n not in self.sbr_code:
                raise err(line, f"CALL SBR_{n}: no such subroutine in the listing")
        for line, n in self.pending_ints:
            if n not in self.int_code:
                raise err(line, f"ATCH INT_{n}: no such interrupt routine in the listing")

    # -- inputs and outputs ------------------------------------------------------------------
    def sync_inputs(self) -> None:
        """Apply the input events up to now to the physical inputs."""
        nxt = self._ev_next
        if nxt is None or nxt > self.t:
            return
        pi = self.mem["PI"]
        ev, i = self._ev, self._ev_i
        while i < len(ev) and ev[i][0] <= self.t:
            _, byte, mask, level = ev[i]
            if mask == 0:               # an analog word: byte = (area, offset), level = INT value
                area, off = byte
                mem = self.mem[area]
                w = (level & 0xFFFF).to_bytes(2, "big")
                if mem[off:off + 2] != w:
                    mem[off:off + 2] = w
                    self.input_version += 1
                    self.dirty += 1
            else:
                new = (pi[byte] | mask) if level else (pi[byte] & ~mask)
                if new != pi[byte]:
                    pi[byte] = new
                    self.input_version += 1
            i += 1
        self._ev_i = i
        self._ev_next = ev[i][0] if i < len(ev) else None

    def write_q_immediate(self, byte: int, mask: int, level) -> None:
        pq = self.mem["PQ"]
        old = pq[byte]
        new = (old | mask) if level else (old & ~mask)
        if new != old:
            pq[byte] = new
            if (byte, mask) in self._watch:
                self.edges.append((self.t, byte, mask, bool(level)))

    def _write_outputs(self) -> None:
        q, pq = self.mem["Q"], self.mem["PQ"]
        if q == pq:
            return
        for byte in range(len(q)):
            diff = q[byte] ^ pq[byte]
            if diff:
                for bit in range(8):
                    mask = 1 << bit
                    if diff & mask and (byte, mask) in self._watch:
                        self.edges.append((self.t, byte, mask, bool(q[byte] & mask)))
        pq[:] = q

    # -- interrupts --------------------------------------------------------------------------
    def attach(self, event: int, int_no: int) -> None:
        period_ms = self.mem["SM"][self.SUPPORTED_EVENTS[event]]
        self.int_changes += 1
        if period_ms == 0:          # SMB34/35 = 0: the timed interrupt is not running
            self.events.pop(event, None)
            return
        # counted in ticks of the 1 ms time base from the attach
        first = (self.t // MS_NS + period_ms) * MS_NS
        self.events[event] = _Event(event, int_no, period_ms * MS_NS, first)
        self.dirty += 1

    def detach(self, event: int) -> None:
        if self.events.pop(event, None) is not None:
            self.dirty += 1
            self.int_changes += 1

    def enable_interrupts(self, on: bool) -> None:
        if self.int_enabled != on:
            self.int_enabled = on
            self.dirty += 1
            self.int_changes += 1

    def next_interrupt_ns(self):
        if not self.int_enabled or not self.events:
            return None
        return self._next_event().next_ns

    def _next_event(self) -> _Event:
        events = self.events
        if len(events) == 1:
            for ev in events.values():
                return ev
        return min(events.values(), key=lambda e: e.next_ns)

    def service_interrupts(self, until_ns: int) -> None:
        """Run every interrupt due at or before ``until_ns`` (and those they delay)."""
        if self.in_interrupt or not self.int_enabled:
            return
        events = self.events
        while events:
            ev = self._next_event()
            if ev.next_ns > until_ns or not self.int_enabled:
                return
            if ev.next_ns > self.t:
                self.t = ev.next_ns
            self._run_interrupt(ev)
            ev.next_ns += ev.period_ns
            late = (self.t - ev.next_ns) // ev.period_ns
            if late >= INT_QUEUE_DEPTH:
                lost = late - INT_QUEUE_DEPTH + 1
                ev.next_ns += lost * ev.period_ns
                self.interrupts_lost += lost
                self.mem["SM"][4] |= 0x04     # SM4.2: timed interrupt queue overflow
            until_ns = max(until_ns, self.t)

    def _run_interrupt(self, ev: _Event) -> None:
        self.in_interrupt = True
        self.interrupts_run += 1
        saved_s, saved_ac = self.s, self.ac[:]
        self.s = 0
        self.sync_inputs()
        key = (self.dirty, self.input_version)
        if ev.quiet_key == key and not self._inputs_change_within(self.t, ev.quiet_count):
            self.t += ev.quiet_count * self.instruction_ns
        else:
            # A preempted OB1's own bookkeeping survives the routine: its time-dependent reads
            # (timevar) and its instruction count (what a skipped OB1 is charged).
            d0, n0, preempted_timevar = self.dirty, self.executed, self.timevar
            self.timevar = False
            self._exec(self.int_code[ev.int_no], preempt=False)
            ev.quiet_key = (self.dirty, self.input_version) if (self.dirty == d0 and not self.timevar) else None
            ev.quiet_count = self.executed - n0
            self.executed = n0
            self.timevar = preempted_timevar or self.timevar
        self.s = saved_s
        if self.ac != saved_ac:
            self.ac[:] = saved_ac
        self.in_interrupt = False

    # -- execution ---------------------------------------------------------------------------
    def run_block(self, code) -> None:
        self._exec(code, preempt=not self.in_interrupt)

    def _exec(self, code, preempt: bool) -> None:
        pc, n = 0, len(code)
        cost = self.instruction_ns
        if cost == 0 and self.compiled:
            code.fast()
            return
        # The next interrupt's time, kept between instruction boundaries: it changes when an
        # instruction attaches, detaches or enables one (int_changes) and when interrupts run -
        # here, or inside a CALLed subroutine, which only moves it later: the kept value is then
        # early and costs one service_interrupts() that finds nothing due, never a missed one.
        seen, nxt = -1, None
        while pc < n:
            r = code[pc]()
            self.executed += 1
            if cost:
                self.t += cost
            if preempt and self.int_enabled and self.events:
                if self.int_changes != seen:
                    seen, nxt = self.int_changes, self.next_interrupt_ns()
                if nxt is not None and nxt <= self.t:
                    self.service_interrupts(self.t)
                    nxt = self.next_interrupt_ns()
            if r is None:
                pc += 1
            elif r == RETURN:
                return
            else:
                pc = r

    def scan(self, drawn_ns: int) -> None:
        """One scan cycle starting at ``self.t``."""
        self.service_interrupts(self.t)
        start = self.t
        self.scan_no += 1
        self.scans += 1
        self.sync_inputs()
        i_img, pi = self.mem["I"], self.mem["PI"]
        if i_img != pi:
            i_img[:] = pi
            self.dirty += 1
        for tm in self._timers_10ms:
            if tm.running:
                tm.scan_start(self)
        sm = self.mem["SM"]
        first = self.scans == 1
        sm[0] = 0x01 | (0x02 if first else 0)   # SM0.0 always on, SM0.1 first scan
        key = (self.dirty, self.input_version)
        if not first and self.ob1_quiet_key == key and not self.events_due_within(start) \
                and not self._inputs_change_within(start, self.ob1_quiet_count):
            self.t += self.ob1_quiet_count * self.instruction_ns
        else:
            d0, n0 = self.dirty, self.executed
            self.timevar = False
            self.s = 0
            self._exec(self.ob1_code, preempt=True)
            quiet = self.dirty == d0 and not self.timevar
            self.ob1_quiet_key = (self.dirty, self.input_version) if quiet else None
            self.ob1_quiet_count = self.executed - n0
        if first:
            sm[0] = 0x01
            self.dirty += 1
        end = max(start + drawn_ns, self.t)
        # communications and diagnostics: interrupts run here, each one stretches the scan
        while self.int_enabled and self.events:
            nxt = self._next_event().next_ns
            if nxt >= end:
                break
            before = max(self.t, nxt)
            self.t = before
            self.service_interrupts(nxt)
            end += self.t - before
        self.t = end
        self._write_outputs()
        self.prev_scan_start = start

    def _inputs_change_within(self, start: int, count: int) -> bool:
        """With a nonzero instruction time an input may change while a block runs, where an
        immediate read (LDI) sees it: a block is skipped only if no input event falls inside."""
        if self.instruction_ns == 0 or self._ev_next is None:
            return False
        return self._ev_next <= start + count * self.instruction_ns

    def events_due_within(self, start: int) -> bool:
        """With a nonzero instruction time an interrupt may preempt a skipped OB1: execute it."""
        if self.instruction_ns == 0:
            return False
        nxt = self.next_interrupt_ns()
        return nxt is not None and nxt <= start + self.ob1_quiet_count * self.instruction_ns
