"""The generated S7-200 interrupt listing against the PSoC C core it mirrors: the same operator
input sequence, tick for tick, must give the same run and direction outputs.

The reference is firmware_templates/psoc5lp/shaper_core.c compiled for the host (gcc) and called
through ctypes; the listing runs on the S7-200 interpreter with its timed interrupt on the 1 ms
grid, interrupt k ms seeing the inputs of C tick k: the Table 4 scenario on the engine users get
(native), the random scenarios - a listing each - on the interpreter (gcc would take 0.7 s per
listing, the interpreter takes 0.05 s for 0.7 s of inputs; its agreement with the native engine
is tests/test_s7200_native.py's).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _s7200_shared import LISTING_ENGINE
from emulator.s7200 import run_listing
from shapegen.crc import table_crc
from shapegen.firmware.build import host as hostbuild
from shapegen.firmware.s7200 import render_listing
from shapegen.shaping.grid import min_safe_hold

CORE_DIR = Path(__file__).resolve().parents[1] / "firmware_templates" / "psoc5lp"
SIGNALS = ("joy_fwd", "joy_rev", "shaped", "safety_ok")

pytestmark = pytest.mark.skipif(not hostbuild.have_host_compiler(), reason="no host C compiler")


@pytest.fixture(scope="module")
def core_lib(tmp_path_factory):
    lib = hostbuild.compile_shared([CORE_DIR / "shaper_core.c"], [CORE_DIR],
                                   out_dir=tmp_path_factory.mktemp("core"), name="sgcore")
    return hostbuild.load_core(lib)


def c_outputs(lib, ticks, msh, dead, inputs):
    """Run the C core over per-tick inputs (n x 4 bools); returns n x 3 (run, fwd, rev)."""
    table, arr = hostbuild.make_table(ticks, msh, table_crc(ticks))
    core = ctypes.create_string_buffer(512)          # sg_core_t (plus room for later fields)
    pcore = ctypes.cast(core, ctypes.POINTER(hostbuild.SgCore))
    lib.sg_core_init(pcore, ctypes.byref(table), dead)
    out = np.zeros((len(inputs), 3), bool)
    for k, row in enumerate(inputs):
        o = lib.sg_core_tick(pcore, hostbuild.SgInputs(*map(bool, row)))
        out[k] = (o.run, o.dir_fwd, o.dir_rev)
    del arr
    return out


def s7_outputs(ticks, msh, dead, inputs, **kw):
    text = render_listing(ticks, 1000, {"min_safe_hold_ticks": msh, "dead_time_ticks": dead},
                          "interrupt")
    events, prev = [], None
    for k, row in enumerate(inputs, start=1):
        for name, v, p in zip(SIGNALS, row, prev if prev is not None else [None] * 4):
            if v != p:
                events.append((k * 1e-3, name, int(v)))
        prev = row
    r = run_listing(text, events, len(inputs) * 1e-3 + 5e-4, **kw)
    out = np.zeros((len(inputs), 3), bool)
    names = ("run", "dir_fwd", "dir_rev")
    for t, name, level in r.edges:
        k = int(round(t * 1e3))                       # output of tick k at k ms (+ code time)
        out[k - 1:, names.index(name)] = level
    return out


@st.composite
def scenario(draw):
    gaps = draw(st.lists(st.integers(1, 40), min_size=0, max_size=8).filter(lambda g: len(g) % 2 == 0))
    ticks = [0] + list(np.cumsum(gaps)) if gaps else [0]
    dead = draw(st.integers(0, 30))
    n = 700
    inputs = np.zeros((n, 4), bool)
    inputs[:, 2] = True                               # shaped
    inputs[:, 3] = True                               # safety closed
    for _ in range(draw(st.integers(1, 12))):
        sig = draw(st.sampled_from([0, 0, 1, 1, 2, 3]))
        start = draw(st.integers(0, n - 1))
        length = draw(st.integers(1, 250))
        inputs[start:start + length, sig] = draw(st.booleans()) if sig != 3 else False
    scan = draw(st.sampled_from([(1.0, 1.0), (8.0, 12.0), (0.3, 2.5)]))   # must not matter
    return [int(t) for t in ticks], dead, inputs, scan


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario())
def test_listing_matches_core_tick_for_tick(core_lib, sc):
    ticks, dead, inputs, scan = sc
    msh = int(np.ceil(min_safe_hold(ticks) - 1e-9))
    ref = c_outputs(core_lib, ticks, msh, dead, inputs)
    got = s7_outputs(ticks, msh, dead, inputs, scan_ms=scan, seed=len(ticks), engine="compiled")
    bad = np.nonzero((ref != got).any(axis=1))[0]
    assert bad.size == 0, f"first mismatch at tick {bad[0] + 1}: core {ref[bad[0]]}, s7 {got[bad[0]]}"
    assert not (got[:, 1] & got[:, 2]).any()          # never both directions
    assert not (got[:, 0] & ~(got[:, 1] | got[:, 2])).any()   # run only with a direction


def test_table4_scenario_matches_core(core_lib, reference_dir):
    data = np.loadtxt(reference_dir / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    ticks = [int(t) for t in np.rint(data[:, 1] * 1000)]
    msh = int(np.ceil(min_safe_hold(ticks) - 1e-9))
    n = 26000
    inputs = np.zeros((n, 4), bool)
    inputs[:, 2:] = True
    inputs[100:3100, 0] = True          # early release at 3 s: deferred
    inputs[5000:5200, 3] = False        # E-stop mid-sequence
    inputs[5100:9000, 1] = True         # reverse held through the lockout ...
    inputs[9500:19000, 1] = True        # ... and a full reverse maneuver
    inputs[12000:12500, 0] = True       # both pressed for a while = released
    ref = c_outputs(core_lib, ticks, msh, 200, inputs)
    got = s7_outputs(ticks, msh, 200, inputs, scan_ms=(8.0, 12.0), engine=LISTING_ENGINE)
    assert (ref == got).all()
    assert ref[:, 0].sum() > 1000 and ref[:, 2].any()
