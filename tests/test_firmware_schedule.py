"""The hoist-length-scheduled PSoC 5LP controller (issue 15), host-built and driven through
ctypes: which segment every hoisting length selects, the fallback on an invalid, stale or
out-of-envelope reading, the segment latched at the press, and the run output equal to the
ideal quantised command of the latched segment (computed from the schedule document's
impulses, not from the rendered tables)."""

from __future__ import annotations

import ctypes
from pathlib import Path
import json

import numpy as np
import pytest

from shapegen.firmware.build import host as hb
from shapegen.firmware.render import render_schedule_tree
from shapegen.firmware.schedule import HoistEncoder, segment_for_mm

from conftest import run_cli_inprocess
from tests._firmware_shared import ideal_run

pytestmark = pytest.mark.skipif(not hb.have_host_compiler(), reason="needs gcc")

TICK_US = 1000
DEAD = 200          # ticks (the default 200 ms at 1 ms)
MAX_AGE_MS = 20.0


@pytest.fixture(scope="module")
def schedule_doc(hoist_schedule):
    return hoist_schedule(3)


@pytest.fixture(scope="module")
def tree(schedule_doc, tmp_path_factory):
    out = tmp_path_factory.mktemp("sched") / "fw"
    manifest = render_schedule_tree(schedule_doc, "psoc5lp", TICK_US, out,
                                    hoist=HoistEncoder(max_age_ms=MAX_AGE_MS), source="sched.json")
    return out, manifest


class Scheduled:
    """sg_core_t + sg_schedule_t of the rendered tree, driven as main.c does: per tick, the
    main loop's reading and poll, then the tick handler."""

    def __init__(self, tree_dir):
        lib = hb.load_core(hb.build_host_library(tree_dir))
        lib.sg_schedule_sizeof.restype = ctypes.c_uint32
        lib.sg_schedule_init.restype = ctypes.c_bool
        lib.sg_schedule_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32]
        lib.sg_schedule_update.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32, ctypes.c_bool]
        lib.sg_schedule_update.restype = None
        lib.sg_schedule_segment_of.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_bool]
        lib.sg_schedule_segment_of.restype = ctypes.c_uint8
        lib.sg_schedule_poll.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.sg_schedule_poll.restype = ctypes.c_uint8
        lib.sg_schedule_selected.argtypes = [ctypes.c_void_p]
        lib.sg_schedule_selected.restype = ctypes.c_uint8
        self.lib = lib
        self.s = ctypes.create_string_buffer(lib.sg_schedule_sizeof())
        self.c = hb.SgCore()
        cfg = ctypes.addressof(ctypes.c_char.in_dll(lib, "sg_default_schedule"))
        assert lib.sg_schedule_init(self.s, ctypes.byref(self.c), cfg, DEAD)

    @property
    def now(self) -> int:
        return int(self.c.now)

    def read(self, mm: int, valid: bool = True) -> None:
        self.lib.sg_schedule_update(self.s, self.now, int(mm), bool(valid))

    def poll(self) -> int:
        return int(self.lib.sg_schedule_poll(self.s, ctypes.byref(self.c)))

    def segment_of(self, mm: int, valid: bool = True) -> int:
        return int(self.lib.sg_schedule_segment_of(self.s, int(mm), bool(valid)))

    def tick(self, fwd=False, mm=None, valid=True) -> int:
        """One main-loop pass (an optional reading, the poll), then one tick; returns run."""
        if mm is not None:
            self.read(mm, valid)
        self.poll()
        o = self.lib.sg_core_tick(ctypes.byref(self.c), hb.SgInputs(bool(fwd), False, True, True))
        return int(o.run)

    @property
    def selected(self) -> int:
        return int(self.lib.sg_schedule_selected(self.s))


def _ideal_ticks(entry) -> list[int]:
    """The document's impulse times on the 1 ms grid: the ideal quantised command."""
    return [int(round(float(i["time_s"]) * 1e6 / TICK_US)) for i in entry["impulses"]]


def test_single_shaper_render_has_no_schedule_sources(tmp_path):
    from shapegen.firmware.render import render_tree
    m = render_tree([0.0, 1.0, 2.0], [1, -1, 1], {}, "psoc5lp", 1000, tmp_path / "fw")
    assert "schedule" not in m
    assert not any("schedule" in f for f in m["files"])
    assert "sg_schedule" not in (tmp_path / "fw" / "main.c").read_text()


