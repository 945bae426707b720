"""The S7-200 listing's Modbus face: MBUS_INIT / MBUS_SLAVE as Micro/WIN's Modbus Slave library
is used, the status words in the HoldStart V block, the interpreter's model of the library on a
pty, and pymodbus as the master.

Ground truth is the interpreter's V memory of the operator logic (VB0 state, VD30 learned hold,
VD42 ticks to the release, VD38 last hold, ...), captured in the very step whose scan answered.
"""

from __future__ import annotations

import json
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emulator.virtual_bench.ptywire import PtyWire
from emulator.virtual_bench.s7200 import S7Controller, run_real_time
from shapegen.firmware import modbus_map as M
from shapegen.firmware.render import render_tree
from shapegen.firmware.s7200 import MODBUS_BASE_VB

pytest.importorskip("pymodbus")
from pymodbus.client import ModbusSerialClient  # noqa: E402
from shapegen.crc import crc16_modbus, modbus_frame as frame

N = M.REGISTER_COUNT
BASE = MODBUS_BASE_VB


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    out = tmp_path_factory.mktemp("s7mb") / "fw"
    render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, "s7-200", 1000, out)
    return out


def listing(tree, strategy="interrupt"):
    return (tree / f"shaper_{strategy}.awl").read_bytes().decode()


def test_listing_calls_the_library_as_micro_win_uses_it(tree):
    m = json.loads((tree / "shapegen_project.json").read_text())["modbus"]
    assert m["slave_address"] == 1 and m["baud"] == 115200 and m["hold_start_vb"] == BASE
    assert [r["name"] for r in m["registers"]] == [r.name for r in M.REGISTERS]
    for strategy in ("interrupt", "scan"):
        lines = listing(tree, strategy).split("\r\n")
        ob1 = lines[:lines.index("END_ORGANIZATION_BLOCK")]
        init = [i for i, ln in enumerate(ob1) if ln.startswith("CALL   MBUS_INIT")]
        slave = [i for i, ln in enumerate(ob1) if ln.startswith("CALL   MBUS_SLAVE")]
        assert len(init) == 1 and len(slave) == 1
        assert ob1[init[0] - 1] == "LD     SM0.1" and ob1[slave[0] - 1] == "LD     SM0.0"
        assert ob1[init[0]] == f"CALL   MBUS_INIT, 1, 1, +115200, 0, 0, 0, 0, {N}, &VB{BASE}, M1.0, MB2"
        assert ob1[slave[0]] == "CALL   MBUS_SLAVE, M1.1, MB3"


def truth(ctl: S7Controller) -> dict:
    v = ctl.cpu.mem["V"]
    d = lambda a: int.from_bytes(v[a:a + 4], "big", signed=True)  # noqa: E731
    ms = lambda t: max(0, min(0xFFFF, t))  # noqa: E731  (1 ms ticks)
    vb0, shaped = v[0], bool(v[1] & 2)
    press_done = d(8) >= d(16)
    state = {2: 2 if (press_done or not shaped) else 1, 3: 3, 4: 4}.get(vb0, 0)
    return {"state": state, "learned_s": ms(d(30)), "release_cue": ms(d(42)),
            "last_hold_s": ms(d(38)), "table_crc": int.from_bytes(v[48:50], "big"),
            "table_count": int.from_bytes(v[46:48], "big"), "tick_us": 1000,
            "release_now": int(vb0 == 2 and shaped and d(30) > 0 and d(26) >= d(30))}


@pytest.fixture(params=["interrupt", "scan"])
def s7(request, tree):
    ctl = S7Controller(listing(tree, request.param), (2.0, 4.0))
    replies = []
    wire = PtyWire(lambda data: ctl.port.receive(ctl.cpu.t, data), lambda: 256, ctl.port.transmit,
                   115200, 1e-3)
    stop = threading.Event()
    calls = []

    truths = []
    ctl.port.on_reply = lambda: truths.append(truth(ctl))   # in MBUS_SLAVE, as it answers

    def on_reply(c, data):
        replies.append((data, truths[len(replies)]))
    import queue
    q = queue.Queue()

    class Console:
        def pending(self):
            out = {}
            while not q.empty():
                k, lv = q.get()
                out[k] = lv
            return out
    th = threading.Thread(target=run_real_time, args=(ctl, wire, Console(), stop, on_reply), daemon=True)
    th.start()
    # 2 s: the controller is a thread of this process, in real time; on a loaded machine it can
    # miss half a second (a reply is then late, not wrong; every reply is still checked)
    client = ModbusSerialClient(port=wire.path, baudrate=115200, timeout=2.0, retries=0)
    assert client.connect()
    yield ctl, client, replies, (lambda name, level: q.put((name, level)))
    client.close()
    stop.set()
    th.join(5)
    wire.close()
    del calls


