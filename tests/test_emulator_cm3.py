"""Processor in the loop (issue 12): the linked Cortex-M3 image runs a whole maneuver.

The reference is the host build of the same generated core (``--cpu host``): with no
disturbance the image must switch its run and direction outputs on exactly the same ticks,
over random operator scripts (early release, E-stop, reversal, bench aborts, the 2^32 wrap).
The faults the host build cannot see (issue 12 item 4) are in test_emulator_cm3_faults.py.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from emulator.operator import OperatorScript, RandomOperator
from emulator.targets.psoc5lp import PsocTarget
from emulator.timer import TimerModel
from shapegen.firmware.build import cortexm3
from shapegen.firmware.render import render_tree

pytestmark = pytest.mark.skipif(not cortexm3.have_toolchain(), reason="arm-none-eabi-gcc not installed")

from emulator.targets import cortexm3 as cm3_target  # noqa: E402


def _render(times, amps, out, **kw):
    render_tree(np.asarray(times, float), np.asarray(amps, float), {}, "psoc5lp", 1000, out, **kw)
    return out


@pytest.fixture(scope="module")
def table4_tree(tmp_path_factory, table4):
    return _render(*table4, tmp_path_factory.mktemp("t4") / "fw")


@pytest.fixture(scope="module")
def band_tree(tmp_path_factory):
    from conftest import run_cli_inprocess as cli
    d = tmp_path_factory.mktemp("band")
    r = cli("design", "--band", "0.45:0.56", "--vtol", "0.08", "--min-interval", "0.05", "--out",
            str(d / "band.json"))
    assert r.returncode == 0, r.stderr
    r = cli("render", str(d / "band.json"), "--target", "psoc5lp", "--out", str(d / "fw"))
    assert r.returncode == 0, r.stderr
    return d / "fw"


def _script(rng: np.random.Generator) -> OperatorScript:
    """A random operator: up to four maneuvers, reversals, early releases, E-stops."""
    op = RandomOperator(maneuvers=int(rng.integers(1, 4)), hold_s=(0.3, 9.0), pause_s=(0.05, 4.0),
                        reverse_probability=0.4, early_release_probability=0.35,
                        early_release_hold_s=(0.01, 1.5), estop_probability=0.3)
    return op.draw(rng)


def _edges_equal(a, b):
    for name in ("run", "dir_fwd", "dir_rev"):
        ta, la = a.edges[name]
        tb, lb = b.edges[name]
        if not (np.array_equal(ta, tb) and np.array_equal(la, lb)):
            return name
    return None


@pytest.mark.parametrize("which", ["table4", "band"])
def test_image_switches_on_the_same_ticks_as_the_host_build(which, table4_tree, band_tree):
    tree = table4_tree if which == "table4" else band_tree
    host, arm = PsocTarget(tree), cm3_target.Cm3Target(tree)
    timer = TimerModel(1e-3)
    rng = np.random.default_rng(12 if which == "table4" else 13)
    wraps = aborts_seen = 0
    for case in range(6):
        script = _script(rng)
        tail = (host.min_safe_hold_ticks + int(host.reference_ticks[-1])) * 1e-3 + 1.5
        t_end = script.end_s + tail
        aborts = sorted(rng.uniform(0.0, script.end_s + 2.0, int(rng.integers(0, 3))))
        # half the cases run across the 2^32 wrap of the core's tick counter
        start_now = int(2**32 - rng.integers(1, int(t_end * 1e3))) if case % 2 else 0
        a = host.run(script, t_end, timer, aborts_s=aborts, start_now=start_now)
        b = arm.run(script, t_end, timer, aborts_s=aborts, start_now=start_now)
        assert _edges_equal(a, b) is None, (which, case, script, aborts, start_now)
        assert a.edges["run"][0].size > 0
        cpu = b.info["cpu"]
        assert cpu["problem"] is None and cpu["lost_interrupts"] == 0
        assert cpu["isr_entries"] == cpu["timer_interrupts"] == b.info["invocations"]
        wraps += bool(start_now)
        aborts_seen += len(aborts)
    assert wraps == 3 and aborts_seen > 0


def test_an_abort_over_the_uart_changes_the_edges_like_the_host_abort(table4_tree):
    """Not vacuous: the abort really reaches the core (the run output drops early)."""
    host, arm = PsocTarget(table4_tree), cm3_target.Cm3Target(table4_tree)
    from emulator.operator import press_hold_release
    script = press_hold_release(8.0)
    timer = TimerModel(1e-3)
    plain = arm.run(script, 17.0, timer)
    cut_a = host.run(script, 17.0, timer, aborts_s=[2.0005])
    cut_b = arm.run(script, 17.0, timer, aborts_s=[2.0005])
    assert _edges_equal(cut_a, cut_b) is None
    t_plain, _ = plain.edges["run"]
    t_cut, lv_cut = cut_b.edges["run"]
    assert t_cut.size < t_plain.size and not lv_cut[-1] and t_cut[-1] <= 2.001 + 1e-9


def test_the_kernel_counts_instructions_as_build_does():
    """Native block count == shapegen.firmware.build.cortexm3's count, on random Thumb-2 halfwords."""
    rng = np.random.default_rng(5)
    for n in (0, 2, 3, 4, 6, 10, 64, 1000):
        code = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert cm3_target.block_instruction_count(code) == cortexm3.thumb_instruction_count(code)


