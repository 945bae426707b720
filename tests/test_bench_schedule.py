"""Whole hoist-length schedules over the bench link (issue 15, item 2; protocol 1.2).

The generated firmware of a scheduled tree (main.c's start-up, tick ISR and main-loop pass, the
core, the schedule, the bench link) runs host-built behind ctypes or a real pty. A schedule is
staged table by table and committed only when every table, the boundaries and the whole
schedule verify; the status reports the latched segment and the hoist reading the virtual
controller's encoder delivered. References are independent of the C: the segment of a length
is :func:`shapegen.firmware.schedule.segment_for_mm` over the uploaded boundaries, a maneuver's
run output is the ideal quantised command (:func:`shapegen.shaping.grid.maneuver_toggles`) of the
segment's table built from the schedule document's impulses, CRCs are ``binascii``'s.
"""

from __future__ import annotations

import binascii
import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench_support import (build_uart_controller, client_for, command_frame, ideal_run_edges, render,
                           power_cuts, run_edges, run_uart_controller, table_upload_records)
from conftest import run_cli_inprocess
from emulator.virtual_bench.controller import VirtualController
from schedule_support import assert_runs_the_fallback, psoc_schedule_tree
from shapegen.bench import protocol as P
from shapegen.bench.client import BenchClient, ScheduleRefused
from shapegen.crc import table_crc
from shapegen.firmware.build import host as hb
from shapegen.firmware.schedule import schedule_tables, segment_for_mm

pytestmark = [pytest.mark.timeout(600),
              pytest.mark.skipif(not hb.have_host_compiler(), reason="needs gcc")]

TICK_US = 1000
MAX_AGE_TICKS = 20          # HoistEncoder(max_age_ms=20) at 1 ms
SCHEDULE_CONTROLLER_C = Path(__file__).with_name("drivers") / "schedule_controller.c"


# ---- fixtures ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def docs(tmp_path_factory, hoist_schedule):
    """The compiled-in schedule (3 segments) and the one uploaded over it (2 segments), both
    designed by the library (default crane, 5 %, >= 0.2 s), and their files."""
    d = tmp_path_factory.mktemp("docs")
    out = {}
    for n in (3, 2):
        doc = hoist_schedule(n)
        path = d / f"sched{n}.json"
        path.write_text(json.dumps(doc))
        out[n] = (doc, path)
    return out


@pytest.fixture(scope="module")
def tree(docs, tmp_path_factory):
    return psoc_schedule_tree(docs[3][0], tmp_path_factory.mktemp("sched") / "fw", 20.0, tick_us=TICK_US)


@pytest.fixture(scope="module")
def plain_tree(tmp_path_factory, reference_dir):
    return render(reference_dir / "table_4_convolved_command.csv", tmp_path_factory.mktemp("p") / "fw")


def wire_tables(doc) -> list:
    """[(lo_mm, hi_mm, ticks)], fallback first, as render quantises them (the upload's data)."""
    fallback, tables, bounds = schedule_tables(doc, TICK_US, 128, 16, "test")
    return [(0, 0, list(fallback.toggle_ticks))] + \
        [(bounds[i], bounds[i + 1], list(t.toggle_ticks)) for i, t in enumerate(tables)]


def bounds_of(tables) -> list:
    return [tables[1][0]] + [hi for _lo, hi, _t in tables[1:]]


def ref_schedule_crc(tables) -> int:
    """The whole-schedule CRC from its definition (docs/protocol.md), with binascii."""
    data = bytes([len(tables)])
    for lo, hi, ticks in tables:
        data += struct.pack("<IIH", lo, hi, len(ticks)) + struct.pack(f"<{len(ticks)}I", *ticks)
    return binascii.crc_hqx(data, 0xFFFF)


@pytest.fixture
def vc(tree, tmp_path):
    c = VirtualController(tree, eeprom_path=tmp_path / "ee.bin")
    yield c
    c.close()


def session(vc):
    client = client_for(vc)
    client.identify()
    return client


def raw_upload(client, tables, *, table_crcs=None, sched_crc=None, total=None, n_tables=None,
               tables_sent=None, chunks_short=0, commit=True):
    """A schedule upload with defects on request, through the public transaction; returns the
    (result, data) of the first refused step, or of the commit."""
    crcs = table_crcs or [table_crc(t) for _lo, _hi, t in tables]
    crc = ref_schedule_crc(tables) if sched_crc is None else sched_crc
    n = len(tables) if n_tables is None else n_tables
    tot = sum(len(t) for _lo, _hi, t in tables) if total is None else total
    res = client.transact(P.Op.SCHED_BEGIN, P.SCHED_BEGIN_ARGS.pack(n, crc, tot))
    if res[0] != P.Result.OK:
        return res
    for i, (lo, hi, ticks) in enumerate(tables[:tables_sent]):
        res = client.transact(P.Op.SCHED_TABLE, P.SCHED_TABLE_ARGS.pack(i, len(ticks), crcs[i], lo, hi))
        if res[0] != P.Result.OK:
            return res
        starts = list(range(0, len(ticks), P.CHUNK_TICKS))
        if i == len(tables[:tables_sent]) - 1 and chunks_short:
            starts = starts[:-chunks_short]
        for k in starts:
            res = client.transact(P.Op.SCHED_CHUNK, P.chunk_args(k, ticks[k:k + P.CHUNK_TICKS]))
            assert res[0] == P.Result.OK, res
    return client.transact(P.Op.SCHED_COMMIT, timeout_s=3.0) if commit else res


