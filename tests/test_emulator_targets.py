"""Both controller paths run the GENERATED artifacts and, with every disturbance at zero,
reproduce the ideal quantised command exactly: the PSoC core tick for tick, the S7-200 interrupt
strategy to the millisecond. The reference is computed here independently from the shaper file
(quantise to the tick, superpose press and release) — not from the emulator's own tables."""

import re
import shutil

import numpy as np
import pytest

from emulator.targets.psoc5lp import PsocTarget, RenderedShaper
from emulator.run import Setup, emulate
from emulator.targets.s7200 import S7Target
from emulator.timer import TimerModel
from shapegen.crc import table_crc
from shapegen.errors import UserError
from shapegen.shaping.grid import maneuver_toggles, quantise_to_ticks

TICK = 1e-3


def _ideal_ticks(times_s, amps, hold_s):
    ticks = quantise_to_ticks(times_s, TICK)
    t, a = maneuver_toggles(ticks.astype(float), amps, round(hold_s / TICK))
    return np.rint(t).astype(int), a


@pytest.fixture(scope="module")
def band_design():
    """A band-guaranteed UM command (V ≤ 5 % over the paper's ringing band, eq. 22), on the tick."""
    from shapegen.shaping.banddesign import design_band_command
    t, a, _ = design_band_command([[0.458620, 0.555420]], 0.05, 0.07, tick_s=TICK)
    assert t.size >= 5
    return np.asarray(t), np.asarray(a)


@pytest.fixture(scope="module")
def psoc_t4(table4):
    with RenderedShaper(*table4, {"kind": "paper table 4"}, "psoc5lp", 1000) as r:
        yield PsocTarget(r.directory)


@pytest.fixture(scope="module")
def s7_t4(table4):
    with RenderedShaper(*table4, {"kind": "paper table 4"}, "s7-200", 1000) as r:
        yield S7Target(r.directory)


def _check_exact(em, ideal_ticks, ideal_amps):
    t, lv = em.controller_edges["run"]
    assert np.array_equal(lv, np.cumsum(ideal_amps) > 0.5)
    np.testing.assert_array_equal(np.rint(t / TICK).astype(int), ideal_ticks)
    assert np.max(np.abs(t - ideal_ticks * TICK)) < 1e-9          # on the grid, not near it
    s = em.summary()
    assert s["timing_error_s"] == {"max": 0.0, "rms": 0.0}
    assert [e["time_s"] for e in s["edges"]] == [round(k * TICK, 9) for k in ideal_ticks]


@pytest.mark.parametrize("hold", [8.0, 9.4567])
def test_psoc_reproduces_table4_tick_for_tick(psoc_t4, table4, hold):
    em = emulate(psoc_t4, Setup(hold_s=hold))
    k, a = _ideal_ticks(*table4, np.ceil(hold / TICK - 1e-9) * TICK)
    _check_exact(em, k, a)
    assert em.lost_ticks == 0


def test_psoc_reproduces_a_band_guaranteed_design(band_design):
    with RenderedShaper(*band_design, {"kind": "band"}, "psoc5lp", 1000) as r:
        em = emulate(PsocTarget(r.directory), Setup(hold_s=5.0))
    _check_exact(em, *_ideal_ticks(*band_design, 5.0))


def test_s7_interrupt_strategy_reproduces_table4_to_the_ms(s7_t4, table4):
    for scan in ((1.0, 1.0), (8.0, 12.0)):
        em = emulate(s7_t4, Setup(hold_s=8.0, s7_strategy="interrupt", scan_ms=scan))
        _check_exact(em, *_ideal_ticks(*table4, 8.0))


def test_s7_interrupt_strategy_reproduces_a_band_guaranteed_design(band_design):
    with RenderedShaper(*band_design, {"kind": "band"}, "s7-200", 1000) as r:
        em = emulate(S7Target(r.directory), Setup(hold_s=5.0, s7_strategy="interrupt"))
    _check_exact(em, *_ideal_ticks(*band_design, 5.0))


def test_s7_scan_strategy_errors_grow_to_about_one_scan_and_no_further(s7_t4, table4):
    d_min, d_max = 8e-3, 12e-3
    k, _ = _ideal_ticks(*table4, 8.0)
    n = len(table4[0])
    worst = []
    for seed in range(3):
        em = emulate(s7_t4, Setup(hold_s=8.0, s7_strategy="scan", scan_ms=(8.0, 12.0)), seed=seed)
        t, _ = em.controller_edges["run"]
        err = t - k * TICK
        assert err.min() > 0 and err.max() <= 3 * d_max           # press wait + toggle wait
        for first in (0, n):                                      # press and release transitions
            rel = err[first:first + n] - err[first]
            assert rel.max() < d_max + (d_max - d_min)            # about one scan ...
            assert rel[-6:].max() < d_max + (d_max - d_min)       # ... and no growth along the table
            worst.append(rel.max())
        # the JSON reports the same split: each transition's detection latency, and the
        # toggle errors relative to it (the figure that affects the payload)
        s = em.summary()
        assert s["latency_s"]["press"] == pytest.approx(err[0], abs=1e-9)
        assert s["latency_s"]["release"] == pytest.approx(err[n], abs=1e-9)
        rel_all = np.concatenate([err[:n] - err[0], err[n:] - err[n]])
        assert s["toggle_error_s"]["max"] == pytest.approx(np.abs(rel_all).max(), abs=1e-9)
        assert s["toggle_error_s"]["max"] < d_max + (d_max - d_min) < s["timing_error_s"]["max"] + d_max
    assert max(worst) > 0.6 * d_min                               # the effect is real


