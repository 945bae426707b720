"""One spelling of "quantise" in identifiers, docs and messages; the published names keep theirs.

docs/architecture.md (Glossary): the file ``quantization_report.json``, the manifest key
``quantization`` and the demo result key ``worst_v_per_band_quantized`` are interfaces other
tools read, so they keep the American spelling; everything else says quantise/quantisation.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("shapegen", "emulator", "firmware_templates", "docs", "tests", "benchmarks", ".ci",
           "README.md", "pyproject.toml")
OTHER = "quanti" + "z"          # built, so this file's own source does not match
# The published names (whole tokens: a quoted key, a file name, a result key).
FACES = re.compile(r"""quantization_report\.json|worst_v_per_band_quantized"""
                   r"""|(?P<q>["'`])quantization(?P=q)""")
# (The demo's split has landed: no file keeps the other spelling any more.)
ALLOWED_UNTIL_DEMO_SPLIT: set[tuple[str, str]] = set()


def _files():
    for name in SCANNED:
        p = ROOT / name
        paths = [p] if p.is_file() else sorted(p.rglob("*")) if p.is_dir() else []
        for f in paths:
            if f.is_file() and "__pycache__" not in f.parts and f.name != Path(__file__).name:
                yield f


def other_spellings():
    """(file:line, word) for every use of the other spelling outside the published names."""
    found = []
    for f in _files():
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue                     # binary or unreadable: no prose, no identifiers
        rel = f.relative_to(ROOT).as_posix()
        for n, line in enumerate(text.splitlines(), 1):
            for m in re.finditer(r"\w*" + OTHER + r"\w*", FACES.sub("", line), re.IGNORECASE):
                if (rel, m.group(0)) not in ALLOWED_UNTIL_DEMO_SPLIT:
                    found.append((f"{rel}:{n}", m.group(0)))
    return found


def test_one_spelling_outside_the_published_names():
    assert other_spellings() == []


def test_the_check_sees_the_other_spelling(tmp_path, monkeypatch):
    # The scanner must flag an identifier and prose, and pass the published names.
    (tmp_path / "shapegen").mkdir()
    (tmp_path / "shapegen" / "m.py").write_text(
        f'def {OTHER}e(x):  # {OTHER.capitalize()}ation of x\n'
        f'    return {{"{OTHER}ation": 1, "f": "{OTHER}ation_report.json"}}\n', encoding="utf-8")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert [w for _, w in other_spellings()] == [f"{OTHER}e", f"{OTHER.capitalize()}ation"]
