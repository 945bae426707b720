"""Configuration key → subcommand option: which option each key gives its default (data), and
library parameter → option (:data:`PARAM_OPTIONS`): the CLI's words for what the library names.

The argparse side of it, :func:`shapegen.cli.config_options.apply_config`, is the hook the CLI
calls when ``--config`` is given; the demo reads the same rows to list what it applies.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from shapegen.settings.schema import IO_SIGNALS, PSOC_PIN_ROLES, S7_IO_ROLES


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
    value: Callable[[Any], Any]        # Config -> text
    commands: tuple[str, ...] | None = None
    #: options that, typed on the command line, make this default meaningless (e.g. a typed
    #: ``--shaper``/``--freq`` design must not also receive the file's ``--band``s).
    conflicts: tuple[str, ...] = ()


def _bands(cfg):
    from shapegen.settings.config import design_bands_hz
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
    CliMap("--hoist-encoder", ("hoist_psoc5lp.encoder",), lambda c: c["hoist_psoc5lp.encoder"], ("render",)),
    CliMap("--hoist-read", ("hoist_psoc5lp.read_function",),
           lambda c: c["hoist_psoc5lp.read_function"] or None, ("render",)),
    CliMap("--hoist-max-age-ms", ("hoist_psoc5lp.max_age_ms",), lambda c: _g(c["hoist_psoc5lp.max_age_ms"]),
           ("render",)),
    CliMap("--segments", ("schedule.segments",), lambda c: str(c["schedule.segments"]), ("design",)),
    CliMap("--max-segments", ("schedule.max_segments",), lambda c: str(c["schedule.max_segments"]), ("design",)),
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


#: Library parameter -> the option that sets it; ``(command, parameter)`` where a subcommand
#: names it differently. A parameter not listed is shown as it is (a file label, a key).
PARAM_OPTIONS: dict[Any, str] = {
    # shaping
    "frequency_hz": "--freq", "damping": "--damping", "vtol": "--vtol", "shaper_kind": "--shaper",
    "bands_hz": "--band", "min_interval_s": "--min-interval", "max_impulses": "--max-impulses",
    "tick_us": "--tick-us",
    # emulator
    "jitter_us": "--jitter-us", "scan_ms": "--scan-ms", "plant": "--plant",
    "min_interval_ms": "--min-interval-ms", "s7_timing": "--s7-timing", "firmware": "--firmware",
    "cpu": "--cpu", "cpu_cortex_m3": "--cpu cortex-m3", "eeprom": "--eeprom",
    "hoist_fault": "--hoist-fault", "hoisting_length_m": "--length", "speed_m_s": "--speed",
    # firmware
    "target": "--target", "out": "--out", "modbus_uart": "--modbus-uart", "isr_name": "--isr-name",
    "timer_name": "--timer-name", "pins": "--pin", "timer_width": "--timer-width",
    "timer_clock_hz": "--timer-clock-hz", "dead_time_ms": "--dead-time-ms",
    "modbus_address": "--modbus-address", "modbus_baud": "--modbus-baud",
    "hoist_input": "--hoist-input", "hoist_raw": "--hoist-raw", "hoist_raw_step": "--hoist-raw-step",
    "hoist_mm": "--hoist-mm", "hoist_scaling": "--hoist-scaling",
    "hoist_encoder": "--hoist-encoder", "hoist_read": "--hoist-read", "hoist_max_age_ms": "--hoist-max-age-ms",
    ("hmi", "modbus_address"): "--address", ("hmi", "modbus_baud"): "--baud",
    # files and the rest of the commands
    "config": "--config", "rig": "--rig", "params": "--params", "vcd": "--vcd", "trace": "--trace",
    "plot": "--plot", "port": "--port", "serve": "--serve", "baud": "--baud", "cpu_clock_hz": "--cpu-clock-hz",
    "monte_carlo_runs": "--runs", "hold_s": "--hold", "fit": "--fit", "offset_m": "--offset",
    "workers": "--workers", "method": "--method", "csv": "--csv", "model": "--model",
    "trolley_rope_spacing_m": "--trolley-rope-spacing", "hoist_profile": "--hoist-profile",
    "signal": "--signal", "listen": "--listen", "protocol": "--protocol", "schedule": "--schedule",
    # the crane (shapegen.dynamics.crane.CraneParameters)
    "container_mass_kg": "--container-mass", "spreader_mass_kg": "--spreader-mass",
    "container_height_m": "--height", "container_width_m": "--width", "g": "--g",
    "spreader_rope_spacing_m": "--spreader-rope-spacing",
}


def option_of(param: str, command: str | None = None) -> str | None:
    """The option of ``command`` that sets the library parameter ``param`` (None: not an option)."""
    return PARAM_OPTIONS.get((command, param), PARAM_OPTIONS.get(param))


def options_named(exc, command: str | None = None, rename=None) -> str:
    """The message of a :class:`~shapegen.errors.UserError` with each parameter it names replaced
    by its option (``rename(option)`` may name it otherwise, e.g. by a configuration line).

    An error about several parameters starts ``a/b: ...``; the others name them in the text."""
    msg = str(exc)
    params = exc.param if isinstance(exc.param, tuple) else (exc.param,) if exc.param else ()

    def name(p: str) -> str:
        option = option_of(p, command)
        return p if option is None else rename(option) if rename else option
    joint = "/".join(params)
    if len(params) > 1 and msg.startswith(joint + ":"):
        return "/".join(name(p) for p in params) + msg[len(joint):]
    for p in params:
        if option_of(p, command) is not None:
            # a whole word, not part of a path or of another name
            msg = re.sub(rf"(?<![\w./-]){re.escape(p)}(?![\w/-])", lambda _m, p=p: name(p), msg, count=1)
    return msg
