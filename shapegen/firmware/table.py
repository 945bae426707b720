"""The toggle table a controller stores: a unity-magnitude shaper quantised to the timer grid.

The paper's implementation (§3, §5) keeps only the switching instants t_i of the press
transition; the controller toggles its run output when press + t_i (and, for the release,
release + t_i) is reached. On a timer of period Δ the instants become integer ticks
k_i = round(t_i / Δ), so the executed command is the shaper with impulses at k_i Δ. This
module builds that table (ticks, CRC, minimum safe hold, the controller's acceptance rule) and
finds the design basis its quantisation report is evaluated on; the grid itself (rounding,
safe hold, the report) is :mod:`shapegen.shaping.grid`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shapegen._version import __version__
from shapegen.crc import table_crc
from shapegen.errors import UserError, lead
from shapegen.shaping.grid import min_safe_hold_ticks, quantise_to_ticks, table_quantisation_report

from shapegen.settings.config import PAPER_BANDS_HZ  # the paper's eqs. (21)-(22), defined once

# Wrap-safe tick comparisons ((int32_t)(a - b) < 0) hold for spans below 2^31 ticks.
MAX_SPAN_TICKS = 2**31 - 1

# Metadata keys a shaper document may use for its design basis (first match wins).
_FREQ_KEYS = ("design_frequencies_hz", "frequencies_hz", "freqs_hz", "freq_hz", "f_hz")
_BAND_KEYS = ("bands_hz", "design_bands_hz", "bands", "band_hz")
_KIND_KEYS = ("kind", "shaper", "shaper_kind", "method")


@dataclass(frozen=True)
class ToggleTable:
    """A quantised unity-magnitude table, ready to render.

    Attributes
    ----------
    toggle_ticks : tuple of int
        Press-transition toggle instants in ticks, ``toggle_ticks[0] == 0``, strictly increasing.
    tick_us : int
        Timer tick period in microseconds.
    crc : int
        CRC-16/CCITT-FALSE of the table image (:func:`shapegen.crc.table_crc`).
    min_safe_hold_ticks : int
        Every hold of at least this many ticks keeps the maneuver command in {0, 1}.
    provenance : dict
        Shaper kind, design basis, source, shapegen version.
    report : dict
        The quantisation report
        (:func:`shapegen.shaping.grid.table_quantisation_report`).
    """

    toggle_ticks: tuple
    tick_us: int
    crc: int
    min_safe_hold_ticks: int
    provenance: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)

    @property
    def count(self) -> int:
        return len(self.toggle_ticks)

    @property
    def tick_s(self) -> float:
        return self.tick_us * 1e-6

    @property
    def amplitudes(self) -> np.ndarray:
        """+1, −1, +1, ...: the impulses of a unity-magnitude table."""
        return np.where(np.arange(self.count) % 2 == 0, 1.0, -1.0)


def table_refusal(ticks, capacity: int | None = None) -> str | None:
    """Why a table of integer ticks cannot be a controller's toggle table, or None.

    The one acceptance rule: :func:`build_table` applies it to every table it renders, and
    the controller applies the same rule to an uploaded table and to an EEPROM image
    (``sg_table_acceptable`` in shaper_core.c; a property test compares the two): an odd
    count of at least one (a unity-magnitude table ends ON), at most ``capacity``, first
    instant 0, strictly increasing, and the last instant plus the minimum safe hold within
    the 2^31-tick range of wrap-safe tick arithmetic.
    """
    k = [int(x) for x in ticks]
    if not k or len(k) % 2 == 0:
        return f"{len(k)} toggles: a unity-magnitude table has an odd number of toggles"
    if capacity is not None and len(k) > capacity:
        return f"{len(k)} toggles exceed the target's table capacity of {capacity}"
    if k[0] != 0:
        return f"the first toggle is at tick {k[0]}, not 0"
    bad = next((i for i in range(1, len(k)) if k[i] <= k[i - 1]), None)
    if bad is not None:
        return f"toggles {bad - 1} and {bad} are not strictly increasing ({k[bad - 1]}, {k[bad]})"
    hold = min_safe_hold_ticks(k)
    if k[-1] + hold > MAX_SPAN_TICKS:
        return (f"the table spans {k[-1]} ticks (plus a {hold}-tick safe hold), beyond the "
                f"2^31-tick range of wrap-safe tick arithmetic")
    return None


def _check_unity_magnitude(amplitudes: np.ndarray, where: str) -> None:
    expected = np.where(np.arange(amplitudes.size) % 2 == 0, 1.0, -1.0)
    if amplitudes.size % 2 == 0 or not np.allclose(amplitudes, expected, atol=1e-9):
        raise UserError(f"{where}: not a unity-magnitude shaper (the amplitudes must alternate "
                        f"+1, -1, ..., +1; a toggle table cannot execute other amplitudes)", param=lead(where))


def design_basis(meta: dict) -> dict:
    """Where to evaluate V after quantisation: the document's design frequencies or bands,
    else the paper's bands (eq. 21/22). Returns ``{"basis", "frequencies_hz", "bands_hz"}``."""
    def _floats(v):
        return [float(x) for x in (v if isinstance(v, (list, tuple)) else [v])]

    freqs, bands = [], []
    # `shapegen design` nests its basis in "design" ({"freqs_hz": ...} or {"bands_hz": ...})
    meta = {**meta, **meta["design"]} if isinstance(meta.get("design"), dict) else meta
    for key in _BAND_KEYS:
        if key in meta:
            try:
                raw = meta[key]
                raw = raw.values() if isinstance(raw, dict) else raw
                bands = [tuple(_floats(b))[:2] for b in raw]
                bands = [b for b in bands if len(b) == 2 and 0 < b[0] <= b[1]]
            except (TypeError, ValueError):
                bands = []
            if bands:
                break
    for key in _FREQ_KEYS:
        if key in meta:
            try:
                freqs = [f for f in _floats(meta[key]) if f > 0 and math.isfinite(f)]
            except (TypeError, ValueError):
                freqs = []
            if freqs:
                break
    if bands or freqs:
        what = " and ".join(w for w, have in (("design frequencies", freqs), ("design bands", bands)) if have)
        return {"basis": f"the shaper document's {what}", "frequencies_hz": freqs, "bands_hz": bands}
    return {"basis": "paper bands eq. (21)/(22) (the shaper document names no design basis)",
            "frequencies_hz": [], "bands_hz": [list(b) for b in PAPER_BANDS_HZ]}


