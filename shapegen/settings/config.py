"""Crane and lab-rig configuration files (TOML): schema, validation with line numbers, CLI defaults.

A configuration describes one machine — a quay crane or a lab rig — once, and every subcommand
reads it with ``--config FILE``; options given on the command line override it. The built-in
default is the paper's Panamax crane (interfaces.md, "The default crane"), and it is exactly what
``shapegen init`` writes (``shapegen/data/crane.toml``; a test keeps the two identical).

Units are part of the key names (``hoisting_length_m``, ``tick_us``, ``scan_ms``), so a value in
the wrong unit is an unknown key, never a silently misread number. Every error names the file,
the line and the key: ``crane.toml:14: [payload] container_mass_kg: must be a positive ...``.
tomllib reports no key positions, so :func:`key_lines` finds them by scanning the text.

The mapping from keys to subcommand options lives in :data:`CLI_MAP` (data: which option each key
sets); the argparse side of it, :func:`shapegen.cli.config_options.apply_config`, is the hook the CLI
calls when ``--config`` is given.
"""

from __future__ import annotations

import difflib
import math
import re
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from shapegen.dynamics.crane import R_ROUNDING_TOLERANCE_M  # the same geometry tolerance as CraneParameters
from shapegen.errors import UserError
from shapegen.fileio import MAX_NESTING, nesting_depth, parse_toml, read_user_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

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


# --------------------------------------------------------------------------------------------
# Physical ranges: one table for every numeric option, configuration key and emulator parameter
# --------------------------------------------------------------------------------------------

#: ``parameter: (min, max, unit, what)``, both ends inclusive, values must be finite. Keyed by
#: parameter (the configuration key's name; a command-line option reaches its parameter through
#: :data:`OPTION_PARAMETERS`). The ends are physical: they admit every crane and lab rig the tool
#: is for (a 0.45 kg pendulum to a 200 t tandem lift) and refuse values no machine has, before a
#: computation overflows. Kept as data so it can move into the settings schema as it is;
#: docs/reliability.md lists it.
RANGES: dict[str, tuple[float, float, str, str]] = {
    # payload and crane
    "container_mass_kg": (0.01, 200_000.0, "kg", "container mass m"),
    "spreader_mass_kg": (0.001, 100_000.0, "kg", "spreader mass m_s"),
    "container_height_m": (0.001, 20.0, "m", "container height a"),
    "container_width_m": (0.001, 30.0, "m", "container width d"),
    "container_length_m": (0.001, 30.0, "m", "container length b"),
    "spreader_rope_spacing_m": (0.01, 30.0, "m", "rope spacing at the spreader"),
    "trolley_rope_spacing_m": (0.01, 30.0, "m", "rope spacing at the trolley"),
    "g_m_s2": (0.1, 30.0, "m/s²", "gravitational acceleration"),
    "g": (0.1, 30.0, "m/s²", "gravitational acceleration"),
    "hoisting_length_m": (0.01, 200.0, "m", "hoisting length ℓ"),
    "nominal_hoisting_length_m": (0.01, 200.0, "m", "hoisting length ℓ"),
    "offset_m": (0.0005, 50.0, "m", "offset R"),
    "nominal_offset_m": (0.0005, 50.0, "m", "offset R"),
    "hoisting_length_points": (1, 1000, "", "grid points"),
    "offset_points": (1, 1000, "", "grid points"),
    "swing_amplitude_deg": (0.001, 60.0, "°", "swing amplitude"),
    # maneuver
    "distance_m": (0.001, 5000.0, "m", "trolley travel"),
    "trolley_speed_m_s": (0.001, 20.0, "m/s", "trolley speed"),
    "speed_m_s": (0.001, 20.0, "m/s", "trolley speed"),
    "settle_s": (0.0, 3600.0, "s", "observation time after the stop"),
    "window_s": (0.0, 3600.0, "s", "observation time after the stop"),
    "press_hold_s": (0.0, 3600.0, "s", "joystick hold time"),
    # shaper design
    "frequency_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "design_frequencies_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "bands_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "band_margin_pct": (0.0, 100.0, "%", "band widening"),
    "max_hoist_speed_m_s": (0.0, 10.0, "m/s", "hoisting speed during travel"),
    "vtol": (1e-4, 0.999, "", "residual vibration tolerance (fraction)"),
    "damping": (0.0, 0.99, "", "damping ratio ζ"),
    "min_interval_s": (0.0, 60.0, "s", "shortest toggle interval"),
    "max_impulses": (0, 1001, "", "impulses"),
    "impulse_time_s": (0.0, 3600.0, "s", "impulse time"),
    "impulse_amplitude": (0.0, 100.0, "", "impulse amplitude"),
    # controller and firmware
    "tick_us": (1, 1_000_000, "µs", "timer tick"),
    "dead_time_ms": (0.0, 60_000.0, "ms", "direction-change dead time"),
    "timer_width_bits": (8, 32, "bits", "PSoC timer width (8, 16, 24 or 32)"),
    "timer_clock_hz": (1, 100_000_000, "Hz", "timer input clock"),
    "cpu_clock_hz": (1e6, 1e9, "Hz", "Cortex-M3 core clock"),
    "baud": (300, 4_000_000, "bit/s", "serial wire rate"),
    "workers": (1, 256, "", "worker processes"),
    "schedule_segments": (1, 50, "", "segments of a hoist schedule"),
    "reply_timeout_s": (0.001, 60.0, "s", "wait for a controller reply"),
    "retries": (0, 100, "", "retries of a frame"),
    # drive, relays and disturbances
    "relay_operate_ms": (0.0, 1000.0, "ms", "relay operate time"),
    "relay_release_ms": (0.0, 1000.0, "ms", "relay release time"),
    "relay_operate_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "relay_release_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "operate_ms": (0.0, 1000.0, "ms", "relay operate time"),
    "release_ms": (0.0, 1000.0, "ms", "relay release time"),
    "operate_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "release_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "bounce_count": (0, 100, "", "contact bounces"),
    "bounce_ms": (0.0, 1000.0, "ms", "contact bounce time"),
    "min_on_ms": (0.0, 10_000.0, "ms", "shortest contact interval"),
    "min_off_ms": (0.0, 10_000.0, "ms", "shortest contact interval"),
    "min_switching_interval_ms": (0.0, 10_000.0, "ms", "shortest switching interval"),
    "jitter_us": (0.0, 100_000.0, "µs", "tick interrupt jitter"),
    "latency_us": (0.0, 100_000.0, "µs", "interrupt latency"),
    "latency_tail_us": (0.0, 100_000.0, "µs", "interrupt latency tail"),
    "mask_interval_ms": (0.0, 1_000_000.0, "ms", "time between masked stretches"),
    "mask_duration_us": (0.0, 1_000_000.0, "µs", "masked stretch"),
    "crystal_ppm": (-10_000.0, 10_000.0, "ppm", "crystal frequency error"),
    "scan_ms": (0.1, 1000.0, "ms", "S7-200 scan time"),
    "instruction_us": (0.0, 1000.0, "µs", "time per STL instruction"),
    "monte_carlo_runs": (1, 1_000_000, "", "Monte Carlo runs"),
    "seed": (0, 2**32 - 1, "", "random seed"),
    "drive_accel_limit_m_s2": (0.001, 1000.0, "m/s²", "drive acceleration limit (inf = none)"),
    "drive_bandwidth_hz": (0.001, 1000.0, "Hz", "speed-loop bandwidth (inf = none)"),
    # the lab rig's DC motor, trolley and pendulum
    "supply_v": (0.1, 1000.0, "V", "supply voltage"),
    "armature_resistance_ohm": (1e-4, 1e4, "Ω", "armature resistance"),
    "armature_inductance_h": (1e-7, 10.0, "H", "armature inductance"),
    "back_emf_v_s": (1e-5, 100.0, "V·s", "back-EMF constant"),
    "torque_n_m_a": (1e-5, 100.0, "N·m/A", "torque constant"),
    "rotor_inertia_kg_m2": (1e-10, 100.0, "kg·m²", "rotor inertia"),
    "gear_ratio": (0.01, 10_000.0, "", "gear ratio"),
    "gear_efficiency": (0.01, 1.0, "", "gear efficiency"),
    "pulley_radius_m": (1e-4, 10.0, "m", "pulley radius"),
    "trolley_mass_kg": (1e-3, 1e6, "kg", "trolley mass"),
    "viscous_friction_n_s_m": (0.0, 1e6, "N·s/m", "viscous friction"),
    "coulomb_friction_n": (0.0, 1e6, "N", "Coulomb friction"),
    "friction_smoothing_m_s": (1e-6, 10.0, "m/s", "friction smoothing speed"),
    "pendulum_mass_kg": (1e-4, 1e6, "kg", "pendulum mass"),
    "pendulum_length_m": (0.01, 200.0, "m", "pendulum length"),
    "pendulum_damping_n_m_s": (0.0, 1e6, "N·m·s", "pendulum damping"),
    "max_step_ms": (0.01, 1000.0, "ms", "integration step bound"),
}

