"""Parameters ↔ command-line options: the one place the CLI names what the library calls a parameter.

The library raises :class:`~shapegen.errors.UserError` with ``param=`` (``"vtol"``); :func:`describe`
shows it as the option (``--vtol``, ``shapegen.settings.climap.PARAM_OPTIONS``) or, when the option's value came from
the ``--config`` file, as ``file:line: [section] key``. :data:`OPTION_PARAMETERS` goes the other
way: an option to the parameter whose physical range (:data:`shapegen.settings.ranges.RANGES`)
checks its numbers. :func:`default` gives an option the schema's default; :func:`keyed_option`
adds an option whose default, and the help's ``(default …)``, are a schema key's.
"""

from __future__ import annotations

from typing import Any

from shapegen.settings.climap import PARAM_OPTIONS, option_of, options_named  # noqa: F401 (the table)

def describe(exc, command: str | None = None, config_where: dict[str, str] | None = None) -> str:
    """The message of a :class:`~shapegen.errors.UserError` in the user's words: each parameter it
    names replaced by its option, or by the configuration line that set that option."""
    return options_named(exc, command, lambda option: (config_where or {}).get(option, option))


def from_config(args, option: str) -> bool:
    """Did ``option``'s value come from the ``--config`` file (not typed on the command line)?"""
    return option in (getattr(args, "config_where", None) or {})


#: Command-line option -> parameter of ``RANGES``; ``(command, option)`` where one option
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
    "--segments": "segments", "--max-segments": "max_segments",
    "--hoist-max-age-ms": "max_age_ms",
    ("bench", "--timeout"): "reply_timeout_s", ("bench", "--retries"): "retries",
}


def parameter_of(command: str | None, option: str) -> str | None:
    """The ``RANGES`` parameter an option of ``command`` sets (None: not a number)."""
    return OPTION_PARAMETERS.get((command, option), OPTION_PARAMETERS.get(option))


#: Defaults the schema derives from its keys instead of holding (a :class:`~shapegen.settings.config.Config`
#: property of that name): one source, so the derived option cannot drift from its keys.
DERIVED = {"maneuver.press_hold_s": ("maneuver.distance_m", "maneuver.trolley_speed_m_s")}


def default(key: str) -> str:
    """The schema's default of a configuration key (``section.name``, its built-in value) or of an
    emulator parameter (``emulator:section.name``), as the text an option would take: the one
    place an option's default comes from."""
    from shapegen.settings.climap import _g
    from shapegen.settings.schema import CONFIG_PROFILE, EMULATOR_SCHEMA, setting
    if key in DERIVED:
        from shapegen.settings.config import default_config
        return _g(getattr(default_config(), key.split(".", 1)[1]))
    if key.startswith("emulator:"):
        section, name = key[len("emulator:"):].rsplit(".", 1)
        k = next(k for k in EMULATOR_SCHEMA if (k.section, k.name) == (section, name))
        v = k.value("ideal")
    else:
        k = setting(key)
        v = k.value(CONFIG_PROFILE)
    if isinstance(v, bool) or isinstance(v, str):
        return str(v)
    if k.kind == "int":
        return str(int(v))
    return _g(v)


def keyed_option(group, flag: str, key: str, help: str, *, type=None, suffix: str = "", **kwargs):
    """Add ``flag`` to ``group`` (a parser or an argument group) with the default of the schema's
    ``key`` (:func:`default`), the help ending ``(default VALUE<suffix>)``: the key named once,
    so the argparse default and the text the user reads cannot drift apart.

    ``type`` converts the default too (argparse would store the text otherwise, and an ``int``
    option's default is then a string); ``suffix`` follows the value inside the parentheses
    (a unit, ``" m"``, or a note, ``": distance / speed"``). The ``--config`` row that sets the
    option stays data in :data:`shapegen.settings.climap.CLI_MAP` (the demo and the docs read it
    without the CLI)."""
    text = default(key)
    return group.add_argument(flag, default=text if type is None else type(text), type=type,
                              help=f"{help} (default {text}{suffix})", **kwargs)
