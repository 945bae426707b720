"""The generated controller side of the bench link (bench_link.c + main.c + core, host build,
driven through ctypes): commands, sequence logic, refusals, persistence, and hypothesis byte
streams thrown at the parser."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench_support import (client_for, command_frame, ideal_run_edges, read_frames, reference_ticks,
                           render, run_edges)
from emulator.virtual_bench.controller import VirtualController
from shapegen.bench import protocol as P
from shapegen.bench.client import Refused
from shapegen.crc import table_crc
from shapegen.shaping.grid import min_safe_hold

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def fw(tmp_path_factory, reference_dir):
    """Firmware with Table 4 compiled in (the 'old' table of these tests)."""
    return render(reference_dir / "table_4_convolved_command.csv", tmp_path_factory.mktemp("fw") / "t4")


@pytest.fixture(scope="module")
def t4_ticks(reference_dir):
    return reference_ticks(reference_dir / "table_4_convolved_command.csv")


@pytest.fixture(scope="module")
def umei_ticks(reference_dir):
    return reference_ticks(reference_dir / "um_ei_high_0.5070hz.csv")


@pytest.fixture
def vc(fw, tmp_path):
    v = VirtualController(fw, eeprom_path=tmp_path / "eeprom.bin")
    yield v
    v.close()


def test_identify_reports_the_compiled_in_table(vc, t4_ticks):
    ident = client_for(vc).identify()
    assert ident.protocol == (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR)
    assert ident.tick_us == 1000 and ident.table_capacity == 128
    assert ident.active_count == len(t4_ticks) and ident.active_crc == table_crc(t4_ticks)
    assert ident.flags & P.FLAG_TABLE_DEFAULT and not ident.flags & P.FLAG_STORE_CORRUPT
    # the firmware version is the shapegen release that rendered the tree
    import shapegen
    assert ident.firmware == tuple(int(x) for x in shapegen.__version__.split(".")[:3])
    assert shapegen.__version__ in ident.name


def test_full_maneuver_trace_equals_ideal_quantised_command(vc, umei_ticks):
    c = client_for(vc)
    c.identify()
    up = c.upload(umei_ticks)
    assert up["active_crc"] == table_crc(umei_ticks)
    # The controller computes the minimum safe hold itself; shapegen.shaping.grid is the reference.
    assert up["min_safe_hold_ticks"] == min_safe_hold(umei_ticks)
    assert c.read_table() == umei_ticks
    c.arm(True)
    c.press("fwd")
    vc.tick(2500)
    c.release()
    vc.tick(2500)
    tr = c.trace()
    hold = tr["hold_ticks"]
    assert 2500 <= hold <= 2520
    assert run_edges(tr["edges"]) == ideal_run_edges(umei_ticks, hold)
    # direction relay: closed at the press tick, open after the last release toggle
    assert tr["edges"][0] == (0, P.OUT_RUN | P.OUT_DIR_FWD)
    assert tr["edges"][-1] == (hold + umei_ticks[-1], 0)
    st_ = c.status()
    assert st_.state in (P.State.IDLE, P.State.DEAD_TIME)
    # learned time (paper sec. 4.3): the one completed maneuver's hold
    assert st_.maneuvers_learned == 1 and st_.learned_hold_ticks == hold == st_.last_hold_ticks
    # remaining time to release during the next press counts down from the learned hold
    c.press("fwd")
    vc.tick(1000)
    s2 = c.status()
    held = s2.now_ticks - (c.trace()["press_tick"])
    assert s2.remaining_ticks == hold - held


def test_early_release_is_deferred_to_the_safe_hold(vc, umei_ticks):
    c = client_for(vc)
    c.identify()
    c.upload(umei_ticks)
    c.arm(True)
    c.press("rev")
    vc.tick(50)
    c.release()
    vc.tick(4000)
    tr = c.trace()
    assert tr["hold_ticks"] == min_safe_hold(umei_ticks)
    assert run_edges(tr["edges"]) == ideal_run_edges(umei_ticks, tr["hold_ticks"])
    assert all(not (b & P.OUT_DIR_FWD) for _, b in tr["edges"])


def test_abort_mid_sequence_turns_the_output_off_on_the_next_tick(vc):
    c = client_for(vc)
    c.identify()
    c.arm(True)
    c.press("fwd")
    vc.tick(200)                                  # inside Table 4's press transition
    assert vc.outputs()["dir_fwd"] == 1
    c.abort()
    assert vc.outputs() == {"run": 0, "dir_fwd": 0, "dir_rev": 0}
    tr = c.trace()
    last_tick, last_bits = tr["edges"][-1]
    assert last_bits == 0 and last_tick <= 200 + 3    # within the ticks the abort took to arrive
    vc.tick(3000)
    assert run_edges(c.trace()["edges"])[-1][1] == 0   # nothing switched back on
    st_ = c.status()
    assert st_.outputs == 0 and st_.maneuvers_learned == 0   # an aborted maneuver teaches nothing
    with pytest.raises(Refused, match="not armed"):          # abort disarms
        c.press("fwd")


def test_bench_press_combines_with_the_physical_joystick(vc):
    c = client_for(vc)
    c.identify()
    with pytest.raises(Refused, match="not armed"):
        c.press("fwd")
    c.arm(True)
    vc.set_inputs(joy_rev=1)
    with pytest.raises(Refused, match="joystick is deflected"):
        c.press("fwd")
    vc.set_inputs(joy_rev=0)
    c.press("fwd")
    assert c.status().flags & P.FLAG_BENCH_FWD
    vc.set_inputs(safety=0)                       # E-stop wins over the bench press
    vc.tick(2)
    assert vc.outputs() == {"run": 0, "dir_fwd": 0, "dir_rev": 0}
    vc.set_inputs(safety=1)
    vc.tick(50)                                   # the held bench press keeps the lockout
    assert vc.outputs()["run"] == 0 and c.status().state == P.State.LOCKOUT
    with pytest.raises(Refused, match="locked out"):
        c.press("fwd")
    c.release()                                   # neutral: the lockout ends
    vc.tick(2)
    assert c.status().state in (P.State.DEAD_TIME, P.State.IDLE)


def test_commit_while_a_maneuver_runs_is_refused_and_the_staged_table_kept(vc, t4_ticks, umei_ticks):
    c = client_for(vc)
    c.identify()
    c.arm(True)
    c.press("fwd")
    vc.tick(100)
    c.upload(umei_ticks, commit=False)
    with pytest.raises(Refused, match="maneuver runs") as exc:
        c.commit()
    assert exc.value.result == P.Result.NOT_IDLE
    assert c.table_crc()["crc"] == table_crc(t4_ticks)
    c.release()
    vc.tick(8000 + 8000)
    assert c.status().state != P.State.PRESSED
    assert c.commit()["active_crc"] == table_crc(umei_ticks)    # staged data survived the refusal


def test_upload_cut_off_half_way_leaves_the_old_table_active(vc, t4_ticks, umei_ticks):
    c = client_for(vc)
    c.identify()
    new = list(range(0, 30 * 7, 7))[:29]
    c.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(len(new), table_crc(new)))
    c.command(P.Op.UPLOAD_CHUNK, P.chunk_args(0, new[:13]))
    # the host dies here; a new session starts
    c2 = client_for(vc)
    ident = c2.identify()
    assert ident.active_crc == table_crc(t4_ticks)
    with pytest.raises(Refused, match="before the whole table"):
        c2.commit()
    assert c2.table_crc()["computed_crc"] == table_crc(t4_ticks)


def test_commit_verifies_crc_and_shape(vc, t4_ticks):
    c = client_for(vc)
    c.identify()
    good = [0, 10, 25]
    c.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(3, table_crc(good) ^ 0x0001))
    c.command(P.Op.UPLOAD_CHUNK, P.chunk_args(0, good))
    with pytest.raises(Refused, match="does not match its CRC"):
        c.commit()
    bad = [0, 30, 25]                              # not increasing, CRC right
    c.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(3, table_crc(bad)))
    c.command(P.Op.UPLOAD_CHUNK, P.chunk_args(0, bad))
    with pytest.raises(Refused, match="not a valid toggle table"):
        c.commit()
    with pytest.raises(Refused, match="capacity"):
        c.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(129, 0))
    assert c.table_crc()["crc"] == table_crc(t4_ticks)


def test_zero_and_sync_bytes_inside_payloads_are_data(vc):
    """0x00 must not read as "nothing received" (ReadRxData, not GetChar), 0x7E inside a
    block is data (the length delimits it)."""
    # (the last instant plus the minimum safe hold stays below 2^31, as the generator requires)
    ticks = [0, 0x7E, 0x7E00, 0x7E7E7E, 0x3E00007E]
    c = client_for(vc)
    c.identify()
    c.upload(ticks)
    assert c.read_table() == ticks


@settings(max_examples=40, deadline=None)
@given(ticks=st.lists(st.integers(1, 400), min_size=2, max_size=60).map(
    lambda d: list(np.cumsum([0] + d[: (len(d) // 2) * 2]))))
def test_controller_min_safe_hold_matches_shapegen(fw, ticks):
    v = VirtualController(fw)
    try:
        c = client_for(v)
        c.identify()
        out = c.upload([int(x) for x in ticks])
        assert out["min_safe_hold_ticks"] == min_safe_hold(np.asarray(ticks, float))
    finally:
        v.close()


def test_persistence_across_reset_and_corrupt_image_fallback(fw, tmp_path, t4_ticks, umei_ticks):
    ee = tmp_path / "ee.bin"
    v = VirtualController(fw, eeprom_path=ee)
    c = client_for(v)
    c.identify()
    c.upload(umei_ticks)
    v.reset()                                      # power cycle: same EEPROM file
    ident = client_for(v).identify()
    assert ident.active_crc == table_crc(umei_ticks) and ident.flags & P.FLAG_TABLE_STORED
    v.close()
    v2 = VirtualController(fw, eeprom_path=ee)     # a new process on the same file
    assert client_for(v2).identify().active_crc == table_crc(umei_ticks)
    v2.eeprom_poke(9, 0x55)                        # flip a byte of the stored instants
    v2.reset()
    ident = client_for(v2).identify()
    assert ident.active_crc == table_crc(t4_ticks)
    assert ident.flags & P.FLAG_STORE_CORRUPT and ident.flags & P.FLAG_TABLE_DEFAULT
    v2.close()


def test_power_cut_during_the_eeprom_write(fw, tmp_path, t4_ticks, umei_ticks):
    v = VirtualController(fw, eeprom_path=tmp_path / "ee.bin")
    c = client_for(v)
    c.identify()
    v.eeprom_fail_after(1)                         # the first row lands, then power is gone
    with pytest.raises(Refused, match="could not be stored"):
        c.upload(umei_ticks)
    assert c.table_crc()["crc"] == table_crc(umei_ticks)   # active in RAM nevertheless
    v.eeprom_fail_after(-1)
    v.reset()
    ident = client_for(v).identify()
    # the old table (here the compiled-in one: nothing was stored before) is what starts;
    # the torn slot was never made current, so nothing stored was lost
    assert ident.active_crc == table_crc(t4_ticks) and ident.flags & P.FLAG_TABLE_DEFAULT
    assert not ident.flags & P.FLAG_STORE_CORRUPT
    v.close()


# ---- sequence numbers, duplicates, NAKs ------------------------------------------------

def test_duplicate_command_is_answered_from_cache_not_executed_twice(vc):
    vc.receive(command_frame(5, P.Op.IDENTIFY))
    read_frames(vc)
    vc.receive(command_frame(6, P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(3, 0)))
    read_frames(vc)
    chunk = command_frame(7, P.Op.UPLOAD_CHUNK, P.chunk_args(0, [0]))
    vc.receive(chunk)
    first = read_frames(vc)
    vc.receive(chunk)                              # the host lost our reply and repeats
    again = read_frames(vc)
    assert first == again and len(first) == 1
    assert first[0].payload[1] == P.Result.OK and struct.unpack_from("<H", first[0].payload, 2)[0] == 1
    assert first[0].seq == 8


def test_out_of_order_sequence_is_nakked_with_the_expected_number(vc):
    vc.receive(command_frame(2, P.Op.IDENTIFY))
    read_frames(vc)
    vc.receive(command_frame(9, P.Op.TABLE_CRC))
    (nak,) = read_frames(vc)
    assert nak.is_nak and nak.payload[1] == P.NakReason.SEQUENCE and nak.seq == 3


def test_bad_crc_is_nakked_once_and_not_executed(vc, t4_ticks):
    vc.receive(command_frame(0, P.Op.IDENTIFY))
    read_frames(vc)
    bad = bytearray(command_frame(1, P.Op.ABORT))
    bad[-2] ^= 0xFF
    vc.receive(bytes(bad) * 3)
    frames = read_frames(vc)
    assert len(frames) == 1 and frames[0].is_nak and frames[0].payload[1] == P.NakReason.FRAME
    assert vc.frame_errors() == 3


def test_client_retransmits_when_a_reply_is_lost(vc):
    c = client_for(vc)
    c.identify()
    c.ser.drop_next_reply = 1
    c.arm(True)
    c.ser.drop_next_reply = 1
    c.press("fwd")                                 # executed once, answered twice
    assert c.stats.retransmissions == 2
    assert c.status().flags & P.FLAG_BENCH_FWD


def test_rx_overflow_is_reported_and_the_link_recovers(vc):
    vc.receive(b"\x11" * 400)                      # more than the UART ring holds, no poll between
    c = client_for(vc)
    vc.tick(30)                                    # inter-byte timeout clears a half frame
    c.identify()
    st_ = c.status()
    assert st_.rx_overflows >= 1 and st_.flags & P.FLAG_RX_OVERFLOW


# ---- hypothesis: hostile byte streams -------------------------------------------------

def _valid_command(draw_op, seq, args):
    return command_frame(seq, draw_op, args)


ops_no_commit = st.sampled_from([op for op in P.Op if op != P.Op.COMMIT] + [0x00, 0x55, 0x7E, 0xFF])


@st.composite
def hostile_chunk(draw):
    kind = draw(st.sampled_from(["garbage", "valid", "truncated", "badcrc", "duplicate", "oversize",
                                 "commit_badcrc", "zeros"]))
    seq = draw(st.integers(0, 15))
    op = draw(ops_no_commit)
    args = draw(st.binary(max_size=P.MAX_PAYLOAD - 1))
    frame = command_frame(seq, op, args)
    if kind == "garbage":
        return draw(st.binary(min_size=1, max_size=80))
    if kind == "valid":
        return frame
    if kind == "truncated":
        return frame[:draw(st.integers(1, len(frame) - 1))]
    if kind == "badcrc":
        b = bytearray(frame)
        b[-2] ^= draw(st.integers(1, 255))
        return bytes(b)
    if kind == "duplicate":
        return frame + frame
    if kind == "oversize":
        return bytes([P.SYNC, draw(st.integers(65, 255))]) + args
    if kind == "commit_badcrc":
        b = bytearray(command_frame(seq, P.Op.COMMIT))
        b[-3] ^= 0x01
        return bytes(b)
    return b"\x00" * draw(st.integers(1, 70))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(chunks=st.lists(st.tuples(hostile_chunk(), st.integers(0, 3)), min_size=1, max_size=25))
def test_hostile_streams_never_crash_never_change_the_table_and_the_link_recovers(vc, t4_ticks, chunks):
    crc0 = table_crc(t4_ticks)
    for data, ticks in chunks:
        vc.receive(data)
        vc.tick(ticks)
        vc.transmit()
    vc.tick(25)                                    # > inter-byte timeout: a half frame is dropped
    vc.transmit()
    c = client_for(vc)
    ident = c.identify()                           # the link recovers ...
    assert ident.active_crc == crc0                # ... and the active table is untouched
    t = c.table_crc()
    assert t["crc"] == t["computed_crc"] == crc0
    c.abort()                                      # leave a defined state for the next example
    vc.tick(2)
    assert vc.outputs()["run"] == 0


def test_socket_url_reaches_the_controller(vc, t4_ticks):
    """pyserial's socket:// (a serial server on the network): a TCP bridge to the controller."""
    import socket
    import threading
    import time

    from shapegen.bench.client import BenchClient
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    stop = threading.Event()

    def bridge():
        conn, _ = srv.accept()
        conn.setblocking(False)
        while not stop.is_set():
            try:
                data = conn.recv(4096)
            except BlockingIOError:
                data = b""
            if data:
                vc.receive(data)
            vc.tick(1)
            out = vc.transmit()
            if out:
                conn.sendall(out)
            time.sleep(0.0002)
        conn.close()

    th = threading.Thread(target=bridge, daemon=True)
    th.start()
    try:
        with BenchClient(f"socket://127.0.0.1:{srv.getsockname()[1]}", timeout_s=0.5) as c:
            assert c.identify().active_crc == table_crc(t4_ticks)
            assert c.status().state == P.State.IDLE
    finally:
        stop.set()
        th.join(5)
        srv.close()
