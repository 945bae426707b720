"""S7-200 STL listings of the unity-magnitude toggle shaper (STEP 7-Micro/WIN import format).

The paper's laboratory controller was an S7-200 CPU 214 (§4.3): it stores the switching
instants and toggles the run output when each is reached — no online convolution (§3, §5).
Two timing strategies are rendered, because they behave differently on a PLC:

``interrupt``
    Timed interrupt 0 (SMB34 = tick, event 10) runs the operator logic every tick, reads the
    joystick and safety relay with immediate instructions and writes the outputs with ``=I``:
    the toggles land on the tick grid, independent of the scan time.
``scan``
    OB1 compares the instants against TON timers of the tick's resolution (T32/T96 for 1 ms);
    a toggle reaches the output at the end of the first scan that sees it due, so the error is
    bound by one scan.

S7-200 facts that bound what can be rendered (S7-200 Programmable Controller System Manual):

* TON/TONR counts stop at 32767, so every instant (and the min safe hold) must be ≤ 32767 ticks;
* timer resolutions are 1, 10 and 100 ms (T32/T96, T33–T36/T97–T100, T37–T63/T101–T255 for TON);
* timed interrupts have periods of 1–255 ms (SMB34/SMB35);
* the table lives in V memory as INT words from VW100, initialised by SBR_0 on the first scan
  (``MOVW +725, VW104``), and is walked with pointers (``&VB100``, ``*AC1``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapegen._version import __version__
from shapegen.errors import UserError, lead
from shapegen.fileio import write_json_atomic, write_text_atomic
from shapegen.crc import table_crc
from shapegen.shaping.grid import min_safe_hold_ticks, ticks_to_cover
from shapegen.firmware.templating import stl_environment
from shapegen.firmware import modbus_map

TARGET = "s7-200"

#: File name of each strategy's listing in a rendered directory.
STRATEGY_FILES = {"interrupt": "shaper_interrupt.awl", "scan": "shaper_scan.awl"}
MANIFEST = "shapegen_project.json"

#: TON/TONR current values are INTs that stop at 32767 (System Manual, timer instructions).
TIMER_MAX_COUNT = 32767
#: Timed interrupt periods SMB34/SMB35: 1 to 255 ms.
TIMED_INTERRUPT_MS = (1, 255)
#: TON timer numbers per resolution (ms): (press timer, release timer) of the scan strategy.
TON_TIMERS = {1: ("T32", "T96"), 10: ("T33", "T97"), 100: ("T37", "T101")}
#: First V byte of the toggle table (VB0..VB99 hold the state, see the listing's header).
TABLE_BASE_VB = 100
#: V memory of the CPU 214 (the paper's PLC): VB0..VB4095.
V_MEMORY_BYTES = 4096
#: Toggles the listing stores: each instant costs one MOVW in SBR_0; 1000 of them keep the
#: program well inside the CPU 214's 4096-word program memory (about 3 words per MOVW) and the
#: table (VW100 onwards, 2 bytes each) inside its V memory.
TABLE_CAPACITY = 1000
assert TABLE_BASE_VB + 2 * TABLE_CAPACITY <= V_MEMORY_BYTES
#: Default direction-change dead time when the provenance names none.
DEFAULT_DEAD_TIME_S = 0.2

#: The I/O map: name -> (default address, direction, comment). Names follow sg_inputs_t /
#: sg_outputs_t of the PSoC core.
IO_DEFAULTS = {
    "joy_fwd": ("I0.0", "in", "joystick forward"),
    "joy_rev": ("I0.1", "in", "joystick reverse"),
    "shaped": ("I0.2", "in", "mode: 1 = shaped, 0 = unshaped (latched at the press)"),
    "safety_ok": ("I0.3", "in", "safety relay closed (0 = E-stop)"),
    "run": ("Q0.0", "out", "run (drive enable / speed command)"),
    "dir_fwd": ("Q0.1", "out", "direction relay forward"),
    "dir_rev": ("Q0.2", "out", "direction relay reverse"),
}

_BIT_RE = re.compile(r"^([IQ])(\d{1,2})\.([0-7])$")


def _templates_dir() -> Path:
    from shapegen.firmware import templates_root  # the imported checkout's, else the package data
    return templates_root() / "s7-200"


def resolve_io_map(io_map: dict | None, option: str = "io_map") -> dict:
    """Validate a (partial) I/O map against the defaults: inputs on I, outputs on Q, distinct."""
    io = {k: v[0] for k, v in IO_DEFAULTS.items()}
    for key, addr in (io_map or {}).items():
        if key not in IO_DEFAULTS:
            raise UserError(f"{option}: unknown signal {key!r} (known: {', '.join(IO_DEFAULTS)})", param=option)
        m = _BIT_RE.match(str(addr).strip().upper())
        want = "I" if IO_DEFAULTS[key][1] == "in" else "Q"
        if not m or m.group(1) != want or int(m.group(2)) > 15:
            raise UserError(f"{option}: {key} = {addr!r} must be a {want} bit such as {want}0.3", param=option)
        io[key] = str(addr).strip().upper()
    if len(set(io.values())) != len(io):
        raise UserError(f"{option}: two signals share an address: {io}", param=option)
    return io


def check_representable(toggle_ticks, tick_us: int) -> tuple[np.ndarray, int]:
    """The S7-200's limits on a table; returns (ticks, tick_ms) or raises UserError."""
    if tick_us % 1000 or tick_us // 1000 not in TON_TIMERS:
        raise UserError(f"tick_us: the S7-200 has 1, 10 and 100 ms timers (and timed interrupts "
                        f"in whole ms); {tick_us} us is none of 1000, 10000, 100000", param="tick_us")
    tick_ms = tick_us // 1000
    assert TIMED_INTERRUPT_MS[0] <= tick_ms <= TIMED_INTERRUPT_MS[1]
    ticks = np.asarray(list(toggle_ticks), dtype=np.int64)
    if ticks.size == 0 or ticks.size % 2 == 0 or ticks[0] != 0:
        raise UserError("SHAPER: a toggle table needs an odd number of instants starting at tick 0")
    merged = np.nonzero(np.diff(ticks) <= 0)[0]
    if merged.size:
        i = int(merged[0])
        raise UserError(f"tick_us: at {tick_ms} ms toggles {i} and {i + 1} fall on the same or "
                        f"decreasing ticks ({ticks[i]}, {ticks[i + 1]}); use a finer tick", param="tick_us")
    if ticks.size > TABLE_CAPACITY:
        raise UserError(f"SHAPER: {ticks.size} toggles exceed the S7-200 listing's capacity of "
                        f"{TABLE_CAPACITY} (V memory table and SBR_0 program size)")
    if ticks[-1] > TIMER_MAX_COUNT:
        raise UserError(f"tick_us: the last toggle at tick {int(ticks[-1])} exceeds the S7-200 "
                        f"timer range (TON counts stop at {TIMER_MAX_COUNT}); use a coarser tick", param="tick_us")
    return ticks, tick_ms


