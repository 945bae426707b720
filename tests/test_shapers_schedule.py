"""Hoist-length schedules: every segment's command holds the guarantee over its own (ℓ, R)
configurations — checked independently of the design's own bands — and is shorter than the
full-envelope fallback; hand-edited schedules with gaps, overlaps or no fallback are refused."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.linear import crane_frequencies_hz
from shapegen.errors import UserError
from shapegen.shaping.schedule import check_schedule, design_schedule, segment_boundaries_m
from shapegen.shaping.sensitivity import residual_vibration

ENV_L, ENV_R, VTOL = (10.0, 30.0), (1.295, 3.295), 0.05


@pytest.fixture(scope="module")
def schedule(hoist_schedule):
    # design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments=3): the session's
    # (the bench, firmware and emulator tests use the same one)
    return hoist_schedule(3)


def _command(entry):
    return (np.array([i["time_s"] for i in entry["impulses"]]),
            np.array([i["amplitude"] for i in entry["impulses"]]))


def test_segments_tile_the_envelope_and_each_is_shorter_than_the_fallback(schedule):
    segs = schedule["segments"]
    assert len(segs) == 3
    assert segs[0]["hoisting_length_m"][0] == ENV_L[0] and segs[-1]["hoisting_length_m"][1] == ENV_L[1]
    for a, b in zip(segs, segs[1:]):
        assert a["hoisting_length_m"][1] == b["hoisting_length_m"][0]
    fb = schedule["fallback"]["duration_s"]
    assert all(s["duration_s"] < fb for s in segs)
    assert schedule["worst_duration_s"] == max(s["duration_s"] for s in segs)
    check_schedule(json.loads(json.dumps(schedule)), "schedule.json")  # its own output validates


def test_every_configuration_of_a_segment_is_suppressed_by_that_segments_command(schedule):
    # Independent of the design: the crane's two modes at a fine (ℓ, R) grid inside each segment,
    # from CraneParameters → the linear model, and V of the segment's command at them.
    for seg in schedule["segments"]:
        t, a = _command(seg)
        lo, hi = seg["hoisting_length_m"]
        for length in np.linspace(lo, hi, 7):
            for offset in np.linspace(*ENV_R, 7):
                f1, f2 = crane_frequencies_hz(CraneParameters(hoisting_length_m=length, offset_m=offset))
                v = residual_vibration(t, a, np.array([f1, f2]))
                assert np.all(v <= VTOL + 1e-3), (seg["hoisting_length_m"], length, offset, v)


def test_the_fallback_covers_the_whole_envelope(schedule):
    t, a = _command(schedule["fallback"])
    for length in np.linspace(*ENV_L, 9):
        for offset in np.linspace(*ENV_R, 5):
            f = crane_frequencies_hz(CraneParameters(hoisting_length_m=length, offset_m=offset))
            assert np.all(residual_vibration(t, a, np.array(f)) <= VTOL + 1e-3)


def test_a_segment_command_outside_its_segment_is_not_guaranteed(schedule):
    # The point of scheduling: the short-ℓ segment's command does not cover the long-ℓ crane.
    t, a = _command(schedule["segments"][0])
    f1, _ = crane_frequencies_hz(CraneParameters(hoisting_length_m=30.0, offset_m=1.295))
    assert residual_vibration(t, a, f1) > VTOL


def test_boundaries_are_equal_f1_ratios():
    edges = segment_boundaries_m((10.0, 30.0), 4)
    ratios = np.sqrt(np.array(edges[1:]) / np.array(edges[:-1]))   # f1 ∝ 1/√ℓ
    assert np.allclose(ratios, ratios[0]) and edges[0] == 10.0 and edges[-1] == 30.0


def test_hoisting_during_the_move_widens_each_segments_design_range():
    fake_calls = []

    def fake_design(bands, vtol, min_interval_s, damping=0.0, tick_s=None, reference=None):
        fake_calls.append(bands)
        n = 5
        t = np.linspace(0.0, 1.0 / bands[0][0], n)
        a = np.array([1, -1, 1, -1, 1.0])
        return t, a, {"worst_v_per_band": [{"band_hz": b, "worst_v": 0.0, "at_hz": b[0]} for b in bands]}
    doc = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments=2,
                          max_hoist_speed_m_s=0.1, maneuver_time_s=8.0, design_fn=fake_design)
    dl = doc["design"]["hoist_widening_m"]
    assert dl == pytest.approx(0.1 * (8.0 + doc["fallback"]["duration_s"]))
    s1, s2 = doc["segments"]
    assert s1["design_length_m"] == [10.0, pytest.approx(s1["hoisting_length_m"][1] + dl)]
    assert s2["design_length_m"] == [pytest.approx(s2["hoisting_length_m"][0] - dl), 30.0]


def test_auto_keeps_adding_segments_only_while_the_worst_duration_falls():
    def fake_design(bands, vtol, min_interval_s, damping=0.0, tick_s=None, reference=None):
        width = bands[0][1] / bands[0][0]          # duration grows with the f1 band's ratio
        d = 4.0 + 10.0 * (width - 1.0)
        return (np.array([0.0, d / 4, d / 2, 3 * d / 4, d]), np.array([1, -1, 1, -1, 1.0]),
                {"worst_v_per_band": []})
    doc = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments="auto", max_segments=5,
                          design_fn=fake_design, boundary_rounds=0)
    worst = [r["worst_duration_s"] for r in doc["pareto"]]
    assert worst == sorted(worst, reverse=True) and len(doc["pareto"]) == 5
    assert len(doc["segments"]) == 5
    asked = []

    def counted(bands, *a, **kw):
        asked.append(bands)
        return fake_design(bands, *a, **kw)
    capped = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments="auto", max_segments=5,
                             max_total_toggles=15, design_fn=counted)
    # counts past the first that does not fit (3 segments) are never designed
    from shapegen.shaping.schedule import segment_bands_hz
    for n in (4, 5):
        edges = segment_boundaries_m(ENV_L, n)
        for lo, hi in zip(edges[:-1], edges[1:]):
            bands = segment_bands_hz(CraneParameters(), (lo, hi), ENV_R)
            assert not any(np.allclose(np.asarray(b, float), bands) for b in asked), (n, lo, hi)
    three = segment_boundaries_m(ENV_L, 3)
    assert any(np.allclose(np.asarray(b, float), segment_bands_hz(CraneParameters(), three[1:3], ENV_R))
               for b in asked)                  # the check above can fail: 3 segments were designed
    assert len(capped["segments"]) == 2          # fallback 5 + 2 × 5 toggles fit in 15; 3 do not
    # the first count that does not fit ends the scan (and is never the one moved or chosen)
    assert [r["fits"] for r in capped["pareto"] if r["segments"] == 3] == [False]
    assert max(r["segments"] for r in capped["pareto"]) == 3


F_HARD = 0.0943    # the fixed command's V zero (ℓ ≈ 25-27 m): every segment holding it pays more


def _hard_spot_design(bands, vtol, min_interval_s, damping=0.0, tick_s=None, reference=None):
    # Duration grows with the f1 band's ratio, plus a penalty for holding one frequency: the
    # shape of the real design under the dominance cap, with a known answer.
    lo, hi = bands[0]
    d = 4.0 + 10.0 * (hi / lo - 1.0) + (1.5 if lo <= F_HARD <= hi else 0.0)
    return (np.array([0.0, d / 4, d / 2, 3 * d / 4, d]), np.array([1, -1, 1, -1, 1.0]),
            {"worst_v_per_band": []})


def test_auto_moves_the_boundaries_off_the_geometric_split_to_shorten_the_worst_segment():
    doc = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments="auto", max_segments=4,
                          design_fn=_hard_spot_design)
    segs = doc["segments"]
    edges = [segs[0]["hoisting_length_m"][0]] + [s["hoisting_length_m"][1] for s in segs]
    geometric = {r["segments"]: r for r in doc["pareto"] if r["boundaries"].startswith("equal")}
    assert doc["design"]["boundaries"].startswith("minimax")
    assert not np.allclose(edges, segment_boundaries_m(ENV_L, len(segs)), atol=0.05)
    assert doc["worst_duration_s"] < geometric[len(segs)]["worst_duration_s"] - 0.1
    # the document's figures are its segments' (checked against the fake, not the search)
    for s in segs:
        assert s["duration_s"] == pytest.approx(_hard_spot_design(s["bands_hz"], VTOL, 0.2)[0][-1])
        assert edges.count(s["hoisting_length_m"][0]) == 1
    assert doc["worst_duration_s"] == max(s["duration_s"] for s in segs)
    check_schedule(json.loads(json.dumps(doc)), "schedule.json")
    # the segment that holds the hard frequency is made narrower than the geometric split's
    def hard_ratio(bands_list):
        return min(b[0][1] / b[0][0] for b in bands_list if b[0][0] <= F_HARD <= b[0][1])
    geo = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments=len(segs),
                          design_fn=_hard_spot_design)
    assert hard_ratio([s["bands_hz"] for s in segs]) < hard_ratio([s["bands_hz"] for s in geo["segments"]])


def test_auto_is_the_same_schedule_with_one_worker_or_two(monkeypatch):
    import concurrent.futures

    pools = []

    class CountedPool(concurrent.futures.ProcessPoolExecutor):
        def __init__(self, *a, **kw):
            pools.append(1)
            super().__init__(*a, **kw)
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", CountedPool)
    kw = dict(segments="auto", max_segments=2, boundary_rounds=1, cache=False, dominance=None)
    one = design_schedule(CraneParameters(), (10.0, 14.0), ENV_R, VTOL, 0.2, workers=1, **kw)
    assert not pools
    two = design_schedule(CraneParameters(), (10.0, 14.0), ENV_R, VTOL, 0.2, workers=2, **kw)
    assert pools, "the two-worker run designed nothing in worker processes"
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["segments"][1]["hoisting_length_m"].__setitem__(0, d["segments"][0]["hoisting_length_m"][1] - 1),
     ["segment 2", "overlaps"]),
    (lambda d: d["segments"][1]["hoisting_length_m"].__setitem__(0, d["segments"][0]["hoisting_length_m"][1] + 1),
     ["segment 2", "gap"]),
    (lambda d: d.pop("fallback"), ["no fallback"]),
    (lambda d: d["segments"][2]["impulses"][1].__setitem__("amplitude", 1.0), ["segment 3", "unity-magnitude"]),
    (lambda d: d["segments"][0]["impulses"].reverse(), ["segment 1", "increase"]),
    (lambda d: d["segments"].pop(), ["end at"]),
    (lambda d: d.__setitem__("format", "shapegen.shaper/1"), ["not a shapegen.schedule/1"]),
])
def test_hand_edited_schedule_errors_name_the_segment(schedule, mutate, words):
    doc = copy.deepcopy(schedule)
    mutate(doc)
    with pytest.raises(UserError) as exc:
        check_schedule(doc, "my.json")
    msg = str(exc.value)
    assert msg.startswith("my.json") and all(w in msg for w in words), msg


def test_cli_schedule_bad_values_are_one_line(cli):
    for argv, word in ((["--schedule", "trolley"], "--schedule"), (["--schedule", "hoist", "--segments", "0"], "--segments"),
                       (["--schedule", "hoist", "--max-segments", "x"], "--max-segments"),
                       (["--schedule", "hoist", "--band", "0.1:0.2"], "--band")):
        r = cli("design", *argv)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and word in r.stderr, r.stderr


def test_each_segment_command_leaves_no_more_f1_residual_than_the_fallback(schedule):
    # Issue 15's criterion, on the linear model: at every configuration of a segment the
    # segment's command leaves no more pendular (f1) residual than the fixed full-envelope
    # command would (within the design's absolute floor), whatever the fixed command's V
    # happens to be there. Frequencies from CraneParameters, not from the design's bands.
    ratio, floor = schedule["design"]["fallback_dominance"]["ratio"], schedule["design"]["fallback_dominance"]["floor"]
    tf, af = _command(schedule["fallback"])
    for seg in schedule["segments"]:
        t, a = _command(seg)
        lo, hi = seg["hoisting_length_m"]
        for length in np.linspace(lo, hi, 9):
            for offset in np.linspace(*ENV_R, 9):
                f1, _ = crane_frequencies_hz(CraneParameters(hoisting_length_m=length, offset_m=offset))
                v_seg = residual_vibration(t, a, f1)
                v_fix = residual_vibration(tf, af, f1)
                assert v_seg <= ratio * v_fix + floor + 1e-5, (length, offset, v_seg, v_fix)


def test_without_dominance_a_segment_spends_its_whole_tolerance_where_the_fallback_does_not():
    # The cause of the criterion's failures before the dominance cap: the narrower-band command
    # meets 5 % but sits above the fixed command where the latter happens to be far inside it.
    # (the fallback's design is the session's: the result store has it from hoist_schedule)
    doc = design_schedule(CraneParameters(), ENV_L, ENV_R, VTOL, 0.2, segments=3, dominance=None, cache=True)
    tf, af = _command(doc["fallback"])
    worse = 0
    for seg in doc["segments"]:
        t, a = _command(seg)
        for length in np.linspace(*seg["hoisting_length_m"], 5):
            f1, _ = crane_frequencies_hz(CraneParameters(hoisting_length_m=length, offset_m=3.295))
            worse += residual_vibration(t, a, f1) > 1.1 * residual_vibration(tf, af, f1)
    assert worse > 0


def test_cli_schedule_reports_every_table_through_the_configured_machine(cli, tmp_path):
    """design --schedule hoist adds machine_check: each table's V through the configured relays
    and drive (built-in: 10/5 ms, 10 m/s² ramp, 5 Hz loop) — a warning line when one exceeds
    Vtol, the design unchanged; an ideal actuator in the files gives each table's own V and no
    warning; the lab rig (a DC motor, no speed drive) has none."""
    out = tmp_path / "s.json"
    # --tick-us as a --config file gives it ([controller] tick_us), so both designs are on one grid
    r = cli("design", "--schedule", "hoist", "--segments", "2", "--tick-us", "1000", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    mc = doc["machine_check"]
    assert (mc["relay_operate_ms"], mc["relay_release_ms"], mc["drive"]["accel_limit_m_s2"],
            mc["drive"]["bandwidth_hz"], mc["drive"]["speed_m_s"]) == (10.0, 5.0, 10.0, 5.0, 2.0)
    assert [t["table"] for t in mc["tables"]] == ["fallback", "segment 1", "segment 2"]
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert mc["failures"] >= 1 and len(warn) == 1 and f"{mc['failures']} of 3 tables exceed V 5 %" in warn[0]
    assert "through the configured machine" in r.stdout
    params = tmp_path / "ideal_drive.toml"
    params.write_text("[crane]\ndrive_accel_limit_m_s2 = inf\ndrive_bandwidth_hz = inf\n")
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[drive]\nrelay_operate_ms = 0.0\nrelay_release_ms = 0.0\n'
                   f'emulator_params_file = "{params.name}"\n')
    r = cli("design", "--schedule", "hoist", "--segments", "2", "--config", str(cfg), "--json")
    assert r.returncode == 0, r.stderr
    ideal = json.loads(r.stdout)
    assert "warning" not in r.stderr and ideal["machine_check"]["failures"] == 0
    assert ideal["segments"] == doc["segments"]                 # the design does not depend on the drive
    for row, entry in zip(ideal["machine_check"]["tables"], [doc["fallback"]] + doc["segments"]):
        t, a = _command(entry)
        own = [float(np.max(residual_vibration(t, a, np.linspace(lo, hi, 41)))) for lo, hi in entry["bands_hz"]]
        np.testing.assert_allclose(row["worst_v_per_band"], own, atol=1e-9)


@pytest.mark.slow
def test_the_demos_auto_schedule_holds_its_guarantee_before_and_after_the_tick(demo_hoist_schedule):
    # The demo's schedule (auto ≤ 4, 2 % band margin, 1 ms tick), whatever partition auto kept:
    # every segment on the tick grid, V ≤ 5 % on the dense grid of its bands before and after
    # quantisation, and at the crane's own modes inside its ℓ range (independent of the bands).
    from conftest import DEMO_SCHEDULE
    doc = demo_hoist_schedule()
    tick = DEMO_SCHEDULE["tick_s"]
    assert doc["design"]["boundaries"] in {r["boundaries"] for r in doc["pareto"]}
    assert len(doc["segments"]) <= DEMO_SCHEDULE["max_segments"]
    for seg in doc["segments"]:
        t, a = _command(seg)
        assert np.allclose(t / tick, np.round(t / tick), atol=1e-9)
        q = seg["quantisation"]
        assert q["meets_spec_on_grid"]
        assert max(w["worst_v"] for w in q["exact"]["worst_v_per_band"]) <= VTOL + 1e-9
        assert max(w["worst_v"] for w in seg["worst_v_per_band"]) <= VTOL + 1e-9
        lo, hi = seg["hoisting_length_m"]
        for length in np.linspace(lo, hi, 7):
            for offset in np.linspace(*ENV_R, 7):
                f = crane_frequencies_hz(CraneParameters(hoisting_length_m=length, offset_m=offset))
                assert np.all(residual_vibration(t, a, np.array(f)) <= VTOL + 1e-6), (lo, hi, length, offset)


def _entries(edges, duration):
    return [{"hoisting_length_m": [lo, hi], "duration_s": duration(lo, hi)} for lo, hi in zip(edges[:-1], edges[1:])]


def _hard_at_25(lo, hi):
    # wider is longer; any segment holding ℓ = 25 m pays 6 s (the fixed command's zero)
    return 1.0 + 0.3 * (hi - lo) + (6.0 if lo <= 25.0 <= hi else 0.0)


def test_split_for_mean_lowers_the_mean_under_the_same_worst():
    from shapegen.shaping.schedule import split_for_mean, _mean_duration_s
    asked = []

    def design(plans):
        asked.extend(plans)
        return [_entries(p, _hard_at_25) for p in plans]
    start = _entries([10.0, 24.0, 26.0, 30.0], _hard_at_25)      # worst: 24-26 (7.6 s)
    out = split_for_mean(start, design, max_segments=5)
    edges = [out[0]["hoisting_length_m"][0]] + [s["hoisting_length_m"][1] for s in out]
    assert len(out) == 5 and edges[0] == 10.0 and edges[-1] == 30.0 and edges == sorted(edges)
    assert max(s["duration_s"] for s in out) == max(s["duration_s"] for s in start)
    assert _mean_duration_s(out) < _mean_duration_s(start) - 0.5
    # the widest segment (10-24 m) is split first, at its geometric middle (equal f1 ratio)
    assert asked[0] == [10.0, round((10.0 * 24.0) ** 0.5, 3), 24.0, 26.0, 30.0]
    assert out == design([edges])[0]                 # the entries are the design's, unchanged
    # a split is kept only if neither half is longer than the worst: with narrower segments
    # longer (no real design does that) both tries are refused and the partition stays
    asked.clear()

    def narrower_is_longer(plans):
        asked.extend(plans)
        return [_entries(p, lambda lo, hi: 10.0 - 0.3 * (hi - lo)) for p in plans]
    even = _entries([10.0, 20.0, 30.0], lambda lo, hi: 10.0 - 0.3 * (hi - lo))
    assert split_for_mean(even, narrower_is_longer, max_segments=4) == even and len(asked) == 2
    assert split_for_mean(start, design, max_segments=3) == start     # no table left


def test_auto_keeps_the_lower_mean_of_partitions_alike_in_count_and_worst():
    from shapegen.shaping.schedule import _choose

    def row(n, worst, mean):
        return ({"segments": n, "worst_duration_s": worst, "mean_duration_s": mean}, f"{n}/{worst}/{mean}")
    plans = [row(6, 7.835, 6.965), row(6, 7.835, 6.920), row(5, 7.835, 7.016)]
    assert _choose(plans)[1] == "6/7.835/6.92"          # 5 segments' mean is > 1 % longer
    assert _choose([row(5, 7.835, 6.93), *plans])[1] == "5/7.835/6.93"   # within 1 %: fewer tables
