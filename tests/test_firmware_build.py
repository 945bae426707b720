"""``shapegen build``: strict host build, Cortex-M3 build, and the instruction counts executed in
unicorn - the toggle handler's cost independent of the table length, the FIR's growing with it,
and the cross-compiled code computing the same command as the host build and the ideal."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _firmware_shared import Core, core_library, ideal_run, render
from shapegen.errors import UserError
from shapegen.firmware.build import cortexm3
from shapegen.firmware.build import host as hostbuild
from shapegen.firmware.build import RESULT_KEYS, build

pytestmark = pytest.mark.skipif(not cortexm3.have_toolchain(), reason="arm-none-eabi toolchain missing")

TICK_US = 10_000      # 10 ms keeps the emulated maneuvers short (the cost per tick does not depend on it)
TOGGLE_TARGET = 60    # the target: toggle handler <= 60 instructions, any table length


@pytest.fixture(scope="module")
def trees(tmp_path_factory, reference_dir, table4):
    low = np.loadtxt(reference_dir / "um_ei_low_0.1160hz.csv", delimiter=",", skiprows=1)[:, 1]
    base = tmp_path_factory.mktemp("build")
    out = {}
    synthetic = np.arange(125) * 0.05                      # 125 toggles, 5 ticks apart
    for name, times in (("5", low), ("25", table4[0]), ("125", synthetic)):
        render(times, TICK_US, base / name)
        out[name] = base / name
    return out


@pytest.fixture(scope="module")
def measured(trees):
    res = {}
    for name, tree in trees.items():
        man = json.loads((tree / "shapegen_project.json").read_text())
        res[name] = (man, cortexm3.measure(tree, man))
    return res


def test_build_json_has_exactly_the_contract_keys(trees, capsys):
    from shapegen.cli import main
    assert main(["build", str(trees["5"]), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert tuple(result) == RESULT_KEYS
    assert result["host_ok"] is True and result["cortex_m3_ok"] is True
    assert result["text_bytes"] > 500 and result["bss_bytes"] >= 0 and result["data_bytes"] >= 0
    assert 0 < result["tick_isr_worst_instructions"] < result["fir_isr_worst_instructions"]
    assert result["tick_isr_worst_instructions"] <= TOGGLE_TARGET
    # the whole ISRs contain their handlers plus pin I/O (and the bench link's hooks)
    assert result["tick_isr_total_worst_instructions"] > result["tick_isr_worst_instructions"]
    assert result["fir_isr_total_worst_instructions"] > result["fir_isr_worst_instructions"]


def test_toggle_cost_is_independent_of_table_length_and_the_fir_is_not(measured):
    (m5, r5), (m25, r25), (m125, r125) = measured["5"], measured["25"], measured["125"]
    assert (m5["count"], m25["count"], m125["count"]) == (5, 25, 125)
    # O(1): the worst tick of the toggle handler - over every phase of the scenario (press,
    # toggles, release, deferred release, release on a press toggle, learning, E-stop,
    # abort, unshaped) and across the 2^32 wrap - is the same for 5, 25 and 125 toggles,
    # and within the target
    assert r5["handler_worst"] == r25["handler_worst"] == r125["handler_worst"] <= TOGGLE_TARGET
    assert r5["worst_by_phase"] == r25["worst_by_phase"] == r125["worst_by_phase"]
    # ... while the convolution pays per tap: 100 more taps, at least 5 instructions each
    per_tap = (r125["fir_handler_worst"] - r5["fir_handler_worst"]) / 120
    assert per_tap >= 5
    assert r25["fir_handler_worst"] > 3 * r25["handler_worst"]
    # the whole ISR adds the same fixed pin/bench-link cost to every table length
    assert r5["isr_worst"] == r25["isr_worst"] == r125["isr_worst"]


def test_the_scenario_visits_every_phase_and_the_wrap(measured):
    man, r = measured["25"]
    phases = set(r["labels"])
    for phase in ("press, toggles", "early release (deferred)", "release on a press toggle",
                  "held again through standstill: learning + press", "E-stop", "abort", "unshaped"):
        assert phase in phases
    # Table 4's minimum safe hold is its last instant: the deferred release starts on the
    # tick of the press transition's last toggle, one of the phases the worst case covers
    assert man["min_safe_hold_ticks"] == man["toggle_ticks"][-1]
    # the second run starts so that the tick counter wraps during the first press
    press = 3
    assert r["wrap_start_now"] + press < 2 ** 32 < r["wrap_start_now"] + press + man["min_safe_hold_ticks"]
    # and it executed the same instructions: the cost does not depend on the wrap either
    np.testing.assert_array_equal(r["counts"]["handler"], r["counts"]["handler_wrap"])


def test_table_commit_tick_is_o1_and_the_crc_is_checked_in_the_main_loop(measured):
    """Uploads of 25 and 127 toggles over the bench link of the emulated image: the tick ISR
    that swaps the table costs the same for both (no CRC in the ISR), the O(n) verification
    runs in the main loop, and a wrong CRC is refused (measure_commit raises otherwise)."""
    c = measured["25"][1]["commit"]
    isr, main = c["commit_isr"], c["commit_main_loop"]
    assert isr[25] == isr[127]
    assert c["plain_isr"] < isr[127] < c["plain_isr"] + 100
    # the bit-wise CRC alone is > 8 instructions per bit: the verification is in the main loop
    assert main[25] > 8 * 8 * (2 + 4 * 25) and main[127] > main[25]


@pytest.mark.parametrize("name", ["5", "25"])
def test_cortex_m3_code_computes_the_host_and_ideal_command(trees, measured, name):
    man, r = measured[name]
    ticks = man["toggle_ticks"]
    rows = r["inputs"]
    # the same script through the host build of the same sources
    host = Core(core_library(trees[name]), ticks, man["dead_time_ticks"], man["min_safe_hold_ticks"])
    host_out = []
    for fwd, rev, shaped, ok, abort in rows.tolist():
        if abort:
            host.abort()
        host_out.append(host.tick(fwd, rev, shaped, ok))
    np.testing.assert_array_equal(np.array(host_out, dtype=np.int8), r["outputs"])
    # first maneuver of the scenario: press at row 3, hold as scripted -> the ideal command
    press = 3
    release = press + int(np.argmin(rows[press:, 0]))
    end = release + ticks[-1] + 1
    np.testing.assert_array_equal(r["outputs"][:end, 0], ideal_run(ticks, press, release, end))
    # the FIR evaluates the same command online (safe hold: identical, in {0, 1})
    fr = r["fir_inputs"]
    fpress, frel = 3, 3 + int(np.argmin(fr[3:, 0]))
    np.testing.assert_array_equal(r["fir_y"], ideal_run(ticks, fpress, frel, len(fr)))
    np.testing.assert_array_equal(r["fir_run_pin"], r["fir_y"])


def test_block_counting_matches_a_per_instruction_trace(trees):
    """The block-hook count equals a per-instruction trace plus the condition-failed
    instructions of IT blocks (which the code hook does not report)."""
    from unicorn import UC_HOOK_CODE
    man = json.loads((trees["5"] / "shapegen_project.json").read_text())
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as tmp:
        img = cortexm3.build_image(trees["5"], man, Path(tmp), keep=("sg_measure_handler",))
    m = cortexm3.Cm3Machine(img)
    m.call("sg_app_init", max_instructions=10_000_000)
    traced = []
    m.uc.hook_add(UC_HOOK_CODE, lambda uc, a, s, u: traced.append(a))
    before = m.instructions
    press = hostbuild.SG_IN_JOY_FWD | hostbuild.SG_IN_SHAPED | hostbuild.SG_IN_SAFETY_OK
    assert m.call("sg_core_tick_bits", img.symbols["g_core"], press) == (hostbuild.SG_OUT_RUN
                                                                          | hostbuild.SG_OUT_DIR_FWD)
    blocks = m.instructions - before
    assert len(traced) <= blocks <= len(traced) + 6


def test_host_library_is_cached_by_content(trees, tmp_path):
    a = hostbuild.build_host_library(trees["5"], out_dir=tmp_path)
    b = hostbuild.build_host_library(trees["5"], out_dir=tmp_path)
    assert a == b and a.exists()
    extra = tmp_path / "extra.c"
    extra.write_text("int sg_extra_probe(void);\nint sg_extra_probe(void) { return 42; }\n")
    c = hostbuild.build_host_library(trees["5"], extra_sources=[extra], out_dir=tmp_path)
    assert c != a
    import ctypes
    assert ctypes.CDLL(str(c)).sg_extra_probe() == 42
    core = hostbuild.load_core(c)
    assert core.sg_core_sizeof() == ctypes.sizeof(hostbuild.SgCore)


def test_strict_flags_reject_a_warning(trees, tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("int sg_bad(void);\nint sg_bad(void) { int unused; return 0; }\n")
    with pytest.raises(UserError, match="host build failed"):
        hostbuild.build_host_library(trees["5"], extra_sources=[bad], out_dir=tmp_path)


def test_build_rejects_what_is_not_a_rendered_psoc_tree(tmp_path, capsys):
    from shapegen.cli import main
    assert main(["build", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a rendered firmware directory" in err[0]
    (tmp_path / "shapegen_project.json").write_text(json.dumps({"format": "shapegen.project/1",
                                                                "target": "s7-200"}))
    with pytest.raises(UserError, match="s7-200"):
        build(tmp_path)


def test_a_missing_probe_symbol_is_a_one_line_failure_not_a_traceback(trees, capsys, monkeypatch):
    # A tree whose ISR is not the function the harness times (a stale tree, or a template
    # renamed without the measurement): the build reports the missing symbol in one line.
    real = cortexm3.build_image
    monkeypatch.setenv("SHAPEGEN_RESULT_CACHE", "0")    # measure it (a stored measurement has no image)

    def without_isr(*args, **kwargs):
        image = real(*args, **kwargs)
        del image.symbols["sg_tick_isr"]
        return image
    monkeypatch.setattr(cortexm3, "build_image", without_isr)
    from shapegen.cli import main
    assert main(["build", str(trees["5"]), "--json"]) == 1
    cap = capsys.readouterr()
    result = json.loads(cap.out)
    assert result["host_ok"] is True and result["cortex_m3_ok"] is False
    err = cap.err.strip().splitlines()
    assert err == ["Cortex-M3 measurement failed: the linked image has no symbol 'sg_tick_isr' "
                   "(the tree's sources and the measurement harness do not match; re-render the "
                   "tree with this shapegen)"]
