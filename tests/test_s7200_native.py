"""The native S7-200 engine (the parsed listing translated to C) against the reference interpreter.

Random valid STL programs (bit logic, the logic stack, edges, compares, moves, arithmetic with
its flags, pointers, timers of every kind and resolution, counters, forward jumps, subroutines,
timed interrupts with immediate I/O) run on both engines with random input events and random
scan times; the whole machine state — every memory area, the physical I/O, the accumulators,
time, every timer and counter, the output edges — must agree after every scan, with the ideal
CPU and with an instruction time (interrupts preempting OB1 between instructions). Then the
generated shaper listings through ``shapegen emulate`` both ways, and the fallback rules.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from emulator.s7200 import native, run_listing
from emulator.s7200.cpu import CPU
from emulator.s7200.parser import parse
from shapegen.errors import UserError

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the host compiler")

TIMERS = {"TON": ["T32", "T33", "T37", "T101"], "TONR": ["T0", "T1", "T5"],
          "TOF": ["T34", "T38", "T96"]}
IN_BITS = [f"I0.{b}" for b in range(8)]
RW_BITS = [f"M{y}.{b}" for y in range(2) for b in range(8)] + [f"V{y}.{b}" for y in range(3) for b in (0, 3, 7)]
Q_BITS = [f"Q0.{b}" for b in range(4)]
RO_BITS = ["SM0.0", "SM0.1", "SM0.5", "SM1.0", "SM1.1", "SM1.2", "SM1.3", "SM4.2", "C0", "C1", "C2"] + \
          [t for ts in TIMERS.values() for t in ts]
BYTES = [f"VB{a}" for a in range(4, 12)] + ["MB2", "MB3"]
WORDS = [f"VW{a}" for a in range(12, 30, 2)] + ["AC0", "AC2"]
DWORDS = [f"VD{a}" for a in range(32, 52, 4)] + ["AC0", "AC2", "AC3"]
WATCH = [(0, 1), (0, 2), (0, 4), (0, 8)]


class Gen:
    """A random valid program; the stack is a 9-bit shift register, so any logic sequence is."""

    def __init__(self, rng):
        self.r = rng
        self.next_label = 1

    def pick(self, xs):
        return xs[int(self.r.integers(len(xs)))]

    def const(self, size):
        lo, hi = {"B": (0, 255), "W": (-300, 300), "D": (-70000, 70000)}[size]
        v = int(self.r.integers(lo, hi + 1))
        if self.r.random() < 0.1:
            v = {"B": 255, "W": 32767, "D": 2147483647}[size] if self.r.random() < 0.5 else \
                {"B": 0, "W": -32768, "D": -2147483648}[size]
        return f"{v:+d}" if size != "B" else str(v)

    def operand(self, size, write=False):
        u = self.r.random()
        if not write and u < 0.3:
            return self.const(size)
        if u < 0.42 and size == "W":
            return "*AC1"            # AC1 points into VB100..VB140 (set at every OB1 start)
        if u < 0.5 and size == "W" and not write:
            return self.pick(["T37", "T32", "T33", "T0", "C0", "C1", "AIW0", "AIW2"])
        return self.pick({"B": BYTES, "W": WORDS, "D": DWORDS}[size])

    def bit(self, immediate=False):
        if immediate:
            return self.pick(IN_BITS)
        return self.pick(IN_BITS + RW_BITS + Q_BITS + RO_BITS)

    def logic(self, immediate):
        n = int(self.r.integers(1, 5))
        out = []
        for _ in range(n):
            u = self.r.random()
            if u < 0.45:
                mn = self.pick(["A", "AN", "O", "ON"])
                if immediate and self.r.random() < 0.5:
                    out.append(f"{mn}I {self.bit(True)}")
                else:
                    out.append(f"{mn} {self.bit()}")
            elif u < 0.6:
                out.append(f"LD{'N' if self.r.random() < 0.3 else ''} {self.bit()}")
            elif u < 0.75:
                out.append(self.pick(["ALD", "OLD", "LPS", "LRD", "LPP", "NOT", "EU", "ED",
                                      f"LDS {int(self.r.integers(1, 9))}"]))
            else:
                size = self.pick("BWD")
                kind = self.pick(["LD", "A", "O"])
                rel = self.pick(["=", "<>", "<", "<=", ">", ">="])
                out.append(f"{kind}{size}{rel} {self.operand(size)}, {self.operand(size)}")
        return out

    def action(self, block, labels, immediate):
        u = self.r.random()
        if u < 0.15:
            return [f"= {self.pick(RW_BITS + Q_BITS)}"]
        if u < 0.2:
            return [f"=I {self.pick(Q_BITS)}"]
        if u < 0.27:
            mn = self.pick(["S", "R", "SI", "RI"])
            target = self.pick(Q_BITS) if mn in ("SI", "RI") else self.pick(RW_BITS + Q_BITS)
            return [f"{mn} {target}, {int(self.r.integers(1, 4))}"]
        if u < 0.3:
            return [f"R {self.pick(['T37', 'T32', 'T33', 'T0', 'T5', 'T38', 'C0', 'C1'])}, "
                    f"{int(self.r.integers(1, 3))}"]
        if u < 0.42:
            size = self.pick("BWD")
            return [f"MOV{size} {self.operand(size)}, {self.operand(size, True)}"]
        if u < 0.58:
            mn = self.pick(["+I", "-I", "*I", "/I", "+D", "-D", "*D", "/D", "MUL", "DIV"])
            if mn in ("MUL", "DIV"):
                return [f"{mn} {self.operand('W')}, {self.pick(DWORDS)}"]
            size = {"I": "W", "D": "D"}[mn[1]]
            src = self.pick(["+0", "+3", "-7"]) if mn[0] == "/" and self.r.random() < 0.5 else self.operand(size)
            return [f"{mn} {src}, {self.operand(size, True)}"]
        if u < 0.66:
            mn = self.pick(["INCB", "INCW", "INCD", "DECB", "DECW", "DECD", "NEGI", "NEGD",
                            "INVB", "INVW", "INVD", "SWAP"])
            size = {"NEGI": "W", "NEGD": "D", "SWAP": "W"}.get(mn, mn[-1])
            return [f"{mn} {self.operand(size, True)}"]
        if u < 0.72:
            mn = self.pick(["ANDB", "ORB", "XORB", "ANDW", "ORW", "XORW", "ANDD", "ORD", "XORD"])
            size = mn[-1]
            return [f"{mn} {self.operand(size)}, {self.operand(size, True)}"]
        if u < 0.77:
            mn, si, so = self.pick([("ITD", "W", "D"), ("DTI", "D", "W"), ("BTI", "B", "W"),
                                    ("ITB", "W", "B")])
            return [f"{mn} {self.operand(si)}, {self.operand(so, True)}"]
        if u < 0.86 and not immediate:
            kind = self.pick(list(TIMERS))
            pt = self.pick(["+3", "+20", "+150", "VW12"])
            return [f"{kind} {self.pick(TIMERS[kind])}, {pt}"]
        if u < 0.9:
            return [f"LD {self.bit()}", f"{self.pick(['CTU', 'CTD'])} C{int(self.r.integers(0, 3))}, "
                                        f"{self.pick(['+3', '+5', 'VW14'])}"]
        if u < 0.94:
            n = self.next_label
            self.next_label += 1
            labels.append(n)
            return [f"JMP {n}"]
        if u < 0.96 and block == 0:
            return ["CALL SBR_0"]
        if u < 0.98 and block == 0:
            return [self.pick(["ENI", "DISI", "ATCH INT_0, 10", "DTCH 10", "ATCH INT_1, 11"])]
        if block != 0:
            return [self.pick(["CRET", "NOP 0", "AENO"])]
        return ["END"]

    def networks(self, block, count, immediate=False):
        lines, labels = [], []
        for k in range(count):
            lines.append(f"Network {k + 2}")
            lines.append(f"LD{'N' if self.r.random() < 0.3 else ''} {self.bit(immediate)}"
                         if not immediate or self.r.random() < 0.5 else f"LDI {self.bit(True)}")
            lines += self.logic(immediate)
            lines += self.action(block, labels, immediate)
            while labels and self.r.random() < 0.4:
                lines.append(f"LBL {labels.pop(0)}")
        lines += [f"LBL {n}" for n in labels]
        return lines

    def program(self):
        ob1 = ["Network 1", "LD SM0.0", "MOVD &VB100, AC1", "LD SM0.1",
               f"MOVB {int(self.r.integers(1, 6))}, SMB34", f"MOVB {int(self.r.integers(2, 9))}, SMB35",
               "ATCH INT_0, 10", "ENI"]
        ob1 += self.networks(0, int(self.r.integers(10, 22)))
        sbr = self.networks(1, int(self.r.integers(2, 6)))
        int0 = self.networks(2, int(self.r.integers(2, 6)), immediate=True)
        int1 = self.networks(3, int(self.r.integers(1, 3)), immediate=True)

        def blk(head, tail, body):
            return "\n".join([head, "BEGIN"] + ["Network 1"] * (not body[0].startswith("Network")) +
                             body + [tail])
        return "\n".join([blk("ORGANIZATION_BLOCK MAIN:OB1", "END_ORGANIZATION_BLOCK", ob1),
                          blk("SUBROUTINE_BLOCK SBR_0:SBR0", "END_SUBROUTINE_BLOCK", sbr),
                          blk("INTERRUPT_BLOCK INT_0:INT0", "END_INTERRUPT_BLOCK", int0),
                          blk("INTERRUPT_BLOCK INT_1:INT1", "END_INTERRUPT_BLOCK", int1)]) + "\n"


#: the timers and counters the random programs use (all 256 of each are compared after the run)
_USED_T = sorted(int(t[1:]) for ts in TIMERS.values() for t in ts)
_USED_C = [0, 1, 2]


def _interp_state(cpu, every=False):
    mem = {a: bytes(cpu.mem[a]) for a in ("I", "Q", "M", "V", "SM", "PI", "PQ", "AI")}
    tms = cpu.timers if every else [cpu.timers[n] for n in _USED_T]
    timers = np.array([[tm.running, tm.val, tm.pt, tm.start_idx, tm.bit_, tm.prev_en, tm.last_ns]
                       for tm in tms], dtype=np.int64)
    cns = cpu.counters if every else [cpu.counters[n] for n in _USED_C]
    counters = np.array([[k.value, k.bit, k.prev_up, k.prev_down] for k in cns], dtype=np.int64)
    return mem, list(cpu.ac), (cpu.t, cpu.scans, cpu.interrupts_run, cpu.interrupts_lost), timers, \
        counters, list(cpu.edges)


def _native_state(n, every=False):
    tn = slice(None) if every else _USED_T
    cn = slice(None) if every else _USED_C
    return n.memory(), n.ac, (n.t, *n.counts()), n.timers()[tn, :7], n.counters()[cn], n.edges()


def _compare(a, b, where):
    names = ("memory", "AC", "time/scans/interrupts", "timers", "counters", "edges")
    for name, x, y in zip(names, a, b):
        if isinstance(x, np.ndarray):
            ok = np.array_equal(x, y)
        else:
            ok = x == y
        assert ok, f"{where}: {name} differ"


def _events(rng, t_end_ns):
    """Input bit changes, and analog words written from outside (AIW0/AIW2, and VW12 as a drive
    link would): the interpreter's event tuples."""
    out = []
    for _ in range(int(rng.integers(10, 40))):
        t = int(rng.integers(0, t_end_ns))
        if rng.random() < 0.25:
            where = [("AI", 0), ("AI", 2), ("V", 12)][int(rng.integers(3))]
            out.append((t, where, 0, int(rng.integers(-32768, 32768))))
        else:
            out.append((t, 0, 1 << int(rng.integers(0, 8)), int(rng.integers(0, 2))))
    return sorted(out, key=lambda e: e[0])


