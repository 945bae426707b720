"""The settings schema: every key of a configuration file and of the emulator parameter file
once, with its type, default, unit, range and help.

The configuration (``--config FILE``, :data:`SCHEMA`) describes one machine; the emulator
parameter file (``shapegen emulate --params FILE``, :data:`EMULATOR_SCHEMA`) the details of the
emulated hardware. Where the two files set the same knob (the relays' delays, the tick jitter, the
S7-200 scan, the crane's operating point), the parameter-file key is declared ``same_as`` the
configuration key and has no default of its own. Where two uses of a knob want different values,
the schema names :data:`PROFILES` instead of keeping two defaults. Units and physical ranges come
from :data:`shapegen.settings.ranges.RANGES` by name; units are part of every key's name.
Generated from here: the emulator's defaults and ``emulator/default_params.toml``, the docs'
key tables (:mod:`shapegen.settings.docs`) and the ``init`` templates
(:mod:`shapegen.settings.templates`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

# The default crane's numbers live with its physics (the paper's Table 1); the schema names them.
from shapegen.dynamics import crane as C
from shapegen.settings.ranges import CHOICES, RANGES

TEMPLATES = {"crane": "crane.toml", "lab": "lab.toml"}

SHAPER_KINDS = ("band", "convolved", "um-zv", "um-zvd", "um-ei", "um-2ei", "zv", "zvd", "ei", "2ei")
TARGETS = ("psoc5lp", "s7-200")
S7_TIMINGS = ("scan", "interrupt")
RIG_KINDS = ("crane", "lab")
IO_SIGNALS = ("joystick_forward", "joystick_reverse", "mode_shaped", "safety_relay",
              "run_output", "direction_forward", "direction_reverse")
# The PSoC target's pin roles (shapegen.firmware.psoc5lp.DEFAULT_PINS) for each signal.
PSOC_PIN_ROLES = dict(zip(IO_SIGNALS, ("joy_fwd", "joy_rev", "mode", "safety", "run", "dir_fwd", "dir_rev")))
# ... and the S7-200 listing's signal names (shapegen.firmware.s7200.IO_DEFAULTS).
S7_IO_ROLES = dict(zip(IO_SIGNALS, ("joy_fwd", "joy_rev", "shaped", "safety_ok", "run", "dir_fwd", "dir_rev")))


@dataclass(frozen=True)
class Key:
    """One setting: where it lives, its type, its default, its help; unit and range by name.

    kind: ``float`` | ``int`` | ``str`` | ``bool`` | ``range`` (two floats, lo ≤ hi) | ``floats``
    (a list) | ``bands`` (a list of [lo, hi]) | ``address`` (an S7-200 bit address, e.g. ``I0.0``)
    | ``ident`` (a C identifier: a PSoC Creator component instance) | ``segments`` (a whole
    number of hoist-schedule segments, or ``"auto"``).

    ``default`` is the value of the ``ideal`` profile; ``realistic`` the value of the
    ``realistic`` profile where the two differ (None: the same). See :data:`PROFILES`.
    """

    section: str
    name: str
    kind: str
    default: Any
    doc: str
    choices: tuple[str, ...] | None = None
    realistic: Any = None
    #: the configuration key (``section.name``) this emulator parameter is the same knob as
    same_as: str | None = None

    @property
    def qualified(self) -> str:
        return f"[{self.section}] {self.name}"

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}"

    @property
    def help(self) -> str:
        """The key's help: its own text, else what its physical range calls the quantity."""
        return self.doc or (RANGES[self.name][3] if self.name in RANGES else "")

    @property
    def unit(self) -> str:
        """The unit (the one the key's name ends in; "" for a ratio, a count or a text)."""
        if self.name in RANGES:
            return RANGES[self.name][2]
        m = _UNIT_SUFFIX.search(self.name)
        return _UNITS[m.group(1)] if m else ""

    @property
    def bounds(self) -> str:
        """The admitted values in words: choices, or the physical range."""
        if self.choices:
            return " | ".join(self.choices)
        if self.name in CHOICES:
            return " | ".join(map(str, CHOICES[self.name]))
        if self.name in RANGES:
            lo, hi = RANGES[self.name][:2]
            return f"{lo:g} … {hi:g}"
        return ""

    def value(self, profile: str = "ideal") -> Any:
        """The key's value in ``profile`` (a fresh copy of lists)."""
        if profile not in PROFILES:
            raise KeyError(profile)
        v = self.realistic if profile == "realistic" and self.realistic is not None else self.default
        return [list(x) for x in v] if self.kind == "bands" else list(v) if isinstance(v, list) else v