#: Parameters whose values are a set, not an interval.
CHOICES: dict[str, tuple[int, ...]] = {"timer_width_bits": (8, 16, 24, 32)}

#: Command-line option -> parameter of :data:`RANGES`; ``(command, option)`` where one option
#: means different things in different subcommands.
OPTION_PARAMETERS: dict[Any, str] = {
    "--container-mass": "container_mass_kg", "--spreader-mass": "spreader_mass_kg",
    "--height": "container_height_m", "--width": "container_width_m", "--g": "g_m_s2",
    "--length": "hoisting_length_m", "--offset": "offset_m", "--amplitude": "swing_amplitude_deg",
    "--distance": "distance_m", "--speed": "trolley_speed_m_s",
    ("simulate", "--hold"): "settle_s", ("emulate", "--hold"): "press_hold_s",
    ("design", "--hold"): "press_hold_s",
    "--freq": "frequency_hz", "--band": "frequency_hz", "--vtol": "vtol", "--damping": "damping",
    "--min-interval": "min_interval_s", "--max-impulses": "max_impulses",
    "--tick-us": "tick_us", "--dead-time-ms": "dead_time_ms", "--timer-width": "timer_width_bits",
    "--timer-clock-hz": "timer_clock_hz", "--cpu-clock-hz": "cpu_clock_hz", "--baud": "baud", "--workers": "workers",
    "--jitter-us": "jitter_us", "--scan-ms": "scan_ms", "--relay-operate-ms": "relay_operate_ms",
    "--relay-release-ms": "relay_release_ms", "--min-interval-ms": "min_switching_interval_ms",
    "--runs": "monte_carlo_runs", "--seed": "seed",
    "--spreader-rope-spacing": "spreader_rope_spacing_m", "--trolley-rope-spacing": "trolley_rope_spacing_m",
    "--segments": "schedule_segments", "--max-segments": "schedule_segments",
    ("bench", "--timeout"): "reply_timeout_s", ("bench", "--retries"): "retries",
}