def in_use(client) -> tuple:
    info = client.sched_info()
    ident = client.identify()
    return info["tables"], info["crc"], info["computed_crc"], info["suspended"], \
        ident.active_count, ident.active_crc


# ---- upload, verify, status ----------------------------------------------------------------

def test_upload_commits_every_table_and_status_selects_the_segment_of_each_length(vc, docs):
    client = session(vc)
    old = client.sched_info()
    assert old["source"] == "compiled-in" and old["tables"] == 4
    assert old["crc"] == old["computed_crc"] == ref_schedule_crc(wire_tables(docs[3][0]))
    new = wire_tables(docs[2][0])
    up = client.upload_schedule(new)
    assert up["crc"] == ref_schedule_crc(new) and up["committed_tables"] == 3
    info = client.sched_info()
    assert (info["tables"], info["crc"], info["computed_crc"], info["source"], info["suspended"]) == \
        (3, ref_schedule_crc(new), ref_schedule_crc(new), "eeprom", False)
    back = client.read_schedule(3)
    assert [(t["lo_mm"], t["hi_mm"], t["ticks"]) for t in back] == new
    assert all(t["crc"] == t["computed_crc"] == table_crc(t["ticks"]) for t in back)
    b = bounds_of(new)
    lengths = sorted({b[0] - 1, b[0], b[0] + 1, b[1] - 1, b[1], b[1] + 1, (b[0] + b[1]) // 2,
                      b[2] - 1, b[2], b[2] + 1, 0, 40000})
    for mm in lengths:
        vc.set_hoist(mm)
        vc.tick(2)
        s = client.status()
        assert (s.segment, s.tables, s.hoist_mm, s.hoist_flags) == \
            (segment_for_mm(b, mm), 3, mm, P.HOIST_VALID | P.HOIST_FRESH), mm
        assert client.identify().active_crc == table_crc(new[segment_for_mm(b, mm)][2])
    vc.set_hoist(15000, valid=False)                 # the encoder flags an error: fallback
    vc.tick(2)
    s = client.status()
    assert (s.segment, s.hoist_flags) == (0, P.HOIST_FRESH)
    vc.set_hoist(15000)
    vc.tick(2)
    assert client.status().segment == segment_for_mm(b, 15000) != 0
    vc.set_hoist(None)                               # the encoder stops delivering: stale
    vc.tick(MAX_AGE_TICKS + 2)
    s = client.status()
    assert (s.segment, s.hoist_flags) == (0, P.HOIST_VALID)


@pytest.fixture(scope="module")
def tree_35ms(docs, tmp_path_factory):
    """The same schedule rendered with the hoist reading's staleness limit at 35 ms."""
    return psoc_schedule_tree(docs[3][0], tmp_path_factory.mktemp("sched35") / "fw", 35.0, tick_us=TICK_US)


def _stale_after(vc, client, mm) -> int:
    """The fewest ticks without a frame after which status calls the last reading of ``mm``
    stale (each trial feeds a fresh reading first; the status request's own ticks are the same
    in every trial, so two limits differ by exactly their difference)."""
    for k in range(0, 200):
        vc.set_hoist(mm)
        vc.tick(2)
        assert client.status().hoist_flags == P.HOIST_VALID | P.HOIST_FRESH
        vc.set_hoist(None)
        vc.tick(k)
        if client.status().hoist_flags == P.HOIST_VALID:
            return k
    raise AssertionError("never stale")


def test_an_uploaded_schedule_keeps_the_compiled_in_max_age_and_sched_info_reports_it(tree_35ms, tree, docs, tmp_path):
    """The staleness limit belongs to the encoder's wiring (render --hoist-max-age-ms): a
    schedule uploaded over the bench link replaces the tables and keeps it, also once reloaded
    from the EEPROM at start-up; sched_info reports the one in force, and the controller's
    behaviour is that number (measured: the reading turns stale one tick after it)."""
    for fw, ticks in ((tree_35ms, 35), (tree, MAX_AGE_TICKS)):
        c = VirtualController(fw, eeprom_path=tmp_path / f"ee{ticks}.bin")
        try:
            client = session(c)
            assert client.sched_info()["max_age_ticks"] == ticks
            # k ticks without a frame, then the status request's own tick: k + 1 > max age
            assert _stale_after(c, client, 15000) == ticks
            new = wire_tables(docs[2][0])
            client.upload_schedule(new)
            info = client.sched_info()
            assert (info["tables"], info["source"], info["max_age_ticks"]) == (3, "eeprom", ticks)
            assert _stale_after(c, client, 15000) == ticks            # the uploaded tables, the same limit
            c.reset()                                                  # start-up: the stored schedule
            client = session(c)
            info = client.sched_info()
            assert (info["crc"], info["source"], info["max_age_ticks"]) == (ref_schedule_crc(new), "eeprom", ticks)
            assert _stale_after(c, client, 15000) == ticks
        finally:
            c.close()


