"""The PSoC 5LP (Cortex-M3) firmware tree, rendered from firmware_templates/psoc5lp.

Static files (the C core, the FIR comparison, the bench link) are copied; ``*.j2`` files are
rendered with the table and the schematic's parameters (component instance names, timer
width and clock). The tick timer's period register must hold the tick: a tick the timer
cannot count is a UserError, as is a table longer than the core's SG_TABLE_CAPACITY.
"""

from __future__ import annotations


import math
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from shapegen.errors import UserError
from shapegen.firmware import modbus_map, templates_root
from shapegen.firmware.table import ToggleTable
from shapegen.firmware.templating import Code, c_environment
from shapegen.shaping.grid import ticks_to_cover

TARGET = "psoc5lp"

# Role -> PSoC Creator pin component instance (the API prefix: Pin_Run_Write(), ...).
DEFAULT_PINS = {
    "joy_fwd": "Pin_JoyFwd", "joy_rev": "Pin_JoyRev", "mode": "Pin_Mode", "safety": "Pin_Safety",
    "run": "Pin_Run", "dir_fwd": "Pin_DirFwd", "dir_rev": "Pin_DirRev",
}
TIMER_WIDTHS = (8, 16, 24, 32)
_PERIOD_TYPE = {8: "uint8", 16: "uint16", 24: "uint32", 32: "uint32"}
_C_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
# Files of the build harness (not part of a rendered tree).
_HARNESS_DIRS = ("cm3",)
# Sources of a hoist-length schedule: rendered into the tree's top level, for schedules only.
SCHEDULE_DIR = "schedule"


def template_dir() -> Path:
    return templates_root() / TARGET


def _c_define(rel: str, name: str) -> int:
    text = (template_dir() / rel).read_text(encoding="utf-8")
    m = re.search(rf"#define\s+{name}\s+(\d+)u?", text)
    if not m:
        raise RuntimeError(f"{rel} does not define {name}")
    return int(m.group(1))


def table_capacity() -> int:
    """SG_TABLE_CAPACITY, read from the C contract so that there is one source of truth."""
    return _c_define("shaper_core.h", "SG_TABLE_CAPACITY")


def schedule_table_capacity() -> int:
    """SG_SCHEDULE_MAX_TABLES: tables (fallback included) a hoist-length schedule may hold."""
    return _c_define(f"{SCHEDULE_DIR}/shaper_schedule.h", "SG_SCHEDULE_MAX_TABLES")


@dataclass(frozen=True)
class PsocOptions:
    """Schematic parameters of the PSoC Creator project the tree is generated for.

    Attributes
    ----------
    isr_name, timer_name : str
        Instance suffixes: the interrupt is ``isr_<isr_name>``, the timer ``Timer_<timer_name>``.
    timer_width : int
        Timer resolution in bits (8, 16, 24 or 32; PSoC 5LP UDB/fixed-function timers).
    timer_clock_hz : int
        Clock feeding the timer.
    dead_time_ms : float
        Direction-change dead time after standstill.
    pins : dict
        Role -> pin component instance name.
    modbus_uart, modbus_address, modbus_baud : str, int, int
        The operator panel's Modbus RTU slave: its UART instance (not the bench link's
        ``UART``), slave address 1..247 and baud (docs/modbus.md).
    """

    isr_name: str = "Tick"
    timer_name: str = "Tick"
    timer_width: int = 16
    timer_clock_hz: int = 1_000_000
    dead_time_ms: float = 200.0
    pins: dict = field(default_factory=lambda: dict(DEFAULT_PINS))
    modbus_uart: str = modbus_map.DEFAULT_UART
    modbus_address: int = modbus_map.DEFAULT_SLAVE_ADDRESS
    modbus_baud: int = modbus_map.DEFAULT_BAUD

    def validate(self) -> None:
        if not _C_IDENT.match(str(self.modbus_uart)):
            raise UserError(f"modbus_uart: {self.modbus_uart!r} is not a valid PSoC Creator instance name", param="modbus_uart")
        if self.modbus_uart in ("UART", "EEPROM", *self.pins.values()):
            raise UserError(f"modbus_uart: {self.modbus_uart!r} is already another component's "
                            f"instance (the bench link's UART is 'UART')", param="modbus_uart")
        modbus_map.check_options(self.modbus_address, self.modbus_baud)
        for param, name in (("isr_name", self.isr_name), ("timer_name", self.timer_name)):
            if not _C_IDENT.match(name):
                raise UserError(f"{param}: {name!r} is not a valid PSoC Creator instance name", param=param)
        for role, name in self.pins.items():
            if role not in DEFAULT_PINS:
                raise UserError(f"pins: unknown role {role!r} (roles: {', '.join(DEFAULT_PINS)})", param="pins")
            if not _C_IDENT.match(name):
                raise UserError(f"pins: {name!r} is not a valid PSoC Creator instance name", param="pins")
        if len(set(self.pins.values())) != len(self.pins):
            raise UserError("pins: two roles share one pin instance", param="pins")
        if self.timer_width not in TIMER_WIDTHS:
            raise UserError(f"timer_width: must be one of {TIMER_WIDTHS}, got {self.timer_width}", param="timer_width")
        if not (isinstance(self.timer_clock_hz, int) and 0 < self.timer_clock_hz <= 80_000_000):
            raise UserError(f"timer_clock_hz: must be a whole number of Hz in 1..80000000 "
                            f"(PSoC 5LP BUS_CLK max), got {self.timer_clock_hz!r}", param="timer_clock_hz")
        if not (math.isfinite(self.dead_time_ms) and self.dead_time_ms >= 0):
            raise UserError(f"dead_time_ms: must be a non-negative number, got {self.dead_time_ms!r}", param="dead_time_ms")


