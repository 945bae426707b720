"""The S7-200 interpreter on hand-written STL: timer update rules by resolution, the logic
stack, pointers, interrupts preempting at instruction boundaries, and error reporting."""

from __future__ import annotations

import struct

import pytest

from emulator.s7200 import run_listing
from emulator.s7200.parser import parse
from shapegen.errors import UserError


def prog(ob1: str, extra: str = "") -> str:
    body = "\r\n".join(ln.strip() for ln in ob1.strip().splitlines())
    return ("ORGANIZATION_BLOCK MAIN:OB1\r\nTITLE=test\r\nBEGIN\r\nNetwork 1 // test\r\n"
            f"{body}\r\nEND_ORGANIZATION_BLOCK\r\n{extra}")


def vw(r, addr):
    return struct.unpack(">h", r.memory["V"][addr:addr + 2])[0]


def vd(r, addr):
    return struct.unpack(">i", r.memory["V"][addr:addr + 4])[0]


# ---- timers ----------------------------------------------------------------------------------
def _timer_within_scan(timer):
    """Read a running timer at the start and at the end of one long (5 ms) program."""
    nops = "\n".join(["NOP    0"] * 50)
    return prog(f"""
        LD     SM0.0
        TON    {timer}, +32767
        MOVW   {timer}, VW0
        {nops}
        MOVW   {timer}, VW2
        LD     SM0.0
        -I     VW0, VW2
        LDW>   VW2, VW4
        MOVW   VW2, VW4
    """)


def test_1ms_timer_updates_asynchronously_within_a_scan():
    r = run_listing(_timer_within_scan("T32"), [], 1.0, scan_ms=(1, 1), instruction_us=100.0)
    # 50 NOPs x 0.1 ms: the value read at the end of the program is 5 ms ahead of the one at its start
    assert vw(r, 4) == 5


def test_10ms_timer_constant_during_scan_updated_at_scan_start():
    r = run_listing(_timer_within_scan("T33"), [], 1.0, scan_ms=(1, 1), instruction_us=100.0)
    assert vw(r, 4) == 0
    # ... and at each scan start it accumulates the 10 ms intervals: ~ elapsed / 10 ms
    text = prog("LD     SM0.0\nTON    T33, +32767\nMOVW   T33, VW0")
    r = run_listing(text, [], 2.0, scan_ms=(7.0, 13.0), seed=1)
    assert abs(vw(r, 0) - 200) <= 2


def test_100ms_timer_updates_when_executed_and_loses_time_if_skipped():
    every = prog("LD     SM0.0\nTON    T37, +32767\nMOVW   T37, VW0")
    r = run_listing(every, [], 5.0, scan_ms=(10, 10))
    assert abs(vw(r, 0) - 50) <= 1
    # executed in every other scan only (M0.0 toggles each scan): it loses the skipped scans
    alternate = prog("""
        LDN    M0.0
        =      M0.0
        LD     M0.0
        JMP    1
        LD     SM0.0
        TON    T37, +32767
        MOVW   T37, VW0
        LBL    1
    """).replace("LBL    1", "Network 2\r\nLBL    1")
    r = run_listing(alternate, [], 5.0, scan_ms=(25, 35), seed=2)
    assert 18 <= vw(r, 0) <= 32          # about half of the 50 intervals


def test_ton_count_stops_at_32767_and_bit_at_preset():
    text = prog("""
        LD     SM0.0
        TON    T37, +100
        MOVW   T37, VW0
        LD     T37
        =      Q0.0
    """)
    r = run_listing(text, [], 3400.0, scan_ms=(50, 50))
    assert vw(r, 0) == 32767
    assert r.output_edges("run") == [(pytest.approx(10.05, abs=0.06), True)]


def test_tof_and_tonr():
    text = prog("""
        LD     I0.0
        TOF    T33, +50
        LD     T33
        =      Q0.0
        Network 2
        LD     I0.1
        TONR   T1, +30
        LD     T1
        =      Q0.1
    """)
    ev = [(1.0, "joy_fwd", 1), (2.0, "joy_fwd", 0), (3.0, "joy_rev", 1), (3.2, "joy_rev", 0),
          (4.0, "joy_rev", 1)]
    r = run_listing(text, ev, 6.0, scan_ms=(1, 1))
    run = r.output_edges("run")
    assert run[0] == (pytest.approx(1.0, abs=2e-3), True)
    assert run[1] == (pytest.approx(2.5, abs=0.012), False)     # off 50 x 10 ms after the release
    # TONR keeps its 200 ms over the pause: on 100 ms into the second press
    assert r.output_edges("dir_fwd") == [(pytest.approx(4.1, abs=0.012), True)]