def test_a_maneuver_runs_the_segment_latched_at_the_press_of_the_uploaded_schedule(vc, docs):
    new = wire_tables(docs[2][0])
    b = bounds_of(new)
    client = session(vc)
    client.upload_schedule(new)
    hold = 9000                                       # ticks, over every table's minimum safe hold
    for seg, other in ((2, 1), (1, 2)):
        mm_seg, mm_other = (b[seg - 1] + b[seg]) // 2, (b[other - 1] + b[other]) // 2
        vc.set_hoist(mm_seg)
        vc.tick(2)
        client.arm(True)
        client.press("fwd")
        vc.tick(500)
        vc.set_hoist(mm_other)                        # hoisting during the move: not switched
        vc.tick(50)
        s = client.status()
        assert (s.segment, s.hoist_mm) == (seg, mm_other)
        # the press landed on some tick during the client's transactions: release `hold` after it
        press_tick = client.trace()["press_tick"]
        vc.tick(press_tick + hold - int(vc.core().now) - 2)
        client.release()
        vc.tick(12000)
        tr = client.trace()
        assert abs(tr["hold_ticks"] - hold) <= 10
        assert run_edges(tr["edges"]) == ideal_run_edges(new[seg][2], tr["hold_ticks"]), seg
        assert client.status().segment == other       # at standstill the reading's segment
        vc.tick(300)                                  # the direction dead time


def test_verify_and_restart_find_the_committed_schedule_and_the_newest_commit_wins(vc, docs, reference_dir):
    new = wire_tables(docs[2][0])
    client = session(vc)
    client.upload_schedule(new)
    vc.set_hoist(25000)
    vc.reset()                                        # power cycle: the EEPROM file survives
    client = session(vc)
    vc.tick(3)
    assert in_use(client)[:4] == (3, ref_schedule_crc(new), ref_schedule_crc(new), False)
    assert client.sched_info()["source"] == "eeprom"
    assert client.status().segment == segment_for_mm(bounds_of(new), 25000)
    # a single table committed over it suspends the schedule, and wins after a restart too
    from shapegen.firmware.table import build_table
    from shapegen.shaping.document import load_shaper
    t, a, m = load_shaper(reference_dir / "table_4_convolved_command.csv")
    t4 = list(build_table(t, a, m, TICK_US).toggle_ticks)
    client.upload(t4)
    vc.tick(3)
    for _ in range(2):
        assert client.status().segment == P.SEGMENT_NONE and client.sched_info()["suspended"]
        assert client.identify().active_crc == table_crc(t4)
        vc.reset()
        client = session(vc)
        vc.tick(3)
    client.upload_schedule(new)                       # and a schedule over the table
    vc.reset()
    client = session(vc)
    vc.tick(3)
    assert not client.sched_info()["suspended"]
    assert client.status().segment == segment_for_mm(bounds_of(new), 25000)


# ---- refusals: nothing committed, the schedule in use stays --------------------------------

def _range(i, lo, hi):
    """Table i gets the hoisting-length range (lo(tables), hi(tables))."""
    def edit(tables):
        out = list(tables)
        out[i] = (lo(tables), hi(tables), tables[i][2])
        return out, {}
    return edit


def _ticks(i, ticks):
    def edit(tables):
        out = list(tables)
        out[i] = (tables[i][0], tables[i][1], ticks)
        return out, {}
    return edit


def _crc_of_table(i):
    def edit(tables):
        return tables, {"table_crcs": [table_crc(t) ^ (0x0101 if k == i else 0)
                                       for k, (_l, _h, t) in enumerate(tables)]}
    return edit


