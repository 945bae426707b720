"""The two template environments (C and STL) and their escapers.

A shaper document, a config file or a hand-edited manifest is untrusted: its strings must
never become code in the firmware. Both environments therefore escape *every* ``{{ }}``
expression by default (jinja2's ``finalize``): a string comes out in the target's comment
alphabet, so in a comment (or a C string literal) it can only ever be text. A value that
must be code — a component instance name, a register number, a table constant — has to pass
an explicit marker filter that validates it and returns :class:`Code`; the finalize hook
passes only that type through unchanged. Forgetting the marker in a code position yields
escaped text, which the strict build rejects, never injected code; and
``tests/test_firmware_escaping.py`` checks that every code-position expression of every
template carries a marker.

C markers:   ``|c_ident`` (a C identifier), ``|c_uint`` (a non-negative int),
             ``|c_hex(width)`` (a non-negative int in hex digits), ``|c_code`` (a
             :class:`Code` value built from validated numbers in Python).
STL markers: ``|stl_operand`` (an S7-200 operand such as I0.3, T32, VW100),
             ``|stl_int`` / ``|stl_signed`` (ints, ``+725`` form for the latter),
             ``|stl_hex(width)``, ``|stl_mnemonic(width)`` (a padded mnemonic).
"""

from __future__ import annotations

import functools

import re
from pathlib import Path

import jinja2

from shapegen.errors import UserError

#: Longest comment text a single value may produce (a hostile 1 MB "kind" stays one line).
MAX_TEXT = 200

_C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,62}$")
# S7-200 operands the listings use: bits (I0.3, V1.0, SM0.1), timers (T32), sized memory
# (VB0, VW100, VD26, SMB34, AC1), analog input words (AIW0) and the address-of form (&VB100).
_STL_OPERAND = re.compile(r"^&?(?:(?:I|Q|M|V|SM)\d{1,4}\.[0-7]|T\d{1,3}|C\d{1,3}|AC[0-3]"
                          r"|(?:V|SM|M|I|Q)[BWD]\d{1,4}|AIW\d{1,2})$")
_STL_MNEMONIC = re.compile(r"^[A-Z=+\-*/<>]{1,6}$")


class Code(str):
    """Text a validator produced for a code position; the only string finalize leaves as is."""


def _printable(text: str) -> str:
    """Printable ASCII only: anything else (newlines, tabs, NUL, non-ASCII) becomes '_'."""
    return "".join(ch if " " <= ch <= "~" else "_" for ch in text)


def _cap(text: str) -> str:
    return text if len(text) <= MAX_TEXT else text[:MAX_TEXT - 3] + "..."


def c_text(value) -> str:
    """``value`` as text that is inert inside a C block comment *and* a C string literal.

    One line of printable ASCII without ``*/`` or ``/*`` (close or, under -Wcomment, break the
    comment), backslash and double quote (end a string literal, continue a line), and ``??``
    (C99 trigraphs: ``??/`` is a backslash).
    """
    text = _printable(str(value)).replace("\\", "/").replace('"', "'")
    while True:
        fixed = text.replace("*/", "*_/").replace("/*", "/_*").replace("??", "?_?")
        if fixed == text:
            return _cap(text)
        text = fixed


def stl_text(value) -> str:
    """``value`` as text for an STL ``//`` comment or a TITLE: one line of printable ASCII
    (STEP 7-Micro/WIN's comment alphabet; a CR or LF would start a new statement)."""
    return _cap(_printable(str(value)))


def _finalize(escape):
    def finalize(value):
        if isinstance(value, Code):
            return str(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        return escape(value)
    return finalize


def _need_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise UserError(f"template: {what} needs a non-negative whole number, got {value!r}")
    return int(value)


def c_ident(value) -> Code:
    if not isinstance(value, str) or not _C_IDENT.match(value):
        raise UserError(f"template: {value!r} is not a C identifier (letters, digits, '_')")
    return Code(value)


def c_uint(value) -> Code:
    return Code(str(_need_int(value, "c_uint")))


def c_hex(value, width: int = 4) -> Code:
    return Code(f"{_need_int(value, 'c_hex'):0{int(width)}X}")


def c_code(value) -> Code:
    if not isinstance(value, Code):
        raise UserError(f"template: c_code takes only validated code, got {type(value).__name__}")
    return value


def stl_operand(value) -> Code:
    if not isinstance(value, str) or not _STL_OPERAND.match(value):
        raise UserError(f"template: {value!r} is not an S7-200 operand")
    return Code(value)


def stl_int(value) -> Code:
    return Code(str(_need_int(value, "stl_int")))


def stl_signed(value) -> Code:
    if isinstance(value, bool) or not isinstance(value, int):
        raise UserError(f"template: stl_signed needs a whole number, got {value!r}")
    return Code(f"{value:+d}")


def stl_hex(value, width: int = 4) -> Code:
    return Code(f"{_need_int(value, 'stl_hex'):0{int(width)}X}")


def stl_mnemonic(value, width: int = 6) -> Code:
    text = str(value).strip()
    if not _STL_MNEMONIC.match(text):
        raise UserError(f"template: {value!r} is not an STL mnemonic")
    return Code(f"{text:<{int(width)}}")


C_MARKERS = {"c_ident": c_ident, "c_uint": c_uint, "c_hex": c_hex, "c_code": c_code}
STL_MARKERS = {"stl_operand": stl_operand, "stl_int": stl_int, "stl_signed": stl_signed,
               "stl_hex": stl_hex, "stl_mnemonic": stl_mnemonic}


# One environment per template root (lru_cache): jinja2 then compiles each template once per
# process, not once per render (a tree renders ~10 of them; it still reloads a changed file).
@functools.lru_cache(maxsize=8)
def c_environment(root: Path) -> jinja2.Environment:
    """Templates of C sources under ``root``: every expression C-escaped unless marked."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(root)), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
                             autoescape=False, finalize=_finalize(c_text))
    env.filters.update(C_MARKERS)
    return env


@functools.lru_cache(maxsize=8)
def stl_environment(root: Path) -> jinja2.Environment:
    """Templates of STL listings under ``root``: every expression STL-escaped unless marked."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(root)), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, autoescape=False, finalize=_finalize(stl_text))
    env.filters.update(STL_MARKERS)
    return env