@pytest.mark.parametrize("seed", range(6))
def test_random_programs_agree_scan_by_scan(seed):
    rng = np.random.default_rng([2026, seed])
    text = Gen(rng).program()
    listing = parse(text)
    prog, note, _ = native.program(text)
    assert prog is not None, note
    interrupts = 0
    for cost_ns in (0, 37_000):
        t_end = 400_000_000
        events = _events(rng, t_end)
        draws = rng.integers(300_000, 4_000_000, 400)
        ref = CPU(listing, instruction_ns=cost_ns, input_events=events, watch_outputs=WATCH)
        nat = prog.start(cost_ns, events, WATCH)
        for k, d in enumerate(draws.tolist()):
            ref.scan(d)
            assert nat.run(np.array([d]), 1 << 62) == 1
            _compare(_interp_state(ref), _native_state(nat), f"seed {seed}, cost {cost_ns} ns, scan {k + 1}")
        _compare(_interp_state(ref, True), _native_state(nat, True), f"seed {seed}, cost {cost_ns} ns, end")
        assert ref.scans == 400
        interrupts += ref.interrupts_run
    assert interrupts > 0


def _table4(reference_dir, strategy):
    from shapegen.firmware.s7200 import render_listing
    data = np.loadtxt(reference_dir / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    return render_listing([int(t) for t in np.rint(data[:, 1] * 1000)], 1000, {}, strategy)


@pytest.mark.parametrize("strategy, scan, cost", [("interrupt", (1.0, 1.0), 0.0), ("interrupt", (0.7, 13.0), 2.0),
                                                  ("scan", (8.0, 12.0), 0.0), ("scan", (1.0, 3.0), 1.5)])
def test_generated_listings_agree(reference_dir, strategy, scan, cost):
    """Presses, an E-stop, a reversal, unshaped mode: every edge and the final memory."""
    text = _table4(reference_dir, strategy)
    ev = [(0.5, "joy_fwd", 1), (2.0, "joy_fwd", 0), (5.0, "safety_ok", 0), (5.1, "safety_ok", 1),
          (6.0, "joy_rev", 1), (6.5, "joy_fwd", 1), (7.0, "joy_fwd", 0), (8.0, "joy_rev", 0),
          (10.0, "shaped", 0), (10.5, "joy_fwd", 1), (11.0, "joy_fwd", 0)]
    a = run_listing(text, ev, 12.0, scan_ms=scan, seed=4, instruction_us=cost, engine="native")
    b = run_listing(text, ev, 12.0, scan_ms=scan, seed=4, instruction_us=cost, engine="compiled")
    assert a.engine == "native" and b.engine == "compiled"
    assert a.edges == b.edges and len(a.edges) > 30
    assert (a.scans, a.interrupts, a.interrupts_lost) == (b.scans, b.interrupts, b.interrupts_lost)
    assert a.memory == b.memory


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_hoist_scheduled_listings_agree_on_every_engine(tmp_path, strategy):
    """The hoist-length-scheduled listing (AIW reads, segment tables by pointer; its instructions
    a superset of the plain listing's) on all three engines: native, compiled and the reference
    callables. Unshaped mode, both directions, an E-stop mid-command and in the lockout, readings
    in every segment, the wire-break code and a dead loop at a press and during maneuvers, an
    early release deferred, a reversal waiting for standstill and the dead time. The behaviour
    tests (test_s7200_behaviour.py, test_s7200_schedule.py) run the native engine; this is
    what ties the interpreters to them on the generated listings."""
    from shapegen.firmware.render import render_schedule_tree
    from shapegen.firmware.s7200 import STRATEGY_FILES
    doc = json.loads((Path(__file__).parent / "data" / "s7200_schedule_3seg.json").read_text())
    render_schedule_tree(doc, "s7-200", 1000, tmp_path / "fw", source="sched.json")
    text = (tmp_path / "fw" / STRATEGY_FILES[strategy]).read_text()
    ev = [(0.0, "shaped", 0), (0.2, "joy_fwd", 1), (0.6, "joy_fwd", 0), (0.7, "shaped", 1),
          (1.0, "joy_fwd", 1), (1.2, "joy_rev", 1), (1.4, "joy_fwd", 0), (4.0, "safety_ok", 0),
          (4.1, "safety_ok", 1), (5.0, "joy_rev", 0), (6.0, "joy_rev", 1), (6.5, "joy_rev", 0),
          (9.0, "safety_ok", 0), (9.1, "safety_ok", 1), (10.5, "joy_fwd", 1), (11.0, "joy_fwd", 0),
          (14.0, "joy_rev", 1), (24.3, "joy_rev", 0)]
    analog = [(0.0, "AIW0", 12800), (3.0, "AIW0", 19200), (5.5, "AIW0", 32767), (9.5, "AIW0", 0),
              (10.0, "AIW0", 19200), (12.0, "AIW0", 0), (17.0, "AIW0", 25600)]
    runs = {engine: run_listing(text, ev, 24.5, scan_ms=(1.0, 4.0), seed=2, analog_events=analog,
                                engine=engine) for engine in ("native", "compiled", "reference")}
    a = runs["native"]
    assert a.engine == "native" and len(a.edges) > 40
    # what the scenario is for, on the direction outputs (whole seconds): the unshaped press, the
    # two E-stops, the reversal at 24.13 s (standstill at 23.93 s + the 200 ms dead time)
    assert [(int(t), n, lv) for t, n, lv in a.edges if n != "run"] == [
        (0, "dir_fwd", True), (0, "dir_fwd", False), (1, "dir_fwd", True), (4, "dir_fwd", False),
        (6, "dir_rev", True), (9, "dir_rev", False), (10, "dir_fwd", True), (23, "dir_fwd", False),
        (24, "dir_rev", True)]
    for engine in ("compiled", "reference"):
        b = runs[engine]
        assert b.engine == engine
        assert a.edges == b.edges, engine
        assert a.memory == b.memory and (a.scans, a.interrupts) == (b.scans, b.interrupts), engine


@pytest.mark.parametrize("shaper, strategy", [("table4", "interrupt"), ("um-zvd", "scan")])
def test_emulate_cli_identical_both_ways(reference_dir, tmp_path, monkeypatch, capsys, shaper, strategy):
    """``shapegen emulate --target s7-200`` (crane plant: edges and residuals) native vs interpreter."""
    from shapegen.cli import main
    if shaper == "table4":
        src = str(reference_dir / "table_4_convolved_command.csv")
    else:
        assert main(["design", "--shaper", shaper, "--freq", "0.3", "--out", str(tmp_path / "cmd.json")]) == 0
        src = str(tmp_path / "cmd.json")
    args = ["emulate", src, "--target", "s7-200", "--s7-timing", strategy, "--scan-ms", "2:9",
            "--plant", "crane", "--hold", "4", "--seed", "3", "--json"]
    out = {}
    for engine in ("native", "compiled"):
        monkeypatch.setenv("SHAPEGEN_S7_ENGINE", engine)
        capsys.readouterr()
        assert main(args) == 0
        out[engine] = json.loads(capsys.readouterr().out)
    assert out["native"] == out["compiled"]
    assert len(out["native"]["edges"]) >= 2 and out["native"]["residual_pp_m"] is not None


_QUEUED_AT_ENI = """ORGANIZATION_BLOCK MAIN:OB1
BEGIN
Network 1
LD     SM0.1
MOVB   1, SMB34
ATCH   INT_0, 10
Network 2
LD     SM0.0
ENI
MOVB   VB0, VB1
DISI
END_ORGANIZATION_BLOCK
INTERRUPT_BLOCK INT_0:INT0
BEGIN
Network 1
LD     SM0.0
INCB   VB0
END_INTERRUPT_BLOCK
"""


@pytest.mark.parametrize("instruction_us", [0.0, 1.0])
@pytest.mark.parametrize("engine", ["native", "compiled", "reference"])
def test_interrupts_queued_while_disabled_run_at_eni(engine, instruction_us):
    """A 1 ms timed interrupt, enabled only from ENI to DISI inside each 3 ms scan: the events of
    the disabled time queue (3 < the queue's 8) and run right after ENI, before the next
    instruction copies their count; so scan k (at 3(k-1) ms) copies 3(k-1). (The ideal-CPU
    compiled and native engines ran them at no boundary and never: 0 interrupts.)"""
    r = run_listing(_QUEUED_AT_ENI, [], 0.0305, scan_ms=(3, 3), instruction_us=instruction_us,
                    engine=engine)
    assert r.engine == engine and r.scans == 11
    assert (r.interrupts, r.interrupts_lost) == (30, 0)
    assert (r.memory["V"][0], r.memory["V"][1]) == (30, 30)      # the last scan starts at 30 ms


def test_unsupported_instruction_falls_back_to_the_interpreter_and_says_so(monkeypatch):
    import emulator.s7200.run as run_mod
    text = ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nLD SM0.0\nINCW VW0\n= Q0.0\n"
            "END_ORGANIZATION_BLOCK\n")
    notes = []
    monkeypatch.setattr("shapegen.progress.note", notes.append)
    monkeypatch.setattr(run_mod, "_STATED", set())
    real = native._Block.body

    def no_incw(self, st, mn, ops, line):
        if mn == "INCW":
            raise native.Unsupported(f"line {line}: instruction {mn}")
        return real(self, st, mn, ops, line)
    monkeypatch.setattr(native._Block, "body", no_incw)
    monkeypatch.setattr(native, "_PROGRAMS", {})
    r = run_listing(text, [], 0.05, engine="auto")
    assert r.engine == "compiled" and "INCW" in r.engine_note
    assert notes == ["s7-200: the interpreter runs this listing (the translator does not support "
                     "line 5: instruction INCW)"]
    assr = run_listing(text, [], 0.05, engine="compiled")
    assert r.memory == assr.memory
    with pytest.raises(UserError, match="engine native: .*INCW"):
        run_listing(text, [], 0.05, engine="native")