REFUSALS = {
    # name: (the defect, the result, the table the reply names)
    "tables missing": (lambda t: (t, {"tables_sent": 2}), P.Result.INCOMPLETE, 2),
    "chunks missing": (lambda t: (t, {"chunks_short": 1}), P.Result.INCOMPLETE, 2),
    "table CRC": (_crc_of_table(1), P.Result.CRC_MISMATCH, 1),
    "schedule CRC": (lambda t: (t, {"sched_crc": ref_schedule_crc(t) ^ 0x8001}), P.Result.CRC_MISMATCH,
                     P.SCHED_NO_TABLE),
    "unacceptable table": (_ticks(2, [0, 1, 2**31 - 1]), P.Result.INVALID_TABLE, 2),
    "even count": (_ticks(1, [0, 5]), P.Result.INVALID_TABLE, 1),
    "gap": (_range(2, lambda t: t[1][1] + 1, lambda t: t[2][1]), P.Result.BAD_BOUNDS, 2),
    "overlap": (_range(2, lambda t: t[1][1] - 1, lambda t: t[2][1]), P.Result.BAD_BOUNDS, 2),
    "empty segment": (_range(1, lambda t: t[1][0], lambda t: t[1][0]), P.Result.BAD_BOUNDS, 1),
    "fallback range": (_range(0, lambda t: 0, lambda t: 1), P.Result.BAD_BOUNDS, 0),
    "beyond the encoder": (_range(2, lambda t: t[1][1], lambda t: P.HOIST_MM_MAX + 1), P.Result.BAD_BOUNDS, 2),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_a_defective_schedule_is_refused_with_its_reason_and_nothing_is_committed(vc, docs, case):
    defect, result, table = REFUSALS[case]
    tables, kw = defect(wire_tables(docs[2][0]))
    client = session(vc)
    vc.set_hoist(12000)
    vc.tick(2)
    before = in_use(client)
    res, data = raw_upload(client, tables, **kw)
    assert res == result and data[0] == table, (case, res, data.hex())
    vc.tick(3)
    assert in_use(client) == before
    assert client.status().segment == segment_for_mm(bounds_of(wire_tables(docs[3][0])), 12000)
    vc.reset()                                          # and nothing was stored either
    client = session(vc)
    assert client.sched_info()["source"] == "compiled-in"
    client.upload_schedule(wire_tables(docs[2][0]))     # the link still works


def test_more_tables_or_instants_than_the_controller_holds_are_refused_at_the_start(vc, docs):
    client = session(vc)
    before = in_use(client)
    seg = [0, 5, 9]
    many = [(0, 0, seg)] + [(10000 + 100 * i, 10100 + 100 * i, seg) for i in range(16)]    # 17 tables
    assert raw_upload(client, many)[0] == P.Result.TOO_MANY_TABLES
    big = [(0, 0, list(range(0, 2 * 127, 2))), (10000, 20000, list(range(0, 2 * 101, 2)))]
    assert raw_upload(client, big)[0] == P.Result.POOL_FULL               # 228 > 204 instants
    # a table longer than announced (the announcement within the pool)
    res = raw_upload(client, [(0, 0, seg), (10000, 20000, seg + [20, 30])], total=6)
    assert res[0] == P.Result.POOL_FULL
    assert in_use(client) == before
    with pytest.raises(ScheduleRefused, match="more tables than the controller holds"):
        client.upload_schedule(many)


def test_a_commit_while_a_maneuver_runs_is_refused_and_the_staged_schedule_commits_at_standstill(vc, docs):
    client = session(vc)
    before = in_use(client)
    client.arm(True)
    client.press("fwd")
    vc.tick(100)
    with pytest.raises(ScheduleRefused, match="while a maneuver runs") as exc:
        client.upload_schedule(wire_tables(docs[2][0]))
    assert exc.value.result == P.Result.NOT_IDLE
    assert in_use(client)[:4] == before[:4]
    client.release()              # deferred to the fallback's minimum safe hold, then its release
    vc.tick(25000)
    assert client.status().state == P.State.IDLE
    c = client.commit_schedule()                        # the staged schedule was kept
    assert c["committed_crc"] == ref_schedule_crc(wire_tables(docs[2][0]))


def test_a_controller_without_a_schedule_refuses_schedule_commands(plain_tree, tmp_path, docs):
    vc = VirtualController(plain_tree, eeprom_path=tmp_path / "ee.bin")
    try:
        client = session(vc)
        info = client.sched_info()
        assert (info["max_tables"], info["pool"], info["tables"]) == (0, 0, 0)
        s = client.status()
        assert (s.segment, s.tables) == (P.SEGMENT_NONE, 0)
        with pytest.raises(ScheduleRefused, match="no hoist-length schedule"):
            client.upload_schedule(wire_tables(docs[2][0]))
        for op in (P.Op.SCHED_TABLE, P.Op.SCHED_CHUNK, P.Op.SCHED_COMMIT, P.Op.SCHED_READ):
            assert client.transact(op, b"\x00" * 3)[0] == P.Result.NO_SCHEDULE
    finally:
        vc.close()


# ---- power loss during a schedule commit ---------------------------------------------------



@pytest.fixture(scope="module")
def controller(tree, tmp_path_factory):
    """The sanitized controller process where the runtime links, else the plain one (the
    power-cut guarantee is never skipped for want of libasan)."""
    exe = build_uart_controller(tree, tmp_path_factory.mktemp("asan"), True, SCHEDULE_CONTROLLER_C)
    return exe or build_uart_controller(tree, tmp_path_factory.mktemp("plain"), False, SCHEDULE_CONTROLLER_C)


def schedule_stream(tables, seq0: int = 0, commit: bool = True) -> list:
    """identify, sched_begin, per table sched_table + chunks, sched_commit: records of one
    schedule commit (identify opens the session at seq0)."""
    recs = [(command_frame(seq0, P.Op.IDENTIFY), 2)]
    seq = seq0 + 1
    recs.append((command_frame(seq & 15, P.Op.SCHED_BEGIN, P.SCHED_BEGIN_ARGS.pack(
        len(tables), ref_schedule_crc(tables), sum(len(t) for _l, _h, t in tables))), 2))
    seq += 1
    for i, (lo, hi, ticks) in enumerate(tables):
        recs.append((command_frame(seq & 15, P.Op.SCHED_TABLE,
                                   P.SCHED_TABLE_ARGS.pack(i, len(ticks), table_crc(ticks), lo, hi)), 2))
        seq += 1
        for k in range(0, len(ticks), P.CHUNK_TICKS):
            recs.append((command_frame(seq & 15, P.Op.SCHED_CHUNK, P.chunk_args(k, ticks[k:k + P.CHUNK_TICKS])), 2))
            seq += 1
    if commit:
        recs.append((command_frame(seq & 15, P.Op.SCHED_COMMIT), 5))
    return recs


def boot(exe, eeprom) -> dict:
    proc = run_uart_controller(exe, eeprom)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    f = list(map(int, proc.stdout.split()))
    return {"table": (f[0], f[1]), "flags": f[2], "started": bool(f[3]), "suspended": bool(f[4]),
            "schedule": f[5:]}


def big_schedule() -> list:
    """4 tables of 41 toggles (164 instants): a 718-byte image, 46 row writes, past the 33
    rows a table image uses (the slot's extension rows are written and cut too)."""
    def table(step):
        return [int(x) for x in np.cumsum([0] + [step + (i % 5) for i in range(40)])]
    return [(0, 0, table(11)), (10000, 17000, table(5)), (17000, 23000, table(7)), (23000, 30000, table(9))]


def image_rows(tables) -> int:
    """Row writes of one schedule commit: the header row zeroed, every row of the image (12-byte
    head, 12 bytes per table, the instants, the image CRC), the header row again."""
    total = 12 + 12 * len(tables) + 4 * sum(len(t) for _l, _h, t in tables) + 2
    return 1 + -(-total // 16)


@pytest.mark.parametrize("history", ["a stored schedule", "a table, then a schedule", "a schedule, then a table"])
def test_a_schedule_commit_killed_at_every_row_leaves_the_old_or_the_new_one(controller, tmp_path, docs,
                                                                             reference_dir, history):
    """For every row N of the commit (whole and torn), a restart finds what was stored before
    until the commit's last row landed, and the new schedule after it; never the compiled-in
    fallback, never 'stored table corrupt'. The cut history covers both slot directions and
    an old image of either kind."""
    from shapegen.firmware.table import build_table
    from shapegen.shaping.document import load_shaper
    t, a, m = load_shaper(reference_dir / "table_4_convolved_command.csv")
    t4 = list(build_table(t, a, m, TICK_US).toggle_ticks)
    mid = wire_tables(docs[2][0])
    base = tmp_path / "base.bin"
    steps = {"a stored schedule": [schedule_stream(mid)],
             "a table, then a schedule": [table_upload_records(t4), schedule_stream(mid)],
             "a schedule, then a table": [schedule_stream(mid), table_upload_records(t4)]}[history]
    for recs in steps:
        proc = run_uart_controller(controller, base, recs)
        assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-1500:]
    old = boot(controller, base)
    if history == "a schedule, then a table":
        assert old["table"] == (len(t4), table_crc(t4)) and old["suspended"]
    else:
        assert old["schedule"] == [table_crc(x) for _l, _h, x in mid] and not old["suspended"]
    new = big_schedule()
    want_new = [table_crc(x) for _l, _h, x in new]
    rows = image_rows(new)
    assert rows == 46
    outcomes = []
    for n, torn, ee in power_cuts(controller, base, schedule_stream(new), rows, tmp_path):
        got = boot(controller, ee)
        assert got["started"] and got["flags"] & P.FLAG_TABLE_STORED
        assert not got["flags"] & (P.FLAG_STORE_CORRUPT | P.FLAG_TABLE_DEFAULT), (n, torn, got)
        if got["schedule"] == want_new and not got["suspended"]:
            outcomes.append("new")
        else:
            assert (got["schedule"], got["table"], got["suspended"]) == \
                (old["schedule"], old["table"], old["suspended"]), (n, torn, got)
            outcomes.append("old")
        assert outcomes[-1] == ("old" if n < rows else "new"), (n, torn)
    assert outcomes.count("old") == 2 * rows and outcomes.count("new") == 2
    ee.unlink()


# ---- hostile EEPROM images: the loader adopts what the upload rules accept -----------------

def _mutated(name: str):
    """big_schedule() with one defect (image CRC recomputed, so only the content rules judge
    it), as (tables, schedule_image keyword arguments)."""
    t = big_schedule()
    kw = {}
    if name == "gap":
        t[2] = (t[2][0] + 1, t[2][1], t[2][2])
    elif name == "overlap":
        t[2] = (t[2][0] - 1, t[2][1], t[2][2])
    elif name == "fallback range":
        t[0] = (0, 5, t[0][2])
    elif name == "reversed":
        t[3] = (t[3][0], t[3][0], t[3][2])
    elif name == "table crc":
        kw["table_crcs"] = [table_crc(x) ^ (1 if i == 1 else 0) for i, (_l, _h, x) in enumerate(t)]
    elif name == "unacceptable table":
        t[3] = (t[3][0], t[3][1], [0, 1, 2**31 - 1])
    elif name == "even count":
        t[1] = (t[1][0], t[1][1], t[1][2][:-1])
    elif name == "schedule crc":
        kw["sched_crc"] = P.schedule_crc(t) ^ 1
    elif name == "one table":
        t, kw["n"] = t[:1], 1
    elif name == "pool":
        t = [(0, 0, list(range(0, 254, 2))), (10000, 20000, list(range(0, 202, 2)))]   # 228 > 204
    return t, kw


MUTATIONS = ["none", "gap", "overlap", "fallback range", "reversed", "table crc", "unacceptable table",
             "even count", "schedule crc", "one table", "pool", "flip"]


@settings(max_examples=36, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(MUTATIONS), seq_b=st.sampled_from([2, 1, 0x80000001, 7]),
       flip=st.integers(0, 717), a_valid=st.booleans())
def test_the_loader_adopts_exactly_the_schedule_the_upload_rules_accept(controller, tmp_path_factory, docs,
                                                                         name, seq_b, flip, a_valid):
    """Slot A: a valid schedule (seq 1) or garbage; slot B: a schedule image with one defect
    and a good image CRC (or a flipped byte), newer, older or equal. Start-up must adopt what
    the Python model of the upload rules (tests/eeprom_support.py) picks: B if it is valid and
    newer, else A if valid, else the compiled-in schedule with "stored table corrupt"."""
    import eeprom_support as E
    a_tables = wire_tables(docs[2][0])
    img_a = E.schedule_image(a_tables, 1) if a_valid else b"SGS1" + bytes(range(60))
    tables, kw = _mutated("none" if name == "flip" else name)
    img_b = bytearray(E.schedule_image(tables, seq_b, **kw))
    if name == "flip":
        img_b[flip % len(img_b)] ^= 0x20
    mem = E.sched_eeprom(img_a, bytes(img_b))
    a, b = E.sched_slot(mem, 0), E.sched_slot(mem, 1)
    if a is not None and b is not None:
        pick = b if 1 <= ((b[2] - a[2]) & 0xFFFFFFFF) < 2**31 else a
    else:
        pick = a or b
    ee = tmp_path_factory.mktemp("ld") / "ee.bin"
    ee.write_bytes(mem)
    got = boot(controller, ee)
    assert got["started"]
    if pick is None:
        assert got["schedule"] == [table_crc(x) for _l, _h, x in wire_tables(docs[3][0])]
        assert got["flags"] & P.FLAG_STORE_CORRUPT
    else:
        assert got["schedule"] == [table_crc(x) for _l, _h, x in pick[1]], (name, seq_b, a_valid)
        assert not got["flags"] & P.FLAG_STORE_CORRUPT and got["flags"] & P.FLAG_TABLE_STORED


# ---- hostile schedule frames (sanitizer build when available) ------------------------------

def _sched_frame(seq, op, args):
    return P.encode_command(seq, op, args)


frames = st.one_of(
    st.binary(min_size=1, max_size=200),                                       # garbage
    st.builds(_sched_frame, st.integers(0, 15),
              st.sampled_from([P.Op.SCHED_INFO, P.Op.SCHED_BEGIN, P.Op.SCHED_TABLE, P.Op.SCHED_CHUNK,
                               P.Op.SCHED_COMMIT, P.Op.SCHED_READ, 0x42, 0x47]),
              st.binary(max_size=P.MAX_PAYLOAD - 1)),                          # any args
    st.builds(lambda s, n, c, t: _sched_frame(s, P.Op.SCHED_BEGIN, P.SCHED_BEGIN_ARGS.pack(n, c, t)),
              st.integers(0, 15), st.integers(0, 255), st.integers(0, 65535), st.integers(0, 65535)),
    st.builds(lambda s, i, n, c, lo, hi: _sched_frame(s, P.Op.SCHED_TABLE, P.SCHED_TABLE_ARGS.pack(i, n, c, lo, hi)),
              st.integers(0, 15), st.integers(0, 255), st.integers(0, 65535), st.integers(0, 65535),
              st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)),
    st.builds(lambda s, i, k: _sched_frame(s, P.Op.SCHED_CHUNK, struct.pack("<H", i) + bytes(4 * k)),
              st.integers(0, 15), st.integers(0, 65535), st.integers(0, 14)),   # chunks anywhere
    st.builds(lambda s, t, i: _sched_frame(s, P.Op.SCHED_READ, P.SCHED_READ_ARGS.pack(t, i)),
              st.integers(0, 15), st.integers(0, 255), st.integers(0, 65535)),  # reads anywhere
    st.builds(lambda s: _sched_frame(s, P.Op.SCHED_COMMIT, b""), st.integers(0, 15)),
)


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(items=st.lists(st.tuples(frames, st.integers(0, 10)), min_size=1, max_size=40),
       cut=st.integers(1, 30))