# ---- logic, pointers, math -------------------------------------------------------------------
def test_logic_stack_and_pointers():
    text = prog("""
        LD     SM0.0
        MOVW   +11, VW100
        MOVW   +22, VW102
        MOVW   +33, VW104
        MOVD   &VB100, AC1
        +D     +4, AC1
        MOVW   *AC1, VW0
        MOVD   AC1, VD10
        MOVW   *VD10, VW2
        Network 2
        LD     SM0.0
        LPS
        AN     SM0.0
        =      M1.0
        LRD
        A      SM0.0
        =      M1.1
        LPP
        LD     M1.0
        O      M1.1
        ALD
        =      M1.2
        LD     M1.0
        LDN    M1.1
        OLD
        NOT
        =      M1.3
        LD     SM0.0
        MOVW   +32767, VW20
        INCW   VW20
        =      M1.4
        LD     SM0.0
        MOVD   +7, VD30
        /D     +0, VD30
        =      M1.5
        LDW=   VW20, -32768
        =      M1.6
    """)
    r = run_listing(text, [], 0.01)
    assert vw(r, 0) == 33 and vw(r, 2) == 33
    m1 = r.memory["M"][1]
    bits = [(m1 >> i) & 1 for i in range(7)]
    # M1.0 = 0, M1.1 = 1, M1.2 = 1 AND (0 OR 1), M1.3 = NOT(0 OR NOT 1), INCW overflow -> ENO 0,
    # /D by zero -> ENO 0, the wrapped value -32768
    assert bits == [0, 1, 1, 1, 0, 0, 1]


def test_edge_detection_and_set_reset():
    text = prog("""
        LD     I0.0
        EU
        S      Q0.0, 1
        LD     I0.0
        ED
        R      Q0.0, 1
        LD     I0.1
        EU
        INCW   VW0
    """)
    ev = [(0.1, "joy_fwd", 1), (0.3, "joy_fwd", 0), (0.4, "joy_rev", 1), (0.5, "joy_rev", 0),
          (0.6, "joy_rev", 1)]
    r = run_listing(text, ev, 1.0, scan_ms=(1, 1))
    assert [lv for _, lv in r.output_edges("run")] == [True, False]
    assert vw(r, 0) == 2


# ---- interrupts ------------------------------------------------------------------------------
INT_PROGRAM = """
    LD     SM0.1
    MOVB   1, SMB34
    ATCH   INT_0, 10
    ENI
    Network 2 // a long OB1: 20 000 instructions of 1 us = 20 ms per scan
    LD     SM0.0
    MOVW   +0, VW10
    Network 3
    LBL    1
    Network 4
    LD     SM0.0
    INCW   VW10
    LDW<   VW10, +9999
    JMP    1
"""
INT0 = """INTERRUPT_BLOCK INT_0:INT0\r\nTITLE=tick\r\nBEGIN\r\nNetwork 1\r\nLDN    M0.0\r\n=      M0.0\r
=I     Q0.0\r\nLD     SM0.0\r\nINCD   VD20\r\nEND_INTERRUPT_BLOCK\r\n"""


def test_timed_interrupt_preempts_at_instruction_boundaries():
    r = run_listing(prog(INT_PROGRAM, INT0), [], 0.5, scan_ms=(1, 1), instruction_us=1.0)
    t = [e[0] for e in r.output_edges("run")]
    gaps = [b - a for a, b in zip(t, t[1:])]
    assert len(t) > 450 and r.scans < 30            # long scans, yet a toggle every ms
    assert max(abs(g - 1e-3) for g in gaps) <= 2.5e-6
    assert vd(r, 20) == r.interrupts and len(t) == 499 and t[0] == pytest.approx(0.001, abs=5e-6)
    # without immediate output the toggles would wait for the scan's end: the =I is what counts
    slow = run_listing(prog(INT_PROGRAM, INT0.replace("=I     Q0.0", "=      Q0.0")), [], 0.5,
                       scan_ms=(1, 1), instruction_us=1.0)
    assert len(slow.output_edges("run")) < 30


def test_context_saved_around_interrupts():
    ob1 = """
        LD     SM0.1
        MOVB   1, SMB34
        ATCH   INT_0, 10
        ENI
        Network 2
        LD     SM0.0
        MOVD   +5, AC0
        LDD<>  AC0, +5
        =      M2.0
    """
    int0 = ("INTERRUPT_BLOCK INT_0:INT0\r\nTITLE=t\r\nBEGIN\r\nNetwork 1\r\nLD     SM0.0\r\n"
            "MOVD   +99, AC0\r\nEND_INTERRUPT_BLOCK\r\n")
    r = run_listing(prog(ob1, int0), [], 0.2, scan_ms=(1, 1), instruction_us=200.0)
    assert r.interrupts > 100 and r.memory["M"][2] & 1 == 0 and r.memory["AC"][0] == 5


