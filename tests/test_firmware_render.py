"""``shapegen render``: the generated tree, its table, the quantisation report, and bad input."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from shapegen.crc import table_crc
from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.grid import min_safe_hold

T4 = "table_4_convolved_command.csv"


@pytest.fixture
def cli(capsys):
    """shapegen.cli.main in-process (the module fixture below runs one real subprocess)."""
    from types import SimpleNamespace

    from shapegen.cli import main

    def run(*args):
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=cap.out, stderr=cap.err)
    return run


@pytest.fixture(scope="module")
def t4_dir(tmp_path_factory, reference_dir):
    from conftest import run_cli_inprocess
    out = tmp_path_factory.mktemp("render") / "t4"
    r = run_cli_inprocess("render", str(reference_dir / T4), "--target", "psoc5lp", "--tick-us", "1000",
                "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_table4_at_1ms_gives_the_paper_instants_as_decimal_ticks(t4_dir, table4):
    expected = [int(round(t * 1000)) for t in table4[0]]          # from the paper's seconds
    assert expected[:3] == [0, 188, 725] and expected[-1] == 7802
    header = (t4_dir / "shaper_table.h").read_text()
    init = header[header.index("SG_TABLE_TICKS_INIT"):header.index("}", header.index("SG_TABLE_TICKS_INIT"))]
    assert [int(v) for v in re.findall(r"(\d+)u", init)] == expected
    assert "0u, 188u, 725u" in header and "7802u" in header
    man = json.loads((t4_dir / "shapegen_project.json").read_text())
    assert man["target"] == "psoc5lp" and man["tick_us"] == 1000 and man["toggle_ticks"] == expected
    assert f"0x{table_crc(expected):04X}u" in header and man["crc"] == table_crc(expected)
    assert man["min_safe_hold_ticks"] == int(min_safe_hold(expected))
    assert f"SG_MIN_SAFE_HOLD_TICKS {man['min_safe_hold_ticks']}u" in header
    assert "sg_default_table" in (t4_dir / "shaper_table.c").read_text()
    for f in ("shaper_core.h", "shaper_core.c", "main.c", "fir_shaper.c", "fir_shaper.h",
              "host/project.h", "host/project_stub.c", "quantization_report.json"):
        assert (t4_dir / f).is_file(), f


def test_provenance_comment_names_kind_bands_v_and_version(t4_dir):
    import shapegen
    header = (t4_dir / "shaper_table.h").read_text()
    for needle in ("shaper kind", "0.085449 - 0.146484 Hz", "0.458620 - 0.555420 Hz",
                   "V max after quantisation", f"shapegen {shapegen.__version__}", "paper bands"):
        assert needle in header, needle


def test_main_c_is_psoc_creator_glue_with_instance_parameters(tmp_path, reference_dir, cli):
    out = tmp_path / "fw"
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--out", str(out),
            "--isr-name", "Shaper", "--timer-name", "Ms", "--timer-width", "24", "--pin", "run=Relay_Run")
    assert r.returncode == 0, r.stderr
    main = (out / "main.c").read_text()
    for needle in ('#include "project.h"', "CY_ISR(sg_tick_isr)", "isr_Shaper_StartEx(sg_tick_isr)",
                   "Timer_Ms_Start()", "Timer_Ms_WritePeriod((uint32)SG_TIMER_PERIOD)", "Relay_Run_Write(",
                   "CyGlobalIntEnable;", "bench_link_poll(&g_core)", "bench_link_init(&g_core)"):
        assert needle in main, needle
    isr = main[main.index("CY_ISR(sg_tick_isr)"):main.index("void sg_app_init")]
    assert "bench_link_poll" not in isr and "UART" not in isr        # no UART work in the ISR
    assert "#define SG_TIMER_PERIOD 999u" in main                    # 1 ms at 1 MHz


def test_host_stub_types_are_fixed_width(t4_dir, tmp_path):
    probe = tmp_path / "probe.c"
    probe.write_text('#include "project.h"\n'
                     '_Static_assert(__builtin_types_compatible_p(uint32, uint32_t), "uint32");\n'
                     '_Static_assert(__builtin_types_compatible_p(uint16, uint16_t), "uint16");\n'
                     '_Static_assert(__builtin_types_compatible_p(uint8, uint8_t), "uint8");\n'
                     '_Static_assert(sizeof(uint32) == 4, "size");\n')
    r = subprocess.run(["gcc", "-std=c11", "-fsyntax-only", f"-I{t4_dir}", f"-I{t4_dir / 'host'}", str(probe)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_cppcheck_reports_nothing(t4_dir):
    if not shutil.which("cppcheck"):
        pytest.skip("cppcheck not installed")
    sources = [str(p) for p in sorted(t4_dir.glob("*.c")) + sorted((t4_dir / "host").glob("*.c"))]
    # every check but unusedFunction (the core and stubs are APIs: not all used by main.c)
    r = subprocess.run(["cppcheck", "--enable=all", "--suppress=unusedFunction",
                        "--suppress=missingIncludeSystem", "--std=c99",
                        "--error-exitcode=1", "--inline-suppr", "--quiet", "-D__GNUC__",
                        f"-I{t4_dir}", f"-I{t4_dir / 'host'}", *sources], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


def test_quantisation_report_errors_and_first_order_v_bound(tmp_path, reference_dir, table4, cli):
    out = tmp_path / "q"
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--tick-us", "7000", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "quantization_report.json").read_text())
    t = table4[0]
    k = np.asarray(json.loads((out / "shapegen_project.json").read_text())["toggle_ticks"])
    err = np.asarray(rep["toggle_error_s"])
    np.testing.assert_allclose(err, k * 7e-3 - t, atol=1e-12)
    assert np.all(np.abs(err) <= 3.5e-3 + 1e-12)                     # half a tick
    # first-order bound: |V_q - V| <= sum_i |A_i| * w * |e_i| at every frequency
    a = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    for band in rep["bands"]:
        lo, hi = band["band_hz"]
        w = 2 * np.pi * hi
        assert abs(band["v_max_quantised"] - band["v_max_ideal"]) <= w * np.abs(err).sum() + 1e-9
        f = np.linspace(lo, hi, 2001)
        assert band["v_max_quantised"] == pytest.approx(residual_vibration(k * 7e-3, a, f).max(), rel=1e-9)


def test_design_frequency_metadata_is_the_report_basis(tmp_path, cli):
    # UM-ZV for an undamped mode at f: +1, -1, +1 at 0, T/6, T/3 (V(f) = 0 exactly)
    f = 0.5
    doc = {"format": "shapegen.shaper/1", "design": {"kind": "um-zv", "freqs_hz": [f], "damping": 0.0},
           "impulses": [{"time_s": x / (6 * f), "amplitude": s} for x, s in ((0, 1), (1, -1), (2, 1))]}
    src = tmp_path / "zv.json"
    src.write_text(json.dumps(doc))
    r = cli("render", str(src), "--target", "psoc5lp", "--tick-us", "1000", "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "o" / "quantization_report.json").read_text())
    assert "design frequencies" in rep["basis"] and rep["bands"] == []
    (row,) = rep["frequencies"]
    assert row["f_hz"] == f and row["v_ideal"] < 1e-9 and 0 < row["v_quantised"] < 0.01
    assert "um-zv" in (tmp_path / "o" / "shaper_table.h").read_text()


def test_rerender_replaces_only_what_the_previous_render_wrote(tmp_path, reference_dir, cli):
    out = tmp_path / "fw"
    assert cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--out", str(out)).returncode == 0
    (out / "main.c").write_text("/* EDITED BY HAND */")
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--out", str(out))
    assert r.returncode == 0 and "EDITED BY HAND" not in (out / "main.c").read_text()
    # a file the previous render did not write (a user's notes, an EEPROM image) is never deleted
    (out / "bench_eeprom.bin").write_bytes(b"\x5a" * 64)
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--out", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "bench_eeprom.bin" in r.stderr
    assert (out / "bench_eeprom.bin").read_bytes() == b"\x5a" * 64 and (out / "main.c").exists()
    # a directory that is not a previous render is never replaced
    own = tmp_path / "mine"
    own.mkdir()
    (own / "notes.txt").write_text("keep")
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--out", str(own))
    assert r.returncode == 2 and (own / "notes.txt").read_text() == "keep"


def _long_csv(path, n):
    path.write_text("amplitude,time_s\n" + "".join(f"{1 if i % 2 == 0 else -1},{i * 0.05:.3f}\n"
                                                    for i in range(n)))
    return path


@pytest.mark.parametrize("case", ["merge", "capacity", "timer", "target", "outdir", "not_um", "tick"])
def test_bad_input_exits_2_with_one_line_and_no_partial_dir(tmp_path, reference_dir, cli, case):
    t4 = str(reference_dir / T4)
    low = str(reference_dir / "um_ei_low_0.1160hz.csv")
    out = tmp_path / "fw"
    args, needle = {
        "merge": ([t4, "--target", "psoc5lp", "--tick-us", "100000"], "merges toggles"),
        "capacity": ([str(_long_csv(tmp_path / "long.csv", 129)), "--target", "psoc5lp"], "capacity"),
        "timer": ([low, "--target", "psoc5lp", "--tick-us", "100000"], "16-bit timer"),
        "target": ([t4, "--target", "pic16"], "unknown target"),
        "outdir": ([t4, "--target", "psoc5lp"], "--out"),
        "not_um": ([str(tmp_path / "zv.csv"), "--target", "psoc5lp"], "not a unity-magnitude"),
        "tick": ([t4, "--target", "psoc5lp", "--tick-us", "2.5"], "--tick-us"),
    }[case]
    (tmp_path / "zv.csv").write_text("amplitude,time_s\n0.5,0\n0.5,1.0\n")
    if case == "outdir":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "fw"                                 # parent is not a directory
    r = cli("render", *args, "--out", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fw")]   # no temp leftovers


def test_failed_render_leaves_an_existing_dir_untouched(tmp_path, reference_dir, cli):
    out = tmp_path / "fw"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = cli("render", str(reference_dir / T4), "--target", "psoc5lp", "--tick-us", "100000", "--out", str(out))
    assert r.returncode == 2 and sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_s7200_render_keeps_its_manifest_keys_and_shares_the_dead_time(cli, reference_dir, tmp_path):
    """One configuration, two targets: the S7-200 listing interlocks with the dead time of
    --dead-time-ms (rounded up to whole ticks, like the PSoC table), and the final manifest
    keeps the S7-200 renderer's strategies and I/O map."""
    from shapegen.firmware.render import render_tree
    from shapegen.shaping.document import load_shaper
    out = {}
    for target in ("s7-200", "psoc5lp"):
        out[target] = tmp_path / target
        r = cli("render", reference_dir / T4, "--target", target, "--tick-us", "10000",
                "--dead-time-ms", "455", "--out", out[target])
        assert r.returncode == 0, r.stderr
    s7 = json.loads((out["s7-200"] / "shapegen_project.json").read_text())
    psoc = json.loads((out["psoc5lp"] / "shapegen_project.json").read_text())
    assert s7["dead_time_ticks"] == psoc["dead_time_ticks"] == 46          # ceil(455 / 10)
    assert set(s7["strategies"]) == {"scan", "interrupt"} and s7["default_strategy"] in s7["strategies"]
    for strategy, name in s7["strategies"].items():
        text = (out["s7-200"] / name).read_text(encoding="utf-8")
        assert "MOVW   +46, VW22" in text and "dead time 46 ticks" in text
    assert s7["io_map"]["joy_fwd"] == "I0.0"
    assert {"shapegen_project.json", "quantization_report.json", *s7["strategies"].values()} <= set(s7["files"])
    # an I/O map given with the shaper reaches the listing and the manifest
    times, amps, meta = load_shaper(reference_dir / T4)
    man = render_tree(times, amps, {**meta, "io_map": {"joy_fwd": "I1.0", "run": "Q0.5"}}, "s7-200",
                      10000, tmp_path / "io")
    assert man["io_map"]["joy_fwd"] == "I1.0" and man["io_map"]["run"] == "Q0.5"
    assert "I1.0" in (tmp_path / "io" / man["strategies"]["interrupt"]).read_text(encoding="utf-8")