#: The Modbus holding registers (HoldStart) in V memory, after the table's largest extent
#: (VB100 + 2 * 1000); the library's own V memory (about 780 bytes) from MODBUS_LIBRARY_VB.
MODBUS_BASE_VB = 3000
MODBUS_LIBRARY_VB = 3100
assert TABLE_BASE_VB + 2 * TABLE_CAPACITY <= MODBUS_BASE_VB


def modbus_layout(tick_us: int, prov: dict) -> dict:
    """Where each register of the map lives in V memory (docs/modbus.md)."""
    addr, baud = modbus_map.check_options(prov.get("modbus_address", modbus_map.DEFAULT_SLAVE_ADDRESS),
                                          prov.get("modbus_baud", modbus_map.DEFAULT_BAUD))
    base = MODBUS_BASE_VB
    w = {r.name: f"VW{base + 2 * r.address}" for r in modbus_map.REGISTERS}
    flags = base + 2 * modbus_map.BY_NAME["flags"].address
    # VW is big-endian: register bit b is V(flags + 1).b below 8, V(flags).(b - 8) above
    flag = {n: f"V{flags + (0 if b >= 8 else 1)}.{b % 8}" for n, b in modbus_map.FLAG_BITS.items()}
    rn = base + 2 * modbus_map.BY_NAME["release_now"].address
    priv = base + 2 * modbus_map.REGISTER_COUNT       # the listing's own words, after the map
    assert priv + 10 <= MODBUS_LIBRARY_VB
    version = (str(prov.get("shapegen_version") or __version__) + ".0.0").split(".")
    fw = (int(version[0]) << 8 | int(version[1])) if version[0].isdigit() and version[1].isdigit() else 0
    return {"base": base, "addr": addr, "baud": baud, "count": modbus_map.REGISTER_COUNT,
            "status_count": modbus_map.STATUS_COUNT, "w": w, "flag": flag,
            "release_now_bit": f"V{rn + 1}.0", "library_vb": MODBUS_LIBRARY_VB,
            "priv": {"prev_state": f"VB{priv}", "maneuvers": f"VW{priv + 2}",
                     "estops": f"VW{priv + 4}", "lost": f"VW{priv + 6}", "mode": f"VW{priv + 8}"},
            "tick_us": min(int(tick_us), 0xFFFF), "firmware_version": fw & 0xFFFF,
            "map_version": modbus_map.MAP_VERSION}