def test_isr_instruction_counts_equal_the_build_measurement(table4_tree, tmp_path):
    """The tick ISR entered through the vector table costs, tick for tick, the instructions
    ``shapegen build`` counts when it calls the ISR by name with a Python block hook."""
    from shapegen.firmware.render import load_manifest
    manifest = load_manifest(table4_tree, "DIR")
    ticks, hold, dead = manifest["toggle_ticks"], manifest["min_safe_hold_ticks"], manifest["dead_time_ticks"]
    rows = cortexm3.maneuver_inputs(ticks, hold, dead)
    rows = rows[rows[:, 4] == 0][:, :4]       # aborts come over the UART here: leave them out
    script = cortexm3.script_bytes(rows)
    img = cortexm3.build_image(table4_tree, manifest, tmp_path / "m", name="measure",
                               keep=("sg_measure_isr", "sg_measure_set_now"))
    m = cortexm3.Cm3Machine(img)
    m.call("sg_app_init", max_instructions=50_000_000)
    expected, outputs = m.timed_script("sg_measure_isr", "sg_tick_isr", script)

    arm = cm3_target.Cm3Target(table4_tree)
    mach = arm.machine(int(script[0]))
    period = 64000
    rel = np.arange(1, script.size + 1, dtype=np.uint64) * period
    mach.set_schedule(rel, script, 0, 100 * period)
    arm.boot(mach)
    assert mach.run(int(rel[-1]) + period // 2, 0) is None
    got, _cycles = mach.take_isr()
    st = mach.stats()
    mach.close()
    assert st["entries"] == script.size
    np.testing.assert_array_equal(got, expected)


def test_emulate_cli_cpu_block(cli, table4_tree):
    r = cli("emulate", "--firmware", str(table4_tree), "--cpu", "cortex-m3", "--hold", "3", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    host = json.loads(cli("emulate", "--firmware", str(table4_tree), "--hold", "3", "--json").stdout)
    assert out["edges"] == host["edges"] and "cpu" not in host
    cpu = out["cpu"]
    assert set(cpu) >= {"isr_instructions", "isr_time_us", "main_loop_share", "lost_interrupts",
                        "isr_entries"}
    assert set(cpu["isr_instructions"]) >= {"max", "p50"} and "max" in cpu["isr_time_us"]
    assert 0 < cpu["isr_instructions"]["p50"] <= cpu["isr_instructions"]["max"] < 2000
    # 64 MHz, 1 ms tick: the ISR is a few microseconds, the main loop has the rest
    assert 0.95 < cpu["main_loop_share"] < 1.0
    assert cpu["isr_time_us"]["max"] == pytest.approx((cpu["isr_instructions"]["max"] + 22) / 64, rel=0.2)


def test_emulate_cli_cpu_errors(cli, table4_tree, tmp_path):
    r = cli("emulate", "--firmware", str(table4_tree), "--cpu", "cortex-m3", "--target", "s7-200")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--target" in r.stderr
    r = cli("emulate", "--firmware", str(table4_tree), "--cpu", "z80")
    assert r.returncode == 2 and "--cpu" in r.stderr and "Traceback" not in r.stderr
    r = cli("emulate", "--firmware", str(table4_tree), "--cpu", "cortex-m3", "--cpu-clock-hz", "0")
    assert r.returncode == 2 and "--cpu-clock-hz" in r.stderr


def test_missing_cross_compiler_is_one_line(cli, table4_tree, tmp_path, monkeypatch):
    fresh = tmp_path / "fw"
    shutil.copytree(table4_tree, fresh)
    (fresh / "main.c").write_text((fresh / "main.c").read_text() + "\n/* uncached */\n")
    env_cc = "/nonexistent/arm-none-eabi-gcc"
    import os
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "shapegen", "emulate", "--firmware", str(fresh), "--cpu",
                        "cortex-m3"], capture_output=True, text=True,
                       env={**os.environ, "SHAPEGEN_ARM_CC": env_cc})
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "cross compiler" in r.stderr and "Traceback" not in r.stderr


