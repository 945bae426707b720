"""The hoist-length-scheduled S7-200 listing (issue 15), executed on the engine users get (the
native one, tests/_s7200_shared.LISTING_ENGINE; the interpreter's timing of the latch below): the
hoisting length from AIW0 (raw counts, scaled in the listing), the segment it selects at every
raw value around every boundary, the fallback on a wire-break code, a dead loop or a length
outside the envelope, the table latched at the press (a hoist moving during the command does not
switch it), and the run output equal to the ideal quantised command of the latched segment
computed from the schedule document's impulses (not from the rendered tables). The expected
segment is computed here from the document's metres and the EM 231's linear scaling, not with
the renderer's mirror of the rule."""

from __future__ import annotations

import functools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from _s7200_shared import ListingCPU, ideal_edges, run_edges, run_generated
from schedule_support import crane_setup, scheduled_and_fixed, scheduled_vs_fixed
from test_s7200_render import S7_200_STL
from emulator.run import emulate
from emulator.s7200 import run_listing
from emulator.s7200.cpu import CPU
from emulator.s7200.parser import parse
from shapegen.errors import UserError
from shapegen.firmware.render import render_schedule_tree
from shapegen.firmware.s7200 import (SCHEDULE_MAX_TABLES, SCHEDULE_WORDS, STRATEGY_FILES,
                                     TABLE_CAPACITY, V_MEMORY_BYTES, HoistAnalog)

REPO = Path(__file__).resolve().parents[1]
TICK_S = 1e-3
# EM 231, 4-20 mA: 6400..32000 raw over a 0..40 m hoisting-length transmitter (the defaults)
RAW_MIN, RAW_MAX, MM_SPAN = 6400, 32000, 40000
PRESS_S = 0.1


def raw_to_mm(raw: int) -> int:
    """The transmitter's scaling, integer arithmetic truncated toward zero."""
    return int((raw - RAW_MIN) * MM_SPAN / (RAW_MAX - RAW_MIN))


def mm_to_raw(mm: float) -> int:
    """What the 12-bit module reports (left-justified: steps of 8 counts)."""
    return int(np.floor((RAW_MIN + mm * (RAW_MAX - RAW_MIN) / MM_SPAN) / 8) * 8)


def expected(doc: dict, raw: int) -> tuple[int, int]:
    """(segment, status) from the document's metres: 0 / status 1 wire break, 2 dead loop,
    3 outside the envelope."""
    if raw in (32767, -32768):
        return 0, 1
    if not RAW_MIN <= raw <= RAW_MAX:
        return 0, 2
    mm = raw_to_mm(raw)
    edges = [round(doc["segments"][0]["hoisting_length_m"][0] * 1000)] + \
        [round(s["hoisting_length_m"][1] * 1000) for s in doc["segments"]]
    for i in range(1, len(edges)):
        if edges[i - 1] <= mm < edges[i] or (i == len(edges) - 1 and mm == edges[i]):
            return i, 0
    return 0, 3


def doc_ticks(entry: dict) -> np.ndarray:
    return np.rint(np.array([i["time_s"] for i in entry["impulses"]]) / TICK_S).astype(int)


@pytest.fixture(scope="module")
def schedule_doc(hoist_schedule):
    return hoist_schedule(3)


@pytest.fixture(scope="module")
def tree(schedule_doc, tmp_path_factory):
    out = tmp_path_factory.mktemp("s7sched") / "fw"
    manifest = render_schedule_tree(schedule_doc, "s7-200", 1000, out, source="sched.json")
    return out, manifest


def _listing(tree, strategy):
    return (tree[0] / STRATEGY_FILES[strategy]).read_text()


def _reg(v: bytes, name: str) -> int:
    """A Modbus holding register of the listing's map, from V memory (big-endian words)."""
    from shapegen.firmware.modbus_map import BY_NAME
    from shapegen.firmware.s7200 import MODBUS_BASE_VB
    a = MODBUS_BASE_VB + 2 * BY_NAME[name].address
    return int.from_bytes(v[a:a + 2], "big")


def _word(v: bytes, name: str, size: int = 2) -> int:
    a = int(SCHEDULE_WORDS[name][2:])
    return int.from_bytes(v[a:a + size], "big", signed=True)


# ---- the listing and its memory -----------------------------------------------------------

