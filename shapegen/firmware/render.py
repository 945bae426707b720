"""``shapegen render``: a shaper -> the firmware tree of a target, written atomically.

Every target gets the same two JSON files next to its sources:

``shapegen_project.json``     the manifest (format ``shapegen.project/1``): target, tick,
                              toggle ticks, CRC, minimum safe hold, provenance, quantisation
                              report, target parameters. The emulator recognises a rendered
                              directory by it.
``quantization_report.json``  the quantisation report alone.
"""

from __future__ import annotations

import json
from pathlib import Path

from shapegen.errors import UserError, lead
from shapegen.fileio import atomic_directory, read_user_json
from shapegen.firmware import modbus_map, psoc5lp
from shapegen.firmware.table import ToggleTable, build_table

TARGETS = ("psoc5lp", "s7-200")
MANIFEST = "shapegen_project.json"
REPORT = "quantization_report.json"
MANIFEST_FORMAT = "shapegen.project/1"


def check_target(target: str, param: str = "target") -> str:
    if target not in TARGETS:
        raise UserError(f"{param}: unknown target {target!r} (choose from {', '.join(TARGETS)})", param=param)
    return target


def table_capacity(target: str) -> int:
    """Most toggles the target's table holds: SG_TABLE_CAPACITY of the C core (psoc5lp), the
    listing's V-memory table and SBR_0 program budget (s7-200)."""
    if target == "psoc5lp":
        return psoc5lp.table_capacity()
    from shapegen.firmware.s7200 import TABLE_CAPACITY
    return TABLE_CAPACITY


def _manifest(target: str, table: ToggleTable, extra: dict) -> dict:
    return {
        "format": MANIFEST_FORMAT,
        "target": target,
        "tick_us": table.tick_us,
        "toggle_ticks": list(table.toggle_ticks),
        "count": table.count,
        "crc": table.crc,
        "min_safe_hold_ticks": table.min_safe_hold_ticks,
        "table_capacity": table_capacity(target),
        "provenance": table.provenance,
        "quantization": table.report,
        **extra,
    }


def _dump(obj) -> str:
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


# Keys of the S7-200 renderer's own manifest that the final manifest keeps.
S7_MANIFEST_KEYS = ("strategies", "default_strategy", "io_map", "modbus", "s7200_schedule")


def render_tree(times_s, amplitudes, meta: dict, target: str, tick_us: int, out: Path | str,
                psoc_options: psoc5lp.PsocOptions | None = None, *, where: str = "SHAPER",
                source: str | None = None) -> dict:
    """Quantise the shaper, render ``target`` into ``out`` (all or nothing); returns the manifest.

    ``psoc_options`` carries the schematic of the PSoC 5LP and the direction-change dead time
    (``dead_time_ms``), which the S7-200 listing gets too (as ``dead_time_ticks``), so both
    targets of one configuration interlock alike. ``meta["io_map"]`` (optional) is the S7-200
    I/O map (signal -> I/Q bit). ``where`` names the shaper in errors (``"SHAPER band.json"``);
    ``source``, the file it was read from, goes into ``provenance.source`` (see
    :func:`shapegen.firmware.table.build_table`).

    Parameters
    ----------
    times_s, amplitudes : array_like
        The UM command.
    meta : dict
        The shaper document's metadata (provenance; ``io_map`` for the S7-200).
    target : str
        ``psoc5lp`` or ``s7-200``.
    tick_us : int
        The controller's timer tick (µs).
    out : str or Path
        The output directory (replaced only if it holds a previous render).
    psoc_options : PsocOptions, optional
        The PSoC schematic's names and the dead time.

    Returns
    -------
    dict
        The manifest written into the directory.
    """
    check_target(target)
    capacity = table_capacity(target)
    table = build_table(times_s, amplitudes, meta, tick_us, capacity=capacity, where=where,
                        source=source)
    return _write_tree(table, meta, target, out, psoc_options)


