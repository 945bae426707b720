"""Issue 17, the firmware and controller side: every reproduction is a regression test here.

* power loss: a commit killed at every row write (a real process exit, not a timing guess)
  always leaves the old or the new table, never the compiled-in fallback;
* no undefined behaviour: the generated firmware built with ASan + UBSan
  (-fno-sanitize-recover) boots from hostile EEPROM images (deterministic hypothesis);
* one acceptance rule: the controller accepts a table over the link and from the EEPROM
  exactly when the generator (shapegen.firmware.table.table_refusal) does;
* duplicates are whole frames; a bounded RX line with an overflow counter;
* the EEPROM file is never followed through a link, never a FIFO, never an input;
* ``shapegen build`` refuses a tree whose table would not verify;
* the host believes nothing a controller says without checking it.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import struct
from pathlib import Path

import eeprom_support as E
import numpy as np
import pytest
from bench_support import (BufferedPort, build_uart_controller, client_for, command_frame, read_frames,
                           power_cuts, reference_ticks, render, run_uart_controller, table_upload_records)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emulator.virtual_bench.controller import VirtualController
from shapegen.bench import protocol as P
from shapegen.bench.client import BenchClient, BenchError, Refused
from shapegen.crc import table_crc
from shapegen.errors import UserError
from shapegen.firmware.table import build_table, table_refusal

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]

# ---- fixtures ------------------------------------------------------------------------------

def _ticks(reference_dir, name):
    return reference_ticks(reference_dir / name)


@pytest.fixture(scope="module")
def fw(tmp_path_factory, reference_dir):
    """Firmware with Table 4 compiled in (the fallback these tests must never see)."""
    return render(reference_dir / "table_4_convolved_command.csv", tmp_path_factory.mktemp("fw") / "t4")


@pytest.fixture(scope="module")
def t4(reference_dir):
    return _ticks(reference_dir, "table_4_convolved_command.csv")


@pytest.fixture(scope="module")
def umei(reference_dir):
    return _ticks(reference_dir, "um_ei_high_0.5070hz.csv")


@pytest.fixture(scope="module")
def long_table():
    """127 toggles: a commit of 34 row writes, the image's full slot."""
    return [int(x) for x in np.cumsum([0] + [7 + (i % 5) for i in range(126)])]


