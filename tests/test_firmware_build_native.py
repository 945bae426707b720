"""``shapegen build``'s instruction counts come from a native unicorn hook (cm3_count.c); the
Python block hook is the reference, and the two must agree count for count."""

from __future__ import annotations

import numpy as np
import pytest

from shapegen.firmware.build import cortexm3 as c
from shapegen.firmware.render import load_manifest, render_tree

pytestmark = pytest.mark.skipif(not c.have_toolchain(), reason="arm-none-eabi-gcc not installed")


def test_native_counts_equal_the_python_hook(tmp_path, table4):
    times, amps = table4
    tree = tmp_path / "fw"
    # A 10 ms tick: the scenario visits every phase of the core (every code path, so every
    # basic block the counting rule sees) in a tenth of the 1 ms ticks; the Python hook costs
    # ~1 µs per block, and this comparison is about the rule, not the tick rate.
    render_tree(np.asarray(times), np.asarray(amps), {}, "psoc5lp", 10000, tree)
    man = load_manifest(tree, "DIR")
    rows = c.maneuver_inputs(man["toggle_ticks"], man["min_safe_hold_ticks"], man["dead_time_ticks"])
    script = c.script_bytes(rows)
    img = c.build_image(tree, man, tmp_path / "m", name="measure",
                        keep=("sg_measure_isr", "sg_measure_handler", "sg_measure_set_now", "bench_link_poll"))
    got = {}
    for native in (True, False):
        m = c.Cm3Machine(img, native=native)
        m.call("sg_app_init", max_instructions=50_000_000)
        isr, out = m.timed_script("sg_measure_isr", "sg_tick_isr", script)
        handler, out_h = m.timed_script("sg_measure_handler", "sg_core_tick_bits", script)
        got[native] = (isr, out, handler, out_h, m.instructions)
    for a, b in zip(got[True], got[False]):
        np.testing.assert_array_equal(a, b)
    isr = got[True][0]
    assert isr.size == script.size and 100 < isr.max() < 400      # the whole ISR, per tick