@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_listing_holds_every_table_in_v_memory_with_real_instructions(tree, schedule_doc, strategy):
    d, m = tree
    lst = parse(_listing(tree, strategy))
    assert lst.mnemonics() <= S7_200_STL, lst.mnemonics() - S7_200_STL
    # run to the first scan's end and read the tables back out of V memory
    res = run_generated(_listing(tree, strategy), [], 0.005)
    v = res.memory["V"]
    layout = m["s7200_schedule"]
    entries = [schedule_doc["fallback"]] + schedule_doc["segments"]
    assert [t["index"] for t in layout["tables"]] == list(range(len(entries)))
    end = 100
    for t, entry in zip(layout["tables"], entries):
        assert t["base_vb"] == end                       # packed from VB100, fallback first
        ticks = [int.from_bytes(v[t["base_vb"] + 2 * k:t["base_vb"] + 2 * k + 2], "big")
                 for k in range(t["count"])]
        np.testing.assert_array_equal(ticks, doc_ticks(entry))
        end = t["base_vb"] + 2 * t["count"]
        desc = t["desc_vb"]
        assert int.from_bytes(v[desc:desc + 4], "big") == 0x08000000 | t["base_vb"]   # &VB pointer
        assert int.from_bytes(v[desc + 4:desc + 8], "big") == 0x08000000 | end
        assert int.from_bytes(v[desc + 18:desc + 20], "big") == t["index"]
    bounds = [int.from_bytes(v[2500 + 4 * i:2504 + 4 * i], "big") for i in range(len(entries))]
    assert bounds == m["schedule"]["bounds_mm"]
    # nothing of the schedule reaches the Modbus block (VB3000) or past the CPU 214's V memory
    assert end <= layout["directory_vb"] and 2618 <= m["modbus"]["hold_start_vb"] < V_MEMORY_BYTES


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_the_listing_selects_the_segment_for_every_raw_reading(tree, schedule_doc, strategy):
    bounds = tree[1]["schedule"]["bounds_mm"]
    raws = [0, -32768, 32767, RAW_MIN - 1, RAW_MIN, RAW_MAX, RAW_MAX + 1, 20000]
    for b in bounds:            # the first raw count at or above each boundary, and the one below
        r = next(r for r in range(RAW_MIN, RAW_MAX + 1) if raw_to_mm(r) >= b)
        raws += [r - 1, r]
    raws = sorted(set(raws))
    period = 5_000_000
    ev = [(k * period, ("AI", 0), 0, r) for k, r in enumerate(raws)]
    cpu = ListingCPU(_listing(tree, strategy), ev)
    seen = {}
    for k, r in enumerate(raws):
        cpu.run_until(k * period + 2_000_000)
        v = cpu.v()
        seen[r] = (_word(v, "reading_segment"), _word(v, "status"))
        if seen[r][1] in (0, 3):
            assert _word(v, "mm", 4) == raw_to_mm(r)
        # the Modbus registers (docs/modbus.md): the live reading in mm, the fallback flag
        assert _reg(v, "hoist_mm") == (min(raw_to_mm(r), 65534) if seen[r][1] in (0, 3) else 0xFFFF), r
        assert _reg(v, "fallback_in_use") == (1 if seen[r][0] == 0 else 0), r
    assert seen == {r: expected(schedule_doc, r) for r in raws}
    assert {s for s, _ in seen.values()} == {0, 1, 2, 3}


# ---- maneuvers: the latched table runs ----------------------------------------------------