#: Work budgets: the largest job a command starts without ``--force``, in the unit each command
#: counts before any work (docs/reliability.md gives the measured cost per unit). Past these a
#: mistyped grid or an extra factor would run for tens of minutes or exhaust memory.
WORK_BUDGETS: dict[str, tuple[int, str]] = {
    "convolution_impulse_products": (100_000, "impulse products (the factors' impulse counts multiplied)"),
    "band_design_seeds": (5_000, "seed convolutions (about 8 per band, multiplied over the bands)"),
    "sweep_points_linear": (200_000, "grid points"),
    "sweep_points_nonlinear": (2_000, "grid points of a nonlinear model"),
    "simulate_rows": (500, "nonlinear maneuver simulations"),
    "monte_carlo_runs": (20_000, "Monte Carlo runs"),
    "monte_carlo_runs_lab": (1_000, "Monte Carlo runs of the lab rig's motor model"),
    "emulated_ticks": (50_000_000, "controller ticks per run (press, hold, release, observation)"),
}


def parameter_of(command: str | None, option: str) -> str | None:
    """The :data:`RANGES` parameter an option of ``command`` sets (None: not a number)."""
    return OPTION_PARAMETERS.get((command, option), OPTION_PARAMETERS.get(option))


def check_range(parameter: str, value: float, where: str) -> float:
    """The one range check: ``value`` finite and within ``RANGES[parameter]``, else a UserError
    naming ``where`` (an option, or file:line and key) with the range and its unit."""
    v = float(value)
    shown = value if isinstance(value, str) else f"{v:g}"
    if not math.isfinite(v):
        raise UserError(f"{where}: must be a finite number, got {shown}")
    if parameter in CHOICES and v not in CHOICES[parameter]:
        raise UserError(f"{where}: must be one of {', '.join(map(str, CHOICES[parameter]))}, got {shown}")
    lo, hi, unit, what = RANGES[parameter]
    if not lo <= v <= hi:
        raise UserError(f"{where}: {shown} is outside {lo:g} to {hi:g}{' ' + unit if unit else ''} "
                        f"({what})")
    return v


