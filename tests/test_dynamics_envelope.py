"""Envelope sweeps: vectorised linear grid, pooled multibody tasks, tables and maps."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from shapegen.dynamics import envelope as env
from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError
from shapegen.dynamics.linear import crane_frequencies_hz


def test_linear_sweep_equals_pointwise_evaluation():
    base = CraneParameters()
    lengths, offsets = [10.0, 17.5, 30.0], [1.3, 2.0, 3.295]
    sw = env.linear_sweep(base, lengths, offsets)
    rows = sw.rows()
    assert len(rows) == 9
    for row in rows:
        ref = crane_frequencies_hz(base.with_geometry(row["length_m"], row["offset_m"]))
        assert (row["f1_hz"], row["f2_hz"]) == pytest.approx(ref, rel=1e-13)
    s = sw.summary()["f1_hz"]
    assert s["min"] == sw.bands()["f1_hz"][0] and s["max"] == sw.bands()["f1_hz"][1]
    assert s["relative_variation_pct"] == pytest.approx(100 * (s["max"] - s["min"]) / s["min"])


# The paper's Table 3: Simscape frequencies over ℓ ∈ [10, 30] m, R ∈ [1.295, 3.295] m (Hz).
TABLE_3 = {"f1_hz": (0.085449, 0.146484), "f2_hz": (0.482178, 0.555420)}


def test_physical_envelope_bands_match_the_papers_table_3():
    """The linear bands over the physical envelope agree with the paper's multibody Table 3:
    f₂ within 1.5 %; f₁ within 2.5 % (the paper's multibody f₁ sits 0.5–0.7 % below the analytic
    value at ℓ = 30 m (Table A1) and ~2 % at 10 m; its FFT bins are 1/2048 Hz). The paper's
    grid: ℓ 10…30 m step 5, R 1.295…3.295 m step 0.5."""
    sw = env.linear_sweep(CraneParameters(), env.PAPER_LENGTHS_M, env.PAPER_OFFSETS_M)
    for key, tol in (("f1_hz", 0.025), ("f2_hz", 0.015)):
        lo, hi = sw.bands()[key]
        assert lo == pytest.approx(TABLE_3[key][0], rel=tol)
        assert hi == pytest.approx(TABLE_3[key][1], rel=tol)


def _square(x):
    return x * x


def test_run_parallel_keeps_order_and_reports_progress(capsys):
    out = env.run_parallel(_square, [(i,) for i in range(7)], workers=2, label="t")
    assert out == [i * i for i in range(7)]
    from shapegen import progress
    progress.finish(success=True)     # off a terminal, progress is held until the command succeeds
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 7 and err[-1].startswith("t: 7/7 done")


def test_multibody_sweep_in_the_pool_agrees_with_linear():
    base = CraneParameters()
    sw = env.multibody_sweep(base, [12.0], [1.5, 3.0], workers=2, progress=False)
    lin = env.linear_sweep(base, [12.0], [1.5, 3.0])
    assert sw.f1_hz == pytest.approx(lin.f1_hz, rel=3e-3)
    assert sw.f2_hz == pytest.approx(lin.f2_hz, rel=3e-3)


def test_empty_grid_and_bad_geometry_are_user_errors():
    with pytest.raises(UserError, match="hoisting_length_m"):
        env.linear_sweep(CraneParameters(), [], [1.5])
    with pytest.raises(UserError, match="offset_m"):
        env.simulate_sweep(CraneParameters(), [10.0], [1.0])


def test_csv_and_figures(tmp_path):
    from shapegen.report import dynamics_plots as dynplots
    from shapegen.dynamics.linear import small_angle_validity
    sw = env.linear_sweep(CraneParameters(), [10.0, 20.0, 30.0], [1.3, 2.3, 3.3])
    path = tmp_path / "f.csv"
    env.write_rows_csv(path, sw.rows(), ("length_m", "offset_m", "f1_hz", "f2_hz"))
    back = list(csv.DictReader(open(path)))
    assert [float(r["f1_hz"]) for r in back] == pytest.approx([r["f1_hz"] for r in sw.rows()], rel=1e-8)
    v = small_angle_validity(np.linspace(2, 100, 50), np.linspace(0.1, 0.6, 6))
    dynplots.plot_validity_map(v, tmp_path / "fig4.png")
    dynplots.plot_frequency_maps(sw.lengths_m, sw.offsets_m, sw.f1_hz, sw.f2_hz, tmp_path / "fig7.png",
                                 "ℓ", "R", sw.f1_hz * 1.001, sw.f2_hz * 0.999)
    rows = [{"length_m": l, "offset_m": r, "unshaped_pp_m": 1.0 + l, "shaped_pp_m": 0.1,
             "reduction_pct": 90.0} for l in (10.0, 20.0) for r in (1.3, 2.3)]
    dynplots.plot_residual_maps(rows, tmp_path / "fig11.png")
    for name in ("fig4.png", "fig7.png", "fig11.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
