"""Library errors name parameters; the CLI names options or configuration lines, in one place
(shapegen.cli.parameters.describe over shapegen.settings.climap.PARAM_OPTIONS)."""

from pathlib import Path

import pytest

from conftest import run_cli_inprocess

from shapegen.cli.parameters import describe
from shapegen.errors import UserError
from shapegen.shaping import shapers

ROOT = Path(__file__).resolve().parents[1]
SHAPER = ROOT / "tests" / "data" / "reference" / "um_ei_high_0.5070hz.csv"


def test_a_library_error_names_its_parameter_and_the_cli_its_option():
    with pytest.raises(UserError) as err:
        shapers.check_vtol(1.5)
    assert err.value.param == "vtol" and str(err.value).startswith("vtol: ")
    assert describe(err.value).startswith("--vtol: the tolerable vibration")
    assert describe(err.value, config_where={"--vtol": "crane.toml:47: [shaper] vtol"}) \
        .startswith("crane.toml:47: [shaper] vtol: the tolerable vibration")


def test_several_parameters_and_command_specific_names():
    e = UserError("damping/vtol: no exact design", param=("damping", "vtol"))
    assert describe(e) == "--damping/--vtol: no exact design"
    e = UserError("modbus_address: a Modbus slave address is 1..247, got 0", param="modbus_address")
    assert describe(e, "render").startswith("--modbus-address: ")
    assert describe(e, "hmi").startswith("--address: ")
    # a label the CLI does not know (a file, a configuration key) is shown as it is
    e = UserError("[controller] tick_us: bad", param="[controller] tick_us")
    assert describe(e) == "[controller] tick_us: bad"


def _render(*argv, cwd):
    return run_cli_inprocess("render", str(SHAPER), *argv, cwd=cwd)


def test_a_configured_value_the_library_refuses_is_named_by_its_line(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[controller]\ntarget = "psoc5lp"\ntick_us = 1\n[shaper]\nmin_interval_s = 0.0\n')
    p = _render("--config", str(cfg), "--out", str(tmp_path / "o"), cwd=ROOT)
    assert p.returncode == 2 and not (tmp_path / "o").exists()
    assert p.stderr == (f"shapegen render: error: {cfg}:3: [controller] tick_us: 1 us is below two "
                        f"counts of the 1000000 Hz timer clock\n")
    # typed on the command line, the same value is named by its option
    p = _render("--target", "psoc5lp", "--tick-us", "1", "--out", str(tmp_path / "o"), cwd=ROOT)
    assert p.returncode == 2
    assert p.stderr == "shapegen render: error: --tick-us: 1 us is below two counts of the 1000000 Hz timer clock\n"


# --- argparse defaults come from the settings schema -----------------------------------------

#: Options whose default comes from a schema key but that no ``CLI_MAP`` row maps (it applies
#: ``--config`` values; these commands read no configuration for them).
EXTRA_KEYS = {
    ("hmi", "--address"): "controller.modbus_slave_address",
    ("hmi", "--baud"): "controller.modbus_baud",
    ("convolve", "--damping"): "shaper.damping",
    ("emulate", "--runs"): "disturbances.monte_carlo_runs",
}

#: Intentional differences from the schema's default (docs/../shared interfaces.md faces).
DIFFERENT_ON_PURPOSE = {
    # `emulate --seed 0` is a documented face; [disturbances] seed is the demo's Monte Carlo seed.
    ("emulate", "--seed"),
    # one deterministic run unless asked; [disturbances] monte_carlo_runs is the demo's count.
    ("emulate", "--runs"),
    # without --plant the emulator drives no plant; [rig] kind says which plant a file describes.
    ("emulate", "--plant"),
}

#: Options mapped to a parameter (for its range) that have no schema key: real settings, but no
#: configuration key yet, so nothing to take a default from.
NO_KEY = {
    ("modes", "--amplitude"), ("design", "--segments"),
    ("design", "--hold"), ("bench", "--baud"), ("bench", "--timeout"), ("bench", "--retries"),
}

#: The profile each command's defaults are taken from: emulate's zero-disturbance defaults are the
#: ``ideal`` profile (interfaces.md); everything else the built-in configuration's.
def _profile(command: str) -> str:
    from shapegen.settings.schema import CONFIG_PROFILE
    return "ideal" if command == "emulate" else CONFIG_PROFILE


def _subcommands():
    import argparse
    from shapegen.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices.items()


def _same(a, b) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)