def options_from_config(cfg) -> PsocOptions:
    """The PSoC 5LP schematic options of a :class:`shapegen.settings.config.Config`."""
    from shapegen.settings.config import IO_SIGNALS, PSOC_PIN_ROLES
    return PsocOptions(isr_name=cfg["psoc5lp.isr_name"], timer_name=cfg["psoc5lp.timer_name"],
                       timer_width=cfg["psoc5lp.timer_width_bits"],
                       timer_clock_hz=cfg["psoc5lp.timer_clock_hz"],
                       dead_time_ms=cfg["controller.dead_time_ms"],
                       pins={PSOC_PIN_ROLES[s]: cfg[f"io_psoc5lp.{s}"] for s in IO_SIGNALS})


def timer_period(tick_us: int, opts: PsocOptions) -> int:
    """The period register value (counts − 1) for one tick; a UserError if it does not fit."""
    counts_exact = tick_us * opts.timer_clock_hz / 1e6
    counts = int(round(counts_exact))
    if abs(counts - counts_exact) > 1e-9:
        raise UserError(f"tick_us: {tick_us} us is not a whole number of periods of the "
                        f"{opts.timer_clock_hz} Hz timer clock", param="tick_us")
    if counts < 2:
        raise UserError(f"tick_us: {tick_us} us is below two counts of the {opts.timer_clock_hz} Hz "
                        f"timer clock", param="tick_us")
    if counts - 1 > 2 ** opts.timer_width - 1:
        raise UserError(f"tick_us: {tick_us} us needs {counts} counts at {opts.timer_clock_hz} Hz, "
                        f"beyond the {opts.timer_width}-bit timer's {2 ** opts.timer_width}; use a "
                        f"wider timer (timer_width) or a slower clock (timer_clock_hz)",
                        param=("tick_us", "timer_width", "timer_clock_hz"))
    return counts - 1


def dead_time_ticks(dead_time_ms: float, tick_us: int) -> int:
    """The direction-change dead time in whole ticks, rounded up (never shorter than asked).
    The same for every target of a render (``render_tree`` passes it to the S7-200 too)."""
    if not (math.isfinite(dead_time_ms) and dead_time_ms >= 0):
        raise UserError(f"dead_time_ms: must be a non-negative number, got {dead_time_ms!r}", param="dead_time_ms")
    return ticks_to_cover(dead_time_ms * 1e3, tick_us)


