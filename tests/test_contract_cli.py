"""The scripted face of shapegen, as the interface contract (docs/interfaces.md of the shared folder) fixes it, through the real CLI.

Every check runs ``shapegen ...`` with a subprocess's observables (exit status, stdout and
stderr at the file-descriptor level: the ``cli`` fixture of conftest.py), the way a commissioning
script sees it, and pins only what interfaces.md promises. The checks marked ``process`` (and all
of them under ``SHAPEGEN_TEST_CLI=subprocess``) run a real ``python -m shapegen`` interpreter:

* ``--json`` puts exactly one JSON document on stdout (progress goes to stderr), with the
  documented keys and units;
* the shaper document's invariants (format, impulses sorted and first at 0, ``duration_s``,
  ``unity_magnitude``, ``min_interval_s``) hold for every kind, checked from the impulses
  themselves rather than against stored outputs;
* a CSV ``amplitude,time_s`` file (the paper's reference tables) is accepted wherever a shaper is
  read;
* bad input ends with exit status 2, one line on stderr naming the option or file, no traceback,
  and no output file or directory left behind.

Independent references: the paper's Table 4 (the convolution of the two per-mode UM-EI shapers of
tests/data/reference, vendored), the closed-form UM-ZV timing (toggles at T/6 and T/3), and the full-grid /
min-max definition of the sweep's bands.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest


from conftest import REFERENCE as REF  # the paper's tables, vendored (tests/data/reference)
TABLE4 = REF / "table_4_convolved_command.csv"
UM_EI_LOW = REF / "um_ei_low_0.1160hz.csv"
UM_EI_HIGH = REF / "um_ei_high_0.5070hz.csv"

SHAPER_KEYS = {"format", "impulses", "duration_s", "unity_magnitude", "min_interval_s"}


_runner = None


@pytest.fixture(autouse=True)
def _the_tests_cli(cli):
    """:func:`sg` runs through the test's ``cli`` runner: in-process (about 0.4 s CPU less per
    command than an interpreter loading numpy and scipy), a real interpreter for a test marked
    ``process``."""
    global _runner
    _runner = cli
    yield
    _runner = None


def sg(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    return _runner(*map(str, args), cwd=cwd, timeout=timeout)


def sg_json(*args, cwd=None):
    """Run with --json: exit 0 and stdout is exactly one JSON document (nothing else)."""
    p = sg(*args, "--json", cwd=cwd)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    return json.loads(p.stdout)   # raises on anything but a single JSON document


def read_csv_shaper(path: Path):
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return data[:, 1], data[:, 0]


def assert_shaper_document(doc: dict) -> None:
    """The invariants of the shaper document, recomputed from its impulses."""
    assert SHAPER_KEYS <= set(doc)
    assert doc["format"] == "shapegen.shaper/1"
    t = np.array([imp["time_s"] for imp in doc["impulses"]], float)
    a = np.array([imp["amplitude"] for imp in doc["impulses"]], float)
    assert all(set(imp) >= {"time_s", "amplitude"} for imp in doc["impulses"])
    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0), "impulses sorted by time, strictly"
    assert doc["duration_s"] == pytest.approx(t[-1], abs=1e-9)
    assert doc["min_interval_s"] == pytest.approx(np.diff(t).min(), abs=1e-9)
    running = np.cumsum(a)
    um = bool(np.all(np.isclose(running, 0.0, atol=1e-9) | np.isclose(running, 1.0, atol=1e-9)))
    assert doc["unity_magnitude"] is um
    assert a.sum() == pytest.approx(1.0, abs=1e-9), "a shaper keeps the final speed"


# ----------------------------------------------------------------------------- dynamics

@pytest.mark.process
def test_modes_keys_and_methods_agree():
    lin = sg_json("modes", "--length", 30, "--offset", 1.5)
    mb = sg_json("modes", "--length", 30, "--offset", 1.5, "--method", "multibody")
    assert set(lin) == {"method", "f1_hz", "f2_hz"} and set(mb) == {"method", "f1_hz", "f2_hz"}
    assert (lin["method"], mb["method"]) == ("linear", "multibody")
    # Paper Appendix A: the closed form is within ~1 % of the multibody model.
    assert mb["f1_hz"] == pytest.approx(lin["f1_hz"], rel=0.02)
    assert mb["f2_hz"] == pytest.approx(lin["f2_hz"], rel=0.02)
    # The simple pendulum bound: f1 below sqrt(g/l)/(2 pi) of the suspension length alone.
    assert 0 < lin["f1_hz"] < np.sqrt(9.81 / 30) / (2 * np.pi) < lin["f2_hz"]


def test_sweep_full_grid_and_bands():
    lengths, offsets = [10, 20, 30], [1.295, 3.295]
    out = sg_json("sweep", "--length", ",".join(map(str, lengths)),
                  "--offset", ",".join(map(str, offsets)))
    assert set(out) == {"rows", "bands"}
    rows = out["rows"]
    assert all(set(r) == {"length_m", "offset_m", "f1_hz", "f2_hz"} for r in rows)
    assert {(r["length_m"], r["offset_m"]) for r in rows} == {(L, R) for L in lengths for R in offsets}
    assert set(out["bands"]) == {"f1_hz", "f2_hz"}
    for key in ("f1_hz", "f2_hz"):
        vals = [r[key] for r in rows]
        assert out["bands"][key] == pytest.approx([min(vals), max(vals)])


def test_simulate_keys_csv_shaper_and_unshaped_nulls():
    shaped = sg_json("simulate", TABLE4, "--length", 30, "--offset", 1.5)["rows"]
    bare = sg_json("simulate", "--length", 30, "--offset", 1.5)["rows"]
    keys = {"length_m", "offset_m", "unshaped_pp_m", "shaped_pp_m", "reduction_pct"}
    assert len(shaped) == len(bare) == 1
    assert set(shaped[0]) == keys and set(bare[0]) == keys
    assert bare[0]["shaped_pp_m"] is None and bare[0]["reduction_pct"] is None
    assert bare[0]["unshaped_pp_m"] == pytest.approx(shaped[0]["unshaped_pp_m"])
    r = shaped[0]
    assert r["reduction_pct"] == pytest.approx(100 * (1 - r["shaped_pp_m"] / r["unshaped_pp_m"]))
    assert r["shaped_pp_m"] < r["unshaped_pp_m"]


# ----------------------------------------------------------------------------- shapers

@pytest.mark.parametrize("kind", ["um-zv", "um-zvd", "um-ei", "zv", "zvd", "ei"])
def test_design_kinds_are_shaper_documents(kind):
    doc = sg_json("design", "--shaper", kind, "--freq", 0.5)
    assert_shaper_document(doc)
    assert doc["unity_magnitude"] is kind.startswith("um-")


def test_um_zv_closed_form():
    # Singhose's UM-ZV for an undamped mode of period T: +1 at 0, -1 at T/6, +1 at T/3.
    doc = sg_json("design", "--shaper", "um-zv", "--freq", 0.25)
    t = [imp["time_s"] for imp in doc["impulses"]]
    assert t == pytest.approx([0.0, 4.0 / 6, 4.0 / 3], abs=1e-6)


def test_design_out_equals_json_and_two_freqs_convolve(tmp_path):
    out = tmp_path / "cmd.json"
    doc = sg_json("design", "--shaper", "um-ei", "--freq", 0.116, "--freq", 0.507, "--out", out)
    assert json.loads(out.read_text())["impulses"] == doc["impulses"]
    assert_shaper_document(doc)
    assert doc["unity_magnitude"] is True
    # The paper's recipe: 5 x 5 impulses convolved into 25 (Table 4 for its rounded designs).
    assert len(doc["impulses"]) == 25


def test_band_design_meets_tolerance_on_band():
    doc = sg_json("design", "--band", "0.45:0.55", "--vtol", 0.1, "--min-interval", 0.1)
    assert_shaper_document(doc)
    assert doc["unity_magnitude"] is True
    assert doc["min_interval_s"] >= 0.1 - 1e-9
    # Independent check of V on a dense grid over the band (Singhose's residual vibration).
    t = np.array([imp["time_s"] for imp in doc["impulses"]])
    a = np.array([imp["amplitude"] for imp in doc["impulses"]])
    w = 2 * np.pi * np.linspace(0.45, 0.55, 801)[:, None]
    v = np.abs((a * np.exp(1j * w * t)).sum(axis=1))
    assert v.max() <= 0.1 + 1e-3


def test_convolve_reference_csvs_reproduces_table4(tmp_path):
    out = tmp_path / "conv.json"
    doc = sg_json("convolve", UM_EI_LOW, UM_EI_HIGH, "--out", out)
    assert out.is_file()
    assert_shaper_document(doc)
    assert doc["unity_magnitude"] is True
    t_ref, a_ref = read_csv_shaper(TABLE4)
    t = np.array([imp["time_s"] for imp in doc["impulses"]])
    a = np.array([imp["amplitude"] for imp in doc["impulses"]])
    assert len(t) == len(t_ref)
    assert a == pytest.approx(a_ref)
    # Table 4 is printed to 1 ms and came from the unrounded designs; the per-mode CSVs are
    # rounded to 0.1 ms, so sums of their times differ from it by up to ~1.6 ms.
    assert t == pytest.approx(t_ref, abs=2e-3)


# ----------------------------------------------------------------------------- firmware

def test_render_both_targets_from_csv_toggle_ticks_readable(tmp_path):
    t_ref, _ = read_csv_shaper(TABLE4)
    ticks = np.rint(t_ref / 1e-3).astype(int)
    for target, fmt, pattern in (("psoc5lp", "c", "{}u"), ("s7-200", "awl", "+{}")):
        d = tmp_path / target
        info = sg_json("render", TABLE4, "--target", target, "--out", d)
        assert d.is_dir()
        sources = "\n".join(p.read_text() for p in d.rglob(f"*.{fmt}") if p.is_file())
        sources += "\n".join(p.read_text() for p in d.rglob("*.h") if p.is_file())
        for k in ticks[1:]:
            assert (pattern.format(k) in sources) or (target == "psoc5lp" and f"{k}," in sources), \
                f"{target}: toggle tick {k} not written as a decimal integer"
        assert info.get("target", target) == target


@pytest.mark.parametrize("target", ["psoc5lp", "s7-200"])
def test_emulate_csv_no_disturbance_edges_on_tick_grid(target):
    out = sg_json("emulate", TABLE4, "--target", target)
    assert {"edges", "timing_error_s", "interval_violations", "relay_operations",
            "residual_pp_m", "ideal_residual_pp_m"} <= set(out)
    assert set(out["timing_error_s"]) >= {"max", "rms"}
    assert out["timing_error_s"]["max"] == 0.0
    assert out["interval_violations"] == []
    assert out["residual_pp_m"] is None and out["ideal_residual_pp_m"] is None   # --plant none
    times = np.array([e["time_s"] for e in out["edges"]])
    assert all(set(e) >= {"time_s", "level"} for e in out["edges"])
    assert np.allclose(times * 1000, np.rint(times * 1000), atol=1e-6), "edges on the 1 ms grid"
    # One press held 8 s and its release: both transitions of the 25-impulse table.
    assert len(times) == 50
    t_ref, _ = read_csv_shaper(TABLE4)
    assert times[:25] == pytest.approx(np.rint(t_ref * 1000) / 1000, abs=1e-9)


# ----------------------------------------------------------------------------- bad input

def _bad_cases():
    t4 = str(TABLE4)
    return [
        ("modes --length 0 --offset 2", "--length"),
        ("modes --length nan --offset 2", "--length"),
        ("modes --length 20 --offset 1.0", "--offset"),          # R < a/2
        ("modes --length 20 --offset 2 --container-mass -1", "--container-mass"),
        ("sweep --length , --offset 2", "--length"),
        ("sweep --length 10,-5 --offset 2", "--length"),
        # the second output cannot be written: the first must not be left behind
        ("sweep --length 10 --offset 2 --csv c.csv --plot plain_dir", "--plot"),
        ("simulate --length 10 --offset 2 --csv c.csv --plot plain_dir", "--plot"),
        ("design --shaper um-ei --freq 0 --out o.json", "--freq"),
        ("design --shaper um-ei --freq nan --out o.json", "--freq"),
        ("design --shaper um-ei --freq 0.5 --damping 1 --out o.json", "--damping"),
        ("design --band 0.5:0.3 --vtol 0.05 --out o.json", "--band"),
        ("design --band 0.3:0.5 --vtol 0 --out o.json", "--vtol"),
        ("design --band 0.3:0.5 --vtol 1 --out o.json", "--vtol"),
        ("design --shaper um-ei --freq 0.5 --out nodir/o.json", "--out"),
        ("convolve garbage.csv " + t4 + " --out o.json", "garbage.csv"),
        ("simulate missing.json --length 30 --offset 1.5", "missing.json"),
        ("simulate sum2.json --length 30 --offset 1.5", "sum2.json"),   # amplitudes sum to 2
        # a 0.5 s press with Table 4 (safe hold 7.8 s) would drive the trolley backwards
        ("simulate " + t4 + " --length 30 --offset 1.5 --distance 1", "--distance"),
        ("render " + t4 + " --target foo --out outdir", "--target"),
        ("render garbage.csv --target psoc5lp --out outdir", "garbage.csv"),
        ("render " + t4 + " --target psoc5lp --tick-us 100000 --out outdir", "--tick-us"),
        ("render " + t4 + " --target psoc5lp --out nodir/outdir", "--out"),
        ("emulate " + t4 + " --target s7-200 --scan-ms 12:8", "--scan-ms"),
        ("emulate " + t4 + " --relay-operate-ms -1", "--relay-operate-ms"),
        ("emulate --firmware plain_dir", "--firmware"),
        ("build plain_dir", "DIR"),
        ("bench --port /dev/nonexistent-shapegen identify", "--port"),
        ("bench --port /dev/nonexistent-shapegen trace --vcd t.vcd --plot plain_dir", "--plot"),
        # every subcommand takes --config; an unknown key is named with the file's line
        ("bench --port /dev/nonexistent-shapegen identify --config badkey.toml", "badkey.toml:"),
        ("modes --length 20 --offset 2 --config badkey.toml", "badkey.toml:"),
    ]


#: Refusals also checked from a real interpreter: one of a value, one where the first of two
#: outputs was already open when the second failed.
_IN_A_REAL_INTERPRETER = {"modes --length 0 --offset 2", "sweep --length 10 --offset 2 --csv c.csv --plot plain_dir"}


@pytest.mark.parametrize("argv,names", [
    pytest.param(*c, marks=[pytest.mark.process] if c[0] in _IN_A_REAL_INTERPRETER else [],
                 id=c[0].split(" ")[0] + ":" + c[1]) for c in _bad_cases()])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, argv, names):
    (tmp_path / "garbage.csv").write_text("amplitude,time_s\n1,0\nx,y\n")
    (tmp_path / "plain_dir").mkdir()
    (tmp_path / "badkey.toml").write_text("[payload]\ncontainer_mass_kgs = 22000\n")
    (tmp_path / "sum2.json").write_text(json.dumps({"format": "shapegen.shaper/1", "impulses": [
        {"time_s": 0.0, "amplitude": 1.0}, {"time_s": 1.0, "amplitude": 1.0}]}))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    p = sg(*argv.split(" "), cwd=tmp_path)
    after = sorted(p_.relative_to(tmp_path) for p_ in tmp_path.rglob("*"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert names in lines[0], lines[0]
    assert p.stdout == ""
    assert after == before, "no output file or directory, not even a temporary one"


def test_failed_render_leaves_previous_dir_untouched(tmp_path):
    out = tmp_path / "fw"
    sg_json("render", TABLE4, "--target", "s7-200", "--out", out)
    snapshot = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    (tmp_path / "garbage.csv").write_text("amplitude,time_s\n1,0\n-1,oops\n")
    p = sg("render", "garbage.csv", "--target", "s7-200", "--out", out, cwd=tmp_path)
    assert p.returncode == 2
    assert {q.name: q.read_bytes() for q in out.iterdir() if q.is_file()} == snapshot
    assert sorted(q.name for q in tmp_path.iterdir()) == ["fw", "garbage.csv"]


def test_render_never_replaces_a_foreign_directory_or_the_cwd(tmp_path):
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    p = sg("render", TABLE4, "--target", "s7-200", "--out", foreign, cwd=tmp_path)
    assert p.returncode == 2 and "--out" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert [q.name for q in foreign.iterdir()] == ["thesis.tex"]
    p = sg("render", TABLE4, "--target", "s7-200", "--out", ".", cwd=foreign)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "--out" in p.stderr
    assert [q.name for q in foreign.iterdir()] == ["thesis.tex"]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["thesis"]
