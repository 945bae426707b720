"""S7-200 listings: Micro/WIN import format, the table as decimal constants, only real S7-200
instructions, and the representability limits (timer range, resolution, capacity)."""

from __future__ import annotations

import json
import re

import pytest

from _s7200_shared import listing, table4_ticks
from emulator.s7200.parser import parse
from shapegen.errors import UserError
from shapegen.firmware.s7200 import STRATEGY_FILES, render_s7200
from shapegen.shaping.grid import quantise_to_ticks

# The S7-200 STL instruction set (S7-200 Programmable Controller System Manual, chapter
# "S7-200 Instruction Set"), an independent reference for "only real S7-200 instructions".
_CMP = [f"{p}{s}{r}" for p in ("LD", "A", "O") for s in "BWDR"
        for r in ("=", "<>", "<", "<=", ">", ">=")]
S7_200_STL = set(_CMP) | {
    "LD", "LDN", "A", "AN", "O", "ON", "LDI", "LDNI", "AI", "ANI", "OI", "ONI", "NOT", "EU", "ED",
    "ALD", "OLD", "LPS", "LRD", "LPP", "LDS", "AENO", "=", "=I", "S", "R", "SI", "RI", "NOP",
    "TON", "TONR", "TOF", "CTU", "CTD", "CTUD", "MOVB", "MOVW", "MOVD", "MOVR", "BMB", "BMW", "BMD",
    "SWAP", "+I", "-I", "*I", "/I", "+D", "-D", "*D", "/D", "MUL", "DIV", "INCB", "INCW", "INCD",
    "DECB", "DECW", "DECD", "ANDB", "ANDW", "ANDD", "ORB", "ORW", "ORD", "XORB", "XORW", "XORD",
    "INVB", "INVW", "INVD", "ITD", "DTI", "BTI", "ITB", "JMP", "LBL", "CALL", "CRET", "RET", "END",
    "MEND", "FOR", "NEXT", "ATCH", "DTCH", "ENI", "DISI", "CRETI", "RETI", "STOP", "WDR"}


@pytest.fixture(scope="module")
def t4(reference_dir):
    return table4_ticks(reference_dir)[0]


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_table4_listing_format(t4, strategy):
    text = listing(t4, strategy)
    # CRLF everywhere, no bare LF
    assert text.endswith("\r\n") and "\n" not in text.replace("\r\n", "")
    lines = text.split("\r\n")
    assert lines[0] == "ORGANIZATION_BLOCK MAIN:OB1"
    assert "END_ORGANIZATION_BLOCK" in lines and "SUBROUTINE_BLOCK SBR_0:SBR0" in lines
    assert ("INTERRUPT_BLOCK INT_0:INT0" in lines) == (strategy == "interrupt")
    assert all(re.match(r"^Network \d+( // .*)?$", ln) for ln in lines if ln.startswith("Network"))
    # networks numbered 1, 2, ... within each block
    nums, block = [], []
    for ln in lines:
        if ln.endswith(("_BLOCK MAIN:OB1", "SBR_0:SBR0", "INT_0:INT0")):
            nums.append(block := [])
        if ln.startswith("Network"):
            block.append(int(ln.split()[1]))
    assert all(b == list(range(1, len(b) + 1)) for b in nums)
    # the table: the paper's instants (0.188 s -> +188 ...) as signed decimal constants, in order
    consts = [int(m) for m in re.findall(r"^MOVW\s+([+-]\d+), VW\d+$", text.replace("\r\n", "\n"), re.M)]
    i = consts.index(188) - 1
    assert consts[i:i + len(t4)] == list(t4)
    assert "MOVW   +725, VW104" in text and "MOVW   +7802, VW148" in text
    # padded mnemonics: operands start in column 8
    for ln in lines:
        if re.match(r"^([A-Z+\-*=]|/[ID] )", ln) and " " in ln and not ln.startswith(
                ("Network", "ORGANIZATION", "SUBROUTINE", "INTERRUPT", "TITLE", "BEGIN", "END_")):
            assert len(ln.split()[0]) < 7 and ln[7] != " ", ln
    # the symbol table carries the I/O map
    lst = parse(text)
    assert lst.symbols["joy_fwd"] == "I0.0" and lst.symbols["run"] == "Q0.0"
    # only real S7-200 instructions
    assert lst.mnemonics() <= S7_200_STL, lst.mnemonics() - S7_200_STL