def render_schedule_tree(doc: dict, target: str, tick_us: int, out: Path | str,
                         psoc_options: psoc5lp.PsocOptions | None = None, hoist=None, *,
                         where: str = "SCHEDULE", source: str | None = None,
                         hoist_input=None) -> dict:
    """Render a checked hoist-length schedule (:func:`shapegen.shaping.schedule.check_schedule`)
    for ``target``: the fallback as the tree's table, one table per segment, the boundaries in
    mm (:mod:`shapegen.firmware.schedule`). All or nothing, like :func:`render_tree`; the
    manifest gains ``schedule``. ``hoist`` is a :class:`~shapegen.firmware.schedule.HoistEncoder`
    (psoc5lp), ``hoist_input`` a :class:`~shapegen.firmware.s7200.HoistAnalog` (s7-200: the
    analog input or V word and its scaling; the manifest gains ``s7200_schedule``, its V-memory
    map)."""
    from shapegen.firmware import schedule as sched

    check_target(target)
    if target == "s7-200":
        return _render_s7_schedule(doc, tick_us, out, psoc_options, hoist_input, where, source)
    hoist = hoist or sched.HoistEncoder()
    hoist.validate()
    fallback, tables, bounds = sched.schedule_tables(
        doc, tick_us, table_capacity(target), psoc5lp.schedule_table_capacity(), where, source)
    ctx = sched.schedule_context(doc, fallback, tables, bounds, hoist, source)
    return _write_tree(fallback, {}, target, out, psoc_options, schedule_ctx=ctx,
                       more={"schedule": sched.manifest_section(ctx)})


def _render_s7_schedule(doc: dict, tick_us: int, out, psoc_options, hoist_input, where: str,
                        source: str | None) -> dict:
    from shapegen.firmware import schedule as sched
    from shapegen.firmware import s7200

    hoist = hoist_input or s7200.HoistAnalog()
    hoist.validate()
    fallback, tables, bounds = sched.schedule_tables(
        doc, tick_us, table_capacity("s7-200"), s7200.SCHEDULE_MAX_TABLES, where, source)
    layout = s7200.schedule_layout(
        fallback.toggle_ticks,
        [{"toggle_ticks": t.toggle_ticks, "min_safe_hold_ticks": t.min_safe_hold_ticks} for t in tables],
        bounds, tick_us, hoist, where)
    ctx = sched.schedule_context(doc, fallback, tables, bounds, sched.HoistEncoder(), source)
    section = {k: v for k, v in sched.manifest_section(ctx).items()
               if k not in ("hoist_encoder", "max_age_ticks")}
    section["hoist_input"] = hoist.manifest()
    return _write_tree(fallback, {}, "s7-200", out, psoc_options, more={"schedule": section},
                       s7_schedule=layout)


def _write_tree(table: ToggleTable, meta: dict, target: str, out, psoc_options,
                schedule_ctx: dict | None = None, more: dict | None = None,
                s7_schedule: dict | None = None) -> dict:
    out = Path(out)
    try:
        with atomic_directory(out, "out", marker=MANIFEST) as tmp:
            opts = psoc_options or psoc5lp.PsocOptions()
            if target == "psoc5lp":
                ctx = psoc5lp.render_psoc5lp(tmp, table, opts, schedule=schedule_ctx)
                extra = {"dead_time_ticks": ctx["dead_time_ticks"],
                         "psoc5lp": {"isr": ctx["isr"], "timer": ctx["timer"],
                                     "timer_width": ctx["timer_width"],
                                     "timer_clock_hz": ctx["timer_clock_hz"],
                                     "timer_period": ctx["timer_period"],
                                     "fir_history_log2": ctx["fir_history_log2"],
                                     "pins": ctx["pins"], "modbus_uart": ctx["modbus"]["uart"]},
                         "modbus": modbus_map.manifest_block(
                             ctx["modbus"]["slave_address"], ctx["modbus"]["baud"],
                             uart=ctx["modbus"]["uart"], function_codes=[3, 4, 6, 16],
                             silence_ticks=ctx["modbus"]["silence_ticks"])}
            else:
                from shapegen.firmware.s7200 import render_s7200  # the S7-200 listing (its own module)
                dead = psoc5lp.dead_time_ticks(opts.dead_time_ms, table.tick_us)
                prov = {**table.provenance, "min_safe_hold_ticks": table.min_safe_hold_ticks,
                        "dead_time_ticks": dead, "io_map": (meta or {}).get("io_map"),
                        "modbus_address": opts.modbus_address, "modbus_baud": opts.modbus_baud}
                render_s7200(tmp, list(table.toggle_ticks), table.tick_us, prov, s7_schedule)
                s7 = json.loads((tmp / MANIFEST).read_text(encoding="utf-8"))
                extra = {"dead_time_ticks": dead, **{k: s7[k] for k in S7_MANIFEST_KEYS if k in s7}}
            files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
            manifest = _manifest(target, table, {**extra, **(more or {}),
                                                 "files": sorted(set(files) | {MANIFEST, REPORT})})
            (tmp / REPORT).write_text(_dump(table.report), encoding="utf-8")
            (tmp / MANIFEST).write_text(_dump(manifest), encoding="utf-8")
    except OSError as exc:
        raise UserError(f"out: cannot write {out} ({exc.strerror or exc.__class__.__name__})", param="out") from None
    return manifest