def render_listing(toggle_ticks, tick_us: int, provenance: dict | None, strategy: str,
                   schedule: dict | None = None) -> str:
    """One strategy's listing as text with CRLF line ends (what Micro/WIN imports).

    ``schedule``: a hoist-length schedule's :func:`schedule_layout` (``toggle_ticks`` is then
    its fallback, table 0)."""
    if strategy not in STRATEGY_FILES:
        raise UserError(f"s7_timing: unknown strategy {strategy!r} (scan or interrupt)", param="s7_timing")
    prov = dict(provenance or {})
    ticks, tick_ms = check_representable(toggle_ticks, tick_us)
    io = resolve_io_map(prov.get("io_map"))
    msh = prov.get("min_safe_hold_ticks")
    msh = min_safe_hold_ticks(ticks) if msh is None else int(msh)
    if not 0 <= msh <= TIMER_MAX_COUNT:
        raise UserError(f"tick_us: min safe hold of {msh} ticks exceeds the timer range {TIMER_MAX_COUNT}", param="tick_us")
    if "dead_time_ticks" in prov:
        dead = int(prov["dead_time_ticks"])
    else:
        # as the PSoC renderer: the dead time rounded up to whole ticks
        dead = ticks_to_cover(float(prov.get("dead_time_s", DEFAULT_DEAD_TIME_S)) * 1e6, tick_us)
    if not 0 <= dead <= TIMER_MAX_COUNT:
        raise UserError(f"dead time: {dead} ticks is outside 0..{TIMER_MAX_COUNT}")
    symbols = [{"name": k.upper(), "address": io[k], "comment": f"{v[1]}: {v[2]}"}
               for k, v in IO_DEFAULTS.items()]
    env = stl_environment(_templates_dir())   # strings escaped unless a marker validated them
    timer_p, timer_r = TON_TIMERS[tick_ms]
    v_max = prov.get("v_max_quantised")
    text = env.get_template("shaper.awl.j2").render(
        strategy=strategy, io=io, symbols=symbols, table=[int(t) for t in ticks],
        count=int(ticks.size), last_tick=int(ticks[-1]), tick_ms=tick_ms,
        crc=table_crc(ticks), min_safe_hold=msh, dead_time=dead, table_base=TABLE_BASE_VB,
        timer_p=timer_p, timer_r=timer_r,
        shaper_kind=str(prov.get("shaper_kind", "unity-magnitude")),
        design_basis=str(prov.get("design_basis", "-")),
        v_max=float(v_max) if isinstance(v_max, (int, float)) else None,
        version=str(prov.get("shapegen_version") or __version__),
        mb=modbus_layout(tick_us, prov), sched=schedule)
    return "\r\n".join(_number_networks(text.splitlines())) + "\r\n"