_UNIT_SUFFIX = re.compile(r"_(m_s2|m_s|kg_m2|n_m_a|n_m_s|n_s_m|v_s|ohm|m|s|ms|us|hz|kg|pct|ppm|v|h|n|bits)$")
_UNITS = {"m": "m", "s": "s", "ms": "ms", "us": "µs", "hz": "Hz", "kg": "kg", "pct": "%", "ppm": "ppm",
          "m_s": "m/s", "m_s2": "m/s²", "kg_m2": "kg·m²", "n_m_a": "N·m/A", "n_m_s": "N·m·s",
          "n_s_m": "N·s/m", "v_s": "V·s", "ohm": "Ω", "v": "V", "h": "H", "n": "N", "bits": "bits"}

#: Where two uses of one knob want different values, the schema names them as profiles rather
#: than keeping two defaults: every disturbance is zero in ``ideal`` (so ``shapegen emulate``
#: without options reproduces the ideal quantised command exactly, as interfaces.md promises);
#: ``realistic`` is the Panamax crane's relays, jitter and scan (the built-in configuration,
#: ``shapegen init --rig crane``, the demo).
PROFILES = {
    "ideal": "every disturbance zero: `shapegen emulate` without options, the emulator parameter file",
    "realistic": "the Panamax crane's relays, jitter and scan: the built-in configuration, "
                 "`shapegen init --rig crane`, the demo",
}
#: The profile of the built-in configuration (and of a configuration file's keys left out).
CONFIG_PROFILE = "realistic"


# The paper's identified modal bands, eq. (21) (global pendular sway) and eq. (22)
# (spreader–container ringing), over L = 10–30 m and R = 1.295–3.295 m. The one definition.
PAPER_BANDS_HZ = [[0.085449, 0.146484], [0.458620, 0.555420]]
#: Default widening of the envelope's own bands (per cent, both edges). The paper's Simscape
#: model puts f₁ 0.6-2.0 % and f₂ 0.6-1.0 % below this model's multibody bands (Table 3 vs
#: docs/dynamics.md): 2 % is that measured disagreement. It is also about as wide as the band
#: design still meets on the default crane (15 toggles, 0.2 s intervals, V ≤ 5 % on the 1 ms
#: tick): at 2.5 % the command misses Vtol on the tick grid (5.07 %), at 3 % no command with up
#: to 35 toggles exists (docs/identify.md).
DEFAULT_BAND_MARGIN_PCT = 2.0
PAPER_DESIGN_FREQUENCIES_HZ = [0.1160, 0.5070]                   # §3, mean of Table 2/3 ranges