def _schema_defaults(schema_override=None):
    """(command, option) -> the schema's default text, for every option the schema gives one."""
    from shapegen.cli.parameters import default
    from shapegen.settings.climap import CLI_MAP
    from shapegen.settings.config import Config
    from shapegen.settings.schema import SCHEMA
    out = {}
    for command, sp in _subcommands():
        cfg = Config({(k.section, k.name): k.value(_profile(command)) for k in SCHEMA})
        options = {o for a in sp._actions for o in a.option_strings}
        for m in CLI_MAP:
            if m.option in options and (m.commands is None or command in m.commands):
                v = m.value(cfg)
                if isinstance(v, str):     # lists (--pin, --io, --freq) and None set nothing
                    out[(command, m.option)] = v
        for (c, option), key in EXTRA_KEYS.items():
            if c == command:
                out[(command, option)] = default(key)
    return out


def test_every_argparse_default_is_the_schemas():
    import re
    from shapegen.cli.parameters import parameter_of
    expected = _schema_defaults()
    checked, wrong, uncovered = 0, [], []
    for command, sp in _subcommands():
        for a in sp._actions:
            if not a.option_strings:
                continue
            option = a.option_strings[0]
            key = (command, option)
            if key not in expected:
                if parameter_of(command, option) and key not in NO_KEY and a.default is not None:
                    uncovered.append(key)
                continue
            want = expected[key]
            shown = re.search(r"\(default ([^\s;)]+?):?(?:[\s;)]|$)", a.help or "")
            if key in DIFFERENT_ON_PURPOSE:
                assert not _same(a.default, want), f"{key} now equals the schema: drop it from the list"
                continue
            # None: resolved at run time (from --config, --params or the schema); the help says which
            if a.default is not None and not _same(a.default, want):
                wrong.append(f"{command} {option}: argparse {a.default!r}, schema {want!r}")
            if shown and not _same(shown.group(1), want):
                wrong.append(f"{command} {option}: help says {shown.group(1)!r}, schema {want!r}")
            checked += 1
    assert not wrong, wrong
    assert not uncovered, f"options mapped to a parameter with a literal default and no schema key: {uncovered}"
    assert checked >= 40, checked
    options = {(c, a.option_strings[0]) for c, sp in _subcommands() for a in sp._actions if a.option_strings}
    assert NO_KEY | DIFFERENT_ON_PURPOSE | set(EXTRA_KEYS) <= options, "a listed option no longer exists"


#: The command-line face: these defaults are generated from the schema, so a schema change moves
#: them silently; the CLI (scripts, docs/cli.md) depends on them, so such a change must be deliberate
#: (edit this table with the docs).
CLI_FACE = {
    ("simulate", "--distance"): "16", ("simulate", "--speed"): "2", ("simulate", "--hold"): "20",
    ("simulate", "--model"): "multibody", ("emulate", "--hold"): "8", ("emulate", "--seed"): "0",
    ("emulate", "--runs"): "1", ("render", "--tick-us"): "1000", ("render", "--dead-time-ms"): "200",
    ("render", "--isr-name"): "Tick", ("render", "--timer-name"): "Tick", ("render", "--timer-width"): 16,
    ("render", "--timer-clock-hz"): 1_000_000, ("render", "--modbus-address"): "1",
    ("render", "--modbus-baud"): "115200", ("render", "--modbus-uart"): "UART_Modbus",
    ("hmi", "--address"): "1", ("hmi", "--baud"): "115200", ("convolve", "--damping"): 0.0,
    ("render", "--hoist-encoder"): "HoistEnc", ("render", "--hoist-max-age-ms"): "20",
    ("render", "--hoist-read"): None, ("design", "--max-segments"): "6",
}


def test_the_generated_defaults_keep_the_command_line_face():
    seen = {(command, a.option_strings[0]): a.default
            for command, sp in _subcommands() for a in sp._actions if a.option_strings}
    assert {k: seen[k] for k in CLI_FACE} == CLI_FACE