def test_hostile_schedule_frames_never_change_the_schedule_and_the_link_recovers(controller, tmp_path_factory,
                                                                                 docs, items, cut):
    """A valid upload cut after `cut` records, then any stream of schedule frames (random
    arguments, sequence numbers, lengths; garbage): the process never faults (ASan/UBSan
    abort it when built with them), the compiled-in schedule stays in use, and a complete
    upload afterwards commits."""
    ee = tmp_path_factory.mktemp("fz") / "ee.bin"
    compiled = [table_crc(x) for _l, _h, x in wire_tables(docs[3][0])]
    new = wire_tables(docs[2][0])
    staging = schedule_stream(new, commit=False)
    prefix = staging[:min(cut, len(staging) - 1)]       # never the whole staging: a commit may follow
    proc = run_uart_controller(controller, ee, prefix + list(items))
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    assert list(map(int, proc.stdout.split()))[5:] == compiled
    proc = run_uart_controller(controller, ee, prefix + list(items) + schedule_stream(new, seq0=3))
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    assert list(map(int, proc.stdout.split()))[5:] == [table_crc(x) for _l, _h, x in new]


# ---- the scheduled tree builds strictly for the target; C and Python agree ------------------

@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_the_scheduled_bench_link_builds_strictly_for_cortex_m3(tree, tmp_path):
    from test_bench_build import FLAGS, TARGET_PROJECT_H
    (tmp_path / "project.h").write_text(TARGET_PROJECT_H)
    from test_bench_build import BENCH_SOURCES
    assert {p.name for p in tree.glob("bench_*.c")} == BENCH_SOURCES | {"bench_schedule.c"}
    for src in (*sorted(BENCH_SOURCES), "bench_schedule.c", "shaper_schedule.c"):
        proc = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m3", "-mthumb", "-Os", *FLAGS,
                               f"-I{tmp_path}", f"-I{tree}", "-c", str(tree / src), "-o",
                               str(tmp_path / "x.o")], capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr


@pytest.mark.skipif(shutil.which("cppcheck") is None, reason="cppcheck not installed")
def test_the_scheduled_bench_link_is_cppcheck_clean(tree):
    proc = subprocess.run(["cppcheck", "--quiet", "--error-exitcode=1", "--std=c99",
                           "--enable=warning,style,performance,portability", "--inline-suppr",
                           f"-I{tree}", f"-I{tree / 'host'}", *(str(p) for p in sorted(tree.glob("bench_*.c"))),
                           str(tree / "shaper_schedule.c")], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


def test_c_and_python_agree_on_the_schedule_layouts(tree):
    import re
    c = (tree / "bench_internal.h").read_text()
    h = (tree / "bench_link.h").read_text()
    assert int(re.search(r"#define SCHED_READ_CHUNK (\d+)u", c)[1]) == P.SCHED_READ_CHUNK
    assert int(re.search(r"#define SCHED_NO_TABLE (0x[0-9A-F]+)u", c)[1], 16) == P.SCHED_NO_TABLE
    assert "#define BENCH_SCHED_SLOT_ROWS 64u" in h
    assert P.schedule_crc([(0, 0, [0, 3, 5]), (1, 2, [0, 7, 9])]) == \
        ref_schedule_crc([(0, 0, [0, 3, 5]), (1, 2, [0, 7, 9])])


# ---- the command line, end to end over a real pty ------------------------------------------

def _hand_made(doc, n_segments: int) -> dict:
    """``doc`` re-split into n equal segments, each with the fallback's command (a valid UM
    command that covers any segment): a schedule of n + 1 tables of the fallback's size."""
    lo, hi = doc["envelope"]["hoisting_length_m"]
    edges = np.linspace(lo, hi, n_segments + 1)
    seg = {k: v for k, v in doc["fallback"].items()}
    out = dict(doc)
    out["segments"] = [dict(seg, hoisting_length_m=[float(edges[i]), float(edges[i + 1])])
                       for i in range(n_segments)]
    return out


def test_the_cli_uploads_verifies_and_reports_the_segment_and_refuses_in_one_line(tree, plain_tree, docs,
                                                                                  tmp_path):
    from test_bench_pty import Server, bench
    import sys
    doc2, path2 = docs[2]
    path3 = docs[3][1]
    b2 = bounds_of(wire_tables(doc2))
    ee = tmp_path / "ee.bin"
    argv = [sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(tree),
            "--eeprom", str(ee), "--length"]
    srv = Server(None, None, argv=argv + ["12"])
    try:
        ident = bench(srv.port, "identify")["schedule"]
        assert (ident["max_tables"], ident["pool"], ident["segments"], ident["source"]) == (16, 204, 3, "compiled-in")
        assert ident["crc"] == ref_schedule_crc(wire_tables(docs[3][0]))
        assert (ident["max_age_ticks"], ident["hoist_max_age_s"]) == (MAX_AGE_TICKS, MAX_AGE_TICKS * 1e-3)
        up = bench(srv.port, "upload", str(path2))
        assert up["schedule"] and up["verified"] and (up["tables"], up["segments"]) == (3, 2)
        assert up["max_age_ticks"] == MAX_AGE_TICKS            # the compiled-in limit stays in force
        assert up["crc"] == ref_schedule_crc(wire_tables(doc2)) and up["schedule_source"] == "eeprom"
        assert [r["hoisting_length_m"] for r in up["segment_tables"]] == \
            [None] + [[b2[i] / 1000, b2[i + 1] / 1000] for i in range(2)]
        st = bench(srv.port, "status")
        assert (st["segment"], st["hoisting_length_m"]) == (segment_for_mm(b2, 12000), 12.0)
        assert st["schedule"]["segments"] == 2 and not st["schedule"]["fallback_in_use"]
        assert st["schedule"]["max_age_ticks"] == MAX_AGE_TICKS
        ver = bench(srv.port, "verify", str(path2))
        assert ver["ok"] and ver["schedule"]["max_age_ticks"] == MAX_AGE_TICKS
        plain = bench(srv.port, "verify")
        assert plain["ok"] and plain["schedule"]["crc"] == up["crc"]
        assert plain["schedule"]["hoist_max_age_s"] == MAX_AGE_TICKS * 1e-3
        for action in ("status", "verify", "identify"):       # the text says it too
            text = run_cli_inprocess("bench", "--port", srv.port, action)
            assert text.returncode == 0, text.stderr
            assert f"hoist reading max age {MAX_AGE_TICKS} ticks (20.000 ms, compiled in)" in text.stdout, action
        r = bench(srv.port, "verify", str(path3), check=False)
        assert r.returncode == 2 and "is not SCHEDULE" in r.stderr and r.stderr.count("\n") == 1
        # bad files: exit 2, one line naming the file and the segment, nothing sent
        gap = json.loads(path2.read_text())
        gap["segments"][1]["hoisting_length_m"][0] += 0.5
        many = _hand_made(doc2, 16)                  # 17 tables, the controller holds 16
        pool = _hand_made(doc2, 15)                  # 16 tables of 15 toggles: 240 > 204
        for name, d, words in (("gap", gap, "segment 2: gap"), ("many", many, "segment 16"),
                               ("pool", pool, "schedule memory")):
            f = tmp_path / f"{name}.json"
            f.write_text(json.dumps(d))
            r = bench(srv.port, "upload", str(f), check=False)
            assert r.returncode == 2 and str(f) in r.stderr and words in r.stderr, (name, r.stderr)
            assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
        # the controller refuses (a maneuver runs): exit 1, one line, the old schedule stays
        bench(srv.port, "arm")
        bench(srv.port, "press")
        r = bench(srv.port, "upload", str(path3), check=False)
        assert r.returncode == 1 and "refused while a maneuver runs" in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1 and r.stdout == ""
        bench(srv.port, "release")
        assert bench(srv.port, "verify", str(path2))["ok"]
    finally:
        srv.stop()
    srv = Server(None, None, argv=argv + ["25"])     # a restart: the stored schedule, a new length
    try:
        st = bench(srv.port, "status")
        assert (st["segment"], st["hoisting_length_m"], st["table_source"]) == \
            (segment_for_mm(b2, 25000), 25.0, "eeprom")
    finally:
        srv.stop()
    for fault, reason in (("invalid", "invalid reading"), ("stale", "stale reading")):
        srv = Server(None, None, argv=argv + ["25", "--hoist-fault", fault])
        try:
            assert_runs_the_fallback(bench(srv.port, "status"), reason)
        finally:
            srv.stop()
    srv = Server(None, None, argv=[*argv[:6], str(plain_tree), "--eeprom", str(tmp_path / "p.bin")])
    try:
        r = bench(srv.port, "upload", str(path2), check=False)
        assert r.returncode == 1 and "no hoist-length schedule" in r.stderr and r.stderr.count("\n") == 1
        st = bench(srv.port, "status")
        assert st["segment"] is None and st["schedule"] is None
        assert bench(srv.port, "identify")["schedule"] is None
    finally:
        srv.stop()


# ---- older and nonsensical controllers ------------------------------------------------------

def _ident_12(minor=2):
    return bytes([P.Op.IDENTIFY | 0x80, 0]) + P.IDENTIFY_REPLY.pack(
        1, minor, 0, 1, 0, 1000, 128, 264, 64, P.FLAG_TABLE_DEFAULT, 3, 0x1234) + b"fake"


def _fake(over: dict):
    from test_security_firmware import FakeController

    def reply(op, args):
        if op == P.Op.IDENTIFY:
            return over.get("identify", _ident_12())
        r = over.get(op, bytes([op | 0x80, 0]))
        return r(args) if callable(r) else r
    return BenchClient("fake", serial_port=FakeController(reply), timeout_s=0.02, retries=0)


def test_a_1_1_controller_is_told_apart_and_its_short_status_still_reads(docs):
    status = bytes([0x82, 0]) + P.STATUS_REPLY.pack(0, 0, P.FLAG_TABLE_DEFAULT, 5, 0, 0, 0, 0, 0, 0)
    c = _fake({"identify": _ident_12(minor=1), P.Op.STATUS: status})
    c.identify()
    s = c.status()
    assert (s.segment, s.tables, s.hoist_mm) == (None, None, None)
    with pytest.raises(ScheduleRefused, match=r"speaks bench protocol 1\.1, which has no schedule upload"):
        c.upload_schedule(wire_tables(docs[2][0]))


_INFO_OK = bytes([0xC0, 0]) + P.SCHED_INFO_REPLY.pack(16, 204, 3, 0x1111, 0x1111, 1, 0, 20)


@pytest.mark.parametrize("over, call, message", [
    ({P.Op.SCHED_INFO: bytes([0xC0, 0]) + P.SCHED_INFO_REPLY.pack(4, 204, 9, 0, 0, 0, 0, 20)}, "info",
     "9 tables of at most 4"),
    ({P.Op.SCHED_INFO: bytes([0xC0, 0]) + P.SCHED_INFO_REPLY.pack(16, 204, 3, 0, 0, 7, 0, 20)}, "info", "source 7"),
    ({P.Op.SCHED_INFO: bytes([0xC0, 0, 16])}, "info", "bytes of data"),
    ({P.Op.SCHED_READ: lambda a: bytes([0xC6, 0]) + P.SCHED_READ_HEAD.pack(a[0], 0, 0, 20, 0, 0, 0, 0, 9)
      + bytes(32)}, "read", "9 of 20"),
    ({P.Op.SCHED_READ: lambda a: bytes([0xC6, 0]) + P.SCHED_READ_HEAD.pack(a[0], 0, 0, 500, 0, 0, 0, 0, 1)
      + bytes(4)}, "read", "of 500"),
    ({P.Op.SCHED_READ: lambda a: bytes([0xC6, 0]) + P.SCHED_READ_HEAD.pack(a[0], 0, 0, 5, 0, 0, 0, 0, 0)},
     "read", "0 instants of 5"),
    ({P.Op.STATUS: bytes([0x82, 0]) + P.STATUS_REPLY.pack(0, 0, 0, 5, 0, 0, 0, 0, 0, 0)
      + P.STATUS_SCHED.pack(7, 4, 0, 0)}, "status", "segment 7 of 4"),
    ({P.Op.SCHED_BEGIN: bytes([0xC1, 0, 16, 204, 0]), P.Op.SCHED_TABLE: bytes([0xC3, 0, 99, 0])}, "upload",
     "99 instants staged"),
])
def test_the_client_refuses_nonsense_schedule_replies_in_one_line(docs, over, call, message):
    from shapegen.bench.client import BenchError
    c = _fake(over)
    c.identify()
    with pytest.raises(BenchError) as exc:
        if call == "info":
            c.sched_info()
        elif call == "read":
            c.read_schedule(2)
        elif call == "status":
            c.status()
        else:
            c.upload_schedule(wire_tables(docs[2][0]))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_the_cli_says_a_1_1_controller_cannot_take_a_schedule_with_exit_1(docs):
    from test_bench_pty import FakePeer, bench

    def reply(f):
        return P.encode_block(f.seq + 1, _ident_12(minor=1)) if f.payload[:1] == bytes([P.Op.IDENTIFY]) else None
    peer = FakePeer(reply)
    try:
        r = bench(peer.port, "--timeout", "0.05", "--retries", "1", "upload", str(docs[2][1]), check=False)
    finally:
        peer.close()
    assert r.returncode == 1 and r.stdout == "" and "no schedule upload" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