def render_context(table: ToggleTable, opts: PsocOptions) -> dict:
    """Everything the templates see (also recorded in the manifest)."""
    ticks = list(table.toggle_ticks)
    per_line = 8
    lines = [", ".join(f"{int(k)}u" for k in ticks[i:i + per_line]) for i in range(0, len(ticks), per_line)]
    # Code: built from ints here, so the templates may emit it verbatim (|c_code)
    lines = [Code(ln + ("," if i < len(lines) - 1 else "")) for i, ln in enumerate(lines)]
    fir_log2 = max(3, math.ceil(math.log2(ticks[-1] + 1)))
    dead_ticks = dead_time_ticks(opts.dead_time_ms, table.tick_us)
    return {
        "prov": table.provenance,
        "report": table.report,
        "tick_us": table.tick_us,
        "count": table.count,
        "ticks": ticks,
        "tick_lines": lines,
        "amplitudes_csv": Code(", ".join("1" if i % 2 == 0 else "-1" for i in range(table.count))),
        "crc": table.crc,
        "min_safe_hold_ticks": table.min_safe_hold_ticks,
        "dead_time_ticks": dead_ticks,
        "fir_history_log2": fir_log2,
        "isr": f"isr_{opts.isr_name}",
        "timer": f"Timer_{opts.timer_name}",
        "timer_width": opts.timer_width,
        "timer_clock_hz": opts.timer_clock_hz,
        "timer_period": timer_period(table.tick_us, opts),
        "timer_period_type": _PERIOD_TYPE[opts.timer_width],
        "pins": dict(opts.pins),
        "modbus": modbus_context(opts, table.tick_us),
    }


def modbus_context(opts: PsocOptions, tick_us: int) -> dict:
    """The Modbus slave's render parameters and the register map (modbus_config.h.j2)."""
    addr, baud = modbus_map.check_options(opts.modbus_address, opts.modbus_baud)
    return {"uart": opts.modbus_uart, "slave_address": addr, "baud": baud,
            "silence_us": modbus_map.silence_us(baud),
            "silence_ticks": modbus_map.silence_ticks(baud, tick_us),
            "map_version": modbus_map.MAP_VERSION, "status_count": modbus_map.STATUS_COUNT,
            "registers": [r.manifest() for r in modbus_map.REGISTERS],
            "states": modbus_map.STATES, "flag_bits": modbus_map.FLAG_BITS,
            "commands": modbus_map.COMMANDS, "mode_select": modbus_map.MODE_SELECT,
            "no_segment": modbus_map.NO_SEGMENT, "no_hoist_reading": modbus_map.NO_HOIST_READING}


def render_template(rel: str, context: dict, root: Path | None = None) -> str:
    """Render one C template; strings are C-escaped unless a marker filter validated them
    (:mod:`shapegen.firmware.templating`)."""
    return c_environment(Path(root or template_dir())).get_template(rel).render(**context)


def render_psoc5lp(out_dir: Path, table: ToggleTable, opts: PsocOptions,
                   schedule: dict | None = None) -> dict:
    """Write the PSoC 5LP tree into the (empty, existing) ``out_dir``; returns the context.

    ``schedule`` (the context of :func:`shapegen.firmware.schedule.schedule_context`) adds the
    hoist-length schedule: ``table`` is then its fallback, and the sources of
    firmware_templates/psoc5lp/schedule go into the tree's top level.
    """
    opts.validate()
    if table.count > table_capacity():
        raise UserError(f"SHAPER: {table.count} toggles exceed the PSoC 5LP core's table capacity "
                        f"of {table_capacity()} (SG_TABLE_CAPACITY)")
    context = render_context(table, opts)
    context["schedule"] = schedule is not None
    if schedule is not None:
        context.update(schedule)
    root = template_dir()
    written = []
    for src in sorted(root.rglob("*")):
        rel = src.relative_to(root)
        if src.is_dir() or rel.parts[0] in _HARNESS_DIRS or "__pycache__" in rel.parts:
            continue
        dst = out_dir / rel
        if rel.parts[0] == SCHEDULE_DIR:
            if schedule is None:
                continue
            dst = out_dir / Path(*rel.parts[1:])
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.suffix == ".j2":
            dst = dst.with_suffix("")
            dst.write_text(render_template(rel.as_posix(), context, root), encoding="utf-8")
        else:
            shutil.copyfile(src, dst)
        written.append(dst.relative_to(out_dir).as_posix())
    context["files"] = sorted(written)
    return context
