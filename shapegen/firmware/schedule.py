"""Firmware for a hoist-length schedule (``shapegen render SCHEDULE``): one toggle table per
segment plus the full-envelope command as the fallback, and the segment boundaries in
millimetres of hoisting length.

The fallback is the tree's ordinary table (``sg_default_table``, the manifest's top-level
``toggle_ticks``), so everything that reads a rendered tree (build, emulate, the bench) keeps
working; the segments are in ``shaper_schedule_table.{h,c}`` and the manifest's
``schedule``. The selection rule (shaper_schedule.h) is mirrored by :func:`segment_for_mm` so
that tests and the emulator can check the C against it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from shapegen.errors import UserError, lead
from shapegen.firmware.table import ToggleTable, build_table
from shapegen.settings.ranges import check_range
from shapegen.shaping.grid import ticks_to_cover
from shapegen.shaping.schedule import edges_m

SCHEDULE_FORMAT = "shapegen.schedule/1"
_C_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
HOIST_MM_MAX = 0xFFFFFF     # frame bits 0-23 (main.c)
HOIST_ERROR_BIT = 1 << 31   # frame bit 31: the encoder's error flag


@dataclass(frozen=True)
class HoistEncoder:
    """How main.c reads the hoisting length.

    Attributes
    ----------
    instance : str
        PSoC Creator component instance of the encoder interface (an SPI Master reading an
        SSI absolute encoder): ``<instance>_GetRxBufferSize()`` non-zero means a frame waits.
    read : str or None
        The call that returns one frame as a uint32 (bits 0-23 millimetres, bit 31 the
        encoder's error flag); default ``<instance>_ReadRxData``.
    max_age_ms : float
        A reading older than this selects the fallback table.
    """

    instance: str = "HoistEnc"
    read: str | None = None
    max_age_ms: float = 20.0

    @property
    def read_call(self) -> str:
        return self.read or f"{self.instance}_ReadRxData"

    def validate(self) -> None:
        if not _C_IDENT.match(self.instance):
            raise UserError(f"hoist_encoder: {self.instance!r} is not a valid PSoC Creator instance name", param="hoist_encoder")
        if not _C_IDENT.match(self.read_call):
            raise UserError(f"hoist_read: {self.read_call!r} is not a C function name", param="hoist_read")
        if not (isinstance(self.max_age_ms, (int, float)) and math.isfinite(self.max_age_ms)
                and self.max_age_ms > 0):
            raise UserError(f"hoist_max_age_ms: must be a positive number, got {self.max_age_ms!r}", param="hoist_max_age_ms")
        # the schema's range ([hoist_psoc5lp] max_age_ms), also for a library caller
        check_range("max_age_ms", self.max_age_ms, "hoist_max_age_ms")


def is_schedule(doc) -> bool:
    return isinstance(doc, dict) and doc.get("format") == SCHEDULE_FORMAT


def peek_schedule(path, option: str = "SHAPER") -> dict | None:
    """The checked schedule document in ``path``, or None if the file is not a schedule (a
    shaper document or CSV, read by the caller as before)."""
    from shapegen.fileio import parse_json, read_user_text
    from shapegen.shaping.schedule import check_schedule

    text = read_user_text(path, option, kind="shaper")
    if not text.lstrip().startswith("{"):
        return None            # a CSV, or JSON the shaper reader refuses in its own words
    doc = parse_json(text, f"{option} {path}")   # nesting limit, finite numbers, one line
    if not is_schedule(doc):
        return None
    return check_schedule(doc, f"{option} {path}")


def _impulses(entry: dict):
    imps = entry["impulses"]
    return [float(i["time_s"]) for i in imps], [float(i["amplitude"]) for i in imps]


def _meta(entry: dict, doc: dict) -> dict:
    """The shaper-document metadata of a schedule entry: its bands are the design basis."""
    design = doc.get("design") if isinstance(doc.get("design"), dict) else {}
    return {"design": {"mode": "band", "bands_hz": entry.get("bands_hz"), "vtol": design.get("vtol"),
                       "damping": design.get("damping", 0.0)},
            "bands_hz": entry.get("bands_hz")}


def bounds_mm(doc: dict, where: str) -> list[int]:
    """Segment boundaries in whole millimetres (the encoder's resolution), strictly increasing."""
    mm = [int(round(float(e) * 1000.0)) for e in edges_m(doc["segments"])]
    for i in range(1, len(mm)):
        if mm[i] <= mm[i - 1]:
            raise UserError(f"{where}: segment {i}: narrower than the encoder's 1 mm resolution", param=lead(where))
    if mm[-1] > HOIST_MM_MAX or mm[0] < 0:
        raise UserError(f"{where}: segment {len(mm) - 1}: beyond the encoder frame's "
                        f"{HOIST_MM_MAX} mm", param=lead(where))
    return mm


def segment_for_mm(bounds: list[int], hoist_mm: int, valid: bool = True) -> int:
    """The selection rule of shaper_schedule.c: 0 (fallback) when invalid or outside
    [bounds[0], bounds[-1]]; else i with bounds[i-1] <= l < bounds[i] (last one closed)."""
    if not valid or hoist_mm < bounds[0] or hoist_mm > bounds[-1]:
        return 0
    for i in range(1, len(bounds) - 1):
        if hoist_mm < bounds[i]:
            return i
    return len(bounds) - 1


def schedule_tables(doc: dict, tick_us: int, capacity: int, max_tables: int | None,
                    where: str, source: str | None = None) -> tuple[ToggleTable, list[ToggleTable], list[int]]:
    """The fallback's and every segment's quantised table, and the boundaries in mm.

    Raises
    ------
    UserError
        More tables than the target holds, a table too long or not on the tick grid; the
        message names ``where`` and the segment.
    """
    segs = doc["segments"]
    if max_tables is not None and len(segs) + 1 > max_tables:
        raise UserError(f"{where}: segment {max_tables}: the schedule needs {len(segs) + 1} tables "
                        f"(fallback included), the target holds {max_tables}", param=lead(where))
    t, a = _impulses(doc["fallback"])
    fallback = build_table(t, a, _meta(doc["fallback"], doc), tick_us, capacity=capacity,
                           where=f"{where}: fallback", source=source)
    tables = []
    for i, seg in enumerate(segs, 1):
        t, a = _impulses(seg)
        tables.append(build_table(t, a, _meta(seg, doc), tick_us, capacity=capacity,
                                  where=f"{where}: segment {i}", source=source))
    return fallback, tables, bounds_mm(doc, where)


def schedule_context(doc: dict, fallback: ToggleTable, tables: list[ToggleTable], bounds: list[int],
                     hoist: HoistEncoder, source: str | None) -> dict:
    """What the schedule templates see (and the manifest's ``schedule``)."""
    from shapegen.firmware.templating import Code

    hoist.validate()
    tick_us = fallback.tick_us
    max_age_ticks = max(1, ticks_to_cover(hoist.max_age_ms * 1e3, tick_us))
    segments = []
    for i, (tab, seg) in enumerate(zip(tables, doc["segments"]), 1):
        ticks = list(tab.toggle_ticks)
        lines = [", ".join(f"{k}u" for k in ticks[j:j + 8]) for j in range(0, len(ticks), 8)]
        segments.append({
            "index": i, "lo_mm": bounds[i - 1], "hi_mm": bounds[i],
            "hoisting_length_m": [float(v) for v in seg["hoisting_length_m"]],
            "bands_hz": seg.get("bands_hz"),
            "count": tab.count, "crc": tab.crc, "min_safe_hold_ticks": tab.min_safe_hold_ticks,
            "toggle_ticks": ticks, "duration_s": tab.provenance["duration_s"],
            "v_max_quantised": tab.report["v_max_quantised"], "quantization": tab.report,
            "tick_lines": [Code(ln + ("," if j < len(lines) - 1 else "")) for j, ln in enumerate(lines)],
        })
    return {
        "source": source or "",
        "envelope_mm": [bounds[0], bounds[-1]],
        "bounds_csv": Code(", ".join(f"{b}u" for b in bounds)),
        "bounds_mm": bounds,
        "max_age_ticks": max_age_ticks,
        "segments": segments,
        "fallback": {"count": fallback.count, "duration_s": fallback.provenance["duration_s"],
                     "v_max_quantised": fallback.report["v_max_quantised"]},
        "hoist": {"instance": hoist.instance, "read": hoist.read_call, "max_age_ms": hoist.max_age_ms},
    }


def vtol_warning(doc: dict, manifest: dict, where: str) -> str | None:
    """One line when quantisation lifts a table's V above the schedule's design tolerance."""
    design = doc.get("design") if isinstance(doc.get("design"), dict) else {}
    vtol = design.get("vtol")
    if not isinstance(vtol, (int, float)):
        return None
    named = [("the fallback", manifest["quantization"]["v_max_quantised"])]
    named += [(f"segment {s['index']}", s["v_max_quantised"]) for s in manifest["schedule"]["segments"]]
    over = [(n, v) for n, v in named if v is not None and v > vtol]
    if not over:
        return None
    name, v = max(over, key=lambda nv: nv[1])
    return (f"{where}: V max after quantisation to {manifest['tick_us']} us is {v:.4f} for {name} "
            f"({len(over)} of {len(named)} tables above the design tolerance {vtol:g}); redesign on "
            f"the grid with shapegen design --schedule hoist ... --tick-us {manifest['tick_us']}")


def hoist_register_warning(manifest: dict, where: str) -> str | None:
    """One line when the schedule's envelope reaches lengths the Modbus ``hoist_mm`` register
    cannot show (65 534 mm and longer read the saturation code, the HMI's "out of range"): the
    controller selects its segments there all the same, only the panel loses the figure."""
    from shapegen.firmware.modbus_map import HOIST_MM_OUT_OF_RANGE
    top = manifest["schedule"]["envelope_mm"][1]
    if top < HOIST_MM_OUT_OF_RANGE:
        return None
    segs = [s["index"] for s in manifest["schedule"]["segments"] if s["hi_mm"] >= HOIST_MM_OUT_OF_RANGE]
    return (f"{where}: the envelope reaches {top / 1000:.3f} m; from {HOIST_MM_OUT_OF_RANGE / 1000:.3f} m "
            f"(segment {segs[0]}{'' if len(segs) == 1 else f'-{segs[-1]}'}) the Modbus hoist_mm register "
            f"reads {HOIST_MM_OUT_OF_RANGE} (out of range), the segment and fallback registers stay exact")


def manifest_section(ctx: dict) -> dict:
    """The manifest's ``schedule``: everything a consumer of the tree needs, no template text."""
    return {
        "format": SCHEDULE_FORMAT,
        "fallback_index": 0,
        "envelope_mm": ctx["envelope_mm"],
        "bounds_mm": ctx["bounds_mm"],
        "max_age_ticks": ctx["max_age_ticks"],
        "hoist_encoder": ctx["hoist"],
        "segments": [{k: v for k, v in s.items() if k != "tick_lines"} for s in ctx["segments"]],
    }