def test_monte_carlo_vcd_and_plot_with_the_image_in_the_loop(cli, table4_tree, tmp_path):
    r = cli("emulate", "--firmware", str(table4_tree), "--cpu", "cortex-m3", "--hold", "8",
            "--jitter-us", "300", "--runs", "3", "--plant", "lab", "--vcd", str(tmp_path / "r.vcd"),
            "--plot", str(tmp_path / "r.png"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["monte_carlo"]["runs"] == 3 and out["cpu"]["problem"] is None
    # jitter delays entries but loses nothing at 300 us on a 1 ms tick
    assert out["cpu"]["lost_interrupts"] == 0 and 0 < out["timing_error_s"]["max"] <= 300e-6 + 1e-9
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG" and "$var" in (tmp_path / "r.vcd").read_text()


def test_an_isr_longer_than_the_tick_loses_interrupts(tmp_path, table4):
    """At 1 MHz a 100 us tick leaves 100 cycles, less than the ISR takes: raises that find the
    NVIC's pending bit already set are lost, the core's clock falls behind, edges come late."""
    render_tree(np.asarray(table4[0]), np.asarray(table4[1]), {}, "psoc5lp", 100, tmp_path / "fw100b")
    tree = tmp_path / "fw100b"
    from emulator.operator import press_hold_release
    script, timer = press_hold_release(8.0), TimerModel(1e-4)
    host = PsocTarget(tree).run(script, 16.5, timer)
    slow = cm3_target.Cm3Target(tree, cpu_clock_hz=1e6).run(script, 16.5, timer)
    fast = cm3_target.Cm3Target(tree, cpu_clock_hz=64e6).run(script, 16.5, timer)
    assert _edges_equal(host, fast) is None and fast.info["cpu"]["lost_interrupts"] == 0
    cpu = slow.info["cpu"]
    assert cpu["lost_interrupts"] > 0.1 * cpu["timer_interrupts"]
    # every raise was served or lost (the last one may still be pending at the end)
    assert 0 <= cpu["timer_interrupts"] - (cpu["isr_entries"] + cpu["lost_interrupts"]) <= 1
    assert "lost" in cpu["problem"]
    t_host, t_slow = host.edges["run"][0], slow.edges["run"][0]
    assert t_slow.size and t_slow[-1] > t_host[min(t_slow.size, t_host.size) - 1] + 0.5