SCHEMA: tuple[Key, ...] = (
    Key("rig", "kind", "str", "crane", "crane | lab: which emulated plant the demo drives",
        choices=RIG_KINDS),
    Key("rig", "name", "str", "Panamax quay crane (paper, Table 1)", "free text for the report"),

    Key("payload", "container_mass_kg", "float", C.DEFAULT_CONTAINER_MASS_KG, "m, container mass"),
    Key("payload", "spreader_mass_kg", "float", C.DEFAULT_SPREADER_MASS_KG, "m_s, spreader mass"),
    Key("payload", "container_height_m", "float", C.DEFAULT_CONTAINER_HEIGHT_M, "a, container height"),
    Key("payload", "container_width_m", "float", C.DEFAULT_CONTAINER_WIDTH_M, "d, container dimension along the travel"),
    Key("payload", "container_length_m", "float", 6.06, "b, out of the plane of motion (report only)"),
    Key("payload", "g_m_s2", "float", C.DEFAULT_G, "gravitational acceleration"),
    Key("payload", "spreader_rope_spacing_m", "float", C.DEFAULT_ROPE_SPACING_M,
        "w, between the rope attachments on the spreader bar (plane of motion)"),
    Key("payload", "trolley_rope_spacing_m", "float", C.DEFAULT_ROPE_SPACING_M,
        "d, between the rope sheaves on the trolley (plane of motion)"),
    Key("payload", "model", "str", "multibody",
        "multibody | masoud | masoud-articulated: the payload model of simulate and the emulated crane",
        choices=("multibody", "masoud", "masoud-articulated")),

    Key("envelope", "hoisting_length_m", "range", list(C.DEFAULT_LENGTH_RANGE_M), "ℓ range [min, max]"),
    Key("envelope", "offset_m", "range", list(C.DEFAULT_OFFSET_RANGE_M), "R range [min, max] (R ≥ a/2)"),
    Key("envelope", "hoisting_length_points", "int", 5, "grid points over the ℓ range"),
    Key("envelope", "offset_points", "int", 5, "grid points over the R range"),
    Key("envelope", "nominal_hoisting_length_m", "float", 30.0, "operating point for `modes`"),
    Key("envelope", "nominal_offset_m", "float", 1.5, "operating point for `modes`"),

    Key("maneuver", "distance_m", "float", C.DEFAULT_DISTANCE_M, "trolley travel of the test maneuver"),
    Key("maneuver", "trolley_speed_m_s", "float", C.DEFAULT_TROLLEY_SPEED_M_S, "commanded trolley speed"),
    Key("maneuver", "settle_s", "float", 20.0, "observation time after the trolley stops"),
    Key("maneuver", "max_hoist_speed_m_s", "float", 0.0,
        "hoisting speed while the trolley travels (widens each hoist-schedule segment)"),
    Key("maneuver", "hoist_profile", "str", "",
        "CSV time_s,hoisting_length_m (time from the press; relative to this file); \"\" = none"),

    Key("shaper", "kind", "str", "band", "band | convolved | um-ei | um-zv | ... (see template)",
        choices=SHAPER_KINDS),
    Key("shaper", "design_frequencies_hz", "floats", PAPER_DESIGN_FREQUENCIES_HZ,
        "one per mode, for per-mode shapers and their convolution"),
    Key("shaper", "bands_hz", "bands", [],
        "[[lo, hi], ...] for the band-guaranteed design; [] = the bands found over the envelope"),
    Key("shaper", "band_margin_pct", "float", DEFAULT_BAND_MARGIN_PCT,
        "widening of the envelope's bands when bands_hz = []"),
    Key("shaper", "vtol", "float", 0.05, "residual vibration tolerance (fraction)"),
    Key("shaper", "damping", "float", 0.0, "damping ratio ζ assumed in the design"),
    Key("shaper", "min_interval_s", "float", 0.2, "no two toggles of the design closer than this"),
    Key("shaper", "max_impulses", "int", 0, "cap on the design's impulses; 0 = no cap"),

    Key("controller", "target", "str", "psoc5lp", "psoc5lp | s7-200", choices=TARGETS),
    Key("controller", "tick_us", "int", 1000, "timer tick of the generated firmware"),
    Key("controller", "s7_timing", "str", "interrupt", "S7-200 strategy: scan | interrupt",
        choices=S7_TIMINGS),

    Key("drive", "relay_operate_ms", "float", 0.0, "relay operate time",
        realistic=10.0),
    Key("drive", "relay_release_ms", "float", 0.0, "relay release time",
        realistic=5.0),
    Key("drive", "relay_operate_spread_ms", "float", 0.0, "standard deviation of the operate time", realistic=1.0),
    Key("drive", "relay_release_spread_ms", "float", 0.0, "standard deviation of the release time", realistic=0.5),
    Key("drive", "emulator_params_file", "str", "",
        "emulator parameter file (motor, drive, relays; relative to this file); \"\" = built-in"),
    Key("drive", "min_switching_interval_ms", "float", 80.0,
        "shortest on/off interval the relay and drive reproduce"),

    Key("disturbances", "jitter_us", "float", 0.0, "tick interrupt jitter (PSoC)", realistic=50.0),
    Key("disturbances", "scan_ms", "range", [1.0, 1.0], "S7-200 scan time range [min, max]", realistic=[8.0, 12.0]),
    Key("disturbances", "monte_carlo_runs", "int", 50, "Monte Carlo runs per target"),
    Key("disturbances", "seed", "int", 20260514, "random seed (reproducible)"),

    Key("controller", "dead_time_ms", "float", 200.0,
        "direction-change dead time after standstill (interlock)"),
    Key("controller", "modbus_slave_address", "int", 1,
        "the operator panel's Modbus RTU slave address (docs/modbus.md)"),
    Key("controller", "modbus_baud", "int", 115200, "Modbus RTU baud (1200 ... 115200)"),

    # The I/O map: S7-200 addresses, and the PSoC Creator pin instances of the same signals.
    *(Key("io_s7200", sig, "address", addr, doc) for sig, addr, doc in (
        ("joystick_forward", "I0.0", "input: joystick forward"),
        ("joystick_reverse", "I0.1", "input: joystick reverse"),
        ("mode_shaped", "I0.2", "input: shaped (1) / unshaped (0) mode"),
        ("safety_relay", "I0.3", "input: safety relay closed = 1"),
        ("run_output", "Q0.0", "output: drive run (the shaped command)"),
        ("direction_forward", "Q0.1", "output: direction relay forward"),
        ("direction_reverse", "Q0.2", "output: direction relay reverse"))),
    *(Key("io_psoc5lp", sig, "ident", inst, f"pin component instance ({role})")
      for sig, (role, inst) in (
        ("joystick_forward", ("joy_fwd", "Pin_JoyFwd")), ("joystick_reverse", ("joy_rev", "Pin_JoyRev")),
        ("mode_shaped", ("mode", "Pin_Mode")), ("safety_relay", ("safety", "Pin_Safety")),
        ("run_output", ("run", "Pin_Run")), ("direction_forward", ("dir_fwd", "Pin_DirFwd")),
        ("direction_reverse", ("dir_rev", "Pin_DirRev")))),
    # The S7-200 listing's hoist input for a hoist-length schedule (render / emulate --schedule).
    Key("hoist_s7200", "input", "str", "AIW0",
        "AIW0..AIW62 (analog input word) or VWn (a V word a drive link writes)"),
    Key("hoist_s7200", "raw_min", "int", 6400,
        "live range start, raw counts (6400 = 4 mA on an EM 231 4-20 mA input)"),
    Key("hoist_s7200", "raw_max", "int", 32000, "live range end, raw counts (32000 = 20 mA)"),
    Key("hoist_s7200", "length_at_raw_min_mm", "int", 0, "hoisting length at raw_min"),
    Key("hoist_s7200", "length_at_raw_max_mm", "int", 40000, "hoisting length at raw_max"),
    Key("hoist_s7200", "raw_step", "int", 8,
        "the module's resolution, raw counts (8: 12 bits left-justified)"),
    # The PSoC 5LP's hoist encoder for a hoist-length schedule (render SCHEDULE --target psoc5lp).
    Key("hoist_psoc5lp", "encoder", "ident", "HoistEnc",
        "hoist encoder component instance (an SPI Master reading an SSI absolute encoder)"),
    Key("hoist_psoc5lp", "read_function", "str", "",
        "the call returning one frame (bits 0-23 mm, bit 31 error); \"\" = ENCODER_ReadRxData"),
    Key("hoist_psoc5lp", "max_age_ms", "float", 20.0,
        "a hoist reading older than this selects the fallback table (the encoder stopped delivering)"),
    # The schedule design (design --schedule hoist).
    Key("schedule", "segments", "segments", "auto",
        'N segments of equal f1 ratio, or "auto" (count and boundaries for the shortest worst duration)'),
    Key("schedule", "max_segments", "int", 6,
        "upper bound of design --schedule hoist --segments auto"),
    Key("psoc5lp", "isr_name", "ident", "Tick", "interrupt component instance isr_NAME"),
    Key("psoc5lp", "timer_name", "ident", "Tick", "timer component instance Timer_NAME"),
    Key("psoc5lp", "modbus_uart", "ident", "UART_Modbus", "the Modbus slave's UART instance"),
    Key("psoc5lp", "timer_width_bits", "int", 16, "8 | 16 | 24 | 32"),
    Key("psoc5lp", "timer_clock_hz", "int", 1_000_000, "timer input clock"),
    Key("psoc5lp", "cpu_clock_hz", "float", 64e6,
        "Cortex-M3 core clock of emulate --cpu cortex-m3"),
)

