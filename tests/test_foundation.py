"""The shared foundation: parameter validation, shaper files, CRC, tick grid, atomic output, CLI errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shapegen.dynamics.crane import CraneParameters
from shapegen.crc import crc16_ccitt_false, crc16_modbus, modbus_frame, table_crc
from shapegen.errors import UserError
from shapegen.fileio import atomic_directory, write_text_atomic
from shapegen.shaping.document import is_unity_magnitude, load_shaper, parse_shaper_text, shaper_document
from shapegen.shaping.grid import (command_level, hold_is_safe, maneuver_toggles, min_safe_hold,
                            quantise_to_ticks)


def test_default_crane_matches_table1(reference_dir):
    rows = {r.split(",")[0]: r.split(",")[1] for r in
            (reference_dir / "table_1_crane_parameters.csv").read_text().splitlines()[1:]}
    p = CraneParameters()
    assert p.rho == pytest.approx(float(rows["rho"]))
    assert p.mu == pytest.approx(float(rows["mu"]), abs=5e-5)
    assert p.j_c == pytest.approx(float(rows["J_C"]), abs=5e-5)


@pytest.mark.parametrize("field,value", [
    ("hoisting_length_m", 0.0), ("hoisting_length_m", -3.0), ("hoisting_length_m", math.nan),
    ("container_mass_kg", 0.0), ("spreader_mass_kg", math.inf), ("g", -9.81),
    ("offset_m", 1.0),  # below a/2 = 1.2955 m: the container's top would be above the joint
])
def test_crane_parameters_reject_impossible_values(field, value):
    with pytest.raises(UserError) as exc:
        CraneParameters(**{field: value})
    assert exc.value.param == field and str(exc.value).startswith(field)   # the CLI names the option


def test_offset_exactly_half_height_is_allowed():
    p = CraneParameters(offset_m=2.591 / 2)
    assert p.gap_m == pytest.approx(0.0)
    # the paper's lower R (1.295 m, a rounded to 2.59 m) is within the 1 mm geometry tolerance
    assert CraneParameters(offset_m=1.295).offset_m == 1.295
    with pytest.raises(UserError, match="^offset_m") as err:   # the parameter (the CLI: --offset)
        CraneParameters(offset_m=1.2940)
    assert err.value.param == "offset_m"


def test_crc_check_value():
    # The catalogued check value of CRC-16/CCITT-FALSE.
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_modbus(b"123456789") == 0x4B37          # the catalogue's check value
    # a textbook Modbus request: read 1 holding register at 0 from slave 1 → CRC bytes 84 0A
    assert modbus_frame(bytes([1, 3, 0, 0, 0, 1])) == bytes([1, 3, 0, 0, 0, 1, 0x84, 0x0A])
    # A table CRC changes when any instant changes by one tick.
    assert table_crc([0, 188, 725]) != table_crc([0, 189, 725])


def test_csv_and_json_shaper_round_trip(tmp_path, reference_dir):
    t, a, _ = load_shaper(reference_dir / "table_4_convolved_command.csv")
    assert t.size == 25 and is_unity_magnitude(a)
    doc = shaper_document(t, a, kind="test")
    assert doc["duration_s"] == pytest.approx(7.802)
    assert doc["min_interval_s"] == pytest.approx(0.070)
    t2, a2, meta = parse_shaper_text(json.dumps(doc), "x.json")
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(a2, a)
    assert meta["kind"] == "test"


@pytest.mark.parametrize("text,needle", [
    ("{not json", "not valid JSON"),
    ("amp,time\n1,0\n", "columns"),
    ("amplitude,time_s\n1,0.5\n", "time 0"),
    ("amplitude,time_s\n1,0\n-1,x\n", ":3:"),
    ("amplitude,time_s\n1,0\n-1,0.5\n1,0.2\n", "sorted"),
])
def test_bad_shaper_files_are_user_errors(text, needle):
    with pytest.raises(UserError, match=needle):
        parse_shaper_text(text, "SHAPER f.csv")


def test_missing_shaper_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_shaper(tmp_path / "nope.csv")


def test_quantise_rejects_merged_toggles(table4):
    t, _ = table4
    np.testing.assert_array_equal(quantise_to_ticks(t, 1e-3)[:4], [0, 188, 725, 822])
    with pytest.raises(UserError, match="merges toggles"):
        quantise_to_ticks(t, 0.1)   # 7.004 and 7.074 s share a 100 ms tick


def test_min_safe_hold_against_brute_force(table4):
    """The interval formula for reverse-motion-free holds agrees with evaluating the command."""
    t, a = table4
    t_min = min_safe_hold(t)
    grid = np.linspace(0, 10, 20001)
    for hold in np.arange(0.0105, 8.5, 0.0173):
        mt, ma = maneuver_toggles(t, a, hold)
        level = command_level(mt, ma, grid)
        in_01 = bool(np.all((np.abs(level) < 1e-9) | (np.abs(level - 1) < 1e-9)))
        assert in_01 == hold_is_safe(t, hold), hold
        if hold >= t_min:
            assert in_01
    # any hold ending before the press transition is complete leaves {0, 1} here
    assert t_min == pytest.approx(t[-1])


def test_maneuver_superposition_is_press_minus_release(table4):
    t, a = table4
    hold = 8.0
    mt, ma = maneuver_toggles(t, a, hold)
    q = np.linspace(0, 20, 4001) + 1.234e-4   # off the toggle instants (no float ties)
    expected = command_level(t, a, q) - command_level(t, a, q - hold)
    np.testing.assert_allclose(command_level(mt, ma, q), expected)


def test_atomic_directory_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_directory(out) as d:
            (d / "half.c").write_text("int x;")
            raise RuntimeError("boom")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_into_missing_directory_is_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        write_text_atomic(tmp_path / "no" / "f.json", "{}", "--out")


@pytest.mark.process
def test_cli_usage_error_is_one_line(cli):
    r = cli("no-such-command")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
    assert "Traceback" not in r.stderr


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    """mkstemp's 0600 must not leak into user-visible outputs."""
    import os
    import stat
    old = os.umask(0o022)
    try:
        f = write_text_atomic(tmp_path / "f.json", "{}")
        with atomic_directory(tmp_path / "d") as d:
            (d / "x.c").write_text("int x;")
    finally:
        os.umask(old)
    assert stat.S_IMODE(f.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755


def test_render_never_deletes_a_foreign_directory(tmp_path, reference_dir, cli):
    """--out on a user's own directory is refused; a previous render is replaced."""
    own = tmp_path / "work"
    own.mkdir()
    (own / "thesis.tex").write_text("precious")
    shaper = str(reference_dir / "table_4_convolved_command.csv")
    r = cli("render", shaper, "--target", "s7-200", "--out", str(own))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--out" in r.stderr and (own / "thesis.tex").read_text() == "precious"
    out = tmp_path / "fw"
    assert cli("render", shaper, "--target", "s7-200", "--out", str(out)).returncode == 0
    assert cli("render", shaper, "--target", "s7-200", "--out", str(out)).returncode == 0
    r = cli("render", shaper, "--target", "s7-200", "--out", ".", cwd=str(own))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert (own / "thesis.tex").exists()


def test_output_file_errors_name_the_option(tmp_path):
    (tmp_path / "adir").mkdir()
    with pytest.raises(UserError, match=r"^--plot: .* is a directory"):
        write_text_atomic(tmp_path / "adir", "x", "--plot")
    with pytest.raises(UserError, match=r"^--vcd: "):
        write_text_atomic("/proc/x.vcd", "x", "--vcd")


def test_grid_typos_are_errors():
    from shapegen.cli.commands._common import float_list
    assert float_list("--length", "10, 20,30") == [10.0, 20.0, 30.0]
    with pytest.raises(UserError, match="empty item"):
        float_list("--length", "10,,20")
    with pytest.raises(UserError, match="empty list"):
        float_list("--length", ",")


def test_a_json_file_that_is_not_json_says_so():
    with pytest.raises(UserError, match="not valid JSON"):
        parse_shaper_text("garbage{{", "SHAPER g.json")


def test_templates_come_from_the_imported_checkout():
    from shapegen.firmware import templates_root
    import shapegen
    from pathlib import Path
    assert templates_root() == Path(shapegen.__file__).resolve().parents[1] / "firmware_templates"


def test_a_failing_second_output_leaves_no_first_output(tmp_path, reference_dir, cli):
    """emulate --vcd ok.vcd --plot DIR and design --out ok.json --plot DIR write nothing."""
    (tmp_path / "adir").mkdir()
    shaper = str(reference_dir / "table_4_convolved_command.csv")
    r = cli("emulate", shaper, "--vcd", str(tmp_path / "ok.vcd"), "--plot", str(tmp_path / "adir"))
    assert r.returncode == 2 and "--plot" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = cli("design", "--shaper", "um-ei", "--freq", "0.5", "--out", str(tmp_path / "ok.json"),
            "--plot", str(tmp_path / "adir"))
    assert r.returncode == 2 and "--plot" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"]