def _write_um_csv(path, n):
    """n alternating ±1 impulses 50 ms apart: a valid unity-magnitude shaper file."""
    rows = [f"{1 if k % 2 == 0 else -1},{0.05 * k:.3f}" for k in range(n)]
    path.write_text("amplitude,time_s\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("target", ["psoc5lp", "s7-200"])
def test_table_errors_name_the_shaper_file(cli, tmp_path, target):
    # A positive (non-UM) shaper, and a UM table longer than the PSoC's SG_TABLE_CAPACITY.
    zv = tmp_path / "zv.csv"
    zv.write_text("amplitude,time_s\n0.5,0\n0.5,1\n")
    r = cli("render", zv, "--target", target, "--out", tmp_path / "o")
    assert r.returncode == 2
    assert f"SHAPER {zv}: not a unity-magnitude shaper" in r.stderr
    r = cli("emulate", zv, "--target", target)
    assert r.returncode == 2 and f"SHAPER {zv}: not a unity-magnitude shaper" in r.stderr
    if target == "psoc5lp":
        from shapegen.firmware.psoc5lp import table_capacity
        n = table_capacity() + 1 + table_capacity() % 2      # the smallest odd count beyond it
        long = _write_um_csv(tmp_path / "long.csv", n)
        r = cli("render", long, "--target", target, "--out", tmp_path / "o")
        assert r.returncode == 2
        assert f"SHAPER {long}: {n} toggles exceed the target's table capacity" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("target", ["psoc5lp", "s7-200"])
def test_provenance_source_is_the_shaper_file_for_json_and_csv(cli, tmp_path, reference_dir, target):
    doc = tmp_path / "d.json"
    assert cli("design", "--shaper", "um-ei", "--freq", "0.5", "--out", doc).returncode == 0
    for src in (doc, reference_dir / T4):
        out = tmp_path / f"o-{src.suffix[1:]}"
        r = cli("render", src, "--target", target, "--out", out, "--json")
        assert r.returncode == 0, r.stderr
        man = json.loads((out / "shapegen_project.json").read_text())
        assert man["provenance"]["source"] == str(src)


def test_render_warns_once_when_quantisation_breaks_the_design_vtol(cli, tmp_path):
    # The band designer's optimum sits on Vtol; rounding its toggles to 1 ms lifts V above it,
    # while `design --tick-us 1000` optimises on the grid and keeps the guarantee.
    bands = ["--band", "0.087:0.15", "--band", "0.485:0.557", "--vtol", "0.05"]
    off, on = tmp_path / "off.json", tmp_path / "on.json"
    assert cli("design", *bands, "--out", off).returncode == 0
    assert cli("design", *bands, "--tick-us", "1000", "--out", on).returncode == 0
    f = np.concatenate([np.linspace(0.087, 0.15, 400), np.linspace(0.485, 0.557, 400)])

    def v_on_grid(path):
        imp = json.loads(path.read_text())["impulses"]
        t = np.round(np.array([i["time_s"] for i in imp]) * 1000) / 1000
        return residual_vibration(t, np.array([i["amplitude"] for i in imp]), f).max()

    assert v_on_grid(off) > 0.05 + 1e-4 and v_on_grid(on) <= 0.05 + 1e-9
    r = cli("render", off, "--target", "s7-200", "--out", tmp_path / "o1", "--json")
    assert r.returncode == 0
    warn = [line for line in r.stderr.splitlines() if "warning" in line]
    assert len(warn) == 1 and "design tolerance 0.05" in warn[0] and "--tick-us 1000" in warn[0]
    assert json.loads(r.stdout)["count"] > 0             # stdout stays one JSON document
    r = cli("render", on, "--target", "s7-200", "--out", tmp_path / "o2")
    assert r.returncode == 0 and "warning" not in r.stderr


@pytest.mark.parametrize("target, tick_us", [("psoc5lp", "1000"), ("s7-200", "10000")])
def test_manifest_states_the_table_capacity_and_render_enforces_it(cli, tmp_path, target, tick_us):
    from shapegen.firmware.render import table_capacity
    cap = table_capacity(target)
    fits = cap - 1 + cap % 2                      # the largest odd count within the capacity
    over = cap + 1 + cap % 2                      # the smallest odd count beyond it
    out = tmp_path / "o"
    ok = _write_um_csv(tmp_path / "fits.csv", fits)
    r = cli("render", ok, "--target", target, "--tick-us", tick_us, "--out", out)
    assert r.returncode == 0, r.stderr
    man = json.loads((out / "shapegen_project.json").read_text())
    assert man["table_capacity"] == cap and man["count"] == fits
    if target == "psoc5lp":          # the C contract the firmware is compiled with
        header = (out / "shaper_core.h").read_text()
        assert re.search(rf"#define\s+SG_TABLE_CAPACITY\s+{cap}u?\b", header)
    else:                            # every stored instant is one MOVW into the V-memory table
        listing = (out / "shaper_interrupt.awl").read_text()
        assert len(re.findall(r"MOVW\s+\+\d+,\s*VW\d+", listing)) >= fits
    bad = _write_um_csv(tmp_path / "over.csv", over)
    r = cli("render", bad, "--target", target, "--tick-us", tick_us, "--out", tmp_path / "o2")
    assert r.returncode == 2
    assert f"SHAPER {bad}: {over} toggles exceed the target's table capacity of {cap}" in r.stderr
    assert not (tmp_path / "o2").exists()