SCHEMA_BY_SECTION: dict[str, dict[str, Key]] = {}
for _k in SCHEMA:
    SCHEMA_BY_SECTION.setdefault(_k.section, {})[_k.name] = _k


# --------------------------------------------------------------------------------------------
# The emulator parameter file (``shapegen emulate --params FILE``, ``[drive] emulator_params_file``)
# --------------------------------------------------------------------------------------------

def _same(section: str, name: str, config_key: str, doc: str) -> Key:
    """An emulator parameter that is the configuration's ``config_key``: its default (the
    ``ideal`` profile's value), written once, there."""
    k = SCHEMA_BY_SECTION[config_key.split(".")[0]][config_key.split(".")[1]]
    return Key(section, name, k.kind, k.default, doc, same_as=config_key)


def _relay_keys(section: str, docs: bool) -> tuple[Key, ...]:
    def d(text: str) -> str:
        return text if docs else ""
    return (
        _same(section, "operate_ms", "drive.relay_operate_ms", ""),
        _same(section, "operate_spread_ms", "drive.relay_operate_spread_ms",
              d("standard deviation of the operate delay")),
        _same(section, "release_ms", "drive.relay_release_ms", ""),
        _same(section, "release_spread_ms", "drive.relay_release_spread_ms", ""),
        Key(section, "bounce_count", "int", 0, d("contact bounces after each make")),
        Key(section, "bounce_ms", "float", 0.0, d("total bounce time")),
        Key(section, "min_on_ms", "float", 0.0,
            d("shortest contact ON interval the relay reproduces (0 = no limit)")),
        Key(section, "min_off_ms", "float", 0.0, d("shortest contact OFF interval")),
    )