def build_table(times_s, amplitudes, meta: dict | None, tick_us: int, *,
                capacity: int | None = None, where: str = "SHAPER",
                param: str = "tick_us", source: str | None = None) -> ToggleTable:
    """Quantise a unity-magnitude shaper to the tick grid and describe the result.

    Parameters
    ----------
    times_s, amplitudes : array_like
        The shaper's impulses (sorted, first at 0).
    meta : dict or None
        The shaper document's other fields (kind, design frequencies/bands, source).
    tick_us : int
        Timer tick period in µs.
    capacity : int, optional
        Largest number of toggles the target stores; a longer table is a UserError.
    where : str
        Names the shaper in errors, e.g. ``"SHAPER band.json"``.
    param : str
        Names the tick in errors (the parameter, or a label).
    source : str, optional
        The file the shaper was read from: ``provenance["source"]``. Without it, the
        document's own ``source`` field (if any).

    Raises
    ------
    UserError
        Not unity-magnitude, two toggles on one tick, longer than ``capacity``, or a table
        spanning more ticks than wrap-safe arithmetic allows.
    """
    meta = dict(meta or {})
    t = np.asarray(times_s, float)
    a = np.asarray(amplitudes, float)
    _check_unity_magnitude(a, where)
    if capacity is not None and t.size > capacity:
        raise UserError(f"{where}: {t.size} toggles exceed the target's table capacity of "
                        f"{capacity}", param=lead(where))
    tick_s = tick_us * 1e-6
    ticks = quantise_to_ticks(t, tick_s, param)
    hold = min_safe_hold_ticks(ticks)
    if ticks[-1] + hold > MAX_SPAN_TICKS:
        raise UserError(f"{param}: at {tick_us} us the table spans {int(ticks[-1])} ticks "
                        f"(plus a {hold}-tick safe hold), beyond the 2^31-tick range of wrap-safe "
                        f"tick arithmetic; use a coarser tick", param=param)
    refusal = table_refusal(ticks, capacity)
    if refusal is not None:    # the checks above name the tick; this is the whole rule
        raise UserError(f"{where}: {refusal}", param=lead(where))
    basis = design_basis(meta)
    design = meta.get("design") if isinstance(meta.get("design"), dict) else {}
    damping = design.get("damping", meta.get("damping", 0.0))
    damping = float(damping) if isinstance(damping, (int, float)) and 0 <= damping < 1 else 0.0
    report = table_quantisation_report(t, ticks, tick_s, basis, damping)
    kind_src = {**meta, **design}
    kind = next((str(kind_src[k]) for k in _KIND_KEYS if kind_src.get(k) and k != "method"),
                "band-guaranteed UM" if design.get("mode") == "band" else "unity-magnitude")
    provenance = {
        "shaper_kind": kind,
        "source": str(source if source is not None else meta.get("source", "")) or None,
        "design_basis": basis["basis"],
        "frequencies_hz": basis["frequencies_hz"],
        "bands_hz": [list(b) for b in basis["bands_hz"]],
        "damping": damping,
        "v_max_quantised": report["v_max_quantised"],
        "duration_s": float(t[-1]),
        "shapegen_version": __version__,
    }
    return ToggleTable(toggle_ticks=tuple(int(k) for k in ticks), tick_us=int(tick_us),
                       crc=table_crc(ticks), min_safe_hold_ticks=hold,
                       provenance=provenance, report=report)
