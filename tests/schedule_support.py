"""Shared helpers of the hoist-schedule emulation tests (test_emulator_schedule.py for the
PSoC, test_s7200_schedule.py for the S7-200)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

from emulator import params as P
from emulator.run import Setup
from emulator.targets.psoc5lp import PsocTarget, RenderedSchedule, RenderedShaper
from emulator.targets.s7200 import RenderedS7Schedule, S7Target
from shapegen.dynamics.crane import CraneParameters


def crane_setup(length_m: float) -> Setup:
    """What `shapegen emulate --plant crane --length L` runs: the emulator's default parameters
    (R 1.5 m, 2 m/s, its speed drive)."""
    prm = P.load_params(None)
    return Setup(plant="crane", drive=P.speed_drive(prm, float(prm["crane"]["speed_m_s"])),
                 crane=replace(CraneParameters(), hoisting_length_m=length_m,
                               offset_m=float(prm["crane"]["offset_m"])))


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