@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
@pytest.mark.parametrize("length_m", [10.0, 14.4225, 14.45, 20.8, 20.82, 30.0])
def test_each_segment_runs_its_own_command(tree, schedule_doc, strategy, length_m):
    """At the envelope's ends and on both sides of the two inner boundaries (14.422 and
    20.801 m; the module resolves 12.5 mm): every segment's command runs at two lengths, its
    ends. (A length inside a segment latches by the same comparisons; the selection at every
    raw reading is test_the_listing_selects_the_segment_for_every_raw_reading's.)"""
    raw = mm_to_raw(length_m * 1000)
    seg, status = expected(schedule_doc, raw)
    assert status == 0 and seg >= 1
    ticks = doc_ticks(schedule_doc["segments"][seg - 1])
    hold = 8.0
    res = run_generated(_listing(tree, strategy), [(PRESS_S, "joy_fwd", 1), (PRESS_S + hold, "joy_fwd", 0)],
                      PRESS_S + hold + ticks[-1] * TICK_S + 1.0, analog_events=[(0, "AIW0", raw)])
    t, lv = run_edges(res)
    it, ia = ideal_edges(ticks, PRESS_S, hold)
    assert len(t) == len(it) and np.array_equal(lv, ia > 0)
    # interrupt: on the tick grid; scan: the 1 ms timers read in 1 ms scans, at most a tick late
    assert np.max(np.abs(t - it)) < (1e-9 if strategy == "interrupt" else TICK_S + 1e-9)
    assert _word(res.memory["V"], "latched_segment") == seg


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_segment_latched_at_the_press_never_switched_mid_command(tree, schedule_doc, strategy):
    """The hoist moves from segment 1 to segment 3 (then the input breaks) while the first
    command runs: that command is segment 1's to the end; the next press latches segment 3."""
    s1, s3 = (doc_ticks(schedule_doc["segments"][i]) for i in (0, 2))
    hold = 8.0
    second = PRESS_S + hold + s1[-1] * TICK_S + 1.0          # after standstill + the dead time
    analog = [(0, "AIW0", mm_to_raw(12000)), (PRESS_S + 2.0, "AIW0", mm_to_raw(25000)),
              (PRESS_S + hold + 0.5, "AIW0", 32767), (second - 0.5, "AIW0", mm_to_raw(25000))]
    ops = [(PRESS_S, "joy_fwd", 1), (PRESS_S + hold, "joy_fwd", 0),
           (second, "joy_fwd", 1), (second + hold, "joy_fwd", 0)]
    res = run_generated(_listing(tree, strategy), ops, second + hold + s3[-1] * TICK_S + 1.0,
                      analog_events=analog)
    t, lv = run_edges(res)
    i1, a1 = ideal_edges(s1, PRESS_S, hold)
    i3, a3 = ideal_edges(s3, second, hold)
    it, ia = np.concatenate([i1, i3]), np.concatenate([a1, a3])
    assert len(t) == len(it) and np.array_equal(lv, ia > 0)
    assert np.max(np.abs(t - it)) < (1e-9 if strategy == "interrupt" else TICK_S + 1e-9)
    assert _word(res.memory["V"], "latched_segment") == 3
    # mid-command, after the hoist moved: the reading says segment 3, the latch and the Modbus
    # registers (segment, table_count, table_crc: docs/modbus.md) still segment 1
    from shapegen.firmware.modbus_map import BY_NAME
    from shapegen.firmware.s7200 import MODBUS_BASE_VB
    mid = run_generated(_listing(tree, strategy), ops[:1], PRESS_S + 3.0, analog_events=analog[:2])
    v = mid.memory["V"]

    def reg(name):
        a = MODBUS_BASE_VB + 2 * BY_NAME[name].address
        return int.from_bytes(v[a:a + 2], "big")
    assert _word(v, "reading_segment") == 3 and _word(v, "latched_segment") == 1
    assert (reg("segment"), reg("table_count")) == (1, len(s1))
    assert reg("table_crc") == tree[1]["schedule"]["segments"][0]["crc"]


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
@pytest.mark.parametrize("raw, why", [(32767, "wire break"), (0, "dead 4-20 mA loop"),
                                      (mm_to_raw(35000), "outside the envelope")])
def test_a_faulty_reading_at_the_press_runs_the_fallback(tree, schedule_doc, strategy, raw, why):
    fb = doc_ticks(schedule_doc["fallback"])
    hold = 10.0                  # beyond the fallback's min safe hold (no deferred release)
    res = run_generated(_listing(tree, strategy), [(PRESS_S, "joy_fwd", 1), (PRESS_S + hold, "joy_fwd", 0)],
                      PRESS_S + hold + fb[-1] * TICK_S + 1.0,
                      analog_events=[(0, "AIW0", mm_to_raw(12000)), (PRESS_S - 0.05, "AIW0", raw)])
    t, lv = run_edges(res)
    it, ia = ideal_edges(fb, PRESS_S, hold)
    assert len(t) == len(it) and np.array_equal(lv, ia > 0), why
    assert np.max(np.abs(t - it)) < (1e-9 if strategy == "interrupt" else TICK_S + 1e-9)
    assert _word(res.memory["V"], "latched_segment") == 0