# --------------------------------------------------------------------------------------------
# Schema
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Key:
    """One configuration key: its type, its physical constraint and its Panamax default.

    kind: ``float`` | ``int`` | ``str`` | ``range`` (two floats, lo < hi) | ``floats`` (a list)
    | ``bands`` (a list of [lo, hi]) | ``address`` (an S7-200 bit address, e.g. ``I0.0``)
    | ``ident`` (a C identifier: a PSoC Creator component instance).
    """

    section: str
    name: str
    kind: str
    default: Any
    doc: str
    minimum: float | None = None      # inclusive unless ``strict``
    strict: bool = True               # value must be > minimum (else ≥)
    choices: tuple[str, ...] | None = None
    maximum: float | None = None      # exclusive

    @property
    def qualified(self) -> str:
        return f"[{self.section}] {self.name}"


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

    Key("payload", "container_mass_kg", "float", 22000.0, "m, container mass", minimum=0.0),
    Key("payload", "spreader_mass_kg", "float", 6000.0, "m_s, spreader mass", minimum=0.0),
    Key("payload", "container_height_m", "float", 2.591, "a, container height", minimum=0.0),
    Key("payload", "container_width_m", "float", 2.438, "d, container dimension along the travel",
        minimum=0.0),
    Key("payload", "container_length_m", "float", 6.06, "b, out of the plane of motion (report only)",
        minimum=0.0),
    Key("payload", "g_m_s2", "float", 9.81, "gravitational acceleration", minimum=0.0),
    Key("payload", "spreader_rope_spacing_m", "float", 2.438,
        "w, between the rope attachments on the spreader bar (plane of motion)", minimum=0.0),
    Key("payload", "trolley_rope_spacing_m", "float", 2.438,
        "d, between the rope sheaves on the trolley (plane of motion)", minimum=0.0),
    Key("payload", "model", "str", "multibody",
        "multibody | masoud | masoud-articulated: the payload model of simulate and the emulated crane",
        choices=("multibody", "masoud", "masoud-articulated")),

    Key("envelope", "hoisting_length_m", "range", [10.0, 30.0], "ℓ range [min, max]", minimum=0.0),
    Key("envelope", "offset_m", "range", [1.295, 3.295], "R range [min, max] (R ≥ a/2)", minimum=0.0),
    Key("envelope", "hoisting_length_points", "int", 5, "grid points over the ℓ range", minimum=1,
        strict=False),
    Key("envelope", "offset_points", "int", 5, "grid points over the R range", minimum=1, strict=False),
    Key("envelope", "nominal_hoisting_length_m", "float", 30.0, "operating point for `modes`",
        minimum=0.0),
    Key("envelope", "nominal_offset_m", "float", 1.5, "operating point for `modes`", minimum=0.0),

    Key("maneuver", "distance_m", "float", 16.0, "trolley travel of the test maneuver", minimum=0.0),
    Key("maneuver", "trolley_speed_m_s", "float", 2.0, "commanded trolley speed", minimum=0.0),
    Key("maneuver", "settle_s", "float", 20.0, "observation time after the trolley stops",
        minimum=0.0),
    Key("maneuver", "max_hoist_speed_m_s", "float", 0.0,
        "hoisting speed while the trolley travels (widens each hoist-schedule segment)", minimum=0.0,
        strict=False),
    Key("maneuver", "hoist_profile", "str", "",
        "CSV time_s,hoisting_length_m (time from the press; relative to this file); \"\" = none"),

    Key("shaper", "kind", "str", "band", "band | convolved | um-ei | um-zv | ... (see template)",
        choices=SHAPER_KINDS),
    Key("shaper", "design_frequencies_hz", "floats", PAPER_DESIGN_FREQUENCIES_HZ,
        "one per mode, for per-mode shapers and their convolution", minimum=0.0),
    Key("shaper", "bands_hz", "bands", [],
        "[[lo, hi], ...] for the band-guaranteed design; [] = the bands found over the envelope",
        minimum=0.0),
    Key("shaper", "band_margin_pct", "float", DEFAULT_BAND_MARGIN_PCT,
        "widening of the envelope's bands when bands_hz = []", minimum=0.0, strict=False),
    Key("shaper", "vtol", "float", 0.05, "residual vibration tolerance (fraction)", minimum=0.0,
        maximum=1.0),
    Key("shaper", "damping", "float", 0.0, "damping ratio ζ assumed in the design", minimum=0.0,
        strict=False, maximum=1.0),
    Key("shaper", "min_interval_s", "float", 0.2, "no two toggles of the design closer than this",
        minimum=0.0, strict=False),
    Key("shaper", "max_impulses", "int", 0, "cap on the design's impulses; 0 = no cap", minimum=0,
        strict=False),

    Key("controller", "target", "str", "psoc5lp", "psoc5lp | s7-200", choices=TARGETS),
    Key("controller", "tick_us", "int", 1000, "timer tick of the generated firmware", minimum=0),
    Key("controller", "s7_timing", "str", "interrupt", "S7-200 strategy: scan | interrupt",
        choices=S7_TIMINGS),

    Key("drive", "relay_operate_ms", "float", 10.0, "relay operate time", minimum=0.0, strict=False),
    Key("drive", "relay_release_ms", "float", 5.0, "relay release time", minimum=0.0, strict=False),
    Key("drive", "relay_operate_spread_ms", "float", 1.0, "standard deviation of the operate time",
        minimum=0.0, strict=False),
    Key("drive", "relay_release_spread_ms", "float", 0.5, "standard deviation of the release time",
        minimum=0.0, strict=False),
    Key("drive", "emulator_params_file", "str", "",
        "emulator parameter file (motor, drive, relays; relative to this file); \"\" = built-in"),
    Key("drive", "min_switching_interval_ms", "float", 80.0,
        "shortest on/off interval the relay and drive reproduce", minimum=0.0, strict=False),

    Key("disturbances", "jitter_us", "float", 50.0, "tick interrupt jitter (PSoC)", minimum=0.0,
        strict=False),
    Key("disturbances", "scan_ms", "range", [8.0, 12.0], "S7-200 scan time range [min, max]",
        minimum=0.0),
    Key("disturbances", "monte_carlo_runs", "int", 50, "Monte Carlo runs per target", minimum=1,
        strict=False),
    Key("disturbances", "seed", "int", 20260514, "random seed (reproducible)", minimum=0,
        strict=False),

    Key("controller", "dead_time_ms", "float", 200.0,
        "direction-change dead time after standstill (interlock)", minimum=0.0, strict=False),
    Key("controller", "modbus_slave_address", "int", 1,
        "the operator panel's Modbus RTU slave address (docs/modbus.md)", minimum=1, strict=False,
        maximum=248),
    Key("controller", "modbus_baud", "int", 115200, "Modbus RTU baud (1200 ... 115200)",
        minimum=1200, strict=False),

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
        "live range start, raw counts (6400 = 4 mA on an EM 231 4-20 mA input)", minimum=-32768,
        strict=True),
    Key("hoist_s7200", "raw_max", "int", 32000, "live range end, raw counts (32000 = 20 mA)",
        minimum=-32768, strict=True, maximum=32767),
    Key("hoist_s7200", "length_at_raw_min_mm", "int", 0, "hoisting length at raw_min",
        minimum=0, strict=False),
    Key("hoist_s7200", "length_at_raw_max_mm", "int", 40000, "hoisting length at raw_max",
        minimum=0, strict=False),
    Key("hoist_s7200", "raw_step", "int", 8,
        "the module's resolution, raw counts (8: 12 bits left-justified)", minimum=1, strict=False),
    Key("psoc5lp", "isr_name", "ident", "Tick", "interrupt component instance isr_NAME"),
    Key("psoc5lp", "timer_name", "ident", "Tick", "timer component instance Timer_NAME"),
    Key("psoc5lp", "modbus_uart", "ident", "UART_Modbus", "the Modbus slave's UART instance"),
    Key("psoc5lp", "timer_width_bits", "int", 16, "8 | 16 | 24 | 32", minimum=8, strict=False),
    Key("psoc5lp", "timer_clock_hz", "int", 1_000_000, "timer input clock", minimum=0),
    Key("psoc5lp", "cpu_clock_hz", "float", 64e6,
        "Cortex-M3 core clock of emulate --cpu cortex-m3", minimum=0.0),
)

SCHEMA_BY_SECTION: dict[str, dict[str, Key]] = {}
for _k in SCHEMA:
    SCHEMA_BY_SECTION.setdefault(_k.section, {})[_k.name] = _k


# --------------------------------------------------------------------------------------------
# Locating keys in the text (tomllib gives values, not positions)
# --------------------------------------------------------------------------------------------

_TABLE_RE = re.compile(r"^\s*\[\s*([A-Za-z0-9_\-\.\" ]+?)\s*\]\s*(#.*)?$")
_KEY_RE = re.compile(r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\")(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"))*)\s*=")


def _strip_strings(s: str) -> str:
    """Remove quoted strings and the comment, so bracket counting sees only structure."""
    s = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', '""', s)
    return s.split("#", 1)[0]