def _number_networks(lines):
    """Number "Network #" 1, 2, ... within each block, as Micro/WIN does."""
    n = 0
    for line in lines:
        if line.startswith(("ORGANIZATION_BLOCK", "SUBROUTINE_BLOCK", "INTERRUPT_BLOCK")):
            n = 0
        if line.startswith("Network #"):
            n += 1
            line = f"Network {n}" + line[len("Network #"):]
        if line.strip():
            yield line.rstrip()


def render_s7200(out_dir: Path, toggle_ticks: list[int], tick_us: int, provenance: dict,
                 schedule: dict | None = None) -> None:
    """Write both strategies' listings and the manifest into the existing directory ``out_dir``.

    Raises
    ------
    UserError
        A tick that is no S7-200 timer resolution, two toggles on one tick, a table longer
        than :data:`TABLE_CAPACITY`, or an instant beyond the 32767-count timer range.
    """
    out_dir = Path(out_dir)
    prov = dict(provenance or {})
    listings = {s: render_listing(toggle_ticks, tick_us, prov, s, schedule) for s in STRATEGY_FILES}
    ticks, _ = check_representable(toggle_ticks, tick_us)
    for strategy, text in listings.items():
        write_text_atomic(out_dir / STRATEGY_FILES[strategy], text, "out", newline="")
    manifest = {
        "format": "shapegen.project/1",
        "target": TARGET,
        "tick_us": int(tick_us),
        "toggle_ticks": [int(t) for t in ticks],
        "count": int(ticks.size),
        "crc": table_crc(ticks),
        "strategies": dict(STRATEGY_FILES),
        "default_strategy": "interrupt",
        "io_map": resolve_io_map(prov.get("io_map")),
        "modbus": modbus_map.manifest_block(
            modbus_layout(tick_us, prov)["addr"], modbus_layout(tick_us, prov)["baud"],
            function_codes=[3, 6, 16], hold_start_vb=MODBUS_BASE_VB,
            library_memory_vb=MODBUS_LIBRARY_VB),
        "provenance": {k: v for k, v in prov.items() if k != "io_map"},
    }
    if schedule is not None:
        manifest["s7200_schedule"] = schedule_manifest(schedule)
    write_json_atomic(out_dir / MANIFEST, manifest, "out")


# --------------------------------------------------------------------------------------------
# Hoist-length schedules (issue 15): one table per segment plus the full-envelope fallback
# --------------------------------------------------------------------------------------------

#: The table directory: one 24-byte descriptor per table (0 = the fallback, 1..n the segments):
#: +0 VD first instant (&VB), +4 VD end of the table, +8 VW min safe hold, +10 VD the same as a
#: DINT, +14 VW count, +16 VW CRC, +18 VW table number, +20 VD last instant.
SCHEDULE_DIR_VB = 2100
SCHEDULE_DESC_BYTES = 24
#: Tables a schedule may hold, fallback included (the directory's size).
SCHEDULE_MAX_TABLES = 16
#: Segment boundaries in mm, one DINT each (n + 1 of them).
SCHEDULE_BOUNDS_VB = SCHEDULE_DIR_VB + SCHEDULE_DESC_BYTES * SCHEDULE_MAX_TABLES + 16   # 2500
#: The schedule's state words (the emulator and the Modbus map read them):
SCHEDULE_STATE_VB = 2600
SCHEDULE_WORDS = {
    "raw": "VW2600",          # the hoist input as read this scan (raw counts)
    "mm": "VD2602",           # its hoisting length, mm (valid when status = 0 or 3)
    "reading_segment": "VW2606",   # the table a press would latch now (0 = fallback)
    "status": "VW2608",       # 0 live and inside the envelope, 1 invalid, 2 stale, 3 outside
    "candidate": "VD2610",    # pointer to that table's descriptor (the one word INT_0 reads)
    "latched_segment": "VW2614",   # the table the last press latched (0 = fallback)
    "segments": "VW2616",     # n
}
SCHEDULE_END_VB = 2618
#: Latched last instant of the running table (the Modbus remaining time uses it).
LATCHED_LAST_TICK = "VD54"
assert SCHEDULE_BOUNDS_VB + 4 * (SCHEDULE_MAX_TABLES + 1) <= SCHEDULE_STATE_VB
assert TABLE_BASE_VB + 2 * TABLE_CAPACITY <= SCHEDULE_DIR_VB and SCHEDULE_END_VB <= MODBUS_BASE_VB
#: The Modbus library's V memory ends below this (MODBUS_LIBRARY_VB + its ~780 bytes).
MODBUS_LIBRARY_END_VB = MODBUS_LIBRARY_VB + 800
assert MODBUS_LIBRARY_END_VB <= V_MEMORY_BYTES
#: Moves of SBR_0 per table descriptor (its directory entry) and per boundary: they share the
#: program budget of TABLE_CAPACITY instants with the instants themselves.
DESCRIPTOR_MOVES = 8
#: Analog codes that are never a measurement: the S7-200 analog modules report overflow /
#: wire break as 32767 and underflow as -32768.
WIRE_BREAK_CODES = (32767, -32768)
#: Faults of the hoist input the emulator can inject (emulator.targets.s7200).
HOIST_FAULTS = ("none", "stale", "invalid", "out-of-range")
#: Reading status codes (VW2608).
HOIST_STATUS = {0: "live", 1: "invalid", 2: "stale", 3: "outside the envelope"}