def test_emulate_without_options_runs_the_ideal_profile():
    """emulate's disturbance options default to None and resolve through the emulator parameter
    file: every one must land on the schema's ``ideal`` value (interfaces.md: all zero by default)."""
    from shapegen.cli import build_parser
    from shapegen.cli.commands.emulate import build
    from shapegen.settings.schema import EMULATOR_SCHEMA, setting
    r = build(build_parser("emulate").parse_args(["emulate", "unused-dir"]))
    ideal = {k.dotted: k.value("ideal") for k in EMULATOR_SCHEMA}
    prm, s = r["params"], r["settings"]
    assert prm["timer"]["jitter_us"] == ideal["timer.jitter_us"] == setting("disturbances.jitter_us").value("ideal")
    assert prm["relay"]["run"]["operate_ms"] == ideal["relay.run.operate_ms"] == 0.0
    assert list(s.scan_ms) == ideal["s7.scan_ms"] == setting("disturbances.scan_ms").value("ideal")
    assert (s.crane.hoisting_length_m, s.crane.offset_m, s.speed_m_s) == \
        (ideal["crane.hoisting_length_m"], ideal["crane.offset_m"], ideal["crane.speed_m_s"])
    assert r["cpu_clock_hz"] == setting("psoc5lp.cpu_clock_hz").value("ideal")
    # the realistic profile really differs, so the check above tells the two apart
    assert setting("disturbances.jitter_us").value("realistic") != ideal["timer.jitter_us"]


def test_the_schedule_keys_reach_design_and_render_and_are_checked_with_their_line(tmp_path):
    """[schedule] segments and max_segments are design's --segments and --max-segments
    defaults, [hoist_psoc5lp] render's encoder options; a value outside its range is one line
    naming file:line: [section] key."""
    from shapegen.cli import build_parser
    from shapegen.cli.config_options import apply_config
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[schedule]\nmax_segments = 3\nsegments = 2\n[hoist_psoc5lp]\nmax_age_ms = 12.5\n")
    argv = ["design", "--schedule", "hoist", "--config", str(cfg)]
    args = apply_config(build_parser("design"), argv, build_parser("design").parse_args(argv))
    assert (args.max_segments, args.segments) == ("3", "2")
    assert args.config_where["--max-segments"] == f"{cfg}:2: [schedule] max_segments"
    assert args.config_where["--segments"] == f"{cfg}:3: [schedule] segments"
    argv = ["design", "--schedule", "hoist", "--segments", "auto", "--config", str(cfg)]
    assert apply_config(build_parser("design"), argv, build_parser("design").parse_args(argv)).segments == "auto"
    assert build_parser("design").parse_args(["design", "--schedule", "hoist"]).segments == "auto"   # built in
    argv = ["design", "--schedule", "hoist", "--max-segments", "2", "--config", str(cfg)]
    assert apply_config(build_parser("design"), argv, build_parser("design").parse_args(argv)).max_segments == "2"
    argv = ["render", "s.json", "--out", "o", "--config", str(cfg)]
    args = apply_config(build_parser("render"), argv, build_parser("render").parse_args(argv))
    assert (args.hoist_max_age_ms, args.hoist_encoder, args.hoist_read) == ("12.5", "HoistEnc", None)
    for text, words in (("max_segments = 33", "33 is outside 1 to 32"), ("max_segments = 2.5", "expected an integer"),
                        ('segments = "many"', 'expected a whole number of segments or "auto", got \'many\''),
                        ("segments = 0", "0 is outside 1 to 50"), ("segments = 1.5", "expected an integer")):
        bad = tmp_path / "bad.toml"
        bad.write_text(f"# a rig\n[schedule]\n{text}\n")
        p = run_cli_inprocess("design", "--schedule", "hoist", "--config", str(bad),
                              "--out", str(tmp_path / "s.json"), cwd=ROOT)
        assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
        key = text.split()[0]
        assert p.stderr.startswith(f"shapegen design: error: {bad}:3: [schedule] {key}: ") and words in p.stderr, p.stderr
        assert not (tmp_path / "s.json").exists()
    p = run_cli_inprocess("design", "--schedule", "hoist", "--max-segments", "33", cwd=ROOT)
    assert p.returncode == 2 and p.stderr == ("shapegen design: error: --max-segments: 33 is outside 1 to 32 "
                                              "(upper bound of a hoist schedule's automatic segment count)\n")