def key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Map every key path (``("payload", "container_mass_kg")``) and table to its 1-based line.

    Tables map as ``("payload",)``. Continuation lines of multi-line arrays are skipped.
    """
    out: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    depth = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        if depth > 0:  # inside a multi-line array value
            bare = _strip_strings(line)
            depth += bare.count("[") - bare.count("]")
            continue
        m = _TABLE_RE.match(line)
        if m and not line.lstrip().startswith("[["):
            table = tuple(p.strip().strip('"') for p in m.group(1).split("."))
            out.setdefault(table, lineno)
            continue
        m = _KEY_RE.match(line)
        if m:
            path = table + tuple(p.strip().strip('"') for p in m.group(1).split("."))
            out.setdefault(path, lineno)
            bare = _strip_strings(line[m.end():])
            depth = max(0, bare.count("[") - bare.count("]"))
    return out


# --------------------------------------------------------------------------------------------
# The loaded configuration
# --------------------------------------------------------------------------------------------

@dataclass
class Config:
    """A validated configuration: every schema key has a value (file or Panamax default).

    ``values[(section, name)]`` holds the value; ``lines`` the line each key came from (absent for
    defaults); ``path`` the file (None for the built-in default).
    """

    values: dict[tuple[str, str], Any]
    path: Path | None = None
    lines: dict[tuple[str, ...], int] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        section, name = key.split(".", 1)
        return self.values[(section, name)]

    def where(self, section: str, name: str) -> str:
        """``file:line: [section] name`` for messages (``[section] name`` for defaults)."""
        k = SCHEMA_BY_SECTION[section][name]
        if self.path is None:
            return f"built-in default {k.qualified}"
        line = self.lines.get((section, name))
        return f"{self.path}:{line}: {k.qualified}" if line else f"{self.path}: {k.qualified} (default)"

    # Derived quantities used by the commands and the demo --------------------------------
    @property
    def lengths_m(self) -> np.ndarray:
        lo, hi = self["envelope.hoisting_length_m"]
        return np.linspace(lo, hi, self["envelope.hoisting_length_points"])

    @property
    def offsets_m(self) -> np.ndarray:
        lo, hi = self["envelope.offset_m"]
        return np.linspace(lo, hi, self["envelope.offset_points"])

    @property
    def press_hold_s(self) -> float:
        """How long the joystick is held for the test maneuver: distance / speed (8 s on the crane)."""
        return self["maneuver.distance_m"] / self["maneuver.trolley_speed_m_s"]

    def crane(self, hoisting_length_m: float | None = None, offset_m: float | None = None):
        """The :class:`~shapegen.dynamics.crane.CraneParameters` at one geometry (nominal by default)."""
        from shapegen.dynamics.crane import CraneParameters
        return CraneParameters(
            hoisting_length_m=self["envelope.nominal_hoisting_length_m"] if hoisting_length_m is None
            else hoisting_length_m,
            offset_m=self["envelope.nominal_offset_m"] if offset_m is None else offset_m,
            container_mass_kg=self["payload.container_mass_kg"],
            spreader_mass_kg=self["payload.spreader_mass_kg"],
            container_height_m=self["payload.container_height_m"],
            container_width_m=self["payload.container_width_m"],
            g=self["payload.g_m_s2"],
            spreader_rope_spacing_m=self["payload.spreader_rope_spacing_m"],
            trolley_rope_spacing_m=self["payload.trolley_rope_spacing_m"])

    def resolve_path(self, text: str) -> Path:
        """A path written in the file, relative to the file's own directory."""
        p = Path(text)
        return p if p.is_absolute() or self.path is None else self.path.parent / p

    def s7_io_map(self) -> dict[str, str]:
        """The S7-200 I/O map keyed by the listing's signal names."""
        return {S7_IO_ROLES[s]: self[f"io_s7200.{s}"] for s in IO_SIGNALS}

    def as_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for (section, name), v in self.values.items():
            out.setdefault(section, {})[name] = v
        return out


def _fmt_value(v: Any) -> str:
    return repr(v) if not isinstance(v, str) else f'"{v}"'


def _check_number(key: Key, v: Any, where: str, integer: bool = False) -> float | int:
    unit_hint = ""
    m = re.search(r"_(m|s|ms|us|hz|kg|pct|m_s|m_s2)$", key.name)
    if m:
        unit_hint = f" (the unit, {m.group(1).replace('_', '/')}, is in the key's name)"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        want = "an integer" if integer else "a number"
        raise UserError(f"{where}: expected {want}{unit_hint}, got {_fmt_value(v)}")
    if integer and not isinstance(v, int):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        else:
            raise UserError(f"{where}: expected an integer, got {v!r}")
    if not math.isfinite(v):
        raise UserError(f"{where}: must be finite, got {v!r}")
    if key.minimum is not None:
        if key.strict and not v > key.minimum:
            raise UserError(f"{where}: must be > {key.minimum:g}, got {v!r}")
        if not key.strict and not v >= key.minimum:
            raise UserError(f"{where}: must be ≥ {key.minimum:g}, got {v!r}")
    if key.maximum is not None and not v < key.maximum:
        raise UserError(f"{where}: must be < {key.maximum:g}, got {v!r}")
    if key.name in RANGES:
        check_range(key.name, v, where)
    return int(v) if integer else float(v)


