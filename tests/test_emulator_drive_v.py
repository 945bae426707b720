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


# ---- machine_check: every table of a schedule through relays and drive ----------------------

def test_machine_check_on_the_ideal_actuator_is_each_tables_own_v_and_relays_shift_its_edges(hoist_schedule):
    """Independent references: on velocity steps with no relay delay a table's V is the
    impulse model's (residual_vibration); equal operate and release delays only shift the
    command in time (|V| unchanged); unequal ones change the pulse widths, which is the impulse
    model of the shifted instants."""
    from emulator.schedule_study import machine_check
    doc = hoist_schedule(3)
    entries = [doc["fallback"]] + doc["segments"]

    def own_v(entry, shift_on=0.0, shift_off=0.0):
        t = np.array([i["time_s"] for i in entry["impulses"]])
        a = np.array([i["amplitude"] for i in entry["impulses"]])
        t = t + np.where(a > 0, shift_on, shift_off)
        return [float(np.max(residual_vibration(t, a, np.linspace(lo, hi, 41)))) for lo, hi in entry["bands_hz"]]
    ideal = machine_check(doc, SpeedDrive(2.0), 0.05)
    assert [t["table"] for t in ideal["tables"]] == ["fallback", "segment 1", "segment 2", "segment 3"]
    for row, entry in zip(ideal["tables"], entries):
        np.testing.assert_allclose(row["worst_v_per_band"], own_v(entry), atol=1e-9)
        np.testing.assert_allclose(row["velocity_step_v_per_band"], own_v(entry), atol=1e-9)
        assert row["pass"] == (max(own_v(entry)) <= 0.05)
    same = machine_check(doc, SpeedDrive(2.0), 0.05, 0.010, 0.010)
    for a, b in zip(same["tables"], ideal["tables"]):
        np.testing.assert_allclose(a["worst_v_per_band"], b["worst_v_per_band"], atol=1e-9)
    skew = machine_check(doc, SpeedDrive(2.0), 0.05, 0.010, 0.005)
    for row, entry in zip(skew["tables"], entries):
        np.testing.assert_allclose(row["worst_v_per_band"], own_v(entry, 0.010, 0.005), atol=1e-9)
    assert ideal["drive"] == {"speed_m_s": 2.0, "accel_limit_m_s2": None, "bandwidth_hz": None,
                              "ramp_s": 0.0, "settle_s": 0.0}


def test_the_default_drive_lifts_the_schedules_v_and_a_faster_ramp_gives_it_back(hoist_schedule):
    """The emulator's default drive (10 m/s² ramp: 0.2 s to 2 m/s, the design's shortest
    interval; 5 Hz loop) makes a 0.2 s pulse end before the trolley reaches speed: V rises
    above the 5 % the design guarantees on velocity steps; at 40 m/s² and 20 Hz (50 ms ramp,
    8 ms lag) every table is within 0.3 % (absolute) of its velocity-step V."""
    from emulator.schedule_study import machine_check
    doc = hoist_schedule(3)
    slow = machine_check(doc, SpeedDrive(2.0, 10.0, 5.0), 0.05)
    assert slow["failures"] >= 1 and slow["drive"]["ramp_s"] == pytest.approx(0.2)
    assert max(max(t["worst_v_per_band"]) for t in slow["tables"]) > 0.06
    fast = machine_check(doc, SpeedDrive(2.0, 40.0, 20.0), 0.05)
    for t in fast["tables"]:
        np.testing.assert_allclose(t["worst_v_per_band"], t["velocity_step_v_per_band"], atol=3e-3)