def test_every_register_during_maneuvers_matches_the_plc_memory(s7):
    ctl, client, replies, set_input = s7
    words = []

    def read_all(until):
        while time.monotonic() < until:
            r = client.read_holding_registers(0, count=N, device_id=1)
            assert not r.isError(), r
            words.append(r.registers)
    dead = 1 << M.FLAG_BITS["dead_time"]
    for hold in (0.6, 0.7):                     # above the 0.5 s minimum safe hold
        set_input("joy_fwd", 1)
        read_all(time.monotonic() + hold)
        set_input("joy_fwd", 0)
        t_end = time.monotonic() + 5.0          # release transition, standstill, dead time
        read_all(time.monotonic() + 0.05)
        while not (words[-1][0] == 0 and not words[-1][1] & dead):
            assert time.monotonic() < t_end, words[-1]
            read_all(time.monotonic() + 0.01)
    set_input("safety", 0)
    read_all(time.monotonic() + 0.1)
    set_input("safety", 1)
    read_all(time.monotonic() + 0.1)
    assert len(replies) == len(words) > 50
    for (data, want), regs in zip(replies, words):
        assert data[3:-2] == b"".join(w.to_bytes(2, "big") for w in regs)
        for name, value in want.items():
            assert regs[M.BY_NAME[name].address] == value, (name, regs, want)
    assert {0, 1, 2, 3, 4} <= {w[0] for w in words}
    last = M.decode(words[-1])
    assert last["maneuvers"] == 2 and last["estops"] == 1 and abs(last["learned_s"] - 0.65) < 0.06


def test_library_exceptions_and_what_the_listing_does_with_writes(s7):
    ctl, client, _, set_input = s7
    exc = lambda r: r.exception_code if r.isError() else None  # noqa: E731
    assert exc(client.read_holding_registers(N - 1, count=2, device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    assert exc(client.write_register(N, 1, device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    assert exc(client.read_holding_registers(0, count=121, device_id=1)) == M.EXC_ILLEGAL_VALUE
    assert exc(client.read_input_registers(0, count=1, device_id=1)) == M.EXC_ILLEGAL_ADDRESS
    assert exc(client.read_device_information(device_id=1)) == M.EXC_ILLEGAL_FUNCTION
    # the library writes any holding register; the next scan rewrites a status word ...
    assert exc(client.write_register(M.BY_NAME["state"].address, 3, device_id=1)) is None
    time.sleep(0.02)
    assert client.read_holding_registers(0, count=1, device_id=1).registers == [0]
    # ... and the listing takes a parameter only while idle and in range
    sel = M.BY_NAME["mode_select"].address
    assert exc(client.write_register(sel, 7, device_id=1)) is None
    time.sleep(0.02)
    assert client.read_holding_registers(sel, count=1, device_id=1).registers == [0]
    set_input("joy_fwd", 1)
    time.sleep(0.05)
    client.write_register(sel, 2, device_id=1)
    time.sleep(0.02)
    assert client.read_holding_registers(sel, count=1, device_id=1).registers == [0]
    set_input("joy_fwd", 0)
    time.sleep(1.0)
    client.write_register(sel, 2, device_id=1)
    time.sleep(0.02)
    assert client.read_holding_registers(sel, count=1, device_id=1).registers == [2]
    set_input("joy_fwd", 1)
    time.sleep(0.05)
    assert not ctl.cpu.mem["V"][1] & 2              # the press was latched unshaped


# ---- in-process twins: garbage must leave the PLC exactly as its twin that got none ----------

@pytest.fixture(scope="module")
def twins(tree):
    a = S7Controller(listing(tree), (1.0, 1.0))
    b = S7Controller(listing(tree), (1.0, 1.0))
    return a, b


@pytest.fixture(scope="module")
def solo(tree):
    return S7Controller(listing(tree), (1.0, 1.0))


writes = st.sampled_from([6, 16])
bad_frames = st.one_of(
    st.binary(min_size=1, max_size=80),
    st.tuples(writes, st.integers(0, 40), st.integers(0, 0xFFFF)).map(
        lambda t: frame(bytes([0, t[0]]) + t[1].to_bytes(2, "big") + (
            t[2].to_bytes(2, "big") if t[0] == 6 else b"\x00\x01\x02" + t[2].to_bytes(2, "big")))),
    st.tuples(st.integers(2, 247), st.integers(0, 40), st.integers(0, 0xFFFF)).map(
        lambda t: frame(bytes([t[0], 6]) + t[1].to_bytes(2, "big") + t[2].to_bytes(2, "big"))),
    st.tuples(st.integers(0, 40), st.integers(0, 0xFFFF), st.integers(1, 0xFFFF)).map(
        lambda t: (lambda f: f[:-2] + bytes([f[-2] ^ (t[2] & 0xFF), f[-1] ^ (t[2] >> 8)]))(
            frame(bytes([1, 6]) + t[0].to_bytes(2, "big") + t[1].to_bytes(2, "big")))),
)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad_frames, st.booleans())
def test_garbage_bad_crc_other_addresses_and_broadcasts_change_nothing(twins, data, pressed):
    a, b = twins
    for c in (a, b):
        c.set_input("joy_fwd", int(pressed))
    t = a.cpu.t + 3_000_000
    a.run_until(t)
    b.run_until(t)
    a.port.receive(a.cpu.t, data)
    t += 10_000_000
    a.run_until(t)
    b.run_until(t)
    good = len(data) >= 4 and data[0] == 1 and crc16_modbus(data[:-2]) == int.from_bytes(data[-2:], "little")
    reply = a.port.transmit()
    if not good:
        assert reply == b""
        assert a.cpu.mem["V"] == b.cpu.mem["V"] and a.cpu.mem["PQ"] == b.cpu.mem["PQ"]
    else:                                # a valid request to us: resynchronise the twins
        b.cpu.mem["V"][:] = a.cpu.mem["V"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, N - 1), st.integers(0, 0xFFFF)), min_size=1, max_size=6),
       st.booleans())
