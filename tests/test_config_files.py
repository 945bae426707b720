"""Configuration files: the shipped templates, line-numbered errors, and CLI precedence."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from shapegen.settings import config as C
from shapegen.cli.config_options import apply_config
from shapegen.cli import main
from shapegen.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def _shared_reference() -> Path:
    from conftest import REFERENCE  # the paper's tables, vendored (tests/data/reference)
    return REFERENCE


def _table1() -> dict[str, float]:
    with open(_shared_reference() / "table_1_crane_parameters.csv", newline="") as fh:
        return {r["parameter"]: float(r["value"]) for r in csv.DictReader(fh)}


# ------------------------------------------------------------------------------- templates

def test_crane_template_is_the_builtin_default():
    """`init` writes exactly the built-in default: parsing it gives every default value."""
    cfg = C.parse_config(C.template_text("crane"), "crane.toml")
    assert cfg.values == C.default_config().values
    # and the template sets every key explicitly (a commented file documents all of them)
    assert {k for k in C.key_lines(C.template_text("crane")) if len(k) == 2} == set(C.default_config().values)


def test_default_is_the_papers_panamax_crane():
    """Independent reference: the paper's Table 1 and the design bands of eqs. (21)-(22)."""
    t1 = _table1()
    cfg = C.default_config()
    assert cfg["payload.container_mass_kg"] == t1["container_mass"]
    assert cfg["payload.spreader_mass_kg"] == t1["spreader_mass"]
    assert cfg["payload.container_height_m"] == t1["container_height_a"]
    assert cfg["payload.container_width_m"] == t1["container_width_d"]
    assert cfg["payload.container_length_m"] == t1["container_length_b"]
    assert cfg["payload.g_m_s2"] == t1["g"]
    assert cfg["envelope.nominal_hoisting_length_m"] == t1["hoisting_length"]
    assert cfg["envelope.nominal_offset_m"] == t1["offset_R"]
    crane = cfg.crane()
    assert crane.rho == pytest.approx(t1["rho"])
    assert crane.mu == pytest.approx(t1["mu"], abs=1e-4)
    with open(_shared_reference() / "design_bands.csv", newline="") as fh:
        bands = [[float(r["f_min_hz"]), float(r["f_max_hz"])] for r in csv.DictReader(fh)]
        fh.seek(0)
        means = [float(r["design_mean_hz"]) for r in csv.DictReader(fh)]
    assert C.PAPER_BANDS_HZ == bands          # kept for the paper's command and for a config
    # shapegen's own command is designed for the envelope's bands, widened by the default margin
    assert cfg["shaper.bands_hz"] == [] and cfg["shaper.band_margin_pct"] == 2.0
    assert cfg["shaper.design_frequencies_hz"] == means
    # interfaces.md: ℓ 10–30 m, R 1.295–3.295 m, trolley 2 m/s; §4.2: 16 m, then 20 s
    assert cfg["envelope.hoisting_length_m"] == [10.0, 30.0]
    assert cfg["envelope.offset_m"] == [1.295, 3.295]
    assert cfg["maneuver.trolley_speed_m_s"] == 2.0
    assert (cfg["maneuver.distance_m"], cfg["maneuver.settle_s"]) == (16.0, 20.0)
    assert cfg.press_hold_s == 8.0
    assert list(cfg.lengths_m) == [10, 15, 20, 25, 30]
    assert list(cfg.offsets_m) == pytest.approx([1.295, 1.795, 2.295, 2.795, 3.295])


def test_lab_template_is_valid_and_a_pendulum_near_its_design_frequency():
    cfg = C.parse_config(C.template_text("lab"), "lab.toml")
    assert cfg["rig.kind"] == "lab" and cfg["controller.target"] == "s7-200"
    # ℓ + R is the rig's pendulum length; its single-pendulum frequency is the design frequency
    import math
    length = cfg["envelope.nominal_hoisting_length_m"] + cfg["envelope.nominal_offset_m"]
    f = math.sqrt(cfg["payload.g_m_s2"] / length) / (2 * math.pi)
    assert cfg["shaper.design_frequencies_hz"][0] == pytest.approx(f, rel=0.01)
    lo, hi = cfg["shaper.bands_hz"][0]
    assert lo < f < hi