def test_s7_interrupt_strategy_stays_within_a_ms_with_slow_scans(s7_t4, table4):
    k, _ = _ideal_ticks(*table4, 8.0)
    em = emulate(s7_t4, Setup(hold_s=8.0, s7_strategy="interrupt", scan_ms=(8.0, 12.0)), seed=4)
    t, _ = em.controller_edges["run"]
    assert np.max(np.abs(t - k * TICK)) <= 1e-3 + 1e-9


def test_psoc_jitter_and_lost_ticks(psoc_t4, table4):
    k, _ = _ideal_ticks(*table4, 8.0)
    em = emulate(psoc_t4, Setup(hold_s=8.0, timer=TimerModel(TICK, jitter_s=0.8e-3)), seed=2)
    err = em.controller_edges["run"][0] - k * TICK
    assert err.min() >= 0 and err.max() <= 0.8e-3 + 1e-12           # late, by at most J
    masked = TimerModel(TICK, mask_interval_s=0.5, mask_duration_min_s=2.5e-3, mask_duration_max_s=3.5e-3)
    em = emulate(psoc_t4, Setup(hold_s=8.0, timer=masked), seed=2)
    err = em.controller_edges["run"][0] - k * TICK
    assert em.lost_ticks > 20
    # each lost tick delays every later toggle of its transition by one period (the core counts
    # invocations); the release is seen on time again, so the slip restarts there
    n = len(table4[0])
    slip = 0.0
    for first in (0, n):
        e = err[first:first + n]
        assert np.all(np.diff(np.rint(e / TICK)) >= -3)          # whole ticks, ± the mask wait
        slip += e[-1] - e[0]
    # nearly all of the 16.3 s run lies inside one of the two transitions
    assert 0.8 * em.lost_ticks * TICK <= slip <= em.lost_ticks * TICK + 7e-3


def test_min_interval_80ms_reports_table4s_four_short_intervals(psoc_t4, table4):
    em = emulate(psoc_t4, Setup(hold_s=8.0, min_interval_s=0.080))
    times = table4[0]
    short = np.nonzero(np.diff(times) < 0.080)[0]
    assert short.size == 2                                         # the paper's 74 ms and 70 ms gaps
    v = em.summary()["interval_violations"]
    assert len(v) == 4
    press = [x for x in v if x["time_s"] < 8.0]
    release = [x for x in v if x["time_s"] >= 8.0]
    assert len(press) == 2 and len(release) == 2
    assert [x["time_s"] for x in press] == pytest.approx(times[short])
    assert [x["time_s"] for x in release] == pytest.approx(times[short] + 8.0)
    assert [x["interval_s"] for x in press] == pytest.approx(np.diff(times)[short])
    assert all(x["limit_s"] == 0.08 for x in v)


def test_a_hand_edited_tick_changes_the_emulation(table4, tmp_path):
    with RenderedShaper(*table4, {}, "psoc5lp", 1000) as r:
        d = tmp_path / "fw"
        shutil.copytree(r.directory, d)
    header = d / "shaper_table.h"
    text = header.read_text()
    assert "725u" in text
    ticks = quantise_to_ticks(table4[0], TICK).tolist()
    ticks[2] = 730
    edited = text.replace("725u", "730u", 1)
    # a stale CRC: the firmware would not start its tick interrupt, nor does the emulation
    header.write_text(edited)
    with pytest.raises(UserError, match="CRC"):
        PsocTarget(d)
    new_crc = table_crc(np.array(ticks))
    edited = re.sub(r"#define SG_TABLE_CRC\s+0x[0-9A-F]+u", f"#define SG_TABLE_CRC           0x{new_crc:04X}u",
                    edited)
    header.write_text(edited)
    em = emulate(PsocTarget(d), Setup(hold_s=8.0))
    t, _ = em.controller_edges["run"]
    assert round(t[2] / TICK) == 730 and round(t[2 + 25] / TICK) == 8730
    # judged against the table the directory was rendered from, the edit is a 5 ms error
    assert em.summary()["timing_error_s"]["max"] == pytest.approx(5e-3)


def test_not_a_rendered_directory(tmp_path):
    with pytest.raises(UserError, match="not a rendered"):
        PsocTarget(tmp_path)


def test_crystal_error_stretches_every_edge_in_proportion(psoc_t4, table4):
    ppm = -120.0                                       # a slow crystal: every tick is long
    em = emulate(psoc_t4, Setup(hold_s=8.0, timer=TimerModel(TICK, crystal_ppm=ppm)))
    t, _ = em.controller_edges["run"]
    # release seen on the first (slow) tick at or after 8 s real time
    release_tick = int(np.ceil(8.0 * (1 + ppm * 1e-6) / TICK - 1e-9))
    ticks = quantise_to_ticks(table4[0], TICK)
    k, _ = maneuver_toggles(ticks.astype(float), table4[1], release_tick)
    np.testing.assert_allclose(t, np.rint(k) * TICK / (1 + ppm * 1e-6), rtol=0, atol=1e-12)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(hold_ms=st.integers(min_value=1, max_value=20000))
def test_any_hold_early_or_late_gives_the_ideal_command(psoc_t4, table4, hold_ms):
    """Holds from 1 ms (an early release, deferred to the minimum safe hold) to 20 s."""
    hold = hold_ms * 1e-3
    em = emulate(psoc_t4, Setup(hold_s=hold))
    ticks = quantise_to_ticks(table4[0], TICK)
    release = max(hold_ms, int(ticks[-1]))             # Table 4's minimum safe hold is its duration
    assert psoc_t4.min_safe_hold_ticks == int(ticks[-1])
    k, a = maneuver_toggles(ticks.astype(float), table4[1], release)
    t, lv = em.controller_edges["run"]
    np.testing.assert_array_equal(np.rint(t / TICK).astype(int), np.rint(k).astype(int))
    assert np.array_equal(lv, np.cumsum(a) > 0.5)