# Instants and holds are 32-bit tick counts in both targets (the C core refuses >= 2^31).
_TICKS_MAX = 2**31 - 1


def check_manifest_numbers(doc: dict, where: str) -> None:
    """The numbers build, emulate and the bench take from a manifest: present, integers, in the
    range the firmware can hold (a hand-edited 10^18 dead time would otherwise be allocated)."""
    from shapegen.settings.config import RANGES, check_range

    def integer(key, lo, hi):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise UserError(f"{where}: {key} must be an integer, got {v!r}", param=lead(where))
        if not lo <= v <= hi:
            raise UserError(f"{where}: {key} = {v} is outside {lo} to {hi}", param=lead(where))
        return v

    tick_us = doc.get("tick_us")
    if isinstance(tick_us, bool) or not isinstance(tick_us, int):
        raise UserError(f"{where}: tick_us must be an integer, got {tick_us!r}", param=lead(where))
    check_range("tick_us", tick_us, f"{where}: tick_us")
    ticks = doc.get("toggle_ticks")
    if (not isinstance(ticks, list) or not ticks
            or not all(isinstance(t, int) and not isinstance(t, bool) for t in ticks)):
        raise UserError(f"{where}: toggle_ticks must be a non-empty list of integers", param=lead(where))
    if ticks[0] != 0 or any(b <= a for a, b in zip(ticks, ticks[1:])) or ticks[-1] > _TICKS_MAX:
        raise UserError(f"{where}: toggle_ticks must start at 0 and increase, below 2^31", param=lead(where))
    integer("min_safe_hold_ticks", 0, _TICKS_MAX) if "min_safe_hold_ticks" in doc else None
    if "dead_time_ticks" in doc:
        integer("dead_time_ticks", 0, int(RANGES["dead_time_ms"][1] * 1000 // tick_us) + 1)


def load_manifest(directory: Path | str, option: str = "DIR", target: str | None = None,
                  check_numbers: bool = True) -> dict:
    """The manifest of a rendered directory; a UserError if ``directory`` is not one (or,
    with ``target``, was rendered for another target)."""
    d = Path(directory)
    path = d / MANIFEST
    if not d.is_dir():
        raise UserError(f"{option}: {d} is not a directory", param=option)
    if not path.exists() and not path.is_symlink():
        raise UserError(f"{option}: {d} is not a rendered firmware directory (no {MANIFEST})", param=option)
    doc = read_user_json(path, option, kind="manifest")
    if doc.get("format") != MANIFEST_FORMAT:
        raise UserError(f"{option}: {path} is not a {MANIFEST_FORMAT} manifest", param=option)
    if target is not None and doc.get("target") != target:
        raise UserError(f"{option}: {d} was rendered for {doc.get('target')!r}, not {target} "
                        f"(use target {doc.get('target')})", param=(option, "target"))
    if check_numbers:
        check_manifest_numbers(doc, f"{option} {path}")
    return doc