EMULATOR_SCHEMA: tuple[Key, ...] = (
    Key("timer", "crystal_ppm", "float", 0.0, "crystal frequency error; + = fast crystal, ticks come early"),
    _same("timer", "jitter_us", "disturbances.jitter_us", "ISR entry jitter J (--jitter-us overrides)"),
    Key("timer", "jitter_kind", "str", "uniform", "uniform: U[0, J]; halfnormal: |N(0, J)|",
        choices=("uniform", "halfnormal")),
    Key("timer", "latency_us", "float", 0.0, "fixed interrupt latency (request -> output write)"),
    Key("timer", "latency_tail_us", "float", 0.0, "mean of an exponential extra latency"),
    Key("timer", "mask_interval_ms", "float", 0.0,
        "mean time between interrupt-masked stretches (0 = never masked)"),
    Key("timer", "mask_duration_us", "range", [0.0, 0.0],
        "each masked stretch lasts U[min, max]; > one tick loses ticks"),
    Key("timer", "random_phase", "bool", True, "Monte Carlo: the press falls at a random point of the tick"),
    *_relay_keys("relay.run", True),
    *_relay_keys("relay.direction", False),
    _same("s7", "scan_ms", "disturbances.scan_ms", "scan time drawn uniformly per scan from [min, max]"),
    Key("s7", "instruction_us", "float", 0.0,
        "execution time per STL instruction (0 = ideal CPU); interrupts\n"
        "then preempt OB1 at instruction boundaries"),
    _same("crane", "hoisting_length_m", "envelope.nominal_hoisting_length_m", ""),
    _same("crane", "offset_m", "envelope.nominal_offset_m", ""),
    _same("crane", "speed_m_s", "maneuver.trolley_speed_m_s", "trolley speed of the run command (--speed overrides)"),
    Key("crane", "drive_accel_limit_m_s2", "float", 10.0,
        "ramp / torque limit of the speed drive (inf = none)"),
    Key("crane", "drive_bandwidth_hz", "float", 5.0,
        "speed-loop bandwidth, first order, tau = 1/(2 pi f) (inf = none);\n"
        "both inf = the ideal actuator of the paper's eq. (19)"),
    *(Key("lab", name, "float", v, "") for name, v in (
        ("supply_v", 24.0), ("armature_resistance_ohm", 3.0), ("armature_inductance_h", 0.003),
        ("back_emf_v_s", 0.045), ("torque_n_m_a", 0.045), ("rotor_inertia_kg_m2", 3e-6),
        ("gear_ratio", 10.0), ("gear_efficiency", 0.9), ("pulley_radius_m", 0.015),
        ("trolley_mass_kg", 1.5), ("viscous_friction_n_s_m", 2.0), ("coulomb_friction_n", 0.5),
        ("friction_smoothing_m_s", 0.001), ("pendulum_mass_kg", 0.5), ("pendulum_length_m", 0.967),
        ("pendulum_damping_n_m_s", 0.0001))),
    _same("lab", "g", "payload.g_m_s2", ""),
    _same("residual", "window_s", "maneuver.settle_s", "observation window after the trolley has stopped"),
    Key("residual", "max_step_ms", "float", 50.0, "RK4 step bound of the crane payload integration"),
)