def test_strategy_specific_instructions(t4):
    irq = parse(listing(t4, "interrupt"))
    scan = parse(listing(t4, "scan"))
    int0 = {s.mnemonic for s in irq.block("INT", 0).statements}
    assert {"LDI", "ANI", "=I", "RI", "LDNI"} <= int0          # immediate I/O inside the ISR
    sbr = [(s.mnemonic, s.operands) for s in irq.block("SBR", 0).statements]
    assert ("MOVB", ["1", "SMB34"]) in sbr and ("ATCH", ["INT_0", "10"]) in sbr and ("ENI", []) in sbr
    ob1 = scan.block("OB", 1).statements
    assert any(s.mnemonic == "TON" and s.operands[0] == "T32" for s in ob1)
    assert any(s.mnemonic == "TON" and s.operands[0] == "T96" for s in ob1)
    assert any(s.operands and s.operands[-1] == "*AC1" for s in ob1)   # pointer-indexed table
    assert "ATCH" not in scan.mnemonics()


def test_io_map_configurable(t4):
    text = listing(t4, "interrupt", io_map={"joy_fwd": "I1.0", "run": "Q0.5"})
    assert "LDI    I1.0" in text and "=I     Q0.5" in text and "I0.0" not in text.split("BEGIN", 1)[1]
    with pytest.raises(UserError, match="io_map"):
        listing(t4, "interrupt", io_map={"run": "I0.5"})
    with pytest.raises(UserError, match="share"):
        listing(t4, "interrupt", io_map={"joy_fwd": "I0.1"})


def test_render_writes_both_strategies_and_manifest(t4, tmp_path):
    render_s7200(tmp_path, list(t4), 1000, {"shaper_kind": "um-ei x um-ei"})
    man = json.loads((tmp_path / "shapegen_project.json").read_text())
    assert man["target"] == "s7-200" and man["tick_us"] == 1000 and man["toggle_ticks"] == list(t4)
    assert man["strategies"] == STRATEGY_FILES
    for name in STRATEGY_FILES.values():
        assert (tmp_path / name).read_bytes().count(b"\r\n") > 100


def test_representability_errors(t4, tmp_path):
    # 10 ms tick merging two toggles 4 ms apart
    with pytest.raises(UserError, match="merges"):
        quantise_to_ticks([0.0, 0.100, 0.104, 0.3, 0.5], 0.010)
    with pytest.raises(UserError, match="same or decreasing"):
        render_s7200(tmp_path, [0, 10, 10, 30, 50], 10000, {})
    # beyond the TON range: 40 s at 1 ms
    with pytest.raises(UserError, match="32767"):
        render_s7200(tmp_path, [0, 1000, 40000], 1000, {})
    # the same command fits at 10 ms
    render_s7200(tmp_path, [0, 100, 4000], 10000, {})
    # a tick no S7-200 timer has
    with pytest.raises(UserError, match="^tick_us"):
        render_s7200(tmp_path, list(t4), 2000, {})
    # too long a table
    with pytest.raises(UserError, match="capacity"):
        render_s7200(tmp_path, list(range(0, 2 * 1001, 2)), 1000, {})


def test_cli_render_s7200(tmp_path, reference_dir, cli):
    out = tmp_path / "fw"
    r = cli("render", str(reference_dir / "table_4_convolved_command.csv"), "--target", "s7-200",
            "--tick-us", "1000", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "MOVW   +725, VW104" in (out / STRATEGY_FILES["interrupt"]).read_text()
    # Table 4 on a 100 ms tick merges 1.453 s and 1.546 s: exit 2, one line, no DIR
    bad = tmp_path / "coarse"
    r = cli("render", str(reference_dir / "table_4_convolved_command.csv"), "--target", "s7-200",
            "--tick-us", "100000", "--out", str(bad))
    assert r.returncode == 2 and "merges" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not bad.exists()
    # a 10 ms tick merging two toggles 4 ms apart
    close = tmp_path / "close.csv"
    close.write_text("amplitude,time_s\n1,0\n-1,0.100\n1,0.104\n-1,0.300\n1,0.500\n")
    r = cli("render", str(close), "--target", "s7-200", "--tick-us", "10000", "--out", str(bad))
    assert r.returncode == 2 and "merges" in r.stderr and not bad.exists()
    # a 40 s command overflows the TON range: exit 2, one line, no DIR
    shaper = tmp_path / "long.csv"
    shaper.write_text("amplitude,time_s\n1,0\n-1,1.0\n1,40.0\n")
    bad = tmp_path / "bad"
    r = cli("render", str(shaper), "--target", "s7-200", "--out", str(bad))
    assert r.returncode == 2 and "32767" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not bad.exists()
