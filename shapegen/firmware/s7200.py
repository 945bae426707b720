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

import re
from pathlib import Path

import numpy as np

from shapegen._version import __version__
from shapegen.errors import UserError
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
    version = (str(prov.get("shapegen_version") or __version__) + ".0.0").split(".")
    fw = (int(version[0]) << 8 | int(version[1])) if version[0].isdigit() and version[1].isdigit() else 0
    return {"base": base, "addr": addr, "baud": baud, "count": modbus_map.REGISTER_COUNT,
            "status_count": modbus_map.STATUS_COUNT, "w": w, "flag": flag,
            "release_now_bit": f"V{rn + 1}.0", "library_vb": MODBUS_LIBRARY_VB,
            "priv": {"prev_state": f"VB{base + 40}", "maneuvers": f"VW{base + 42}",
                     "estops": f"VW{base + 44}", "lost": f"VW{base + 46}", "mode": f"VW{base + 48}"},
            "tick_us": min(int(tick_us), 0xFFFF), "firmware_version": fw & 0xFFFF,
            "map_version": modbus_map.MAP_VERSION}


def render_listing(toggle_ticks, tick_us: int, provenance: dict | None, strategy: str) -> str:
    """One strategy's listing as text with CRLF line ends (what Micro/WIN imports)."""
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
        mb=modbus_layout(tick_us, prov))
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


def render_s7200(out_dir: Path, toggle_ticks: list[int], tick_us: int, provenance: dict) -> None:
    """Write both strategies' listings and the manifest into the existing directory ``out_dir``.

    Raises
    ------
    UserError
        A tick that is no S7-200 timer resolution, two toggles on one tick, a table longer
        than :data:`TABLE_CAPACITY`, or an instant beyond the 32767-count timer range.
    """
    out_dir = Path(out_dir)
    prov = dict(provenance or {})
    listings = {s: render_listing(toggle_ticks, tick_us, prov, s) for s in STRATEGY_FILES}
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
    write_json_atomic(out_dir / MANIFEST, manifest, "out")
