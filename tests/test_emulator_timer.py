"""Timer-interrupt model: closed forms for the ideal and crystal cases, bounds for jitter, and the
pending-flag rule for masked stretches (one request survives a masked stretch, the rest are lost)."""

import numpy as np
import pytest

from emulator.timer import TimerModel
from shapegen.errors import UserError


def test_ideal_timer_is_the_tick_grid():
    s = TimerModel(1e-3).schedule(-5, 1000)
    k = np.arange(-5, 995)
    assert s.lost_ticks == 0
    np.testing.assert_allclose(s.entry_s, k * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(s.hardware_tick, k)


def test_crystal_error_scales_the_period():
    ppm = 250.0
    s = TimerModel(1e-3, crystal_ppm=ppm).schedule(0, 20001)
    # after 20 000 ticks a fast crystal (+250 ppm) is 20 s * 250e-6 / (1 + 250e-6) early
    assert s.entry_s[-1] == pytest.approx(20.0 / (1 + ppm * 1e-6), rel=0, abs=1e-12)
    assert 20.0 - s.entry_s[-1] == pytest.approx(20.0 * 250e-6, rel=1e-3)


def test_uniform_jitter_is_late_and_bounded():
    J = 400e-6
    s = TimerModel(1e-3, jitter_s=J).schedule(0, 50000, np.random.default_rng(3))
    delay = s.entry_s - s.hardware_tick * 1e-3
    assert delay.min() >= 0.0 and delay.max() <= J + 1e-15
    assert delay.mean() == pytest.approx(J / 2, rel=0.02)          # U[0, J]
    assert np.all(np.diff(s.entry_s) >= 0)                         # ISRs are serialised


def test_masked_stretch_keeps_one_pending_request_and_loses_the_rest():
    T = 1e-3
    m = TimerModel(T, mask_interval_s=0.02, mask_duration_min_s=0.2e-3, mask_duration_max_s=4.5e-3)
    s = m.schedule(0, 20000, np.random.default_rng(7))
    hw = np.arange(20000) * T
    masks = s.masks_s
    assert masks.shape[0] > 100
    # independent count: hardware ticks inside each masked stretch; all but the first are lost
    inside = [(np.count_nonzero((hw >= a) & (hw < b))) for a, b in masks]
    assert s.lost_ticks == sum(max(n - 1, 0) for n in inside)
    assert s.entry_s.size == 20000 - s.lost_ticks
    # the surviving request of a masked stretch runs when the mask ends
    for (a, b), n in zip(masks[:50], inside[:50]):
        if n:
            first = np.argmax(s.entry_s >= a - 1e-15)
            assert s.entry_s[first] == pytest.approx(b, abs=1e-15)


def test_masks_shorter_than_a_tick_lose_nothing():
    m = TimerModel(1e-3, mask_interval_s=0.05, mask_duration_min_s=0.1e-3, mask_duration_max_s=0.9e-3)
    s = m.schedule(0, 30000, np.random.default_rng(1))
    merged_long = np.count_nonzero(np.diff(s.masks_s, axis=1) >= 1e-3)
    assert s.lost_ticks <= merged_long          # only merged stretches can exceed a period


@pytest.mark.parametrize("kw", [dict(jitter_s=-1e-6), dict(period_s=0.0), dict(jitter_kind="gauss"),
                                dict(mask_duration_min_s=2e-3, mask_duration_max_s=1e-3)])
def test_bad_timer_parameters(kw):
    base = dict(period_s=1e-3)
    base.update(kw)
    with pytest.raises(UserError):
        TimerModel(**base)
