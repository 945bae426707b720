"""The operator panel's Modbus RTU register map: one table for both targets (docs/modbus.md).

Every register is a 16-bit holding register (function 03; the PSoC 5LP also answers function
04 for the same addresses, as input registers), 0-based addresses on the wire (register
40001 of a panel's 1-based list is address 0). The status block (addresses 0 ..
``STATUS_COUNT`` - 1) is read-only; the parameter block after it holds the only writable
registers, and none of them can start motion or touch the safety input: ``command`` resets
the learned time or the counters, ``mode_select`` chooses shaped/unshaped for the next press,
both only accepted while no maneuver runs.

Times are milliseconds (``scale`` 0.001 to seconds, whatever the controller's tick),
saturating at 65535. This module is the single source of the map: the PSoC's
modbus_config.h, the S7-200 listing's V-memory block, the manifest's ``modbus`` block and the
HMI all read it.
"""

from __future__ import annotations

from dataclasses import dataclass

MAP_VERSION = 2          # 2: hoist_mm and fallback_in_use after segment
DEFAULT_SLAVE_ADDRESS = 1
DEFAULT_BAUD = 115200
BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)   # the S7-200 library's set too
DEFAULT_UART = "UART_Modbus"

#: state register values
STATES = ("idle", "pressing", "holding", "releasing", "lockout", "fault")

#: flags register bits
FLAG_BITS = {"safety_ok": 0, "release_now": 1, "maneuver_shaped": 2, "mode_input_shaped": 3,
             "run": 4, "dir_fwd": 5, "dir_rev": 6, "learned_valid": 7, "mode_forced": 8,
             "dead_time": 9}

#: command register values (write); reads return 0
COMMANDS = {"none": 0, "reset_learned": 1, "clear_counters": 2}
#: mode_select values
MODE_SELECT = {"mode_input": 0, "shaped": 1, "unshaped": 2}

#: segment register when the controller runs one table (no hoist schedule)
NO_SEGMENT = 0xFFFF
#: hoist_mm register without a valid, fresh reading (or without a hoist schedule)
NO_HOIST_READING = 0xFFFF
#: hoist_mm register of a valid, fresh reading of 65534 mm or more: the 16-bit word cannot show
#: it, so both targets saturate here and an HMI shows "out of range" (65.534 m itself included:
#: one code for "at least", never a length that looks exact)
HOIST_MM_OUT_OF_RANGE = 0xFFFE


def hoist_length_m(register: int) -> tuple[float | None, bool]:
    """The hoist_mm register as ``(length in m or None, out of range)``: None without a reading,
    and None with ``True`` at the saturation code (65.534 m or longer)."""
    if register == NO_HOIST_READING:
        return None, False
    if register >= HOIST_MM_OUT_OF_RANGE:
        return None, True
    return register / 1000.0, False

#: Modbus exception codes the slaves answer
EXC_ILLEGAL_FUNCTION = 1
EXC_ILLEGAL_ADDRESS = 2
EXC_ILLEGAL_VALUE = 3
EXC_DEVICE_FAILURE = 4


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    unit: str
    scale: float
    writable: bool
    doc: str
    kind: str = "holding"

    def manifest(self) -> dict:
        return {"name": self.name, "address": self.address, "kind": self.kind, "unit": self.unit,
                "scale": self.scale, "writable": self.writable}