def test_manifest_holds_every_segment_and_the_fallback(tree, schedule_doc):
    _, m = tree
    sched = m["schedule"]
    assert len(sched["segments"]) == len(schedule_doc["segments"])
    assert m["toggle_ticks"] == _ideal_ticks(schedule_doc["fallback"])
    for seg, entry in zip(sched["segments"], schedule_doc["segments"]):
        assert seg["toggle_ticks"] == _ideal_ticks(entry)
        lo, hi = entry["hoisting_length_m"]
        assert abs(seg["lo_mm"] - lo * 1000) <= 0.5 and abs(seg["hi_mm"] - hi * 1000) <= 0.5
    assert sched["max_age_ticks"] == 20
    assert sched["envelope_mm"] == [10000, 30000]


def test_segment_chosen_for_every_hoisting_length(tree, schedule_doc):
    d, m = tree
    s = Scheduled(d)
    segs = schedule_doc["segments"]
    bounds = m["schedule"]["bounds_mm"]
    for mm in range(9000, 31001):
        got = s.segment_of(mm)
        assert got == segment_for_mm(bounds, mm)
        l_m = mm / 1000.0
        if not 10.0 <= l_m <= 30.0:
            assert got == 0, mm
            continue
        lo, hi = segs[got - 1]["hoisting_length_m"]
        # the encoder's 1 mm resolution: a segment covers its interval to within half a mm
        assert lo - 0.0005 <= l_m <= hi + 0.0005, (mm, got)
    assert s.segment_of(12000, valid=False) == 0


def test_fallback_on_invalid_stale_and_out_of_envelope_readings(tree):
    d, _ = tree
    s = Scheduled(d)
    assert s.poll() == 0                      # no reading yet
    s.read(12000)
    assert s.poll() == 1
    s.read(12000, valid=False)
    assert s.poll() == 0
    s.read(28000)
    assert s.poll() == 3
    s.read(30001)
    assert s.poll() == 0
    s.read(9999)
    assert s.poll() == 0
    s.read(30000)
    assert s.poll() == 3                      # the envelope's edge is inside
    s.read(16000)
    assert s.poll() == 2
    for _ in range(20):                       # exactly max_age ticks old: still used
        s.tick()
    assert s.poll() == 2
    s.tick()                                  # one tick older: stale
    assert s.poll() == 0 and s.selected == 0
    s.read(16000)                             # fresh again
    assert s.poll() == 2


def test_segment_latched_at_the_press_and_edges_are_the_latched_command(tree, schedule_doc):
    d, _ = tree
    s = Scheduled(d)
    seg1 = _ideal_ticks(schedule_doc["segments"][0])
    seg3 = _ideal_ticks(schedule_doc["segments"][2])
    for _ in range(5):
        s.tick(mm=12000)
    hold = max(seg1[-1], seg3[-1]) + 500      # longer than either's minimum safe hold
    n = hold + max(seg1[-1], seg3[-1]) + DEAD + 50
    runs = []
    press_k = None
    for k in range(n):
        fwd = k < hold
        # the hoist moves to 28 m (segment 3) right after the press and stays there
        mm = 12000 if k == 0 else 28000
        runs.append(s.tick(fwd=fwd, mm=mm))
        if k == 0:
            press_k = 0
            assert s.selected == 1
        elif s.c.state in (2, 3):               # SG_PRESSED, SG_RELEASING: latched
            assert s.selected == 1, k
    ideal = ideal_run(seg1, press_k, hold, n)
    np.testing.assert_array_equal(np.array(runs), ideal)
    assert s.selected == 3                      # switched at the standstill
    # the next maneuver runs segment 3's command
    runs = [s.tick(fwd=k < hold, mm=28000) for k in range(n)]
    first = runs.index(1)
    assert first == 0
    np.testing.assert_array_equal(np.array(runs), ideal_run(seg3, first, first + hold, n))


def test_a_stale_reading_at_the_press_runs_the_fallback(tree, schedule_doc):
    d, _ = tree
    s = Scheduled(d)
    fb = _ideal_ticks(schedule_doc["fallback"])
    s.tick(mm=12000)
    for _ in range(25):                        # the encoder stops delivering
        s.tick()
    hold = fb[-1] + 100
    n = hold + fb[-1] + 20
    runs = [s.tick(fwd=k < hold) for k in range(n)]
    np.testing.assert_array_equal(np.array(runs), ideal_run(fb, 0, hold, n))