_ADDRESS_RE = re.compile(r"^(I|Q|M|V|SM)[0-9]+\.[0-7]$")
_IDENT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _coerce(key: Key, v: Any, where: str) -> Any:
    """Type- and range-check one value; returns it in canonical Python form."""
    if key.kind == "float":
        return _check_number(key, v, where)
    if key.kind == "int":
        return _check_number(key, v, where, integer=True)
    if key.kind in ("str", "address", "ident"):
        if not isinstance(v, str):
            raise UserError(f"{where}: expected a string, got {_fmt_value(v)}")
        if key.choices and v not in key.choices:
            raise UserError(f"{where}: must be one of {', '.join(key.choices)}; got {v!r}")
        if key.kind == "address" and not _ADDRESS_RE.match(v):
            raise UserError(f"{where}: {v!r} is not an S7-200 bit address (e.g. I0.0, Q0.1, M1.7)")
        if key.kind == "ident" and not _IDENT_RE.match(v):
            raise UserError(f"{where}: {v!r} is not a C identifier (a PSoC Creator instance name)")
        return v
    if key.kind == "range":
        if not isinstance(v, list) or len(v) != 2:
            raise UserError(f"{where}: expected [min, max], got {_fmt_value(v)}")
        lo, hi = (_check_number(key, x, where) for x in v)
        if not lo <= hi:
            raise UserError(f"{where}: min {lo:g} is above max {hi:g}")
        return [lo, hi]
    if key.kind == "floats":
        if not isinstance(v, list) or not v:
            raise UserError(f"{where}: expected a non-empty list of numbers, got {_fmt_value(v)}")
        return [_check_number(key, x, where) for x in v]
    if key.kind == "bands":
        if not isinstance(v, list):
            raise UserError(f"{where}: expected a list of [lo, hi] bands, got {_fmt_value(v)}")
        out = []
        for b in v:
            if not isinstance(b, list) or len(b) != 2:
                raise UserError(f"{where}: each band must be [lo, hi], got {_fmt_value(b)}")
            lo, hi = (_check_number(key, x, where) for x in b)
            if not lo < hi:
                raise UserError(f"{where}: band [{lo:g}, {hi:g}] is empty or inverted")
            out.append([lo, hi])
        return out
    raise AssertionError(key.kind)  # pragma: no cover - schema bug


def _defaults() -> dict[tuple[str, str], Any]:
    return {(k.section, k.name): (list(map(list, k.default)) if k.kind == "bands"
                                  else list(k.default) if isinstance(k.default, list) else k.default)
            for k in SCHEMA}


def default_config() -> Config:
    """The built-in default: the paper's Panamax crane."""
    return Config(_defaults())


def parse_config(text: str, path: str | Path) -> Config:
    """Parse and validate configuration text; ``path`` names the file in every error."""
    path = Path(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"--config {path}: not valid TOML: {exc}") from None
    except (RecursionError, ValueError):
        data = parse_toml(text, f"--config {path}")  # says what is wrong in one line
    if nesting_depth(data) > MAX_NESTING:
        raise UserError(f"--config {path}: nested deeper than {MAX_NESTING} levels")
    lines = key_lines(text)

    def at(*keypath: str) -> str:
        line = lines.get(tuple(keypath))
        return f"{path}:{line}" if line else f"{path}"

    values = _defaults()
    for section, table in data.items():
        if section not in SCHEMA_BY_SECTION:
            hint = difflib.get_close_matches(section, SCHEMA_BY_SECTION, n=1)
            raise UserError(f"{at(section)}: unknown section [{section}]"
                            + (f"; did you mean [{hint[0]}]?" if hint else
                               f"; known: {', '.join(SCHEMA_BY_SECTION)}"))
        if not isinstance(table, dict):
            raise UserError(f"{at(section)}: {section} must be a table [{section}], not a value")
        known = SCHEMA_BY_SECTION[section]
        for name, v in table.items():
            if name not in known:
                hint = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
                raise UserError(f"{at(section, name)}: [{section}] {name}: unknown key"
                                + (f"; did you mean {hint[0]}?" if hint else "")
                                + " (units are part of the names, e.g. _m, _s, _ms, _hz)")
            values[(section, name)] = _coerce(known[name], v, f"{at(section, name)}: [{section}] {name}")
    cfg = Config(values, path, lines)
    _check_consistency(cfg)
    return cfg