def test_the_press_adds_only_the_latch_to_the_interrupt_routine(tree, tmp_path):
    """Interrupt timing: the timed interrupt's worst tick grows by the table latch only (a
    constant, whatever the number of segments); the search runs in OB1."""
    from shapegen.firmware.render import render_tree

    def int0_counts(text):
        """Instructions executed per timed interrupt: (the press tick's, the worst)."""
        ev = [(0, ("AI", 0), 0, mm_to_raw(12000)), (0, 0, 8, 1), (0, 0, 4, 1),
              (100_000_000, 0, 1, 1), (9_000_000_000, 0, 1, 0)]
        cpu = CPU(parse(text), instruction_ns=1, input_events=ev, engine="reference")
        counts = []
        run = cpu._run_interrupt

        def counted(e):
            t0 = cpu.t
            run(e)
            counts.append((t0, e.quiet_count))     # what the routine executed (or is charged)
        cpu._run_interrupt = counted
        while cpu.t < 25_000_000_000:
            cpu.scan(10_000_000)
        assert cpu.interrupts_lost == 0
        press = max(n for t, n in counts if 100_000_000 <= t < 150_000_000)   # the press tick
        return press, max(n for _, n in counts)

    fb = tree[1]["toggle_ticks"]
    single = tmp_path / "single"
    render_tree(np.array(fb) * TICK_S, [(-1) ** k for k in range(len(fb))], {}, "s7-200", 1000, single)
    base_press, base_worst = int0_counts((single / "shaper_interrupt.awl").read_text())
    press, worst = int0_counts(_listing(tree, "interrupt"))
    # 17 moves/adds of the descriptor replace the two cursor rewinds, on the press tick only
    assert press - base_press == 15, (base_press, press)
    assert worst <= base_worst + 15 and worst == max(base_worst, press), (base_worst, worst)


# ---- the emulator: plant -> AIW0, residuals -----------------------------------------------

@pytest.fixture(scope="module")
def controllers(schedule_doc):
    with scheduled_and_fixed(schedule_doc, "s7-200") as pair:
        yield pair


@pytest.mark.parametrize("length_m, segment", [(10.0, 1), (12.0, 1), (16.0, 2), (20.0, 2), (25.0, 3),
                                               (28.0, 3), (30.0, 3)])
def test_scheduled_residual_no_worse_than_the_fixed_command(controllers, length_m, segment):
    scheduled, fixed = controllers
    assert scheduled.set_hoist(length_m) == segment
    em_s, em_f = scheduled_vs_fixed(controllers, length_m)
    assert em_s.schedule["segment"] == segment and em_s.schedule["hoist_raw"] == mm_to_raw(length_m * 1000)
    assert not em_s.edge_count_mismatch and np.max(np.abs(em_s.timing_errors_s)) < 1e-9
    assert em_s.residual_pp_m <= 1.10 * em_f.residual_pp_m
    # and the press transition is shorter by the difference of the commands' durations
    assert em_s.ideal_times_s[scheduled.reference_ticks.size - 1] < \
        em_f.ideal_times_s[fixed.reference_ticks.size - 1] - 1.0


@pytest.mark.parametrize("fault", ["stale", "invalid", "out-of-range"])
def test_a_faulty_hoist_input_runs_the_fixed_command(controllers, fault):
    scheduled, fixed = controllers
    assert scheduled.set_hoist(12.0, fault) == 0
    em_s = emulate(scheduled, crane_setup(12.0), seed=0, keep_response=False)
    em_f = emulate(fixed, crane_setup(12.0), seed=0, keep_response=False)
    assert em_s.schedule["segment"] == 0
    np.testing.assert_array_equal(em_s.controller_edges["run"][0], em_f.controller_edges["run"][0])
    assert em_s.residual_pp_m == pytest.approx(em_f.residual_pp_m, rel=1e-9)


# ---- bad input --------------------------------------------------------------------------------