def test_no_write_starts_motion_or_bypasses_the_safety_input(solo, writes_, pressed):
    """The library writes any holding register; whatever a master writes, the outputs stay off
    with the joystick neutral, and off with the joystick pressed and the safety input open."""
    a = solo
    a.set_input("joy_fwd", 0)                        # from standstill, whatever ran before:
    a.set_input("safety_ok", 1)
    # scans until the state machine is idle (VB0 0: past the dead time), as the previous example
    # leaves it (its last 400 ms); at most the 1.5 s any earlier maneuver could still need
    limit = a.cpu.t + 1_500_000_000
    a.run_until(a.cpu.t + 10_000_000)
    while a.cpu.mem["V"][0] != 0 and a.cpu.t < limit:
        a.run_until(a.cpu.t + 10_000_000)
    assert a.cpu.mem["V"][0] == 0 and a.cpu.mem["PQ"][0] & 0x07 == 0
    a.set_input("joy_fwd", int(pressed))
    a.set_input("safety_ok", 0 if pressed else 1)
    t = a.cpu.t
    for addr, value in writes_:
        for body in (bytes([1, 6]) + addr.to_bytes(2, "big") + value.to_bytes(2, "big"),
                     bytes([1, 16]) + addr.to_bytes(2, "big") + b"\x00\x01\x02" + value.to_bytes(2, "big")):
            a.port.receive(a.cpu.t, frame(body))
            t += 8_000_000
            a.run_until(t)
            assert a.port.transmit()[:2] == body[:2]         # the library answered the write
            assert a.cpu.mem["PQ"][0] & 0x07 == 0
    t += 50_000_000
    a.run_until(t)
    assert a.cpu.mem["PQ"][0] & 0x07 == 0
    a.set_input("joy_fwd", 0)
    a.set_input("safety_ok", 1)
    a.port.receive(a.cpu.t, frame(bytes([1, 6, 0, M.BY_NAME["mode_select"].address, 0, 0])))
    a.run_until(t + 400_000_000)                      # lockout -> neutral -> dead time -> idle
    a.port.transmit()