@pytest.fixture(scope="module")
def driver(fw, tmp_path_factory):
    """The controller process under ASan + UBSan (skipped without the sanitizer runtime)."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    exe = build_uart_controller(fw, tmp_path_factory.mktemp("drv"), sanitize=True)
    if exe is None:
        pytest.skip("sanitizer runtime not available")
    return exe


@pytest.fixture(scope="module")
def controller(request, fw, tmp_path_factory):
    """The controller process for the power-cut tests: the sanitized one where the runtime
    exists, else plain (the power-cut guarantee is never skipped for want of libasan)."""
    try:
        return request.getfixturevalue("driver")
    except pytest.skip.Exception:
        if shutil.which("gcc") is None:
            raise
        return build_uart_controller(fw, tmp_path_factory.mktemp("plain"), sanitize=False)


def _boot(exe, eeprom):
    proc = run_uart_controller(exe, eeprom)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    count, crc, _, flags, started = map(int, proc.stdout.split())
    return count, crc, flags, started


# ---- power loss: kill at every row -------------------------------------------------------------

@pytest.mark.parametrize("history", ["one stored table", "slots alternated twice"])
def test_commit_killed_at_every_row_leaves_the_old_or_the_new_table(controller, tmp_path, t4, umei,
                                                                     long_table, history):
    """Issue 17: 16 killed commits kept the old table 0 times and fell back to the compiled-in
    table 14 times. Now, for every row N of the commit (and a torn row), the controller
    restarts with the old table until the commit's last row landed and with the new one
    after; never the compiled-in table, never 'stored table corrupt'."""
    base = tmp_path / "base.bin"
    old = umei
    prior = [t4[:5], old] if history == "slots alternated twice" else [old]
    for tbl in prior:                          # the stored history before the cut commit
        proc = run_uart_controller(controller, base, table_upload_records(tbl))
        assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-1500:]
    assert _boot(controller, base)[:2] == (len(old), table_crc(old))
    new = long_table
    rows = E.commit_rows(len(new))
    outcomes = []
    for n, torn, ee in power_cuts(controller, base, table_upload_records(new), rows, tmp_path):
        count, crc, flags, started = _boot(controller, ee)
        got = {(len(old), table_crc(old)): "old", (len(new), table_crc(new)): "new"}.get((count, crc))
        assert got is not None, f"cut after {n} rows (torn {torn}): table {count}/{crc:#06x}"
        assert started and flags & P.FLAG_TABLE_STORED and not flags & P.FLAG_STORE_CORRUPT
        # the new slot becomes current only with its last row (its header)
        assert got == ("old" if n < rows else "new"), (n, torn)
        outcomes.append(got)
    assert outcomes.count("old") == 2 * rows and outcomes.count("new") == 2


def test_a_store_refused_midway_keeps_the_stored_table_for_the_next_commit(fw, tmp_path, umei, t4):
    """A commit whose EEPROM write fails (R_STORE_FAILED) must not make the next commit
    overwrite the slot that still holds the stored table."""
    ee = tmp_path / "ee.bin"
    v = VirtualController(fw, eeprom_path=ee)
    try:
        c = client_for(v)
        c.identify()
        c.upload(umei)                             # stored: slot A
        v.eeprom_fail_after(3)
        with pytest.raises(Refused, match="could not be stored"):
            c.upload(t4)                           # slot B torn
        v.eeprom_fail_after(2)
        with pytest.raises(Refused, match="could not be stored"):
            c.upload(t4[:5])                       # slot B again, not A
        v.eeprom_fail_after(-1)
        v.reset()
        ident = client_for(v).identify()
        assert (ident.active_count, ident.active_crc) == (len(umei), table_crc(umei))
    finally:
        v.close()


# ---- UB: the EEPROM image loader under the sanitizers -----------------------------------------

def test_the_issue_signed_overflow_image_boots_the_compiled_in_table(driver, tmp_path, t4):
    """Issue 17: UBSan 'signed integer overflow' in the safe-hold computation, which ran on
    an EEPROM image before its table was checked. An image with a good CRC and instants
    beyond 2^31 now boots (no UB) into the compiled-in table, flagged corrupt."""
    ee = tmp_path / "ee.bin"
    hostile = [0, 2**31 - 1, 2**31, 2**32 - 2, 2**32 - 1]
    ee.write_bytes(E.eeprom(E.image(hostile, 7)))
    count, crc, flags, started = _boot(driver, ee)
    assert (count, crc) == (len(t4), table_crc(t4)) and started
    assert flags & P.FLAG_STORE_CORRUPT and flags & P.FLAG_TABLE_DEFAULT


increasing = st.lists(st.one_of(st.integers(1, 1000), st.integers(1, 2**31)), min_size=0, max_size=40).map(
    lambda gaps: [int(x) for x in np.cumsum([0] + gaps, dtype=np.int64) if x < 2**32])
hostile_tables = st.one_of(
    increasing,
    increasing.map(lambda t: t[: len(t) - (1 - len(t) % 2)] if t else t),        # odd counts
    st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=12),                # anything
    st.lists(st.integers(1, 400), min_size=0, max_size=64).map(                  # generator-like
        lambda g: [int(x) for x in np.cumsum([0] + g[: (len(g) // 2) * 2])]),
    st.sampled_from([[0, 1, 2**31 - 1], [0, 1, 2**30], [0, 2**30, 2**31 - 1], [0], [0, 5, 5],
                     [1, 2, 3], [0, 1, 2**32 - 1]]),
)


@st.composite
def slot_image(draw):
    kind = draw(st.sampled_from(["blank0", "blankff", "random", "image", "image", "image", "flip"]))
    if kind == "blank0":
        return b""
    if kind == "blankff":
        return b"\xff" * (E.SLOT_ROWS * E.ROW)
    if kind == "random":
        return draw(st.binary(min_size=1, max_size=E.SLOT_ROWS * E.ROW))
    ticks = draw(hostile_tables)[: E.CAPACITY + 2]
    seq = draw(st.one_of(st.integers(0, 5), st.integers(0, 2**32 - 1)))
    count = draw(st.one_of(st.none(), st.integers(0, 0xFFFF)))
    img = E.image(ticks, seq, count=count if count is not None and count <= len(ticks) else None)
    if kind == "flip" and img:
        i = draw(st.integers(0, len(img) - 1))
        img = img[:i] + bytes([img[i] ^ draw(st.integers(1, 255))]) + img[i + 1:]
    return img


@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(a=slot_image(), b=slot_image())
def test_sanitized_loader_boots_exactly_the_table_the_generator_would_accept(driver, tmp_path, t4, a, b):
    ee = tmp_path / "fuzz.bin"
    mem = E.eeprom(a, b)
    ee.write_bytes(mem)
    count, crc, flags, started = _boot(driver, ee)     # any UB or bad access: non-zero exit
    want, corrupt = E.boot_choice(mem)
    assert started
    if want is None:
        assert (count, crc) == (len(t4), table_crc(t4)) and flags & P.FLAG_TABLE_DEFAULT
    else:
        assert (count, crc) == (len(want), table_crc(want)) and flags & P.FLAG_TABLE_STORED
    assert bool(flags & P.FLAG_STORE_CORRUPT) == corrupt


# ---- one acceptance rule --------------------------------------------------------------------

@pytest.fixture(scope="module")
def vc_lib(fw):
    v = VirtualController(fw)
    v.lib.sg_table_acceptable.argtypes = [ctypes.POINTER(ctypes.c_uint32), ctypes.c_uint16]
    v.lib.sg_table_acceptable.restype = ctypes.c_bool
    yield v
    v.close()


@settings(max_examples=400, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ticks=st.one_of(hostile_tables, st.lists(st.integers(1, 3), min_size=120, max_size=135).map(
    lambda g: [int(x) for x in np.cumsum([0] + g)])))
def test_controller_acceptance_function_equals_the_generators(vc_lib, ticks):
    arr = (ctypes.c_uint32 * max(1, len(ticks)))(*ticks)
    assert bool(vc_lib.lib.sg_table_acceptable(arr, len(ticks))) == (table_refusal(ticks, E.CAPACITY) is None)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(ticks=hostile_tables.filter(lambda t: 1 <= len(t) <= E.CAPACITY + 1))
def test_controller_commits_over_the_link_exactly_what_the_generator_accepts(vc_lib, t4, ticks):
    c = client_for(vc_lib)
    c.identify()
    before = c.read_table()
    try:
        c.upload(ticks)
        accepted = True
    except Refused as exc:
        assert exc.result in (P.Result.INVALID_TABLE, P.Result.TOO_LONG), exc
        accepted = False
    assert accepted == (table_refusal(ticks, E.CAPACITY) is None), ticks
    assert c.read_table() == (ticks if accepted else before)


def test_the_issue_table_is_refused_by_render_by_the_link_and_from_the_eeprom(fw, tmp_path, t4):
    """Issue 17: [0, 1, 2^31 - 1] was accepted over the link and from the EEPROM although
    render refuses it (its last instant plus its safe hold leaves the wrap-safe range)."""
    bad = [0, 1, 2**31 - 1]
    with pytest.raises(UserError, match="2\\^31"):
        build_table(np.array(bad) * 1e-6, [1.0, -1.0, 1.0], {}, 1)
    assert "2^31" in table_refusal(bad)
    ee = tmp_path / "ee.bin"
    v = VirtualController(fw, eeprom_path=ee)
    try:
        c = client_for(v)
        c.identify()
        with pytest.raises(Refused) as exc:
            c.upload(bad)
        assert exc.value.result == P.Result.INVALID_TABLE
        assert c.table_crc()["crc"] == table_crc(t4)
    finally:
        v.close()
    ee.write_bytes(E.eeprom(E.image(bad, 1)))
    v = VirtualController(fw, eeprom_path=ee)
    try:
        ident = client_for(v).identify()
        assert ident.active_crc == table_crc(t4) and ident.flags & P.FLAG_STORE_CORRUPT
    finally:
        v.close()


# ---- duplicates are whole frames ------------------------------------------------------------

def test_a_different_frame_with_a_reused_seq_is_nakked_not_answered_from_the_cache(fw, tmp_path):
    """Issue 17: only opcode + seq were compared, so a different upload chunk with the
    previous chunk's seq was silently 'answered' with the old reply and dropped."""
    v = VirtualController(fw)
    try:
        v.receive(command_frame(5, P.Op.IDENTIFY))
        read_frames(v)
        v.receive(command_frame(6, P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(3, 0)))
        read_frames(v)
        v.receive(command_frame(7, P.Op.UPLOAD_CHUNK, P.chunk_args(0, [0])))
        (first,) = read_frames(v)
        assert struct.unpack_from("<H", first.payload, 2)[0] == 1
        v.receive(command_frame(7, P.Op.UPLOAD_CHUNK, P.chunk_args(1, [10])))    # not a retransmission
        (nak,) = read_frames(v)
        assert nak.is_nak and nak.payload[1] == P.NakReason.REUSED and nak.seq == 8
        v.receive(command_frame(7, P.Op.UPLOAD_CHUNK, P.chunk_args(0, [0])))     # a real one
        (again,) = read_frames(v)
        assert again == first
        v.receive(command_frame(8, P.Op.UPLOAD_CHUNK, P.chunk_args(1, [10])))    # renumbered
        (ok,) = read_frames(v)
        assert ok.payload[1] == P.Result.OK and struct.unpack_from("<H", ok.payload, 2)[0] == 2
    finally:
        v.close()