# ---- errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize("body, msg", [
    ("LD     I0.0\nSHRB   I0.1, V100.0, +4", "line 6: unsupported instruction 'SHRB'"),
    ("LD     I0.0\nFROB   Q0.0", "line 6: unsupported instruction 'FROB' (not an S7-200"),
    ("LD     I0.0\nMOVW   +70000, VW0", "line 6: constant +70000 out of range"),
    ("LD     I0.0\nMOVW   VB0, VW0", "line 6: VB0 is a byte"),
    ("LD     I0.0\nJMP    7", "line 6: JMP 7: no LBL 7"),
    ("LD     I0.0\nTON    T5, +10", "line 6: TON: T5 is a TONR"),
    ("LD     I0.0\n=      Q99.0", "line 6: address Q99"),
    ("LD     I0.0\nCALL   SBR_3", "line 6: CALL SBR_3: no such subroutine"),
    # instructions without operands reject stray ones (a hand edit that merged two lines)
    ("LD     I0.0\nENI    ENI", "line 6: ENI takes 0 operand"),
    ("LD     I0.0\nDISI   +1", "line 6: DISI takes 0 operand"),
    ("LD     I0.0\nCRET   Q0.0", "line 6: CRET takes 0 operand"),
    ("LD     I0.0\nAENO   M0.0", "line 6: AENO takes 0 operand"),
    ("LD     I0.0\nEU     I0.1", "line 6: EU takes 0 operand"),
])
def test_unsupported_or_invalid_instruction_names_its_line(body, msg):
    with pytest.raises(UserError, match=msg.replace("(", r"\(").replace("+", r"\+")):
        run_listing(prog(body), [], 0.01)


@pytest.mark.parametrize("text, line", [
    ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nLD     I0.0\nEND_ORGANIZATION_BLOCK\n", 3),   # no network
    ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nLD     I0.0\n", 1),              # never closed
    ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nLD I0.0,\nEND_ORGANIZATION_BLOCK\n", 4),
    ("PROGRAM_BLOCK X:OB1\n", 1),
    ("ORGANIZATION_BLOCK MAIN:OB1\nBEGIN\nNetwork 1\nEND_SUBROUTINE_BLOCK\n", 4),
])
def test_syntax_error_names_its_line(text, line):
    with pytest.raises(UserError, match=f"line {line}: syntax error"):
        parse(text)


def test_run_api_validation():
    text = prog("LD     SM0.0\n=      Q0.0")
    with pytest.raises(UserError, match="^scan_ms: MIN 5 > MAX 2"):
        run_listing(text, [], 1.0, scan_ms=(5, 2))
    with pytest.raises(UserError, match="unknown input"):
        run_listing(text, [(0.1, "joy_up", 1)], 1.0)
    r = run_listing(text, [], 0.1)
    assert r.output_edges("run") == [(pytest.approx(0.001), True)]   # written at the first scan's end


# ---- the compiled fast path against the reference callables -----------------------------------
@pytest.mark.parametrize("strategy, scan", [("interrupt", (1.0, 1.0)), ("scan", (8.0, 12.0))])
def test_compiled_engine_equals_reference_engine(reference_dir, strategy, scan):
    import numpy as np
    from shapegen.firmware.s7200 import render_listing
    data = np.loadtxt(reference_dir / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    text = render_listing([int(t) for t in np.rint(data[:, 1] * 1000)], 1000, {}, strategy)
    ev = [(0.5, "joy_fwd", 1), (2.0, "joy_fwd", 0), (6.0, "safety_ok", 0), (6.1, "safety_ok", 1),
          (11.0, "joy_rev", 1), (11.5, "joy_fwd", 1), (12.0, "joy_fwd", 0), (22.0, "joy_rev", 0),
          (23.0, "shaped", 0), (23.5, "joy_fwd", 1), (24.0, "joy_fwd", 0)]
    a = run_listing(text, ev, 25.0, scan_ms=scan, seed=4, engine="compiled")
    b = run_listing(text, ev, 25.0, scan_ms=scan, seed=4, engine="reference")
    assert a.edges == b.edges and len(a.edges) > 40
    assert a.memory == b.memory


@pytest.mark.parametrize("test_fn", [test_logic_stack_and_pointers, test_edge_detection_and_set_reset])
def test_handwritten_programs_on_reference_engine(monkeypatch, test_fn):
    import emulator.s7200.run as run_mod
    orig = run_mod.run_listing
    monkeypatch.setattr(__import__(__name__), "run_listing",
                        lambda *a, **k: orig(*a, **{**k, "engine": "reference"}))
    test_fn()
