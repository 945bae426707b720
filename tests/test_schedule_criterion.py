"""Issue 15's criterion on the emulator: at the demo's 25 configurations (ℓ 10-30 m × R
1.295-3.295 m, 5 × 5) the scheduled controller (the generated schedule firmware, its hoist
encoder fed ℓ) leaves no more than 110 % of the fixed controller's residual sway, and less on
average; the Monte Carlo over ℓ and R is a function of its seed; hoisting during the move costs
the latched segment more the faster the hoist runs, and nothing at zero speed.

The schedule is the demo's (default crane, V ≤ 5 %, ≥ 0.2 s, 2 % band margin, on the 1 ms
tick, auto over ≤ 4 segments). The plant is the nonlinear crane behind the actuator the
commands are designed for (velocity steps, :class:`SpeedDrive` without limits); both
controllers are judged at one hold that neither stretches (the fixed 9.8 s command cannot
release earlier), so both moves have the same release instant and travel.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.envelope import configurations
from shapegen.firmware.build import host as hb
from shapegen.firmware.schedule import segment_for_mm

from emulator.montecarlo import Envelope
from emulator.plants.crane import SpeedDrive
from emulator.run import Setup
from emulator.schedule_study import (compare, constant_speed_hoist, envelope_monte_carlo,
                                     hoist_latch_cost, render_pair)

from conftest import DEMO_SCHEDULE

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not hb.have_host_compiler(), reason="needs gcc")]
ENV_L, ENV_R = DEMO_SCHEDULE["envelope"]


@pytest.fixture
def pair(demo_schedule_pair):
    # the session's controllers (designed, rendered and built once); the hoist input as found
    hoist = demo_schedule_pair.scheduled.hoist
    yield demo_schedule_pair
    demo_schedule_pair.scheduled.hoist = hoist


def _setup(**kw) -> Setup:
    return Setup(plant="crane", drive=SpeedDrive(2.0), hold_s=8.0, **kw)


def _configs():
    return configurations(CraneParameters(), np.linspace(*ENV_L, 5), np.linspace(*ENV_R, 5))


def test_scheduled_is_no_worse_than_fixed_at_every_demo_configuration(pair):
    out = compare(pair, _configs(), _setup(), as_pressed=False)
    rows = out["rows"]
    assert len(rows) == 25 and {r["segment"] for r in rows} == set(range(1, len(pair.scheduled.schedule["segments"]) + 1))
    bad = [(r["length_m"], r["offset_m"], r["scheduled_pp_m"], r["fixed_pp_m"]) for r in rows
           if r["scheduled_pp_m"] > 1.10 * r["fixed_pp_m"]]
    assert not bad, bad
    assert np.mean([r["scheduled_pp_m"] for r in rows]) < 0.8 * np.mean([r["fixed_pp_m"] for r in rows])
    # both release at the common hold: the fixed command's end (its minimum safe hold)
    assert all(r["scheduled_release_s"] == r["fixed_release_s"] == out["hold_s"] > 8.0 for r in rows)


def test_without_the_dominance_cap_the_criterion_fails_where_the_fixed_command_is_far_inside_5pct(demo_hoist_schedule):
    # The cause of the failures: a segment command that spends its whole 5 % where the fixed
    # command happens to sit far below it (ℓ = 25 m: the fixed command leaves ~0.6 % there).
    doc = demo_hoist_schedule(2, dominance=None)   # what auto chooses without the cap
    with render_pair(doc, 1000) as p:
        out = compare(p, configurations(CraneParameters(), [25.0], [1.295, 3.295]), _setup(), as_pressed=False)
    assert all(r["scheduled_pp_m"] > 1.10 * r["fixed_pp_m"] for r in out["rows"]), out["rows"]


def test_an_8s_press_is_stretched_for_the_fixed_command_only(pair):
    # As pressed, the two controllers make different moves: the fixed command's release waits
    # for its end, the scheduled one's does not; residuals then differ by |sin(π f T)| of
    # different T and say nothing about the commands.
    out = compare(pair, configurations(CraneParameters(), [20.0], [2.295]), _setup())
    r = out["rows"][0]
    assert r["pressed_scheduled_release_s"] == pytest.approx(8.0)
    assert r["pressed_fixed_release_s"] == pytest.approx(pair.fixed.min_safe_hold_ticks * 1e-3)
    assert r["pressed_fixed_release_s"] > 9.5


def test_envelope_monte_carlo_is_a_function_of_the_seed(pair):
    env = Envelope(ENV_L, ENV_R)
    dirs = (pair.scheduled.directory, pair.fixed.directory)
    a = envelope_monte_carlo(*dirs, _setup(), 6, env, seed=7)
    b = envelope_monte_carlo(*dirs, _setup(), 6, env, seed=7)
    c = envelope_monte_carlo(*dirs, _setup(), 6, env, seed=8)
    assert a["draws"] == b["draws"] and a["scheduled"] == b["scheduled"] and a["fixed"] == b["fixed"]
    assert [d["length_m"] for d in a["draws"]] != [d["length_m"] for d in c["draws"]]
    for d in a["draws"]:
        assert ENV_L[0] <= d["length_m"] <= ENV_L[1] and ENV_R[0] <= d["offset_m"] <= ENV_R[1]
        # the firmware latched the segment its hoist encoder's reading belongs to
        assert d["segment"] == segment_for_mm(pair.scheduled.schedule["bounds_mm"],
                                              int(round(d["length_m"] * 1000)), True) >= 1


def test_hoisting_during_the_move_costs_the_latched_segment_more_the_faster_it_hoists(pair):
    setup = _setup(model="masoud-articulated", crane=replace(CraneParameters(), offset_m=1.5))
    memo = {}                # as the demo: the rope-held reference is one run for all speeds
    costs = [hoist_latch_cost(pair, setup, constant_speed_hoist(12.0, v, 8.0), memo=memo) for v in (0.0, 0.25, 1.0)]
    # at zero speed it is the static case exactly (same rope model, the rope held at 12 m)
    assert costs[0]["latched_pp_m"] == pytest.approx(costs[0]["static_latched_pp_m"], rel=1e-9)
    assert costs[0]["final_segment"] == costs[0]["latched_segment"]
    lat = [c["latched_pp_m"] for c in costs]
    assert lat[0] < lat[1] < lat[2], lat
    assert costs[2]["final_length_m"] == pytest.approx(20.0) and costs[2]["final_segment"] != costs[2]["latched_segment"]