def test_cli_renders_a_schedule_and_refuses_too_many_tables(schedule_doc, tmp_path):
    from shapegen.firmware.psoc5lp import schedule_table_capacity
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    p = tmp_path / "s.json"
    p.write_text(json.dumps(schedule_doc))
    proc = run_cli_inprocess("render", str(p), "--target", "psoc5lp", "--out", str(tmp_path / "fw"),
                             "--hoist-encoder", "SSI_Hoist", "--hoist-read", "SSI_Hoist_ReadFrame", cwd=str(repo))
    assert proc.returncode == 0, proc.stderr
    main_c = (tmp_path / "fw" / "main.c").read_text()
    assert "SSI_Hoist_GetRxBufferSize()" in main_c and "SSI_Hoist_ReadFrame()" in main_c
    big = dict(schedule_doc)
    n = schedule_table_capacity()
    # contiguous copies of one segment over the envelope: a valid schedule with n segments
    edges = np.geomspace(10, 30, n + 1)
    big["segments"] = [{**schedule_doc["segments"][0], "hoisting_length_m": [float(a), float(b)]}
                       for a, b in zip(edges[:-1], edges[1:])]
    big["segments"][0]["hoisting_length_m"][0] = 10.0
    big["segments"][-1]["hoisting_length_m"][1] = 30.0
    q = tmp_path / "big.json"
    q.write_text(json.dumps(big))
    proc = run_cli_inprocess("render", str(q), "--target", "psoc5lp", "--out", str(tmp_path / "fw2"),
                             cwd=str(repo))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and str(q) in proc.stderr and f"segment {n}" in proc.stderr
    assert not (tmp_path / "fw2").exists()


def test_build_measures_the_scheduled_tree_within_the_isr_budget(tree):
    from shapegen.firmware.build import build
    from shapegen.firmware.build.cortexm3 import have_toolchain
    if not have_toolchain():
        pytest.skip("needs arm-none-eabi-gcc")
    d, _ = tree
    result, details = build(d)
    assert result["host_ok"] and result["cortex_m3_ok"]
    sched = details["measurement"]["schedule"]
    # the table switches on every standstill tick of the scenario; the handler is unchanged
    assert result["tick_isr_worst_instructions"] <= 60
    assert sched["handler_worst"] == details["measurement"]["handler_worst"]
    # the main loop's masked section (the latency it adds to a tick) is O(1) and short
    assert 0 < sched["poll_worst"] <= 60


def test_build_refuses_a_segment_table_with_a_stale_crc(tree, tmp_path):
    import shutil
    d, m = tree
    bad = tmp_path / "fw"
    shutil.copytree(d, bad)
    h = bad / "shaper_schedule_table.h"
    crc = m["schedule"]["segments"][1]["crc"]
    text = h.read_text()
    assert f"SG_SEGMENT_2_CRC            0x{crc:04X}u" in text
    h.write_text(text.replace(f"SG_SEGMENT_2_CRC            0x{crc:04X}u",
                              f"SG_SEGMENT_2_CRC            0x{crc ^ 0x1234:04X}u"))
    proc = run_cli_inprocess("build", str(bad), cwd=str(Path(__file__).resolve().parents[1]))
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1
    assert "segment 2: SG_SEGMENT_2_CRC" in proc.stderr and f"0x{crc:04X}" in proc.stderr


