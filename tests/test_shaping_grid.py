"""shapegen.shaping.grid: the tick grid's rules, each against an independent evaluation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from shapegen.errors import UserError
from shapegen.shaping.grid import (descend_on_grid, min_gap_ticks, open_gaps, optimise_on_grid,
                                   parse_tick_us, quantisation_report, quantise_to_ticks,
                                   table_quantisation_report, tick_seconds, ticks_to_cover)
from shapegen.shaping.sensitivity import residual_vibration


@pytest.mark.parametrize("duration, tick, expected", [
    (0.3, 0.1, 3),            # 0.3 / 0.1 = 2.9999999999999996 in floating point: still 3 ticks
    (0.7, 0.1, 7), (7e-3, 1e-3, 7), (0.30001, 0.1, 4), (0.0, 1e-3, 0), (5.0 * 1e3, 1000, 5),
])
def test_ticks_to_cover_never_shortens(duration, tick, expected):
    assert ticks_to_cover(duration, tick) == expected
    assert ticks_to_cover(duration, tick) * tick >= duration - 1e-9 * tick


def test_min_gap_is_at_least_one_tick():
    assert min_gap_ticks(0.0, 1e-3) == 1
    assert min_gap_ticks(0.2, 1e-3) == 200 and min_gap_ticks(0.2001, 1e-3) == 201


@pytest.mark.parametrize("text", ["0", "-5", "1.5", "nan", "inf", "ms"])
def test_one_tick_validator(text):
    with pytest.raises(UserError, match="^tick_us: ") as err:    # the CLI names it --tick-us
        parse_tick_us(text)
    assert err.value.param == "tick_us"
    with pytest.raises(UserError, match="^tick_us: "):
        tick_seconds(text)


def test_tick_validator_accepts_whole_microseconds():
    assert parse_tick_us("1000") == 1000 and parse_tick_us(100000.0) == 100000
    assert tick_seconds("10000") == pytest.approx(0.01)


def test_open_gaps_only_delays():
    k = open_gaps([0, 3, 4, 4, 20], 3)
    assert k.tolist() == [0, 3, 6, 9, 20]


def _moves(n):
    singles = [((i,), (s,)) for i in range(1, n) for s in (1, -1, 2, -2)]
    pairs = [((i, j), s) for i, j in itertools.combinations(range(1, n), 2)
             for s in itertools.product((1, -1), repeat=2)]
    return singles + pairs


@pytest.mark.parametrize("pair_moves, first_step_only", [(True, False), (False, True), (False, False)])
def test_descent_stops_at_a_local_minimum_of_its_moves(pair_moves, first_step_only):
    rng = np.random.default_rng(3)
    target = np.array([0, 7, 9, 30, 41], float)
    weights = rng.uniform(0.5, 2.0, target.size)

    def cost(k):
        return float(np.sum(weights * (k - target) ** 2) + 3.0 * abs(k[2] - k[1] - 5))

    start = np.array([0, 12, 15, 22, 50])
    ticks, best = descend_on_grid(start, cost, min_gap=3, pair_moves=pair_moves,
                                  first_step_only=first_step_only, max_sweeps=500)
    assert ticks[0] == 0 and np.all(np.diff(ticks) >= 3)
    assert best == cost(ticks) < cost(start)
    # brute force: no allowed move of the move set lowers the cost any further
    moves = _moves(ticks.size) if pair_moves else _moves(ticks.size)[:4 * (ticks.size - 1)]
    for idx, step in moves:
        trial = ticks.copy()
        trial[list(idx)] += step
        if np.all(np.diff(trial) >= 3):
            assert cost(trial) >= best - 1e-12, (idx, step)


def test_optimised_grid_command_beats_rounding(table4):
    t, a = table4
    tick, bands = 0.01, [(0.085449, 0.146484), (0.458620, 0.555420)]
    ticks, worst = optimise_on_grid(t, a, tick, bands)
    f = np.concatenate([np.linspace(lo, hi, 801) for lo, hi in bands])
    assert worst == pytest.approx(float(np.max(residual_vibration(ticks * tick, a, f))), rel=1e-12)
    rounded = np.max(residual_vibration(quantise_to_ticks(t, tick) * tick, a, f))
    assert worst <= rounded and ticks[0] == 0 and np.all(np.diff(ticks) >= 1)


def test_both_report_layouts_state_the_same_rounding(table4):
    t, a = table4
    tick = 1e-3
    ticks = quantise_to_ticks(t, tick)
    design = quantisation_report(t, a, tick, [(0.085449, 0.146484)])
    table = table_quantisation_report(t, ticks, tick, {"basis": "test", "frequencies_hz": [0.116],
                                                       "bands_hz": [(0.085449, 0.146484)]})
    err = ticks * tick - t
    assert design["rounded"]["ticks"] == ticks.tolist()
    assert design["rounded"]["max_shift_s"] == table["max_abs_error_s"] == float(np.max(np.abs(err)))
    assert table["max_abs_error_s"] <= tick / 2 + 1e-12
    np.testing.assert_array_equal(table["toggle_error_s"], err)
    v_q = float(residual_vibration(ticks * tick, a, 0.116))
    assert table["frequencies"][0]["v_quantised"] == pytest.approx(v_q, rel=1e-12)
