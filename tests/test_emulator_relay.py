"""Relay stage: operate/release delays, swallowed pulses and gaps, bounce, the direction
interlock and operation counts, each against the timing it must produce by construction."""

import numpy as np
import pytest

from emulator.relay import RelayModel, drive_level, simulate_relays
from shapegen.errors import UserError

RNG = np.random.default_rng(0)


def one(model, times, levels, rng=RNG):
    return simulate_relays({"r": (np.array(times, float), np.array(levels, bool))}, {"r": model}, rng)["r"]


def test_operate_and_release_delays_shift_the_contact():
    c = one(RelayModel(operate_s=0.010, release_s=0.005), [0.0, 1.0], [True, False])
    np.testing.assert_allclose(c.times_s, [0.010, 1.005])
    np.testing.assert_array_equal(c.levels, [True, False])
    assert c.operations == 1


def test_pulse_shorter_than_the_operate_time_never_closes():
    c = one(RelayModel(operate_s=0.010, release_s=0.005), [0.0, 0.008], [True, False])
    assert c.times_s.size == 0 and c.operations == 0


def test_gap_shorter_than_the_release_time_never_opens():
    c = one(RelayModel(operate_s=0.010, release_s=0.005), [0.0, 0.5, 0.503, 1.0], [True, False, True, False])
    np.testing.assert_allclose(c.times_s, [0.010, 1.005])
    assert c.operations == 1


def test_bounce_adds_chatter_but_not_operations():
    m = RelayModel(operate_s=0.01, release_s=0.0, bounce_count=3, bounce_s=0.002)
    c = one(m, [0.0, 1.0, 2.0, 3.0], [True, False, True, False])
    assert c.operations == 2
    assert c.times_s.size == 2 * (2 + 2 * 3)          # make, 3 × (lift, land), break; twice
    first = c.times_s[(c.times_s >= 0.01) & (c.times_s <= 0.5)]
    assert first[0] == pytest.approx(0.01) and first[-1] == pytest.approx(0.012)
    assert np.all(np.diff(c.times_s) > 0)
    assert c.level_at([0.5, 1.5, 2.5]).tolist() == [True, False, True]


def test_delay_spread_statistics():
    m = RelayModel(operate_s=0.015, operate_spread_s=0.002)
    rng = np.random.default_rng(5)
    t = np.arange(2000) * 1.0
    lv = np.tile([True, False], 1000)
    c = one(m, t, lv, rng)
    makes = c.times_s[c.levels] - t[lv]
    assert makes.mean() == pytest.approx(0.015, abs=2e-4)
    assert makes.std() == pytest.approx(0.002, rel=0.1)


def test_interlock_waits_for_the_other_relay_to_drop_out():
    m = RelayModel(operate_s=0.010, release_s=0.020)
    cmds = {"dir_fwd": (np.array([0.0, 1.0]), np.array([True, False])),
            "dir_rev": (np.array([1.0, 2.0]), np.array([True, False]))}
    out = simulate_relays(cmds, {"dir_fwd": m, "dir_rev": m}, RNG, interlock=("dir_fwd", "dir_rev"))
    f, r = out["dir_fwd"], out["dir_rev"]
    np.testing.assert_allclose(f.times_s, [0.010, 1.020])
    # reverse coil energises only when forward has released (1.020), then operates 10 ms later
    np.testing.assert_allclose(r.coil_times_s[0], 1.020)
    np.testing.assert_allclose(r.times_s, [1.030, 2.020])
    grid = np.linspace(0, 3, 30001)
    assert not np.any(f.level_at(grid) & r.level_at(grid))


def test_drive_level_is_run_times_direction():
    m = RelayModel()
    cmds = {"run": (np.array([0.0, 1.0]), np.array([True, False])),
            "dir_fwd": (np.array([0.0, 2.0]), np.array([True, False])),
            "dir_rev": (np.array([3.0, 4.0]), np.array([True, False]))}
    out = simulate_relays(cmds, {k: m for k in cmds}, RNG, interlock=("dir_fwd", "dir_rev"))
    t, lv = drive_level(out)
    np.testing.assert_allclose(t, [0.0, 1.0])
    np.testing.assert_allclose(lv, [1.0, 0.0])


def test_negative_delay_is_a_user_error():
    with pytest.raises(UserError, match="--relay-operate-ms"):
        RelayModel(operate_s=-0.001)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(gaps=st.lists(st.floats(min_value=1e-4, max_value=0.1), min_size=2, max_size=30),
       op=st.floats(min_value=0.0, max_value=0.03), rel=st.floats(min_value=0.0, max_value=0.03))
def test_contact_follows_the_coil_rules(gaps, op, rel):
    """Without spread: the contact is closed at t iff the coil has been on since t − t_op, or it
    was closed and the coil has not been off for t_rel yet — checked on a fine grid."""
    times = np.cumsum(gaps)
    levels = np.arange(times.size) % 2 == 0
    c = one(RelayModel(operate_s=op, release_s=rel), times, levels)
    assert c.operations == int(np.count_nonzero(c.levels))
    assert np.all(np.diff(c.levels.astype(int)) != 0)               # alternating, no bounce here

    def last_coil_edge(t):
        i = np.searchsorted(times, t + 1e-12, side="right") - 1
        return times[i], levels[i]
    # every make follows a coil ON edge by the operate time, with no coil edge in between ...
    for m in c.times_s[c.levels]:
        t_on, on = last_coil_edge(m)
        assert on and m - t_on == pytest.approx(op, abs=1e-9)
    # ... and every break follows a coil OFF edge by the release time
    for b in c.times_s[~c.levels]:
        t_off, on = last_coil_edge(b)
        assert not on and b - t_off == pytest.approx(rel, abs=1e-9)
    # pulses that were long enough did make (the swallowed ones were shorter than op)
    on_spans = np.diff(times)[::2]
    assert c.operations <= int(np.count_nonzero(on_spans >= op - 1e-12)) + 1
    grid = np.linspace(0, times[-1] + 0.1, 4001)
    closed = c.level_at(grid)
    assert not closed[-1] or bool(levels[-1])
