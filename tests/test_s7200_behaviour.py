"""The generated listings executed on the engine users get (the native one,
tests/_s7200_shared.LISTING_ENGINE): the ideal quantised command, scan effects bounded by one
scan, and the operator logic / safety behaviour of the PSoC core."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from _s7200_shared import ideal_edges, level_at, listing, run_edges, run_generated, table4_ticks
from shapegen.shaping.grid import min_safe_hold

PRESS_S = 1.0


@pytest.fixture(scope="module")
def t4(reference_dir):
    return table4_ticks(reference_dir)[0]


@pytest.fixture(scope="module")
def listings(t4):
    return {s: listing(t4, s) for s in ("interrupt", "scan")}


def _maneuver(text, press=PRESS_S, hold=8.0, t_end=None, direction="joy_fwd", **kw):
    ev = [(press, direction, 1), (press + hold, direction, 0)]
    return run_generated(text, ev, t_end or press + hold + 9.0, **kw)


def _never_both_directions(r):
    t_all = sorted({t for t, _, _ in r.edges})
    return all(not (level_at(r, "dir_fwd", t) and level_at(r, "dir_rev", t)) for t in t_all)


def test_interrupt_strategy_reproduces_ideal_command_exactly(listings, t4):
    r = _maneuver(listings["interrupt"])
    t_run, lv = run_edges(r)
    ideal_t, ideal_a = ideal_edges(t4, PRESS_S, 8.0)
    assert len(t_run) == len(ideal_t) == 2 * len(t4)
    np.testing.assert_array_equal(np.rint(t_run * 1e3), np.rint(ideal_t * 1e3))   # to the ms
    assert np.max(np.abs(t_run - ideal_t)) < 1e-9                                 # on the grid
    assert list(lv) == list(ideal_a > 0)
    # the direction relay closes with the press and opens with the last release toggle
    assert r.output_edges("dir_fwd") == [(pytest.approx(1.0), True),
                                         (pytest.approx(1.0 + 8.0 + t4[-1] / 1e3), False)]
    assert r.output_edges("dir_rev") == []


def test_interrupt_strategy_press_off_grid_and_slow_scans(listings, t4):
    """The press between two ticks: every edge moves by the same sub-tick delay, and the scan
    time does not matter (8-12 ms scans, 2 us per instruction)."""
    press = 1.0004
    for kw in ({}, {"scan_ms": (8.0, 12.0), "seed": 3, "instruction_us": 2.0}):
        r = _maneuver(listings["interrupt"], press=press, **kw)
        t_run, _ = run_edges(r)
        ideal_t, _ = ideal_edges(t4, press, 8.0)
        err = t_run - ideal_t
        assert err.min() >= 0 and err.max() <= 1.0e-3 + 2e-4, err.max()
        # no drift: all errors within a few instruction times of each other
        assert err.max() - err.min() < 2e-4


def test_scan_strategy_error_bounded_by_one_scan(listings, t4):
    """Scan strategy, 8-12 ms scans: the press waits for the next input read (< 1 scan); after
    that a toggle is seen by the first scan whose program runs after its instant (< 1 scan late)
    and written at that scan's end. Relative to its transition's first edge a toggle is thus late
    by less than one scan plus the scan-to-scan spread (and early by < 1 ms: a 1 ms timer started
    inside a millisecond times up to 1 ms short) — and no further, however long the table."""
    d_min, d_max = 8e-3, 12e-3
    worst_rel = []
    for seed in range(3):
        r = _maneuver(listings["scan"], scan_ms=(8.0, 12.0), seed=seed)
        t_run, lv = run_edges(r)
        ideal_t, ideal_a = ideal_edges(t4, PRESS_S, 8.0)
        assert list(lv) == list(ideal_a > 0)
        err = t_run - ideal_t
        assert err.min() > 0 and err.max() <= 3 * d_max
        for k in (0, len(t4)):
            rel = (t_run[k:k + len(t4)] - t_run[k]) - (ideal_t[k:k + len(t4)] - ideal_t[k])
            assert rel.min() > -(d_max - d_min) - 1e-3 and rel.max() < d_max + (d_max - d_min)
            worst_rel.append(rel.max())
            # no growth along the table: the last toggles are no later than the first ones
            assert rel[-6:].max() < d_max + (d_max - d_min)
    # ... and the effect is real: it reaches most of a scan
    assert max(worst_rel) > 0.6 * d_min


def test_scan_strategy_exact_on_1ms_scans_up_to_the_scan_grain(listings, t4):
    r = _maneuver(listings["scan"], scan_ms=(1.0, 1.0))
    t_run, _ = run_edges(r)
    ideal_t, _ = ideal_edges(t4, PRESS_S, 8.0)
    assert np.max(np.abs(t_run - ideal_t)) <= 2e-3 + 1e-9


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_estop_mid_sequence(listings, strategy):
    kw = {} if strategy == "interrupt" else {"scan_ms": (8.0, 12.0)}
    ev = [(1.0, "joy_fwd", 1), (1.5, "safety_ok", 0), (1.7, "safety_ok", 1),
          (3.0, "joy_fwd", 0), (3.5, "joy_fwd", 1), (3.6, "joy_fwd", 0)]
    r = run_generated(listings[strategy], ev, 14.0, **kw)
    # run and direction off immediately (interrupt: that tick; scan: LDNI/RI, within one scan)
    off = [t for t, n, lv in r.edges if not lv and n in ("run", "dir_fwd") and 1.5 <= t < 1.7]
    assert off and max(off) - 1.5 <= (1e-3 if strategy == "interrupt" else 12e-3) + 1e-9
    for t in (1.6, 2.0, 2.9, 3.2):
        assert not level_at(r, "run", t) and not level_at(r, "dir_fwd", t)
    # joystick still held after the safety relay closed: locked out until neutral (3.0 s);
    # the next press (3.5 s, same direction) is a fresh maneuver
    assert level_at(r, "run", 3.55) and level_at(r, "dir_fwd", 3.55)
    assert _never_both_directions(r)


def test_early_release_is_deferred_to_min_safe_hold(listings, t4):
    msh_s = np.ceil(min_safe_hold(t4)) / 1e3
    r = _maneuver(listings["interrupt"], hold=2.0, t_end=20.0)
    t_run, _ = run_edges(r)
    ideal_t, _ = ideal_edges(t4, PRESS_S, msh_s)   # as if held for the min safe hold
    np.testing.assert_allclose(t_run, ideal_t, atol=1e-9)


@pytest.mark.parametrize("strategy", ["interrupt", "scan"])
def test_both_joystick_directions_is_neutral(listings, t4, strategy):
    kw = {} if strategy == "interrupt" else {"scan_ms": (1.0, 1.0)}
    both = run_generated(listings[strategy], [(0.5, "joy_fwd", 1), (0.5, "joy_rev", 1)], 3.0, **kw)
    assert both.edges == []                      # both pressed from standstill: nothing moves
    ev = [(1.0, "joy_fwd", 1), (9.0, "joy_rev", 1)]   # the other direction added: a release
    r = run_generated(listings[strategy], ev, 20.0, **kw)
    ref = run_generated(listings[strategy], [(1.0, "joy_fwd", 1), (9.0, "joy_fwd", 0)], 20.0, **kw)
    assert r.edges == ref.edges
    assert not any(n == "dir_rev" for _, n, _ in r.edges)


def test_reversal_waits_for_standstill_and_dead_time(listings, t4):
    ev = [(1.0, "joy_fwd", 1), (9.0, "joy_fwd", 0), (9.0, "joy_rev", 1), (30.0, "joy_rev", 0)]
    r = run_generated(listings["interrupt"], ev, 45.0)
    fwd_off = r.output_edges("dir_fwd")[-1]
    rev_on = r.output_edges("dir_rev")[0]
    assert fwd_off[1] is False and rev_on[1] is True
    assert fwd_off[0] == pytest.approx(9.0 + t4[-1] / 1e3)          # standstill
    assert rev_on[0] - fwd_off[0] == pytest.approx(0.200, abs=1e-9)  # + the 200 ms dead time
    assert _never_both_directions(r)


def test_unshaped_mode_latched_at_press(listings):
    ev = [(0.0, "shaped", 0), (1.0, "joy_fwd", 1), (1.5, "shaped", 1), (3.0, "joy_fwd", 0)]
    r = run_generated(listings["interrupt"], ev, 5.0)
    assert r.output_edges("run") == [(pytest.approx(1.0), True), (pytest.approx(3.0), False)]
    ev = [(1.0, "joy_fwd", 1), (1.5, "shaped", 0), (10.0, "joy_fwd", 0)]   # shaped, switched later
    assert len(run_generated(listings["interrupt"], ev, 20.0).output_edges("run")) == 50


def test_learned_hold_matches_the_core_estimator(listings, t4):
    """Paper 4.3: the mean of the first holds (learned in V memory, VD30)."""
    holds = [8.0, 10.0, 9.0]
    ev, t = [], 1.0
    for h in holds:
        ev += [(t, "joy_fwd", 1), (t + h, "joy_fwd", 0)]
        t += h + t4[-1] / 1e3 + 1.0
    r = run_generated(listings["interrupt"], ev, t)
    v = r.memory["V"]
    learned, n, last = (struct.unpack(">i", v[a:a + 4])[0] for a in (30, 34, 38))
    expect = 0
    for k, h in enumerate(holds, 1):                 # L += (h - L) / min(k, 4), integer ticks
        d = int(h * 1000) - expect
        expect += int(d / k)
    assert (n, last, learned) == (3, 9000, expect)


@pytest.mark.parametrize("tick_ms", [10, 100])
def test_coarser_ticks(reference_dir, tick_ms):
    """At 10 / 100 ms: SMB34 = tick (interrupt strategy, exact on its grid) and the 10 / 100 ms
    TON timers T33/T97, T37/T101 (scan strategy, updated at scan start / on execution).
    Table 4 at 10 ms; at 100 ms it merges toggles, so a coarser UM command (0.5, 1.2, 2.0, 2.6 s)."""
    if tick_ms == 10:
        ticks, _ = table4_ticks(reference_dir, tick_ms * 1e-3)
    else:
        ticks = np.array([0, 5, 12, 20, 26])
    irq = listing(ticks, "interrupt", tick_us=tick_ms * 1000)
    assert f"MOVB   {tick_ms}, SMB34" in irq
    press = 1.0
    r = _maneuver(irq, press=press)
    t_run, _ = run_edges(r)
    ideal_t, _ = ideal_edges(ticks, press, 8.0, tick_ms * 1e-3)
    np.testing.assert_allclose(t_run, ideal_t, atol=1e-9)
    scan = listing(ticks, "scan", tick_us=tick_ms * 1000)
    assert ("T33" in scan and "T97" in scan) if tick_ms == 10 else ("T37" in scan and "T101" in scan)
    r = _maneuver(scan, press=press, scan_ms=(3.0, 5.0), seed=1)
    t_run, _ = run_edges(r)
    err = t_run - ideal_t
    assert len(t_run) == len(ideal_t)
    assert err.min() > -tick_ms * 1e-3 - 1e-9 and err.max() < tick_ms * 1e-3 + 3 * 5e-3


def test_hand_edited_instant_changes_the_execution(listings, t4):
    """The listing is the program: editing MOVW +725 moves that toggle (and only it)."""
    edited = listings["interrupt"].replace("MOVW   +725, VW104", "MOVW   +730, VW104")
    assert edited != listings["interrupt"]
    a, _ = run_edges(_maneuver(listings["interrupt"]))
    b, _ = run_edges(_maneuver(edited))
    moved = np.nonzero(np.abs(b - a) > 1e-9)[0]
    assert list(moved) == [2, len(t4) + 2]
    np.testing.assert_allclose(b[moved] - a[moved], 5e-3, atol=1e-9)