_SOURCE_RE = re.compile(r"^(AIW|VW)(\d{1,4})$")


@dataclass(frozen=True)
class HoistAnalog:
    """How the listing reads the hoisting length: an analog input word or a V word, scaled
    linearly from its live range to millimetres.

    Attributes
    ----------
    source : str
        ``AIW0`` .. ``AIW62`` (an EM 231 channel), or ``VWn`` written by another program part
        or a drive link (outside the listing's own V memory).
    raw_min, raw_max : int
        The live range in raw counts (default 6400..32000: 4..20 mA on an EM 231). A reading
        outside it is **stale** (the transmitter is not delivering: a dead 4-20 mA loop reads
        about 0); 32767 / -32768 (overflow, wire break) are **invalid**.
    mm_at_raw_min, mm_at_raw_max : int
        Hoisting length at the ends of the live range (mm); either order (a falling signal).
    raw_step : int
        The module's resolution in raw counts (8: 12 bits left-justified in the word); the
        emulator quantises the plant's length with it.
    """

    source: str = "AIW0"
    raw_min: int = 6400
    raw_max: int = 32000
    mm_at_raw_min: int = 0
    mm_at_raw_max: int = 40000
    raw_step: int = 8

    @property
    def raw_span(self) -> int:
        return self.raw_max - self.raw_min

    @property
    def mm_span(self) -> int:
        return self.mm_at_raw_max - self.mm_at_raw_min

    def validate(self) -> None:
        m = _SOURCE_RE.match(str(self.source).strip().upper())
        if not m:
            raise UserError(f"hoist_input: {self.source!r} is not AIW0..AIW62 or a V word VWn", param="hoist_input")
        n = int(m.group(2))
        if m.group(1) == "AIW" and (n % 2 or n > 62):
            raise UserError(f"hoist_input: {self.source}: analog inputs are AIW0, AIW2, ... AIW62", param="hoist_input")
        if m.group(1) == "VW":
            # not the listing's own memory: state, tables, schedule, Modbus registers and library
            for lo, hi, what in ((0, SCHEDULE_END_VB, "the listing's state and tables"),
                                 (MODBUS_BASE_VB, MODBUS_LIBRARY_END_VB, "the Modbus registers and library")):
                if lo <= n + 1 and n < hi:
                    raise UserError(f"hoist_input: {self.source} overlaps {what} (VB{lo}-VB{hi - 1})", param="hoist_input")
            if n + 2 > V_MEMORY_BYTES:
                raise UserError(f"hoist_input: {self.source} is beyond the CPU 214's V memory "
                                f"(VB0-VB{V_MEMORY_BYTES - 1})", param="hoist_input")
        for name, v in (("raw_min", self.raw_min), ("raw_max", self.raw_max),
                        ("raw_step", self.raw_step), ("mm_at_raw_min", self.mm_at_raw_min),
                        ("mm_at_raw_max", self.mm_at_raw_max)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise UserError(f"hoist_scaling: {name} must be a whole number, got {v!r}", param="hoist_scaling")
        if not -32768 < self.raw_min < self.raw_max < 32767:
            raise UserError(f"hoist_raw: need -32768 < MIN < MAX < 32767 (the wire-break codes "
                            f"are never live), got {self.raw_min}:{self.raw_max}", param="hoist_raw")
        if not 1 <= self.raw_step <= self.raw_span:
            raise UserError(f"hoist_raw_step: must be 1..{self.raw_span}, got {self.raw_step}", param="hoist_raw_step")
        if self.mm_span == 0 or not all(0 <= v < 2**31 for v in (self.mm_at_raw_min, self.mm_at_raw_max)):
            raise UserError(f"hoist_mm: need two different lengths >= 0 mm, got "
                            f"{self.mm_at_raw_min}:{self.mm_at_raw_max}", param="hoist_mm")
        # the listing scales in DINT: (raw - raw_min) * mm span must not overflow
        if self.raw_span * abs(self.mm_span) >= 2**31:
            raise UserError(f"hoist_mm: raw span {self.raw_span} x length span {abs(self.mm_span)} mm "
                            f"overflows the S7-200's 32-bit multiplication; narrow the ranges", param="hoist_mm")

    def mm_of_raw(self, raw: int) -> int:
        """The listing's scaling, integer for integer (``/D`` truncates toward zero)."""
        num = (int(raw) - self.raw_min) * self.mm_span
        q = abs(num) // self.raw_span
        return self.mm_at_raw_min + (q if num >= 0 else -q)

    def raw_of_mm(self, mm: float) -> int:
        """What the module reports for a hoisting length: linear in the live range, truncated
        to the module's resolution, saturating at the overflow codes."""
        raw = self.raw_min + (float(mm) - self.mm_at_raw_min) * self.raw_span / self.mm_span
        raw = int(math.floor(raw / self.raw_step)) * self.raw_step
        return max(-32768, min(32767, raw))

    def manifest(self) -> dict:
        return {"source": self.source, "raw_min": self.raw_min, "raw_max": self.raw_max,
                "mm_at_raw_min": self.mm_at_raw_min, "mm_at_raw_max": self.mm_at_raw_max,
                "raw_step": self.raw_step, "wire_break_codes": list(WIRE_BREAK_CODES)}

    @classmethod
    def from_manifest(cls, d: dict) -> "HoistAnalog":
        h = cls(**{k: d[k] for k in ("source", "raw_min", "raw_max", "mm_at_raw_min",
                                      "mm_at_raw_max", "raw_step")})
        h.validate()
        return h


def hoist_reading(hoist: HoistAnalog, bounds_mm: list[int], raw: int) -> tuple[int, int, int | None]:
    """The listing's selection rule for one raw reading: (segment, status, mm).

    Status 1 (invalid) for a wire-break code, 2 (stale) outside the live range, 3 a live reading
    outside the envelope; segment 0 (the fallback) unless the status is 0. Inside the envelope
    segment i covers bounds[i-1] <= mm < bounds[i], the last one including bounds[n] (the PSoC's
    rule, :func:`shapegen.firmware.schedule.segment_for_mm`)."""
    from shapegen.firmware.schedule import segment_for_mm
    raw = int(raw)
    if raw in WIRE_BREAK_CODES:
        return 0, 1, None
    if not hoist.raw_min <= raw <= hoist.raw_max:
        return 0, 2, None
    mm = hoist.mm_of_raw(raw)
    seg = segment_for_mm(bounds_mm, mm)
    return seg, (0 if seg else 3), mm


def check_schedule_fits(tables: list[dict], bounds_mm: list[int], where: str) -> None:
    """The S7-200's capacity for a schedule: directory entries, instants + SBR_0 moves within the
    single-table budget, every table representable on the timers."""
    n = len(tables)
    if n > SCHEDULE_MAX_TABLES:
        raise UserError(f"{where}: segment {SCHEDULE_MAX_TABLES}: the schedule needs {n} tables "
                        f"(fallback included), the S7-200 listing holds {SCHEDULE_MAX_TABLES}", param=lead(where))
    used = 0
    for t in tables:
        used += t["count"] + DESCRIPTOR_MOVES
        if used + len(bounds_mm) > TABLE_CAPACITY:
            raise UserError(f"{where}: {t['name']}: the tables need {sum(x['count'] for x in tables)} "
                            f"instants plus {DESCRIPTOR_MOVES} directory moves per table and "
                            f"{len(bounds_mm)} boundaries, above the S7-200 listing's capacity of "
                            f"{TABLE_CAPACITY} (V memory table and SBR_0 program size)", param=lead(where))
    if bounds_mm[-1] >= 2**31:
        raise UserError(f"{where}: segment {n - 1}: boundary {bounds_mm[-1]} mm is beyond a DINT", param=lead(where))


def schedule_layout(fallback_ticks, segments: list[dict], bounds_mm: list[int], tick_us: int,
                    hoist: HoistAnalog, where: str) -> dict:
    """Where every table, descriptor and boundary goes in V memory, checked against the CPU.

    ``segments``: per segment ``{"toggle_ticks", "min_safe_hold_ticks"}``, in order. Returns what
    the templates see under ``sched`` and the manifest's ``s7200_schedule``."""
    hoist.validate()
    check_representable([0], tick_us)      # the tick is every table's: named as itself, once
    tables = []
    base = TABLE_BASE_VB
    for i, (ticks, msh, name) in enumerate(
            [(fallback_ticks, None, "fallback")]
            + [(s["toggle_ticks"], s.get("min_safe_hold_ticks"), f"segment {k}")
               for k, s in enumerate(segments, 1)]):
        try:
            tk, _ = check_representable(ticks, tick_us)
        except UserError as exc:
            raise UserError(f"{where}: {name}: {exc}", param=lead(where)) from None
        msh = min_safe_hold_ticks(tk) if msh is None else int(msh)
        if not 0 <= msh <= TIMER_MAX_COUNT:
            raise UserError(f"{where}: {name}: min safe hold of {msh} ticks exceeds the timer range "
                            f"{TIMER_MAX_COUNT}", param=lead(where))
        tables.append({"index": i, "name": name, "ticks": [int(t) for t in tk], "count": int(tk.size),
                       "crc": table_crc(tk), "min_safe_hold": msh, "last_tick": int(tk[-1]),
                       "base_vb": base, "end_vb": base + 2 * int(tk.size),
                       "desc_vb": SCHEDULE_DIR_VB + SCHEDULE_DESC_BYTES * i})
        base += 2 * int(tk.size)
    check_schedule_fits(tables, bounds_mm, where)
    return {"tables": tables, "bounds_mm": [int(b) for b in bounds_mm], "segments": len(segments),
            "bounds": [{"vd": f"VD{SCHEDULE_BOUNDS_VB + 4 * i}", "mm": int(b)}
                       for i, b in enumerate(bounds_mm)],
            "hoist": hoist, "w": dict(SCHEDULE_WORDS), "last_tick_op": LATCHED_LAST_TICK,
            "dir_vb": SCHEDULE_DIR_VB, "bounds_vb": SCHEDULE_BOUNDS_VB}


def schedule_manifest(layout: dict) -> dict:
    """The manifest's ``s7200_schedule``: the V-memory map of the schedule."""
    return {"hoist_input": layout["hoist"].manifest(),
            "status_codes": {str(k): v for k, v in HOIST_STATUS.items()},
            "words": dict(layout["w"]), "directory_vb": SCHEDULE_DIR_VB,
            "descriptor_bytes": SCHEDULE_DESC_BYTES, "bounds_vb": SCHEDULE_BOUNDS_VB,
            "max_tables": SCHEDULE_MAX_TABLES,
            "tables": [{k: t[k] for k in ("index", "name", "count", "crc", "min_safe_hold",
                                          "last_tick", "base_vb", "desc_vb")}
                       for t in layout["tables"]]}