def test_the_client_renumbers_a_command_whose_seq_was_reused(fw):
    v = VirtualController(fw)
    try:
        c = client_for(v)
        c.identify()
        c.arm(True)
        c.seq = (c.seq - 1) & P.SEQ_MASK          # a host that lost count
        c.press("fwd")                            # must be executed, not taken for arm's duplicate
        assert c.status().flags & P.FLAG_BENCH_FWD and c.stats.naks == 1
    finally:
        v.close()


# ---- a bounded RX line ------------------------------------------------------------------------

def test_a_20_mb_burst_is_dropped_counted_and_the_link_recovers_in_milliseconds(fw):
    """Issue 17: the virtual controller buffered everything; a 20 MB burst took ~30 min to
    drain at the wire rate. Now the line holds a FIFO's worth; the rest is lost, counted
    and reported to the firmware as a UART overrun (status rx_overflows)."""
    from emulator.virtual_bench.serve import WIRE_FIFO_BYTES, Wire
    v = VirtualController(fw)
    try:
        wire = Wire(115200 / 10 * 1e-3)
        burst, piece = 20 * 2**20, b"\x11\x7e\x42" * (2**18 // 3 + 1)
        sent = 0
        while sent < burst:                        # as fast as a pty hands it over: 256 KiB/tick
            v.drop_rx(wire.arrive(piece[: min(len(piece), burst - sent)]))
            sent += min(len(piece), burst - sent)
            v.receive(wire.deliver(v.rx_room()))
            v.tick(1)
        assert len(wire.pending) <= WIRE_FIFO_BYTES and wire.dropped >= burst - 100 * WIRE_FIFO_BYTES
        assert v.rx_dropped() >= wire.dropped
        # what is left on the line drains at 11.52 bytes per 1 ms tick: milliseconds
        ticks = 0
        while wire.pending:
            v.receive(wire.deliver(v.rx_room()))
            v.tick(1)
            ticks += 1
        assert ticks <= WIRE_FIFO_BYTES / 11.52 + 2, ticks
        c = client_for(v)                          # then the link works (after one resync at most)
        c.identify()
        st_ = c.status()
        assert st_.rx_overflows >= 1 and st_.flags & P.FLAG_RX_OVERFLOW
    finally:
        v.close()


def test_a_20_mb_burst_on_the_real_pty_is_absorbed_and_status_reports_it(fw, tmp_path):
    """The same end to end: ``python -m emulator.virtual_bench.serve`` on a pty, 20 MB written as fast as
    the pty takes it, then ``shapegen bench status`` answers at once and counts overruns."""
    import time
    import tty

    from test_bench_pty import Server, bench
    srv = Server(fw, tmp_path / "ee.bin")
    try:
        fd = os.open(srv.port, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        chunk, sent = bytes(range(256)) * 256, 0
        t0 = time.monotonic()
        while sent < 20 * 2**20:
            sent += os.write(fd, chunk)
        os.close(fd)
        burst_s = time.monotonic() - t0
        st_ = bench(srv.port, "status")
        answered_s = time.monotonic() - t0 - burst_s
    finally:
        srv.stop()
    assert st_["rx_overflows"] >= 1
    # (was: the controller chewed the burst at 11.5 bytes/ms for half an hour)
    assert burst_s < 30 and answered_s < 5, (burst_s, answered_s)


# ---- the EEPROM file -------------------------------------------------------------------------

def test_eeprom_symlink_fifo_and_device_are_refused(fw, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    link = tmp_path / "bench_eeprom.bin"
    link.symlink_to(victim)
    with pytest.raises(UserError, match="symbolic link"):
        VirtualController(fw, eeprom_path=link)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="not a regular file"):
        VirtualController(fw, eeprom_path=fifo)
    with pytest.raises(UserError, match="not a regular file"):
        VirtualController(fw, eeprom_path=Path("/dev/null"))
    assert victim.read_text() == "precious\n"


def test_a_link_planted_after_start_up_is_not_followed(fw, tmp_path, umei):
    """The C stub opens the file with O_NOFOLLOW at every write: a symlink swapped in after
    the start-up check makes the commit's store fail, the victim is untouched."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious\n" * 300)
    ee = tmp_path / "ee.bin"
    v = VirtualController(fw, eeprom_path=ee)
    try:
        ee.unlink(missing_ok=True)
        ee.symlink_to(victim)
        c = client_for(v)
        c.identify()
        with pytest.raises(Refused, match="could not be stored"):
            c.upload(umei)
    finally:
        v.close()
    assert victim.read_bytes() == b"precious\n" * 300


def _serve(cli, *args, cwd=None):
    """``shapegen emulate --serve ARGS`` through the test's ``cli`` runner (in-process: these
    are refused before anything is served; the time limit stops one that would serve)."""
    return cli("emulate", "--serve", *args, cwd=cwd or ROOT, timeout=120)


def test_serve_refuses_an_eeprom_file_that_is_one_of_its_inputs(fw, tmp_path, reference_dir, cli):
    """Issue 17: ``--serve s.csv --eeprom s.csv`` overwrote the shaper file."""
    shaper = tmp_path / "s.csv"
    shutil.copyfile(reference_dir / "um_ei_high_0.5070hz.csv", shaper)
    before = shaper.read_bytes()
    proc = _serve(cli, str(shaper), "--eeprom", str(shaper))
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--eeprom" in lines[0] and "SHAPER" in lines[0], proc.stderr
    tree = tmp_path / "fw"
    shutil.copytree(fw, tree)
    proc = _serve(cli, "--firmware", str(tree), "--eeprom", str(tree / "shaper_table.h"))
    assert proc.returncode == 2 and "--firmware input" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    link = tmp_path / "ee.bin"
    link.symlink_to(shaper)
    proc = _serve(cli, str(shaper), "--eeprom", str(link))
    assert proc.returncode == 2 and "symbolic link" in proc.stderr and "Traceback" not in proc.stderr
    assert shaper.read_bytes() == before


# ---- build refuses a table that would not verify ----------------------------------------------

@pytest.mark.parametrize("define, value, message", [
    ("SG_TABLE_CRC", "0x1234u", "SG_TABLE_CRC 0x1234 is stale"),
    ("SG_MIN_SAFE_HOLD_TICKS", "100u", "SG_MIN_SAFE_HOLD_TICKS 100 is not"),
])
def test_build_fails_in_one_line_when_the_table_would_not_verify(fw, tmp_path, cli, define, value, message):
    """Issue 17: build reported a clean, measured result for a tree whose table CRC was stale
    (main.c would never start the ISR)."""
    import re
    tree = tmp_path / "fw"
    shutil.copytree(fw, tree)
    h = tree / "shaper_table.h"
    h.write_text(re.sub(rf"(#define {define}\s+)\S+", rf"\g<1>{value}", h.read_text()))
    proc = cli("build", str(tree))
    assert proc.returncode == 1 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "never start the tick interrupt" in lines[0]


# ---- the host believes nothing unchecked ------------------------------------------------------

class FakeController(BufferedPort):
    """A pyserial-like port whose controller answers each command with ``reply(op, args)``."""

    def __init__(self, reply):
        super().__init__()
        self.reply, self.dec = reply, P.FrameDecoder()

    def write(self, data):
        for f in self.dec.feed(bytes(data)):
            payload = self.reply(f.payload[0], f.payload[1:])
            if payload is not None:
                self.buf += P.encode_block((f.seq + 1) & 15, payload)
        return len(data)


def _ident(tick_us=1000, cap=128, trace_cap=264, max_block=64, count=3, name=b"fake"):
    return bytes([P.Op.IDENTIFY | 0x80, 0]) + P.IDENTIFY_REPLY.pack(
        1, 1, 0, 1, 0, tick_us, cap, trace_cap, max_block, P.FLAG_TABLE_DEFAULT, count, 0x1234) + name


_SANE = {
    P.Op.STATUS: bytes([0x82, 0]) + P.STATUS_REPLY.pack(0, 0, P.FLAG_TABLE_DEFAULT, 5, 0, 0, 0, 0, 0, 0),
    P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 0, 0, 0, 0, 0),
    P.Op.TABLE_READ: bytes([0x94, 0]) + struct.pack("<HB", 0, 0),
    P.Op.ARM: bytes([0xA0, 0, P.FLAG_ARMED]),
}


def _controller(over: dict):
    def reply(op, args):
        if op == P.Op.IDENTIFY:
            return over.get("identify", _ident())
        r = over.get(op, _SANE.get(op, bytes([op | 0x80, 0])))
        return r(args) if callable(r) else r
    return reply


@pytest.mark.parametrize("over, message", [
    ({"identify": _ident(tick_us=0)}, "tick_us 0"),
    ({"identify": _ident(trace_cap=0)}, "trace capacity 0"),
    ({"identify": _ident(max_block=200)}, "max block 200"),
    ({"identify": _ident(count=500)}, "active table of 500"),
    ({"identify": _ident()[:10]}, "bytes of data"),
    ({P.Op.STATUS: bytes([0x82, 0, 1, 2])}, "status reply"),
    ({P.Op.STATUS: bytes([0x82, 0]) + P.STATUS_REPLY.pack(9, 0, 0, 0, 0, 0, 0, 0, 0, 0)}, "state 9"),
    ({P.Op.STATUS: bytes([0x82, 0]) + P.STATUS_REPLY.pack(2, 7, 0, 0, 0, 0, 0, 0, 0, 0)}, "both direction"),
    ({P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 65535, 0, 0, 0, 3)}, "65535 edges"),
    ({P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 5, 0, 0, 0, 3),
      P.Op.TRACE_READ: bytes([0xB1, 0]) + P.TRACE_READ_HEAD.pack(1, 0, 5)}, "bytes of data"),
    ({P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 5, 0, 0, 0, 3),
      P.Op.TRACE_READ: bytes([0xB1, 0]) + P.TRACE_READ_HEAD.pack(1, 0, 9) + bytes(45)}, "9 entries"),
    ({P.Op.TABLE_READ: lambda a: bytes([0x94, 0]) + a[:2] + bytes([13]) + bytes(52)}, "capacity"),
    ({P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 2, 0, 0, 0, 3),
      P.Op.TRACE_READ: bytes([0xB1, 0]) + P.TRACE_READ_HEAD.pack(1, 0, 2) + P.TRACE_ENTRY.pack(5, 3)
      + P.TRACE_ENTRY.pack(4, 0)}, "entry 1: tick 4"),
    ({P.Op.TRACE_INFO: bytes([0xB0, 0]) + P.TRACE_INFO_REPLY.pack(1, 1, 0, 0, 0, 3),
      P.Op.TRACE_READ: bytes([0xB1, 0]) + P.TRACE_READ_HEAD.pack(1, 0, 1) + P.TRACE_ENTRY.pack(5, 7)},
     "output bits 0x07"),
    ({P.Op.ARM: bytes([0xA0, 0])}, "no flags byte"),
])
def test_the_client_refuses_nonsense_from_a_controller_in_one_line(over, message):
    """Issue 17: the host accepted tick_us 0 and a trace of 65 535 edges against a capacity
    of 264; short payloads raised struct.error tracebacks."""
    ser = FakeController(_controller(over))
    c = BenchClient("fake", serial_port=ser, timeout_s=0.02, retries=0)
    with pytest.raises(BenchError) as exc:
        c.identify()
        c.status()
        c.trace()
        c.read_table()
        c.arm(True)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_the_cli_reports_a_nonsense_controller_in_one_line_with_exit_2():
    from test_bench_pty import FakePeer, bench

    def reply(f):
        return P.encode_block(f.seq + 1, _ident(tick_us=0))
    peer = FakePeer(reply)
    try:
        proc = bench(peer.port, "--timeout", "0.05", "--retries", "1", "identify", check=False)
    finally:
        peer.close()
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "tick_us 0" in lines[0] and "Traceback" not in proc.stderr


def test_a_controller_name_cannot_put_escape_sequences_on_the_terminal():
    ser = FakeController(_controller({"identify": _ident(name=b"evil\x1b]0;pwned\x07\x1b[2J")}))
    ident = BenchClient("fake", serial_port=ser, timeout_s=0.02, retries=0).identify()
    assert ident.name.isprintable() and "\x1b" not in ident.name
