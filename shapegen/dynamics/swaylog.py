"""Measured sway logs (CSV): one time column, signals with their unit in the column name.

A log is what a commissioning engineer brings back from the crane: an inclinometer on the
spreader (``phi_deg``), a camera tracking the container (``sway_m``), an accelerometer
(``accel_m_s2``), the bench controller's trace. The unit is the suffix of the column name, so a
value is never misread in the wrong unit; a suffix that is not in :data:`SIGNAL_UNITS` is an
error naming the column. Values are converted to SI (rad, m, m/s, m/s², rad/s).

What a real logger produces is accepted and cleaned, not refused: uneven sampling (the time
column is used as it is), missing rows and empty or ``nan`` cells (dropouts), a sensor that
saturates (runs of samples stuck at the record's extreme value are dropped). What cannot be
cleaned is refused with the file, the column and the line: no time column, time that does not
increase, text in a number column, a hole longer than :data:`MAX_HOLE_FRACTION` of the record.

A log may carry the hoisting length as a column ``hoisting_length_m`` (its median is used).
Lines starting with ``#`` are comments.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

from shapegen.errors import UserError, lead
from shapegen.fileio import read_user_text

#: Time column: ``time_<unit>`` or ``t_<unit>``; its factor to seconds.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0}
TIME_NAMES = ("time", "t", "timestamp")
#: Signal unit suffix → (factor to SI, SI unit). Longest suffix first when matching.
SIGNAL_UNITS = {
    "deg": (math.pi / 180.0, "rad"), "rad": (1.0, "rad"), "mrad": (1e-3, "rad"),
    "m": (1.0, "m"), "cm": (1e-2, "m"), "mm": (1e-3, "m"),
    "m_s": (1.0, "m/s"), "mm_s": (1e-3, "m/s"),
    "m_s2": (1.0, "m/s²"), "mm_s2": (1e-3, "m/s²"), "g": (9.80665, "m/s²"),
    "deg_s": (math.pi / 180.0, "rad/s"), "rad_s": (1.0, "rad/s"),
}
LENGTH_COLUMN = "hoisting_length_m"
#: A hole (dropout or NaN run) longer than this fraction of the record is refused: the fit would
#: be two short records glued together, and a logger that lost that much is worth a second look.
MAX_HOLE_FRACTION = 0.10
#: A sensor stuck at the record's extreme for this many samples or more is saturated there.
SATURATION_RUN = 3
MIN_SAMPLES = 50


@dataclass(frozen=True)
class SwayLog:
    """One signal of one log, cleaned: only the valid samples, in SI units."""

    file: str
    signal: str                     # the column name as written
    unit: str                       # SI unit of ``values``
    t_s: np.ndarray
    values: np.ndarray
    hoisting_length_m: float | None
    rows: int                       # data rows in the file
    dropped: int                    # samples removed (empty, NaN, saturated)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


def split_unit(column: str, units=SIGNAL_UNITS) -> tuple[str, str] | None:
    """``"accel_m_s2"`` → ``("accel", "m_s2")``; None when no known unit ends the name."""
    for unit in sorted(units, key=len, reverse=True):
        if column.endswith("_" + unit) and len(column) > len(unit) + 1:
            return column[: -len(unit) - 1], unit
    return None


def _time_column(columns: list[str], where: str) -> tuple[int, float]:
    for i, c in enumerate(columns):
        parts = split_unit(c, TIME_UNITS)
        if parts and parts[0].lower() in TIME_NAMES:
            return i, TIME_UNITS[parts[1]]
    bare = [c for c in columns if c.lower() in TIME_NAMES]
    if bare:
        raise UserError(f"{where}: column {bare[0]}: the time column needs its unit in the name "
                        f"(time_s, time_ms or time_us)", param=lead(where))
    raise UserError(f"{where}: no time column (a column named time_s, time_ms or time_us; "
                    f"columns: {', '.join(columns) or 'none'})", param=lead(where))


def _number(text: str, where: str, lineno: int, column: str) -> float:
    s = text.strip()
    if not s or s.lower() in ("nan", "na", "null", "-"):
        return math.nan
    try:
        return float(s)
    except ValueError:
        raise UserError(f"{where}:{lineno}: column {column}: {s!r} is not a number", param=lead(where)) from None


def _saturated(y: np.ndarray) -> np.ndarray:
    """Mask of samples inside runs (≥ SATURATION_RUN) stuck at the finite max or min."""
    out = np.zeros(y.size, dtype=bool)
    finite = np.isfinite(y)
    if not finite.any():
        return out
    for extreme in (np.max(y[finite]), np.min(y[finite])):
        at = y == extreme
        # run lengths of consecutive True
        edges = np.diff(np.concatenate([[0], at.astype(int), [0]]))
        for start, stop in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            if stop - start >= SATURATION_RUN:
                out[start:stop] = True
    return out


def parse_log(text: str, file: str, signal: str | None = None,
              hoisting_length_m: float | None = None) -> SwayLog:
    """Parse one CSV log; ``signal`` picks the column (default: the first signal column)."""
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), start=1)
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise UserError(f"{file}: empty log (no header line)")
    try:
        rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in lines))))
    except csv.Error as exc:  # csv's field cap (131 072 characters): no log column needs it
        raise UserError(f"{file}: not a readable CSV log ({exc})") from None
    columns = [c.strip() for c in rows[0]]
    ti, t_factor = _time_column(columns, file)
    if signal is not None:
        if signal not in columns:
            raise UserError(f"signal: {file} has no column {signal!r} (columns: {', '.join(columns)})", param="signal")
        si = columns.index(signal)
        if si == ti:
            raise UserError(f"signal: {signal} is the time column of {file}", param="signal")
    else:
        rest = [i for i, c in enumerate(columns) if i != ti and c != LENGTH_COLUMN and c]
        if not rest:
            raise UserError(f"{file}: no signal column besides {columns[ti]}")
        si = rest[0]
    name = columns[si]
    parts = split_unit(name)
    if parts is None:
        raise UserError(f"{file}: column {name}: unit not understood (the name must end in one of "
                        f"_{', _'.join(SIGNAL_UNITS)}; pick another column with --signal)")
    factor, si_unit = SIGNAL_UNITS[parts[1]]
    li = columns.index(LENGTH_COLUMN) if LENGTH_COLUMN in columns else None

    n = len(rows) - 1
    t = np.empty(n)
    y = np.empty(n)
    ell = np.full(n, np.nan)
    line_of = [ln for ln, _ in lines[1:]]
    for k, row in enumerate(rows[1:]):
        lineno = line_of[k]
        if len(row) <= max(ti, si):
            raise UserError(f"{file}:{lineno}: {len(row)} fields, the header has {len(columns)}")
        t[k] = _number(row[ti], file, lineno, columns[ti])
        if not math.isfinite(t[k]):
            raise UserError(f"{file}:{lineno}: column {columns[ti]}: time is missing")
        y[k] = _number(row[si], file, lineno, name)
        if li is not None and li < len(row):
            ell[k] = _number(row[li], file, lineno, LENGTH_COLUMN)
    t *= t_factor
    back = np.nonzero(np.diff(t) <= 0)[0]
    if back.size:
        k = int(back[0])
        raise UserError(f"{file}:{line_of[k + 1]}: column {columns[ti]}: time does not increase "
                        f"({t[k + 1] / t_factor:g} after {t[k] / t_factor:g})")
    if n < MIN_SAMPLES:
        raise UserError(f"{file}: {n} samples; identification needs at least {MIN_SAMPLES}")

    valid = np.isfinite(y) & ~_saturated(y)
    if valid.sum() < MIN_SAMPLES:
        raise UserError(f"{file}: column {name}: only {int(valid.sum())} valid samples")
    tv = t[valid]
    record = float(t[-1] - t[0])
    # The longest stretch without a valid sample, counting the record's ends (a signal that
    # starts late is a clipped start: the record simply begins there).
    gaps = np.diff(tv)
    dt = float(np.median(np.diff(t)))
    k = int(np.argmax(gaps)) if gaps.size else 0
    if gaps.size and gaps[k] - dt > MAX_HOLE_FRACTION * record:
        lo = int(np.searchsorted(t, tv[k], side="right"))
        hi = int(np.searchsorted(t, tv[k + 1], side="left")) - 1
        raise UserError(f"{file}: column {name}: no valid sample for {gaps[k]:.3g} s "
                        f"(t = {tv[k]:g}…{tv[k + 1]:g} s, lines {line_of[lo]}–{line_of[hi]}), more "
                        f"than {100 * MAX_HOLE_FRACTION:g} % of the {record:.3g} s record: cut the "
                        f"record there or log again")
    length = hoisting_length_m
    if li is not None:
        finite = ell[np.isfinite(ell)]
        if finite.size == 0:
            raise UserError(f"{file}: column {LENGTH_COLUMN}: no values")
        if length is None:
            length = float(np.median(finite))
    if length is not None and not (math.isfinite(length) and length > 0):
        raise UserError(f"{file}: {LENGTH_COLUMN}: must be a positive length, got {length!r}")
    return SwayLog(file, name, si_unit, tv, y[valid] * factor, length, n, int(n - valid.sum()))


def read_log(path: str, signal: str | None = None, hoisting_length_m: float | None = None) -> SwayLog:
    """Read and clean one log file (UserError naming the file on any problem)."""
    return parse_log(read_user_text(path, "LOG", encoding="utf-8-sig", kind="log"), str(path), signal,
                     hoisting_length_m)


def log_csv(t_s, values, column: str = "sway_m", hoisting_length_m: float | None = None,
            time_column: str = "time_s", fmt: str = "%.9g") -> str:
    """A log's CSV text (what the tests and the docs' example write); NaN values stay empty."""
    buf = io.StringIO()
    head = [time_column, column] + ([LENGTH_COLUMN] if hoisting_length_m is not None else [])
    buf.write(",".join(head) + "\n")
    for ti, yi in zip(np.asarray(t_s, float), np.asarray(values, float)):
        cells = [fmt % ti, "" if not math.isfinite(yi) else fmt % yi]
        if hoisting_length_m is not None:
            cells.append(f"{hoisting_length_m:g}")
        buf.write(",".join(cells) + "\n")
    return buf.getvalue()