def test_the_hoist_encoder_comes_from_the_config_file_and_a_bad_key_is_named_by_its_line(schedule_doc, tmp_path):
    """[hoist_psoc5lp] encoder / read_function / max_age_ms reach the rendered tree (the staleness
    limit in ticks, the encoder's calls in main.c); the command line overrides the file; a value
    outside its range is refused naming file:line: [section] key, with nothing written."""
    repo = Path(__file__).resolve().parents[1]
    p = tmp_path / "s.json"
    p.write_text(json.dumps(schedule_doc))
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[controller]\ntarget = "psoc5lp"\n[hoist_psoc5lp]\nencoder = "SSI_Hoist"\n'
                   'read_function = "SSI_Hoist_ReadFrame"\nmax_age_ms = 35.5\n')

    def render(*extra, out):
        return run_cli_inprocess("render", str(p), "--config", str(cfg), "--out", str(tmp_path / out),
                                 "--json", *extra, cwd=str(repo))
    proc = render(out="fw")
    assert proc.returncode == 0, proc.stderr
    sched = json.loads(proc.stdout)["schedule"]
    # 35.5 ms at 1 ms: a reading 36 ticks old is stale (ticks_to_cover rounds up)
    assert sched["max_age_ticks"] == 36
    assert sched["hoist_encoder"] == {"instance": "SSI_Hoist", "read": "SSI_Hoist_ReadFrame", "max_age_ms": 35.5}
    main_c = (tmp_path / "fw" / "main.c").read_text()
    assert "SSI_Hoist_GetRxBufferSize()" in main_c and "SSI_Hoist_ReadFrame()" in main_c
    assert "#define SG_SCHEDULE_MAX_AGE_TICKS 36u" in (tmp_path / "fw" / "shaper_schedule_table.h").read_text()
    # typed options win over the file
    proc = render("--hoist-max-age-ms", "5", out="fw2")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["schedule"]["max_age_ticks"] == 5
    for line, text, words in ((6, "max_age_ms = 0.0", "outside 0.001 to 60000 ms"),
                              (6, "max_age_ms = 61000", "outside 0.001 to 60000 ms"),
                              (4, 'encoder = "2Hoist"', "not a C identifier"),
                              (5, 'read_function = "bad-name"', "is not a C function name")):
        body = cfg.read_text().splitlines()
        key = text.split(" =")[0]
        body = [text if ln.startswith(key + " =") else ln for ln in body]
        bad = tmp_path / f"bad{line}.toml"
        bad.write_text("\n".join(body) + "\n")
        proc = run_cli_inprocess("render", str(p), "--config", str(bad), "--out", str(tmp_path / "no"),
                                 cwd=str(repo))
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert proc.stderr.startswith(f"shapegen render: error: {bad}:{line}: [hoist_psoc5lp] {key}: "), proc.stderr
        assert words in proc.stderr and "Traceback" not in proc.stderr
        assert not (tmp_path / "no").exists()
    # on the command line the same range names the option
    proc = run_cli_inprocess("render", str(p), "--target", "psoc5lp", "--hoist-max-age-ms", "0",
                             "--out", str(tmp_path / "no"), cwd=str(repo))
    assert proc.returncode == 2 and proc.stderr.startswith("shapegen render: error: --hoist-max-age-ms: ")
    assert not (tmp_path / "no").exists()


def test_a_library_caller_gets_the_schemas_max_age_range():
    from shapegen.errors import UserError
    with pytest.raises(UserError) as err:
        HoistEncoder(max_age_ms=1e6).validate()
    assert err.value.param == "hoist_max_age_ms" and "60000 ms" in str(err.value)


@pytest.mark.parametrize("target", ["psoc5lp", "s7-200"])
def test_an_envelope_beyond_the_hoist_register_renders_with_one_warning_line(schedule_doc, tmp_path, target):
    """The Modbus hoist_mm register is a 16-bit word: an envelope reaching 65.534 m still renders
    (the controller selects by the full reading), with one stderr line naming the first segment
    the panel cannot show; an envelope inside the register's range renders silently."""
    repo = Path(__file__).resolve().parents[1]
    long = json.loads(json.dumps(schedule_doc))
    long["segments"][-1]["hoisting_length_m"][1] = 70.0
    long["envelope"]["hoisting_length_m"][1] = 70.0
    for doc, name in ((schedule_doc, "s.json"), (long, "long.json")):
        (tmp_path / name).write_text(json.dumps(doc))
    extra = ["--hoist-mm", "0:80000"] if target == "s7-200" else []
    runs = {}
    for name in ("s.json", "long.json"):
        runs[name] = run_cli_inprocess("render", str(tmp_path / name), "--target", target,
                                       "--out", str(tmp_path / f"fw-{name}"), *extra, cwd=str(repo))
        assert runs[name].returncode == 0, runs[name].stderr
    assert "hoist_mm" not in runs["s.json"].stderr
    warn = [ln for ln in runs["long.json"].stderr.splitlines() if "hoist_mm" in ln]
    n = len(long["segments"])
    assert warn == [f"render: warning: SCHEDULE {tmp_path / 'long.json'}: the envelope reaches 70.000 m; "
                    f"from 65.534 m (segment {n}) the Modbus hoist_mm register reads 65534 (out of range), "
                    f"the segment and fallback registers stay exact"]