def _check_consistency(cfg: Config) -> None:
    """Relations between keys (each error names the key that breaks it)."""
    half_a = 0.5 * cfg["payload.container_height_m"]
    # The paper's R min (1.295 m) is a/2 with a rounded to 2.59 m (§2.4) while Table 1 has
    # a = 2.591 m: accept R down to 1 mm below a/2 (zero gap, within rounding).
    if cfg["envelope.offset_m"][0] < half_a - R_ROUNDING_TOLERANCE_M:
        raise UserError(f"{cfg.where('envelope', 'offset_m')}: R min {cfg['envelope.offset_m'][0]:g} m "
                        f"is below half the container height ({half_a:g} m): the container's top "
                        f"would be above the spreader joint")
    if cfg["envelope.nominal_offset_m"] < half_a - R_ROUNDING_TOLERANCE_M:
        raise UserError(f"{cfg.where('envelope', 'nominal_offset_m')}: R = "
                        f"{cfg['envelope.nominal_offset_m']:g} m is below half the container height "
                        f"({half_a:g} m)")
    hoist = cfg["maneuver.hoist_profile"]
    if hoist and not cfg.resolve_path(hoist).is_file():
        raise UserError(f"{cfg.where('maneuver', 'hoist_profile')}: file {cfg.resolve_path(hoist)} not found")
    params = cfg["drive.emulator_params_file"]
    if params and not cfg.resolve_path(params).is_file():
        raise UserError(f"{cfg.where('drive', 'emulator_params_file')}: file {cfg.resolve_path(params)} not found")
    tick_s = cfg["controller.tick_us"] * 1e-6
    if cfg["shaper.min_interval_s"] and cfg["shaper.min_interval_s"] < tick_s:
        raise UserError(f"{cfg.where('shaper', 'min_interval_s')}: {cfg['shaper.min_interval_s']:g} s "
                        f"is shorter than one controller tick ({tick_s:g} s)")


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration file (UserError naming the file on any problem)."""
    text = read_user_text(path, "--config", encoding="utf-8-sig", kind="config")  # a BOM (Windows editors) is not TOML
    return parse_config(text, Path(path))


def template_text(rig: str = "crane") -> str:
    """The commented template ``shapegen init --rig RIG`` writes (package data)."""
    if rig not in TEMPLATES:
        raise UserError(f"--rig: must be one of {', '.join(TEMPLATES)}; got {rig!r}")
    return resources.files("shapegen").joinpath("data", TEMPLATES[rig]).read_text(encoding="utf-8")


# --------------------------------------------------------------------------------------------
# Configuration → subcommand options
# --------------------------------------------------------------------------------------------

def _g(x: float) -> str:
    return repr(float(x)) if not float(x).is_integer() else f"{float(x):g}"


def _csv(xs: Iterable[float]) -> str:
    return ",".join(f"{x:.6g}" for x in xs)


@dataclass(frozen=True)
class CliMap:
    """``option`` (as typed on the command line) takes its default from ``keys`` via ``value``.

    ``commands``: the subcommands where this mapping applies (None = every subcommand that has
    the option). ``value(cfg)`` returns the option's command-line text (``str``), a list of
    texts for repeatable options, ``True``/``False`` for flags, or None to leave it alone.
    """

    option: str
    keys: tuple[str, ...]
    value: Callable[[Config], Any]
    commands: tuple[str, ...] | None = None
    #: options that, typed on the command line, make this default meaningless (e.g. a typed
    #: ``--shaper``/``--freq`` design must not also receive the file's ``--band``s).
    conflicts: tuple[str, ...] = ()


def design_bands_hz(cfg: Config, found=None) -> list[list[float]]:
    """The bands the band-guaranteed command is designed for: ``[shaper] bands_hz``, or (``[]``)
    the envelope's own f₁ and f₂ bands widened by ``band_margin_pct`` on both sides.

    ``found``: the envelope's bands (``{"f1_hz": [lo, hi], "f2_hz": [lo, hi]}``) if the caller
    computed them (the demo, on the multibody model); default the closed-form linear sweep
    over the configured grid (milliseconds; the two agree to < 0.1 % at small sway).
    """
    if cfg["shaper.bands_hz"]:
        return [list(b) for b in cfg["shaper.bands_hz"]]
    if found is None:
        from shapegen.dynamics.envelope import linear_sweep
        found = linear_sweep(cfg.crane(), cfg.lengths_m, cfg.offsets_m).bands()
    k = cfg["shaper.band_margin_pct"] / 100.0
    return [[found[m][0] * (1 - k), found[m][1] * (1 + k)] for m in ("f1_hz", "f2_hz")]


def _bands(cfg: Config):
    return [f"{lo:.6g}:{hi:.6g}" for lo, hi in design_bands_hz(cfg)] or None


CLI_MAP: tuple[CliMap, ...] = (
    CliMap("--container-mass", ("payload.container_mass_kg",), lambda c: _g(c["payload.container_mass_kg"])),
    CliMap("--spreader-mass", ("payload.spreader_mass_kg",), lambda c: _g(c["payload.spreader_mass_kg"])),
    CliMap("--height", ("payload.container_height_m",), lambda c: _g(c["payload.container_height_m"])),
    CliMap("--width", ("payload.container_width_m",), lambda c: _g(c["payload.container_width_m"])),
    CliMap("--g", ("payload.g_m_s2",), lambda c: _g(c["payload.g_m_s2"])),
    CliMap("--spreader-rope-spacing", ("payload.spreader_rope_spacing_m",),
           lambda c: _g(c["payload.spreader_rope_spacing_m"])),
    CliMap("--trolley-rope-spacing", ("payload.trolley_rope_spacing_m",),
           lambda c: _g(c["payload.trolley_rope_spacing_m"])),
    CliMap("--model", ("payload.model",), lambda c: c["payload.model"], ("simulate", "emulate")),
    CliMap("--hoist-profile", ("maneuver.hoist_profile",),
           lambda c: str(c.resolve_path(c["maneuver.hoist_profile"])) if c["maneuver.hoist_profile"] else None,
           ("simulate", "emulate")),
    # One geometry for `modes` and the emulated crane plant; the whole grid for the sweeps.
    CliMap("--length", ("envelope.nominal_hoisting_length_m",),
           lambda c: _g(c["envelope.nominal_hoisting_length_m"]), ("modes", "emulate")),
    CliMap("--offset", ("envelope.nominal_offset_m",),
           lambda c: _g(c["envelope.nominal_offset_m"]), ("modes", "emulate")),
    CliMap("--length", ("envelope.hoisting_length_m", "envelope.hoisting_length_points"),
           lambda c: _csv(c.lengths_m), ("sweep", "simulate")),
    CliMap("--offset", ("envelope.offset_m", "envelope.offset_points"),
           lambda c: _csv(c.offsets_m), ("sweep", "simulate")),
    CliMap("--distance", ("maneuver.distance_m",), lambda c: _g(c["maneuver.distance_m"])),
    CliMap("--speed", ("maneuver.trolley_speed_m_s",), lambda c: _g(c["maneuver.trolley_speed_m_s"])),
    CliMap("--hold", ("maneuver.settle_s",), lambda c: _g(c["maneuver.settle_s"]), ("simulate",)),
    CliMap("--hold", ("maneuver.distance_m", "maneuver.trolley_speed_m_s"),
           lambda c: _g(c.press_hold_s), ("emulate",)),
    CliMap("--shaper", ("shaper.kind",),
           lambda c: c["shaper.kind"] if c["shaper.kind"] not in ("band", "convolved") else None,
           ("design",), conflicts=("--band",)),
    CliMap("--freq", ("shaper.design_frequencies_hz",),
           lambda c: None if c["shaper.kind"] == "band" else [f"{f:.6g}" for f in c["shaper.design_frequencies_hz"]],
           ("design",), conflicts=("--band",)),
    CliMap("--band", ("shaper.bands_hz",),
           lambda c: _bands(c) if c["shaper.kind"] == "band" else None, ("design",),
           conflicts=("--shaper", "--freq")),
    CliMap("--vtol", ("shaper.vtol",), lambda c: _g(c["shaper.vtol"]), ("design",)),
    CliMap("--damping", ("shaper.damping",), lambda c: _g(c["shaper.damping"]), ("design",)),
    CliMap("--min-interval", ("shaper.min_interval_s",), lambda c: _g(c["shaper.min_interval_s"]),
           ("design",)),
    CliMap("--max-impulses", ("shaper.max_impulses",),
           lambda c: str(c["shaper.max_impulses"]) if c["shaper.max_impulses"] else None, ("design",)),
    CliMap("--tick-us", ("controller.tick_us",), lambda c: str(c["controller.tick_us"])),
    CliMap("--target", ("controller.target",), lambda c: c["controller.target"]),
    CliMap("--s7-timing", ("controller.s7_timing",), lambda c: c["controller.s7_timing"]),
    CliMap("--relay-operate-ms", ("drive.relay_operate_ms",), lambda c: _g(c["drive.relay_operate_ms"])),
    CliMap("--relay-release-ms", ("drive.relay_release_ms",), lambda c: _g(c["drive.relay_release_ms"])),
    CliMap("--params", ("drive.emulator_params_file",),
           lambda c: str(c.resolve_path(c["drive.emulator_params_file"])) if c["drive.emulator_params_file"] else None,
           ("emulate",)),
    CliMap("--min-interval-ms", ("drive.min_switching_interval_ms",),
           lambda c: _g(c["drive.min_switching_interval_ms"])),
    CliMap("--jitter-us", ("disturbances.jitter_us",), lambda c: _g(c["disturbances.jitter_us"])),
    CliMap("--scan-ms", ("disturbances.scan_ms",),
           lambda c: f"{_g(c['disturbances.scan_ms'][0])}:{_g(c['disturbances.scan_ms'][1])}"),
    CliMap("--seed", ("disturbances.seed",), lambda c: str(c["disturbances.seed"])),
    CliMap("--plant", ("rig.kind",), lambda c: c["rig.kind"], ("emulate",)),
    CliMap("--dead-time-ms", ("controller.dead_time_ms",), lambda c: _g(c["controller.dead_time_ms"])),
    CliMap("--modbus-address", ("controller.modbus_slave_address",),
           lambda c: str(c["controller.modbus_slave_address"]), ("render",)),
    CliMap("--modbus-baud", ("controller.modbus_baud",), lambda c: str(c["controller.modbus_baud"]),
           ("render",)),
    CliMap("--modbus-uart", ("psoc5lp.modbus_uart",), lambda c: c["psoc5lp.modbus_uart"], ("render",)),
    CliMap("--hoist-input", ("hoist_s7200.input",), lambda c: c["hoist_s7200.input"],
           ("render", "emulate")),
    CliMap("--hoist-raw", ("hoist_s7200.raw_min", "hoist_s7200.raw_max"),
           lambda c: f"{c['hoist_s7200.raw_min']}:{c['hoist_s7200.raw_max']}", ("render", "emulate")),
    CliMap("--hoist-mm", ("hoist_s7200.length_at_raw_min_mm", "hoist_s7200.length_at_raw_max_mm"),
           lambda c: f"{c['hoist_s7200.length_at_raw_min_mm']}:{c['hoist_s7200.length_at_raw_max_mm']}",
           ("render", "emulate")),
    CliMap("--hoist-raw-step", ("hoist_s7200.raw_step",), lambda c: str(c["hoist_s7200.raw_step"]),
           ("render", "emulate")),
    CliMap("--isr-name", ("psoc5lp.isr_name",), lambda c: c["psoc5lp.isr_name"]),
    CliMap("--timer-name", ("psoc5lp.timer_name",), lambda c: c["psoc5lp.timer_name"]),
    CliMap("--timer-width", ("psoc5lp.timer_width_bits",), lambda c: str(c["psoc5lp.timer_width_bits"])),
    CliMap("--timer-clock-hz", ("psoc5lp.timer_clock_hz",), lambda c: str(c["psoc5lp.timer_clock_hz"])),
    CliMap("--cpu-clock-hz", ("psoc5lp.cpu_clock_hz",), lambda c: _g(c["psoc5lp.cpu_clock_hz"]),
           ("emulate",)),
    CliMap("--pin", tuple(f"io_psoc5lp.{sig}" for sig in IO_SIGNALS),
           lambda c: [f"{PSOC_PIN_ROLES[sig]}={c['io_psoc5lp.' + sig]}" for sig in IO_SIGNALS]),
    CliMap("--io", tuple(f"io_s7200.{sig}" for sig in IO_SIGNALS),
           lambda c: [f"{S7_IO_ROLES[sig]}={c['io_s7200.' + sig]}" for sig in IO_SIGNALS]),
)


def config_from_args(args) -> Config:
    """The configuration a command runs with: ``--config``'s, or the built-in default."""
    cfg = getattr(args, "config_data", None)
    if cfg is not None:
        return cfg
    if getattr(args, "config", None):
        return load_config(args.config)
    return default_config()