def test_runtime_error_is_reported_by_the_interpreter():
    """A pointer walking out of V memory: the native run stops, the interpreter names the line."""
    text = ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nLD SM0.1\nMOVD &VB10230, AC1\n"
            "Network 2\nLD SM0.0\nMOVW +1, *AC1\n+D +4, AC1\nEND_ORGANIZATION_BLOCK\n")
    for engine in ("native", "compiled"):
        with pytest.raises(UserError, match="line 8: \\*AC1: pointer 0x08002802 points outside memory"):
            run_listing(text, [], 1.0, engine=engine)


def test_engine_choice_is_checked(monkeypatch):
    text = "ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nLD SM0.0\n= Q0.0\nEND_ORGANIZATION_BLOCK\n"
    with pytest.raises(UserError, match="engine: 'fast' is not one of"):
        run_listing(text, [], 0.01, engine="fast")
    monkeypatch.setenv("SHAPEGEN_S7_ENGINE", "turbo")
    with pytest.raises(UserError, match="SHAPEGEN_S7_ENGINE: 'turbo'"):
        run_listing(text, [], 0.01, engine="auto")
    monkeypatch.setenv("SHAPEGEN_S7_ENGINE", "reference")
    assert run_listing(text, [], 0.01, engine="auto").engine == "reference"
    monkeypatch.delenv("SHAPEGEN_S7_ENGINE")
    assert run_listing(text, [], 0.01, engine="auto").engine == "native"


def test_generated_c_is_strict_c99(tmp_path):
    """The translation of a random program compiles with -std=c99 -pedantic -Wall -Wextra -Werror
    (the build uses these flags; here it is compiled directly, outside the cache)."""
    import subprocess
    text = Gen(np.random.default_rng(99)).program()
    CPU(parse(text))
    (tmp_path / "listing.c").write_text(native.translate(parse(text)))
    shutil.copy(native.RUNTIME, tmp_path / "native_runtime.h")
    r = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O1", "-c",
                        "listing.c", "-o", "listing.o"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
