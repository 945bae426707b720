"""V as the payload receives it through the speed drive (emulator.schedule_study.drive_residual_vibration):
the ideal drive gives the command's own V (Singer–Seering, shaping.sensitivity), a drive that
cannot finish a pulse gives more, and a drive that always settles between toggles keeps a ZV
shaper's zero (a settled step response only delays and low-passes every impulse alike)."""

from __future__ import annotations

import numpy as np
import pytest

from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.shapers import um_zv

from emulator.plants.crane import SpeedDrive
from emulator.schedule_study import drive_residual_vibration


def test_ideal_drive_is_the_impulse_model():
    t, a = um_zv(0.5, 0.0)
    f = np.linspace(0.3, 0.7, 9)
    np.testing.assert_allclose(drive_residual_vibration(t, a, f, SpeedDrive(2.0)),
                               residual_vibration(t, a, f), atol=1e-9)


def test_a_settling_drive_keeps_the_zero_and_an_unsettled_one_loses_it():
    f0 = 0.5
    t, a = um_zv(f0, 0.0)                       # pulses of 1/(6 f0) = 0.33 s and 0.67 s
    settled = SpeedDrive(2.0, 10.0, 20.0)       # 0.2 s ramp + 8 ms lag: done well within a pulse
    assert drive_residual_vibration(t, a, [f0], settled)[0] < 1e-3
    slow = SpeedDrive(2.0, 5.0, 2.0)            # 0.4 s ramp: the 0.33 s pulse never reaches speed
    assert drive_residual_vibration(t, a, [f0], slow)[0] > 0.02
    assert residual_vibration(t, a, [f0])[0] == pytest.approx(0.0, abs=1e-12)


def test_the_closed_form_is_the_sampled_integral_of_the_drive_velocity():
    # a 0.2 s pulse train through the emulator's default drive (10 m/s², 5 Hz), against
    # Σ Δv e^{−jωt} of the velocity sampled every 0.1 ms
    t = np.array([0.0, 0.2, 0.4, 0.6, 1.1, 1.3, 2.0])
    a = np.array([1.0, -1, 1, -1, 1, -1, 1])
    drive = SpeedDrive(2.0, 10.0, 5.0)
    f = np.array([0.1, 0.3, 0.55])
    prof = drive.profile(t, np.cumsum(a), t[-1] + 3.0 + drive.settle_s())
    g = np.arange(0.0, prof.t_end_s, 1e-4)
    _, v = prof.kinematics(g)
    dv = np.diff(v, prepend=0.0)
    sampled = np.abs(np.exp(-2j * np.pi * np.outer(f, g)) @ dv) / 2.0
    np.testing.assert_allclose(drive_residual_vibration(t, a, f, drive), sampled, rtol=2e-3)
