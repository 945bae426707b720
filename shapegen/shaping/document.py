"""The shaper document (interfaces.md): JSON ``shapegen.shaper/1`` or a CSV ``amplitude,time_s``.

A shaper is a pair of arrays: impulse times (s, sorted, first at 0) and amplitudes.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from shapegen._version import __version__
from shapegen.errors import UserError, lead
from shapegen.fileio import parse_json, read_user_text, write_json_atomic
from shapegen.settings.config import check_range

FORMAT = "shapegen.shaper/1"
# Impulses closer than this are the same instant (merging after convolution, reading files).
TIME_EPS_S = 1e-9
# More impulses than any controller table holds by far (PSoC 128, S7-200 1000): a bigger file is
# a mistake, and refusing it keeps a 100 MB CSV from being parsed for minutes.
MAX_IMPULSES = 100_000


def is_unity_magnitude(amplitudes: np.ndarray, atol: float = 1e-9) -> bool:
    """True iff every running sum of the amplitudes is 0 or 1 (a bang–off–bang command)."""
    a = np.asarray(amplitudes, dtype=float)
    if a.size == 0:
        return False
    s = np.cumsum(a)
    return bool(np.all((np.abs(s) < atol) | (np.abs(s - 1.0) < atol)))


def min_interval_s(times_s: np.ndarray) -> float | None:
    t = np.asarray(times_s, dtype=float)
    return float(np.min(np.diff(t))) if t.size > 1 else None


def shaper_document(times_s, amplitudes, **extra: Any) -> dict:
    """Build the JSON document for a shaper; ``extra`` adds provenance and figures.

    Parameters
    ----------
    times_s, amplitudes : array_like
        The impulses (sorted, the first at 0).
    **extra
        Further keys of the document (provenance, bands, figures).

    Returns
    -------
    dict
        The ``shapegen.shaper/1`` document (interfaces.md).
    """
    t = np.asarray(times_s, dtype=float)
    a = np.asarray(amplitudes, dtype=float)
    doc = {
        "format": FORMAT,
        "impulses": [{"time_s": float(round(ti, 12)), "amplitude": float(round(ai, 12))}
                     for ti, ai in zip(t, a)],
        "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
        "unity_magnitude": is_unity_magnitude(a),
        "min_interval_s": min_interval_s(t),
        "shapegen_version": __version__,
    }
    doc.update(extra)
    return doc


def _validate(times: np.ndarray, amps: np.ndarray, where: str) -> None:
    if times.size == 0:
        raise UserError(f"{where}: no impulses", param=lead(where))
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(amps))):
        raise UserError(f"{where}: times and amplitudes must be finite numbers", param=lead(where))
    if np.any(np.diff(times) < 0):
        raise UserError(f"{where}: impulse times must be sorted in increasing order", param=lead(where))
    if abs(times[0]) > 1e-9:
        raise UserError(f"{where}: the first impulse must be at time 0 (got {times[0]:g} s)", param=lead(where))
    check_range("impulse_time_s", float(times[-1]), f"{where}: time_s")
    check_range("impulse_amplitude", float(np.max(np.abs(amps))), f"{where}: amplitude")


# Where a document states its design basis (the render's quantisation report evaluates V there).
_BASIS_FREQ_KEYS = ("design_frequencies_hz", "frequencies_hz", "freqs_hz", "freq_hz", "f_hz")
_BASIS_BAND_KEYS = ("bands_hz", "design_bands_hz", "bands", "band_hz")


def _check_basis(meta: dict, where: str) -> None:
    """Numbers of the design basis a reader will compute with must be frequencies in range
    (a band up to 1e300 Hz would make the report's frequency grid unbounded)."""
    for scope, table in (("", meta), ("design.", meta.get("design"))):
        if not isinstance(table, dict):
            continue
        for key in _BASIS_FREQ_KEYS + _BASIS_BAND_KEYS:
            stack = [table.get(key)]
            while stack:
                v = stack.pop()
                if isinstance(v, dict):
                    stack += list(v.values())
                elif isinstance(v, list):
                    stack += v
                elif isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
                    check_range("frequency_hz", float(v), f"{where}: {scope}{key}")


def parse_shaper_text(text: str, where: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """Parse a shaper document (JSON) or CSV; ``where`` names the file in errors."""
    text = text.removeprefix("\ufeff")  # Excel's "CSV UTF-8" starts with a byte-order mark
    stripped = text.lstrip()
    if stripped[:1] in ("{", "[") or where.lower().endswith(".json"):
        doc = parse_json(text, where, top=dict)
        if doc.get("format") != FORMAT:
            raise UserError(f"{where}: not a {FORMAT} document (format = {doc.get('format')!r})", param=lead(where))
        try:
            imp = doc["impulses"]
            if len(imp) > MAX_IMPULSES:
                raise UserError(f"{where}: more than {MAX_IMPULSES} impulses", param=lead(where))
            times = np.array([float(i["time_s"]) for i in imp])
            amps = np.array([float(i["amplitude"]) for i in imp])
        except (KeyError, TypeError, ValueError):
            raise UserError(f"{where}: 'impulses' must be a list of {{time_s, amplitude}}", param=lead(where)) from None
        meta = {k: v for k, v in doc.items() if k not in ("impulses",)}
        _check_basis(meta, where)
    else:
        reader = csv.DictReader(io.StringIO(text))
        times_l, amps_l = [], []
        lineno = 1
        try:
            fields = [f.strip() for f in (reader.fieldnames or [])]
            if "amplitude" not in fields or "time_s" not in fields:
                raise UserError(f"{where}: CSV needs columns 'amplitude' and 'time_s'", param=lead(where))
            for lineno, row in enumerate(reader, start=2):
                row = {k.strip(): v for k, v in row.items() if k is not None}
                try:
                    amps_l.append(float(row["amplitude"]))
                    times_l.append(float(row["time_s"]))
                except (TypeError, ValueError, AttributeError):
                    raise UserError(f"{where}:{lineno}: amplitude and time_s must be numbers", param=lead(where)) from None
                if len(times_l) > MAX_IMPULSES:
                    raise UserError(f"{where}: more than {MAX_IMPULSES} impulses", param=lead(where))
        except csv.Error as exc:
            # csv's own limit (131 072 characters a field) is the field cap; no shaper needs it.
            raise UserError(f"{where}:{lineno + 1}: not a readable CSV row ({exc})", param=lead(where)) from None
        times, amps, meta = np.array(times_l), np.array(amps_l), {"source": where}
    _validate(times, amps, where)
    return times, amps, meta


def load_shaper(path: str | Path, option: str = "SHAPER") -> tuple[np.ndarray, np.ndarray, dict]:
    """Read a shaper file (JSON document or CSV). Errors name ``option`` and the file.

    Parameters
    ----------
    path : str or Path
        A ``shapegen.shaper/1`` JSON document or a CSV with columns ``amplitude,time_s``.
    option : str
        How errors name the file (the option or argument it came from).

    Returns
    -------
    times_s, amplitudes : ndarray
        The impulses.
    meta : dict
        The document's other keys (empty for a CSV).
    """
    return parse_shaper_text(read_user_text(path, option, kind="shaper"), f"{option} {path}")


def save_shaper(path: str | Path, doc: dict, option: str = "out") -> None:
    """Write a shaper document atomically (temp file + rename).

    Parameters
    ----------
    path : str or Path
        The output file.
    doc : dict
        A document from :func:`shaper_document`.
    option : str
        How errors name the file.

    Returns
    -------
    None
    """
    write_json_atomic(path, doc, option)