#: The notes above each section of the generated ``emulator/default_params.toml``.
EMULATOR_SECTIONS: dict[str, str] = {
    "timer": "Tick-interrupt disturbances of the PSoC path (emulator/timer.py).",
    "relay.run": "The run relay (changeover contact: supply or short across the armature on the lab rig,\n"
                 "the drive's run input on the crane). --relay-operate-ms / --relay-release-ms override the\n"
                 "mean delays of every relay.",
    "relay.direction": "The forward/reverse direction relays (electrically interlocked through their NC contacts).",
    "s7": "S7-200 scan cycle (the interpreter in emulator/s7200/); --scan-ms MIN:MAX overrides.",
    "crane": "The quay crane plant: geometry of the payload (--length/--offset override; masses and\n"
             "container size come from the crane options) and its trolley drive.",
    "lab": "The laboratory rig of the paper's §4.3: relay-switched DC motor, trolley, single pendulum.\n"
           "A small 24 V geared DC motor (Crouzet class); pendulum length chosen so that its frequency\n"
           "is the paper's high design frequency (0.507 Hz), so the paper's UM-EI shaper fits the rig.",
    "residual": "",
}


def emulator_defaults() -> dict:
    """The emulator parameters of the ``ideal`` profile, nested as the file is (``[relay.run]``
    → ``{"relay": {"run": ...}}``)."""
    out: dict = {}
    for k in EMULATOR_SCHEMA:
        table = out
        for part in k.section.split("."):
            table = table.setdefault(part, {})
        table[k.name] = k.value("ideal")
    return out


def setting(dotted: str) -> Key:
    """The configuration key ``section.name``."""
    section, name = dotted.split(".", 1)
    return SCHEMA_BY_SECTION[section][name]