_MS = ("s", 0.001)
REGISTERS = tuple(Register(n, a, u, s, w, d) for a, (n, (u, s), w, d) in enumerate((
    ("state", ("", 1), False, "0 idle, 1 pressing (press transition running), 2 holding, "
                              "3 releasing, 4 lockout (E-stop or abort), 5 fault (table check failed)"),
    ("flags", ("", 1), False, "bit field, see FLAG_BITS"),
    ("learned_s", _MS, False, "learned hold time (paper 4.3); 0 = nothing learned yet"),
    ("remaining_s", _MS, False, "time until the command ends if the operator releases at the cue "
                                "(or now, once it has passed); releasing: until standstill"),
    ("release_cue", _MS, False, "time until the operator should release (learned hold - held); "
                                "0 when not holding a shaped maneuver, nothing learned, or now"),
    ("release_now", ("", 1), False, "1 while the operator should release (cue reached)"),
    ("last_hold_s", _MS, False, "effective hold of the last completed shaped maneuver"),
    ("maneuvers", ("", 1), False, "presses from standstill since power-on (wraps at 65536)"),
    ("estops", ("", 1), False, "openings of the safety input since power-on (wraps)"),
    ("lost_ticks", ("", 1), False, "timer ticks the controller's time base could not execute"),
    ("table_id", ("", 1), False, "0 the compiled-in table, 1 a table committed over the bench link"),
    ("table_crc", ("", 1), False, "CRC-16/CCITT-FALSE of the active table (as in the manifest)"),
    ("table_count", ("", 1), False, "toggles of the active table"),
    ("segment", ("", 1), False, "hoist-schedule segment in force (0 fallback, 1..n, 255 "
                                "suspended); 65535 = no schedule"),
    ("hoist_mm", ("mm", 1), False, "the hoist encoder's reading, valid and fresh; 65534 = "
                                   "65534 mm or longer (out of the register's range); 65535 = no "
                                   "such reading or no schedule"),
    ("fallback_in_use", ("", 1), False, "1 while the fallback (full-envelope) command is the one "
                                        "a press takes: the reading is invalid, stale or outside "
                                        "the envelope; 0 otherwise or without a schedule"),
    ("tick_us", ("us", 1), False, "controller tick"),
    ("firmware_version", ("", 1), False, "major * 256 + minor of the shapegen that rendered it"),
    ("map_version", ("", 1), False, f"this register map's version ({MAP_VERSION})"),
    ("command", ("", 1), True, "write 1 = reset the learned time (idle only), 2 = clear the "
                               "maneuver/E-stop/lost-tick counters; reads 0"),
    ("mode_select", ("", 1), True, "0 = the mode input decides, 1 = shaped, 2 = unshaped; "
                                   "written only while idle, takes effect at the next press"),
)))
BY_NAME = {r.name: r for r in REGISTERS}
STATUS_COUNT = sum(1 for r in REGISTERS if not r.writable)
REGISTER_COUNT = len(REGISTERS)
assert all(not r.writable for r in REGISTERS[:STATUS_COUNT])
assert all(r.writable for r in REGISTERS[STATUS_COUNT:])


def silence_us(baud: int) -> int:
    """The RTU frame delimiter t3.5: 3.5 characters of 11 bits, fixed at 1750 us above 19200
    baud (Modbus over Serial Line V1.02, 2.5.1.1)."""
    return 1750 if baud > 19200 else int(-(-35 * 11 * 1_000_000 // (10 * baud)))


def silence_ticks(baud: int, tick_us: int) -> int:
    """t3.5 in whole ticks of the main loop's clock, plus one: the tick counter the main loop
    reads can advance just after a byte arrived, so N ticks of counter guarantee N - 1 of
    real silence."""
    return -(-silence_us(baud) // int(tick_us)) + 1


def check_options(slave_address, baud) -> tuple[int, int]:
    """Validate the slave address (1..247) and baud; returns them as ints (errors name the
    parameters ``modbus_address`` and ``modbus_baud``)."""
    from shapegen.errors import UserError
    try:
        addr = int(slave_address)
    except (TypeError, ValueError):
        raise UserError(f"modbus_address: {slave_address!r} is not a whole number",
                        param="modbus_address") from None
    if not 1 <= addr <= 247:
        raise UserError(f"modbus_address: a Modbus slave address is 1..247, got {addr}", param="modbus_address")
    try:
        b = int(baud)
    except (TypeError, ValueError):
        raise UserError(f"modbus_baud: {baud!r} is not a whole number", param="modbus_baud") from None
    if b not in BAUDS:
        raise UserError(f"modbus_baud: {b} is not one of {', '.join(map(str, BAUDS))}", param="modbus_baud")
    return addr, b


def manifest_block(slave_address: int, baud: int, **extra) -> dict:
    """The manifest's ``modbus`` block (interfaces.md)."""
    return {"slave_address": int(slave_address), "baud": int(baud),
            "registers": [r.manifest() for r in REGISTERS], "map_version": MAP_VERSION,
            "status_count": STATUS_COUNT, **extra}


def decode(words) -> dict:
    """Register words (from address 0) -> the values in SI units, for HMIs and tests."""
    out = {}
    for r, w in zip(REGISTERS, words):
        out[r.name] = w * r.scale if r.unit == "s" else int(w)
    if "state" in out:
        s = out["state"]
        out["state_name"] = STATES[s] if 0 <= s < len(STATES) else f"unknown {s}"
    if "flags" in out:
        out["flag_names"] = sorted(k for k, b in FLAG_BITS.items() if out["flags"] >> b & 1)
    return out
