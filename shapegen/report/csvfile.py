"""The CSV files next to the report: one row per dict, the first row's keys as the header.

A missing value (None) is an empty field, never "None" or 0, so a spreadsheet shows the gap.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from shapegen.fileio import write_text_atomic


def write_csv(path: Path, rows: list[dict]) -> None:
    """Write ``rows`` to ``path`` atomically; no rows, no file (nothing to show is not a table)."""
    if not rows:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    write_text_atomic(path, buf.getvalue())
