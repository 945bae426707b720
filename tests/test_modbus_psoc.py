"""The PSoC 5LP's Modbus RTU slave (generated C, host build) against pymodbus on a pty.

Ground truth is the controller's own core (the ctypes mirror of sg_core_t), captured in the
very tick whose main-loop pass produced each reply; the register values are recomputed from it
here by the formulas of docs/modbus.md. Refused writes answer their exception code; garbage,
bad CRCs, other addresses and broadcasts never change anything (hypothesis, in-process).
"""

from __future__ import annotations

import ctypes
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emulator.virtual_bench.ptywire import RealTimeLoop
from emulator.virtual_bench.controller import VirtualController
from shapegen.firmware import modbus_map as M
from shapegen.firmware.render import render_tree

pymodbus = pytest.importorskip("pymodbus")
from pymodbus.client import ModbusSerialClient  # noqa: E402
from shapegen.crc import crc16_modbus, modbus_frame as frame

# A short unity-magnitude command: +1 at 0, -1 at 0.3 s, +1 at 0.5 s (min safe hold 0.5 s).
TIMES, AMPS = [0.0, 0.3, 0.5], [1.0, -1.0, 1.0]
N = M.REGISTER_COUNT


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    out = tmp_path_factory.mktemp("mb") / "fw"
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, out)
    return out


def _addr(p) -> int:
    return ctypes.cast(p, ctypes.c_void_p).value or 0


