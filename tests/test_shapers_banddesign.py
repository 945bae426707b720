"""Band-guaranteed design: the spec is checked independently on a dense grid, never trusted
from the optimiser's nodes or its own report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shapegen.shaping.banddesign import design_band_command, pareto_table
from shapegen.errors import UserError
from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.grid import command_level, min_safe_hold

PAPER_BANDS = [(0.085449, 0.146484), (0.458620, 0.555420)]


def dense_worst(t, a, bands, zeta=0.0, points=20001):
    return max(float(residual_vibration(t, a, np.linspace(lo, hi, points), zeta).max())
               for lo, hi in bands)


def assert_unity_magnitude_alternating(t, a):
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert a.size % 2 == 1
    np.testing.assert_array_equal(a, (-1.0) ** np.arange(a.size))   # +1, −1, ..., +1
    assert a.sum() == 1.0


@pytest.fixture(scope="module")
def paper_design():
    return design_band_command(PAPER_BANDS, 0.05, 0.2)


def test_paper_bands_meet_the_target(paper_design):
    t, a, rep = paper_design
    assert_unity_magnitude_alternating(t, a)
    assert t.size <= 15
    assert t[-1] <= 9.8
    assert np.min(np.diff(t)) >= 0.2 - 1e-12
    assert dense_worst(t, a, PAPER_BANDS) <= 0.05 + 1e-9
    assert rep["design_time_s"] < 60
    # the report tells the truth
    assert rep["duration_s"] == pytest.approx(t[-1])
    assert rep["impulses"] == t.size
    assert rep["min_interval_s"] == pytest.approx(np.min(np.diff(t)))
    for w, band in zip(rep["worst_v_per_band"], PAPER_BANDS):
        assert w["worst_v"] == pytest.approx(dense_worst(t, a, [band]), abs=1e-6)
    assert rep["seed"] == "um-zv ⊛ um-ei(0.2)"     # the example of banddesign's docstring


def test_comparison_with_convolved_per_band_um_ei(paper_design):
    t, a, rep = paper_design
    ref = rep["paper_comparison"]
    tr, ar = np.array(ref["times_s"]), np.array(ref["amplitudes"])
    assert ref["impulses"] == 25 == tr.size
    # the per-band recipe leaves far more than 5 % at the band edges (paper: ~15 % low, 9 % high)
    assert dense_worst(tr, ar, PAPER_BANDS[:1]) > 0.12
    assert dense_worst(tr, ar, PAPER_BANDS[1:]) > 0.08
    assert ref["min_interval_s"] < 0.1 < rep["min_interval_s"]


@pytest.mark.parametrize("zeta", [0.0, 0.05])
def test_single_band_with_damping(zeta):
    band = [(0.4, 0.6)]
    t, a, rep = design_band_command(band, 0.05, 0.1, damping=zeta)
    assert_unity_magnitude_alternating(t, a)
    assert dense_worst(t, a, band, zeta) <= 0.05 + 1e-9
    assert np.min(np.diff(t)) >= 0.1 - 1e-12


def test_max_impulses_is_respected():
    band = [(0.4, 0.6)]
    t, a, rep = design_band_command(band, 0.1, 0.05, max_impulses=7)
    assert t.size <= 7
    assert dense_worst(t, a, band) <= 0.1 + 1e-9


def test_impossible_min_interval_is_a_user_error():
    with pytest.raises(UserError, match="^min_interval_s"):
        design_band_command([(0.4, 0.6)], 0.05, 5.0, max_impulses=9)


@pytest.mark.parametrize("bands,kw,match", [
    ([(0.2, 0.1)], {}, "inverted"), ([(0.1, 0.1)], {}, "empty"), ([], {}, "at least one"),
    ([(0.1, 0.2)], {"vtol": 1.5}, "vtol"), ([(0.1, 0.2)], {"damping": 1.0}, "damping"),
    ([(-0.1, 0.2)], {}, "positive"), ([(0.1, float("nan"))], {}, "finite"),
])
def test_bad_input(bands, kw, match):
    args = {"vtol": 0.05, "damping": 0.0, **kw}
    with pytest.raises(UserError, match=match):
        design_band_command(bands, args["vtol"], 0.2, damping=args["damping"])


def test_tick_design_reports_quantisation_truthfully():
    band = [(0.4, 0.6)]
    tick = 0.01
    t, a, rep = design_band_command(band, 0.05, 0.1, tick_s=tick)
    ticks = np.rint(t / tick)
    np.testing.assert_allclose(t, ticks * tick, atol=1e-12)          # on the grid
    q = rep["quantisation"]
    assert q["grid_optimised"]["ticks"] == ticks.astype(int).tolist()
    # "rounded" is the plain rounding of the continuous design; its V is stated after rounding
    rounded = np.array(q["rounded"]["ticks"]) * tick
    assert q["rounded"]["max_shift_s"] <= tick / 2 + 1e-12
    assert q["rounded"]["worst_v_per_band"][0]["worst_v"] == pytest.approx(
        dense_worst(rounded, a, band), abs=1e-5)
    worst = dense_worst(t, a, band)
    assert q["grid_optimised"]["worst_v_per_band"][0]["worst_v"] == pytest.approx(worst, abs=1e-5)
    assert q["meets_spec_on_grid"] == (rep["worst_v_per_band"][0]["worst_v"] <= 0.05)


def test_band_command_maneuver_safe_hold(paper_design):
    t, a, _ = paper_design
    safe = min_safe_hold(t)
    # an independent check: sample the press + release command for holds at and beyond it
    for hold in (safe, safe + 0.37, 2 * safe):
        s = np.linspace(0, hold + t[-1] + 1, 20001)
        level = command_level(t, a, s) - command_level(t + hold, a, s)
        assert np.all((np.abs(level) < 1e-12) | (np.abs(level - 1) < 1e-12))


def test_pareto_table_is_consistent():
    band = [(0.4, 0.6)]
    rows = pareto_table(band, 0.05, vtols=(0.05, 0.1), max_impulses=9)
    assert rows
    for r in rows:                                   # every row really meets its tolerance
        t = np.array(r["times_s"])
        assert t.size == r["impulses"] <= 9 and r["duration_s"] == pytest.approx(t[-1])
        assert dense_worst(t, (-1.0) ** np.arange(t.size), band) <= r["vtol"] + 1e-9
        others = [o for o in rows if o["vtol"] == r["vtol"] and o is not r]
        dominated = any(o["impulses"] <= r["impulses"] and o["duration_s"] < r["duration_s"] - 1e-9
                        for o in others)
        assert r["pareto"] == (not dominated)
    shortest = {v: min(r["duration_s"] for r in rows if r["vtol"] == v) for v in (0.05, 0.1)}
    assert shortest[0.1] <= shortest[0.05] + 1e-9    # a looser tolerance is never longer


def test_cli_band_design_json_and_out(cli, tmp_path):
    out = tmp_path / "band.json"
    png = tmp_path / "band.png"
    r = cli("design", "--band", "0.4:0.6", "--vtol", "0.05", "--min-interval", "0.1",
            "--out", str(out), "--plot", str(png), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc == json.loads(out.read_text())
    assert doc["format"] == "shapegen.shaper/1" and doc["unity_magnitude"] is True
    t = np.array([i["time_s"] for i in doc["impulses"]])
    a = np.array([i["amplitude"] for i in doc["impulses"]])
    assert dense_worst(t, a, [(0.4, 0.6)]) <= 0.05 + 1e-9
    assert doc["min_interval_s"] >= 0.1 - 1e-9
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args", [
    ["--band", "0.2:0.1"], ["--band", "0.1:0.1"], ["--band", "0.1:0.2", "--vtol", "0"],
    ["--band", "0.1:0.2", "--vtol", "1"], ["--band", "0.1:0.2", "--damping", "1"],
    ["--band", "0.1:0.2", "--min-interval", "6", "--max-impulses", "7"],
    ["--shaper", "um-ei", "--freq", "0"], ["--shaper", "um-ei", "--freq", "nan"],
    ["--shaper", "um-ei", "--freq", "-2"], ["--shaper", "um-zv", "--freq", "1", "--damping", "-0.1"],
    ["--shaper", "bogus", "--freq", "1"], ["--shaper", "um-ei", "--freq", "1", "--vtol", "1.2"],
])
def test_cli_bad_input_exit_2_nothing_written(cli, tmp_path, args):
    out = tmp_path / "x.json"
    png = tmp_path / "x.png"
    r = cli("design", *args, "--out", str(out), "--plot", str(png))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stdout == ""
    assert not out.exists() and not png.exists()


@pytest.mark.parametrize("n", [2, 4, 6])
def test_even_max_impulses_is_refused_with_the_reason(cli, n):
    # The level of a UM command alternates 0, 1, 0, ... and ends at 1: an odd impulse count.
    r = cli("design", "--band", "0.45:0.55", "--vtol", "0.1", "--max-impulses", str(n))
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        f"shapegen design: error: --max-impulses: a unity-magnitude command has an odd number "
        f"of impulses, got {n}"]
    with pytest.raises(UserError, match="odd number"):
        design_band_command([(0.45, 0.55)], 0.1, 0.2, max_impulses=n)


def test_stored_designs_are_keyed_by_every_module_the_design_runs():
    """DESIGN_CODE (the source a stored band design is keyed by) names every shaping module
    the design imports at module level, transitively: a module split off banddesign must join
    it, or a change there would return a stale stored design."""
    import ast
    import importlib.util

    from shapegen.shaping import banddesign

    def is_module(m):
        try:
            return importlib.util.find_spec(m) is not None
        except ModuleNotFoundError:        # a name imported from a module, not a module
            return False

    seen, todo = set(), ["shapegen.shaping.banddesign"]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        tree = ast.parse(Path(importlib.import_module(name).__file__).read_text(encoding="utf-8"))
        for node in tree.body:
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                    if isinstance(node, ast.ImportFrom) and node.module else [])
            for m in mods:
                if m.startswith("shapegen.shaping.") and is_module(m):
                    todo.append(m)
    assert "shapegen.shaping.bandsolve" in seen
    assert sorted(seen - set(banddesign.DESIGN_CODE)) == []


def test_symmetric_seeds_are_palindromic_unity_magnitude_and_repeatable():
    from shapegen.shaping.banddesign import SYMMETRIC_IMPULSES, _symmetric_seeds
    seeds = _symmetric_seeds(7.5, 0.2, 35)
    assert [t.size for _, t, _ in seeds] == list(SYMMETRIC_IMPULSES)
    for _, t, a in seeds:
        assert_unity_magnitude_alternating(t, a)
        np.testing.assert_allclose(t + t[::-1], t[-1], atol=1e-12)     # mirrored about T/2
        assert np.min(np.diff(t)) >= 0.2 - 1e-12
        assert 0.9 * 7.5 - 1e-9 <= t[-1] <= 1.05 * 7.5 + 1e-9
    again = _symmetric_seeds(7.5, 0.2, 35)
    assert all(np.array_equal(t, u) for (_, t, _), (_, u, _) in zip(seeds, again))
    assert [t.size for _, t, _ in _symmetric_seeds(7.5, 0.2, 9)] == [9]   # the impulse cap holds
    assert _symmetric_seeds(1.0, 0.2, 35) == []        # no room for 9 gaps of 0.2 s in ~1 s


def test_a_capped_schedule_segment_is_shorter_with_the_symmetric_seeds(monkeypatch):
    """The default crane's segment ℓ 24.91–27.11 m, V ≤ the fixed command's V in f1: the
    convolution seeds stop at 7.546 s; a palindromic seed reaches the shorter optimum (issue
    15's 7.5 s), checked here against the crane's modes and the cap, not the optimiser."""
    import shapegen.shaping.banddesign as bd
    from shapegen.dynamics.crane import CraneParameters
    from shapegen.dynamics.linear import frequencies_hz
    from shapegen.shaping.schedule import DOMINANCE, segment_bands_hz
    base, R = CraneParameters(), (1.295, 3.295)
    t_fix, a_fix, _ = design_band_command(segment_bands_hz(base, (10.0, 30.0), R), 0.05, 0.2, cache=True)
    bands = segment_bands_hz(base, (24.91, 27.11), R)
    cap = bd.ReferenceCap(tuple(t_fix), tuple(a_fix), *DOMINANCE, within_hz=(tuple(bands[0]),))
    t, a, rep = design_band_command(bands, 0.05, 0.2, reference=cap)
    assert rep["seed"].startswith("symmetric")
    assert_unity_magnitude_alternating(t, a)
    assert t[-1] <= 7.5 and np.min(np.diff(t)) >= 0.2 - 1e-12
    np.testing.assert_allclose(t + t[::-1], t[-1], atol=1e-5)        # the optimum is symmetric too
    L, RR = np.meshgrid(np.linspace(24.91, 27.11, 9), np.linspace(*R, 9), indexing="ij")
    f1, f2 = frequencies_hz(L, RR, base.mu, base.container_height_m, base.container_width_m, base.g)
    for f in (f1.ravel(), f2.ravel()):
        assert residual_vibration(t, a, f, 0.0).max() <= 0.05 + 1e-9
    f = np.linspace(*bands[0], 20001)
    v_fix = residual_vibration(t_fix, a_fix, f, 0.0)
    assert np.all(residual_vibration(t, a, f, 0.0) <= DOMINANCE[0] * v_fix + DOMINANCE[1] + 1e-9)
    monkeypatch.setattr(bd, "SYMMETRIC_IMPULSES", ())
    t_conv, _, rep_conv = design_band_command(bands, 0.05, 0.2, reference=cap)
    assert not rep_conv["seed"].startswith("symmetric") and t_conv[-1] > t[-1] + 0.02
