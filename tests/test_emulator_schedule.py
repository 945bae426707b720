"""The hoist-length-scheduled controller in the emulator (issue 15): the crane plant's hoisting
length reaches the generated firmware's hoist-encoder input (1 mm), the firmware latches a
segment, and the residual sway of the scheduled command is compared with the fixed
full-envelope command's (rendered separately from the schedule's fallback impulses)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from schedule_support import crane_setup, scheduled_and_fixed, scheduled_vs_fixed

from shapegen.firmware.build import host as hb

from emulator.run import Setup, emulate

pytestmark = pytest.mark.skipif(not hb.have_host_compiler(), reason="needs gcc")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def schedule_doc(hoist_schedule):
    return hoist_schedule(3)


@pytest.fixture(scope="module")
def controllers(schedule_doc):
    with scheduled_and_fixed(schedule_doc, "psoc5lp") as pair:
        yield pair


@pytest.mark.parametrize("length_m, segment", [(12.0, 1), (28.0, 3)])
def test_scheduled_residual_is_no_worse_than_the_fixed_command(controllers, length_m, segment):
    scheduled, fixed = controllers
    assert scheduled.set_hoist(length_m) == segment
    em_s, em_f = scheduled_vs_fixed(controllers, length_m)
    assert em_s.schedule["segment"] == segment
    # the run output is the latched segment's quantised command, edge for edge
    assert not em_s.edge_count_mismatch and np.max(np.abs(em_s.timing_errors_s)) < 1e-9
    # issue 15's criterion at these two lengths (the 25 demo configurations: test_schedule_criterion)
    assert em_s.residual_pp_m <= em_f.residual_pp_m + 0.10 * em_f.residual_pp_m
    # and the press transition is shorter by the difference of the commands' durations
    assert em_s.ideal_times_s[scheduled.reference_ticks.size - 1] < \
        em_f.ideal_times_s[fixed.reference_ticks.size - 1] - 1.0


@pytest.mark.parametrize("fault", ["stale", "invalid"])
def test_a_faulty_hoist_reading_runs_the_fixed_command(controllers, fault):
    scheduled, fixed = controllers
    assert scheduled.set_hoist(12.0, fault) == 0
    setup = crane_setup(12.0)
    em_s = emulate(scheduled, setup, seed=0, keep_response=False)
    em_f = emulate(fixed, setup, seed=0, keep_response=False)
    assert em_s.schedule["segment"] == 0
    np.testing.assert_array_equal(em_s.controller_edges["run"][0], em_f.controller_edges["run"][0])
    assert em_s.residual_pp_m == pytest.approx(em_f.residual_pp_m, rel=1e-9)


def test_outside_the_envelope_the_fallback_runs(controllers):
    scheduled, _ = controllers
    assert scheduled.set_hoist(31.0) == 0
    em = emulate(scheduled, Setup(), seed=0, keep_response=False)
    assert em.schedule["segment"] == 0 and not em.edge_count_mismatch


def test_cli_reports_the_segment_and_refuses_bad_combinations(schedule_doc, tmp_path, cli):
    def _cli(*args):       # the conftest runner: in-process, with a process's result
        return cli("emulate", *args, cwd=str(REPO))
    p = tmp_path / "s.json"
    p.write_text(json.dumps(schedule_doc))
    proc = _cli("--schedule", str(p), "--length", "16", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["segment"] == 2 and out["hoist_mm"] == 16000 and out["hoist_fault"] == "none"
    proc = _cli("--schedule", str(p), "--length", "16", "--hoist-fault", "invalid", "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["segment"] == 0
    for args, option in ((("--schedule", str(p), "--hoist-fault", "bogus"), "--hoist-fault"),
                         (("--schedule", str(p), "--runs", "3", "--model", "masoud",
                           "--hoist-profile", "20:25"), "--hoist-profile"),
                         (("--schedule", str(p), "--target", "s7-200", "--cpu", "cortex-m3"), "--cpu")):
        proc = _cli(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stderr.count("\n") == 1 and option in proc.stderr
