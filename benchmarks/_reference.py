"""Where the paper's reference tables are: ``shared/reference`` next to (or above) the checkout."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def reference_dir() -> Path:
    for base in [ROOT, *ROOT.parents]:
        for cand in (base / "shared" / "reference", base.parent / "shared" / "reference"):
            if cand.is_dir():
                return cand
    raise SystemExit("cannot find shared/reference next to the checkout")