def truth(core, inputs: dict, tick_us: int) -> dict:
    """The status registers from the core's fields (docs/modbus.md)."""
    ms = lambda ticks: min(0xFFFF, ticks * tick_us // 1000)  # noqa: E731
    ticks_end = _addr(core.ticks_end)
    duration = ctypes.cast(ticks_end - 4, ctypes.POINTER(ctypes.c_uint32))[0]
    st_core = core.state
    held = (core.now - core.press_tick) & 0xFFFFFFFF
    moving = st_core in (2, 3)
    press_done = _addr(core.press_at) == ticks_end
    state = {2: 2 if press_done else 1, 3: 3, 4: 4}.get(st_core, 0)
    holding_shaped = st_core == 2 and core.shaped_maneuver
    learned = core.learned_hold_ticks
    cue_now = holding_shaped and learned and held >= learned
    if holding_shaped:
        remaining = max(learned, held, core.min_safe_hold_ticks) - held + duration
    elif st_core == 3:
        remaining = max(0, core.release_tick + duration - core.now)
    else:
        remaining = 0
    run = moving and ((_addr(core.press_at) - _addr(core.release_at)) // 4) & 1
    flags = ((inputs["safety"] << 0) | (bool(cue_now) << 1) | (bool(core.shaped_maneuver) << 2)
             | (inputs["mode"] << 3) | (bool(run) << 4)
             | ((moving and core.dir_out == 2) << 5) | ((moving and core.dir_out == 4) << 6)
             | ((learned != 0) << 7) | ((st_core == 1) << 9))
    return {"state": state, "flags": flags, "learned_s": ms(learned), "remaining_s": ms(remaining),
            "release_cue": ms(learned - held) if holding_shaped and learned > held else 0,
            "release_now": int(bool(cue_now)), "last_hold_s": ms(core.last_hold_ticks),
            "table_crc": core.table.contents.crc, "table_count": core.table.contents.count,
            "tick_us": tick_us}


@pytest.fixture
def loop(tree, tmp_path):
    vc = VirtualController(tree, eeprom_path=tmp_path / "ee.bin")
    replies = []

    def on_reply(tick, data):
        replies.append((tick, data, truth(vc.core(), dict(vc.inputs), vc.tick_us)))
    lp = RealTimeLoop(vc, on_reply)
    client = ModbusSerialClient(port=lp.path, baudrate=115200, timeout=0.5, retries=0)
    assert client.connect()
    yield lp, vc, client, replies
    client.close()
    lp.close()
    vc.close()


def test_manifest_carries_the_register_map(tree):
    import json
    m = json.loads((tree / "shapegen_project.json").read_text())["modbus"]
    assert m["slave_address"] == 1 and m["baud"] == 115200
    names = [r["name"] for r in m["registers"]]
    for need in ("state", "learned_s", "remaining_s", "release_cue", "table_crc"):
        assert need in names
    assert [r["address"] for r in m["registers"]] == list(range(len(names)))
    assert set(m["registers"][0]) == {"name", "address", "kind", "unit", "scale", "writable"}
    assert {r["name"] for r in m["registers"] if r["writable"]} == {"command", "mode_select"}


def test_every_register_during_maneuvers_matches_the_core(loop):
    lp, vc, client, replies = loop
    seen_states = set()
    words = []

    def read_all():
        r = client.read_holding_registers(0, count=N, device_id=1)
        assert not r.isError(), r
        words.append(r.registers)
        seen_states.add(r.registers[0])
    presses = 0
    dead = 1 << M.FLAG_BITS["dead_time"]
    settled = lambda regs: regs[0] == 0 and not regs[1] & dead   # noqa: E731 - idle, no dead time
    # two shaped maneuvers: the learned hold forms as their running mean (0.65 s, neither
    # hold), and the second one's cue counts down to the first's learned 0.6 s and past it
    # (both above the command's 0.5 s minimum safe hold)
    for hold_s in (0.6, 0.7):
        lp.call(lambda: vc.set_inputs(joy_fwd=1))
        presses += 1
        t_end = time.monotonic() + hold_s
        while time.monotonic() < t_end:
            read_all()
        lp.call(lambda: vc.set_inputs(joy_fwd=0))
        t_end = time.monotonic() + 5.0           # release transition, standstill, dead time
        read_all()
        while not settled(words[-1]):
            assert time.monotonic() < t_end, words[-1]
            read_all()
    lp.call(lambda: vc.set_inputs(safety=0))    # an E-stop
    read_all()
    lp.call(lambda: vc.set_inputs(safety=1))
    read_all()
    assert len(replies) == len(words) > 100
    for (tick, data, want), regs in zip(replies, words):
        assert data[3:-2] == b"".join(w.to_bytes(2, "big") for w in regs)
        got = M.decode(regs)
        for name, value in want.items():
            assert regs[M.BY_NAME[name].address] == value, (tick, name, regs, want)
        assert got["segment"] == M.NO_SEGMENT and got["map_version"] == M.MAP_VERSION
        assert (got["hoist_mm"], got["fallback_in_use"]) == (M.NO_HOIST_READING, 0)
    # the map showed every phase of a shaped maneuver, then the lockout
    assert {0, 1, 2, 3, 4} <= seen_states
    last = M.decode(words[-1])
    assert last["maneuvers"] == presses and last["estops"] == 1
    assert abs(last["learned_s"] - 0.65) < 0.06 and last["learned_s"] > 0
    # the cue counted down to zero and raised release_now while held past it
    cues = [w[M.BY_NAME["release_cue"].address] for w in words]
    assert max(cues) > 0 and any(w[M.BY_NAME["release_now"].address] for w in words)


def test_refused_writes_answer_their_exception_code(loop):
    lp, vc, client, _ = loop
    def exc(r):
        assert r.isError()
        return r.exception_code
    assert exc(client.write_register(M.BY_NAME["state"].address, 3, device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    assert exc(client.read_holding_registers(N - 1, count=2, device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    assert exc(client.write_register(M.BY_NAME["mode_select"].address, 7, device_id=1)) == M.EXC_ILLEGAL_VALUE
    assert exc(client.write_register(M.BY_NAME["command"].address, 9, device_id=1)) == M.EXC_ILLEGAL_VALUE
    assert exc(client.write_coil(0, True, device_id=1)) == M.EXC_ILLEGAL_FUNCTION
    assert exc(client.write_registers(M.BY_NAME["table_crc"].address, [0, 0], device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    # not idle: the learned time and the mode stay as they are during a maneuver
    lp.call(lambda: vc.set_inputs(joy_fwd=1))
    time.sleep(0.05)
    assert exc(client.write_register(M.BY_NAME["mode_select"].address, 2, device_id=1)) == M.EXC_DEVICE_FAILURE
    assert exc(client.write_register(M.BY_NAME["command"].address, 1, device_id=1)) == M.EXC_DEVICE_FAILURE
    assert exc(client.write_registers(M.BY_NAME["command"].address, [1, 0], device_id=1)) == M.EXC_DEVICE_FAILURE
    lp.call(lambda: vc.set_inputs(joy_fwd=0))
    time.sleep(1.0)
    # idle: accepted, and an unshaped selection makes the next press unshaped
    assert not client.write_register(M.BY_NAME["mode_select"].address, 2, device_id=1).isError()
    lp.call(lambda: vc.set_inputs(joy_fwd=1))
    time.sleep(0.05)
    assert lp.call(lambda: vc.core().shaped_maneuver) is False
    regs = client.read_holding_registers(0, count=N, device_id=1).registers
    assert regs[M.BY_NAME["mode_select"].address] == 2
    assert regs[M.BY_NAME["flags"].address] >> M.FLAG_BITS["mode_forced"] & 1


# --------------------------------------------------------------------------------------------
# In-process (no pty, no real time): what must never change anything.

@pytest.fixture(scope="module")
def vc_fast(tree, tmp_path_factory):
    vc = VirtualController(tree, eeprom_path=tmp_path_factory.mktemp("ee") / "ee.bin")
    yield vc
    vc.close()


def _core_bytes(vc) -> bytes:
    c = vc.core()
    raw = bytearray(ctypes.string_at(ctypes.addressof(c), ctypes.sizeof(c)))
    off = type(c).now.offset
    raw[off:off + 4] = b"\0\0\0\0"                 # the clock moves, nothing else may
    return bytes(raw)


def _request(vc, data: bytes, ticks: int = 6) -> bytes:
    vc.modbus_receive(data)
    vc.tick(ticks)
    return vc.modbus_transmit()


def _read_all(vc) -> list[int]:
    reply = _request(vc, frame(bytes([1, 3, 0, 0, 0, N])))
    assert reply[:3] == bytes([1, 3, 2 * N]) and crc16_modbus(reply[:-2]) == int.from_bytes(reply[-2:], "little")
    return [int.from_bytes(reply[3 + 2 * i:5 + 2 * i], "big") for i in range(N)]


writes = st.sampled_from([6, 16])
bad_frames = st.one_of(
    st.binary(min_size=1, max_size=80),                                      # line noise
    st.tuples(writes, st.integers(0, 40), st.integers(0, 0xFFFF)).map(       # broadcasts
        lambda t: frame(bytes([0, 6]) + t[1].to_bytes(2, "big") + t[2].to_bytes(2, "big")) if t[0] == 6
        else frame(bytes([0, 16]) + t[1].to_bytes(2, "big") + b"\x00\x01\x02" + t[2].to_bytes(2, "big"))),
    st.tuples(st.integers(2, 247), st.integers(0, 40), st.integers(0, 0xFFFF)).map(   # other slaves
        lambda t: frame(bytes([t[0], 6]) + t[1].to_bytes(2, "big") + t[2].to_bytes(2, "big"))),
    st.tuples(st.integers(0, 40), st.integers(0, 0xFFFF), st.integers(1, 0xFFFF)).map(  # bad CRC
        lambda t: (lambda f: f[:-2] + bytes([f[-2] ^ (t[2] & 0xFF), f[-1] ^ (t[2] >> 8)]))(
            frame(bytes([1, 6]) + t[0].to_bytes(2, "big") + t[1].to_bytes(2, "big")))),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad_frames)
def test_garbage_bad_crc_other_addresses_and_broadcasts_change_nothing(vc_fast, data):
    vc_fast.tick(6)                                # the line is silent: any half frame is over
    vc_fast.modbus_transmit()
    before_core, before_regs = _core_bytes(vc_fast), _read_all(vc_fast)
    before_core = _core_bytes(vc_fast)
    reply = _request(vc_fast, data)
    addressed_to_us_with_good_crc = (len(data) >= 4 and data[0] == 1
                                     and crc16_modbus(data[:-2]) == int.from_bytes(data[-2:], "little"))
    if not addressed_to_us_with_good_crc:
        assert reply == b""
    assert _core_bytes(vc_fast) == before_core
    after = _read_all(vc_fast)
    for name in ("mode_select", "learned_s", "state", "maneuvers", "table_crc"):
        a = M.BY_NAME[name].address
        assert after[a] == before_regs[a], name


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, N + 2), st.integers(0, 0xFFFF)), min_size=1, max_size=8),
       st.booleans())
def test_no_write_starts_motion_or_bypasses_the_safety_input(vc_fast, writes_, joystick):
    """Any writes, with the joystick neutral: outputs stay off. With the safety input open and
    the joystick pressed: outputs stay off too."""
    vc_fast.set_inputs(joy_fwd=int(joystick), safety=0 if joystick else 1)
    for addr, value in writes_:
        _request(vc_fast, frame(bytes([1, 6]) + addr.to_bytes(2, "big") + value.to_bytes(2, "big")), 2)
        _request(vc_fast, frame(bytes([1, 16]) + addr.to_bytes(2, "big") + b"\x00\x01\x02"
                                + value.to_bytes(2, "big")), 2)
        assert vc_fast.output_bits() == 0
    vc_fast.tick(50)
    assert vc_fast.output_bits() == 0
    vc_fast.set_inputs(joy_fwd=0, safety=1)
    _request(vc_fast, frame(bytes([1, 6, 0, M.BY_NAME["mode_select"].address, 0, 0])), 300)


def test_docs_table_is_the_register_map():
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "docs" / "modbus.md").read_text()
    rows = [ln.split("|") for ln in text.splitlines() if ln.startswith("| ") and "`" in ln.split("|")[3]]
    got = [(int(r[1]), r[3].strip().strip("`"), r[6].strip().strip("*") == "yes") for r in rows
           if r[1].strip().isdigit()]
    assert got == [(r.address, r.name, r.writable) for r in M.REGISTERS]


# ---- a scheduled tree: the segment, the hoist reading and the fallback on the wire ----------

@pytest.fixture(scope="module")
def sched_tree(tmp_path_factory, hoist_schedule):
    from schedule_support import psoc_schedule_tree
    doc = hoist_schedule(3)
    return doc, psoc_schedule_tree(doc, tmp_path_factory.mktemp("mbs") / "fw")   # test_bench_schedule.py's tree: one host build


def test_a_scheduled_controller_reports_segment_hoist_length_and_fallback(sched_tree, tmp_path):
    doc, fw = sched_tree
    vc = VirtualController(fw, eeprom_path=tmp_path / "ee.bin")
    lp = RealTimeLoop(vc)
    client = ModbusSerialClient(port=lp.path, baudrate=115200, timeout=0.5, retries=0)
    assert client.connect()
    seg_reg, hoist_reg, fb_reg = (M.BY_NAME[n].address for n in ("segment", "hoist_mm", "fallback_in_use"))

    def settled(want, timeout_s=5.0):
        """The status block once the three registers read ``want`` (or the last read)."""
        end = time.monotonic() + timeout_s
        while True:
            r = client.read_holding_registers(0, count=M.STATUS_COUNT, device_id=1)
            assert not r.isError(), r
            regs = r.registers
            if (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == want or time.monotonic() > end:
                return regs
            time.sleep(0.02)
    try:
        regs = settled((0, M.NO_HOIST_READING, 1))       # no reading yet: the fallback
        assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (0, M.NO_HOIST_READING, 1)
        for i, (lo, hi) in enumerate(s["hoisting_length_m"] for s in doc["segments"]):
            for mm in (int(lo * 1000) + 1, int(round((lo + hi) * 500)), int(hi * 1000) - 1):
                lp.call(lambda mm=mm: vc.set_hoist(mm))
                regs = settled((i + 1, mm, 0))
                assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (i + 1, mm, 0), (mm, regs)
        lp.call(lambda: vc.set_hoist(15000, valid=False))   # the encoder flags an error
        regs = settled((0, M.NO_HOIST_READING, 1))
        assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (0, M.NO_HOIST_READING, 1)
        lo, hi = doc["segments"][1]["hoisting_length_m"]
        mid2 = int(round((lo + hi) * 500))
        lp.call(lambda: vc.set_hoist(mid2))                  # a valid reading again
        regs = settled((2, mid2, 0))
        assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (2, mid2, 0)
        lp.call(lambda: vc.set_hoist(None))                  # stale after 20 ms
        regs = settled((0, M.NO_HOIST_READING, 1))
        assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (0, M.NO_HOIST_READING, 1)
        out_of_envelope = int(doc["segments"][-1]["hoisting_length_m"][1] * 1000) + 5000
        lp.call(lambda: vc.set_hoist(out_of_envelope))       # valid, but outside: the fallback
        regs = settled((0, out_of_envelope, 1))
        assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (0, out_of_envelope, 1)
        # the 16-bit register's end (the S7-200 listing agrees: test_s7200_schedule.py): 65533 mm
        # is shown, 65534 mm and every longer reading up to the encoder's 24 bits read 65534
        for mm, reg in ((65533, 65533), (65534, 65534), (65535, 65534), (70000, 65534), (0xFFFFFF, 65534)):
            lp.call(lambda mm=mm: vc.set_hoist(mm))
            regs = settled((0, reg, 1))
            assert (regs[seg_reg], regs[hoist_reg], regs[fb_reg]) == (0, reg, 1), (mm, regs)
        assert M.hoist_length_m(65533) == (65.533, False) and M.hoist_length_m(65534) == (None, True)
        assert M.decode(regs)["map_version"] == M.MAP_VERSION == 2
    finally:
        client.close()
        lp.close()
        vc.close()


def test_the_hmi_shows_the_saturation_code_as_out_of_range_and_the_bench_links_full_reading():
    """hoist_mm 65534 (65.534 m or longer) is no length on the page; the bench link's status
    carries the encoder's 24 bits, so over it a 70 m reading is shown as it is."""
    from types import SimpleNamespace

    from shapegen.bench import protocol as P
    from shapegen.hmi.sources import BenchSource
    assert [M.hoist_length_m(r) for r in (0, 65533, 65534, 65535)] == \
        [(0.0, False), (65.533, False), (None, True), (None, False)]
    fresh = P.HOIST_VALID | P.HOIST_FRESH
    st = SimpleNamespace(tables=4, segment=0, hoist_mm=70000, hoist_flags=fresh)
    assert BenchSource._schedule(st) == {"segment": 0, "hoist_length_m": 70.0, "hoist_out_of_range": False,
                                         "fallback_in_use": True}
    st = SimpleNamespace(tables=4, segment=2, hoist_mm=70000, hoist_flags=P.HOIST_VALID)   # stale
    assert BenchSource._schedule(st)["hoist_length_m"] is None
