"""Shared helpers of the hoist-schedule emulation tests (test_emulator_schedule.py for the
PSoC, test_s7200_schedule.py for the S7-200)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

from emulator import params as P
from emulator.plants.crane import SpeedDrive
from emulator.run import Setup, emulate
from emulator.targets.psoc5lp import PsocTarget, RenderedSchedule, RenderedShaper
from emulator.targets.s7200 import RenderedS7Schedule, S7Target
from shapegen.dynamics.crane import CraneParameters
from shapegen.firmware.render import render_schedule_tree
from shapegen.firmware.schedule import HoistEncoder


def psoc_schedule_tree(doc: dict, out, max_age_ms: float = 20.0, source: str = "sched3.json",
                       tick_us: int = 1000):
    """``doc`` rendered for the PSoC 5LP into ``out`` (returned), the hoist reading stale after
    ``max_age_ms``."""
    render_schedule_tree(doc, "psoc5lp", tick_us, out, hoist=HoistEncoder(max_age_ms=max_age_ms),
                         source=source)
    return out


def assert_runs_the_fallback(status: dict, reason: str) -> None:
    """``bench status`` (JSON) of a scheduled controller whose hoist reading is faulty."""
    assert status["segment"] == 0 and status["schedule"]["fallback_in_use"], status
    assert status["schedule"]["fallback_reason"] == reason and status["hoisting_length_m"] is None


def crane_setup(length_m: float) -> Setup:
    """What `shapegen emulate --plant crane --length L` runs: the emulator's default parameters
    (R 1.5 m, 2 m/s, its speed drive)."""
    prm = P.load_params(None)
    return Setup(plant="crane", drive=P.speed_drive(prm, float(prm["crane"]["speed_m_s"])),
                 crane=replace(CraneParameters(), hoisting_length_m=length_m,
                               offset_m=float(prm["crane"]["offset_m"])))


def scheduled_vs_fixed(controllers, length_m: float):
    """(the scheduled run, the fixed run) of the pair of :func:`scheduled_and_fixed` on the
    crane at ``length_m``. At a hold neither controller stretches (the fixed 9.4 s command
    cannot release before its end, its minimum safe hold), both release at the same instant and
    travel as far; on the actuator the commands are designed for (velocity steps): the
    emulator's default drive (10 m/s², 5 Hz) cannot finish a 0.2 s pulse and adds its own
    residual to both."""
    scheduled, fixed = controllers
    hold = max(fixed.min_safe_hold_ticks, scheduled.min_safe_hold_ticks) * fixed.tick_s
    setup = replace(crane_setup(length_m), hold_s=max(8.0, hold), drive=SpeedDrive(2.0))
    return (emulate(scheduled, setup, seed=0, keep_response=False),
            emulate(fixed, setup, seed=0, keep_response=False))


@contextmanager
def scheduled_and_fixed(schedule_doc: dict, target: str, tick_us: int = 1000):
    """(the scheduled controller, the fixed full-envelope one) for ``target``: the schedule
    rendered whole, and its fallback's impulses rendered alone as an ordinary command."""
    render, controller = ((RenderedSchedule, PsocTarget) if target == "psoc5lp"
                          else (RenderedS7Schedule, S7Target))
    sched = render(schedule_doc, tick_us)
    imps = schedule_doc["fallback"]["impulses"]
    fixed = RenderedShaper([i["time_s"] for i in imps], [i["amplitude"] for i in imps],
                           {"bands_hz": schedule_doc["fallback"]["bands_hz"]}, target, tick_us)
    try:
        yield controller(sched.directory), controller(fixed.directory)
    finally:
        sched.cleanup()
        fixed.cleanup()
