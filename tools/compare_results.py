"""Compare two demo ``results.json`` documents apart from their timing fields.

    python3 tools/compare_results.py BEFORE/results.json AFTER/results.json [--ignore PATTERN ...]

Exit 0 when equal, 1 with one line per difference (its JSON pointer, RFC 6901), 2 on a file that
cannot be read. Why a tool of its own: a refactoring of the pipeline must leave every computed
number as it was, and ``diff`` on two JSON files drowns that in the wall-clock times that change
on every run. Values are compared exactly (``--rel-tol`` loosens floats on purpose, never by
default): a result that moves in its last bit is a change worth seeing.

What counts as timing (ignored): the ``timing_s`` block, and any key whose name says it is a
wall-clock or CPU measurement or a date (``wall_s``, ``cpu_s``, ``elapsed_s``, ``*_date``,
``generated_at`` ...). ``duration_s`` is NOT timing here: it is a command's physical length.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Iterator

# Key names that hold measurements of the run, not results of the computation.
# (``cpu_clock_hz`` is a clock rate, so only a time in seconds of wall/CPU/elapsed counts.)
TIMING_KEY = re.compile(r"^(timing_s|generated_at|timestamp)$|(^|_)date$"
                        r"|(^|_)(wall|cpu|elapsed|runtime)(_time)?_s$")


def escape(key: Any) -> str:
    """One reference token of a JSON pointer (RFC 6901: ``~`` → ``~0``, ``/`` → ``~1``)."""
    return str(key).replace("~", "~0").replace("/", "~1")


def is_timing(pointer: str, ignore: tuple[str, ...] = ()) -> bool:
    """True for a pointer the comparison skips: a timing key on its path, or a user pattern."""
    tokens = [t.replace("~1", "/").replace("~0", "~") for t in pointer.split("/")[1:]]
    if any(TIMING_KEY.search(t) for t in tokens):
        return True
    return any(fnmatch.fnmatchcase(pointer, pat) for pat in ignore)


def _equal(a: Any, b: Any, rel_tol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if rel_tol and isinstance(a, float) and isinstance(b, float) and math.isfinite(a):
            return math.isclose(a, b, rel_tol=rel_tol, abs_tol=0.0)
        return type(a) is type(b) and a == b
    return type(a) is type(b) and a == b


def differences(a: Any, b: Any, pointer: str = "", ignore: tuple[str, ...] = (),
                rel_tol: float = 0.0) -> Iterator[str]:
    """Every difference between ``a`` and ``b`` as ``"POINTER: what"`` (timing fields skipped)."""
    if pointer and is_timing(pointer, ignore):
        return
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            p = f"{pointer}/{escape(k)}"
            if k not in b:
                if not is_timing(p, ignore):
                    yield f"{p}: only in the first document"
            else:
                yield from differences(a[k], b[k], p, ignore, rel_tol)
        for k in b:
            p = f"{pointer}/{escape(k)}"
            if k not in a and not is_timing(p, ignore):
                yield f"{p}: only in the second document"
        return
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{pointer}/{i}", ignore, rel_tol)
        if len(a) != len(b):
            yield f"{pointer or '/'}: {len(a)} items vs {len(b)}"
        return
    if not _equal(a, b, rel_tol):
        yield f"{pointer or '/'}: {_short(a)} != {_short(b)}"


def _short(v: Any) -> str:
    text = json.dumps(v)
    return text if len(text) <= 80 else text[:77] + "..."


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("first", type=Path)
    ap.add_argument("second", type=Path)
    ap.add_argument("--ignore", action="append", default=[], metavar="PATTERN",
                    help="also skip pointers matching this fnmatch pattern (e.g. '/files*')")
    ap.add_argument("--rel-tol", type=float, default=0.0,
                    help="compare floats to this relative tolerance (default: exactly)")
    args = ap.parse_args(argv)
    docs = []
    for path in (args.first, args.second):
        try:
            docs.append(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            print(f"compare_results: {path}: {exc}", file=sys.stderr)
            return 2
    diffs = list(differences(*docs, ignore=tuple(args.ignore), rel_tol=args.rel_tol))
    for d in diffs:
        print(d)
    print(f"{len(diffs)} difference(s) apart from timing fields" if diffs
          else "equal apart from timing fields", file=sys.stderr)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
