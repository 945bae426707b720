"""Parse a STEP 7-Micro/WIN STL listing (the .awl import/export text) into blocks.

Grammar (one statement per line; ``//`` starts a comment)::

    ORGANIZATION_BLOCK <name>:OB1 | SUBROUTINE_BLOCK <name>:SBR<n> | INTERRUPT_BLOCK <name>:INT<n>
    TITLE=<text>
    BEGIN
    Network <n> [// title]
    <MNEMONIC> [<operand>{, <operand>}] [// comment]
    END_ORGANIZATION_BLOCK | END_SUBROUTINE_BLOCK | END_INTERRUPT_BLOCK

The parser only checks syntax; whether an instruction is supported is the compiler's
business (:mod:`.instructions`). Errors are :class:`~shapegen.errors.UserError` with the line.
A symbol-table comment block (``// Symbol  Address  Comment`` followed by ``// NAME I0.0 ...``)
is collected so that a listing carries its own I/O map.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from emulator.s7200.memory import ListingError

_BLOCK_KINDS = {"ORGANIZATION_BLOCK": "OB", "SUBROUTINE_BLOCK": "SBR", "INTERRUPT_BLOCK": "INT"}
_HEADER_RE = re.compile(r"^(ORGANIZATION_BLOCK|SUBROUTINE_BLOCK|INTERRUPT_BLOCK)\s+(\w+)\s*:\s*"
                        r"(OB|SBR|INT)\s*(\d+)\s*$", re.I)
_NETWORK_RE = re.compile(r"^NETWORK\s+(\d+)\s*(?://(.*))?$", re.I)
_MNEMONIC_RE = re.compile(r"^([A-Z][A-Z0-9_]*(?:[=<>]{1,2})?|[+\-*/][IDR]|=I?)$", re.I)
_SYMBOL_RE = re.compile(r"^//\s*(\w+)\s+((?:I|Q|M|V|SM)\d+\.[0-7])\b\s*(.*)$", re.I)


@dataclass
class Statement:
    """One instruction as written: mnemonic (upper case), operand texts, source line."""
    line: int
    mnemonic: str
    operands: list
    network: int


@dataclass
class Block:
    kind: str            # "OB", "SBR" or "INT"
    name: str            # e.g. "MAIN", "SBR_0", "INT_0"
    number: int          # OB1 -> 1, SBR0 -> 0, INT0 -> 0
    line: int
    title: str = ""
    statements: list = field(default_factory=list)


@dataclass
class Listing:
    blocks: list
    symbols: dict        # lower-case symbol name -> address (e.g. "joy_fwd" -> "I0.0")

    def block(self, kind: str, number: int) -> Block | None:
        return next((b for b in self.blocks if b.kind == kind and b.number == number), None)

    def mnemonics(self) -> set:
        return {s.mnemonic for b in self.blocks for s in b.statements}


def _split_operands(text: str, lineno: int) -> list:
    if not text:
        return []
    ops = [o.strip() for o in text.split(",")]
    if any(not o for o in ops):
        raise ListingError(None, f"line {lineno}: syntax error: empty operand in {text!r}")
    return ops


def parse(text: str, source: str = "listing") -> Listing:
    """Parse listing text. Accepts CRLF or LF line ends."""
    blocks: list[Block] = []
    symbols: dict[str, str] = {}
    cur: Block | None = None
    in_body = in_var = False
    network = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("//"):
            m = _SYMBOL_RE.match(line)
            if m and m.group(1).lower() not in ("symbol",):
                symbols[m.group(1).lower()] = m.group(2).upper()
            continue
        code = line.split("//", 1)[0].strip()
        upper = code.upper()
        if cur is None:
            m = _HEADER_RE.match(code)
            if not m:
                raise ListingError(source, f"line {lineno}: syntax error: expected ORGANIZATION_BLOCK, "
                                f"SUBROUTINE_BLOCK or INTERRUPT_BLOCK, got {code!r}")
            kind = _BLOCK_KINDS[m.group(1).upper()]
            if m.group(3).upper() != kind:
                raise ListingError(source, f"line {lineno}: syntax error: {m.group(1)} cannot be "
                                f"{m.group(3)}{m.group(4)}")
            cur = Block(kind=kind, name=m.group(2).upper(), number=int(m.group(4)), line=lineno)
            if any(b.kind == cur.kind and b.number == cur.number for b in blocks):
                raise ListingError(source, f"line {lineno}: {kind}{cur.number} defined twice")
            in_body, network = False, 0
            continue
        if not in_body and upper.startswith("VAR"):
            in_var = True           # a subroutine's local-variable declarations (L memory)
            continue
        if not in_body and in_var:
            if upper == "END_VAR":
                in_var = False
            continue
        if upper.startswith("END_"):
            want = {"OB": "END_ORGANIZATION_BLOCK", "SBR": "END_SUBROUTINE_BLOCK",
                    "INT": "END_INTERRUPT_BLOCK"}[cur.kind]
            if upper != want:
                raise ListingError(source, f"line {lineno}: syntax error: {code!r} closes a "
                                f"{cur.kind} block (expected {want})")
            blocks.append(cur)
            cur = None
            continue
        if upper.startswith("TITLE="):
            cur.title = code[6:].strip() if not in_body else cur.title
            continue
        if upper == "BEGIN":
            in_body, in_var = True, False
            continue
        m = _NETWORK_RE.match(line)
        if m:
            if not in_body:
                raise ListingError(source, f"line {lineno}: syntax error: Network before BEGIN")
            network = int(m.group(1))
            continue
        if not in_body or network == 0:
            raise ListingError(source, f"line {lineno}: syntax error: instruction {code!r} outside "
                            f"a network")
        parts = code.split(None, 1)
        mnemonic = parts[0].upper()
        if not _MNEMONIC_RE.match(mnemonic):
            raise ListingError(source, f"line {lineno}: syntax error: {parts[0]!r} is not a mnemonic")
        operands = _split_operands(parts[1].strip() if len(parts) > 1 else "", lineno)
        cur.statements.append(Statement(line=lineno, mnemonic=mnemonic, operands=operands,
                                        network=network))
    if cur is not None:
        raise ListingError(source, f"line {cur.line}: syntax error: block {cur.name} is never closed")
    if not any(b.kind == "OB" and b.number == 1 for b in blocks):
        raise ListingError(source, f"line 1: syntax error: no ORGANIZATION_BLOCK ...:OB1 (main program)")
    return Listing(blocks=blocks, symbols=symbols)