def test_cli_render_and_emulate(schedule_doc, tmp_path, cli):
    _cli = functools.partial(cli, cwd=str(REPO))   # the conftest runner: in-process, a process's result
    p = tmp_path / "s.json"
    p.write_text(json.dumps(schedule_doc))
    proc = _cli("render", str(p), "--target", "s7-200", "--out", str(tmp_path / "fw"),
                "--hoist-input", "AIW2", "--hoist-mm", "40000:0")
    assert proc.returncode == 0, proc.stderr
    assert "AIW2" in proc.stdout and "segment 3: 20801-30000 mm" in proc.stdout
    text = (tmp_path / "fw" / "shaper_scan.awl").read_text()
    assert "MOVW   AIW2, VW2600" in text and "*D     -40000, AC0" in text
    proc = _cli("emulate", "--schedule", str(p), "--target", "s7-200", "--length", "16", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["segment"] == 2 and out["hoist_mm"] == 16000 and not out["edge_count_mismatch"]
    proc = _cli("emulate", "--schedule", str(p), "--target", "s7-200", "--length", "16",
                "--hoist-fault", "invalid", "--s7-timing", "scan", "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["segment"] == 0
    proc = _cli("emulate", "--firmware", str(tmp_path / "fw"), "--length", "12", "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["segment"] == 1   # the falling scaling
    for args, option in ((("--hoist-input", "AIW1"), "--hoist-input"),
                         (("--hoist-input", "VW3002"), "--hoist-input"),
                         (("--hoist-raw", "6400:40000"), "--hoist-raw"),
                         (("--hoist-mm", "0:200000"), "--hoist-mm"),
                         (("--tick-us", "2000"), "--tick-us")):
        proc = _cli("render", str(p), "--target", "s7-200", "--out", str(tmp_path / "bad"), *args)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and option in proc.stderr, proc.stderr
        assert not (tmp_path / "bad").exists()
    proc = _cli("emulate", "--schedule", str(p), "--hoist-fault", "out-of-range")   # psoc5lp has no analog input
    assert proc.returncode == 2 and "--hoist-fault" in proc.stderr


@pytest.mark.parametrize("strategy", ["scan", "interrupt"])
def test_cli_monte_carlo_over_the_envelope_on_the_listing(schedule_doc, tmp_path, strategy, cli):
    """The schedule Monte Carlo over ℓ and R on the rendered listing (its analog hoist input fed
    each run's ℓ): a function of the seed, each run latching the segment its AIW0 reading belongs
    to (from the document's metres and the module's scaling here), and the scheduled command no
    worse than the fixed one on average. At a hold past both minimum safe holds (9.443 s) the two
    release at one instant and make the same move."""
    p = tmp_path / "s.json"
    p.write_text(json.dumps(schedule_doc))
    args = ("--schedule", str(p), "--target", "s7-200", "--s7-timing", strategy, "--plant", "crane",
            "--runs", "6", "--seed", "2", "--hold", "9.5", "--scan-ms", "0.5:1.5", "--json")
    first, again = cli("emulate", *args, cwd=str(REPO)), cli("emulate", *args, cwd=str(REPO))
    assert first.returncode == 0, first.stderr
    assert again.stdout == first.stdout
    smc = json.loads(first.stdout)["schedule_monte_carlo"]
    assert smc["runs"] == 6 and len(smc["draws"]) == 6 and smc["hold_s"] >= smc["common_hold_s"]
    for d in smc["draws"]:
        assert d["segment"] == expected(schedule_doc, mm_to_raw(d["length_m"] * 1000))[0] >= 1, d
    assert len({d["segment"] for d in smc["draws"]}) >= 2      # the draws span segments
    sched = np.mean([d["scheduled_pp_m"] for d in smc["draws"]])
    fixed = np.mean([d["fixed_pp_m"] for d in smc["draws"]])
    assert sched <= 1.1 * fixed, (sched, fixed)
    assert smc["scheduled"]["residual_pp_m"]["mean"] == pytest.approx(sched, rel=1e-12)
    assert sum(g["runs"] for g in smc["by_segment"].values()) == 6


def _contiguous(doc, n, entry):
    edges = np.geomspace(10, 30, n + 1)
    segs = [{**entry, "hoisting_length_m": [float(a), float(b)]} for a, b in zip(edges[:-1], edges[1:])]
    segs[0]["hoisting_length_m"][0], segs[-1]["hoisting_length_m"][1] = 10.0, 30.0
    return {**doc, "segments": segs}


def test_bad_schedules_exit_2_naming_file_and_segment(schedule_doc, tmp_path, cli):
    _cli = functools.partial(cli, cwd=str(REPO))
    segs = schedule_doc["segments"]
    hi2 = segs[1]["hoisting_length_m"][1]
    overlap = {**schedule_doc, "segments": [segs[0], {**segs[1], "hoisting_length_m": [14.0, hi2]}, segs[2]]}
    gap = {**schedule_doc, "segments": [segs[0], {**segs[1], "hoisting_length_m": [15.0, hi2]}, segs[2]]}
    nofb = {k: v for k, v in schedule_doc.items() if k != "fallback"}
    too_many = _contiguous(schedule_doc, SCHEDULE_MAX_TABLES, segs[1])       # 17 tables
    # 16 tables that fit the directory but whose instants do not fit the listing
    long_entry = {**segs[1], "impulses": [{"time_s": 0.2 * k, "amplitude": (-1) ** k} for k in range(71)]}
    too_long = _contiguous(schedule_doc, SCHEDULE_MAX_TABLES - 1, long_entry)
    assert 71 * 15 + 15 > TABLE_CAPACITY
    for doc, words in ((overlap, ["segment 2", "overlaps"]), (gap, ["segment 2", "gap"]),
                       (nofb, ["fallback"]), (too_many, [f"segment {SCHEDULE_MAX_TABLES}", "holds 16"]),
                       (too_long, ["segment", "capacity of 1000"])):
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(doc))
        proc = _cli("render", str(p), "--target", "s7-200", "--out", str(tmp_path / "fw"))
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and str(p) in proc.stderr, proc.stderr
        assert all(w in proc.stderr for w in words), proc.stderr
        assert not (tmp_path / "fw").exists()
        proc = _cli("emulate", "--schedule", str(p), "--target", "s7-200")
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and str(p) in proc.stderr, proc.stderr


# ---- the interpreter's analog inputs ---------------------------------------------------------

_AIW_PROGRAM = """ORGANIZATION_BLOCK MAIN:OB1
BEGIN
Network 1
LD     SM0.0
MOVW   AIW4, VW10
LDW>   AIW4, +100
=      Q0.0
END_ORGANIZATION_BLOCK
"""


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_analog_inputs_read_the_module_value_of_the_moment(engine):
    res = run_listing(_AIW_PROGRAM, [], 0.05, engine=engine,
                      analog_events=[(0.0105, "AIW4", 200), (0.0205, "AIW4", 50), (0.03, "AIW4", -5)])
    # a scan that starts after the change reads it; its outputs go out at its end
    assert res.edges == [(0.012, "run", True), (0.022, "run", False)]
    assert int.from_bytes(res.memory["V"][10:12], "big", signed=True) == -5


@pytest.mark.parametrize("line, msg", [("MOVW   VW0, AIW0", "cannot be an output"),
                                       ("MOVW   AIW3, VW0", "AIW0, AIW2"),
                                       ("MOVD   AIW0, VD0", "analog input word"),
                                       ("MOVW   AIW64, VW0", "AIW62")])
def test_analog_inputs_are_read_only_even_words(line, msg):
    text = _AIW_PROGRAM.replace("MOVW   AIW4, VW10", line)
    with pytest.raises(UserError, match=msg):
        run_listing(text, [], 0.01)


def test_hoist_scaling_mirror_matches_the_transmitter():
    h = HoistAnalog()
    for raw in range(RAW_MIN, RAW_MAX + 1, 97):
        assert h.mm_of_raw(raw) == raw_to_mm(raw)
    for mm in (0, 10000, 12345.6, 30000, 40000):
        assert h.raw_of_mm(mm) == mm_to_raw(mm)
    falling = HoistAnalog(mm_at_raw_min=40000, mm_at_raw_max=0)
    assert falling.mm_of_raw(RAW_MIN + 1) == 40000 - 1       # truncated toward zero: 39998.4 -> 39999


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_a_v_word_hoist_input_written_by_a_drive_link(schedule_doc, tmp_path, strategy):
    """The hoist length in mm in a V word (a drive link's data block): same rules, identity
    scaling; -1 (outside the live range 0..30000) is stale."""
    out = tmp_path / "fw"
    render_schedule_tree(schedule_doc, "s7-200", 1000, out,
                         hoist_input=HoistAnalog(source="VW2700", raw_min=0, raw_max=30000,
                                                 mm_at_raw_min=0, mm_at_raw_max=30000, raw_step=1))
    text = (out / STRATEGY_FILES[strategy]).read_text()
    assert "MOVW   VW2700, VW2600" in text and "AIW" not in text.split("BEGIN", 1)[1]
    hold = 10.0
    for word, entry, seg in ((16000, schedule_doc["segments"][1], 2), (-1, schedule_doc["fallback"], 0)):
        ticks = doc_ticks(entry)
        res = run_generated(text, [(PRESS_S, "joy_fwd", 1), (PRESS_S + hold, "joy_fwd", 0)],
                          PRESS_S + hold + ticks[-1] * TICK_S + 1.0, analog_events=[(0, "VW2700", word)])
        t, lv = run_edges(res)
        it, ia = ideal_edges(ticks, PRESS_S, hold)
        assert len(t) == len(it) and np.array_equal(lv, ia > 0)
        assert np.max(np.abs(t - it)) < (1e-9 if strategy == "interrupt" else TICK_S + 1e-9)
        assert _word(res.memory["V"], "latched_segment") == seg
        assert _word(res.memory["V"], "status") == (0 if seg else 2)


def test_the_emulated_hoist_moving_during_the_move_keeps_the_latched_table(controllers, schedule_doc):
    """S7Target feeds later readings (a hoist profile) to the input: the press latched 12 m."""
    scheduled, _ = controllers
    assert scheduled.set_hoist(12.0, changes=[(0.5, 18.0), (1.0, 25.0), (2.0, 29.0)]) == 1
    em = emulate(scheduled, replace(crane_setup(12.0), plant="none", hold_s=8.0), seed=0,
                 keep_response=False)
    assert em.schedule["segment"] == 1 and not em.edge_count_mismatch
    assert em.schedule["reading_segment"] == 3              # the input did follow the hoist
    np.testing.assert_allclose(em.controller_edges["run"][0],
                               ideal_edges(doc_ticks(schedule_doc["segments"][0]), 0.0, 8.0)[0], atol=1e-9)
    scheduled.set_hoist(12.0)


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_the_hoist_register_saturates_at_65534_as_on_the_psoc(schedule_doc, tmp_path, strategy):
    """A transmitter spanning 0..80 m: every live reading below 65 534 mm is the register's
    value, 65 534 mm and longer read 65534 (the code the PSoC slave uses for the same lengths,
    test_modbus_psoc.py; the HMI's "out of range"); the length itself still selects the
    segment (here: outside the envelope, the fallback)."""
    from shapegen.firmware.modbus_map import HOIST_MM_OUT_OF_RANGE, hoist_length_m
    span = 80000
    out = tmp_path / "fw"
    render_schedule_tree(schedule_doc, "s7-200", 1000, out, source="sched.json",
                         hoist_input=HoistAnalog(mm_at_raw_max=span))

    def mm_of(raw):
        return int((raw - RAW_MIN) * span / (RAW_MAX - RAW_MIN))
    first = next(r for r in range(RAW_MIN, RAW_MAX + 1) if mm_of(r) >= 65534)
    raws = [first - 2, first - 1, first, first + 1, RAW_MAX]
    assert mm_of(first - 1) < 65534 <= mm_of(first) and mm_of(RAW_MAX) == span
    period = 5_000_000
    ev = [(k * period, ("AI", 0), 0, r) for k, r in enumerate(raws)]
    cpu = ListingCPU((out / STRATEGY_FILES[strategy]).read_text(), ev)
    got = []
    for k, r in enumerate(raws):
        cpu.run_until(k * period + 2_000_000)
        v = cpu.v()
        assert (_word(v, "status"), _word(v, "mm", 4)) == (3, mm_of(r))      # live, outside the envelope
        assert _reg(v, "fallback_in_use") == 1
        got.append(_reg(v, "hoist_mm"))
    assert got == [mm_of(first - 2), mm_of(first - 1), 65534, 65534, 65534] and HOIST_MM_OUT_OF_RANGE == 65534
    assert [hoist_length_m(g)[1] for g in got] == [False, False, True, True, True]