def test_init_writes_template_and_refuses_to_overwrite(tmp_path, capsys):
    f = tmp_path / "rig.toml"
    assert main(["init", "--rig", "lab", str(f)]) == 0
    assert f.read_text() == C.template_text("lab")
    assert main(["init", str(f)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert f.read_text() == C.template_text("lab")  # untouched
    assert main(["init", "--force", str(f)]) == 0
    assert f.read_text() == C.template_text("crane")


# ------------------------------------------------------------------------------- errors

def _error(tmp_path, text: str) -> str:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(UserError) as exc:
        C.load_config(p)
    return str(exc.value)


def _template_with(old: str, new: str) -> str:
    text = C.template_text("crane")
    assert old in text
    return text.replace(old, new, 1)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize("old,new,needle,words", [
    ("container_mass_kg = 22000.0", "container_mass_t = 22.0", "container_mass_t",
     ["unknown key", "container_mass_kg"]),
    ("container_mass_kg = 22000.0", 'container_mass_kg = "22 t"', "container_mass_kg",
     ["expected a number", "kg"]),
    ("spreader_mass_kg = 6000.0", "spreader_mass_kg = -6000.0", "spreader_mass_kg", ["outside 0.001 to 100000 kg"]),
    ("tick_us = 1000", "tick_us = 1000.5", "tick_us", ["integer"]),
    ("offset_m = [1.295, 3.295]", "offset_m = [3.295, 1.295]", "offset_m", ["above max"]),
    ("offset_m = [1.295, 3.295]", "offset_m = [0.5, 3.295]", "offset_m", ["half the container height"]),
    ('target = "psoc5lp"', 'target = "arduino"', "target =", ["psoc5lp", "s7-200"]),
    ("vtol = 0.05", "vtol = 5", "vtol", ["outside 0.0001 to 0.999"]),
    ('run_output = "Q0.0"', 'run_output = "Q0.9"', 'run_output = "Q0.9"', ["S7-200 bit address"]),
    ("[maneuver]", "[manoeuvre]", "[manoeuvre]", ["unknown section", "[maneuver]"]),
])
def test_broken_config_names_key_and_line(tmp_path, old, new, needle, words):
    text = _template_with(old, new)
    msg = _error(tmp_path, text)
    assert f"bad.toml:{_line_of(text, needle)}:" in msg
    for w in words:
        assert w in msg


def test_line_numbers_survive_multiline_arrays_and_dotted_tables(tmp_path):
    text = ("# comment\n[shaper]\nbands_hz = [\n  [0.1, 0.2],  # low\n  [0.4, 0.3],\n]\n"
            "vtol = 0.05\n\n[ drive ]\nrelay_operate_ms = 'ten'\n")
    assert C.key_lines(text)[("shaper", "vtol")] == 7
    assert C.key_lines(text)[("drive", "relay_operate_ms")] == 10
    assert "bad.toml:3: [shaper] bands_hz" in _error(tmp_path, text)  # the inverted band
    fixed = text.replace("[0.4, 0.3]", "[0.3, 0.4]")
    assert "bad.toml:10: [drive] relay_operate_ms" in _error(tmp_path, fixed)


def test_windows_line_ends_and_bom_are_read_with_correct_lines(tmp_path):
    p = tmp_path / "win.toml"
    p.write_bytes(b"\xef\xbb\xbf# rig\r\n[payload]\r\ncontainer_mass_kg = 1000.0\r\nfoo_m = 1\r\n")
    with pytest.raises(UserError, match=r"win.toml:4: \[payload\] foo_m: unknown key"):
        C.load_config(p)


def test_invalid_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in _error(tmp_path, "[payload\ncontainer_mass_kg = 1\n")
    with pytest.raises(UserError, match="not found"):
        C.load_config(tmp_path / "nope.toml")


def test_cli_broken_config_exits_2_with_one_line(tmp_path, cli):
    bad = tmp_path / "crane.toml"
    text = _template_with("g_m_s2 = 9.81", "g_m_s2 = 0")
    bad.write_text(text)
    proc = cli("modes", "--config", str(bad), cwd=REPO)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert f"crane.toml:{_line_of(text, 'g_m_s2')}: [payload] g_m_s2" in lines[0]


# ------------------------------------------------------------------------------- precedence

def _modes(capsys, *argv) -> dict:
    assert main(["modes", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_config_values_reach_the_command_and_options_override_them(tmp_path, capsys):
    cfg = tmp_path / "heavy.toml"
    cfg.write_text("[payload]\ncontainer_mass_kg = 30000.0\n[envelope]\nnominal_hoisting_length_m = 20.0\n"
                   "nominal_offset_m = 2.0\n")
    from_file = _modes(capsys, "--config", str(cfg))
    explicit = _modes(capsys, "--container-mass", "30000", "--length", "20", "--offset", "2")
    assert from_file == explicit                      # the file's values were used
    assert from_file != _modes(capsys, "--length", "20", "--offset", "2")  # ... and they matter
    override = _modes(capsys, "--config", str(cfg), "--length", "25")
    assert override == _modes(capsys, "--container-mass", "30000", "--length", "25", "--offset", "2")


def test_repeatable_options_are_replaced_not_appended(tmp_path):
    """`design --band` given on the command line replaces the file's bands (argparse appends)."""
    from shapegen.cli import build_parser
    parser = build_parser()
    f = tmp_path / "c.toml"
    f.write_text(C.template_text("crane"))
    argv = ["design", "--config", str(f)]
    args = apply_config(parser, argv, parser.parse_args(argv))
    # bands_hz = []: the envelope's f1 and f2 ranges (closed form over the 5 x 5 grid), ± 2 %
    from shapegen.dynamics.linear import frequencies_hz
    cfg = C.parse_config(f.read_text(), f)
    ell, r = np.meshgrid(cfg.lengths_m, cfg.offsets_m)
    f1, f2 = frequencies_hz(ell, r, cfg.crane().mu)
    expect = [[f.min() * 0.98, f.max() * 1.02] for f in (f1, f2)]
    got = [[float(x) for x in b.split(":")] for b in args.band]
    assert np.allclose(got, expect, rtol=1e-5)
    assert args.vtol == "0.05" or float(args.vtol) == 0.05
    argv = ["design", "--config", str(f), "--band", "0.1:0.2", "--vtol", "0.1"]
    args = apply_config(parser, argv, parser.parse_args(argv))
    assert args.band == ["0.1:0.2"] and float(args.vtol) == 0.1
    argv = ["design", "--config", str(f), "--shaper", "um-ei", "--freq", "0.2"]
    args = apply_config(parser, argv, parser.parse_args(argv))
    assert args.band is None and args.freq == ["0.2"]   # a typed per-mode design gets no bands
    argv = ["sweep", "--config", str(f)]
    args = apply_config(parser, argv, parser.parse_args(argv))
    assert [float(x) for x in args.length.split(",")] == [10, 15, 20, 25, 30]


def _args(tmp_path, *argv, text: str | None = None):
    from shapegen.cli import build_parser
    f = tmp_path / "c.toml"
    f.write_text(C.template_text("crane") if text is None else text)
    parser = build_parser()
    argv = [argv[0], "--config", str(f), *argv[1:]]
    return apply_config(parser, argv, parser.parse_args(argv))


def test_emulate_takes_the_machine_and_its_disturbances_from_the_file(tmp_path):
    shaper = str(_shared_reference() / "table_4_convolved_command.csv")
    a = _args(tmp_path, "emulate", shaper)
    # the joystick is held distance / speed = 16 m / 2 m/s; the crane plant at its nominal point
    assert float(a.hold) == 8.0 and a.plant == "crane"
    assert (float(a.length), float(a.offset)) == (30.0, 1.5)
    assert float(a.jitter_us) == 50.0 and float(a.min_interval_ms) == 80.0
    assert (float(a.relay_operate_ms), float(a.relay_release_ms)) == (10.0, 5.0)
    assert a.scan_ms.replace(" ", "") in ("8:12", "8.0:12.0") and a.s7_timing == "interrupt"
    a = _args(tmp_path, "emulate", shaper, "--plant", "none", "--jitter-us", "0")
    assert a.plant == "none" and float(a.jitter_us) == 0.0


def test_render_takes_the_schematic_and_pins_from_the_file(tmp_path):
    text = C.template_text("crane").replace('run_output = "Pin_Run"', 'run_output = "Pin_Drive"')
    text = text.replace("timer_width_bits = 16", "timer_width_bits = 24")
    a = _args(tmp_path, "render", "x.csv", "--target", "psoc5lp", "--out", "o", text=text)
    assert a.timer_width == 24 and dict(a.pin)["run"] == "Pin_Drive"
    assert int(a.tick_us) == 1000 and float(a.dead_time_ms) == 200.0
    a = _args(tmp_path, "render", "x.csv", "--target", "psoc5lp", "--out", "o", "--pin", "run=Pin_X", text=text)
    assert a.pin == [("run", "Pin_X")]   # the typed list replaces the file's
